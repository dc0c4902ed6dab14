"""Preflight: every check fails once from the readings, passes otherwise; the operator hook."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path

import pytest
from mission_plans import inspection_plan

from pipebotd.app import Daemon
from pipebotd.bus import Subscription
from pipebotd.hil.launcher import HilControl
from pipebotd.mission import task_manager as tm
from pipebotd.operator import ctl
from pipebotd.operator.handler import TaskManagerHandler
from pipebotd.operator.protocol import BaseTeleop, OperatorStatus, PreflightOverrideRecord
from pipebotd.operator.server import OperatorServer
from pipebotd.operator.status import mission_status
from pipebotd.preflight import Check, Readings, ServoReport, blocking, evaluate, format_table
from tests.conftest import ROOT
from tests.mission_rig import compact_config, hil_process, run_mission, wait_phase, wait_topic
from tests.waiting import wait_until

GOOD_PARAMS: dict[str, int | float | None] = {
    "EKF2_EV_CTRL": 15,
    "EKF2_HGT_REF": 3,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 5,
    "NAV_RCL_ACT": 2,
    "NAV_DLL_ACT": 2,
    "COM_DL_LOSS_T": 10,
    "GF_ACTION": 3,
    "GF_MAX_HOR_DIST": 60.0,
    "GF_MAX_VER_DIST": 12.0,
}

GOOD = Readings(
    devices={"herkulex": None, "microservo": None, "rolling-base": None, "autopilot": None},
    battery_voltage_v=24.6,
    min_battery_voltage_v=22.2,
    fix_quality="good",
    station_setup_m=(0.0, 0.0, 0.0),
    position_e=(0.1, -0.1, 0.2),
    home_e=(0.0, 0.0, 0.2),
    servos=(
        ServoReport("elbow", 3, (), 64, 222, 1.30, 1.31, 0.05),
        ServoReport("linear_guide", 3, (), 0, 1, 0.004, 0.0, 0.01, "m"),
    ),
    base_state="disabled",
    params=GOOD_PARAMS,
    free_disk_bytes=5 << 30,
    min_free_disk_bytes=1 << 30,
    wall_clock_s=time.time(),
    clock_floor_s=time.time() - 3600,
)

BAD: list[tuple[str, dict[str, object]]] = [
    ("device:autopilot", {"devices": {**GOOD.devices, "autopilot": "no HEARTBEAT in 5 s"}}),
    ("battery", {"battery_voltage_v": 21.9}),
    ("battery", {"battery_voltage_v": None}),
    ("station:fix", {"fix_quality": "degraded"}),
    ("station:setup", {"station_setup_m": (12.0, 0.0, 0.0)}),
    ("station:at-home", {"position_e": (3.0, 0.0, 0.2)}),
    ("arm:elbow", {"servos": (ServoReport("elbow", 3, ("OVERLOAD",), 64, 222, 1.3, 1.3, 0.05),)}),
    ("arm:elbow", {"servos": (ServoReport("elbow", 3, (), 64, 222, 0.8, 1.3, 0.05),)}),
    ("arm:elbow", {"servos": (ServoReport("elbow", 3, (), 230, 222, 1.3, 1.3, 0.05),)}),
    ("base:estop", {"base_state": "estop"}),
    (
        "arm:linear_guide",
        {"servos": (ServoReport("linear_guide", 3, (), 0, 1, 0.02, 0, 0.01, "m"),)},
    ),
    ("px4:EKF2_EV_CTRL", {"params": {**GOOD_PARAMS, "EKF2_EV_CTRL": 4}}),
    ("px4:EKF2_HGT_REF", {"params": {**GOOD_PARAMS, "EKF2_HGT_REF": 0}}),
    ("px4:COM_OF_LOSS_T", {"params": {**GOOD_PARAMS, "COM_OF_LOSS_T": 5.0}}),
    ("px4:COM_OBL_RC_ACT", {"params": {**GOOD_PARAMS, "COM_OBL_RC_ACT": 2}}),
    ("px4:NAV_RCL_ACT", {"params": {**GOOD_PARAMS, "NAV_RCL_ACT": 0}}),
    ("px4:NAV_DLL_ACT", {"params": {**GOOD_PARAMS, "NAV_DLL_ACT": None}}),
    ("px4:GF_ACTION", {"params": {**GOOD_PARAMS, "GF_ACTION": 0}}),
    ("px4:GF_MAX_HOR_DIST", {"params": {**GOOD_PARAMS, "GF_MAX_HOR_DIST": 0.0}}),
    ("disk", {"free_disk_bytes": 100 << 20}),
    ("clock", {"wall_clock_s": 1e9}),
]


def test_all_pass_on_good_readings() -> None:
    checks = evaluate(GOOD)
    assert blocking(checks) == [], format_table(checks)
    guide = next(c for c in checks if c.name == "arm:linear_guide")
    assert guide.value == "no errors; 4.0 mm from rest; temp 0/1", guide
    assert format_table(checks)[-1] == "preflight: all checks pass"


@pytest.mark.parametrize(("name", "change"), BAD, ids=[f"{n}-{i}" for i, (n, _) in enumerate(BAD)])
def test_each_check_fails_alone(name: str, change: dict[str, object]) -> None:
    checks = evaluate(dataclasses.replace(GOOD, **change))  # type: ignore[arg-type]
    assert [c.name for c in blocking(checks)] == [name]
    assert [c.name for c in blocking(evaluate(dataclasses.replace(GOOD, **change), [name]))] == []  # type: ignore[arg-type]


class Control:
    """The runner's side, minus the devices: the real task manager."""

    def __init__(self) -> None:
        cfg = tm.TaskConfig()
        self.state = tm.initial_state(tm.build_phases(inspection_plan(2), cfg), cfg)

    def submit(self, event: tm.Event) -> Sequence[tm.Action]:
        self.state, out = tm.step(self.state, event)
        return out

    def status(self) -> OperatorStatus:
        return mission_status(self.state)

    def describe(self) -> str:
        return tm.describe(self.state)

    async def base_teleop(self, teleop: BaseTeleop) -> str:
        return ""


async def test_start_refuses_until_the_failed_check_is_overridden(
    capsys: pytest.CaptureFixture[str],
) -> None:
    readings = dataclasses.replace(GOOD, base_state="estop")

    async def preflight(overrides: Sequence[str]) -> list[Check]:
        return evaluate(readings, overrides)

    control = Control()
    records: list[tuple[str, object]] = []
    sock = Path("/tmp") / f"pf-{id(control)}.sock"
    handler = TaskManagerHandler(control, preflight, lambda t, m: records.append((t, m)))
    async with OperatorServer(sock, handler, lambda t, m: None, group=None):
        base = ["--socket", str(sock)]
        assert await _ctl([*base, "preflight"]) == ctl.EXIT_REFUSED
        out = capsys.readouterr().out
        assert "base:estop" in out and "FAIL" in out and "1 check(s) fail: base:estop" in out
        assert await _ctl([*base, "start"]) == ctl.EXIT_REFUSED
        assert "preflight fails: base:estop (estop; expected not estop)" in capsys.readouterr().err
        assert control.state.mode is tm.Mode.IDLE
        assert await _ctl([*base, "start", "--override", "base:estop"]) == ctl.EXIT_OK
        assert control.state.mode is tm.Mode.RUNNING
    assert handler.overrides_used == [("base:estop",)]
    assert records == [
        (
            "operator/preflight-override",
            PreflightOverrideRecord(overridden=["base:estop: estop (expected not estop)"]),
        )
    ]


async def _ctl(argv: list[str]) -> int:
    return await asyncio.to_thread(ctl.main, argv)


def test_preflight_reply_round_trips_through_json() -> None:
    checks = evaluate(GOOD)
    wire = json.loads(json.dumps([dataclasses.asdict(c) for c in checks]))
    assert [Check(**c) for c in wire] == checks


SCENARIO = ROOT / "config" / "scenarios" / "compact-one-array.toml"


def _preflight(sock: Path) -> dict[str, Check]:
    reply = ctl.call(sock, {"request": "preflight"}, 10.0)
    assert reply["ok"], reply
    return {c["name"]: Check(**c) for c in reply["result"]["checks"]}


@pytest.mark.hil
async def test_dry_run_preflight_passes_fails_through_a_fault_and_start_overrides_it(
    tmp_path: Path,
) -> None:
    """The daemon's own preflight against the emulators: all pass; a silent HerkuleX chain
    and the prism hidden from the station each fail their check through the
    emulators' switches; start refuses, then starts with the failed checks overridden."""
    seen: dict[str, object] = {}

    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        sock = tmp_path / "rec" / "operator.sock"
        with daemon.bus.subscribe("daemon/status", maxsize=100) as st:
            await wait_topic(st, "daemon/status", lambda s: s.state == "ready")
        t0 = time.monotonic()
        checks = await asyncio.to_thread(_preflight, sock)
        seen["first_s"] = time.monotonic() - t0
        print(f"preflight answered in {seen['first_s']:.2f} s")
        seen["first"] = checks

        async def until(name: str, ok: bool) -> dict[str, Check]:
            async def check() -> dict[str, Check] | None:
                c = await asyncio.to_thread(_preflight, sock)
                return c if c[name].ok is ok else None

            return await wait_until(check, 20.0, message=f"{name} {'passes' if ok else 'fails'}")

        # (a low battery is not among them: the task manager keeps it and refuses start)
        for device, switch, name in (("herkulex", "silent", "device:herkulex"),):
            fault = {"cmd": "fault", "device": device, "set": {switch: True}}
            await control.request(fault)
            failed = await until(name, ok=False)
            seen[name] = [c.name for c in blocking(failed.values())]
            await control.request(fault | {"set": {switch: False}})
            await until(name, ok=True)
        await control.request({"cmd": "world", "set": {"prism_blocked": True}})
        seen["blocked"] = await until("station:fix", ok=False)
        seen["refused"] = await asyncio.to_thread(ctl.main, ["--socket", str(sock), "start"])
        failed = [c.name for c in blocking((await asyncio.to_thread(_preflight, sock)).values())]
        seen["overridden"] = failed
        argv = ["--socket", str(sock), "start"] + [a for n in failed for a in ("--override", n)]
        seen["started"] = await asyncio.to_thread(ctl.main, argv)
        await control.request({"cmd": "world", "set": {"prism_blocked": False}})
        await wait_phase(feed, "takeoff")
        await asyncio.to_thread(ctl.main, ["--socket", str(sock), "abort"])

    cfg = compact_config(tmp_path, autostart=False)
    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(cfg, ports, control, tmp_path, script)
    first = seen["first"]
    assert isinstance(first, dict)
    assert blocking(first.values()) == [], format_table(list(first.values()))
    assert {"device:autopilot", "arm:elbow", "arm:linear_guide", "px4:EKF2_EV_CTRL"} <= set(first)
    assert "device:herkulex" in seen["device:herkulex"]  # type: ignore[operator]
    assert seen["first_s"] < cfg.preflight.deadline_s + 1.0  # type: ignore[operator]
    assert seen["refused"] == ctl.EXIT_REFUSED and seen["started"] == ctl.EXIT_OK
    assert "station:fix" in seen["overridden"]  # type: ignore[operator]
    records = run.messages("operator/preflight-override")
    assert len(records) == 1
    assert any(o.startswith("station:fix: ") for o in records[0]["overridden"]), records
    assert run.complete()
