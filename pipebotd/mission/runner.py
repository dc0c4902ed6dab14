"""The async mission runner: the task manager's actions performed through the devices.

The task manager (``task_manager.step``) decides; this module does. It owns the
one mission state, feeds the machine the events the devices and detectors raise,
and performs every action it returns (see the contract in task_manager's
docstring). Phase executors (``pipebotd.mission.executors``: flight, roll,
inspect) run one at a time as the "step task".

A 10 Hz monitor reads the devices into a snapshot for the failsafe detector
(``pipebotd.mission.failsafe``: link, pilot take-over, fix, battery, geofence),
submits the events it raises and publishes the robot's state for the recording.
The journal (``pipebotd.mission.journal``) keeps the timeline, faults and ETA.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers.autopilot.client import AutopilotError
from drivers.common.errors import DriverError
from pipebotd.bus import Bus
from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import PipeArray, Scenario
from pipebotd.devices import Devices
from pipebotd.log import get_logger
from pipebotd.mission import task_manager as tm
from pipebotd.mission.arm_ops import ArmError, ArmIo, kinematics
from pipebotd.mission.arm_recovery import NoWayBack, at_rest
from pipebotd.mission.console import progress_line, stamped
from pipebotd.mission.control import MissionRefused, MissionStatus
from pipebotd.mission.errors import ArmTripped, OffboardRefused, PhaseError
from pipebotd.mission.estimate import Estimate, estimate
from pipebotd.mission.executors.flight import FlightExecutor
from pipebotd.mission.executors.inspect import InspectExecutor
from pipebotd.mission.executors.roll import RollExecutor
from pipebotd.mission.failsafe import FailsafeDetector
from pipebotd.mission.journal import Journal, PhaseDurations
from pipebotd.mission.messages import Fault, RunSummary
from pipebotd.mission.monitor import Monitor
from pipebotd.planning.plan import Plan, SegmentKind
from pipebotd.scene import mission_scene

log = get_logger("pipebotd.mission")

Vec3 = tuple[float, float, float]

ARM_AT_REST_POLL_S = 1.0
"""An arm found out at start-up is read this often until the operator has it at rest."""
SHUTDOWN_HOLD_S = 2.0
"""Stopped while flying offboard: how long the PX4 hold may take (the link may be dead)."""


@dataclass
class RunnerOptions:
    autostart: bool = True
    """Start the mission once the devices are ready (the dry-run); else wait for the operator."""
    connect_timeout_s: float = 30.0
    deploy_leg_s: float = 2.0
    """Duration of each leg of the deploy / retrieve sequence (lift, position, rotate, unfold)."""
    console: Callable[[str], None] | None = None
    progress_period_s: float = 5.0
    no_operator_s: float | None = None
    """With no operator (the dry-run): abort after waiting this long for one."""
    on_ready: Callable[[], object] | None = None
    """Called once the devices are up and the arm is at rest (sd_notify READY=1)."""
    on_status: Callable[[str], object] | None = None
    """Called with the one-line state whenever it changes (sd_notify STATUS=)."""
    alarms: Callable[[], list[str]] | None = None
    """The daemon's alarms beside the mission (the recording stopped), for ``status``."""


@dataclass
class MissionOutcome:
    success: bool
    reason: str
    summary: RunSummary
    exit_code: int = field(init=False)

    def __post_init__(self) -> None:
        self.exit_code = 0 if self.success else 1


class MissionRunner:
    """Implements ``pipebotd.operator.handler.MissionControl`` (without importing it)."""

    def __init__(
        self,
        config: PipebotConfig,
        scenario: Scenario,
        plan: Plan,
        devices: Devices,
        bus: Bus,
        options: RunnerOptions | None = None,
    ) -> None:
        self.cfg = config
        self.scenario = scenario
        self.plan = plan
        self.dev = devices
        self.bus = bus
        self.opt = options or RunnerOptions()
        self.task_config = tm.TaskConfig.from_mission(config.mission)
        self.phases = tm.build_phases(plan, self.task_config)
        self.state = tm.initial_state(self.phases, self.task_config)
        self.home_e: Vec3 = (scenario.home_e[0], scenario.home_e[1], scenario.home_e[2])
        self.arrays: dict[str, PipeArray] = {a.name: a for a in scenario.arrays}
        self.arm = ArmIo(devices.herkulex, devices.micro)
        self.kin = kinematics(config.arm_control)
        self._step_task: asyncio.Task[None] | None = None
        self._side_tasks: set[asyncio.Task[None]] = set()
        self._timer: asyncio.TimerHandle | None = None
        self._finished = asyncio.Event()
        self._outcome: tm.Finish | None = None
        self._t0 = time.monotonic()
        self._mission_t0: float | None = None
        self.journal = Journal(
            self.phases,
            PhaseDurations(
                cruise_speed_m_s=config.mission.cruise_speed_m_s,
                roll_speed_m_s=config.mission.roll_speed_m_s,
                deploy_leg_s=self.opt.deploy_leg_s,
                contour_t_c_s=config.arm_control.contour_t_c_s,
            ),
        )
        self.flight = FlightExecutor(
            devices,
            self.arrays,
            self.home_e,
            config.mission.cruise_speed_m_s,
            self._estimate,
            self._airborne,
        )
        self.roller = RollExecutor(
            config, devices, bus, self.arrays, self._estimate, self._say, self.journal.odometry
        )
        self.roller.joined_ends = scenario.joined_ends_by_name()
        self.inspector = InspectExecutor(
            config,
            self.arm,
            self.kin,
            devices,
            bus,
            self.arrays,
            scenario.inspection_points,
            self._estimate,
            self._say,
            self.submit,
            self.opt.deploy_leg_s,
        )
        self.monitor = Monitor(
            devices,
            bus,
            FailsafeDetector.for_scenario(scenario, config.mission.low_battery_fraction),
            self.journal.odometry,
            config.arm_control.arm_base_b_m,
            estimate=self._estimate,
            airborne=self._airborne,
            state=lambda: self.state,
            submit=self.submit,
            started=lambda: self._mission_t0 is not None,
            publish_scene=self._publish_scene,
        )
        self._hands_off = False
        self._last_described = ""
        self._teleop_task: asyncio.Task[None] | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._ready = False
        """The devices are up and the arm rests: the mission may start."""
        self._stopping = False
        """The run is ending (finished, or a signal): no event reaches the machine any more."""

    @property
    def base_commands_unanswered(self) -> int:
        """DRIVE commands the board did not acknowledge in time (each sent again next period)."""
        return self.roller.commands_unanswered

    # ------------------------------------------------------------------ MissionControl

    def submit(self, event: tm.Event) -> Sequence[tm.Action]:
        if self._stopping:
            # Shutting down: the machine is frozen where the stop found it; nothing it would
            # start (a timer, a step) could run to its end any more.
            log.debug("event after stop ignored", kind=type(event).__name__)
            return ()
        if isinstance(event, tm.Start) and not self._ready:
            return (tm.Rejected("start", "the devices are not up yet"),)
        if isinstance(event, tm.Start) and self._mission_t0 is None:
            self._mission_t0 = time.monotonic()
        before = self.state
        self.state, actions = tm.step(self.state, event)
        if not isinstance(event, tm.VehicleReport):
            log.debug("mission event", kind=type(event).__name__, mode=self.state.mode.value)
        self._note_transition(before, event)
        if self.state.facts.arm_out and not before.facts.arm_out:
            self._say(
                f"{tm.ARM_OUT}: the arm is not at rest; nothing arms or takes off until it is"
            )
        for action in actions:
            self._perform(action)
        self._report_state()
        return actions

    def status(self) -> MissionStatus:
        est = self._estimate()
        fix = self.dev.station.latest_fix
        ap = self.dev.autopilot
        battery = ap.battery_fraction
        return MissionStatus(
            self.state,
            elapsed_s=self._elapsed(),
            position_e=est.position_e if est else None,
            fix_quality=fix.quality if fix is not None else "unknown",
            battery_fraction=None if math.isnan(battery) else battery,
            battery_voltage_v=ap.battery.voltage_v if ap.battery is not None else None,
            alarms=self.opt.alarms() if self.opt.alarms is not None else [],
        )

    def describe(self) -> str:
        return tm.describe(self.state)

    async def base_teleop(self, speed: float, steering_deg: float, duration_s: float) -> str:
        """Drive the base by hand; MissionRefused when the state does not allow it."""
        refusal = tm.base_teleop_refusal(self.state)
        if refusal is not None:
            raise MissionRefused(refusal)
        if self._teleop_task is not None and not self._teleop_task.done():
            self._teleop_task.cancel()
        robot = self.cfg.robot
        v = max(-robot.v_max_m_s, min(robot.v_max_m_s, speed))
        steer = math.radians(
            max(-robot.steering_max_deg, min(robot.steering_max_deg, steering_deg))
        )
        self._teleop_task = self._spawn(
            self.roller.teleop(v, steer, duration_s), name="base-teleop"
        )
        return (
            f"driving the base at {v:.3f} m/s, steering {math.degrees(steer):.1f}° "
            f"for {duration_s:.1f} s"
        )

    # ------------------------------------------------------------------ the run

    def _publish_scene(self) -> None:
        defects = [d.position_e for d in self.journal.defects]
        self.bus.publish(
            "mission/scene", mission_scene(time.time_ns(), self.plan, self.monitor.track, defects)
        )

    async def run(self) -> MissionOutcome:
        """Devices up, plan recorded, mission started (or waiting), until it finishes."""
        self.bus.publish("mission/plan", self.plan)
        self._publish_scene()
        async with asyncio.TaskGroup() as tg:
            self._tg = tg
            device_tasks = [tg.create_task(c, name=n) for n, c in self.dev.runners()]
            monitor = tg.create_task(self.monitor.run(), name="mission-monitor")
            progress = tg.create_task(self._progress(), name="mission-progress")
            nobody = tg.create_task(self._no_operator(), name="mission-no-operator")
            try:
                try:
                    await self._bring_up()
                except (DriverError, TimeoutError, ArmTripped) as exc:
                    self._outcome = tm.Finish(tm.Outcome.FAILURE, f"bring-up failed: {exc}")
                    self._say(self._outcome.reason)
                    self._finished.set()
                    return self._result()
                self._ready = True
                if self.opt.on_ready is not None:
                    self.opt.on_ready()
                if self.opt.autostart:
                    self.submit(tm.Start())
                else:
                    self._say("ready: waiting for `pipebotctl start`")
                await self._finished.wait()
            finally:
                await self._shutdown()
                self._tg = None  # nothing new once the group is closing
                for t in (*device_tasks, monitor, progress, nobody):
                    t.cancel()
        return self._result()

    async def _bring_up(self) -> None:
        self._say(f"waiting for the devices (up to {self.opt.connect_timeout_s:.0f} s)")
        await self.dev.wait_connected(self.opt.connect_timeout_s)
        await self.dev.base.enable()
        await self.dev.base.command(0.0, 0.0, retry=True)  # a zero resent is still a zero
        reading = await self.arm.first_reading(self.opt.connect_timeout_s)  # torque on, too
        if not at_rest(self.cfg.arm_control, reading.joints):
            # Found away from rest (a daemon stopped mid-inspection): back along the deploy
            # path, through the gap, or not at all (never a joint-space shortcut to rest).
            self._say("the arm is away from rest: back along its deploy path")
            try:
                async with asyncio.timeout(self.task_config.retract_timeout_s):
                    await self.inspector.retract(segment="rest")
            except (ArmError, TimeoutError) as exc:
                self.submit(tm.ArmOut(str(exc)))
                no_way = isinstance(exc.__cause__, NoWayBack)
                self._say(
                    f"{exc}: "
                    + ("waiting for the operator" if no_way else "trying again while idle")
                    + " (start is refused until it rests)"
                )
                self._side(self._wait_arm_at_rest(retract=not no_way), "arm-at-rest")
        self.submit(tm.VehicleReport(self.dev.autopilot.armed, self._airborne()))
        self._say(f"devices ready; plan: {len(self.phases)} phases, {self.plan.energy_j:.0f} J")

    async def _shutdown(self) -> None:
        self._stopping = True
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        # Stopped from outside (SIGTERM) with the arm out: it comes back first. A run that
        # finished has retracted already, or ended "arm out" after its own tries.
        step_was_arm = self.inspector.arm_may_be_out() and not self._finished.is_set()
        await self._cancel_step()
        for t in list(self._side_tasks):
            t.cancel()
        if step_was_arm:
            await self.inspector.retract_before_exit()
        if self._teleop_task is not None:
            self._teleop_task.cancel()
        if self._timer is not None:
            self._timer.cancel()
        with contextlib.suppress(DriverError, TimeoutError):
            await asyncio.wait_for(self.dev.base.command(0.0, 0.0), 0.5)
        ap = self.dev.autopilot
        if ap.offboard_engaged and ap.link_ok and not self._hands_off:
            # Stopped mid-flight (SIGTERM, a crash): leave PX4 holding, not on a stale setpoint.
            log.warning("stopping while flying offboard: PX4 hold")
            with contextlib.suppress(DriverError, TimeoutError):
                await asyncio.wait_for(ap.hold(), SHUTDOWN_HOLD_S)

    def _result(self) -> MissionOutcome:
        fin = self._outcome
        success = fin is not None and fin.outcome is tm.Outcome.SUCCESS
        reason = fin.reason if fin is not None else "stopped before the mission finished"
        p = self.scenario.planner
        summary = self.journal.summary(
            success,
            reason,
            self._elapsed(),
            energy_j=self.journal.odometry.energy_j(p.e_roll_j_per_m, p.e_fly_over_e_roll),
            drops=self.bus.total_drops,
            base_commands_unanswered=self.base_commands_unanswered,
            arm_out=self.state.facts.arm_out,
        )
        self._publish_scene()
        self.bus.publish("mission/summary", summary)
        return MissionOutcome(success, summary.reason, summary)

    # ------------------------------------------------------------------ actions

    def _perform(self, action: tm.Action) -> None:
        match action:
            case tm.StartPhase(phase=phase, epoch=epoch):
                self._start_step(self._phase(phase, epoch), f"phase-{phase.index}")
            case tm.Arm() | tm.Disarm() | tm.RetractArm() | tm.LandNow():
                self._start_step(self._command(action), f"command-{action.command.value}")
            case tm.SetTimer(epoch=epoch, timeout_s=timeout_s):
                if self._timer is not None:
                    self._timer.cancel()
                loop = asyncio.get_running_loop()
                self._timer = loop.call_later(timeout_s, self._timeout, epoch)
            case tm.CancelTimer():
                if self._timer is not None:
                    self._timer.cancel()
                    self._timer = None
            case tm.Hold():
                self._stop_step()
                self._side(self._hold(), "hold")
            case tm.StopRollers():
                self._stop_step()
                self._side(self._stop_rollers(), "stop-rollers")
            case tm.StopArm():
                self._stop_step()
                self._side(self.arm.stop(), "stop-arm")
            case tm.HandToPilot(reason=reason):
                self._stop_step()
                self._hands_off = True
                self._say(f"handing over to the safety pilot: {reason}")
            case tm.MarkDefect(defect=d):
                self._mark(d)
            case tm.Finish() as fin:
                self._outcome = fin
                self._finished.set()
            case tm.Rejected(request=request, reason=reason):
                log.info("request refused", request=request, reason=reason)

    def _timeout(self, epoch: int) -> None:
        self._timer = None
        if not self._stopping:
            self.submit(tm.Timeout(epoch))

    def _start_step(self, coro: Coroutine[Any, Any, None], name: str) -> None:
        self._stop_step()
        self._step_task = self._spawn(coro, name=name)

    def _spawn(self, coro: Coroutine[Any, Any, None], name: str) -> asyncio.Task[None]:
        """A task in the runner's TaskGroup (DESIGN: no bare create_task)."""
        if self._tg is None:
            coro.close()
            raise RuntimeError(f"{name}: the mission runner is not running")
        return self._tg.create_task(coro, name=name)

    def _stop_step(self) -> None:
        if self._step_task is not None and not self._step_task.done():
            self._step_task.cancel()
        self._step_task = None

    async def _cancel_step(self) -> None:
        t = self._step_task
        self._stop_step()
        if t is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t

    def _side(self, coro: Coroutine[Any, Any, None], name: str) -> None:
        t = self._spawn(coro, name=name)
        self._side_tasks.add(t)
        t.add_done_callback(self._side_tasks.discard)

    async def _hold(self) -> None:
        try:
            await self.dev.autopilot.hold()
        except AutopilotError as exc:
            log.warning("hold failed", error=str(exc))

    async def _stop_rollers(self) -> None:
        try:
            await asyncio.wait_for(self.dev.base.command(0.0, 0.0), 1.0)
        except (DriverError, TimeoutError):
            with contextlib.suppress(DriverError, TimeoutError):
                await asyncio.wait_for(self.dev.base.emergency_stop(), 2.0)

    # ------------------------------------------------------------------ steps

    async def _phase(self, phase: tm.Phase, epoch: int) -> None:
        try:
            match phase.kind:
                case SegmentKind.TAKEOFF:
                    await self.flight.takeoff(phase)
                case SegmentKind.FLY:
                    await self.flight.fly(phase)
                case SegmentKind.LAND:
                    await self.flight.land(phase)
                case SegmentKind.ROLL:
                    await self.roller.roll(phase)
                case SegmentKind.INSPECT:
                    await self.inspector.inspect(phase)
        except asyncio.CancelledError:
            raise
        except OffboardRefused as exc:
            self.submit(tm.OffboardRejected(str(exc)))
            return
        except ArmTripped as exc:
            self.submit(tm.ArmCollision(str(exc)))
            return
        except ArmError as exc:
            self.submit(tm.ServoFault("arm", str(exc)))
            return
        except (PhaseError, DriverError, TimeoutError) as exc:
            reason = str(exc) or type(exc).__name__
            self.submit(tm.PhaseFailed(phase.index, epoch, reason))
            return
        except Exception as exc:  # a bug in an executor: fail the phase, say what it was
            log.exception("phase executor crashed", phase=phase.index)
            self.submit(tm.PhaseFailed(phase.index, epoch, f"internal error: {exc!r}"))
            return
        self.submit(tm.PhaseDone(phase.index, epoch))

    async def _command(self, action: tm.CommandAction) -> None:
        ap = self.dev.autopilot
        timeout = tm.step_timeout_s(action.command, self.task_config)
        try:
            async with asyncio.timeout(timeout):
                match action:
                    case tm.Arm():
                        if not ap.armed:
                            await ap.arm()
                    case tm.Disarm():
                        if ap.armed:
                            await ap.disarm()
                    case tm.LandNow():
                        await ap.land()
                    case tm.RetractArm():
                        await self.inspector.retract()
        except asyncio.CancelledError:
            raise
        except (DriverError, TimeoutError, ArmTripped) as exc:
            reason = str(exc) or type(exc).__name__
            self.submit(tm.CommandFailed(action.command, action.epoch, reason))
            return
        except Exception as exc:  # a bug: fail the command (its safe exit follows), say what
            log.exception("command executor crashed", command=action.command.value)
            self.submit(tm.CommandFailed(action.command, action.epoch, f"internal error: {exc!r}"))
            return
        self.submit(tm.CommandDone(action.command, action.epoch))

    # -- the arm at the edges of the run

    async def _wait_arm_at_rest(self, retract: bool) -> None:
        """Found out at start-up: carry on once it rests. With a way back that failed on the
        chains, try it again now and then (idle on the ground, nothing else moves); with
        none, only read: the operator is bringing it to rest by hand."""
        while True:
            await asyncio.sleep(ARM_AT_REST_POLL_S)
            try:
                if retract:
                    async with asyncio.timeout(self.task_config.retract_timeout_s):
                        await self.inspector.retract(segment="rest")
                q = (await self.arm.read()).joints
            except (DriverError, TimeoutError) as exc:
                retract = retract and not isinstance(exc.__cause__, NoWayBack)
                continue
            if at_rest(self.cfg.arm_control, q):
                self._say("the arm is at rest now")
                self.submit(tm.ArmAtRest())
                if self.opt.autostart and self.state.mode is tm.Mode.IDLE:
                    self.submit(tm.Start())
                return

    def _mark(self, marked: tm.MarkedDefect) -> None:
        msg, line = self.journal.mark(marked)
        self.bus.publish("mission/defect", msg)
        self._say(line)

    # ------------------------------------------------------------------ monitoring

    def _estimate(self) -> Estimate | None:
        return estimate(self.dev.autopilot, self.dev.station, self.home_e)

    def _airborne(self) -> bool:
        return self.dev.autopilot.landed_state in ("IN_AIR", "TAKING_OFF", "LANDING")

    # ------------------------------------------------------------------ reporting

    def _elapsed(self) -> float:
        t0 = self._mission_t0 if self._mission_t0 is not None else self._t0
        return time.monotonic() - t0

    def _say(self, text: str, level: int = logging.INFO) -> None:
        log.log(level, text)
        if self.opt.console is not None:
            self.opt.console(stamped(text, self._elapsed(), self._mission_t0 is not None))

    def _note_transition(self, before: tm.MissionState, event: tm.Event) -> None:
        entries = self.journal.transition(before, self.state, event, self._elapsed())
        level = logging.WARNING if any(isinstance(e, Fault) for e in entries) else logging.INFO
        for entry in entries:
            if isinstance(entry, str):
                self._say(entry, level)
            elif isinstance(entry, Fault):
                self.bus.publish("mission/fault", entry)
            else:
                self.bus.publish("mission/phase", entry)

    def _report_state(self) -> None:
        text = tm.describe(self.state)
        if text != self._last_described:
            self._last_described = text
            if self.opt.on_status is not None:
                self.opt.on_status(text)

    async def _no_operator(self) -> None:
        """A dry-run has nobody to resume a hold: abort once one has lasted no_operator_s."""
        limit = self.opt.no_operator_s
        if limit is None:
            return
        since: float | None = None
        while True:
            await asyncio.sleep(0.5)
            s = self.state
            waiting = s.mode in tm.SUSPENDED_MODES and s.mode is not tm.Mode.LINK_LOST
            if not waiting:
                since = None
                continue
            since = since if since is not None else time.monotonic()
            if time.monotonic() - since >= limit:
                self._say(f"no operator to answer {s.mode.value} within {limit:.0f} s: abort")
                self.submit(tm.OperatorAbort())
                since = None

    async def _progress(self) -> None:
        while True:
            await asyncio.sleep(self.opt.progress_period_s)
            if self.opt.console is None or self._mission_t0 is None:
                continue
            p = tm.progress(self.state)
            if self.state.terminal:
                continue
            est = self._estimate()
            now = self._elapsed()
            eta = self.journal.eta_s(self.state, now)
            self.opt.console(progress_line(p, est.position_e if est else None, now, eta))
