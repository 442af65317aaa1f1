"""Errors raised by the protocol package."""

from __future__ import annotations

__all__ = ["ProtocolError"]


class ProtocolError(Exception):
    """Base class of every error of the protocol package that a user may see."""
