"""Frozen geometry types of the knee model (SI units: metres, radians).

Every point names its frame in its field name: ``*_femur`` points are fixed in the femur
frame, ``*_tibia`` points in the tibia frame.  The two frames coincide at the data set's
reference flexion (only where the data assemble there; see :mod:`anatomy.io`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import numpy as np


#: the mirror that maps a left knee's frame to a right knee's (and back): z -> -z
MIRROR = np.diag([1.0, 1.0, -1.0])


def mirror(v):
    """A point or direction (..., 3) mirrored in Z (left <-> right knee frame)."""
    return None if v is None else np.asarray(v, dtype=float) * np.array([1.0, 1.0, -1.0])


def _frozen(vector) -> np.ndarray:
    arr = np.array(vector, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Ligament:
    """An isometric ligament fibre: a rigid link with a spherical pair at each end."""

    name: str
    femur: np.ndarray  # attachment on the femur, femur frame [m]
    tibia: np.ndarray  # attachment on the tibia, tibia frame [m]
    length: float  # fibre length [m]

    kind = "ligament"

    def __post_init__(self):
        object.__setattr__(self, "femur", _frozen(self.femur))
        object.__setattr__(self, "tibia", _frozen(self.tibia))


@dataclass(frozen=True)
class SphereOnPlane:
    """A femoral condyle sphere resting on a flat tibial plateau.

    Closure: distance of the sphere centre from the plane equals the radius.
    The plane normal points from the plateau towards the femur (proximal).
    """

    name: str
    sphere_centre_femur: np.ndarray
    plane_point_tibia: np.ndarray
    plane_normal_tibia: np.ndarray  # unit
    radius: float

    kind = "sphere_on_plane"

    def __post_init__(self):
        object.__setattr__(self, "sphere_centre_femur", _frozen(self.sphere_centre_femur))
        object.__setattr__(self, "plane_point_tibia", _frozen(self.plane_point_tibia))
        object.__setattr__(self, "plane_normal_tibia", _frozen(self.plane_normal_tibia))


@dataclass(frozen=True)
class SphereOnSphere:
    """A femoral sphere inside a concave spherical tibial condyle (the original method's form).

    Closure: the two centres stay ``tibial_radius - radius`` apart; kinematically (and
    statically) the contact is a rigid link between the centres.
    """

    name: str
    sphere_centre_femur: np.ndarray
    radius: float  # femoral sphere radius
    tibial_centre_tibia: np.ndarray
    tibial_radius: float  # concave tibial sphere radius (> radius)

    kind = "sphere_on_sphere"

    def __post_init__(self):
        object.__setattr__(self, "sphere_centre_femur", _frozen(self.sphere_centre_femur))
        object.__setattr__(self, "tibial_centre_tibia", _frozen(self.tibial_centre_tibia))

    @property
    def centre_distance(self) -> float:
        return self.tibial_radius - self.radius


@dataclass(frozen=True)
class Footprint:
    """A native insertion area: an ellipse in the plane through ``centre`` with normal ``normal``.

    ``frame`` is "tibia" or "femur"; ``axis_long`` is the in-plane direction of the long semi-axis.
    """

    name: str
    frame: str
    centre: np.ndarray
    axis_long: np.ndarray  # unit, in the plane
    normal: np.ndarray  # unit
    semi_axes: tuple[float, float]  # (long, short) [m]

    def __post_init__(self):
        for key in ("centre", "axis_long", "normal"):
            object.__setattr__(self, key, _frozen(getattr(self, key)))

    @property
    def area(self) -> float:
        return float(np.pi * self.semi_axes[0] * self.semi_axes[1])


@dataclass(frozen=True)
class Fibre:
    """An elastic ligament fibre of the compliant knee (Blankevoort & Huiskes 1991 law).

    ``stiffness`` k [N per unit strain]; ``reference_strain`` eps_r at the knee's reference pose,
    so the slack length is L0 = L_ref / (1 + eps_r) with L_ref the insertions' distance there.
    ``ligament`` groups bundles (e.g. "ACL" for the AM and PL bundles) for removal and resultants.
    """

    name: str
    ligament: str
    femur: np.ndarray  # femur frame [m]
    tibia: np.ndarray  # tibia frame [m]
    stiffness: float  # [N]
    reference_strain: float
    slack_length: float  # L0 [m]
    source: str = ""
    bundle: str = ""  # the bundle it belongs to (e.g. "ACLam"); "" -- the ligament's only bundle
    wrap: str = ""  # the wrap object its path goes around (a name in KneeGeometry.wraps), "" -- straight

    kind = "fibre"

    def __post_init__(self):
        object.__setattr__(self, "femur", _frozen(self.femur))
        object.__setattr__(self, "tibia", _frozen(self.tibia))


@dataclass(frozen=True)
class Compliance:
    """Settings of the compliant knee written in the knee file (``[compliance]``), SI."""

    joint_compression: float = 10.0  # [N], along the tibial long axis, keeps the unloaded state unique
    contact_stiffness: float = 0.0  # [N/m]; 0 = rigid unilateral contacts
    load_point_tibia: tuple = (0.0, 0.0, 0.0)  # default drawer load point [m]
    source: str = ""
    #: what "held at rest" measures an unloaded state's distance from (REST_REFERENCES): "rigid", the five-link
    #: passive motion (the generic knees, whose fibres are built on it); "intact", the intact compliant knee's own
    #: unloaded state at the same flexion (a measured knee, whose five-link motion is derived from its strands)
    rest_reference: str = "rigid"


REST_REFERENCES = ("rigid", "intact")


@dataclass(frozen=True)
class Wrap:
    """A wrap object of fibre paths (OpenSim's WrapEllipsoid / WrapCylinder), fixed in the femur or the tibia:
    ``centre`` and ``axes`` (rows: the object's x, y, z in that bone's frame) [m]; an ellipsoid's semi-axes
    along them, or a cylinder's radius and length (its axis along z)."""

    name: str
    kind: str  # "ellipsoid" | "cylinder"
    side: str  # "femur" | "tibia"
    centre: np.ndarray
    axes: np.ndarray  # (3, 3), orthonormal rows
    dimensions: tuple  # ellipsoid (a, b, c); cylinder (radius, length) [m]
    source: str = ""

    def __post_init__(self):
        object.__setattr__(self, "centre", _frozen(self.centre))
        object.__setattr__(self, "axes", _frozen(self.axes))


Contact = Union[SphereOnPlane, SphereOnSphere]
Element = Union[Ligament, SphereOnPlane, SphereOnSphere]


@dataclass(frozen=True)
class KneeGeometry:
    """The five constraints of the one-degree-of-freedom knee mechanism.

    ``side`` is the side written in the data file; a left knee has been mirrored in Z at
    load time (``mirrored`` is then True) so that every computation runs on a right knee
    frame: X anterior, Y proximal, Z lateral.
    """

    name: str
    side: str
    reference_flexion: float  # [rad]
    ligaments: tuple[Ligament, ...]
    contacts: tuple[Contact, ...]
    source: str = ""
    mirrored: bool = False
    landmarks: dict = field(default_factory=dict)  # optional named points [m], key ends in _femur/_tibia
    footprints: dict = field(default_factory=dict)  # optional native footprints: "tibial", "femoral"
    fibres: tuple = ()  # optional elastic fibres of the compliant knee (Fibre)
    compliance: Compliance = Compliance()
    scan: dict | None = None  # where the file frame sits in the scan it was built from (see anatomy.io._scan)
    wraps: dict = field(default_factory=dict)  # name -> Wrap (the paths of wrapped fibres)

    def to_file_frame(self, x):
        """Points or directions (..., 3) from the computation frame to the data file's own frame."""
        return mirror(x) if self.mirrored else np.asarray(x, dtype=float)

    from_file_frame = to_file_frame  # the mirror is its own inverse

    def rotation_to_file_frame(self, r):
        """A rotation matrix (tibia -> femur) in the data file's own frames."""
        return MIRROR @ r @ MIRROR if self.mirrored else np.asarray(r, dtype=float)

    @property
    def elements(self) -> tuple[Element, ...]:
        """Ligaments then contacts, in file order: the order of every force vector."""
        return tuple(self.ligaments) + tuple(self.contacts)

    @property
    def element_names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.elements)

    def element(self, name: str) -> Element:
        for e in self.elements:
            if e.name == name:
                return e
        raise KeyError(name)

    @property
    def characteristic_length(self) -> float:
        """A length scale of the knee [m] (mean ligament length), for scaling."""
        return float(np.mean([lig.length for lig in self.ligaments])) if self.ligaments else 0.05

    def replace_element(self, element: Element) -> "KneeGeometry":
        """A copy with the element of the same name replaced."""
        names = self.element_names
        if element.name not in names:
            raise KeyError(element.name)
        from dataclasses import replace

        ligs = tuple(element if e.name == element.name else e for e in self.ligaments)
        cons = tuple(element if e.name == element.name else e for e in self.contacts)
        return replace(self, ligaments=ligs, contacts=cons)
