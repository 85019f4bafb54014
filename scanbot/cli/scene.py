"""``scanbot scene`` and ``scanbot map``: scenes from maps, worlds and meshes; maps from scenes."""

from __future__ import annotations

import time
from pathlib import Path

from scanbot.cli.common import _ceiling, _add_model_path
from scanbot.errors import ScanbotError


def cmd_scene(args) -> int:
    from scanbot.scene.meshes import scene_from_mesh
    from scanbot.scene.scene import save_scene, scene_from_map
    from scanbot.scene.sdf import scene_from_world
    from scanbot.gridmap import load_map

    src, out = Path(args.source), Path(args.output)
    if out.exists() and not args.overwrite:
        raise ScanbotError(f"{out} already exists; choose another -o or pass --overwrite")
    if out.suffix.lower() != ".ply":
        raise ScanbotError(f"the scene file must end in .ply, got {out.name}")
    if out.resolve() == src.resolve():
        raise ScanbotError(f"the scene file {out} is the source itself; choose another -o")
    suffix = src.suffix.lower()
    t0 = time.perf_counter()
    if suffix in (".yaml", ".yml"):
        scene = scene_from_map(load_map(src, image=args.image), args.wall_height, args.plain, args.seed)
    elif suffix in (".world", ".sdf"):
        scene = scene_from_world(src, args.plain, args.seed, model_path=tuple(args.model_path or ()),
                                 ceiling=args.ceiling)
    else:
        scene = scene_from_mesh(src, up=args.up, scale=args.scale)
    built_s = time.perf_counter() - t0
    save_scene(scene, out)
    lo, hi = scene.bounds()
    size = hi - lo
    print(f"scanbot scene: {len(scene.faces):,} triangles, {scene.surface_area_m2():.1f} m2, "
          f"extent {size[0]:.2f} x {size[1]:.2f} x {size[2]:.2f} m (x {lo[0]:.2f}..{hi[0]:.2f}, "
          f"y {lo[1]:.2f}..{hi[1]:.2f}, z {lo[2]:.2f}..{hi[2]:.2f}), built in {built_s:.1f} s -> {out}")
    st = scene.stats
    if "models" in st:
        print(f"  {st['models']} models, {st['mesh_visuals']} mesh visuals of {st['meshes']} mesh files, "
              f"{st['primitives']} primitives, {st['planes']} planes"
              + (f"; skipped {len(st['skipped'])}: " + "; ".join(st["skipped"]) if st["skipped"] else "")
              + (f"; geometry it cannot draw: {', '.join(st['skipped_kinds'])}" if st["skipped_kinds"] else ""))
    if max(size) > 500:
        print(f"  the scene is {max(size):.0f} m across: if that is not its real size, its unit is wrong "
              "(pass --scale METRES_PER_UNIT)")
    return 0


def cmd_map(args) -> int:
    from scanbot import formats
    from scanbot.scene.load import load_scene
    from scanbot.scene.slicer import compare_maps, comparison_png, map_from_scene
    from scanbot.gridmap import load_map, save_map
    from scanbot.options import given as given_options
    from scanbot.options import updated
    from scanbot.scene.config import SliceConfig

    out = Path(args.output)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise ScanbotError(f"the map file must end in .yaml, got {out.name}")
    extra = [out.with_suffix(".pgm")]
    if args.compare:
        extra += [out.with_name(out.stem + "_compare.json"), out.with_name(out.stem + "_compare.png")]
    for f in [out] + extra:
        if f.exists() and not args.overwrite:
            raise ScanbotError(f"{f} already exists; choose another -o or pass --overwrite")
    given = load_map(args.compare) if args.compare else None
    if given is not None and Path(args.compare).resolve() == out.resolve():
        raise ScanbotError("-o names the map given to --compare; choose another -o")
    config = updated(SliceConfig(), given_options(args, SliceConfig))
    if given is not None:  # sliced on the compared map's grid
        config = updated(config, {"resolution_m": given.resolution_m})
    t0 = time.perf_counter()
    scene = load_scene(args.scene, model_path=tuple(args.model_path or ()), textures=False)
    t1 = time.perf_counter()
    grid = map_from_scene(scene, config, like=given)
    t2 = time.perf_counter()
    save_map(grid, out)
    cell = grid.resolution_m ** 2
    h, w = grid.shape
    print(f"scanbot map: {w} x {h} cells at {grid.resolution_m:g} m ({w * grid.resolution_m:.1f} x "
          f"{h * grid.resolution_m:.1f} m), free {grid.free.sum() * cell:.1f} m2, occupied "
          f"{grid.occupied.sum() * cell:.1f} m2, unknown {grid.unknown.sum() * cell:.1f} m2; slice "
          f"{config.floor_z_m + config.floor_clearance_m:g}..{config.floor_z_m + config.robot_height_m:g} m; "
          f"scene read in {t1 - t0:.1f} s, sliced in {t2 - t1:.1f} s -> {out}")
    if given is None:
        return 0
    cmp = compare_maps(given, grid, tolerance_m=args.tolerance)
    formats.write_json(extra[1], cmp.to_json())
    comparison_png(given, cmp, extra[2])
    print(f"compared with {args.compare} (tolerance {args.tolerance:g} m):")
    for kind, meaning in cmp.to_json()["meaning"].items():
        print(f"  {cmp.areas_m2[kind]:8.2f} m2  {meaning}")
    for b in cmp.blobs[:10]:
        print(f"    {b.kind:18s} {b.area_m2:6.2f} m2 at ({b.centre_xy_m[0]:.2f}, {b.centre_xy_m[1]:.2f})")
    print(f"  -> {extra[1]}, {extra[2]}")
    return 0


def _parser_scene(sub) -> None:
    sc = sub.add_parser("scene", help="build a textured scene mesh from a map, a Gazebo world or a mesh",
                        description="Build the 3D scene that capture renders and report compares with: from a ROS "
                                    "map (walls extruded from occupied cells, floor and ceiling), a Gazebo / "
                                    "Ignition SDF world (its models and includes, every visual: meshes, boxes, "
                                    "cylinders, spheres, planes, where Gazebo puts them), or a mesh file "
                                    "(DAE with its units and up axis, OBJ, GLB, PLY, STL; textures or colours "
                                    "kept). Prints the extent, so a wrong unit shows.")
    sc.add_argument("source", metavar="MAP.yaml|W.world|MESH", help="what to build the scene from")
    sc.add_argument("-o", "--output", required=True, metavar="SCENE.ply", help="scene file to write")
    from scanbot.scene.config import WALL_HEIGHT_M
    sc.add_argument("--wall-height", type=float, default=WALL_HEIGHT_M, metavar="M",
                    help=f"map walls' height (default {WALL_HEIGHT_M:g})")
    sc.add_argument("--plain", action="store_true", help="flat colours: blank walls, as registration hates them")
    sc.add_argument("--seed", type=int, default=0, help="seed of the procedural textures")
    sc.add_argument("--image", metavar="IMG", help="map image to use instead of the YAML's image:")
    sc.add_argument("--up", choices=("x", "y", "z"), default=None,
                    help="a mesh file's up axis (default: the file's <up_axis> for DAE, y for GLB/GLTF, else z)")
    sc.add_argument("--scale", type=float, default=None, metavar="M",
                    help="metres per unit of a mesh file (default: the DAE's <unit meter>, else 1)")
    _add_model_path(sc)
    sc.add_argument("--ceiling", type=_ceiling, default="auto", metavar="auto|none|M",
                    help="a world's ceiling: at the top of its geometry (auto, default), none, or at M metres")
    sc.add_argument("--overwrite", action="store_true", help="replace the scene file")
    sc.set_defaults(func=cmd_scene)


def _parser_map(sub) -> None:
    mp = sub.add_parser("map", help="slice a scene into a ROS map (and compare a robot's map with it)",
                        description="Slice a scene (scene PLY, mesh file or Gazebo world) between the floor "
                                    "clearance and the robot's height into a ROS map_server map: occupied where "
                                    "surface lies in that band, free over floor, unknown elsewhere. With --compare "
                                    "MAP.yaml the scene is sliced on that map's grid and the places where they "
                                    "disagree are reported (furniture the map does not show, doors it closed).")
    mp.add_argument("scene", metavar="SCENE", help="scene PLY, mesh file or Gazebo .world/.sdf")
    mp.add_argument("-o", "--output", required=True, metavar="MAP.yaml",
                    help="map to write (YAML + PGM beside it; with --compare also MAP_compare.json and .png)")
    from scanbot.options import add_options
    from scanbot.scene.config import SliceConfig
    add_options(mp, SliceConfig, "slicing: the robot's floor band (docs/formats.md, 'Maps from scenes')")
    mp.add_argument("--compare", metavar="MAP.yaml", help="a robot's map to compare with the scene")
    mp.add_argument("--tolerance", type=float, default=0.1, metavar="M",
                    help="disagreements within this distance of agreement are ignored (default 0.1 m)")
    _add_model_path(mp)
    mp.add_argument("--overwrite", action="store_true", help="replace the map files")
    mp.set_defaults(func=cmd_map)


PARSERS = {"scene": _parser_scene, "map": _parser_map}
"""Each command's parser, by name (the order of ``scanbot --help`` is cli/__init__.py's)."""
