"""What the mission prints on the console: time stamps, progress lines, the summary.

Pure formatting (the caller prints); ``print_mission_summary`` prints the summary
at the end of the run.
"""

from __future__ import annotations

from pipebotd.mission import task_manager as tm

Vec3 = tuple[float, float, float]


def clock(seconds: float) -> str:
    """``m:ss`` of a duration (rounded to the second)."""
    s = max(0, round(seconds))
    return f"{s // 60:d}:{s % 60:02d}"


def stamped(text: str, elapsed_s: float, started: bool) -> str:
    """A console line: the mission's clock, or ``setup`` and the daemon's before it starts."""
    stamp = clock(elapsed_s)
    return f"[{stamp if started else 'setup ' + stamp}] {text}"


def progress_line(p: tm.Progress, position_e: Vec3 | None, elapsed_s: float, eta_s: float) -> str:
    where = (
        f"phase {p.phase_index + 1}/{p.phase_count} {p.title}"
        if p.phase_index is not None and p.phase_index < p.phase_count
        else (p.title or p.mode.value)
    )
    pos = (
        f" at ({position_e[0]:.2f}, {position_e[1]:.2f}, {position_e[2]:.2f})"
        if position_e is not None
        else ""
    )
    return (
        f"[{clock(elapsed_s)}] {p.mode.value} {where}{pos}: waiting for "
        f"{p.waiting_for or '—'}; ETA {clock(eta_s)}"
    )


def print_mission_summary(s: dict[str, object]) -> None:
    ok = "SUCCESS" if s.get("success") else "FAILURE"
    print(f"\n== mission {ok}: {s.get('reason')} ({s.get('duration_s')} s) ==", flush=True)
    phases = s.get("phases")
    if isinstance(phases, list):
        for p in phases:
            print(
                f"  {p['index'] + 1:>2} {p['name']:<40} {p['state']:<11} {p['duration_s']:7.1f} s"
            )
    print(
        f"  flown {s.get('distance_flown_m')} m, rolled {s.get('distance_rolled_m')} m, "
        f"energy {s.get('energy_j')} J, bus drops {s.get('drops')}"
        + (
            f", base commands unanswered {s.get('base_commands_unanswered')}"
            if s.get("base_commands_unanswered")
            else ""
        )
    )
    if s.get("arm_out"):
        print("  ARM OUT: the arm is away from rest; the robot stayed landed and disarmed")
    defects = s.get("defects")
    if isinstance(defects, list):
        for d in defects:
            x, y, z = d["position_e"]
            print(
                f"  defect on {d['array']} pipe {d['pipe']} at ({x:.3f}, {y:.3f}, {z:.3f}) m "
                f"(IP {d['inspection_point']}, reading {d['reading']:.2f})"
            )
    faults = s.get("faults")
    if isinstance(faults, list):
        for f in faults:
            ph = f.get("phase")
            where = f"in phase {ph + 1}" if isinstance(ph, int) else "before any phase"
            print(f"  fault {f['kind']} {where}: {f['detail']} → {f['safe_state']}")
