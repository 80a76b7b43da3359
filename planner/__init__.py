"""aclplan: a kinetostatic knee model (Davies' method) and an ACL graft insertion planner.

The public API (SI units inside: metres, newtons, radians; points name their frame)::

    import numpy as np
    import planner

    knee = planner.load_knee("feikes2003")                 # KneeGeometry
    sim = planner.simulate(knee, np.radians([0, 30, 60]))  # Simulation: forces (3, 5) [N]
    case = planner.load_case()                             # the bundled demo case
    result = planner.plan(case)                            # PlanResult (frozen data)

Layers (arrows point down only; see the README):
``planner.app`` (command line, case files, outputs) -> ``planner.planning`` (problem, regions,
objective, NLP, multistart, results) -> ``planner.graft`` (exact path, batches, CasADi
Functions) -> ``planner.model`` (element model, kinematics, Davies statics) -> ``anatomy``.
Names are imported on first use, so ``import planner`` stays cheap.
"""

from __future__ import annotations

import importlib

_API = {
    "AclplanError": ("anatomy", "AclplanError"),
    "KneeGeometry": ("anatomy", "KneeGeometry"),
    "load_knee": ("anatomy", "load_knee"),
    "DrawerLoad": ("planner.model.mechanism", "DrawerLoad"),
    "KneeMotion": ("planner.model.kinematics", "KneeMotion"),
    "Simulation": ("planner.model.simulate", "Simulation"),
    "simulate": ("planner.model.simulate", "simulate"),
    "solve_graft": ("planner.graft.exact", "solve_graft"),
    "Case": ("planner.app.case", "Case"),
    "load_case": ("planner.app.case", "load_case"),
    "PlanProblem": ("planner.planning.problem", "PlanProblem"),
    "ObjectiveSpec": ("planner.planning.problem", "ObjectiveSpec"),
    "PlanResult": ("planner.planning.result", "PlanResult"),
    "GraftCurve": ("planner.planning.result", "GraftCurve"),
    "PlacementError": ("planner.planning.result", "PlacementError"),
    "RobustPlan": ("planner.planning.result", "RobustPlan"),
    "Screening": ("planner.planning.result", "Screening"),
    "SolverEvidence": ("planner.planning.result", "SolverEvidence"),
    "plan_document": ("planner.app.plan_doc", "to_dict"),
}

__all__ = sorted(list(_API) + ["plan"])


def plan(case_or_problem, mode: str | None = None, progress: bool = False):
    """Plan a case: the graft insertions whose force best matches the reference across flexion.

    Parameters
    ----------
    case_or_problem : Case, PlanProblem, str or path
        A loaded case (:func:`load_case`), a problem, or a case file path.
    mode : {"native", "reconstructed", "compliant"}, optional
        Override the case's mode (case files only).
    progress : bool
        Show a progress bar (tqdm) over the local searches.

    Returns
    -------
    PlanResult
        Frozen data in SI units, coordinates in the knee file's own frame: the recommended
        ``tibial_insertion_tibia`` (3,) [m] and ``femoral_insertion_femur`` (3,) [m], the graft
        force over ``flexion`` (n,) [rad], the deviation J, placement error, robust plan and the
        solver's evidence.  Raises :class:`AclplanError` for a problem that cannot be posed.
    """
    from planner.app.case import Case, load_case
    from planner.planning.multistart import solve_plan
    from planner.planning.problem import PlanProblem

    if isinstance(case_or_problem, PlanProblem):
        return solve_plan(case_or_problem, progress=progress)
    case = case_or_problem if isinstance(case_or_problem, Case) else load_case(case_or_problem, mode)
    if mode is not None and case.problem.mode != mode:
        case = load_case(case.path, mode)
    return solve_plan(case.problem, progress=progress)


def __getattr__(name):
    if name in _API:
        module, attr = _API[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'planner' has no attribute {name!r}")
