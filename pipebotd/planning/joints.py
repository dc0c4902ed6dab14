"""The Γ crossings (Eq. 24): where the base leaves one array and rolls onto the other over
their ends and the connector, or a :class:`ScenarioError` saying why it cannot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipebotd.config.scenario import Scenario
from pipebotd.planning.errors import ScenarioError
from pipebotd.planning.nodes import station_position_e
from pipebotd.planning.obstacles import SLACK_M, Obstacles
from pipebotd.site import ArrayGeometry

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Crossing:
    """A Γ joint as the base rolls it: station on one array → ends and connector → station."""

    array_a: int
    array_b: int
    node_a: int
    node_b: int
    via_e: Array
    """The polyline's inner points in {E} from a to b: a's end, b's end (k×3)."""
    via_array: IntArray
    """The array each inner point stands on."""
    length_m: float


def _crossing_s(
    g: ArrayGeometry,
    peer: ArrayGeometry,
    obstacles: Obstacles,
    at_end: bool,
    margin: float,
    landed: float,
) -> float | None:
    """Arc length on ``g`` nearest its joint end where the base is clear of ``peer``'s pipes
    and legs (Eq. 22), but inside the standing range; None if no standing point is."""
    length = g.spec.length_m
    lo, hi = min(margin, length / 2), max(length - margin, length / 2)
    cols = np.flatnonzero(obstacles.seg_array == peer.index)

    def clear(s: Array) -> BoolArray:
        c = obstacles.clearance(station_position_e(g, s, landed))[:, cols]
        out: BoolArray = np.all(c >= 0.0, axis=1)
        return out

    n = max(2, math.ceil((hi - lo) / 0.01) + 1)
    # walk from the joint end of the standing range inwards
    s = np.linspace(hi, lo, n) if at_end else np.linspace(lo, hi, n)
    ok = clear(s)
    if not ok.any():
        return None
    first = int(np.argmax(ok))
    if first == 0:
        return float(s[0])
    blocked, free = float(s[first - 1]), float(s[first])
    for _ in range(50):
        mid = (blocked + free) / 2
        if clear(np.array([mid]))[0]:
            free = mid
        else:
            blocked = mid
    inward = -1.0 if at_end else 1.0
    return float(np.clip(free + inward * SLACK_M, lo, hi))


@dataclass(frozen=True)
class Joint:
    i: int
    j: int
    end_i: bool
    """True: the joint is at the far end of array i (s = length), False: at its start."""
    end_j: bool
    s_i: float
    s_j: float


def plan_joints(
    scenario: Scenario,
    arrays: list[ArrayGeometry],
    obstacles: Obstacles,
    landed: float,
    too_steep: set[int],
) -> list[Joint]:
    """Every Γ connection as a crossing, or a ScenarioError saying why it cannot be crossed."""
    p = scenario.planner
    gamma = scenario.gamma()
    max_slope = math.tan(math.radians(p.max_slope_deg))
    lo = np.asarray(scenario.workspace_min_e, dtype=float)
    hi = np.asarray(scenario.workspace_max_e, dtype=float)
    joints: list[Joint] = []
    for gi in arrays:
        for gj in arrays:
            if gj.index <= gi.index or not gamma[gi.index][gj.index]:
                continue
            why = f"Γ connects arrays {gi.spec.name!r} and {gj.spec.name!r} but"
            for g in (gi, gj):
                if g.index in too_steep:
                    raise ScenarioError(
                        f"{why} {g.spec.name!r} is steeper than planner.max_slope_deg "
                        f"{p.max_slope_deg:g}°: the base cannot roll on it"
                    )
            ends = [(ei, ej) for ei in (False, True) for ej in (False, True)]

            def end_e(g: ArrayGeometry, at_end: bool) -> Array:
                out: Array = station_position_e(g, g.spec.length_m if at_end else 0.0, landed)[0]
                return out

            ei, ej = min(
                ends, key=lambda e: float(np.linalg.norm(end_e(gi, e[0]) - end_e(gj, e[1])))
            )
            a_end, b_end = end_e(gi, ei), end_e(gj, ej)
            gap = b_end - a_end
            connector = float(np.linalg.norm(gap))
            if connector > p.max_connector_m + 1e-9:
                raise ScenarioError(
                    f"{why} their nearest ends are {connector:.2f} m apart, more than "
                    f"planner.max_connector_m {p.max_connector_m:g} m"
                )
            if abs(gap[2]) > max_slope * math.hypot(gap[0], gap[1]) + 1e-9:
                raise ScenarioError(
                    f"{why} the connector between their ends climbs "
                    f"{math.degrees(math.atan2(abs(gap[2]), math.hypot(gap[0], gap[1]))):.1f}°, "
                    f"steeper than planner.max_slope_deg {p.max_slope_deg:g}°"
                )
            s_i = _crossing_s(gi, gj, obstacles, ei, p.end_margin_m, landed)
            s_j = _crossing_s(gj, gi, obstacles, ej, p.end_margin_m, landed)
            for g, peer, s in ((gi, gj, s_i), (gj, gi, s_j)):
                if s is None:
                    raise ScenarioError(
                        f"{why} no point of {g.spec.name!r} where the base can stand is clear "
                        f"of {peer.spec.name!r}'s pipes and legs (Eq. 22 needs "
                        f"r_robot + r_pipe + MoS = "
                        f"{p.r_robot_m + peer.pipe_radius_m + p.mos_m:.2f} m): "
                        "the arrays are too close side by side to be joined end to end"
                    )
            assert s_i is not None and s_j is not None
            poly = np.stack(
                [
                    station_position_e(gi, s_i, landed)[0],
                    a_end,
                    b_end,
                    station_position_e(gj, s_j, landed)[0],
                ]
            )
            if not np.all((poly >= lo - 1e-9) & (poly <= hi + 1e-9)):
                raise ScenarioError(f"{why} the crossing leaves the workspace")
            blocker = obstacles.first_blocker(poly[:-1], poly[1:], {gi.index, gj.index})
            if blocker is not None:
                raise ScenarioError(f"{why} the crossing between them meets {blocker}")
            joints.append(Joint(gi.index, gj.index, ei, ej, s_i, s_j))
    return joints
