"""Trajectory-accuracy benchmark of the arm (Table 4) and contour tracking (Eq. 13–15).

Runs the real pipeline — Cartesian references at 50 Hz → IK (Eq. 9) → servo goals with
playtime (control/trajectory.py) — against the PURE SERVO MODEL of
pipebotd/control/servo_model.py (trapezoidal profile + first-order lag, DRS-0101
figures), not against the HerkuleX / micro-servo emulators: the emulator-in-loop version
comes once those drivers land. The comparison baseline, measured in the same run, sends
the goals without §III-C's midpoint rule (each goal at the end of its profile).

Table 4: L = 500 mm arm, circle of amplitude (radius) A = 200 mm and period T = 6 s;
AT is the largest TCP deviation from the reference over a full turn after one turn of
settling, ρ_AT = AT / L. Two readings are printed: time-synchronous (|r_ref(t) − r(t)|)
and geometric (distance of r(t) to the circle, which ignores a pure lag along the path).

    python tools/bench/arm_accuracy.py [--radius 0.2] [--period 6] [--centre 0.25 0 -0.2]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from pipebotd.config.models import ArmControl
from pipebotd.control.arm import ArmGeometry, ArmKinematics
from pipebotd.control.clearance import SEGMENTS, inspection_clearances
from pipebotd.control.contour import CircleTrajectory, PipeContour
from pipebotd.control.servo_model import ArmServos
from pipebotd.control.sim import run_tracking
from pipebotd.control.trajectory import (
    CartesianPath,
    GoalTiming,
    TrajectoryGenerator,
    playtime_for,
)
from pipebotd.hil.inspection import CONTACT_TOLERANCE_M

PAPER_AT_MM = 24.0
PAPER_RHO_AT = 0.048
SUBSTEPS = 20  # servo model at 1 kHz under the 50 Hz loop


@dataclass
class Result:
    max_time_mm: float
    rms_time_mm: float
    max_path_mm: float
    joint_acc_rms: float
    joint_acc_peak: float
    tcp_acc_rms: float


def track(
    kin: ArmKinematics,
    path: CartesianPath,
    d0: float,
    timing: GoalTiming,
    blend: bool,
    window: tuple[float, float],
    circle: CircleTrajectory | None = None,
    time_constant_s: float | None = None,
) -> Result:
    q0 = kin.ik_joints(path.position(0.0), d0)
    gen = TrajectoryGenerator.cartesian(kin, path, d0, seed=q0, timing=timing)
    servos = ArmServos.herkulex_arm(q0.as_dict())
    for s in servos.servos.values():
        s.params = replace(s.params, blend=blend)
        if time_constant_s is not None:
            s.params = replace(s.params, time_constant_s=time_constant_s)
    run = run_tracking(kin, gen, servos, substeps=SUBSTEPS, record_fine=True)
    t = np.asarray(run.fine_t_s)
    names = ("linear_guide", "shoulder_pitch", "shoulder_yaw", "elbow")
    q = np.array([[d[n] for n in names] for d in run.fine_joints])
    tcp = np.array([kin.fk(*row) for row in q])
    ref = np.array([path.position(float(x)) for x in t])
    sel = (t >= window[0]) & (t <= window[1])
    err = np.linalg.norm(tcp - ref, axis=1)[sel]
    if circle is not None:
        c = np.asarray(circle.centre_0)
        u, v = np.asarray(circle.u), np.asarray(circle.v)
        n = np.cross(u, v)
        rel = tcp[sel] - c
        out_of_plane = rel @ n
        in_plane = np.hypot(rel @ u, rel @ v) - circle.radius_m
        path_err = np.hypot(out_of_plane, in_plane)
    else:
        path_err = err
    dt = t[1] - t[0]
    acc = np.diff(q[:, 1:], 2, axis=0) / dt**2
    acc = acc[sel[1:-1]]
    tcp_acc = np.linalg.norm(np.diff(tcp, 2, axis=0) / dt**2, axis=1)[sel[1:-1]]
    return Result(
        max_time_mm=1000 * float(err.max()),
        rms_time_mm=1000 * float(np.sqrt(np.mean(err**2))),
        max_path_mm=1000 * float(path_err.max()),
        joint_acc_rms=float(np.sqrt(np.mean(acc**2))),
        joint_acc_peak=float(np.abs(acc).max()),
        tcp_acc_rms=float(np.sqrt(np.mean(tcp_acc**2))),
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=0.2, help="circle amplitude A (m)")
    ap.add_argument("--period", type=float, default=6.0, help="circle period T (s)")
    ap.add_argument(
        "--centre",
        type=float,
        nargs=3,
        default=[0.25, 0.0, -0.2],
        help="circle centre in {0} (m); the circle lies in the Y0Z0 plane",
    )
    args = ap.parse_args()

    cfg = ArmControl()
    kin = ArmKinematics(ArmGeometry.from_config(cfg))
    length = kin.geometry.length_m
    centre = (float(args.centre[0]), float(args.centre[1]), float(args.centre[2]))
    circle = CircleTrajectory(
        centre_0=centre, radius_m=args.radius, period_s=args.period, turns=2.0
    )
    d0 = 0.15
    contour = PipeContour.from_config(cfg, gap_y0=float(kin.shoulder_0(d0)[1]))

    print("arm_accuracy — against the SERVO MODEL (pipebotd/control/servo_model.py),")
    print("               not the servo emulators (emulator-in-loop once the drivers land)")
    print(
        f"arm L = {1000 * length:.0f} mm (upper arm {1000 * cfg.upper_arm_m:.0f} + forearm "
        f"{1000 * cfg.forearm_m:.0f}); loop {cfg.rate_hz:.0f} Hz; servo model at "
        f"{cfg.rate_hz * SUBSTEPS:.0f} Hz"
    )
    for timing in GoalTiming:
        print(
            f"  {timing.value:>15}: playtime {1000 * playtime_for(timing, 0.02):.1f} ms, "
            f"goal = reference at t + playtime"
        )
    print()

    t0 = time.perf_counter()
    rows: dict[tuple[str, bool, GoalTiming], Result] = {}
    window_circle = (args.period, 2 * args.period)
    window_contour = (0.0, contour.duration_s)
    for blend in (True, False):
        for timing in GoalTiming:
            rows[("circle", blend, timing)] = track(
                kin, circle, 0.0, timing, blend, window_circle, circle=circle
            )
            rows[("contour", blend, timing)] = track(
                kin, contour, d0, timing, blend, window_contour
            )
    sweep = {
        tau: track(
            kin,
            circle,
            0.0,
            GoalTiming.MIDPOINT,
            True,
            window_circle,
            circle=circle,
            time_constant_s=tau,
        )
        for tau in (0.03, 0.06, 0.09, 0.12)
    }
    wall = time.perf_counter() - t0

    print(
        f"Table 4 — circle A = {1000 * args.radius:.0f} mm, T = {args.period:g} s, "
        "second turn (AT = max deviation)"
    )
    hdr = (
        f"{'servo model':>22} {'goal timing':>15} {'AT time':>8} {'ρ_AT':>6} "
        f"{'AT path':>8} {'ρ_AT':>6} {'rms':>6} {'q̈ rms':>7} {'q̈ peak':>7} {'ẍ rms':>7}"
    )
    print(hdr)
    print(f"{'paper (Table 4)':>22} {'—':>15} {PAPER_AT_MM:8.1f} {PAPER_RHO_AT:6.3f}")
    for blend in (True, False):
        label = "blend (default)" if blend else "restart at rest"
        for timing in GoalTiming:
            r = rows[("circle", blend, timing)]
            print(
                f"{label:>22} {timing.value:>15} {r.max_time_mm:8.1f} "
                f"{r.max_time_mm / 1000 / length:6.3f} {r.max_path_mm:8.1f} "
                f"{r.max_path_mm / 1000 / length:6.3f} {r.rms_time_mm:6.1f} "
                f"{r.joint_acc_rms:7.1f} {r.joint_acc_peak:7.0f} {r.tcp_acc_rms:7.2f}"
            )
    print("  (mm; q̈ joint acceleration rad/s², ẍ TCP acceleration m/s²)")
    print()
    print(
        f"Contour (Eq. 13–15): S {contour.s_pipe_m} m, A {contour.amplitude_m} m, standoff "
        f"{1000 * contour.standoff_m:.0f} mm, arcs {contour.arc_deg:g}°, "
        f"T_A/T_B/T_C {contour.t_a_s:g}/{contour.t_b_s:g}/{contour.t_c_s:g} s, d0 {d0} m"
    )
    print(
        f"{'servo model':>22} {'goal timing':>15} {'max':>8} {'rms':>6} {'q̈ rms':>7} "
        f"{'q̈ peak':>7} {'ẍ rms':>7}"
    )
    for blend in (True, False):
        label = "blend (default)" if blend else "restart at rest"
        for timing in GoalTiming:
            r = rows[("contour", blend, timing)]
            print(
                f"{label:>22} {timing.value:>15} {r.max_time_mm:8.1f} {r.rms_time_mm:6.1f} "
                f"{r.joint_acc_rms:7.1f} {r.joint_acc_peak:7.0f} {r.tcp_acc_rms:7.2f}"
            )
    print()
    mid = rows[("circle", True, GoalTiming.MIDPOINT)]
    end = rows[("circle", True, GoalTiming.END_OF_PROFILE)]
    cmid = rows[("contour", True, GoalTiming.MIDPOINT)]
    cend = rows[("contour", True, GoalTiming.END_OF_PROFILE)]
    print("What the midpoint rule is worth (default servo model; baseline / midpoint):")
    print(
        f"  circle  AT          {end.max_time_mm / mid.max_time_mm:5.2f}×   "
        f"joint accel rms {end.joint_acc_rms / mid.joint_acc_rms:5.1f}×   "
        f"TCP accel rms {end.tcp_acc_rms / mid.tcp_acc_rms:5.1f}×"
    )
    print(
        f"  contour max error   {cend.max_time_mm / cmid.max_time_mm:5.2f}×   "
        f"joint accel rms {cend.joint_acc_rms / cmid.joint_acc_rms:5.1f}×   "
        f"TCP accel rms {cend.tcp_acc_rms / cmid.tcp_acc_rms:5.1f}×"
    )
    print(
        f"  model AT vs paper: {mid.max_time_mm:.1f} mm vs {PAPER_AT_MM:.0f} mm "
        f"(ratio {mid.max_time_mm / PAPER_AT_MM:.2f}); the model has no backlash, link "
        "compliance or gravity load"
    )
    print(
        "  AT vs the servo lag τ (midpoint rule): "
        + ", ".join(f"τ {1000 * tau:.0f} ms → {r.max_time_mm:.1f} mm" for tau, r in sweep.items())
    )
    print()
    print(
        f"Link–pipe clearance (capsules r = {1000 * cfg.link_radius_m:.0f} mm about shoulder→elbow "
        "and elbow→wrist; Ø 0.2 m pipes, gap 0.1 m; deploy from rest at d0 0 to the gap at "
        f"d0 {d0} m)"
    )
    legacy = ArmControl(
        upper_arm_m=0.2,
        forearm_m=0.3,
        contour_z0_m=-0.2,
        contour_standoff_m=0.0,
        contour_arc_deg=180.0,
    )
    for label, c in (("before (0.2 + 0.3 m, full Eq. 13–15)", legacy), ("config", cfg)):
        res = inspection_clearances(c, d0=d0)
        print(
            f"  {label:>36}: "
            + ", ".join(
                f"{seg} {1000 * res[seg].clearance_m:+.1f} mm ({res[seg].link}, "
                f"t {res[seg].t_s:.2f} s)"
                for seg in SEGMENTS
            )
        )
    gy = float(kin.shoulder_0(d0)[1])
    centre = contour.s_pipe_m / 2 + contour.amplitude_m
    on_arcs = [
        min(abs(math.hypot(p[1] - gy - side * centre, p[2] - contour.z0)) for side in (1, -1))
        - contour.amplitude_m
        for t_s, p in contour.samples(0.02)
        if t_s <= contour.t_a_s or t_s >= contour.t_b_s
    ]
    arc = math.radians(contour.arc_deg)
    t_bottom_a = contour.t_a_s * (arc - math.pi / 2) / arc
    t_bottom_c = contour.t_b_s + (contour.t_c_s - contour.t_b_s) * (math.pi / 2) / arc
    print(
        f"  TCP from the surface on the arcs: {1000 * min(on_arcs):.1f}–{1000 * max(on_arcs):.1f}"
        f" mm (probe senses within {CONTACT_TOLERANCE_M * 1000:.0f} mm); each arc sweeps"
        f" {contour.arc_deg:g}° from the gap "
        f"side (180°) past the bottom (270° at t {t_bottom_a:.2f} s and {t_bottom_c:.2f} s)"
    )
    print(f"wall time {wall:.1f} s")
    if not math.isfinite(mid.max_time_mm):
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
