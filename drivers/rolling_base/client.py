"""The daemon's side of the rolling-base link (docs/protocols/rolling-base.md).

One :class:`RollingBaseClient` per board. :meth:`RollingBaseClient.run` is the
long-lived task: it keeps the serial port open (reopening it after a loss), checks
the protocol version with a PING after every (re)connection, and turns the board's
telemetry into :class:`RollingBaseTelemetry` published on ``rolling-base/telemetry``.
Commands are requests on the shared engine (:mod:`drivers.common.transaction`): each
attempt gets a new sequence number, registered before the bytes go out, so a late
ACK is recognised by its number, counted and dropped (no post-timeout drain). One
command is in flight at a time; PING, ENABLE and DISABLE are retried until answered
or the engine's one silence rule holds (≥ 3 misses over ≥ 0.3 s); DRIVE is not
(the next set-point follows within a period). :meth:`emergency_stop` does not wait
for the queue (the link is full duplex and the sequence number keeps the replies apart).
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from typing import Literal

from drivers.common.errors import DeviceTimeout, DriverError, LinkError, NotConnected
from drivers.common.sink import EventLimiter, Publish, RawFrame, discard
from drivers.common.transaction import Attempt, TransactionClient, Transactor
from drivers.common.transport import SerialLink
from drivers.rolling_base.codec import (
    PROTOCOL_MAJOR,
    Ack,
    BaseState,
    Drive,
    EmergencyStop,
    Enable,
    Frame,
    FrameBuffer,
    Payload,
    Ping,
    Pong,
    Result,
    Telemetry,
    TelemetryFlag,
)

DEVICE = "rolling-base"
StateName = Literal["disabled", "enabled", "timed_out", "estop"]
Severity = Literal["debug", "info", "warning", "error"]


class RollingBaseError(DriverError):
    """Root of rolling-base errors."""


class RollingBaseRefused(RollingBaseError):
    """The board answered a command with an error result."""

    def __init__(self, command: str, result: Result) -> None:
        super().__init__(f"{DEVICE}: {command} refused: {result.name}")
        self.result = result


class RollingBaseVersionMismatch(RollingBaseError):
    """The board speaks another major protocol version."""


class RollingBaseTimeout(DeviceTimeout):
    """The board did not answer in time."""


@dataclass(frozen=True, slots=True)
class ProtocolVersion:
    major: int
    minor: int
    firmware_build: int
    timeout_ms: int


_AT_ARRAY_END = int(TelemetryFlag.AT_ARRAY_END)
_NO_LOAD = int(TelemetryFlag.NO_LOAD)
_STEERING_FAULT = int(TelemetryFlag.STEERING_FAULT)


@dataclass(frozen=True, slots=True)
class RollingBaseTelemetry:
    """One telemetry frame in SI units, with the local receive time."""

    board_time_ms: int
    seq: int
    roller_speed_m_s: float
    steering_rad: float
    speed_cmd_m_s: float
    steering_cmd_rad: float
    supply_v: float
    state: StateName
    at_array_end: bool
    airborne: bool
    steering_fault: bool
    steering_status_error: int
    steering_status_detail: int
    last_cmd_seq: int
    t_rx_mono_ns: int

    @classmethod
    def of(cls, seq: int, t: Telemetry, t_rx_mono_ns: int) -> RollingBaseTelemetry:
        return cls(
            board_time_ms=t.board_time_ms,
            seq=seq,
            roller_speed_m_s=t.roller_speed_mm_s / 1000.0,
            steering_rad=math.radians(t.steering_cdeg / 100.0),
            speed_cmd_m_s=t.speed_cmd_mm_s / 1000.0,
            steering_cmd_rad=math.radians(t.steering_cmd_cdeg / 100.0),
            supply_v=t.supply_mv / 1000.0,
            state=_STATE_NAMES[t.state],
            at_array_end=bool(int(t.flags) & _AT_ARRAY_END),  # (int masks: no IntFlag per frame)
            airborne=bool(int(t.flags) & _NO_LOAD),
            steering_fault=bool(int(t.flags) & _STEERING_FAULT),
            steering_status_error=t.steering_status_error,
            steering_status_detail=t.steering_status_detail,
            last_cmd_seq=t.last_cmd_seq,
            t_rx_mono_ns=t_rx_mono_ns,
        )


_STATE_NAMES: dict[BaseState, StateName] = {
    BaseState.DISABLED: "disabled",
    BaseState.ENABLED: "enabled",
    BaseState.TIMED_OUT: "timed_out",
    BaseState.ESTOP: "estop",
}


class RollingBaseClient(TransactionClient):
    def __init__(
        self,
        url: str,
        baud: int = 115200,
        publish: Publish = discard,
        *,
        request_timeout_s: float = 0.05,
        retries: int = 2,
        firmware_timeout_s: float = 0.3,
        reconnect_interval_s: float = 0.5,
        telemetry_silence_s: float = 0.5,
        name: str = DEVICE,
    ) -> None:
        self.name = name
        self._publish = publish
        self._events = EventLimiter(publish, name)
        self.firmware_timeout_ms = round(firmware_timeout_s * 1000)
        self.telemetry_silence_s = telemetry_silence_s
        self.link = SerialLink(
            name,
            url,
            baud,
            self._on_data,
            self._on_state,
            publish,
            reconnect_interval_s=reconnect_interval_s,
        )
        self._buffer = FrameBuffer()
        self.txn: Transactor[Frame] = Transactor.on_link(
            self.link,
            publish,
            request_timeout_s,
            retries,
            timeout_error=RollingBaseTimeout,
        )
        self._seq = 0
        self._ready = asyncio.Event()
        self._link_up = asyncio.Event()
        self._generation = 0
        self._telemetry_event = asyncio.Event()
        self.telemetry: RollingBaseTelemetry | None = None
        """The latest telemetry (None before the first frame)."""
        self.version: ProtocolVersion | None = None
        self.telemetry_received = 0
        self.telemetry_lost = 0
        self.bad_frames = 0

    # ------------------------------------------------------------------ lifecycle

    @property
    def connected(self) -> bool:
        return self._ready.is_set()

    async def run(self) -> None:
        """Keep the link up and the version checked; long-lived, cancel to stop."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self.link.run(), name=f"{self.name}-link")
            tg.create_task(self._supervise(), name=f"{self.name}-supervise")

    async def wait_connected(self, timeout_s: float) -> None:
        """Wait until the port is open and the board answered a PING of our major version."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._ready.wait()
        except TimeoutError as exc:
            raise RollingBaseTimeout(f"{self.name}: not connected within {timeout_s} s") from exc

    async def wait_telemetry(self, timeout_s: float) -> RollingBaseTelemetry:
        """The next telemetry frame to arrive."""
        self._telemetry_event.clear()
        try:
            async with asyncio.timeout(timeout_s):
                await self._telemetry_event.wait()
        except TimeoutError as exc:
            raise RollingBaseTimeout(f"{self.name}: no telemetry within {timeout_s} s") from exc
        assert self.telemetry is not None
        return self.telemetry

    async def _supervise(self) -> None:
        while True:
            await self._link_up.wait()
            generation = self._generation
            try:
                self.version = await self.ping()
            except RollingBaseVersionMismatch as exc:
                self._event("version_mismatch", str(exc), "error")
                await asyncio.sleep(self.link.reconnect_interval_s * 4)
                continue
            except LinkError as exc:
                self._event("ping_failed", str(exc), "warning")
                await asyncio.sleep(self.link.reconnect_interval_s)
                continue
            self._ready.set()
            self._event("ready", f"protocol {self.version.major}.{self.version.minor}", "info")
            last_count = self.telemetry_received
            silent = False
            while self._link_up.is_set() and self._generation == generation:
                await asyncio.sleep(self.telemetry_silence_s)
                if self.telemetry_received == last_count and not silent:
                    silent = True
                    self._event(
                        "telemetry_silent", f"none for {self.telemetry_silence_s} s", "error"
                    )
                elif self.telemetry_received != last_count and silent:
                    silent = False
                    self._event("telemetry_resumed", "", "info")
                last_count = self.telemetry_received

    # -------------------------------------------------------------------- commands

    async def ping(self) -> ProtocolVersion:
        reply = await self._request(Ping(), idempotent=True)
        if not isinstance(reply, Pong):
            raise RollingBaseError(f"{self.name}: PING answered with {reply}")
        version = ProtocolVersion(
            reply.protocol_major, reply.protocol_minor, reply.firmware_build, reply.timeout_ms
        )
        if version.major != PROTOCOL_MAJOR:
            raise RollingBaseVersionMismatch(
                f"{self.name}: board speaks protocol {version.major}.{version.minor}, "
                f"driver {PROTOCOL_MAJOR}.x"
            )
        return version

    async def enable(self) -> None:
        """Enable the servos with our firmware command timeout."""
        await self._command(Enable(self.firmware_timeout_ms), idempotent=True)

    async def command(
        self, speed_m_s: float, steering_rad: float, *, retry: bool = False
    ) -> Result:
        """Set forward speed and steering; returns OK or CLAMPED (saturated by the board).

        Not retried by default: the controller sends the next set-point within a period
        anyway. ``retry=True`` for a set-point that stays right when resent (the zero
        set-point of bring-up): retried like ENABLE.
        """
        return await self._command(Drive.of(speed_m_s, steering_rad), idempotent=retry)

    async def emergency_stop(self) -> None:
        """Stop the rollers now, ahead of any queued command; retried until acknowledged."""
        last: Exception | None = None
        for _ in range(self.retries + 2):
            try:
                reply = await self._request(EmergencyStop(), idempotent=False, exclusive=False)
            except (DeviceTimeout, NotConnected) as exc:
                last = exc
                continue
            if isinstance(reply, Ack) and reply.result.accepted:
                self._event("emergency_stop", "acknowledged", "warning")
                return
        raise RollingBaseTimeout(f"{self.name}: emergency stop not acknowledged: {last}")

    async def _command(self, body: Payload, idempotent: bool) -> Result:
        reply = await self._request(body, idempotent)
        if not isinstance(reply, Ack):
            raise RollingBaseError(f"{self.name}: {body.TYPE.name} answered with {reply}")
        if not reply.result.accepted:
            raise RollingBaseRefused(body.TYPE.name, reply.result)
        return reply.result

    async def _request(self, body: Payload, idempotent: bool, exclusive: bool = True) -> Payload:
        reply = await self.txn.transact(
            lambda: self._attempt(body),
            lambda frame: frame.body,
            what=body.TYPE.name,
            idempotent=idempotent,
            exclusive=exclusive,
        )
        assert reply is not None  # every attempt expects a reply
        return reply

    def _attempt(self, body: Payload) -> Attempt[Frame]:
        self._seq = (self._seq + 1) & 0xFF
        seq = self._seq
        return Attempt(
            Frame(seq, body).to_bytes(), lambda f: f.seq == seq, key=seq, note=body.TYPE.name
        )

    # ---------------------------------------------------------------- receive side

    def _on_data(self, data: bytes) -> None:
        t_rx = time.monotonic_ns()
        frames, errors = self._buffer.feed_with_errors(data)
        for err in errors:
            self.bad_frames += 1
            self._publish(f"{self.name}/raw", RawFrame.of(self.name, "rx", err.frame or b"", "bad"))
            self._event("bad_frame", str(err), "warning")
        for frame in frames:
            body = frame.body
            self._publish(
                f"{self.name}/raw", RawFrame.of(self.name, "rx", frame.to_bytes(), body.TYPE.name)
            )
            if isinstance(body, Telemetry):
                self._on_telemetry(frame.seq, body, t_rx)
                continue
            self.txn.offer(frame)

    def _on_telemetry(self, seq: int, t: Telemetry, t_rx: int) -> None:
        prev = self.telemetry
        if prev is not None:
            gap = (seq - prev.seq - 1) & 0xFF
            if gap < 0x80:  # a reset board restarts its counter: do not count that as loss
                self.telemetry_lost += gap
        tel = RollingBaseTelemetry.of(seq, t, t_rx)
        if prev is not None and tel.state != prev.state:
            self._event("state", f"{prev.state} -> {tel.state}", "info")
        if prev is not None and tel.at_array_end and not prev.at_array_end:
            self._event("array_end", "stopped at an end of the array", "warning")
        self.telemetry = tel
        self.telemetry_received += 1
        self._publish(f"{self.name}/telemetry", tel)
        self._telemetry_event.set()

    def _on_state(self, up: bool) -> None:
        if up:
            self._generation += 1
            self._buffer = FrameBuffer()
            self._link_up.set()
            return
        self._link_up.clear()
        self._ready.clear()
        self.txn.fail(NotConnected(f"{self.name}: port lost"))

    def _event(self, kind: str, detail: str, severity: Severity) -> None:
        self._events(kind, detail, severity)


__all__ = [
    "ProtocolVersion",
    "RollingBaseClient",
    "RollingBaseError",
    "RollingBaseRefused",
    "RollingBaseTelemetry",
    "RollingBaseTimeout",
    "RollingBaseVersionMismatch",
]
