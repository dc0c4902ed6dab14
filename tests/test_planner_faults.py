"""Issue 14: the planner never returns a silently wrong plan, and never a traceback.

Each case runs through the real entry points (``pipebotd check-config`` and
``pipebotd plan``) on a scenario file written from the paper's, or through
``plan_mission``, and the plans are checked by the independent checker of
test_planner.py.
"""

from __future__ import annotations

import math
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipebotd.cli import main as pipebotd_main
from pipebotd.config import load_scenario
from pipebotd.config.scenario import Scenario
from pipebotd.planning import PlanningError, SegmentKind, plan_mission
from pipebotd.planning.errors import ScenarioError
from pipebotd.planning.lattice import PIPE, build_lattice
from tests.test_planner import PlanChecker, assert_valid, sub_path

SCENARIOS = Path(__file__).resolve().parent.parent / "config" / "scenarios"
PAPER = (SCENARIOS / "paper-two-arrays.toml").read_text()


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    line = err.strip()
    assert line and "\n" not in line, err
    return line


def both_refuse(tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str]) -> list[str]:
    """check-config and plan both exit 2 with one line each; returns the two lines."""
    f = tmp_path / "site.toml"
    f.write_text(text)
    assert pipebotd_main(["check-config", str(f)]) == 2
    checked = one_line_error(capsys)
    assert pipebotd_main(["plan", str(f)]) == 2
    planned = one_line_error(capsys)
    return [checked, planned]


def paper_dict() -> dict[str, Any]:
    return load_scenario(SCENARIOS / "paper-two-arrays.toml").model_dump()


def three_arrays(**changes: Any) -> Scenario:
    d = load_scenario(SCENARIOS / "three-arrays-connected.toml").model_dump()
    d.update(changes)
    return Scenario.model_validate(d)


# ---------------------------------------------------------------- refused at load


def test_duplicate_inspection_point_names_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = PAPER.replace('name = "IP-2"', 'name = "IP-1"')
    for line in both_refuse(tmp_path, text, capsys):
        assert "'IP-1'" in line and "unique" in line


def test_point_inside_the_end_margin_is_refused_not_moved(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = PAPER.replace("position_e = [4.5, 4.0, 1.5]", "position_e = [3.05, 4.0, 1.5]")
    for line in both_refuse(tmp_path, text, capsys):
        assert "IP-1" in line and "end margin" in line and "0.050 m" in line
    # at the margin itself it is a valid station, planned where it is
    d = paper_dict()
    d["inspection_points"][0]["position_e"] = [3.25, 4.0, 1.5]
    sc = Scenario.model_validate(d)
    plan = plan_mission(sc, "exact", compare_never_rolling=False)
    assert_valid(sc, plan)


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("r_robot_m = 0.6", "r_robot_m = inf", "r_robot_m"),
        ("mos_m = 0.1", "mos_m = nan", "mos_m"),
        (
            "connection = [[1, 0], [0, 1]]",
            "connection = [[1, 0], [0, 1]]\n[[no_fly]]\nmin_e = [5.0, nan, 0.0]\n"
            "max_e = [6.0, 6.0, 1.0]",
            "no_fly",
        ),
        ("workspace_max_e = [10.0, 10.0, 5.0]", "workspace_max_e = [inf, 10.0, 5.0]", "workspace"),
        ("delta_m = 0.5", 'delta_m = "0.5"', "delta_m"),
    ],
    ids=["r_robot_inf", "mos_nan", "no_fly_nan", "workspace_inf", "string_number"],
)
def test_non_finite_numbers_are_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str, field: str
) -> None:
    assert old in PAPER
    for line in both_refuse(tmp_path, PAPER.replace(old, new), capsys):
        assert field in line, line
        assert "collides" not in line


# ---------------------------------------------------------------- memory


@pytest.mark.parametrize("delta", [0.005, 1e-9])
def test_oversized_lattice_is_refused_before_allocating(delta: float) -> None:
    d = paper_dict()
    d["planner"]["delta_m"] = delta
    sc = Scenario.model_validate(d)
    tracemalloc.start()
    t0 = time.process_time()
    try:
        with pytest.raises(ScenarioError, match="max_memory_mib") as err:
            plan_mission(sc, "exact")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 5 * 2**20  # refused from counts alone
    assert time.process_time() - t0 < 1.0
    assert "MiB" in str(err.value) and "delta_m" in str(err.value)


def test_memory_limit_is_a_setting(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = PAPER.replace("delta_m = 0.5", "delta_m = 0.5\nmax_memory_mib = 1.0")
    f = tmp_path / "site.toml"
    f.write_text(text)
    assert pipebotd_main(["check-config", str(f)]) == 0
    capsys.readouterr()
    assert pipebotd_main(["plan", str(f)]) == 2
    assert "max_memory_mib 1" in one_line_error(capsys)


def test_a_planner_bug_is_one_line_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import pipebotd.planning.cli as planning_cli

    def broken(*args: Any, **kwargs: Any) -> None:
        raise IndexError("index 7 is out of bounds for axis 0 with size 3")

    monkeypatch.setattr(planning_cli, "plan_mission", broken)
    assert pipebotd_main(["plan", str(SCENARIOS / "paper-two-arrays.toml")]) == 2
    line = one_line_error(capsys)
    assert "IndexError" in line and "planner failed" in line


# ---------------------------------------------------------------- take-off heights


def test_take_off_apex_is_the_exact_lowest_clear_point() -> None:
    sc = load_scenario(SCENARIOS / "paper-two-arrays.toml")
    lat = build_lattice(sc)
    p = sc.planner
    on_array = [v for v in lat.apex_of if lat.kind[v] == PIPE]
    assert on_array
    for v in on_array:
        apex = lat.pos[lat.apex_of[v]]
        assert np.allclose(apex[:2], lat.pos[v][:2])
        # above the centre pipe (top 1.5 m, axis 1.4 m) Eq. 22 needs 0.6 + 0.1 + 0.1 m
        assert apex[2] == pytest.approx(1.4 + p.r_robot_m + 0.1 + p.mos_m, abs=1e-6)
        assert lat.obstacles.node_free(lat.obstacles.clearance(apex[None]))[0]
        lower = apex - np.array([0.0, 0.0, 1e-4])
        assert not lat.obstacles.node_free(lat.obstacles.clearance(lower[None]))[0]
    home_apex = lat.pos[lat.apex_of[lat.home]]
    assert home_apex[2] - lat.pos[lat.home][2] == pytest.approx(p.min_climb_m)


def test_paper_plan_no_longer_climbs_to_the_next_grid_level() -> None:
    sc = load_scenario(SCENARIOS / "paper-two-arrays.toml")
    plan = plan_mission(sc, "exact", compare_never_rolling=False)
    assert_valid(sc, plan)
    for s in plan.segments:
        if s.kind in (SegmentKind.TAKEOFF, SegmentKind.LAND) and s.array is not None:
            stand = s.waypoints_e[0] if s.kind is SegmentKind.TAKEOFF else s.waypoints_e[-1]
            air = s.waypoints_e[-1] if s.kind is SegmentKind.TAKEOFF else s.waypoints_e[0]
            assert air[2] - stand[2] < 0.6  # was 0.8 m up to the z = 2.5 m grid level
    assert plan.energy_j < 2050.0  # 2181 J before (issue 14)


# ---------------------------------------------------------------- Γ


def test_crossing_does_not_depend_on_the_connector_length() -> None:
    """A 0.7 m connector (longer than the old grid reach) is still rolled across."""
    base = three_arrays()
    arrays = [a.model_dump() for a in base.arrays]
    arrays[1]["origin_e"] = [5.7, 3.0, 1.5]
    ips = [p.model_dump() for p in base.inspection_points]
    ips[1]["position_e"] = [8.2, 3.0, 1.5]
    for radius in (1.5, 0.75):
        planner = {**base.planner.model_dump(), "neighbour_radius_m": radius}
        sc = three_arrays(arrays=arrays, inspection_points=ips, planner=planner)
        plan = plan_mission(sc, "exact", compare_never_rolling=False)
        assert_valid(sc, plan)
        to_b = sub_path(plan, "IP-B")
        assert {s.kind for s in to_b} == {SegmentKind.ROLL, SegmentKind.INSPECT}
        apart = three_arrays(
            arrays=arrays,
            inspection_points=ips,
            planner=planner,
            connection=[[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        )
        flying = plan_mission(apart, "exact", compare_never_rolling=False)
        assert plan.energy_j < flying.energy_j


def test_connector_longer_than_the_limit_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (SCENARIOS / "three-arrays-connected.toml").read_text()
    text = text.replace("origin_e = [5.2, 3.0, 1.5]", "origin_e = [6.6, 3.0, 1.5]")
    text = text.replace("position_e = [7.7, 3.0, 1.5]", "position_e = [8.6, 3.0, 1.5]")
    f = tmp_path / "site.toml"
    f.write_text(text)
    assert pipebotd_main(["plan", str(f)]) == 2
    line = one_line_error(capsys)
    assert "'array-A' and 'array-B'" in line and "1.60 m apart" in line
    assert "max_connector_m" in line


def test_connector_too_steep_says_why() -> None:
    base = three_arrays()
    arrays = [a.model_dump() for a in base.arrays]
    arrays[1]["origin_e"] = [5.5, 3.0, 1.8]
    ips = [p.model_dump() for p in base.inspection_points]
    ips[1]["position_e"] = [8.0, 3.0, 1.8]
    with pytest.raises(ScenarioError, match=r"climbs .*max_slope_deg"):
        plan_mission(three_arrays(arrays=arrays, inspection_points=ips), "exact")


def test_parallel_connected_arrays_are_not_exempt_from_eq_22() -> None:
    """Two parallel arrays 1 m apart marked connected: no roll may pass 0.761 m from a pipe."""
    d = paper_dict()
    d["arrays"][1]["origin_e"] = [3.0, 5.0, 1.5]
    d["inspection_points"][1]["position_e"] = [3.5, 5.0, 1.5]
    d["connection"] = [[1, 1], [1, 1]]
    sc = Scenario.model_validate(d)
    with pytest.raises(ScenarioError) as err:
        plan_mission(sc, "exact")
    assert "clear of 'array-1'" in str(err.value) or "clear of 'array-2'" in str(err.value)
    assert "Eq. 22" in str(err.value)


def test_gamma_exempts_only_the_crossing() -> None:
    """Along connected arrays every station and roll keeps Eq. 22 against the other array;
    only the crossing branch ignores both, and it starts where the base is clear."""
    sc = three_arrays()
    lat = build_lattice(sc)
    assert len(lat.crossings) == 2
    obs = lat.obstacles
    for (u, v), c in lat.crossings.items():
        peer_cols = np.flatnonzero(obs.seg_array == c.array_b)
        clear = obs.clearance(lat.pos[u][None])[0, peer_cols]
        assert np.all(clear >= 0.0) and clear.min() < 1e-5  # just clear, not further
        assert c.length_m > np.linalg.norm(lat.pos[v] - lat.pos[u]) - 1e-9
    for a in (0, 1):
        stations = np.flatnonzero((lat.kind == PIPE) & (lat.array_of == a) & lat.free)
        others = np.flatnonzero(obs.seg_array != a)
        assert np.all(obs.clearance(lat.pos[stations])[:, others] >= 0.0)
    plan = plan_mission(sc, "exact", compare_never_rolling=False)
    assert_valid(sc, plan)
    # the old semantics (the peer ignored along the whole array) is caught by the checker:
    # a roll along array-A next to array-B, nearer than Eq. 22, is refused
    chk = PlanChecker(sc, lat.landed_height_m)
    g_a = chk.by_name["array-A"]
    near_end = np.array([g_a.to_e([2.95, 0.0, lat.landed_height_m])])
    assert chk.collisions(near_end, "array-A")


def test_yard_scenario_is_planned_and_valid() -> None:
    sc = load_scenario(SCENARIOS / "yard-four-racks.toml")
    yaws = sorted({a.yaw_deg for a in sc.arrays})
    assert {30.0, 90.0} <= set(yaws) and any(a.slope_deg for a in sc.arrays)
    assert len(sc.inspection_points) >= 5
    assert any(
        z.min_e[2] <= sc.workspace_min_e[2] and z.max_e[2] >= sc.workspace_max_e[2]
        for z in sc.no_fly
    )
    plan = plan_mission(sc, "exact")
    assert_valid(sc, plan)
    # A → B is rolled across the bend; the mast is flown around
    to_b = sub_path(plan, "IP-B")
    assert {s.kind for s in to_b} == {SegmentKind.ROLL, SegmentKind.INSPECT}
    assert plan.energy_j < plan.energy_never_rolling_j
    pphr = plan_mission(sc, "pphr", seed=1, compare_never_rolling=False)
    assert_valid(sc, pphr)
    assert pphr.cost <= 1.10 * plan.cost
    assert math.isfinite(plan.energy_j)


def test_unreachable_is_still_exit_1(capsys: pytest.CaptureFixture[str]) -> None:
    assert pipebotd_main(["plan", str(SCENARIOS / "unreachable-point.toml")]) == 1
    line = one_line_error(capsys)
    assert "IP-3" in line and "cone" in line
    with pytest.raises(PlanningError) as err:  # a plain PlanningError, not a ScenarioError
        plan_mission(load_scenario(SCENARIOS / "unreachable-point.toml"), "exact")
    assert not isinstance(err.value, ScenarioError)
