"""How much a plan depends on uncertain anatomy: Monte Carlo over perturbed knees."""

from .run import run, sample_unit

__all__ = ["run", "sample_unit"]
