"""The report page's script: maps of both bones, drawn as regions.png draws them (mm on the bone, the
clinical grid, anatomical labels, a scale), that answer a click by placing that bone's tunnel there.

* the tunnel, not the point: the clicked centre's tunnel disc is tested against the region exactly as
  the planner tests it (signed distances to the outline's ellipse or polygon, the bone's clips, the
  excluded areas; the same tolerances), and where it does not fit the page says what it breaches and
  by how much of its area (400 evenly spread points of the disc, as the planner counts);
* the forces: in native mode the clicked pair's own curve (the reciprocity closed form at every angle,
  from the embedded screws); in the other modes the plan's own curve at the plan, else the nearest
  screened pair's, saying which pair that is and how far it lies from the click;
* at load the page shows the plan itself: its curve, RMS and J equal to the summary's.

Plain JavaScript, no libraries, no network."""

SCRIPT = r"""
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("plan-data").textContent);
  var X = D.explore, state = {tibial: D.plan.tibial_uv.slice(), femoral: D.plan.femoral_uv.slice()};
  var NS = "http://www.w3.org/2000/svg", W = 380, H = 340, PAD = 34, TOL = 1e-9, EPS = 1e-9;

  function el(tag, attrs, parent) {
    var e = document.createElementNS(NS, tag);
    for (var k in attrs) { e.setAttribute(k, attrs[k]); }
    if (parent) { parent.appendChild(e); }
    return e;
  }
  // -- exact geometry, as planner.planning.apertures and .shapes compute it ----------------------
  function ellipseSD(s, uv) {
    var ax = s.axis, c = s.centre, du = uv[0] - c[0], dv = uv[1] - c[1];
    var q0 = ax[0] * du + ax[1] * dv, q1 = -ax[1] * du + ax[0] * dv, a = s.semi_axes[0], b = s.semi_axes[1];
    var e0, e1, y0, y1;
    if (a >= b) { e0 = a; e1 = b; y0 = Math.abs(q0); y1 = Math.sqrt(q1 * q1 + EPS * EPS); }
    else { e0 = b; e1 = a; y0 = Math.abs(q1); y1 = Math.sqrt(q0 * q0 + EPS * EPS); }
    var t = -e1 * e1 + e1 * y1;
    for (var i = 0; i < 200; i++) {
      var r0 = e0 * y0 / (t + e0 * e0), r1 = e1 * y1 / (t + e1 * e1);
      var f = r0 * r0 + r1 * r1 - 1, df = -2 * (r0 * r0 / (t + e0 * e0) + r1 * r1 / (t + e1 * e1)), step = f / df;
      t -= step;
      if (Math.abs(step) <= 1e-15 * (1 + Math.abs(t))) { break; }
    }
    var x0 = e0 * e0 * y0 / (t + e0 * e0), x1 = e1 * e1 * y1 / (t + e1 * e1);
    return (t < 0 ? -1 : t > 0 ? 1 : 0) * Math.sqrt((y0 - x0) * (y0 - x0) + (y1 - x1) * (y1 - x1));
  }
  function polySD(v, uv) {
    var best = Infinity, inside = false;
    for (var i = 0, j = v.length - 1; i < v.length; j = i++) {
      var a = v[j], b = v[i], ab0 = b[0] - a[0], ab1 = b[1] - a[1];
      var s = Math.max(0, Math.min(1, ((uv[0] - a[0]) * ab0 + (uv[1] - a[1]) * ab1) / (ab0 * ab0 + ab1 * ab1)));
      var d0 = uv[0] - a[0] - s * ab0, d1 = uv[1] - a[1] - s * ab1;
      best = Math.min(best, Math.sqrt(d0 * d0 + d1 * d1));
      if ((a[1] > uv[1]) !== (b[1] > uv[1]) && uv[0] < a[0] + (uv[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])) { inside = !inside; }
    }
    return inside ? -best : best;
  }
  function sd(shape, uv) { return shape.kind === "ellipse" ? ellipseSD(shape, uv) : polySD(shape.vertices, uv); }
  function clipGap(c, uv) { return c.normal[0] * uv[0] + c.normal[1] * uv[1] - c.offset; }
  function fits(S, uv, r, tol) {
    if (sd(S.base, uv) > -r + tol) { return false; }
    for (var i = 0; i < S.clips.length; i++) { if (clipGap(S.clips[i], uv) > -r + tol) { return false; } }
    for (var k = 0; k < S.exclusions.length; k++) { if (sd(S.exclusions[k], uv) < r - tol) { return false; } }
    return true;
  }
  function breach(which, uv) {  // what the tunnel centred at uv breaches, by the share of its area
    var S = X.shapes[which], r = S.radius;
    if (fits(S, uv, r, TOL)) { return {inside: true, text: "the " + (2e3 * r).toFixed(0) + " mm tunnel lies inside its region"}; }
    var n = 400, out = 0, causes = {}, ga = Math.PI * (3 - Math.sqrt(5));
    function add(k) { causes[k] = (causes[k] || 0) + 1; }
    for (var k = 0; k < n; k++) {
      var rr = r * Math.sqrt(k / (n - 1)), p = [uv[0] + rr * Math.cos(k * ga), uv[1] + rr * Math.sin(k * ga)], bad = false;
      if (sd(S.base, p) > 1e-12) { add("the allowed area's outline"); bad = true; }
      S.clips.forEach(function (c) { if (clipGap(c, p) > 1e-12) { add(c.label); bad = true; } });
      S.exclusions.forEach(function (e, j) { if (sd(e, p) < -1e-12) { add(S.exclusion_labels[j] + " (excluded)"); bad = true; } });
      if (bad) { out++; }
    }
    var parts = Object.keys(causes).map(function (c) { return c + " by " + Math.round(100 * causes[c] / n) + " %"; });
    return {inside: false, fraction: out / n, text: "the " + (2e3 * r).toFixed(0) + " mm tunnel breaches " +
      (parts.join(", ") || "its region's edge") + " (" + Math.round(100 * out / n) + " % of it outside)"};
  }
  // -- forces --------------------------------------------------------------------------------------
  function bone(which, uv) {
    var p = X.planes[which], out = [0, 0, 0];
    for (var i = 0; i < 3; i++) { out[i] = p.origin[i] + uv[0] * p.e_u[i] + uv[1] * p.e_v[i]; }
    return out;
  }
  function nativeForces(t, f) {  // the reciprocity closed form of the native batch, angle by angle
    return X.screws.map(function (s) {
      var x = [0, 0, 0], d = [0, 0, 0], v = [0, 0, 0], i, j;
      for (i = 0; i < 3; i++) { x[i] = s.p[i]; for (j = 0; j < 3; j++) { x[i] += s.R[i][j] * t[j]; } }
      for (i = 0; i < 3; i++) { d[i] = f[i] - x[i]; }
      v[0] = s.a[0] + s.omega[1] * x[2] - s.omega[2] * x[1];
      v[1] = s.a[1] + s.omega[2] * x[0] - s.omega[0] * x[2];
      v[2] = s.a[2] + s.omega[0] * x[1] - s.omega[1] * x[0];
      var len = Math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
      return s.scale * len / (d[0] * v[0] + d[1] * v[1] + d[2] * v[2]);
    });
  }
  function dist(a, b) { return Math.sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1])); }
  function nearest(list, uv) {
    var best = 0, bd = Infinity;
    list.forEach(function (q, k) { var d = dist(q, uv); if (d < bd) { bd = d; best = k; } });
    return best;
  }
  function atPlan() { return dist(state.tibial, D.plan.tibial_uv) < 1e-12 && dist(state.femoral, D.plan.femoral_uv) < 1e-12; }
  function forces() {
    if (atPlan() && D.plan.force_N) { return {f: D.plan.force_N, note: "the plan itself (the summary's curve)"}; }
    if (X.screws) { return {f: nativeForces(bone("tibial", state.tibial), bone("femoral", state.femoral)), note: "this pair, exact (reciprocity closed form)"}; }
    var g = X.grid, i = nearest(g.tibial_uv, state.tibial), j = nearest(g.femoral_uv, state.femoral);
    var k = i * g.n_femoral + j, skipped = (g.not_evaluated || []).indexOf(k) >= 0;
    return {f: g.force_N[k], note: (skipped ? "the nearest screened pair breaks the roof limit and was not evaluated (" +
      X.mode + " mode), " : "not this pair: the nearest screened pair answers (" + X.mode + " mode), ") +
      (1e3 * dist(g.tibial_uv[i], state.tibial)).toFixed(1) + " mm from the click on the tibia and " +
      (1e3 * dist(g.femoral_uv[j], state.femoral)).toFixed(1) + " mm on the femur"};
  }
  // -- maps in the clinical view (mm, as regions.png) -------------------------------------------------
  function toView(V, uv) { return [V.A[0][0] * uv[0] + V.A[0][1] * uv[1] + V.b[0], V.A[1][0] * uv[0] + V.A[1][1] * uv[1] + V.b[1]]; }
  function fromView(V, p) {
    var a = V.A[0][0], b = V.A[0][1], c = V.A[1][0], d = V.A[1][1], det = a * d - b * c, x = p[0] - V.b[0], y = p[1] - V.b[1];
    return [(d * x - b * y) / det, (-c * x + a * y) / det];
  }
  function circleUV(uv, r) {
    var out = [];
    for (var k = 0; k < 48; k++) { out.push([uv[0] + r * Math.cos(2 * Math.PI * k / 48), uv[1] + r * Math.sin(2 * Math.PI * k / 48)]); }
    return out;
  }
  function map(which) {
    var V = D.views[which], G = D.draw[which], S = X.shapes[which], svg = document.getElementById("map-" + which);
    var pts = G.outline.map(function (q) { return toView(V, q); });  // the view: the region and a margin
    var lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
    pts.forEach(function (q) { for (var k = 0; k < 2; k++) { lo[k] = Math.min(lo[k], q[k]); hi[k] = Math.max(hi[k], q[k]); } });
    lo = [lo[0] - 6, lo[1] - 6]; hi = [hi[0] + 6, hi[1] + 8];
    var s = Math.min((W - 2 * PAD) / (hi[0] - lo[0]), (H - 2 * PAD) / (hi[1] - lo[1]));
    var T = {x: function (x) { return V.flip ? W - PAD - (x - lo[0]) * s : PAD + (x - lo[0]) * s; }, y: function (y) { return H - PAD - (y - lo[1]) * s; }};
    T.back = function (sx, sy) { return [lo[0] + (V.flip ? (W - PAD - sx) : (sx - PAD)) / s, lo[1] + (H - PAD - sy) / s]; };
    function path(list, closed) {
      return list.map(function (q, k) { return (k ? "L" : "M") + T.x(q[0]).toFixed(2) + " " + T.y(q[1]).toFixed(2); }).join(" ") + (closed ? " Z" : "");
    }
    function uvPath(list) { return path(list.map(function (q) { return toView(V, q); }), true); }
    V.grid.forEach(function (q) {  // the clinical percentage grid
      var x = q / 100 * V.size[0], y = -q / 100 * V.size[1];
      el("line", {x1: T.x(x), y1: T.y(lo[1]), x2: T.x(x), y2: T.y(hi[1]), stroke: "#ddd"}, svg);
      el("line", {x1: T.x(lo[0]), y1: T.y(y), x2: T.x(hi[0]), y2: T.y(y), stroke: "#ddd"}, svg);
      el("text", {x: T.x(x), y: T.y(hi[1]) + 22, "font-size": 9, fill: "#777", "text-anchor": "middle"}, svg).textContent = q + "%";
      el("text", {x: T.x(hi[0]) - (V.flip ? -2 : 2), y: T.y(y) - 2, "font-size": 9, fill: "#777", "text-anchor": V.flip ? "start" : "end"}, svg).textContent = q + "%";
    });
    V.lines.forEach(function (l, k) { el("path", {d: path(l, false), fill: "none", stroke: k === 0 ? "#555" : "#888", "stroke-width": k === 0 && l.length === 2 ? 3 : 1, "stroke-dasharray": k > 0 ? "4,3" : ""}, svg); });
    el("path", {d: uvPath(G.outline), fill: "#e8f4e8", "fill-opacity": 0.6, stroke: "#2a7a2a"}, svg);
    G.exclusions.forEach(function (e) { el("path", {d: uvPath(e), fill: "#f4d8d8", stroke: "#a33", "stroke-dasharray": "3,2"}, svg); });
    G.zone.forEach(function (q) { var p = toView(V, q); el("rect", {x: T.x(p[0]) - 1.5, y: T.y(p[1]) - 1.5, width: 3, height: 3, fill: "#e07000", "fill-opacity": 0.6}, svg); });
    var nat = toView(V, G.native);
    el("path", {d: "M" + (T.x(nat[0]) - 4) + " " + (T.y(nat[1]) - 4) + " l8 8 m0 -8 l-8 8", stroke: "#a33", "stroke-width": 2}, svg);
    el("path", {d: uvPath(circleUV(D.plan[which + "_uv"], S.radius)), fill: "#1f5fbf", "fill-opacity": 0.25, stroke: "#1f5fbf"}, svg);
    el("path", {d: uvPath(circleUV(D.plan[which + "_uv"], D.placement_radius)), fill: "none", stroke: "#333", "stroke-dasharray": "2,2"}, svg);
    if (G.optimum) { var o = toView(V, G.optimum); el("circle", {cx: T.x(o[0]), cy: T.y(o[1]), r: 3.5, fill: "none", stroke: "#a0a", "stroke-width": 1.5}, svg); }
    var pick = el("path", {d: uvPath(circleUV(state[which], S.radius)), fill: "none", stroke: "#000", "stroke-width": 2, id: "pick-" + which}, svg);
    var E = V.labels, left = V.flip ? E.right : E.left, right = V.flip ? E.left : E.right;  // the bone's directions
    if (E.top) {
      el("text", {x: W / 2, y: 14, "font-size": 11, "text-anchor": "middle", "font-weight": "bold"}, svg).textContent = E.top;
      el("text", {x: W / 2, y: H - 20, "font-size": 11, "text-anchor": "middle", "font-weight": "bold"}, svg).textContent = E.bottom;
      el("text", {x: 26, y: 28, "font-size": 11, "font-weight": "bold"}, svg).textContent = left;
      el("text", {x: W - 6, y: 28, "font-size": 11, "text-anchor": "end", "font-weight": "bold"}, svg).textContent = right;
    }
    el("line", {x1: W - 8 - 10 * s, y1: H - 8, x2: W - 8, y2: H - 8, stroke: "#000", "stroke-width": 2}, svg);  // a 10 mm scale bar
    el("text", {x: W - 8, y: H - 12, "font-size": 10, "text-anchor": "end"}, svg).textContent = "10 mm";
    el("text", {x: 26, y: H - 4, "font-size": 10}, svg).textContent = "x: " + V.axes[0] + (V.flip ? " (drawn reversed: medial on the right)" : "");
    el("text", {x: 12, y: H / 2, "font-size": 10, "text-anchor": "middle", transform: "rotate(-90 12 " + H / 2 + ")"}, svg).textContent = V.axes[1];
    svg.addEventListener("click", function (ev) {
      var t0 = performance.now(), box = svg.getBoundingClientRect();
      var sx = (ev.clientX - box.left) * W / box.width, sy = (ev.clientY - box.top) * H / box.height;
      state[which] = fromView(V, T.back(sx, sy));
      pick.setAttribute("d", uvPath(circleUV(state[which], S.radius)));
      update();
      document.getElementById("explore-ms").textContent = (performance.now() - t0).toFixed(2);
    });
  }
  function ticks(lo, hi, n) {
    var step = Math.pow(10, Math.floor(Math.log10((hi - lo) / n))), out = [];
    [1, 2, 5, 10].some(function (m) { if ((hi - lo) / (step * m) <= n) { step *= m; return true; } return false; });
    for (var v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) { out.push(v); }
    return out;
  }
  function chart(f) {
    var svg = document.getElementById("explore-chart"), Wc = 560, Hc = 300, L = 56, R = 14, Tp = 14, B = 42, degs = X.flexion_deg;
    while (svg.firstChild) { svg.removeChild(svg.firstChild); }
    var vals = X.reference_N.concat(D.plan.force_N || []).concat(f || []).filter(function (v) { return v !== null && isFinite(v); });
    var lo = Math.min(0, Math.min.apply(null, vals)), hi = Math.max.apply(null, vals) * 1.08 + 1e-9;
    var d0 = degs[0], d1 = Math.max(degs[degs.length - 1], d0 + 1e-9);
    function px(d) { return L + (d - d0) / (d1 - d0) * (Wc - L - R); }
    function py(v) { return Hc - B - (v - lo) / (hi - lo) * (Hc - B - Tp); }
    ticks(lo, hi, 6).forEach(function (v) {
      el("line", {x1: L, y1: py(v), x2: Wc - R, y2: py(v), stroke: "#eee"}, svg);
      el("text", {x: L - 6, y: py(v) + 4, "font-size": 11, "text-anchor": "end"}, svg).textContent = v.toFixed(0);
    });
    ticks(d0, d1, 7).forEach(function (d) {
      el("text", {x: px(d), y: Hc - B + 16, "font-size": 11, "text-anchor": "middle"}, svg).textContent = d.toFixed(0);
    });
    el("line", {x1: L, y1: Hc - B, x2: Wc - R, y2: Hc - B, stroke: "#000"}, svg);
    el("line", {x1: L, y1: Tp, x2: L, y2: Hc - B, stroke: "#000"}, svg);
    el("text", {x: (L + Wc - R) / 2, y: Hc - 6, "font-size": 12, "text-anchor": "middle"}, svg).textContent = "flexion [deg]";
    el("text", {x: 14, y: (Tp + Hc - B) / 2, "font-size": 12, "text-anchor": "middle", transform: "rotate(-90 14 " + (Tp + Hc - B) / 2 + ")"}, svg).textContent = "force [N], tension +";
    function line(ys, color, dash) {
      if (!ys) { return; }
      el("polyline", {points: ys.map(function (v, k) { return px(degs[k]).toFixed(1) + "," + py(v).toFixed(1); }).join(" "), fill: "none",
                      stroke: color, "stroke-width": 2, "stroke-dasharray": dash || ""}, svg);
    }
    line(X.reference_N, "#000"); line(D.plan.force_N, "#1f5fbf", "6,3"); line(f, "#d46a00");
  }
  function update() {
    var res = forces(), f = res.f, rows = document.getElementById("explore-table").tBodies[0];
    ["tibial", "femoral"].forEach(function (w) {
      var o = document.getElementById("explore-uv-" + w), uv = state[w], V = D.views[w], p = toView(V, uv), b = breach(w, uv);
      o.setAttribute("data-u", uv[0]); o.setAttribute("data-v", uv[1]);
      o.textContent = p[0].toFixed(1) + " mm, " + (-p[1]).toFixed(1) + " mm" + (V.percent ? " (" + (100 * p[0] / V.size[0]).toFixed(1) + " " +
        V.percent[0] + ", " + (-100 * p[1] / V.size[1]).toFixed(1) + " " + V.percent[1] + ")" : "");
      var fit = document.getElementById("explore-fit-" + w);
      fit.textContent = b.text; fit.className = b.inside ? "pass" : "fail"; fit.setAttribute("data-inside", b.inside ? "1" : "0");
      fit.setAttribute("data-fraction", b.inside ? 0 : b.fraction);
    });
    while (rows.firstChild) { rows.removeChild(rows.firstChild); }
    var num = 0, den = 0, sq = 0, wsum = 0;
    X.flexion_deg.forEach(function (d, k) {
      var tr = document.createElement("tr"), ref = X.reference_N[k], v = f ? f[k] : null;
      [d.toFixed(1), v === null ? "infeasible" : v.toFixed(4), ref.toFixed(4), v === null ? "" : (v - ref).toFixed(4)].forEach(function (txt, c) {
        var td = document.createElement("td"); td.textContent = txt; if (c === 1) { td.className = "force"; td.setAttribute("data-value", v === null ? "" : v); } tr.appendChild(td);
      });
      rows.appendChild(tr);
      if (v !== null) { num += X.weights[k] * (v - ref) * (v - ref); den += X.weights[k] * ref * ref; sq += X.weights[k] * (v - ref) * (v - ref); wsum += X.weights[k]; }
    });
    document.getElementById("explore-note").textContent = "Forces shown: " + res.note + ".";
    var rms = document.getElementById("explore-rms");
    rms.textContent = f ? Math.sqrt(sq / wsum).toFixed(2) + " N RMS force error, J (least squares) " + (num / den).toPrecision(4) : "infeasible pair";
    rms.setAttribute("data-rms", f ? Math.sqrt(sq / wsum) : "");
    chart(f);
  }
  map("tibial"); map("femoral"); update();
  document.body.setAttribute("data-ready", "1");
})();
"""
