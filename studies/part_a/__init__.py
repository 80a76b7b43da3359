"""Part A: validation of the kinetostatic model against the robotic drawer experiment."""

from .run import run

__all__ = ["run"]
