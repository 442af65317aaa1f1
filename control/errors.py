"""Errors raised by the control package."""

from __future__ import annotations


class ControlError(ValueError):
    """Base class of every error of the control package."""


class DomainError(ControlError):
    """A convex domain or polygon is invalid (non-convex, degenerate, too few faces)."""


class CertificationError(ControlError):
    """An area and goal cannot be certified: names the condition, the face and the point found."""

    def __init__(self, condition: str, message: str, *, face: int | None = None, point=None) -> None:
        super().__init__(f"{condition}: {message}")
        self.condition = condition
        self.face = face
        self.point = point


class StartError(ControlError):
    """A start state lies outside every controller's domain (or outside the savable set)."""
