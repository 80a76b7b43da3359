"""Screws: unit wrenches, unit twists, reciprocity.

One order for every spatial vector, stated once:
  wrench = (moment about the frame origin; force)      -- the method's  $ = (S0 x S; S)
  twist  = (angular velocity; velocity of the point at the origin)
so the reciprocal product (the power of a wrench on a twist) is a plain dot product.
"""

from __future__ import annotations

import numpy as np

from .backend import NUMPY


def cross(a, b) -> np.ndarray:
    """a x b on the last axis (the explicit formula: np.cross is slow on 3-vectors)."""
    return NUMPY.cross(np.asarray(a, dtype=float), np.asarray(b, dtype=float))


def force_wrench(direction, point, ops=NUMPY):
    """Unit wrench of a force of unit ``direction`` whose line passes through ``point``.

    Works on row stacks: ``direction`` and ``point`` of shape (..., 3) give (..., 6); with
    ``ops`` a CasADi namespace, k x 3 matrices give k x 6.
    """
    if ops is NUMPY:
        direction, point = np.asarray(direction, dtype=float), np.asarray(point, dtype=float)
    return ops.hstack([ops.cross(point, direction), direction])


def moment_part(screw):
    """The first three components: a wrench's moment, a twist's angular velocity."""
    return screw[..., :3]


def force_part(screw):
    """The last three components: a wrench's force, a twist's linear velocity (of the origin point)."""
    return screw[..., 3:]


def force_rows(wrenches):
    """The force part of wrenches stored as columns (6, k) -> (3, k)."""
    return wrenches[3:, ...]


def twist(angular, linear) -> np.ndarray:
    return np.concatenate([np.asarray(angular, dtype=float), np.asarray(linear, dtype=float)], axis=-1)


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
    m, f = moment_part(w), force_part(w)
    f_b = f @ np.asarray(rotation).T
    m_b = m @ np.asarray(rotation).T + cross(translation, f_b)
    return np.concatenate([m_b, f_b], axis=-1)


def point_velocity(twist, point) -> np.ndarray:
    """Velocity of ``point`` moving with ``twist``."""
    t = np.asarray(twist, dtype=float)
    return force_part(t) + cross(moment_part(t), point)
