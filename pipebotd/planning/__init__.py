"""PP-HR hybrid path planner (§IV) and its plan model.

The daemon calls :func:`plan_mission` (pure, no I/O) and the CLI :func:`plan_cli`.
"""

from pipebotd.planning.errors import PlanningError
from pipebotd.planning.lattice import ROBOT_LANDED_HEIGHT_M
from pipebotd.planning.mission import plan_mission
from pipebotd.planning.plan import Plan, Segment, SegmentKind

__all__ = [
    "ROBOT_LANDED_HEIGHT_M",
    "Plan",
    "PlanningError",
    "Segment",
    "SegmentKind",
    "plan_mission",
]
