"""The daemon: one asyncio loop, one TaskGroup, a clean shutdown that leaves a valid recording.

``Daemon.run`` loads nothing itself: the CLI hands it a validated config. In a
dry-run it first starts ``pipebot-hil`` as a child process and resolves every
``hil:<device>`` port against the map the child writes.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import gc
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
from pipebotd.config.loader import resolve_scenario_path
from pipebotd.config.models import SerialPort
from pipebotd.log import TEE, get_logger
from pipebotd.mission.reach import unreachable_gaps
from pipebotd.recorder import Recorder, RecorderError
from pipebotd.scene import site_frames, site_scene

log = get_logger("pipebotd.app")

LOOP_SWITCH_INTERVAL_S = 0.0005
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
    gcs_port: int | None = None
    """Dry-run: the emulated PX4's ground-station endpoint sends to this UDP port."""


EXIT_OK = 0
EXIT_MISSION_FAILED = 1
EXIT_CANNOT_START = 2
"""A config, scenario, port or recording directory that does not allow a run: one line why."""
EXIT_RECORDING_INCOMPLETE = 3
"""The run ended well, but its recording stopped early (full disk, write error): the unit's
RestartPreventExitStatus keeps systemd from starting a finished mission again."""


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

    def __init__(self, scenario_path: Path, workdir: Path, gcs_port: int | None = None) -> None:
        self.scenario_path = scenario_path
        self.workdir = workdir
        self.gcs_port = gcs_port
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
        if self.gcs_port is not None:
            cmd += ["--gcs-port", str(self.gcs_port)]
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


class GcPauses:
    """How long the cyclic garbage collector held the process (ms, per generation).

    A collection runs wherever an allocation triggers it, usually on the loop: its
    pauses are loop lag that no callback shows.
    """

    def __init__(self) -> None:
        self._t0 = 0.0
        self.max_ms = [0.0, 0.0, 0.0]
        self.count = [0, 0, 0]

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        gen = info.get("generation", 2)
        ms = (time.perf_counter() - self._t0) * 1000.0
        self.count[gen] += 1
        self.max_ms[gen] = max(self.max_ms[gen], ms)

    def install(self) -> None:
        if self._callback not in gc.callbacks:
            gc.callbacks.append(self._callback)

    def remove(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)

    def figures(self) -> dict[str, float | int]:
        return {
            **{f"gen{g}_max": round(self.max_ms[g], 3) for g in range(3)},
            **{f"gen{g}_count": self.count[g] for g in range(3)},
        }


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
        self.recording_alarm: str | None = None
        """Why the recording stopped before the run did (None: it is complete)."""
        self.on_alarm: Callable[[str], object] | None = None
        """Told of an alarm as it happens (the mission job: sd_notify STATUS=)."""
        self.gc_pauses = GcPauses()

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

        def alarm(reason: str) -> None:  # on the recorder's thread
            loop.call_soon_threadsafe(self._recording_stopped, reason)

        self.recorder = Recorder(rec_cfg, metadata=meta, attachments=attachments, on_alarm=alarm)
        path = self.recorder.start()
        self.bus.add_listener(self.recorder.listener)
        return path

    def _recording_stopped(self, reason: str) -> None:
        """The recording failed mid-run: the robot flies on, everyone is told."""
        self.recording_alarm = reason
        self.bus.publish("recorder/alarm", DaemonStatus(state="recorder_stopped", detail=reason))
        log.error("recording stopped; the mission goes on", reason=reason)
        print(f"pipebotd: RECORDING STOPPED: {reason} (the mission goes on)", file=sys.stderr)
        if self.on_alarm is not None:
            self.on_alarm(reason)

    # -- background tasks ----------------------------------------------------------
    async def _loop_lag_monitor(self, hz: float = 50.0) -> None:
        # Timed with time.monotonic(), not loop.time(): uvloop's clock counts whole
        # milliseconds (libuv's cached uv_now), which would round every lag to 0 or 1 ms.
        clock = time.monotonic
        period = 1.0 / hz
        window: list[float] = []
        recent: collections.deque[float] = collections.deque(maxlen=int(hz * 10))
        next_t = clock() + period
        last_report = clock()
        while True:
            await asyncio.sleep(max(0.0, next_t - clock()))
            now = clock()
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
        self.gc_pauses.install()
        try:
            rec_path = self._start_recorder()
        except RecorderError:
            TEE.attach(None)
            raise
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
                    self.hil = HilChild(
                        Path(self.scenario_path), Path(tmp.name), self.options.gcs_port
                    )
                    self.hil_ports = await self.hil.start()
                self.config, self.absent_devices = resolve_hil_ports(self.config, self.hil_ports)
                if self.absent_devices:
                    log.warning("devices not emulated yet", devices=self.absent_devices)
            if main_job is None:
                from pipebotd.job import mission_job

                main_job = mission_job
            job = main_job
            async with asyncio.TaskGroup() as tg:
                # Everything allocated so far (modules, config, the recorder) lives for the
                # run: keep it out of the collector's full passes, which otherwise walk it
                # all, on the loop, every few seconds.
                gc.freeze()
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
            if stats.stopped_reason is not None:
                self.recording_alarm = self.recording_alarm or stats.stopped_reason
            if self.recording_alarm is not None:
                self.summary["recording_incomplete"] = self.recording_alarm
                if exit_code == 0:
                    exit_code = EXIT_RECORDING_INCOMPLETE
            self.summary["bus_drops"] = self.bus.total_drops
            self.gc_pauses.remove()
            self.summary["gc_pause_ms"] = self.gc_pauses.figures()
            if self.lag_samples_ms:
                s = sorted(self.lag_samples_ms)
                self.summary["loop_lag_ms"] = {
                    "p50": round(statistics.median(s), 3),
                    "p99": round(s[min(len(s) - 1, int(len(s) * 0.99))], 3),
                    "max": round(s[-1], 3),
                }
        return RunResult(exit_code, rec_path, self.summary)


def record_dir_problems(directory: Path) -> list[str]:
    """Why the recorder could not write into ``directory`` (created if missing), if it cannot."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return [f"{directory}: recording directory is not a directory"]
    except OSError as exc:
        return [f"{directory}: cannot create the recording directory: {exc.strerror or exc}"]
    if not directory.is_dir():
        return [f"{directory}: recording directory is not a directory"]
    if not os.access(directory, os.W_OK | os.X_OK):
        return [f"{directory}: recording directory is not writable"]
    return []


def run_daemon(
    config: PipebotConfig, options: RunOptions, main_job: MainJob | None = None
) -> RunResult:
    """Run the daemon to completion under asyncio, SIGTERM/SIGINT stopping it cleanly."""
    problems = [] if options.dry_run else serial_port_problems(config, options.config_path)
    if problems:
        raise ConfigError(problems)
    record_dir = options.record_dir or config.recorder.directory
    problems = record_dir_problems(record_dir)
    if problems:
        raise ConfigError(problems)
    scenario_path = resolve_scenario_path(config, options.config_path)
    scenario = load_scenario(scenario_path)
    problems = unreachable_gaps(config, scenario)
    if problems:
        raise ConfigError([f"{scenario_path}: {line}" for line in problems])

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

    # A thread computing in Python (the recorder serialising a batch, a trajectory planned
    # with asyncio.to_thread, MAVSDK's callback thread) holds the GIL for up to the switch
    # interval each time the loop wants it back: 5 ms by default, which alone exceeded the
    # loop's 1 ms budget per callback. 0.5 ms costs nothing measurable when uncontended.
    sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)
    with asyncio.Runner(loop_factory=event_loop_factory()) as runner:
        return runner.run(main())


def event_loop_factory() -> Callable[[], asyncio.AbstractEventLoop] | None:
    """uvloop's event loop where it is installed (asyncio's default otherwise).

    The daemon's loop carries a few thousand callbacks, timers and wake-ups a second
    (serial frames, MAVSDK samples, the 50 Hz control loops); uvloop runs that
    machinery in C (libuv). On the paper dry-run (tools/bench/dry_run.py) the main
    thread took 16.7 % of a core with asyncio's own loop against 13.3–16.6 % with
    uvloop (same code), and MAVSDK's threads less too (call_soon_threadsafe is cheaper).
    Its clock has millisecond resolution: loop-lag figures are in whole milliseconds.
    """
    try:
        import uvloop
    except ImportError:
        return None
    return uvloop.new_event_loop
