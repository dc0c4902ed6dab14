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

The link's parts: its errors in ``errors.py``, its published samples in ``messages.py``
(re-exported here, their public home), the telemetry inbox and stream handlers in
``telemetry.py`` (:class:`LinkTelemetry`, this class's base) and the geofence upload in
``geofence.py``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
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
from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate
from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw

from drivers.autopilot import geofence
from drivers.autopilot.blocking import BlockingCalls, CallsExhausted, plugin_call, plugin_sync
from drivers.autopilot.errors import AutopilotError as AutopilotError
from drivers.autopilot.errors import AutopilotNotConnected as AutopilotNotConnected
from drivers.autopilot.errors import CommandRejected as CommandRejected
from drivers.autopilot.errors import CommandTimeout as CommandTimeout
from drivers.autopilot.errors import GeofenceMismatch as GeofenceMismatch
from drivers.autopilot.errors import PilotInControl as PilotInControl
from drivers.autopilot.messages import Armed as Armed
from drivers.autopilot.messages import Attitude as Attitude
from drivers.autopilot.messages import Battery as Battery
from drivers.autopilot.messages import CommandRecord as CommandRecord
from drivers.autopilot.messages import ExternalPositionRecord as ExternalPositionRecord
from drivers.autopilot.messages import FlightMode as FlightMode
from drivers.autopilot.messages import Health as Health
from drivers.autopilot.messages import LandedState as LandedState
from drivers.autopilot.messages import LinkState as LinkState
from drivers.autopilot.messages import MavlinkRecord as MavlinkRecord
from drivers.autopilot.messages import PositionVelocityNed as PositionVelocityNed
from drivers.autopilot.messages import SetpointRecord as SetpointRecord
from drivers.autopilot.messages import StatusText as StatusText
from drivers.autopilot.telemetry import DEVICE as DEVICE
from drivers.autopilot.telemetry import PILOT_MODES as PILOT_MODES
from drivers.autopilot.telemetry import LinkTelemetry, TelemetryInbox
from drivers.common.sink import Publish, discard

log = logging.getLogger(__name__)

T = TypeVar("T")

FAILED_RESULTS_LINK = frozenset({"TIMEOUT", "CONNECTION_ERROR", "NO_SYSTEM"})
SETPOINT_CALL_S = 0.5
"""A setpoint the C library has not taken in this long is given up (the watchdog's time)."""


# ---- the link -------------------------------------------------------------------------------


@dataclass
class _Setpoint:
    kind: Literal["position_ned", "velocity_ned"]
    values: tuple[float, float, float, float]
    t_mono_ns: int


class AutopilotLink(LinkTelemetry):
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
        super().__init__(publish)
        self.url = url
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
        self._setpoint: _Setpoint | None = None
        self._setpoint_fresh = asyncio.Event()
        self.watchdog_trips = 0
        self.setpoints_sent = 0
        self.setpoints_set = 0
        """Setpoints the producer gave; those not sent were coalesced into a newer one."""
        self.samples_dropped = 0
        """Samples lost because the loop fell behind MAVSDK's thread by a whole inbox."""
        self._calls = BlockingCalls(name="mavsdk-call")
        """MAVSDK's blocking calls: never on the default executor (see ``blocking.py``)."""
        self._param_calls = BlockingCalls(max_threads=1, name="mavsdk-param")
        """Parameter reads on a thread of their own: one MAVSDK is still retrying (a name
        the autopilot does not have) never holds a thread the flight commands need."""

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
        inbox = TelemetryInbox(asyncio.get_running_loop(), self._after_samples)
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

    async def _request_rates(self) -> None:
        # Action sets EXTENDED_SYS_STATE to 1 Hz when created: ask again afterwards.
        tel = self._telemetry
        if tel is not None:
            await self._call(
                "set_rate_landed_state",
                plugin_call(tel, "set_rate_landed_state", self.landed_state_rate_hz),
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
        await self._call("arm", plugin_call(self._action, "arm"))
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
        detail = await geofence.upload(
            self._call,
            self._telemetry,
            self._mission_raw,
            self._param,
            polygon_ne_m,
            max_height_m,
            action,
        )
        self._event("geofence_set", detail, "info")

    async def disarm(self) -> None:
        self._require_link("disarm")
        await self._call("disarm", plugin_call(self._action, "disarm"))
        await self._wait_for("disarmed", lambda: not self.armed, self.command_timeout_s)

    async def takeoff(self, altitude_m: float, timeout_s: float | None = None) -> None:
        """Climb ``altitude_m`` (MAVSDK's set_takeoff_altitude, PX4's MIS_TAKEOFF_ALT): above
        where the vehicle stands when it is landed, above home otherwise, as PX4's navigator
        reads it; returns in HOLD once the climb is over."""
        self._require_link("takeoff")
        await self._call(
            "set_takeoff_altitude",
            plugin_call(self._action, "set_takeoff_altitude", altitude_m),
            f"{altitude_m}",
        )
        self._requested_modes.update({"TAKEOFF", "HOLD"})
        await self._call("takeoff", plugin_call(self._action, "takeoff"), f"{altitude_m}")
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
        await self._call("land", plugin_call(self._action, "land"))
        down = self.position.down_m if self.position is not None else -5.0
        budget = timeout_s if timeout_s is not None else 10.0 + abs(down) / 0.5
        await self._wait_for("on ground", lambda: self.landed_state == "ON_GROUND", budget)

    async def hold(self) -> None:
        self._require_link("hold")
        self._offboard_engaged = False
        self._requested_modes.add("HOLD")
        await self._call("hold", plugin_call(self._action, "hold"))
        await self._wait_for("hold", lambda: self.flight_mode == "HOLD", self.command_timeout_s)

    async def return_to_launch(self) -> None:
        self._require_link("return_to_launch")
        self._offboard_engaged = False
        self._requested_modes.add("RETURN_TO_LAUNCH")
        await self._call("return_to_launch", plugin_call(self._action, "return_to_launch"))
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
        await self._call("offboard_start", plugin_call(self._offboard, "start"))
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
        await self._call("offboard_stop", plugin_call(self._offboard, "stop"))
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
        offboard = plugin_sync(self._offboard)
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
                    value = await self._param_calls.call(plugin_call(param, getter, name), left)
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
            plugin_call(mocap, "set_vision_position_estimate", estimate),
            f"{north_m:.3f},{east_m:.3f},{down_m:.3f}",
            quiet=True,
        )
        self.publish(
            f"{DEVICE}/external_position",
            ExternalPositionRecord(time.monotonic_ns(), north_m, east_m, down_m, variance_m2),
        )
