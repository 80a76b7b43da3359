"""How a plan degrades under drilling error, and the plan that minimises the expected deviation."""

from __future__ import annotations

import numpy as np

from .apertures import fits
from .model import PlanModel
from .nlp import MM, PlanNLP
from .problem import vogel_disc
from .result import PlacementError, finite_or_none


def placement_error(model: PlanModel, uv_t, uv_f, radius=None, samples=None) -> PlacementError:
    """Deviation over a disc of drilling error around the plan (both bones independently)."""
    prob = model.problem
    radius = prob.placement_radius if radius is None else radius
    n = prob.placement_samples if samples is None else samples
    disc = vogel_disc(n, radius)
    rt, rf = prob.tibial_region, prob.femoral_region
    t = rt.plane.to_bone(uv_t + disc)
    f = rf.plane.to_bone(uv_f + disc)
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    dev = model.deviation(t[ii.ravel()], f[jj.ravel()])
    dev_t = model.deviation(t, np.repeat(f[:1], n, axis=0))
    dev_f = model.deviation(np.repeat(t[:1], n, axis=0), f)
    finite = np.isfinite(dev)
    return PlacementError(radius, n, float(np.mean(dev[finite])) if np.any(finite) else None,
                          finite_or_none(np.max(dev)), finite_or_none(np.max(dev_t)), finite_or_none(np.max(dev_f)),
                          float(np.mean(~finite)), float(np.mean(~tunnel_inside(prob, "tibial", rt, uv_t + disc))),
                          float(np.mean(~tunnel_inside(prob, "femoral", rf, uv_f + disc))))


def tunnel_inside(prob, which, region, uv) -> np.ndarray:
    """Whether each drilled centre keeps the tunnel in the region (with apertures), or the point itself."""
    return fits(region, uv, prob.aperture(which)) if prob.tunnel_apertures else region.contains(uv)


def _mean(pe: PlacementError) -> float:
    return np.inf if pe.mean is None else pe.mean


def robust_plan(model: PlanModel, uv_t, uv_f, pe_nominal: PlacementError) -> dict:
    """Minimise the mean deviation over the drilling-error disc (sample average, IPOPT).

    Returns the computation-frame data of the robust plan; the nominal plan is kept (and
    ``improved`` is False) when the optimum does not lower the mean over the disc."""
    prob = model.problem
    disc = vogel_disc(prob.robust_samples, prob.placement_radius)
    margin = prob.placement_radius if prob.tunnel_apertures and prob.robust_tunnel_inside else 0.0
    rt, rf = prob.tibial_region, prob.femoral_region
    nlp = PlanNLP(model, rt.piece_containing(uv_t), rf.piece_containing(uv_f), offsets=[(a, b) for a in disc for b in disc],
                  decide=False, margin=margin)
    x, status, ok, nit = nlp.solve(np.concatenate([uv_t, uv_f]) / MM)
    u_t, u_f = x[:2] * MM, x[2:] * MM
    if prob.tunnel_apertures:
        if not (fits(rt, u_t, prob.aperture("tibial") + margin, 1e-9)[0]
                and fits(rf, u_f, prob.aperture("femoral") + margin, 1e-9)[0]):
            u_t, u_f, ok = np.asarray(uv_t), np.asarray(uv_f), False  # no robust point found that keeps the tunnel in
    elif not (rt.contains(u_t, tol=1e-9) and rf.contains(u_f, tol=1e-9)):
        u_t, u_f = rt.nearest(u_t), rf.nearest(u_f)
    _, broken = model.checked(rt.plane.to_bone(u_t)[None], rf.plane.to_bone(u_f)[None])
    if any(m[0] for m in broken.values()):
        u_t, u_f, ok = np.asarray(uv_t), np.asarray(uv_f), False  # the robust point breaks a clinical limit
    pe = placement_error(model, u_t, u_f)
    improved = _mean(pe) < _mean(pe_nominal)
    if not improved:  # never offer a 'robust' plan that is less robust
        u_t, u_f, pe, status = np.asarray(uv_t), np.asarray(uv_f), pe_nominal, status + " (nominal plan kept: no gain)"
    t, f = rt.plane.to_bone(u_t), rf.plane.to_bone(u_f)
    return {"tibial": t, "femoral": f, "tibial_uv": u_t, "femoral_uv": u_f,
            "deviation": finite_or_none(model.deviation(t[None], f[None])[0]), "placement_error": pe,
            "success": ok, "status": status, "nit": nit, "improved": improved}
