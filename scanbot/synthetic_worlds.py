"""Gazebo worlds of mesh models, generated: test data with the properties of the worlds people use.

Written by code that follows the formats' own documents (COLLADA 1.4.1, SDF 1.6-1.9, model.config,
Wavefront OBJ/MTL), independently of scanbot's readers, so that the readers are checked against
them and not against their own inverse:

- ``write_dae``: a COLLADA file with a stated ``<unit meter>`` and ``<up_axis>``, textured or coloured
  materials, nodes with ``<matrix>`` and ``<instance_node>`` reuse;
- ``write_mesh_world``: a small furnished two-room flat (``sb_flat``: walls in a centimetre, Y-up DAE whose
  texture lives in the model's ``materials/textures/``; tables from an OBJ with its MTL texture; a shelf
  DAE in metres with colours and reused boards; a ground plane from Gazebo's stock model) with the truth
  of where everything is;
- ``write_large_world``: a hundred distinct mesh models of ~10 k triangles each, for timing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from scanbot.scene.scene import procedural_texture


@dataclass
class Geometry:
    """Triangles in the file's own units and axes. uv (N, 2) or None; ``texture`` a file name or None;
    ``colour`` RGB in [0, 1] when untextured."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: str | None = None
    colour: tuple[float, float, float] = (0.7, 0.7, 0.7)


def _floats(a: np.ndarray) -> str:
    return " ".join(f"{v:.6g}" for v in np.asarray(a, float).ravel())


def write_dae(path: Path, geometries: list[Geometry], nodes: list[tuple[str, np.ndarray]] | None = None,
              unit_m: float = 1.0, up: str = "Z_UP", library_nodes: dict[str, list[tuple[str, np.ndarray]]] | None = None,
              instance_nodes: list[tuple[str, np.ndarray]] | None = None) -> Path:
    """A COLLADA 1.4.1 document. ``nodes``: (geometry name, 4x4 matrix in file units) per instance in the
    visual scene (default: each geometry once, identity); ``library_nodes``: named nodes of geometry
    instances; ``instance_nodes``: (library node name, matrix) instanced in the visual scene."""
    nodes = [(g.name, np.eye(4)) for g in geometries] if nodes is None else nodes
    images, effects, materials, geoms = [], [], [], []
    for g in geometries:
        if g.texture:
            images.append(f'<image id="{g.name}-img"><init_from>{g.texture}</init_from></image>')
            diffuse = f'<texture texture="{g.name}-sampler" texcoord="UVMap"/>'
            params = (f'<newparam sid="{g.name}-surface"><surface type="2D"><init_from>{g.name}-img</init_from>'
                      f'</surface></newparam><newparam sid="{g.name}-sampler"><sampler2D><source>{g.name}-surface'
                      f'</source></sampler2D></newparam>')
        else:
            diffuse = f'<color sid="diffuse">{_floats(list(g.colour) + [1.0])}</color>'
            params = ""
        effects.append(f'<effect id="{g.name}-effect"><profile_COMMON>{params}<technique sid="common"><lambert>'
                       f'<diffuse>{diffuse}</diffuse></lambert></technique></profile_COMMON></effect>')
        materials.append(f'<material id="{g.name}-material"><instance_effect url="#{g.name}-effect"/></material>')
        n = len(g.vertices)
        sources = (f'<source id="{g.name}-pos"><float_array id="{g.name}-pos-a" count="{3 * n}">'
                   f'{_floats(g.vertices)}</float_array><technique_common><accessor source="#{g.name}-pos-a" '
                   f'count="{n}" stride="3"><param name="X" type="float"/><param name="Y" type="float"/>'
                   f'<param name="Z" type="float"/></accessor></technique_common></source>')
        inputs = f'<input semantic="VERTEX" source="#{g.name}-vtx" offset="0"/>'
        if g.uv is not None:
            sources += (f'<source id="{g.name}-uv"><float_array id="{g.name}-uv-a" count="{2 * n}">'
                        f'{_floats(g.uv)}</float_array><technique_common><accessor source="#{g.name}-uv-a" '
                        f'count="{n}" stride="2"><param name="S" type="float"/><param name="T" type="float"/>'
                        f'</accessor></technique_common></source>')
            inputs += f'<input semantic="TEXCOORD" source="#{g.name}-uv" offset="1" set="0"/>'
            p = np.repeat(np.asarray(g.faces).ravel(), 2)
        else:
            p = np.asarray(g.faces).ravel()
        geoms.append(f'<geometry id="{g.name}-mesh" name="{g.name}"><mesh>{sources}<vertices id="{g.name}-vtx">'
                     f'<input semantic="POSITION" source="#{g.name}-pos"/></vertices>'
                     f'<triangles count="{len(g.faces)}" material="{g.name}-sym">{inputs}'
                     f'<p>{" ".join(map(str, p))}</p></triangles></mesh></geometry>')

    def instance(geom: str) -> str:
        return (f'<instance_geometry url="#{geom}-mesh"><bind_material><technique_common><instance_material '
                f'symbol="{geom}-sym" target="#{geom}-material"/></technique_common></bind_material>'
                f'</instance_geometry>')

    def matrix(m: np.ndarray) -> str:
        return f'<matrix>{_floats(np.asarray(m))}</matrix>'  # row-major, as COLLADA writes it

    lib = "".join(f'<node id="{name}">{"".join(f"<node>{matrix(m)}{instance(g)}</node>" for g, m in items)}</node>'
                  for name, items in (library_nodes or {}).items())
    scene = "".join(f'<node>{matrix(m)}{instance(g)}</node>' for g, m in nodes)
    scene += "".join(f'<node>{matrix(m)}<instance_node url="#{name}"/></node>' for name, m in (instance_nodes or []))
    unit_name = {1.0: "meter", 0.01: "centimeter", 0.0254: "inch"}.get(unit_m, "unit")
    doc = ('<?xml version="1.0" encoding="utf-8"?>\n'
           '<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
           f'<asset><unit name="{unit_name}" meter="{unit_m}"/><up_axis>{up}</up_axis></asset>'
           f'<library_images>{"".join(images)}</library_images><library_effects>{"".join(effects)}'
           f'</library_effects><library_materials>{"".join(materials)}</library_materials>'
           f'<library_geometries>{"".join(geoms)}</library_geometries>'
           + (f'<library_nodes>{lib}</library_nodes>' if lib else '')
           + f'<library_visual_scenes><visual_scene id="scene">{scene}</visual_scene></library_visual_scenes>'
           '<scene><instance_visual_scene url="#scene"/></scene></COLLADA>\n')
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(doc)
    return path


def box_mesh(lo, hi, per_side: int = 1, uv_per_unit: float = 1.0):
    """The six faces of an axis-aligned box lo..hi, each a per_side x per_side grid of quads (two
    triangles each), outward-facing, with planar UVs (``uv_per_unit`` repeats per unit length)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    verts, uvs, faces = [], [], []
    t = np.linspace(0, 1, per_side + 1)
    for axis in range(3):
        a, b = (axis + 1) % 3, (axis + 2) % 3
        for side in (0, 1):
            gu, gv = np.meshgrid(t, t, indexing="ij")
            p = np.zeros(gu.shape + (3,))
            p[..., axis] = hi[axis] if side else lo[axis]
            p[..., a] = lo[a] + gu * (hi[a] - lo[a])
            p[..., b] = lo[b] + gv * (hi[b] - lo[b])
            base = sum(len(v) for v in verts)
            verts.append(p.reshape(-1, 3))
            uvs.append(np.stack([p[..., a], p[..., b]], -1).reshape(-1, 2) * uv_per_unit)
            k = per_side + 1
            for i in range(per_side):
                for j in range(per_side):
                    q = [base + i * k + j, base + (i + 1) * k + j, base + (i + 1) * k + j + 1, base + i * k + j + 1]
                    tri = [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
                    faces += tri if side else [f[::-1] for f in tri]
    return np.concatenate(verts), np.array(faces, dtype=np.int64), np.concatenate(uvs)


def _texture_png(path: Path, seed: int, kind: str = "wall", size: int = 256, metres: float = 1.0) -> None:
    """A procedural texture ``size`` px square that spans ``metres`` on the surface."""
    path.parent.mkdir(parents=True, exist_ok=True)
    image = procedural_texture(size, size, size / metres, np.random.default_rng(seed), kind, False)
    Image.fromarray(image).save(path)


def _model_files(folder: Path, name: str, sdf_body: str, versions=("1.6",)) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    sdfs = "".join(f'<sdf version="{v}">model-{v.replace(".", "_")}.sdf</sdf>' for v in versions)
    (folder / "model.config").write_text(f'<?xml version="1.0"?><model><name>{name}</name>{sdfs}</model>\n')
    for v in versions:
        (folder / f"model-{v.replace('.', '_')}.sdf").write_text(
            f'<?xml version="1.0"?><sdf version="{v}"><model name="{name}"><static>true</static>{sdf_body}</model></sdf>\n')


FLAT_WALLS_M = [  # (x0, y0, x1, y1) footprints of the flat's walls, 2.5 m tall, metres
    (0.0, 0.0, 8.0, 0.15), (0.0, 5.85, 8.0, 6.0), (0.0, 0.0, 0.15, 6.0), (7.85, 0.0, 8.0, 6.0),
    (4.0, 0.0, 4.15, 2.2), (4.0, 3.2, 4.15, 6.0),  # the partition, a 1 m door at y 2.2..3.2
]
FLAT_TABLES = [((2.0, 4.5, 0.0), 0.0, 1.0), ((6.0, 1.5, 0.0), 0.5, 1.2)]
"""(position, yaw, scale) of the two included tables."""
FLAT_SHELF_XY = (6.5, 5.2)


def write_mesh_world(folder: Path, seed: int = 0) -> Path:
    """A two-room flat 8 m x 6 m (see the module's docstring). Returns the .world file; its models are
    in ``folder/models`` (the world finds them through its ``models/`` folder)."""
    folder = Path(folder)
    models = folder / "models"
    # walls: one DAE in centimetres, Y up, texture in the model's materials/textures (Gazebo's lookup)
    geoms = []
    for k, (x0, y0, x1, y1) in enumerate(FLAT_WALLS_M):
        # Z-up metres -> Y-up centimetres: (x, y, z) -> (x, z, -y) * 100
        v, f, uv = box_mesh((x0, y0, 0.0), (x1, y1, 2.5), per_side=2, uv_per_unit=0.5)
        v_file = np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1) * 100.0
        geoms.append(Geometry(f"wall{k}", v_file, f, uv, texture="flat_wallpaper.png"))
    write_dae(models / "sb_flat" / "meshes" / "flat.dae", geoms, unit_m=0.01, up="Y_UP")
    _texture_png(models / "sb_flat" / "materials" / "textures" / "flat_wallpaper.png", seed, size=512, metres=2.0)
    _model_files(models / "sb_flat", "sb_flat",
                 '<link name="walls"><visual name="v"><geometry><mesh><uri>model://sb_flat/meshes/flat.dae</uri>'
                 '</mesh></geometry></visual></link>', versions=("1.5", "1.6"))
    # the lower version's file names a mesh that does not exist: picking it would lose the walls
    (models / "sb_flat" / "model-1_5.sdf").write_text(
        '<?xml version="1.0"?><sdf version="1.5"><model name="sb_flat"><link name="walls"><visual name="v">'
        '<geometry><mesh><uri>model://sb_flat/meshes/old.dae</uri></mesh></geometry></visual></link></model></sdf>\n')
    # table: an OBJ 1 m x 0.6 m x 0.75 m with its MTL texture beside it
    tdir = models / "sb_table" / "meshes"
    tdir.mkdir(parents=True, exist_ok=True)
    parts = [box_mesh((-0.5, -0.3, 0.7), (0.5, 0.3, 0.75))]
    parts += [box_mesh((sx * 0.45 - 0.03, sy * 0.25 - 0.03, 0.0), (sx * 0.45 + 0.03, sy * 0.25 + 0.03, 0.7))
              for sx in (-1, 1) for sy in (-1, 1)]
    lines, base = ["mtllib table.mtl", "usemtl wood"], 0
    for v, f, uv in parts:
        lines += [f"v {a:.4f} {b:.4f} {c:.4f}" for a, b, c in v] + [f"vt {a:.4f} {b:.4f}" for a, b in uv * 2]
        lines += [f"f {a + base + 1}/{a + base + 1} {b + base + 1}/{b + base + 1} {c + base + 1}/{c + base + 1}"
                  for a, b, c in f]
        base += len(v)
    (tdir / "table.obj").write_text("\n".join(lines) + "\n")
    (tdir / "table.mtl").write_text("newmtl wood\nKd 0.6 0.4 0.2\nmap_Kd table_wood.png\n")
    _texture_png(tdir / "table_wood.png", seed + 1, "floor")
    _model_files(models / "sb_table", "sb_table", '<link name="top"><visual name="v"><geometry><mesh>'
                 '<uri>model://sb_table/meshes/table.obj</uri></mesh></geometry></visual></link>')
    # shelf: a DAE in metres, Z up, coloured; five boards reused through one library node
    frame = Geometry("frame", *box_mesh((0.0, 0.0, 0.0), (1.2, 0.05, 1.8))[:2], colour=(0.2, 0.3, 0.6))
    board = Geometry("board", *box_mesh((0.0, 0.0, 0.0), (1.2, 0.35, 0.03))[:2], colour=(0.8, 0.7, 0.3))
    shelf_nodes = []
    for k in range(5):
        m = np.eye(4)
        m[2, 3] = 0.1 + 0.4 * k
        shelf_nodes.append(("board", m))
    write_dae(models / "sb_shelf" / "meshes" / "shelf.dae", [frame, board], nodes=[("frame", np.eye(4))],
              library_nodes={"boards": shelf_nodes}, instance_nodes=[("boards", np.eye(4))])
    _model_files(models / "sb_shelf", "sb_shelf", '<link name="body"><visual name="v"><geometry><mesh>'
                 '<uri>model://sb_shelf/meshes/shelf.dae</uri></mesh></geometry></visual></link>',
                 versions=("1.9",))
    incs = ['<include><uri>model://ground_plane</uri></include>', '<include><uri>model://sb_flat</uri></include>']
    for k, ((x, y, z), yaw, scale) in enumerate(FLAT_TABLES):
        incs.append(f'<model name="table_{k}"><pose>{x} {y} {z} 0 0 {yaw}</pose><link name="l"><visual name="v">'
                    f'<geometry><mesh><uri>model://sb_table/meshes/table.obj</uri><scale>{scale} {scale} {scale}'
                    f'</scale></mesh></geometry></visual></link></model>')
    incs.append(f'<include><name>shelf</name><uri>model://sb_shelf</uri><pose>{FLAT_SHELF_XY[0] - 0.6} '
                f'{FLAT_SHELF_XY[1]} 0 0 0 0</pose></include>')
    world = folder / "flat.world"
    world.write_text('<?xml version="1.0"?><sdf version="1.6"><world name="flat">'
                     '<include><uri>model://sun</uri></include>' + "".join(incs) + '</world></sdf>\n')
    return world


def write_large_world(folder: Path, n_models: int = 100, triangles_per_model: int = 10_000, seed: int = 0,
                      spacing_m: float = 2.5) -> Path:
    """``n_models`` distinct DAE models (textured boxes subdivided to ~``triangles_per_model`` triangles, in
    centimetres, each with its own texture) on a grid ``spacing_m`` apart, each included once, plus a ground
    plane. Returns the .world file."""
    folder = Path(folder)
    per_side = max(1, int(round(np.sqrt(triangles_per_model / 12))))
    side = int(np.ceil(np.sqrt(n_models)))
    incs = ['<include><uri>model://ground_plane</uri></include>']
    for k in range(n_models):
        name = f"sb_thing_{k:03d}"
        mdir = folder / "models" / name
        v, f, uv = box_mesh((0, 0, 0), (1.0 + 0.01 * k, 0.8, 1.2), per_side=per_side)
        write_dae(mdir / "meshes" / "thing.dae", [Geometry("thing", v * 100, f, uv, texture=f"thing_{k}.png")],
                  unit_m=0.01)
        _texture_png(mdir / "materials" / "textures" / f"thing_{k}.png", seed + k, size=128)
        _model_files(mdir, name, f'<link name="l"><visual name="v"><geometry><mesh><uri>model://{name}/meshes/'
                     'thing.dae</uri></mesh></geometry></visual></link>')
        incs.append(f'<include><uri>model://{name}</uri><pose>{spacing_m * (k % side)} {spacing_m * (k // side)} 0 0 0 '
                    f'{0.1 * k}</pose></include>')
    world = folder / "large.world"
    world.write_text('<?xml version="1.0"?><sdf version="1.6"><world name="large">' + "".join(incs)
                     + '</world></sdf>\n')
    return world


if __name__ == "__main__":  # python -m scanbot.synthetic_worlds FOLDER: write the flat world there
    import sys

    print(write_mesh_world(Path(sys.argv[1])))
