"""The plan the planner produces and the task manager consumes (and the recorder records).

A plan is a sequence of typed segments. Waypoints are in {E} (x East, y North,
z up, m); roll segments also carry them in their array's frame {P_i}. Inspect
segments sit between the roll that reaches an inspection point and the take-off
or roll that leaves it.
"""

from __future__ import annotations

from enum import StrEnum

from pydantic import Field

from pipebotd.message import Message


class SegmentKind(StrEnum):
    TAKEOFF = "takeoff"
    FLY = "fly"
    LAND = "land"
    ROLL = "roll"
    INSPECT = "inspect"


class Segment(Message):
    kind: SegmentKind
    waypoints_e: list[tuple[float, float, float]]
    """Ordered waypoints in {E}; the first is where the segment starts."""
    array: str | None = None
    """The array a land / roll / inspect / take-off segment is on."""
    waypoints_p: list[tuple[float, float, float]] | None = None
    """Roll segments: the same waypoints in the array's frame {P_i}."""
    inspection_point: str | None = None
    """The inspection point this segment serves (the sub-path's goal)."""
    length_m: float = 0.0
    cost: float = 0.0
    """Eq. 25 cost of the segment (J)."""
    yaw_deg: float | None = None
    """Heading to hold (CCW from East, §IV-B's ψ): along the pipes (X_P) of the array the
    robot stands on, or of the array it will land on next; flying home, that of the
    array it left. Always set by the planner."""


class Plan(Message):
    scenario: str
    mode: str
    """"exact" (lattice optimum) or "pphr" (RRT*-based PP-HR)."""
    segments: list[Segment]
    cost: float
    distance_flown_m: float
    distance_rolled_m: float
    energy_j: float
    energy_never_rolling_j: float = 0.0
    """The same mission flown without rolling, for the saving of Fig. 24."""
    planning_time_s: float = 0.0
    first_feasible_s: float | None = None
    """PP-HR: when every sub-path first had a feasible path (from the start of planning)."""
    seed: int | None = None
    iterations: int = 0
    notes: list[str] = Field(default_factory=list)
