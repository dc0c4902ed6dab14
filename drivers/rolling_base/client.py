"""The daemon's side of the rolling-base link (docs/protocols/rolling-base.md).

One :class:`RollingBaseClient` per board. :meth:`RollingBaseClient.run` is the
long-lived task: it keeps the serial port open (reopening it after a loss), checks
the protocol version with a PING after every (re)connection, and turns the board's
telemetry into :class:`RollingBaseTelemetry` published on ``rolling-base/telemetry``.
Commands are requests: each registers its future under its sequence number before
the bytes go out and waits for the ACK under ``asyncio.timeout``. One command is in
flight at a time; :meth:`emergency_stop` does not wait for the queue.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from typing import Literal

from drivers.common.errors import DeviceTimeout, DriverError, LinkError, NotConnected
from drivers.common.sink import DeviceEvent, Publish, RawFrame, discard
from drivers.common.transport import SerialLink
from drivers.rolling_base.codec import (
    PROTOCOL_MAJOR,
    Ack,
    BaseState,
    Disable,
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
            at_array_end=bool(t.flags & TelemetryFlag.AT_ARRAY_END),
            airborne=bool(t.flags & TelemetryFlag.NO_LOAD),
            steering_fault=bool(t.flags & TelemetryFlag.STEERING_FAULT),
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


class RollingBaseClient:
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
        self.request_timeout_s = request_timeout_s
        self.retries = retries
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
        self._pending: dict[int, asyncio.Future[Payload]] = {}
        self._seq = 0
        self._lock = asyncio.Lock()
        self._ready = asyncio.Event()
        self._link_up = asyncio.Event()
        self._generation = 0
        self._telemetry_event = asyncio.Event()
        self.telemetry: RollingBaseTelemetry | None = None
        """The latest telemetry (None before the first frame)."""
        self.version: ProtocolVersion | None = None
        self.telemetry_received = 0
        self.telemetry_lost = 0
        self.late_replies = 0
        self.bad_frames = 0
        self.timeouts = 0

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
        reply = await self._request(Ping(), retries=self.retries)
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
        await self._command(Enable(self.firmware_timeout_ms), retries=self.retries)

    async def disable(self) -> None:
        await self._command(Disable(), retries=self.retries)

    async def command(self, speed_m_s: float, steering_rad: float) -> Result:
        """Set forward speed and steering; returns OK or CLAMPED (saturated by the board).

        Not retried: the controller sends the next set-point within a period anyway.
        """
        return await self._command(Drive.of(speed_m_s, steering_rad), retries=0)

    async def emergency_stop(self) -> None:
        """Stop the rollers now, ahead of any queued command; retried until acknowledged."""
        last: Exception | None = None
        for _ in range(self.retries + 2):
            try:
                reply = await self._exchange(EmergencyStop())
            except (DeviceTimeout, NotConnected) as exc:
                last = exc
                continue
            if isinstance(reply, Ack) and reply.result.accepted:
                self._event("emergency_stop", "acknowledged", "warning")
                return
        raise RollingBaseTimeout(f"{self.name}: emergency stop not acknowledged: {last}")

    async def _command(self, body: Payload, retries: int) -> Result:
        reply = await self._request(body, retries)
        if not isinstance(reply, Ack):
            raise RollingBaseError(f"{self.name}: {body.TYPE.name} answered with {reply}")
        if not reply.result.accepted:
            raise RollingBaseRefused(body.TYPE.name, reply.result)
        return reply.result

    async def _request(self, body: Payload, retries: int) -> Payload:
        async with self._lock:
            for attempt in range(retries + 1):
                try:
                    return await self._exchange(body)
                except DeviceTimeout:
                    if attempt == retries:
                        raise
                    self._event("retry", f"{body.TYPE.name} attempt {attempt + 2}", "debug")
        raise AssertionError("unreachable")

    async def _exchange(self, body: Payload) -> Payload:
        if not self.link.connected:
            raise NotConnected(f"{self.name}: port not open")
        self._seq = (self._seq + 1) & 0xFF
        seq = self._seq
        data = Frame(seq, body).to_bytes()
        fut: asyncio.Future[Payload] = asyncio.get_running_loop().create_future()
        self._pending[seq] = fut
        try:
            self.link.write(data)
            self._publish(f"{self.name}/raw", RawFrame.of(self.name, "tx", data, body.TYPE.name))
            async with asyncio.timeout(self.request_timeout_s):
                return await fut
        except TimeoutError as exc:
            self.timeouts += 1
            raise RollingBaseTimeout(
                f"{self.name}: no answer to {body.TYPE.name} (seq {seq}) "
                f"within {self.request_timeout_s} s"
            ) from exc
        finally:
            if self._pending.get(seq) is fut:
                del self._pending[seq]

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
            fut = self._pending.get(frame.seq)
            if fut is None or fut.done():
                self.late_replies += 1
                self._event("late_reply", f"seq {frame.seq} {body}", "debug")
                continue
            fut.set_result(body)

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
        for seq, fut in list(self._pending.items()):
            if not fut.done():
                fut.set_exception(NotConnected(f"{self.name}: port lost (seq {seq} pending)"))
        self._pending.clear()

    def _event(self, kind: str, detail: str, severity: Severity) -> None:
        self._publish(f"{self.name}/event", DeviceEvent(self.name, kind, detail, severity))


__all__ = [
    "ProtocolVersion",
    "RollingBaseClient",
    "RollingBaseError",
    "RollingBaseRefused",
    "RollingBaseTelemetry",
    "RollingBaseTimeout",
    "RollingBaseVersionMismatch",
]
