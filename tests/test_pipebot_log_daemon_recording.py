"""pipebot-log on a recording shaped like the daemon's: the real planner's plan, the task
manager's phases, the runner's message classes and rates, the real Bus and Recorder.

A full ``pipebotd --dry-run`` takes ~100 s; this fixture publishes what the runner
publishes (``pipebotd.mission.runner``) for the same phases (the 13 of §V-A and a roll
before the last take-off), in a few seconds of log
time per phase, and pipebot-log's info, check, plot and export must read it right.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest
from pipebot_log.check import check
from pipebot_log.export import export
from pipebot_log.info import info
from pipebot_log.plot import plot
from pipebot_log.reading import Recording
from pipebot_log.synthetic import nominal_run, record_run

from pipebotd.app import LoopLag
from pipebotd.bus import Bus
from pipebotd.config import load_config, load_scenario
from pipebotd.config.models import Recorder as RecorderConfig
from pipebotd.mission import task_manager as tm
from pipebotd.mission.messages import (
    BaseSample,
    DefectMarked,
    PhaseChange,
    PhaseSummary,
    RunSummary,
    TcpSample,
    VehicleSample,
)
from pipebotd.planning.mission import plan_mission
from pipebotd.planning.plan import SegmentKind
from pipebotd.recorder import Recorder
from pipebotd.scene import body_frames, body_pose, site_frames, site_scene

ROOT = Path(__file__).resolve().parent.parent
T0 = 1_900_000_000 * 1_000_000_000
SETUP_S = 3.0
"""Bring-up before the mission clock starts (the rest-pose arm move)."""
MONITOR_HZ = 10.0
ARM_HZ = 50.0


def _daemon_like(directory: Path) -> Path:
    scenario = load_scenario(ROOT / "config" / "scenarios" / "paper-two-arrays.toml")
    cfg = load_config(ROOT / "config" / "dry-run.toml")
    plan = plan_mission(scenario, "exact")
    phases = tm.build_phases(plan, tm.TaskConfig())
    cfg_json = cfg.model_dump_json()
    rec = Recorder(
        RecorderConfig(directory=directory, chunk_size_bytes=32 << 10),
        metadata={
            "software": "pipebotd",
            "version": "test",
            "config_digest": "0123456789abcdef",
            "config": cfg_json,
            "scenario": scenario.model_dump_json(),
            "scenario_name": scenario.name,
            "dry_run": "true",
        },
        name="daemon-like",
    )
    path = rec.start()
    clock = [T0]
    bus = Bus(clock_ns=lambda: clock[0])
    bus.add_listener(rec.listener)
    arm_base = tuple(cfg.arm_control.arm_base_b_m)
    tick = 0
    next_lag = T0 + 1_000_000_000

    def advance(dt_s: float) -> None:
        nonlocal next_lag
        clock[0] += int(dt_s * 1e9)
        while next_lag <= clock[0]:
            bus.publish("daemon/loop_lag", LoopLag(p50_ms=0.6, p99_ms=2.0, max_ms=2.0, samples=50))
            next_lag += 1_000_000_000

    def vehicle(p: np.ndarray, mode: str, phase: int | None, array: str | None) -> None:
        nonlocal tick
        tick += 1
        pos = (float(p[0]), float(p[1]), float(p[2]))
        rpy = (0.0, 0.0, 0.0)
        bus.publish(
            "vehicle/state",
            VehicleSample(
                position_e=pos,
                velocity_e=(0.0, 0.0, 0.0),
                rpy_rad=rpy,
                mode=mode,  # type: ignore[arg-type]
                array=array,
                phase=phase,
                source="total_station",
            ),
        )
        if tick % 2 == 0:
            bus.publish("vehicle/pose", body_pose(clock[0], pos, rpy))
            bus.publish("tf", body_frames(clock[0], pos, rpy, arm_base))

    def arm(segment: str, seconds: float, ip: str | None) -> None:
        for k in range(int(seconds * ARM_HZ)):
            t_s = k / ARM_HZ
            ref = (0.3, 0.1 * math.cos(t_s), -0.3 + 0.1 * math.sin(t_s))
            meas = (ref[0], ref[1] + 0.001, ref[2])
            bus.publish(
                "arm/tcp",
                TcpSample(
                    t_s=t_s,
                    reference_0=ref,
                    measured_0=meas,
                    error_m=0.001,
                    segment=segment,  # type: ignore[arg-type]
                    inspection_point=ip,
                ),
            )
            advance(1 / ARM_HZ)

    bus.publish("site/scene", site_scene(scenario, clock[0]))
    bus.publish("tf", site_frames(scenario, clock[0]))
    bus.publish("mission/plan", plan)
    home = np.asarray(plan.segments[0].waypoints_e[0])
    vehicle(home, "ground", 0, None)
    arm("benchmark", SETUP_S, None)  # the rest-pose move at bring-up
    mission_t0 = clock[0]
    summaries: list[PhaseSummary] = []
    defects: list[DefectMarked] = []

    def phase_msg(ph: tm.Phase, state: str) -> PhaseChange:
        return PhaseChange(
            index=ph.index,
            total=len(phases),
            name=ph.title,
            kind=ph.kind.value,  # type: ignore[arg-type]
            state=state,  # type: ignore[arg-type]
            array=ph.array,
            inspection_point=ph.inspection_point,
            elapsed_s=round((clock[0] - mission_t0) / 1e9, 3),
        )

    for ph in phases:
        start = clock[0]
        bus.publish("mission/phase", phase_msg(ph, "started"))
        seg = ph.segment
        pts = [np.asarray(p) for p in seg.waypoints_e]
        on_array = ph.kind in (SegmentKind.ROLL, SegmentKind.INSPECT)
        if ph.kind is SegmentKind.INSPECT:
            vehicle(pts[0], "array", ph.index, ph.array)
            arm("deploy", 1.0, ph.inspection_point)
            arm("contour", 2.0, ph.inspection_point)
            d = DefectMarked(
                inspection_point=ph.inspection_point or "",
                array=ph.array or "",
                pipe=1,
                position_e=(float(pts[0][0]) + 0.4, float(pts[0][1]), 1.3),
                kind="defect",
                size_m=0.05,
                reading=0.8,
            )
            defects.append(d)
            bus.publish("mission/defect", d)
            arm("retrieve", 1.0, ph.inspection_point)
        else:
            n = 15
            for k in range(n):
                u = k / (n - 1) * (len(pts) - 1)
                i = min(int(u), len(pts) - 2) if len(pts) > 1 else 0
                p = pts[i] + (pts[min(i + 1, len(pts) - 1)] - pts[i]) * (u - i)
                mode = "array" if on_array else "air"
                vehicle(p, mode, ph.index, ph.array if on_array else None)
                if ph.kind is SegmentKind.ROLL and seg.waypoints_p and k % 1 == 0:
                    wp = seg.waypoints_p[-1]
                    bus.publish(
                        "base/state",
                        BaseSample(
                            array=ph.array or "",
                            x_p=float(seg.waypoints_p[0][0])
                            + (wp[0] - seg.waypoints_p[0][0]) * k / (n - 1),
                            y_p=0.0,
                            psi_rad=0.0,
                            x_ref_p=wp[0],
                            y_ref_p=wp[1],
                            v_ref_m_s=0.15,
                            gamma_ref_rad=0.0,
                            e_p_m=0.1,
                        ),
                    )
                advance(1 / MONITOR_HZ)
        bus.publish("mission/phase", phase_msg(ph, "done"))
        summaries.append(
            PhaseSummary(
                index=ph.index,
                name=ph.title,
                kind=ph.kind.value,
                state="done",
                duration_s=(clock[0] - start) / 1e9,
            )
        )
    bus.publish(
        "mission/summary",
        RunSummary(
            success=True,
            reason="mission complete",
            phases=summaries,
            distance_flown_m=plan.distance_flown_m + 0.5,
            distance_rolled_m=plan.distance_rolled_m,
            energy_j=plan.energy_j + 10,
            defects=defects,
            faults=[],
            drops=bus.total_drops,
            duration_s=(clock[0] - mission_t0) / 1e9,
        ),
    )
    bus.report_drops(force=True)
    stats = rec.stop()
    assert stats.dropped == 0 and stats.serialize_errors == 0
    return path


def _paper_phase_count() -> int:
    """How many phases the real planner's paper plan has (the recording is built from it)."""
    scenario = load_scenario(ROOT / "config" / "scenarios" / "paper-two-arrays.toml")
    return len(tm.build_phases(plan_mission(scenario, "exact"), tm.TaskConfig()))


@pytest.fixture(scope="module")
def daemon_like(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _daemon_like(tmp_path_factory.mktemp("daemon-like"))


def test_info_on_a_daemon_shaped_recording(daemon_like: Path) -> None:
    rep = info(daemon_like)
    assert rep.finished and rep.software == "pipebotd" and rep.scenario == "paper-two-arrays"
    n = _paper_phase_count()
    assert n >= 13
    assert [p.index for p in rep.phases] == list(range(n))
    assert rep.phases[0].name == "take-off" and rep.phases[-1].name == "land at home"
    assert rep.phases[4].name == "inspect IP-1" and rep.phases[4].duration_s == pytest.approx(4.0)
    # the mission clock starts after bring-up: info says where
    assert rep.phases[0].mission_s == pytest.approx(0.0, abs=1e-3)
    assert rep.phases[0].start_s == pytest.approx(SETUP_S, abs=0.05)
    text = "\n".join(rep.lines())
    assert f"clock starts {SETUP_S:.1f} s into the recording" in text
    assert f" 1/{n} " in text and f"{n}/{n}" in text and "drops:     0" in text
    assert "defects (2):" in text and "(plan " in text and "faults:    none" in text
    assert rep.drops_total == 0
    # the dry-run flag from the metadata; what the recorder lost, from its own record
    assert rep.dry_run is True and "dry run:   yes" in text
    assert rep.recorder is not None and rep.recorder["final"] and rep.recorder["dropped"] == 0
    assert f"recorder:  {rep.messages - 1} written, 0 dropped, 0 not serialisable" in text


def test_check_passes_a_daemon_shaped_recording(daemon_like: Path) -> None:
    rep = check(daemon_like)
    assert rep.ok, rep.lines()
    assert rep.invalid_messages == 0 and rep.bad_chunks == 0
    assert any("no mission/scene channel" in n for n in rep.notes)


def test_plot_on_a_daemon_shaped_recording(daemon_like: Path, tmp_path: Path) -> None:
    res = plot(daemon_like, tmp_path, keep_figures=True)
    assert set(res.files) == {"path", "pose", "end_effector", "base_path", "loop_lag"}
    assert res.deviation is not None and res.deviation.max_m < 0.01  # it flew its plan
    spans = [p for p in res.figures["pose"].axes[0].patches if p.get_gid()]
    assert len(spans) == _paper_phase_count()
    ee = res.figures["end_effector"]
    assert "contour 1.0 mm" in ee.get_suptitle()  # the benchmark move is not in the contour RMS
    titles = [ax.get_title() for ax in res.figures["base_path"].axes]
    assert titles[0] == "array-1: frame {P}"


def test_export_keeps_the_message_fields(daemon_like: Path) -> None:
    buf = io.StringIO()
    n = export(daemon_like, "arm/tcp", buf, "csv")
    rows = list(csv.DictReader(io.StringIO(buf.getvalue())))
    assert n == len(rows) and rows[0]["segment"] == "benchmark"
    header = buf.getvalue().splitlines()[0].split(",")
    assert header[:3] == ["log_time_ns", "log_t_s", "t_s"] and header.count("t_s") == 1
    # t_s is the trajectory's own clock, log_t_s the recording's
    later = next(r for r in rows if r["segment"] == "contour")
    assert float(later["t_s"]) == 0.0 and float(later["log_t_s"]) > SETUP_S


def test_synthetic_run_has_the_daemon_shapes(daemon_like: Path, tmp_path: Path) -> None:
    """The synthetic run reviewed by the other tests uses the same schemas on the same topics."""
    scenario = load_scenario(ROOT / "config" / "scenarios" / "paper-two-arrays.toml")
    synth = record_run(nominal_run(scenario), tmp_path, name="synth")
    with Recording.open(daemon_like) as a, Recording.open(synth) as b:
        real, fake = a.schema_names(), b.schema_names()
        ca, cb = a.topic_counts(), b.topic_counts()
    fake.pop("log")  # the daemon's log tee is not part of this fixture
    assert real == fake
    # the same rates: the monitor's 10 Hz and half of it for pose and tf
    for counts in (ca, cb):
        assert counts["vehicle/pose"] == pytest.approx(counts["vehicle/state"] / 2, abs=14)
