"""Search the allowed regions for the graft insertions whose force best matches a reference.

Pipeline: a cheap screening pass over a regular grid of both regions (the batch evaluators),
a deterministic multistart that starts IPOPT from the best screened pair of every pair of
convex pieces of the two regions (exact derivatives through the CasADi graft expressions),
the placement-error figures over a disc of drilling error, and optionally a robust plan
minimising the expected deviation over that disc.  The result is a frozen
:class:`~planner.planning.result.PlanResult` (see :mod:`planner.planning.summary`).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .apertures import fits
from .linearised import LinearisedNLP
from .model import PlanModel
from .nlp import MM, PlanNLP
from .problem import PlanError, PlanProblem
from .result import LocalOptimum, finite_or_none
from .robust import placement_error, robust_plan


#: local optima whose J differs by less than this (relative) are equally good: the plan is the one of the start
#: listed first (the better screened), not whichever rounding favours -- e.g. equal optima along a valley of the
#: graft's pretension and fixation angle, which would otherwise flip between runs that differ at 1e-9
TIE = 1e-7
#: compliant mode's local searches by the linearised graft (False: IPOPT through the graft's rootfinder, as before; the
#: benchmark's baseline)
LINEARISED_SEARCH = True


def _fitting(region, r, n):
    """Grid centres of the region whose tunnel of radius r fits (a denser grid when few do)."""
    uv = np.zeros((0, 2))
    for k in (1, 4, 16):
        uv = region.grid(n * k)
        uv = uv[fits(region, uv, r)]
        if len(uv) >= 0.5 * n:
            break
    return uv


def aperture_grid(prob, which, region) -> np.ndarray:
    """The screening grid of a region: with apertures, only centres whose whole tunnel fits.  A region
    that holds no tunnel is a named failure saying whether the bone's limits (the clips) empty it."""
    from dataclasses import replace

    r = prob.aperture(which)
    if r <= 0:
        return region.grid(prob.screening_points)
    uv = _fitting(region, r, prob.screening_points)
    if len(uv):
        return uv
    tunnel = f"no {2e3 * r:g} mm tunnel fits the {which} region"
    if region.clips and len(_fitting(replace(region, clips=()), r, prob.screening_points)):
        blocking = [c.label for c in region.clips if not len(_fitting(replace(region, clips=(c,)), r, prob.screening_points))]
        names = ", ".join(dict.fromkeys(blocking)) or "the bone's limits together"
        raise PlanError(f"{tunnel} within the bone: {names} leaves no room for it in the allowed area (back_wall_mm, "
                        "the region's outline, tunnel_diameter_mm)")
    raise PlanError(f"{tunnel} clear of its excluded areas: the allowed area is too small for the tunnel "
                    "(tunnel_diameter_mm, tunnel_apertures)")


def _forces_of(model: PlanModel, t, f, keep):
    """model.forces of the pairs ``keep`` only, the others' force, fixation length and ATT NaN (not evaluated)."""
    if np.all(keep):
        return model.forces(t, f)
    n = len(t)
    force, dl = np.full((n, len(model.problem.flexion)), np.nan), np.zeros((n, len(model.problem.flexion)))
    lfix, att = np.full(n, np.nan), np.full_like(force, np.nan)
    if not np.any(keep):
        model.last_failures = {}
        return force, dl, lfix, 0, att
    fk, dk, lk, n_exact, ak = model.forces(t[keep], f[keep])
    force[keep], dl[keep], lfix[keep] = fk, dk, lk
    if ak is None:
        return force, dl, lfix, n_exact, None
    att[keep] = ak
    return force, dl, lfix, n_exact, att


def screen(model: PlanModel, prefilter: bool = True) -> dict:
    """Every pair of a regular grid of both regions: deviations (inf where infeasible).  In compliant mode a pair that
    breaks the roof limit (geometry alone) is not evaluated (``prefilter``; its force NaN, ``not_evaluated``): the
    batch's time goes to the pairs a plan may take.  Where no evaluated pair is feasible, the rest are evaluated too,
    so that the failure is named as without the filter."""
    prob = model.problem
    uv_t = aperture_grid(prob, "tibial", prob.tibial_region)
    uv_f = aperture_grid(prob, "femoral", prob.femoral_region)
    if len(uv_t) == 0 or len(uv_f) == 0:
        raise PlanError("a region is too small to screen (no grid point inside)")
    it, jf = (a.ravel() for a in np.meshgrid(np.arange(len(uv_t)), np.arange(len(uv_f)), indexing="ij"))
    t = prob.tibial_region.plane.to_bone(uv_t)[it]
    f = prob.femoral_region.plane.to_bone(uv_f)[jf]
    roof = model.limits.roof(t, f)
    skip = np.zeros(len(t), bool)
    if prefilter and prob.mode == "compliant":
        skip = model.limits.violations(t, f, np.zeros((len(t), len(prob.flexion))), roof).get("roof", skip)
    force, dl, lfix, n_exact, att = _forces_of(model, t, f, ~skip)
    dev = model.objective(force, dl, lfix, att)
    broken = model.limits.violations(t, f, dl, roof)
    free = np.isfinite(dev)
    for mask in broken.values():
        dev = np.where(mask, np.inf, dev)
    if np.any(skip) and not np.any(np.isfinite(dev)):
        return screen(model, prefilter=False)
    return {"uv_t": uv_t, "uv_f": uv_f, "pair_t": it, "pair_f": jf, "tibial": t, "femoral": f,
            "deviation": dev, "exact_fallback": n_exact, "force": force, "failures": dict(model.last_failures),
            "broken": broken, "feasible_before_limits": free, "shortening": model.limits.shortening(dl),
            "roof": roof, "not_evaluated": skip}


def empty_set_message(model, scr) -> str:
    """Which clinical limit leaves no screened pair: the first one, in the order roof, shortening, that
    empties the pairs the graft model itself allows, with the best figure any pair reaches."""
    prob, free = model.problem, scr["feasible_before_limits"].copy()
    for name, mask in scr["broken"].items():
        left = free & ~mask
        if not np.any(left):
            if name == "roof":
                best = float(np.max(scr["roof"][free])) * 1e3
                return (f"no screened insertion pair keeps the {2e3 * prob.graft_radius:g} mm graft clear of the roof at "
                        f"{np.degrees(model.limits.roof_flexion):g} deg (Howell's criterion, roof_clearance_mm = "
                        f"{prob.roof_clearance * 1e3:g}): the best pair comes {max(-best, 0.0):.2f} mm short; allow more "
                        "posterior tibial or higher femoral sites")
            least = float(np.min(scr["shortening"][free])) * 1e3
            return (f"no screened insertion pair clear of the roof keeps the graft from shortening by more than "
                    f"{prob.max_shortening * 1e3:g} mm from fixation (max_shortening_mm; it would go slack): the least "
                    f"is {least:.2f} mm")
        free = left
    return "no screened insertion pair is feasible"


def _assign(points, pieces):
    return np.array([[bool(p.contains(x, tol=1e-12)) for p in pieces] for x in points]).reshape(len(points), len(pieces))


def _sample_piece(piece, rng, region=None, radius=0.0, tries=2000):
    lo, hi = piece.base.bounding_box()
    cand = lo + (hi - lo) * rng.random((tries, 2))
    ok = piece.contains(cand)
    if radius > 0:
        ok &= fits(region, cand, radius)
    return cand[np.argmax(ok)] if np.any(ok) else None


def starts(model: PlanModel, scr: dict, rng) -> list[tuple]:
    """(J, tibial uv, femoral uv, piece i, piece j): the best screened pair of every piece pair."""
    prob = model.problem
    pt, pf = prob.tibial_region.pieces(), prob.femoral_region.pieces()
    in_t, in_f = _assign(scr["uv_t"], pt), _assign(scr["uv_f"], pf)
    dev = scr["deviation"]
    out, sampled = [], []
    for i, piece_t in enumerate(pt):
        for j, piece_f in enumerate(pf):
            mask = in_t[scr["pair_t"], i] & in_f[scr["pair_f"], j] & np.isfinite(dev)
            if np.any(mask):
                k = int(np.flatnonzero(mask)[np.argmin(dev[mask])])
                out.append((float(dev[k]), scr["uv_t"][scr["pair_t"][k]], scr["uv_f"][scr["pair_f"][k]], i, j))
                continue
            ut = _sample_piece(piece_t, rng, prob.tibial_region, prob.aperture("tibial"))  # no screened pair here
            uf = _sample_piece(piece_f, rng, prob.femoral_region, prob.aperture("femoral"))
            if ut is not None and uf is not None:
                sampled.append((ut, uf, i, j))
    if sampled:  # the sampled pairs checked in one batch
        j_new, broken = model.checked(prob.tibial_region.plane.to_bone(np.array([s[0] for s in sampled])),
                                      prob.femoral_region.plane.to_bone(np.array([s[1] for s in sampled])))
        for k, (ut, uf, i, j) in enumerate(sampled):
            d = float(j_new[k])
            if math.isfinite(d) and not any(m[k] for m in broken.values()):
                out.append((d, ut, uf, i, j))
    out.sort(key=lambda s: s[0])
    return out[:prob.max_starts]


def local_search_class(prob):
    """IPOPT on the problem itself (:class:`PlanNLP`), or in compliant mode (with LINEARISED_SEARCH) the trust-region
    Gauss-Newton whose steps are IPOPT problems on the graft's linearised curves (:mod:`planner.planning.linearised`)."""
    return LinearisedNLP if prob.mode == "compliant" and LINEARISED_SEARCH else PlanNLP


def own_constraints(region, piece) -> bool:
    """Whether a piece's NLP differs from the region's: a polygon exclusion's cut, or a convex part of
    a non-convex outline."""
    return bool(np.any(piece.exact)) or piece.base is not region.base


def local_searches(model: PlanModel, start_list, progress=False) -> list[LocalOptimum]:
    """IPOPT from every start (one NLP per distinct set of polygon cuts)."""
    prob = model.problem
    rt, rf = prob.tibial_region, prob.femoral_region
    pt, pf = rt.pieces(), rf.pieces()
    nlps, optima = {}, []
    for d0, ut, uf, i, j in _progress(start_list, progress, "local searches"):
        key = (i if own_constraints(rt, pt[i]) else -1, j if own_constraints(rf, pf[j]) else -1)
        if key not in nlps:
            nlps[key] = local_search_class(prob)(model, pt[i] if key[0] >= 0 else None, pf[j] if key[1] >= 0 else None)
        x, status, ok, nit = nlps[key].solve(np.concatenate([ut, uf]) / MM)
        u_t, u_f = x[:2] * MM, x[2:] * MM
        if prob.tunnel_apertures:
            if not (fits(rt, u_t, prob.aperture("tibial"), 1e-9)[0] and fits(rf, u_f, prob.aperture("femoral"), 1e-9)[0]):
                ok, status = False, status + " (the tunnel leaves its region)"
        elif not (rt.contains(u_t, tol=1e-9) and rf.contains(u_f, tol=1e-9)):  # IPOPT's interior tolerance
            u_t, u_f = rt.nearest(u_t), rf.nearest(u_f)
        g = nlps[key].last_graft
        dev, broken = model.checked(rt.plane.to_bone(u_t)[None], rf.plane.to_bone(u_f)[None], g.get("pretension"),
                                    g.get("fixation"))
        dev = finite_or_none(dev[0])
        bad = [name for name, m in broken.items() if m[0]]
        if bad:
            ok, status = False, status + f" (breaks the clinical limits: {', '.join(bad)})"
        optima.append(LocalOptimum(u_t, u_f, dev, bool(ok and dev is not None), status, nit, d0, g.get("pretension"),
                                   g.get("fixation")))
    return optima


def _progress(items, enabled, label):
    if not enabled:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=label, unit="start", leave=False)


def decided_model(model: PlanModel, best: LocalOptimum) -> PlanModel:
    """The model of the problem with the pretension and fixation angle the local search chose."""
    from dataclasses import replace

    prob = model.problem
    graft = replace(prob.graft, pretension=prob.graft.pretension if best.pretension is None else best.pretension)
    return PlanModel(replace(prob, graft=graft, fixation=prob.fixation if best.fixation is None else best.fixation))


def best_optimum(optima):
    """The successful local optimum of least J, the first start's among those equal to within TIE (one optimum
    found twice, or a flat valley); None if none succeeded."""
    good = [o for o in optima if o.success]
    if not good:
        return None
    least = min(o.deviation for o in good)
    return next(o for o in good if o.deviation <= least + TIE * abs(least) + 1e-15)


def solve_plan(problem: PlanProblem, model: PlanModel | None = None, progress: bool = False):
    """Plan a problem: screening, multistart IPOPT, placement error, robust plan -> PlanResult."""
    from .summary import summarise

    times = {}
    t0 = time.perf_counter()
    model = model or PlanModel(problem)
    times["model_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    scr = screen(model)
    times["screening_s"] = time.perf_counter() - t1
    if not np.any(np.isfinite(scr["deviation"])):
        if np.any(scr["feasible_before_limits"]):
            raise PlanError(empty_set_message(model, scr))
        if scr.get("failures"):
            raise PlanError(f"no screened insertion pair is feasible: every graft fails in knee '{problem.knee.name}''s "
                            "compliant model (" + "; ".join(f"{k}: {v} pairs" for k, v in scr["failures"].items()) +
                            "); a knee whose fibres hold a single-bundle graft is needed (see the README, 'Compliant mode')")
        raise PlanError("no screened insertion pair is feasible (every graft fails to close or goes slack)")
    t2 = time.perf_counter()
    optima = local_searches(model, starts(model, scr, np.random.default_rng(problem.seed)), progress)
    times["multistart_s"] = time.perf_counter() - t2
    k_scr = int(np.argmin(scr["deviation"]))
    best = best_optimum(optima)
    fallback = best is None or best.deviation > scr["deviation"][k_scr]
    if fallback:
        uv_t, uv_f = scr["uv_t"][scr["pair_t"][k_scr]], scr["uv_f"][scr["pair_f"][k_scr]]
    else:
        uv_t, uv_f = best.tibial_uv, best.femoral_uv
    if not fallback and problem.graft.decided:  # the surgeon's other choices: placement and robust plan use them
        model = decided_model(model, best)
    optimum = (np.asarray(uv_t), np.asarray(uv_f))
    zone = None
    if problem.recommendation == "zone_centre":
        t5 = time.perf_counter()
        zone = recommend(model, uv_t, uv_f)
        uv_t, uv_f = zone["recommended"][:2], zone["recommended"][2:]
        times["recommendation_s"] = time.perf_counter() - t5
    t3 = time.perf_counter()
    pe = placement_error(model, uv_t, uv_f)
    times["placement_s"] = time.perf_counter() - t3
    robust = None
    if problem.robust:
        t4 = time.perf_counter()
        robust = robust_plan(model, uv_t, uv_f, pe)
        times["robust_s"] = time.perf_counter() - t4
    times["total_s"] = time.perf_counter() - t0
    return summarise(model, scr, optima, best, fallback, uv_t, uv_f, pe, robust, times, optimum, zone)


def recommend(model: PlanModel, uv_t, uv_f) -> dict:
    """The near-optimal zone, the expected errors under landmark uncertainty and the recommended pair
    (:mod:`planner.planning.zone`)."""
    from .zone import zone_and_recommendation

    return zone_and_recommendation(model, np.asarray(uv_t), np.asarray(uv_f))
