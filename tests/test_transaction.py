"""The transaction engine (drivers/common/transaction.py): unit tests against a scripted
peer on the event loop, and the arm's two chains over real ptys with their emulators.

The peer answers each written request after a delay of the test's choosing (or not at
all) by handing a reply to :meth:`Transactor.offer`, exactly as a client's receive side
does. Its replies name the request they answer (``n``, the write's index), so a test can
tell an answer to this attempt from a late answer to an earlier one, which the engine
itself cannot see on a protocol without sequence numbers.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import deque
from collections.abc import AsyncIterator, Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.common.errors import DeviceTimeout, NotConnected
from drivers.common.sink import DeviceEvent
from drivers.common.transaction import (
    Attempt,
    ChainArbiter,
    SilenceRule,
    SilenceTracker,
    Transactor,
)
from drivers.herkulex.client import HerkulexBus
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim
from drivers.microservo.client import MicroServoBus
from drivers.microservo.emulator import MicroServoEmulator, MicroServoSim
from pipebotd.config.scenario import Scenario
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World
from pipebotd.mission.arm_ops import HERKULEX_JOINTS, MICRO_JOINTS, ArmError, ArmIo
from tests.waiting import wait_until


@dataclass(frozen=True)
class Reply:
    key: int
    """What the protocol shows of the request (a servo ID): all a matcher can see."""
    n: int
    """The index of the write it answers (hidden from the engine, for the test's eyes)."""


@dataclass
class Peer:
    """The far end: answers write ``n`` after ``delays[n]`` seconds (``None``: never)."""

    delays: deque[float | None] = field(default_factory=deque)
    default_delay_s: float | None = 0.001
    writes: list[bytes] = field(default_factory=list)
    engine: Transactor[Reply] | None = None
    up: bool = True
    dropped: int = 0

    def write(self, data: bytes) -> None:
        if not self.up:
            raise NotConnected("peer: port closed")
        n = len(self.writes)
        self.writes.append(data)
        delay = self.delays.popleft() if self.delays else self.default_delay_s
        if delay is None:
            self.dropped += 1
        elif self.engine is not None:
            asyncio.get_running_loop().call_later(delay, self.engine.offer, Reply(data[0], n))


@dataclass
class Events:
    items: list[DeviceEvent] = field(default_factory=list)

    def __call__(self, topic: str, message: object) -> None:
        if isinstance(message, DeviceEvent):
            self.items.append(message)

    def kinds(self, kind: str) -> list[DeviceEvent]:
        return [e for e in self.items if e.kind == kind]


def engine(
    peer: Peer,
    events: Events | None = None,
    *,
    timeout_s: float = 0.02,
    retries: int = 2,
    guard_s: float = 0.02,
    rule: SilenceRule | None = None,
) -> Transactor[Reply]:
    txn: Transactor[Reply] = Transactor(
        "peer",
        peer.write,
        lambda: peer.up,
        publish=events if events is not None else Events(),
        timeout_s=timeout_s,
        retries=retries,
        guard_s=guard_s,
        rule=rule,
    )
    peer.engine = txn
    return txn


@dataclass
class Made:
    """The write index of each attempt a request made."""

    indices: list[int] = field(default_factory=list)


def unsequenced(peer: Peer, key: int, made: Made | None = None) -> Callable[[], Attempt[Reply]]:
    """An attempt on a protocol without sequence numbers (HerkuleX): matched by key."""

    def make() -> Attempt[Reply]:
        if made is not None:
            made.indices.append(len(peer.writes))
        return Attempt(bytes((key,)), lambda r: r.key == key, key=key)

    return make


def sequenced(peer: Peer, key: int, made: Made) -> Callable[[], Attempt[Reply]]:
    """An attempt on a protocol with a sequence number per attempt (the write index here)."""

    def make() -> Attempt[Reply]:
        n = len(peer.writes)
        made.indices.append(n)
        return Attempt(bytes((key,)), lambda r: r.n == n, key=key)

    return make


def same(reply: Reply) -> Reply:
    return reply


# --------------------------------------------------------------- late replies


async def test_late_reply_is_dropped_and_the_retry_gets_its_own_answer() -> None:
    peer = Peer(deque([0.03]))  # attempt 1 answered 30 ms late (timeout 20, guard 20)
    events = Events()
    txn = engine(peer, events)
    made = Made()
    reply = await txn.transact(unsequenced(peer, 1, made), same, what="read", idempotent=True)
    assert reply is not None and reply.n == made.indices[-1] == 1
    assert txn.timeouts == 1 and txn.late_replies == 1 and txn.retries_done == 1
    assert not txn.silent and not events.kinds("link_silent") and events.kinds("late_reply")


async def test_late_reply_is_never_the_next_requests_answer() -> None:
    """A request that is not retried times out; its reply arrives while the next request
    to the same servo (the same matcher) is about to go out: the drain takes it."""
    peer = Peer(deque([0.035]))
    txn = engine(peer)
    with pytest.raises(DeviceTimeout):
        await txn.transact(unsequenced(peer, 7), same, what="jog", idempotent=False)
    made = Made()
    reply = await txn.transact(unsequenced(peer, 7, made), same, what="read", idempotent=True)
    assert reply is not None and reply.n == made.indices[-1] == 1
    assert txn.late_replies == 1 and txn.timeouts == 1


async def test_cancelled_request_leaves_no_answer_for_the_next() -> None:
    peer = Peer(deque([0.015]))
    txn = engine(peer, timeout_s=0.05)
    task = asyncio.create_task(txn.transact(unsequenced(peer, 3), same, what="a", idempotent=True))
    await wait_until(lambda: len(peer.writes) == 1)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert not txn.arbiter.busy  # released on cancellation
    made = Made()
    reply = await txn.transact(unsequenced(peer, 3, made), same, what="b", idempotent=True)
    assert reply is not None and reply.n == made.indices[-1] == 1
    assert txn.late_replies == 1


async def test_cancelled_waiter_passes_the_line_on() -> None:
    peer = Peer(deque([0.03]))
    txn = engine(peer, timeout_s=0.1)
    first = asyncio.create_task(txn.transact(unsequenced(peer, 1), same, what="1", idempotent=True))
    await wait_until(lambda: len(peer.writes) == 1)
    queued = asyncio.create_task(
        txn.transact(unsequenced(peer, 2), same, what="2", idempotent=True)
    )
    await asyncio.sleep(0)
    queued.cancel()
    with pytest.raises(asyncio.CancelledError):
        await queued
    assert (await first) is not None
    assert (await txn.transact(unsequenced(peer, 3), same, what="3", idempotent=True)) is not None
    assert [w[0] for w in peer.writes] == [1, 3]


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(1, 3),  # the servo
            st.booleans(),  # idempotent
            st.lists(st.one_of(st.none(), st.floats(0.0, 0.035)), min_size=1, max_size=4),
        ),
        min_size=1,
        max_size=5,
    )
)
async def test_no_answer_is_ever_a_stale_one(
    script: list[tuple[int, bool, list[float | None]]],
) -> None:
    """Random requests, replies dropped or up to timeout + guard late (the HerkuleX
    contract): every answer returned is the reply to that request's last attempt, and every
    reply that came but answered nothing is counted late."""
    peer = Peer(deque(d for _, _, delays in script for d in delays), default_delay_s=0.001)
    txn = engine(peer, timeout_s=0.02, guard_s=0.02, retries=1)
    for key, idempotent, _ in script:
        made = Made()
        try:
            reply = await txn.transact(
                unsequenced(peer, key, made), same, what="r", idempotent=idempotent
            )
        except DeviceTimeout:
            continue
        assert reply is not None and reply.n == made.indices[-1]
    delivered = len(peer.writes) - peer.dropped
    await wait_until(lambda: txn.answered + txn.late_replies == delivered)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.one_of(st.none(), st.floats(0.0, 0.2)), min_size=1, max_size=6))
async def test_sequenced_protocol_needs_no_drain(delays: list[float | None]) -> None:
    """With a sequence number per attempt (micro-servo, rolling base, GeoCOM) a reply of
    any lateness is told apart: the answer is always the last attempt's."""
    peer = Peer(deque(delays))
    txn = engine(peer, timeout_s=0.02, guard_s=0.0, retries=2)
    made = Made()
    try:
        reply = await txn.transact(sequenced(peer, 1, made), same, what="r", idempotent=True)
    except DeviceTimeout:
        assert txn.silent
        return
    assert reply is not None and reply.n == made.indices[-1]


# ------------------------------------------------------------- the silence rule


async def test_one_lost_reply_is_no_fault() -> None:
    peer = Peer(deque([None]))
    events = Events()
    txn = engine(peer, events)
    assert await txn.transact(unsequenced(peer, 1), same, what="r", idempotent=True) is not None
    assert txn.timeouts == 1 and not txn.silent and not events.kinds("link_silent")


async def test_two_lost_replies_in_a_row_are_no_fault_either() -> None:
    peer = Peer(deque([None, None]))
    txn = engine(peer, timeout_s=0.05, guard_s=0.0)
    assert await txn.transact(unsequenced(peer, 1), same, what="r", idempotent=True) is not None
    assert txn.timeouts == 2 and not txn.silent and txn.health.consecutive == 0


async def test_sustained_silence_is_a_fault_by_the_rule() -> None:
    peer = Peer(default_delay_s=None)
    events = Events()
    txn = engine(peer, events, timeout_s=0.02, guard_s=0.02, retries=1)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    with pytest.raises(DeviceTimeout):
        await txn.transact(unsequenced(peer, 1), same, what="r", idempotent=True)
    took = loop.time() - t0
    # >= 3 misses spanning >= 0.3 s, and no longer than the stated worst case
    assert len(peer.writes) >= 3 and took >= 0.3
    assert took <= txn.worst_case_s() + 0.25  # (slack: a loaded loop wakes late)
    assert txn.silent and len(events.kinds("link_silent")) == 1
    # while silent: one probe per request, and one answer ends the silence
    with pytest.raises(DeviceTimeout):
        await txn.transact(unsequenced(peer, 1), same, what="r", idempotent=True)
    assert txn.timeouts == len(peer.writes)
    peer.default_delay_s = 0.001
    assert await txn.transact(unsequenced(peer, 1), same, what="r", idempotent=True) is not None
    assert not txn.silent and events.kinds("link_resumed")


async def test_misses_of_unretried_requests_add_up_to_the_rule() -> None:
    peer = Peer(default_delay_s=None)
    txn = engine(peer, timeout_s=0.11, guard_s=0.0)
    for n in range(3):
        assert not txn.silent
        with pytest.raises(DeviceTimeout):
            await txn.transact(unsequenced(peer, 1), same, what="drive", idempotent=False)
        assert len(peer.writes) == n + 1  # never retried
    assert txn.silent  # 3 misses over 0.33 s


@settings(max_examples=200)
@given(
    st.lists(
        st.one_of(st.just("answer"), st.floats(0.001, 0.2)),  # a miss lasting that long
        max_size=30,
    )
)
def test_silence_tracker_follows_the_rule(events: list[str | float]) -> None:
    """Silent exactly when the current run of misses is >= 3 long and spans >= 0.3 s."""
    tracker = SilenceTracker(SilenceRule(misses=3, span_s=0.3))
    now = 0.0
    run: list[tuple[float, float]] = []
    for e in events:
        if e == "answer":
            tracker.answered()
            run = []
        else:
            assert isinstance(e, float)
            run.append((now, now + e))
            tracker.miss(now, now + e)
            now += e
        expected = len(run) >= 3 and run[-1][1] - run[0][0] >= 0.3 - 1e-9
        assert tracker.silent == expected


# ---------------------------------------------------------- retries and budgets


async def test_only_idempotent_requests_are_retried() -> None:
    peer = Peer(deque([None]))
    txn = engine(peer)
    with pytest.raises(DeviceTimeout):
        await txn.transact(unsequenced(peer, 1), same, what="jog", idempotent=False)
    assert len(peer.writes) == 1 and txn.retries_done == 0
    peer.delays.extend([None])
    assert await txn.transact(unsequenced(peer, 1), same, what="read", idempotent=True)
    assert len(peer.writes) == 3 and txn.retries_done == 1


class Garbled(Exception):
    pass


async def test_garbled_replies_are_retried_as_often_as_set() -> None:
    peer = Peer()
    txn: Transactor[Reply] = Transactor(
        "peer", peer.write, lambda: True, timeout_s=0.02, retries=2, retry_on=(Garbled,)
    )
    peer.engine = txn

    def garbled(reply: Reply) -> Reply:
        raise Garbled(f"reply {reply.n} fails its check")

    with pytest.raises(Garbled):
        await txn.transact(unsequenced(peer, 1), garbled, what="r", idempotent=True)
    assert len(peer.writes) == 3 and not txn.silent  # the device answered: not silence


async def test_closed_port_fails_at_once_and_port_loss_fails_the_pending() -> None:
    peer = Peer(default_delay_s=None)
    txn = engine(peer, timeout_s=1.0)
    peer.up = False
    with pytest.raises(NotConnected):
        await txn.transact(unsequenced(peer, 1), same, what="r", idempotent=True)
    peer.up = True
    task = asyncio.create_task(txn.transact(unsequenced(peer, 1), same, what="r", idempotent=True))
    await wait_until(lambda: len(peer.writes) == 1)
    txn.fail(NotConnected("port lost"))
    with pytest.raises(NotConnected):
        await task
    assert not txn.arbiter.busy


@settings(max_examples=200)
@given(
    timeout_s=st.floats(0.005, 1.0),
    guard_s=st.floats(0.0, 0.2),
    retries=st.integers(0, 5),
    misses=st.integers(1, 6),
    span_s=st.floats(0.0, 2.0),
)
def test_worst_case_covers_every_retry_the_rule_allows(
    timeout_s: float, guard_s: float, retries: int, misses: int, span_s: float
) -> None:
    txn: Transactor[Reply] = Transactor(
        "x",
        lambda _d: None,
        lambda: True,
        timeout_s=timeout_s,
        retries=retries,
        guard_s=guard_s,
        rule=SilenceRule(misses, span_s),
    )
    attempt_s = timeout_s + guard_s
    worst = txn.worst_case_s()
    assert worst >= (1 + retries) * attempt_s - 1e-9  # the retries asked for
    assert worst >= min(misses, txn.max_attempts(True)) * attempt_s - 1e-9
    # the cap: enough misses of at least timeout_s each to satisfy both halves of the rule
    cap = txn.max_attempts(True)
    assert cap >= misses and (cap - 1) * timeout_s >= span_s - 1e-9
    assert txn.worst_case_s(idempotent=False) == pytest.approx(attempt_s)


async def test_priority_request_jumps_the_queue() -> None:
    peer = Peer(deque([0.2]), default_delay_s=0.001)
    txn = engine(peer, timeout_s=0.5)
    first = asyncio.create_task(txn.transact(unsequenced(peer, 1), same, what="1", idempotent=True))
    await wait_until(lambda: len(peer.writes) == 1)
    queued = [
        asyncio.create_task(txn.transact(unsequenced(peer, k), same, what="q", idempotent=True))
        for k in (2, 3, 4)
    ]
    await wait_until(lambda: txn.arbiter.waiting == 3)
    urgent = asyncio.create_task(
        txn.transact(unsequenced(peer, 9), same, what="stop", idempotent=False, priority=True)
    )
    await wait_until(lambda: txn.arbiter.waiting == 4)
    assert len(peer.writes) == 1  # all four queued while the first is on the wire
    await asyncio.gather(first, urgent, *queued)
    assert [w[0] for w in peer.writes] == [1, 9, 2, 3, 4]


async def test_arbiter_serves_priority_then_fifo() -> None:
    arbiter = ChainArbiter()
    order: list[str] = []
    await arbiter.acquire()

    async def take(name: str, priority: bool) -> None:
        async with arbiter.hold(priority):
            order.append(name)

    tasks = [
        asyncio.create_task(take(n, p))
        for n, p in (("a", False), ("b", False), ("P", True), ("c", False), ("Q", True))
    ]
    await asyncio.sleep(0)
    arbiter.release()
    await asyncio.gather(*tasks)
    assert order == ["P", "Q", "a", "b", "c"] and not arbiter.busy


# ------------------------------------------------- the arm's chains over real ptys


@dataclass
class Arm:
    hx_emu: HerkulexEmulator
    ms_emu: MicroServoEmulator
    hx: HerkulexBus
    ms: MicroServoBus
    io: ArmIo


@contextlib.asynccontextmanager
async def arm(directory: Path, scenario: Scenario) -> AsyncIterator[Arm]:
    world = World(scenario)
    hx_ids = {n: i + 1 for i, n in enumerate(HERKULEX_JOINTS)}
    ms_ids = {n: i + 1 for i, n in enumerate(MICRO_JOINTS)}
    hx_emu = HerkulexEmulator([ServoSim(sid, n) for n, sid in hx_ids.items()], world)
    ms_emu = MicroServoEmulator(
        [
            MicroServoSim.linear_guide(sid, n) if n == "linear_guide" else MicroServoSim(sid, n)
            for n, sid in ms_ids.items()
        ],
        world,
    )
    world.add(hx_emu)
    world.add(ms_emu)
    ports = [PtyPort("herkulex", hx_emu, directory, 115200)]
    ports.append(PtyPort("microservo", ms_emu, directory, 115200))
    for p in ports:
        p.open()
    hx = HerkulexBus(ports[0].path, joints=hx_ids, reconnect_interval_s=0.05)
    ms = MicroServoBus(ports[1].path, joints=ms_ids, reconnect_interval_s=0.05)
    tasks = [asyncio.create_task(hx.run()), asyncio.create_task(ms.run())]
    try:
        await hx.wait_connected(2.0)
        await ms.wait_connected(2.0)
        yield Arm(hx_emu, ms_emu, hx, ms, ArmIo(hx, ms))
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for emu in (hx_emu, ms_emu):
            emu.cancel_pending()
        for p in ports:
            p.close()


def late(emulators: Iterable[HerkulexEmulator | MicroServoEmulator], late_s: float) -> None:
    for emu in emulators:
        emu.faults.update({"late_next": 1, "late_s": late_s})


@pytest.mark.hil  # both arm emulators on ptys
async def test_one_late_reply_per_chain_is_no_fault_and_no_failed_bring_up(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    """What bring-up does to the arm (torque on, read), each chain's first reply 70 ms
    late (its timeout 50 ms): retried inside, no ArmError, no silent chain."""
    async with arm(hil_dir, paper_scenario) as a:
        late([a.ms_emu], 0.07)
        await a.io.torque_on()  # the micro-servo TORQUEs are answered; the HerkuleX's are not
        late([a.hx_emu, a.ms_emu], 0.07)
        reading = await a.io.read()
        assert not reading.faults and set(reading.overloads) >= set(MICRO_JOINTS)
        assert a.hx.timeouts == 1 and a.ms.timeouts == 2
        await wait_until(lambda: a.hx.late_replies == 1 and a.ms.late_replies == 2)
        assert not a.hx.silent and not a.ms.silent
        for _ in range(3):  # the lines are clean: the next reads are answered first time
            await a.io.read()
        assert a.hx.timeouts == 1 and a.ms.timeouts == 2


@pytest.mark.hil  # both arm emulators on ptys
async def test_sustained_silence_is_an_arm_error_within_the_derived_deadline(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with arm(hil_dir, paper_scenario) as a:
        a.hx_emu.faults.update({"silent": True})
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(ArmError, match="herkulex chain") as err:
            await a.io.read()
        assert isinstance(err.value.__cause__, DeviceTimeout)  # the engine's, not the outer
        assert a.hx.silent
        assert 0.3 <= loop.time() - t0 <= a.io.read_deadline_s


@pytest.mark.hil  # both arm emulators on ptys
async def test_bring_up_waits_out_a_chain_silent_at_start_up(
    hil_dir: Path, paper_scenario: Scenario
) -> None:
    async with arm(hil_dir, paper_scenario) as a:
        a.hx_emu.faults.update({"silent": True})
        loop = asyncio.get_running_loop()
        loop.call_later(0.8, a.hx_emu.faults.update, {"silent": False})
        reading = await a.io.first_reading(5.0)
        assert not reading.faults and not a.hx.silent
        # a chain that stays silent is a failed bring-up once the time is up
        a.ms_emu.faults.update({"silent": True})
        t0 = loop.time()
        with pytest.raises(ArmError, match="microservo chain"):
            await a.io.first_reading(1.5)
        assert loop.time() - t0 <= 1.5 + a.io.read_deadline_s


def test_outer_arm_deadlines_are_never_shorter_than_the_inner_budgets() -> None:
    for timeout_s, retries in ((0.05, 2), (0.02, 0), (0.2, 5)):
        hx = HerkulexBus("/dev/null", request_timeout_s=timeout_s, retries=retries)
        ms = MicroServoBus("/dev/null", request_timeout_s=timeout_s, retries=retries)
        io = ArmIo(hx, ms)
        per_read = (ArmIo.HERKULEX_PER_READ + 1) * hx.worst_case_s()
        assert io.deadline_s("herkulex", ArmIo.HERKULEX_PER_READ) >= per_read
        assert io.read_deadline_s >= (ArmIo.MICRO_PER_READ + 1) * ms.worst_case_s()
        # one request's own budget: every attempt the engine may make, each timeout + guard
        assert hx.worst_case_s() >= (1 + retries) * (timeout_s + hx.txn.guard_s)
        assert io.deadline_s("herkulex", 1) >= 3 * timeout_s
        assert ArmIo(hx, ms, io_timeout_s=10.0).deadline_s("microservo", 1) == 10.0
    # the defaults, as the report quotes them
    io = ArmIo(HerkulexBus("/dev/null"), MicroServoBus("/dev/null"))
    assert math.isclose(io.herkulex.worst_case_s(), 0.45)
    assert math.isclose(io.micro.worst_case_s(), 0.35)
    assert math.isclose(io.read_deadline_s, (3 + 1) * 0.45)  # three position reads + 1
