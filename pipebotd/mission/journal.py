"""The mission's journal: phase timeline, faults, defects, odometry and the ETA.

Pure and synchronous: the runner tells it every transition of the task manager (with
the time since the mission started) and publishes and prints what it returns — a
:class:`PhaseChange` for ``mission/phase``, a :class:`Fault` for ``mission/fault``,
or a line for the console — in the order returned.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from pipebotd.mission import task_manager as tm
from pipebotd.mission.console import clock
from pipebotd.mission.messages import DefectMarked, Fault, PhaseChange, PhaseSummary, RunSummary
from pipebotd.planning.plan import SegmentKind

Vec3 = tuple[float, float, float]

Entry = PhaseChange | Fault | str
"""One thing the journal has to say: publish the message, print the line."""

OWN_FAILURES = (
    tm.PhaseFailed,
    tm.Timeout,
    tm.OffboardRejected,
    tm.ArmCollision,
    tm.ServoFault,
)
"""Events that end a phase as "failed"; any other stop short of done "interrupted" it."""

FAULT_KINDS: dict[type, str] = {
    tm.LinkLost: "link_lost",
    tm.PilotTakeover: "pilot_takeover",
    tm.FixLost: "fix_lost",
    tm.OffboardRejected: "offboard_rejected",
    tm.ArmCollision: "arm_collision",
    tm.ServoFault: "servo_fault",
    tm.LowBattery: "low_battery",
    tm.GeofenceBreach: "geofence",
    tm.Timeout: "phase_timeout",
    tm.PhaseFailed: "phase_failed",
    tm.CommandFailed: "command_failed",
}


@dataclass
class PhaseTiming:
    index: int
    name: str
    kind: str
    started_s: float
    ended_s: float | None = None
    state: str = "started"


@dataclass
class Odometry:
    flown_m: float = 0.0
    rolled_m: float = 0.0
    last_air_e: Vec3 | None = None

    def air_sample(self, position_e: Vec3, airborne: bool) -> None:
        """Add the flight since the last airborne sample (a landing ends the leg)."""
        if airborne and self.last_air_e is not None:
            self.flown_m += math.dist(self.last_air_e, position_e)
        self.last_air_e = position_e if airborne else None

    def energy_j(self, e_roll_j_per_m: float, e_fly_over_e_roll: float) -> float:
        """Eq. 25 on what was actually flown and rolled (the planner's e_roll and ratio)."""
        e_roll = e_roll_j_per_m
        return self.flown_m * e_roll * e_fly_over_e_roll + self.rolled_m * e_roll


@dataclass(frozen=True)
class PhaseDurations:
    """What the ETA expects of a phase (the cruise and roll speeds, the arm's legs)."""

    cruise_speed_m_s: float
    roll_speed_m_s: float
    deploy_leg_s: float
    contour_t_c_s: float

    def expected_s(self, phase: tm.Phase) -> float:
        seg = phase.segment
        length = seg.length_m or sum(
            math.dist(a, b) for a, b in zip(seg.waypoints_e, seg.waypoints_e[1:], strict=False)
        )
        match phase.kind:
            case SegmentKind.FLY:
                return length / self.cruise_speed_m_s + 2.0
            case SegmentKind.ROLL:
                return length / self.roll_speed_m_s + 1.0
            case SegmentKind.INSPECT:
                return 8 * self.deploy_leg_s + self.contour_t_c_s + 2.0
            case _:  # take-off, land: PX4's climb / descent rates with its own checks
                return length / 0.8 + 1.0


class Journal:
    def __init__(self, phases: Sequence[tm.Phase], durations: PhaseDurations) -> None:
        self.phases = tuple(phases)
        self.durations = durations
        self.timings: list[PhaseTiming] = []
        self.faults: list[Fault] = []
        self.defects: list[DefectMarked] = []
        self.odometry = Odometry()

    # -- transitions

    def transition(
        self, before: tm.MissionState, after: tm.MissionState, event: tm.Event, now: float
    ) -> list[Entry]:
        """What the move from ``before`` to ``after`` on ``event`` at ``now`` s says."""
        out: list[Entry] = []
        b, a = before.current, after.current
        moved = (before.cursor, before.epoch, before.mode) != (
            after.cursor,
            after.epoch,
            after.mode,
        )
        if not moved:
            return out
        # A phase ends when the program moves past it or the mode leaves the active ones.
        if isinstance(b, tm.Phase) and self.timings and self.timings[-1].ended_s is None:
            t = self.timings[-1]
            if t.index == b.index and (
                a is not b or after.mode not in tm.ACTIVE_MODES or after.epoch != before.epoch
            ):
                done = isinstance(event, tm.PhaseDone)
                t.ended_s = now
                if done:
                    t.state = "done"
                elif after.mode in tm.TERMINAL_MODES:
                    t.state = "aborted"
                elif isinstance(event, OWN_FAILURES):
                    t.state = "failed"
                else:  # a failsafe or the operator stopped it; it may start again
                    t.state = "interrupted"
                out.append(self._phase_change(b, t.state, now, "" if done else after.reason))
                if done:
                    took = t.ended_s - t.started_s
                    out.append(f"{self.phase_label(b)}: done in {took:.1f} s")
        if (
            isinstance(a, tm.Phase)
            and after.mode in tm.ACTIVE_MODES
            and (not self.timings or self.timings[-1].ended_s is not None)
        ):
            self.timings.append(PhaseTiming(a.index, a.title, a.kind.value, now))
            out.append(self._phase_change(a, "started", now, ""))
            out.append(
                f"{self.phase_label(a)}: waiting for {a.waits_for} "
                f"(ETA {clock(self.eta_s(after, now))})"
            )
        out.extend(self._fault_for(before, after, event))
        return out

    def phase_label(self, p: tm.Phase) -> str:
        """``phase 3/13 <title>``; the return flight's phases are not in the plan's count."""
        n = len(self.phases)
        return f"phase {p.index + 1}/{n} {p.title}" if p.index < n else p.title

    def _fault_for(
        self, before: tm.MissionState, after: tm.MissionState, event: tm.Event
    ) -> list[Entry]:
        """Record a failsafe or failure (whatever mode it leads to); narrate the rest."""
        kind = FAULT_KINDS.get(type(event))
        if kind is None:
            if after.mode is tm.Mode.COMPLETED:
                return ["mission completed"]
            if after.mode is tm.Mode.PAUSED:
                return ["paused by the operator"]
            if after.mode is not before.mode and after.reason:
                return [f"{after.mode.value}: {after.reason}"]
            return []
        if isinstance(event, tm.PhaseFailed | tm.CommandFailed | tm.Timeout) and (
            after.epoch == before.epoch and after.mode is before.mode
        ):
            return []  # stale: the machine ignored it
        phase = before.current_phase
        detail = getattr(event, "detail", "") or getattr(event, "reason", "") or after.reason
        if isinstance(event, tm.Timeout):
            detail = f"{after.reason or 'timed out'}"
        fault = Fault(
            kind=kind,
            phase=phase.index if phase else None,
            safe_state=after.mode.value,
            detail=str(detail),
        )
        self.faults.append(fault)
        return [fault, f"{kind}: {detail} → {after.mode.value}"]

    def _phase_change(self, phase: tm.Phase, state: str, now: float, detail: str) -> PhaseChange:
        return PhaseChange(
            index=phase.index,
            total=len(self.phases),
            name=phase.title,
            kind=phase.kind.value,
            state=state,
            array=phase.array,
            # The plan tags every segment with its sub-path's goal; only a roll to the
            # point and its inspection are "at" it.
            inspection_point=phase.inspection_point
            if phase.kind in (SegmentKind.ROLL, SegmentKind.INSPECT)
            else None,
            detail=detail,
            elapsed_s=round(now, 3),
        )

    # -- defects

    def mark(self, marked: tm.MarkedDefect) -> tuple[DefectMarked, str]:
        """A defect the machine marked: the message for ``mission/defect`` and the line."""
        f = marked.found
        phase = (
            self.phases[marked.phase]
            if marked.phase is not None and marked.phase < len(self.phases)
            else None
        )
        msg = DefectMarked(
            inspection_point=(phase.inspection_point if phase else None) or "",
            array=f.array or "",
            pipe=f.pipe if f.pipe is not None else -1,
            position_e=f.position_e,
            kind=f.kind,
            size_m=f.size_m or 0.0,
            reading=f.reading or 0.0,
        )
        self.defects.append(msg)
        line = (
            f"defect {marked.number} marked on {msg.array} pipe {msg.pipe} at "
            f"({f.position_e[0]:.2f}, {f.position_e[1]:.2f}, {f.position_e[2]:.2f}) m, "
            f"reading {msg.reading:.2f}"
        )
        return msg, line

    # -- the time left, the summary

    def eta_s(self, s: tm.MissionState, now: float) -> float:
        """Time left: the expected durations of the phases still to run."""
        expected = self.durations.expected_s
        remaining = [p for p in s.program[s.cursor :] if isinstance(p, tm.Phase)]
        total = sum(expected(p) for p in remaining) + 1.0 * sum(
            1 for p in s.program[s.cursor :] if isinstance(p, tm.Command)
        )
        if self.timings and self.timings[-1].ended_s is None:
            total -= min(
                now - self.timings[-1].started_s,
                expected(remaining[0]) if remaining else 0.0,
            )
        return max(total, 0.0)

    def phase_summaries(self, now: float) -> list[PhaseSummary]:
        return [
            PhaseSummary(
                index=t.index,
                name=t.name,
                kind=t.kind,
                state=t.state,
                duration_s=round((t.ended_s or now) - t.started_s, 3),
            )
            for t in self.timings
        ]

    def summary(
        self,
        success: bool,
        reason: str,
        now: float,
        *,
        energy_j: float,
        drops: int,
        base_commands_unanswered: int,
        arm_out: bool,
    ) -> RunSummary:
        """The run's summary; a failure's reason names the first fault not the operator's."""
        first = next((f for f in self.faults if not f.kind.startswith("operator")), None)
        if not success and first is not None:
            # phases numbered as the console shows them (1-based; Fault.phase is the index)
            where = f"in phase {first.phase + 1}" if first.phase is not None else "before any phase"
            reason += f" (after {first.kind} {where}: {first.detail})"
        return RunSummary(
            success=success,
            reason=reason,
            phases=self.phase_summaries(now),
            distance_flown_m=round(self.odometry.flown_m, 3),
            distance_rolled_m=round(self.odometry.rolled_m, 3),
            energy_j=round(energy_j, 1),
            defects=list(self.defects),
            faults=list(self.faults),
            drops=drops,
            base_commands_unanswered=base_commands_unanswered,
            arm_out=arm_out,
            duration_s=round(now, 3),
        )
