"""What a plan is: frozen, typed data in SI units (metres, newtons, radians), holding no live
model.  Every output (text, JSON, CSV, PNG, HTML) renders these and never re-runs physics.

Coordinates are in the knee data file's own frame (a left knee's points as its file gives
them), bone by bone: ``*_tibia`` in the tibia frame, ``*_femur`` in the femur frame;
``*_uv`` are the (u, v) coordinates in a region's plane, the same in either frame.
Field names follow :class:`scipy.optimize.OptimizeResult` where they mean the same
(``success``, ``status``, ``message``, ``nit``).  A failed evaluation has ``success`` False,
a ``message`` saying why and ``deviation`` None -- never an infinite or NaN number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def frozen_array(x) -> np.ndarray:
    a = np.array(x, dtype=float)
    a.setflags(write=False)
    return a


def finite_or_none(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


class _Frozen:
    """Arrays given to the constructor are copied read-only."""

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if isinstance(value, np.ndarray):
                object.__setattr__(self, name, frozen_array(value))


@dataclass(frozen=True)
class GraftCurve(_Frozen):
    """One graft evaluated on the flexion grid by the exact path (Davies at every pose)."""

    name: str
    tibial_insertion_tibia: np.ndarray  # (3,) [m]
    femoral_insertion_femur: np.ndarray  # (3,) [m]
    success: bool
    message: str
    deviation: float | None = None  # J; None when the evaluation failed
    force: np.ndarray = None  # (n,) graft force [N], tension +
    length_change: np.ndarray = None  # (n,) length minus the length at fixation [m]
    fixation_length: float | None = None  # [m]
    element_forces: np.ndarray = None  # (n, 5) [N], the graft in the ACL's column
    element_names: tuple = ()
    moment: np.ndarray = None  # (n,) Mz [N m]
    att: np.ndarray = None  # (n,) anterior tibial translation under the drawer [m] (compliant mode)
    slack_length: float | None = None  # [m] (compliant mode)
    rest_force: np.ndarray = None  # (n,) the graft's force in the unloaded state [N] (compliant mode)


@dataclass(frozen=True)
class LocalOptimum(_Frozen):
    tibial_uv: np.ndarray  # [m]
    femoral_uv: np.ndarray
    deviation: float | None  # J at the optimum; None if the graft fails there
    success: bool
    status: str
    nit: int
    start_deviation: float
    pretension: float | None = None  # [N], compliant mode when it is a decision variable
    fixation: float | None = None  # [rad], likewise


@dataclass(frozen=True)
class Screening(_Frozen):
    """Every screened pair: a grid of each region, all pairs."""

    tibial_uv: np.ndarray  # (nt, 2) [m]
    femoral_uv: np.ndarray  # (nf, 2)
    pair_t: np.ndarray  # (N,) index into tibial_uv
    pair_f: np.ndarray
    tibial_tibia: np.ndarray  # (N, 3) [m], file frame
    femoral_femur: np.ndarray
    deviation: np.ndarray  # (N,) J, +inf where the pair is infeasible
    exact_fallback: int = 0  # pairs followed past the batch span (reconstructed mode; see planner.graft.widen)

    @property
    def best(self) -> int:
        return int(np.argmin(self.deviation))


@dataclass(frozen=True)
class PlacementError:
    """Deviation over a disc of drilling error around a plan (both bones independently)."""

    radius: float  # [m]
    samples_per_bone: int
    mean: float | None
    worst: float | None  # None when some sample is infeasible
    tibial_only_worst: float | None
    femoral_only_worst: float | None
    infeasible_fraction: float
    outside_region_fraction_tibial: float
    outside_region_fraction_femoral: float


@dataclass(frozen=True)
class RobustPlan(_Frozen):
    tibial_insertion_tibia: np.ndarray
    femoral_insertion_femur: np.ndarray
    tibial_uv: np.ndarray
    femoral_uv: np.ndarray
    deviation: float | None
    placement_error: PlacementError
    success: bool
    status: str
    nit: int
    improved: bool  # False: the nominal plan is kept (no gain in the mean over the disc)


@dataclass(frozen=True)
class SolverEvidence:
    success: bool
    status: str
    message: str
    nit: int
    optima: tuple  # LocalOptimum per start
    best_screened: float
    fallback_used: bool  # True when no local optimum beat the best screened pair (the plan is that pair)
    ipopt_best: float | None  # best deviation IPOPT itself reached (None if no start succeeded)
    seed: int
    pieces: tuple  # convex pieces per region (tibial, femoral)
    method: str  # the local searches' method (the NLP class's METHOD)


@dataclass(frozen=True)
class RegionPicture(_Frozen):
    """A region as the pictures need it: its outline and exclusions in plane coordinates [m]."""

    name: str
    outline_uv: np.ndarray  # (k, 2), closed
    exclusions_uv: tuple  # of (k, 2) outlines
    origin: np.ndarray  # plane origin, bone frame (file frame) [m]
    e_u: np.ndarray
    e_v: np.ndarray


@dataclass(frozen=True)
class PlanResult(_Frozen):
    """The plan of a case: recommended insertions, their forces, and the evidence for them."""

    case: str
    knee: str
    side: str
    mode: str
    success: bool
    status: str
    message: str
    nit: int
    tibial_insertion_tibia: np.ndarray  # (3,) [m], knee file frame
    femoral_insertion_femur: np.ndarray
    tibial_uv: np.ndarray
    femoral_uv: np.ndarray
    deviation: float
    flexion: np.ndarray  # (n,) [rad]
    fixation: float  # [rad]
    load_force: float  # [N]
    load_point_tibia: np.ndarray
    reference_force: np.ndarray  # (n,) [N]
    reference_label: str
    intact_force: np.ndarray  # the intact ACL in the same model [N]
    weights: np.ndarray
    objective: dict
    graft: GraftCurve
    native: GraftCurve
    candidates: tuple  # GraftCurve per [[candidate]]
    screening: Screening
    placement_error: PlacementError
    robust: RobustPlan | None
    solver: SolverEvidence
    regions: tuple  # RegionPicture (tibial, femoral)
    native_uv: tuple  # native insertions in the region planes (tibial, femoral) [m]
    clinical: dict | None
    warnings: tuple = ()
    timings: dict = field(default_factory=dict)
    length_change_limit: float = 1e-3  # [m]
    tunnel: dict = field(default_factory=dict)  # diameter [m] and whether it fits each native footprint
    intact_att: np.ndarray = None  # (n,) the intact knee's ATT [m] (compliant mode)
    graft_mechanics: dict = field(default_factory=dict)  # compliant mode: stiffness [N/m], pretension [N], decided
    screening_failures: dict = field(default_factory=dict)  # compliant mode: {reason: screened pairs}
    scan: dict | None = None  # where the knee file's frame sits in the scan it was built from (KneeGeometry.scan)
    footprint_centres: dict = field(default_factory=dict)  # native footprint centres, file frame [m]
    explore: dict = field(default_factory=dict)  # what the interactive report computes with (planning.explore)
    checks: tuple = ()  # planning.verdict.Check, ranked: the clinical criteria at the plan
    diagnostics: tuple = ()  # the model's own diagnostics (sign flags, active boundaries, the search)
    patient: dict = field(default_factory=dict)  # the case's identification fields, as given
    limits: dict = field(default_factory=dict)  # the clinical thresholds applied (SI)
    point_optimum: dict = field(default_factory=dict)  # the local searches' best pair (the plan recommends the zone's centre)
    zone: dict = field(default_factory=dict)  # the near-optimal zone (planning.zone); empty when the optimum is recommended

    @property
    def acceptable(self) -> bool:
        """ACCEPTABLE: every clinical check passed (a check that could not be made does not pass)."""
        return bool(self.checks) and all(c.passed for c in self.checks)
