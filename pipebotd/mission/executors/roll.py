"""The roll phase: the base's waypoint follower (Eq. 4-7) on total-station fixes in {P_i}."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Mapping

from drivers.common.errors import DriverError
from pipebotd.bus import Bus
from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import PipeArray
from pipebotd.control.base import (
    BaseGains,
    BasePose,
    FollowerState,
    StopReason,
    Waypoint,
    WaypointFollower,
    base_pose_in_array,
)
from pipebotd.devices import Devices
from pipebotd.frames import point_e_to_p
from pipebotd.log import get_logger
from pipebotd.mission import task_manager as tm
from pipebotd.mission.errors import PhaseError
from pipebotd.mission.executors import EstimateFn, Say
from pipebotd.mission.journal import Odometry
from pipebotd.mission.messages import BaseSample

log = get_logger("pipebotd.mission")

UNANSWERED_DRIVES_LIMIT = 8
"""A roll fails after this many DRIVE commands in a row unanswered (0.4 s at 20 Hz; the
board's own timeout stops the rollers after 0.3 s without commands)."""


class RollExecutor:
    def __init__(
        self,
        config: PipebotConfig,
        devices: Devices,
        bus: Bus,
        arrays: Mapping[str, PipeArray],
        estimate: EstimateFn,
        say: Say,
        odometry: Odometry,
    ) -> None:
        self.cfg = config
        self.dev = devices
        self.bus = bus
        self.arrays = arrays
        self.estimate = estimate
        self.say = say
        self.odometry = odometry
        self.joined_ends: dict[str, tuple[bool, bool]] = {}
        """Per array, whether its start and far end are joined to another array in Γ
        (``Scenario.joined_ends``): a roll may go over those, onto the next array."""
        self.commands_unanswered = 0
        """DRIVE commands the board did not acknowledge in time (each sent again next period)."""

    def base_pose(self, array: PipeArray) -> tuple[BasePose | None, float, float]:
        est = self.estimate()
        if est is None:
            return None, math.inf, math.inf
        pose = base_pose_in_array(
            est.position_e, est.rpy_rad[2], array.origin_e, math.radians(array.yaw_deg)
        )
        return pose, est.fix_age_s, est.attitude_age_s

    async def roll(self, phase: tm.Phase) -> None:
        seg = phase.segment
        assert phase.array is not None
        array = self.arrays[phase.array]
        wps_p = seg.waypoints_p or [
            tuple(point_e_to_p(w, array.origin_e, math.radians(array.yaw_deg)))
            for w in seg.waypoints_e
        ]
        if len(wps_p) < 2 or seg.length_m == 0.0:
            return  # the plan lands on the point: nothing to roll
        pose, _, _ = self.base_pose(array)
        psi = pose.psi_rad if pose is not None else 0.0
        waypoints = [Waypoint(float(w[0]), float(w[1]), psi) for w in wps_p[1:]]
        follower = WaypointFollower(BaseGains.from_config(self.cfg.base_control, self.cfg.robot))
        follower.set_path(
            waypoints,
            array_length_m=array.length_m,
            joined_ends=self.joined_ends.get(array.name, (False, False)),  # a Γ crossing
            start=pose,
        )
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
                pose, fix_age, att_age = self.base_pose(array)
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
                    self.commands_unanswered += 1
                    unanswered += 1
                    log.warning("roll: drive unanswered", error=str(exc), in_a_row=unanswered)
                    if unanswered >= unanswered_limit:
                        raise PhaseError(
                            f"the rolling base left {unanswered} drive commands in a row "
                            f"unanswered: {exc}"
                        ) from exc
                if tel is not None:
                    self.odometry.rolled_m += abs(tel.roller_speed_m_s) * dt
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
                        self.say(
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

    async def teleop(self, v: float, steer: float, duration_s: float) -> None:
        """The operator drives the base (``pipebotctl base``); stopped at the end."""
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
