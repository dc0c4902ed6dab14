"""The robot's five device clients, built from the config, run as one group.

Drivers know nothing of the mission: this module only wires each client to its
config section and to the bus, and waits for all of them to come up.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from dataclasses import dataclass
from typing import Any

from drivers.autopilot.client import AutopilotLink
from drivers.common.errors import DriverError
from drivers.common.sink import Publish
from drivers.herkulex.client import HerkulexBus
from drivers.leica.client import TotalStationClient
from drivers.microservo.client import MicroServoBus
from drivers.rolling_base.client import RollingBaseClient
from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import Scenario


class DevicesNotReady(DriverError):
    """One or more devices did not come up in time; the message names them."""


@dataclass(frozen=True)
class Px4Geofence:
    """PX4's own geofence: an inclusion polygon (north, east in m about home) and a ceiling."""

    polygon_ne_m: tuple[tuple[float, float], ...]
    max_height_m: float
    """GF_MAX_VER_DIST: the most PX4 lets the vehicle climb above home."""
    action: int
    """GF_ACTION."""

    @classmethod
    def from_scenario(cls, cfg: PipebotConfig, scenario: Scenario) -> Px4Geofence | None:
        """The scenario's workspace grown by ``autopilot.px4_geofence_margin_m``, in PX4's
        local frame (NED about home, as :func:`drivers.autopilot.frames.enu_to_ned`)."""
        ap = cfg.autopilot
        if not ap.px4_geofence:
            return None
        lo, hi, home = scenario.workspace_min_e, scenario.workspace_max_e, scenario.home_e
        m = ap.px4_geofence_margin_m
        corners_e = [(lo[0] - m, lo[1] - m), (hi[0] + m, lo[1] - m), (hi[0] + m, hi[1] + m),
                     (lo[0] - m, hi[1] + m)]  # fmt: skip
        polygon = tuple((y - home[1], x - home[0]) for x, y in corners_e)  # ENU → NE
        return cls(polygon, hi[2] + m - home[2], ap.px4_geofence_action)


def _vec3(v: list[float]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


@dataclass
class Devices:
    autopilot: AutopilotLink
    base: RollingBaseClient
    station: TotalStationClient
    herkulex: HerkulexBus
    micro: MicroServoBus
    geofence: Px4Geofence | None = None
    """Given to PX4 once the autopilot is ready, before anything arms."""

    @classmethod
    def from_config(
        cls,
        cfg: PipebotConfig,
        publish: Publish,
        station_e: list[float] | None = None,
        geofence: Px4Geofence | None = None,
    ) -> Devices:
        """``station_e``: the scenario's instrument position, used when the config has none."""
        ap = cfg.autopilot
        rb = cfg.rolling_base
        ts = cfg.total_station
        hx = cfg.herkulex
        ms = cfg.microservo
        return cls(
            autopilot=AutopilotLink(
                ap.url,
                publish,
                connect_timeout_s=ap.connect_timeout_s,
                setpoint_rate_hz=ap.setpoint_rate_hz,
                setpoint_watchdog_s=ap.setpoint_watchdog_s,
                command_timeout_s=ap.command_timeout_s,
                landed_state_rate_hz=ap.landed_state_rate_hz,
                record_mavlink=ap.record_mavlink,
            ),
            base=RollingBaseClient(
                rb.port.url,
                rb.port.baud,
                publish,
                request_timeout_s=rb.port.request_timeout_s,
                retries=rb.port.retries,
                firmware_timeout_s=rb.firmware_timeout_s,
                reconnect_interval_s=rb.port.reconnect_interval_s,
                telemetry_silence_s=rb.telemetry_silence_s,
            ),
            station=TotalStationClient(
                ts.port.url,
                ts.port.baud,
                publish,
                ts.poll_hz,
                ts.use_crc,
                station_e=_vec3(ts.station_e or station_e or [0.0, 0.0, 0.0]),
                prism_lever_arm_b_m=_vec3(ts.prism_lever_arm_b_m),
                request_timeout_s=ts.port.request_timeout_s,
                motor_timeout_s=ts.motor_timeout_s,
                retries=ts.port.retries,
                edm_mode=ts.edm_mode,
                wait_ms=ts.wait_ms,
                reacquire_interval_s=ts.reacquire_interval_s,
                max_silent_requests=ts.max_silent_requests,
                reconnect_interval_s=ts.port.reconnect_interval_s,
            ),
            herkulex=HerkulexBus(
                hx.port.url,
                hx.port.baud,
                publish=publish,
                request_timeout_s=hx.port.request_timeout_s,
                retries=hx.port.retries,
                joints=hx.ids,
                ack_policy=hx.ack_policy,
                reconnect_interval_s=hx.port.reconnect_interval_s,
            ),
            micro=MicroServoBus(
                ms.port.url,
                ms.port.baud,
                publish=publish,
                request_timeout_s=ms.port.request_timeout_s,
                retries=ms.port.retries,
                joints=ms.ids,
                reconnect_interval_s=ms.port.reconnect_interval_s,
                probe_addr=ms.probe_id,
            ),
            geofence=geofence,
        )

    def runners(self) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        """Each client's long-lived ``run()`` (cancel to stop), named for the task group."""
        return [
            ("autopilot", self.autopilot.run()),
            ("rolling-base", self.base.run()),
            ("total-station", self.station.run()),
            ("herkulex", self.herkulex.run()),
            ("microservo", self.micro.run()),
        ]

    async def wait_connected(self, timeout_s: float) -> None:
        """All five up (the autopilot ready to arm, the station tracking); else name the rest."""
        waits: dict[str, Coroutine[Any, Any, None]] = {
            "autopilot": self._autopilot_ready(timeout_s),
            "rolling-base": self.base.wait_connected(timeout_s),
            "total-station": self.station.wait_tracking(timeout_s),
            "herkulex": self.herkulex.wait_connected(timeout_s),
            "microservo": self.micro.wait_connected(timeout_s),
        }
        results = await asyncio.gather(*waits.values(), return_exceptions=True)
        missing = [
            f"{name} ({type(r).__name__}: {r})"
            for name, r in zip(waits, results, strict=True)
            if isinstance(r, BaseException)
        ]
        for r in results:
            if isinstance(r, BaseException) and not isinstance(r, Exception):
                raise r
        if missing:
            raise DevicesNotReady(f"not ready after {timeout_s:.0f} s: " + "; ".join(missing))

    async def _autopilot_ready(self, timeout_s: float) -> None:
        """Ready to arm, and holding our geofence (uploaded, read back, compared)."""
        await self.autopilot.wait_ready(timeout_s)
        if self.geofence is not None:
            g = self.geofence
            await self.autopilot.set_geofence(g.polygon_ne_m, g.max_height_m, g.action)
