"""TSDF fusion of equirectangular RGB-D scans into Open3D VoxelBlockGrids (tensor API), tile by tile.

Each panorama is resampled into its six 90-degree cube faces (scanbot/cubefaces.py: pinhole, f = c = F/2, as the tensor
kernels put pixel i on [i, i + 1)); a face's depth is z-depth, so the range is multiplied by the
cosine to the face axis.

The floor is cut into square tiles of whole voxel blocks (``tile_m``). A tile is one job: it
integrates only its own blocks plus a margin of one block, with the scans whose registered cloud
reaches it, and keeps the triangles whose centroid lies inside it. A voxel's TSDF depends only on
the scans and their poses, so the voxels a tile shares with its neighbour are the same in both and the
tiles' meshes meet vertex for vertex; ``stitch`` joins them by merging equal vertices. No job holds
more than one tile's volume. The block count of a tile is estimated from the registered clouds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanbot import formats
from scanbot.cubefaces import cam_from_face, cube_faces, faces_seeing
from scanbot.geometry import transform_points
from scanbot.recon.config import ReconConfig

BLOCK_RESOLUTION = 16  # voxels along a block's edge

def block_size_m(config: ReconConfig) -> float:
    return BLOCK_RESOLUTION * config.tsdf_voxel_m


def estimate_block_count(points_in_world, config: ReconConfig) -> int:
    """Blocks the fused surfaces will touch: those of the registered points and their neighbours.
    ``points_in_world`` is any iterable of (N, 3) arrays, consumed one at a time."""
    block = block_size_m(config)
    offsets = np.stack(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij"), -1).reshape(-1, 3)
    off_keys = (offsets[:, 0] << 42) + (offsets[:, 1] << 21) + offsets[:, 2]
    keys = np.zeros(0, dtype=np.int64)
    for pts in points_in_world:
        c = np.floor(pts / block).astype(np.int64) + (1 << 20)
        k = np.unique((c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2])    # 1-D keys: far cheaper than rows
        keys = np.union1d(keys, (k[:, None] + off_keys[None, :]).ravel())
    return int(len(keys) * 1.3) + 64


@dataclass(frozen=True)
class Tile:
    """Blocks [bx0, bx1) x [by0, by1) of the floor (all heights); the tile's area in metres is
    [bx0, bx1) x [by0, by1) times the block size."""
    ix: int
    iy: int
    bx0: int
    bx1: int
    by0: int
    by1: int

    @property
    def name(self) -> str:
        return f"tile_{self.ix:+04d}_{self.iy:+04d}"

    def bounds_m(self, block_m: float, margin_blocks: int = 0) -> tuple[float, float, float, float]:
        m = margin_blocks
        return ((self.bx0 - m) * block_m, (self.bx1 + m) * block_m, (self.by0 - m) * block_m, (self.by1 + m) * block_m)


def plan_tiles(boxes_xy: list[tuple[float, float, float, float] | None], config: ReconConfig) -> dict[Tile, list[int]]:
    """The tiles the scans reach, each with the scans (indices into ``boxes_xy``) whose world xy box
    (x0, x1, y0, y1), widened by the truncation and one block, meets the tile and its one-block margin."""
    block = block_size_m(config)
    nb = max(1, int(round(config.tile_m / block)))
    pad = config.tsdf_trunc_m + block  # the margin block and the truncation band
    tiles: dict[Tile, list[int]] = {}
    for k, box in enumerate(boxes_xy):
        if box is None:
            continue
        x0, x1, y0, y1 = box
        for ix in range(int(np.floor((x0 - pad) / (nb * block))), int(np.floor((x1 + pad) / (nb * block))) + 1):
            for iy in range(int(np.floor((y0 - pad) / (nb * block))), int(np.floor((y1 + pad) / (nb * block))) + 1):
                t = Tile(ix, iy, ix * nb, (ix + 1) * nb, iy * nb, (iy + 1) * nb)
                tiles.setdefault(t, []).append(k)
    return dict(sorted(tiles.items(), key=lambda kv: (kv[0].ix, kv[0].iy)))


class Fuser:
    """One VoxelBlockGrid; with a ``tile`` it integrates only the tile's blocks and their margin."""

    def __init__(self, block_count: int, config: ReconConfig, tile: Tile | None = None):
        import open3d as o3d

        self.o3d = o3d
        self.config = config
        self.tile = tile
        self.n_faces = 0  # faces integrated so far (Open3D cannot mesh an empty grid)
        self.vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3d.core.float32,) * 3,
            attr_channels=((1), (1), (3)), voxel_size=config.tsdf_voxel_m, block_resolution=BLOCK_RESOLUTION,
            block_count=block_count, device=o3d.core.Device("CPU:0"))

    def _in_tile(self, coords):
        if self.tile is None:
            return coords
        t, c = self.tile, coords.numpy()
        keep = (c[:, 0] >= t.bx0 - 1) & (c[:, 0] < t.bx1 + 1) & (c[:, 1] >= t.by0 - 1) & (c[:, 1] < t.by1 + 1)
        return self.o3d.core.Tensor(np.ascontiguousarray(c[keep]))

    def integrate(self, rgb: np.ndarray, range_m: np.ndarray, world_from_cam: np.ndarray) -> None:
        """A panorama: its six faces."""
        colour, z = cube_faces(rgb, range_m)
        self.integrate_faces(colour, z, world_from_cam)

    def integrate_faces(self, colours, z_depths, world_from_cam: np.ndarray, faces=range(6)) -> None:
        """Faces of ``cube_faces`` (arrays or memory maps), only those listed in ``faces``."""
        o3d, c = self.o3d, self.config
        size = z_depths.shape[-1]
        intr = o3d.core.Tensor([[size / 2, 0, size / 2], [0, size / 2, size / 2], [0, 0, 1]], o3d.core.float64)
        for k in faces:
            colour, z = np.ascontiguousarray(colours[k]), np.ascontiguousarray(z_depths[k])
            if not (z > 0).any():
                continue
            extr = o3d.core.Tensor(np.linalg.inv(world_from_cam @ cam_from_face(k)), o3d.core.float64)
            depth = o3d.t.geometry.Image(o3d.core.Tensor(z))
            color = o3d.t.geometry.Image(o3d.core.Tensor(colour.astype(np.float32) / 255.0))
            coords = self._in_tile(self.vbg.compute_unique_block_coordinates(
                depth, intr, extr, 1.0, c.tsdf_depth_max_m, c.tsdf_trunc_m / c.tsdf_voxel_m))
            if coords.shape[0] == 0:
                continue
            self.vbg.integrate(coords, depth, color, intr, intr, extr, 1.0, c.tsdf_depth_max_m,
                               c.tsdf_trunc_m / c.tsdf_voxel_m)
            self.n_faces += 1

    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices (V, 3) float32, triangles (T, 3) int64, colours (V, 3) float32); with a tile, only
        the triangles whose centroid lies in the tile (its margin dropped)."""
        empty = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.float32)
        if self.n_faces == 0:
            return empty
        m = self.vbg.extract_triangle_mesh(weight_threshold=self.config.tsdf_weight_threshold)
        v = m.vertex.positions.numpy() if "positions" in m.vertex else np.zeros((0, 3), np.float32)
        if len(v) == 0 or "indices" not in m.triangle:
            return empty
        f = m.triangle.indices.numpy().astype(np.int64)
        col = m.vertex.colors.numpy().astype(np.float32) if "colors" in m.vertex else np.zeros_like(v)
        if self.tile is not None:
            x0, x1, y0, y1 = self.tile.bounds_m(block_size_m(self.config))
            cen = v[f].mean(axis=1)
            f = f[(cen[:, 0] >= x0) & (cen[:, 0] < x1) & (cen[:, 1] >= y0) & (cen[:, 1] < y1)]
            used, f = np.unique(f, return_inverse=True)
            v, col, f = v[used], col[used], f.reshape(-1, 3)
        return v, f, col


def fuse_tile(args) -> str | None:
    """One tile job: fuse its scans, write its triangles to ``out_path`` (npz). Returns the path, or
    None when the tile holds no surface. Clouds and cube faces come from the recon cache."""
    scans, poses, cache_dir, tile, config, out_path = args
    from scanbot.recon.clouds import CloudStore

    store = CloudStore(Path(cache_dir), 1)
    block = block_size_m(config)
    x0, x1, y0, y1 = tile.bounds_m(block, margin_blocks=1)
    pad = config.tsdf_trunc_m + config.cloud_voxel_m  # a surface this close may still write into the tile

    def inside(w, d):
        return (w[:, 0] >= x0 - d) & (w[:, 0] < x1 + d) & (w[:, 1] >= y0 - d) & (w[:, 1] < y1 + d)

    work, in_tile = [], []
    for s, p in zip(scans, poses):  # one cloud at a time: which scans, and which of their faces, reach the tile
        pts = store.get(s["id"])["points"]
        w = transform_points(p, pts)
        near = inside(w, pad)
        if near.any():
            work.append((s, p, faces_seeing(pts[near])))
            in_tile.append(w[inside(w, 0.0)])
    if not work:
        return None
    fuser = Fuser(estimate_block_count(in_tile, config), config, tile)
    del in_tile
    for s, p, faces in work:
        fuser.integrate_faces(*store.get_faces(s["id"]), p, faces)
    v, f, col = fuser.mesh_arrays()
    if len(f) == 0:
        return None
    with formats.atomic_path(out_path) as tmp:
        np.savez(tmp, vertices=v, triangles=f, colors=col)
    return str(out_path)


def stitch(tile_paths: list[str | Path]):
    """Join tile meshes into one legacy TriangleMesh, merging the vertices tiles share (equal bit for bit)."""
    import open3d as o3d

    vs, fs, cs, offset = [], [], [], 0
    for p in tile_paths:
        with np.load(p) as z:
            vs.append(z["vertices"])
            fs.append(z["triangles"] + offset)
            cs.append(z["colors"])
            offset += len(z["vertices"])
    mesh = o3d.geometry.TriangleMesh()
    if not vs:
        return mesh
    v, f, c = np.concatenate(vs), np.concatenate(fs), np.concatenate(cs)
    v, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    mesh.vertices = o3d.utility.Vector3dVector(v.astype(np.float64))
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.clip(c[first], 0, 1).astype(np.float64))
    mesh.triangles = o3d.utility.Vector3iVector(inverse.reshape(-1)[f].astype(np.int32))
    mesh.compute_vertex_normals()
    return mesh
