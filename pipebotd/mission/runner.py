"""The async mission runner: the task manager's actions performed through the devices.

The task manager (``task_manager.step``) decides; this module does. It owns the
one mission state, feeds the machine the events the devices and detectors raise,
and performs every action it returns (see the contract in task_manager's
docstring). Phase executors run one at a time as the "step task":

- take-off — PX4 AUTO.TAKEOFF to the segment's height (relative to home);
- fly — offboard position setpoints from a carrot moving along the plan's
  waypoints at the cruise speed (``PolylineFollower``), heading as planned;
- land — PX4 AUTO.LAND, done when the land detector says ON_GROUND;
- roll — the base's waypoint follower (Eq. 4–7) on total-station fixes in {P_i};
- inspect — guide to the gap (Eq. 10), deploy, contour (Eq. 13–15) with the
  probe read every period, retrieve; defects become ``DefectFound`` events.

A 10 Hz monitor turns telemetry into the failsafe events (link, pilot take-over,
fix, battery, geofence) and publishes the robot's state for the recording.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from drivers.autopilot.client import AutopilotError, AutopilotLink, CommandRejected
from drivers.autopilot.frames import enu_to_ned, yaw_enu_to_ned
from drivers.common.errors import DriverError
from pipebotd.bus import Bus
from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import PipeArray, Scenario
from pipebotd.control.arm import ArmJoints
from pipebotd.control.arm_motion import ArmMotion, MotionState
from pipebotd.control.base import (
    BaseGains,
    BasePose,
    FollowerState,
    StopReason,
    Waypoint,
    WaypointFollower,
    base_pose_in_array,
)
from pipebotd.control.collision import CollisionDetector
from pipebotd.control.deploy import Keyframe, retrieve_sequence
from pipebotd.control.trajectory import TrajectoryGenerator
from pipebotd.devices import Devices
from pipebotd.frames import Vec, point_0_to_e, point_e_to_p, point_p_to_e
from pipebotd.log import get_logger
from pipebotd.mission import task_manager as tm
from pipebotd.mission.arm_ops import (
    ArmError,
    ArmIo,
    InspectionMotions,
    gap_centre_y_p,
    inspection_motions,
    joint_trajectory,
    kinematics,
)
from pipebotd.mission.arm_recovery import NoWayBack, at_rest, resume_path, way_back
from pipebotd.mission.estimate import Estimate, estimate, fix_age_s
from pipebotd.mission.messages import (
    BaseSample,
    DefectMarked,
    Fault,
    PhaseChange,
    PhaseSummary,
    RunSummary,
    TcpSample,
    VehicleSample,
)
from pipebotd.mission.path import PolylineFollower
from pipebotd.operator.protocol import BaseTeleop, OperatorStatus
from pipebotd.operator.server import RequestRefused
from pipebotd.operator.status import mission_status
from pipebotd.planning.plan import Plan, SegmentKind
from pipebotd.scene import body_frames, body_pose, mission_scene

log = get_logger("pipebotd.mission")

Vec3 = tuple[float, float, float]

FLY_RATE_HZ = 20.0
FLY_REJOIN_M = 0.25
"""A fly phase starting further than this from its segment's start flies to it first."""
MONITOR_HZ = 10.0
ARRIVAL_TOLERANCE_M = 0.08
"""A fly phase ends this close to its last waypoint (and slower than 0.2 m/s)."""
PROBE_THRESHOLD = 0.3
"""Probe readings above this (0 = sound surface, 1 = the defect's centre) mark a defect."""
UNANSWERED_DRIVES_LIMIT = 8
"""A roll fails after this many DRIVE commands in a row unanswered (0.4 s at 20 Hz; the
board's own timeout stops the rollers after 0.3 s without commands)."""
RETRACT_RETRY_PERIOD_S = 0.5
"""A retract whose chain did not answer tries again this much later (within retract_retry_s)."""
ARM_AT_REST_POLL_S = 1.0
"""An arm found out at start-up is read this often until the operator has it at rest."""
SHUTDOWN_HOLD_S = 2.0
"""Stopped while flying offboard: how long the PX4 hold may take (the link may be dead)."""
LINK_FRESH_TELEMETRY_S = 2.0
"""After the link returns, how long to wait for armed and landed-state samples sent since
before reporting it back with the facts as they were last known."""


def _fresh_since(ap: AutopilotLink, t_ns: int) -> bool:
    """Both the armed and the landed-state streams have a sample newer than ``t_ns``."""
    return (
        ap.armed_sample is not None
        and ap.armed_sample.t_mono_ns > t_ns
        and ap.landed is not None
        and ap.landed.t_mono_ns > t_ns
    )


_OWN_FAILURES = (
    tm.PhaseFailed,
    tm.Timeout,
    tm.OffboardRejected,
    tm.ArmCollision,
    tm.ServoFault,
)
"""Events that end a phase as "failed"; any other stop short of done "interrupted" it."""


class PhaseError(Exception):
    """A phase cannot complete; the message is the reason the task manager records."""


class OffboardRefused(PhaseError):
    pass


class ArmTripped(Exception):
    """The collision detector tripped; the arm holds where it was measured."""


@dataclass
class PhaseTiming:
    index: int
    name: str
    kind: str
    started_s: float
    ended_s: float | None = None
    state: str = "started"


@dataclass
class Odometry:
    flown_m: float = 0.0
    rolled_m: float = 0.0
    last_air_e: Vec3 | None = None


@dataclass
class _Defect:
    peak: float = 0.0
    peak_e: Vec3 = (0.0, 0.0, 0.0)
    first_e: Vec3 = (0.0, 0.0, 0.0)
    last_e: Vec3 = (0.0, 0.0, 0.0)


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
    """Implements ``pipebotd.operator.handler.MissionControl``."""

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
        self._timings: list[PhaseTiming] = []
        self._faults: list[Fault] = []
        self._defects: list[DefectMarked] = []
        self._odo = Odometry()
        self.base_commands_unanswered = 0
        """DRIVE commands the board did not acknowledge in time (each sent again next period)."""
        self._hands_off = False
        self._deployed: InspectionMotions | None = None
        self._last_described = ""
        self._teleop_task: asyncio.Task[None] | None = None
        self._track: list[Vec3] = []
        self._tg: asyncio.TaskGroup | None = None
        self._ready = False
        """The devices are up and the arm rests: the mission may start."""
        self._stopping = False
        """The run is ending (finished, or a signal): no event reaches the machine any more."""
        self._retracting = False
        """A retract is moving the arm (stopped now, it would be left out)."""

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

    def status(self) -> OperatorStatus:
        est = self._estimate()
        fix = self.dev.station.latest_fix
        ap = self.dev.autopilot
        battery = ap.battery_fraction
        return mission_status(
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

    async def base_teleop(self, teleop: BaseTeleop) -> str:
        refusal = tm.base_teleop_refusal(self.state)
        if refusal is not None:
            raise RequestRefused(refusal)
        if self._teleop_task is not None and not self._teleop_task.done():
            self._teleop_task.cancel()
        robot = self.cfg.robot
        v = max(-robot.v_max_m_s, min(robot.v_max_m_s, teleop.speed))
        steer = math.radians(
            max(-robot.steering_max_deg, min(robot.steering_max_deg, teleop.steering))
        )
        self._teleop_task = self._spawn(self._teleop(v, steer, teleop.duration), name="base-teleop")
        return (
            f"driving the base at {v:.3f} m/s, steering {math.degrees(steer):.1f}° "
            f"for {teleop.duration:.1f} s"
        )

    async def _teleop(self, v: float, steer: float, duration_s: float) -> None:
        base = self.dev.base
        period = self.cfg.rolling_base.command_period_s
        try:
            await asyncio.wait_for(base.enable(), 1.0)
            end = time.monotonic() + duration_s
            while time.monotonic() < end:
                await asyncio.wait_for(base.command(v, steer), 1.0)
                await asyncio.sleep(period)
        except (DriverError, TimeoutError) as exc:
            log.warning("teleop stopped", error=str(exc))
        finally:
            with contextlib.suppress(DriverError, TimeoutError):
                await asyncio.wait_for(base.command(0.0, 0.0), 1.0)

    # ------------------------------------------------------------------ the run

    def _publish_scene(self) -> None:
        defects = [d.position_e for d in self._defects]
        self.bus.publish(
            "mission/scene", mission_scene(time.time_ns(), self.plan, self._track, defects)
        )

    async def run(self) -> MissionOutcome:
        """Devices up, plan recorded, mission started (or waiting), until it finishes."""
        self.bus.publish("mission/plan", self.plan)
        self._publish_scene()
        async with asyncio.TaskGroup() as tg:
            self._tg = tg
            device_tasks = [tg.create_task(c, name=n) for n, c in self.dev.runners()]
            monitor = tg.create_task(self._monitor(), name="mission-monitor")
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
                    await self._retract(segment="rest")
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
        step_was_arm = self._arm_may_be_out() and not self._finished.is_set()
        await self._cancel_step()
        for t in list(self._side_tasks):
            t.cancel()
        if step_was_arm:
            await self._retract_before_exit()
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
        first = next((f for f in self._faults if not f.kind.startswith("operator")), None)
        if not success and first is not None:
            reason += f" (after {first.kind} in phase {first.phase}: {first.detail})"
        summary = RunSummary(
            success=success,
            reason=reason,
            phases=[
                PhaseSummary(
                    index=t.index,
                    name=t.name,
                    kind=t.kind,
                    state=t.state,
                    duration_s=round((t.ended_s or self._elapsed()) - t.started_s, 3),
                )
                for t in self._timings
            ],
            distance_flown_m=round(self._odo.flown_m, 3),
            distance_rolled_m=round(self._odo.rolled_m, 3),
            energy_j=round(self._energy_j(), 1),
            defects=list(self._defects),
            faults=list(self._faults),
            drops=self.bus.total_drops,
            base_commands_unanswered=self.base_commands_unanswered,
            arm_out=self.state.facts.arm_out,
            duration_s=round(self._elapsed(), 3),
        )
        self._publish_scene()
        self.bus.publish("mission/summary", summary)
        return MissionOutcome(success, reason, summary)

    def _energy_j(self) -> float:
        """Eq. 25 on what was actually flown and rolled (the planner's e_roll and ratio)."""
        p = self.scenario.planner
        e_roll = p.e_roll_j_per_m
        return self._odo.flown_m * e_roll * p.e_fly_over_e_roll + self._odo.rolled_m * e_roll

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
                    await self._takeoff(phase)
                case SegmentKind.FLY:
                    await self._fly(phase)
                case SegmentKind.LAND:
                    await self._land(phase)
                case SegmentKind.ROLL:
                    await self._roll(phase)
                case SegmentKind.INSPECT:
                    await self._inspect(phase)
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
                        await self._retract()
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

    # -- flight

    def _yaw_ned(self, phase: tm.Phase) -> float:
        yaw_deg = phase.segment.yaw_deg
        if yaw_deg is None:
            est = self._estimate()
            return yaw_enu_to_ned(est.rpy_rad[2] if est else 0.0)
        return yaw_enu_to_ned(math.radians(yaw_deg))

    async def _takeoff(self, phase: tm.Phase) -> None:
        ap = self.dev.autopilot
        if ap.armed and self._airborne():
            # The take-off went on while the mission was suspended (a link lost mid-climb):
            # never command another in the air; let a climb under way finish.
            log.info("take-off: already in the air", phase=phase.index, mode=ap.flight_mode)
            if ap.flight_mode == "TAKEOFF":
                await ap.wait_takeoff_complete(phase.timeout_s)
            return
        est = self._require_estimate()
        wps = phase.segment.waypoints_e
        target_z = wps[-1][2] if wps and not phase.return_home else est.position_e[2] + 0.75
        if phase.return_home and wps:
            target_z = max(target_z, wps[-1][2])
        altitude = max(target_z - self.home_e[2], 0.5)
        await self.dev.autopilot.takeoff(altitude, timeout_s=phase.timeout_s)

    async def _fly(self, phase: tm.Phase) -> None:
        ap = self.dev.autopilot
        est = self._require_estimate()
        wps = phase.segment.waypoints_e
        pts = [est.position_e, *wps[1:]]
        if phase.return_home and wps:
            # Straight up to the return height first, then level (PX4's RTL shape): a
            # diagonal from an array's take-off point towards home can clip the array.
            x, y, z = est.position_e
            pts = [est.position_e, (x, y, max(z, wps[0][2])), *wps]
        elif len(pts) < 2 or math.dist(est.position_e, wps[0]) > FLY_REJOIN_M:
            # Away from the segment's start (a take-off held low by a failsafe, say): go
            # there first rather than cut the corner below the planned path.
            pts = [est.position_e, *wps]
        follower = PolylineFollower(pts, self.cfg.mission.cruise_speed_m_s)
        yaw = self._yaw_ned(phase)
        ap.set_position_setpoint_ned(*enu_to_ned(est.position_e, self.home_e), yaw)
        try:
            await ap.start_offboard()
        except CommandRejected as exc:
            raise OffboardRefused(f"offboard refused: {exc}") from exc
        period = 1.0 / FLY_RATE_HZ
        t0 = time.monotonic()
        end = follower.end
        lost_since: float | None = None
        while True:
            t = time.monotonic() - t0
            carrot = follower.at_time(t)
            ap.set_position_setpoint_ned(*enu_to_ned(carrot, self.home_e), yaw)
            now = self._estimate()
            if t >= follower.duration_s and now is not None:
                d = math.dist(now.position_e, end)
                speed = math.hypot(*now.velocity_e)
                if d < ARRIVAL_TOLERANCE_M and speed < 0.2:
                    return
            if ap.offboard_engaged or t < 0.5:
                lost_since = None
            elif ap.link_ok and not ap.pilot_in_control:
                # Out of offboard with the link up and no pilot: give the monitor a moment to
                # name a cause (link, pilot, watchdog) before failing the phase.
                lost_since = lost_since if lost_since is not None else time.monotonic()
                if time.monotonic() - lost_since > 1.0:
                    raise PhaseError(f"offboard left during the flight (mode {ap.flight_mode})")
            await asyncio.sleep(period)

    async def _land(self, phase: tm.Phase) -> None:
        await self.dev.autopilot.land(timeout_s=phase.timeout_s)
        est = self._require_estimate()
        if phase.array is not None:
            arr = self.arrays[phase.array]
            p = point_e_to_p(est.position_e, arr.origin_e, math.radians(arr.yaw_deg))
            inside = -0.05 <= p[0] <= arr.length_m + 0.05
            if not inside or abs(p[1]) > arr.half_width_m():
                raise PhaseError(f"landed off {phase.array} (x_P {p[0]:.2f}, y_P {p[1]:.2f} m)")
            tel = self.dev.base.telemetry
            if tel is not None and tel.airborne:
                raise PhaseError(f"the rolling base does not sense {phase.array} under it")

    # -- rolling

    def _base_pose(self, array: PipeArray) -> tuple[BasePose | None, float, float]:
        est = self._estimate()
        if est is None:
            return None, math.inf, math.inf
        pose = base_pose_in_array(
            est.position_e, est.rpy_rad[2], array.origin_e, math.radians(array.yaw_deg)
        )
        return pose, est.fix_age_s, est.attitude_age_s

    async def _roll(self, phase: tm.Phase) -> None:
        seg = phase.segment
        assert phase.array is not None
        array = self.arrays[phase.array]
        wps_p = seg.waypoints_p or [
            tuple(point_e_to_p(w, array.origin_e, math.radians(array.yaw_deg)))
            for w in seg.waypoints_e
        ]
        if len(wps_p) < 2 or seg.length_m == 0.0:
            return  # the plan lands on the point: nothing to roll
        pose, _, _ = self._base_pose(array)
        psi = pose.psi_rad if pose is not None else 0.0
        waypoints = [Waypoint(float(w[0]), float(w[1]), psi) for w in wps_p[1:]]
        follower = WaypointFollower(BaseGains.from_config(self.cfg.base_control, self.cfg.robot))
        follower.set_path(waypoints, array_length_m=array.length_m, start=pose)
        base = self.dev.base
        await asyncio.wait_for(base.enable(), 1.0)
        period = 1.0 / self.cfg.base_control.rate_hz
        # A DRIVE the board did not acknowledge in time is sent again next period anyway;
        # only a board silent for well past its own command timeout (it has stopped the
        # rollers by then) fails the roll.
        unanswered_limit = max(
            UNANSWERED_DRIVES_LIMIT, math.ceil(self.cfg.rolling_base.firmware_timeout_s / period)
        )
        last = time.monotonic()
        unanswered = 0
        n = 0
        try:
            while True:
                now = time.monotonic()
                dt, last = now - last, now
                pose, fix_age, att_age = self._base_pose(array)
                tel = base.telemetry
                at_end = tel.at_array_end if tel is not None else False
                if (
                    follower.state is FollowerState.STOPPED
                    and follower.stop_reason
                    in (
                        StopReason.LOST_FIX,
                        StopReason.STALE_TELEMETRY,
                    )
                    and fix_age <= self.cfg.base_control.fix_timeout_s
                ):
                    follower.resume()
                cmd = follower.step(
                    pose, dt, fix_age_s=fix_age, yaw_age_s=att_age, at_array_end=at_end
                )
                try:
                    await asyncio.wait_for(base.command(cmd.v_ref_m_s, cmd.gamma_ref_rad), 1.0)
                    unanswered = 0
                except TimeoutError as exc:  # the driver's DeviceTimeout is one
                    self.base_commands_unanswered += 1
                    unanswered += 1
                    log.warning("roll: drive unanswered", error=str(exc), in_a_row=unanswered)
                    if unanswered >= unanswered_limit:
                        raise PhaseError(
                            f"the rolling base left {unanswered} drive commands in a row "
                            f"unanswered: {exc}"
                        ) from exc
                if tel is not None:
                    self._odo.rolled_m += abs(tel.roller_speed_m_s) * dt
                n += 1
                if pose is not None and n % 2 == 0:
                    wp = follower.path[min(follower.waypoint_index, len(follower.path) - 1)]
                    self.bus.publish(
                        "base/state",
                        BaseSample(
                            array=array.name,
                            x_p=pose.x_m,
                            y_p=pose.y_m,
                            psi_rad=pose.psi_rad,
                            x_ref_p=wp.x_m,
                            y_ref_p=wp.y_m,
                            v_ref_m_s=cmd.v_ref_m_s,
                            gamma_ref_rad=cmd.gamma_ref_rad,
                            e_p_m=follower.e_p,
                        ),
                    )
                if follower.state is FollowerState.ARRIVED:
                    if follower.stop_reason is StopReason.GOAL_OFFSET and pose is not None:
                        goal = follower.path[-1]
                        log.warning(
                            "roll: at the goal along the pipes, off it across",
                            offset_m=round(pose.y_m - goal.y_m, 3),
                            tolerance_m=self.cfg.base_control.lateral_tolerance_m,
                        )
                        self._say(
                            f"roll: at x_P {pose.x_m:.2f} m, {pose.y_m - goal.y_m:+.3f} m across"
                            " from the goal: the arm's guide takes up the offset"
                        )
                    return
                if (
                    follower.state is FollowerState.STOPPED
                    and follower.stop_reason is StopReason.END_OF_ARRAY
                ):
                    raise PhaseError(f"the base stopped at the end of {array.name}")
                # an unanswered command has already waited out its reply timeout
                await asyncio.sleep(period if unanswered == 0 else 0.0)
        finally:
            with contextlib.suppress(DriverError, TimeoutError):
                await asyncio.wait_for(base.command(0.0, 0.0), 0.5)

    # -- the arm

    async def _run_motion(
        self,
        gen: TrajectoryGenerator,
        segment: str,
        on_period: Callable[[ArmJoints, Vec], Coroutine[Any, Any, None]] | None = None,
        inspection_point: str | None = None,
    ) -> ArmJoints:
        """Stream one trajectory at the arm rate; raise ArmError on a trip or servo fault."""
        cfg = self.cfg.arm_control
        motion = ArmMotion(gen, CollisionDetector.from_config(self.kin, cfg))
        period = 1.0 / cfg.rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        t0 = next_t
        measured = ArmJoints()
        while True:
            reading = await self.arm.read()
            measured = reading.joints
            if reading.faults:
                joint, text = next(iter(reading.faults.items()))
                raise ArmError(f"servo fault on {joint}: {text}")
            step = motion.step(measured, reading.overloads)
            if step.goals is not None:
                await self.arm.send(step.goals, step.playtime_s)
            meas = step.r_measured_0
            if meas is None:  # the period after the last goal: no detector sample
                meas = self.kin.fk_joints(measured)
            if step.r_ref_0 is not None:
                ref = step.r_ref_0
                self.bus.publish(
                    "arm/tcp",
                    TcpSample(
                        t_s=loop.time() - t0,
                        reference_0=(float(ref[0]), float(ref[1]), float(ref[2])),
                        measured_0=(float(meas[0]), float(meas[1]), float(meas[2])),
                        error_m=step.epsilon_tcp_m,
                        segment=segment,
                        inspection_point=inspection_point,
                    ),
                )
            if step.trip is not None:
                t = step.trip
                raise ArmTripped(
                    f"{t.reason}: TCP error {t.epsilon_tcp_m * 1000:.0f} mm at {t.t_s:.2f} s"
                    + (f" (overloaded {', '.join(t.overloaded)})" if t.overloaded else "")
                )
            if on_period is not None:
                await on_period(measured, meas)
            if step.state is MotionState.DONE:
                return measured
            next_t += period
            delay = next_t - loop.time()
            if delay < 0:
                next_t = loop.time()
                delay = 0
            await asyncio.sleep(delay)

    async def _inspect(self, phase: tm.Phase) -> None:
        assert phase.array is not None
        array = self.arrays[phase.array]
        ip = next(
            (p for p in self.scenario.inspection_points if p.name == phase.inspection_point),
            None,
        )
        gap = ip.gap if ip is not None else 0
        est = self._require_estimate()
        pose = base_pose_in_array(
            est.position_e, est.rpy_rad[2], array.origin_e, math.radians(array.yaw_deg)
        )
        await self.arm.recover()
        reading = await self.arm.read()
        cfg = self.cfg.arm_control
        try:
            # Tens of ms of IK: off the loop, or the 50 Hz tasks stall for it.
            motions = await asyncio.to_thread(
                inspection_motions,
                cfg,
                self.kin,
                reading.joints,
                pose.y_m,
                pose.psi_rad,
                gap_centre_y_p(array, gap),
                self.opt.deploy_leg_s,
            )
        except ValueError as exc:
            raise PhaseError(f"cannot reach gap {gap} of {array.name}: {exc}") from exc
        self._say(
            f"inspect {phase.inspection_point}: guide to gap {gap} (d0 {motions.d0:+.3f} m), deploy"
        )
        self._deployed = motions
        self._current_inspect = phase
        await self._run_motion(motions.deploy, "deploy", inspection_point=phase.inspection_point)
        defect = _Defect()
        found: list[_Defect] = []

        async def probe(measured: ArmJoints, tcp_0: Vec) -> None:
            sample = await asyncio.wait_for(
                self.dev.micro.read_probe(), self.arm.deadline_s("microservo", 1)
            )
            here = self._estimate() or est
            tcp_e = point_0_to_e(tcp_0, here.position_e, here.rpy_rad, cfg.arm_base_b_m)
            p: Vec3 = (float(tcp_e[0]), float(tcp_e[1]), float(tcp_e[2]))
            if sample.contact and sample.reading >= PROBE_THRESHOLD:
                if defect.peak == 0.0:
                    defect.first_e = p
                defect.last_e = p
                if sample.reading > defect.peak:
                    defect.peak, defect.peak_e = sample.reading, p
            elif defect.peak > 0.0:
                found.append(_Defect(defect.peak, defect.peak_e, defect.first_e, defect.last_e))
                defect.peak = 0.0

        self._say(f"inspect {phase.inspection_point}: contour tracking")
        end = await self._run_motion(
            motions.contour, "contour", probe, inspection_point=phase.inspection_point
        )
        if defect.peak > 0.0:
            found.append(defect)
        for d in found:
            self._defect_found(array, d)
        self._say(f"inspect {phase.inspection_point}: retrieve ({len(found)} defect(s))")
        await self._run_motion(
            await asyncio.to_thread(motions.retrieve, self.kin, cfg, end),
            "retrieve",
            inspection_point=phase.inspection_point,
        )
        self._deployed = None

    def _defect_found(self, array: PipeArray, d: _Defect) -> None:
        p = point_e_to_p(d.peak_e, array.origin_e, math.radians(array.yaw_deg))
        pipe = min(range(array.n_pipes), key=lambda k: abs(p[1] - array.pipe_offset_y(k)))
        span = math.dist(d.first_e, d.last_e)
        # The probe stands off the surface: mark the surface point under it, on that pipe.
        r = array.pipe_diameter_m / 2
        axis_y, axis_z = array.pipe_offset_y(pipe), -r
        dy, dz = p[1] - axis_y, p[2] - axis_z
        n = math.hypot(dy, dz) or 1.0
        on_surface = (float(p[0]), axis_y + dy * r / n, axis_z + dz * r / n)
        q = point_p_to_e(on_surface, array.origin_e, math.radians(array.yaw_deg))
        self.submit(
            tm.DefectFound(
                position_e=(float(q[0]), float(q[1]), float(q[2])),
                array=array.name,
                pipe=pipe,
                kind="defect",
                size_m=round(max(span, 0.005), 4),
                reading=d.peak,
            )
        )

    async def _retract(self, segment: str = "retrieve") -> None:
        """Back to rest along the deploy path, trying again while a chain does not answer.

        The rule: a try that fails on the chains (silent, a latched fault) is repeated every
        RETRACT_RETRY_PERIOD_S, each from where the arm then is on its way back, until
        ``retract_retry_s`` has passed since the first; then ArmError (arm out). A collision
        is not retried. The command's own timeout (task manager: ``retract_timeout_s``) is
        ``command_timeout_s + retract_retry_s``: the last try's move fits in it.
        """
        cfg = self.cfg.arm_control
        retry_s = self.cfg.mission.retract_retry_s
        loop = asyncio.get_running_loop()
        give_up = loop.time() + retry_s
        frames: list[Keyframe] | None = None
        tries = 0
        self._retracting = True
        try:
            while True:
                tries += 1
                try:
                    await self.arm.recover()
                    q = (await self.arm.read()).joints
                    if frames is None:
                        frames = self._way_back(q)
                        if frames is None:
                            break  # at rest
                    else:  # interrupted on the way: go on from the leg it had reached
                        frames = resume_path(frames, q) or [Keyframe("start", q, 0.0), *frames[1:]]
                    gen = await asyncio.to_thread(joint_trajectory, self.kin, cfg, frames)
                    await self._run_motion(gen, segment)
                    break
                except NoWayBack as exc:  # not the chains: trying again changes nothing
                    raise ArmError(f"{tm.ARM_OUT}: {exc}") from exc
                except (DriverError, TimeoutError) as exc:  # ArmError is a DriverError
                    if loop.time() >= give_up:
                        raise ArmError(
                            f"still no answer after {tries} tries in {retry_s:.0f} s: {exc}"
                        ) from exc
                    if tries == 1:
                        self._say(f"retract: {exc}; trying again for up to {retry_s:.0f} s")
                    log.warning("retract: trying again", error=str(exc), tries=tries)
                    await asyncio.sleep(RETRACT_RETRY_PERIOD_S)
            if tries > 1:
                self._say(f"retract: the arm is at rest (after {tries} tries)")
            self._deployed = None
        finally:
            self._retracting = False

    def _way_back(self, q: ArmJoints) -> list[Keyframe] | None:
        """This inspection's deploy backwards from the leg the arm is on (from the contour:
        back through the gap pose), or, with none known, the deploy path ``q`` is on."""
        if self._deployed is not None:
            frames = self._deployed.deploy_frames
            return resume_path(retrieve_sequence(frames), q) or retrieve_sequence(frames, start=q)
        return way_back(self.cfg.arm_control, self.kin, q, self.opt.deploy_leg_s)

    def _arm_may_be_out(self) -> bool:
        return self._deployed is not None or self._retracting

    async def _retract_before_exit(self) -> None:
        """Stopping (SIGTERM) with the arm out: retract first, within ``stop_retract_s``."""
        budget = self.cfg.mission.stop_retract_s
        self._say(f"stopping: retracting the arm first (up to {budget:.0f} s)")
        t0 = time.monotonic()
        try:
            async with asyncio.timeout(budget):
                await self._retract()
            self._say(f"stopping: the arm is at rest ({time.monotonic() - t0:.1f} s)")
        except (DriverError, TimeoutError, ArmTripped) as exc:
            self._say(f"stopping with the {tm.ARM_OUT}: {exc or 'retract timed out'}")

    async def _wait_arm_at_rest(self, retract: bool) -> None:
        """Found out at start-up: carry on once it rests. With a way back that failed on the
        chains, try it again now and then (idle on the ground, nothing else moves); with
        none, only read: the operator is bringing it to rest by hand."""
        while True:
            await asyncio.sleep(ARM_AT_REST_POLL_S)
            try:
                if retract:
                    async with asyncio.timeout(self.task_config.retract_timeout_s):
                        await self._retract(segment="rest")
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
        f = marked.found
        phase = (
            self.phases[marked.phase]
            if marked.phase is not None and marked.phase < len(self.phases)
            else None
        )
        msg = DefectMarked(
            inspection_point=(phase.inspection_point if phase else None) or "",
            array=f.array or "",
            pipe=f.pipe if f.pipe is not None else -1,
            position_e=f.position_e,
            kind=f.kind,
            size_m=f.size_m or 0.0,
            reading=f.reading or 0.0,
        )
        self._defects.append(msg)
        self.bus.publish("mission/defect", msg)
        self._say(
            f"defect {marked.number} marked on {msg.array} pipe {msg.pipe} at "
            f"({f.position_e[0]:.2f}, {f.position_e[1]:.2f}, {f.position_e[2]:.2f}) m, "
            f"reading {msg.reading:.2f}"
        )

    # ------------------------------------------------------------------ monitoring

    def _estimate(self) -> Estimate | None:
        return estimate(self.dev.autopilot, self.dev.station, self.home_e)

    def _require_estimate(self) -> Estimate:
        est = self._estimate()
        if est is None:
            raise PhaseError("no position from the autopilot yet")
        return est

    def _airborne(self) -> bool:
        return self.dev.autopilot.landed_state in ("IN_AIR", "TAKING_OFF", "LANDING")

    async def _monitor(self) -> None:
        ap = self.dev.autopilot
        st = self.dev.station
        period = 1.0 / MONITOR_HZ
        last_report: tuple[bool, bool] | None = None
        link_ok = True
        restored_ns = 0
        pilot = False
        fix_ok = True
        had_fix = False
        battery_low = False
        fence = False
        n = 0
        ws_min, ws_max = self.scenario.workspace_min_e, self.scenario.workspace_max_e
        while True:
            await asyncio.sleep(period)
            n += 1
            est = self._estimate()
            if est is not None:
                st.set_attitude(*est.rpy_rad)
            if not ap.link_ok and link_ok and self._connected_once():
                link_ok = False
                self.submit(tm.LinkLost())
            report = (ap.armed, self._airborne())
            if ap.link_ok and not link_ok:
                # Report the link back only with telemetry sent after it returned: the
                # machine judges the interrupted step from these facts.
                restored_ns = restored_ns or time.monotonic_ns()
                if _fresh_since(ap, restored_ns) or (
                    time.monotonic_ns() - restored_ns > LINK_FRESH_TELEMETRY_S * 1e9
                ):
                    link_ok = True
                    restored_ns = 0
                    last_report = report
                    self.submit(tm.LinkRestored(*report))
            if link_ok and ap.link_ok and report != last_report:
                last_report = report
                self.submit(tm.VehicleReport(*report))
            if ap.pilot_in_control and not pilot:
                pilot = True
                self.submit(tm.PilotTakeover(f"flight mode {ap.flight_mode}"))
            elif not ap.pilot_in_control:
                pilot = False
            age = fix_age_s(st)
            good = age <= 1.0 and st.latest_fix is not None and st.latest_fix.quality == "good"
            had_fix = had_fix or good
            if had_fix and fix_ok and not good and age > 1.0:
                fix_ok = False
                q = st.latest_fix.quality if st.latest_fix is not None else "none"
                self.submit(tm.FixLost(f"last good fix {age:.1f} s ago (quality {q})"))
            elif good and not fix_ok:
                fix_ok = True
                self.submit(tm.FixRestored())
            frac = ap.battery_fraction
            if (
                not battery_low
                and math.isfinite(frac)
                and frac < self.cfg.mission.low_battery_fraction
            ):
                battery_low = True
                self.submit(tm.LowBattery(frac))
            if est is not None:
                p = est.position_e
                outside = any(p[i] < ws_min[i] - 0.5 or p[i] > ws_max[i] + 0.5 for i in range(3))
                nfz = next(
                    (
                        z.name
                        for z in self.scenario.no_fly
                        if all(z.min_e[i] <= p[i] <= z.max_e[i] for i in range(3))
                    ),
                    None,
                )
                if (outside or nfz) and not fence:
                    fence = True
                    where = f"inside no-fly zone {nfz}" if nfz else "outside the workspace"
                    self.submit(
                        tm.GeofenceBreach(f"at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m, {where}")
                    )
                self._publish_vehicle(est, n)
            tel = self.dev.base.telemetry
            if tel is not None and tel.steering_fault and self.state.mode in tm.ACTIVE_MODES:
                cur = self.state.current
                if isinstance(cur, tm.Phase) and cur.kind is SegmentKind.ROLL:
                    self.submit(
                        tm.ServoFault(
                            "steering", f"DRS-0402 status 0x{tel.steering_status_error:02x}"
                        )
                    )

    def _connected_once(self) -> bool:
        return self.dev.autopilot.position is not None

    def _publish_vehicle(self, est: Estimate, n: int) -> None:
        airborne = self._airborne()
        on_array = self.state.facts.on_array
        if airborne and self._odo.last_air_e is not None:
            self._odo.flown_m += math.dist(self._odo.last_air_e, est.position_e)
        self._odo.last_air_e = est.position_e if airborne else None
        phase = self.state.current_phase if self._mission_t0 is not None else None
        if n % 5 == 0 and (not self._track or math.dist(self._track[-1], est.position_e) > 0.05):
            self._track.append(est.position_e)
        if n % 20 == 0:
            self._publish_scene()
        self.bus.publish(
            "vehicle/state",
            VehicleSample(
                position_e=est.position_e,
                velocity_e=est.velocity_e,
                rpy_rad=est.rpy_rad,
                mode="air" if airborne else ("array" if on_array else "ground"),
                array=None if airborne else on_array,
                phase=phase.index if phase is not None else None,
                source="total_station" if est.source == "total_station" else "autopilot",
            ),
        )
        if n % 2 == 0:
            t = time.time_ns()
            self.bus.publish("vehicle/pose", body_pose(t, est.position_e, est.rpy_rad))
            self.bus.publish(
                "tf", body_frames(t, est.position_e, est.rpy_rad, self.cfg.arm_control.arm_base_b_m)
            )

    # ------------------------------------------------------------------ reporting

    def _elapsed(self) -> float:
        t0 = self._mission_t0 if self._mission_t0 is not None else self._t0
        return time.monotonic() - t0

    def _say(self, text: str) -> None:
        log.info(text)
        if self.opt.console is not None:
            stamp = _clock(self._elapsed())
            self.opt.console(
                f"[{stamp if self._mission_t0 is not None else 'setup ' + stamp}] {text}"
            )

    def _note_transition(self, before: tm.MissionState, event: tm.Event) -> None:
        after = self.state
        now = self._elapsed()
        b, a = before.current, after.current
        moved = (before.cursor, before.epoch, before.mode) != (
            after.cursor,
            after.epoch,
            after.mode,
        )
        if not moved:
            return
        # A phase ends when the program moves past it or the mode leaves the active ones.
        if isinstance(b, tm.Phase) and self._timings and self._timings[-1].ended_s is None:
            t = self._timings[-1]
            if t.index == b.index and (
                a is not b or after.mode not in tm.ACTIVE_MODES or after.epoch != before.epoch
            ):
                done = isinstance(event, tm.PhaseDone)
                t.ended_s = now
                if done:
                    t.state = "done"
                elif after.mode in tm.TERMINAL_MODES:
                    t.state = "aborted"
                elif isinstance(event, _OWN_FAILURES):
                    t.state = "failed"
                else:  # a failsafe or the operator stopped it; it may start again
                    t.state = "interrupted"
                self._publish_phase(b, t.state, now, "" if done else after.reason)
                if done:
                    took = t.ended_s - t.started_s
                    self._say(f"{self._phase_label(b)}: done in {took:.1f} s")
        if (
            isinstance(a, tm.Phase)
            and after.mode in tm.ACTIVE_MODES
            and (not self._timings or self._timings[-1].ended_s is not None)
        ):
            self._timings.append(PhaseTiming(a.index, a.title, a.kind.value, now))
            self._publish_phase(a, "started", now, "")
            self._say(
                f"{self._phase_label(a)}: waiting for {a.waits_for} (ETA {_clock(self._eta_s())})"
            )
        self._fault_for(before, after, event)

    def _phase_label(self, p: tm.Phase) -> str:
        """``phase 3/13 <title>``; the return flight's phases are not in the plan's count."""
        n = len(self.phases)
        return f"phase {p.index + 1}/{n} {p.title}" if p.index < n else p.title

    _FAULT_KINDS: ClassVar[dict[type, str]] = {
        tm.LinkLost: "link_lost",
        tm.PilotTakeover: "pilot_takeover",
        tm.FixLost: "fix_lost",
        tm.OffboardRejected: "offboard_rejected",
        tm.ArmCollision: "arm_collision",
        tm.ServoFault: "servo_fault",
        tm.LowBattery: "low_battery",
        tm.GeofenceBreach: "geofence",
        tm.Timeout: "phase_timeout",
        tm.PhaseFailed: "phase_failed",
        tm.CommandFailed: "command_failed",
    }

    def _fault_for(self, before: tm.MissionState, after: tm.MissionState, event: tm.Event) -> None:
        """Record a failsafe or failure (whatever mode it leads to); narrate the rest."""
        kind = self._FAULT_KINDS.get(type(event))
        if kind is None:
            if after.mode is tm.Mode.COMPLETED:
                self._say("mission completed")
            elif after.mode is tm.Mode.PAUSED:
                self._say("paused by the operator")
            elif after.mode is not before.mode and after.reason:
                self._say(f"{after.mode.value}: {after.reason}")
            return
        if isinstance(event, tm.PhaseFailed | tm.CommandFailed | tm.Timeout) and (
            after.epoch == before.epoch and after.mode is before.mode
        ):
            return  # stale: the machine ignored it
        phase = before.current_phase
        detail = getattr(event, "detail", "") or getattr(event, "reason", "") or after.reason
        if isinstance(event, tm.Timeout):
            detail = f"{after.reason or 'timed out'}"
        fault = Fault(
            kind=kind,
            phase=phase.index if phase else None,
            safe_state=after.mode.value,
            detail=str(detail),
        )
        self._faults.append(fault)
        self.bus.publish("mission/fault", fault)
        self._say(f"{kind}: {detail} → {after.mode.value}")

    def _publish_phase(self, phase: tm.Phase, state: str, now: float, detail: str) -> None:
        self.bus.publish(
            "mission/phase",
            PhaseChange(
                index=phase.index,
                total=len(self.phases),
                name=phase.title,
                kind=phase.kind.value,
                state=state,
                array=phase.array,
                # The plan tags every segment with its sub-path's goal; only a roll to the
                # point and its inspection are "at" it.
                inspection_point=phase.inspection_point
                if phase.kind in (SegmentKind.ROLL, SegmentKind.INSPECT)
                else None,
                detail=detail,
                elapsed_s=round(now, 3),
            ),
        )

    def _report_state(self) -> None:
        text = tm.describe(self.state)
        if text != self._last_described:
            self._last_described = text
            if self.opt.on_status is not None:
                self.opt.on_status(text)

    def expected_phase_s(self, phase: tm.Phase) -> float:
        m = self.cfg.mission
        seg = phase.segment
        length = seg.length_m or sum(
            math.dist(a, b) for a, b in zip(seg.waypoints_e, seg.waypoints_e[1:], strict=False)
        )
        match phase.kind:
            case SegmentKind.FLY:
                return length / m.cruise_speed_m_s + 2.0
            case SegmentKind.ROLL:
                return length / m.roll_speed_m_s + 1.0
            case SegmentKind.INSPECT:
                c = self.cfg.arm_control
                return 8 * self.opt.deploy_leg_s + c.contour_t_c_s + 2.0
            case _:  # take-off, land: PX4's climb / descent rates with its own checks
                return length / 0.8 + 1.0

    def _eta_s(self) -> float:
        """Time left: the expected durations of the phases still to run."""
        s = self.state
        remaining = [p for p in s.program[s.cursor :] if isinstance(p, tm.Phase)]
        total = sum(self.expected_phase_s(p) for p in remaining) + 1.0 * sum(
            1 for p in s.program[s.cursor :] if isinstance(p, tm.Command)
        )
        if self._timings and self._timings[-1].ended_s is None:
            total -= min(
                self._elapsed() - self._timings[-1].started_s,
                self.expected_phase_s(remaining[0]) if remaining else 0.0,
            )
        return max(total, 0.0)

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
            where = (
                f"phase {p.phase_index + 1}/{p.phase_count} {p.title}"
                if p.phase_index is not None and p.phase_index < p.phase_count
                else (p.title or p.mode.value)
            )
            est = self._estimate()
            pos = (
                f" at ({est.position_e[0]:.2f}, {est.position_e[1]:.2f}, {est.position_e[2]:.2f})"
                if est
                else ""
            )
            self.opt.console(
                f"[{_clock(self._elapsed())}] {p.mode.value} {where}{pos}: waiting for "
                f"{p.waiting_for or '—'}; ETA {_clock(self._eta_s())}"
            )


def _clock(seconds: float) -> str:
    s = max(0, round(seconds))
    return f"{s // 60:d}:{s % 60:02d}"
