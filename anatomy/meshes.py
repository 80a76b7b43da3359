"""Triangle meshes (STL, ASCII or binary) and the surface regions that contact fits are made from.

A mesh is read once into its unique vertices (and the triangles' unit normals at their centroids);
the contact geometry of a knee is then fitted to regions of it (:func:`region`): a box in the bone's
frame and, optionally, the side of the surface that faces a direction (the articular side)."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import AclplanError


class MeshError(AclplanError):
    """A mesh file that cannot be read."""


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray  # (n, 3) unique vertices [file units]
    centroids: np.ndarray  # (m, 3) triangle centroids
    normals: np.ndarray  # (m, 3) unit normals (from the vertex order)
    path: str


def _binary(data: bytes, path) -> np.ndarray:
    if len(data) < 84:
        raise MeshError(f"{path}: too short for a binary STL")
    n = struct.unpack("<I", data[80:84])[0]
    if len(data) < 84 + 50 * n:
        raise MeshError(f"{path}: a binary STL of {n} triangles needs {84 + 50 * n} bytes, the file has {len(data)}")
    rec = np.frombuffer(data, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count=n, offset=84)
    return rec["v"].astype(float)


def _ascii(text: str, path) -> np.ndarray:
    vals = [line.split()[1:4] for line in text.splitlines() if line.strip().startswith("vertex")]
    if not vals or len(vals) % 3:
        raise MeshError(f"{path}: an ASCII STL needs vertices in threes (found {len(vals)})")
    try:
        return np.array(vals, dtype=float).reshape(-1, 3, 3)
    except ValueError:
        raise MeshError(f"{path}: a vertex line is not three numbers") from None


def read_stl(path) -> Mesh:
    """Read an STL file (ASCII or binary); coordinates as written (the caller knows the unit)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshError(f"{path}: cannot read ({exc.strerror or exc})") from None
    head = data[:512].lstrip()
    tri = _ascii(data.decode("ascii", "replace"), path) if head.startswith(b"solid") and b"facet" in head else _binary(data, path)
    if not np.all(np.isfinite(tri)):
        raise MeshError(f"{path}: a vertex is not finite")
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 0
    verts = np.unique(np.round(tri.reshape(-1, 3), 9), axis=0)
    return Mesh(verts, tri[keep].mean(axis=1), n[keep] / norm[keep, None], str(path))


def region(points, lo=None, hi=None, normals=None, facing=None, min_cos=0.0) -> np.ndarray:
    """The points inside the box [lo, hi] (any bound None: open) and, with normals and a direction
    ``facing``, whose normal makes an angle with it of cosine at least ``min_cos``."""
    p = np.asarray(points, float)
    keep = np.ones(len(p), bool)
    for k in range(3):
        if lo is not None and lo[k] is not None:
            keep &= p[:, k] >= lo[k]
        if hi is not None and hi[k] is not None:
            keep &= p[:, k] <= hi[k]
    if facing is not None:
        d = np.asarray(facing, float) / np.linalg.norm(facing)
        keep &= np.asarray(normals) @ d >= min_cos
    return p[keep]
