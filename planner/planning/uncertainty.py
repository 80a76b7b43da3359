"""Knees within landmark uncertainty, and how a plan fares in them.

A point placed on a scan is uncertain by about 1 mm.  :func:`perturbed_knee` moves every ligament
insertion, contact point (sphere centres, plane points) and elastic fibre insertion by an independent
normal offset of SD sigma per coordinate; lengths and radii follow the moved points at the reference
pose (so every sample assembles there), fibres keep their reference strains.  The regions stay where
they are on the bone (the surgeon's areas) and so do the landmarks of the clinical frames.

:func:`expected_rms` evaluates insertion pairs in such knees (seeded): in each the graft's RMS force
error against that knee's own reference (its intact ACL in the same model and load, or the case's
reference curve), with the pair's exact path (native: the reciprocity batch; reconstructed: Davies
on the reconstructed motion; compliant: the compliant batch).  A knee whose model fails is counted,
never averaged in.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from anatomy import AclplanError, Fibre, Ligament, SphereOnPlane, SphereOnSphere

#: knees sampled for the expected error, by mode (the compliant knee costs most per sample)
SAMPLES = {"native": 16, "reconstructed": 8, "compliant": 4}


def perturbed_knee(knee, sigma: float, seed: int):
    """The knee with every insertion and contact point moved by N(0, sigma) per coordinate [m]."""
    rng = np.random.default_rng(seed)
    d = lambda: rng.normal(0.0, sigma, 3)  # noqa: E731
    ligs = []
    for lig in knee.ligaments:
        f, t = lig.femur + d(), lig.tibia + d()
        ligs.append(Ligament(lig.name, f, t, float(np.linalg.norm(f - t))))
    cons = []
    for c in knee.contacts:
        if isinstance(c, SphereOnPlane):
            centre, q = c.sphere_centre_femur + d(), c.plane_point_tibia + d()
            cons.append(SphereOnPlane(c.name, centre, q, c.plane_normal_tibia, float(c.plane_normal_tibia @ (centre - q))))
        else:
            centre, s = c.sphere_centre_femur + d(), c.tibial_centre_tibia + d()
            cons.append(SphereOnSphere(c.name, centre, c.radius, s, c.radius + float(np.linalg.norm(centre - s))))
    fibres = []
    for fb in knee.fibres:
        f, t = fb.femur + d(), fb.tibia + d()
        fibres.append(Fibre(fb.name, fb.ligament, f, t, fb.stiffness, fb.reference_strain,
                            float(np.linalg.norm(f - t)) / (1.0 + fb.reference_strain), fb.source))
    return replace(knee, name=f"{knee.name}~{seed}", ligaments=tuple(ligs), contacts=tuple(cons), fibres=tuple(fibres))


def _forces(problem, t, f, cache=None, key=None):
    """(graft force (P, n), reference (n,), weights) of pairs in the problem's knee (exact paths); ``cache``
    keeps each sampled knee's model for the next call."""
    from .model import PlanModel

    if problem.mode == "reconstructed":
        from ..graft.exact import davies_forces, solve_graft
        from ..model.kinematics import KneeMotion

        motion = KneeMotion(problem.knee)
        flex = np.asarray(problem.flexion)
        ref = davies_forces(problem.knee, motion.poses(flex), problem.load)[0][:, 0] if problem.reference is None else \
            np.asarray(problem.reference)
        out = [solve_graft(problem.knee, a, b, flex, "reconstructed", problem.fixation, problem.load, motion).graft_force
               for a, b in zip(t, f)]
        w = np.ones(len(flex)) if problem.objective.weights is None else np.asarray(problem.objective.weights)
        return np.array(out), ref, w
    model = cache.get(key) if cache is not None else None
    if model is None:
        model = PlanModel(problem)
        if cache is not None:
            cache[key] = model
    force = model.forces(t, f)[0]
    return force, model.reference, model.weights


def expected_rms(problem, t, f, sigma, samples, seed, cache=None) -> dict:
    """RMS force error [N] of the pairs (rows of t, f: bone frames, computation frame) in ``samples`` knees
    perturbed by ``sigma`` [m]: ``mean`` (P,) over the knees where the model held, ``per_knee`` (S, P)
    (NaN where it failed), ``failed`` the count and first reason."""
    t, f = np.atleast_2d(t), np.atleast_2d(f)
    rows, reason = [], ""
    base = replace(problem, robust=False, candidates=())
    for s in range(samples):
        try:
            force, ref, w = _forces(replace(base, knee=perturbed_knee(problem.knee, sigma, seed * 7919 + s)), t, f, cache, s)
            rows.append(np.sqrt(np.sum(w * (force - ref) ** 2, axis=1) / np.sum(w)))
        except AclplanError as exc:
            reason = reason or str(exc).splitlines()[0]
            rows.append(np.full(len(t), np.nan))
    per = np.array(rows)
    ok = np.all(np.isfinite(per), axis=1)
    return {"mean": np.mean(per[ok], axis=0) if np.any(ok) else np.full(len(t), np.nan), "per_knee": per,
            "failed": int(np.sum(~ok)), "reason": reason or ("a graft failed in a sampled knee" if not ok.all() else ""),
            "samples": samples, "sigma": sigma}
