"""The link to PX4 through MAVSDK (``mavsdk.asyncio``, 4.x): telemetry, commands, offboard.

One :class:`AutopilotLink` owns one ``Mavsdk`` instance. :meth:`AutopilotLink.run`
connects, then supervises one task per telemetry stream (MAVSDK keeps one
callback per stream, so each is subscribed exactly once here and fanned out
through ``publish``), the connection monitor, the raw-MAVLink recorder and the
setpoint streamer with its watchdog.

Safety the library does not give (measured against mavsdk 4.1.0):

- In offboard MAVSDK resends the last setpoint at 20 Hz forever, so PX4's
  offboard-loss failsafe never fires when our controller hangs. The streamer
  here watches the age of the producer's last setpoint and commands HOLD when it
  exceeds ``setpoint_watchdog_s``.
- MAVSDK stops streaming silently when the vehicle is not in offboard ~3 s after
  streaming started, and the next ``start`` fails with NO_SETPOINT_SET; so
  :meth:`start_offboard` always sets a setpoint right before ``start``.
- MAVSDK declares the link lost 3 s after the last HEARTBEAT; commands then
  time out while getters return stale values. Commands here fail at once with
  :class:`AutopilotNotConnected`, and every state sample carries its time.
- A change to a pilot mode (POSCTL, ALTCTL, …) that pipebotd did not ask for is
  the safety pilot taking over: streaming stops, an event is published, and
  commands raise :class:`PilotInControl` until :meth:`release_pilot_control`.
- Result enums print as numbers: they are logged and recorded by name.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.mocap import MocapAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.exceptions import MavsdkError
from mavsdk.plugins.mission_raw import MissionItem as RawMissionItem
from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate
from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw

from drivers.autopilot.blocking import BlockingCalls, CallsExhausted
from drivers.autopilot.frames import ned_to_geodetic
from drivers.common.errors import DeviceTimeout, DriverError, NotConnected
from drivers.common.sink import DeviceEvent, Publish, discard

log = logging.getLogger(__name__)

DEVICE = "autopilot"
T = TypeVar("T")

MAV_FRAME_GLOBAL_INT = 5
MAV_CMD_FENCE_POLYGON_INCLUSION = 5001
MAV_MISSION_TYPE_FENCE = 1
PILOT_MODES = frozenset({"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE"})
FAILED_RESULTS_LINK = frozenset({"TIMEOUT", "CONNECTION_ERROR", "NO_SYSTEM"})
SETPOINT_CALL_S = 0.5
"""A setpoint the C library has not taken in this long is given up (the watchdog's time)."""


def _sync(plugin: Any) -> Any:
    """The blocking plugin behind a mavsdk 4.x asyncio wrapper (``XAsync._plugin``): its
    calls are the ones the wrapper would put on the default executor."""
    return plugin._plugin


def _method(plugin: Any, name: str, *args: Any) -> Callable[[], Any]:
    """``plugin``'s blocking ``name(*args)``, bound now (the link may close before it runs)."""
    return functools.partial(getattr(_sync(plugin), name), *args)


# ---- errors ---------------------------------------------------------------------------------


class AutopilotError(DriverError):
    """Root of the autopilot link's errors."""


class CommandRejected(AutopilotError):
    """PX4 (or MAVSDK) refused a command; ``result`` is the result enum's name."""

    def __init__(self, command: str, result: str, detail: str = "") -> None:
        super().__init__(f"{command}: {result}" + (f" ({detail})" if detail else ""))
        self.command = command
        self.result = result


class CommandTimeout(AutopilotError, DeviceTimeout):
    """No answer, or the expected mode / landed state did not come in time."""


class AutopilotNotConnected(AutopilotError, NotConnected):
    """No autopilot, or its heartbeat is lost."""


class GeofenceMismatch(AutopilotError):
    """The geofence read back from PX4 is not the one uploaded."""


class PilotInControl(AutopilotError):
    """The safety pilot took over; pipebotd does not command until released."""


# ---- published samples ----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PositionVelocityNed:
    t_mono_ns: int
    north_m: float
    east_m: float
    down_m: float
    north_m_s: float
    east_m_s: float
    down_m_s: float


@dataclass(frozen=True, slots=True)
class Attitude:
    t_mono_ns: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    """NED yaw: clockwise from North."""


@dataclass(frozen=True, slots=True)
class LandedState:
    t_mono_ns: int
    state: str
    """MAVSDK's LandedState name: UNKNOWN, ON_GROUND, IN_AIR, TAKING_OFF, LANDING."""


@dataclass(frozen=True, slots=True)
class Armed:
    t_mono_ns: int
    armed: bool


@dataclass(frozen=True, slots=True)
class FlightMode:
    t_mono_ns: int
    mode: str
    """MAVSDK's FlightMode name: HOLD, OFFBOARD, POSCTL, TAKEOFF, LAND, RETURN_TO_LAUNCH, …"""


@dataclass(frozen=True, slots=True)
class Battery:
    t_mono_ns: int
    voltage_v: float
    remaining_fraction: float


@dataclass(frozen=True, slots=True)
class Health:
    t_mono_ns: int
    gyro_ok: bool
    accel_ok: bool
    mag_ok: bool
    local_position_ok: bool
    global_position_ok: bool
    home_position_ok: bool
    armable: bool


@dataclass(frozen=True, slots=True)
class StatusText:
    t_mono_ns: int
    severity: str
    text: str


@dataclass(frozen=True, slots=True)
class LinkState:
    t_mono_ns: int
    connected: bool


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """A command as it crossed the link: what, with what, the result's name, how long."""

    t_mono_ns: int
    command: str
    args: str
    result: str
    duration_s: float


@dataclass(frozen=True, slots=True)
class SetpointRecord:
    t_mono_ns: int
    kind: Literal["position_ned", "velocity_ned"]
    north: float
    east: float
    down: float
    yaw_rad: float
    age_s: float
    """How old the producer's setpoint was when it was sent."""


@dataclass(frozen=True, slots=True)
class ExternalPositionRecord:
    t_mono_ns: int
    north_m: float
    east_m: float
    down_m: float
    variance_m2: float


@dataclass(frozen=True, slots=True)
class MavlinkRecord:
    """One incoming MAVLink message as mavsdk's mavlink_direct hands it over (fields as JSON)."""

    t_mono_ns: int
    name: str
    system_id: int
    component_id: int
    fields_json: str


# ---- telemetry from MAVSDK's thread to the loop ------------------------------------------------


class _Changed:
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


class _TelemetryInbox:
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


# ---- the link -------------------------------------------------------------------------------


@dataclass
class _Setpoint:
    kind: Literal["position_ned", "velocity_ned"]
    values: tuple[float, float, float, float]
    t_mono_ns: int


class AutopilotLink:
    """MAVSDK offboard control of PX4, with the watchdogs the library does not have."""

    def __init__(
        self,
        url: str,
        publish: Publish = discard,
        connect_timeout_s: float = 10.0,
        setpoint_rate_hz: float = 20.0,
        setpoint_watchdog_s: float = 0.5,
        command_timeout_s: float = 5.0,
        landed_state_rate_hz: float = 5.0,
        record_mavlink: bool = True,
    ) -> None:
        self.url = url
        self.publish = publish
        self.connect_timeout_s = connect_timeout_s
        self.setpoint_period_s = 1.0 / setpoint_rate_hz
        self.setpoint_watchdog_s = setpoint_watchdog_s
        self.command_timeout_s = command_timeout_s
        self.landed_state_rate_hz = landed_state_rate_hz
        self.record_mavlink = record_mavlink
        self._mavsdk: Mavsdk | None = None
        self._action: Any = None
        self._offboard: Any = None
        self._telemetry: Any = None
        self._mocap: Any = None
        self._mission_raw: Any = None
        self._param: Any = None
        self._changed = _Changed()
        self._setpoint: _Setpoint | None = None
        self._setpoint_fresh = asyncio.Event()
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
        self.watchdog_trips = 0
        self.setpoints_sent = 0
        self.setpoints_set = 0
        """Setpoints the producer gave; those not sent were coalesced into a newer one."""
        self.samples_received = 0
        self.samples_dropped = 0
        """Samples lost because the loop fell behind MAVSDK's thread by a whole inbox."""
        self._calls = BlockingCalls(name="mavsdk-call")
        """MAVSDK's blocking calls: never on the default executor (see ``blocking.py``)."""
        self._param_calls = BlockingCalls(max_threads=1, name="mavsdk-param")
        """Parameter reads on a thread of their own: one MAVSDK is still retrying (a name
        the autopilot does not have) never holds a thread the flight commands need."""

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

    # ---- run --------------------------------------------------------------------------------

    async def run(self) -> None:
        """Connect and serve until cancelled; a lost system is waited for, never fatal."""
        while True:
            mavsdk = Mavsdk(
                Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
            )
            self._mavsdk = mavsdk
            try:
                await mavsdk.add_any_connection(self.url)
                system = await mavsdk.first_autopilot(timeout_s=self.connect_timeout_s)
                if system is None:
                    self._event(
                        "no_autopilot",
                        f"no autopilot on {self.url} in {self.connect_timeout_s} s",
                        "warning",
                    )
                    continue
                await self._serve(system)
            except MavsdkError as exc:
                self._event("connect_failed", f"{self.url}: {exc}", "error")
                await asyncio.sleep(self.connect_timeout_s)
            except ExceptionGroup as group:
                # A stream or the streamer died: a decision, not a silent death. Reconnect.
                self._event("link_crashed", f"restarting the link: {group.exceptions!r}", "error")
                log.error("autopilot link crashed", exc_info=group)
                await asyncio.sleep(1.0)
            finally:
                if self._connected:
                    self._connected = False
                    self._offboard_engaged = False
                    self.publish(f"{DEVICE}/link", LinkState(time.monotonic_ns(), False))
                    self._event("closed", f"link to {self.url} closed")
                self._ready.clear()
                self._action = self._offboard = self._telemetry = self._mocap = None
                self._mission_raw = self._param = None
                self._mavsdk = None
                mavsdk.destroy()

    async def _serve(self, system: Any) -> None:
        self._action = ActionAsync(system)
        self._telemetry = TelemetryAsync(system)
        self._offboard = OffboardAsync(system)
        self._mocap = MocapAsync(system)
        self._mission_raw = MissionRawAsync(system)
        self._param = ParamAsync(system)
        tel = self._telemetry
        self._set_connected(True)
        self._event("connected", f"autopilot on {self.url}")
        try:
            await self._request_rates()
        except AutopilotError as exc:  # the rates come again with the next recovery
            self._event("rate_request_failed", str(exc), "warning")
        # One callback per telemetry stream on the synchronous plugin (the asyncio wrapper's
        # own, so each stream is still subscribed exactly once), fed to the loop in batches
        # by the inbox. The mavlink stream's record is built on MAVSDK's thread.
        inbox = _TelemetryInbox(asyncio.get_running_loop(), self._after_samples)
        sync_tel = tel._plugin
        streams: list[tuple[str, Callable[[Any], None]]] = [
            ("position_velocity_ned", self._on_position),
            ("attitude_euler", self._on_attitude),
            ("landed_state", self._on_landed),
            ("armed", self._on_armed),
            ("flight_mode", self._on_flight_mode),
            ("battery", self._on_battery),
            ("health", self._on_health),
            ("status_text", self._on_status_text),
        ]
        handles: list[tuple[Callable[[Any], None], Any]] = []
        try:
            for name, handler in streams:
                handles.append(self._subscribe(sync_tel, name, handler, inbox))
            # Held for the whole service: a collected plugin destroys its C side.
            direct = MavlinkDirectAsync(system) if self.record_mavlink else None
            if direct is not None:
                handles.append(self._subscribe_mavlink(direct._plugin, inbox))
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._connection_monitor(system), name="autopilot-link")
                tg.create_task(self._setpoint_streamer(), name="autopilot-setpoints")
        finally:
            inbox.close()
            self.samples_dropped += inbox.dropped
            for unsubscribe, handle in handles:
                with contextlib.suppress(Exception):
                    unsubscribe(handle)

    def _subscribe(
        self, plugin: Any, name: str, handler: Callable[[Any], None], inbox: _TelemetryInbox
    ) -> tuple[Callable[[Any], None], Any]:
        def callback(sample: Any, _user_data: Any) -> None:  # on MAVSDK's thread
            inbox.put(handler, sample)

        handle = getattr(plugin, f"subscribe_{name}")(callback)
        return getattr(plugin, f"unsubscribe_{name}"), handle

    def _subscribe_mavlink(
        self, direct: Any, inbox: _TelemetryInbox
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

    async def _request_rates(self) -> None:
        # Action sets EXTENDED_SYS_STATE to 1 Hz when created: ask again afterwards.
        tel = self._telemetry
        if tel is not None:
            await self._call(
                "set_rate_landed_state",
                _method(tel, "set_rate_landed_state", self.landed_state_rate_hz),
            )

    async def _connection_monitor(self, system: Any) -> None:
        """Link loss and recovery; a rebooted PX4 forgot our message rates, so ask again."""
        gen = system.is_connected_state()
        try:
            async for connected in gen:
                was = self._connected
                self._set_connected(bool(connected))
                if connected and not was:
                    try:
                        await self._request_rates()
                    except AutopilotError as exc:
                        self._event("rate_request_failed", str(exc), "warning")
                self._changed.notify()
        finally:
            await gen.aclose()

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

    # ---- commands ---------------------------------------------------------------------------

    def _require_link(self, command: str) -> None:
        if self._action is None or not self._connected:
            raise AutopilotNotConnected(f"{command}: autopilot not connected")
        if self.pilot_in_control:
            raise PilotInControl(f"{command}: the safety pilot has control")

    async def _call(
        self, command: str, blocking: Callable[[], T], args: str = "", quiet: bool = False
    ) -> T:
        """One blocking MAVSDK request on the link's own threads, with a timeout, its result
        recorded by name (see ``drivers.autopilot.blocking``)."""
        t0 = time.monotonic()
        result = "SUCCESS"
        try:
            return await self._calls.call(blocking, self.command_timeout_s)
        except TimeoutError:
            result = "TIMEOUT"
            raise CommandTimeout(f"{command}: no answer in {self.command_timeout_s} s") from None
        except CallsExhausted as exc:
            result = "BLOCKED"
            raise CommandTimeout(f"{command}: {exc}") from exc
        except MavsdkError as exc:
            res = getattr(exc, "result", None)
            result = getattr(res, "name", str(res))
            if result in FAILED_RESULTS_LINK:
                raise CommandTimeout(f"{command}: {result}") from exc
            raise CommandRejected(command, result) from exc
        finally:
            record = CommandRecord(
                time.monotonic_ns(), command, args, result, time.monotonic() - t0
            )
            self.publish(f"{DEVICE}/command", record)
            log.log(
                logging.DEBUG if quiet and result == "SUCCESS" else logging.INFO,
                "autopilot %s(%s) → %s in %.3f s",
                command,
                args,
                result,
                record.duration_s,
            )

    async def _wait_for(self, what: str, predicate: Callable[[], bool], timeout_s: float) -> None:
        try:
            async with asyncio.timeout(timeout_s):
                await self._changed.wait_for(predicate)
        except TimeoutError:
            raise CommandTimeout(
                f"{what} not reached in {timeout_s:.1f} s (mode {self.flight_mode}, "
                f"landed {self.landed_state})"
            ) from None

    async def wait_ready(self, timeout_s: float) -> None:
        """Connected, healthy and armable, with a local position."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._ready.wait()
        except TimeoutError:
            raise CommandTimeout(
                f"autopilot not ready in {timeout_s} s "
                f"(connected {self._connected}, health {self.health})"
            ) from None

    async def arm(self) -> None:
        self._require_link("arm")
        await self._call("arm", _method(self._action, "arm"))
        await self._wait_for("armed", lambda: self.armed, self.command_timeout_s)

    async def set_geofence(
        self, polygon_ne_m: Sequence[tuple[float, float]], max_height_m: float, action: int
    ) -> None:
        """PX4's own geofence, a second line of defence that holds if we stall: one inclusion
        polygon (north, east in m about home, PX4's local frame), GF_MAX_VER_DIST as its
        ceiling above home, GF_MAX_HOR_DIST as the polygon's farthest vertex from home (a
        cylinder around it, which holds even if the fence list were lost) and GF_ACTION
        (1 warn, 2 hold, 3 return, 5 land). Read back and compared; :class:`GeofenceMismatch`
        if PX4 holds something else."""
        self._require_link("set_geofence")
        if len(polygon_ne_m) < 3:
            raise ValueError("a geofence polygon needs at least 3 vertices")
        home = await self._call("home", _method(self._telemetry, "home"), quiet=True)
        n = len(polygon_ne_m)
        vertices = []
        for north, east in polygon_ne_m:
            lat, lon, _ = ned_to_geodetic(
                (north, east, 0.0), home.latitude_deg, home.longitude_deg, 0.0
            )
            vertices.append((round(lat * 1e7), round(lon * 1e7)))
        items = [
            RawMissionItem(i, MAV_FRAME_GLOBAL_INT, MAV_CMD_FENCE_POLYGON_INCLUSION, 0, 1,
                           float(n), 0.0, 0.0, 0.0, x, y, 0.0, MAV_MISSION_TYPE_FENCE)
            for i, (x, y) in enumerate(vertices)
        ]  # fmt: skip
        await self._call(
            "upload_geofence", _method(self._mission_raw, "upload_geofence", items), f"{n}"
        )
        await self._call(
            "set_param_float",
            _method(self._param, "set_param_float", "GF_MAX_VER_DIST", max_height_m),
            f"GF_MAX_VER_DIST={max_height_m:g}",
        )
        radius = max(math.hypot(north, east) for north, east in polygon_ne_m)
        await self._call(
            "set_param_float",
            _method(self._param, "set_param_float", "GF_MAX_HOR_DIST", radius),
            f"GF_MAX_HOR_DIST={radius:g}",
        )
        await self._call(
            "set_param_int",
            _method(self._param, "set_param_int", "GF_ACTION", action),
            f"GF_ACTION={action}",
        )
        back = await self._call(
            "download_geofence", _method(self._mission_raw, "download_geofence")
        )
        got = [(int(i.command), int(i.x), int(i.y)) for i in back]
        want = [(MAV_CMD_FENCE_POLYGON_INCLUSION, x, y) for x, y in vertices]
        ceiling = await self._call(
            "get_param_float", _method(self._param, "get_param_float", "GF_MAX_VER_DIST")
        )
        reach = await self._call(
            "get_param_float", _method(self._param, "get_param_float", "GF_MAX_HOR_DIST")
        )
        act = await self._call("get_param_int", _method(self._param, "get_param_int", "GF_ACTION"))
        if (
            got != want
            or abs(ceiling - max_height_m) > 1e-3
            or abs(reach - radius) > 1e-3
            or act != action
        ):
            raise GeofenceMismatch(
                f"PX4 holds {len(got)} fence items (want {n}), GF_MAX_VER_DIST {ceiling:g} "
                f"(want {max_height_m:g}), GF_MAX_HOR_DIST {reach:g} (want {radius:g}), "
                f"GF_ACTION {act} (want {action})"
            )
        self._event(
            "geofence_set",
            f"PX4 geofence: {n} vertices, ceiling {max_height_m:g} m, "
            f"{radius:.1f} m from home, GF_ACTION {action}",
            "info",
        )

    async def disarm(self) -> None:
        self._require_link("disarm")
        await self._call("disarm", _method(self._action, "disarm"))
        await self._wait_for("disarmed", lambda: not self.armed, self.command_timeout_s)

    async def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """Climb ``altitude_m`` (MAVSDK's set_takeoff_altitude, PX4's MIS_TAKEOFF_ALT): above
        where the vehicle stands when it is landed, above home otherwise, as PX4's navigator
        reads it; returns in HOLD once the climb is over."""
        self._require_link("takeoff")
        await self._call(
            "set_takeoff_altitude",
            _method(self._action, "set_takeoff_altitude", altitude_m),
            f"{altitude_m}",
        )
        self._requested_modes.update({"TAKEOFF", "HOLD"})
        await self._call("takeoff", _method(self._action, "takeoff"), f"{altitude_m}")
        budget = timeout_s if timeout_s is not None else 10.0 + 2.0 * altitude_m
        await self._wait_for(
            "take-off started",
            lambda: self.flight_mode == "TAKEOFF" or self.landed_state in ("TAKING_OFF", "IN_AIR"),
            self.command_timeout_s,
        )
        await self.wait_takeoff_complete(budget)

    async def wait_takeoff_complete(self, timeout_s: float) -> None:
        """Until PX4 ends a take-off in HOLD, in the air (at once if it already has)."""
        await self._wait_for(
            "take-off complete",
            lambda: self.flight_mode == "HOLD" and self.landed_state == "IN_AIR",
            timeout_s,
        )

    async def land(self, timeout_s: float | None = None) -> None:
        """Land here; returns once PX4 reports the vehicle on the ground (or an array top)."""
        self._require_link("land")
        self._offboard_engaged = False
        self._requested_modes.add("LAND")
        await self._call("land", _method(self._action, "land"))
        down = self.position.down_m if self.position is not None else -5.0
        budget = timeout_s if timeout_s is not None else 10.0 + abs(down) / 0.5
        await self._wait_for("on ground", lambda: self.landed_state == "ON_GROUND", budget)

    async def hold(self) -> None:
        self._require_link("hold")
        self._offboard_engaged = False
        self._requested_modes.add("HOLD")
        await self._call("hold", _method(self._action, "hold"))
        await self._wait_for("hold", lambda: self.flight_mode == "HOLD", self.command_timeout_s)

    async def return_to_launch(self) -> None:
        self._require_link("return_to_launch")
        self._offboard_engaged = False
        self._requested_modes.add("RETURN_TO_LAUNCH")
        await self._call("return_to_launch", _method(self._action, "return_to_launch"))
        await self._wait_for(
            "return to launch",
            lambda: self.flight_mode == "RETURN_TO_LAUNCH",
            self.command_timeout_s,
        )

    async def start_offboard(self) -> None:
        """Enter offboard at the latest setpoint (or, with none, where the vehicle is)."""
        self._require_link("start_offboard")
        if self._setpoint is None or self._setpoint_age_s() > self.setpoint_watchdog_s:
            here = self.position_ned
            if here is None:
                raise CommandRejected("start_offboard", "NO_SETPOINT_SET", "no position yet")
            yaw = self.attitude.yaw_rad if self.attitude is not None else 0.0
            self.set_position_setpoint_ned(*here, yaw)
        # MAVSDK forgets a setpoint it stopped streaming: set it again right before start.
        await self._send_setpoint(self._current_setpoint())
        self._requested_modes.add("OFFBOARD")
        await self._call("offboard_start", _method(self._offboard, "start"))
        await self._wait_for(
            "offboard", lambda: self.flight_mode == "OFFBOARD", self.command_timeout_s
        )
        self._offboard_engaged = True
        self._requested_modes.clear()  # from here on, any other mode is not ours
        self._event("offboard_started", "streaming setpoints")

    async def stop_offboard(self) -> None:
        """Leave offboard into HOLD."""
        self._require_link("stop_offboard")
        self._offboard_engaged = False
        self._requested_modes.add("HOLD")
        await self._call("offboard_stop", _method(self._offboard, "stop"))
        await self._wait_for("hold", lambda: self.flight_mode == "HOLD", self.command_timeout_s)

    def release_pilot_control(self) -> None:
        """The operator says the pilot handed the vehicle back."""
        if self.pilot_in_control:
            self.pilot_in_control = False
            self._event("pilot_released", f"commanding again (mode {self.flight_mode})")

    # ---- setpoints --------------------------------------------------------------------------

    def set_position_setpoint_ned(
        self, north_m: float, east_m: float, down_m: float, yaw_rad: float
    ) -> None:
        """The controller's latest position setpoint; refreshes the watchdog. Never blocks."""
        self._setpoint = _Setpoint(
            "position_ned", (north_m, east_m, down_m, yaw_rad), time.monotonic_ns()
        )
        self.setpoints_set += 1
        self._setpoint_fresh.set()

    def set_velocity_setpoint_ned(
        self, north_m_s: float, east_m_s: float, down_m_s: float, yaw_rad: float
    ) -> None:
        self._setpoint = _Setpoint(
            "velocity_ned", (north_m_s, east_m_s, down_m_s, yaw_rad), time.monotonic_ns()
        )
        self.setpoints_set += 1
        self._setpoint_fresh.set()

    def _setpoint_age_s(self) -> float:
        sp = self._setpoint
        return math.inf if sp is None else (time.monotonic_ns() - sp.t_mono_ns) * 1e-9

    def _current_setpoint(self) -> _Setpoint:
        assert self._setpoint is not None
        return self._setpoint

    async def _send_setpoint(self, sp: _Setpoint) -> None:
        n, e, d, yaw = sp.values
        offboard = _sync(self._offboard)
        if sp.kind == "position_ned":
            target = PositionNedYaw(n, e, d, math.degrees(yaw))
            await self._calls.call(lambda: offboard.set_position_ned(target), SETPOINT_CALL_S)
        else:
            velocity = VelocityNedYaw(n, e, d, math.degrees(yaw))
            await self._calls.call(lambda: offboard.set_velocity_ned(velocity), SETPOINT_CALL_S)
        self.setpoints_sent += 1
        now = time.monotonic_ns()
        self.publish(
            f"{DEVICE}/setpoint",
            SetpointRecord(now, sp.kind, n, e, d, yaw, (now - sp.t_mono_ns) * 1e-9),
        )

    async def _setpoint_streamer(self) -> None:
        """Send each fresh setpoint at once; check the watchdog at the configured rate."""
        last_sent: _Setpoint | None = None
        while True:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.setpoint_period_s):
                    await self._setpoint_fresh.wait()
            self._setpoint_fresh.clear()
            if not self._offboard_engaged:
                continue
            if self._setpoint_age_s() > self.setpoint_watchdog_s:
                await self._trip_watchdog()
                continue
            sp = self._setpoint
            if sp is not None and sp is not last_sent:
                # At once, not on a tick: each await hands over to MAVSDK; a producer faster
                # than that is coalesced to its latest setpoint.
                try:
                    await self._send_setpoint(sp)
                except (MavsdkError, TimeoutError, CallsExhausted) as exc:
                    self._event("setpoint_failed", str(exc) or type(exc).__name__, "warning")
                last_sent = sp

    async def _trip_watchdog(self) -> None:
        self.watchdog_trips += 1
        self._offboard_engaged = False
        self._event(
            "setpoint_watchdog",
            f"no fresh setpoint for {self._setpoint_age_s():.2f} s "
            f"(> {self.setpoint_watchdog_s} s): hold",
            "error",
        )
        try:
            await self.hold()
        except AutopilotError as exc:
            self._event("watchdog_hold_failed", str(exc), "error")

    # ---- external position ------------------------------------------------------------------

    async def read_params(
        self, names: Iterable[str], timeout_s: float
    ) -> dict[str, int | float | None]:
        """PX4 parameters by name, integers as ``int``, for the preflight check.

        Each name is asked as an integer, then (MAVSDK answering WRONG_TYPE) as a float. A
        name not read by ``timeout_s`` after the call (the autopilot lacks it: MAVSDK retries
        it until its own timeout) is None, and so is every name after it.
        """
        out: dict[str, int | float | None] = dict.fromkeys(names)
        param = self._param
        if param is None or not self._connected:
            raise AutopilotNotConnected("read_params: autopilot not connected")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        for name in out:
            for getter in ("get_param_int", "get_param_float"):
                left = deadline - loop.time()
                if left <= 0:
                    return out
                try:
                    value = await self._param_calls.call(_method(param, getter, name), left)
                except (TimeoutError, CallsExhausted):
                    return out
                except MavsdkError as exc:
                    if getattr(getattr(exc, "result", None), "name", "") == "WRONG_TYPE":
                        continue
                    break  # not found, or the link failed: this name stays None
                out[name] = int(value) if getter == "get_param_int" else float(value)
                break
        return out

    async def send_external_position(
        self,
        north_m: float,
        east_m: float,
        down_m: float,
        variance_m2: float = 1e-4,
        time_usec: int | None = None,
    ) -> None:
        """A total-station fix as VISION_POSITION_ESTIMATE in PX4's local NED (home origin).

        The attitude is unknown to the total station: its covariance is marked as such.
        """
        if self._mocap is None or not self._connected:
            raise AutopilotNotConnected("send_external_position: autopilot not connected")
        cov = [0.0] * 21
        cov[0] = cov[6] = cov[11] = variance_m2
        cov[15] = cov[18] = cov[20] = math.nan
        estimate = VisionPositionEstimate(
            time_usec=time_usec if time_usec is not None else int(time.time() * 1e6),
            position_body=PositionBody(north_m, east_m, down_m),
            angle_body=AngleBody(math.nan, math.nan, math.nan),
            pose_covariance=Covariance(cov),
        )
        mocap = self._mocap
        await self._call(
            "set_vision_position_estimate",
            _method(mocap, "set_vision_position_estimate", estimate),
            f"{north_m:.3f},{east_m:.3f},{down_m:.3f}",
            quiet=True,
        )
        self.publish(
            f"{DEVICE}/external_position",
            ExternalPositionRecord(time.monotonic_ns(), north_m, east_m, down_m, variance_m2),
        )
