"""The daemon's preflight: readings gathered from its own device clients, then evaluated.

Runs while the daemon is idle (the operator's ``preflight`` and ``start``), beside the
running clients: every request goes through their transaction engines like any other, and
the whole gathering is bounded by ``[preflight] deadline_s`` (below the operator socket's
5 s). What is not read in time is reported as unknown, which fails its check.
"""

from __future__ import annotations

import asyncio
import math
import shutil
import time
from collections.abc import Awaitable, Callable, Collection, Sequence
from pathlib import Path
from typing import TypeVar

from drivers.common.errors import DriverError
from drivers.leica.codec import GeoComCodecError, Rpc
from drivers.microservo.codec import Status
from pipebotd.config.models import PipebotConfig
from pipebotd.config.scenario import Scenario
from pipebotd.dev.herkulex import read_info as herkulex_info
from pipebotd.devices import Devices
from pipebotd.preflight import PX4_EXPECTED, Check, Readings, ServoReport, evaluate

T = TypeVar("T")

SOFTWARE_DATE_S = 1_767_225_600.0
"""2026-01-01T00:00Z: no clock that reads earlier than this software's date is right."""

MICRO_ERRORS = Status.OVERLOAD | Status.SENSOR_FAULT | Status.OVERTEMP | Status.UNDERVOLTAGE
FRESH_S = 1.0
"""Telemetry and fixes older than this are not taken as the device answering."""


def clock_floor(directory: Path, current: Collection[str]) -> float:
    """The newest recording's time (this run's own files aside), or the software's date."""
    newest = SOFTWARE_DATE_S
    try:
        for f in directory.glob("*.mcap"):
            if str(f) not in current:
                newest = max(newest, f.stat().st_mtime)
    except OSError:
        pass
    return newest


class PreflightGatherer:
    """The handler's ``preflight`` callable (``TaskManagerHandler(preflight=…)``)."""

    def __init__(
        self,
        devices: Devices,
        cfg: PipebotConfig,
        scenario: Scenario,
        recording_dir: Path,
        current_files: Callable[[], Collection[str]] = tuple,
    ) -> None:
        self.devices = devices
        self.cfg = cfg
        self.scenario = scenario
        self.recording_dir = recording_dir
        self.current_files = current_files

    async def __call__(self, overrides: Sequence[str]) -> list[Check]:
        return evaluate(await self.readings(), overrides)

    async def readings(self) -> Readings:
        p = self.cfg.preflight
        problems: dict[str, str | None] = {}

        async def part(name: str, read: Callable[[], Awaitable[T]]) -> T | None:
            try:
                async with asyncio.timeout(p.deadline_s):
                    result = await read()
            except TimeoutError:
                problems[name] = f"no answer within {p.deadline_s:g} s"
                return None
            except (DriverError, GeoComCodecError) as exc:
                problems[name] = str(exc).splitlines()[0][:80] or type(exc).__name__
                return None
            problems[name] = None
            return result

        async with asyncio.TaskGroup() as tg:
            ap_t = tg.create_task(part("autopilot", self._autopilot))
            base_t = tg.create_task(part("rolling-base", self._base))
            st_t = tg.create_task(part("total-station", self._station))
            hx_t = tg.create_task(part("herkulex", self._herkulex))
            ms_t = tg.create_task(part("microservo", self._micro))
        ap, st = ap_t.result(), st_t.result()
        voltage, params = ap if ap is not None else (None, {})
        fix_quality, position_e, setup = st if st is not None else (None, None, None)
        servos = [*(hx_t.result() or ()), *(ms_t.result() or ())]
        base = base_t.result()
        try:
            free: int | None = shutil.disk_usage(self.recording_dir).free
        except OSError:
            free = None
        return Readings(
            devices={n: problems[n] for n in sorted(problems)},
            battery_voltage_v=voltage,
            min_battery_voltage_v=p.min_battery_v,
            fix_quality=fix_quality,
            station_setup_m=setup,
            position_e=position_e,
            home_e=(self.scenario.home_e[0], self.scenario.home_e[1], self.scenario.home_e[2]),
            home_tolerance_m=p.home_tolerance_m,
            servos=servos,
            base_state=base,
            params=params,
            free_disk_bytes=free,
            min_free_disk_bytes=p.min_free_disk_bytes,
            wall_clock_s=time.time(),
            clock_floor_s=clock_floor(self.recording_dir, self.current_files()),
        )

    async def _autopilot(self) -> tuple[float | None, dict[str, int | float | None]]:
        link = self.devices.autopilot
        if not link.link_ok:
            raise DriverError("autopilot: no MAVLink link")
        battery = link.battery
        params = await link.read_params(
            [r.name for r in PX4_EXPECTED], self.cfg.preflight.deadline_s - 0.5
        )
        return (battery.voltage_v if battery is not None else None), params

    async def _base(self) -> str:
        base = self.devices.base
        t = base.telemetry
        if not base.connected or t is None:
            raise DriverError("rolling base: not connected")
        age = (time.monotonic_ns() - t.t_rx_mono_ns) / 1e9
        if age > FRESH_S:
            raise DriverError(f"rolling base: telemetry {age:.1f} s old")
        return t.state

    async def _station(
        self,
    ) -> tuple[str, tuple[float, float, float], tuple[float, float, float]]:
        station = self.devices.station
        fix = station.latest_fix
        if not station.tracking or fix is None:
            raise DriverError("total station: not tracking")
        age = (time.monotonic_ns() - fix.t_rx_mono_ns) / 1e9
        if age > FRESH_S:
            raise DriverError(f"total station: last fix {age:.1f} s old")
        reply = await station.request(Rpc.TMC_GetStation, retries=station.retries)
        if reply.com_rc or reply.rc:
            raise DriverError(f"total station: TMC_GetStation rc {reply.com_rc or reply.rc}")
        e0, n0, h0, _ = reply.floats(4)
        return fix.quality, fix.position_e, (e0, n0, h0)

    async def _herkulex(self) -> list[ServoReport]:
        bus = self.devices.herkulex
        rest = self.cfg.arm_control.rest_pose_deg
        out: list[ServoReport] = []
        for joint, sid in bus.joints.items():
            info = await herkulex_info(bus, sid)
            out.append(
                ServoReport(
                    joint,
                    sid,
                    tuple(info.errors),
                    info.temperature_raw,
                    info.max_temperature_raw,
                    bus.model(sid).counts_to_rad(info.position_counts),
                    math.radians(rest.get(joint, 0.0)),
                    math.radians(self.cfg.preflight.rest_tolerance_deg),
                )
            )
        return out

    async def _micro(self) -> list[ServoReport]:
        bus = self.devices.micro
        rest = self.cfg.arm_control.rest_pose_deg
        tol = self.cfg.preflight
        out: list[ServoReport] = []
        for joint, addr in bus.joints.items():
            s = await bus.read_state(addr)
            errors = tuple(f.name or hex(f) for f in Status if s.status & f & MICRO_ERRORS)
            hot = 1.0 if s.status & Status.OVERTEMP else 0.0
            if joint == "linear_guide":
                report = ServoReport(
                    joint, addr, errors, hot, 1.0, s.position, 0.0, tol.rest_tolerance_m, "m"
                )
            else:
                rest_rad = math.radians(rest.get(joint, 0.0))
                tol_rad = math.radians(tol.rest_tolerance_deg)
                report = ServoReport(joint, addr, errors, hot, 1.0, s.position, rest_rad, tol_rad)
            out.append(report)
        return out
