"""A whole mission in-process against ``pipebot-hil`` in its own process.

The HIL runs as a real child process (its ptys, its UDP autopilot, its control
socket); the daemon runs in the test's event loop with the real drivers, the real
mavsdk, the real recorder. Tests script faults through the HIL's control socket
when the mission reaches a phase, and read the recording back with mcap's reader.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import sys
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from pipebotd.app import Daemon, RunOptions, RunResult
from pipebotd.bus import Subscription
from pipebotd.config import load_config, load_scenario
from pipebotd.config.models import PipebotConfig
from pipebotd.hil.launcher import HilControl
from tests.conftest import ROOT, free_udp_port
from tests.waiting import wait_until

COMPACT_CONFIG = ROOT / "tests" / "data" / "mission-compact.toml"


@contextlib.asynccontextmanager
async def hil_process(
    scenario: Path, workdir: Path, gcs_port: int | None = None
) -> AsyncIterator[tuple[dict[str, str], HilControl]]:
    ports_json = workdir / "ports.json"
    gcs = [] if gcs_port is None else ["--gcs-port", str(gcs_port)]
    with open(workdir / "hil.log", "wb") as log:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "pipebotd.hil.launcher",
            "--scenario",
            str(scenario),
            "--ports-json",
            str(ports_json),
            "--dir",
            str(workdir / "dev"),
            "--mavlink-port",
            str(free_udp_port()),
            *gcs,
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=log,
        )
    try:
        await wait_until(
            lambda: ports_json.exists() or proc.returncode is not None,
            60.0,
            message=f"pipebot-hil writes {ports_json}",
        )
        if proc.returncode is not None:
            raise RuntimeError((workdir / "hil.log").read_text()[-2000:])
        ports: dict[str, str] = json.loads(ports_json.read_text())
        yield ports, HilControl(ports["control"])
    finally:
        if proc.returncode is None:
            proc.terminate()
            try:
                async with asyncio.timeout(10):
                    await proc.wait()
            except TimeoutError:
                proc.kill()
                await proc.wait()


def compact_config(tmp_path: Path, **mission: Any) -> PipebotConfig:
    cfg = load_config(COMPACT_CONFIG)
    return cfg.model_copy(
        update={
            "operator": cfg.operator.model_copy(update={"socket": tmp_path / "op.sock"}),
            "recorder": cfg.recorder.model_copy(update={"directory": tmp_path / "rec"}),
            "mission": cfg.mission.model_copy(update=mission),
        }
    )


@dataclass
class MissionRun:
    result: RunResult
    daemon: Daemon

    @property
    def recording(self) -> Path:
        files = self.result.summary["recording"]
        assert len(files) == 1, files
        return Path(files[0])

    @property
    def mission(self) -> dict[str, Any]:
        m: dict[str, Any] = self.result.summary["mission"]
        return m

    def messages(self, topic: str) -> list[dict[str, Any]]:
        """Every message on ``topic`` in the recording, decoded (the recording is complete)."""
        return [m for _, m in self.timed(topic)]

    def timed(self, topic: str) -> list[tuple[float, dict[str, Any]]]:
        """(log time in s, message) for every message on ``topic``, in log-time order."""
        out: list[tuple[float, dict[str, Any]]] = []
        with open(self.recording, "rb") as f:
            reader = make_reader(f)
            assert reader.get_summary() is not None  # the file was closed properly
            for _, _, message in reader.iter_messages(topics=[topic], log_time_order=True):
                out.append((message.log_time * 1e-9, json.loads(message.data)))
        return out

    def complete(self) -> bool:
        """The recording was closed properly and holds the run's summary and its end."""
        summaries = self.messages("mission/summary")
        stopped = [s for s in self.messages("daemon/status") if s["state"] == "stopped"]
        return len(summaries) == 1 and len(stopped) == 1

    def fault_kinds(self) -> list[str]:
        return [f["kind"] for f in self.messages("mission/fault")]


Script = Callable[[Daemon, Subscription, HilControl], Awaitable[None]]


def dry_run_daemon(
    cfg: PipebotConfig, ports: dict[str, str], tmp_path: Path
) -> tuple[Daemon, Subscription]:
    """The daemon against the HIL's ports, recording under ``tmp_path/rec``, and a feed of its
    mission topics (subscribed before it runs, so nothing is missed)."""
    scenario_path = ROOT / cfg.mission.scenario
    daemon = Daemon(
        cfg,
        load_scenario(scenario_path),
        RunOptions(
            config_path=COMPACT_CONFIG, dry_run=True, hil_ports=ports, record_dir=tmp_path / "rec"
        ),
        scenario_path,
    )
    return daemon, daemon.bus.subscribe("mission/*", maxsize=10_000, name="test-script")


async def run_mission(
    cfg: PipebotConfig,
    ports: dict[str, str],
    control: HilControl,
    tmp_path: Path,
    script: Script | None = None,
    timeout_s: float = 150.0,
) -> MissionRun:
    """Fly the configured mission; ``script`` runs beside it with a feed of mission events."""
    daemon, feed = dry_run_daemon(cfg, ports, tmp_path)
    async with asyncio.timeout(timeout_s):
        run = asyncio.create_task(daemon.run(), name="daemon")
        helper = (
            asyncio.create_task(script(daemon, feed, control), name="script") if script else None
        )
        try:
            result = await run
        finally:
            if helper is not None:
                helper.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await helper
            feed.close()
    return MissionRun(result, daemon)


async def wait_phase(
    feed: Subscription, kind: str, state: str = "started", nth: int = 1
) -> dict[str, Any]:
    """The nth phase change of ``kind`` (takeoff, fly, land, roll, inspect) in ``state``."""
    seen = 0
    async for env in feed:
        if env.topic != "mission/phase":
            continue
        m = env.message
        if getattr(m, "kind", None) == kind and getattr(m, "state", None) == state:
            seen += 1
            if seen == nth:
                return dict(m.model_dump())
    raise AssertionError("feed closed")


async def wait_topic(
    feed: Subscription, topic: str, predicate: Callable[[Any], bool] = lambda m: True
) -> Any:
    async for env in feed:
        if env.topic == topic and predicate(env.message):
            return env.message
    raise AssertionError("feed closed")
