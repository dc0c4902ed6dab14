"""The arm as the mission uses it: the two servo chains behind one joint-space interface.

``ArmIo`` reads the six joints and sends goals over the HerkuleX chain (shoulder
pitch, shoulder yaw, elbow) and the micro-servo chain (wrist roll, wrist pitch,
linear guide), both with timeouts. ``inspection_motions`` turns an inspection
point into the three trajectories of §III-C (deploy, contour, retrieve); the
controllers are pure, this module only glues them to the chains.
"""

from __future__ import annotations

import asyncio
import functools
import math
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from drivers.common.errors import DriverError
from drivers.herkulex.client import HerkulexBus
from drivers.microservo.client import MicroServoBus
from pipebotd.config.models import ArmControl
from pipebotd.config.scenario import PipeArray
from pipebotd.control.arm import (
    ArmGeometry,
    ArmJoints,
    ArmKinematics,
    gap_centre_y_0,
    guide_travel_to_gap,
)
from pipebotd.control.contour import PipeContour
from pipebotd.control.deploy import (
    DeployPoses,
    JointPath,
    Keyframe,
    arm_clear_above,
    deploy_sequence,
    retrieve_sequence,
)
from pipebotd.control.trajectory import (
    TrajectoryGenerator,
    limits_from_config,
    timing_from_config,
)

T = TypeVar("T")

HERKULEX_JOINTS = ("shoulder_pitch", "shoulder_yaw", "elbow")
MICRO_JOINTS = ("wrist_roll", "wrist_pitch", "linear_guide")


class ArmError(DriverError):
    """The arm cannot do what the inspection needs (unreachable gap, servo fault, timeout)."""


@dataclass(frozen=True)
class ArmReading:
    joints: ArmJoints
    overloads: dict[str, bool]
    faults: dict[str, str]
    """Joint → a description of the servo's latched fault (empty: healthy)."""


class ArmIo:
    """Both chains as six joints; every call's deadline derived from the chains' budgets.

    Each chain's engine knows the longest one request can take
    (:meth:`~drivers.common.transaction.Transactor.worst_case_s`: 0.45 s on the HerkuleX
    chain, 0.35 s on the micro-servo chain at the defaults). A call's deadline on a chain
    is the number of requests it queues there, counting those of the calls running beside
    it, plus one for the event loop's own latency (the engine's bound is in loop time;
    a loaded loop wakes each of its timers late), times that worst case, so it can never
    cut a request short that the engine would still answer or call silent.
    ``io_timeout_s`` is only a floor.
    """

    HERKULEX_PER_READ = len(HERKULEX_JOINTS)
    """A read queues three position reads on the HerkuleX chain (their ACKs carry each
    servo's status error and detail: no STAT is needed beside them)."""
    MICRO_PER_READ = len(MICRO_JOINTS)
    """At most three on the micro-servo chain: one SYNC_READ where the boards speak v1.2
    (learnt at :meth:`torque_on`), else one READ_STATE per board; the deadline takes the
    larger count, so it holds for either."""

    def __init__(
        self, herkulex: HerkulexBus, micro: MicroServoBus, io_timeout_s: float = 0.0
    ) -> None:
        self.herkulex = herkulex
        self.micro = micro
        self.io_timeout_s = io_timeout_s

    def deadline_s(self, chain: str, requests: int) -> float:
        """The outer deadline for ``requests`` queued on ``chain`` (never below the floor)."""
        bus = self.herkulex if chain == "herkulex" else self.micro
        return max(self.io_timeout_s, (requests + 1) * bus.worst_case_s())

    @property
    def read_deadline_s(self) -> float:
        """The longest :meth:`read` can take before it raises."""
        return max(
            self.deadline_s("herkulex", self.HERKULEX_PER_READ),
            self.deadline_s("microservo", self.MICRO_PER_READ),
        )

    async def torque_on(self) -> None:
        hx = [self.herkulex.joint_id(n) for n in HERKULEX_JOINTS]
        ms = [self.micro.joint_addr(n) for n in MICRO_JOINTS]
        await self._timed(lambda: self.herkulex.torque(hx, "on"), "herkulex", len(hx))
        # (a PING per board not yet known: its protocol version decides SYNC_READ)
        await self._timed(lambda: self.micro.identify(ms), "microservo", len(ms))
        await self._timed(lambda: self.micro.torque(ms, "on"), "microservo", len(ms))

    async def first_reading(self, timeout_s: float) -> ArmReading:
        """Bring-up: torque on and a first reading, a chain silent at start-up given up to
        ``timeout_s`` to answer, as a port is given time to open. One late or lost reply
        never needs a second try (the engine retries it); only a chain silent by the
        engine's rule is tried again (an error the device reports is raised at once), and
        its fault is raised once time is up."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            try:
                await self.torque_on()
                return await self.read()
            except ArmError as exc:
                silence = isinstance(exc.__cause__, TimeoutError)  # DeviceTimeout is one
                if not silence or loop.time() + self.read_deadline_s > deadline:
                    raise

    async def recover(self) -> None:
        """Clear latched servo errors (an overload turns a HerkuleX's torque off) and torque on."""
        for n in HERKULEX_JOINTS:
            sid = self.herkulex.joint_id(n)
            await self._timed(functools.partial(self.herkulex.clear_errors, sid), "herkulex", 1)
        for n in MICRO_JOINTS:
            addr = self.micro.joint_addr(n)
            await self._timed(functools.partial(self.micro.clear_faults, addr), "microservo", 1)
        await self.torque_on()

    async def _timed(
        self, request: Callable[[], Coroutine[Any, Any, T]], chain: str, requests: int
    ) -> T:
        """A call queueing ``requests`` on one chain, under the deadline derived from them;
        every failure an ArmError naming the chain. A driver timeout here means the chain is
        silent by the engine's rule: a single late or lost reply was retried inside."""
        deadline = self.deadline_s(chain, requests)
        try:
            async with asyncio.timeout(deadline):
                return await request()  # made here: a call cancelled before it runs leaves none
        except DriverError as exc:  # DeviceTimeout included: a TimeoutError, but the driver's
            raise ArmError(f"{chain} chain: {exc}") from exc
        except TimeoutError as exc:
            raise ArmError(f"{chain} chain: no answer within {deadline:.2f} s") from exc

    @staticmethod
    def _first_error(results: Sequence[object]) -> None:
        for r in results:
            if isinstance(r, BaseException):
                raise r

    async def read(self) -> ArmReading:
        """All six joints (both chains in parallel), with one HerkuleX status per call."""
        n_hx, n_ms = self.HERKULEX_PER_READ, self.MICRO_PER_READ
        results = await asyncio.gather(
            self._timed(
                lambda: self.herkulex.read_joint_positions(HERKULEX_JOINTS), "herkulex", n_hx
            ),
            self._timed(lambda: self.micro.read_joint_states(MICRO_JOINTS), "microservo", n_ms),
            return_exceptions=True,
        )
        self._first_error(results)
        hx, ms = results
        assert isinstance(hx, dict) and isinstance(ms, dict)
        values: dict[str, float] = dict(hx)
        overloads: dict[str, bool] = {}
        faults: dict[str, str] = {}
        for name, st in ms.items():
            values[name] = st.position
            overloads[name] = st.overloaded
            if st.overloaded:
                faults[name] = f"micro-servo status 0x{st.status:04x}"
        for name in HERKULEX_JOINTS:
            # the status the position read's own ACK carried (latched errors: overload, …)
            hs = self.herkulex.last_status.get(self.herkulex.joint_id(name))
            if hs is None:
                continue
            overloads[name] = hs.overloaded
            if hs.status_error:
                faults[name] = f"HerkuleX status error 0x{hs.status_error:02x}"
        return ArmReading(ArmJoints.from_mapping(values), overloads, faults)

    async def send(self, goals: ArmJoints, playtime_s: float) -> None:
        g = goals.as_dict()
        results = await asyncio.gather(
            self._timed(
                lambda: self.herkulex.move_joints({n: g[n] for n in HERKULEX_JOINTS}, playtime_s),
                "herkulex",
                1,
            ),
            self._timed(
                lambda: self.micro.move_joints({n: g[n] for n in MICRO_JOINTS}, playtime_s),
                "microservo",
                1,
            ),
            return_exceptions=True,
        )
        self._first_error(results)

    async def stop(self) -> None:
        """Hold where the joints are (best effort: used on the way to a safe state)."""
        try:
            reading = await self.read()
            await self.send(reading.joints, 0.0448)
        except (DriverError, OSError):  # ArmError is a DriverError: best effort
            pass


def gap_centre_y_p(array: PipeArray, gap: int) -> float:
    """Y_P of the centre line of gap ``gap`` (between pipes gap and gap + 1)."""
    return (array.pipe_offset_y(gap) + array.pipe_offset_y(gap + 1)) / 2


@dataclass
class InspectionMotions:
    d0: float
    deploy_frames: list[Keyframe]
    deploy: TrajectoryGenerator
    contour: TrajectoryGenerator
    operation: ArmJoints

    def retrieve(
        self, kin: ArmKinematics, cfg: ArmControl, start: ArmJoints
    ) -> TrajectoryGenerator:
        """Back to rest from wherever the arm is: after the contour, or cut short anywhere.

        Down in the gap at its d0 (after the contour, or while rotating or unfolding) it
        retraces the deploy, each leg taking the time it took going out; anywhere else —
        lifted above the array while lifting, positioning or coming back — it goes the
        way ``rest_frames`` does, so the guide never moves with the arm down.
        """
        rest_d0 = self.deploy_frames[0].joints.linear_guide
        down_at_gap = abs(start.linear_guide - self.d0) <= 1e-3 and not arm_clear_above(
            kin, start, clear_z_0(cfg)
        )
        if down_at_gap:
            frames = retrieve_sequence(self.deploy_frames, start=start)
        else:
            leg_s = self.deploy_frames[1].duration_s  # the lift's, as going out
            frames = rest_frames(cfg, start, leg_s, home_d0=rest_d0, kin=kin) or [
                Keyframe("start", start, 0.0)
            ]
        return joint_trajectory(kin, cfg, frames)


def joint_trajectory(
    kin: ArmKinematics, cfg: ArmControl, frames: list[Keyframe]
) -> TrajectoryGenerator:
    """The keyframes streamed at the arm rate, each leg stretched to the joint limits.

    The first keyframe is where the arm is, as measured: a joint read just past its limit
    starts from the limit (``ArmKinematics.into_limits``)."""
    first = frames[0]
    frames = [Keyframe(first.name, kin.into_limits(first.joints), first.duration_s), *frames[1:]]
    return TrajectoryGenerator.joint_space(
        kin,
        JointPath(frames),
        period_s=1.0 / cfg.rate_hz,
        timing=timing_from_config(cfg),
        playtime_quantum_s=cfg.playtime_quantum_s,
        limits=limits_from_config(cfg),
    )


def kinematics(cfg: ArmControl) -> ArmKinematics:
    return ArmKinematics(ArmGeometry.from_config(cfg))


def clear_z_0(cfg: ArmControl) -> float:
    """Height in {0} the elbow and TCP must be above to be clear of the array: the pipe
    tops (the contour's axis height plus the pipe radius, its amplitude) and a link."""
    return cfg.contour_z0_m + cfg.contour_amplitude_m + cfg.link_radius_m


def inspection_motions(
    cfg: ArmControl,
    kin: ArmKinematics,
    current: ArmJoints,
    y_b_p: float,
    psi_b_rad: float,
    gap_y_p: float,
    leg_s: float,
) -> InspectionMotions:
    """Deploy (lift, guide to the gap — general Eq. 10 —, rotate, unfold) and the contour."""
    d0 = guide_travel_to_gap(y_b_p, psi_b_rad, gap_y_p, cfg.arm_base_b_m, cfg.shoulder_offset_0_m)
    half = cfg.guide_travel_m / 2
    if not -half <= d0 <= half:
        raise ArmError(f"the gap is {d0:+.3f} m along the guide, beyond its ±{half:.2f} m travel")
    # The gap's centre line where the contour's plane cuts it (beside the shoulder's once
    # the base is yawed on the pipes).
    gap_y0 = gap_centre_y_0(cfg.contour_x0_m, y_b_p, psi_b_rad, gap_y_p, cfg.arm_base_b_m)
    contour = PipeContour.from_config(cfg, gap_y0=gap_y0)
    operation = kin.ik_joints(contour.position(0.0), d0)
    frames = deploy_sequence(
        DeployPoses.from_config(cfg),
        d0,
        operation,
        rest_d0=current.linear_guide,
        lift_s=leg_s,
        position_s=guide_leg_s(cfg, d0 - current.linear_guide, leg_s),
        rotate_s=leg_s,
        unfold_s=leg_s,
    )
    deploy = joint_trajectory(kin, cfg, frames)
    contour_gen = TrajectoryGenerator.cartesian(
        kin,
        contour,
        d0,
        seed=operation,
        period_s=1.0 / cfg.rate_hz,
        timing=timing_from_config(cfg),
        playtime_quantum_s=cfg.playtime_quantum_s,
        limits=limits_from_config(cfg),
    )
    return InspectionMotions(d0, frames, deploy, contour_gen, operation)


def guide_leg_s(cfg: ArmControl, travel_m: float, leg_s: float) -> float:
    """A guide move's nominal duration: at least ``leg_s``, and slow enough for the guide's
    top speed (the cosine blend peaks at π/2 times the mean speed; ``limit_margin``).
    ``joint_trajectory`` stretches it further if the acceleration needs it."""
    return max(leg_s, math.pi / 2 * abs(travel_m) / (cfg.limit_margin * cfg.guide_max_speed_m_s))


def rest_frames(
    cfg: ArmControl,
    current: ArmJoints,
    leg_s: float,
    tolerance_rad: float = 0.05,
    *,
    home_d0: float = 0.0,
    kin: ArmKinematics | None = None,
) -> list[Keyframe] | None:
    """From wherever the arm is to rest at ``home_d0``; None if it is there already.

    An arm below the array's top (a start-up after a reset mid-inspection, a retract cut
    short) first swings down to hang straight at its guide travel — the deploy's
    through-the-gap pose, in the gap's plane — before it lifts; the guide moves only
    with the arm lifted. Durations are nominal: ``joint_trajectory`` stretches any leg
    the joint limits need.
    """
    poses = DeployPoses.from_config(cfg)
    rest = poses.rest.as_dict()
    rest["linear_guide"] = home_d0
    now = current.as_dict()
    if all(abs(now[k] - v) <= tolerance_rad for k, v in rest.items()):
        return None
    lifted = poses.lifted.as_dict()
    lifted_here = dict(lifted, linear_guide=now["linear_guide"])
    lifted_home = dict(lifted, linear_guide=home_d0)
    frames = [Keyframe("current", current, 0.0)]
    hang = dict(poses.through_gap.as_dict(), linear_guide=now["linear_guide"])
    hanging = all(abs(now[k] - v) <= tolerance_rad for k, v in hang.items())
    if not hanging and not arm_clear_above(kin or kinematics(cfg), current, clear_z_0(cfg)):
        frames.append(Keyframe("down", ArmJoints.from_mapping(hang), leg_s))
    return [
        *frames,
        Keyframe("lift", ArmJoints.from_mapping(lifted_here), leg_s),
        Keyframe(
            "centre",
            ArmJoints.from_mapping(lifted_home),
            guide_leg_s(cfg, now["linear_guide"] - home_d0, leg_s),
        ),
        Keyframe("rest", ArmJoints.from_mapping(rest), leg_s),
    ]
