"""Part B: the clinical case -- a native footprint too small for the tunnel, adjacent areas."""

from .run import run

__all__ = ["run"]
