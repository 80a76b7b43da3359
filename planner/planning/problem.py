"""A planning problem: the knee, the allowed regions, the mode, the grid and the objective."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from anatomy import AclplanError, KneeGeometry

from ..model.mechanism import DrawerLoad
from .regions import Region

#: flexion grids longer than this are refused by the planner
MAX_ANGLES = 2000


class PlanError(AclplanError):
    """A planning problem that cannot be solved as posed; the message says which part."""


@dataclass(frozen=True)
class ObjectiveSpec:
    """J = sum w (F - F_ref)^2 / sum w F_ref^2 (``least_squares``) or max w |F - F_ref| / max w |F_ref|
    (``minimax``); plus mu sum w ((L - L_fix)/L_fix)^2 / sum w (``isometry_weight`` mu, native mode);
    plus a sum w (ATT - ATT_ref)^2 / sum w ATT_ref^2 (``att_weight`` a, compliant mode); optionally
    F >= 0 at every angle (``tension_only``)."""

    kind: str = "least_squares"
    weights: tuple | None = None  # per grid angle; default uniform
    isometry_weight: float = 0.0
    tension_only: bool = False
    att_weight: float = 0.0  # compliant mode: + a sum w (ATT - ATT_ref)^2 / sum w ATT_ref^2 (restored laxity)


@dataclass(frozen=True)
class GraftSpec:
    """The graft's mechanics (compliant mode): a spring of ``stiffness`` [N/m] fixed with ``pretension``
    [N] at the problem's fixation angle; with bounds, pretension [N] and fixation [rad] are decision
    variables of the local searches as well (the surgeon chooses them too)."""

    stiffness: float = 171e3
    pretension: float = 90.0
    pretension_bounds: tuple | None = None
    fixation_bounds: tuple | None = None

    @property
    def decided(self) -> bool:
        return self.pretension_bounds is not None or self.fixation_bounds is not None

@dataclass(frozen=True)
class Candidate:
    """A surgeon's proposal, evaluated beside the plan (computation frame, SI)."""

    name: str
    tibial: np.ndarray  # tibia frame [m]
    femoral: np.ndarray  # femur frame [m]


@dataclass(frozen=True)
class PlanProblem:
    """Everything the planner needs (SI units; points and regions in the computation frame,
    which is the knee file's frame mirrored in Z for a left knee)."""

    knee: KneeGeometry
    tibial_region: Region
    femoral_region: Region
    mode: str = "native"
    flexion: tuple = tuple(np.radians(np.arange(0.0, 90.0 + 1e-9, 5.0)))
    fixation: float = math.radians(30.0)
    load: DrawerLoad = DrawerLoad()
    reference: tuple | None = None  # N per grid angle; None: the intact ACL of the same model
    reference_label: str = "intact ACL (same model and load)"
    objective: ObjectiveSpec = ObjectiveSpec()
    placement_radius: float = 2e-3
    placement_samples: int = 24  # points per bone in the error disc
    robust: bool = True
    robust_samples: int = 24  # points per bone in the robust objective's disc
    seed: int = 0
    screening_points: int = 48  # grid points per region
    max_starts: int = 64
    candidates: tuple = ()  # Candidate
    length_change_limit: float = 1e-3  # warn when the graft's length changes more than this [m]
    tunnel_diameter: float = 9e-3  # [m], the tibial tunnel's (and the femoral one's unless given below)
    femoral_tunnel_diameter: float | None = None  # [m]
    tunnel_apertures: bool = False  # the whole tunnel (a disc) in the region and clear of its exclusions
    robust_tunnel_inside: bool = False  # the robust plan keeps the tunnel inside under the whole drilling error
    graft: GraftSpec = GraftSpec()
    roof_clearance: float = 0.0  # [m] required between the graft and Blumensaat's line in maximal extension
    name: str = "plan"
    clinical_constraints: bool = True  # the limits below are constraints of the screening and the local searches
    roof_flexion: float = 0.0  # [rad] the knee's maximal extension, where the roof is checked (cut to the reachable range)
    back_wall: float = 2e-3  # [m] bone left behind the femoral tunnel's edge (the notch's deep border)
    max_shortening: float = 1e-3  # [m] native mode: the graft may shorten this much from fixation (else it goes slack)
    max_rms_force_error: float = 10.0  # [N] the verdict's force-match threshold
    graft_diameter: float | None = None  # [m] the graft's own (default: the tibial tunnel's)
    near_optimal_tolerance: float = 1.0  # [N] RMS force error above the best that still counts as near-optimal
    landmark_sigma: float = 1e-3  # [m] landmark uncertainty (per coordinate) for the recommendation
    landmark_samples: int | None = None  # knees sampled within it (default by mode: planning.uncertainty.SAMPLES)
    recommendation: str = "zone_centre"  # or "optimum": recommend the point optimum itself
    patient: dict = field(default_factory=dict)  # identification: patient id, surgeon, date, ... (strings)

    def tunnel_radius(self, which: str) -> float:
        """The tunnel's radius [m] on the tibial or femoral side."""
        d = self.femoral_tunnel_diameter if which == "femoral" and self.femoral_tunnel_diameter else self.tunnel_diameter
        return 0.5 * d

    @property
    def graft_radius(self) -> float:
        return 0.5 * (self.graft_diameter if self.graft_diameter else self.tunnel_diameter)

    def aperture(self, which: str) -> float:
        """The radius the planner keeps clear of the region's boundaries [m] (0: points, not apertures)."""
        return self.tunnel_radius(which) if self.tunnel_apertures else 0.0


def vogel_disc(n: int, radius: float) -> np.ndarray:
    """n points spread evenly over a disc (sunflower pattern), the centre first."""
    k = np.arange(n)
    r = radius * np.sqrt(k / max(n - 1, 1))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
