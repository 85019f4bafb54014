"""Benchmark of `scanbot plan`: the paper's six Explore-Bench maps, real-robot-style maps, a large floor.

    .venv/bin/python benchmarks/plan_bench.py [--maps DIR] [--no-large] [--no-real] [--no-thorough]
        [--no-tradeoff] [--no-lidar] [--no-real-maps] [--seeds N] [--figures DIR]

Every map runs in a fresh child process that first warms up on a small floor of rooms (numba loads its
compiled kernels, and the libraries a plan imports when it first needs them, OR-tools for the tour, are
imported), so "plan s" is the planner's own time and "peak MB" the child's peak resident memory. All
runs use the defaults a user gets (`PlanConfig()`: cleaning on, minimum gain 0.25 m2).

1. The paper's six maps. Targets: coverage >= 99 %, no hop violations, viewpoints <= the paper's,
   planning < 1 s (aim 0.5 s; the median of three runs, which must make the same plan); the gap to the lower bound is printed, and each map is planned once more
   with `--certificate hop` for the hop rule's certificate (target: gap <= 40 %, issue 30). Aim (issue 14): 55 / 46 / 31 /
   54 / 67 / 75 viewpoints. Then the same maps with `--effort thorough` (its defaults: 250 moves, at most
   60 s of them), against the default plan (skip with --no-thorough).
2. Real-style maps: clean floors (the paper's maps, generated office floors at 0.03-0.1 m) and the same
   floors through `scanbot.synthetic.robot_noise` (speckle, spray fans through doors and glass, ragged
   walls, speckled furniture; the model is documented there), one as a raw probability image
   (`synthetic.save_probability_map`, walls mostly mid-grey). Each noisy map is also planned as the
   planner did before cleaning existed (`--no-clean --min-gain 0`, labelled "uncleaned"), for the raw
   coverage it reached (printed beside; issue 29 withdrew its target, which counted spray fans as floor).
   Targets: scans per m2 of cleaned target within 30 % of the clean floor's, cleaned coverage >= 99 %, a
   1,000 m2 floor at 0.1 m in < 20 s (aim 5 s). 2b: the noisy paper floors again with other glimpse shares
   (`--clean-glimpse` 0.75 and 1, the step off): what cleaning's step 2 trades, raw coverage against
   scans and cleaned coverage (informative; the targets are judged on the defaults; skip with
   --no-tradeoff).
3. A 50 m x 30 m floor at 0.05 m (600,000 cells): plan < 60 s and < 4 GB. Then a 100 m x 80 m floor at
   0.05 m (3.2 million cells, about 1,800 scans): < 90 s (issue 30).
2c. Lidar-simulated floors (issue 29): generated office floors and two of the paper's Gazebo worlds sliced by
   `scanbot map` (the truth) mapped by the simulated 2D lidar
   of `scanbot.lidar`, as trinary and as raw probability images, planned at the defaults and judged on the
   truth: true coverage >= 98.5 %, scans <= 1.15 x the clean floor's plan, 0 hop violations and 0
   collisions in the truth (skip with --no-lidar).
4. Every real SLAM map of ../shared/data/real_maps at the defaults: what cleaning took, viewpoints on
   obstacles of the map as given (must be 0), legs past specks, < 10 s per 1,000 m2 (skip with
   --no-real-maps). `--figures DIR` writes the plan.png of every real map and lidar-simulated floor.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_MAPS = HERE.parent.parent / "shared" / "data" / "explore_bench" / "maps"
REAL_MAPS = HERE.parent.parent / "shared" / "data" / "real_maps"

# The paper's own figures (Scanning Bot, IROS 2025, Tables I-II; maps/paper/README.md):
# coverage %, viewpoints, planning time s on a 16-core Ryzen 9.
PAPER = {
    "corner": (99.0, 58, 7.82),
    "corridor": (99.4, 70, 7.57),
    "loop": (99.6, 36, 5.62),
    "loop_with_corridor": (99.9, 70, 8.60),
    "room": (99.6, 127, 65.68),
    "room_with_corner": (98.9, 89, 10.37),
}
AIM = {"corner": 55, "corridor": 46, "loop": 31, "loop_with_corridor": 54, "room": 67, "room_with_corner": 75}


def make_grid(spec: dict):
    """The map of a spec: a ROS YAML, a generated office floor, either through the noise model, or its
    raw probability picture read back by the map loader."""
    from scanbot.gridmap import load_map
    from scanbot.synthetic import office_floor, resample, robot_noise, save_probability_map

    base = spec["base"]
    if base["kind"] == "yaml":
        grid = load_map(base["yaml"], image=base.get("image"))
    else:
        grid = office_floor(base["width"], base["height"], base["res"], seed=base.get("seed", 0))
    if spec.get("res") and abs(spec["res"] - grid.resolution_m) > 1e-9:
        grid = resample(grid, spec["res"])
    if spec.get("noise") is not None:
        grid = robot_noise(grid, seed=spec["noise"])
    if spec.get("probability"):
        with tempfile.TemporaryDirectory() as tmp:
            grid = load_map(save_probability_map(grid, Path(tmp) / "map.yaml", seed=spec["noise"] or 0))
    return grid


def lidar_child(spec: dict) -> dict:
    """A generated floor (the truth) planned clean, then mapped by the simulated lidar (scanbot.lidar) and
    planned on the robot's map; that plan judged on the truth. Returns both plans' figures."""
    import time

    from scanbot.lidar import LidarModel, lidar_map
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.metrics import judge_on_truth
    from scanbot.plan.planner import plan
    from scanbot.synthetic import office_floor

    plan(office_floor(8.0, 6.0, resolution_m=0.1, seed=0), PlanConfig())  # warm-up, as child()
    base = spec["base"]
    if base.get("world"):  # a Gazebo world sliced by `scanbot map` (its default slice, 5 cm)
        from scanbot.scene.load import load_scene
        from scanbot.scene.slicer import map_from_scene
        truth = map_from_scene(load_scene(base["world"]))
    else:
        truth = office_floor(base["width"], base["height"], base["res"], seed=base["seed"])
    cfg = PlanConfig()
    clean = plan(truth, cfg)
    t0 = time.perf_counter()
    run = lidar_map(truth, seed=base["seed"], model=LidarModel(image=spec["image"]))
    t_map = time.perf_counter() - t0
    p = plan(run.grid, cfg)
    world = run.world
    camera = judge_on_truth(world.truth, cfg, p.xy_m, p.legs, sight=world.camera_truth)
    desks = judge_on_truth(world.truth, cfg, p.xy_m, p.legs)
    clean_true = judge_on_truth(world.truth, cfg, clean.xy_m, clean.legs, sight=world.camera_truth)
    if spec.get("figure"):
        from scanbot.plan.figure import save_plan_figure
        save_plan_figure(run.grid, p, spec["figure"])
    a = truth.resolution_m ** 2
    return {"clean_n": len(clean.viewpoints), "clean_true_coverage": clean_true["true_coverage"],
            "n": len(p.viewpoints), "coverage": p.metrics["coverage"], "time": p.metrics["planning_time_s"],
            "map_s": t_map, "area": p.region["target_area_m2"], "true_area": camera["true_target_m2"],
            "dropped_m2": p.cleaning.dropped.sum() * a, "legs_past": len(p.metrics["legs_past_obstacles"]),
            **camera, "hops_with_desks": desks["true_hop_violations"]}


def on_input_obstacles(grid, p) -> int:
    """Viewpoints of plan ``p`` whose cell centre lies within the robot radius of an obstacle cell centre
    of ``grid``, the map as given (measured here, not by the planner)."""
    from scipy import ndimage

    if not grid.occupied.any():
        return 0
    d = ndimage.distance_transform_edt(~grid.occupied) * grid.resolution_m
    ix, iy = grid.world_to_cell(p.xy_m[:, 0], p.xy_m[:, 1])
    return int((d[iy, ix] < p.config.robot_radius_m - 1e-9).sum())


def child(spec: dict) -> dict:
    """Plan one map (in this process) and return its figures."""
    import time

    from scanbot.plan.config import PlanConfig
    from scanbot.plan.planner import plan
    from scanbot.synthetic import office_floor

    # warm-up: load the compiled kernels and the libraries a plan imports when it first needs them (a
    # floor of rooms: tour, detours and relays; a box room needs no tour and left OR-tools' import, 0.2-0.3
    # s, to the first map's time)
    plan(office_floor(8.0, 6.0, resolution_m=0.1, seed=0), PlanConfig())
    grid = make_grid(spec)
    cfg = PlanConfig(**spec.get("config", {}))
    t0 = time.perf_counter()
    p = plan(grid, cfg)
    wall = time.perf_counter() - t0
    m = p.metrics
    if spec.get("figure"):
        from scanbot.plan.figure import save_plan_figure
        save_plan_figure(grid, p, spec["figure"])
    return {"cells": int(grid.occupancy.size), "res": grid.resolution_m, "coverage": m["coverage"],
            "coverage_raw": m["coverage_raw"], "n": m["n_viewpoints"], "steiner": m["n_steiner"],
            "hops": m["hop_violations"], "length": m["path_length_m"], "time": m["planning_time_s"],
            "wall": wall, "area": p.region["target_area_m2"], "bound": m["lower_bound"], "gap": m["gap"],
            "bound_how": m.get("lower_bound_how"), "bound_s": p.stats.get("bound_time_s", 0.0),
            "unseeable_m2": m.get("unseen_unseeable_cells", 0) * grid.resolution_m ** 2,
            "below_gain_m2": m.get("unseen_below_gain_cells", 0) * grid.resolution_m ** 2,
            "cleaned_m2": (p.cleaning.cleaned_cells * grid.resolution_m ** 2) if p.cleaning else 0.0,
            "stride": p.stats["lattice_stride"], "moves": p.stats.get("moves", 0),
            "dropped_share": p.cleaning.dropped_share if p.cleaning else 0.0,
            "glimpsed_share": p.cleaning.glimpsed_share if p.cleaning else 0.0,
            "fans_m2": (p.cleaning.fans.sum() * grid.resolution_m ** 2) if p.cleaning else 0.0,
            "vp_near": on_input_obstacles(grid, p), "legs_past": len(m["legs_past_obstacles"]),
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run_child(spec: dict) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True)
    if r.returncode != 0:
        return {"error": (r.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def lidar_section(seeds: int, figures: Path | None, worlds: Path) -> bool:
    """Section 2c (issue 29): generated office floors and Gazebo worlds sliced by `scanbot map` (the
    truth) mapped by the simulated lidar of scanbot.lidar, planned at the defaults, judged on the truth."""
    print("## 2c. Lidar-simulated floors (`scanbot.lidar`), defaults, judged on the truth")
    print()
    print("The truth is the generated floor. A simulated 2D lidar (270 deg, 0.5 deg, 8 m) drives through every room "
          "and builds the robot's map by log-odds mapping from drifting poses, with windows and glass partitions, "
          "tables seen as legs, moving chairs and lost grazing returns; the map is saved as map_saver would "
          "(trinary 0/205/254, or a raw probability image) and read back. Coverage and hop rule are measured with "
          "the truth's sight at camera height (walls block it; the camera sees over desks and through glass; the "
          "hop violations with desks blocking as well are beside them); collisions are viewpoints within the robot radius of a true "
          "obstacle (desks and glass included) and legs leaving the truth's drivable cells. Targets: true "
          "coverage >= 98.5 %, scans <= 1.15 x the clean floor's plan, 0 hop violations and 0 collisions in the truth.")
    print()
    table(["floor", "image", "seed", "clean plan: VPs / true cov. %", "robot map: VPs (x clean)", "true cov. %",
           "true hop viol. (with desks)", "VP / leg collisions", "legs past specks", "target m2 / true m2",
           "cleaned m2", "map s", "plan s"])
    ok = True
    floors = [("office 24x16 @ 0.05", {"width": 24.0, "height": 16.0, "res": 0.05}, ("trinary", "probability")),
              ("office 40x28 @ 0.1", {"width": 40.0, "height": 28.0, "res": 0.1}, ("trinary", "probability"))]
    floors += [(f"{w.stem}.world (sliced) @ 0.05", {"world": str(w)}, ("trinary",))
               for w in (worlds / "loop.world", worlds / "room_with_corner.world") if w.is_file()]
    for name, base, images in floors:
        for image in images:
            for seed in range(1, seeds + 2):
                fig = str(figures / f"lidar_{name.split()[0]}_{name.split()[1]}_{image}_{seed}.png") if figures else None
                r = run_child({"lidar": True, "base": {**base, "seed": seed}, "image": image, "figure": fig})
                if "error" in r:
                    print(f"| {name} | {image} | {seed} | {r['error']} |")
                    ok = False
                    continue
                ratio = r["n"] / max(r["clean_n"], 1)
                print(f"| {name} | {image} | {seed} | {r['clean_n']} / {100 * r['clean_true_coverage']:.2f} "
                      f"| {r['n']} ({ratio:.2f}) | {100 * r['true_coverage']:.2f} "
                      f"| {r['true_hop_violations']} ({r['hops_with_desks']}) "
                      f"| {r['true_viewpoint_collisions']} / {r['true_leg_collisions']} | {r['legs_past']} "
                      f"| {r['area']:.0f} / {r['true_area']:.0f} | {r['dropped_m2']:.0f} | {r['map_s']:.1f} "
                      f"| {r['time']:.2f} |", flush=True)
                ok &= (r["true_coverage"] >= 0.985 and ratio <= 1.15 and r["true_hop_violations"] == 0
                       and r["true_viewpoint_collisions"] == 0 and r["true_leg_collisions"] == 0)
    print()
    return ok


def table(head: list[str]) -> None:
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")


PAPER_RUNS = 3
"""Default plans of each paper map, each in a fresh process; the table gives the median plan time."""


def paper_section(paper_maps: list[tuple[str, dict]], results: dict) -> bool:
    """Section 1; each map's figures go into ``results`` by name (section 1b compares with them)."""
    print("## 1. The paper's six maps (0.1 m), defaults")
    print()
    print("lower bound / gap: the default plan's certificate (set cover); hop certificate: the same plan with "
          "`--certificate hop` (set cover + hop rule), its bound, the gap to the plan's viewpoints, and the "
          "seconds the bound took (included in that run's plan s, not in this table's). plan s: the median of "
          f"{PAPER_RUNS} runs, each in a fresh process, and their range (a 2-core VM's speed drifts from run to run; "
          "the runs must give the same plan).")
    print()
    table(["map", "coverage %", "viewpoints (Steiner)", "paper", "aim", "lower bound / gap", "hop certificate / gap / s",
           "hop viol.", "path m", "plan s (range)", "paper s", "peak MB"])
    ok = True
    total = {"n": 0, "paper": 0, "aim": 0}
    for name, base in paper_maps:
        runs = [run_child({"base": base}) for _ in range(PAPER_RUNS)]
        r = results[name] = runs[0]
        hop = run_child({"base": base, "config": {"certificate": "hop"}})
        if any("error" in x for x in runs) or "error" in hop:
            err = next(x["error"] for x in runs + [hop] if "error" in x)
            print(f"| {name} | – | – | – | – | – | – | – | – | – | – | {err} |")
            ok = False
            continue
        if any((x["n"], x["length"]) != (r["n"], r["length"]) for x in runs):
            print(f"| {name} | – | the {PAPER_RUNS} runs made different plans: "
                  f"{[(x['n'], round(x['length'], 2)) for x in runs]} |")
            ok = False
            continue
        times = sorted(x["time"] for x in runs)
        r["time"] = times[len(times) // 2]
        paper = PAPER.get(name)
        hop_gap = hop["n"] / hop["bound"] - 1 if hop["bound"] else float("nan")
        print(f"| {name} | {100 * r['coverage']:.2f} | {r['n']} ({r['steiner']}) | {paper[1] if paper else '–'} "
              f"| {AIM.get(name, '–')} | {r['bound']} / {100 * r['gap']:.0f} % "
              f"| {hop['bound']} / {100 * hop_gap:.0f} % / {hop['bound_s']:.1f} | {r['hops']} | {r['length']:.1f} "
              f"| {r['time']:.2f} ({times[0]:.2f}-{times[-1]:.2f}) | {paper[2] if paper else '–'} | {r['peak_mb']:.0f} |")
        ok &= hop["n"] == r["n"] and hop_gap <= 0.40
        total["n"] += r["n"]
        total["paper"] += paper[1] if paper else 0
        total["aim"] += AIM.get(name, 0)
        ok &= r["coverage"] >= 0.99 and r["hops"] == 0 and r["time"] < 1.0
        ok &= (paper is None) or r["n"] <= paper[1]
    if paper_maps:
        print(f"| all | | {total['n']} | {total['paper']} | {total['aim']} | | | | | | | |")
    print()
    return ok


def thorough_section(paper_maps: list[tuple[str, dict]], results: dict) -> bool:
    print("## 1b. The paper's six maps with --effort thorough")
    print()
    table(["map", "default: viewpoints", "thorough: viewpoints (Steiner)", "aim", "coverage %", "hop viol.",
           "lower bound / gap", "moves", "plan s"])
    ok = True
    total = {"fast": 0, "thorough": 0, "aim": 0}
    for name, base in paper_maps:
        fast = results[name]
        r = run_child({"base": base, "config": {"effort": "thorough"}})
        if "error" in r or "error" in fast:
            print(f"| {name} | – | {r.get('error', fast.get('error'))} |")
            ok = False
            continue
        print(f"| {name} | {fast['n']} | {r['n']} ({r['steiner']}) | {AIM.get(name, '–')} | {100 * r['coverage']:.2f} "
              f"| {r['hops']} | {r['bound']} / {100 * r['gap']:.0f} % | {r['moves']} | {r['time']:.1f} |")
        total["fast"] += fast["n"]
        total["thorough"] += r["n"]
        total["aim"] += AIM.get(name, 0)
        ok &= r["coverage"] >= 0.99 and r["hops"] == 0 and r["time"] < 60.0 + 5.0
    if paper_maps:
        print(f"| all | {total['fast']} | {total['thorough']} | {total['aim']} | | | | | |")
    print()
    return ok


def real_section(paper_maps: list[tuple[str, dict]], seeds: int, runs: dict) -> bool:
    """Section 2; each noisy floor's (clean scans per m2, default run, uncleaned run) goes into ``runs``
    by (floor, seed) (section 2b compares with them)."""
    print("## 2. Real-robot-style maps (`synthetic.robot_noise`), defaults")
    print()
    print("clean = the floor without noise; noisy = through the noise model, cleaned by default; "
          "uncleaned = the noisy map planned with `--no-clean --min-gain 0`, as before cleaning existed. "
          "Scans per m2 are per m2 of the (cleaned) target area. \"of the seeable\" divides the seen cells "
          "by the target cells some drivable position sees within the scan range.")
    print()
    floors = [(f"{n} @ 0.1", {"base": b}) for n, b in paper_maps[:3]]
    floors += [
        ("office 24x16 @ 0.05 (lab)", {"base": {"kind": "office", "width": 24.0, "height": 16.0, "res": 0.05, "seed": 11}}),
        ("office 12x8 @ 0.03", {"base": {"kind": "office", "width": 12.0, "height": 8.0, "res": 0.03, "seed": 12}}),
        ("office 30x20 @ 0.1", {"base": {"kind": "office", "width": 30.0, "height": 20.0, "res": 0.1, "seed": 13}}),
        ("office 40x28 @ 0.1, probability image", {"base": {"kind": "office", "width": 40.0, "height": 28.0,
                                                            "res": 0.1, "seed": 14}, "probability": True}),
    ]
    table(["map", "seed", "clean: scans/m2 / cov. %", "noisy target m2", "viewpoints", "scans/m2", "vs clean",
           "coverage %", "of the seeable %", "unseeable m2", "below gain m2", "raw cov. %",
           "uncleaned: VPs / raw cov. %", "bound / gap", "plan s"])
    ok = True
    for name, spec in floors:
        clean = run_child({"base": spec["base"]})
        if "error" in clean:
            print(f"| {name} | – | {clean['error']} |")
            ok = False
            continue
        c_per = clean["n"] / max(clean["area"], 1e-9)
        for seed in range(seeds):
            noisy_spec = {**spec, "noise": 100 + seed}
            r = run_child(noisy_spec)
            u = run_child({**noisy_spec, "config": {"clean": False, "min_gain_m2": 0.0}})
            if "error" in r or "error" in u:
                print(f"| {name} | {seed} | {r.get('error', u.get('error'))} |")
                ok = False
                continue
            runs[(name, 100 + seed)] = (c_per, r, u)
            per = r["n"] / max(r["area"], 1e-9)
            seeable = r["coverage"] * r["area"] / max(r["area"] - r["unseeable_m2"], 1e-9)
            print(f"| {name} | {100 + seed} | {c_per:.3f} / {100 * clean['coverage']:.2f} | {r['area']:.1f} "
                  f"| {r['n']} | {per:.3f} | {100 * (per / c_per - 1):+.0f} % | {100 * r['coverage']:.2f} "
                  f"| {100 * seeable:.2f} | {r['unseeable_m2']:.1f} "
                  f"| {r['below_gain_m2']:.1f} | {100 * r['coverage_raw']:.2f} "
                  f"| {u['n']} / {100 * u['coverage_raw']:.2f} | {r['bound']} / {100 * r['gap']:.0f} % "
                  f"| {r['time']:.2f} |")
            ok &= per <= 1.3 * c_per and r["coverage"] >= 0.99
            if r["area"] >= 900 and r["res"] >= 0.1 - 1e-9:
                ok &= r["time"] < 20.0
    print()
    return ok


GLIMPSE_SHARES = (0.75, 1.0)
"""Section 2b: glimpse shares tried beside the default (0.5); 1 turns the step off."""


def tradeoff_section(paper_maps: list[tuple[str, dict]], runs: dict) -> None:
    """Section 2b: on the noisy floors made from the paper's maps, what the glimpse step (cleaning step
    2) trades: raw coverage against scans and cleaned coverage. Informative: the targets are judged on
    the defaults (section 2)."""
    print("## 2b. The glimpse step's trade-off (`--clean-glimpse`), on the noisy paper floors of section 2")
    print()
    print("Share 0.5 is the default (section 2's rows); 1 keeps every glimpse. The two targets of section 2: "
          "scans per m2 within 30 % of the clean floor's, coverage >= 99 %; raw coverage beside the uncleaned "
          "run's for what the step trades (its target was withdrawn by issue 29).")
    print()
    table(["map", "seed", "glimpse share", "viewpoints", "scans/m2 vs clean", "coverage %", "raw cov. %",
           "vs uncleaned (pts)", "two targets met"])
    floors = [(f"{n} @ 0.1", {"base": b}) for n, b in paper_maps[:3]]
    for name, spec in floors:
        for (fname, seed), (c_per, default, u) in sorted(runs.items()):
            if fname != name:
                continue
            rows = [(0.5, default)]
            rows += [(share, run_child({**spec, "noise": seed, "config": {"clean_glimpse_share": share}}))
                     for share in GLIMPSE_SHARES]
            for share, r in rows:
                if "error" in r:
                    print(f"| {name} | {seed} | {share:g} | {r['error']} |")
                    continue
                vs = r["n"] / max(r["area"], 1e-9) / c_per - 1
                d = 100 * (r["coverage_raw"] - u["coverage_raw"])
                met = vs <= 0.3 and r["coverage"] >= 0.99
                print(f"| {name} | {seed} | {share:g} | {r['n']} | {100 * vs:+.0f} % | {100 * r['coverage']:.2f} "
                      f"| {100 * r['coverage_raw']:.2f} | {d:+.1f} | {'yes' if met else 'no'} |")
    print()


def real_maps_section(folder: Path, figures: Path | None) -> bool:
    """Section 4: every real SLAM map of ../shared/data/real_maps at the defaults, with what cleaning took
    (share of the map's free floor), the viewpoints within the robot radius of an obstacle of the map as
    given (must be 0) and the legs that pass one where no path keeps clear. Targets (issue 29): 0
    viewpoints on input obstacles, < 10 s per 1,000 m2 of target; the pictures (--figures) show whether
    the corridors and rooms the robot drove are covered."""
    print("## 4. Real SLAM maps (`../shared/data/real_maps`), defaults")
    print()
    table(["map", "res m", "target m2", "viewpoints (Steiner)", "coverage %", "lower bound / gap", "hop viol.",
           "cleaned % of free (glimpses %)", "fans m2", "VPs on input obstacles", "legs past specks",
           "plan s", "s per 1,000 m2"])
    ok = True
    import yaml as yamllib

    for y in sorted(folder.glob("*/*.yaml")):
        named = Path(str(yamllib.safe_load(y.read_text()).get("image", "")))
        named = named if named.is_absolute() else y.parent / named
        # a YAML that names an image by an absolute path from its author's machine (jsk_eng2_1f, see the
        # folder's README): the image of that name beside it, as --image would be given
        image = str(y.parent / named.name) if not named.is_file() and (y.parent / named.name).is_file() else None
        fig = str(figures / f"real_{y.parent.name}.png") if figures else None
        r = run_child({"base": {"kind": "yaml", "yaml": str(y), "image": image}, "figure": fig})
        if "error" in r:
            print(f"| {y.parent.name} | – | {r['error']} |")
            ok = False
            continue
        per = 1000 * r['time'] / max(r['area'], 1e-9)
        print(f"| {y.parent.name} | {r['res']:g} | {r['area']:.0f} | {r['n']} ({r['steiner']}) | {100 * r['coverage']:.2f} "
              f"| {r['bound']} / {100 * r['gap']:.0f} % | {r['hops']} "
              f"| {100 * r['dropped_share']:.1f} ({100 * r['glimpsed_share']:.1f}) | {r['fans_m2']:.1f} "
              f"| {r['vp_near']} | {r['legs_past']} | {r['time']:.2f} | {per:.2f} |", flush=True)
        ok &= r["vp_near"] == 0 and per < 10.0
    print()
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=Path, default=DEFAULT_MAPS, help="Explore-Bench maps folder (paper/, blueprints/)")
    ap.add_argument("--no-large", action="store_true", help="skip the 600,000-cell floor")
    ap.add_argument("--no-real", action="store_true", help="skip the real-robot-style maps")
    ap.add_argument("--no-paper", action="store_true", help="skip the paper's maps")
    ap.add_argument("--no-thorough", action="store_true", help="skip the paper's maps with --effort thorough")
    ap.add_argument("--no-tradeoff", action="store_true", help="skip section 2b (the glimpse step's trade-off)")
    ap.add_argument("--real-maps", type=Path, default=REAL_MAPS, help="real SLAM maps folder (one map per subfolder)")
    ap.add_argument("--no-real-maps", action="store_true", help="skip section 4 (the real SLAM maps)")
    ap.add_argument("--seeds", type=int, default=2, help="noise seeds per real-style floor (default 2; the "
                    "lidar-simulated floors take one more)")
    ap.add_argument("--no-lidar", action="store_true", help="skip section 2c (the lidar-simulated floors)")
    ap.add_argument("--figures", type=Path, help="write plan.png of every lidar-simulated floor and real map here")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        spec = json.loads(args.child)
        print(json.dumps(lidar_child(spec) if spec.get("lidar") else child(spec)))
        return 0

    paper_maps = []
    paper_dir = args.maps / "paper"
    for y in sorted(paper_dir.glob("*.yaml")) if paper_dir.is_dir() else []:
        img = args.maps / "blueprints" / f"{y.stem}.pgm"  # three paper YAMLs name a missing image
        paper_maps.append((y.stem, {"kind": "yaml", "yaml": str(y), "image": str(img) if img.is_file() else None}))
    if not paper_maps:
        print(f"(no paper maps under {args.maps}; pass --maps)", file=sys.stderr)

    print(f"# scanbot plan benchmark on {platform.node() or 'this machine'}: {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, defaults (range 2 m, hop 2 m, radius 0.3 m, coverage 0.99, "
          f"cleaning on, min gain 0.25 m2)")
    print()
    ok = True
    if not args.no_paper:
        results: dict = {}
        ok &= paper_section(paper_maps, results)
        if not args.no_thorough:
            ok &= thorough_section(paper_maps, results)
    if not args.no_real:
        runs: dict = {}
        ok &= real_section(paper_maps, args.seeds, runs)
        if not args.no_tradeoff:
            tradeoff_section(paper_maps, runs)
    if args.figures:
        args.figures.mkdir(parents=True, exist_ok=True)
    if not args.no_lidar:
        ok &= lidar_section(args.seeds, args.figures, args.maps.parent / "worlds")
    if not args.no_large:
        print("## 3. Large floor")
        print()
        table(["map", "cells", "coverage %", "viewpoints", "lower bound / gap", "plan s", "peak MB"])
        for width, height, limit_s in ((50.0, 30.0, 60.0), (100.0, 80.0, 90.0)):
            name = f"office {width:.0f}x{height:.0f} m @ 0.05"
            r = run_child({"base": {"kind": "office", "width": width, "height": height, "res": 0.05}})
            if "error" in r:
                print(f"| {name} | – | {r['error']} |")
                ok = False
                continue
            print(f"| {name} | {r['cells']:,} | {100 * r['coverage']:.2f} | {r['n']} "
                  f"| {r['bound']} / {100 * r['gap']:.0f} % | {r['time']:.2f} | {r['peak_mb']:.0f} |")
            ok &= r["coverage"] >= 0.99 and r["hops"] == 0 and r["time"] < limit_s and r["peak_mb"] < 4096
        print()
    if not args.no_real_maps and args.real_maps.is_dir():
        ok &= real_maps_section(args.real_maps, args.figures)
    print("all targets met" if ok else "some targets missed (see the tables)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
