"""Contact geometry and clinical landmarks of a knee from its bone and cartilage meshes (frames F and T, the
meshes' own unit given by the caller), by rules fixed before any comparison with a peer or an experiment.

Contacts (one per condyle, as the five-link mechanism and the compliant knee both take them):

* femoral condyle: one sphere fitted (geometric least squares) to the subchondral-bone triangles of the
  condyle (|z| beyond ``CONDYLE_Z`` from the midline) whose outward normal faces distally or posteriorly
  (n_y or n_x below -``FACING``) in the part that meets the tibia over 0-90 deg of flexion (x below
  ``CONDYLE_X_MAX``, y below ``CONDYLE_Y_MAX``: not the trochlea, not the proximal posterior cap), its radius
  increased by the femoral cartilage thickness ``CARTILAGE`` (the subchondral surface lies about 1.7 mm,
  1.3-2.2 mm, inside the cartilage: Lenhart 2015 data as measured in the shared README on 34 vertices of the
  cartilage mesh, which is not available here).  One sphere per condyle across the distal and posterior
  facets: the distal facet's sphere alone overlaps the plateau in flexion and the posterior one alone
  leaves the extended knee several mm off its MRI pose (the feasibility study reported in the issue);
* tibial plateau: the articular cartilage surface (triangles facing proximally, n_y above ``PLATEAU_FACING``)
  of each compartment (z below / above -/+ ``PLATEAU_Z``), its central disc of radius ``PLATEAU_DISC``
  about the compartment's centroid (the rims are not where the condyles bear); the medial one a concave
  sphere (the medial plateau is concave, and a conforming plateau holds the tibia's rotation), the lateral
  one a plane (it is flat to convex: its best sphere has a radius of ~0.2 m).

Landmarks (lateral view = the femur frame's x-y plane; the clinical grids of :mod:`planner.planning.clinical`):

* ``plateau_anterior/posterior/medial/lateral_tibia``: the extreme vertices along x and z of the tibial bone within
  ``RIM_SLAB`` of the joint line (the lowest vertex of the articular, subchondral surface): the plateau's depth and
  width as a lateral / AP radiograph shows them, the tuberosity (lower) left out.  (The subchondral mesh alone
  stops short of the rim: 43.5 mm deep against the bone's 50-51 mm; Staeubli and Rauschning: 51.0 +- 5.8 mm);
* ``blumensaat_shallow_femur``: the notch outlet -- the most posterior vertex of the trochlear groove within
  ``MIDLINE`` of the notch's midline (z = the mean of the two condyle spheres' centres); measured;
* Blumensaat's line itself is NOT in these meshes (the notch roof carries no cartilage, and the subchondral mesh
  covers the articular surfaces only): it is laid through the outlet at the mean inclination to the femoral
  shaft axis (the frame's y) of 37.5 deg (range 27-48 deg; clinical_criteria.md [F10]), rising posteriorly;
* ``blumensaat_deep_femur``: where that line meets the lateral condyle's posterior border (its most posterior
  point along the line), and ``notch_floor_femur``: the lateral condyle's point farthest below the line
  (Bernard and Hertel's t and h are the lateral condyle's depth along the line and its height below it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import AclplanError
from .fits import fit_plane, fit_sphere
from .meshes import Mesh

CONDYLE_Z, FACING, CONDYLE_X_MAX, CONDYLE_Y_MAX = 12e-3, 0.5, 25e-3, 12e-3  # [m], cosine, [m], [m]
CARTILAGE = 1.7e-3  # [m]
PLATEAU_FACING, PLATEAU_Z, PLATEAU_DISC = 0.7, 5e-3, 12e-3  # cosine, [m], [m]
MIDLINE = 2e-3  # [m]
RIM_SLAB = 3e-3  # [m]
BLUMENSAAT_DEG = 37.5


class MeshFitError(AclplanError):
    """A mesh region that does not give the shape (too few triangles: the wrong mesh, unit or frame)."""


@dataclass(frozen=True)
class Fit:
    name: str
    kind: str  # "sphere" | "plane"
    centre: np.ndarray  # sphere centre, or the plane's centroid [m]
    radius: float  # sphere radius as fitted (without cartilage) [m]; 0 for a plane
    normal: np.ndarray | None  # plane normal (proximal)
    rms: float  # [m]
    n: int  # triangles

    def describe(self) -> str:
        shape = (f"sphere c ({', '.join(f'{v * 1e3:.2f}' for v in self.centre)}) mm, R {self.radius * 1e3:.2f} mm"
                 if self.kind == "sphere" else
                 f"plane through ({', '.join(f'{v * 1e3:.2f}' for v in self.centre)}) mm, normal "
                 f"({', '.join(f'{v:.4f}' for v in self.normal)})")
        return f"{self.name}: {shape}, RMS {self.rms * 1e3:.2f} mm over {self.n} triangles"


def _need(points, what, n=50):
    if len(points) < n:
        raise MeshFitError(f"{what}: {len(points)} triangles in the region (need {n}): is it the right mesh, in metres, "
                           "in its bone's frame?")
    return points


def condyle(femur: Mesh, side: str) -> Fit:
    c, n = femur.centroids, femur.normals
    z = c[:, 2] if side == "lateral" else -c[:, 2]
    keep = ((z > CONDYLE_Z) & ((n[:, 1] < -FACING) | (n[:, 0] < -FACING)) & (c[:, 0] < CONDYLE_X_MAX)
            & (c[:, 1] < CONDYLE_Y_MAX))
    pts = _need(c[keep], f"{side} femoral condyle")
    s = fit_sphere(pts, f"{side} femoral condyle")
    return Fit(f"{side} femoral condyle", "sphere", s.centre, s.radius, None, s.rms, len(pts))


def plateau(cartilage: Mesh, side: str, kind: str) -> Fit:
    c, n = cartilage.centroids, cartilage.normals
    z = c[:, 2] if side == "lateral" else -c[:, 2]
    top = _need(c[(n[:, 1] > PLATEAU_FACING) & (z > PLATEAU_Z)], f"{side} tibial plateau")
    mid = top.mean(axis=0)
    disc = _need(top[np.hypot(top[:, 0] - mid[0], top[:, 2] - mid[2]) < PLATEAU_DISC], f"{side} tibial plateau (centre)")
    if kind == "sphere":
        s = fit_sphere(disc, f"{side} tibial plateau")
        if s.centre[1] < disc[:, 1].mean():
            raise MeshFitError(f"{side} tibial plateau: the fitted sphere is convex (centre below the surface)")
        return Fit(f"{side} tibial plateau", "sphere", s.centre, s.radius, None, s.rms, len(disc))
    p = fit_plane(disc, f"{side} tibial plateau")
    normal = p.normal if p.normal[1] > 0 else -p.normal
    return Fit(f"{side} tibial plateau", "plane", p.point, 0.0, normal, p.rms, len(disc))


def contact(name, femoral: Fit, tibial: Fit) -> dict:
    """The knee/1 [[contact]] table (mm) of a condyle sphere (plus cartilage) on its plateau fit."""
    mm = lambda v: [round(float(x) * 1e3, 6) for x in v]  # noqa: E731
    r = round((femoral.radius + CARTILAGE) * 1e3, 6)
    if tibial.kind == "sphere":
        return {"name": name, "kind": "sphere_on_sphere", "sphere_centre_femur": mm(femoral.centre), "radius": r,
                "tibial_centre_tibia": mm(tibial.centre), "tibial_radius": round(tibial.radius * 1e3, 6)}
    return {"name": name, "kind": "sphere_on_plane", "sphere_centre_femur": mm(femoral.centre), "radius": r,
            "plane_point_tibia": mm(tibial.centre), "plane_normal_tibia": [round(float(v), 10) for v in tibial.normal]}


def gap_at_reference(femoral: Fit, tibial: Fit) -> float:
    """The contact's gap [m] with both frames coinciding (the MRI pose): < 0 where the fits overlap."""
    r = femoral.radius + CARTILAGE
    if tibial.kind == "sphere":
        return float(tibial.radius - np.linalg.norm(femoral.centre - tibial.centre) - r)
    return float(tibial.normal @ (femoral.centre - tibial.centre) - r)


def landmarks(femur: Mesh, tibia_subchondral: Mesh, tibia_bone: Mesh, medial: Fit, lateral: Fit) -> dict:
    """The clinical landmarks (m, knee/1 names) by the rules of the module docstring."""
    line_y = float(tibia_subchondral.vertices[:, 1].min())
    bv = tibia_bone.vertices
    v = _need(bv[np.abs(bv[:, 1] - line_y) < RIM_SLAB], "tibial bone at the joint line", 20)
    out = {"plateau_anterior_tibia": v[np.argmax(v[:, 0])], "plateau_posterior_tibia": v[np.argmin(v[:, 0])],
           "plateau_medial_tibia": v[np.argmin(v[:, 2])], "plateau_lateral_tibia": v[np.argmax(v[:, 2])]}
    zc = 0.5 * (medial.centre[2] + lateral.centre[2])
    fv = femur.vertices
    groove = _need(fv[(np.abs(fv[:, 2] - zc) < MIDLINE) & (fv[:, 1] < 0.0)], "trochlear groove at the notch midline", 5)
    outlet = groove[np.argmin(groove[:, 0])]
    a = math.radians(BLUMENSAAT_DEG)
    line = np.array([-math.sin(a), math.cos(a), 0.0])  # from the outlet towards the deep end
    below = np.array([-math.cos(a), -math.sin(a), 0.0])  # perpendicular, towards the notch floor (distal)
    lat = fv[fv[:, 2] > CONDYLE_Z]
    rel = (lat - outlet) * np.array([1.0, 1.0, 0.0])
    t = rel @ line
    h = rel @ below
    deep = outlet + t.max() * line
    floor = lat[np.argmax(h)].copy()
    floor[2] = outlet[2]
    out.update({"blumensaat_shallow_femur": outlet, "blumensaat_deep_femur": deep, "notch_floor_femur": floor})
    return {k: np.asarray(p, float) for k, p in out.items()}
