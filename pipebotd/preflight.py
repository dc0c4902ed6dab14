"""Preflight: a table of checks computed from what the devices report (pure, no I/O).

Each :class:`Check` has a name (what ``pipebotctl start --override NAME`` names), pass or
fail, the value seen and the value expected. :func:`evaluate` builds the whole table from
one :class:`Readings`; gathering the readings from the devices is the caller's business
(the bring-up tool and the daemon's operator handler both do it with the drivers' clients).

The PX4 parameters the mission relies on are :data:`PX4_EXPECTED`; docs/deploy.md lists the
same set with the reasons. Names and types are PX4's (v1.14+): integer parameters come back
as ``int`` (PX4's bytewise encoding, see ``drivers.autopilot.param_reader``).
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

ParamValue = int | float


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    value: str
    expected: str
    overridden: bool = False

    @property
    def verdict(self) -> str:
        if self.ok:
            return "pass"
        return "OVERRIDDEN" if self.overridden else "FAIL"


@dataclass(frozen=True)
class ParamRule:
    """What one PX4 parameter must be: a set of values, a bound, or bits that must be set."""

    name: str
    kind: Literal["one_of", "at_most", "above", "bits_set"]
    values: tuple[float, ...]
    why: str

    def accepts(self, v: ParamValue) -> bool:
        if isinstance(v, float) and not math.isfinite(v):
            return False
        if self.kind == "one_of":
            return any(abs(v - x) < 1e-6 for x in self.values)
        if self.kind == "at_most":
            return 0 < v <= self.values[0]
        if self.kind == "above":
            return v > self.values[0]
        mask = int(self.values[0])
        return float(v).is_integer() and int(v) & mask == mask

    def describe(self) -> str:
        if self.kind == "one_of":
            return " or ".join(_fmt(x) for x in self.values)
        if self.kind == "at_most":
            return f"0 < x ≤ {_fmt(self.values[0])}"
        if self.kind == "above":
            return f"> {_fmt(self.values[0])}"
        return f"bits 0x{int(self.values[0]):X} set"


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


PX4_EXPECTED: tuple[ParamRule, ...] = (
    ParamRule("EKF2_EV_CTRL", "bits_set", (0b0011,), "fuse external horiz. + vert. position"),
    ParamRule("EKF2_HGT_REF", "one_of", (3,), "height from the external position (vision)"),
    ParamRule("COM_OF_LOSS_T", "at_most", (1.0,), "offboard loss declared within 1 s"),
    ParamRule("COM_OBL_RC_ACT", "one_of", (0, 4, 5), "offboard lost: position mode, land or hold"),
    ParamRule("NAV_RCL_ACT", "one_of", (2, 3), "RC lost: return or land"),
    ParamRule("NAV_DLL_ACT", "one_of", (2, 3), "data link lost: return or land"),
    ParamRule("COM_DL_LOSS_T", "at_most", (10,), "data link loss declared within 10 s"),
    ParamRule("GF_ACTION", "one_of", (2, 3, 5), "geofence breach: hold, return or land"),
    ParamRule("GF_MAX_HOR_DIST", "above", (0,), "a horizontal geofence is set"),
    ParamRule("GF_MAX_VER_DIST", "above", (0,), "a vertical geofence is set"),
)


@dataclass(frozen=True)
class ServoReport:
    """One arm servo as its bus reports it."""

    joint: str
    servo_id: int
    errors: tuple[str, ...]
    temperature: float
    """In the servo's own unit (HerkuleX: ADC counts; micro-servo boards: flag only)."""
    max_temperature: float
    position: float
    rest: float
    tolerance: float
    """How far from ``rest`` is still at rest (in ``unit``)."""
    unit: Literal["rad", "m"] = "rad"

    def away(self) -> str:
        d = abs(self.position - self.rest)
        return f"{math.degrees(d):.1f}°" if self.unit == "rad" else f"{d * 1000:.1f} mm"

    def allowed(self) -> str:
        t = self.tolerance
        return f"{math.degrees(t):.1f}°" if self.unit == "rad" else f"{t * 1000:.0f} mm"


@dataclass(frozen=True)
class Readings:
    devices: Mapping[str, str | None]
    """Each device → None if it answered, else why not."""
    battery_voltage_v: float | None = None
    min_battery_voltage_v: float = 0.0
    fix_quality: str | None = None
    station_setup_m: tuple[float, float, float] | None = None
    """The instrument's own station coordinates (TMC_GetStation E0, N0, H0)."""
    position_e: tuple[float, float, float] | None = None
    """The robot's measured position in {E} (the station's fix, offset applied)."""
    home_e: tuple[float, float, float] | None = None
    """The scenario's home, where the robot stands before take-off."""
    home_tolerance_m: float = 0.5
    servos: Sequence[ServoReport] = ()
    base_state: str | None = None
    params: Mapping[str, ParamValue | None] = field(default_factory=dict)
    free_disk_bytes: int | None = None
    min_free_disk_bytes: int = 0
    wall_clock_s: float | None = None
    clock_floor_s: float = 0.0
    """The wall clock cannot be before this (the newest recording, the software's date)."""


def param_checks(params: Mapping[str, ParamValue | None]) -> list[Check]:
    out: list[Check] = []
    for rule in PX4_EXPECTED:
        v = params.get(rule.name)
        if v is None:
            out.append(Check(f"px4:{rule.name}", False, "not reported", rule.describe()))
        else:
            out.append(Check(f"px4:{rule.name}", rule.accepts(v), _fmt(v), rule.describe()))
    return out


def evaluate(r: Readings, overrides: Iterable[str] = ()) -> list[Check]:
    """The preflight table; checks named in ``overrides`` that fail are marked overridden."""
    checks: list[Check] = []
    for name, problem in r.devices.items():
        checks.append(Check(f"device:{name}", problem is None, problem or "answering", "answering"))
    if r.battery_voltage_v is None:
        checks.append(Check("battery", False, "unknown", f"≥ {r.min_battery_voltage_v:.1f} V"))
    else:
        checks.append(
            Check(
                "battery",
                r.battery_voltage_v >= r.min_battery_voltage_v,
                f"{r.battery_voltage_v:.2f} V",
                f"≥ {r.min_battery_voltage_v:.1f} V",
            )
        )
    checks.append(Check("station:fix", r.fix_quality == "good", r.fix_quality or "none", "good"))
    if r.station_setup_m is None:
        checks.append(Check("station:setup", False, "unknown", "E0 N0 H0 = 0 0 0"))
    else:
        off = max(abs(x) for x in r.station_setup_m)
        e, n, h = r.station_setup_m
        checks.append(
            Check("station:setup", off < 0.001, f"{e:.3f} {n:.3f} {h:.3f}", "E0 N0 H0 = 0 0 0")
        )
    if r.home_e is not None:
        if r.position_e is None:
            checks.append(Check("station:at-home", False, "no position", "at the scenario's home"))
        else:
            d = math.dist(r.position_e[:2], r.home_e[:2])
            checks.append(
                Check(
                    "station:at-home",
                    d <= r.home_tolerance_m,
                    f"{d:.2f} m from home",
                    f"≤ {r.home_tolerance_m:g} m",
                )
            )
    for s in r.servos:
        at_rest = abs(s.position - s.rest) <= s.tolerance
        checks.append(
            Check(
                f"arm:{s.joint}",
                not s.errors and at_rest and s.temperature < s.max_temperature,
                f"{', '.join(s.errors) or 'no errors'}; {s.away()} from rest; "
                f"temp {_fmt(s.temperature)}/{_fmt(s.max_temperature)}",
                f"no errors, ≤ {s.allowed()} from rest, below limit",
            )
        )
    checks.append(
        Check(
            "base:estop",
            r.base_state is not None and r.base_state != "estop",
            r.base_state or "unknown",
            "not estop",
        )
    )
    checks += param_checks(r.params)
    if r.free_disk_bytes is None:
        checks.append(Check("disk", False, "unknown", f"≥ {r.min_free_disk_bytes >> 20} MiB"))
    else:
        checks.append(
            Check(
                "disk",
                r.free_disk_bytes >= r.min_free_disk_bytes,
                f"{r.free_disk_bytes >> 20} MiB free",
                f"≥ {r.min_free_disk_bytes >> 20} MiB",
            )
        )
    if r.wall_clock_s is None:
        checks.append(Check("clock", False, "unknown", "after the newest recording"))
    else:
        checks.append(
            Check(
                "clock",
                r.wall_clock_s >= r.clock_floor_s,
                _iso(r.wall_clock_s),
                f"≥ {_iso(r.clock_floor_s)}",
            )
        )
    wanted = set(overrides)
    return [
        Check(c.name, c.ok, c.value, c.expected, overridden=not c.ok and c.name in wanted)
        for c in checks
    ]


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%d %H:%M:%SZ")


def blocking(checks: Iterable[Check]) -> list[Check]:
    """The failed checks not overridden: ``start`` refuses while any is left."""
    return [c for c in checks if not c.ok and not c.overridden]


def format_table(checks: Sequence[Check]) -> list[str]:
    w = max([len(c.name) for c in checks] + [5])
    lines = [f"{'check':<{w}}  {'result':<10}  {'value':<28}  expected"]
    for c in checks:
        lines.append(f"{c.name:<{w}}  {c.verdict:<10}  {c.value:<28}  {c.expected}")
    failed = blocking(checks)
    lines.append(
        "preflight: all checks pass"
        if not failed
        else f"preflight: {len(failed)} check(s) fail: {', '.join(c.name for c in failed)}"
    )
    return lines
