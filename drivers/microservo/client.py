"""The micro-servo chain (wrist roll, wrist pitch, linear guide) as the controllers see it.

The request/reply discipline is the shared engine's (:mod:`drivers.common.transaction`):
one transaction at a time on the half-duplex line, a reply matched by (address,
sequence number) — every attempt gets a new sequence number, so a late reply to an
earlier attempt can never be taken for the current one and no post-timeout drain is
needed — a timeout on every request, retries for idempotent requests only (PING,
READ_STATE, READ_PROBE, TORQUE, CLEAR_FAULTS, STOP), the engine's one rule for a
silent chain, no wait for a reply after broadcasts, torque-off ahead of the queue,
pending requests failed at once on disconnect.

Units at this API are SI: rad for the wrist joints, m for the linear guide (the
wire carries µrad / µm). Published: ``microservo/raw`` (RawFrame, every frame and
skipped byte), ``microservo/state`` (:class:`MicroServoState`), ``microservo/probe``
(:class:`ProbeSample`, the inspection probe's board, protocol v1.1), ``microservo/event``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from drivers.common.errors import DeviceTimeout, DriverError, NotConnected
from drivers.common.sink import EventLimiter, Publish, RawFrame, discard
from drivers.common.transaction import Attempt, TransactionClient, Transactor
from drivers.common.transport import SerialLink
from drivers.microservo.codec import (
    BROADCAST,
    DEFAULT_PROBE_ADDRESS,
    MAX_SYNC_READ,
    PROTOCOL_MAJOR,
    BadCrc,
    ClearFaults,
    Cmd,
    Frame,
    FrameReader,
    Garbage,
    JointKind,
    MicroServoCodecError,
    Nak,
    NakReason,
    Ping,
    PingReply,
    ProbeFlags,
    ProbeReply,
    ReadProbe,
    ReadState,
    Reply,
    Request,
    SetAddress,
    SetGoal,
    SetTorque,
    StateReply,
    Status,
    StatusReply,
    Stop,
    SyncGoal,
    SyncRead,
    TorqueMode,
    decode,
    probe_reading_from_wire,
)

Severity = Literal["debug", "info", "warning", "error"]


class MicroServoError(DriverError):
    """Root of the micro-servo client's errors."""


class MicroServoTimeout(DeviceTimeout, MicroServoError):
    pass


class MicroServoNotConnected(NotConnected, MicroServoError):
    pass


class MicroServoReplyError(MicroServoError):
    """A reply came back corrupted or malformed."""


class MicroServoRefused(MicroServoError):
    """The board answered NAK."""

    def __init__(self, nak: Nak) -> None:
        super().__init__(
            f"servo {nak.addr} refused command 0x{nak.rejected:02x}: {nak.reason.name}"
        )
        self.nak = nak


class MicroServoVersionError(MicroServoError):
    """The board speaks another major protocol version."""


class MicroServoProbeFault(MicroServoError):
    """The probe board answered but has no valid sample (head unplugged or faulty)."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True, slots=True)
class ProbeSample:
    """One inspection-probe sample (topic ``microservo/probe``)."""

    reading: float
    """0.0 (sound surface) … 1.0 (strongest defect signal)."""
    contact: bool
    """The probe head touches a surface; readings off contact are meaningless."""
    counter: int
    """The board's sample counter (wraps at 2³²): unchanged means no new sample."""
    t_mono_ns: int
    """Host monotonic clock when the reply arrived."""
    status: int = 0
    """The probe board's status flags (codec.Status)."""


_MOVING = int(Status.MOVING)
_IN_POSITION = int(Status.IN_POSITION)
_TORQUE_ON = int(Status.TORQUE_ON)
_OVERLOAD = int(Status.OVERLOAD)


@dataclass(frozen=True, slots=True)
class MicroServoState:
    """One board's state (topic ``microservo/state``); SI units."""

    device: str
    addr: int
    joint: str | None
    position: float
    """rad, or m for the linear guide."""
    velocity: float
    current_a: float
    status: int
    t_mono_ns: int

    @property
    def flags(self) -> Status:
        return Status(self.status)

    # (plain int masks: ``int & IntFlag`` builds an IntFlag, several µs each at 150 Hz)
    @property
    def moving(self) -> bool:
        return bool(self.status & _MOVING)

    @property
    def in_position(self) -> bool:
        return bool(self.status & _IN_POSITION)

    @property
    def torque_on(self) -> bool:
        return bool(self.status & _TORQUE_ON)

    @property
    def overloaded(self) -> bool:
        return bool(self.status & _OVERLOAD)


TorqueArg = TorqueMode | Literal["on", "off", "free", "brake"]
_TORQUE = {
    "on": TorqueMode.ON,
    "off": TorqueMode.FREE,
    "free": TorqueMode.FREE,
    "brake": TorqueMode.BRAKE,
}
_IDEMPOTENT = (Ping, ReadState, SetTorque, ClearFaults, Stop, ReadProbe, SyncRead)
SYNC_READ_MINOR = 2
"""Boards at protocol v1.2 or later answer SYNC_READ (learnt from their PING)."""


def _micro(value_si: float) -> int:
    return round(value_si * 1e6)


class MicroServoBus(TransactionClient):
    """One micro-servo chain on one serial port."""

    def __init__(
        self,
        url: str,
        baud: int = 115200,
        *,
        publish: Publish = discard,
        request_timeout_s: float = 0.05,
        retries: int = 2,
        joints: Mapping[str, int] | None = None,
        reconnect_interval_s: float = 0.5,
        device: str = "microservo",
        probe_addr: int = DEFAULT_PROBE_ADDRESS,
    ) -> None:
        self.device = device
        self.probe_addr = probe_addr
        """The inspection probe's board (``[microservo] probe_id``)."""
        self.publish = publish
        self._events = EventLimiter(publish, device)
        self.joints: dict[str, int] = dict(joints or {})
        self._names = {a: n for n, a in self.joints.items()}
        self.kinds: dict[int, JointKind] = {}
        """Learnt from PING; until then a joint named ``linear_guide`` is taken as linear."""
        self.versions: dict[int, tuple[int, int]] = {}
        """(major, minor) per board, learnt from PING: SYNC_READ only to boards ≥ v1.2."""
        self._sync_replies: dict[int, Frame] = {}
        """The replies of the SYNC_READ attempt on the line (one attempt at a time)."""
        self.link = SerialLink(
            device, url, baud, self._on_data, self._on_state, publish, reconnect_interval_s
        )
        self.reader = FrameReader()
        self.txn: Transactor[Frame] = Transactor.on_link(
            self.link,
            publish,
            request_timeout_s,
            retries,
            timeout_error=MicroServoTimeout,
            not_connected=MicroServoNotConnected,
            retry_on=(MicroServoReplyError,),
            on_miss=self._flush_at_timeout,
        )
        self._seq = 0
        self.bad_frames = 0
        self.bytes_in = 0
        self.echoes = 0
        self.probe_stale_reads = 0
        """READ_PROBE replies whose counter had not advanced since the previous one."""
        self._probe_counter: int | None = None
        self.broadcast_guard_s = 0.001
        """Silence after a broadcast's last byte while the boards execute it (spec §8)."""

    # ------------------------------------------------------------------ link
    @property
    def connected(self) -> bool:
        return self.link.connected

    async def run(self) -> None:
        await self.link.run()

    async def wait_connected(self, timeout_s: float) -> None:
        await self.link.wait_connected(timeout_s)

    def joint_addr(self, name: str) -> int:
        try:
            return self.joints[name]
        except KeyError:
            known = sorted(self.joints)
            raise KeyError(f"{self.device}: no joint {name!r}; known {known}") from None

    def kind(self, addr: int) -> JointKind:
        if addr in self.kinds:
            return self.kinds[addr]
        return JointKind.LINEAR if self._names.get(addr) == "linear_guide" else JointKind.ROTARY

    def _event(self, kind: str, detail: str, severity: Severity = "info") -> None:
        self._events(kind, detail, severity)

    def _raw(self, direction: Literal["tx", "rx"], data: bytes, note: str = "") -> None:
        self.publish(f"{self.device}/raw", RawFrame.of(self.device, direction, data, note))

    def _on_state(self, up: bool) -> None:
        if not up:
            self.txn.fail(MicroServoNotConnected(f"{self.device}: port lost"))
            leftover = self.reader.flush()
            if leftover:
                self._raw("rx", leftover, "partial frame at disconnect")

    def _flush_at_timeout(self) -> None:
        leftover = self.reader.flush()
        if leftover:
            self._raw("rx", leftover, "partial frame at timeout")

    def _on_data(self, data: bytes) -> None:
        self.bytes_in += len(data)
        for item in self.reader.feed(data):
            if isinstance(item, Garbage):
                self._raw("rx", item.data, "garbage")
                continue
            if isinstance(item, BadCrc):
                self.bad_frames += 1
                self._raw("rx", item.data, "bad crc")
                self._event("bad_crc", f"frame claiming address {item.claimed_addr}", "warning")
                self.txn.fail(
                    MicroServoReplyError(f"{self.device}: reply corrupted"), key=item.claimed_addr
                )
                continue
            if not item.is_reply:
                # a single-wire adapter hears the host's own frames: not a reply
                self.echoes += 1
                self._raw("rx", item.to_bytes(), "echo")
                continue
            self._raw("rx", item.to_bytes())
            self.txn.offer(item)

    # ----------------------------------------------------------- transactions
    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    async def request(self, request: Request, *, priority: bool = False) -> Reply | None:
        """Send a request; its decoded reply (``None`` for a broadcast)."""
        return await self._transact(request, priority, isinstance(request, _IDEMPOTENT))

    async def _transact(
        self, request: Request, priority: bool, idempotent: bool = False
    ) -> Reply | None:
        frame = request.to_frame()
        return await self.txn.transact(
            lambda: self._attempt(frame),
            lambda f: self._decode(f, frame.command),
            what=f"{type(request).__name__} to servo {frame.addr}",
            idempotent=idempotent,
            priority=priority,
        )

    def _attempt(self, template: Frame) -> Attempt[Frame]:
        seq = self._next_seq()
        frame = Frame(template.addr, template.ctrl, seq, template.payload)
        data = frame.to_bytes()
        if frame.addr == BROADCAST:
            # no reply: hold the line while the bytes go out and the boards execute it
            return Attempt(data, hold_s=len(data) * 10 / self.link.baud + self.broadcast_guard_s)
        want = (frame.addr, seq)
        return Attempt(data, lambda f: (f.addr, f.seq) == want, key=frame.addr)

    def _decode(self, reply_frame: Frame, command: int) -> Reply:
        try:
            reply = decode(reply_frame)
        except MicroServoCodecError as exc:
            raise MicroServoReplyError(f"{self.device}: malformed reply: {exc}") from exc
        if isinstance(reply, Nak):
            self._event("nak", f"servo {reply.addr}: {reply.reason.name}", "warning")
            raise MicroServoRefused(reply)
        if reply.command != command:
            raise MicroServoReplyError(
                f"{self.device}: reply to 0x{reply.command:02x}, asked 0x{command:02x}"
            )
        return reply  # type: ignore[return-value]

    # ---------------------------------------------------------------- commands
    async def ping(self, addr: int) -> PingReply:
        """Protocol version, joint kind, firmware and range; refuses another major version."""
        reply = await self.request(Ping(addr))
        assert isinstance(reply, PingReply)
        if reply.protocol_major != PROTOCOL_MAJOR:
            self._event("version_mismatch", f"servo {addr}: v{reply.protocol_major}", "error")
            raise MicroServoVersionError(
                f"{self.device}: servo {addr} speaks v{reply.protocol_major}."
                f"{reply.protocol_minor}, this driver v{PROTOCOL_MAJOR}"
            )
        self.kinds[addr] = reply.kind
        self.versions[addr] = (reply.protocol_major, reply.protocol_minor)
        return reply

    async def identify(self, addrs: Iterable[int]) -> None:
        """PING every board not yet known (its kind and protocol version), once."""
        for a in addrs:
            if a not in self.versions:
                await self.ping(a)

    def sync_read_ok(self, addrs: Sequence[int]) -> bool:
        """Whether one SYNC_READ can read these boards: all actuators known (PING) at v1.2+."""
        return 1 < len(addrs) <= MAX_SYNC_READ and all(
            self.versions.get(a, (0, 0))[1] >= SYNC_READ_MINOR
            and self.kinds.get(a) is not JointKind.PROBE
            for a in addrs
        )

    async def set_goal(self, addr: int, goal: float, playtime_s: float) -> int:
        """One board's goal (rad or m) reached at the end of ``playtime_s``; its status."""
        reply = await self.request(SetGoal(addr, _micro(goal), _playtime_ms(playtime_s)))
        assert isinstance(reply, StatusReply)
        return reply.status

    async def sync_goals(self, goals: Mapping[int, float], playtime_s: float) -> None:
        """Goals for several boards in one broadcast frame (no reply), one playtime."""
        pairs = tuple((addr, _micro(q)) for addr, q in goals.items())
        await self.request(SyncGoal(_playtime_ms(playtime_s), pairs))

    async def move_joints(self, goals: Mapping[str, float], playtime_s: float) -> None:
        """Joint names → rad / m, reached together at the end of ``playtime_s``."""
        await self.sync_goals({self.joint_addr(n): q for n, q in goals.items()}, playtime_s)

    async def read_state(self, addr: int) -> MicroServoState:
        reply = await self.request(ReadState(addr))
        assert isinstance(reply, StateReply)
        state = self._state(reply, time.monotonic_ns())
        self.publish(f"{self.device}/state", state)
        return state

    async def read_probe(self) -> ProbeSample:
        """The inspection probe's latest sample (READ_PROBE to ``probe_addr``), published
        on ``{device}/probe``. Retried like READ_STATE; ``MicroServoProbeFault`` when the
        board flags the sample invalid (the head unplugged), ``MicroServoRefused`` when the
        address holds a board without a probe (v1.0 boards answer NAK UNKNOWN_COMMAND)."""
        reply = await self.request(ReadProbe(self.probe_addr))
        assert isinstance(reply, ProbeReply)
        t = time.monotonic_ns()
        if not reply.flags & ProbeFlags.VALID:
            self._event("probe_fault", f"probe {reply.addr}: no valid sample", "error")
            raise MicroServoProbeFault(
                f"{self.device}: probe {reply.addr} has no valid sample "
                f"(status {Status(reply.status)!r})",
                reply.status,
            )
        if reply.counter == self._probe_counter:
            self.probe_stale_reads += 1
        self._probe_counter = reply.counter
        sample = ProbeSample(
            probe_reading_from_wire(reply.reading),
            bool(reply.flags & ProbeFlags.CONTACT),
            reply.counter,
            t,
            reply.status,
        )
        self.publish(f"{self.device}/probe", sample)
        return sample

    async def read_states(self, addrs: Iterable[int]) -> dict[int, MicroServoState]:
        """Several boards' states: one SYNC_READ where every board speaks v1.2 (learnt by
        :meth:`identify`), else one READ_STATE each."""
        addrs = list(addrs)
        if not self.sync_read_ok(addrs):
            return {a: await self.read_state(a) for a in addrs}
        request = SyncRead(tuple(addrs))
        replies = await self.txn.transact(
            lambda: self._sync_attempt(request.addrs),
            self._decode_sync,
            what=f"SyncRead of servos {', '.join(map(str, addrs))}",
            idempotent=True,
        )
        assert replies is not None
        t = time.monotonic_ns()
        out: dict[int, MicroServoState] = {}
        for a in addrs:
            out[a] = state = self._state(replies[a], t)
            self.publish(f"{self.device}/state", state)
        return out

    async def read_joint_states(
        self, names: Iterable[str] | None = None
    ) -> dict[str, MicroServoState]:
        names = list(names) if names is not None else list(self.joints)
        states = await self.read_states([self.joint_addr(n) for n in names])
        return {n: states[self.joint_addr(n)] for n in names}

    def _sync_attempt(self, addrs: tuple[int, ...]) -> Attempt[Frame]:
        seq = self._next_seq()
        data = SyncRead(addrs, seq).to_frame().to_bytes()
        got: dict[int, Frame] = {}
        self._sync_replies = got
        want = frozenset(addrs)
        n = len(addrs)

        def matches(f: Frame) -> bool | None:
            if f.seq != seq or f.addr not in want or f.addr in got:
                return False
            got[f.addr] = f
            return len(got) == n or None  # the last board's completes it

        return Attempt(data, matches, key=want)

    def _decode_sync(self, last: Frame) -> dict[int, StateReply]:
        out: dict[int, StateReply] = {}
        for addr, frame in self._sync_replies.items():
            reply = self._decode(frame, Cmd.READ_STATE)
            assert isinstance(reply, StateReply)
            out[addr] = reply
        return out

    def _state(self, reply: StateReply, t_mono_ns: int) -> MicroServoState:
        addr = reply.addr
        return MicroServoState(
            self.device,
            addr,
            self._names.get(addr),
            reply.position / 1e6,
            reply.velocity / 1e6,
            reply.current_ma / 1000,
            reply.status,
            t_mono_ns,
        )

    async def torque(self, addrs: int | Iterable[int], mode: TorqueArg) -> None:
        value = _TORQUE[mode] if isinstance(mode, str) else TorqueMode(mode)
        for a in [addrs] if isinstance(addrs, int) else list(addrs):
            await self.request(SetTorque(a, value))

    async def clear_faults(self, addr: int) -> int:
        reply = await self.request(ClearFaults(addr))
        return reply.status if isinstance(reply, StatusReply) else 0

    async def stop(self, addr: int) -> None:
        await self.request(Stop(addr))

    async def set_address(self, addr: int, new_addr: int) -> None:
        """Re-address a board (stored in its flash); not retried."""
        await self.request(SetAddress(addr, new_addr))

    async def emergency_torque_off(self, repeats: int = 2) -> None:
        """Broadcast torque free ahead of every queued request."""
        self._event("emergency_torque_off", "broadcast TORQUE free", "warning")
        for _ in range(repeats):
            await self._transact(SetTorque(BROADCAST, TorqueMode.FREE), priority=True)


def _playtime_ms(playtime_s: float) -> int:
    return max(0, min(0xFFFF, round(playtime_s * 1000)))


__all__ = [
    "MicroServoBus",
    "MicroServoError",
    "MicroServoNotConnected",
    "MicroServoProbeFault",
    "MicroServoRefused",
    "MicroServoReplyError",
    "MicroServoState",
    "MicroServoTimeout",
    "MicroServoVersionError",
    "NakReason",
    "ProbeSample",
]
