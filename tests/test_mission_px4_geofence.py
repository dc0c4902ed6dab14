"""PX4's own geofence in a dry-run mission: uploaded and read back before arming, and
stopping a breach the daemon's own check does not act on.

The daemon tolerates 0.5 m outside the workspace before its own geofence check fires; with
``autopilot.px4_geofence_margin_m = 0`` PX4's fence is the workspace itself, so a gust that
carries the vehicle 0.3 m out is PX4's alone to stop (GF_ACTION 5: land there).
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from pipebotd.app import Daemon
from pipebotd.bus import Subscription
from pipebotd.hil.launcher import HilControl
from pipebotd.operator import ctl
from tests.conftest import ROOT
from tests.mission_rig import compact_config, hil_process, run_mission, wait_phase

pytestmark = pytest.mark.hil

SCENARIO = ROOT / "config" / "scenarios" / "compact-one-array.toml"


async def test_px4_lands_a_breach_the_daemons_check_lets_pass(tmp_path: Path) -> None:
    sock = tmp_path / "rec" / "operator.sock"
    seen: dict[str, object] = {}

    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        await wait_phase(feed, "fly")
        await asyncio.sleep(0.5)  # the test's timing: the gust comes 0.5 s into the flight
        y = (await control.request({"cmd": "state"}))["world"]["position_e"][1]
        # Workspace y >= 0: carried to y = -0.3, inside the daemon's 0.5 m tolerance.
        await control.request({"cmd": "world", "set": {"displace_e": [0.0, -(y + 0.3), 0.0]}})

        async def landed() -> bool:
            world = (await control.request({"cmd": "state"}))["world"]
            seen["world"] = world
            return bool(world["contact"] == "ground")

        async with asyncio.timeout(30.0):
            while not await landed():
                await asyncio.sleep(0.2)  # the test's poll of the HIL's state
        await asyncio.to_thread(ctl.main, ["--socket", str(sock), "abort"])

    cfg = compact_config(tmp_path)
    cfg = cfg.model_copy(
        update={"autopilot": cfg.autopilot.model_copy(update={"px4_geofence_margin_m": 0.0})}
    )
    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(cfg, ports, control, tmp_path, script)
    events = [e["kind"] for e in run.messages("autopilot/event")]
    assert "geofence_set" in events  # uploaded, read back and compared before arming
    texts = [t["text"] for t in run.messages("autopilot/status_text")]
    assert any(t.startswith("Geofence violated") for t in texts), texts
    assert "geofence" not in run.fault_kinds()  # the daemon's own check never fired
    world = seen["world"]
    assert isinstance(world, dict)
    assert world["position_e"][1] < 0.0  # landed where PX4 stopped it, outside the workspace
    assert run.result.exit_code == 1 and "abort" in run.mission["reason"]
    assert run.complete()
