"""The HerkuleX chain as the controllers see it: one async client per daisy chain.

The request/reply discipline is the shared engine's
(:mod:`drivers.common.transaction`: the priority arbiter, so
:meth:`HerkulexBus.emergency_torque_off` is the next thing on the wire; the pending
reply; retries; late replies; the one rule for a silent chain). HerkuleX replies
carry no sequence number: a reply is matched by servo ID, ACK command and, for a
read, the register address and length, and after a missed reply the engine drains
for ``late_guard_s`` (50 ms: a DRS servo answers within ~2 ms of the request; the
guard covers a host or emulator stalled for as long again as the timeout) so the
late reply is dropped, not taken for the next answer. The client knows every
servo's ACK policy (RAM 1; it tracks its own writes to it) and never waits for a
reply the policy will not send; broadcasts get none. Reads, STAT and register
writes are idempotent (retried); jogs, REBOOT and ROLLBACK are not (a jog restarts
its profile). A disconnect fails every pending request at once; :meth:`run` keeps
the port open and reopens it when it comes back.

Published: every frame in and out as :class:`RawFrame` on ``herkulex/raw``
(skipped garbage and bad packets included, with a note), each servo's status on
``herkulex/status`` (:class:`ServoStatus`: when it changes, and once a second while it
does not; ``last_status`` holds the latest ACK's), each decoded reading on
``herkulex/state`` (:class:`ServoReading`), and events on ``herkulex/event``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Literal

from drivers.common.errors import DeviceTimeout, DriverError, LinkError, NotConnected
from drivers.common.sink import EventLimiter, Publish, RawFrame, discard
from drivers.common.transaction import Attempt, ChainArbiter, TransactionClient, Transactor
from drivers.common.transport import SerialLink
from drivers.herkulex.codec import (
    ACK_OFFSET,
    BROADCAST_ID,
    DRS_0101,
    TICK_S,
    Ack,
    AckPolicy,
    BadChecksum,
    Garbage,
    HerkulexCodecError,
    IJog,
    IJogEntry,
    JogFlag,
    Packet,
    PacketReader,
    Ram,
    ReadAck,
    Reboot,
    RegisterRead,
    RegisterWrite,
    Request,
    Rollback,
    ServoModel,
    SJog,
    SJogEntry,
    Stat,
    StatusDetail,
    StatusError,
    TorqueMode,
    decode,
    playtime_ticks,
)


class HerkulexError(DriverError):
    """Root of the HerkuleX client's errors."""


class HerkulexTimeout(DeviceTimeout, HerkulexError):
    """A servo did not answer (after the retries allowed)."""


class HerkulexNotConnected(NotConnected, HerkulexError):
    """The chain's port is closed or was lost while waiting."""


class HerkulexReplyError(HerkulexError):
    """A reply came back corrupted (bad checksum or malformed) and was not retried."""


_OVERLOAD = int(StatusError.OVERLOAD)


@dataclass(frozen=True, slots=True)
class ServoStatus:
    """Status error and detail from any ACK (topic ``herkulex/status``)."""

    device: str
    servo_id: int
    joint: str | None
    status_error: int
    status_detail: int
    t_mono_ns: int

    @property
    def errors(self) -> StatusError:
        return StatusError(self.status_error)

    @property
    def detail(self) -> StatusDetail:
        return StatusDetail(self.status_detail)

    @property
    def moving(self) -> bool:
        return bool(self.status_detail & StatusDetail.MOVING)

    @property
    def in_position(self) -> bool:
        return bool(self.status_detail & StatusDetail.IN_POSITION)

    @property
    def motor_on(self) -> bool:
        return bool(self.status_detail & StatusDetail.MOTOR_ON)

    @property
    def overloaded(self) -> bool:
        return bool(self.status_error & _OVERLOAD)  # (an int mask: no IntFlag built per read)


Quantity = Literal["position", "speed", "pwm"]


@dataclass(frozen=True, slots=True)
class ServoReading:
    """A decoded register reading (topic ``herkulex/state``); ``value`` in rad, rad/s or PWM."""

    device: str
    servo_id: int
    joint: str | None
    quantity: Quantity
    raw: int
    value: float
    t_mono_ns: int


# The chain's link is the foundation's SerialLink (whose _drop skips a transport
# serial_asyncio already closed); the name stays because the micro-servo client imports it.
ChainLink = SerialLink


Severity = Literal["debug", "info", "warning", "error"]
TorqueArg = TorqueMode | Literal["on", "off", "free", "brake"]
_TORQUE_NAMES = {
    "on": TorqueMode.ON,
    "off": TorqueMode.FREE,
    "free": TorqueMode.FREE,
    "brake": TorqueMode.BRAKE,
}


class HerkulexBus(TransactionClient):
    """One HerkuleX daisy chain on one serial port."""

    def __init__(
        self,
        url: str,
        baud: int = 115200,
        *,
        publish: Publish = discard,
        request_timeout_s: float = 0.05,
        retries: int = 2,
        joints: Mapping[str, int] | None = None,
        models: Mapping[int, ServoModel] | None = None,
        ack_policy: AckPolicy | int = AckPolicy.READS,
        reconnect_interval_s: float = 0.5,
        device: str = "herkulex",
        late_guard_s: float = 0.05,
    ) -> None:
        self.device = device
        self.publish = publish
        self._events = EventLimiter(publish, device)
        self.joints: dict[str, int] = dict(joints or {})
        self._names = {sid: name for name, sid in self.joints.items()}
        self.models: dict[int, ServoModel] = dict(models or {})
        self.default_ack_policy = AckPolicy(ack_policy)
        self.ack_policy: dict[int, AckPolicy] = {}
        self.last_status: dict[int, ServoStatus] = {}
        self._status_published: dict[int, ServoStatus] = {}
        self.status_keepalive_ns = 1_000_000_000
        """``herkulex/status`` is published when a servo's status changes, and at least
        this often while it does not (every ACK carries it: at the arm's 50 Hz a copy per
        read was 150 identical messages a second for the recorder). ``last_status`` is
        updated at every ACK."""
        """Each servo's status error and detail from its latest ACK (every ACK carries them:
        a position read is also a status read)."""
        self.link = ChainLink(
            device, url, baud, self._on_data, self._on_state, publish, reconnect_interval_s
        )
        self.reader = PacketReader()
        self.txn: Transactor[Packet] = Transactor.on_link(
            self.link,
            publish,
            request_timeout_s,
            retries,
            guard_s=late_guard_s,
            timeout_error=HerkulexTimeout,
            not_connected=HerkulexNotConnected,
            retry_on=(HerkulexReplyError,),
            on_miss=self._flush_at_timeout,
        )
        self.bytes_in = 0
        self.echoes = 0
        self.bad_packets = 0

    # ------------------------------------------------------------------ link
    @property
    def connected(self) -> bool:
        return self.link.connected

    async def run(self) -> None:
        """Keep the port open for the life of the daemon (one long-lived task)."""
        await self.link.run()

    async def wait_connected(self, timeout_s: float) -> None:
        await self.link.wait_connected(timeout_s)

    def model(self, servo_id: int) -> ServoModel:
        return self.models.get(servo_id, DRS_0101)

    def joint_id(self, name: str) -> int:
        try:
            return self.joints[name]
        except KeyError:
            known = sorted(self.joints)
            raise KeyError(f"{self.device}: no joint {name!r}; known {known}") from None

    def _event(self, kind: str, detail: str, severity: Severity = "info") -> None:
        self._events(kind, detail, severity)

    def _on_state(self, up: bool) -> None:
        if not up:
            self.txn.fail(HerkulexNotConnected(f"{self.device}: port lost"))
            leftover = self.reader.flush()
            if leftover:
                self._raw("rx", leftover, "partial packet at disconnect")

    def _flush_at_timeout(self) -> None:
        leftover = self.reader.flush()
        if leftover:
            self._raw("rx", leftover, "partial packet at timeout")

    def _raw(self, direction: Literal["tx", "rx"], data: bytes, note: str = "") -> None:
        self.publish(f"{self.device}/raw", RawFrame.of(self.device, direction, data, note))

    def _on_data(self, data: bytes) -> None:
        self.bytes_in += len(data)
        for item in self.reader.feed(data):
            if isinstance(item, Garbage):
                self._raw("rx", item.data, "garbage")
                self._event("garbage", f"{len(item.data)} bytes skipped", "debug")
                continue
            if isinstance(item, BadChecksum):
                self.bad_packets += 1
                self._raw("rx", item.data, "bad checksum")
                self._event("bad_checksum", item.data.hex(), "warning")
                self.txn.fail(
                    HerkulexReplyError(f"{self.device}: reply from {item.pid} corrupted"),
                    key=item.pid,
                )
                continue
            if item.cmd < ACK_OFFSET:
                # a request heard back (single-wire adapter, or another host): not a reply
                self.echoes += 1
                self._raw("rx", item.to_bytes(), "echo")
                continue
            self._raw("rx", item.to_bytes())
            self.txn.offer(item)

    # ----------------------------------------------------------- transactions
    def expects_reply(self, request: Request, packet: Packet | None = None) -> bool:
        pid = (packet or request.to_packet()).pid
        if pid == BROADCAST_ID:
            return False
        if isinstance(request, Stat):
            return True
        policy = self.ack_policy.get(pid, self.default_ack_policy)
        if isinstance(request, RegisterRead):
            return policy >= AckPolicy.READS
        return policy >= AckPolicy.ALWAYS

    async def request(self, request: Request, *, priority: bool = False) -> ReadAck | Ack | None:
        """Send one request; the decoded ACK, or ``None`` when no ACK will come."""
        idempotent = isinstance(request, RegisterRead | Stat | RegisterWrite)
        return await self._transact(request, priority, idempotent)

    async def _transact(
        self, request: Request, priority: bool, idempotent: bool = False
    ) -> ReadAck | Ack | None:
        packet = request.to_packet()
        return await self.txn.transact(
            lambda: self._attempt(request, packet),
            self._decode,
            what=f"{type(request).__name__} to servo {packet.pid}",
            idempotent=idempotent,
            priority=priority,
        )

    def _attempt(self, request: Request, packet: Packet) -> Attempt[Packet]:
        matches = None
        if self.expects_reply(request, packet):
            want = (packet.pid, packet.cmd + ACK_OFFSET)
            if isinstance(request, RegisterRead):
                head = bytes((request.addr, request.length))

                def matches(p: Packet) -> bool:
                    return (p.pid, p.cmd) == want and p.data[:2] == head
            else:

                def matches(p: Packet) -> bool:
                    return (p.pid, p.cmd) == want

        return Attempt(
            packet.to_bytes(),
            matches,
            key=packet.pid,
            after_write=lambda: self._after_write(packet.pid, request),
        )

    def _after_write(self, pid: int, request: Request) -> None:
        if isinstance(request, RegisterWrite) and request.memory == "ram":
            self._note_policy_write(pid, request)
        elif isinstance(request, Reboot | Rollback):
            # RAM is reloaded from EEP: the policy is whatever EEP holds (the default here)
            for sid in self.joints.values() if pid == BROADCAST_ID else (pid,):
                self.ack_policy.pop(sid, None)

    def _decode(self, reply: Packet) -> ReadAck | Ack:
        try:
            msg = decode(reply)
        except HerkulexCodecError as exc:
            raise HerkulexReplyError(f"{self.device}: malformed reply: {exc}") from exc
        assert isinstance(msg, ReadAck | Ack)
        t = time.monotonic_ns()
        status = ServoStatus(
            self.device, msg.pid, self._names.get(msg.pid), msg.status_error, msg.status_detail, t
        )
        before = self._status_published.get(msg.pid)
        self.last_status[msg.pid] = status
        if (
            before is None
            or (before.status_error, before.status_detail) != (msg.status_error, msg.status_detail)
            or t - before.t_mono_ns >= self.status_keepalive_ns
        ):
            self._status_published[msg.pid] = status
            self.publish(f"{self.device}/status", status)
        return msg

    def _note_policy_write(self, pid: int, w: RegisterWrite) -> None:
        if w.addr <= Ram.ACK_POLICY < w.addr + len(w.data):
            value = AckPolicy(min(2, w.data[Ram.ACK_POLICY - w.addr]))
            for sid in self.joints.values() if pid == BROADCAST_ID else (pid,):
                self.ack_policy[sid] = value

    # ------------------------------------------------------------- registers
    async def read_ram(self, servo_id: int, addr: int, length: int) -> ReadAck:
        reply = await self.request(RegisterRead(servo_id, addr, length))
        if not isinstance(reply, ReadAck):
            raise HerkulexError(
                f"{self.device}: ACK policy of servo {servo_id} sends no read replies"
            )
        if reply.addr != addr or len(reply.data) != length:
            raise HerkulexReplyError(
                f"{self.device}: read reply {reply.addr}/{len(reply.data)}, asked {addr}/{length}"
            )
        return reply

    async def write_ram(self, servo_id: int, addr: int, data: bytes) -> Ack | None:
        reply = await self.request(RegisterWrite(servo_id, addr, data))
        return reply if isinstance(reply, Ack) else None

    async def set_ack_policy(self, servo_id: int, policy: AckPolicy) -> None:
        await self.write_ram(servo_id, Ram.ACK_POLICY, bytes((policy,)))

    # --------------------------------------------------------- servo commands
    async def torque(self, ids: int | Iterable[int], mode: TorqueArg) -> None:
        """Torque on (0x60), off/free (0x00) or brake (0x40) on each servo (BROADCAST_ID ok)."""
        value = _TORQUE_NAMES[mode] if isinstance(mode, str) else TorqueMode(mode)
        for sid in [ids] if isinstance(ids, int) else list(ids):
            await self.write_ram(sid, Ram.TORQUE_CONTROL, bytes((value,)))

    async def s_jog(
        self,
        goals: Mapping[int, int],
        playtime_ticks: int,
        flags: JogFlag = JogFlag.GREEN,
    ) -> None:
        """One synchronised jog: goal counts per servo ID, one playtime (11.2 ms ticks)."""
        entries = tuple(
            SJogEntry(sid, self._clamp(sid, counts), int(flags)) for sid, counts in goals.items()
        )
        await self.request(SJog(playtime_ticks, entries))

    async def i_jog(
        self,
        goals: Mapping[int, int],
        playtime_ticks: int | Mapping[int, int],
        flags: JogFlag = JogFlag.GREEN,
    ) -> None:
        """Independent jog: goal counts per servo, each with its own playtime if a mapping."""
        entries = tuple(
            IJogEntry(
                sid,
                self._clamp(sid, counts),
                int(flags),
                playtime_ticks if isinstance(playtime_ticks, int) else playtime_ticks[sid],
            )
            for sid, counts in goals.items()
        )
        await self.request(IJog(entries))

    async def s_jog_rad(
        self, goals_rad: Mapping[int, float], playtime_s: float, flags: JogFlag = JogFlag.GREEN
    ) -> None:
        goals = {sid: self.model(sid).rad_to_counts(q) for sid, q in goals_rad.items()}
        await self.s_jog(goals, playtime_ticks(playtime_s), flags)

    async def move_joints(
        self, goals_rad: Mapping[str, float], playtime_s: float, flags: JogFlag = JogFlag.GREEN
    ) -> None:
        """Joint names → radians, reached together at the end of ``playtime_s``."""
        await self.s_jog_rad({self.joint_id(n): q for n, q in goals_rad.items()}, playtime_s, flags)

    def _clamp(self, sid: int, counts: int) -> int:
        return max(0, min(self.model(sid).max_count, int(counts)))

    async def read_position(self, servo_id: int) -> int:
        """Calibrated position (RAM 58) in counts."""
        reply = await self.read_ram(servo_id, Ram.CALIBRATED_POSITION, 2)
        model = self.model(servo_id)
        counts = reply.u16() & model.position_mask
        self._reading(servo_id, "position", counts, model.counts_to_rad(counts))
        return counts

    async def read_position_rad(self, servo_id: int) -> float:
        return self.model(servo_id).counts_to_rad(await self.read_position(servo_id))

    async def read_positions(self, ids: Iterable[int]) -> dict[int, int]:
        return {sid: await self.read_position(sid) for sid in ids}

    async def read_joint_positions(self, names: Iterable[str] | None = None) -> dict[str, float]:
        """Joint names → radians (all configured joints by default)."""
        out: dict[str, float] = {}
        for n in names if names is not None else list(self.joints):
            out[n] = await self.read_position_rad(self.joint_id(n))
        return out

    async def read_speed(self, servo_id: int) -> float:
        """Differential position (RAM 62, counts per 11.2 ms tick) as rad/s."""
        reply = await self.read_ram(servo_id, Ram.DIFFERENTIAL_POSITION, 2)
        raw = reply.i16()
        value = raw * self.model(servo_id).rad_per_count() / TICK_S
        self._reading(servo_id, "speed", raw, value)
        return value

    async def read_pwm(self, servo_id: int) -> int:
        """Signed PWM (RAM 64), −1023…1023: the load estimate used against collisions."""
        reply = await self.read_ram(servo_id, Ram.PWM, 2)
        raw = reply.i16()
        self._reading(servo_id, "pwm", raw, float(raw))
        return raw

    async def read_status(self, servo_id: int) -> ServoStatus:
        """STAT (always answered whatever the ACK policy)."""
        reply = await self.request(Stat(servo_id))
        assert isinstance(reply, Ack)
        return ServoStatus(
            self.device,
            servo_id,
            self._names.get(servo_id),
            reply.status_error,
            reply.status_detail,
            time.monotonic_ns(),
        )

    async def clear_errors(self, servo_id: int) -> None:
        """Clear RAM 48–49 (after an overload, torque stays off until :meth:`torque` 'on')."""
        await self.write_ram(servo_id, Ram.STATUS_ERROR, b"\x00\x00")

    async def reboot(self, servo_id: int) -> None:
        """REBOOT: RAM reloaded from EEP, torque free, errors cleared (not retried)."""
        await self.request(Reboot(servo_id))

    async def emergency_torque_off(self, repeats: int = 2) -> None:
        """Broadcast torque free, ahead of every queued request (sent ``repeats`` times)."""
        self._event("emergency_torque_off", "broadcast RAM 52 = 0x00", "warning")
        write = RegisterWrite(BROADCAST_ID, Ram.TORQUE_CONTROL, bytes((TorqueMode.FREE,)))
        for _ in range(repeats):
            await self._transact(write, priority=True)

    def _reading(self, sid: int, quantity: Quantity, raw: int, value: float) -> None:
        self.publish(
            f"{self.device}/state",
            ServoReading(
                self.device, sid, self._names.get(sid), quantity, raw, value, time.monotonic_ns()
            ),
        )


__all__ = [
    "ChainArbiter",
    "HerkulexBus",
    "HerkulexError",
    "HerkulexNotConnected",
    "HerkulexReplyError",
    "HerkulexTimeout",
    "LinkError",
    "ServoReading",
    "ServoStatus",
]
