"""The emulated PX4's TIMESYNC, SYSTEM_TIME, ALTITUDE, HEARTBEAT mode bits, take-off minimum,
and commands with non-finite parameters, as a pymavlink ground station sees them."""

from __future__ import annotations

import math
import time
from typing import Any

import pytest
from autopilot_rig import emulated_px4
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator import AutoMode, Guidance, Kinematics, MainMode, Px4Emulator
from drivers.autopilot.emulator.model import MAX_UNHANDLED_KINDS, base_mode
from pipebotd.config.scenario import Scenario
from tests.waiting import wait_until

MANUAL_INPUT, STABILIZE, GUIDED, AUTO, CUSTOM, ARMED = 64, 16, 8, 4, 1, 128


def test_base_mode_bits_are_px4s_per_mode() -> None:
    assert base_mode(MainMode.AUTO, False) == CUSTOM | AUTO | GUIDED | STABILIZE
    assert base_mode(MainMode.OFFBOARD, True) == ARMED | CUSTOM | AUTO | GUIDED | STABILIZE
    assert base_mode(MainMode.POSCTL, False) == CUSTOM | MANUAL_INPUT | STABILIZE | GUIDED
    for main in (MainMode.ALTCTL, MainMode.STABILIZED, MainMode.MANUAL):
        assert base_mode(main, False) == CUSTOM | MANUAL_INPUT | STABILIZE
    assert base_mode(MainMode.ACRO, True) == ARMED | CUSTOM | MANUAL_INPUT


@pytest.mark.hil
async def test_timesync_system_time_and_altitude(paper_scenario: Scenario, udp_port: int) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        gcs.send(gcs.mav.timesync_encode(0, 123_456_789))
        reply = await gcs.next("TIMESYNC", after=0)
        assert reply.ts1 == 123_456_789 and reply.tc1 > 0
        assert reply.get_srcSystem() == 1
        # A TIMESYNC that is itself a reply (tc1 != 0) is not answered: the next one seen
        # answers the request sent after it.
        gcs.send(gcs.mav.timesync_encode(5, 1))
        gcs.send(gcs.mav.timesync_encode(0, 42))
        assert (await gcs.next("TIMESYNC", after=1)).ts1 == 42

        system_time = await gcs.next("SYSTEM_TIME", timeout_s=3.0)
        assert abs(system_time.time_unix_usec * 1e-6 - time.time()) < 5.0
        altitude = await gcs.next("ALTITUDE", timeout_s=3.0)
        assert altitude.altitude_relative == pytest.approx(0.174, abs=0.01)
        assert altitude.altitude_amsl == pytest.approx(px4.home_geodetic[2] + 0.174, abs=0.01)
        assert math.isnan(altitude.bottom_clearance)


@pytest.mark.hil
async def test_heartbeat_base_mode_follows_the_mode(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        hb = await gcs.next("HEARTBEAT")
        assert hb.base_mode == CUSTOM | AUTO | GUIDED | STABILIZE  # AUTO.LOITER, disarmed
        assert (await gcs.command(176, 1.0, float(MainMode.POSCTL))).result == 0
        n = len(gcs.by_type["HEARTBEAT"])
        await wait_until(
            lambda: any(
                h.base_mode == CUSTOM | MANUAL_INPUT | STABILIZE | GUIDED
                for h in gcs.by_type["HEARTBEAT"][n:]
            ),
            3.0,
        )
        assert px4.main_mode == MainMode.POSCTL


@pytest.mark.hil
async def test_takeoff_below_the_minimum_climbs_to_the_minimum(
    paper_scenario: Scenario, udp_port: int
) -> None:
    params = {"MIS_TAKEOFF_ALT": 1.5}
    async with emulated_px4(paper_scenario, udp_port, params) as (px4, world, gcs):
        await gcs.command(400, 1.0)
        home_alt = px4.home_geodetic[2]
        ack = await gcs.command(22, 0, 0, 0, math.nan, math.nan, math.nan, home_alt + 0.5)
        assert ack.result == 0
        assert "Using minimum takeoff altitude: 1.50 m" in px4.statustexts
        await wait_until(lambda: px4.sub_mode == AutoMode.LOITER, 10.0)
        # From resting 0.174 m up, at least MIS_TAKEOFF_ALT higher; never the 0.5 m asked.
        assert world.vehicle.position_e[2] == pytest.approx(1.674, abs=0.2)


@pytest.mark.hil
async def test_takeoff_without_an_altitude_climbs_mis_takeoff_alt_above_an_array_top(
    paper_scenario: Scenario, udp_port: int
) -> None:
    """MAVSDK's takeoff() sends no altitude: PX4 climbs MIS_TAKEOFF_ALT above where the
    landed vehicle stands, on an array 1.5 m up as on the ground (not above home)."""
    params = {"MIS_TAKEOFF_ALT": 1.0}
    async with emulated_px4(paper_scenario, udp_port, params) as (px4, world, gcs):
        arr = world.arrays[0]
        v = world.vehicle
        v.position_e = arr.to_e([1.0, 0.0, 0.174])
        v.contact, v.array_index = "array", 0
        world.step(0.01)
        start_z = float(v.position_e[2])
        assert start_z > 1.5
        await gcs.command(400, 1.0)
        nan = math.nan
        assert (await gcs.command(22, 0, 0, 0, nan, nan, nan, nan)).result == 0
        await wait_until(lambda: px4.sub_mode == AutoMode.LOITER, 10.0)
        # it holds there: MIS_TAKEOFF_ALT above the array top it stood on
        await wait_until(lambda: abs(v.position_e[2] - (start_z + 1.0)) < 0.05, 5.0)


@pytest.mark.hil
async def test_non_finite_command_parameters_are_denied_not_dropped(
    paper_scenario: Scenario, udp_port: int
) -> None:
    inf, nan = math.inf, math.nan
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        for command, params in [
            (176, (inf, inf, inf)),  # DO_SET_MODE
            (176, (nan, 6.0)),
            (511, (inf, 1000.0)),  # SET_MESSAGE_INTERVAL
            (512, (-inf,)),  # REQUEST_MESSAGE
        ]:
            ack = await gcs.command(command, *params)
            assert ack.result == mavlink.MAV_RESULT_DENIED, (command, params)
        assert px4.stats.bad_command_params == 4
        assert (await gcs.command(400, 1.0, inf)).result == 0  # ARM: inf is just "not force"


class _Resting:
    def kinematics(self) -> Kinematics:
        zero = (0.0, 0.0, 0.0)
        return Kinematics(zero, zero, zero, zero, True)


def _sans_io_px4() -> tuple[Px4Emulator, list[bytes]]:
    px4 = Px4Emulator(("127.0.0.1", 9), _Resting(), Guidance())
    sent: list[bytes] = []
    px4.attach(sent.append)
    return px4, sent


def _acks(sent: list[bytes]) -> list[Any]:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for data in sent:
        out += [m for m in parser.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]
    return out


_ANY_FLOAT = st.floats(width=32, allow_nan=True, allow_infinity=True)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([22, 21, 20, 176, 400, 511, 512, 520, 178, 192]),
    st.lists(_ANY_FLOAT, min_size=7, max_size=7),
)
def test_every_command_gets_an_ack_whatever_its_parameters(
    command: int, params: list[float]
) -> None:
    px4, sent = _sans_io_px4()
    gcs = mavlink.MAVLink(None, 255, 190)
    px4.feed(px4.mav.command_long_encode(1, 1, command, 0, *params).pack(gcs))
    acks = _acks(sent)
    assert [a.command for a in acks] == [command]
    assert (acks[0].target_system, acks[0].target_component) == (255, 190)


def test_unknown_message_kinds_are_counted_in_bounded_keys() -> None:
    px4, _sent = _sans_io_px4()
    for i in range(500):
        px4.stats.count_unhandled(f"UNKNOWN_{i}")
    assert len(px4.stats.unhandled) == MAX_UNHANDLED_KINDS + 1
    assert sum(px4.stats.unhandled.values()) == 500
