"""The yard: the shipped site that is hard on every part, flown whole against the emulators.

Four racks (0°, 30° and 90°), one sloped 6°, rack-A joined to rack-B at a 30° bend, a
no-fly mast between them, five inspection points. The plan rolls from rack-A over the
bend onto rack-B rather than flying; the base climbs the slope; every point is
inspected. The arm's contour is shortened as in the other whole-mission tests.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from pipebotd.config import load_scenario
from tests.conftest import ROOT
from tests.mission_rig import compact_config, hil_process, run_mission

YARD = ROOT / "config" / "scenarios" / "yard-four-racks.toml"

pytestmark = [pytest.mark.timeout(660), pytest.mark.hil, pytest.mark.long(minutes=4.5)]


async def test_the_yard_rolls_over_the_bend_climbs_the_slope_and_inspects_every_point(
    tmp_path: Path,
) -> None:
    cfg = compact_config(tmp_path, scenario=Path("config/scenarios/yard-four-racks.toml"))
    async with hil_process(YARD, tmp_path) as (ports, control):
        run = await run_mission(cfg, ports, control, tmp_path, timeout_s=600.0)
        world = (await control.request({"cmd": "state"}))["world"]
    m = run.mission
    assert run.result.exit_code == 0, m["reason"]
    assert m["success"] and m["reason"] == "mission complete", m["reason"]  # nothing skipped
    assert run.complete()

    phases = run.messages("mission/phase")
    done = [p for p in phases if p["state"] == "done"]
    assert len(done) == len(run.messages("mission/plan")[0]["segments"]) == 25
    inspected = [p.get("inspection_point") for p in done if p["kind"] == "inspect"]
    assert inspected == ["IP-A", "IP-B", "IP-C", "IP-D1", "IP-D2"]

    # From IP-A to IP-B the robot rolls: no take-off in between, and the base went from
    # rack-A over its joined end onto rack-B.
    kinds = [(p["kind"], p.get("inspection_point")) for p in done]
    a, b = kinds.index(("inspect", "IP-A")), kinds.index(("inspect", "IP-B"))
    assert [k for k, _ in kinds[a + 1 : b]] == ["roll", "roll"]
    site = load_scenario(YARD)
    length_a = site.array("rack-A").length_m
    on_a = [s for s in run.messages("base/state") if s["array"] == "rack-A"]
    assert max(s["x_p"] for s in on_a) > length_a  # past rack-A's end, on the connector
    assert any(s["array"] == "rack-B" for s in run.messages("base/state"))

    # Landed home at the end, disarmed.
    assert world["contact"] == "ground"
    assert math.dist(world["position_e"][:2], site.home_e[:2]) < 0.3
