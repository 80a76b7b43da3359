"""Parsing of command-line values (grids, points, numbers) into SI; one-line errors."""

from __future__ import annotations

import math

import numpy as np

from anatomy import AclplanError


class UsageError(AclplanError):
    """A bad command-line value."""


def parse_flexion(spec: str, option: str = "--flexion-deg", cap: int = 20000) -> np.ndarray:
    """'0:120:5' (inclusive stop), '0,15,30' or '30' -> degrees, strictly increasing, at most ``cap``."""
    text = spec.strip()
    try:
        if ":" in text:
            parts = [float(v) for v in text.split(":")]
            if len(parts) != 3:
                raise ValueError
            start, stop, step = parts
            if not all(math.isfinite(v) for v in parts) or step <= 0 or stop < start:
                raise UsageError(f"{option} '{spec}': need finite start <= stop and a positive step")
            n = int(math.floor((stop - start) / step + 1e-9)) + 1
            if n > cap:
                raise UsageError(f"{option} '{spec}': {n} angles is too many (at most {cap})")
            values = start + step * np.arange(n)
        else:
            values = np.array([float(v) for v in text.split(",")])
    except UsageError:
        raise
    except ValueError:
        raise UsageError(f"{option} '{spec}': expected START:STOP:STEP or a comma list of numbers") from None
    check_grid(values, f"{option} '{spec}'", cap)
    return values


def check_grid(values: np.ndarray, what: str, cap: int) -> None:
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise UsageError(f"{what}: angles must be finite numbers")
    if values.size > cap:
        raise UsageError(f"{what}: {values.size} angles is too many (at most {cap})")
    if np.any(np.diff(values) <= 0):
        raise UsageError(f"{what}: angles must increase with no duplicates")


def parse_point_mm(spec: str, option: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in spec.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"{option} '{spec}': expected three numbers X,Y,Z in mm")
    from anatomy.io import check_load_point

    check_load_point(np.array(values) * 1e-3, f"{option} '{spec}'", UsageError)
    return tuple(v * 1e-3 for v in values)


def finite(value: str, option: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise UsageError(f"{option} '{value}': not a number") from None
    if not math.isfinite(v):
        raise UsageError(f"{option} '{value}': not a finite number")
    return v
