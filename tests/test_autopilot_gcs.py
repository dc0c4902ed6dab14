"""A ground station beside the daemon: the emulated PX4's second MAVLink endpoint.

As PX4 SITL offers 14550 to QGroundControl beside 14540 for the offboard API, the emulator
sends to a second UDP port; a pymavlink ground station there sees the vehicle, reads its
parameters, and can take it over while the daemon's link stays connected.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from autopilot_rig import flying_rig, gcs_on
from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator import MainMode
from drivers.autopilot.emulator.params import param_float_as_int32
from pipebotd.app import Daemon
from pipebotd.bus import Subscription
from pipebotd.config.scenario import Scenario
from pipebotd.hil.launcher import HilControl
from tests.conftest import ROOT, free_udp_port
from tests.mission_rig import compact_config, hil_process, run_mission, wait_phase
from tests.waiting import wait_until

pytestmark = pytest.mark.hil

SCENARIO = ROOT / "config" / "scenarios" / "compact-one-array.toml"


async def test_a_ground_station_watches_reads_params_and_takes_over(
    paper_scenario: Scenario, udp_port: int
) -> None:
    gcs_port = free_udp_port()
    async with (
        gcs_on(gcs_port) as gcs,
        flying_rig(paper_scenario, udp_port, gcs_port=gcs_port) as rig,
    ):
        link = rig.link
        hb = await gcs.next("HEARTBEAT")
        assert (hb.type, hb.autopilot, hb.get_srcSystem()) == (13, 12, 1)
        assert link.link_ok

        n = len(gcs.by_type["PARAM_VALUE"])
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NAV_DLL_ACT", -1))
        value = await gcs.next("PARAM_VALUE", after=n)
        assert value.param_type == mavlink.MAV_PARAM_TYPE_INT32
        assert param_float_as_int32(value.param_value) == 2
        gcs.send(gcs.mav.param_request_list_encode(1, 1))
        await gcs.next("PARAM_VALUE", after=n + len(rig.px4.params))
        assert rig.px4.links["gcs"].tx_messages > 0 and rig.px4.links["main"].tx_messages > 0

        await link.arm()
        await link.takeoff(2.0)
        assert link.link_ok and not link.pilot_in_control
        ack = await gcs.command(176, 1.0, float(MainMode.POSCTL))
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert (ack.target_system, ack.target_component) == (255, 190)
        await wait_until(lambda: link.pilot_in_control, 3.0)
        assert link.flight_mode == "POSCTL" and rig.events("pilot_takeover")
        assert link.link_ok
        # Hand back and land, as the pilot would.
        assert (await gcs.command(176, 1.0, float(MainMode.AUTO), 3.0)).result == 0
        link.release_pilot_control()
        await link.land()


async def test_a_ground_station_switching_to_position_mode_puts_the_daemon_in_pilot(
    tmp_path: Path,
) -> None:
    gcs_port = free_udp_port()

    async def script(daemon: Daemon, feed: Subscription, control: HilControl) -> None:
        await wait_phase(feed, "fly")
        await asyncio.sleep(0.5)  # the test's timing: the take-over comes 0.5 s into the flight
        ack = await gcs.command(176, 1.0, float(MainMode.POSCTL))
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED

    async with (
        gcs_on(gcs_port) as gcs,
        hil_process(SCENARIO, tmp_path, gcs_port) as (
            ports,
            control,
        ),
    ):
        await gcs.next("HEARTBEAT", timeout_s=10.0)
        run = await run_mission(compact_config(tmp_path), ports, control, tmp_path, script)
    assert run.fault_kinds() == ["pilot_takeover"]
    ((_t, fault),) = run.timed("mission/fault")
    assert fault["safe_state"] == "PILOT"
    assert run.result.exit_code == 1
    assert run.complete()
