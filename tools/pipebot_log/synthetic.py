"""A synthetic, mission-like run for testing and benchmarking the log review.

The paper's 13-phase run over two arrays (§V-A), built from the real message
models of the mission contract (``pipebotd.mission.messages``), the real
:class:`~pipebotd.planning.plan.Plan` and the Foxglove models, shaped like what
``pipebotd --dry-run`` records (``pipebotd.mission.runner``): phase titles from
the task manager, ``vehicle/state`` at the monitor's 10 Hz with
``vehicle/pose`` and ``tf`` from :mod:`pipebotd.scene` every other sample,
``base/state`` at 10 Hz, defects of kind "defect" (the probe cannot tell a
crack from corrosion), a forced ``bus/drops`` report at the end, and no
``mission/scene`` unless asked for (the runner does not publish one). The robot
follows the plan with small noise; the rolling base follows the roll segments'
waypoints in {P_i} (Fig. 14); the arm tracks the two-pipe contour of
Eq. 13–15 (Fig. 31) at 50 Hz; the loop lag is reported once a second.

:func:`nominal_run` yields ``(topic, message, log_time_ns)`` in time order;
:func:`record_run` publishes them through the real :class:`~pipebotd.bus.Bus`
into the real :class:`~pipebotd.recorder.Recorder`.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np

from pipebotd.app import LoopLag
from pipebotd.bus import Bus, BusDrops
from pipebotd.config.models import Recorder as RecorderConfig
from pipebotd.config.scenario import Scenario
from pipebotd.foxglove import (
    Color,
    LinePrimitive,
    Log,
    LogLevel,
    Point3,
    SceneEntity,
    SceneUpdate,
    Time,
)
from pipebotd.mission import task_manager as tm
from pipebotd.mission.messages import (
    BaseSample,
    DefectMarked,
    Fault,
    PhaseChange,
    PhaseSummary,
    RunSummary,
    TcpSample,
    VehicleSample,
)
from pipebotd.planning.plan import Plan, Segment, SegmentKind
from pipebotd.recorder import Recorder
from pipebotd.scene import body_frames, body_pose, site_frames, site_scene
from pipebotd.site import ArrayGeometry, site_geometry

Event = tuple[str, object, int]
Vec = tuple[float, float, float]

T0_NS = 1_800_000_000 * 1_000_000_000
"""A fixed start time, so synthetic recordings are reproducible."""

ROLL_HEIGHT_M = 0.2
"""Height of {B} above the pipes' top when the base rests on an array."""


@dataclass(frozen=True)
class RunOptions:
    seed: int = 1
    vehicle_hz: float = 10.0
    """The runner's monitor rate (``MONITOR_HZ``)."""
    base_hz: float = 10.0
    """The runner publishes every other base command (20 Hz command period)."""
    tcp_hz: float = 50.0
    fly_speed_m_s: float = 1.0
    roll_speed_m_s: float = 0.2
    vertical_speed_m_s: float = 0.5
    air_noise_m: float = 0.01
    """§II-C: ~1 cm in flight."""
    array_noise_m: float = 0.002
    tcp_noise_m: float = 0.01
    cruise_altitude_m: float = 3.0
    offset_e: Vec = (0.0, 0.0, 0.0)
    """Added to every executed position: a run that does not follow its plan."""
    fault: bool = False
    """Add a failsafe (fix lost during phase 6, hold) to the run."""
    drops: int = 0
    """Bus drops to report in ``bus/drops``."""
    mission_scene: bool = False
    """Also publish ``mission/scene`` (planned path and track), which the contract lists but
    the runner does not publish yet."""


def _v(a: np.ndarray) -> Vec:
    return (float(a[0]), float(a[1]), float(a[2]))


def _landing_points(g: ArrayGeometry, ip_x_p: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the base lands on an array ({P_i} x = 0.2 m) and the inspection point, in {E}."""
    land = g.to_e([0.2, 0.0, ROLL_HEIGHT_M])
    ip = g.to_e([ip_x_p, 0.0, ROLL_HEIGHT_M])
    return land, ip


def _along(pts: list[np.ndarray], u: float) -> tuple[np.ndarray, int]:
    """The point at fraction u of a polyline's length, and the leg it is on."""
    if len(pts) == 1:
        return pts[0].copy(), 0
    legs = [float(np.linalg.norm(b - a)) for a, b in pairwise(pts)]
    total = sum(legs) or 1.0
    s = u * total
    for i, ell in enumerate(legs):
        if s <= ell or i == len(legs) - 1:
            f = min(s / ell, 1.0) if ell > 0 else 1.0
            return pts[i] + (pts[i + 1] - pts[i]) * f, i
        s -= ell
    return pts[-1].copy(), len(legs) - 1


def paper_plan(scenario: Scenario, options: RunOptions = RunOptions()) -> Plan:
    """The 13-phase plan of §V-A over the scenario's inspection points (one per array)."""
    geos = {g.spec.name: g for g in site_geometry(scenario)}
    home = np.asarray(scenario.home_e, dtype=float)
    alt = options.cruise_altitude_m
    segs: list[Segment] = []
    here = home.copy()

    def seg(kind: SegmentKind, pts: list[np.ndarray], **kw: object) -> None:
        length = float(sum(np.linalg.norm(b - a) for a, b in pairwise(pts)))
        segs.append(Segment(kind=kind, waypoints_e=[_v(p) for p in pts], length_m=length, **kw))

    up = home + np.array([0.0, 0.0, alt])
    seg(SegmentKind.TAKEOFF, [here, up])
    here = up
    for ip in scenario.inspection_points:
        g = geos[ip.array]
        ip_x = float(g.to_p(ip.position_e)[0])
        land, ip_e = _landing_points(g, ip_x)
        above = land + np.array([0.0, 0.0, alt - land[2] + home[2]])
        seg(SegmentKind.FLY, [here, above])
        seg(SegmentKind.LAND, [above, land], array=g.spec.name)
        # a slight weave across the pipes' top on the way, so Fig. 14 has a corner to follow
        mid = g.to_e([(float(g.to_p(land)[0]) + ip_x) / 2, 0.03, ROLL_HEIGHT_M])
        seg(
            SegmentKind.ROLL,
            [land, mid, ip_e],
            array=g.spec.name,
            waypoints_p=[_v(g.to_p(q)) for q in (land, mid, ip_e)],
            inspection_point=ip.name,
        )
        seg(SegmentKind.INSPECT, [ip_e], array=g.spec.name, inspection_point=ip.name)
        climb = ip_e + np.array([0.0, 0.0, alt - ip_e[2] + home[2]])
        seg(SegmentKind.TAKEOFF, [ip_e, climb], array=g.spec.name)
        here = climb
    seg(SegmentKind.FLY, [here, up])
    seg(SegmentKind.LAND, [up, home])
    flown = sum(s.length_m for s in segs if s.kind != SegmentKind.ROLL)
    rolled = sum(s.length_m for s in segs if s.kind == SegmentKind.ROLL)
    return Plan(
        scenario=scenario.name,
        mode="synthetic",
        segments=segs,
        cost=flown * 3 + rolled,
        distance_flown_m=flown,
        distance_rolled_m=rolled,
        energy_j=flown * 300.0 + rolled * 100.0,
        energy_never_rolling_j=(flown + rolled) * 300.0,
        notes=["synthetic plan for pipebot-log tests"],
    )


def contour_reference_0(t_s: float, gap_m: float, amplitude_m: float) -> Vec:
    """The two-pipe contour in {0} (Eq. 13–15), T_A = 3 s, T_B = 5 s, T_C = 8 s."""
    t_a, t_b, t_c = 3.0, 5.0, 8.0
    x0, z0 = 0.3, -0.35
    s, a = gap_m, amplitude_m
    if t_s < t_a:  # Eq. 13
        return (
            x0,
            s / 2 + a + a * math.cos(math.pi * t_s / t_a),
            z0 - a * math.sin(math.pi * t_s / t_a),
        )
    if t_s < t_b:  # Eq. 14
        return (x0, s / 2 - s * (t_s - t_a) / (t_b - t_a), z0)
    u = min(t_s, t_c) - t_b  # Eq. 15
    return (
        x0,
        -s / 2 - a + a * math.cos(math.pi * u / (t_c - t_b)),
        z0 - a * math.sin(math.pi * u / (t_c - t_b)),
    )


def _track_scene(plan: Plan, track: list[Vec], t_ns: int) -> SceneUpdate:
    ts = Time.from_ns(t_ns)
    planned = [Point3(x=p[0], y=p[1], z=p[2]) for s in plan.segments for p in s.waypoints_e]
    lines = [LinePrimitive(points=planned, color=Color(r=0.1, g=0.3, b=1.0, a=1.0), thickness=0.03)]
    if len(track) >= 2:
        pts = [Point3(x=p[0], y=p[1], z=p[2]) for p in track]
        lines.append(LinePrimitive(points=pts, color=Color(r=1.0, g=0.1, b=0.1, a=1.0)))
    return SceneUpdate(
        entities=[SceneEntity(timestamp=ts, frame_id="E", id="mission/path", lines=lines)]
    )


def nominal_run(
    scenario: Scenario, options: RunOptions = RunOptions(), t0_ns: int = T0_NS
) -> Iterator[Event]:
    """The events of one mission-like run, in log-time order."""
    rng = np.random.default_rng(options.seed)
    geos = {g.spec.name: g for g in site_geometry(scenario)}
    plan = paper_plan(scenario, options)
    offset = np.asarray(options.offset_e, dtype=float)
    t = t0_ns
    dt_v = int(1e9 / options.vehicle_hz)
    arm_base_b = (0.25, 0.0, -0.1)
    """{0} in {B}, the dry-run config's ``arm_control.arm_base_b_m``."""
    ns = 1_000_000_000
    yield "site/scene", site_scene(scenario, t), t
    yield "tf", site_frames(scenario, t), t
    yield (
        "log",
        Log(
            timestamp=Time.from_ns(t),
            level=LogLevel.INFO,
            message="mission start",
            name="synthetic",
        ),
        t,
    )
    t += 1000
    yield "mission/plan", plan, t
    if options.mission_scene:
        yield "mission/scene", _track_scene(plan, [], t), t
    next_lag = t0_ns + ns
    track: list[Vec] = []
    phases: list[PhaseSummary] = []
    defects: list[DefectMarked] = []
    faults: list[Fault] = []
    total = len(plan.segments)
    pending: list[Event] = []

    def lag_events(until: int) -> Iterator[Event]:
        nonlocal next_lag
        while next_lag <= until:
            p50 = float(abs(rng.normal(0.8, 0.2)))
            yield (
                "daemon/loop_lag",
                LoopLag(p50_ms=p50, p99_ms=p50 * 4, max_ms=p50 * 8, samples=50),
                next_lag,
            )
            next_lag += ns

    titles = [p.title for p in tm.build_phases(plan, tm.TaskConfig())]
    for i, seg in enumerate(plan.segments):
        name = titles[i]
        start = t
        kind = seg.kind.value
        yield (
            "mission/phase",
            PhaseChange(
                index=i,
                total=total,
                name=name,
                kind=kind,
                state="started",
                array=seg.array,
                inspection_point=seg.inspection_point,
                elapsed_s=(t - t0_ns) / 1e9,
            ),
            t,
        )
        g = geos.get(seg.array or "")
        pts = [np.asarray(p, dtype=float) for p in seg.waypoints_e]
        if seg.kind == SegmentKind.INSPECT:
            duration_s = 12.0
        else:
            speed = {
                SegmentKind.TAKEOFF: options.vertical_speed_m_s,
                SegmentKind.LAND: options.vertical_speed_m_s,
                SegmentKind.FLY: options.fly_speed_m_s,
                SegmentKind.ROLL: options.roll_speed_m_s,
            }[seg.kind]
            duration_s = max(seg.length_m / speed, 1.0)
        n = max(int(duration_s * options.vehicle_hz), 2)
        tcp_i = 0
        on_array = seg.kind in (SegmentKind.ROLL, SegmentKind.INSPECT)
        noise = options.array_noise_m if on_array else options.air_noise_m
        mode = (
            "array"
            if on_array
            else ("ground" if seg.kind == SegmentKind.TAKEOFF and i == 0 else "air")
        )
        a, b = pts[0], pts[-1]
        yaw = math.atan2(b[1] - a[1], b[0] - a[0]) if np.linalg.norm((b - a)[:2]) > 0.05 else 0.0
        for k in range(n):
            ideal, leg = _along(pts, k / (n - 1))
            p = ideal + rng.normal(0.0, noise, 3) + offset
            vel = (b - a) / duration_s
            rpy = (
                float(rng.normal(0, 0.01)),
                float(rng.normal(0, 0.01)),
                yaw + float(rng.normal(0, 0.01)),
            )
            mode_k = "ground" if k == 0 and i == 0 else ("air" if mode == "ground" else mode)
            yield from lag_events(t)
            yield (
                "vehicle/state",
                VehicleSample(
                    position_e=_v(p),
                    velocity_e=_v(vel),
                    rpy_rad=rpy,
                    mode=mode_k,
                    array=seg.array if on_array else None,
                    phase=i,
                    source="total_station" if on_array or mode_k == "ground" else "autopilot",
                ),
                t,
            )
            if k % 2 == 0:
                yield "vehicle/pose", body_pose(t, _v(p), rpy), t
                yield "tf", body_frames(t, _v(p), rpy, arm_base_b), t
            if k % 10 == 0:
                track.append(_v(p))
            if (
                seg.kind == SegmentKind.ROLL
                and g is not None
                and seg.waypoints_p
                and k % max(int(options.vehicle_hz / options.base_hz), 1) == 0
            ):
                pp = g.to_p(p)
                ref = np.asarray(seg.waypoints_p[min(leg + 1, len(seg.waypoints_p) - 1)])
                e_p = float(math.hypot(ref[0] - pp[0], ref[1] - pp[1]))  # Eq. 6
                e_psi = math.atan2(ref[1] - pp[1], ref[0] - pp[0]) - rpy[2]  # Eq. 7
                yield (
                    "base/state",
                    BaseSample(
                        array=g.spec.name,
                        x_p=float(pp[0]),
                        y_p=float(pp[1]),
                        psi_rad=rpy[2],
                        x_ref_p=float(ref[0]),
                        y_ref_p=float(ref[1]),
                        v_ref_m_s=min(0.6 * e_p, options.roll_speed_m_s),  # Eq. 4
                        gamma_ref_rad=1.2 * e_psi,
                        e_p_m=e_p,  # Eq. 5
                    ),
                    t,
                )
            if seg.kind == SegmentKind.INSPECT and g is not None:
                # the arm's samples (50 Hz) that fall before the next vehicle sample
                while tcp_i / options.tcp_hz < (k + 1) / options.vehicle_hz:
                    t_in = tcp_i / options.tcp_hz
                    tj = start + int(t_in * 1e9)
                    tcp_i += 1
                    if t_in < 2.0:
                        segment, t_s, tcp_ref = "deploy", t_in, (0.3, 0.25, 0.1 - 0.2 * t_in)
                    elif t_in < 10.0:
                        segment, t_s = "contour", t_in - 2.0
                        tcp_ref = contour_reference_0(t_s, g.spec.gap_m, 0.1)
                    else:
                        segment, t_s = "retrieve", t_in - 10.0
                        tcp_ref = (0.3, -0.25, -0.3 + 0.2 * (t_in - 10.0))
                    meas = np.asarray(tcp_ref) + rng.normal(
                        0.0, options.tcp_noise_m / math.sqrt(3), 3
                    )
                    yield (
                        "arm/tcp",
                        TcpSample(
                            t_s=t_s,
                            reference_0=tcp_ref,
                            measured_0=_v(meas),
                            error_m=float(np.linalg.norm(meas - np.asarray(tcp_ref))),
                            segment=segment,
                            inspection_point=seg.inspection_point,
                        ),
                        tj,
                    )
                if k == n // 2:
                    for d in g.spec.defects:
                        pos = g.to_e([d.x_m, g.pipe_offset_y(d.pipe), -g.spec.pipe_diameter_m])
                        dm = DefectMarked(
                            inspection_point=seg.inspection_point or "",
                            array=g.spec.name,
                            pipe=d.pipe,
                            position_e=_v(pos),
                            kind="defect",
                            size_m=d.size_m,
                            reading=0.8,
                        )
                        defects.append(dm)
                        yield "mission/defect", dm, t
            if options.fault and i == 6 and k == n // 2:
                f = Fault(
                    kind="fix_lost", phase=i, safe_state="hold", detail="prism lost for 2.1 s"
                )
                faults.append(f)
                yield "mission/fault", f, t
                yield (
                    "log",
                    Log(
                        timestamp=Time.from_ns(t),
                        level=LogLevel.WARNING,
                        message="fix lost: hold",
                        name="synthetic",
                    ),
                    t,
                )
            t += dt_v
        yield (
            "mission/phase",
            PhaseChange(
                index=i,
                total=total,
                name=name,
                kind=kind,
                state="done",
                array=seg.array,
                inspection_point=seg.inspection_point,
                elapsed_s=(t - t0_ns) / 1e9,
            ),
            t,
        )
        phases.append(
            PhaseSummary(index=i, name=name, kind=kind, state="done", duration_s=(t - start) / 1e9)
        )
        if i == 4 and options.drops:
            yield "bus/drops", _drops(options.drops), t
    yield from pending
    if options.mission_scene:
        yield "mission/scene", _track_scene(plan, track, t), t
    yield (
        "mission/summary",
        RunSummary(
            success=True,
            reason="all inspection points done",
            phases=phases,
            distance_flown_m=plan.distance_flown_m,
            distance_rolled_m=plan.distance_rolled_m,
            energy_j=plan.energy_j,
            defects=defects,
            faults=faults,
            drops=options.drops,
            duration_s=(t - t0_ns) / 1e9,
        ),
        t,
    )
    yield "bus/drops", _drops(options.drops), t  # the daemon's forced report at shutdown
    yield (
        "log",
        Log(
            timestamp=Time.from_ns(t), level=LogLevel.INFO, message="mission done", name="synthetic"
        ),
        t,
    )


def _drops(n: int) -> BusDrops:
    return BusDrops(
        total=n,
        per_topic={"vehicle/state": n} if n else {},
        per_subscriber={"mission": n} if n else {},
    )


def run_metadata(
    config_json: str, scenario: Scenario, version: str = "synthetic"
) -> dict[str, str]:
    """The "pipebotd" metadata record, as the daemon writes it."""
    return {
        "software": "pipebotd",
        "version": version,
        "config_digest": hashlib.sha256(config_json.encode()).hexdigest()[:16],
        "config": config_json,
        "scenario": scenario.model_dump_json(),
        "scenario_name": scenario.name,
        "dry_run": "true",
        "started_utc": "2027-01-15T08:00:00Z",
    }


def record_run(
    events: Iterator[Event],
    directory: Path,
    *,
    metadata: dict[str, str] | None = None,
    name: str = "synthetic",
    chunk_size_bytes: int = 64 << 10,
) -> Path:
    """Publish the events through a real Bus into a real Recorder; returns the finished file."""
    rec = Recorder(
        RecorderConfig(
            directory=directory, chunk_size_bytes=chunk_size_bytes, queue_size=1_000_000
        ),
        metadata=metadata,
        attachments=[("synthetic.txt", b"synthetic run\n", "text/plain")],
        name=name,
    )
    path = rec.start()
    bus = Bus()
    bus.add_listener(rec.listener)
    for topic, msg, t_ns in events:
        bus.publish(topic, msg, log_time_ns=t_ns)
    stats = rec.stop(timeout_s=120)
    if stats.dropped or stats.serialize_errors:
        raise RuntimeError(f"synthetic recording lost messages: {stats}")
    return path
