"""The mission's own errors (what a phase executor raises; the runner maps each to an event)."""

from __future__ import annotations


class PhaseError(Exception):
    """A phase cannot complete; the message is the reason the task manager records."""


class OffboardRefused(PhaseError):
    pass


class ArmTripped(Exception):
    """The collision detector tripped; the arm holds where it was measured."""
