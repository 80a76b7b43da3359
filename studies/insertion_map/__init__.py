"""Insertion-site maps over whole regions (native mode)."""

from .run import evaluate_unit, run

__all__ = ["evaluate_unit", "run"]
