"""Assemble a patient's knee from a markups file (see :mod:`anatomy.build` for the frames), with
missing elements filled from a template knee by a least-squares similarity transform per bone."""

from __future__ import annotations

import math

import numpy as np

from .build import BuildError, Built, check_complete, check_insertions, femur_frame, fit_surfaces, scan_flexion, side_of
from .fits import fit_outline
from .geometry import MIRROR, Fibre, Footprint, KneeGeometry, Ligament, SphereOnPlane, SphereOnSphere
from .landmarks import _POINTS, classify, normal_label
from .markups import RAS_FROM_LPS, Markups

FEMORAL_LANDMARKS = ("blumensaat_deep", "blumensaat_shallow", "notch_floor")
TIBIAL_LANDMARKS = ("plateau_anterior", "plateau_posterior", "plateau_medial", "plateau_lateral")


def similarity(src, dst):
    """(s, R, t) minimising sum |s R src + t - dst|^2 (Umeyama 1991)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    u, d, vt = np.linalg.svd(b.T @ a / len(src))
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    r = u @ sign @ vt
    s = float(np.trace(np.diag(d) @ sign) / np.mean(np.sum(a * a, axis=1)))
    return s, r, md - s * r @ ms


def _template_points(t: KneeGeometry):
    """Named points of the template (computation frame): femoral, tibial."""
    fem, tib = {}, {}
    for lig in t.ligaments:
        fem[f"{lig.name.lower()}_femur"], tib[f"{lig.name.lower()}_tibia"] = lig.femur, lig.tibia
    for c in t.contacts:
        fem[f"{c.name}_condyle"] = c.sphere_centre_femur
    for k, v in t.landmarks.items():
        (fem if k.endswith("_femur") else tib)[k.rsplit("_", 1)[0]] = v
    return fem, tib


def _transform(name, tpl: dict, pat: dict):
    shared = sorted(set(tpl) & set(pat))
    if len(shared) < 3 or np.linalg.matrix_rank(np.array([pat[k] for k in shared]) - pat[shared[0]], tol=1e-4) < 2:
        raise BuildError(f"--template: the {name} shares {len(shared)} landmarks with the template "
                         f"({', '.join(shared) or 'none'}); a similarity transform needs 3 that are not collinear")
    s, r, t = similarity([tpl[k] for k in shared], [pat[k] for k in shared])
    rms = float(np.sqrt(np.mean([np.sum((s * r @ tpl[k] + t - pat[k]) ** 2) for k in shared])))
    return (lambda x: s * r @ np.asarray(x) + t), (lambda v: r @ np.asarray(v)), s, shared, rms


class _Assembly:
    """The patient's named points and fits in the computation frame (femur frame at the scan pose,
    mirrored to a right knee for a left one), and the template's transforms when one is given."""

    def __init__(self, markups: Markups, side, plateau, template):
        fid, curves = markups.fiducials(), markups.curves()
        points, groups, outlines, unknown = classify(markups.path, fid, curves)
        undefined = {_POINTS.get(normal_label(lab), normal_label(lab)) for lab in markups.undefined()}
        self.missing = check_complete(points, groups, template, undefined)
        for need in ("medial_epicondyle", "lateral_epicondyle"):
            if need in self.missing:
                raise BuildError(f"missing landmark '{need}': the femur frame is built from the patient's own "
                                 "epicondyles, hip (or shaft) and ankle (or shaft) -- a template cannot supply them")
        if any("/" in m for m in self.missing) or any(k in self.missing for k in ("medial_condyle", "lateral_condyle")):
            raise BuildError("missing landmarks: " + ", ".join(self.missing) + " (frame landmarks and condyle surface "
                             "points cannot come from a template)")
        self.fits = fit_surfaces(groups, plateau)
        self.centroids = {k: v.mean(axis=0) for k, v in groups.items() if k.endswith("plateau")}
        self.side = self._side(points, side)
        self.origin, self.e = femur_frame(points, self.fits, self.side)
        self.mirror = MIRROR if self.side == "left" else np.eye(3)
        self.points = {k: self.to_c(v) for k, v in points.items()}
        self.outlines, self.unknown = outlines, unknown
        check_insertions(points, self.fits, self.centroids)
        self.flexion = scan_flexion(points, self.centroids, self.e) if len(self.centroids) == 2 else None

    def _side(self, points, side):
        if "acl_tibia" in points and "pcl_tibia" in points:
            found = side_of(points)
            if side is not None and side != found:
                raise BuildError(f"--side {side} contradicts the landmarks: they describe a {found} knee (the ACL's tibial "
                                 "insertion lies anterior of the PCL's); check the epicondyle labels")
            return found
        if side is None:
            raise BuildError("cannot tell the side without acl_tibia and pcl_tibia: give them, or --side")
        return side

    def to_c(self, x):
        """Scan (LPS m) -> computation frame."""
        return self.mirror @ (self.e.T @ (np.asarray(x) - self.origin))

    def dir_c(self, v):
        return self.mirror @ (self.e.T @ np.asarray(v))


def _contacts(a: _Assembly, fill, prov):
    out = []
    for side_name in ("medial", "lateral"):
        sph, pl = a.fits[f"{side_name}_condyle"], a.fits.get(f"{side_name}_plateau")
        c = a.to_c(sph.centre)
        if pl is None:
            out.append(fill("contact", side_name))
            continue
        if hasattr(pl, "normal"):
            q, n = a.to_c(a.centroids[f"{side_name}_plateau"]), a.dir_c(pl.normal)
            n = n if n @ (c - q) > 0 else -n
            height = float(n @ (c - q))
            if height <= 1e-3:
                raise BuildError(f"'{side_name}_condyle' lies {height * 1e3:.1f} mm above the '{side_name}_plateau' plane: "
                                 "plateau points on the wrong condyle, or swapped labels?")
            out.append(SphereOnPlane(side_name, c, q, n, height))
            prov.append(f"contact {side_name}: condyle sphere fit r = {sph.radius * 1e3:.2f} mm (RMS {sph.rms * 1e3:.2f} mm, "
                        f"{sph.n} points), plateau plane fit (RMS {pl.rms * 1e3:.2f} mm, {pl.n} points); radius = the "
                        f"centre's height above the plane in the scan pose, {height * 1e3:.2f} mm")
        else:
            t = a.to_c(pl.centre)
            dist = float(np.linalg.norm(c - t))
            if pl.radius - dist <= 1e-3:
                raise BuildError(f"'{side_name}_plateau': the fitted plateau sphere (radius {pl.radius * 1e3:.1f} mm) does "
                                 f"not hold the condyle sphere {dist * 1e3:.1f} mm from its centre: is the plateau concave?")
            out.append(SphereOnSphere(side_name, c, pl.radius - dist, t, pl.radius))
            prov.append(f"contact {side_name}: condyle sphere fit (RMS {sph.rms * 1e3:.2f} mm), concave plateau sphere fit "
                        f"R = {pl.radius * 1e3:.2f} mm (RMS {pl.rms * 1e3:.2f} mm); condyle radius = R - centre distance")
    return tuple(out)


def _ligaments(a: _Assembly, fill, prov):
    out = []
    for name in ("ACL", "PCL", "MCL"):
        ends = {}
        for bone in ("femur", "tibia"):
            key = f"{name.lower()}_{bone}"
            ends[bone] = a.points[key] if key in a.points else fill("point", key)
        length = float(np.linalg.norm(ends["femur"] - ends["tibia"]))
        out.append(Ligament(name, ends["femur"], ends["tibia"], length))
        prov.append(f"ligament {name}: labels {name.lower()}_femur, {name.lower()}_tibia; length = the scan-pose "
                    f"distance {length * 1e3:.2f} mm")
    return tuple(out)


def _footprints(a: _Assembly, prov):
    out = {}
    for which, bone in (("tibial", "tibia"), ("femoral", "femur")):
        key = f"acl_{which}_footprint"
        if key in a.outlines:
            e = fit_outline(a.outlines[key], key)
            axis, normal = a.dir_c(e.axis_long), a.dir_c(e.normal)
            # an outline has no direction: the long axis points anterior, the normal proximal (tibia) or
            # lateral (femur), as in the bundled knees, so that region (u, v) coordinates mean the same
            axis = axis if axis[0] >= 0 else -axis
            normal = normal if normal[1 if which == "tibial" else 2] >= 0 else -normal
            out[which] = Footprint(which, bone, a.to_c(e.centre), axis, normal, e.semi_axes)
            prov.append(f"footprint {which}: ellipse of the closed curve '{key}' ({len(a.outlines[key])} points), "
                        f"{e.semi_axes[0] * 1e3:.2f} x {e.semi_axes[1] * 1e3:.2f} mm, plane RMS {e.rms * 1e3:.2f} mm")
    return out


def _landmarks(a: _Assembly):
    out = {}
    for key in FEMORAL_LANDMARKS + TIBIAL_LANDMARKS:
        if key in a.points:
            out[f"{key}_{'femur' if key in FEMORAL_LANDMARKS else 'tibia'}"] = a.points[key]
    return out


class _Template:
    """Fills what the patient's landmarks lack from a template knee, mapped bone by bone."""

    FIBRE_LABELS = {"ACL_AM": ("acl_am_femur", "acl_am_tibia"), "ACL_PL": ("acl_pl_femur", "acl_pl_tibia"),
                    "LCL": ("lcl_femur", "lcl_fibula")}

    def __init__(self, knee: KneeGeometry, a: _Assembly, prov):
        self.knee, self.a, self.used = knee, a, []
        tf, tt = _template_points(knee)
        pf = {k: v for k, v in a.points.items() if k.endswith("_femur") or k in FEMORAL_LANDMARKS}
        pf.update({k: a.to_c(a.fits[k].centre) for k in ("medial_condyle", "lateral_condyle")})
        pt = {k: v for k, v in a.points.items() if k.endswith("_tibia") or k in TIBIAL_LANDMARKS}
        self.fmap, self.fdir, self.sf, shf, rf = _transform("femur", tf, pf)
        self.tmap, self.tdir, self.st, sht, rt = _transform("tibia", tt, pt)
        prov.append(f"template {knee.name}: femur mapped by a similarity transform on {', '.join(shf)} (scale {self.sf:.3f}, "
                    f"RMS {rf * 1e3:.2f} mm); tibia on {', '.join(sht)} (scale {self.st:.3f}, RMS {rt * 1e3:.2f} mm)")

    def __call__(self, kind, key):
        self.used.append(key)
        if kind == "point":
            name, bone = key.rsplit("_", 1)
            lig = next(x for x in self.knee.ligaments if x.name.lower() == name)
            return self.fmap(lig.femur) if bone == "femur" else self.tmap(lig.tibia)
        c = next(x for x in self.knee.contacts if x.name == key)
        centre = self.a.to_c(self.a.fits[f"{key}_condyle"].centre)
        if c.kind == "sphere_on_plane":
            q, n = self.tmap(c.plane_point_tibia), self.tdir(c.plane_normal_tibia)
            return SphereOnPlane(key, centre, q, n, float(n @ (centre - q)))
        t = self.tmap(c.tibial_centre_tibia)
        rt = c.tibial_radius * self.st
        return SphereOnSphere(key, centre, rt - float(np.linalg.norm(centre - t)), t, rt)

    def fibres(self):
        out, s = [], math.sqrt(self.sf * self.st)
        for f in self.knee.fibres:
            lab = self.FIBRE_LABELS.get(f.name, (None, None))
            fem = self.a.points.get(lab[0]) if lab[0] else None
            tib = self.a.points.get(lab[1]) if lab[1] else None
            fem = self.fmap(f.femur) if fem is None else fem
            tib = self.tmap(f.tibia) if tib is None else tib
            slack = s * f.slack_length  # geometric similarity: the slack length scales with the knee
            eps = float(np.linalg.norm(fem - tib)) / slack - 1.0
            out.append(Fibre(f.name, f.ligament, fem, tib, f.stiffness, eps, slack, f"template {self.knee.name}"))
        return tuple(out)

    def footprints(self, have):
        out = {}
        for which, fp in self.knee.footprints.items():
            if which not in have:
                m, d, s = (self.tmap, self.tdir, self.st) if fp.frame == "tibia" else (self.fmap, self.fdir, self.sf)
                out[which] = Footprint(which, fp.frame, m(fp.centre), d(fp.axis_long), d(fp.normal),
                                       (fp.semi_axes[0] * s, fp.semi_axes[1] * s))
                self.used.append(f"footprint.{which}")
        return out

    def landmarks(self, have):
        out = {}
        for k, v in self.knee.landmarks.items():
            if k not in have:
                out[k] = self.fmap(v) if k.endswith("_femur") else self.tmap(v)
                self.used.append(f"landmarks.{k}")
        return out


def _scan_table(a: _Assembly, frame) -> dict:
    """[scan]: x_scan = origin + axes^T x_file in the markups' system and units (x_file in mm)."""
    e = a.e if frame.system == "LPS" else RAS_FROM_LPS @ a.e
    return {"system": frame.system, "units": frame.units, "origin": frame.to_file(a.origin), "axes": e.T}


def build_knee(markups: Markups, template: KneeGeometry | None = None, side=None, plateau="plane",
               name="patient") -> Built:
    """The patient's knee (computation frame, SI) from the markups; see :mod:`anatomy.build`."""
    prov = [f"built by aclplan knee build from {markups.path} ({markups.frame.system}, {markups.frame.units})"]
    a = _Assembly(markups, side, plateau, template)
    tpl = _Template(template, a, prov) if template is not None else None

    def fill(kind, key):
        if tpl is None:
            raise BuildError(f"missing landmarks: {key}")
        prov.append(f"  {kind} {key}: FROM THE TEMPLATE {template.name}")
        return tpl(kind, key)

    ligaments, contacts = _ligaments(a, fill, prov), _contacts(a, fill, prov)
    if a.flexion is None:
        raise BuildError("the scan's flexion needs both plateaus (medial_plateau and lateral_plateau surface points)")
    footprints, landmarks = _footprints(a, prov), _landmarks(a)
    fibres = ()
    if tpl is not None:
        footprints.update(tpl.footprints(footprints))
        landmarks.update(tpl.landmarks(landmarks))
        fibres = tpl.fibres()
    prov.append(f"side {a.side} (from the landmarks); scan flexion {math.degrees(a.flexion):.2f} deg = the reference flexion")
    if a.unknown:
        prov.append("labels not in the vocabulary (ignored): " + ", ".join(a.unknown))
    knee = KneeGeometry(name, a.side, a.flexion, ligaments, contacts, f"aclplan knee build from {markups.path}",
                        a.side == "left", landmarks, footprints, fibres,
                        template.compliance if template is not None else KneeGeometry.__dataclass_fields__["compliance"].default,
                        _scan_table(a, markups.frame))
    rms = {k: v.rms for k, v in a.fits.items()}
    return Built(knee, prov, rms, a.side, a.flexion, tuple(tpl.used) if tpl else (), tuple(a.unknown))
