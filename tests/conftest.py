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
