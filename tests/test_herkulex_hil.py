"""``pipebot-hil`` serves both arm buses: ports in its ports JSON, joints in its world."""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import sys
from pathlib import Path

import pytest

from drivers.herkulex.client import HerkulexBus
from drivers.herkulex.codec import Ram
from drivers.microservo.client import MicroServoBus
from pipebotd.hil.launcher import HilControl
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # the pipebot-hil process

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "config" / "scenarios" / "paper-two-arrays.toml"


def read_ports(path: Path) -> dict[str, str]:
    ports: dict[str, str] = json.loads(path.read_text())
    for name in ("herkulex", "microservo"):
        assert Path(ports[name]).is_symlink(), name
    return ports


async def test_hil_process_serves_both_arm_buses(hil_dir: Path, tmp_path: Path) -> None:
    ports_json = tmp_path / "ports.json"
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "pipebotd.hil.launcher",
        "--scenario",
        str(SCENARIO),
        "--ports-json",
        str(ports_json),
        "--dir",
        str(hil_dir),
        "--seed",
        "3",
        cwd=str(ROOT),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None
        async with asyncio.timeout(60.0):
            ready = json.loads(await proc.stdout.readline())
        assert ready["event"] == "hil_ready"
        ports = read_ports(ports_json)
        assert ports == ready["ports"]
        control = HilControl(ports["control"])
        herk = HerkulexBus(
            ports["herkulex"],
            joints={"shoulder_pitch": 1, "shoulder_yaw": 2, "elbow": 3},
            request_timeout_s=1.0,  # generous: the HIL process shares a loaded machine
        )
        micro = MicroServoBus(
            ports["microservo"],
            joints={"wrist_roll": 1, "wrist_pitch": 2, "linear_guide": 3},
            request_timeout_s=1.0,  # generous: the HIL process shares a loaded machine
        )
        tasks = [asyncio.create_task(herk.run()), asyncio.create_task(micro.run())]
        try:
            await herk.wait_connected(3.0)
            await micro.wait_connected(3.0)
            await herk.torque(herk.joints.values(), "on")
            await micro.torque(micro.joints.values(), "on")
            await herk.move_joints({"shoulder_pitch": 0.2, "elbow": 0.3}, 0.2)
            await micro.move_joints({"linear_guide": 0.05, "wrist_roll": -0.2}, 0.3)
            goals = {"shoulder_pitch": 0.2, "elbow": 0.3, "linear_guide": 0.05, "wrist_roll": -0.2}

            async def arrived() -> dict[str, dict[str, float]] | None:
                joints = (await control.request({"cmd": "state"}))["world"]["joints"]
                # (the guide is checked to 1 mm below: wait for that, not for 1 cm)
                tol = {"linear_guide": 0.001}
                done = all(
                    abs(joints[j]["position"] - q) < tol.get(j, 0.01) for j, q in goals.items()
                )
                return joints if done else None

            joints = await wait_until(arrived, 10.0, interval_s=0.05, message="the goals reached")
            assert joints["shoulder_pitch"]["position"] == pytest.approx(0.2, abs=0.01)
            assert joints["elbow"]["position"] == pytest.approx(0.3, abs=0.01)
            assert joints["linear_guide"]["position"] == pytest.approx(0.05, abs=0.001)
            assert joints["wrist_roll"]["position"] == pytest.approx(-0.2, abs=0.01)
            # a collision with a pipe, through the control socket
            await herk.write_ram(3, Ram.OVERLOAD_DETECTION_PERIOD, bytes((10,)))
            await control.request({"cmd": "block_joint", "joint": "elbow", "blocked": True})
            await herk.move_joints({"elbow": 1.0}, 0.1)

            async def overloaded() -> bool:
                status = await herk.read_status(3)
                return status.overloaded and not status.motor_on

            await wait_until(overloaded, 10.0, interval_s=0.05, message="the elbow overloads")
            # faults through the control socket reach the emulator
            await control.request(
                {"cmd": "fault", "device": "microservo", "set": {"garbage_next": 2}}
            )
            assert (await micro.read_state(1)).torque_on
            assert (await micro.read_state(2)).torque_on
            # the inspection probe shares the micro-servo chain (address 4, v1.1)
            first = await micro.read_probe()
            await asyncio.sleep(0.05)  # the test's timing: 50 ms of 200 Hz sampling
            probe = await micro.read_probe()
            assert not probe.contact and probe.reading == 0.0  # parked at home, in free air
            assert probe.counter > first.counter
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        async with asyncio.timeout(10):
            rc = await proc.wait()
        assert proc.stderr is not None
        err = (await proc.stderr.read()).decode()
        assert rc == 0, err
