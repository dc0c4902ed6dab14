"""The daemon's main job: plan, bring the devices up, fly the mission, report.

``mission_job`` is what ``pipebotd`` and ``pipebotd --dry-run`` run inside
:class:`pipebotd.app.Daemon` (which it sees as the :class:`Daemon` protocol, so it does
not import the app that imports it): the planner in a worker thread (it is pure numpy
and would stall the loop), the five device clients, the operator socket, the
systemd notifications and the :class:`MissionRunner`. It is the one place that wires
the mission to the operator (neither imports the other's side: see the import contracts
in pyproject.toml), so it lives beside the app, not in ``pipebotd.mission``.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from pipebotd.bus import Bus
from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import Scenario
from pipebotd.devices import Devices, Px4Geofence
from pipebotd.log import get_logger
from pipebotd.mission.console import print_mission_summary
from pipebotd.mission.preflight_readings import PreflightGatherer
from pipebotd.mission.runner import MissionRunner, RunnerOptions
from pipebotd.mission.task_manager import PlanError
from pipebotd.operator.handler import TaskManagerHandler
from pipebotd.operator.server import OperatorError, OperatorServer
from pipebotd.planning.errors import PlanningError
from pipebotd.planning.mission import plan_mission
from pipebotd.recorder import Recorder
from pipebotd.sdnotify import SdNotifier

log = get_logger("pipebotd.mission")


class JobOptions(Protocol):
    @property
    def dry_run(self) -> bool: ...
    @property
    def record_dir(self) -> Path | None: ...
    @property
    def duration_s(self) -> float | None: ...


class Daemon(Protocol):
    """What the job needs of the daemon that runs it (``pipebotd.app.Daemon``)."""

    on_alarm: Callable[[str], object] | None

    @property
    def config(self) -> PipebotConfig: ...
    @property
    def scenario(self) -> Scenario: ...
    @property
    def options(self) -> JobOptions: ...
    @property
    def bus(self) -> Bus: ...
    @property
    def hil_ports(self) -> dict[str, str]: ...
    @property
    def summary(self) -> dict[str, Any]: ...
    @property
    def recording_alarm(self) -> str | None: ...
    @property
    def recorder(self) -> Recorder | None: ...

    def status(self, state: str, detail: str = "") -> None: ...


def _preflight(daemon: Daemon, devices: Devices) -> PreflightGatherer:
    """``pipebotctl preflight``, and the checks ``start`` must pass (or override)."""
    directory = daemon.options.record_dir or daemon.config.recorder.directory

    def current() -> list[str]:
        return list(daemon.recorder.stats.files) if daemon.recorder is not None else []

    return PreflightGatherer(devices, daemon.config, daemon.scenario, directory, current)


def console(line: str) -> None:
    print(line, flush=True)


async def mission_job(daemon: Daemon) -> int:
    cfg = daemon.config
    m = cfg.mission
    notifier = SdNotifier.from_env()
    daemon.on_alarm = lambda reason: notifier.status(_with_alarm(daemon, "mission goes on"))
    daemon.status("planning", daemon.scenario.name)
    try:
        plan = await asyncio.to_thread(
            plan_mission, daemon.scenario, mode=m.planner_mode, seed=m.planner_seed
        )
    except PlanningError as exc:
        return _fail(daemon, f"no plan for {daemon.scenario.name}: {exc}")
    console(
        f"plan for {daemon.scenario.name} ({plan.mode}): {len(plan.segments)} phases, "
        f"flown {plan.distance_flown_m:.2f} m, rolled {plan.distance_rolled_m:.2f} m, "
        f"energy {plan.energy_j:.0f} J (planned in {plan.planning_time_s:.2f} s)"
    )
    if "control" in daemon.hil_ports:
        hil = Path(sys.executable).with_name("pipebot-hil")
        exe = hil if hil.exists() else "pipebot-hil"
        ctl = f"{exe} fault --control {daemon.hil_ports['control']}"
        console(
            f"inject a fault: {ctl} DEVICE KEY=VALUE [--for S]  (verbs: switches, unplug, world)"
        )
    devices = Devices.from_config(
        cfg,
        daemon.bus.publish,
        list(daemon.scenario.total_station_e),
        Px4Geofence.from_scenario(cfg, daemon.scenario),
    )
    try:
        runner = MissionRunner(
            cfg,
            daemon.scenario,
            plan,
            devices,
            daemon.bus,
            RunnerOptions(
                autostart=m.autostart,
                connect_timeout_s=m.connect_timeout_s,
                deploy_leg_s=m.deploy_leg_s,
                console=console,
                no_operator_s=15.0 if daemon.options.dry_run else None,
                on_ready=lambda: _ready(daemon, notifier),
                on_status=lambda text: notifier.status(_with_alarm(daemon, text)),
                alarms=lambda: [daemon.recording_alarm] if daemon.recording_alarm else [],
            ),
        )
    except PlanError as exc:
        return _fail(daemon, f"the plan cannot be flown: {exc}")
    op = cfg.operator
    socket_path = op.socket
    if daemon.options.dry_run and daemon.options.record_dir is not None:
        # Rehearsals side by side each get their own socket, next to their recording.
        socket_path = daemon.options.record_dir / "operator.sock"
    server = OperatorServer(
        socket_path,
        TaskManagerHandler(runner, _preflight(daemon, devices), daemon.bus.publish),
        daemon.bus.publish,
        group=op.group or None,
        mode=op.mode,
    )
    try:
        await server.start()
    except OperatorError as exc:
        return _fail(daemon, f"operator socket: {exc}")
    daemon.status("running", f"operator socket {socket_path}")
    console(f"operator: pipebotctl --socket {socket_path} status | pause | resume | abort | …")
    try:
        async with asyncio.TaskGroup() as tg:
            watchdog = tg.create_task(notifier.run_watchdog(), name="sd-watchdog")
            try:
                if daemon.options.duration_s is not None:
                    async with asyncio.timeout(daemon.options.duration_s):
                        outcome = await runner.run()
                else:
                    outcome = await runner.run()
            except TimeoutError:  # a requested stop, like SIGTERM: not a failure
                log.warning("stopped", reason=f"--duration {daemon.options.duration_s} s elapsed")
                daemon.summary["stopped"] = f"after --duration {daemon.options.duration_s} s"
                return 0
            except Exception as exc:  # a bug: say so, keep the recording, exit non-zero
                inner = exc
                while isinstance(inner, BaseExceptionGroup) and inner.exceptions:
                    inner = inner.exceptions[0]  # type: ignore[assignment]
                log.exception("mission runner crashed")
                return _fail(daemon, f"internal error: {type(inner).__name__}: {inner}")
            finally:
                watchdog.cancel()
    finally:
        await server.close()
        notifier.stopping("mission over")
    daemon.summary["mission"] = outcome.summary.model_dump(mode="json")
    print_mission_summary(outcome.summary.model_dump(mode="json"))
    if not outcome.success:
        print(f"mission FAILED: {outcome.reason}", file=sys.stderr, flush=True)
    return outcome.exit_code


def _with_alarm(daemon: Daemon, text: str) -> str:
    """STATUS= keeps saying that the recording stopped, whatever the mission says next."""
    if daemon.recording_alarm is None:
        return text
    return f"RECORDING STOPPED ({daemon.recording_alarm}); {text}"


def _ready(daemon: Daemon, notifier: SdNotifier) -> None:
    daemon.status("ready", "devices up, arm at rest")
    notifier.ready("devices ready")


def _fail(daemon: Daemon, reason: str) -> int:
    log.error("mission not run", reason=reason)
    print(f"pipebotd: {reason}", file=sys.stderr, flush=True)
    daemon.summary["failure"] = reason
    return 1
