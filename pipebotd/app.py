"""The daemon: one asyncio loop, one TaskGroup, a clean shutdown that leaves a valid recording.

``Daemon.run`` loads nothing itself: the CLI hands it a validated config. In a
dry-run it first starts ``pipebot-hil`` as a child process and resolves every
``hil:<device>`` port against the map the child writes.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hashlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from pipebotd import __version__
from pipebotd.bus import Bus, Message
from pipebotd.config import ConfigError, PipebotConfig, Scenario, load_scenario
from pipebotd.config.models import SerialPort
from pipebotd.log import TEE, get_logger
from pipebotd.recorder import Recorder
from pipebotd.scene import site_frames, site_scene

log = get_logger("pipebotd.app")

SERIAL_SECTIONS = ("herkulex", "microservo", "rolling_base", "total_station")


class LoopLag(Message):
    """Lateness of a 50 Hz tick on the event loop (ms): p50 and max over the last second,
    p99 over the last 10 s (a second holds only 50 ticks)."""

    p50_ms: float
    p99_ms: float
    max_ms: float
    samples: int


class DaemonStatus(Message):
    state: str
    detail: str = ""
    version: str = __version__


@dataclass
class RunOptions:
    config_path: Path
    dry_run: bool = False
    record_dir: Path | None = None
    duration_s: float | None = None
    """Give up after this long (tests): the run ends with exit status 1."""
    hil_ports: dict[str, str] | None = None
    """Use an already running HIL (tests) instead of starting one."""


@dataclass
class RunResult:
    exit_code: int
    recording: Path | None
    summary: dict[str, Any] = field(default_factory=dict)


def serial_port_problems(config: PipebotConfig, config_path: Path) -> list[str]:
    """Serial ports given as device paths must exist when the daemon starts."""
    problems = []
    for section in SERIAL_SECTIONS:
        port: SerialPort = getattr(config, section).port
        url = port.url
        if "://" in url or url.startswith("hil:"):
            continue
        if not os.path.exists(url):
            problems.append(
                f"{config_path}: {section}.port.url: serial port {url} does not exist "
                "(is the adapter plugged in? see systemd/99-pipebot.rules)"
            )
    return problems


class HilChild:
    """``pipebot-hil`` as a child process of a dry-run."""

    def __init__(self, scenario_path: Path, workdir: Path) -> None:
        self.scenario_path = scenario_path
        self.workdir = workdir
        self.ports_json = workdir / "ports.json"
        self.proc: asyncio.subprocess.Process | None = None
        self._log: IO[bytes] | None = None

    async def start(self, timeout_s: float = 30.0) -> dict[str, str]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            mav_port = s.getsockname()[1]
        cmd = [
            sys.executable,
            "-m",
            "pipebotd.hil.launcher",
            "--scenario",
            str(self.scenario_path),
            "--ports-json",
            str(self.ports_json),
            "--dir",
            str(self.workdir / "dev"),
            "--mavlink-port",
            str(mav_port),
            # The child dies with us, even if we are SIGKILLed, and takes its directory
            # (ports, control socket, log) with it.
            "--parent-pid",
            str(os.getpid()),
            "--remove-dir",
            str(self.workdir),
        ]
        # Kept open: the child removes the file with its directory when it exits, and its
        # last words are still readable through this descriptor.
        self._log = open(self.workdir / "hil.log", "w+b")  # noqa: ASYNC230, SIM115 - a local log
        self.proc = await asyncio.create_subprocess_exec(
            *cmd, stdout=subprocess.DEVNULL, stderr=self._log
        )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.returncode is not None:
                self._log.seek(0)
                err = self._log.read().decode(errors="replace")[-2000:]
                raise RuntimeError(f"pipebot-hil exited with {self.proc.returncode}: {err}")
            if self.ports_json.exists():
                ports: dict[str, str] = json.loads(self.ports_json.read_text())
                return ports
            await asyncio.sleep(0.05)
        raise TimeoutError(f"pipebot-hil did not write {self.ports_json} in {timeout_s} s")

    async def stop(self, timeout_s: float = 5.0) -> None:
        try:
            if self.proc is None or self.proc.returncode is not None:
                return
            self.proc.terminate()
            try:
                async with asyncio.timeout(timeout_s):
                    await self.proc.wait()
            except TimeoutError:
                self.proc.kill()
                await self.proc.wait()
        finally:
            if self._log is not None:
                self._log.close()


def resolve_hil_ports(
    config: PipebotConfig, ports: dict[str, str]
) -> tuple[PipebotConfig, list[str]]:
    """Replace ``hil:<device>`` URLs by the HIL's ports; list the devices it does not serve."""
    missing: list[str] = []
    update: dict[str, Any] = {}
    for section in SERIAL_SECTIONS:
        sec = getattr(config, section)
        url = sec.port.url
        if url.startswith("hil:"):
            name = url[4:]
            if name in ports:
                update[section] = sec.model_copy(
                    update={"port": sec.port.model_copy(update={"url": ports[name]})}
                )
            else:
                missing.append(name)
    if config.autopilot.url.startswith("hil:"):
        name = config.autopilot.url[4:]
        if name in ports:
            update["autopilot"] = config.autopilot.model_copy(update={"url": ports[name]})
        else:
            missing.append(name)
    return config.model_copy(update=update), missing


MainJob = Callable[["Daemon"], Awaitable[int]]


class Daemon:
    def __init__(
        self,
        config: PipebotConfig,
        scenario: Scenario,
        options: RunOptions,
        scenario_path: Path | None = None,
    ) -> None:
        self.config = config
        self.scenario = scenario
        self.scenario_path = scenario_path or config.mission.scenario
        self.options = options
        self.bus = Bus()
        self.recorder: Recorder | None = None
        self.hil: HilChild | None = None
        self.hil_ports: dict[str, str] = {}
        self.absent_devices: list[str] = []
        self.lag_samples_ms: list[float] = []
        self.summary: dict[str, Any] = {}

    # -- recording ---------------------------------------------------------------
    def _metadata(self) -> tuple[dict[str, str], list[tuple[str, bytes, str]]]:
        cfg_json = self.config.model_dump_json()
        meta = {
            "software": "pipebotd",
            "version": __version__,
            "config_digest": hashlib.sha256(cfg_json.encode()).hexdigest()[:16],
            "config": cfg_json,
            "scenario": self.scenario.model_dump_json(),
            "scenario_name": self.scenario.name,
            "dry_run": str(self.options.dry_run).lower(),
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        attachments = []
        for path in (self.options.config_path, Path(self.scenario_path)):
            with contextlib.suppress(OSError):
                attachments.append((path.name, path.read_bytes(), "application/toml"))
        return meta, attachments

    def _start_recorder(self) -> Path:
        rec_cfg = self.config.recorder
        if self.options.record_dir is not None:
            rec_cfg = rec_cfg.model_copy(update={"directory": self.options.record_dir})
        meta, attachments = self._metadata()
        loop = asyncio.get_running_loop()

        def alarm(reason: str) -> None:
            loop.call_soon_threadsafe(
                self.bus.publish,
                "recorder/alarm",
                DaemonStatus(state="recorder_stopped", detail=reason),
            )

        self.recorder = Recorder(rec_cfg, metadata=meta, attachments=attachments, on_alarm=alarm)
        path = self.recorder.start()
        self.bus.add_listener(self.recorder.listener)
        return path

    # -- background tasks ----------------------------------------------------------
    async def _loop_lag_monitor(self, hz: float = 50.0) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / hz
        window: list[float] = []
        recent: collections.deque[float] = collections.deque(maxlen=int(hz * 10))
        next_t = loop.time() + period
        last_report = loop.time()
        while True:
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            now = loop.time()
            lag_ms = max(0.0, (now - next_t) * 1000.0)
            window.append(lag_ms)
            recent.append(lag_ms)
            self.lag_samples_ms.append(lag_ms)
            if len(self.lag_samples_ms) > 200_000:
                del self.lag_samples_ms[:100_000]
            next_t += period
            if next_t < now:
                next_t = now + period
            if now - last_report >= 1.0 and window:
                window.sort()
                ten = sorted(recent)
                self.bus.publish(
                    "daemon/loop_lag",
                    LoopLag(
                        p50_ms=window[len(window) // 2],
                        p99_ms=ten[min(len(ten) - 1, int(len(ten) * 0.99))],
                        max_ms=window[-1],
                        samples=len(window),
                    ),
                )
                window = []
                last_report = now

    def status(self, state: str, detail: str = "") -> None:
        self.bus.publish("daemon/status", DaemonStatus(state=state, detail=detail))
        log.info("status", state=state, detail=detail)

    # -- the run ----------------------------------------------------------------------
    async def run(self, main_job: MainJob | None = None) -> RunResult:
        loop = asyncio.get_running_loop()
        TEE.attach(self.bus, loop)
        rec_path = self._start_recorder()
        exit_code = 1
        tmp: tempfile.TemporaryDirectory[str] | None = None
        try:
            t = time.time_ns()
            self.bus.publish("site/scene", site_scene(self.scenario, t))
            self.bus.publish("tf", site_frames(self.scenario, t))
            self.status("starting", f"recording to {rec_path}")
            if self.options.dry_run:
                if self.options.hil_ports is not None:
                    self.hil_ports = dict(self.options.hil_ports)
                else:
                    # The HIL removes it when it exits (it outlives us by a moment).
                    tmp = tempfile.TemporaryDirectory(
                        prefix="pipebotd-dry-run-", ignore_cleanup_errors=True
                    )
                    self.hil = HilChild(Path(self.scenario_path), Path(tmp.name))
                    self.hil_ports = await self.hil.start()
                self.config, self.absent_devices = resolve_hil_ports(self.config, self.hil_ports)
                if self.absent_devices:
                    log.warning("devices not emulated yet", devices=self.absent_devices)
            if main_job is None:
                from pipebotd.mission.job import mission_job

                main_job = mission_job
            job = main_job
            async with asyncio.TaskGroup() as tg:
                lag = tg.create_task(self._loop_lag_monitor(), name="loop-lag")
                drops = tg.create_task(self.bus.run_drop_reporter(), name="bus-drops")
                try:
                    exit_code = await job(self)
                finally:
                    lag.cancel()
                    drops.cancel()
        except asyncio.CancelledError:
            self.status("stopping", "signal received")
            exit_code = 0
        finally:
            self.bus.report_drops(force=True)
            self.status("stopped", f"exit {exit_code}")
            if self.hil is not None:
                await self.hil.stop()
            if tmp is not None:
                tmp.cleanup()
            TEE.attach(None)
            recorder = self.recorder
            assert recorder is not None
            self.bus.remove_listener(recorder.listener)
            stats = await asyncio.to_thread(recorder.stop)
            self.summary["recording"] = stats.files
            self.summary["recorder_dropped"] = stats.dropped
            self.summary["bus_drops"] = self.bus.total_drops
            if self.lag_samples_ms:
                s = sorted(self.lag_samples_ms)
                self.summary["loop_lag_ms"] = {
                    "p50": round(statistics.median(s), 3),
                    "p99": round(s[min(len(s) - 1, int(len(s) * 0.99))], 3),
                    "max": round(s[-1], 3),
                }
        return RunResult(exit_code, rec_path, self.summary)


def run_daemon(
    config: PipebotConfig, options: RunOptions, main_job: MainJob | None = None
) -> RunResult:
    """Run the daemon to completion under asyncio, SIGTERM/SIGINT stopping it cleanly."""
    problems = [] if options.dry_run else serial_port_problems(config, options.config_path)
    if problems:
        raise ConfigError(problems)
    scenario_path = config.mission.scenario
    if not scenario_path.is_absolute() and not scenario_path.exists():
        candidate = options.config_path.parent.parent / scenario_path
        if candidate.exists():
            scenario_path = candidate
    scenario = load_scenario(scenario_path)

    async def main() -> RunResult:
        daemon = Daemon(config, scenario, options, scenario_path)
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, task.cancel)
        try:
            return await daemon.run(main_job)
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.remove_signal_handler(sig)

    return asyncio.run(main())
