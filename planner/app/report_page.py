"""``report.html``: the plan as a page a surgeon reads.  The first screen (and the printout's first page):
the verdict -- ACCEPTABLE or NOT ACCEPTABLE, the knee's side, the clinical reasons ranked with their
numbers -- and the case's identification; then where to drill (only for an acceptable plan: each bone's
insertion in clinical terms and mm, the tunnel), every clinical check, the recommendation and its
near-optimal zone, the interactive maps, the pictures with their captions, the tables, the model's
diagnostics, the solver's evidence and the provenance (tool version, date, input files with SHA-256,
every parameter in mm, deg and N).  Self-contained (no network, works from a file:// URL), printable,
and interactive: a click on either map places that bone's tunnel there and shows the graft force curve
of that pair at once (report_js)."""

from __future__ import annotations

import base64
import datetime
import html
import json

import numpy as np

from .plan_text import equivalent_fixations_text, search_label
from .report_js import SCRIPT

STYLE = """
body{font-family:system-ui,sans-serif;max-width:72em;margin:1.5em auto;padding:0 1em;color:#111}
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}.drill{font-size:1.05em}.warn{color:#8a3b00}
.verdict{font-size:1.5em;font-weight:bold;padding:.5em .8em;border-radius:.3em;margin:.5em 0}
.verdict.ok{background:#dff2df;border:2px solid #2a7a2a}.verdict.bad{background:#f8dcdc;border:2px solid #a33}
.side{font-size:1.2em;font-weight:bold;letter-spacing:.05em}.pass{color:#2a7a2a}.fail{color:#a33;font-weight:bold}
.maps{display:flex;flex-wrap:wrap;gap:1.5em}.maps>div{width:390px}.maps svg{border:1px solid #ccc;background:#fff;cursor:crosshair}
img{max-width:100%}figure{margin:1em 0}figcaption{font-size:.95em;color:#333;max-width:60em}small{color:#555}
.legend span{display:inline-block;margin-right:1.2em}.legend i{display:inline-block;width:1.6em;height:.25em;vertical-align:middle;margin-right:.3em}
@media print{.interactive{display:none}body{max-width:none;margin:0;font-size:10pt}h2{page-break-after:avoid}
figure,table{page-break-inside:avoid}.firstpage{page-break-after:always}}
"""

CAPTIONS = {
    "forces.png": "Graft force over flexion at the recommended insertions (and at the native insertions and any candidates) "
                  "against the reference force; in compliant mode also the anterior tibial translation under the drawer, "
                  "intact knee against reconstructed.",
    "regions.png": "Where to drill, in millimetres on the bone with the clinical percentage grid over it.  Top: the tibial "
                   "plateau from above, anterior up (medial and lateral marked; the axis runs from medial).  Bottom: the "
                   "femoral notch's lateral wall as on a lateral radiograph, Blumensaat's line on top, the Bernard-Hertel "
                   "grid.  Each with the allowed region, the excluded native footprint, the bone's limits, the near-optimal "
                   "zone, the recommended tunnel at its true diameter with the drilling-error disc, the point optimum and "
                   "the screened deviation (colour: the best deviation J any partner insertion reaches).",
    "isometry.png": "How much the graft's length changes over flexion (max - min, intact motion) for each femoral insertion "
                    "of the region, with the tibial insertion at the recommendation.",
}


def _e(x) -> str:
    return html.escape(str(x))


def _table(header, rows, left=1) -> str:
    head = "".join(f'<th class="{"l" if i < left else ""}">{_e(h)}</th>' for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{"l" if i < left else ""}">{v}</td>' for i, v in enumerate(r)) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _f(v, spec=".2f"):
    return "n/a" if v is None else format(v, spec)


def _verdict(doc) -> str:
    v = doc["verdict"]
    head = (f'<div class="verdict {"ok" if v["acceptable"] else "bad"}" id="verdict">{_e(v["status"])}'
            f' &mdash; <span class="side">{_e(v["side"])} knee</span></div>')
    if v["acceptable"]:
        return head + "<p>Every clinical check passed (below).</p>"
    items = "".join(f"<li>{_e(r['text'])}</li>" for r in v["reasons"])
    return head + f'<p class="fail">Do not drill this plan:</p><ol id="reasons">{items}</ol>'


def _ident(doc) -> str:
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    rows = [["case", _e(doc["case"])], ["knee", f"{_e(doc['knee'])} ({_e(doc['side'].upper())})"],
            ["mode", _e(doc["mode"])]] + [[_e(k), _e(v)] for k, v in (doc.get("patient") or {}).items()] + \
        [["planned", _e(now)]]
    return _table(["identification", ""], rows, left=2)


def _drill(doc) -> str:
    c = doc.get("clinical") or {}
    t, f = doc["tibial_insertion_tibia_mm"], doc["femoral_insertion_femur_mm"]
    tun = doc["tunnel"]
    rows = [["tibia", f"[{t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}]",
             (f"{c['tibial']['ap_depth_percent_from_anterior']:.1f} % of the AP plateau depth from anterior, "
              f"{c['tibial']['ml_width_percent_from_medial']:.1f} % of the ML width from medial") if c else "no landmarks",
             f"{tun['diameter_mm']:g} mm"],
            ["femur", f"[{f[0]:.2f}, {f[1]:.2f}, {f[2]:.2f}]",
             (f"{c['femoral']['depth_percent_from_deep']:.1f} % depth along Blumensaat's line from the deep border, "
              f"{c['femoral']['height_percent_from_blumensaat']:.1f} % of the notch height") if c else "no landmarks",
             f"{tun.get('femoral_diameter_mm', tun['diameter_mm']):g} mm"]]
    title = ("Drill here" if doc["verdict"]["acceptable"] else "The plan (not acceptable: see the reasons above)")
    out = [f'<p class="drill"><b>{title}</b> ({_e(doc["frame"])}; mode <b>{_e(doc["mode"])}</b>):</p>',
           _table(["bone", "insertion [mm]", "clinical position", "tunnel"], rows, left=3),
           f"<p>Expected force match: RMS force error <b>{_f(doc['objective']['rms_force_error_N'])} N</b> against "
           f"{_e(doc['reference'])}, deviation J = {doc['deviation']:.4g}.</p>"]
    if doc.get("compliant"):
        out.append(_compliant(doc))
    return "".join(out)


def _compliant(doc) -> str:
    c = doc["compliant"]
    g, i = c["graft_att_mm"], c["intact_att_mm"]
    fix = f"fixed with <b>{c['pretension_N']:.1f} N</b> at <b>{c['fixation_deg']:.1f} deg</b>" + (
        " (chosen by the optimiser)" if c["decided_by_optimiser"] else "")
    same = equivalent_fixations_text(c)
    same = f"  {_e(same[0].upper() + same[1:])}." if same else ""
    if g is None:
        return f"<p>Graft {c['graft_stiffness_N_per_mm']:g} N/mm, {fix}; its laxity could not be computed.{same}</p>"
    d = np.array(g) - np.array(i)
    return (f"<p>Graft {c['graft_stiffness_N_per_mm']:g} N/mm, {fix}.{same}  Anterior tibial translation under the drawer: "
            f"intact {min(i):.2f}-{max(i):.2f} mm, reconstructed {min(g):.2f}-{max(g):.2f} mm; laxity restored within "
            f"<b>{np.max(np.abs(d)):.2f} mm</b> (RMS {np.sqrt(np.mean(d ** 2)):.2f} mm; the graft "
            f"{'over-constrains' if np.mean(d) < 0 else 'leaves'} the knee {abs(np.mean(d)):.2f} mm "
            f"{'tighter' if np.mean(d) < 0 else 'looser'} on average).</p>")


def _checks(doc) -> str:
    rows = []
    for c in doc["verdict"]["checks"]:
        state = '<span class="pass">passed</span>' if c["passed"] else (
            '<span class="fail">not checked</span>' if c["passed"] is None else '<span class="fail">FAILED</span>')
        value = "n/a" if c["value"] is None else f"{c['value']:.2f} {c['unit']}"
        limit = "" if c["limit"] is None else f"{c['limit']:g} {c['unit']}"
        rows.append([_e(c["label"]), _e(c["text"]), value, limit, state])
    return _table(["criterion", "detail", "value", "limit", ""], rows, left=2)


def _recommendation(doc) -> str:
    z, o = doc.get("near_optimal_zone"), doc.get("point_optimum") or {}
    if not z:
        return "<p>The recommendation is the point optimum (recommendation = \"optimum\").</p>"
    e = z.get("expected_under_landmark_error")
    out = [f"<p>Recommended: {_e(z['method'])}.  The near-optimal zone (insertions within {z['tolerance_N']:g} N RMS of the "
           f"best, {z['best_rms_N']:.2f} N, every limit kept: {z['pairs']} sampled pairs) spans "
           f"{z['extent_from_recommendation_mm'][0]:.1f} mm on the tibia and {z['extent_from_recommendation_mm'][1]:.1f} mm on "
           "the femur around the recommendation.</p>"]
    rows = [["recommended", _f(z["recommended_rms_N"]), _f(e and e["recommended_rms_N"])]]
    if o:
        rows.append(["point optimum", _f(o["rms_force_error_N"]), _f(e and e["optimum_rms_N"])])
    head = ["insertions", "RMS force error [N]",
            f"expected under {e['sigma_mm']:g} mm landmark error [N] ({e['knees'] - e['failed']} knees)" if e else "expected"]
    return "".join(out) + _table(head, rows)


def _forces(doc) -> str:
    n = len(doc["flexion_deg"])
    g = doc["graft_force_N"] or [None] * n
    dl = doc.get("graft_length_change_mm") or [None] * n
    rows = [[f"{d:g}", _f(a), f"{b:.2f}", "" if a is None else f"{a - b:.2f}", _f(x)]
            for d, a, b, x in zip(doc["flexion_deg"], g, doc["reference_force_N"], dl)]
    header = ["flexion [deg]", "graft [N]", "reference [N]", "difference [N]", "graft length change [mm]"]
    if doc.get("compliant"):
        c = doc["compliant"]
        att = c["graft_att_mm"] or [None] * n
        rows = [r[:4] + [_f(a), f"{b:.2f}"] for r, a, b in zip(rows, att, c["intact_att_mm"])]
        header = header[:4] + ["graft ATT [mm]", "intact ATT [mm]"]
    return _table(header, rows)


def _evidence(doc) -> str:
    s, pe = doc["solver"], doc["placement_error"]
    cands = [[_e(c["name"]), _f(c["deviation"], ".4g"), _f(c.get("rms_force_error_N")), "ok" if c["success"] else _e(c["message"])]
             for c in doc["candidates"]]
    out = [_table(["starts", "succeeded", "distinct optima", "best J", "best screened J", "point optimum is"],
                  [[s["starts"], s["succeeded"], len(s["distinct_optima"]), _f(s["best"], ".4g"), _f(s["best_screened"], ".4g"),
                    "the best screened pair" if s["fallback_to_screening"] else f"the {search_label(s)} optimum"]], left=0),
           _table(["drilling error", "mean J", "worst J", "outside (tibia)", "outside (femur)"],
                  [[f"{pe['radius_mm']:g} mm disc", _f(pe["mean"], ".4g"), _f(pe["worst"], ".4g"),
                    f"{pe['outside_region_fraction_tibial']:.0%}", f"{pe['outside_region_fraction_femoral']:.0%}"]])]
    if cands:
        out.append("<h3>Candidates compared</h3>" + _table(["candidate", "J", "RMS [N]", "status"], cands))
    return "".join(out)


def _provenance(doc) -> str:
    p = doc.get("provenance", {})
    files = [[_e(f["role"]), _e(f["path"]), _e(f["sha256"])] for f in p.get("files", [])]
    params = [[_e(k), _e(_plain(v))] for k, v in sorted(p.get("parameters", {}).items())]
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"<p>aclplan {_e(p.get('version', '?'))}, {_e(now)}, mode {_e(doc['mode'])}, knee {_e(doc['knee'])}.</p>"
            + _table(["input", "file", "SHA-256"], files, left=3) + _table(["parameter (mm, deg, N)", "value"], params, left=2))


def _plain(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.9g}"
    if isinstance(v, list):
        return ", ".join(_plain(x) for x in v) if v else "-"
    return str(v)


def _diagnostics(doc) -> str:
    items = doc["cautions"] + doc["diagnostics"]
    return "<ul>" + "".join(f'<li class="warn">{_e(w)}</li>' for w in items) + "</ul>" if items else "<p>none</p>"


def page(result, doc, pngs: dict) -> str:
    from .report_data import page_data

    imgs = "".join(f'<figure><img alt="{_e(n)}" src="data:image/png;base64,{base64.b64encode(b).decode()}">'
                   f"<figcaption><b>{_e(n)}</b>: {_e(CAPTIONS.get(n, ''))}</figcaption></figure>" for n, b in pngs.items())
    explore = ('<section class="interactive"><h2>What if I drill here?</h2><p>Click either map to place that bone\'s tunnel '
               'there (the other bone stays as it is); the maps are drawn as in the pictures (mm, the clinical grid). '
               '<span id="explore-note"></span></p><div class="maps">'
               '<div><b>tibia</b> <span id="explore-uv-tibial"></span><br><span id="explore-fit-tibial"></span><br>'
               '<svg id="map-tibial" width="380" height="340" viewBox="0 0 380 340"></svg></div>'
               '<div><b>femur</b> <span id="explore-uv-femoral"></span><br><span id="explore-fit-femoral"></span><br>'
               '<svg id="map-femoral" width="380" height="340" viewBox="0 0 380 340"></svg></div></div>'
               '<p>Graft force of the pair: <b id="explore-rms"></b> (computed in <span id="explore-ms">0</span> ms)</p>'
               '<svg id="explore-chart" width="560" height="300" viewBox="0 0 560 300"></svg>'
               '<div class="legend"><span><i style="background:#000"></i>reference</span><span><i style="background:#1f5fbf">'
               '</i>plan (dashed)</span><span><i style="background:#d46a00"></i>this pair</span></div>'
               '<table id="explore-table"><thead><tr><th>flexion [deg]</th><th>graft [N]</th><th>reference [N]</th>'
               '<th>difference [N]</th></tr></thead><tbody></tbody></table></section>')
    data = json.dumps(page_data(result, doc), allow_nan=False).replace("</", "<\\/")
    return ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>ACL graft plan: {_e(doc['case'])}</title><style>{STYLE}</style></head><body>"
            f'<section class="firstpage"><h1>ACL graft plan: {_e(doc["case"])}</h1>{_verdict(doc)}{_ident(doc)}{_drill(doc)}'
            f"<h2>Clinical checks</h2>{_checks(doc)}</section>"
            f"<h2>Recommendation and near-optimal zone</h2>{_recommendation(doc)}{explore}"
            f"<h2>Pictures</h2>{imgs}<h2>Graft force, intact vs graft</h2>{_forces(doc)}"
            f"<h2>Model diagnostics and cautions</h2><p><small>What the model reports about itself (not clinical reasons)."
            f"</small></p>{_diagnostics(doc)}"
            f"<h2>Solver evidence</h2>{_evidence(doc)}<h2>Provenance</h2>{_provenance(doc)}"
            f'<script type="application/json" id="plan-data">{data}</script><script>{SCRIPT}</script>'
            "</body></html>\n")
