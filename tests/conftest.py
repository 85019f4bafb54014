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
