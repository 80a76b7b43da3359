"""How far the recommended insertions move when the landmarks carry noise: the demo and the example patient."""

from .run import run

__all__ = ["run"]
