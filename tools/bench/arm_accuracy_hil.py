"""Table 4 trajectory accuracy and contour tracking against the SERVO EMULATORS over ptys.

The emulator-in-loop companion of tools/bench/arm_accuracy.py (which runs the pure servo
model). Here every goal crosses a real pty: the HerkuleX chain (shoulder pitch, shoulder
yaw, elbow) and the micro-servo chain (wrist roll, wrist pitch, linear guide) are the
emulators of drivers/herkulex/emulator.py and drivers/microservo/emulator.py, built as
pipebotd/hil/devices.py builds them, their joints in one World stepped by a physics task;
the host side is pipebotd.mission.arm_ops.ArmIo over the real bus clients and
pipebotd.control.arm_motion.ArmMotion at 50 Hz, the loop of MissionRunner._run_motion.
The arm is in free air (no link–pipe contact participant): Table 4's test is a bench test.

Table 4: L = 500 mm, circle of amplitude (radius) A = 200 mm, period T = 6 s; AT is the
largest TCP deviation from the reference over the second turn, ρ_AT = AT / L. The
measured TCP is FK of the joints read back over the buses each period (the collision
detector's ε_TCP); FK of the world's true joints at the same instant is printed beside
it, and the geometric error (distance from the circle, blind to a lag along the path).
Each case runs twice: goals by §III-C's midpoint rule, and at the end of their profile.

    python tools/bench/arm_accuracy_hil.py [--radius 0.2] [--period 6] [--centre 0.25 0 -0.2]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from drivers.herkulex.client import HerkulexBus as HerkulexClient
from drivers.herkulex.emulator import HerkulexEmulator, ServoSim
from drivers.microservo.client import MicroServoBus as MicroServoClient
from drivers.microservo.emulator import MicroServoEmulator, MicroServoSim
from pipebotd.config import load_scenario
from pipebotd.config.models import ArmControl, HerkulexBus, MicroServoBus
from pipebotd.control.arm import ArmGeometry, ArmJoints, ArmKinematics
from pipebotd.control.arm_motion import ArmMotion, MotionState
from pipebotd.control.collision import CollisionDetector
from pipebotd.control.contour import CircleTrajectory, PipeContour
from pipebotd.control.trajectory import (
    CartesianPath,
    GoalTiming,
    TrajectoryGenerator,
    max_speeds_from_config,
)
from pipebotd.hil.pty import PtyPort
from pipebotd.hil.world import World
from pipebotd.mission.arm_ops import ArmIo

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "config" / "scenarios" / "paper-two-arrays.toml"
PAPER_AT_MM = 24.0
PAPER_RHO_AT = 0.048
PHYSICS_HZ = 500.0


@dataclass
class Run:
    t_s: np.ndarray
    """Trajectory time of each 50 Hz period."""
    ref: np.ndarray
    measured: np.ndarray
    """FK of the joints read over the buses."""
    truth: np.ndarray
    """FK of the world's joints at the same instant."""
    late_periods: int
    max_epsilon_mm: float
    tripped: str | None


async def physics(world: World) -> None:
    loop = asyncio.get_running_loop()
    last = loop.time()
    while True:
        await asyncio.sleep(1.0 / PHYSICS_HZ)
        now = loop.time()
        world.step(min(now - last, 0.02))
        last = now


async def run_case(
    cfg: ArmControl, kin: ArmKinematics, path: CartesianPath, d0: float, timing: GoalTiming
) -> Run:
    world = World(load_scenario(SCENARIO))
    q0 = kin.ik_joints(path.position(0.0), d0)
    for name, value in q0.as_dict().items():
        world.joint(name).position = value  # the servos power up on the path's start
    rng = random.Random(7)
    hx_ids: dict[str, int] = HerkulexBus.model_fields["ids"].default
    ms_ids: dict[str, int] = MicroServoBus.model_fields["ids"].default
    herkulex = HerkulexEmulator(
        [ServoSim(sid, name) for name, sid in hx_ids.items()], world, random.Random(rng.random())
    )
    micro = MicroServoEmulator(
        [
            MicroServoSim.linear_guide(sid, name)
            if name == "linear_guide"
            else MicroServoSim(sid, name)
            for name, sid in ms_ids.items()
        ],
        world,
        random.Random(rng.random()),
    )
    world.add(herkulex)
    world.add(micro)
    tmp = Path(tempfile.mkdtemp(prefix="arm-accuracy-hil-"))
    hx_port = PtyPort("herkulex", herkulex, tmp, 115200)
    ms_port = PtyPort("microservo", micro, tmp, 115200)
    hx_port.open()
    ms_port.open()
    hx = HerkulexClient(hx_port.path, 115200, joints=hx_ids, request_timeout_s=0.05)
    ms = MicroServoClient(ms_port.path, 115200, joints=ms_ids, request_timeout_s=0.05)
    arm = ArmIo(hx, ms)
    gen = TrajectoryGenerator.cartesian(
        kin,
        path,
        d0,
        seed=q0,
        period_s=1.0 / cfg.rate_hz,
        timing=timing,
        playtime_quantum_s=cfg.playtime_quantum_s,
        max_speeds=max_speeds_from_config(cfg),
    )
    # The configured detector would stop a badly tracking run; a blind one lets the whole
    # trajectory be measured, and the configured threshold is compared after.
    motion = ArmMotion(gen, CollisionDetector(kin, threshold_m=1.0, samples_to_trip=10**6))
    period = 1.0 / cfg.rate_hz
    ts: list[float] = []
    refs: list[np.ndarray] = []
    meas: list[np.ndarray] = []
    truth: list[np.ndarray] = []
    late = 0
    loop = asyncio.get_running_loop()
    tasks = [
        asyncio.create_task(herkulex.run()),
        asyncio.create_task(micro.run()),
        asyncio.create_task(hx.run()),
        asyncio.create_task(ms.run()),
        asyncio.create_task(physics(world)),
    ]
    try:
        await hx.wait_connected(3.0)
        await ms.wait_connected(3.0)
        await arm.torque_on()
        next_t = loop.time()
        k = 0
        while True:  # MissionRunner._run_motion's loop
            reading = await arm.read()
            now_truth = ArmJoints.from_mapping({n: j.position for n, j in world.joints.items()})
            if reading.faults:
                raise RuntimeError(f"servo fault: {reading.faults}")
            step = motion.step(reading.joints, reading.overloads)
            if step.goals is not None:
                await arm.send(step.goals, step.playtime_s)
            if step.r_ref_0 is not None:
                ts.append(k * period)
                refs.append(np.asarray(step.r_ref_0, dtype=float))
                meas.append(np.asarray(kin.fk_joints(reading.joints), dtype=float))
                truth.append(np.asarray(kin.fk_joints(now_truth), dtype=float))
            if step.state is MotionState.DONE:
                break
            k += 1
            next_t += period
            delay = next_t - loop.time()
            if delay < 0:
                late += 1
                next_t = loop.time()
                delay = 0
            await asyncio.sleep(delay)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        herkulex.cancel_pending()
        micro.cancel_pending()
        hx_port.close()
        ms_port.close()
    m = np.array(meas)
    r = np.array(refs)
    eps = np.linalg.norm(m - r, axis=1)
    over = eps > cfg.collision_threshold_m
    run_len = 0
    tripped = None
    for i, o in enumerate(over):  # the configured detector: N samples in a row over
        run_len = run_len + 1 if o else 0
        if run_len >= cfg.collision_samples:
            tripped = f"would trip at {ts[i]:.2f} s"
            break
    return Run(np.array(ts), r, m, np.array(truth), late, 1000 * float(eps.max()), tripped)


def circle_error(circle: CircleTrajectory, p: np.ndarray) -> np.ndarray:
    c = np.asarray(circle.centre_0)
    u, v = np.asarray(circle.u), np.asarray(circle.v)
    rel = p - c
    out_of_plane = rel @ np.cross(u, v)
    in_plane = np.hypot(rel @ u, rel @ v) - circle.radius_m
    return np.asarray(np.hypot(out_of_plane, in_plane))


async def main_async(args: argparse.Namespace) -> int:
    cfg = ArmControl()
    kin = ArmKinematics(ArmGeometry.from_config(cfg))
    length = kin.geometry.length_m
    centre = (float(args.centre[0]), float(args.centre[1]), float(args.centre[2]))
    circle = CircleTrajectory(centre_0=centre, radius_m=args.radius, period_s=args.period, turns=2)
    d0 = 0.15
    contour = PipeContour.from_config(cfg, gap_y0=float(kin.shoulder_0(d0)[1]))
    print("arm_accuracy_hil — HerkuleX + micro-servo EMULATORS over ptys, ArmIo + ArmMotion")
    print(
        f"arm L = {1000 * length:.0f} mm; loop {cfg.rate_hz:.0f} Hz; world {PHYSICS_HZ:.0f} Hz;"
        f" collision threshold {1000 * cfg.collision_threshold_m:.0f} mm × "
        f"{cfg.collision_samples} samples"
    )
    t0 = time.perf_counter()
    circ: dict[GoalTiming, Run] = {}
    cont: dict[GoalTiming, Run] = {}
    for timing in (GoalTiming.MIDPOINT, GoalTiming.END_OF_PROFILE):
        circ[timing] = await run_case(cfg, kin, circle, 0.0, timing)
        cont[timing] = await run_case(cfg, kin, contour, d0, timing)
    wall = time.perf_counter() - t0

    print()
    print(
        f"Table 4 — circle A = {1000 * args.radius:.0f} mm, T = {args.period:g} s, centre "
        f"{centre} m in {{0}}, second turn"
    )
    print(
        f"{'goal timing':>15} {'AT':>7} {'ρ_AT':>6} {'AT true':>8} {'AT path':>8} "
        f"{'rms':>6} {'late':>5}  detector"
    )
    print(f"{'paper':>15} {PAPER_AT_MM:7.1f} {PAPER_RHO_AT:6.3f}")
    at: dict[GoalTiming, float] = {}
    for timing, r in circ.items():
        sel = (r.t_s >= args.period) & (r.t_s <= 2 * args.period)
        e = np.linalg.norm(r.measured - r.ref, axis=1)[sel]
        et = np.linalg.norm(r.truth - r.ref, axis=1)[sel]
        ep = circle_error(circle, r.measured[sel])
        at[timing] = 1000 * float(e.max())
        print(
            f"{timing.value:>15} {at[timing]:7.1f} {at[timing] / 1000 / length:6.3f} "
            f"{1000 * et.max():8.1f} {1000 * ep.max():8.1f} {1000 * np.sqrt(np.mean(e**2)):6.1f} "
            f"{r.late_periods:5d}  {r.tripped or 'no trip'}"
        )
    print()
    print(
        f"Contour (Eq. 13–15) at d0 {d0} m: S {contour.s_pipe_m} m, A {contour.amplitude_m} m,"
        f" standoff {1000 * contour.standoff_m:.0f} mm, T_C {contour.t_c_s:g} s"
    )
    print(f"{'goal timing':>15} {'max':>7} {'rms':>6} {'max true':>8} {'late':>5}  detector")
    cmax: dict[GoalTiming, float] = {}
    for timing, r in cont.items():
        e = np.linalg.norm(r.measured - r.ref, axis=1)
        et = np.linalg.norm(r.truth - r.ref, axis=1)
        cmax[timing] = 1000 * float(e.max())
        print(
            f"{timing.value:>15} {cmax[timing]:7.1f} {1000 * np.sqrt(np.mean(e**2)):6.1f} "
            f"{1000 * et.max():8.1f} {r.late_periods:5d}  {r.tripped or 'no trip'}"
        )
    mid, end = GoalTiming.MIDPOINT, GoalTiming.END_OF_PROFILE
    print()
    print(
        f"What the midpoint rule is worth (end-of-profile / midpoint): circle AT "
        f"{at[end] / at[mid]:.2f}×, contour max {cmax[end] / cmax[mid]:.2f}×"
    )
    print(
        f"AT vs the paper: {at[mid]:.1f} mm vs {PAPER_AT_MM:.0f} mm (ratio "
        f"{at[mid] / PAPER_AT_MM:.2f}); ρ_AT {at[mid] / 1000 / length:.3f} vs {PAPER_RHO_AT}"
    )
    print(f"wall time {wall:.1f} s")
    return 0 if all(math.isfinite(v) for v in at.values()) else 1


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
    return asyncio.run(main_async(ap.parse_args()))


if __name__ == "__main__":
    raise SystemExit(main())
