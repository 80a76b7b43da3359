"""The near-optimal zone and the recommendation that does not hang on one point of a flat valley.

The deviation of a graft from the reference is often flat along a valley of insertion pairs: the
point optimum is then one arbitrary point of many almost equal ones, and a millimetre of landmark
error moves it by a centimetre (issue: plans robust to landmark error).  The planner therefore
recommends a pair chosen for the knee as it may be, not only as it was measured:

* **near-optimal zone** (reported and drawn): the insertion pairs that keep every constraint of the
  plan (the tunnels in their regions, the clinical limits) and whose RMS force error is within the
  case's tolerance (``near_optimal_tolerance_N``, default 1 N) of the point optimum's -- sampled on
  a regular grid of both regions (every pair) and a finer grid around the optimum (every pair),
  each sample weighted by its grid cells' areas;
* **expected error**: every sampled pair within POOL_N of the best (the candidates) is evaluated in
  knees sampled within the case's landmark uncertainty (``landmark_sigma_mm``, default 1 mm per
  coordinate on every insertion and contact point, seeded: :mod:`planner.planning.uncertainty`),
  each against that knee's own reference; E = the mean RMS force error over the knees;
* **the recommendation** (:func:`choose`): the valley is the candidates whose E is within the tolerance
  of the least E; its centre weighs each by its cells' area times its depth below the valley's rim; the
  recommendation is, of the candidates whose E is no larger than the point optimum's (so it is never
  worse in expectation than the optimum: the optimum is one of them) and whose own RMS force error keeps
  the verdict's force-match threshold (``max_rms_force_error``) wherever the point optimum keeps it, the
  one nearest that centre (tibial and femoral (u, v), 4 numbers), moved towards the centre as far as it
  keeps every constraint and stays no worse (:func:`_towards_centre`: the centre itself, 7/8 of the way,
  ...).  The valley's centre does not hang on which end of a flat valley is lowest; measured on the
  demo and the example patient (``python -m studies.landmark_noise``) the recommendation moves less
  under landmark noise than the point optimum does (README, "Plans robust to landmark error").

Without landmark uncertainty (``landmark_sigma_mm = 0``) the recommendation is the nominal zone's
member nearest its centre.
"""

from __future__ import annotations

import numpy as np

from .apertures import fits

#: grid points per region and the local grid (points per side, half-width [m]) around the optimum, by mode
COARSE = {"native": 300, "reconstructed": 48, "compliant": 16}
LOCAL = {"native": (25, 6e-3), "reconstructed": (7, 4e-3), "compliant": (5, 3e-3)}
#: candidates for the recommendation: sampled pairs within this of the best RMS force error [N]
POOL_N = 4.0


def _local(prob, which, region, centre, n, half):
    s = np.linspace(-half, half, n)
    g = np.stack(np.meshgrid(s, s, indexing="ij"), -1).reshape(-1, 2) + centre
    r = prob.aperture(which)
    keep = fits(region, g, r) if r > 0 else region.contains(g)
    return g[keep], (2 * half / (n - 1)) ** 2


def _coarse(prob, which, region, n):
    """A square grid of about n points over the region, symmetric about its outline's box centre (so that a
    knee written in a mirrored frame samples the mirrored points), kept where the tunnel fits."""
    lo, hi = region.base.bounding_box()
    h = float(np.sqrt(np.prod(hi - lo) / n))
    r = prob.aperture(which)
    for _ in range(12):  # finer until about n centres are feasible
        c, m = 0.5 * (lo + hi), np.floor(0.5 * (hi - lo) / h).astype(int)
        us, vs = (c[k] + h * np.arange(-m[k], m[k] + 1) for k in range(2))
        g = np.stack(np.meshgrid(us, vs, indexing="ij"), -1).reshape(-1, 2)
        g = g[fits(region, g, r) if r > 0 else region.contains(g)]
        if len(g) >= 0.5 * n:
            break
        h *= 0.75
    return g, h * h


def _pairs(a, b):
    i, j = (x.ravel() for x in np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij"))
    return np.hstack([a[i], b[j]])


def sample(model, uv_t, uv_f):
    """(pairs (M, 4) [m], weights (M,)): both regions' grids (all pairs) and the local grids around the
    optimum (all pairs)."""
    prob = model.problem
    rt, rf = prob.tibial_region, prob.femoral_region
    (ct, at), (cf, af) = (_coarse(prob, w, r, COARSE[prob.mode]) for w, r in (("tibial", rt), ("femoral", rf)))
    n, half = LOCAL[prob.mode]
    (lt, bt), (lf, bf) = (_local(prob, w, r, c, n, half) for w, r, c in (("tibial", rt, uv_t), ("femoral", rf, uv_f)))
    coarse, local = _pairs(ct, cf), _pairs(lt, lf)
    return np.vstack([coarse, local]), np.concatenate([np.full(len(coarse), at * af), np.full(len(local), bt * bf)])


def rms_errors(model, x) -> np.ndarray:
    """RMS force error [N] of pairs x (M, 4) [m]; inf where a pair breaks a limit or fails."""
    prob = model.problem
    t, f = prob.tibial_region.plane.to_bone(x[:, :2]), prob.femoral_region.plane.to_bone(x[:, 2:])
    force, dl, _, _, _ = model.forces(t, f)
    w = model.weights
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.sum(w * (force - model.reference) ** 2, axis=1) / np.sum(w))
    for broken in model.limits.violations(t, f, dl).values():
        rms = np.where(broken, np.inf, rms)
    if prob.objective.tension_only:
        rms = np.where(np.any(force < 0, axis=1), np.inf, rms)
    return np.where(np.isfinite(rms), rms, np.inf)


def _nearest_centre(x, w):
    """The member of x (M, 4) nearest the w-weighted centre, and the centre."""
    centre = w @ x / np.sum(w) if np.sum(w) > 0 else x[-1]
    return x[int(np.argmin(np.linalg.norm(x - centre, axis=1)))], centre


def choose(x, w, e, tol):
    """(recommended pair, centre, pairs in the valley, admissible pairs): the valley is the pairs whose expected error
    e is within tol of the least; its centre weights each pair by its cell area w times its depth below the valley's
    rim (so that the centre moves continuously with the anatomy and does not hang on which end of a flat valley is
    lowest); the recommendation is, of the admissible pairs (e no larger than the point optimum's, the last row),
    the one nearest that centre."""
    rim = np.min(e) + tol
    valley = e <= rim + 1e-12
    _, centre = _nearest_centre(x[valley], (w[valley] + 1e-300) * (rim - e[valley] + 1e-3))
    admissible = np.flatnonzero(e <= e[-1] + 1e-12)
    k = admissible[int(np.argmin(np.linalg.norm(x[admissible] - centre, axis=1)))]
    return x[k], centre, int(valley.sum()), len(admissible)


#: points tried on the segment from the chosen pair to the centre (the centre first)
STEPS = 8


def _towards_centre(model, centre, member, e_opt, n, cache, cap=np.inf):
    """(point, its expected error, fraction of the way to the centre): of the points on the segment from the chosen
    pair towards the valley's centre (the centre itself, 7/8 of the way, ..., 1/8), the nearest the centre that keeps
    every constraint (and the force-match cap) and whose expected error is no larger than the point optimum's
    (evaluated in the same sampled knees, all points in one call); else (member, None, 0)."""
    from .robust import tunnel_inside
    from .uncertainty import expected_rms

    prob = model.problem
    rt, rf = prob.tibial_region, prob.femoral_region
    frac = np.arange(STEPS, 0, -1) / STEPS
    pts = member + frac[:, None] * (centre - member)
    keep = np.flatnonzero(tunnel_inside(prob, "tibial", rt, pts[:, :2]) & tunnel_inside(prob, "femoral", rf, pts[:, 2:]))
    keep = keep[rms_errors(model, pts[keep]) <= cap] if len(keep) else keep
    if not len(keep):
        return member, None, 0.0
    e = expected_rms(prob, rt.plane.to_bone(pts[keep, :2]), rf.plane.to_bone(pts[keep, 2:]), prob.landmark_sigma, n,
                     prob.seed, cache)["mean"]
    good = np.flatnonzero(np.isfinite(e) & (e <= e_opt + 1e-12))
    if not len(good):
        return member, None, 0.0
    i = good[0]  # the first is the nearest the centre
    return pts[keep[i]], float(e[i]), float(frac[keep[i]])


def zone_and_recommendation(model, uv_t, uv_f) -> dict:
    """The near-optimal zone about the point optimum (uv_t, uv_f), the expected errors and the recommended
    pair (see the module docstring); computation frame, SI."""
    from .uncertainty import SAMPLES, expected_rms

    prob = model.problem
    opt = np.concatenate([uv_t, uv_f])
    best = float(rms_errors(model, opt[None])[0])
    bound = best + prob.near_optimal_tolerance
    x, w = sample(model, uv_t, uv_f)
    rms = rms_errors(model, x)
    # the verdict's force-match threshold: a recommendation never fails it where the point optimum passes it
    cap = prob.max_rms_force_error if best <= prob.max_rms_force_error else np.inf
    pool = (rms <= best + POOL_N) & (rms <= cap)
    cand, cw, crms = np.vstack([x[pool], opt]), np.append(w[pool], 0.0), np.append(rms[pool], best)
    member = crms <= bound
    rec, centre = _nearest_centre(cand[member], cw[member])
    n = prob.landmark_samples or SAMPLES[prob.mode]
    expected, e_rec, how = None, None, "the near-optimal zone's member nearest its centre (no landmark uncertainty given)"
    if prob.landmark_sigma > 0 and n > 0:
        rt, rf = prob.tibial_region, prob.femoral_region
        cache = {}
        expected = expected_rms(prob, rt.plane.to_bone(cand[:, :2]), rf.plane.to_bone(cand[:, 2:]), prob.landmark_sigma,
                                n, prob.seed, cache)
        e = expected["mean"]
        if np.all(np.isfinite(e)):
            rec, centre, n_valley, n_adm = choose(cand, cw, e, prob.near_optimal_tolerance)
            rec, e_rec, frac = _towards_centre(model, centre, rec, e[-1], n, cache, cap)
            valley = (f"the {n_valley} sampled pairs whose expected RMS force error under landmark error is within "
                      f"{prob.near_optimal_tolerance:g} N of the least")
            how = (f"the centre of {valley}" if frac == 1.0 else
                   f"of the {n_adm} sampled pairs no worse in expectation than the point optimum, the one nearest the "
                   f"centre of {valley}" if frac == 0.0 else
                   f"the point {frac:.3g} of the way from the sampled pair no worse in expectation than the point optimum "
                   f"nearest the centre of {valley} to that centre (the nearest point to it on the segment that is no worse)")
        else:
            how = ("the near-optimal zone's member nearest its centre: the expected error under landmark error could "
                   f"not be computed ({expected['failed']} of {n} sampled knees failed: {expected['reason']})")
    k = int(np.argmin(np.linalg.norm(cand - rec, axis=1)))
    # the members reported once each (the local grid's centre is the optimum, which is also appended)
    first = np.sort(np.unique(np.round(cand[member], 12), axis=0, return_index=True)[1])
    members = cand[member][first]
    rec_rms = float(rms_errors(model, rec[None])[0])
    per_bone = [np.linalg.norm(members[:, s] - rec[s], axis=1) for s in (slice(0, 2), slice(2, 4))]
    out = {"best_rms": best, "bound": bound, "members": members, "member_rms": crms[member][first], "centre": centre,
           "recommended": rec, "recommended_rms": rec_rms, "method": how, "candidates": len(cand),
           "extent": (float(np.max(per_bone[0])), float(np.max(per_bone[1]))), "samples": len(x),
           "tolerance": prob.near_optimal_tolerance}
    if expected is not None:
        e_rec = e_rec if e_rec is not None else expected["mean"][k]
        out["expected"] = dict(expected, mean=np.array([expected["mean"][-1], e_rec]))
    return out
