"""The planner's errors: one root, :class:`PlanningError`.

``pipebotd plan`` exits 1 on a plain :class:`PlanningError` (the site is valid but no
plan reaches a point) and 2 on a :class:`ScenarioError` (the scenario asks for
something the planner cannot do: a Γ joint that cannot be crossed, a lattice too
big for the robot's memory).
"""

from __future__ import annotations


class PlanningError(Exception):
    """No plan exists (or none was found). ``point`` names the inspection point at fault."""

    def __init__(self, message: str, point: str | None = None) -> None:
        super().__init__(message)
        self.point = point


class ScenarioError(PlanningError):
    """The scenario cannot be planned as given; the message says which field and why."""
