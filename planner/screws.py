"""Screws: unit wrenches, unit twists, reciprocity.

One order for every spatial vector, stated once:
  wrench = (moment about the frame origin; force)      -- the method's  $ = (S0 x S; S)
  twist  = (angular velocity; velocity of the point at the origin)
so the reciprocal product (the power of a wrench on a twist) is a plain dot product.
"""

from __future__ import annotations

import numpy as np


def cross(a, b) -> np.ndarray:
    """a x b on the last axis (the explicit formula: np.cross is slow on 3-vectors)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def force_wrench(direction, point) -> np.ndarray:
    """Unit wrench of a force of unit ``direction`` whose line passes through ``point``.

    Works on stacks: ``direction`` and ``point`` of shape (..., 3) give (..., 6).
    """
    s = np.asarray(direction, dtype=float)
    s0 = np.asarray(point, dtype=float)
    return np.concatenate([cross(s0, s), s], axis=-1)


def moment_wrench(axis) -> np.ndarray:
    """Unit wrench of a pure moment about ``axis``: (S; 0)."""
    s = np.asarray(axis, dtype=float)
    return np.concatenate([s, np.zeros_like(s)], axis=-1)


def rotation_twist(axis, point) -> np.ndarray:
    """Unit twist of a rotation about the line of ``axis`` through ``point``: (S; S0 x S)."""
    s = np.asarray(axis, dtype=float)
    s0 = np.asarray(point, dtype=float)
    return np.concatenate([s, cross(s0, s)], axis=-1)


def translation_twist(direction) -> np.ndarray:
    """Unit twist of a translation along ``direction``: (0; S)."""
    s = np.asarray(direction, dtype=float)
    return np.concatenate([np.zeros_like(s), s], axis=-1)


def reciprocal_product(twist, wrench) -> np.ndarray:
    """Power of ``wrench`` on ``twist`` (zero when they are reciprocal)."""
    return np.sum(np.asarray(twist) * np.asarray(wrench), axis=-1)


def transform_wrench(wrench, rotation, translation) -> np.ndarray:
    """Re-express a wrench in a frame B given the pose of A in B: x_B = t + R x_A."""
    w = np.asarray(wrench, dtype=float)
    m, f = w[..., :3], w[..., 3:]
    f_b = f @ np.asarray(rotation).T
    m_b = m @ np.asarray(rotation).T + cross(translation, f_b)
    return np.concatenate([m_b, f_b], axis=-1)


def point_velocity(twist, point) -> np.ndarray:
    """Velocity of ``point`` moving with ``twist``."""
    t = np.asarray(twist, dtype=float)
    return t[..., 3:] + cross(t[..., :3], point)
