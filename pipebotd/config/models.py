"""The robot's configuration: one pydantic model per component, defaults from the paper.

Every model forbids unknown keys, so a typo in a TOML file is an error, not a
silently ignored setting. Ports are pyserial URLs; in a dry-run they are written
``hil:<device>`` and resolved against the ports map that ``pipebot-hil`` writes.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Baud = Literal[2400, 4800, 9600, 19200, 38400, 57600, 115200, 200000, 250000, 400000, 500000,
               666666, 921600, 1000000]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SerialPort(Section):
    url: str
    """A pyserial URL: /dev/serial/by-id/…, socket://host:port, rfc2217://…, or hil:<device>."""
    baud: Baud = 115200
    request_timeout_s: Positive = 0.05
    retries: Annotated[int, Field(ge=0, le=10)] = 2
    """Retries for idempotent requests only."""
    reconnect_interval_s: Positive = 0.5


class RobotGeometry(Section):
    """The rolling base and body (§II-C, Fig. 7)."""

    roller_diameter_m: Positive = 0.048
    roller_length_m: Positive = 0.605
    roller_separation_m: Positive = 0.22
    """ℓ in Eq. 1: distance between the forward and the steering roller."""
    steering_pivot_m: Positive = 0.11
    base_height_m: Positive = 0.174
    """Height of the rolling base below the multirotor base."""
    steering_max_deg: Annotated[float, Field(gt=0, le=45)] = 30.0
    forward_servo_max_rpm: Positive = 71.0
    frame_size_m: Positive = 1.16
    mass_kg: Positive = 4.2
    """Hexarotor 2.4 kg + rolling base 1.3 kg + arm ~0.5 kg."""

    @property
    def v_max_m_s(self) -> float:
        return self.forward_servo_max_rpm / 60.0 * math.pi * self.roller_diameter_m


class HerkulexBus(Section):
    port: SerialPort
    ids: dict[str, Annotated[int, Field(ge=0, le=253)]] = {
        "shoulder_pitch": 1,
        "shoulder_yaw": 2,
        "elbow": 3,
    }


class MicroServoBus(Section):
    port: SerialPort
    ids: dict[str, Annotated[int, Field(ge=0, le=253)]] = {
        "wrist_roll": 1,
        "wrist_pitch": 2,
        "linear_guide": 3,
    }


class RollingBase(Section):
    port: SerialPort
    command_period_s: Positive = 0.05
    firmware_timeout_s: Positive = 0.3
    """The board stops the rollers when no command arrives for this long."""


class TotalStation(Section):
    port: SerialPort
    poll_hz: Annotated[float, Field(gt=0, le=50)] = 10.0
    use_crc: bool = False
    prism_lever_arm_b_m: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.0, 0.0, 0.12]
    """Prism position in the body frame {B} (m), compensated with the attitude."""
    station_e: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.0, 0.0, 0.0]
    """Offset added to the instrument's E/N/H to obtain {E} (the instrument's origin in {E})."""


class Autopilot(Section):
    url: str = "serial:///dev/ttyAMA0:921600"
    connect_timeout_s: Positive = 10.0
    setpoint_rate_hz: Annotated[float, Field(ge=20, le=100)] = 20.0
    setpoint_watchdog_s: Positive = 0.5
    """No fresh setpoint from the controller for this long while in offboard → hold."""
    takeoff_altitude_m: Positive = 2.0
    command_timeout_s: Positive = 5.0
    forward_fixes_as_mocap: bool = True
    landed_state_rate_hz: Annotated[float, Field(gt=0, le=50)] = 5.0
    """EXTENDED_SYS_STATE rate asked for after Action is created (Action sets it to 1 Hz)."""
    record_mavlink: bool = True
    """Record every incoming MAVLink message through mavsdk's mavlink_direct plugin."""


class BaseControl(Section):
    """Rolling-base waypoint following (Eq. 4–7)."""

    kp: Positive = 0.6
    ki: NonNegative = 0.1
    kh: Positive = 1.2
    e_p_threshold_m: Positive = 0.3
    goal_tolerance_m: Positive = 0.02
    integral_limit: Positive = 0.2
    rate_hz: Positive = 20.0


class ArmControl(Section):
    """Arm kinematics and control (§III-C). Lengths chosen for a 500 mm arm (Table 4)."""

    upper_arm_m: Positive = 0.25
    forearm_m: Positive = 0.25
    shoulder_offset_0_m: Annotated[list[float], Field(min_length=3, max_length=3)] = [0.0, 0.0, -0.05]
    guide_travel_m: Positive = 0.6
    rate_hz: Positive = 50.0
    collision_threshold_m: Positive = 0.03
    contour_amplitude_m: Positive = 0.1
    contour_t_a_s: Positive = 3.0
    contour_t_b_s: Positive = 5.0
    contour_t_c_s: Positive = 8.0


class Mission(Section):
    scenario: Path = Path("config/scenarios/paper-two-arrays.toml")
    on_arm_fault: Literal["continue", "abort"] = "continue"
    low_battery_fraction: Annotated[float, Field(ge=0, le=1)] = 0.25
    phase_timeout_s: Positive = 120.0
    cruise_speed_m_s: Positive = 1.0
    disarm_on_array: bool = True


class Recorder(Section):
    directory: Path = Path("/var/lib/pipebotd/recordings")
    chunk_size_bytes: Annotated[int, Field(ge=4096)] = 1 << 20
    flush_interval_s: Annotated[float, Field(gt=0, le=1.0)] = 0.5
    """A chunk is closed at least this often, so a SIGKILL loses at most about a second."""
    rotate_bytes: Annotated[int, Field(ge=1 << 20)] = 2 << 30
    min_free_bytes: Annotated[int, Field(ge=0)] = 200 << 20
    queue_size: Annotated[int, Field(ge=1000)] = 200_000


class Logging(Section):
    level: Literal["debug", "info", "warning", "error"] = "info"
    format: Literal["auto", "json", "console"] = "auto"


class Operator(Section):
    socket: Path = Path("/run/pipebotd/operator.sock")
    group: str | None = "pipebot"
    mode: int = 0o660


class Watchdog(Section):
    enabled: bool = True
    loop_lag_warn_s: Positive = 0.05


class PipebotConfig(Section):
    robot: RobotGeometry = RobotGeometry()
    herkulex: HerkulexBus
    microservo: MicroServoBus
    rolling_base: RollingBase
    total_station: TotalStation
    autopilot: Autopilot = Autopilot()
    base_control: BaseControl = BaseControl()
    arm_control: ArmControl = ArmControl()
    mission: Mission = Mission()
    recorder: Recorder = Recorder()
    logging: Logging = Logging()
    operator: Operator = Operator()
    watchdog: Watchdog = Watchdog()
