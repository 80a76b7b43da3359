"""``report.html``: the plan as a page a surgeon reads -- where to drill (each bone's insertion in
clinical terms and mm, the tunnel, the expected force match, the warnings), the pictures, the tables,
the solver's evidence and the provenance (tool version, date, input files with SHA-256, mode, every
parameter); self-contained (no network, works from a file:// URL), printable, and interactive: a
click on either region map shows the graft force curve of that insertion at once (report_js)."""

from __future__ import annotations

import base64
import datetime
import html
import json

import numpy as np

from .report_js import SCRIPT

STYLE = """
body{font-family:system-ui,sans-serif;max-width:72em;margin:1.5em auto;padding:0 1em;color:#111}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}.drill{font-size:1.05em}.warn{color:#8a3b00}
.maps{display:flex;flex-wrap:wrap;gap:1.5em}.maps svg{border:1px solid #ccc;background:#fff;cursor:crosshair}
img{max-width:100%}figure{margin:1em 0}small{color:#555}
@media print{.interactive{display:none}body{max-width:none;margin:0}h2{page-break-after:avoid}figure,table{page-break-inside:avoid}}
"""


def _e(x) -> str:
    return html.escape(str(x))


def _table(header, rows, left=1) -> str:
    head = "".join(f'<th class="{"l" if i < left else ""}">{_e(h)}</th>' for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{"l" if i < left else ""}">{_e(v)}</td>' for i, v in enumerate(r)) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _f(v, spec=".2f"):
    return "n/a" if v is None else format(v, spec)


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
    rms = doc["objective"]["rms_force_error_N"]
    out = [f'<p class="drill">Drill here ({_e(doc["frame"])}; mode <b>{_e(doc["mode"])}</b>):</p>',
           _table(["bone", "insertion [mm]", "clinical position", "tunnel"], rows, left=3),
           f"<p>Expected force match: RMS force error <b>{_f(rms)} N</b> against {_e(doc['reference'])}, "
           f"deviation J = {doc['deviation']:.4g}.</p>"]
    if c.get("roof_clearance_mm") is not None:
        out.append(f"<p>Roof clearance in full extension: {c['roof_clearance_mm']:.2f} mm "
                   f"(native insertions {_f(c.get('native_roof_clearance_mm'))} mm).</p>")
    if doc["warnings"]:
        out.append("<ul>" + "".join(f'<li class="warn">{_e(w)}</li>' for w in doc["warnings"]) + "</ul>")
    return "".join(out)


def _forces(doc) -> str:
    n = len(doc["flexion_deg"])
    g = doc["graft_force_N"] or [None] * n
    rows = [[f"{d:g}", _f(a), f"{b:.2f}", "" if a is None else f"{a - b:.2f}"]
            for d, a, b in zip(doc["flexion_deg"], g, doc["reference_force_N"])]
    header = ["flexion [deg]", "graft [N]", "reference [N]", "difference [N]"]
    if doc.get("compliant"):
        c = doc["compliant"]
        att = c["graft_att_mm"] or [None] * n
        rows = [r + [_f(a), f"{b:.2f}"] for r, a, b in zip(rows, att, c["intact_att_mm"])]
        header += ["graft ATT [mm]", "intact ATT [mm]"]
    return _table(header, rows)


def _evidence(doc) -> str:
    s, pe = doc["solver"], doc["placement_error"]
    cands = [[c["name"], _f(c["deviation"], ".4g"), _f(c.get("rms_force_error_N")), "ok" if c["success"] else c["message"]]
             for c in doc["candidates"]]
    out = [_table(["starts", "succeeded", "distinct optima", "best J", "best screened J", "plan is"],
                  [[s["starts"], s["succeeded"], len(s["distinct_optima"]), _f(s["best"], ".4g"), _f(s["best_screened"], ".4g"),
                    "the best screened pair" if s["fallback_to_screening"] else "IPOPT's optimum"]], left=0),
           _table(["drilling error", "mean J", "worst J", "outside (tibia)", "outside (femur)"],
                  [[f"{pe['radius_mm']:g} mm disc", _f(pe["mean"], ".4g"), _f(pe["worst"], ".4g"),
                    f"{pe['outside_region_fraction_tibial']:.0%}", f"{pe['outside_region_fraction_femoral']:.0%}"]])]
    if cands:
        out.append("<h3>Candidates compared</h3>" + _table(["candidate", "J", "RMS [N]", "status"], cands))
    return "".join(out)


def _provenance(doc) -> str:
    p = doc.get("provenance", {})
    files = [[f["role"], f["path"], f["sha256"]] for f in p.get("files", [])]
    params = [[k, json.dumps(v)] for k, v in sorted(p.get("parameters", {}).items())]
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"<p>aclplan {_e(p.get('version', '?'))}, {_e(now)}, mode {_e(doc['mode'])}, knee {_e(doc['knee'])}.</p>"
            + _table(["input", "file", "SHA-256"], files, left=3) + _table(["parameter", "value"], params, left=2))


def _data(result) -> str:
    regions = {}
    for pic, which, nat in zip(result.regions, ("tibial", "femoral"), result.native_uv):
        regions[which] = {"outline": np.asarray(pic.outline_uv).tolist(),
                          "exclusions": [np.asarray(e).tolist() for e in pic.exclusions_uv], "native_uv": np.asarray(nat).tolist()}
    plan = {"tibial_uv": result.tibial_uv.tolist(), "femoral_uv": result.femoral_uv.tolist(),
            "force_N": None if result.graft.force is None else result.graft.force.tolist()}
    text = json.dumps({"explore": result.explore, "regions": regions, "plan": plan}, allow_nan=False)
    return text.replace("</", "<\\/")


def page(result, doc, pngs: dict) -> str:
    imgs = "".join(f'<figure><img alt="{_e(n)}" src="data:image/png;base64,{base64.b64encode(b).decode()}">'
                   f"<figcaption>{_e(n)}</figcaption></figure>" for n, b in pngs.items())
    explore = ('<section class="interactive"><h2>What if I drill here?</h2><p>Click a point on either map (u along the '
               'native footprint\'s long axis, v across it; red: native insertion and excluded areas, blue: the plan); the '
               'other bone stays at the plan.  <span id="explore-note"></span>.</p><div class="maps">'
               '<div><b>tibia</b> <span id="explore-uv-tibial"></span><br><svg id="map-tibial" width="300" height="300" '
               'viewBox="0 0 300 300"></svg></div><div><b>femur</b> <span id="explore-uv-femoral"></span><br>'
               '<svg id="map-femoral" width="300" height="300" viewBox="0 0 300 300"></svg></div></div>'
               '<p>Graft force of the clicked pair: <b id="explore-rms"></b> (computed in <span id="explore-ms">0</span> ms)</p>'
               '<svg id="explore-chart" width="520" height="260" viewBox="0 0 520 260"></svg>'
               '<table id="explore-table"><thead><tr><th>flexion [deg]</th><th>graft [N]</th><th>reference [N]</th>'
               '<th>difference [N]</th></tr></thead><tbody></tbody></table></section>')
    return ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>ACL graft plan: {_e(doc['case'])}</title><style>{STYLE}</style></head><body>"
            f"<h1>ACL graft plan: {_e(doc['case'])}</h1><h2>Summary</h2>{_drill(doc)}{explore}"
            f"<h2>Pictures</h2>{imgs}<h2>Graft force, intact vs graft</h2>{_forces(doc)}"
            f"<h2>Solver evidence</h2>{_evidence(doc)}<h2>Provenance</h2>{_provenance(doc)}"
            f'<script type="application/json" id="plan-data">{_data(result)}</script><script>{SCRIPT}</script>'
            "</body></html>\n")
