"""The operator's status, built from the task manager's state and the latest device states."""

from __future__ import annotations

from pipebotd.mission.task_manager import MissionState, progress
from pipebotd.operator.protocol import OperatorStatus


def mission_status(
    state: MissionState,
    *,
    elapsed_s: float | None = None,
    position_e: tuple[float, float, float] | None = None,
    fix_quality: str = "unknown",
    battery_fraction: float | None = None,
    battery_voltage_v: float | None = None,
    alarms: list[str] | None = None,
) -> OperatorStatus:
    p = progress(state)
    return OperatorStatus(
        mode=p.mode.value,
        phase_index=p.phase_index,
        phase_count=p.phase_count,
        phase_title=p.title,
        waiting_for=p.waiting_for,
        reason=p.reason,
        elapsed_s=elapsed_s,
        position_e=position_e,
        fix_quality=fix_quality,
        battery_fraction=battery_fraction,
        battery_voltage_v=battery_voltage_v,
        armed=state.facts.armed,
        airborne=state.facts.airborne,
        arm_out=state.facts.arm_out,
        faults=list(state.faults),
        alarms=list(alarms or []),
    )
