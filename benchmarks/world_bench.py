"""Benchmark of scenes from Gazebo worlds and maps from scenes (issue: scenes from the worlds people have).

    .venv/bin/python benchmarks/world_bench.py [--case build|map|e2e|all] [--keep DIR]

build  a generated world of 100 distinct mesh models (DAE in centimetres, ~10 k triangles and a texture of
       its own each, ~1 M triangles in all; scanbot.synthetic_worlds.write_large_world) built into a scene:
       `scanbot scene W.world -o S.ply` as a user runs it (a fresh process: imports, build, PLY and texture
       writes), and the build alone in this process. Target: < 10 s.
map    a 50 m x 50 m furnished floor (scanbot.synthetic.office_floor extruded, plus the 100 models spread
       5 m apart, ~1 M triangles): `scanbot map S.ply -o M.yaml` at the default 5 cm (fresh process: reading
       the PLY, slicing, writing), run twice: the first run after an install or a change of the slicer also
       compiles its numba kernel (cached for every later run); then the slice alone in this process.
       Target: < 5 s.
e2e    the tests' mesh world (tests/data/mesh_world/flat.world: walls from a DAE in cm with its texture in
       the model's materials/textures, tables from an OBJ, a shelf DAE, the stock ground plane):
       `scanbot map` of the world, then `scanbot plan-and-scan MAP --world W --preset demo --workers 2`;
       prints the registration verdict, ATE, F-score on the surface the scans saw and the share of the
       whole scene reconstructed.

Every command runs at its defaults; the table names anything else. Figures depend on the machine: the
script prints its CPU count.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MESH_WORLD = ROOT / "tests" / "data" / "mesh_world" / "flat.world"
SCANBOT = [sys.executable, "-m", "scanbot.cli"]


def _run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode not in (0, 1, 3):
        raise SystemExit(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-2000:]}")
    print(res.stdout.strip().splitlines()[0] if res.stdout.strip() else "", file=sys.stderr)
    return wall


def case_build(tmp: Path) -> list[list[str]]:
    from scanbot.scene.sdf import scene_from_world
    from scanbot.synthetic_worlds import write_large_world

    world = write_large_world(tmp / "large", n_models=100, triangles_per_model=10_000)
    cli_s = _run(SCANBOT + ["scene", str(world), "-o", str(tmp / "large.ply")])
    t0 = time.perf_counter()
    scene = scene_from_world(world)
    build_s = time.perf_counter() - t0
    st = scene.stats
    size = f"{st['models']} models, {st['meshes']} mesh files, {len(scene.faces):,} triangles, {len(scene.textures)} textures"
    return [["build", "`scanbot scene` (fresh process, with writes)", size, f"{cli_s:.2f}", "< 10", _met(cli_s < 10)],
            ["build", "scene_from_world alone (warm process)", size, f"{build_s:.2f}", "< 10", _met(build_s < 10)]]


def case_map(tmp: Path) -> list[list[str]]:
    from scanbot.scene.scene import merge_scenes, save_scene, scene_from_map
    from scanbot.scene.load import load_scene
    from scanbot.scene.sdf import scene_from_world
    from scanbot.scene.slicer import map_from_scene
    from scanbot.plan.config import SliceConfig
    from scanbot.synthetic import office_floor
    from scanbot.synthetic_worlds import write_large_world

    walls = scene_from_map(office_floor(50.0, 50.0, resolution_m=0.05))
    world = write_large_world(tmp / "spread", n_models=100, triangles_per_model=10_000, spacing_m=5.0)
    scene = merge_scenes([walls, scene_from_world(world, ceiling=None)], source="50 m floor")
    path = save_scene(scene, tmp / "floor50.ply")
    lo, hi = scene.bounds()
    first_s = _run(SCANBOT + ["map", str(path), "-o", str(tmp / "floor50.yaml"), "--overwrite"])
    cli_s = _run(SCANBOT + ["map", str(path), "-o", str(tmp / "floor50.yaml"), "--overwrite"])
    back = load_scene(path, textures=False)
    map_from_scene(back, SliceConfig())
    t0 = time.perf_counter()
    grid = map_from_scene(back, SliceConfig())
    slice_s = time.perf_counter() - t0
    h, w = grid.shape
    size = f"{hi[0] - lo[0]:.0f} x {hi[1] - lo[1]:.0f} m, {len(scene.faces):,} triangles, {w} x {h} cells at 5 cm"
    return [["map", "`scanbot map`, first run after install (numba compiles and caches the kernel)", size,
             f"{first_s:.2f}", "", ""],
            ["map", "`scanbot map` (fresh process, PLY read + slice + write)", size, f"{cli_s:.2f}", "< 5", _met(cli_s < 5)],
            ["map", "map_from_scene alone (warm process)", size, f"{slice_s:.2f}", "< 5", _met(slice_s < 5)]]


def case_e2e(tmp: Path) -> list[list[str]]:
    run = tmp / "flat_run"
    map_yaml = tmp / "flat_map.yaml"
    map_s = _run(SCANBOT + ["map", str(MESH_WORLD), "-o", str(map_yaml)])
    pipe_s = _run(SCANBOT + ["plan-and-scan", str(map_yaml), "-o", str(run), "--world", str(MESH_WORLD),
                             "--preset", "demo", "--workers", "2", "-q"])
    rep = json.loads((run / "report" / "report.json").read_text())
    verdict = rep["registration"]["verdict"]
    seen, whole = rep["mesh_quality"], rep["mesh_quality_whole_truth"]
    text = (f"{verdict['n_connected']} of {verdict['n_scans']} connected, hop rule "
            f"{'holds' if verdict['hop_rule_holds'] else 'FAILS'}; ATE {100 * rep['poses']['ate_rmse_m']:.2f} cm; "
            f"F-score {seen['f_score']:.3f} on the surface the scans saw; "
            f"{100 * whole['reconstructed_share_of_truth']:.1f} % of the whole scene reconstructed; "
            f"coverage {100 * rep['plan']['coverage']:.2f} %")
    ok = verdict["all_connected"] and verdict["hop_rule_holds"]
    return [["e2e", "`scanbot map` of the world", "flat.world (8 m x 6 m, 5 models)", f"{map_s:.2f}", "", ""],
            ["e2e", "`scanbot plan-and-scan --preset demo --workers 2`", text, f"{pipe_s:.1f}", "verdict clean",
             _met(ok)]]


def _met(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", choices=("build", "map", "e2e", "all"), default="all")
    ap.add_argument("--keep", metavar="DIR", help="keep the generated worlds and runs in DIR")
    args = ap.parse_args()
    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="world_bench_"))
    tmp.mkdir(parents=True, exist_ok=True)
    cases = {"build": case_build, "map": case_map, "e2e": case_e2e}
    rows = []
    try:
        for name, fn in cases.items():
            if args.case in (name, "all"):
                rows += fn(tmp)
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}")
    print("| case | what | size / result | seconds | target | |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
