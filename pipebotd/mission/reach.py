"""Whether the arm can reach each inspection point's gap from where the base stands.

The base stands on the array's pipes at the point's Y_P; the linear guide then carries
the shoulder across to the gap (general Eq. 10, ``guide_travel_to_gap``). A gap farther
across than the guide's travel, less the base's lateral tolerance (how far off the
point's Y_P a roll may leave the base), cannot be inspected: say so before anything
flies, rather than discover it with the robot on the array.
"""

from __future__ import annotations

import math

from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import Scenario
from pipebotd.control.arm import guide_travel_to_gap
from pipebotd.frames import point_e_to_p


def unreachable_gaps(config: PipebotConfig, scenario: Scenario) -> list[str]:
    """One line per inspection point whose gap the guide cannot reach."""
    arm = config.arm_control
    half = arm.guide_travel_m / 2
    slack = config.base_control.lateral_tolerance_m
    problems: list[str] = []
    for ip in scenario.inspection_points:
        array = scenario.array(ip.array)
        if not 0 <= ip.gap < array.n_pipes - 1:
            continue  # the scenario's own validation names it
        y_p = float(point_e_to_p(ip.position_e, array.origin_e, math.radians(array.yaw_deg))[1])
        gap_y = (array.pipe_offset_y(ip.gap) + array.pipe_offset_y(ip.gap + 1)) / 2
        d0 = guide_travel_to_gap(y_p, 0.0, gap_y, arm.arm_base_b_m, arm.shoulder_offset_0_m)
        if abs(d0) > half - slack:
            problems.append(
                f"inspection point {ip.name!r}: gap {ip.gap} of {array.name!r} is {d0:+.3f} m "
                f"along the guide from where the base stands; the guide reaches ±{half:.2f} m, "
                f"less the base's lateral tolerance {slack:.2f} m "
                f"(arm_control.guide_travel_m, base_control.lateral_tolerance_m)"
            )
    return problems
