"""The samples and records the autopilot link publishes (dataclasses, one per topic).

Their public home stays :mod:`drivers.autopilot.client`, which re-exports them: ``__module__``
is set to it below, so a recording's schema names (``module.qualname``) are the ones they
were before these types had a module of their own, and pickling finds them there too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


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


for _cls in (
    PositionVelocityNed,
    Attitude,
    LandedState,
    Armed,
    FlightMode,
    Battery,
    Health,
    StatusText,
    LinkState,
    CommandRecord,
    SetpointRecord,
    ExternalPositionRecord,
    MavlinkRecord,
):
    _cls.__module__ = "drivers.autopilot.client"
