"""The daemon's total-station feed: GeoCOM over a serial port (or socket:// relay).

:meth:`TotalStationClient.run` keeps the port open, sets the instrument up for
tracking (EDM tracking mode, ATR and LOCK on, fine-adjust, AUT_LockIn, continuous
distance), polls TMC_GetCoordinate at ``poll_hz`` and publishes a
:class:`TotalStationFix` on ``total-station/fix`` for every reply. A lost prism is
re-acquired (fine-adjust + lock-in) at most once per ``reacquire_interval_s``; a
silent instrument makes the session start over. Requests run on the shared engine
(:mod:`drivers.common.transaction`): one in flight at a time (GeoCOM is strictly
request/reply), a new transaction id per attempt — ids run 1…32767 so a reply to an
undecodable request (trid 0) never matches a pending one, and a late reply is told
apart by its id (no post-timeout drain) — and the engine's one rule for a silent
instrument: ``max_silent_requests`` (3) consecutive misses spanning ≥ 0.3 s end
the session.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Literal

from drivers.common.errors import DeviceTimeout, DriverError, LinkError, NotConnected
from drivers.common.sink import EventLimiter, Publish, RawFrame, discard
from drivers.common.transaction import Attempt, SilenceRule, TransactionClient, Transactor
from drivers.common.transport import SerialLink
from drivers.leica.codec import (
    MAX_TRID,
    Coordinate,
    GeoComChecksumError,
    GeoComCodecError,
    GeoComReply,
    GeoComRequest,
    LineBuffer,
    Rc,
    Rpc,
    format_float,
    rc_name,
    rotate,
    rotation_e_b,
)

DEVICE = "total-station"
Quality = Literal["good", "degraded", "lost"]
Severity = Literal["debug", "info", "warning", "error"]

GOOD_CODES = frozenset({Rc.OK})
DEGRADED_CODES = frozenset(
    {
        Rc.TMC_NO_FULL_CORRECTION,
        Rc.TMC_ACCURACY_GUARANTEE,
        Rc.TMC_ANGLE_OK,
        Rc.TMC_ANGLE_NO_FULL_CORRECTION,
        Rc.TMC_ANGLE_ACCURACY_GUARANTEE,
    }
)
"""Coordinates are given but not to full accuracy (1285/1288/1289: the distance is stale)."""


def fix_quality(rc: int) -> Quality:
    """Map a TMC_GetCoordinate return code to a fix quality; anything unknown is lost."""
    if rc in GOOD_CODES:
        return "good"
    if rc in DEGRADED_CODES:
        return "degraded"
    return "lost"


class TotalStationError(DriverError):
    """Root of total-station errors."""


class TotalStationTimeout(DeviceTimeout):
    pass


class GeoComError(TotalStationError):
    """An RPC answered with a non-zero COM or RPC return code where success was required."""

    def __init__(self, rpc: int, reply: GeoComReply) -> None:
        code = reply.com_rc or reply.rc
        super().__init__(f"{DEVICE}: RPC {rpc} failed: {rc_name(code)} ({code})")
        self.reply = reply
        self.code = code


@dataclass(frozen=True, slots=True)
class TotalStationFix:
    """One TMC_GetCoordinate answer, converted to the site frame {E}."""

    position_e: tuple[float, float, float]
    """The body origin in {E}: station offset added, prism lever arm removed (m)."""
    prism_e: tuple[float, float, float]
    """The prism in {E} (m)."""
    quality: Quality
    rc: int
    rc_name: str
    instrument_time_ms: int
    t_rx_mono_ns: int
    """When the reply's last byte was received (local monotonic clock)."""
    attitude_age_s: float | None
    """Age of the attitude used for the lever-arm compensation (None: none yet, arm not removed)."""
    seq: int


@dataclass(frozen=True, slots=True)
class InstrumentInfo:
    name: str
    serial_number: int
    geocom_version: tuple[int, int, int]
    firmware_version: tuple[int, int, int]


class TotalStationClient(TransactionClient):
    def __init__(
        self,
        url: str,
        baud: int = 115200,
        publish: Publish = discard,
        poll_hz: float = 10.0,
        use_crc: bool = False,
        *,
        station_e: tuple[float, float, float] = (0.0, 0.0, 0.0),
        prism_lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.12),
        request_timeout_s: float = 0.5,
        motor_timeout_s: float = 10.0,
        retries: int = 1,
        edm_mode: int = 9,
        wait_ms: int = 100,
        reacquire_interval_s: float = 1.0,
        max_silent_requests: int = 3,
        reconnect_interval_s: float = 0.5,
        name: str = DEVICE,
    ) -> None:
        self.name = name
        self._publish = publish
        self._events = EventLimiter(publish, name)
        self.poll_hz = poll_hz
        self.use_crc = use_crc
        self.station_e = station_e
        self.lever_arm_b_m = prism_lever_arm_b_m
        self.motor_timeout_s = motor_timeout_s
        self.edm_mode = edm_mode
        self.wait_ms = wait_ms
        self.reacquire_interval_s = reacquire_interval_s
        self.max_silent_requests = max_silent_requests
        self.link = SerialLink(
            name,
            url,
            baud,
            self._on_data,
            self._on_state,
            publish,
            reconnect_interval_s=reconnect_interval_s,
        )
        self._lines = LineBuffer()
        self.txn: Transactor[tuple[GeoComReply, int]] = Transactor.on_link(
            self.link,
            publish,
            request_timeout_s,
            retries,
            rule=SilenceRule(misses=max_silent_requests),
            timeout_error=TotalStationTimeout,
        )
        self._trid = 0
        self._link_up = asyncio.Event()
        self._tracking = asyncio.Event()
        self._generation = 0
        self._attitude: tuple[float, float, float, float] | None = None
        self.latest_fix: TotalStationFix | None = None
        self.info: InstrumentInfo | None = None
        self.fixes = 0
        self.bad_lines = 0
        self.reacquisitions = 0
        self.sessions = 0

    # ------------------------------------------------------------------ public API

    def set_attitude(self, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        """The latest attitude of {B} in {E} (ENU, Z-Y-X), used for lever-arm compensation."""
        self._attitude = (roll_rad, pitch_rad, yaw_rad, time.monotonic())

    @property
    def tracking(self) -> bool:
        return self._tracking.is_set()

    async def wait_tracking(self, timeout_s: float) -> None:
        """Wait until the setup finished and polling runs."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._tracking.wait()
        except TimeoutError as exc:
            raise TotalStationTimeout(f"{self.name}: not tracking within {timeout_s} s") from exc

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self.link.run(), name=f"{self.name}-link")
            tg.create_task(self._sessions(), name=f"{self.name}-session")

    async def request(
        self,
        rpc: int,
        params: tuple[str, ...] = (),
        timeout_s: float | None = None,
        retries: int = 0,
    ) -> GeoComReply:
        """One RPC; raises TotalStationTimeout, NotConnected; the reply may carry any rc."""
        reply, _ = await self._request(rpc, params, timeout_s, retries)
        return reply

    async def get_coordinate(self) -> TotalStationFix:
        """Poll TMC_GetCoordinate once, publish and return the fix."""
        # the instrument may hold the reply up to wait_ms while the distance completes
        timeout_s = self.request_timeout_s + self.wait_ms / 1000.0
        reply, t_rx = await self._request(
            Rpc.TMC_GetCoordinate, (str(self.wait_ms), "1"), timeout_s, 0
        )
        return self._fix(reply, t_rx)

    # ------------------------------------------------------------------ session

    async def _sessions(self) -> None:
        while True:
            await self._link_up.wait()
            generation = self._generation
            self.sessions += 1
            try:
                await self._setup()
                self._tracking.set()
                self._event("tracking", f"polling at {self.poll_hz} Hz", "info")
                await self._poll(generation)
            except (LinkError, GeoComCodecError, TotalStationError) as exc:
                self._event("session_failed", f"{type(exc).__name__}: {exc}", "warning")
            finally:
                self._tracking.clear()
            await asyncio.sleep(self.link.reconnect_interval_s)

    async def _setup(self) -> None:
        self.link.write(b"\n")  # clear the instrument's input buffer
        self._publish(f"{self.name}/raw", RawFrame.of(self.name, "tx", b"\n", "clear"))
        await self._ok(Rpc.COM_NullProc, retries=2)
        name = (await self._ok(Rpc.CSV_GetInstrumentName)).string(0)
        serial = (await self._ok(Rpc.CSV_GetInstrumentNo)).integer(0)
        gv = await self._ok(Rpc.COM_GetSWVersion)
        fv = await self._ok(Rpc.CSV_GetSWVersion)
        self.info = InstrumentInfo(
            name,
            serial,
            (gv.integer(0), gv.integer(1), gv.integer(2)),
            (fv.integer(0), fv.integer(1), fv.integer(2)),
        )
        self._event("instrument", str(self.info), "info")
        await self._ok(Rpc.TMC_SetEdmMode, (str(self.edm_mode),))
        await self._ok(Rpc.AUS_SetUserAtrState, ("1",))
        await self._ok(Rpc.AUS_SetUserLockState, ("1",))
        await self._acquire()
        await self._ok(Rpc.TMC_DoMeasure, ("1", "1"))

    async def _acquire(self) -> bool:
        """Aim and lock on the prism; False (and an event) if it is not in sight."""
        t = self.motor_timeout_s
        fine = await self.request(
            Rpc.AUT_FineAdjust, (format_float(0.1), format_float(0.1), "0"), timeout_s=t
        )
        if fine.com_rc or fine.rc:
            search = await self.request(Rpc.BAP_SearchTarget, ("0",), timeout_s=t)
            if search.com_rc or search.rc:
                self._event("no_target", rc_name(search.com_rc or search.rc), "warning")
                return False
        lock = await self.request(Rpc.AUT_LockIn, timeout_s=t)
        if lock.com_rc or lock.rc:
            self._event("lock_failed", rc_name(lock.com_rc or lock.rc), "warning")
            return False
        self._event("locked", "AUT_LockIn ok", "info")
        return True

    async def _poll(self, generation: int) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.poll_hz
        next_t = loop.time()
        last_acquire = loop.time()
        while self._generation == generation:
            try:
                fix = await self.get_coordinate()
            except TotalStationTimeout:
                if self.txn.silent:  # the engine's one rule: sustained silence
                    raise
                fix = None
            except GeoComCodecError as exc:
                self._event("bad_reply", str(exc), "warning")
                fix = None
            if (
                fix is not None
                and fix.quality == "lost"
                and loop.time() - last_acquire >= self.reacquire_interval_s
            ):
                last_acquire = loop.time()
                status = await self.request(Rpc.MOT_ReadLockStatus)
                if status.rc or not status.values or status.integer(0) != 1:
                    self.reacquisitions += 1
                    self._event("reacquire", f"lock lost ({fix.rc_name})", "warning")
                    if await self._acquire():
                        await self._ok(Rpc.TMC_DoMeasure, ("1", "1"))
            next_t += period
            now = loop.time()
            if next_t < now:
                next_t = now  # running late: poll again at once, do not try to catch up
            await asyncio.sleep(next_t - now)

    # ------------------------------------------------------------------ fixes

    def _fix(self, reply: GeoComReply, t_rx: int) -> TotalStationFix:
        code = reply.com_rc or reply.rc
        coord = Coordinate.of(reply) if len(reply.values) == 8 else None
        if coord is None:
            if self.latest_fix is None:
                raise GeoComCodecError(f"TMC_GetCoordinate without values: {reply.text()}")
            prism = self.latest_fix.prism_e
            t_inst = self.latest_fix.instrument_time_ms
        else:
            s = self.station_e
            prism = (coord.east_m + s[0], coord.north_m + s[1], coord.height_m + s[2])
            t_inst = coord.time_ms
        quality = fix_quality(code) if coord is not None else "lost"
        att = self._attitude
        if att is None:
            body = prism
            age = None
        else:
            arm = rotate(rotation_e_b(att[0], att[1], att[2]), self.lever_arm_b_m)
            body = (prism[0] - arm[0], prism[1] - arm[1], prism[2] - arm[2])
            age = time.monotonic() - att[3]
        self.fixes += 1
        fix = TotalStationFix(
            body, prism, quality, code, rc_name(code), t_inst, t_rx, age, self.fixes
        )
        self.latest_fix = fix
        self._publish(f"{self.name}/fix", fix)
        return fix

    # ------------------------------------------------------------------ requests

    async def _ok(
        self, rpc: int, params: tuple[str, ...] = (), retries: int | None = None
    ) -> GeoComReply:
        """An idempotent RPC that must succeed (retried on timeouts)."""
        reply = await self.request(
            rpc, params, retries=self.retries if retries is None else retries
        )
        if reply.com_rc or reply.rc:
            raise GeoComError(rpc, reply)
        return reply

    async def _request(
        self, rpc: int, params: tuple[str, ...], timeout_s: float | None, retries: int
    ) -> tuple[GeoComReply, int]:
        """One RPC; ``retries > 0`` marks it idempotent (retried at least that often)."""
        reply = await self.txn.transact(
            lambda: self._attempt(rpc, params),
            lambda answer: answer,
            what=f"RPC {rpc}",
            idempotent=retries > 0,
            timeout_s=timeout_s or self.request_timeout_s,
            retries=retries,
        )
        assert reply is not None  # every attempt expects a reply
        return reply

    def _attempt(self, rpc: int, params: tuple[str, ...]) -> Attempt[tuple[GeoComReply, int]]:
        self._trid = self._trid % (MAX_TRID - 1) + 1
        trid = self._trid
        return Attempt(
            GeoComRequest(rpc, params, trid, self.use_crc).to_bytes(),
            lambda answer: answer[0].trid == trid,
            key=trid,
        )

    # ------------------------------------------------------------------ receive side

    def _on_data(self, data: bytes) -> None:
        t_rx = time.monotonic_ns()
        for line in self._lines.feed(data):
            self._publish(f"{self.name}/raw", RawFrame.of(self.name, "rx", line))
            try:
                reply = GeoComReply.from_bytes(line)
            except GeoComCodecError as exc:
                self.bad_lines += 1
                self._event("bad_line", str(exc), "warning")
                if isinstance(exc, GeoComChecksumError) and exc.trid:
                    self.txn.fail(exc, key=exc.trid)  # fail now rather than time out
                continue
            if reply.com_rc and reply.trid == 0:
                self._event("instrument_error", rc_name(reply.com_rc), "warning")
                continue
            self.txn.offer((reply, t_rx))

    def _on_state(self, up: bool) -> None:
        if up:
            self._generation += 1
            self._lines = LineBuffer()
            self._link_up.set()
            return
        self._generation += 1
        self._link_up.clear()
        self.txn.fail(NotConnected(f"{self.name}: port lost"))

    def _event(self, kind: str, detail: str, severity: Severity) -> None:
        self._events(kind, detail, severity)
