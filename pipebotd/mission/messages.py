"""What the mission publishes, and on which topics (the contract with pipebot-log).

| topic | message |
|---|---|
| ``mission/plan`` | :class:`pipebotd.planning.plan.Plan` (once, and again after a re-plan) |
| ``mission/phase`` | :class:`PhaseChange` at every start and end of a phase |
| ``mission/defect`` | :class:`DefectMarked` — a defect "marked on the map" (§II-B) |
| ``mission/fault`` | :class:`Fault` — a failsafe that fired and the safe state it led to |
| ``mission/summary`` | :class:`RunSummary` at the end of the run |
| ``vehicle/state`` | :class:`VehicleSample` — the robot's pose in {E} at 10 Hz |
| ``vehicle/pose`` | ``foxglove.PoseInFrame`` of {B} in {E} (for Foxglove), 5 Hz |
| ``tf`` | ``foxglove.FrameTransforms``: {E}→{P_i} once, {E}→{B}, {B}→{0} at 5 Hz |
| ``site/scene`` | ``foxglove.SceneUpdate``: pipes and supports as cylinders |
| ``mission/scene`` | ``foxglove.SceneUpdate``: the planned path and the robot's track |
| ``base/state`` | :class:`BaseSample` — base pose in {P_i} and references (Fig. 14), 10 Hz |
| ``arm/tcp`` | :class:`TcpSample` — TCP reference vs FK of measured joints in {0} (Fig. 31) |
| ``daemon/loop_lag`` | ``pipebotd.app.LoopLag`` once a second |
"""

from __future__ import annotations

from typing import Literal

from pipebotd.message import Message

Vec3 = tuple[float, float, float]


class PhaseChange(Message):
    index: int
    """0-based phase number (0 … total-1; the paper's run has 13)."""
    total: int
    name: str
    """e.g. "take-off", "go to landing point on array-1", "land", "roll to IP-1", "inspect IP-1"."""
    kind: Literal["takeoff", "fly", "land", "roll", "inspect"]
    state: Literal["started", "done", "failed", "interrupted", "aborted"]
    """failed: by its own fault (an error, a timeout, offboard refused, the arm);
    interrupted: stopped by a failsafe or the operator, it may start again; aborted: the
    run ended during it."""
    array: str | None = None
    inspection_point: str | None = None
    detail: str = ""
    elapsed_s: float = 0.0
    """Time since the mission started."""


class DefectMarked(Message):
    inspection_point: str
    array: str
    pipe: int
    position_e: Vec3
    kind: str
    """What the probe can say: "defect" (a reading above threshold); it cannot classify."""
    size_m: float
    """Extent along the contour over which the reading stayed above threshold (m): the
    defect's size widened by the probe's footprint."""
    reading: float
    """The inspection sensor's reading at the detection (arbitrary units, 0 = sound surface)."""


class Fault(Message):
    kind: str
    """link_lost, pilot_takeover, fix_lost, offboard_rejected, arm_collision, servo_fault,
    low_battery, geofence, phase_timeout, …"""
    phase: int | None
    safe_state: str
    detail: str = ""


class VehicleSample(Message):
    position_e: Vec3
    velocity_e: Vec3
    rpy_rad: Vec3
    mode: Literal["ground", "air", "array"]
    """Whether the robot is on the ground, flying, or resting/rolling on an array."""
    array: str | None = None
    phase: int | None = None
    source: Literal["total_station", "autopilot"] = "autopilot"


class BaseSample(Message):
    array: str
    x_p: float
    y_p: float
    psi_rad: float
    x_ref_p: float
    y_ref_p: float
    v_ref_m_s: float
    gamma_ref_rad: float
    e_p_m: float


class TcpSample(Message):
    t_s: float
    """Time since the start of the tracked trajectory."""
    reference_0: Vec3
    measured_0: Vec3
    error_m: float
    segment: Literal["positioning", "deploy", "contour", "retrieve", "benchmark", "rest"]
    """"rest": the move to the rest pose at bring-up (no inspection)."""
    inspection_point: str | None = None


class PhaseSummary(Message):
    index: int
    name: str
    kind: str
    state: str
    duration_s: float


class RunSummary(Message):
    success: bool
    reason: str
    phases: list[PhaseSummary]
    distance_flown_m: float
    distance_rolled_m: float
    energy_j: float
    defects: list[DefectMarked]
    faults: list[Fault]
    drops: int
    base_commands_unanswered: int = 0
    """Roll DRIVE commands the board did not acknowledge in time (each resent next period)."""
    arm_out: bool = False
    """The run ended with the arm away from rest (a retract that did not succeed)."""
    duration_s: float
