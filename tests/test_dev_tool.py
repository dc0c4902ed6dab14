"""pipebot-dev against the emulators on real ptys (and PX4's over UDP), in the test's loop."""

from __future__ import annotations

import asyncio
import fcntl
import os
import subprocess
import sys
from collections.abc import AsyncIterator, Sequence
from pathlib import Path

import numpy as np
import pytest

from drivers.autopilot.emulator import Guidance, Px4Emulator
from drivers.herkulex.codec import FACTORY_ID, Ram, StatusError
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim
from drivers.leica.emulator import StationModel, TotalStationEmulator
from drivers.microservo.emulator import MicroServoEmulator, MicroServoSim, ProbeSim
from drivers.rolling_base.codec import BaseState
from drivers.rolling_base.emulator import RollingBaseEmulator
from pipebotd.config.scenario import Scenario
from pipebotd.dev import cli
from pipebotd.hil.multirotor import Hexarotor
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World
from pipebotd.operator.protocol import BaseTeleop, OperatorStatus
from pipebotd.operator.server import OperatorServer
from pipebotd.preflight import Check

pytestmark = pytest.mark.hil  # emulators on ptys and UDP


class Out:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def __call__(self, line: str) -> None:
        self.lines.append(line)

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


async def dev(tmp_path: Path, *argv: str) -> tuple[int, Out]:
    out = Out()
    code = await cli.run(["--socket", str(tmp_path / "no-daemon.sock"), *argv], out)
    return code, out


@pytest.fixture
async def chain(hil_dir: Path) -> AsyncIterator[tuple[HerkulexEmulator, PtyPort]]:
    """Servo 1, a new servo at the factory ID 0xFD, and servo 3 left at 57600 baud."""
    emu = HerkulexEmulator(
        [
            ServoSim(1, "shoulder_pitch"),
            ServoSim(FACTORY_ID, "shoulder_yaw"),
            ServoSim(3, "elbow", baud=57600),
        ]
    )
    port = PtyPort("herkulex", emu, hil_dir, 115200)
    port.open()
    try:
        yield emu, port
    finally:
        port.close()


async def test_herkulex_scan_finds_the_factory_id_and_misses_the_wrong_baud(
    tmp_path: Path, chain: tuple[HerkulexEmulator, PtyPort]
) -> None:
    emu, port = chain
    code, out = await dev(tmp_path, "--port", port.path, "herkulex", "scan", "--expect", "1,3")
    assert code == cli.EXIT_DEVICE, out.text
    assert out.lines[0] == "2 servo(s) answered at 115200 baud"
    rows = {line.split()[0]: line for line in out.lines[2:4]}
    assert set(rows) == {"1", "253"}
    assert "DRS-0101" in rows["253"] and "factory ID" in rows["253"]
    assert " 64/222raw" in rows["1"] and "ok" in rows["1"]
    assert out.lines[-1].startswith("missing: 3 (not answering at 115200 baud")

    emu.chain[0].ram[Ram.ACK_POLICY] = 0  # servo 1 answers STAT only now
    code, out = await dev(tmp_path, "--port", port.path, "herkulex", "scan", "--expect", "1")
    assert code == cli.EXIT_OK, out.text
    assert out.lines[2].split()[:4] == ["1", "answers", "STAT", "only"], out.text

    code, out = await dev(tmp_path, "--port", port.path, "--baud", "57600", "herkulex", "scan")
    assert code == cli.EXIT_OK, out.text
    assert out.lines[0] == "1 servo(s) answered at 57600 baud"
    assert out.lines[2].split()[0] == "3" and "57600" in out.lines[2]


async def test_herkulex_set_id_reboot_jog_and_clear_errors(
    tmp_path: Path, chain: tuple[HerkulexEmulator, PtyPort]
) -> None:
    emu, port = chain
    code, out = await dev(tmp_path, "--port", port.path, "herkulex", "set-id", "0xFD", "2")
    assert code == cli.EXIT_OK, out.text
    assert out.lines == ["servo 253 is now ID 2 (EEP written, rebooted, answers to 2)"]
    assert [s.pid for s in emu.chain] == [1, 2, 3]

    code, _ = await dev(tmp_path, "--port", port.path, "herkulex", "set-id", "2", "1")
    assert code == cli.EXIT_DEVICE  # ID 1 is taken: nothing changes
    assert [s.pid for s in emu.chain] == [1, 2, 3]

    servo = emu.chain[1]
    servo.raise_error(StatusError.OVERLOAD)
    code, out = await dev(tmp_path, "--port", port.path, "herkulex", "jog", "2", "600")
    assert code == cli.EXIT_DEVICE and servo.goal != 600  # refused while the error is latched
    code, out = await dev(tmp_path, "--port", port.path, "herkulex", "clear-errors", "2")
    assert code == cli.EXIT_OK and "were OVERLOAD" in out.text, out.text
    assert servo.status_error == 0
    code, out = await dev(tmp_path, "--port", port.path, "herkulex", "jog", "2", "600")
    assert code == cli.EXIT_OK, out.text
    assert servo.goal == 600 and servo.torque == 0x60
    code, out = await dev(tmp_path, "--port", port.path, "herkulex", "reboot", "2")
    assert code == cli.EXIT_OK, out.text
    assert servo.torque == 0x00  # a reboot frees the torque


async def test_microservo_scan_and_set_address(tmp_path: Path, hil_dir: Path) -> None:
    emu = MicroServoEmulator(
        [MicroServoSim(1, "wrist_roll"), MicroServoSim(0xF0, "wrist_pitch")],
        probe=ProbeSim(4),
    )
    port = PtyPort("microservo", emu, hil_dir, 115200)
    port.open()
    try:
        code, out = await dev(
            tmp_path, "--port", port.path, "microservo", "scan", "--expect", "1,2,4"
        )
        assert code == cli.EXIT_DEVICE, out.text
        assert out.lines[0] == "3 board(s) answered"
        assert "factory address" in out.lines[-2] and out.lines[-1].startswith("missing: 2")
        code, out = await dev(
            tmp_path, "--port", port.path, "microservo", "set-address", "0xF0", "2"
        )
        assert code == cli.EXIT_OK, out.text
        code, out = await dev(
            tmp_path, "--port", port.path, "microservo", "scan", "--expect", "1,2,4"
        )
        assert code == cli.EXIT_OK, out.text
        assert [line.split()[0] for line in out.lines[2:]] == ["1", "2", "4"]
        assert "probe" in out.lines[4]
    finally:
        port.close()


async def test_base_ping_estop_and_telemetry(
    tmp_path: Path, hil_dir: Path, paper_scenario: Scenario
) -> None:
    emu = RollingBaseEmulator(World(paper_scenario), step_physics=True)
    port = PtyPort("rolling-base", emu, hil_dir, 115200)
    port.open()
    task = asyncio.create_task(emu.run())
    try:
        code, out = await dev(tmp_path, "--port", port.path, "base", "ping")
        assert code == cli.EXIT_OK, out.text
        assert out.lines[0].startswith(f"rolling base on {port.path}: protocol 1.")
        assert out.lines[1].startswith("ESTOP: clear")
        code, out = await dev(tmp_path, "--port", port.path, "base", "telemetry", "--for", "0.5")
        assert code == cli.EXIT_OK, out.text
        assert "supply 12.30 V" in out.lines[0]
        assert out.lines[-1].startswith(f"{len(out.lines) - 1} frames in 0.5 s")
        emu.state = BaseState.ESTOP
        code, out = await dev(tmp_path, "--port", port.path, "base", "estop")
        assert code == cli.EXIT_OK and out.lines[-1].startswith("ESTOP: LATCHED"), out.text
        emu.faults.silent = True
        code, out = await dev(tmp_path, "--port", port.path, "--timeout", "0.05", "base", "ping")
        assert code == cli.EXIT_DEVICE
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        port.close()


async def test_station_info(tmp_path: Path, hil_dir: Path, paper_scenario: Scenario) -> None:
    world = World(paper_scenario)
    world.vehicle.position_e = np.array(paper_scenario.home_e, dtype=float)
    s = paper_scenario.total_station_e
    emu = TotalStationEmulator(world, model=StationModel(station_e=(s[0], s[1], s[2])))
    port = PtyPort("total-station", emu, hil_dir, 115200)
    port.open()
    task = asyncio.create_task(emu.run())
    try:
        code, out = await dev(tmp_path, "--port", port.path, "station", "info")
        assert code == cli.EXIT_OK, out.text
        rows = {line.split()[0]: line for line in out.lines}
        assert emu.model.instrument_name in rows["instrument"]
        assert str(emu.model.serial_number) in rows["serial"]
        assert "87 %" in rows["battery"]
        assert "MINI360, constant +30.0 mm" in rows["prism"]
        assert "(good, " in rows["coordinate"]
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        port.close()


async def test_autopilot_info(tmp_path: Path, paper_scenario: Scenario, udp_port: int) -> None:
    world = World(paper_scenario)
    guidance = Guidance()
    airframe = Hexarotor(world, guidance)
    world.add(airframe)
    px4 = Px4Emulator(
        ("127.0.0.1", udp_port), airframe, guidance, heartbeat_hz=5.0, params={"NAV_DLL_ACT": 0.0}
    )
    del px4.params["NAV_RCL_ACT"]  # a PX4 without that parameter (the model never reads it)
    task = asyncio.create_task(px4.run())
    try:
        code, out = await dev(
            tmp_path,
            "--port",
            f"udpin://127.0.0.1:{udp_port}",
            "--timeout",
            "0.2",
            "autopilot",
            "info",
        )
        assert code == cli.EXIT_OK, out.text
        assert out.lines[0].startswith("autopilot   PX4 v1.15.0 official")
        rows = {line.split()[0]: line for line in out.lines[3:]}
        assert rows["COM_OF_LOSS_T"].split()[1] == "1" and "pass" in rows["COM_OF_LOSS_T"]
        assert rows["EKF2_EV_CTRL"].split()[1:5] == ["3", "bits", "0x3", "set"]
        assert "pass" in rows["EKF2_EV_CTRL"]
        assert rows["NAV_DLL_ACT"].split()[1] == "0" and "FAIL" in rows["NAV_DLL_ACT"]
        assert "not reported" in rows["NAV_RCL_ACT"] and "FAIL" in rows["NAV_RCL_ACT"]
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


class _Busy:
    """The operator handler of a daemon flying a mission."""

    async def status(self) -> OperatorStatus:
        return OperatorStatus(mode="RUNNING", phase_index=2, phase_count=14)

    async def start(self, overrides: Sequence[str] = ()) -> str:
        return ""

    async def preflight(self) -> list[Check]:
        return []

    async def pause(self) -> str:
        return ""

    async def resume(self) -> str:
        return ""

    async def abort(self) -> str:
        return ""

    async def return_home(self) -> str:
        return ""

    async def base_teleop(self, teleop: BaseTeleop) -> str:
        return ""


async def test_refuses_while_a_mission_runs_or_the_port_is_busy(
    tmp_path: Path, chain: tuple[HerkulexEmulator, PtyPort], capsys: pytest.CaptureFixture[str]
) -> None:
    emu, port = chain
    sock = Path("/tmp") / f"pbdev-{os.getpid()}.sock"
    async with OperatorServer(sock, _Busy(), lambda t, m: None, group=None):
        out = Out()
        code = await cli.run(["--socket", str(sock), "--port", port.path, "herkulex", "scan"], out)
    assert code == cli.EXIT_REFUSED
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pipebotd is in RUNNING (a mission runs)" in err[0]
    assert emu.requests_seen == 0

    fd = os.open(os.path.realpath(port.path), os.O_RDWR | os.O_NOCTTY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        code, _ = await dev(tmp_path, "--port", port.path, "herkulex", "reboot", "1")
    finally:
        os.close(fd)
    assert code == cli.EXIT_REFUSED
    assert "busy: another program holds its lock" in capsys.readouterr().err

    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"import sys; f = open({os.path.realpath(port.path)!r}, 'rb'); "
            "print('open', flush=True); sys.stdin.read()",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == b"open\n"
        code, _ = await dev(tmp_path, "--port", port.path, "herkulex", "reboot", "1")
        assert code == cli.EXIT_REFUSED
        assert f"open by pid {holder.pid}" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()
    assert emu.requests_seen == 0


async def test_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _ = await dev(tmp_path, "--port", str(tmp_path / "nothing"), "herkulex", "scan")
    assert code == cli.EXIT_DEVICE
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"pipebot-dev: {tmp_path / 'nothing'}: no such port (is the adapter plugged in?)"
    ]
    code, _ = await dev(tmp_path, "--config", "config/dry-run.toml", "base", "ping")
    assert code == cli.EXIT_DEVICE
    assert "the dry-run's emulator): pass --port" in capsys.readouterr().err


def test_the_command_line_entry_point() -> None:
    usage = subprocess.run(
        [sys.executable, "-m", "pipebotd.dev.cli", "herkulex"], capture_output=True, text=True
    )
    assert usage.returncode == cli.EXIT_USAGE and "required: COMMAND" in usage.stderr
    missing = subprocess.run(
        [sys.executable, "-m", "pipebotd.dev.cli", "--config", "/nonexistent.toml", "base", "ping"],
        capture_output=True,
        text=True,
    )
    assert missing.returncode == cli.EXIT_DEVICE
    assert missing.stderr.count("\n") == 1 and missing.stderr.startswith("pipebot-dev: ")
