"""Telemetry from MAVSDK's callback thread to the loop, and the state the link keeps of it.

:class:`TelemetryInbox` batches the samples MAVSDK's thread hands over; :class:`LinkTelemetry`
is the part of :class:`drivers.autopilot.client.AutopilotLink` that subscribes the streams and
turns each sample into its state (position, attitude, mode, …), its events (link lost, pilot
takeover, offboard lost) and its published records.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Literal

from drivers.autopilot.messages import (
    Armed,
    Attitude,
    Battery,
    FlightMode,
    Health,
    LandedState,
    LinkState,
    MavlinkRecord,
    PositionVelocityNed,
    StatusText,
)
from drivers.common.sink import DeviceEvent, Publish

log = logging.getLogger("drivers.autopilot.client")

DEVICE = "autopilot"
PILOT_MODES = frozenset({"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE"})


class Changed:
    """Wakes every waiter of :meth:`wait_for` when telemetry changed.

    An ``asyncio.Condition`` without its lock: everything runs on one loop, and
    notifying from a plain callback (the telemetry inbox) needs no ``async with``.
    """

    def __init__(self) -> None:
        self._waiters: set[asyncio.Future[None]] = set()

    def notify(self) -> None:
        if not self._waiters:
            return
        waiters, self._waiters = self._waiters, set()
        for f in waiters:
            if not f.done():
                f.set_result(None)

    async def wait_for(self, predicate: Callable[[], bool]) -> None:
        loop = asyncio.get_running_loop()
        while not predicate():
            f: asyncio.Future[None] = loop.create_future()
            self._waiters.add(f)
            try:
                await f
            finally:
                self._waiters.discard(f)


class TelemetryInbox:
    """Samples handed over by MAVSDK's callback thread, handled on the loop in batches.

    ``mavsdk.asyncio``'s streams cost the loop, per sample, a wake-up through the
    self-pipe, a queue, a future, a task step and an async generator. Here the
    callback (on MAVSDK's thread, which also decodes the C struct) appends to a
    bounded deque and schedules one drain only when none is pending: a burst of
    samples costs one wake-up, and each sample one plain call. A full inbox drops
    its oldest sample and counts it (``dropped``).
    """

    def __init__(
        self, loop: asyncio.AbstractEventLoop, after: Callable[[int], None], maxlen: int = 2048
    ) -> None:
        self._loop = loop
        self._after = after
        self._maxlen = maxlen
        self._items: deque[tuple[Callable[[Any], None], Any]] = deque()
        self._lock = threading.Lock()
        self._scheduled = False
        self._closed = False
        self.dropped = 0

    def put(self, handler: Callable[[Any], None], sample: Any) -> None:
        """From any thread."""
        with self._lock:
            if self._closed:
                return
            if len(self._items) >= self._maxlen:
                self._items.popleft()
                self.dropped += 1
            self._items.append((handler, sample))
            if self._scheduled:
                return
            self._scheduled = True
        try:
            self._loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop closed under a late callback
            self._closed = True

    def _drain(self) -> None:
        with self._lock:
            items = list(self._items)
            self._items.clear()
            self._scheduled = False
        if self._closed:
            return
        for handler, sample in items:
            try:
                handler(sample)
            except Exception:  # one bad sample must not lose the batch
                log.exception("autopilot telemetry handler failed")
        self._after(len(items))

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._items.clear()


class LinkTelemetry:
    """The link's telemetry side: stream subscriptions, their handlers and the state they keep."""

    def __init__(self, publish: Publish) -> None:
        self.publish = publish
        self._changed = Changed()
        self._offboard_engaged = False
        self._requested_modes: set[str] = set()
        self._connected = False
        self._ready = asyncio.Event()
        self.position: PositionVelocityNed | None = None
        self.attitude: Attitude | None = None
        self.landed: LandedState | None = None
        self.armed_sample: Armed | None = None
        self.mode: FlightMode | None = None
        self.battery: Battery | None = None
        self.health: Health | None = None
        self.pilot_in_control = False
        self.samples_received = 0

    # ---- state ------------------------------------------------------------------------------

    @property
    def link_ok(self) -> bool:
        return self._connected

    @property
    def position_ned(self) -> tuple[float, float, float] | None:
        p = self.position
        return None if p is None else (p.north_m, p.east_m, p.down_m)

    @property
    def landed_state(self) -> str:
        return "UNKNOWN" if self.landed is None else self.landed.state

    @property
    def armed(self) -> bool:
        return self.armed_sample is not None and self.armed_sample.armed

    @property
    def flight_mode(self) -> str:
        return "UNKNOWN" if self.mode is None else self.mode.mode

    @property
    def battery_fraction(self) -> float:
        return math.nan if self.battery is None else self.battery.remaining_fraction

    @property
    def offboard_engaged(self) -> bool:
        """We asked for offboard, PX4 granted it, and nothing has taken it away since."""
        return self._offboard_engaged

    def _event(
        self,
        kind: str,
        detail: str,
        severity: Literal["debug", "info", "warning", "error"] = "info",
    ) -> None:
        getattr(log, "warning" if severity == "error" else severity)(
            "autopilot %s: %s", kind, detail
        )
        self.publish(f"{DEVICE}/event", DeviceEvent(DEVICE, kind, detail, severity))

    def _subscribe(
        self, plugin: Any, name: str, handler: Callable[[Any], None], inbox: TelemetryInbox
    ) -> tuple[Callable[[Any], None], Any]:
        def callback(sample: Any, _user_data: Any) -> None:  # on MAVSDK's thread
            inbox.put(handler, sample)

        handle = getattr(plugin, f"subscribe_{name}")(callback)
        return getattr(plugin, f"unsubscribe_{name}"), handle

    def _subscribe_mavlink(
        self, direct: Any, inbox: TelemetryInbox
    ) -> tuple[Callable[[Any], None], Any]:
        def callback(m: Any, _user_data: Any) -> None:  # on MAVSDK's thread
            record = MavlinkRecord(
                time.monotonic_ns(), m.message_name, m.system_id, m.component_id, m.fields_json
            )
            inbox.put(self._on_mavlink_record, record)

        return direct.unsubscribe_message, direct.subscribe_message("", callback)

    def _after_samples(self, n: int) -> None:
        self.samples_received += n
        self._changed.notify()

    # ---- stream handlers --------------------------------------------------------------------

    def _on_position(self, s: Any) -> None:
        p, v = s.position, s.velocity
        self.position = PositionVelocityNed(
            time.monotonic_ns(), p.north_m, p.east_m, p.down_m, v.north_m_s, v.east_m_s, v.down_m_s
        )
        self.publish(f"{DEVICE}/position_velocity_ned", self.position)

    def _on_attitude(self, s: Any) -> None:
        self.attitude = Attitude(
            time.monotonic_ns(),
            math.radians(s.roll_deg),
            math.radians(s.pitch_deg),
            math.radians(s.yaw_deg),
        )
        self.publish(f"{DEVICE}/attitude", self.attitude)

    def _on_landed(self, s: Any) -> None:
        self.landed = LandedState(time.monotonic_ns(), s.name)
        self.publish(f"{DEVICE}/landed_state", self.landed)

    def _on_armed(self, s: bool) -> None:
        self.armed_sample = Armed(time.monotonic_ns(), bool(s))
        self.publish(f"{DEVICE}/armed", self.armed_sample)

    def _on_battery(self, s: Any) -> None:
        self.battery = Battery(time.monotonic_ns(), s.voltage_v, s.remaining_percent / 100.0)
        self.publish(f"{DEVICE}/battery", self.battery)

    def _on_health(self, s: Any) -> None:
        self.health = Health(
            time.monotonic_ns(),
            s.is_gyrometer_calibration_ok,
            s.is_accelerometer_calibration_ok,
            s.is_magnetometer_calibration_ok,
            s.is_local_position_ok,
            s.is_global_position_ok,
            s.is_home_position_ok,
            s.is_armable,
        )
        self.publish(f"{DEVICE}/health", self.health)
        if self.health.armable and self.health.local_position_ok:
            self._ready.set()

    def _on_status_text(self, s: Any) -> None:
        msg = StatusText(time.monotonic_ns(), s.type.name, s.text)
        self.publish(f"{DEVICE}/status_text", msg)

    def _on_mavlink_record(self, record: MavlinkRecord) -> None:
        self.publish(f"{DEVICE}/mavlink", record)

    def _set_connected(self, connected: bool) -> None:
        if connected == self._connected:
            return
        self._connected = connected
        self.publish(f"{DEVICE}/link", LinkState(time.monotonic_ns(), connected))
        if connected:
            self._event("link_regained", "heartbeat back", "info")
        else:
            if self._offboard_engaged:
                self._offboard_engaged = False
                self._event("offboard_lost", "link lost while in offboard; PX4 failsafes", "error")
            self._event("link_lost", "no heartbeat from the autopilot", "error")

    def _on_flight_mode(self, s: Any) -> None:
        name = s.name
        previous = self.flight_mode
        self.mode = FlightMode(time.monotonic_ns(), name)
        self.publish(f"{DEVICE}/flight_mode", self.mode)
        if name == previous:
            return
        ours = name in self._requested_modes
        self._requested_modes.discard(name)
        if ours:
            return
        if name in PILOT_MODES and previous != "UNKNOWN":
            if not self.pilot_in_control:
                self.pilot_in_control = True
                self._offboard_engaged = False
                self._event(
                    "pilot_takeover", f"{previous} → {name}: the pilot has control", "warning"
                )
        elif self._offboard_engaged and name != "OFFBOARD":
            self._offboard_engaged = False
            self._event(
                "offboard_lost", f"PX4 left offboard by itself: {previous} → {name}", "error"
            )
