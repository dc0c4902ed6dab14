"""The autopilot link: the real mavsdk 4.1 against the PX4 emulator over UDP loopback.

Each test gets its own port, so they run in parallel. The emulator heartbeats at
5 Hz; the physics runs in real time, so the flight tests take a few seconds each.
"""

from __future__ import annotations

import asyncio
import math

import pytest
from autopilot_rig import fly_to, flying_rig, produce_setpoints

from drivers.autopilot.client import (
    AutopilotNotConnected,
    CommandRecord,
    CommandRejected,
    PilotInControl,
    PositionVelocityNed,
)
from drivers.autopilot.emulator import AutoMode, MainMode
from drivers.autopilot.frames import enu_to_ned, ned_to_enu
from pipebotd.config.scenario import Scenario
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # the PX4 emulator on UDP


async def test_connects_and_reports_a_healthy_landed_px4(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        link = rig.link
        await wait_until(lambda: link.position is not None and link.battery is not None, 5.0)
        assert link.link_ok
        assert link.health is not None and link.health.armable
        assert link.landed_state == "ON_GROUND"
        assert link.flight_mode == "HOLD"
        assert not link.armed
        assert link.battery_fraction == pytest.approx(1.0, abs=0.02)
        # On the ground at home, the body sits base_height above the PX4 origin.
        assert link.position_ned == pytest.approx((0.0, 0.0, -0.174), abs=0.01)
        # MAVSDK asked for the landed state at our rate after creating Action.
        assert rig.px4.intervals_s[245] == pytest.approx(0.2)
        topics = rig.topics()
        for stream in (
            "position_velocity_ned",
            "attitude",
            "landed_state",
            "armed",
            "flight_mode",
            "battery",
            "health",
            "link",
            "mavlink",
            "command",
        ):
            assert f"autopilot/{stream}" in topics, stream


async def test_flies_offboard_and_lands_on_a_pipe_array(
    paper_scenario: Scenario, udp_port: int
) -> None:
    """Take off, fly a sequence of setpoints, land on array 1's top, disarm."""
    async with flying_rig(paper_scenario, udp_port) as rig:
        link, world = rig.link, rig.world
        home = paper_scenario.home_e
        await link.arm()
        assert rig.px4.armed
        await link.takeoff(2.5)
        assert link.flight_mode == "HOLD" and link.landed_state == "IN_AIR"
        assert world.vehicle.position_e[2] == pytest.approx(2.5, abs=0.25)

        above_array = enu_to_ned([4.0, 4.0, 2.5], home)
        waypoints = [enu_to_ned([3.0, 3.0, 2.5], home), above_array]
        link.set_position_setpoint_ned(*waypoints[0], 0.0)
        await link.start_offboard()
        assert rig.px4.main_mode == MainMode.OFFBOARD
        for wp in waypoints:
            await fly_to(link, wp, 0.0, timeout_s=8.0)
        await produce_setpoints(link, (*above_array, 0.0), 1.0)  # settle over the array
        assert link.setpoints_sent > 50
        assert rig.px4.stats.setpoints > 50
        # The yaw setpoint (0 = North) reached the body: in {E} it faces North.
        assert world.vehicle.rpy_rad[2] == pytest.approx(math.pi / 2, abs=0.1)

        await link.land()
        assert link.landed_state == "ON_GROUND"
        v = world.vehicle
        assert v.contact == "array" and v.array_index == 0
        assert v.position_e[2] == pytest.approx(1.5 + rig.airframe.p.base_height_m, abs=1e-6)
        assert math.dist(ned_to_enu(link.position_ned or (0, 0, 0), home)[:2], [4.0, 4.0]) < 0.3
        await link.disarm()
        assert not rig.px4.armed and not link.armed
        commands = [m for t, m in rig.seen if isinstance(m, CommandRecord)]
        assert [c.command for c in commands if c.result == "SUCCESS"][-1] == "disarm"
        assert {"arm", "takeoff", "offboard_start", "land", "disarm"} <= {
            c.command for c in commands
        }


async def test_resting_on_the_array_the_base_may_roll_it(
    paper_scenario: Scenario, udp_port: int
) -> None:
    """Landed and disarmed, the physics leaves the horizontal pose to the rolling base."""
    async with flying_rig(paper_scenario, udp_port) as rig:
        v = rig.world.vehicle
        v.position_e[:] = [3.5, 4.0, 1.5 + rig.airframe.p.base_height_m]
        v.contact, v.array_index = "array", 0
        for _ in range(20):  # the rolling base drives East along the pipes
            v.position_e[0] += 0.01
            v.rpy_rad[2] = 0.05
            await asyncio.sleep(0.02)  # the test's timing: the base drives at 0.5 m/s
        assert v.position_e[0] == pytest.approx(3.7)
        assert v.rpy_rad[2] == pytest.approx(0.05)
        assert v.contact == "array"
        await wait_until(
            lambda: (
                rig.link.position is not None  # a sample after the last move
                and rig.link.position.east_m > 1.695
            ),
            3.0,
        )
        pos = rig.link.position
        assert isinstance(pos, PositionVelocityNed)
        assert (pos.north_m, pos.east_m) == pytest.approx((2.0, 1.7), abs=0.02)


async def test_link_loss_and_recovery(paper_scenario: Scenario, udp_port: int) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        link = rig.link
        rig.px4.faults.update({"link_loss": True})
        await wait_until(lambda: not link.link_ok, 6.0)
        assert rig.events("link_lost")
        with pytest.raises(AutopilotNotConnected):
            await link.arm()
        rig.px4.faults.update({"link_loss": False})
        await wait_until(lambda: link.link_ok, 6.0)
        assert rig.events("link_regained")
        await link.arm()  # the same Mavsdk object commands again
        assert rig.px4.armed
        await link.disarm()


async def test_heartbeat_loss_alone_is_link_loss(paper_scenario: Scenario, udp_port: int) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        rig.px4.faults.update({"heartbeat_loss": True})
        await wait_until(lambda: not rig.link.link_ok, 6.0)
        rig.px4.faults.update({"heartbeat_loss": False})
        await wait_until(lambda: rig.link.link_ok, 6.0)


async def test_pilot_takeover_stops_commanding(paper_scenario: Scenario, udp_port: int) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        link = rig.link
        await link.arm()
        await link.takeoff(2.0)
        here = link.position_ned
        assert here is not None
        link.set_position_setpoint_ned(*here, 0.0)
        await link.start_offboard()
        producer = asyncio.create_task(produce_setpoints(link, (*here, 0.0), 10.0))
        try:
            await wait_until(lambda: rig.px4.main_mode == MainMode.OFFBOARD, 5.0)
            rig.px4.faults.update({"pilot_takeover": True})
            await wait_until(lambda: link.pilot_in_control, 3.0)
            assert link.flight_mode == "POSCTL"
            assert rig.events("pilot_takeover")
            assert not link.offboard_engaged
            sent = link.setpoints_sent
            await asyncio.sleep(0.5)  # the test's timing: 0.5 s with no setpoint sent
            assert link.setpoints_sent == sent, "kept streaming after the take-over"
            with pytest.raises(PilotInControl):
                await link.hold()
            assert rig.px4.main_mode == MainMode.POSCTL
        finally:
            producer.cancel()
        rig.px4.faults.update({"pilot_takeover": False})
        link.release_pilot_control()
        await link.land()


async def test_offboard_loss_failsafe_holds_then_lands(
    paper_scenario: Scenario, udp_port: int
) -> None:
    """Setpoints stop reaching PX4 (the radio drops): PX4 holds, then lands by itself."""
    params = {"COM_OF_LOSS_T": 0.5, "COM_FAIL_ACT_T": 1.0}
    async with flying_rig(paper_scenario, udp_port, params=params, watchdog_s=30.0) as rig:
        link = rig.link
        await link.arm()
        await link.takeoff(2.0)
        here = link.position_ned
        assert here is not None
        link.set_position_setpoint_ned(*here, 0.0)
        await link.start_offboard()
        rig.px4.faults.update({"link_loss": True})
        await wait_until(lambda: rig.px4.sub_mode == AutoMode.LOITER, 3.0)
        await wait_until(lambda: rig.px4.sub_mode == AutoMode.LAND, 3.0)
        rig.px4.faults.update({"link_loss": False})
        await wait_until(lambda: link.flight_mode == "LAND", 6.0)
        assert not link.offboard_engaged
        assert rig.events("offboard_lost")
        await wait_until(lambda: rig.px4.landed, 10.0)


async def test_setpoint_watchdog_trips_when_the_producer_stalls(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with flying_rig(paper_scenario, udp_port, watchdog_s=0.4) as rig:
        link = rig.link
        await link.arm()
        await link.takeoff(2.0)
        here = link.position_ned
        assert here is not None
        link.set_position_setpoint_ned(*here, 0.0)
        await link.start_offboard()
        await produce_setpoints(link, (*here, 0.0), 1.0)
        assert link.watchdog_trips == 0 and link.flight_mode == "OFFBOARD"
        # The controller hangs: MAVSDK alone would resend the last setpoint forever.
        await wait_until(lambda: link.watchdog_trips == 1, 2.0)
        await wait_until(lambda: link.flight_mode == "HOLD", 3.0)
        assert rig.px4.main_mode == MainMode.AUTO and rig.px4.sub_mode == AutoMode.LOITER
        assert rig.events("setpoint_watchdog")
        assert not link.offboard_engaged
        await link.land()


async def test_offboard_rejection_and_unhealthy_arming_raise(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        link = rig.link
        rig.px4.faults.update({"health_failure": True})
        await wait_until(lambda: link.health is not None and not link.health.armable, 3.0)
        with pytest.raises(CommandRejected) as denied:
            await link.arm()
        assert denied.value.result == "COMMAND_DENIED"
        rig.px4.faults.update({"health_failure": False, "offboard_rejection": True})
        await wait_until(lambda: link.health is not None and link.health.armable, 3.0)
        await link.arm()
        await link.takeoff(1.5)
        with pytest.raises(CommandRejected) as rejected:
            await link.start_offboard()
        assert rejected.value.result == "COMMAND_DENIED"
        assert rig.px4.main_mode == MainMode.AUTO
        failures = [
            m for t, m in rig.seen if isinstance(m, CommandRecord) and m.result != "SUCCESS"
        ]
        assert {f.result for f in failures} == {"COMMAND_DENIED"}


async def test_low_battery_is_reported(paper_scenario: Scenario, udp_port: int) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        rig.px4.faults.update({"low_battery": True})
        await wait_until(lambda: rig.link.battery_fraction < 0.15, 4.0)
        texts = [m for t, m in rig.seen if t == "autopilot/status_text"]
        await wait_until(
            lambda: any("Low battery" in getattr(m, "text", "") for t, m in rig.seen), 2.0
        )
        assert texts is not None


async def test_total_station_fixes_reach_px4_in_ned(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with flying_rig(paper_scenario, udp_port) as rig:
        fix_e = [2.5, 3.0, 0.2]
        n, e, d = enu_to_ned(fix_e, paper_scenario.home_e)
        for _ in range(5):
            await rig.link.send_external_position(n, e, d, variance_m2=1e-4)
            await asyncio.sleep(0.1)  # the test's timing: a 10 Hz fix stream
        await wait_until(lambda: len(rig.px4.external_positions) >= 5, 2.0)
        _, got = rig.px4.external_positions[-1]
        assert got == pytest.approx((1.0, 0.5, -0.2), abs=1e-5)


async def test_velocity_setpoints_then_return_to_launch(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with flying_rig(paper_scenario, udp_port, params={"RTL_RETURN_ALT": 2.0}) as rig:
        link, v = rig.link, rig.world.vehicle
        await link.arm()
        await link.takeoff(2.0)
        link.set_velocity_setpoint_ned(0.0, 0.0, 0.0, 0.0)
        await link.start_offboard()
        loop = asyncio.get_running_loop()
        end = loop.time() + 1.5
        while loop.time() < end:  # 1 m/s East
            link.set_velocity_setpoint_ned(0.0, 1.0, 0.0, math.pi / 2)
            await asyncio.sleep(0.05)  # the test's timing: a 20 Hz setpoint stream
        assert rig.px4.setpoint_log[-1].type_mask == 0x9C7
        assert v.velocity_e[0] > 0.5 and v.position_e[0] > paper_scenario.home_e[0] + 0.8
        await link.return_to_launch()
        assert rig.px4.sub_mode == AutoMode.RTL
        await wait_until(lambda: link.landed_state == "ON_GROUND", 20.0)
        assert math.dist(v.position_e[:2], paper_scenario.home_e[:2]) < 0.35
        assert v.contact == "ground"
        await wait_until(lambda: not link.armed, 6.0)  # PX4 disarms by itself after landing


async def test_link_recovers_when_the_autopilot_reboots(
    paper_scenario: Scenario, udp_port: int
) -> None:
    """A new PX4 process (new source port, fresh state) behind the same URL."""
    async with flying_rig(paper_scenario, udp_port) as rig, asyncio.TaskGroup() as tg:
        link = rig.link
        rig.px4.faults.update({"link_loss": True})  # the old one goes silent for good
        await wait_until(lambda: not link.link_ok, 6.0)
        world = rig.world
        from drivers.autopilot.emulator import Guidance, Px4Emulator
        from pipebotd.hil.multirotor import Hexarotor

        guidance = Guidance()
        fresh = Px4Emulator(
            ("127.0.0.1", udp_port), Hexarotor(world, guidance), guidance, heartbeat_hz=5.0
        )
        task = tg.create_task(fresh.run())
        try:
            await wait_until(lambda: link.link_ok, 8.0)
            await wait_until(lambda: fresh.intervals_s[245] == pytest.approx(0.2), 3.0)
            await link.arm()
            assert fresh.armed and not rig.px4.armed
            await link.disarm()
        finally:
            task.cancel()
