"""The PP-HR planner and the exact lattice optimum, checked by an independent checker.

The checker (``PlanChecker``) shares no code with pipebotd.planning: it samples
every segment every centimetre and measures plain point-to-segment distances to
the pipe axes and support legs of the scenario (through the world's geometry),
and redoes the Eq. 23 cone test, the Γ rule (Eq. 24), the no-fly boxes, the
workspace, the phase pattern, the visits and the Eq. 25 energy from the
waypoints alone.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipebotd.config import load_scenario
from pipebotd.config.scenario import PipeArray, Scenario
from pipebotd.planning import ROBOT_LANDED_HEIGHT_M, PlanningError, plan_mission
from pipebotd.planning.cli import plan_cli
from pipebotd.planning.geometry import segment_segment_distance
from pipebotd.planning.lattice import AIR, EDGE_FLY, build_lattice
from pipebotd.planning.mission import path_cost, smooth_path
from pipebotd.planning.plan import Plan, Segment, SegmentKind
from pipebotd.planning.pphr import RrtStarTree, sampling_threshold
from pipebotd.planning.search import exact_path
from pipebotd.site import ArrayGeometry, site_geometry

SCENARIOS = Path(__file__).resolve().parent.parent / "config" / "scenarios"
Array = npt.NDArray[np.float64]
STEP_M = 0.01
TOL = 1e-6


def _samples(waypoints: list[tuple[float, float, float]]) -> Array:
    pts = [np.asarray(waypoints[0], dtype=float)]
    for a, b in itertools.pairwise(waypoints):
        a_, b_ = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        n = max(2, math.ceil(float(np.linalg.norm(b_ - a_)) / STEP_M) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts.append(a_ + t * (b_ - a_))
    return np.vstack(pts)


def _dist_to_segment(p: Array, a: Array, b: Array) -> Array:
    ab = b - a
    t = np.clip(((p - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    out: Array = np.linalg.norm(p - (a + t[:, None] * ab), axis=1)
    return out


class PlanChecker:
    def __init__(self, scenario: Scenario, landed_height_m: float) -> None:
        self.sc = scenario
        self.h = landed_height_m
        self.arrays = site_geometry(scenario)
        self.by_name = {g.spec.name: g for g in self.arrays}
        self.gamma = scenario.gamma()
        pp = scenario.planner
        self.e_roll = pp.e_roll_j_per_m
        self.e_fly = pp.e_roll_j_per_m * pp.e_fly_over_e_roll
        self.home = np.asarray(scenario.home_e, dtype=float) + np.array([0.0, 0.0, landed_height_m])

    # ---- primitive checks ----

    def collisions(
        self, pts: Array, touching: str | None, tol: float = TOL, also: str | None = None
    ) -> list[str]:
        """Eq. 22 against every pipe and leg, except those of the touched array (and, on a
        Γ crossing only, of the array it rolls onto: ``also``)."""
        pp = self.sc.planner
        skip = {self.by_name[n].index for n in (touching, also) if n is not None}
        out = []
        for g in self.arrays:
            if g.index in skip:
                continue
            for k in range(g.spec.n_pipes):
                a, b = g.pipe_axis_e(k)
                d = _dist_to_segment(pts, a, b).min()
                if d < pp.r_robot_m + g.pipe_radius_m + pp.mos_m - tol:
                    out.append(f"{d:.3f} m from pipe {k} of {g.spec.name}")
            for foot, top in g.support_legs_e():
                d = _dist_to_segment(pts, foot, top).min()
                if d < pp.r_robot_m + g.spec.support_leg_radius_m + pp.mos_m - tol:
                    out.append(f"{d:.3f} m from a leg of {g.spec.name}")
        margin = pp.r_robot_m + pp.mos_m
        for z in self.sc.no_fly:
            lo = np.asarray(z.min_e) - margin
            hi = np.asarray(z.max_e) + margin
            inside = np.all((pts > lo + tol) & (pts < hi - tol), axis=1)
            if inside.any():
                out.append(f"inside no-fly zone {z.name}")
        lo = np.asarray(self.sc.workspace_min_e)
        hi = np.asarray(self.sc.workspace_max_e)
        if not np.all((pts >= lo - TOL) & (pts <= hi + TOL)):
            out.append("outside the workspace")
        return out

    def standing_on(self, p: Array) -> ArrayGeometry | None:
        """The array whose top centre-line p stands on (at landed height), if any."""
        for g in self.arrays:
            q = g.to_p(p)
            run = g.spec.length_m * math.cos(math.radians(g.spec.slope_deg))
            if (
                -TOL <= q[0] <= run + TOL
                and abs(q[1]) < TOL
                and abs(p[2] - (g.top_height_at(float(q[0])) + self.h)) < TOL
            ):
                return g
        return None

    def cone_ok(self, air: Array, vertex: Array) -> bool:
        horizontal = math.hypot(air[0] - vertex[0], air[1] - vertex[1])
        return bool(
            air[2] > vertex[2] + horizontal / math.tan(math.radians(self.sc.planner.beta_deg))
        )

    # ---- the whole plan ----

    def problems(self, plan: Plan) -> list[str]:
        errs: list[str] = []
        segs = plan.segments
        if not segs:
            return ["empty plan"]
        if not np.allclose(segs[0].waypoints_e[0], self.home) or not np.allclose(
            segs[-1].waypoints_e[-1], self.home
        ):
            errs.append("the plan does not start and end at home")
        for i in range(1, len(segs)):
            if not np.allclose(segs[i - 1].waypoints_e[-1], segs[i].waypoints_e[0], atol=1e-9):
                errs.append(f"segment {i} does not start where segment {i - 1} ends")
        for i, s in enumerate(segs):
            errs.extend(f"segment {i} ({s.kind.value}): {e}" for e in self.segment_problems(s))
        errs.extend(self.pattern_problems(plan))
        energy = sum(self.segment_energy(s) for s in segs)
        if not math.isclose(energy, plan.energy_j, rel_tol=1e-9) or not math.isclose(
            plan.cost, plan.energy_j, rel_tol=1e-12
        ):
            errs.append(f"energy {plan.energy_j} J does not match Eq. 25 from waypoints {energy} J")
        flown = sum(self.length(s) for s in segs if s.kind is not SegmentKind.ROLL)
        rolled = sum(self.length(s) for s in segs if s.kind is SegmentKind.ROLL)
        if not math.isclose(flown, plan.distance_flown_m, abs_tol=1e-9):
            errs.append("distance flown does not match the waypoints")
        if not math.isclose(rolled, plan.distance_rolled_m, abs_tol=1e-9):
            errs.append("distance rolled does not match the waypoints")
        return errs

    @staticmethod
    def length(s: Segment) -> float:
        w = np.asarray(s.waypoints_e, dtype=float)
        return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum()) if len(w) > 1 else 0.0

    def segment_energy(self, s: Segment) -> float:
        if s.kind is SegmentKind.INSPECT:
            return 0.0
        return self.length(s) * (self.e_roll if s.kind is SegmentKind.ROLL else self.e_fly)

    def segment_problems(self, s: Segment) -> list[str]:
        errs: list[str] = []
        w = [np.asarray(p, dtype=float) for p in s.waypoints_e]
        if not math.isclose(self.segment_energy(s), s.cost, rel_tol=1e-9, abs_tol=1e-9):
            errs.append("segment cost is not Eq. 25 of its waypoints")
        if s.kind is SegmentKind.FLY:
            errs.extend(self.collisions(_samples(s.waypoints_e), None))
        elif s.kind in (SegmentKind.TAKEOFF, SegmentKind.LAND):
            if len(w) != 2:
                return [*errs, "a take-off or landing is one branch"]
            stand, air = (w[0], w[1]) if s.kind is SegmentKind.TAKEOFF else (w[1], w[0])
            g = self.standing_on(stand)
            if s.array is None:
                if not np.allclose(stand, self.home):
                    errs.append("ground take-off/landing away from home")
            elif g is None or g.spec.name != s.array:
                errs.append(f"standing end {stand} is not on {s.array}")
            if not self.cone_ok(air, stand):
                errs.append(f"outside the {self.sc.planner.beta_deg}° cone (Eq. 23)")
            errs.extend(self.collisions(_samples(s.waypoints_e), s.array))
        elif s.kind in (SegmentKind.ROLL, SegmentKind.INSPECT):
            on = [self.standing_on(p) for p in w]
            if any(g is None for g in on):
                return [*errs, "a waypoint is not on an array's top centre-line"]
            names = [g.spec.name for g in on if g is not None]
            if s.array != names[0]:
                errs.append(f"segment array {s.array} but it starts on {names[0]}")
            idx = [g.index for g in on if g is not None]
            for i, j in itertools.pairwise(idx):
                if not self.gamma[i][j]:
                    errs.append(
                        f"rolls from {self.arrays[i].spec.name} to unconnected "
                        f"{self.arrays[j].spec.name} (Γ, Eq. 24)"
                    )
            max_slope = math.tan(math.radians(self.sc.planner.max_slope_deg))
            for a, b in itertools.pairwise(w):
                if abs(b[2] - a[2]) > max_slope * math.hypot(*(b - a)[:2]) + TOL:
                    errs.append("rolls up a slope steeper than max_slope_deg")
            if s.kind is SegmentKind.ROLL:
                g0 = self.by_name[names[0]]
                if s.waypoints_p is None or not np.allclose(
                    [g0.to_p(p) for p in w], s.waypoints_p, atol=1e-9
                ):
                    errs.append("waypoints_p are not the waypoints in {P_i}")
                errs.extend(self.roll_collisions(w, on))
        return errs

    def at_end(self, g: ArrayGeometry, p: Array) -> bool:
        q = g.to_p(p)
        run = g.spec.length_m * math.cos(math.radians(g.spec.slope_deg))
        return bool(abs(q[0]) < TOL or abs(q[0] - run) < TOL)

    def roll_collisions(self, w: list[Array], on: list[ArrayGeometry | None]) -> list[str]:
        """Eq. 22 along a roll, step by step. A step ignores its own array; only the steps of
        a Γ crossing (the connector between two arrays' ends, and the steps from a station
        to the end it crosses at) also ignore the other array, and the station where that
        exemption starts must itself be clear of the other array."""
        out: list[str] = []
        for k in range(len(w) - 1):
            g0, g1 = on[k], on[k + 1]
            assert g0 is not None and g1 is not None
            also: str | None = None
            if g0.index != g1.index:
                also = g1.spec.name
            else:
                # a step to or from this array's very end: the approach of a Γ crossing
                for end, station in ((w[k + 1], w[k]), (w[k], w[k + 1])):
                    if not self.at_end(g0, end):
                        continue
                    peers = [
                        g
                        for g in self.arrays
                        if g.index != g0.index and self.gamma[g0.index][g.index]
                    ]
                    if len(peers) != 1:
                        out.append(f"rolls to the end of {g0.spec.name} with no single Γ peer")
                        continue
                    also = peers[0].spec.name
                    out.extend(
                        f"the crossing starts at {station} too near: {e}"
                        for e in self.collisions(station[None, :], g0.spec.name)
                    )
            pts = _samples([tuple(w[k]), tuple(w[k + 1])])
            out.extend(self.collisions(pts, g0.spec.name, also=also))
        return out

    def pattern_problems(self, plan: Plan) -> list[str]:
        errs: list[str] = []
        letters = {"takeoff": "T", "fly": "F", "land": "L", "roll": "R", "inspect": "I"}
        legs: list[tuple[str | None, str]] = []
        for s in plan.segments:
            if not legs or legs[-1][0] != s.inspection_point or legs[-1][1].endswith("I"):
                legs.append((s.inspection_point, ""))
            legs[-1] = (legs[-1][0], legs[-1][1] + letters[s.kind.value])
        expected = [p.name for p in self.sc.inspection_points]
        served = [name for name, _ in legs]
        if served != [*expected, None]:
            errs.append(f"sub-paths serve {served}, expected {[*expected, None]}")
        for name, word in legs:
            rule = r"(R*TFL)*R+I" if name is not None else r"(R*TFL)+"
            if not re.fullmatch(rule, word):
                errs.append(f"sub-path for {name or 'home'} has phases {word}")
        for s in plan.segments:
            if s.kind is SegmentKind.INSPECT:
                ip = next(p for p in self.sc.inspection_points if p.name == s.inspection_point)
                g = self.by_name[ip.array]
                q = g.to_p(ip.position_e)
                target = g.to_e([q[0], 0.0, g.top_height_at(float(q[0])) - g.origin_e[2]])
                target[2] += self.h
                if s.array != ip.array or not np.allclose(s.waypoints_e[0], target, atol=1e-6):
                    errs.append(f"{ip.name} inspected at {s.waypoints_e[0]}, not at {target}")
        return errs


# ---------------------------------------------------------------- helpers


def scenario(name: str) -> Scenario:
    return load_scenario(SCENARIOS / f"{name}.toml")


def variant(sc: Scenario, **changes: Any) -> Scenario:
    """A re-validated copy of a scenario with some top-level fields replaced."""
    data = sc.model_dump()
    data.update(changes)
    return Scenario.model_validate(data)


def assert_valid(sc: Scenario, plan: Plan, landed_height_m: float = ROBOT_LANDED_HEIGHT_M) -> None:
    problems = PlanChecker(sc, landed_height_m).problems(plan)
    assert not problems, "\n".join(problems)


def kinds(plan: Plan) -> list[str]:
    return [s.kind.value for s in plan.segments]


def sub_path(plan: Plan, point: str | None) -> list[Segment]:
    return [s for s in plan.segments if s.inspection_point == point]


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return scenario("paper-two-arrays")


@pytest.fixture(scope="module")
def paper_exact(paper: Scenario) -> Plan:
    return plan_mission(paper, "exact")


@pytest.fixture(scope="module")
def paper_pphr(paper: Scenario) -> list[Plan]:
    return [plan_mission(paper, "pphr", seed=s, compare_never_rolling=False) for s in (1, 2, 3)]


# ---------------------------------------------------------------- the paper's site


def test_paper_exact_plan_is_the_13_phases_of_the_experiment(
    paper: Scenario, paper_exact: Plan
) -> None:
    assert_valid(paper, paper_exact)
    # the 13 phases of §V-A, and a roll before a take-off where the optimum rolls to it
    word = "".join(k[0] for k in kinds(paper_exact))
    assert re.fullmatch(r"(r?tflri){2}r?tfl", word), word
    assert [s.inspection_point for s in paper_exact.segments if s.kind is SegmentKind.INSPECT] == [
        "IP-1",
        "IP-2",
    ]
    assert paper_exact.mode == "exact"
    assert paper_exact.planning_time_s > 0


def test_paper_plan_prefers_rolling_like_fig_24(paper: Scenario, paper_exact: Plan) -> None:
    # the robot lands at the end of array-1 nearest home and rolls to IP-1 ...
    land = next(s for s in sub_path(paper_exact, "IP-1") if s.kind is SegmentKind.LAND)
    roll = next(s for s in sub_path(paper_exact, "IP-1") if s.kind is SegmentKind.ROLL)
    ip1 = np.asarray(paper.inspection_points[0].position_e)
    home = np.asarray(paper.home_e)
    touchdown = np.asarray(land.waypoints_e[-1])
    assert np.linalg.norm(touchdown[:2] - home[:2]) < np.linalg.norm(ip1[:2] - home[:2])
    assert roll.length_m >= 1.0
    # ... which costs less energy than landing on the point itself (never rolling)
    assert paper_exact.distance_rolled_m > 0
    assert paper_exact.energy_j < paper_exact.energy_never_rolling_j
    never = plan_mission(paper.model_copy(), "exact")
    assert never.energy_never_rolling_j == pytest.approx(paper_exact.energy_never_rolling_j)


def test_rolling_share_grows_with_the_price_of_flying() -> None:
    """One long array, home by its start, the point at its far end (Fig. 24)."""
    base = scenario("paper-two-arrays")
    data = base.model_dump()
    data.update(
        name="long-array",
        connection=None,
        arrays=[{"name": "long", "origin_e": [1.0, 5.0, 1.5], "length_m": 8.0}],
        inspection_points=[{"name": "far", "array": "long", "position_e": [8.5, 5.0, 1.5]}],
        home_e=[0.5, 3.0, 0.0],
    )
    rolled = {}
    for ratio in (1.0, 3.0, 6.0):
        data["planner"] = {**base.planner.model_dump(), "e_fly_over_e_roll": ratio}
        sc = Scenario.model_validate(data)
        plan = plan_mission(sc, "exact", compare_never_rolling=False)
        assert_valid(sc, plan)
        rolled[ratio] = sub_path(plan, "far")
    to_point = {
        r: sum(s.length_m for s in segs if s.kind is SegmentKind.ROLL) for r, segs in rolled.items()
    }
    assert to_point[1.0] < to_point[3.0] <= to_point[6.0]
    assert to_point[3.0] >= 6.0  # lands near the start, rolls most of the 8 m


def test_pphr_plans_are_valid_and_near_the_lattice_optimum(
    paper: Scenario, paper_exact: Plan, paper_pphr: list[Plan]
) -> None:
    for plan in paper_pphr:
        assert_valid(paper, plan)
        assert plan.mode == "pphr"
        assert plan.iterations > 0
        assert plan.cost <= 1.10 * paper_exact.cost
        assert kinds(plan).count("inspect") == 2


def test_pphr_is_reproducible_for_a_seed(paper: Scenario, paper_pphr: list[Plan]) -> None:
    again = plan_mission(paper, "pphr", seed=1, compare_never_rolling=False)
    assert again.segments == paper_pphr[0].segments
    assert again.cost == paper_pphr[0].cost


# ---------------------------------------------------------------- the search itself


def reference_dijkstra(lat: Any, source: int, goal: int) -> float:
    """A textbook heap Dijkstra over the lattice's CSR, one edge at a time."""
    dist = {source: 0.0}
    heap = [(0.0, source)]
    done: set[int] = set()
    while heap:
        d, u = heapq.heappop(heap)
        if u in done:
            continue
        if u == goal:
            return d
        done.add(u)
        lo, hi = int(lat.indptr[u]), int(lat.indptr[u + 1])
        for v, w in zip(lat.dst[lo:hi].tolist(), lat.weight[lo:hi].tolist(), strict=True):
            nd = d + w
            if nd < dist.get(v, math.inf):
                dist[v] = nd
                heapq.heappush(heap, (nd, v))
    return math.inf


def test_exact_search_is_the_optimum_and_bounds_the_rrt_star(paper: Scenario) -> None:
    lat = build_lattice(paper)
    ip1, ip2 = lat.inspection_nodes["IP-1"], lat.inspection_nodes["IP-2"]
    for a, b in ((lat.home, ip1), (ip1, ip2)):
        found = exact_path(lat, a, b)
        assert found is not None
        path, cost = found
        assert cost == pytest.approx(reference_dijkstra(lat, a, b), rel=1e-12)
        # the path is made of lattice edges and realises its cost
        total = 0.0
        for u, v in itertools.pairwise(path):
            nb, w = lat.neighbours(u)
            assert v in nb
            total += float(w[np.flatnonzero(nb == v)[0]])
        assert total == pytest.approx(cost)
        tree = RrtStarTree(lat, a, b, np.random.default_rng(7), sampling_threshold(lat), 0.05)
        for _ in range(1500):
            tree.step()
        assert tree.reached
        assert tree.cost[b] >= cost - 1e-9
        # the tree's costs are the sums of its branches (rewiring kept them consistent)
        tpath = tree.path()
        assert tpath[0] == a and tpath[-1] == b
        branch = sum(
            float(np.linalg.norm(lat.pos[v] - lat.pos[u]))
            * (lat.e_roll if lat.kind[u] != AIR and lat.kind[v] != AIR else lat.e_fly)
            for u, v in itertools.pairwise(tpath)
        )
        assert tree.cost[b] == pytest.approx(branch)


def test_lambda_comes_from_the_node_counts(paper: Scenario) -> None:
    lat = build_lattice(paper)
    n_pipe = int(np.count_nonzero(lat.kind == 1))
    assert lat.xi() == pytest.approx(n_pipe / (n_pipe + lat.n_air))  # Eq. 20
    assert sampling_threshold(lat) == pytest.approx(paper.planner.mu * lat.xi())  # Eq. 21
    three = build_lattice(scenario("three-arrays-connected"))
    assert three.xi() != pytest.approx(lat.xi())


def _sampled_free(chk: PlanChecker, a: Array, b: Array, tol: float = TOL) -> bool:
    return not chk.collisions(_samples([tuple(a), tuple(b)]), None, tol)


def test_lattice_air_edges_agree_with_the_independent_checker(paper: Scenario) -> None:
    """Edges the lattice keeps are free; pairs it drops (both nodes free) collide."""
    lat = build_lattice(paper)
    chk = PlanChecker(paper, ROBOT_LANDED_HEIGHT_M)
    rng = np.random.default_rng(3)
    src = lat.edge_src()
    fly = np.flatnonzero(lat.edge_kind == EDGE_FLY)
    # edges close to obstacles are where the Lipschitz shortcut could go wrong
    clearance = lat.obstacles.clearance(lat.pos[src[fly]]).min(axis=1)
    near = fly[clearance < 1.0]
    for e in rng.choice(near, size=300, replace=False):
        assert _sampled_free(chk, lat.pos[src[e]], lat.pos[lat.dst[e]])
    air_free = np.flatnonzero((lat.kind == AIR) & lat.free)
    checked = 0
    while checked < 150:
        u = int(rng.choice(air_free))
        d = np.linalg.norm(lat.pos[air_free] - lat.pos[u], axis=1)
        cand = air_free[(d > 0) & (d <= paper.planner.neighbour_radius_m)]
        nb, _ = lat.neighbours(u)
        missing = np.setdiff1d(cand, nb)
        for v in missing[:3]:
            # (a grazing pair, exactly at the Eq. 22 distance, may go either way)
            assert not _sampled_free(chk, lat.pos[u], lat.pos[v], tol=-1e-6)
            checked += 1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-2, 2, allow_nan=False), min_size=12, max_size=12))
def test_segment_distance_matches_dense_sampling(c: list[float]) -> None:
    p0, p1, q0, q1 = (np.array(c[i : i + 3]) for i in range(0, 12, 3))
    if np.linalg.norm(p1 - p0) < 1e-3 or np.linalg.norm(q1 - q0) < 1e-3:
        return
    d = float(segment_segment_distance(p0[None], p1[None], q0[None], q1[None])[0])
    t = np.linspace(0, 1, 401)[:, None]
    a = p0 + t * (p1 - p0)
    b = q0 + t * (q1 - q0)
    brute = float(np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)))
    assert d <= brute + 1e-9
    assert d >= brute - 0.02  # sampling step bound


# ---------------------------------------------------------------- more sites


def test_three_arrays_roll_across_the_connected_pair_only() -> None:
    sc = scenario("three-arrays-connected")
    plan = plan_mission(sc, "exact")
    assert_valid(sc, plan)
    to_b = sub_path(plan, "IP-B")
    assert {s.kind for s in to_b} == {SegmentKind.ROLL, SegmentKind.INSPECT}
    assert {s.array for s in to_b if s.kind is SegmentKind.ROLL} == {"array-A", "array-B"}
    to_c = sub_path(plan, "IP-C")
    assert any(s.kind is SegmentKind.TAKEOFF for s in to_c)
    # without the connection the robot has to fly from A to B
    apart = variant(sc, connection=[[1, 0, 0], [0, 1, 0], [0, 0, 1]])
    plan_apart = plan_mission(apart, "exact", compare_never_rolling=False)
    assert_valid(apart, plan_apart)
    assert [s.kind for s in sub_path(plan_apart, "IP-B")].count(SegmentKind.LAND) == 1
    assert plan_apart.energy_j > plan.energy_j
    # and a plan that rolled across would be caught by the checker
    assert PlanChecker(apart, ROBOT_LANDED_HEIGHT_M).problems(plan)


def test_three_arrays_pphr_is_valid() -> None:
    sc = scenario("three-arrays-connected")
    exact = plan_mission(sc, "exact", compare_never_rolling=False)
    plan = plan_mission(sc, "pphr", seed=11, compare_never_rolling=False)
    assert_valid(sc, plan)
    assert plan.cost <= 1.10 * exact.cost


def test_no_fly_zone_forces_a_detour() -> None:
    sc = scenario("no-fly-detour")
    plan = plan_mission(sc, "exact")
    assert_valid(sc, plan)
    wall = sc.no_fly[0]
    margin = sc.planner.r_robot_m + sc.planner.mos_m
    fly = [w for s in sub_path(plan, "IP-2") if s.kind is SegmentKind.FLY for w in s.waypoints_e]
    assert max(w[0] for w in fly) >= wall.max_e[0] + margin - 1e-9  # around the East end
    open_site = variant(sc, no_fly=[])
    assert plan_mission(open_site, "exact", compare_never_rolling=False).energy_j < plan.energy_j
    pphr = plan_mission(sc, "pphr", seed=5, compare_never_rolling=False)
    assert_valid(sc, pphr)
    # the checker does see the wall: the open site's straight flight crosses it
    assert PlanChecker(sc, ROBOT_LANDED_HEIGHT_M).problems(plan_mission(open_site, "exact"))


@pytest.mark.parametrize("mode", ["exact", "pphr"])
def test_unreachable_point_fails_with_a_clear_message(mode: str) -> None:
    sc = scenario("unreachable-point")
    with pytest.raises(PlanningError) as err:
        plan_mission(sc, mode, seed=0)  # type: ignore[arg-type]
    assert err.value.point == "IP-3"
    assert "IP-3" in str(err.value) and "array-3" in str(err.value)
    assert "cone" in str(err.value)


def test_too_steep_array_cannot_be_landed_on(paper: Scenario) -> None:
    arrays = [a.model_dump() for a in paper.arrays]
    arrays[1]["slope_deg"] = 20.0
    ips = [p.model_dump() for p in paper.inspection_points]
    # near the start, where the slope begins (but past the end margin)
    ips[1]["position_e"] = [3.3, 8.0, 1.5 + 0.3 * math.tan(math.radians(20.0))]
    sc = variant(paper, arrays=arrays, inspection_points=ips)
    with pytest.raises(PlanningError, match="IP-2"):
        plan_mission(sc, "exact")


def test_gentle_slope_and_landed_height_are_respected(paper: Scenario) -> None:
    arrays = [a.model_dump() for a in paper.arrays]
    arrays[0]["slope_deg"] = 5.0
    ips = [p.model_dump() for p in paper.inspection_points]
    ips[0]["position_e"] = [4.5, 4.0, 1.5 + 1.5 * math.tan(math.radians(5.0))]
    sc = variant(paper, arrays=arrays, inspection_points=ips)
    plan = plan_mission(sc, "exact", robot_landed_height_m=0.4, compare_never_rolling=False)
    assert_valid(sc, plan, landed_height_m=0.4)
    assert PlanChecker(sc, ROBOT_LANDED_HEIGHT_M).problems(plan)  # wrong height is caught


def test_home_inside_an_obstacle_is_a_planning_error(paper: Scenario) -> None:
    sc = variant(paper, home_e=[3.0, 4.3, 0.0])  # under a support leg of array-1
    with pytest.raises(PlanningError, match="home"):
        plan_mission(sc, "exact")


# ---------------------------------------------------------------- output and CLI


def test_plan_json_round_trips(paper_exact: Plan) -> None:
    again = Plan.model_validate_json(paper_exact.model_dump_json())
    assert again == paper_exact
    roll = next(s for s in paper_exact.segments if s.kind is SegmentKind.ROLL)
    # It starts at the station at the end of the standing range (end_margin_m 0.25 m).
    assert roll.waypoints_p is not None and roll.waypoints_p[0][0] == pytest.approx(0.25)


def test_landings_and_rolls_keep_clear_of_the_array_ends(paper_exact: Plan) -> None:
    for seg in paper_exact.segments:
        if seg.kind in (SegmentKind.LAND, SegmentKind.ROLL) and seg.array is not None:
            arr = next(a for a in paper_exact_arrays() if a.name == seg.array)
            # where the base stands: the touchdown and every roll waypoint (a landing's
            # air end may lean over the end, inside the cone)
            standing = seg.waypoints_e[-1:] if seg.kind is SegmentKind.LAND else seg.waypoints_e
            for w in standing:
                x_p = w[0] - arr.origin_e[0]  # the paper's arrays run East (yaw 0)
                assert 0.25 - 1e-9 <= x_p <= arr.length_m - 0.25 + 1e-9, (seg.kind, w)


def paper_exact_arrays() -> list[PipeArray]:
    return scenario("paper-two-arrays").arrays


def test_cli_writes_json_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_json, out_png = tmp_path / "plan.json", tmp_path / "plan.png"
    rc = plan_cli(
        [
            str(SCENARIOS / "paper-two-arrays.toml"),
            "--mode",
            "pphr",
            "--seed",
            "4",
            "--json",
            str(out_json),
            "--png",
            str(out_png),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "paper-two-arrays" in text and "inspect" in text
    plan = Plan.model_validate(json.loads(out_json.read_text()))
    assert plan.seed == 4 and plan.mode == "pphr"
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_reports_unreachable_and_bad_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert plan_cli([str(SCENARIOS / "unreachable-point.toml")]) == 1
    assert "IP-3" in capsys.readouterr().err
    assert plan_cli([str(SCENARIOS / "paper-two-arrays.toml"), "--mode", "fastest"]) == 2
    assert plan_cli([str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nhome_e = [1, 1]\n')
    assert plan_cli([str(bad)]) == 2
    assert "home_e" in capsys.readouterr().err


def test_cruise_height_keeps_flights_up(paper: Scenario) -> None:
    sc = variant(paper, planner={**paper.planner.model_dump(), "cruise_height_m": 2.5})
    plan = plan_mission(sc, "exact", compare_never_rolling=False)
    assert_valid(sc, plan)
    for s in plan.segments:
        if s.kind is SegmentKind.FLY:
            inner = s.waypoints_e[1:-1] or s.waypoints_e
            assert min(w[2] for w in inner) >= 2.5 - 1e-9


def test_every_segment_has_a_heading_along_its_pipes() -> None:
    sc = scenario("three-arrays-connected")
    plan = plan_mission(sc, "exact", compare_never_rolling=False)
    yaw = {a.name: a.yaw_deg for a in sc.arrays}
    for i, s in enumerate(plan.segments):
        assert s.yaw_deg is not None
        if s.array is not None:
            assert s.yaw_deg == yaw[s.array]
        landing_on = plan.segments[i + 1].array if s.kind is SegmentKind.FLY else None
        if landing_on is not None:
            assert s.yaw_deg == yaw[landing_on]  # turn before landing


def test_pipe_states_are_drawn_with_probability_lambda(paper: Scenario) -> None:
    lat = build_lattice(paper)
    lam = sampling_threshold(lat)
    tree = RrtStarTree(lat, lat.home, lat.inspection_nodes["IP-1"], np.random.default_rng(0), lam)
    draws = np.array([tree._sample() for _ in range(40000)])
    share = float(np.mean(lat.kind[draws] != AIR))
    assert share == pytest.approx(lam, rel=0.15)  # Eq. 21: κ < λ picks a pipe state


def test_smoothing_keeps_standing_nodes_and_never_costs_more(paper: Scenario) -> None:
    lat = build_lattice(paper)
    gained = 0.0
    for a, b in (
        (lat.home, lat.inspection_nodes["IP-1"]),
        (lat.inspection_nodes["IP-2"], lat.home),
    ):
        found = exact_path(lat, a, b)
        assert found is not None
        raw = found[0]
        smooth = smooth_path(lat, raw)
        standing = [n for n in raw if lat.kind[n] != AIR]
        assert np.array_equal(smooth.pos[smooth.kind != AIR], lat.pos[standing])
        assert path_cost(lat, smooth) <= found[1] + 1e-9
        gained += found[1] - path_cost(lat, smooth)
    assert gained > 1.0


def test_two_points_on_one_array_are_joined_by_rolling(paper: Scenario) -> None:
    ips = [p.model_dump() for p in paper.inspection_points]
    ips.insert(1, {"name": "IP-1b", "array": "array-1", "position_e": [3.5, 4.0, 1.5]})
    sc = variant(paper, inspection_points=ips)
    plan = plan_mission(sc, "exact", compare_never_rolling=False)
    assert_valid(sc, plan)
    assert [s.kind for s in sub_path(plan, "IP-1b")] == [SegmentKind.ROLL, SegmentKind.INSPECT]


def test_pphr_out_of_iterations_says_so(paper: Scenario) -> None:
    with pytest.raises(PlanningError, match="max_iterations"):
        plan_mission(paper, "pphr", seed=0, max_iterations=3)


def test_oversized_lattice_is_refused(paper: Scenario) -> None:
    sc = variant(paper, planner={**paper.planner.model_dump(), "delta_m": 0.05})
    with pytest.raises(PlanningError, match="delta_m"):
        plan_mission(sc, "exact")


@settings(max_examples=12, deadline=None, derandomize=True)
@given(
    st.lists(
        st.tuples(
            st.floats(0.0, 9.0),
            st.floats(0.0, 9.0),
            st.floats(0.0, 4.0),
            st.floats(0.2, 3.0),
            st.floats(0.2, 3.0),
            st.floats(0.2, 3.0),
        ),
        min_size=1,
        max_size=3,
    ),
    st.floats(0.0, 180.0),
)
def test_random_no_fly_zones_give_valid_plans_or_a_named_failure(
    boxes: list[tuple[float, ...]], yaw: float
) -> None:
    paper = scenario("paper-two-arrays")
    zones = [
        {"name": f"z{i}", "min_e": [x, y, z], "max_e": [x + dx, y + dy, z + dz]}
        for i, (x, y, z, dx, dy, dz) in enumerate(boxes)
    ]
    arrays = [a.model_dump() for a in paper.arrays]
    arrays[1]["yaw_deg"] = yaw
    ips = [p.model_dump() for p in paper.inspection_points]
    ips[1]["position_e"] = [
        3.0 + 0.5 * math.cos(math.radians(yaw)),
        8.0 + 0.5 * math.sin(math.radians(yaw)),
        1.5,
    ]
    try:
        sc = variant(paper, no_fly=zones, arrays=arrays, inspection_points=ips)
    except ValueError:
        return  # home inside a zone, or the rotated array leaves the workspace
    try:
        plan = plan_mission(sc, "exact", compare_never_rolling=False)
    except PlanningError as err:
        assert err.point in ("IP-1", "IP-2", "home", None)
        assert str(err)
        return
    assert_valid(sc, plan)
