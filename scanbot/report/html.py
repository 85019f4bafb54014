"""The report's page: report.json's document as a self-contained HTML page (images embedded as PNG
data), every section in the order a surveyor reads it (docs/formats.md, "Report")."""

from __future__ import annotations

import html

def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if v is None:
        return "–"
    return html.escape(str(v))


def _table(rows: list[tuple[str, object]]) -> str:
    return "<table>" + "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in rows) + "</table>"


def headline(links: dict) -> str:
    """The report's verdict in one sentence."""
    return (f"{links['n_links_pass']} of {links['n_links']} links and {links['n_scans_pass']} of {links['n_scans']} "
            f"scans pass: a link when the median of its cloud-to-cloud error is at most "
            f"{100 * links['limit_m']:.1f} cm ({html.escape(links['limit_from'])}), a scan when it is connected, "
            "registered within the tolerance and its links pass.")


def _cm(v, digits: int = 2) -> str:
    return "–" if v is None else ("open" if v == float("inf") else f"{100 * v:.{digits}f}")


def _mm(v) -> str:
    return "open" if v is None else f"{1000 * v:.1f}"


def links_html(links: dict, images: dict[str, str]) -> str:
    parts = ["<h2>Links and scans (no truth needed)</h2>",
             "<p>A link is a pair the factor graph kept. Its error: the point-to-plane residuals between the two "
             "clouds in their final poses, within the pair's overlap tolerance, both directions; its strength: "
             "1 sigma of its translation along its weakest direction (world frame), from its information alone; "
             "open: the pair measures nothing along it. Definitions: docs/formats.md, section Report.</p>"]
    if "links" in images:
        parts.append(f'<img alt="links" style="max-width:85%" src="data:image/png;base64,{images["links"]}">')
    parts.append("<table id='links'><tr><th>source</th><th>target</th><th>distance (m)</th><th>overlap</th>"
                 "<th>error median (cm)</th><th>error 90 % (cm)</th><th>weakest sigma (mm)</th><th>along</th>"
                 "<th>passes</th></tr>" + "".join(
                     f"<tr><td>{html.escape(k['source'])}</td><td>{html.escape(k['target'])}</td>"
                     f"<td>{k['distance_m']:.2f}</td><td>{k['overlap']:.2f}</td><td>{_cm(k['median_m'])}</td>"
                     f"<td>{_cm(k['p90_m'])}</td><td>{_mm(k['weakest_sigma_m'])}</td>"
                     f"<td>{html.escape(str(tuple(k['weakest_axis'])))}</td>"
                     f"<td class='{'ok' if k['passes'] else 'bad'}'>{'yes' if k['passes'] else 'no'}</td></tr>"
                     for k in links["links"]) + "</table>")
    parts.append("<h3>How well each scan is held</h3><table id='scans'><tr><th>scan</th><th>connected</th>"
                 "<th>registered</th><th>95 % bound (cm)</th><th>along</th><th>rotation (°)</th><th>links</th>"
                 "<th>worst link</th><th>its error median (cm)</th><th>passes</th></tr>" + "".join(
                     f"<tr><td>{html.escape(e['id'])}</td><td>{'yes' if e['connected'] else 'no'}</td>"
                     f"<td>{'yes' if e['registered'] else 'no'}</td><td>{_cm(e['bound_m'], 1)}</td>"
                     f"<td>{html.escape(str(e['bound_axis'] or ''))}</td><td>{_fmt(e['bound_deg'])}</td>"
                     f"<td>{e['n_links']}</td><td>{html.escape(e['worst_link'] or '–')}</td><td>{_cm(e['worst_link_median_m'])}</td>"
                     f"<td class='{'ok' if e['passes'] else 'bad'}'>{'yes' if e['passes'] else html.escape(e['why'])}</td></tr>"
                     for e in links["scans"]) + "</table>")
    parts.append(f"<details><summary>{len(links['dropped'])} pairs dropped, and why</summary><table><tr><th>source</th>"
                 "<th>target</th><th>distance (m)</th><th>reason</th></tr>" + "".join(
                     f"<tr><td>{html.escape(d['source'])}</td><td>{html.escape(d['target'])}</td>"
                     f"<td>{_fmt(d['distance_m'])}</td><td>{html.escape(d['reason'])}</td></tr>"
                     for d in links["dropped"]) + "</table></details>")
    return "\n".join(parts)


def to_html(doc: dict, images: dict[str, str]) -> str:
    def img(key: str, alt: str, width: str = "100%") -> str:
        return f'<img alt="{alt}" style="max-width:{width}" src="data:image/png;base64,{images[key]}">' \
            if key in images else ""

    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>scanbot report</title><style>",
             "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:.5em 0}th,td{border:1px solid #ccc;padding:3px 8px;"
             "text-align:left;font-size:13px}th{background:#f3f3f3}.ok{color:#1a7f37}.bad{color:#b00020}"
             "h2{border-bottom:2px solid #ddd;padding-bottom:3px}",
             "</style></head><body><h1>scanbot report</h1>"]
    links = doc.get("links") or {}
    if links.get("links") is not None:
        ok = links["n_links_pass"] == links["n_links"] and links["n_scans_pass"] == links["n_scans"]
        parts.append(f"<p class='{'ok' if ok else 'bad'}' id='headline'><b>{headline(links)}</b></p>")
    p = doc.get("plan")
    if p:
        parts.append("<h2>Plan</h2>")
        parts.append(_table([("viewpoints", p["n_viewpoints"]), ("Steiner viewpoints", p.get("n_steiner")),
                             ("coverage", f"{100 * p['coverage']:.2f} %"),
                             ("target area (m²)", p.get("target_area_m2")),
                             ("path length (m)", p["path_length_m"]),
                             ("estimated scan time", f"{p['est_scan_time_s'] / 60:.1f} min "
                              f"({p['n_viewpoints']} × {p['capture_time_s']:g} s + path / {p['speed_mps']:g} m/s)"),
                             ("hop violations", p["hop_violations"]), ("planning time (s)", p["planning_time_s"])]))
        parts.append(img("plan", "plan"))
    r = doc.get("registration")
    if r:
        v = r["verdict"]
        clean = bool(v.get("clean"))
        parts.append("<h2>Registration</h2>")
        parts.append(f"<p class='{'ok' if clean else 'bad'}'><b>{'The verdict is clean' if clean else 'The verdict is not clean'}"
                     f"</b>: {v['n_connected']} of {v['n_scans']} scans connected, {v.get('n_registered')} registered "
                     f"within ±{100 * v.get('tolerance_m', 0):g} cm / {v.get('tolerance_deg', 0):g}° (the 95 % bound of "
                     f"each scan's marginal, relative to scan 0 and to its hop neighbours); the hop rule "
                     f"{'holds' if v['hop_rule_holds'] else 'is broken'} ({r['n_accepted']} of {r['n_pairs']} pairs "
                     f"kept; max hop {v['max_hop_m']:g} m).</p>")
        if v.get("not_registered"):
            parts.append("<p>Scans not registered within the tolerance:</p><ul>" + "".join(
                f"<li>{html.escape(a['scan'])}: {html.escape(a['why'])}</li>" for a in v["not_registered"]) + "</ul>")
        if v.get("rejected_by_factor_graph"):
            parts.append("<p>Pairs the factor graph rejected as outliers (GNC):</p><ul>"
                         + "".join(f"<li>{html.escape(a['source'])} – {html.escape(a['target'])}: "
                                   f"{html.escape(a['reason'])}</li>" for a in v["rejected_by_factor_graph"]) + "</ul>")
        if v.get("scans"):
            parts.append("<details><summary>Every scan's bounds (95 %)</summary><table><tr><th>scan</th><th>registered</th>"
                         "<th>position (cm)</th><th>along</th><th>rotation (°)</th><th>worst hop neighbour</th>"
                         "<th>relative (cm / °)</th></tr>" + "".join(
                             f"<tr><td>{html.escape(e['id'])}</td><td>{'yes' if e['registered'] else 'no'}</td>"
                             f"<td>{100 * e.get('bound_m', float('nan')):.2f}</td>"
                             f"<td>{html.escape(str(e.get('bound_axis', '')))}</td>"
                             f"<td>{e.get('bound_deg', float('nan')):.3f}</td><td>{html.escape(e.get('worst_neighbour', ''))}</td>"
                             f"<td>{100 * e.get('neighbour_bound_m', float('nan')):.2f} / "
                             f"{e.get('neighbour_bound_deg', float('nan')):.3f}</td></tr>" for e in v["scans"])
                         + "</table></details>")
        if v["hop_pairs_rejected"]:
            parts.append("<p>Pairs within the hop limit that did not register:</p><ul>" + "".join(
                f"<li>{html.escape(a['source'])} – {html.escape(a['target'])} ({a['distance_m']:.2f} m): "
                f"{html.escape(a['reason'])}</li>" for a in v["hop_pairs_rejected"]) + "</ul>")
        parts.append(img("overlap", "overlap graph", "80%"))
        parts.append("<details><summary>All candidate pairs</summary><table><tr><th>source</th><th>target</th>"
                     "<th>distance (m)</th><th>overlap</th><th>RMSE (mm)</th><th>SIFT matches</th><th>accepted</th>"
                     "<th>reason</th></tr>" + "".join(
                         f"<tr><td>{html.escape(q['source'])}</td><td>{html.escape(q['target'])}</td>"
                         f"<td>{q['distance_m']:.2f}</td><td>{q['overlap']:.2f}</td><td>{1000 * q['rmse_m']:.1f}</td>"
                         f"<td>{_fmt(q['visual_matches'])}</td><td class='{'ok' if q['accepted'] else 'bad'}'>"
                         f"{'yes' if q['accepted'] else 'no'}</td><td>{html.escape(q['reason'])}</td></tr>"
                         for q in r["pairs"]) + "</table></details>")
    if links.get("links") is not None:
        parts.append(links_html(links, images))
    elif links.get("not_measured"):
        parts.append(f"<h2>Links and scans</h2><p>Not measured: {html.escape(links['not_measured'])}.</p>")
    q = doc.get("poses")
    if q:
        parts.append("<h2>Poses against the truth</h2>")
        parts.append(_table([("ATE RMSE (m)", q["ate_rmse_m"]), ("max translation error (m)", q["max_translation_m"]),
                             ("max rotation error (deg)", q["max_rotation_deg"])]))
        parts.append("<table><tr><th>scan</th><th>translation error (mm)</th><th>rotation error (deg)</th></tr>" + "".join(
            f"<tr><td>{html.escape(i)}</td><td>{1000 * t:.1f}</td><td>{r_:.3f}</td></tr>"
            for i, t, r_ in zip(q["ids"], q["per_scan_translation_m"], q["per_scan_rotation_deg"])) + "</table>")
    mq = doc.get("mesh_quality")
    if mq:
        parts.append(f"<h2>Mesh quality against the true surface (τ = {100 * mq['tau_m']:g} cm)</h2>")
        parts.append(_table([("accuracy mean / median (mm)", f"{1000 * mq['accuracy_mean_m']:.1f} / {1000 * mq['accuracy_median_m']:.1f}"
                              if mq["accuracy_mean_m"] is not None else None),
                             ("completeness mean / median (mm)", f"{1000 * mq['completeness_mean_m']:.1f} / "
                              f"{1000 * mq['completeness_median_m']:.1f}" if mq["completeness_mean_m"] is not None else None),
                             ("Chamfer distance (mm)", 1000 * mq["chamfer_m"] if mq["chamfer_m"] is not None else None),
                             ("precision", mq["precision"]), ("recall", mq["recall"]), ("F-score", mq["f_score"]),
                             ("share of the visible true surface reconstructed", mq["reconstructed_share_of_truth"]),
                             ("share of the whole true surface", doc.get("mesh_quality_whole_truth", {}).get("recall"))]))
    ms = doc.get("mesh_statistics")
    if ms:
        parts.append("<h2>Mesh</h2>")
        parts.append(_table([(k.replace("_", " "), v) for k, v in ms.items()]))
        parts.append("<h3>The mesh from above and from an angle (the ceiling left out)</h3>")
        parts.append(img("top", "mesh from above", "90%"))
        parts.append(img("oblique", "mesh from an angle", "90%"))
    if "clouds_top" in images:
        parts.append("<h3>The registered clouds, the same views</h3>")
        parts.append(img("clouds_top", "registered clouds from above", "90%"))
        parts.append(img("clouds_oblique", "registered clouds from an angle", "90%"))
    if doc.get("views"):
        parts.append("<h3>The model seen from scan positions, beside the panorama taken there</h3>")
        for n, v in enumerate(doc["views"]):
            parts.append(f"<p>{html.escape(v['scan'])}: the mesh (above), the panorama (below"
                         f"{'' if v['panorama'] else ': its file is gone'})</p>"
                         f"{img(f'inside_{n}', 'mesh from ' + v['scan'], '80%')}<br>"
                         f"{img(f'photo_{n}', 'panorama ' + v['scan'], '80%')}")
    sp = doc.get("surface_spread")
    if sp:
        a = sp["all"]
        parts.append("<h3>Self-consistency: the registered clouds around the fused surface</h3>")
        parts.append(f"<p>Unsigned distance of each scan's points (a seeded sample of 20,000) to the mesh: median "
                     f"{100 * a['median_m']:.2f} cm, 90th percentile {100 * a['p90_m']:.2f} cm, "
                     f"{100 * a['share_within']:.1f} % within the link limit ({100 * sp['within_m']:.1f} cm).</p>")
        parts.append("<details><summary>Per scan</summary><table><tr><th>scan</th><th>median (cm)</th><th>90 % (cm)</th>"
                     "<th>within the limit</th></tr>" + "".join(
                         f"<tr><td>{html.escape(i)}</td><td>{100 * e['median_m']:.2f}</td><td>{100 * e['p90_m']:.2f}</td>"
                         f"<td>{100 * e['share_within']:.1f} %</td></tr>" for i, e in sp["per_scan"].items()
                         if e["median_m"] is not None) + "</table></details>")
    g = doc.get("gaps")
    if g is not None:
        parts.append("<h2>Gaps</h2>")
        parts.append(f"<p class='{'ok' if g['clean'] else 'bad'}'><b>{'No gaps to fix' if g['clean'] else 'Gaps left'}</b>: "
                     f"{len(g['unconnected'])} scan(s) not connected, {g['failed_hop_pairs']} pair(s) within the hop "
                     f"limit failed, {100 * g['target_cells_reconstructed']:.1f} % of the target cells reconstructed "
                     f"({g['unreconstructed_regions']} region(s), {g['unreconstructed_area_m2']:.2f} m2, worth a scan "
                     "each" + (f"; under the registered clouds: {100 * g['target_cells_covered_by_clouds']:.1f} %"
                               if g.get("target_cells_covered_by_clouds") is not None else "")
                     + f"), {g['wall_holes']} hole(s) in walls (gaps.json; scanbot replan plans the scans that fix "
                     "them)</p>")
        parts.append(img("gaps", "gaps", "80%"))
    if doc.get("rounds"):
        parts.append("<h2>Close-the-loop rounds</h2><table><tr><th>round</th><th>scans before</th>"
                     "<th>connected</th><th>hop pairs rejected</th><th>target cells reconstructed</th>"
                     "<th>scans added (link / cover)</th><th>connected after</th><th>reconstructed after</th></tr>")
        for rd in doc["rounds"]:
            b, a = rd["before"], rd.get("after") or {}
            pct = lambda v: "–" if v is None else f"{100 * v:.1f} %"  # noqa: E731
            parts.append(f"<tr><td>{rd['round']}</td><td>{b['scans']}</td><td>{b['connected']}</td>"
                         f"<td>{b['hop_pairs_rejected']}</td><td>{pct(b['target_cells_reconstructed'])}</td>"
                         f"<td>{rd.get('scans_added', '–')} ({rd.get('link_viewpoints', 0)} / {rd.get('cover_viewpoints', 0)})</td>"
                         f"<td>{a.get('connected', '–')}</td><td>{pct(a.get('target_cells_reconstructed'))}</td></tr>")
        parts.append("</table>")
    timings = {**doc.get("stages_s", {})}
    if r:
        timings.update({f"recon: {k[:-2]}": t for k, t in r["timings_s"].items()})
    if timings:
        parts.append("<h2>Timings (s)</h2>" + _table(list(timings.items())))
    parts.append("<p style='color:#777;font-size:12px'>Definitions: docs/formats.md, section Report.</p></body></html>")
    return "\n".join(parts)
