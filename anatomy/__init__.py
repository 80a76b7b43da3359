"""Knee data and frozen geometry types (numpy only; never imports ``planner``)."""

from .errors import AclplanError
from .geometry import (MIRROR, Compliance, Contact, Element, Fibre, Footprint, KneeGeometry, Ligament, SphereOnPlane, SphereOnSphere,
                       mirror)
from .io import KneeDataError, bundled_knees, load_knee, parse_knee

__all__ = ["AclplanError", "Compliance", "Contact", "Fibre", "Element", "Footprint", "KneeGeometry", "Ligament", "MIRROR", "SphereOnPlane",
           "SphereOnSphere", "KneeDataError", "bundled_knees", "load_knee", "mirror", "parse_knee"]
