"""The task manager (§II-B, Fig. 19): the mission as a pure state machine.

The mission's phases come from the plan, one per segment: for the paper's two
arrays the 13 phases of §V-A (0 take-off, 1 go to the landing point on array 1,
2 land, 3 roll to inspection point 1, 4 inspect, 5 take-off, 6 go to array 2,
7 land, 8 roll to point 2, 9 inspect, 10 take-off, 11 go home, 12 land).

The machine holds a *program*: the steps still to run. A step is a phase (run by
the runner through the autopilot, base or arm controller) or a command (arm,
disarm, retract the arm, land here). The mission program puts an explicit
``ARM`` before every take-off and an explicit ``DISARM`` after every landing on an
array (no energy in the propellers while rolling or inspecting) and at home.

``step(state, event) -> (state, actions)`` is pure, in the style of h11's
``_state.py``: no clock, no I/O, no asyncio. The runner performs the actions,
arms the one timer it is told to (``SetTimer``; a new one replaces the old) and
feeds back events. Every step-starting action carries the state's ``epoch``;
completions and timeouts carry it back, so anything late or stale is ignored.

Every step has entry checks (armed / on the ground / link / fix, as its phase
needs), a completion event, a timeout and a safe exit. Failsafes end in stated
safe states:

==================  ===========================================================
event               safe state
==================  ===========================================================
link_lost           LINK_LOST: rollers and arm stopped, nothing commanded; back
                    → HOLD/ROLLERS_STOPPED for the operator (a return or abort in
                    progress resumes itself); airborne for ``link_lost_timeout_s``
                    → PILOT
pilot_takeover      PILOT: stop commanding, stop the rollers, retract the arm
fix_lost            HOLD if flying (→ PILOT after ``fix_lost_hold_s``),
                    ROLLERS_STOPPED if on an array; resumes on fix_restored.
                    Inspecting needs no fix (the robot is landed).
offboard_rejected   HOLD for the operator (PILOT when it happens on the way home)
arm_collision,      stop the arm and rollers, retract; then continue (an inspect
servo_fault         is skipped) or return home, per ``Mission.on_arm_fault``;
                    the arm not retracting (the runner retries for
                    ``retract_retry_s``) is "arm out": stay landed, disarm →
                    ABORTED in place (PILOT if flying); nothing arms or takes off
                    with the arm out
low_battery         RETURNING: retract, (arm, take off if landed on an array),
                    fly home, land, disarm → ABORTED
geofence_breach     ABORTING: land here (or stay, if on an array), disarm → ABORTED
phase failed /      the phase's safe exit: take-off → land here; fly/land →
timed out           HOLD; roll → ROLLERS_STOPPED; inspect → as an arm fault
operator abort      ABORTING → ABORTED (landed and disarmed) or PILOT
==================  ===========================================================

The runner's contract (what the async runner does with each action):

- ``StartPhase(phase, epoch)``: cancel whatever phase task runs, run this one
  (resumable: from wherever the vehicle is), answer ``PhaseDone(phase.index,
  epoch)`` or ``PhaseFailed(phase.index, epoch, reason)``. Return-home phases
  (``phase.return_home``) have indices from ``len(phases)`` on; their take-off
  has no waypoint (straight up to the take-off altitude); their fly segment ends
  above home, after a point at the return height over home when that is higher:
  the runner climbs straight up to the first point's height, flies level to it,
  then on (PX4's RTL shape).
- ``Arm/Disarm/RetractArm/LandNow(epoch)``: do it, answer ``CommandDone(command,
  epoch)`` or ``CommandFailed(command, epoch, reason)``.
- ``SetTimer(epoch, timeout_s, …)``: (re)arm the one timer, send
  ``Timeout(epoch)`` when it expires; ``CancelTimer``: disarm it.
- ``Hold``: stop the phase task, PX4 hold. ``StopRollers``: stop the phase task,
  zero speed to the base. ``StopArm``: no new arm goals. ``HandToPilot``: stop
  sending anything to the autopilot. ``MarkDefect``: record it (the map).
  ``Finish``: the mission is over (exit code, summary). ``Rejected``: the reply
  to the operator request just submitted.
- Feed ``VehicleReport(armed, airborne)`` whenever telemetry changes either, and
  the failsafe events as the drivers and detectors raise them.
"""

from __future__ import annotations

from pipebotd.mission.tm.actions import (
    Action,
    Arm,
    CancelTimer,
    CommandAction,
    Disarm,
    Finish,
    HandToPilot,
    Hold,
    LandNow,
    MarkDefect,
    MarkedDefect,
    Outcome,
    Rejected,
    RetractArm,
    SetTimer,
    StartPhase,
    StopArm,
    StopRollers,
)
from pipebotd.mission.tm.events import (
    ArmAtRest,
    ArmCollision,
    ArmOut,
    CommandDone,
    CommandFailed,
    DefectFound,
    Event,
    FixLost,
    FixRestored,
    GeofenceBreach,
    LinkLost,
    LinkRestored,
    LowBattery,
    OffboardRejected,
    OperatorAbort,
    OperatorEvent,
    OperatorPause,
    OperatorResume,
    OperatorReturnHome,
    PhaseDone,
    PhaseFailed,
    PilotTakeover,
    ServoFault,
    Start,
    Timeout,
    VehicleReport,
)
from pipebotd.mission.tm.machine import TRANSITIONS, Handler, step
from pipebotd.mission.tm.phases import (
    Check,
    Command,
    Phase,
    PlanError,
    SafeExit,
    Step,
    TaskConfig,
    build_phases,
    mission_program,
)
from pipebotd.mission.tm.progress import Progress, base_teleop_refusal, describe, progress
from pipebotd.mission.tm.state import (
    ACTIVE_MODES,
    ARM_OUT,
    SUSPENDED_MODES,
    TERMINAL_MODES,
    HoldReason,
    MissionState,
    Mode,
    Result,
    VehicleFacts,
    failed_checks,
    initial_state,
    step_checks,
    step_timeout_s,
    step_waits_for,
)

__all__ = [
    "ACTIVE_MODES",
    "ARM_OUT",
    "SUSPENDED_MODES",
    "TERMINAL_MODES",
    "TRANSITIONS",
    "Action",
    "Arm",
    "ArmAtRest",
    "ArmCollision",
    "ArmOut",
    "CancelTimer",
    "Check",
    "Command",
    "CommandAction",
    "CommandDone",
    "CommandFailed",
    "DefectFound",
    "Disarm",
    "Event",
    "Finish",
    "FixLost",
    "FixRestored",
    "GeofenceBreach",
    "HandToPilot",
    "Handler",
    "Hold",
    "HoldReason",
    "LandNow",
    "LinkLost",
    "LinkRestored",
    "LowBattery",
    "MarkDefect",
    "MarkedDefect",
    "MissionState",
    "Mode",
    "OffboardRejected",
    "OperatorAbort",
    "OperatorEvent",
    "OperatorPause",
    "OperatorResume",
    "OperatorReturnHome",
    "Outcome",
    "Phase",
    "PhaseDone",
    "PhaseFailed",
    "PilotTakeover",
    "PlanError",
    "Progress",
    "Rejected",
    "Result",
    "RetractArm",
    "SafeExit",
    "ServoFault",
    "SetTimer",
    "Start",
    "StartPhase",
    "Step",
    "StopArm",
    "StopRollers",
    "TaskConfig",
    "Timeout",
    "VehicleFacts",
    "VehicleReport",
    "base_teleop_refusal",
    "build_phases",
    "describe",
    "failed_checks",
    "initial_state",
    "mission_program",
    "progress",
    "step",
    "step_checks",
    "step_timeout_s",
    "step_waits_for",
]
