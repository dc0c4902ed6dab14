"""The arm's faults end in their safe state: a retract that waits out a silent chain, the
arm out (landed, disarmed, said everywhere), SIGTERM mid-inspection, and a restart with
the arm found between the pipes. Against the emulators, through their fault switches.

Each run is cut short once its case is decided (an operator abort on the array, or a
stop), so these whole-mission tests cost the flight to the first inspection only.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from pipebotd.app import Daemon
from pipebotd.bus import Subscription
from pipebotd.config.models import ArmControl, PipebotConfig
from pipebotd.control.arm import ArmJoints
from pipebotd.hil.launcher import HilControl
from pipebotd.mission.arm_recovery import at_rest
from pipebotd.operator import ctl
from tests.conftest import ROOT
from tests.mission_rig import (
    MissionRun,
    compact_config,
    dry_run_daemon,
    hil_process,
    run_mission,
    wait_phase,
    wait_topic,
)

SCENARIO = ROOT / "config" / "scenarios" / "compact-one-array.toml"
pytestmark = [pytest.mark.timeout(240), pytest.mark.hil, pytest.mark.long]
FAULTS_THAT_RETRACT = ("servo_fault", "phase_failed")


async def _arm(control: HilControl) -> tuple[ArmJoints, list[str]]:
    """The emulated arm's joints, and the joints a pipe (or a fault) holds."""
    world = (await control.request({"cmd": "state"}))["world"]
    joints = world["joints"]
    q = ArmJoints.from_mapping({n: j["position"] for n, j in joints.items()})
    return q, [n for n, j in joints.items() if j["blocked"]]


def _said(capsys: pytest.CaptureFixture[str], text: str) -> list[str]:
    """The console's lines (stdout) holding ``text``."""
    return [line for line in capsys.readouterr().out.splitlines() if text in line]


async def _silence(control: HilControl, device: str, seconds: float) -> None:
    await control.request({"cmd": "fault", "device": device, "set": {"silent": True}})
    await asyncio.sleep(seconds)  # the fault's length is the case, not a wait for a condition
    await control.request({"cmd": "fault", "device": device, "set": {"silent": False}})


async def _abort(sock: Path) -> int:
    return await asyncio.to_thread(ctl.main, ["--socket", str(sock), "abort"])


@pytest.mark.parametrize(
    ("device", "segment", "silent_s"),
    [
        ("herkulex", "deploy", 0.6),
        ("herkulex", "deploy", 3.0),
        ("microservo", "contour", 0.6),  # a retract from mid-contour
        ("microservo", "contour", 3.0),
    ],
)
async def test_the_retract_waits_out_a_silent_chain(
    tmp_path: Path, device: str, segment: str, silent_s: float
) -> None:
    sock = tmp_path / "rec" / "operator.sock"
    marks: dict[str, float] = {}

    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        with daemon.bus.subscribe("arm/tcp", maxsize=1000) as tcp:
            # Into the segment, or (a busy machine) a fault of its own first: then the
            # silence falls on the retract itself, which must wait it out all the same.
            moving = asyncio.ensure_future(
                wait_topic(tcp, "arm/tcp", lambda t: t.segment == segment and t.t_s > 1.0)
            )
            fault = asyncio.ensure_future(
                wait_topic(feed, "mission/fault", lambda f: f.kind in FAULTS_THAT_RETRACT)
            )
            await asyncio.wait({moving, fault}, return_when=asyncio.FIRST_COMPLETED)
            moving.cancel()
            marks["silent"] = time.monotonic()
            await _silence(control, device, silent_s)
            # A silent chain fails the phase: a servo fault (the arm's read) or, mid-contour,
            # the probe's read (phase_failed); either way the inspection's safe exit retracts.
            await fault
            await wait_topic(tcp, "arm/tcp", lambda t: t.segment == "retrieve")
            marks["retract"] = time.monotonic()
        # The retract done, the mission goes on (the inspection skipped): the roll back.
        await wait_phase(feed, "roll")
        marks["rest"] = time.monotonic()
        q, held = await _arm(control)
        marks["at_rest"] = float(at_rest(ArmControl(), q) and not held)
        assert await _abort(sock) == ctl.EXIT_OK  # the case is decided: end the run here

    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
        q, held = await _arm(control)
        world = (await control.request({"cmd": "state"}))["world"]
    m = run.mission
    print(
        f"{device} silent {silent_s} s in the {segment}: retract moving "
        f"{marks['retract'] - marks['silent']:.2f} s after the silence began, at rest "
        f"{marks['rest'] - marks['silent']:.2f} s after it; {m['reason']}"
    )
    assert marks["at_rest"] == 1.0 and at_rest(ArmControl(), q) and held == []
    assert run.fault_kinds()[0] in FAULTS_THAT_RETRACT
    assert not m["arm_out"] and "arm out" not in m["reason"]
    assert m["reason"].startswith("operator abort")
    assert world["contact"] == "array"  # never took off with the arm out
    assert run.complete()


async def test_an_arm_that_stays_out_keeps_the_robot_landed_and_disarmed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        with daemon.bus.subscribe("arm/tcp", maxsize=1000) as tcp:
            await wait_topic(tcp, "arm/tcp", lambda t: t.segment == "deploy" and t.t_s > 2.0)
        await control.request({"cmd": "fault", "device": "microservo", "set": {"silent": True}})

    cfg = compact_config(tmp_path, retract_retry_s=2.0)
    # systemd's side of sd_notify: the STATUS= lines the daemon sends.
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    notify.settimeout(0.2)
    statuses: list[str] = []
    listening = threading.Event()
    listening.set()

    def listen() -> None:
        while listening.is_set():
            with contextlib.suppress(TimeoutError):
                text = notify.recv(4096).decode()
                statuses.extend(ln for ln in text.splitlines() if ln.startswith("STATUS="))

    listener = threading.Thread(target=listen, name="notify-listener")
    listener.start()
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify.sock"))
    try:
        async with hil_process(SCENARIO, tmp_path) as (ports, control):
            t0 = time.monotonic()
            run = await run_mission(cfg, ports, control, tmp_path, script)
            took = time.monotonic() - t0
            world = (await control.request({"cmd": "state"}))["world"]
            q, _ = await _arm(control)
    finally:
        listening.clear()
        listener.join()
        notify.close()
    m = run.mission
    with capsys.disabled():
        print(f"arm out: {m['reason']} (run {took:.1f} s)")
    assert run.result.exit_code == 1
    assert m["arm_out"] and m["reason"].startswith("arm out")
    assert "tries in 2 s" in m["reason"]
    assert world["contact"] == "array" and not at_rest(ArmControl(), q)
    kinds = [(p["kind"], p["state"]) for p in run.messages("mission/phase")]
    assert ("takeoff", "started") not in kinds[kinds.index(("inspect", "started")) :]
    disarms = [c for c in run.messages("autopilot/command") if c["command"] == "disarm"]
    assert disarms and disarms[-1]["result"] == "SUCCESS"  # landed and disarmed
    assert _said(capsys, "arm out: the arm is not at rest")  # the console's line
    assert any(line.startswith("STATUS=ABORTED") and "arm out" in line for line in statuses), (
        statuses[-5:]
    )
    failed = [f for f in run.messages("mission/fault") if f["kind"] == "command_failed"]
    assert failed and failed[-1]["safe_state"] == "ABORTED"
    assert "still no answer after" in failed[-1]["detail"]
    assert run.complete()


async def _run_and_stop(
    cfg: PipebotConfig,
    ports: dict[str, str],
    control: HilControl,
    tmp_path: Path,
    when: Any,
) -> tuple[MissionRun, float]:
    """Run the daemon until ``when(daemon, feed)`` returns, then stop it as SIGTERM does
    (the signal handler cancels the main task); the time the stop took."""
    daemon, feed = dry_run_daemon(cfg, ports, tmp_path)
    async with asyncio.timeout(150):
        run = asyncio.create_task(daemon.run(), name="daemon")
        try:
            await when(daemon, feed)
            t0 = time.monotonic()
            run.cancel()
            result = await run
            took = time.monotonic() - t0
        finally:
            feed.close()
            if not run.done():
                run.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await run
    return MissionRun(result, daemon), took


async def _between_the_pipes(daemon: Daemon, feed: Subscription) -> None:
    """Late in the deploy: rotated down through the gap, unfolding under the pipes."""
    with daemon.bus.subscribe("arm/tcp", maxsize=1000) as tcp:
        await wait_topic(tcp, "arm/tcp", lambda t: t.segment == "deploy" and t.t_s > 7.0)


async def test_sigterm_during_an_inspection_retracts_first(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        run, took = await _run_and_stop(
            compact_config(tmp_path), ports, control, tmp_path, _between_the_pipes
        )
        q, held = await _arm(control)
    with capsys.disabled():
        print(f"SIGTERM between the pipes: retracted and stopped in {took:.2f} s")
    assert at_rest(ArmControl(), q) and held == []
    assert took < 20.0  # stop_retract_s, well inside the unit's TimeoutStopSec = 30 s
    assert _said(capsys, "stopping: the arm is at rest")
    assert [t for t in run.messages("arm/tcp") if t["segment"] == "retrieve"]
    stopped = [s for s in run.messages("daemon/status") if s["state"] == "stopped"]
    assert len(stopped) == 1


async def test_a_restart_with_the_arm_between_the_pipes_goes_back_through_the_gap(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        # A stop that could not retract (its budget spent at once): the arm stays out.
        first = tmp_path / "first"
        first.mkdir()
        _, _ = await _run_and_stop(
            compact_config(first, stop_retract_s=0.001), ports, control, first, _between_the_pipes
        )
        q_left, _ = await _arm(control)
        assert not at_rest(ArmControl(), q_left)
        capsys.readouterr()  # the first run's console is not the restart's

        async def ready(daemon: Daemon, feed: Subscription) -> None:
            with daemon.bus.subscribe("daemon/status", maxsize=100) as st:
                await wait_topic(st, "daemon/status", lambda s: s.state == "ready")

        second = tmp_path / "second"
        second.mkdir()
        run, _ = await _run_and_stop(
            compact_config(second, autostart=False), ports, control, second, ready
        )
        q, held = await _arm(control)
    with capsys.disabled():
        print(f"left at {q_left}; after the restart at rest: {at_rest(ArmControl(), q)}")
    assert at_rest(ArmControl(), q) and held == []  # no link met a pipe on the way
    assert _said(capsys, "back along its deploy path")
    tcp = [t for t in run.messages("arm/tcp") if t["segment"] == "rest"]
    assert tcp and max(t["error_m"] for t in tcp) < ArmControl().collision_threshold_m
