"""``pipebot-log info``: the run at a glance, from the summary and the indexes.

Counts, time range and channels come from the summary section; phases, defects,
faults, drops and the run summary from their own topics' messages, read through
the chunk indexes (only the chunks that hold those topics are decompressed), so
the answer does not depend on the size of the file.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pipebot_log.reading import Recording, fmt_duration, mapping

PHASE_TOPIC = "mission/phase"
DEFECT_TOPIC = "mission/defect"
FAULT_TOPIC = "mission/fault"
SUMMARY_TOPIC = "mission/summary"
PLAN_TOPIC = "mission/plan"
DROPS_TOPIC = "bus/drops"
RECORDER_STATS_TOPIC = "recorder/stats"
RECORDER_ERROR_TOPIC = "recorder/error"


@dataclass
class PhaseRow:
    index: int
    name: str
    kind: str
    start_s: float
    """Since the start of the recording."""
    duration_s: float | None
    state: str
    mission_s: float | None = None
    total: int = 0
    """The phase's start on the mission clock (``elapsed_s``: what the daemon's console shows)."""


@dataclass
class InfoReport:
    path: str
    size_bytes: int
    finished: bool
    software: str = ""
    version: str = ""
    config_digest: str = ""
    scenario: str = ""
    dry_run: bool | None = None
    """The run flew the emulated robot (``pipebotd --dry-run``); None: not recorded."""
    started_utc: str = ""
    start_ns: int | None = None
    end_ns: int | None = None
    messages: int = 0
    chunks: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    phases: list[PhaseRow] = field(default_factory=list)
    defects: list[dict[str, Any]] = field(default_factory=list)
    faults: list[dict[str, Any]] = field(default_factory=list)
    drops_total: int | None = None
    drops_per_topic: dict[str, int] = field(default_factory=dict)
    recorder: dict[str, Any] | None = None
    """The recorder's last ``recorder/stats``: what it dropped or could not serialise."""
    recorder_errors: list[dict[str, Any]] = field(default_factory=list)
    run_summary: dict[str, Any] | None = None
    planned: dict[str, float] = field(default_factory=dict)
    """The (last) plan's distance_flown_m, distance_rolled_m, energy_j and segment count."""
    warnings: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def to_json(self) -> str:
        d = asdict(self)
        d["duration_s"] = self.duration_s
        return json.dumps(d, indent=2)

    def lines(self) -> list[str]:
        out = [f"file:      {self.path} ({self.size_bytes / 1e6:.1f} MB)"]
        if not self.finished:
            out.append("status:    NOT FINISHED (no summary/index) — see `pipebot-log recover`")
        sw = self.software or "unknown software"
        out.append(
            f"software:  {sw} {self.version or '?'}  config digest {self.config_digest or '?'}"
        )
        if self.scenario:
            out.append(f"scenario:  {self.scenario}")
        if self.dry_run is not None:
            out.append(
                "dry run:   yes (the emulated robot, pipebot-hil)"
                if self.dry_run
                else "dry run:   no (the robot's own devices)"
            )
        if self.start_ns is not None:
            t0 = datetime.fromtimestamp(self.start_ns / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S")
            out.append(f"duration:  {fmt_duration(self.duration_s)} from {t0} UTC")
        out.append(
            f"messages:  {self.messages} on {len(self.topics)} topics in {self.chunks} chunks"
        )
        if self.run_summary is not None:
            s = self.run_summary
            pl = self.planned

            def vs(key: str, fmt: str) -> str:
                return f" (plan {pl[key]:{fmt}})" if key in pl else ""

            out.append(
                f"result:    {'success' if s.get('success') else 'FAILED'} — "
                f"{s.get('reason', '')}; flown {s.get('distance_flown_m', 0):.1f} m"
                f"{vs('distance_flown_m', '.1f')}, rolled {s.get('distance_rolled_m', 0):.1f} m"
                f"{vs('distance_rolled_m', '.1f')}, energy {s.get('energy_j', 0):.0f} J"
                f"{vs('energy_j', '.0f')}"
            )
        elif self.planned:
            pl = self.planned
            out.append(
                f"plan:      {pl.get('segments', 0):.0f} segments, flown "
                f"{pl.get('distance_flown_m', 0):.1f} m, rolled "
                f"{pl.get('distance_rolled_m', 0):.1f} m, energy {pl.get('energy_j', 0):.0f} J "
                f"(no {SUMMARY_TOPIC}: the run did not end)"
            )
        if self.phases:
            first = self.phases[0]
            if first.mission_s is not None:
                origin = first.start_s - first.mission_s
                out.append(
                    f"mission:   clock starts {origin:.1f} s into the recording "
                    "(times below are since the recording's start)"
                )
            total = self.phases[0].total or len(self.phases)
            out.append(f"phases ({len(self.phases)} of {total}; numbered as on the console):")
            out.append(f"  {'#':>5}  {'start':>9}  {'duration':>9}  {'kind':<8} {'state':<8} name")
            for p in self.phases:
                dur = "-" if p.duration_s is None else f"{p.duration_s:.1f} s"
                num = f"{p.index + 1}/{total}"
                out.append(
                    f"  {num:>5}  {p.start_s:>7.1f} s  {dur:>9}  {p.kind:<8} {p.state:<8} {p.name}"
                )
        else:
            out.append(f"phases:    none (no {PHASE_TOPIC} messages)")
        if self.drops_total is None:
            out.append(f"drops:     no {DROPS_TOPIC} report")
        else:
            per = ", ".join(f"{k} {v}" for k, v in sorted(self.drops_per_topic.items()))
            out.append(f"drops:     {self.drops_total}" + (f" ({per})" if per else ""))
        if self.recorder is not None:
            r = self.recorder
            end = "" if r.get("final") else " (no final report: the recording was cut short)"
            out.append(
                f"recorder:  {r.get('written', 0)} written, {r.get('dropped', 0)} dropped, "
                f"{r.get('serialize_errors', 0)} not serialisable{end}"
            )
            for e in self.recorder_errors[:5]:
                out.append(
                    f"  not recorded: {e.get('topic')} {e.get('message_type')}: {e.get('error')}"
                )
        if self.faults:
            out.append(f"faults ({len(self.faults)}):")
            for f in self.faults:
                ph = f.get("phase")
                where = f"in phase {ph + 1}" if isinstance(ph, int) else "outside any phase"
                out.append(
                    f"  {f['log_t_s']:>7.1f} s  {f.get('kind')} {where} -> "
                    f"{f.get('safe_state')}  {f.get('detail', '')}".rstrip()
                )
        else:
            out.append("faults:    none")
        if self.defects:
            out.append(f"defects ({len(self.defects)}):")
            for d in self.defects:
                x, y, z = d.get("position_e", (0, 0, 0))
                out.append(
                    f"  {d['log_t_s']:>7.1f} s  {d.get('kind')} "
                    f"{d.get('size_m', 0) * 1000:.0f} mm on "
                    f"{d.get('array')} pipe {d.get('pipe')} at E ({x:.2f}, {y:.2f}, {z:.2f}) "
                    f"[{d.get('inspection_point')}]"
                )
        else:
            out.append("defects:   none")
        out.append("topics:")
        span_s = self.duration_s
        for topic in sorted(self.topics):
            n = self.topics[topic]
            rate = f"{n / span_s:8.1f} Hz" if span_s > 0 else " " * 11
            out.append(f"  {topic:<28} {n:>9} {rate}  {self.schemas.get(topic, '')}")
        out.extend(f"warning: {w}" for w in self.warnings)
        return out


def _float_or_none(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) else None


def _phases(rec: Recording, t0: int) -> list[PhaseRow]:
    rows: list[PhaseRow] = []
    open_rows: dict[int, PhaseRow] = {}
    for m in rec.messages([PHASE_TOPIC]):
        b = m.body
        idx = int(b.get("index", -1))
        t_s = (m.log_time_ns - t0) / 1e9
        if b.get("state") == "started":
            row = PhaseRow(
                idx,
                str(b.get("name", "")),
                str(b.get("kind", "")),
                t_s,
                None,
                "running",
                _float_or_none(b.get("elapsed_s")),
                int(b.get("total", 0)),
            )
            rows.append(row)
            open_rows[idx] = row
        else:
            row_or_none = open_rows.pop(idx, None)
            if row_or_none is None:  # an end without a start (the start was cut off)
                row_or_none = PhaseRow(
                    idx, str(b.get("name", "")), str(b.get("kind", "")), t_s, None, ""
                )
                row_or_none.total = int(b.get("total", 0))
                rows.append(row_or_none)
            else:
                row_or_none.duration_s = t_s - row_or_none.start_s
            row_or_none.state = str(b.get("state", ""))
    return rows


def info(path: Path) -> InfoReport:
    with Recording.open(path) as rec:
        report = InfoReport(str(path), path.stat().st_size, rec.summary is not None)
        meta = rec.metadata().get("pipebotd", {})
        report.software = meta.get("software", "")
        report.version = meta.get("version", "")
        report.config_digest = meta.get("config_digest", "")
        report.scenario = meta.get("scenario_name", "")
        report.started_utc = meta.get("started_utc", "")
        if meta.get("dry_run") in ("true", "false"):
            report.dry_run = meta["dry_run"] == "true"
        rng = rec.time_range_ns()
        if rng is not None:
            report.start_ns, report.end_ns = rng
        report.topics = rec.topic_counts()
        report.schemas = rec.schema_names()
        report.messages = sum(report.topics.values())
        if rec.summary is not None:
            report.chunks = len(rec.summary.chunk_indexes)
        t0 = report.start_ns or 0
        report.phases = _phases(rec, t0)
        for m in rec.messages([DEFECT_TOPIC, FAULT_TOPIC]):
            entry = dict(m.body)
            entry["log_t_s"] = (m.log_time_ns - t0) / 1e9
            (report.defects if m.topic == DEFECT_TOPIC else report.faults).append(entry)
        drops = rec.last(DROPS_TOPIC)
        if drops is not None:
            report.drops_total = int(drops.body.get("total", 0))
            report.drops_per_topic = mapping(drops.body.get("per_topic"))
        stats = rec.last(RECORDER_STATS_TOPIC)
        if stats is not None and isinstance(stats.body, dict):
            report.recorder = stats.body
        report.recorder_errors = [m.body for m in rec.messages([RECORDER_ERROR_TOPIC])]
        plan = rec.last(PLAN_TOPIC)
        if plan is not None and isinstance(plan.body, dict):
            for key in ("distance_flown_m", "distance_rolled_m", "energy_j"):
                if isinstance(plan.body.get(key), int | float):
                    report.planned[key] = float(plan.body[key])
            report.planned["segments"] = float(len(plan.body.get("segments") or []))
        summary = rec.last(SUMMARY_TOPIC)
        if summary is not None:
            report.run_summary = summary.body
            if report.drops_total is None:
                report.drops_total = int(summary.body.get("drops", 0))
        report.warnings = list(rec.warnings)
    return report
