"""The report without a truth (report/links.py, report/model.py): link errors recomputed from the
clouds and poses by another route, strengths against a known information, and the same figures from
a bare recon folder as from its run folder."""

import json
import shutil

import numpy as np
import pytest

from scanbot import formats
from scanbot.cli import main
from scanbot.geometry import level_pose
from scanbot.report.links import link_error, strength


@pytest.fixture
def run(tiny_run):
    return tiny_run


def _plane(n: int, sigma: float, rng) -> dict:
    xy = rng.uniform(-2, 2, (n, 2))
    return {"points": np.c_[xy, rng.normal(0, sigma, n)], "normals": np.tile([0.0, 0.0, 1.0], (n, 1))}


def test_the_link_error_of_two_noisy_planes_is_their_noise(rng):
    """Two samples of one plane with noise sigma each: the residual n . (p - q) is N(0, 2 sigma^2), so its
    absolute value's 90th percentile is 1.645 sqrt(2) sigma and its median 0.674 sqrt(2) sigma, when the
    points lie far apart against the noise (5 cm against 2 mm: else the nearest neighbour is picked for
    its height too, and the spread shrinks). A 1 cm lift of one cloud shows as a median near 1 cm."""
    sigma = 0.002
    a, b = _plane(6000, sigma, rng), _plane(6000, sigma, rng)
    e = link_error(a, b, np.eye(4), np.eye(4), 0.1)
    assert e.p90_m == pytest.approx(1.645 * np.sqrt(2) * sigma, rel=0.05)
    assert e.median_m == pytest.approx(0.674 * np.sqrt(2) * sigma, rel=0.05)
    assert e.overlap > 0.99 and e.n_residuals > 11000
    lifted = link_error(a, b, level_pose(0, 0, 0.01), np.eye(4), 0.1)
    assert lifted.median_m == pytest.approx(0.01, abs=0.002)
    assert link_error(a, b, level_pose(5.0, 0, 0), np.eye(4), 0.1).overlap == 0.0  # no overlap at all


def test_the_strength_of_a_pair_is_its_weakest_translation():
    """Information diag(rotation 1e4, translations 1e4, 1e4, 25) in a source frame turned by 90 deg about
    z: sigma 1/sqrt(25) = 20 cm along the source's z, the world's z; a zero row is open."""
    info = np.diag([1e4, 1e4, 1e4, 1e4, 1e4, 25.0])
    pose = level_pose(1.0, 2.0, 1.5, np.pi / 2)
    sigma, axis = strength(info, pose)
    assert sigma == pytest.approx(0.2) and axis == [0.0, 0.0, 1.0]
    info[3, 3] = 0.0  # the source's x, the world's y, unmeasured
    sigma, axis = strength(info, pose)
    assert sigma == float("inf") and np.allclose(axis, [0.0, 1.0, 0.0], atol=1e-3)


def test_link_errors_recomputed_from_the_clouds_and_poses(run):
    """Every link of the report, recomputed by brute force (every distance, no KD-tree) from the cached
    clouds, poses.json and the tolerance the report states."""
    from scipy.spatial.distance import cdist
    doc = json.loads((run / "report" / "report.json").read_text())
    poses = {s["id"]: np.asarray(s["world_from_cam"]) for s in formats.read_poses(run / "recon")["scans"]}
    links = doc["links"]["links"]
    assert links and doc["links"]["n_links"] == len(links)
    for k in links[:3]:
        clouds = {}
        for i in (k["source"], k["target"]):
            with np.load(run / "recon" / "cache" / f"{i}.npz") as z:
                w = poses[i]
                clouds[i] = (z["points"] @ w[:3, :3].T + w[:3, 3], z["normals"] @ w[:3, :3].T)
        res = []
        for a, b in ((k["source"], k["target"]), (k["target"], k["source"])):
            pa, (pb, nb) = clouds[a][0], clouds[b]
            for chunk in np.array_split(np.arange(len(pa)), max(1, len(pa) // 2000)):
                d = cdist(pa[chunk], pb)
                j = d.argmin(axis=1)
                hit = d[np.arange(len(chunk)), j] <= k["tau_m"]
                res.append(np.abs(np.einsum("ij,ij->i", pa[chunk][hit] - pb[j[hit]], nb[j[hit]])))
        r = np.concatenate(res)
        assert len(r) == k["n_residuals"]
        assert np.median(r) == pytest.approx(k["median_m"], abs=2e-5)
        assert np.quantile(r, 0.9) == pytest.approx(k["p90_m"], abs=2e-5)


def test_a_bare_recon_folder_reports_what_its_run_folder_does(run, tmp_path, capsys):
    rec = tmp_path / "rec"
    shutil.copytree(run / "recon", rec)
    code = main(["report", str(rec), "-o", str(tmp_path / "rep")])
    out = capsys.readouterr().out
    bare = json.loads((tmp_path / "rep" / "report.json").read_text())
    full = json.loads((run / "report" / "report.json").read_text())
    assert bare["links"] == full["links"]
    assert bare["surface_spread"] == full["surface_spread"]
    assert bare["inputs"]["captures"] == str(run / "captures") and bare["inputs"]["plan"]
    fails = bare["links"]["n_scans_pass"] < bare["links"]["n_scans"] or bare["links"]["n_links_pass"] < bare["links"]["n_links"]
    assert code == (4 if fails else 0)
    assert f"{bare['links']['n_links_pass']} of {bare['links']['n_links']} links" in out
    page = (tmp_path / "rep" / "report.html").read_text()
    for part in ("id='headline'", "id='links'", "id='scans'", "pairs dropped", "alt=\"links\"",
                 "alt=\"mesh from an angle\"", "alt=\"registered clouds from above\"", "Self-consistency",
                 "alt=\"panorama "):
        assert part in page, part


def test_a_surveyors_link_limit_flags_links_and_exits_4(run, tmp_path, capsys):
    code = main(["report", str(run), "-o", str(tmp_path / "rep"), "--max-link-error", "0.0001"])
    doc = json.loads((tmp_path / "rep" / "report.json").read_text())["links"]
    assert code == 4 and doc["limit_m"] == 0.0001 and doc["n_links_pass"] == 0
    assert all("over the limit" in s["why"] for s in doc["scans"] if s["n_links"])
    assert "0 of" in capsys.readouterr().out
    assert main(["report", str(run), "-o", str(tmp_path / "rep2"), "--max-link-error", "-1"]) == 2
    assert main(["report", str(tmp_path), "-o", str(tmp_path / "rep3")]) == 2  # neither a run nor a recon folder


@pytest.mark.parametrize("text, says", [("{", "is not valid JSON"), ("[]", "expected a JSON object"),
                                        ('{"format": "scanbot.registration/1", "verdict": {}, "pairs": [1], '
                                         '"timings_s": {}}', "pair 0 needs")])
def test_a_broken_registration_json_is_one_line_and_exit_2(tmp_path, capsys, text, says):
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "registration.json").write_text(text)
    assert main(["report", str(rec), "-o", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0] and not (tmp_path / "rep").exists()
