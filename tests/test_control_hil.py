"""The base controller (Eq. 4–7) through the real driver against the board emulator.

Each start is its own world — the vehicle resting on array-1 of the paper's site —,
its own RollingBaseEmulator on a real pty stepping the rollers (Eq. 1–3), and the real
RollingBaseClient; the WaypointFollower is fed the world's truth (position, yaw) in
{P_1} at the runner's 20 Hz, as MissionRunner._roll does with the fused estimate. The
starts run concurrently (one event loop) so the set stays within a few seconds of wall
time.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from drivers.rolling_base.client import RollingBaseClient
from drivers.rolling_base.emulator import RollingBaseEmulator
from pipebotd.config.models import BaseControl, RobotGeometry
from pipebotd.config.scenario import Scenario
from pipebotd.control.base import (
    BaseGains,
    BasePose,
    FollowerState,
    StopReason,
    Waypoint,
    WaypointFollower,
    base_pose_in_array,
)
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # STM32 emulator on a pty

# The body rests base_height_m above the roller axes, a roller radius above the pipes'
# top (ArmControl.arm_base_b_m's 0.198 m and pipebotd/hil/devices.py assume the same).
REST_HEIGHT_M = RobotGeometry().base_height_m + RobotGeometry().roller_diameter_m / 2


@dataclass(frozen=True)
class Start:
    x_m: float
    y_m: float
    psi_deg: float
    goal_x_m: float


STARTS = [
    Start(0.30, 0.00, 0.0, 0.90),
    Start(0.45, 0.03, -10.0, 1.10),
    Start(0.60, -0.03, 10.0, 1.20),
    Start(1.00, 0.02, 6.0, 1.65),
    Start(1.30, -0.02, -8.0, 0.70),  # the goal is behind: the base backs up to it
    Start(1.60, 0.01, 10.0, 1.00),  # behind again, yawed the other way
]


@dataclass
class Outcome:
    start: Start
    final: BasePose
    follower: WaypointFollower
    duration_s: float
    max_abs_y_m: float = 0.0
    min_x_m: float = math.inf
    max_x_m: float = -math.inf
    contacts: set[str] = field(default_factory=set)
    z_drift_m: float = 0.0
    at_end_seen: bool = False


def land(world: World, s: Start) -> None:
    arr = world.arrays[0]
    p = arr.to_e([s.x_m, s.y_m, 0.0])
    p[2] = arr.top_height_at(s.x_m) + REST_HEIGHT_M
    world.vehicle.position_e = p
    world.vehicle.rpy_rad = np.array([0.0, 0.0, math.radians(arr.spec.yaw_deg + s.psi_deg)])
    world.vehicle.contact = "array"
    world.vehicle.array_index = 0


async def roll(scenario: Scenario, directory: Path, s: Start, gains: BaseGains) -> Outcome:
    world = World(scenario)
    land(world, s)
    arr = world.arrays[0]
    array_yaw = math.radians(arr.spec.yaw_deg)
    emu = RollingBaseEmulator(world, step_physics=True)  # the emulator steps the world
    directory.mkdir()
    port = PtyPort("rolling-base", emu, directory, 115200)
    port.open()
    client = RollingBaseClient(
        port.path, 115200, lambda _t, _m: None, request_timeout_s=1.0, reconnect_interval_s=0.05
    )

    def truth() -> BasePose:
        v = world.vehicle
        return base_pose_in_array(v.position_e, float(v.rpy_rad[2]), arr.origin_e, array_yaw)

    follower = WaypointFollower(gains)
    start = truth()
    follower.set_path(
        [Waypoint(s.goal_x_m, 0.0, 0.0)], array_length_m=arr.spec.length_m, start=start
    )
    out = Outcome(s, start, follower, 0.0)
    z0 = float(world.vehicle.position_e[2])
    loop = asyncio.get_running_loop()
    async with asyncio.TaskGroup() as tg:
        emu_task = tg.create_task(emu.run())
        client_task = tg.create_task(client.run())
        try:
            await client.wait_connected(3.0)
            await asyncio.wait_for(client.enable(), 1.0)
            period = 1.0 / 20.0
            t0 = last = loop.time()
            async with asyncio.timeout(20.0):
                while follower.state is FollowerState.TRACKING:
                    now = loop.time()
                    dt, last = now - last, now
                    pose = truth()
                    v = world.vehicle
                    out.max_abs_y_m = max(out.max_abs_y_m, abs(pose.y_m))
                    out.min_x_m = min(out.min_x_m, pose.x_m)
                    out.max_x_m = max(out.max_x_m, pose.x_m)
                    out.contacts.add(v.contact)
                    out.at_end_seen |= v.at_array_end
                    out.z_drift_m = max(out.z_drift_m, abs(float(v.position_e[2]) - z0))
                    tel = client.telemetry
                    cmd = follower.step(
                        pose, dt, at_array_end=tel.at_array_end if tel is not None else False
                    )
                    await asyncio.wait_for(client.command(cmd.v_ref_m_s, cmd.gamma_ref_rad), 1.0)
                    await asyncio.sleep(period)  # the test's timing: the 20 Hz control loop
            out.duration_s = loop.time() - t0
            await asyncio.wait_for(client.command(0.0, 0.0), 1.0)
            # the rollers decelerate (0.4 m/s² from ≤ 0.18 m/s)
            await wait_until(
                lambda: (t := client.telemetry) is not None and t.roller_speed_m_s == 0.0,
                5.0,
                message="the rollers stop",
            )
            out.final = truth()
        finally:
            client_task.cancel()
            emu_task.cancel()
            emu.cancel_pending()
            port.close()
    return out


@pytest.mark.timeout(60)
async def test_base_converges_from_varied_starts_without_windup(
    paper_scenario: Scenario, hil_dir: Path
) -> None:
    control = BaseControl()
    gains = BaseGains.from_config(control, RobotGeometry())
    for s in STARTS:
        assert abs(s.goal_x_m - s.x_m) >= 0.5
    async with asyncio.TaskGroup() as tg:
        tasks = [
            tg.create_task(roll(paper_scenario, hil_dir / f"start-{i}", s, gains))
            for i, s in enumerate(STARTS)
        ]
    arr = World(paper_scenario).arrays[0]
    for task in tasks:
        o = task.result()
        f, s = o.follower, o.start
        what = f"start {s}: final {o.final}, after {o.duration_s:.1f} s"
        # arrived, by the follower's own tolerances (Eq. 6, or along + across the pipes)
        assert f.state is FollowerState.ARRIVED and f.stop_reason is StopReason.GOAL, what
        # the coast after the stop command (≈ 0.03 m/s, 0.4 m/s²) adds about a millimetre
        along = abs(o.final.x_m - s.goal_x_m)
        across = abs(o.final.y_m)
        assert along <= gains.goal_tolerance_m + 0.005, what
        assert across <= gains.lateral_tolerance_m, what
        # no wind-up: the integral stayed inside its bound, and arrival was prompt
        assert 0.0 < f.max_integral <= control.integral_limit + 1e-12, what
        assert o.duration_s < 15.0, what
        # …and no overshoot, the mark of a wound-up integral: the goal was never passed
        if s.goal_x_m > s.x_m:
            assert o.max_x_m <= s.goal_x_m + gains.goal_tolerance_m, what
        else:
            assert o.min_x_m >= s.goal_x_m - gains.goal_tolerance_m, what
        # never left the array: on its pipes, clear of its ends, at the resting height
        assert o.contacts == {"array"} and not o.at_end_seen, what
        assert o.max_abs_y_m < arr.half_width_m() - 0.1, what
        assert control.end_margin_m - 0.02 <= o.min_x_m, what
        assert o.max_x_m <= arr.spec.length_m - control.end_margin_m + 0.02, what
        assert o.z_drift_m < 1e-9, what
