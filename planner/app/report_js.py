"""The report page's script: maps of both regions that answer a click with the graft force curve of
that insertion (the other bone's stays at the plan), computed in the page from the embedded data
(planner.planning.explore).  Plain JavaScript, no libraries, no network."""

SCRIPT = r"""
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("plan-data").textContent);
  var X = D.explore, state = {tibial: D.plan.tibial_uv.slice(), femoral: D.plan.femoral_uv.slice()};
  var NS = "http://www.w3.org/2000/svg", SIZE = 300, PAD = 24;

  function el(tag, attrs, parent) {
    var e = document.createElementNS(NS, tag);
    for (var k in attrs) { e.setAttribute(k, attrs[k]); }
    if (parent) { parent.appendChild(e); }
    return e;
  }
  function bone(which, uv) {  // plane coordinates [m] -> the bone's computation frame [m]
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
  function nearest(list, uv) {
    var best = 0, bd = Infinity;
    list.forEach(function (q, k) { var dd = (q[0] - uv[0]) * (q[0] - uv[0]) + (q[1] - uv[1]) * (q[1] - uv[1]); if (dd < bd) { bd = dd; best = k; } });
    return best;
  }
  function forces() {
    if (X.screws) { return {f: nativeForces(bone("tibial", state.tibial), bone("femoral", state.femoral)), note: "exact (reciprocity closed form)"}; }
    var g = X.grid, i = nearest(g.tibial_uv, state.tibial), j = nearest(g.femoral_uv, state.femoral);
    return {f: g.force_N[i * g.n_femoral + j], note: "nearest screened pair (" + X.mode + " mode)"};
  }
  function inside(poly, uv) {
    var c = false;
    for (var i = 0, j = poly.length - 1; i < poly.length; j = i++) {
      var a = poly[i], b = poly[j];
      if ((a[1] > uv[1]) !== (b[1] > uv[1]) && uv[0] < (b[0] - a[0]) * (uv[1] - a[1]) / (b[1] - a[1]) + a[0]) { c = !c; }
    }
    return c;
  }
  function allowed(which, uv) {
    var r = D.regions[which];
    return inside(r.outline, uv) && !r.exclusions.some(function (e) { return inside(e, uv); });
  }
  function map(which) {
    var r = D.regions[which], svg = document.getElementById("map-" + which), pts = r.outline.slice();
    r.exclusions.forEach(function (e) { pts = pts.concat(e); });
    var lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
    pts.forEach(function (q) { for (var k = 0; k < 2; k++) { lo[k] = Math.min(lo[k], q[k]); hi[k] = Math.max(hi[k], q[k]); } });
    var s = (SIZE - 2 * PAD) / Math.max(hi[0] - lo[0], hi[1] - lo[1]);
    var ox = PAD + (SIZE - 2 * PAD - (hi[0] - lo[0]) * s) / 2, oy = PAD + (SIZE - 2 * PAD - (hi[1] - lo[1]) * s) / 2;
    var T = {x: function (u) { return ox + (u - lo[0]) * s; }, y: function (v) { return SIZE - oy - (v - lo[1]) * s; },
             u: function (x) { return lo[0] + (x - ox) / s; }, v: function (y) { return lo[1] + (SIZE - oy - y) / s; }};
    function path(poly) { return poly.map(function (q, k) { return (k ? "L" : "M") + T.x(q[0]).toFixed(2) + " " + T.y(q[1]).toFixed(2); }).join(" ") + " Z"; }
    el("path", {d: path(r.outline), fill: "#e8f4e8", stroke: "#2a7a2a"}, svg);
    r.exclusions.forEach(function (e) { el("path", {d: path(e), fill: "#f4e0e0", stroke: "#a33"}, svg); });
    el("circle", {cx: T.x(r.native_uv[0]), cy: T.y(r.native_uv[1]), r: 4, fill: "#a33"}, svg);
    el("circle", {cx: T.x(D.plan[which + "_uv"][0]), cy: T.y(D.plan[which + "_uv"][1]), r: 5, fill: "#1f5fbf"}, svg);
    var pick = el("circle", {cx: T.x(state[which][0]), cy: T.y(state[which][1]), r: 6, fill: "none", stroke: "#000", "stroke-width": 2, id: "pick-" + which}, svg);
    svg.addEventListener("click", function (ev) {
      var t0 = performance.now(), box = svg.getBoundingClientRect();
      var x = (ev.clientX - box.left) * SIZE / box.width, y = (ev.clientY - box.top) * SIZE / box.height;
      state[which] = [T.u(x), T.v(y)];
      pick.setAttribute("cx", x); pick.setAttribute("cy", y);
      update();
      document.getElementById("explore-ms").textContent = (performance.now() - t0).toFixed(2);
    });
  }
  function chart(f) {
    var svg = document.getElementById("explore-chart"), W = 520, H = 260, P = 36, degs = X.flexion_deg;
    while (svg.firstChild) { svg.removeChild(svg.firstChild); }
    var vals = X.reference_N.concat(D.plan.force_N || []).concat(f || []).filter(function (v) { return v !== null && isFinite(v); });
    var lo = Math.min(0, Math.min.apply(null, vals)), hi = Math.max.apply(null, vals) * 1.05 + 1e-9;
    function px(k) { return P + (degs[k] - degs[0]) / Math.max(degs[degs.length - 1] - degs[0], 1e-9) * (W - 2 * P); }
    function py(v) { return H - P - (v - lo) / (hi - lo) * (H - 2 * P); }
    function line(ys, color, dash) {
      if (!ys) { return; }
      el("polyline", {points: ys.map(function (v, k) { return px(k).toFixed(1) + "," + py(v).toFixed(1); }).join(" "), fill: "none",
                      stroke: color, "stroke-width": 2, "stroke-dasharray": dash || ""}, svg);
    }
    el("line", {x1: P, y1: py(0), x2: W - P, y2: py(0), stroke: "#999"}, svg);
    line(X.reference_N, "#000"); line(D.plan.force_N, "#1f5fbf", "5,3"); line(f, "#d46a00");
    el("text", {x: P, y: 14, "font-size": 11}, svg).textContent = "black: reference, blue dashed: plan, orange: clicked pair [N] vs flexion "
      + degs[0] + "-" + degs[degs.length - 1] + " deg (max " + hi.toFixed(0) + " N)";
  }
  function update() {
    var res = forces(), f = res.f, rows = document.getElementById("explore-table").tBodies[0];
    ["tibial", "femoral"].forEach(function (w) {
      var o = document.getElementById("explore-uv-" + w), uv = state[w];
      o.setAttribute("data-u", uv[0]); o.setAttribute("data-v", uv[1]);
      o.textContent = (uv[0] * 1e3).toFixed(2) + ", " + (uv[1] * 1e3).toFixed(2) + " mm" + (allowed(w, uv) ? "" : " (outside the allowed region)");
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
    document.getElementById("explore-note").textContent = res.note;
    document.getElementById("explore-rms").textContent = f ? Math.sqrt(sq / wsum).toFixed(3) + " N RMS, J (least squares) " + (num / den).toPrecision(4) : "infeasible pair";
    chart(f);
  }
  map("tibial"); map("femoral"); update();
  document.body.setAttribute("data-ready", "1");
})();
"""
