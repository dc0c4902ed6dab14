"""HerkuleX client against the chain emulator over a real pty, in the shared World."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from drivers.common.sink import DeviceEvent, RawFrame
from drivers.herkulex.client import (
    HerkulexBus,
    HerkulexError,
    HerkulexNotConnected,
    HerkulexTimeout,
    ServoReading,
    ServoStatus,
)
from drivers.herkulex.codec import (
    BROADCAST_ID,
    DRS_0101,
    DRS_0402,
    AckPolicy,
    IJog,
    IJogEntry,
    JogFlag,
    Packet,
    Ram,
    Stat,
    StatusDetail,
    StatusError,
    TorqueMode,
)
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim
from pipebotd.config.scenario import Scenario
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World
from tests.waiting import wait_until

pytestmark = pytest.mark.hil  # HerkuleX emulator on a pty

JOINTS = {"shoulder_pitch": 1, "shoulder_yaw": 2, "elbow": 3}


@dataclass
class Recorder:
    messages: list[tuple[str, object]] = field(default_factory=list)

    def __call__(self, topic: str, message: object) -> None:
        self.messages.append((topic, message))

    def raw(self, direction: str | None = None) -> list[RawFrame]:
        return [
            m
            for t, m in self.messages
            if isinstance(m, RawFrame) and (direction is None or m.direction == direction)
        ]

    def events(self, kind: str) -> list[DeviceEvent]:
        return [m for _, m in self.messages if isinstance(m, DeviceEvent) and m.kind == kind]


@dataclass
class Chain:
    world: World
    emulator: HerkulexEmulator
    port: PtyPort
    bus: HerkulexBus
    rec: Recorder


async def physics(world: World, period_s: float = 0.005) -> None:
    loop = asyncio.get_running_loop()
    last = loop.time()
    while True:
        await asyncio.sleep(period_s)  # the world's clock: a 200 Hz step
        now = loop.time()
        world.step(now - last)
        last = now


@contextlib.asynccontextmanager
async def chain(
    directory: Path, scenario: Scenario, timeout_s: float = 0.05, retries: int = 2
) -> AsyncIterator[Chain]:
    world = World(scenario)
    emu = HerkulexEmulator([ServoSim(sid, name) for name, sid in JOINTS.items()], world)
    world.add(emu)
    port = PtyPort("herkulex", emu, directory, 115200)
    port.open()
    rec = Recorder()
    bus = HerkulexBus(
        port.path,
        115200,
        publish=rec,
        request_timeout_s=timeout_s,
        retries=retries,
        joints=JOINTS,
        reconnect_interval_s=0.05,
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


async def test_s_jog_reaches_goals_at_end_of_playtime(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        bus = c.bus
        await bus.torque(JOINTS.values(), "on")
        start = await bus.read_positions(JOINTS.values())
        assert start == {1: 512, 2: 512, 3: 512}
        goals = {1: 612, 2: 412, 3: 700}
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await bus.s_jog(goals, playtime_ticks=40)  # 448 ms
        await asyncio.sleep(0.448 / 2 - (loop.time() - t0))  # the test's timing: mid-playtime
        t_before = loop.time() - t0
        mid = await bus.read_position(3)
        t_after = loop.time() - t0
        status = await bus.read_status(3)
        assert status.moving and status.motor_on and not status.in_position
        # on the trapezoid (25 % accelerating), lagging by τ·v at most
        frac = (mid - 512) / 188
        assert trapezoid_fraction(t_before, 0.448) - 0.08 <= frac
        assert frac <= trapezoid_fraction(t_after, 0.448) + 0.02
        speed = await bus.read_speed(3)
        assert speed > 0.5  # rad/s, toward the goal
        # the test's timing: 50 ms past the end of the playtime, every goal is reached
        await asyncio.sleep(0.448 + 0.05 - (loop.time() - t0))
        end = await bus.read_positions(goals)
        for sid, goal in goals.items():
            assert abs(end[sid] - goal) <= 3
        status = await bus.read_status(1)
        assert status.in_position and not status.moving and status.status_error == 0
        # the world holds the joints in radians
        elbow = c.world.joint("elbow")
        assert elbow.position == pytest.approx(DRS_0101.counts_to_rad(700), abs=0.02)
        assert c.world.joint("shoulder_yaw").position < 0
        readings = [m for t, m in c.rec.messages if t == "herkulex/state"]
        assert any(isinstance(r, ServoReading) and r.joint == "elbow" for r in readings)


async def test_move_joints_in_radians(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        await c.bus.torque(BROADCAST_ID, "on")
        await c.bus.move_joints({"shoulder_pitch": 0.3, "elbow": -0.4}, playtime_s=0.2)

        async def arrived() -> dict[str, float] | None:
            q = await c.bus.read_joint_positions()
            done = abs(q["shoulder_pitch"] - 0.3) < 0.01 and abs(q["elbow"] + 0.4) < 0.01
            return q if done else None

        q = await wait_until(arrived, 5.0, interval_s=0.05, message="the joints reach the goal")
        assert q["shoulder_pitch"] == pytest.approx(0.3, abs=0.01)
        assert q["elbow"] == pytest.approx(-0.4, abs=0.01)
        assert q["shoulder_yaw"] == pytest.approx(0.0, abs=0.01)


async def test_ack_policy_decides_what_is_awaited(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        bus, emu = c.bus, c.emulator
        sent = emu.replies_sent
        assert await bus.write_ram(1, Ram.LED_CONTROL, b"\x01") is None  # policy 1: no write ACK
        assert emu.replies_sent == sent
        await bus.set_ack_policy(1, AckPolicy.ALWAYS)
        ack = await bus.write_ram(1, Ram.LED_CONTROL, b"\x02")
        assert ack is not None and ack.pid == 1
        await bus.set_ack_policy(2, AckPolicy.NEVER)
        assert bus.ack_policy[2] == AckPolicy.NEVER
        with pytest.raises(HerkulexError):
            await bus.read_position(2)
        assert (await bus.read_status(2)).servo_id == 2  # STAT always answers
        assert bus.timeouts == 0


async def test_checksum_error_reported_in_status_detail(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        bad = bytearray(Stat(2).to_bytes())
        bad[5] ^= 0x04
        bad[6] ^= 0x04
        seen = c.emulator.bytes_in
        c.bus.link.write(bytes(bad))  # a corrupted request on the wire
        await wait_until(lambda: c.emulator.bytes_in >= seen + len(bad), 5.0)
        st = await c.bus.read_status(2)
        assert st.status_error & StatusError.INVALID_PACKET
        assert st.status_detail & StatusDetail.CHECKSUM_ERROR
        await c.bus.clear_errors(2)
        st = await c.bus.read_status(2)
        assert st.status_error == 0 and not st.status_detail & StatusDetail.CHECKSUM_ERROR
        # an unknown command is reported too
        seen, unknown = c.emulator.bytes_in, Packet(2, 0x33).to_bytes()
        c.bus.link.write(unknown)
        await wait_until(lambda: c.emulator.bytes_in >= seen + len(unknown), 5.0)
        assert (await c.bus.read_status(2)).status_detail & StatusDetail.UNKNOWN_COMMAND


async def test_blocked_joint_overloads_and_releases_torque(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        bus = c.bus
        await bus.write_ram(3, Ram.OVERLOAD_DETECTION_PERIOD, bytes((15,)))  # 168 ms
        await bus.torque(JOINTS.values(), "on")
        elbow = c.world.joint("elbow")
        elbow.blocked, elbow.blocked_at = True, elbow.position
        await bus.s_jog({3: 800, 1: 600}, playtime_ticks=10)
        await asyncio.sleep(0.1)  # the test's timing: inside the 168 ms before the overload
        assert abs(await bus.read_pwm(3)) >= 900
        assert abs(await bus.read_pwm(1)) < 900

        async def overloaded() -> bool:
            st = await bus.read_status(3)
            return st.overloaded and not st.motor_on

        await wait_until(overloaded, 5.0, interval_s=0.05, message="the elbow overloads")
        assert (await bus.read_ram(3, Ram.TORQUE_CONTROL, 1)).data == b"\x00"
        assert await bus.read_pwm(3) == 0
        assert await bus.read_position(3) == 512  # held at blocked_at
        assert elbow.position == pytest.approx(0.0, abs=1e-9)
        assert not (await bus.read_status(1)).overloaded
        # torque stays released until the errors are cleared
        await bus.torque(3, "on")
        assert (await bus.read_ram(3, Ram.TORQUE_CONTROL, 1)).data == b"\x00"
        elbow.blocked, elbow.blocked_at = False, None
        await bus.clear_errors(3)
        await bus.torque(3, TorqueMode.ON)
        st = await bus.read_status(3)
        assert st.motor_on and st.status_error == 0


async def test_corrupt_reply_is_retried_and_recorded(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        c.emulator.faults.update({"corrupt_checksum_next": 1})
        assert await c.bus.read_position(1) == 512
        assert c.bus.retries_done == 1
        assert [f.note for f in c.rec.raw("rx")].count("bad checksum") == 1
        assert c.rec.events("retry") and c.rec.events("bad_checksum")


async def test_random_corruption_gives_value_or_typed_error(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.03, retries=1) as c:
        c.emulator.faults.update({"corrupt_prob": 0.5})
        outcomes = {"ok": 0, "error": 0}
        for _ in range(20):
            try:
                await c.bus.read_status(2)
                outcomes["ok"] += 1
            except HerkulexError:
                outcomes["error"] += 1
        assert outcomes["ok"] + outcomes["error"] == 20
        assert c.bus.retries_done > 0


async def test_garbage_and_split_replies(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.2) as c:
        c.emulator.faults.update({"garbage_next": 5})
        for _ in range(5):
            assert await c.bus.read_position(2) == 512
        c.emulator.faults.update({"split": True})
        for sid in (1, 2, 3):
            assert await c.bus.read_position(sid) == 512
        assert c.bus.timeouts == 0
        # the recording is complete: every byte received is in a RawFrame
        rx_bytes = sum(len(f.data_hex) // 2 for f in c.rec.raw("rx"))
        assert rx_bytes == c.bus.bytes_in - len(c.bus.reader)
        tx_bytes = sum(len(f.data_hex) // 2 for f in c.rec.raw("tx"))
        assert tx_bytes == c.emulator.bytes_in


async def test_dropped_replies_time_out_after_retries(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.03, retries=2) as c:
        c.emulator.faults.update({"drop_reply_prob": 1.0})
        seen = c.emulator.requests_seen
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(HerkulexTimeout):
            await c.bus.read_position(1)
        took = loop.time() - t0
        # retried until the one rule holds: >= 3 misses spanning >= 0.3 s, within the budget
        sent = c.emulator.requests_seen - seen
        assert 3 <= sent <= c.bus.txn.max_attempts(True)
        assert c.bus.silent and c.rec.events("link_silent")
        assert (
            c.bus.txn.rule.span_s <= took <= c.bus.worst_case_s() + 0.25
        )  # (slack: a loaded loop wakes late)
        # while silent, a request is one probe
        seen = c.emulator.requests_seen
        with pytest.raises(HerkulexTimeout):
            await c.bus.read_position(1)
        assert c.emulator.requests_seen - seen == 1
        # a non-idempotent request (I_JOG under ACK policy 2) is not retried
        c.emulator.faults.update({"drop_reply_prob": 0.0})
        seen = c.emulator.requests_seen
        await c.bus.set_ack_policy(1, AckPolicy.ALWAYS)
        seen = c.emulator.requests_seen
        await wait_until(lambda: c.emulator.requests_seen > seen, 5.0)  # the policy write (no
        c.emulator.faults.update({"drop_reply_prob": 1.0})  # ACK) has reached the servo
        seen = c.emulator.requests_seen
        with pytest.raises(HerkulexTimeout):
            await c.bus.request(IJog((IJogEntry(1, 520, JogFlag.GREEN, 10),), 1))
        assert c.emulator.requests_seen - seen == 1
        c.emulator.faults.update({"drop_reply_prob": 0.0})
        assert await c.bus.read_position(2) == 512
        assert not c.bus.silent and c.rec.events("link_resumed")


async def test_late_replies_are_dropped_and_counted_until_the_chain_is_silent(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    """Every reply later than the timeout: each is recognised as late during the drain
    (never taken for the retry's answer), and only sustained lateness is a silent chain."""
    async with chain(hil_dir, paper_scenario, timeout_s=0.03, retries=0) as c:
        c.emulator.faults.update({"delay_s": 0.06})
        with pytest.raises(HerkulexTimeout):
            await c.bus.read_status(1)
        assert c.bus.silent
        await wait_until(lambda: c.bus.late_replies == c.bus.timeouts)
        assert c.rec.events("late_reply")
        c.emulator.faults.update({"delay_s": 0.0})
        assert (await c.bus.read_status(1)).servo_id == 1
        assert c.bus.late_replies == c.bus.timeouts


async def test_one_late_reply_is_dropped_and_the_retry_answered(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    """One reply 70 ms late (timeout 50 ms): one miss, the late reply dropped during the
    drain, the retry answered; no fault, no silent chain."""
    async with chain(hil_dir, paper_scenario) as c:
        c.emulator.faults.update({"late_next": 1, "late_s": 0.07})
        assert await c.bus.read_position(1) == 512
        assert c.bus.timeouts == 1 and c.bus.retries_done == 1
        await wait_until(lambda: c.bus.late_replies == 1)
        assert not c.bus.silent and not c.rec.events("link_silent")
        # the line is clean afterwards: the next reads get their own answers
        assert await c.bus.read_positions((1, 2, 3)) == {1: 512, 2: 512, 3: 512}
        assert c.bus.late_replies == 1


async def test_silent_chain_times_out(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.02, retries=1) as c:
        c.emulator.faults.update({"silent": True})
        with pytest.raises(HerkulexTimeout):
            await c.bus.read_status(3)
        assert 3 <= c.bus.timeouts <= c.bus.txn.max_attempts(True)
        assert c.bus.silent


async def test_unplug_fails_pending_and_replug_reconnects(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=1.0) as c:
        c.emulator.faults.update({"silent": True})
        seen = c.emulator.requests_seen
        pending = asyncio.create_task(c.bus.read_status(1))
        await wait_until(lambda: c.emulator.requests_seen > seen, 5.0)  # on the wire
        c.port.unplug()
        with pytest.raises(HerkulexNotConnected):
            await pending
        with pytest.raises(HerkulexNotConnected):
            await c.bus.read_status(1)
        c.emulator.faults.update({"silent": False})
        c.port.replug()
        await c.bus.wait_connected(5.0)
        assert (await c.bus.read_status(1)).servo_id == 1
        assert c.rec.events("disconnected") and c.rec.events("reconnected")


async def test_emergency_torque_off_jumps_the_queue(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario, timeout_s=0.2) as c:
        await c.bus.torque(BROADCAST_ID, "on")
        c.emulator.faults.update({"delay_s": 0.02})
        seen = c.emulator.requests_seen
        reads = [asyncio.create_task(c.bus.read_position(1 + i % 3)) for i in range(8)]
        await wait_until(lambda: c.emulator.requests_seen > seen, 5.0, interval_s=0.001)
        # the first read is on the wire (its reply is delayed 20 ms)
        await c.bus.emergency_torque_off()
        tx = [bytes.fromhex(f.data_hex) for f in c.rec.raw("tx")]
        off = RegisterWriteFrame
        first_off = tx.index(off)
        reads_before = sum(1 for f in tx[:first_off] if f[4] == 0x04)
        assert reads_before <= 1
        await asyncio.gather(*reads)
        for sid in JOINTS.values():
            assert not (await c.bus.read_status(sid)).motor_on
        assert c.rec.events("emergency_torque_off")


RegisterWriteFrame = bytes.fromhex("FFFF0AFE03C23C340100")  # broadcast RAM 52 = 0x00


def test_torque_off_frame_constant() -> None:
    from drivers.herkulex.codec import RegisterWrite

    assert RegisterWrite(BROADCAST_ID, Ram.TORQUE_CONTROL, b"\x00").to_bytes() == (
        RegisterWriteFrame
    )
    assert math.isclose(DRS_0101.deg_per_count, 0.325)


async def test_drs_0402_scale_and_i_jog(hil_dir: Path, paper_scenario: Scenario) -> None:
    """The steering servo's model: 0.02778°/count around 16384, 15-bit positions."""
    world = World(paper_scenario)
    emu = HerkulexEmulator([ServoSim(5, "steering", DRS_0402)], world)
    world.add(emu)
    port = PtyPort("steer", emu, hil_dir, 115200)
    port.open()
    bus = HerkulexBus(port.path, publish=Recorder(), models={5: DRS_0402}, joints={"steering": 5})
    tasks = [asyncio.create_task(bus.run()), asyncio.create_task(physics(world))]
    try:
        await bus.wait_connected(2.0)
        assert await bus.read_position(5) == 16384
        await bus.torque(5, "on")
        goal = DRS_0402.rad_to_counts(math.radians(-25.0))
        await bus.i_jog({5: goal}, playtime_ticks=20)

        async def arrived() -> bool:
            return abs(await bus.read_position(5) - goal) <= 35

        await wait_until(arrived, 5.0, interval_s=0.05, message="the steering reaches -25°")
        assert math.degrees(await bus.read_position_rad(5)) == pytest.approx(-25.0, abs=1.0)
        assert math.degrees(world.joint("steering").position) == pytest.approx(-25.0, abs=1.0)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        port.close()


async def test_echoed_request_is_not_a_reply(hil_dir: Path, paper_scenario: Scenario) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        c.emulator.send(Stat(1).to_bytes())  # a request, as a single-wire adapter echoes it
        assert (await c.bus.read_status(1)).servo_id == 1
        assert c.bus.echoes == 1 and c.bus.late_replies == 0


async def test_ack_policy_always_acks_jogs_and_reboot_resets_it(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with chain(hil_dir, paper_scenario) as c:
        bus = c.bus
        await bus.set_ack_policy(1, AckPolicy.ALWAYS)
        await bus.torque(1, "on")
        ack = await bus.request(IJog((IJogEntry(1, 600, JogFlag.BLUE, 5),), 1))
        assert ack is not None and ack.pid == 1

        async def arrived() -> bool:
            return abs(await bus.read_position(1) - 600) <= 3

        await wait_until(arrived, 5.0, interval_s=0.02, message="servo 1 reaches 600")
        assert (await bus.read_ram(1, Ram.LED_CONTROL, 1)).data == b"\x02"  # blue
        await bus.reboot(1)  # acknowledged under policy 2; RAM back from EEP
        assert 1 not in bus.ack_policy
        assert (await bus.read_ram(1, Ram.ACK_POLICY, 1)).data == bytes((AckPolicy.READS,))
        st = await bus.read_status(1)
        assert not st.motor_on and st.status_error == 0
        assert await bus.write_ram(1, Ram.LED_CONTROL, b"\x01") is None  # policy 1 again
        assert bus.timeouts == 0


async def test_status_published_on_change_and_once_a_second(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    """Every ACK updates ``last_status``; ``herkulex/status`` only carries a change, or the
    same status again after ``status_keepalive_ns``."""
    async with chain(hil_dir, paper_scenario) as c:
        bus = c.bus

        def published() -> list[ServoStatus]:
            return [m for t, m in c.rec.messages if t == "herkulex/status"]

        for _ in range(5):
            await bus.read_position(1)
        assert len(published()) == 1  # five identical statuses: one message
        first = bus.last_status[1]
        await bus.torque([1], "on")  # MOTOR_ON in the status detail: a change
        await bus.read_position(1)
        assert bus.last_status[1].status_detail != first.status_detail
        assert len(published()) >= 2 and published()[-1].motor_on
        n = len(published())
        bus.status_keepalive_ns = 0  # every ACK is "a second later" now
        await bus.read_position(1)
        await bus.read_position(1)
        assert len(published()) == n + 2
        assert published()[-1] == bus.last_status[1]
