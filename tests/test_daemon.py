"""The daemon process: dry-run starts pipebot-hil, SIGTERM stops cleanly, the file is whole."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from pipebotd.config.models import RobotGeometry
from pipebotd.hil.launcher import HilControl
from tests.waiting import wait_until, wait_until_sync

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.hil


def _read_topics(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for ch in summary.channels.values():
            assert ch.schema_id in summary.schemas
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def test_sigterm_stops_the_daemon_cleanly(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pipebotd.cli",
            "--dry-run",
            "--record-dir",
            str(tmp_path),
            "--duration",
            "600",
            "--summary-json",
            str(tmp_path / "summary.json"),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # The operator socket opens once the mission job runs (the loop-lag monitor runs by then).
    wait_until_sync(
        lambda: (tmp_path / "operator.sock").exists() or proc.poll() is not None,
        timeout_s=60,
        message="the daemon's operator socket",
    )
    assert proc.poll() is None, proc.communicate()[1][-2000:]
    time.sleep(2.0)  # the test's timing: run 2 s, so the once-a-second daemon/loop_lag is sent
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "pipebotd run summary" in out
    path = Path(summary["recording"][0])
    topics = _read_topics(path)
    assert topics["site/scene"] == 1 and topics["tf"] >= 1
    assert topics["daemon/loop_lag"] >= 1 and topics["log"] >= 2
    assert summary["recorder_dropped"] == 0


async def test_hil_process_serves_ports_and_control(tmp_path: Path) -> None:
    ports_json = tmp_path / "ports.json"
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "pipebotd.hil.launcher",
        "--scenario",
        str(ROOT / "config/scenarios/paper-two-arrays.toml"),
        "--ports-json",
        str(ports_json),
        "--dir",
        str(tmp_path / "dev"),
        cwd=ROOT,
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.DEVNULL,
    )
    try:
        await wait_until(ports_json.exists, timeout_s=30, message=f"{ports_json} written")
        ports = json.loads(ports_json.read_text())
        ctl = HilControl(ports["control"])
        assert (await ctl.request({"cmd": "ping"}))["ok"]
        state = await ctl.request({"cmd": "state"})
        assert state["world"]["contact"] == "ground"
        # Home at (2, 2, 0) on the ground: the body rests on the rollers above it.
        robot = RobotGeometry()
        home = [2.0, 2.0, robot.base_height_m + robot.roller_diameter_m / 2]
        assert state["world"]["position_e"] == pytest.approx(home)
        serial = {n: p for n, p in ports.items() if n != "control" and not p.startswith("udp")}
        assert all(Path(p).is_char_device() for p in serial.values()), serial
        with pytest.raises(RuntimeError, match="unknown command"):
            await ctl.request({"cmd": "nonsense"})
    finally:
        proc.send_signal(signal.SIGTERM)
        async with asyncio.timeout(10):
            rc = await proc.wait()
    assert rc == 0


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with open(task / "children") as f:
            out += [int(c) for c in f.read().split()]
    return out


def _alive(pid: int) -> bool:
    """Running (a zombie or a reaped process is not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_sigkill_of_a_dry_run_takes_the_hil_and_its_directory_along(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipebotd.cli", "--dry-run", "--record-dir", str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 30
        hil: list[int] = []
        workdir: Path | None = None
        while time.monotonic() < deadline and workdir is None:
            time.sleep(0.1)
            hil = _children(proc.pid)
            for child in hil:
                argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
                ports_json = Path(argv[argv.index(b"--ports-json") + 1].decode())
                if ports_json.exists():
                    workdir = ports_json.parent
        assert workdir is not None and len(hil) == 1, "the dry-run did not start its HIL"
    finally:
        proc.kill()
        proc.wait(timeout=10)
    t0 = time.monotonic()
    while (_alive(hil[0]) or workdir.exists()) and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    took = time.monotonic() - t0
    if _alive(hil[0]):
        os.kill(hil[0], signal.SIGTERM)
        pytest.fail("pipebot-hil outlived its SIGKILLed parent")
    assert not workdir.exists(), f"{workdir} left behind"
    print(f"HIL gone and {workdir.name} removed {took:.2f} s after the SIGKILL")


def test_ctrl_c_in_flight_with_the_emulators_dying_too_exits_within_5_s(tmp_path: Path) -> None:
    """Ctrl-C reaches the dry-run and its HIL at the same instant (one process group): the
    daemon's PX4 hold meets a dead link, and the process still exits at once."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "pipebotd.cli", "--dry-run", "--record-dir", str(tmp_path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 90
        seen: list[str] = []
        for line in proc.stdout:
            seen.append(line)
            if ("phase 2/" in line and "waiting for" in line) or time.monotonic() > deadline:
                break  # flying offboard to the first array
        assert "phase 2/" in seen[-1], "".join(seen[-10:])
        time.sleep(1.0)  # well into the offboard flight
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        try:
            rest, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            pytest.fail("the dry-run did not exit within 30 s of Ctrl-C")
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    print(f"exit {proc.returncode} {took:.2f} s after Ctrl-C")
    assert took < 5.0, err[-3000:]
    assert "Exception in callback" not in err, err[-3000:]
    after_stop = rest.split("stopped", 1)[-1] if "stopped" in rest else ""
    assert "phase_timeout" not in after_stop and "PILOT" not in after_stop, rest
