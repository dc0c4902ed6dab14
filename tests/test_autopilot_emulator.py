"""The PX4 emulator as a ground station sees it: pymavlink on real UDP, no MAVSDK.

Also the ``pipebot-hil`` process's MAVLink port, viewed as QGroundControl would,
and the emulator's parser fed garbage.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
from pathlib import Path
from typing import Any

import pytest
from autopilot_rig import GCS_COMPID, GCS_SYSID, emulated_px4, gcs_on
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator import (
    AutoMode,
    Guidance,
    MainMode,
    Px4Emulator,
    custom_mode,
    decode_custom_mode,
)
from pipebotd.config.scenario import Scenario
from pipebotd.hil.launcher import HilControl
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parent.parent


def test_custom_mode_encoding_matches_px4() -> None:
    assert custom_mode(MainMode.OFFBOARD) == 6 << 16
    assert custom_mode(MainMode.AUTO, AutoMode.LOITER) == (4 << 16) | (3 << 24)
    for main in MainMode:
        for sub in AutoMode:
            assert decode_custom_mode(custom_mode(main, sub)) == (main, sub)


@pytest.mark.hil
async def test_a_ground_station_sees_a_px4_hexarotor(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        hb = await gcs.next("HEARTBEAT")
        assert (hb.type, hb.autopilot) == (13, 12)
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert hb.base_mode & 1 and not hb.base_mode & 128
        assert decode_custom_mode(hb.custom_mode) == (MainMode.AUTO, AutoMode.LOITER)
        assert gcs.first_bytes == {0xFD}, "MAVLink 2 only"
        status = await gcs.next("SYS_STATUS")
        assert status.onboard_control_sensors_health & 0x10000027 == 0x10000027
        assert 20_000 < status.voltage_battery < 25_300
        ext = await gcs.next("EXTENDED_SYS_STATE")
        assert ext.landed_state == 1 and ext.vtol_state == 0
        local = await gcs.next("LOCAL_POSITION_NED")
        assert (local.x, local.y, local.z) == pytest.approx((0.0, 0.0, -0.174), abs=1e-3)
        glob = await gcs.next("GLOBAL_POSITION_INT")
        assert glob.lat == pytest.approx(px4.home_geodetic[0] * 1e7, abs=2)
        att = await gcs.next("ATTITUDE")
        assert abs(att.roll) < 1e-6 and abs(att.pitch) < 1e-6
        battery = await gcs.next("BATTERY_STATUS", timeout_s=3.0)
        assert list(battery.voltages[6:]) == [65535] * 4
        assert battery.battery_remaining == 100


@pytest.mark.hil
async def test_commands_are_acked_to_the_requester_and_idempotent(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        for _ in range(2):  # MAVSDK resends a command when the ACK is slow
            ack = await gcs.command(400, 1.0)
            assert ack.result == 0
            assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
        assert px4.armed
        assert sum(1 for t in px4.statustexts if t.startswith("Armed")) == 1
        assert (await gcs.command(31000)).result == 3  # unsupported
        ack = await gcs.command(512, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        assert ack.result == 0
        version = await gcs.next("AUTOPILOT_VERSION", after=0)
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        ack = await gcs.command(511, float(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE), 50_000.0)
        assert ack.result == 0 and px4.intervals_s[245] == pytest.approx(0.05)
        assert (await gcs.command(400, 0.0)).result == 0
        assert not px4.armed


@pytest.mark.hil
async def test_health_failure_denies_arming_unless_forced(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        px4.faults.update({"health_failure": True})
        n = len(gcs.by_type["SYS_STATUS"])
        status = await gcs.next("SYS_STATUS", after=n + 1)  # one may be in flight
        assert not status.onboard_control_sensors_health & 0x10000000
        assert (await gcs.command(400, 1.0)).result == 2
        assert (await gcs.command(400, 1.0, 21196.0)).result == 0
        assert px4.armed


@pytest.mark.hil
async def test_takeoff_altitude_comes_from_the_parameter(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, world, gcs):
        gcs.send(
            gcs.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 1.5, mavlink.MAV_PARAM_TYPE_REAL32)
        )
        value = await gcs.next("PARAM_VALUE")
        assert value.param_id == "MIS_TAKEOFF_ALT" and value.param_value == pytest.approx(1.5)
        assert (await gcs.command(22)).result == 2  # disarmed
        await gcs.command(400, 1.0)
        assert (await gcs.command(22)).result == 0
        assert (px4.main_mode, px4.sub_mode) == (MainMode.AUTO, AutoMode.TAKEOFF)
        await wait_until(lambda: px4.sub_mode == AutoMode.LOITER, 8.0)
        assert world.vehicle.position_e[2] == pytest.approx(1.5, abs=0.2)
        assert px4.landed_state() == 2


@pytest.mark.hil
async def test_offboard_needs_setpoints_and_fails_safe_without_them(
    paper_scenario: Scenario, udp_port: int
) -> None:
    params = {"COM_OF_LOSS_T": 0.5, "COM_FAIL_ACT_T": 1.0}
    async with emulated_px4(paper_scenario, udp_port, params) as (px4, world, gcs):
        await gcs.command(400, 1.0)
        assert (await gcs.command(176, 1.0, 6.0)).result == 2  # no setpoint stream yet

        async def stream(seconds: float) -> None:
            for _ in range(int(seconds * 20)):
                gcs.send(
                    gcs.mav.set_position_target_local_ned_encode(
                        0, 1, 1, 1, 0x9F8, 0.0, 0.0, -1.5, 0, 0, 0, 0, 0, 0, 0.0, 0.0
                    )
                )
                await asyncio.sleep(0.05)  # the test's timing: a 20 Hz setpoint stream

        await stream(0.3)
        assert (await gcs.command(176, 1.0, 6.0)).result == 0
        await stream(3.0)
        assert px4.main_mode == MainMode.OFFBOARD
        assert world.vehicle.contact == "air"
        assert world.vehicle.position_e[2] > 1.0
        # The stream stops: hold after COM_OF_LOSS_T, land after COM_FAIL_ACT_T.
        await wait_until(lambda: px4.sub_mode == AutoMode.LOITER, 1.5)
        await wait_until(lambda: px4.sub_mode == AutoMode.LAND, 2.5)
        await wait_until(lambda: px4.landed, 6.0)
        assert world.vehicle.contact == "ground"


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_never_crashes_the_emulator(data: bytes) -> None:
    class Still:
        def kinematics(self) -> Any:
            from drivers.autopilot.emulator import Kinematics

            return Kinematics(
                (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True
            )

    px4 = Px4Emulator(("127.0.0.1", 9), Still(), Guidance())
    sent: list[bytes] = []
    px4.attach(sent.append)
    valid = px4.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
        mavlink.MAVLink(None, 255, 190)
    )
    px4.feed(data)
    px4.feed(data + valid)
    px4.feed(bytes(b ^ 0x55 for b in valid))
    # Nor does it wedge the parser: once past whatever frame the garbage claimed to start
    # (at most 280 bytes of MAVLink 2), a run of valid frames is read again.
    before = px4.stats.rx_messages
    px4.feed(valid * (300 // len(valid) + 2))
    assert px4.stats.rx_messages > before


@pytest.mark.hil
async def test_pipebot_hil_serves_the_autopilot(
    paper_scenario: Scenario, udp_port: int, tmp_path: Path
) -> None:
    """``pipebot-hil`` as its own process: QGroundControl's view, and a fault via the socket."""
    ports_json = tmp_path / "ports.json"
    async with gcs_on(udp_port) as gcs:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "pipebotd.hil.launcher",
            "--scenario",
            str(ROOT / "config" / "scenarios" / "paper-two-arrays.toml"),
            "--ports-json",
            str(ports_json),
            "--dir",
            str(tmp_path / "hil"),
            "--mavlink-port",
            str(udp_port),
            cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        try:
            assert proc.stdout is not None
            async with asyncio.timeout(60.0):
                line = await proc.stdout.readline()
            ready = json.loads(line)
            assert ready["ports"]["autopilot"] == f"udpin://127.0.0.1:{udp_port}"
            hb = await gcs.next("HEARTBEAT", timeout_s=3.0)
            assert (hb.type, hb.autopilot) == (13, 12)
            local = await gcs.next("LOCAL_POSITION_NED")
            # pipebot-hil rests the body on its rollers: base 0.174 m + roller radius 0.024 m.
            assert local.z == pytest.approx(-0.198, abs=1e-3)
            control = HilControl(ready["ports"]["control"])
            reply = await control.request(
                {"cmd": "fault", "device": "autopilot", "set": {"heartbeat_loss": True}}
            )
            assert reply["faults"]["heartbeat_loss"] is True
            await asyncio.sleep(0.3)  # a heartbeat already on its way when the switch went
            beats = len(gcs.by_type["HEARTBEAT"])
            positions = len(gcs.by_type["LOCAL_POSITION_NED"])
            await asyncio.sleep(1.5)  # the test's timing: 1.5 s without a heartbeat
            assert len(gcs.by_type["HEARTBEAT"]) == beats
            assert len(gcs.by_type["LOCAL_POSITION_NED"]) > positions + 20
            state = await control.request({"cmd": "state"})
            assert state["world"]["contact"] == "ground"
        finally:
            proc.terminate()
            async with asyncio.timeout(10.0):
                await proc.wait()
        assert proc.returncode == 0
