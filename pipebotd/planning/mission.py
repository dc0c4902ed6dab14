"""A whole mission: home → each inspection point in turn → home, as typed segments.

Conventions of the plan (what the task manager executes):

- Every waypoint is the position in {E} of the robot's reference point, its
  centre of mass. Standing on an array, the centre of mass is
  ``robot_landed_height_m`` above the pipes' top centre-line; standing at home,
  the same height above ``home_e``. Roll segments also carry their waypoints in
  the array's frame {P_i} (so their z is ``robot_landed_height_m`` plus the rise
  of a sloped array).
- Each inspection point is served by one sub-path, whose segments are
  ``[ROLL] TAKEOFF FLY LAND ROLL INSPECT`` (the leading ROLL only when the robot
  first rolls to a better take-off node; the FLY and the last ROLL may be a
  single waypoint of zero length when the climb reaches the descent directly or
  the landing node is the point itself). A point on the same array as the
  previous one, or on one connected to it in Γ, is reached by ``ROLL INSPECT``.
  The mission ends with ``[ROLL] TAKEOFF FLY LAND`` back onto the ground at home.
  For the paper's two arrays this is the 13 phases of §V-A (plus a ROLL before a
  take-off where the optimum rolls to it).
- A TAKEOFF is the branch from the standing node to the first air node, a LAND
  the branch from the last air node down onto the standing node; both lie
  inside the cone of Eq. 23 and are costed as flying (Eq. 25).
- Costs are energies: Eq. 25 with e_roll = ``planner.e_roll_j_per_m`` (J/m) and
  e_fly = e_roll · ``planner.e_fly_over_e_roll``; ``Plan.cost == Plan.energy_j``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from pipebotd.config.scenario import Scenario
from pipebotd.planning.errors import PlanningError
from pipebotd.planning.lattice import (
    AIR,
    GROUND,
    PIPE,
    ROBOT_LANDED_HEIGHT_M,
    HybridLattice,
    build_lattice,
)
from pipebotd.planning.plan import Plan, Segment, SegmentKind
from pipebotd.planning.pphr import run_pphr
from pipebotd.planning.search import exact_path
from pipebotd.planning.smoothing import (
    Route,
    route_cost,
    route_from_nodes,
    smooth_route,
    smooth_routes,
    step_costs,
)

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Mode = Literal["exact", "pphr"]

__all__ = ["Mode", "PlanningError", "plan_mission"]


@dataclass(frozen=True)
class Leg:
    """One sub-path of the mission: from a standing node to the next goal."""

    source: int
    goal: int
    source_name: str
    goal_name: str
    inspection_point: str | None


def mission_legs(lattice: HybridLattice) -> list[Leg]:
    sc = lattice.scenario
    names = ["home", *[p.name for p in sc.inspection_points], "home"]
    nodes = [lattice.home, *[lattice.inspection_nodes[p.name] for p in sc.inspection_points]]
    nodes.append(lattice.home)
    last = len(nodes) - 1
    return [
        Leg(nodes[i], nodes[i + 1], names[i], names[i + 1], names[i + 1] if i + 1 < last else None)
        for i in range(last)
    ]


def edge_cost(lattice: HybridLattice, u: int, v: int) -> float:
    """Eq. 25 for one lattice branch: rolling (a Γ crossing: its polyline) or flying."""
    c = lattice.crossings.get((u, v))
    if c is not None:
        return c.length_m * lattice.e_roll
    d = float(np.linalg.norm(lattice.pos[v] - lattice.pos[u]))
    rolling = lattice.kind[u] == PIPE and lattice.kind[v] == PIPE
    return d * (lattice.e_roll if rolling else lattice.e_fly)


def path_cost(lattice: HybridLattice, path: list[int] | Route) -> float:
    """Eq. 25 of a lattice path (node ids) or of a route."""
    if isinstance(path, Route):
        return route_cost(lattice, path)
    return sum(edge_cost(lattice, a, b) for a, b in itertools.pairwise(path))


def smooth_path(lattice: HybridLattice, path: list[int], max_rounds: int = 16) -> Route:
    """The lattice path as a route, each flight shortened (see :mod:`smoothing`)."""
    return smooth_route(lattice, route_from_nodes(lattice, path), max_rounds)


def _step_kind(route: Route, i: int) -> SegmentKind:
    ku, kv = route.kind[i], route.kind[i + 1]
    if ku == AIR and kv == AIR:
        return SegmentKind.FLY
    if ku != AIR and kv == AIR:
        return SegmentKind.TAKEOFF
    if ku == AIR and kv != AIR:
        return SegmentKind.LAND
    return SegmentKind.ROLL


def _tuple(p: Array) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def _name(lattice: HybridLattice, array: int) -> str | None:
    return lattice.arrays[array].spec.name if array >= 0 else None


def _array_name(lattice: HybridLattice, node: int) -> str | None:
    return _name(lattice, int(lattice.array_of[node]))


def _segment(
    lattice: HybridLattice, kind: SegmentKind, route: Route, idx: list[int], point: str | None
) -> Segment:
    part = route.take(idx)
    pts = part.pos
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(idx) > 1 else 0.0
    cost = float(step_costs(lattice, part).sum()) if kind is not SegmentKind.INSPECT else 0.0
    array: str | None = None
    waypoints_p = None
    if kind is SegmentKind.ROLL:
        array = _name(lattice, int(part.array[0]))
        geo = lattice.arrays[int(part.array[0])]
        waypoints_p = [_tuple(geo.to_p(p)) for p in pts]
    elif kind is SegmentKind.TAKEOFF:
        array = _name(lattice, int(part.array[0]))
    elif kind is SegmentKind.LAND:
        array = _name(lattice, int(part.array[-1]))
    return Segment(
        kind=kind,
        waypoints_e=[_tuple(p) for p in pts],
        array=array,
        waypoints_p=waypoints_p,
        inspection_point=point,
        length_m=length,
        cost=cost,
    )


def leg_segments(lattice: HybridLattice, route: Route, leg: Leg) -> list[Segment]:
    """Cut one sub-path into typed segments (see the module docstring for the pattern)."""
    runs: list[tuple[SegmentKind, list[int]]] = []
    for i in range(len(route) - 1):
        k = _step_kind(route, i)
        # a roll onto a connected array stays in the frame of the array it started on
        if (
            runs
            and runs[-1][0] is k
            and k in (SegmentKind.FLY, SegmentKind.ROLL)
            and (k is SegmentKind.FLY or route.array[i] == route.array[runs[-1][1][0]])
        ):
            runs[-1][1].append(i + 1)
            continue
        runs.append((k, [i, i + 1]))
    # a take-off straight into a landing still gets its (zero-length) flight in between
    fixed: list[tuple[SegmentKind, list[int]]] = []
    for kind, idx in runs:
        if kind is SegmentKind.LAND and (not fixed or fixed[-1][0] is not SegmentKind.FLY):
            fixed.append((SegmentKind.FLY, [idx[0]]))
        fixed.append((kind, idx))
    last = len(route) - 1
    if leg.inspection_point is not None:
        if not fixed or fixed[-1][0] is not SegmentKind.ROLL:
            fixed.append((SegmentKind.ROLL, [last]))
        fixed.append((SegmentKind.INSPECT, [last]))
    segs = [_segment(lattice, k, route, n, leg.inspection_point) for k, n in fixed]
    if leg.inspection_point is not None:
        segs[-1] = segs[-1].model_copy(update={"array": _name(lattice, int(route.array[last]))})
    return segs


def _unreachable_reason(lattice: HybridLattice, leg: Leg) -> str:
    """Why the lattice holds no path for this leg, in the robot's terms."""
    goal = leg.goal
    if not lattice.free[goal]:
        if lattice.kind[goal] == GROUND:
            return "the home pad collides with an obstacle or lies in a no-fly zone"
        return (
            "the landing point collides with another array's pipes or supports, lies in a "
            "no-fly zone, or sits on an array steeper than max_slope_deg"
        )
    # everything connected to the goal, whatever the cost
    seen = np.zeros(lattice.n_nodes, dtype=bool)
    seen[goal] = True
    frontier = np.array([goal], dtype=np.int64)
    while frontier.size:
        starts, ends = lattice.indptr[frontier], lattice.indptr[frontier + 1]
        nb = np.concatenate([lattice.dst[a:b] for a, b in zip(starts, ends, strict=True)])
        nb = np.unique(nb[~seen[nb]])
        seen[nb] = True
        frontier = nb
    if seen[leg.source]:
        return "every route to it is blocked by obstacles or no-fly zones"
    arrays = sorted(
        {_array_name(lattice, int(v)) or "?" for v in np.flatnonzero(seen & (lattice.kind == PIPE))}
    )
    where = f"array(s) {', '.join(arrays)}" if arrays else "the home pad"
    n_air = int(np.count_nonzero(seen & (lattice.kind == AIR)))
    cone = f"{lattice.params.beta_deg:g}° cone (Eq. 23)"
    if n_air == 0:
        return (
            f"no landing branch inside the {cone} is free of obstacles and no-fly zones on "
            f"{where}, and no array connected in Γ offers one"
        )
    return (
        f"the landings inside the {cone} above {where} lead nowhere: the air above is "
        f"enclosed by obstacles or no-fly zones ({n_air} air nodes reachable from it), and "
        "no array connected in Γ offers another way"
    )


@dataclass
class _Solved:
    path: list[int]
    lattice_cost: float


def _never_rolling_energy(lattice: HybridLattice, legs: list[Leg]) -> float:
    total = 0.0
    paths = []
    for leg in legs:
        found = exact_path(lattice, leg.source, leg.goal, allow_roll=False)
        if found is None:
            return float("nan")
        paths.append(route_from_nodes(lattice, found[0]))
    for route in smooth_routes(lattice, paths):
        total += route_cost(lattice, route)
    return total


def plan_mission(
    scenario: Scenario,
    mode: Mode = "exact",
    seed: int | None = None,
    robot_landed_height_m: float = ROBOT_LANDED_HEIGHT_M,
    *,
    max_iterations: int | None = None,
    compare_never_rolling: bool = True,
    revisit: bool = True,
    exact_pass: bool = True,
    smoothing_rounds: int = 16,
) -> Plan:
    """Plan home → every inspection point (in the scenario's order) → home.

    ``mode="exact"`` returns the optimum over the hybrid lattice (then smoothed);
    ``mode="pphr"`` runs PP-HR (RRT* with biased sampling, revisits and a final
    exact pass over the nodes it explored, then smoothing), seeded by ``seed``.
    ``max_iterations`` overrides ``scenario.planner.max_iterations`` (per sub-path);
    ``revisit=False`` and ``exact_pass=False`` give the plain RRT* (for comparison).
    ``smoothing_rounds`` bounds the any-angle pulling of each flight (§IV-D).
    ``compare_never_rolling`` also plans the mission without rolling branches
    (``Plan.energy_never_rolling_j``, the saving of Fig. 24).
    Waypoints are centre-of-mass positions (see the module docstring):
    ``robot_landed_height_m`` above the pipe top or the home pad when standing.

    Raises :class:`PlanningError` naming the inspection point no plan can reach.
    """
    if mode not in ("exact", "pphr"):
        raise ValueError(f"unknown planner mode {mode!r}")
    if robot_landed_height_m < 0:
        raise ValueError("robot_landed_height_m must not be negative")
    t0 = time.perf_counter()
    lattice = build_lattice(scenario, robot_landed_height_m)
    legs = mission_legs(lattice)
    if not lattice.free[lattice.home]:
        raise PlanningError(
            f"home {scenario.home_e} collides with an obstacle or lies in a no-fly zone"
        )
    notes = list(lattice.notes)
    iterations = 0
    first_feasible: float | None = None
    solved: list[_Solved] = []
    if mode == "exact":
        for leg in legs:
            found = exact_path(lattice, leg.source, leg.goal)
            if found is None:
                raise _unreachable(lattice, leg)
            solved.append(_Solved(found[0], found[1]))
    else:
        budget = max_iterations or scenario.planner.max_iterations
        rng = np.random.default_rng(seed)
        run = run_pphr(
            lattice,
            [(leg.source, leg.goal) for leg in legs],
            rng,
            budget,
            t0,
            revisit=revisit,
            connect_steps=64 if revisit else 0,
        )
        iterations = sum(t.iterations for t in run.trees)
        for leg, tree in zip(legs, run.trees, strict=True):
            if not tree.reached:
                if exact_path(lattice, leg.source, leg.goal) is None:
                    raise _unreachable(lattice, leg)
                raise PlanningError(
                    f"PP-HR found no path from {leg.source_name} to {leg.goal_name} in "
                    f"{budget} iterations (a path exists: raise max_iterations or use mode exact)",
                    point=leg.inspection_point,
                )
            found = (tree.path(), float(tree.cost[tree.goal]))
            if exact_pass:  # the optimum over the nodes the tree explored and their neighbours
                explored = tree.explored()
                ring = lattice.dst[
                    np.concatenate(
                        [
                            np.arange(lattice.indptr[u], lattice.indptr[u + 1])
                            for u in np.flatnonzero(explored)
                        ]
                    )
                ]
                explored[ring] = True
                better = exact_path(lattice, leg.source, leg.goal, node_mask=explored)
                if better is not None and better[1] < found[1]:
                    found = better
            solved.append(_Solved(found[0], found[1]))
        first_feasible = run.first_feasible_s
    segments: list[Segment] = []
    lattice_cost = 0.0
    routes = smooth_routes(
        lattice, [route_from_nodes(lattice, s.path) for s in solved], smoothing_rounds
    )
    for leg, s, route in zip(legs, solved, routes, strict=True):
        lattice_cost += s.lattice_cost
        segments.extend(leg_segments(lattice, route, leg))
    segments = _with_headings(scenario, segments)
    planning_time = time.perf_counter() - t0
    flown = sum(s.length_m for s in segments if s.kind in _FLYING)
    rolled = sum(s.length_m for s in segments if s.kind is SegmentKind.ROLL)
    energy = sum(s.cost for s in segments)
    notes.append(f"lattice cost before smoothing {lattice_cost:.3f} J")
    notes.append(f"lambda = mu * xi = {lattice.params.mu:g} * {lattice.xi():.5f}")
    never = _never_rolling_energy(lattice, legs) if compare_never_rolling else 0.0
    return Plan(
        scenario=scenario.name,
        mode=mode,
        segments=segments,
        cost=energy,
        distance_flown_m=flown,
        distance_rolled_m=rolled,
        energy_j=energy,
        energy_never_rolling_j=never,
        planning_time_s=planning_time,
        first_feasible_s=first_feasible,
        seed=seed,
        iterations=iterations,
        notes=notes,
    )


_FLYING = (SegmentKind.TAKEOFF, SegmentKind.FLY, SegmentKind.LAND)


def _with_headings(scenario: Scenario, segments: list[Segment]) -> list[Segment]:
    """Set each segment's yaw (ψ): the rolling base must touch down aligned with the pipes."""
    yaw_of = {a.name: a.yaw_deg for a in scenario.arrays}
    out: list[Segment] = []
    previous = 0.0
    for i, s in enumerate(segments):
        if s.array is not None:
            yaw = yaw_of[s.array]
        else:  # in the air or on the home pad: face the next array it lands on
            nxt = next((t for t in segments[i:] if t.kind is SegmentKind.LAND), None)
            yaw = yaw_of[nxt.array] if nxt is not None and nxt.array is not None else previous
        previous = yaw
        out.append(s.model_copy(update={"yaw_deg": yaw}))
    return out


def _unreachable(lattice: HybridLattice, leg: Leg) -> PlanningError:
    reason = _unreachable_reason(lattice, leg)
    if leg.inspection_point is not None:
        ip = lattice.scenario.inspection_points[
            [p.name for p in lattice.scenario.inspection_points].index(leg.inspection_point)
        ]
        return PlanningError(
            f"inspection point {leg.inspection_point!r} on array {ip.array!r} cannot be reached "
            f"from {leg.source_name}: {reason}",
            point=leg.inspection_point,
        )
    return PlanningError(
        f"home cannot be reached from {leg.source_name}: {reason}", point=leg.source_name
    )
