"""Knee data and frozen geometry types (numpy only; never imports ``planner``)."""

from .geometry import Contact, Element, Footprint, KneeGeometry, Ligament, SphereOnPlane, SphereOnSphere
from .io import KneeDataError, bundled_knees, load_knee, parse_knee

__all__ = ["Contact", "Element", "Footprint", "KneeGeometry", "Ligament", "SphereOnPlane", "SphereOnSphere",
           "KneeDataError", "bundled_knees", "load_knee", "parse_knee"]
