"""scanbot bench: runs every method on every map, and a failing or slow method never stops it."""

import json

import numpy as np
from PIL import Image
import yaml

from scanbot.bench import RESULTS_JSON, RESULTS_MD, run_bench
from scanbot.cli import main
from scanbot.gridmap import save_map
from scanbot.synthetic import box_room


def test_bench_tolerates_failures_and_timeouts(tmp_path):
    good = save_map(box_room(4.0, 3.0, 0.1), tmp_path / "maps" / "room.yaml")
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(tmp_path / "maps" / "solid.png")
    bad = tmp_path / "maps" / "solid.yaml"
    bad.write_text(yaml.safe_dump({"image": "solid.png", "resolution": 0.1, "origin": [0, 0, 0],
                                   "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196}))
    out = tmp_path / "bench"
    runs = run_bench([good, bad], ["scanbot", "grid"], out, time_limit_s=60)
    by = {(r.map, r.method): r for r in runs}
    assert by[("room", "scanbot")].status == "ok" and by[("room", "grid")].status == "ok"
    assert by[("solid", "grid")].status == "failed" and "no free cells" in by[("solid", "grid")].reason
    doc = json.loads((out / RESULTS_JSON).read_text())
    assert doc["format"] == "scanbot.bench/1" and len(doc["runs"]) == 4
    md = (out / RESULTS_MD).read_text()
    assert "Table I" in md and "Table II" in md and "– (" in md
    bound = by[("room", "scanbot")].metrics["lower_bound"]
    assert 1 <= bound <= by[("room", "scanbot")].metrics["n_viewpoints"]
    assert f"| scanbot | {bound} / " in md  # the certificate row: bound / gap
    assert (out / "fig_room.png").is_file()
    assert (out / "plans" / "room" / "scanbot" / "plan.json").is_file()

    slow = run_bench([good], ["scanbot"], tmp_path / "slow", time_limit_s=0.05)
    assert slow[0].status == "timeout" and "limit" in slow[0].reason


def test_bench_cli_refuses_unknown_methods(tmp_path, capsys):
    good = save_map(box_room(4.0, 3.0, 0.1), tmp_path / "room.yaml")
    code = main(["bench", str(good), "-o", str(tmp_path / "b"), "--methods", "scanbot,magic", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "magic" in err
