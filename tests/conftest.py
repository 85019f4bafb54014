from pathlib import Path

import numpy as np
import pytest

from scanbot.gridmap import FREE, OCCUPIED, UNKNOWN, GridMap

SHARED_MAPS = Path(__file__).resolve().parents[2] / "shared" / "data" / "explore_bench" / "maps"


def paper_maps():
    """(name, yaml, image) of the paper's six benchmark maps, when ../shared is present."""
    paper = SHARED_MAPS / "paper"
    if not paper.is_dir():
        return []
    out = []
    for y in sorted(paper.glob("*.yaml")):
        out.append((y.stem, y, SHARED_MAPS / "blueprints" / f"{y.stem}.pgm"))
    return out


def grid_from_rows(rows: list[str], res: float = 0.1) -> GridMap:
    """'#' occupied, '.' free, '?' unknown; the first string is the TOP row (as in an image)."""
    lut = {"#": OCCUPIED, ".": FREE, "?": UNKNOWN}
    occ = np.array([[lut[ch] for ch in r] for r in rows], dtype=np.int8)
    return GridMap(np.ascontiguousarray(np.flipud(occ)), res)


def alcove_grid() -> GridMap:
    """A 2 m x 2 m room with a nook behind a 10 cm slit that no drivable position sees into: a plan's
    coverage target of 100 % cannot be met (exit code 3)."""
    from scanbot.synthetic import box_room
    occ = box_room(2.0, 2.0, resolution_m=0.05).occupancy.copy()
    top = occ.shape[0] - 8
    occ[top:top + 2, 20:26] = FREE
    occ[top + 2:top + 8, 14:32] = OCCUPIED
    occ[top + 2:top + 7, 15:31] = FREE
    return GridMap(occ, 0.05)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """plan-and-scan of a 5 m x 3 m room at the tiny preset (256 x 128 panoramas), made once for every
    test module that reads a finished run (the report, the viewer)."""
    from scanbot.gridmap import save_map
    from scanbot.pipeline import RUN_PRESETS, plan_and_scan
    from scanbot.synthetic import box_room
    root = tmp_path_factory.mktemp("tiny_run")
    yaml_path = save_map(box_room(5.0, 3.0, resolution_m=0.05), root / "map" / "box.yaml")
    plan_and_scan(yaml_path, root / "run", RUN_PRESETS["tiny"])
    return root / "run"


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


# --------------------------------------------------------------------------- fuzzing (tests/test_readers.py)

try:
    from hypothesis import HealthCheck, settings

    _FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                                      HealthCheck.data_too_large, HealthCheck.filter_too_much])
    settings.register_profile("ci", max_examples=60, **_FUZZ)  # every run of the suite
    settings.register_profile("long", max_examples=3000, **_FUZZ)  # pytest -m fuzz --hypothesis-profile long
    settings.load_profile("ci")
except ImportError:  # hypothesis is a test dependency (setup.sh installs it)
    pass

FUZZ_COUNTS: dict[str, list[int]] = {}
"""Reader -> [inputs tried, valid results, documented errors]: printed at the end of the session."""


def pytest_terminal_summary(terminalreporter):
    if FUZZ_COUNTS:
        terminalreporter.write_line("fuzzed readers (inputs tried: valid / documented error; 0 unexpected exceptions "
                                    "or the test fails):")
        for name, (n, ok, err) in sorted(FUZZ_COUNTS.items()):
            terminalreporter.write_line(f"  {name:<22} {n:>6}: {ok} / {err}")
        terminalreporter.write_line(f"  {'all':<22} {sum(v[0] for v in FUZZ_COUNTS.values()):>6}")
