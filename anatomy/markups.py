"""3D Slicer markups (``.mrk.json``, schema v1.0.3) and plain ``label,x,y,z`` CSV: read and write.

Slicer stores point lists (``type = "Fiducial"``), curves (``Curve``, ``ClosedCurve``) and other
markups; each has a ``coordinateSystem`` (``LPS``, the default, or ``RAS``: LPS -> RAS negates x
and y) and ``coordinateUnits`` (``mm``, the default, or ``um``), and control points with a
``label``, a ``position`` and a ``positionStatus`` -- only ``defined`` points are used.  Inside
the tool every scan point is in LPS metres; :class:`ScanFrame` remembers what the file used so
that a plan goes back in the same system and units.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import AclplanError

SCHEMA = "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#"
UNITS = {"mm": 1e-3, "um": 1e-6}
SYSTEMS = ("LPS", "RAS")
RAS_FROM_LPS = np.diag([-1.0, -1.0, 1.0])


class MarkupsError(AclplanError):
    """A markups file that cannot be used; the message names the file and the markup or label."""


@dataclass(frozen=True)
class ScanFrame:
    """The coordinate system and units of the input, for writing results back."""

    system: str = "LPS"
    units: str = "mm"

    def to_file(self, lps_m) -> np.ndarray:
        """LPS metres -> the file's system and units."""
        x = np.asarray(lps_m, float)
        x = x @ RAS_FROM_LPS.T if self.system == "RAS" else x
        return x / UNITS[self.units]

    def from_file(self, x) -> np.ndarray:
        x = np.asarray(x, float) * UNITS[self.units]
        return x @ RAS_FROM_LPS.T if self.system == "RAS" else x


@dataclass(frozen=True)
class Markup:
    """One markup: its type and name, and its defined points (label, LPS metres); the labels of
    points that were present but not defined are kept to say so."""

    type: str
    name: str
    labels: tuple
    points: np.ndarray  # (k, 3) LPS [m]
    undefined: tuple


@dataclass(frozen=True)
class Markups:
    path: str
    frame: ScanFrame
    items: tuple  # Markup

    def fiducials(self) -> dict:
        """label (as written) -> LPS point [m] of every defined point of every point list."""
        out = {}
        for m in self.items:
            if m.type == "Fiducial":
                for label, x in zip(m.labels, m.points):
                    if label in out:
                        raise MarkupsError(f"{self.path}: label '{label}' is used twice: labels must be unique")
                    out[label] = x
        return out

    def curves(self) -> dict:
        """name -> (k, 3) LPS points [m] of every closed curve (by the markup's name, lower case)."""
        return {m.name.lower(): m.points for m in self.items if m.type in ("ClosedCurve", "Curve")}

    def undefined(self) -> set:
        return {lab for m in self.items for lab in m.undefined}


def _fail(path, msg):
    raise MarkupsError(f"{path}: {msg}")


def _control_points(path, k, mk, frame):
    labels, pts, undefined = [], [], []
    cps = mk.get("controlPoints", [])
    if not isinstance(cps, list):
        _fail(path, f"markup {k + 1}: 'controlPoints' must be a list")
    for j, cp in enumerate(cps):
        if not isinstance(cp, dict):
            _fail(path, f"markup {k + 1}, control point {j + 1}: not an object")
        label = str(cp.get("label", "")).strip() or f"{mk.get('name', 'markup')}-{j + 1}"
        if cp.get("positionStatus", "defined") != "defined":
            undefined.append(label)
            continue
        pos = cp.get("position")
        if not (isinstance(pos, list) and len(pos) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                                 and math.isfinite(v) for v in pos)):
            _fail(path, f"point '{label}': 'position' must be three finite numbers")
        labels.append(label)
        pts.append(frame.from_file(pos))
    return labels, np.array(pts, float).reshape(-1, 3), tuple(undefined)


def _frame_of(path, k, mk) -> ScanFrame:
    system = mk.get("coordinateSystem", "LPS")
    units = mk.get("coordinateUnits", "mm")
    if system not in SYSTEMS:
        _fail(path, f"markup {k + 1}: unknown coordinateSystem {system!r} (LPS or RAS)")
    if units not in UNITS:
        _fail(path, f"markup {k + 1}: unknown coordinateUnits {units!r} (mm or um)")
    return ScanFrame(system, units)


def read_markups(path) -> Markups:
    """Read a ``.mrk.json`` file (or ``.csv``: see :func:`read_csv`)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return read_csv(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MarkupsError(f"{path}: no such markups file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MarkupsError(f"{path}: malformed JSON: {str(exc).splitlines()[0]}") from None
    except OSError as exc:
        raise MarkupsError(f"{path}: cannot read: {exc.strerror}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("markups"), list) or not doc["markups"]:
        _fail(path, "not a Slicer markups file (no 'markups' list)")
    items, frames = [], set()
    for k, mk in enumerate(doc["markups"]):
        if not isinstance(mk, dict):
            _fail(path, f"markup {k + 1}: not an object")
        frame = _frame_of(path, k, mk)
        frames.add(frame)
        labels, pts, undefined = _control_points(path, k, mk, frame)
        items.append(Markup(str(mk.get("type", "")), str(mk.get("name", "")).strip(), tuple(labels), pts, undefined))
    if not any(m.type == "Fiducial" for m in items):
        _fail(path, "no point list (a markup of type 'Fiducial') in the file")
    if len(frames) > 1:
        _fail(path, "markups in different coordinate systems or units: export them in one")
    return Markups(str(path), frames.pop(), tuple(items))


def read_csv(path, system="LPS", units="mm") -> Markups:
    """A ``label,x,y,z`` table (a header row is allowed) as one point list."""
    path = Path(path)
    frame = ScanFrame(system, units)
    try:
        rows = list(csv.reader(path.read_text(encoding="utf-8").splitlines()))
    except FileNotFoundError:
        raise MarkupsError(f"{path}: no such markups file") from None
    labels, pts = [], []
    for i, row in enumerate(rows, 1):
        if not row or not "".join(row).strip():
            continue
        if len(row) != 4:
            _fail(path, f"line {i}: expected label,x,y,z")
        try:
            xyz = [float(v) for v in row[1:]]
        except ValueError:
            if i == 1:
                continue  # header
            _fail(path, f"line {i}: x, y, z must be numbers")
        if not all(math.isfinite(v) for v in xyz):
            _fail(path, f"line {i}: x, y, z must be finite")
        labels.append(row[0].strip())
        pts.append(frame.from_file(xyz))
    if not labels:
        _fail(path, "no points")
    return Markups(str(path), frame, (Markup("Fiducial", path.stem, tuple(labels), np.array(pts), ()),))


def fiducials_document(points: dict, frame: ScanFrame, name: str, descriptions: dict | None = None) -> dict:
    """A markups document with one point list: label -> LPS point [m], written in ``frame``."""
    cps = [{"id": str(i + 1), "label": lab, "description": (descriptions or {}).get(lab, ""),
            "position": [round(float(v), 9) for v in frame.to_file(p)], "orientation": [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0],
            "selected": True, "locked": True, "visibility": True, "positionStatus": "defined"}
           for i, (lab, p) in enumerate(points.items())]
    return {"@schema": SCHEMA, "markups": [{"type": "Fiducial", "name": name, "coordinateSystem": frame.system,
                                            "coordinateUnits": frame.units, "controlPoints": cps}]}
