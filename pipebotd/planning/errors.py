"""The planner's one error type."""

from __future__ import annotations


class PlanningError(Exception):
    """No plan exists (or none was found). ``point`` names the inspection point at fault."""

    def __init__(self, message: str, point: str | None = None) -> None:
        super().__init__(message)
        self.point = point
