"""TSDF fusion of equirectangular RGB-D scans into an Open3D VoxelBlockGrid (tensor API).

Each panorama is resampled into its six 90-degree cube faces (pinhole, f = c = F/2, as the tensor
kernels put pixel i on [i, i + 1)); a face's depth is z-depth, so the range is multiplied by the
cosine to the face axis. The block count is estimated up front from the registered clouds.
"""

from __future__ import annotations

import numpy as np

from scanbot.geometry import ray_to_pixel
from scanbot.recon.config import ReconConfig

# (forward, right, down) of each face in the camera frame (x forward, y left, z up)
FACES = [((1, 0, 0), (0, -1, 0), (0, 0, -1)), ((-1, 0, 0), (0, 1, 0), (0, 0, -1)),
         ((0, 1, 0), (1, 0, 0), (0, 0, -1)), ((0, -1, 0), (-1, 0, 0), (0, 0, -1)),
         ((0, 0, 1), (0, -1, 0), (1, 0, 0)), ((0, 0, -1), (0, -1, 0), (-1, 0, 0))]


def cam_from_face(k: int) -> np.ndarray:
    """4x4 rotation: face camera (OpenCV: x right, y down, z forward) -> scanbot camera."""
    fwd, right, down = (np.asarray(v, float) for v in FACES[k])
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2] = right, down, fwd
    return t


_LOOKUP: dict[tuple[int, int, int], list] = {}


def _face_lookup(w: int, h: int, size: int) -> list:
    """Per face: flat panorama pixel index of every face pixel, and 1 / |ray| (range -> z-depth)."""
    key = (w, h, size)
    if key not in _LOOKUP:
        u = (np.arange(size) + 0.5 - size / 2) / (size / 2)
        uu, vv = np.meshgrid(u, u)
        faces = []
        for k in range(6):
            d = np.stack([uu, vv, np.ones_like(uu)], axis=-1) @ cam_from_face(k)[:3, :3].T
            i, j = ray_to_pixel(d, w, h)
            flat = np.clip(np.rint(i).astype(np.int64), 0, h - 1) * w + np.mod(np.rint(j).astype(np.int64), w)
            faces.append((flat, (1.0 / np.linalg.norm(d, axis=-1)).astype(np.float32)))
        _LOOKUP[key] = faces
    return _LOOKUP[key]


def face_images(rgb: np.ndarray, range_m: np.ndarray, size: int):
    """Yield (k, colour (F, F, 3) uint8, z-depth (F, F) float32) for the six faces, nearest-pixel sampling."""
    h, w = range_m.shape
    flat_rgb, flat_rng = rgb.reshape(-1, 3), range_m.ravel()
    for k, (flat, inv_norm) in enumerate(_face_lookup(w, h, size)):
        rng = flat_rng[flat]
        yield k, np.ascontiguousarray(flat_rgb[flat]), (rng * inv_norm).astype(np.float32)


def estimate_block_count(points_in_world, config: ReconConfig) -> int:
    """Blocks the fused surfaces will touch: those of the registered points and their neighbours.
    ``points_in_world`` is any iterable of (N, 3) arrays, consumed one at a time."""
    block = 16 * config.tsdf_voxel_m
    offsets = np.stack(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij"), -1).reshape(-1, 3)
    keys = np.zeros(0, dtype=np.int64)
    for pts in points_in_world:
        b = np.unique(np.floor(pts / block).astype(np.int64), axis=0)
        c = (b[:, None, :] + offsets[None, :, :]).reshape(-1, 3) + (1 << 20)
        keys = np.union1d(keys, (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2])
    return int(len(keys) * 1.3) + 64


class Fuser:
    def __init__(self, block_count: int, config: ReconConfig):
        import open3d as o3d

        self.o3d = o3d
        self.config = config
        self.vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3d.core.float32,) * 3,
            attr_channels=((1), (1), (3)), voxel_size=config.tsdf_voxel_m, block_resolution=16,
            block_count=block_count, device=o3d.core.Device("CPU:0"))

    def integrate(self, rgb: np.ndarray, range_m: np.ndarray, world_from_cam: np.ndarray) -> None:
        o3d, c = self.o3d, self.config
        size = max(16, range_m.shape[1] // 4)
        intr = o3d.core.Tensor([[size / 2, 0, size / 2], [0, size / 2, size / 2], [0, 0, 1]], o3d.core.float64)
        for k, colour, z in face_images(rgb, range_m, size):
            if not (z > 0).any():
                continue
            extr = o3d.core.Tensor(np.linalg.inv(world_from_cam @ cam_from_face(k)), o3d.core.float64)
            depth = o3d.t.geometry.Image(o3d.core.Tensor(z))
            color = o3d.t.geometry.Image(o3d.core.Tensor(colour.astype(np.float32) / 255.0))
            coords = self.vbg.compute_unique_block_coordinates(depth, intr, extr, 1.0, c.tsdf_depth_max_m,
                                                              c.tsdf_trunc_m / c.tsdf_voxel_m)
            self.vbg.integrate(coords, depth, color, intr, intr, extr, 1.0, c.tsdf_depth_max_m,
                               c.tsdf_trunc_m / c.tsdf_voxel_m)

    def mesh(self):
        """Legacy coloured TriangleMesh."""
        m = self.vbg.extract_triangle_mesh(weight_threshold=self.config.tsdf_weight_threshold)
        return m.to_legacy()
