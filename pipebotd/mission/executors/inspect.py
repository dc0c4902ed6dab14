"""The inspect phase and the retract: the arm guided to the gap (Eq. 10), deployed,
contour-tracking (Eq. 13-15) with the probe read every period, and retrieved; defects
become ``DefectFound`` events. The retract brings the arm back to rest along its
deploy path (``retract``), trying again while a chain does not answer.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Coroutine, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from drivers.common.errors import DriverError
from pipebotd.bus import Bus
from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import InspectionPoint, PipeArray
from pipebotd.control.arm import ArmJoints, ArmKinematics
from pipebotd.control.arm_motion import ArmMotion, MotionState
from pipebotd.control.base import base_pose_in_array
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
)
from pipebotd.mission.arm_recovery import NoWayBack, resume_path, way_back
from pipebotd.mission.errors import ArmTripped, PhaseError
from pipebotd.mission.executors import EstimateFn, Say, require_estimate
from pipebotd.mission.messages import TcpSample

log = get_logger("pipebotd.mission")

Vec3 = tuple[float, float, float]

PROBE_THRESHOLD = 0.3
"""Probe readings above this (0 = sound surface, 1 = the defect's centre) mark a defect."""
RETRACT_RETRY_PERIOD_S = 0.5
"""A retract whose chain did not answer tries again this much later (within retract_retry_s)."""


@dataclass
class _Defect:
    peak: float = 0.0
    peak_e: Vec3 = (0.0, 0.0, 0.0)
    first_e: Vec3 = (0.0, 0.0, 0.0)
    last_e: Vec3 = (0.0, 0.0, 0.0)


class InspectExecutor:
    def __init__(
        self,
        config: PipebotConfig,
        arm: ArmIo,
        kin: ArmKinematics,
        devices: Devices,
        bus: Bus,
        arrays: Mapping[str, PipeArray],
        inspection_points: Sequence[InspectionPoint],
        estimate: EstimateFn,
        say: Say,
        submit: Callable[[tm.Event], object],
        deploy_leg_s: float,
    ) -> None:
        self.cfg = config
        self.arm = arm
        self.kin = kin
        self.dev = devices
        self.bus = bus
        self.arrays = arrays
        self.inspection_points = inspection_points
        self.estimate = estimate
        self.say = say
        self.submit = submit
        self.deploy_leg_s = deploy_leg_s
        self.deployed: InspectionMotions | None = None
        """The motions of the inspection under way (None: the arm was not deployed)."""
        self.retracting = False
        """A retract is moving the arm (stopped now, it would be left out)."""

    async def run_motion(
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

    async def inspect(self, phase: tm.Phase) -> None:
        assert phase.array is not None
        array = self.arrays[phase.array]
        ip = next(
            (p for p in self.inspection_points if p.name == phase.inspection_point),
            None,
        )
        gap = ip.gap if ip is not None else 0
        est = require_estimate(self.estimate)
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
                self.deploy_leg_s,
            )
        except ValueError as exc:
            raise PhaseError(f"cannot reach gap {gap} of {array.name}: {exc}") from exc
        self.say(
            f"inspect {phase.inspection_point}: guide to gap {gap} (d0 {motions.d0:+.3f} m), deploy"
        )
        self.deployed = motions
        await self.run_motion(motions.deploy, "deploy", inspection_point=phase.inspection_point)
        defect = _Defect()
        found: list[_Defect] = []

        async def probe(measured: ArmJoints, tcp_0: Vec) -> None:
            sample = await asyncio.wait_for(
                self.dev.micro.read_probe(), self.arm.deadline_s("microservo", 1)
            )
            here = self.estimate() or est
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

        self.say(f"inspect {phase.inspection_point}: contour tracking")
        end = await self.run_motion(
            motions.contour, "contour", probe, inspection_point=phase.inspection_point
        )
        if defect.peak > 0.0:
            found.append(defect)
        for d in found:
            self._defect_found(array, d)
        self.say(f"inspect {phase.inspection_point}: retrieve ({len(found)} defect(s))")
        await self.run_motion(
            await asyncio.to_thread(motions.retrieve, self.kin, cfg, end),
            "retrieve",
            inspection_point=phase.inspection_point,
        )
        self.deployed = None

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

    async def retract(self, segment: str = "retrieve") -> None:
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
        self.retracting = True
        try:
            while True:
                tries += 1
                try:
                    await self.arm.recover()
                    q = (await self.arm.read()).joints
                    if frames is None:
                        frames = self.way_back(q)
                        if frames is None:
                            break  # at rest
                    else:  # interrupted on the way: go on from the leg it had reached
                        frames = resume_path(frames, q) or [Keyframe("start", q, 0.0), *frames[1:]]
                    gen = await asyncio.to_thread(joint_trajectory, self.kin, cfg, frames)
                    await self.run_motion(gen, segment)
                    break
                except NoWayBack as exc:  # not the chains: trying again changes nothing
                    raise ArmError(f"{tm.ARM_OUT}: {exc}") from exc
                except (DriverError, TimeoutError) as exc:  # ArmError is a DriverError
                    if loop.time() >= give_up:
                        raise ArmError(
                            f"still no answer after {tries} tries in {retry_s:.0f} s: {exc}"
                        ) from exc
                    if tries == 1:
                        self.say(f"retract: {exc}; trying again for up to {retry_s:.0f} s")
                    log.warning("retract: trying again", error=str(exc), tries=tries)
                    await asyncio.sleep(RETRACT_RETRY_PERIOD_S)
            if tries > 1:
                self.say(f"retract: the arm is at rest (after {tries} tries)")
            self.deployed = None
        finally:
            self.retracting = False

    def way_back(self, q: ArmJoints) -> list[Keyframe] | None:
        """This inspection's deploy backwards from the leg the arm is on (from the contour:
        back through the gap pose), or, with none known, the deploy path ``q`` is on."""
        if self.deployed is not None:
            frames = self.deployed.deploy_frames
            return resume_path(retrieve_sequence(frames), q) or retrieve_sequence(frames, start=q)
        return way_back(self.cfg.arm_control, self.kin, q, self.deploy_leg_s)

    def arm_may_be_out(self) -> bool:
        return self.deployed is not None or self.retracting

    async def retract_before_exit(self) -> None:
        """Stopping (SIGTERM) with the arm out: retract first, within ``stop_retract_s``."""
        budget = self.cfg.mission.stop_retract_s
        self.say(f"stopping: retracting the arm first (up to {budget:.0f} s)")
        t0 = time.monotonic()
        try:
            async with asyncio.timeout(budget):
                await self.retract()
            self.say(f"stopping: the arm is at rest ({time.monotonic() - t0:.1f} s)")
        except (DriverError, TimeoutError, ArmTripped) as exc:
            self.say(f"stopping with the {tm.ARM_OUT}: {exc or 'retract timed out'}")
