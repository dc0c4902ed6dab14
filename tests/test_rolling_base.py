"""RollingBaseClient against the board emulator over a real pty, and the base's physics."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from drivers.common.errors import LinkError
from drivers.common.sink import DeviceEvent, RawFrame
from drivers.rolling_base.client import (
    RollingBaseClient,
    RollingBaseRefused,
    RollingBaseTelemetry,
    RollingBaseTimeout,
)
from drivers.rolling_base.codec import Frame, FrameBuffer, Ping, Result
from drivers.rolling_base.emulator import RollingBaseEmulator, RollingBaseModel
from pipebotd.config.scenario import Scenario
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # STM32 emulator on a pty

V_MAX = RollingBaseModel().v_max_m_s


@dataclass
class Rig:
    world: World
    emu: RollingBaseEmulator
    port: PtyPort
    client: RollingBaseClient
    published: list[tuple[str, object]] = field(default_factory=list)

    def events(self, kind: str) -> list[DeviceEvent]:
        return [m for t, m in self.published if isinstance(m, DeviceEvent) and m.kind == kind]

    def telemetry(self) -> list[RollingBaseTelemetry]:
        return [m for t, m in self.published if isinstance(m, RollingBaseTelemetry)]


def land_on_array(world: World, index: int = 0, x_p: float = 1.0) -> None:
    arr = world.arrays[index]
    world.vehicle.position_e = arr.to_e([x_p, 0.0, 0.174])
    world.vehicle.rpy_rad = np.array([0.0, 0.0, math.radians(arr.spec.yaw_deg)])
    world.vehicle.contact = "array"
    world.vehicle.array_index = index


@pytest.fixture
async def rig(paper_scenario: Scenario, hil_dir: Path) -> AsyncIterator[Rig]:
    world = World(paper_scenario)
    emu = RollingBaseEmulator(world, step_physics=True)
    port = PtyPort("rolling-base", emu, hil_dir, 115200)
    port.open()
    published: list[tuple[str, object]] = []
    client = RollingBaseClient(
        port.path,
        115200,
        lambda t, m: published.append((t, m)),
        request_timeout_s=1.0,  # generous: the suite runs on a loaded 2-core machine
        reconnect_interval_s=0.05,
    )
    r = Rig(world, emu, port, client, published)
    async with asyncio.TaskGroup() as tg:
        emu_task = tg.create_task(emu.run())
        client_task = tg.create_task(client.run())
        await client.wait_connected(3.0)
        try:
            yield r
        finally:
            client_task.cancel()
            emu_task.cancel()
            emu.cancel_pending()
            port.close()


async def drive_for(client: RollingBaseClient, seconds: float, v: float, g: float) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds
    while loop.time() < end:
        await client.command(v, g)
        await asyncio.sleep(0.05)  # the test's timing: the daemon's 20 Hz command stream


async def test_ping_reports_version_and_telemetry_flows(rig: Rig) -> None:
    v = await rig.client.ping()
    assert (v.major, v.minor) == (1, 0) and v.timeout_ms == 300
    tel = await rig.client.wait_telemetry(1.0)
    assert tel.state == "disabled" and tel.supply_v == pytest.approx(12.3)
    assert any(isinstance(m, RawFrame) and m.direction == "rx" for _, m in rig.published)


async def test_drive_moves_the_vehicle_along_the_array(rig: Rig) -> None:
    land_on_array(rig.world, 0, 0.5)
    x0 = rig.world.arrays[0].to_p(rig.world.vehicle.position_e)[0]
    await rig.client.enable()
    await drive_for(rig.client, 1.2, 0.15, 0.0)
    tel = rig.client.telemetry
    assert tel is not None and tel.state == "enabled"
    assert tel.roller_speed_m_s == pytest.approx(0.15, abs=0.01)
    x1 = rig.world.arrays[0].to_p(rig.world.vehicle.position_e)[0]
    # 0.4 m/s² ramp then 0.15 m/s: about 0.15 m in 1.2 s
    assert 0.1 < x1 - x0 < 0.2
    assert abs(rig.world.arrays[0].to_p(rig.world.vehicle.position_e)[1]) < 1e-6
    # the recording holds every command sent and every answer received
    raw = [m for t, m in rig.published if t == "rolling-base/raw" and isinstance(m, RawFrame)]
    assert len([m for m in raw if m.direction == "tx"]) == rig.emu.commands_received
    acks = [m for m in raw if m.direction == "rx" and m.note in ("ACK", "PONG")]
    assert len(acks) == rig.emu.commands_received
    assert len([m for m in raw if m.note == "TELEMETRY"]) == rig.client.telemetry_received


async def test_speed_and_steering_are_clamped_to_the_servo_limits(rig: Rig) -> None:
    land_on_array(rig.world, 0, 0.5)
    await rig.client.enable()
    assert await rig.client.command(1.0, math.radians(45)) is Result.CLAMPED
    await drive_for(rig.client, 1.0, 1.0, math.radians(45))
    tel = rig.client.telemetry
    assert tel is not None
    assert tel.speed_cmd_m_s == pytest.approx(V_MAX, abs=1e-3)
    assert tel.steering_rad == pytest.approx(math.radians(30), abs=1e-3)
    assert abs(V_MAX - 0.178) < 1e-3


async def test_steering_slews_rather_than_jumps(rig: Rig) -> None:
    await rig.client.enable()
    await rig.client.command(0.0, math.radians(30))
    tel = await rig.client.wait_telemetry(1.0)
    tel = await rig.client.wait_telemetry(1.0)
    assert 0 < tel.steering_rad < math.radians(10)


async def test_board_stops_by_itself_when_commands_stop(rig: Rig) -> None:
    land_on_array(rig.world, 0, 0.5)
    await rig.client.enable()
    await drive_for(rig.client, 0.6, 0.15, 0.0)
    # the daemon stops sending: after its 0.3 s timeout the board stops by itself
    tel = await wait_until(
        lambda: (t := rig.client.telemetry) is not None and t.state == "timed_out" and t,
        5.0,
        message="the board times out",
    )
    assert tel.speed_cmd_m_s == 0.0
    # 0.4 m/s² from 0.15 m/s stops in under 0.4 s
    await wait_until(
        lambda: (t := rig.client.telemetry) is not None and t.roller_speed_m_s == 0.0,
        5.0,
        message="the rollers stop",
    )
    x_a = rig.world.vehicle.position_e.copy()
    await asyncio.sleep(0.2)  # the test's timing: it stays where it stopped
    assert np.linalg.norm(rig.world.vehicle.position_e - x_a) < 1e-6
    assert rig.emu.timeouts == 1
    # commands resume: so does the base
    await drive_for(rig.client, 0.2, 0.1, 0.0)
    assert rig.client.telemetry is not None and rig.client.telemetry.state == "enabled"


async def test_missing_command_stream_fault_stops_the_base(rig: Rig) -> None:
    land_on_array(rig.world, 0, 0.5)
    await rig.client.enable()
    await drive_for(rig.client, 0.3, 0.15, 0.0)
    rig.emu.faults.update({"ignore_commands": True})
    with pytest.raises(RollingBaseTimeout):
        await rig.client.command(0.15, 0.0)
    await wait_until(
        lambda: (t := rig.client.telemetry) is not None and t.state == "timed_out",
        5.0,
        message="the board times out",
    )


async def test_base_stops_at_the_array_end_and_reports_it(rig: Rig) -> None:
    length = rig.world.arrays[0].spec.length_m
    land_on_array(rig.world, 0, length - 0.2)
    await rig.client.enable()
    await drive_for(rig.client, 1.5, 0.178, 0.0)
    x = rig.world.arrays[0].to_p(rig.world.vehicle.position_e)[0]
    assert x == pytest.approx(length - 0.11, abs=1e-6)
    assert rig.world.vehicle.at_array_end
    tel = rig.client.telemetry
    assert tel is not None and tel.at_array_end and tel.roller_speed_m_s == 0.0
    assert rig.events("array_end")
    # backing off clears it
    await drive_for(rig.client, 0.8, -0.1, 0.0)
    assert not rig.world.vehicle.at_array_end
    assert rig.world.arrays[0].to_p(rig.world.vehicle.position_e)[0] < length - 0.12


async def test_in_the_air_the_rollers_move_nothing(rig: Rig) -> None:
    rig.world.vehicle.contact = "air"
    rig.world.vehicle.array_index = None
    p0 = rig.world.vehicle.position_e.copy()
    await rig.client.enable()
    await drive_for(rig.client, 0.6, 0.15, 0.2)
    tel = rig.client.telemetry
    assert tel is not None and tel.airborne and tel.roller_speed_m_s > 0.1
    assert np.array_equal(rig.world.vehicle.position_e, p0)


async def test_emergency_stop_latches_until_enable(rig: Rig) -> None:
    await rig.client.enable()
    await rig.client.command(0.1, 0.0)
    await rig.client.emergency_stop()
    with pytest.raises(RollingBaseRefused) as info:
        await rig.client.command(0.1, 0.0)
    assert info.value.result is Result.ESTOP_LATCHED
    tel = await rig.client.wait_telemetry(1.0)
    assert tel.state == "estop" and tel.roller_speed_m_s == 0.0
    await rig.client.enable()
    assert await rig.client.command(0.1, 0.0) is Result.OK


async def test_drive_before_enable_is_refused(rig: Rig) -> None:
    with pytest.raises(RollingBaseRefused) as info:
        await rig.client.command(0.1, 0.0)
    assert info.value.result is Result.NOT_ENABLED


async def test_garbage_and_corruption_are_survived_and_counted(rig: Rig) -> None:
    await rig.client.enable()
    rig.emu.faults.update({"garbage_next": 20, "corrupt_next": 5})
    ok = 0
    for _ in range(30):
        try:
            await rig.client.command(0.05, 0.0)
            ok += 1
        except RollingBaseTimeout:
            pass  # a corrupted ACK is dropped by the CRC check
        await asyncio.sleep(0.01)  # the test's timing: commands 10 ms apart
    assert ok >= 20
    assert rig.client.bad_frames > 0
    assert rig.events("bad_frame")


async def test_recording_is_complete_through_garbage_and_split_frames(rig: Rig) -> None:
    await rig.client.enable()
    rig.emu.faults.update({"garbage_next": 30, "split": True})
    for _ in range(30):
        await rig.client.command(0.05, 0.0)
        await asyncio.sleep(0.01)  # the test's timing: commands 10 ms apart
    rig.emu.faults.update({"silent": True})  # nothing more is sent: the count settles

    def rx() -> list[RawFrame]:
        return [
            m
            for t, m in rig.published
            if t == "rolling-base/raw" and isinstance(m, RawFrame) and m.direction == "rx"
        ]

    # what the board sent last may still be in the pty: wait for it to be read
    await wait_until(lambda: len(rx()) >= rig.emu.replies_sent, 5.0, message="every reply read")
    rx_frames = rx()
    # every frame the board sent (ACKs and telemetry) is recorded, decoded, none lost
    assert rig.emu.replies_sent > 30
    assert len(rx_frames) == rig.emu.replies_sent
    assert all(m.note != "bad" for m in rx_frames)
    assert rig.client.bad_frames == 0


async def test_silent_board_times_out_and_is_reported(rig: Rig) -> None:
    rig.emu.faults.update({"silent": True})
    with pytest.raises(RollingBaseTimeout):
        await rig.client.ping()
    # the client reports telemetry silent after its 0.5 s, and resumed when it comes back
    await wait_until(lambda: rig.events("telemetry_silent"), 5.0, message="telemetry_silent")
    rig.emu.faults.update({"silent": False})
    await rig.client.ping()
    await wait_until(lambda: rig.events("telemetry_resumed"), 5.0, message="telemetry_resumed")


async def test_late_acks_are_told_apart_and_one_is_no_fault(rig: Rig) -> None:
    rig.client.txn.timeout_s = 0.05
    # One late frame (the board's next frame, an ACK or a telemetry frame, 80 ms late):
    # repeated until it was an ACK; a PING is retried past it, never a fault.
    for _ in range(20):
        timeouts = rig.client.timeouts
        rig.emu.faults.update({"late_next": 1, "late_s": 0.08})
        await rig.client.ping()
        if rig.client.timeouts > timeouts:
            break
    assert rig.client.timeouts == 1
    async with asyncio.timeout(2.0):
        while rig.client.late_replies < 1:
            await asyncio.sleep(0.01)
    assert not rig.client.silent and not rig.events("link_silent")
    # Every ACK late: each told apart by its sequence number; silent only by the rule.
    rig.emu.faults.update({"delay_s": 0.08})
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    with pytest.raises(RollingBaseTimeout):
        await rig.client.ping()
    assert loop.time() - t0 >= 0.3 and rig.client.silent
    rig.emu.faults.update({"delay_s": 0.0})
    await rig.client.ping()
    assert not rig.client.silent and rig.events("link_resumed")


async def test_unplug_fails_pending_and_replug_reconnects(rig: Rig) -> None:
    await rig.client.enable()
    rig.emu.faults.update({"delay_s": 0.05})
    pending = asyncio.ensure_future(rig.client.command(0.05, 0.0))
    await asyncio.sleep(0.01)  # the test's timing: unplugged while the reply is delayed 50 ms
    rig.port.unplug()
    with pytest.raises(LinkError):
        await pending
    assert not rig.client.connected
    rig.emu.faults.update({"delay_s": 0.0})
    await asyncio.sleep(0.1)  # the test's timing: unplugged for 0.1 s
    rig.port.replug()
    await rig.client.wait_connected(3.0)
    assert rig.events("disconnected") and rig.events("ready")
    await rig.client.enable()
    assert await rig.client.command(0.05, 0.0) is Result.OK


async def test_unknown_message_type_gets_an_error_reply(rig: Rig) -> None:
    # talk to the board directly through the client's link, as a buggy host would
    import binascii
    import struct

    inner = bytes((0, 77, 0x42))
    frame = b"\xa5\x5a" + inner + struct.pack("<H", binascii.crc_hqx(inner, 0xFFFF))
    buf = FrameBuffer()
    replies: list[Frame] = []
    got = asyncio.Event()
    original = rig.client.link._on_data

    def tap(data: bytes) -> None:
        for f in buf.feed(data):
            if f.seq == 77:
                replies.append(f)
                got.set()
        original(data)

    rig.client.link._on_data = tap
    rig.client.link.write(frame)
    async with asyncio.timeout(1.0):
        await got.wait()
    body = replies[0].body
    assert getattr(body, "result", None) is Result.UNKNOWN_TYPE
    assert Frame.from_bytes(Frame(1, Ping()).to_bytes()).body == Ping()


def test_tricycle_kinematics_follow_eq_1_to_3(paper_scenario: Scenario) -> None:
    world = World(paper_scenario)
    land_on_array(world, 0, 0.5)
    ideal = RollingBaseModel(accel_m_s2=1e9, steering_slew_deg_s=1e9)
    emu = RollingBaseEmulator(world, model=ideal)
    emu.state = emu.state.ENABLED
    emu.speed_cmd_m_s, emu.steering_cmd_rad = 0.1, math.radians(10)
    dt, n = 0.001, 1000
    for _ in range(n):
        emu.step(world, dt)
    g = math.radians(10)
    psi = world.vehicle.rpy_rad[2]
    # Eq. 1: ψ̇ = v/ℓ·tan γ
    assert psi == pytest.approx(0.1 / 0.22 * math.tan(g) * 1.0, rel=1e-3)
    # Eq. 2–3 integrated in closed form for constant γ: a circular arc
    rate = 0.1 / 0.22 * math.tan(g)
    x = 0.5 + math.cos(g) * 0.1 / rate * math.sin(psi)
    y = math.cos(g) * 0.1 / rate * (1 - math.cos(psi))
    p = world.arrays[0].to_p(world.vehicle.position_e)
    assert p[0] == pytest.approx(x, abs=1e-4) and p[1] == pytest.approx(y, abs=1e-4)
