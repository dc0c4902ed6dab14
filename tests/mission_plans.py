"""Plans shaped like the planner's output, for the task-manager tests."""

from __future__ import annotations

from pipebotd.planning.plan import Plan, Segment, SegmentKind

K = SegmentKind


def inspection_plan(n_points: int = 2, cruise_z: float = 4.0) -> Plan:
    """Take off at home; per point fly, land on its array, roll, inspect, take off; go home."""
    home = (0.0, 0.0, 0.0)
    above_home = (0.0, 0.0, cruise_z)
    segments = [Segment(kind=K.TAKEOFF, waypoints_e=[home, above_home])]
    here = above_home
    for i in range(n_points):
        array = f"array-{i + 1}"
        point = f"ip{i + 1}"
        landing = (8.0 * (i + 1), 3.0, 1.5)
        above_landing = (landing[0], landing[1], cruise_z)
        inspection = (landing[0] + 1.2, landing[1], landing[2])
        segments += [
            Segment(kind=K.FLY, waypoints_e=[here, above_landing]),
            Segment(kind=K.LAND, waypoints_e=[above_landing, landing], array=array),
            Segment(
                kind=K.ROLL,
                waypoints_e=[landing, inspection],
                array=array,
                waypoints_p=[(0.0, 0.0, 0.0), (1.2, 0.0, 0.0)],
                inspection_point=point,
            ),
            Segment(kind=K.INSPECT, waypoints_e=[inspection], array=array, inspection_point=point),
            Segment(
                kind=K.TAKEOFF, waypoints_e=[inspection, (*inspection[:2], cruise_z)], array=array
            ),
        ]
        here = (*inspection[:2], cruise_z)
    segments += [
        Segment(kind=K.FLY, waypoints_e=[here, above_home]),
        Segment(kind=K.LAND, waypoints_e=[above_home, home]),
    ]
    return Plan(
        scenario="test-site",
        mode="exact",
        segments=segments,
        cost=0.0,
        distance_flown_m=0.0,
        distance_rolled_m=1.2 * n_points,
        energy_j=0.0,
    )
