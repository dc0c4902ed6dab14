"""A recording that cannot start stops the run before it flies; one that fails mid-run does not
stop the mission, and the run says so (console, summary, exit status 3)."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.test_recorder import small_tmpfs

pytestmark = pytest.mark.hil  # whole dry-runs

COMPACT = ROOT / "config" / "scenarios" / "compact-one-array.toml"


def compact_dry_run_config(tmp_path: Path, recorder: str = "") -> Path:
    text = (ROOT / "config" / "dry-run.toml").read_text()
    text = text.replace(
        'scenario = "config/scenarios/paper-two-arrays.toml"', f'scenario = "{COMPACT}"'
    ).replace('directory = "recordings"', f'directory = "recordings"\n{recorder}')
    path = tmp_path / "dry-run.toml"
    path.write_text(text)
    return path


def dry_run(
    config: Path, record_dir: Path, summary: Path, notify_socket: Path | None = None
) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    if notify_socket is not None:
        env["NOTIFY_SOCKET"] = str(notify_socket)
    return subprocess.run(
        [
            *(sys.executable, "-m", "pipebotd.cli", "--dry-run", "--config", str(config)),
            *("--record-dir", str(record_dir), "--summary-json", str(summary)),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )


def test_no_mission_on_a_disk_below_the_guard(tmp_path: Path) -> None:
    with small_tmpfs(tmp_path / "small", "3m") as disk:
        proc = dry_run(compact_dry_run_config(tmp_path), disk, tmp_path / "s.json")
    assert proc.returncode == 2
    line = proc.stderr.strip()
    assert line == (
        f"pipebotd: cannot record into {disk}: 3.0 MiB free, below "
        "recorder.min_free_bytes (200.0 MiB)"
    ), proc.stderr
    assert "plan for" not in proc.stdout  # nothing was planned, connected or flown


def test_a_disk_full_mid_mission_ends_the_recording_not_the_mission(tmp_path: Path) -> None:
    cfg = compact_dry_run_config(tmp_path, "min_free_bytes = 0\nchunk_size_bytes = 65536")
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    notify.setblocking(False)
    with notify, small_tmpfs(tmp_path / "small", "1m") as disk:
        proc = dry_run(cfg, disk, tmp_path / "s.json", tmp_path / "notify.sock")
        said: list[str] = []
        with contextlib.suppress(BlockingIOError):
            while True:
                said.append(notify.recv(65536).decode())
    statuses = [line for d in said for line in d.splitlines() if line.startswith("STATUS=")]
    assert any("RECORDING STOPPED (write failed: No space left" in s for s in statuses), statuses
    assert "mission SUCCESS" in proc.stdout, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert "RECORDING STOPPED: write failed: No space left on device" in proc.stderr
    assert "Traceback" not in proc.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert "No space left on device" in summary["recording_incomplete"]
    assert summary["recorder_dropped"] > 0
    assert summary["exit_code"] == 3
