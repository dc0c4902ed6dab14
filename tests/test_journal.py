"""The journal (pure): the console's lines, the faults and the summary, numbered alike."""

from __future__ import annotations

from mission_plans import inspection_plan

from pipebotd.mission import task_manager as tm
from pipebotd.mission.journal import Journal, PhaseDurations
from pipebotd.mission.messages import Fault
from pipebotd.planning.plan import SegmentKind

CONFIG = tm.TaskConfig()
DURATIONS = PhaseDurations(1.0, 0.15, 2.0, 4.0)


def test_a_fault_is_numbered_as_the_console_numbers_its_phase() -> None:
    """The yard dry-run said "fault phase_failed in phase 2" of the console's "phase 3/25
    land on rack-A": the recording keeps the index, every line for people the number."""
    phases = tm.build_phases(inspection_plan(1), CONFIG)
    journal = Journal(phases, DURATIONS)
    state = tm.initial_state(phases, CONFIG)
    lines: list[str] = []
    entries: list[object] = []

    def feed(event: tm.Event) -> tuple[tm.Action, ...]:
        nonlocal state
        before = state
        state, out = tm.step(state, event)
        got = journal.transition(before, state, event, 1.0)
        entries.extend(got)
        lines.extend(e for e in got if isinstance(e, str))
        return out

    todo = list(feed(tm.Start()))
    while todo:  # a runner that succeeds at everything, up to the landing on array-1
        a = todo.pop(0)
        if isinstance(a, tm.StartPhase) and a.phase.kind is SegmentKind.LAND:
            land = a
            break
        if isinstance(a, tm.StartPhase):
            if a.phase.kind is SegmentKind.TAKEOFF:
                todo += feed(tm.VehicleReport(armed=True, airborne=True))
            todo += feed(tm.PhaseDone(a.phase.index, a.epoch))
        elif isinstance(a, tm.Arm):
            todo += feed(tm.CommandDone(a.command, a.epoch))
    assert land.phase.index == 2
    feed(tm.PhaseFailed(2, land.epoch, "land: TIMEOUT"))
    (fault,) = [e for e in entries if isinstance(e, Fault)]
    assert fault.phase == 2  # the index, in the recording
    assert any(line.startswith("phase 3/") for line in lines)  # the console's "phase 3/…"
    summary = journal.summary(
        False, "operator abort", 3.0, energy_j=0.0, drops=0, base_commands_unanswered=0,
        arm_out=False,
    )  # fmt: skip
    assert "(after phase_failed in phase 3: land: TIMEOUT)" in summary.reason
