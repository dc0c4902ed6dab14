"""``pipebot-hil fault|unplug|world|switches``: faults injected into a running HIL from a shell."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import pytest

from pipebotd.hil.inject import parse_assignments
from pipebotd.hil.launcher import HilControl
from tests.conftest import ROOT
from tests.mission_rig import hil_process
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # pipebot-hil in its own process

SCENARIO = ROOT / "config" / "scenarios" / "compact-one-array.toml"


async def _cli(*args: str) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "pipebotd.hil.launcher",
        *args,
        cwd=ROOT,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    async with asyncio.timeout(60):
        out, err = await proc.communicate()
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


def test_assignments_are_json_or_strings() -> None:
    assert parse_assignments(["silent=true", "delay_s=0.25", "corrupt_next=3", "kind=rust"]) == {
        "silent": True,
        "delay_s": 0.25,
        "corrupt_next": 3,
        "kind": "rust",
    }


async def test_fault_for_seconds_is_set_then_restored(tmp_path: Path) -> None:
    async with hil_process(SCENARIO, tmp_path) as (ports, control):
        path = ports["control"]
        rc, out, _ = await _cli("switches", "--control", path)
        assert rc == 0
        lines = {line.split(":")[0] for line in out.splitlines()}
        assert {"herkulex", "microservo", "rolling-base", "total-station", "autopilot"} <= lines
        task = asyncio.create_task(
            _cli("fault", "--control", path, "herkulex", "silent=true", "--for", "1.5")
        )
        ctl = HilControl(path)

        async def silent() -> bool:
            return bool((await ctl.request({"cmd": "switches"}))["switches"]["herkulex"]["silent"])

        await wait_until(silent, 20.0, 0.05, message="the herkulex emulator goes silent")
        rc, out, _ = await task
        assert rc == 0, out
        assert "herkulex: silent=true" in out and "back to silent=false after 1.5 s" in out
        now = (await control.request({"cmd": "switches"}))["switches"]
        assert now["herkulex"]["silent"] is False


async def test_a_refused_fault_is_one_line_and_exit_2(tmp_path: Path) -> None:
    async with hil_process(SCENARIO, tmp_path) as (ports, _):
        path = ports["control"]
        rc, _, err = await _cli("fault", "--control", path, "herkulex", "no_such_switch=1")
        assert rc == 2 and err.count("\n") == 1 and "unknown fault switch" in err, err
        rc, _, err = await _cli("fault", "--control", path, "flux-capacitor", "silent=true")
        assert rc == 2 and "no device 'flux-capacitor'" in err, err
        rc, _, err = await _cli("switches", "--control", str(tmp_path / "nothing.sock"))
        assert rc == 2 and err.startswith("pipebot-hil switches:"), err
