"""The robot's configuration: one pydantic model per component, defaults from the paper.

Every model forbids unknown keys, so a typo in a TOML file is an error, not a
silently ignored setting. Ports are pyserial URLs; in a dry-run they are written
``hil:<device>`` and resolved against the ports map that ``pipebot-hil`` writes.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

# Paths and pairs are written as TOML strings and arrays: the only conversions allowed.
FilePath = Annotated[Path, Field(strict=False)]
Pair = Annotated[tuple[float, float], Field(strict=False)]

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Baud = Literal[
    2400,
    4800,
    9600,
    19200,
    38400,
    57600,
    115200,
    200000,
    250000,
    400000,
    500000,
    666666,
    921600,
    1000000,
]


class Section(BaseModel):
    """Strict: no coercion (``autostart = "yes"`` is an error, not true), finite numbers only."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class SerialPort(Section):
    url: str
    """A pyserial URL: /dev/serial/by-id/…, socket://host:port, rfc2217://…, or hil:<device>."""
    baud: Baud = 115200
    request_timeout_s: Positive = 0.05
    retries: Annotated[int, Field(ge=0, le=10)] = 2
    """Retries for idempotent requests only: the least; a request that keeps missing is
    retried until the link is silent by the drivers' rule (≥ 3 misses over ≥ 0.3 s,
    drivers/common/transaction.py)."""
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
    ack_policy: Literal[0, 1, 2] = 1
    """RAM 1 of the servos: 0 STAT only, 1 reads (factory default), 2 always."""


class MicroServoBus(Section):
    port: SerialPort
    ids: dict[str, Annotated[int, Field(ge=0, le=253)]] = {
        "wrist_roll": 1,
        "wrist_pitch": 2,
        "linear_guide": 3,
    }
    probe_id: Annotated[int, Field(ge=1, le=0xEF)] = 4
    """The inspection probe's board on the same chain (protocol v1.1, READ_PROBE)."""


class RollingBase(Section):
    port: SerialPort
    command_period_s: Positive = 0.05
    firmware_timeout_s: Annotated[float, Field(ge=0.05, le=2.0)] = 0.3
    """The board stops the rollers when no command arrives for this long (sent in ENABLE)."""
    telemetry_silence_s: Positive = 0.5
    """No telemetry for this long is reported as an error event."""


class TotalStation(Section):
    port: SerialPort
    poll_hz: Annotated[float, Field(gt=0, le=50)] = 10.0
    use_crc: bool = False
    prism_lever_arm_b_m: Annotated[list[float], Field(min_length=3, max_length=3)] = [
        0.0,
        0.0,
        0.12,
    ]
    """Prism position in the body frame {B} (m), compensated with the attitude."""
    station_e: Annotated[list[float], Field(min_length=3, max_length=3)] | None = None
    """Offset added to the instrument's E/N/H to obtain {E} (the instrument's origin in {E});
    unset: the scenario's ``total_station_e``."""
    edm_mode: Annotated[int, Field(ge=0, le=14)] = 9
    """TMC_SetEdmMode for tracking: 9 EDM_CONT_FAST (7 EDM_CONT_DYNAMIC also tracks)."""
    wait_ms: Annotated[int, Field(ge=0, le=60000)] = 100
    """TMC_GetCoordinate's wait time for the distance."""
    motor_timeout_s: Positive = 10.0
    """Timeout for motorised RPCs (AUT_FineAdjust, BAP_SearchTarget, AUT_LockIn)."""
    reacquire_interval_s: Positive = 1.0
    """At most one re-acquisition of a lost prism (fine-adjust + lock-in) per this interval."""
    max_silent_requests: Annotated[int, Field(ge=1, le=100)] = 3
    """Consecutive unanswered requests, spanning ≥ 0.3 s, before the session starts over."""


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
    px4_geofence: bool = True
    """Before the mission, give PX4 the scenario's workspace as its own geofence (an inclusion
    polygon and GF_MAX_VER_DIST), read it back and compare: PX4 then stops a breach even if
    the daemon stalls. No-fly boxes stay the daemon's (PX4's exclusion zones have no floor)."""
    px4_geofence_margin_m: NonNegative = 1.0
    """PX4's fence lies this far outside the workspace, behind the daemon's own check (0.5 m)."""
    px4_geofence_action: Literal[1, 2, 3, 5] = 5
    """PX4's GF_ACTION on a breach: 1 warn, 2 hold, 3 return, 5 land (as the daemon's own
    reaction: land where it is)."""


class BaseControl(Section):
    """Rolling-base waypoint following (Eq. 4–7), run at ``rate_hz``.

    Kp·e_p^th = 0.6 × 0.3 = 0.18 m/s ≈ v_max, so Eq. 4's two branches meet at the
    threshold; Ki·integral_limit = 0.02 m/s bounds what the integral can add (it only
    overcomes the speed servo's dead band near the goal, it cannot wind up). Kh = 1.2
    saturates the ±30° steering at a 25° heading error.
    """

    kp: Positive = 0.6
    ki: NonNegative = 0.1
    kh: Positive = 1.2
    e_p_threshold_m: Positive = 0.3
    goal_tolerance_m: Positive = 0.02
    lateral_tolerance_m: Positive = 0.05
    """At the goal, a cross-pipe offset up to this is accepted (the linear guide absorbs it)."""
    waypoint_tolerance_m: Positive = 0.1
    """Intermediate waypoints count as reached this close (or once passed)."""
    integral_limit: Positive = 0.2
    """Bound on ∫e_p dt (m·s)."""
    steer_deadzone_m: NonNegative = 0.05
    """Closer than this to the goal the bearing is noise: the steering is centred."""
    fix_timeout_s: Positive = 0.5
    """A total-station fix older than this is a lost fix: stop."""
    yaw_timeout_s: Positive = 0.5
    """Autopilot attitude older than this is a missing stream: stop."""
    end_margin_m: NonNegative = 0.15
    """The base centre never drives closer than this to either end of the array."""
    rate_hz: Positive = 20.0


_Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]

_DEFAULT_JOINT_LIMITS_DEG: dict[str, tuple[float, float]] = {
    "shoulder_pitch": (-90.0, 190.0),
    "shoulder_yaw": (-150.0, 150.0),
    "elbow": (-150.0, 150.0),
    "wrist_roll": (-150.0, 150.0),
    "wrist_pitch": (-120.0, 120.0),
}


class ArmControl(Section):
    """Arm kinematics and control (§III-C, Fig. 16); conventions in control/arm.py.

    Lengths: a 500 mm arm as in Table 4, split 290 mm upper arm + 210 mm forearm. The
    upper arm pitches in the gap's plane, so the elbow can only leave the gap below the
    pipes: with the shoulder 0.148 m above the pipe axes the upper arm must reach past
    their bottoms (0.248 m below the shoulder) far enough for the forearm to run from the
    elbow to the pipe's bottom without cutting through it (along the contour the elbow
    stays 39–42 mm below the bottoms). The forearm must then reach the contour's lateral
    extent from the gap's centre, S/2 + A + (A + standoff)·sin(arc − 90°) ≈ 0.17 m, and
    Table 4's circle (A = 0.2 m across Y0) needs more than 0.2 m: 0.21 m. A 0.2 + 0.3 m
    split puts the elbow beside the pipes and the forearm through them (−80 mm).
    Links are capsules of ``link_radius_m``; tools/bench/arm_accuracy.py reports their
    clearance from the pipes through deploy, contour and retrieve.
    Limits: the DRS-0101 turns 333° (1024 × 0.325°) and the micro-servos about as
    much; the ranges below fit inside that with the zero (arm hanging) near the
    middle. Shoulder pitch needs 190° to hold the arm raised above the array.
    The guide (igus NS-01-17-600) gives ±0.28 m of carriage travel.
    """

    upper_arm_m: Positive = 0.29
    forearm_m: Positive = 0.21
    link_radius_m: NonNegative = 0.015
    """Radius of the upper arm's and forearm's envelope (servo brackets, cabling)."""
    tool_length_m: NonNegative = 0.0
    """Tool beyond the wrist centre (full pose, Eq. 11, only); 0 = TCP at the wrist."""
    shoulder_offset_0_m: _Vec3 = [0.0, 0.0, -0.05]
    """The shoulder centre in {0} when d0 = 0."""
    arm_base_b_m: _Vec3 = [0.25, 0.0, -0.1]
    """Origin of {0} in {B} (the support structure's midpoint, ahead of the front roller).

    With the base 0.174 m under {B} and Ø 48 mm rollers the pipe tops are 0.198 m under
    {B}; {0} 0.1 m under {B} puts the pipe axes (0.1 m below the tops) at z0 ≈ −0.2 in {0}
    and the shoulder 5 cm above the pipe tops.
    """
    guide_travel_m: Positive = 0.56
    """Total travel of d0, centred on zero."""
    joint_limits_deg: dict[str, Pair] = _DEFAULT_JOINT_LIMITS_DEG
    max_speed_deg_s: dict[str, float] = {
        "shoulder_pitch": 360.0,
        "shoulder_yaw": 360.0,
        "elbow": 360.0,
        "wrist_roll": 300.0,
        "wrist_pitch": 300.0,
    }
    guide_max_speed_m_s: Positive = 0.1
    max_accel_deg_s2: dict[str, Positive] = {
        "shoulder_pitch": 1000.0,
        "shoulder_yaw": 2000.0,
        "elbow": 2000.0,
        "wrist_roll": 600.0,
        "wrist_pitch": 600.0,
    }
    """Joint acceleration limits; every trajectory is time-scaled to them (control/trajectory.py).

    DRS-0101 joints, from the torque left over (DRS-0101/0201 manual §2-3: 12 kgf·cm =
    1.18 N·m stall at 7.4 V) with Table 2's masses (50 g per DRS-0101, 25 g per
    micro-servo, ~100 g of the 142 g of aluminium along the links): the stretched arm has
    I ≈ 0.025 kg·m² about the shoulder pitch axis and needs ≈ 0.65 N·m to hold itself
    horizontal, which leaves ≈ 0.5 N·m — what Table 5's 0.1 kg shoulder payload takes at
    L = 0.5 m (0.49 N·m; 0.65 + 0.49 ≈ the stall torque, so the figures agree). 1000°/s²
    (17.5 rad/s²) takes
    0.44 N·m of it, so the bare arm accelerates within what the shoulder is rated to lift
    at the worst pose. The shoulder yaw and the elbow turn only the forearm
    (I ≈ 0.003 kg·m²): 2000°/s² takes ≈ 0.1 N·m, under 10 % of the stall torque, beside
    Table 5's 0.2 kg elbow payload (0.41 N·m). The contour of Eq. 13–15 changes speed in
    one 20 ms sample at its joins, which samples as 760 / 1260 / 490°/s² (pitch / yaw /
    elbow), inside 0.9 × these. Wrist micro-servos (0.2 N·m, 300°/s, §II-D) have no
    published acceleration: 600°/s² reaches the top speed in 0.5 s, the HerkuleX's default
    maximum acceleration time (RAM 9: 45 × 11.2 ms = 0.504 s)."""
    guide_max_accel_m_s2: Positive = 0.2
    """The guide carriage reaches its top speed in 0.5 s, as the wrists do (0.1 N on ~0.5 kg
    of arm)."""
    servo_count_deg: dict[str, Positive] = {
        "shoulder_pitch": 0.325,
        "shoulder_yaw": 0.325,
        "elbow": 0.325,
        "wrist_roll": math.degrees(1e-6),
        "wrist_pitch": math.degrees(1e-6),
    }
    """One position count of each joint's servo: DRS-0101 0.325°; the micro-servo protocol's
    goals are in µrad (docs/protocols/microservo.md §4). The speed and acceleration checks
    allow one count per period (per period²) beyond the limit."""
    guide_count_m: Positive = 1e-6
    """The guide's goals are in µm (docs/protocols/microservo.md §4)."""
    limit_margin: Annotated[float, Field(gt=0, le=1)] = 0.9
    """Trajectories are planned to this share of every speed and acceleration limit."""
    rate_hz: Positive = 50.0
    goal_timing: Literal["midpoint", "end_of_profile"] = "midpoint"
    """How playtime and goal are chosen (control/trajectory.py); midpoint is §III-C's rule."""
    playtime_quantum_s: NonNegative = 0.0112
    """HerkuleX playtime tick."""
    collision_threshold_m: Positive = 0.03
    collision_samples: Annotated[int, Field(ge=1, le=50)] = 2
    """Consecutive samples above the threshold that trip the detector."""
    contour_x0_m: float = 0.15
    """x0 of Eq. 13–15 in {0}: the contour plane, ahead of the shoulder."""
    contour_z0_m: float = -0.198
    """z0 of Eq. 13–15 in {0}: the pipes' axis height (shoulder 0.148 m above it)."""
    contour_s_pipe_m: Positive = 0.1
    contour_amplitude_m: Positive = 0.1
    contour_t_a_s: Positive = 3.0
    contour_t_b_s: Positive = 5.0
    contour_t_c_s: Positive = 8.0
    contour_standoff_m: NonNegative = 0.024
    """The contour runs this far outside the pipe surface: the TCP is the wrist centre, inside
    the forearm's envelope (``link_radius_m``), and the probe senses within 0.03 m of the
    surface (hil/inspection.py); 24 mm leaves 9 mm for the link (base pose and yaw errors
    of a few mm) and 6 mm for the probe."""
    contour_arc_deg: Annotated[float, Field(gt=0, le=180)] = 100.0
    """How much of each pipe's lower half the arcs of Eq. 13/15 sweep from the gap side:
    100° covers the gap side (180°), the bottom (270°) and 10° beyond it. The paper's 180°
    would end on the pipes' far sides at axis height, which a forearm coming from the gap
    (the elbow stays in its plane) can only reach through the pipe."""
    rest_pose_deg: dict[str, float] = {"shoulder_pitch": 90.0, "elbow": 150.0}
    """Folded above the base for flight and rolling; unnamed joints 0."""
    lifted_pose_deg: dict[str, float] = {"shoulder_pitch": 120.0}
    """Straight arm raised above the array while the guide moves."""


class Mission(Section):
    scenario: FilePath = Path("config/scenarios/paper-two-arrays.toml")
    autostart: bool = False
    """Start once the devices are ready (the dry-run); on the robot wait for `pipebotctl start`."""
    planner_mode: Literal["exact", "pphr"] = "exact"
    planner_seed: int | None = None
    connect_timeout_s: Positive = 30.0
    """Every device must be up (autopilot armable, station tracking) within this time."""
    deploy_leg_s: Annotated[float, Field(ge=1.0, le=10.0)] = 2.0
    """Each leg of the arm's deploy / retrieve sequence (lift, position, rotate, unfold).
    At 2 s the servos' lag keeps the TCP within 11 mm of its reference (dry-run, p99 10 mm);
    much faster and it nears the collision detector's threshold (30 mm) with no contact."""
    on_arm_fault: Literal["continue", "abort"] = "continue"
    low_battery_fraction: Annotated[float, Field(ge=0, le=1)] = 0.25
    phase_timeout_s: Positive = 120.0
    cruise_speed_m_s: Positive = 1.0
    disarm_on_array: bool = True
    roll_speed_m_s: Positive = 0.15
    """Expected rolling speed, for the roll phases' timeouts (below v_max = 0.178 m/s)."""
    timeout_margin: Annotated[float, Field(ge=1)] = 3.0
    """A fly or roll phase times out after max(phase_timeout_s, margin × length / speed)."""
    command_timeout_s: Positive = 15.0
    """Arm, disarm, retract the arm, land here: each must finish within this time (a retract
    within ``command_timeout_s + retract_retry_s``)."""
    retract_retry_s: Positive = 10.0
    """A retract keeps trying this long for the servo chains to answer (a chain silent, a
    latched fault); the arm still out after that is "arm out": the robot stays landed and
    disarmed."""
    stop_retract_s: Positive = 20.0
    """SIGTERM with the arm out: how long the retract may take before the daemon exits.
    Below the unit's TimeoutStopSec (30 s) with room for the rest of the shutdown."""
    link_lost_timeout_s: Positive = 10.0
    """Airborne without MAVLink this long: the safety pilot (and PX4's own failsafe) owns it."""
    fix_lost_hold_s: Positive = 30.0
    """Holding in the air without a total-station fix this long: hand over to the pilot."""


class Recorder(Section):
    directory: FilePath = Path("/var/lib/pipebotd/recordings")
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
    socket: FilePath = Path("/run/pipebotd/operator.sock")
    group: str | None = "pipebot"
    mode: Annotated[int, Field(ge=0, le=0o777)] = 0o660

    @field_validator("socket")
    @classmethod
    def _fits_sun_path(cls, v: Path) -> Path:
        # AF_UNIX addresses hold 108 bytes with the terminating NUL (sockaddr_un.sun_path).
        if len(os.fsencode(v)) > 107:
            raise ValueError(f"socket path is {len(os.fsencode(v))} bytes; at most 107 fit")
        return v


class Preflight(Section):
    """What ``pipebotctl preflight`` holds the readings to (``pipebotd.preflight``)."""

    min_battery_v: Positive = 22.8
    """The flight pack at rest before take-off (6S: 3.8 V a cell)."""
    home_tolerance_m: Positive = 0.5
    """The measured position must be this close (horizontally) to the scenario's home."""
    rest_tolerance_deg: Positive = 3.0
    """Each arm joint this close to its rest pose (``arm_control.rest_pose_deg``)."""
    rest_tolerance_m: Positive = 0.01
    """The linear guide this close to its rest (0, the midpoint)."""
    min_free_disk_bytes: Annotated[int, Field(ge=0)] = 1 << 30
    """Free space in the recorder's directory for one mission's recording."""
    deadline_s: Annotated[float, Field(gt=0, le=4.5)] = 3.5
    """All readings are gathered within this (the operator socket answers within 5 s)."""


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
    preflight: Preflight = Preflight()
    watchdog: Watchdog = Watchdog()
