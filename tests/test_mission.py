"""Whole missions against the emulators: the phase sequence, and every failsafe.

Each test runs pipebot-hil as a child process and the daemon in the test's loop
(real drivers, mavsdk, recorder), injects a fault through the HIL's control socket
when the mission reaches a phase, and checks the safe state it ends in and that
the recording is complete (read back with mcap's reader).
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import pytest

from pipebotd.app import Daemon
from pipebotd.bus import Subscription
from pipebotd.hil.launcher import HilControl
from pipebotd.operator import ctl
from tests.conftest import ROOT
from tests.mission_rig import (
    compact_config,
    hil_process,
    run_mission,
    wait_phase,
    wait_topic,
)
from tests.waiting import wait_until

SCENARIO = ROOT / "config" / "scenarios" / "compact-one-array.toml"
ARRAY_TOP_Z = 1.2
REST_ABOVE_TOP = 0.174 + 0.024
pytestmark = [pytest.mark.timeout(240), pytest.mark.hil, pytest.mark.long]


def _phase_log(run_messages: list[dict[str, object]]) -> list[tuple[str, str]]:
    return [(str(m["kind"]), str(m["state"])) for m in run_messages]


async def test_whole_mission_on_the_compact_site(tmp_path: Path) -> None:
    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path)
    assert run.result.exit_code == 0, run.mission["reason"]
    m = run.mission
    assert m["success"] and m["faults"] == [] and m["drops"] == 0
    assert m["duration_s"] < 90

    # The phase sequence: every phase started and finished in the plan's order.
    kinds = ["takeoff", "fly", "land", "roll", "inspect", "roll", "takeoff", "fly", "land"]
    phases = run.messages("mission/phase")
    assert _phase_log(phases) == [(k, s) for k in kinds for s in ("started", "done")]
    assert [p["index"] for p in phases[::2]] == list(range(len(kinds)))

    # Landed on the array: the body rests a roller and the base above the pipe tops.
    on_array = [v for v in run.messages("vehicle/state") if v["mode"] == "array"]
    assert on_array and {v["array"] for v in on_array} == {"array-1"}
    assert all(abs(v["position_e"][2] - (ARRAY_TOP_Z + REST_ABOVE_TOP)) < 0.03 for v in on_array)

    # Rolled out to IP-1 (x_P 1.5) and back to the take-off point at the end of the
    # standing range (x_P 0.25, planner.end_margin_m).
    base = run.messages("base/state")
    xs = [b["x_p"] for b in base]
    assert max(xs) == pytest.approx(1.5, abs=0.05)
    assert xs[0] == pytest.approx(0.25, abs=0.1) and xs[-1] == pytest.approx(0.25, abs=0.1)
    assert m["distance_rolled_m"] == pytest.approx(2.5, abs=0.25)

    # The inspection: deploy, contour and retrieve streamed; the defect marked on the map.
    segments = {t["segment"] for t in run.messages("arm/tcp")}
    assert {"deploy", "contour", "retrieve"} <= segments
    contour = [t for t in run.messages("arm/tcp") if t["segment"] == "contour"]
    assert max(t["error_m"] for t in contour) < 0.03  # below the collision threshold
    defects = run.messages("mission/defect")
    assert len(defects) == 1
    d = defects[0]
    assert (d["array"], d["pipe"], d["inspection_point"]) == ("array-1", 0, "IP-1")
    # Configured on pipe 0 (y_P -0.3), 1.9 m along, at its bottom (r 0.1 below the axis).
    expected = (1.5 + 1.9, 2.5 - 0.3, ARRAY_TOP_Z - 0.2)
    assert math.dist(d["position_e"], expected) < 0.03
    assert run.messages("mission/summary")[-1]["success"] is True


async def test_link_loss_in_flight_ends_with_the_pilot(tmp_path: Path) -> None:
    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        await wait_phase(feed, "fly")
        await asyncio.sleep(0.5)  # the test's timing: the fault comes 0.5 s into the flight
        await control.request({"cmd": "fault", "device": "autopilot", "set": {"link_loss": True}})

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
    assert run.result.exit_code == 1
    faults = run.messages("mission/fault")
    assert faults[0]["kind"] == "link_lost" and faults[0]["safe_state"] == "LINK_LOST"
    # Airborne without a link for link_lost_timeout_s (4 s): the safety pilot owns it.
    assert faults[-1]["safe_state"] == "PILOT"
    assert "link lost" in run.mission["reason"]
    assert run.complete()


async def test_link_lost_in_the_return_take_off_never_takes_off_twice(tmp_path: Path) -> None:
    sock = tmp_path / "rec" / "operator.sock"

    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        await wait_phase(feed, "roll")
        assert await asyncio.to_thread(ctl.main, ["--socket", str(sock), "return-home"]) == 0
        with daemon.bus.subscribe("autopilot/command", maxsize=100) as commands:
            await wait_phase(feed, "takeoff")  # the return's, from the array
            # PX4 took the command: it climbs on by itself while we cannot see it (MAVSDK
            # calls the link lost 3 s after the last heartbeat, the climb is done by then).
            await wait_topic(commands, "autopilot/command", lambda c: c.command == "takeoff")
        await control.request({"cmd": "fault", "device": "autopilot", "set": {"link_loss": True}})
        await wait_topic(feed, "mission/fault", lambda f: f.kind == "link_lost")
        await asyncio.sleep(1.0)  # the test's timing: the link stays down 1 s past the fault
        await control.request({"cmd": "fault", "device": "autopilot", "set": {"link_loss": False}})

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
        state = (await control.request({"cmd": "state"}))["world"]
    assert run.fault_kinds() == ["link_lost"]
    t_lost = run.timed("mission/fault")[0][0]
    (t_return,) = [t for t, r in run.timed("operator/request") if "return-home" in r["line"]]
    phases = [(t, p) for t, p in run.timed("mission/phase") if t > t_return]
    takeoff = [(t, p["state"]) for t, p in phases if p["kind"] == "takeoff"]
    # The link went while the take-off climbed, and came back with the vehicle in the air:
    # the return carried on by itself, from the air, with the one take-off command.
    assert takeoff[0][1] == "started" and takeoff[0][0] < t_lost
    rolls = [p["state"] for p in run.messages("mission/phase") if p["kind"] == "roll"]
    assert rolls == ["started", "interrupted"]  # by the operator, not its own failure
    commands = [t for t, c in run.timed("autopilot/command") if c["command"] == "takeoff"]
    assert len([t for t in commands if t > t_return]) == 1
    assert [p["kind"] for t, p in phases if p["state"] == "done"][-2:] == ["fly", "land"]
    assert run.result.exit_code == 1 and "returned home" in run.mission["reason"]
    assert state["contact"] == "ground"
    assert math.dist(state["position_e"][:2], (1.0, 1.0)) < 0.3  # home
    assert run.complete()


async def test_pilot_takeover_stops_commanding(tmp_path: Path) -> None:
    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        await wait_phase(feed, "fly")
        await asyncio.sleep(0.5)  # the test's timing: the fault comes 0.5 s into the flight
        await control.request(
            {"cmd": "fault", "device": "autopilot", "set": {"pilot_takeover": True}}
        )

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
    assert run.result.exit_code == 1
    assert run.fault_kinds() == ["pilot_takeover"]
    ((t_fault, fault),) = run.timed("mission/fault")
    assert fault["safe_state"] == "PILOT"
    sent = [t for t, _ in run.timed("autopilot/setpoint")]
    assert any(t < t_fault for t in sent)  # offboard was streaming before the take-over
    # … and nothing after it (the link had already stopped streaming when the fault fired).
    assert not [t for t in sent if t > t_fault]
    assert run.complete()


async def test_fix_lost_while_rolling_stops_the_rollers_then_resumes(tmp_path: Path) -> None:
    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        async def lossy(p: float) -> None:
            await control.request(
                {"cmd": "fault", "device": "rolling-base", "set": {"drop_reply_prob": p}}
            )

        await wait_phase(feed, "roll")
        # A lossy base link as well: one reply in ten lost, the roll goes on (each DRIVE is
        # sent again next period); only a board silent past its own timeout fails a roll.
        await lossy(0.1)
        await asyncio.sleep(1.5)  # the test's timing: 1.5 s of rolling on the lossy link
        await control.request({"cmd": "world", "set": {"prism_blocked": True}})
        await wait_topic(feed, "mission/fault", lambda f: f.kind == "fix_lost")
        await asyncio.sleep(2.0)  # the test's timing: the fix stays lost 2 s
        await lossy(0.0)
        await control.request({"cmd": "world", "set": {"prism_blocked": False}})

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
    t_lost, lost = run.timed("mission/fault")[0]
    assert lost["kind"] == "fix_lost" and lost["safe_state"] == "ROLLERS_STOPPED"
    # The roll started again (a second "started" of the same roll phase) once the fix came back…
    rolls = [(t, p) for t, p in run.timed("mission/phase") if p["kind"] == "roll"]
    t_resumed = next(t for t, p in rolls if p["state"] == "started" and t > t_lost)
    # … and in between the base stood still on its zero command (0.5 s to stop the rollers).
    stopped = [
        v["position_e"][0] for t, v in run.timed("vehicle/state") if t_lost + 0.5 < t < t_resumed
    ]
    assert stopped and max(stopped) - min(stopped) < 0.01
    assert run.result.exit_code == 0, run.mission["reason"]
    assert run.mission["success"]
    assert run.mission["base_commands_unanswered"] > 0
    assert run.complete()


async def test_offboard_rejected_holds_then_the_operator_aborts(tmp_path: Path) -> None:
    sock = tmp_path / "rec" / "operator.sock"  # a dry-run puts it beside its recording

    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        # Before anything flies (the take-off is AUTO.TAKEOFF; the first fly needs offboard).
        await control.request(
            {"cmd": "fault", "device": "autopilot", "set": {"offboard_rejection": True}}
        )
        await wait_topic(feed, "mission/fault", lambda f: f.kind == "offboard_rejected")
        status = await asyncio.to_thread(ctl.main, ["--socket", str(sock), "--json", "status"])
        assert status == ctl.EXIT_OK
        assert await asyncio.to_thread(ctl.main, ["--socket", str(sock), "abort"]) == ctl.EXIT_OK

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
        state = (await control.request({"cmd": "state"}))["world"]
    faults = run.messages("mission/fault")
    assert faults[0]["kind"] == "offboard_rejected" and faults[0]["safe_state"] == "HOLD"
    assert run.result.exit_code == 1
    assert "abort" in run.mission["reason"]
    assert state["contact"] == "ground"  # landed where it was, disarmed
    requests = [json.loads(r["line"])["request"] for r in run.messages("operator/request")]
    assert requests == ["status", "abort"]
    assert all(r["ok"] for r in run.messages("operator/reply"))
    assert run.complete()


async def test_arm_collision_retracts_and_skips_the_inspection(tmp_path: Path) -> None:
    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        with daemon.bus.subscribe("arm/tcp", maxsize=100) as tcp:
            await wait_topic(tcp, "arm/tcp", lambda t: t.segment == "contour" and t.t_s > 0.5)
        await control.request({"cmd": "block_joint", "joint": "elbow", "blocked": True})
        await wait_topic(feed, "mission/fault", lambda f: f.kind == "arm_collision")
        await control.request({"cmd": "block_joint", "joint": "elbow", "blocked": False})

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
    assert run.fault_kinds() == ["arm_collision"]
    assert run.result.exit_code == 0, run.mission["reason"]  # on_arm_fault = "continue"
    assert "skipped" in run.mission["reason"]
    assert run.messages("mission/defect") == []
    retrieve = [t for t in run.messages("arm/tcp") if t["segment"] == "retrieve"]
    assert retrieve  # the arm came back out of the pipes before the take-off
    assert run.complete()


async def test_servo_fault_retracts_and_skips_the_inspection(tmp_path: Path) -> None:
    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        with daemon.bus.subscribe("arm/tcp", maxsize=100) as tcp:
            await wait_topic(tcp, "arm/tcp", lambda t: t.segment == "contour" and t.t_s > 0.5)
        await control.request({"cmd": "fault", "device": "microservo", "set": {"silent": True}})
        await wait_topic(feed, "mission/fault", lambda f: f.kind == "servo_fault")
        await control.request({"cmd": "fault", "device": "microservo", "set": {"silent": False}})

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
    fault = run.messages("mission/fault")[0]
    assert fault["kind"] == "servo_fault" and "microservo" in fault["detail"]
    assert run.result.exit_code == 0, run.mission["reason"]  # retracted, then continued
    assert "skipped" in run.mission["reason"]
    assert run.complete()


async def test_low_battery_on_the_array_returns_home(tmp_path: Path) -> None:
    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        await wait_phase(feed, "roll")
        await control.request({"cmd": "fault", "device": "autopilot", "set": {"low_battery": True}})

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
        state = (await control.request({"cmd": "state"}))["world"]
    assert run.fault_kinds()[0] == "low_battery"
    assert run.messages("mission/fault")[0]["safe_state"] == "RETURNING"
    assert run.result.exit_code == 1
    assert state["contact"] == "ground"
    assert math.dist(state["position_e"][:2], (1.0, 1.0)) < 0.3  # home
    assert run.complete()


async def test_geofence_breach_lands_where_it_is(tmp_path: Path) -> None:
    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        await wait_phase(feed, "fly")
        await asyncio.sleep(0.5)  # the test's timing: the fault comes 0.5 s into the flight
        await control.request({"cmd": "world", "set": {"displace_e": [0.0, -2.5, 0.0]}})

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
        state = (await control.request({"cmd": "state"}))["world"]
    assert run.fault_kinds()[0] == "geofence"
    assert run.messages("mission/fault")[0]["safe_state"] == "ABORTING"
    assert run.result.exit_code == 1
    assert state["contact"] == "ground"
    assert run.complete()


async def test_the_robot_waits_for_start_and_refuses_it_before_the_devices_are_up(
    tmp_path: Path,
) -> None:
    """On the robot (autostart off) nothing moves until `pipebotctl start`."""
    sock = tmp_path / "rec" / "operator.sock"
    seen: list[int] = []

    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        await wait_until(sock.exists, 60.0, message=f"{sock} opened")
        # Planning done, the devices still coming up: refused.
        seen.append(await asyncio.to_thread(ctl.main, ["--socket", str(sock), "start"]))
        with daemon.bus.subscribe("daemon/status", maxsize=100) as st:
            await wait_topic(st, "daemon/status", lambda s: s.state == "ready")
        await asyncio.sleep(1.0)  # the test's timing: ready for 1 s, nothing moves
        state = (await control.request({"cmd": "state"}))["world"]
        assert state["contact"] == "ground"  # still home: it waits
        seen.append(await asyncio.to_thread(ctl.main, ["--socket", str(sock), "start"]))
        await wait_phase(feed, "takeoff")
        seen.append(await asyncio.to_thread(ctl.main, ["--socket", str(sock), "abort"]))

    cfg = compact_config(tmp_path, autostart=False)
    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(cfg, ports, control, tmp_path, script)
    assert seen == [ctl.EXIT_REFUSED, ctl.EXIT_OK, ctl.EXIT_OK]
    assert run.result.exit_code == 1 and "abort" in run.mission["reason"]
    assert run.complete()
