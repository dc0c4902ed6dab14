"""The failsafe detector: telemetry samples in, the task manager's failsafe events out.

Pure and synchronous (no asyncio, no device): the runner's 10 Hz monitor reads the
devices into a :class:`Snapshot` and submits what :meth:`FailsafeDetector.update`
returns, in order. Each failsafe is raised once on its edge (link lost, pilot
take-over, fix lost, battery low, geofence) and, where it can clear, once more when
it does (link restored, fix restored).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pipebotd.config.scenario import NoFlyZone, Scenario
from pipebotd.mission import task_manager as tm

Vec3 = tuple[float, float, float]

LINK_FRESH_TELEMETRY_S = 2.0
"""After the link returns, how long to wait for armed and landed-state samples sent since
before reporting it back with the facts as they were last known."""
FIX_LOST_AFTER_S = 1.0
"""A good fix older than this (after one was ever seen) is a lost fix."""
GEOFENCE_MARGIN_M = 0.5
"""How far past the workspace's box the robot may be before it is a geofence breach."""


@dataclass(frozen=True)
class Snapshot:
    """What the monitor read from the devices in one period (times on the monotonic clock)."""

    now_ns: int
    connected_once: bool
    """The autopilot has sent a position at least once."""
    link_ok: bool
    armed: bool
    airborne: bool
    armed_sample_ns: int | None
    """When the latest armed sample was received (None: none yet)."""
    landed_sample_ns: int | None
    pilot_in_control: bool
    flight_mode: str
    fix_age_s: float
    fix_quality: str | None
    """The latest total-station fix's quality (None: no fix yet)."""
    battery_fraction: float
    position_e: Vec3 | None
    rolling: bool = False
    """The mission is active and rolling (a steering fault matters only then)."""
    steering_fault: bool = False
    steering_status_error: int = 0


class FailsafeDetector:
    """Edge detection of the failsafes; one instance per run, fed every monitor period."""

    def __init__(
        self,
        *,
        low_battery_fraction: float,
        workspace_min_e: Sequence[float],
        workspace_max_e: Sequence[float],
        no_fly: Sequence[NoFlyZone] = (),
    ) -> None:
        self.low_battery_fraction = low_battery_fraction
        self.ws_min = tuple(workspace_min_e)
        self.ws_max = tuple(workspace_max_e)
        self.no_fly = list(no_fly)
        self.last_report: tuple[bool, bool] | None = None
        self.link_ok = True
        self.restored_ns = 0
        self.pilot = False
        self.fix_ok = True
        self.had_fix = False
        self.battery_low = False
        self.fence = False

    @classmethod
    def for_scenario(cls, scenario: Scenario, low_battery_fraction: float) -> FailsafeDetector:
        return cls(
            low_battery_fraction=low_battery_fraction,
            workspace_min_e=scenario.workspace_min_e,
            workspace_max_e=scenario.workspace_max_e,
            no_fly=scenario.no_fly,
        )

    def update(self, s: Snapshot) -> list[tm.Event]:
        """The events this snapshot raises, in the order the machine must see them."""
        events: list[tm.Event] = []
        if not s.link_ok and self.link_ok and s.connected_once:
            self.link_ok = False
            events.append(tm.LinkLost())
        report = (s.armed, s.airborne)
        if s.link_ok and not self.link_ok:
            # Report the link back only with telemetry sent after it returned: the
            # machine judges the interrupted step from these facts.
            self.restored_ns = self.restored_ns or s.now_ns
            if self._fresh_since(s, self.restored_ns) or (
                s.now_ns - self.restored_ns > LINK_FRESH_TELEMETRY_S * 1e9
            ):
                self.link_ok = True
                self.restored_ns = 0
                self.last_report = report
                events.append(tm.LinkRestored(*report))
        if self.link_ok and s.link_ok and report != self.last_report:
            self.last_report = report
            events.append(tm.VehicleReport(*report))
        if s.pilot_in_control and not self.pilot:
            self.pilot = True
            events.append(tm.PilotTakeover(f"flight mode {s.flight_mode}"))
        elif not s.pilot_in_control:
            self.pilot = False
        age = s.fix_age_s
        good = age <= FIX_LOST_AFTER_S and s.fix_quality == "good"
        self.had_fix = self.had_fix or good
        if self.had_fix and self.fix_ok and not good and age > FIX_LOST_AFTER_S:
            self.fix_ok = False
            q = s.fix_quality if s.fix_quality is not None else "none"
            events.append(tm.FixLost(f"last good fix {age:.1f} s ago (quality {q})"))
        elif good and not self.fix_ok:
            self.fix_ok = True
            events.append(tm.FixRestored())
        frac = s.battery_fraction
        if not self.battery_low and math.isfinite(frac) and frac < self.low_battery_fraction:
            self.battery_low = True
            events.append(tm.LowBattery(frac))
        if s.position_e is not None:
            breach = self._geofence(s.position_e)
            if breach is not None and not self.fence:
                self.fence = True
                events.append(tm.GeofenceBreach(breach))
        if s.steering_fault and s.rolling:
            events.append(
                tm.ServoFault("steering", f"DRS-0402 status 0x{s.steering_status_error:02x}")
            )
        return events

    def _geofence(self, p: Vec3) -> str | None:
        """Where ``p`` breaks the fence (outside the workspace, in a no-fly zone), or None."""
        m = GEOFENCE_MARGIN_M
        outside = any(p[i] < self.ws_min[i] - m or p[i] > self.ws_max[i] + m for i in range(3))
        nfz = next(
            (
                z.name
                for z in self.no_fly
                if all(z.min_e[i] <= p[i] <= z.max_e[i] for i in range(3))
            ),
            None,
        )
        if not (outside or nfz):
            return None
        where = f"inside no-fly zone {nfz}" if nfz else "outside the workspace"
        return f"at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m, {where}"

    @staticmethod
    def _fresh_since(s: Snapshot, t_ns: int) -> bool:
        """Both the armed and the landed-state streams have a sample newer than ``t_ns``."""
        return (
            s.armed_sample_ns is not None
            and s.armed_sample_ns > t_ns
            and s.landed_sample_ns is not None
            and s.landed_sample_ns > t_ns
        )
