"""The phase executors: each performs one kind of the task manager's phases on the devices.

The runner starts one at a time as its "step task" and maps what it raises to the
machine's events (``pipebotd.mission.runner.MissionRunner._phase``):

- :mod:`~pipebotd.mission.executors.flight` — take-off, fly, land;
- :mod:`~pipebotd.mission.executors.roll` — the base's waypoint follower on the pipes;
- :mod:`~pipebotd.mission.executors.inspect` — deploy, contour, retrieve; the retract.
"""

from __future__ import annotations

from collections.abc import Callable

from pipebotd.mission.errors import PhaseError
from pipebotd.mission.estimate import Estimate

EstimateFn = Callable[[], Estimate | None]
"""Where the robot is now (None until the autopilot has sent a position)."""
Say = Callable[[str], None]
"""A line for the console (and the log)."""


def require_estimate(estimate: EstimateFn) -> Estimate:
    est = estimate()
    if est is None:
        raise PhaseError("no position from the autopilot yet")
    return est
