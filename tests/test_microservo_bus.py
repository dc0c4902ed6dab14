"""Micro-servo client against the board emulator over a real pty, in the shared World."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

import drivers.microservo.emulator as emulator_module
from drivers.common.sink import DeviceEvent, RawFrame
from drivers.microservo.client import (
    MicroServoBus,
    MicroServoNotConnected,
    MicroServoProbeFault,
    MicroServoRefused,
    MicroServoTimeout,
    MicroServoVersionError,
    ProbeSample,
)
from drivers.microservo.codec import (
    BROADCAST,
    Frame,
    JointKind,
    Nak,
    NakReason,
    Status,
    decode,
)
from drivers.microservo.emulator import MicroServoEmulator, MicroServoSim, ProbeSim
from pipebotd.config.models import ArmControl, RobotGeometry
from pipebotd.config.scenario import Scenario
from pipebotd.control.arm import ArmGeometry, ArmKinematics
from pipebotd.frames import point_e_to_0
from pipebotd.hil.inspection import defect_position_e, probe_sense, tcp_position_e
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # micro-servo emulator on a pty

JOINTS = {"wrist_roll": 1, "wrist_pitch": 2, "linear_guide": 3}
PROBE = 4


@dataclass
class Recorder:
    messages: list[tuple[str, object]] = field(default_factory=list)

    def __call__(self, topic: str, message: object) -> None:
        self.messages.append((topic, message))

    def raw(self, direction: str) -> list[RawFrame]:
        return [m for _, m in self.messages if isinstance(m, RawFrame) and m.direction == direction]

    def events(self, kind: str) -> list[DeviceEvent]:
        return [m for _, m in self.messages if isinstance(m, DeviceEvent) and m.kind == kind]


async def physics(world: World, period_s: float = 0.005) -> None:
    loop = asyncio.get_running_loop()
    last = loop.time()
    while True:
        await asyncio.sleep(period_s)  # the world's clock: a 200 Hz step
        now = loop.time()
        world.step(now - last)
        last = now


@dataclass
class Chain:
    world: World
    emulator: MicroServoEmulator
    port: PtyPort
    bus: MicroServoBus
    rec: Recorder


@contextlib.asynccontextmanager
async def chain(
    directory: Path, scenario: Scenario, timeout_s: float = 0.05, retries: int = 2
) -> AsyncIterator[Chain]:
    world = World(scenario)
    emu = MicroServoEmulator(
        [
            MicroServoSim(1, "wrist_roll"),
            MicroServoSim(2, "wrist_pitch"),
            MicroServoSim.linear_guide(3),
        ],
        world,
        probe=ProbeSim(PROBE, sense=lambda: probe_sense(world)),
    )
    world.add(emu)
    port = PtyPort("microservo", emu, directory, 115200)
    port.open()
    rec = Recorder()
    bus = MicroServoBus(
        port.path,
        115200,
        publish=rec,
        request_timeout_s=timeout_s,
        retries=retries,
        joints=JOINTS,
        reconnect_interval_s=0.05,
        probe_addr=PROBE,
    )
    tasks = [asyncio.create_task(bus.run()), asyncio.create_task(physics(world))]
    try:
        await bus.wait_connected(2.0)
        yield Chain(world, emu, port, bus, rec)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        emu.cancel_pending()
        port.close()


async def test_ping_reports_version_kind_and_range(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        p1 = await c.bus.ping(1)
        p3 = await c.bus.ping(3)
        assert (p1.protocol_major, p1.protocol_minor) == (1, 2)
        assert p1.kind == JointKind.ROTARY and p3.kind == JointKind.LINEAR
        assert p3.range_min == -300_000 and p3.range_max == 300_000
        assert p1.status & Status.RESET
        assert c.bus.kinds[3] == JointKind.LINEAR


async def test_version_mismatch_is_refused(
    hil_dir: Path, paper_scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(emulator_module, "PROTOCOL_MAJOR", 2)
    async with chain(hil_dir, paper_scenario) as c:
        with pytest.raises(MicroServoVersionError):
            await c.bus.ping(1)
        assert c.rec.events("version_mismatch")


def trapezoid_fraction(t: float, playtime_s: float, accel_ratio: float = 0.25) -> float:
    """Fraction of the way covered at t by a symmetric trapezoidal velocity profile."""
    ta = accel_ratio * playtime_s
    vp = 1.0 / (playtime_s - ta)
    if t <= 0:
        return 0.0
    if t < ta:
        return 0.5 * vp / ta * t * t
    if t < playtime_s - ta:
        return 0.5 * vp * ta + vp * (t - ta)
    if t < playtime_s:
        return 1.0 - 0.5 * vp / ta * (playtime_s - t) ** 2
    return 1.0


async def test_sync_goals_reach_goals_at_end_of_playtime(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        bus = c.bus
        await bus.torque(JOINTS.values(), "on")
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await bus.move_joints(
            {"wrist_roll": 0.6, "wrist_pitch": -0.4, "linear_guide": 0.06}, playtime_s=0.4
        )
        await asyncio.sleep(0.2 - (loop.time() - t0))  # the test's timing: mid-playtime
        t_before = loop.time() - t0
        mid = await bus.read_state(3)
        t_after = loop.time() - t0
        assert mid.moving and not mid.in_position
        frac = mid.position / 0.06
        assert trapezoid_fraction(t_before, 0.4) - 0.1 <= frac
        assert frac <= trapezoid_fraction(t_after, 0.4) + 0.02
        assert mid.velocity > 0.1  # m/s
        # the test's timing: 50 ms past the end of the playtime, every goal is reached
        await asyncio.sleep(0.45 - (loop.time() - t0))
        states = await bus.read_joint_states()
        assert states["wrist_roll"].position == pytest.approx(0.6, abs=0.01)
        assert states["wrist_pitch"].position == pytest.approx(-0.4, abs=0.01)
        assert states["linear_guide"].position == pytest.approx(0.06, abs=0.001)
        assert all(s.in_position and s.torque_on for s in states.values())
        assert c.world.joint("linear_guide").position == pytest.approx(0.06, abs=0.001)
        assert c.world.joint("wrist_roll").position == pytest.approx(0.6, abs=0.01)
        # one board alone, its reply carries the status
        status = await bus.set_goal(1, 0.0, 0.2)
        assert status & Status.TORQUE_ON
        assert [t for t, _ in c.rec.messages].count("microservo/state") == 4


async def test_goal_out_of_range_is_clamped_and_flagged(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        c.emulator.servos[3].max_speed = 2.0  # m/s: a short test
        await c.bus.torque(3, "on")
        await c.bus.set_goal(3, 0.9, 0.0)

        async def at_the_limit() -> bool:
            return abs((await c.bus.read_state(3)).position - 0.3) <= 0.001

        await wait_until(at_the_limit, 5.0, interval_s=0.02, message="the guide at its limit")
        s = await c.bus.read_state(3)
        assert s.flags & Status.LIMIT


async def test_goal_while_torque_off_is_refused(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        with pytest.raises(MicroServoRefused) as info:
            await c.bus.set_goal(2, 0.3, 0.5)
        assert info.value.nak.reason == NakReason.TORQUE_OFF
        assert c.emulator.requests_seen == 1  # a NAK is not retried


async def test_blocked_joint_overloads_and_releases_torque(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        bus = c.bus
        for sim in c.emulator.servos.values():
            sim.overload_time_s = 0.15
        await bus.torque(JOINTS.values(), "on")
        pitch = c.world.joint("wrist_pitch")
        pitch.blocked, pitch.blocked_at = True, pitch.position
        await bus.move_joints({"wrist_pitch": 1.0, "wrist_roll": 0.2}, 0.1)
        await asyncio.sleep(0.08)  # the test's timing: inside the 0.15 s before the overload
        assert abs((await bus.read_state(2)).current_a) >= 1.2

        async def overloaded() -> bool:
            return (await bus.read_state(2)).overloaded

        await wait_until(overloaded, 5.0, interval_s=0.02, message="the pitch overloads")
        s = await bus.read_state(2)
        assert s.overloaded and not s.torque_on and s.current_a == 0
        assert s.position == pytest.approx(0.0, abs=1e-6)
        assert not (await bus.read_state(1)).overloaded
        with pytest.raises(MicroServoRefused) as info:
            await bus.torque(2, "on")
        assert info.value.nak.reason == NakReason.FAULT_LATCHED
        pitch.blocked, pitch.blocked_at = False, None
        assert not (await bus.clear_faults(2)) & Status.OVERLOAD
        await bus.torque(2, "on")
        assert (await bus.read_state(2)).torque_on


async def test_crc_error_and_unknown_command(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        bad = bytearray(Frame(2, 0x04, 77).to_bytes())
        bad[-1] ^= 0x01
        seen = c.emulator.bytes_in
        c.bus.link.write(bytes(bad))
        await wait_until(lambda: c.emulator.bytes_in >= seen + len(bad), 5.0)
        for addr in JOINTS.values():  # every board heard it
            assert (await c.bus.read_state(addr)).flags & Status.RX_ERROR
        await c.bus.clear_faults(1)
        assert not (await c.bus.read_state(1)).flags & Status.RX_ERROR
        c.bus.link.write(Frame(1, 0x33, 78).to_bytes())
        await wait_until(lambda: c.bus.late_replies >= 1, 5.0, message="the NAK arrives")
        rx = [Frame.from_bytes(bytes.fromhex(f.data_hex)) for f in c.rec.raw("rx") if not f.note]
        naks = [decode(f) for f in rx if f.seq == 78]
        assert len(naks) == 1 and isinstance(naks[0], Nak)
        assert naks[0].reason == NakReason.UNKNOWN_COMMAND
        assert c.bus.late_replies == 1  # nobody asked: logged, not crashed on


async def test_corrupt_reply_retried_garbage_and_split(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.2) as c:
        c.emulator.faults.update({"corrupt_next": 1})
        assert (await c.bus.read_state(1)).addr == 1
        assert c.bus.retries_done == 1
        c.emulator.faults.update({"garbage_next": 4})
        for _ in range(4):
            assert (await c.bus.read_state(2)).addr == 2
        c.emulator.faults.update({"split": True})
        for addr in JOINTS.values():
            assert (await c.bus.ping(addr)).addr == addr
        rx_bytes = sum(len(f.data_hex) // 2 for f in c.rec.raw("rx"))
        assert rx_bytes == c.bus.bytes_in - len(c.bus.reader)
        tx_bytes = sum(len(f.data_hex) // 2 for f in c.rec.raw("tx"))
        assert tx_bytes == c.emulator.bytes_in


async def test_dropped_and_late_replies(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.03, retries=2) as c:
        c.emulator.faults.update({"drop_reply_prob": 1.0})
        with pytest.raises(MicroServoTimeout):
            await c.bus.read_state(1)
        # retried until the one rule holds (>= 3 misses over >= 0.3 s), then silent
        assert 3 <= c.emulator.requests_seen <= c.bus.txn.max_attempts(True)
        assert c.bus.silent and c.rec.events("link_silent")
        c.emulator.faults.update({"drop_reply_prob": 0.0})
        assert (await c.bus.read_state(1)).addr == 1
        assert not c.bus.silent
        # each late reply arrives during the next attempt: its seq tells them apart
        c.emulator.faults.update({"delay_s": 0.04})
        timeouts = c.bus.timeouts
        with pytest.raises(MicroServoTimeout):
            await c.bus.read_state(1)
        missed = c.bus.timeouts - timeouts
        assert missed >= 3
        await wait_until(lambda: c.bus.late_replies >= missed)
        c.emulator.faults.update({"delay_s": 0.0})
        assert (await c.bus.read_state(1)).addr == 1


async def test_one_late_reply_is_no_fault(hil_dir: Path, paper_scenario: Scenario) -> None:
    """One reply 70 ms late (timeout 50 ms): retried and answered, the late one counted."""
    async with chain(hil_dir, paper_scenario) as c:
        c.emulator.faults.update({"late_next": 1, "late_s": 0.07})
        assert (await c.bus.read_state(2)).addr == 2
        assert c.bus.timeouts == 1 and c.bus.retries_done == 1
        await wait_until(lambda: c.bus.late_replies == 1)
        assert (await c.bus.read_joint_states()).keys() == set(JOINTS)
        assert c.bus.late_replies == 1
        assert not c.bus.silent and not c.rec.events("link_silent")


async def test_unplug_and_replug(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=1.0) as c:
        c.emulator.faults.update({"silent": True})
        seen = c.emulator.requests_seen
        pending = asyncio.create_task(c.bus.read_state(1))
        await wait_until(lambda: c.emulator.requests_seen > seen, 5.0)  # on the wire
        c.port.unplug()
        with pytest.raises(MicroServoNotConnected):
            await pending
        with pytest.raises(MicroServoNotConnected):
            await c.bus.ping(1)
        c.emulator.faults.update({"silent": False})
        c.port.replug()
        await c.bus.wait_connected(5.0)
        assert (await c.bus.ping(1)).addr == 1
        assert c.rec.events("disconnected") and c.rec.events("reconnected")


async def test_emergency_torque_off(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.2) as c:
        await c.bus.torque(JOINTS.values(), "on")
        c.emulator.faults.update({"delay_s": 0.02})
        seen = c.emulator.requests_seen
        reads = [asyncio.create_task(c.bus.read_state(1 + i % 3)) for i in range(6)]
        # the first read is on the wire (its reply is delayed 20 ms)
        await wait_until(lambda: c.emulator.requests_seen > seen, 5.0, interval_s=0.001)
        await c.bus.emergency_torque_off()
        tx = [Frame.from_bytes(bytes.fromhex(f.data_hex)) for f in c.rec.raw("tx")]
        first_off = next(i for i, f in enumerate(tx) if f.addr == BROADCAST)
        assert sum(1 for f in tx[:first_off] if f.command == 0x04) <= 1
        await asyncio.gather(*reads)
        for addr in JOINTS.values():
            assert not (await c.bus.read_state(addr)).torque_on


async def test_set_address(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        await c.bus.set_address(2, 7)
        assert (await c.bus.ping(7)).addr == 7
        with pytest.raises(MicroServoTimeout):
            await c.bus.ping(2)
        assert math.isfinite(c.world.joint("wrist_pitch").position)


async def test_echoed_requests_are_not_replies(hil_dir: Path, paper_scenario: Scenario) -> None:
    """A single-wire adapter hears the host's frames: ignored as echoes, not warned about."""
    async with chain(hil_dir, paper_scenario) as c:
        c.emulator.send(Frame(1, 0x04, 200).to_bytes())  # a request, as heard back
        assert (await c.bus.read_state(1)).addr == 1
        assert c.bus.echoes == 1 and c.bus.late_replies == 0
        assert [f.note for f in c.rec.raw("rx")].count("echo") == 1


async def test_stop_holds_where_the_joint_is(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        await c.bus.torque(1, "on")
        await c.bus.set_goal(1, 1.5, 1.0)
        await asyncio.sleep(0.3)  # the test's timing: stopped 0.3 s into a 1 s move
        await c.bus.stop(1)
        held = (await c.bus.read_state(1)).position
        assert 0.05 < held < 1.4
        await asyncio.sleep(0.2)  # the test's timing: it holds there
        s = await c.bus.read_state(1)
        assert s.position == pytest.approx(held, abs=0.02) and s.in_position
        await c.bus.torque(1, "brake")
        assert (await c.bus.read_state(1)).flags & Status.BRAKE


# ----------------------------------------------------------------- the inspection probe
ARM = ArmControl()
KIN = ArmKinematics(ArmGeometry.from_config(ARM))


def rest_on_array_1(world: World, x_e: float) -> None:
    """The vehicle resting on array-1's centre line, facing along the pipes (East)."""
    v = world.vehicle
    v.position_e[:] = [x_e, 4.0, 1.5 + RobotGeometry().base_height_m]
    v.rpy_rad[:] = [0.0, 0.0, 0.0]
    v.contact, v.array_index = "array", 0


def place_shoulder_joints(world: World, q: tuple[float, float, float]) -> None:
    """What the HerkuleX emulator would have written: rad, by joint name."""
    for name, value in zip(("shoulder_pitch", "shoulder_yaw", "elbow"), q, strict=True):
        world.joint(name).position = value


async def guide_to(bus: MicroServoBus, d0: float) -> None:
    """The linear guide moved over the bus (the emulator owns its world joint)."""
    await bus.torque(JOINTS["linear_guide"], "on")
    await bus.set_goal(JOINTS["linear_guide"], d0, 0.5)

    async def there() -> bool:
        s = await bus.read_state(JOINTS["linear_guide"])
        return s.in_position and abs(s.position - d0) < 0.0005

    await wait_until(there, 10.0, interval_s=0.05, message=f"the guide at {d0} m")


async def fresh_probe_sample(emu: MicroServoEmulator) -> None:
    """The probe's sampler (200 Hz, stepped by the world) has sampled since now."""
    assert emu.probe is not None
    before = emu.probe.counter
    await wait_until(lambda: emu.probe is not None and emu.probe.counter != before, 5.0)


async def test_probe_reads_the_configured_defect(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        world, bus = c.world, c.bus
        ping = await bus.ping(PROBE)
        assert ping.kind == JointKind.PROBE and (ping.protocol_major, ping.protocol_minor) == (1, 2)
        # Arm hanging, vehicle on the ground at home: free air.
        far = await bus.read_probe()
        assert far.reading == 0.0 and not far.contact
        # On array-1, the shoulder over the gap between pipes 1 and 2 (Y_P = +0.15),
        # contour_x0 behind the defect; the TCP on the defect (pipe 1, x 1.51, 270°).
        g = world.arrays[0]
        defect = paper_scenario.arrays[0].defects[0]
        target_e = defect_position_e(g, defect.pipe, defect.x_m, defect.angle_deg)
        x_v = float(target_e[0]) - ARM.arm_base_b_m[0] - ARM.contour_x0_m
        rest_on_array_1(world, x_v)
        d0 = 0.15
        v = world.vehicle
        target_0 = point_e_to_0(target_e, v.position_e, v.rpy_rad, ARM.arm_base_b_m)
        place_shoulder_joints(world, KIN.ik(target_0, d0))
        await guide_to(bus, d0)
        assert float(np.linalg.norm(tcp_position_e(world) - target_e)) < 0.001
        await fresh_probe_sample(c.emulator)  # a fresh sample at the new pose
        on = await bus.read_probe()
        assert on.reading > 0.5 and on.contact
        await asyncio.sleep(0.05)  # the test's timing: 50 ms of sampling
        again = await bus.read_probe()
        assert again.counter - on.counter >= 5  # 200 Hz sampling: ≈ 10 in 50 ms
        assert again.t_mono_ns > on.t_mono_ns and again.reading > 0.5
        # Same arm pose 1.01 m back along the pipe: sound surface, in contact, reads ~0.
        rest_on_array_1(world, x_v - 1.01)
        await fresh_probe_sample(c.emulator)
        sound = await bus.read_probe()
        assert sound.contact and sound.reading < 0.01
        # Lowered 10 cm, below the pipe: no contact, reads 0.
        world.vehicle.position_e[2] -= 0.1
        await fresh_probe_sample(c.emulator)
        below = await bus.read_probe()
        assert not below.contact and below.reading == 0.0
        probes = [m for t, m in c.rec.messages if t == "microservo/probe"]
        assert probes == [far, on, again, sound, below]
        assert all(isinstance(m, ProbeSample) for m in probes)


async def test_probe_faults(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.03, retries=2) as c:
        bus, emu = c.bus, c.emulator
        assert (await bus.read_probe()).status & Status.RESET
        await bus.clear_faults(PROBE)
        # The head unplugged: the board answers, flags the sample invalid; not retried.
        emu.faults.update({"probe_unplugged": True})
        await wait_until(  # the next sample finds the head gone
            lambda: emu.probe is not None and emu.probe.latched & Status.SENSOR_FAULT, 5.0
        )
        seen = emu.requests_seen
        with pytest.raises(MicroServoProbeFault) as info:
            await bus.read_probe()
        assert info.value.status & Status.SENSOR_FAULT
        assert emu.requests_seen == seen + 1
        assert c.rec.events("probe_fault")
        stopped = emu.probe.counter if emu.probe is not None else -1
        await asyncio.sleep(0.03)  # the test's timing: 30 ms without a sample
        assert emu.probe is not None and emu.probe.counter == stopped
        # Plugged back: samples again, SENSOR_FAULT latched until CLEAR_FAULTS.
        emu.faults.update({"probe_unplugged": False})
        await fresh_probe_sample(emu)
        s = await bus.read_probe()
        assert s.status & Status.SENSOR_FAULT and s.counter > stopped
        assert not (await bus.clear_faults(PROBE)) & Status.SENSOR_FAULT
        # Noise: readings scatter in [0, 1] even in free air.
        emu.faults.update({"probe_noise": 0.05})
        readings = []
        for _ in range(20):
            await asyncio.sleep(0.006)  # the test's timing: about one sample apart
            readings.append((await bus.read_probe()).reading)
        assert max(readings) > 0.0 and all(0.0 <= r <= 1.0 for r in readings)
        emu.faults.update({"probe_noise": 0.0})
        # Dropped replies: retried, then a timeout.
        emu.faults.update({"drop_reply_prob": 1.0})
        seen = emu.requests_seen
        with pytest.raises(MicroServoTimeout):
            await bus.read_probe()
        assert seen + 3 <= emu.requests_seen <= seen + bus.txn.max_attempts(True)
        assert bus.silent
        emu.faults.update({"drop_reply_prob": 0.0})
        await bus.read_probe()  # answered: the link is no longer silent
        assert not bus.silent
        # A corrupted reply is retried (on a live link: a silent one gets a single probe
        # attempt, and a corruption that breaks the framing reads as a miss).
        emu.faults.update({"corrupt_next": 1})
        retries = bus.retries_done
        await bus.read_probe()
        assert bus.retries_done == retries + 1
        # A servo knows no READ_PROBE; the probe knows no READ_STATE.
        bus.probe_addr = 1
        with pytest.raises(MicroServoRefused) as refused:
            await bus.read_probe()
        assert refused.value.nak.reason == NakReason.UNKNOWN_COMMAND
        bus.probe_addr = PROBE
        with pytest.raises(MicroServoRefused):
            await bus.read_state(PROBE)
        with pytest.raises(MicroServoRefused):
            await bus.set_address(1, PROBE)  # taken by the probe


async def test_sync_read_reads_every_board_with_one_request(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    """v1.2 boards (learnt by PING) are read with one SYNC_READ, three replies in turn."""
    async with chain(hil_dir, paper_scenario) as c:
        addrs = list(JOINTS.values())
        assert not c.bus.sync_read_ok(addrs)  # not identified yet: one READ_STATE each
        one_by_one = await c.bus.read_joint_states()
        seen = c.emulator.requests_seen
        assert seen == 3
        await c.bus.identify([*addrs, PROBE])
        assert c.emulator.requests_seen == seen + 4
        assert c.bus.sync_read_ok(addrs) and not c.bus.sync_read_ok([*addrs, PROBE])
        seen = c.emulator.requests_seen
        tx = len(c.rec.raw("tx"))
        states = await c.bus.read_joint_states()
        assert c.emulator.requests_seen == seen + 1 and len(c.rec.raw("tx")) == tx + 1
        frame = bytes.fromhex(c.rec.raw("tx")[-1].data_hex)
        assert frame[2:4] == bytes((BROADCAST, 0x0A)) and frame[6:9] == bytes(addrs)
        assert states.keys() == one_by_one.keys() == set(JOINTS)
        for name, st in states.items():
            assert st.addr == JOINTS[name] and st.joint == name
            assert st.position == pytest.approx(one_by_one[name].position, abs=1e-3)
        published = [m for t, m in c.rec.messages if t == "microservo/state"]
        assert len(published) == 6  # one state per board per read, as before
        assert c.bus.late_replies == 0 and c.bus.timeouts == 0


async def test_sync_read_missing_or_corrupt_reply_is_retried(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.05) as c:
        addrs = list(JOINTS.values())
        await c.bus.identify(addrs)
        # one of the three replies lost: the attempt misses and is retried whole
        c.emulator.faults.update({"drop_reply_prob": 1.0})
        with pytest.raises(MicroServoTimeout):
            await c.bus.read_states(addrs)
        assert c.bus.silent
        c.emulator.faults.update({"drop_reply_prob": 0.0})
        await c.bus.read_states(addrs)  # answered: the link is no longer silent
        assert not c.bus.silent
        c.emulator.faults.update({"corrupt_next": 1})
        # a corrupted reply fails the attempt at once (any listed board's) and is retried
        assert (await c.bus.read_states(addrs)).keys() == set(addrs)
        assert not c.bus.silent and c.bus.retries_done >= 1
        # a late SYNC_READ is told from the next attempt by its seq: counted, never taken
        c.emulator.faults.update({"late_next": 3, "late_s": 0.07})
        timeouts = c.bus.timeouts
        assert (await c.bus.read_states(addrs)).keys() == set(addrs)
        assert c.bus.timeouts == timeouts + 1
        await wait_until(lambda: c.bus.late_replies >= 1)
        assert not c.bus.silent


async def test_sync_read_refusals(hil_dir: Path, paper_scenario: Scenario) -> None:
    """The probe listed answers NAK in its turn; SYNC_READ sent to one board is refused."""
    async with chain(hil_dir, paper_scenario) as c:
        await c.bus.identify([1, 2, PROBE])
        c.bus.kinds[PROBE] = JointKind.ROTARY  # pretend, to have the client list it
        with pytest.raises(MicroServoRefused) as exc:
            await c.bus.read_states([1, 2, PROBE])
        assert exc.value.nak.reason == NakReason.UNKNOWN_COMMAND and exc.value.nak.addr == PROBE
        assert c.bus.late_replies == 0
        assert (await c.bus.ping(1)).addr == 1  # the line is free and answering
