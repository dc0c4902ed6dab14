"""``pipebot-log bench``: the arm benchmarks of [37] from a recorded run (Tables 4 and 5).

Trajectory accuracy (Table 4): from the ``arm/tcp`` samples of the tracked
trajectories (segment ``benchmark`` or ``contour``), AT is the RMS of the TCP
position error |reference − FK(measured joints)| and ρ_AT = AT / L, with L the
arm length (upper arm + forearm from the recording's config, 0.5 m when the
recording has none). The amplitude A and period T of each trajectory are
estimated from its reference. Accumulated on the fly: the file is streamed once.

Lift load (Table 5): taken from ``arm/lift_load`` messages where the run holds
them; otherwise the report says that this run has none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipebot_log.reading import Recording

TCP_TOPIC = "arm/tcp"
LIFT_LOAD_TOPIC = "arm/lift_load"
TRACKED_SEGMENTS = ("benchmark", "contour")
DEFAULT_ARM_LENGTH_M = 0.5


@dataclass
class Trajectory:
    """One tracked trajectory: a run of samples of one segment at one inspection point."""

    segment: str
    inspection_point: str | None
    samples: int = 0
    sum_sq_m2: float = 0.0
    sum_m: float = 0.0
    max_m: float = 0.0
    t_max_s: float = 0.0
    ref_min: list[float] = field(default_factory=lambda: [math.inf] * 3)
    ref_max: list[float] = field(default_factory=lambda: [-math.inf] * 3)

    def add(self, t_s: float, ref: list[float], meas: list[float]) -> None:
        err = math.dist(ref, meas)
        self.samples += 1
        self.sum_sq_m2 += err * err
        self.sum_m += err
        self.max_m = max(self.max_m, err)
        self.t_max_s = max(self.t_max_s, t_s)
        for i in range(3):
            self.ref_min[i] = min(self.ref_min[i], ref[i])
            self.ref_max[i] = max(self.ref_max[i], ref[i])

    @property
    def at_m(self) -> float:
        return math.sqrt(self.sum_sq_m2 / self.samples) if self.samples else math.nan

    @property
    def mean_m(self) -> float:
        return self.sum_m / self.samples if self.samples else math.nan

    @property
    def amplitude_m(self) -> float:
        """Half the largest extent of the reference along an axis of {0}."""
        return max((hi - lo) / 2 for lo, hi in zip(self.ref_min, self.ref_max, strict=True))


@dataclass
class BenchReport:
    arm_length_m: float
    arm_length_source: str
    trajectories: list[Trajectory]
    lift_load: list[dict[str, Any]]
    tcp_samples: int

    @property
    def overall(self) -> Trajectory | None:
        if not self.trajectories:
            return None
        tot = Trajectory("all", None)
        for tr in self.trajectories:
            tot.samples += tr.samples
            tot.sum_sq_m2 += tr.sum_sq_m2
            tot.sum_m += tr.sum_m
            tot.max_m = max(tot.max_m, tr.max_m)
        return tot

    def rho_at(self, tr: Trajectory) -> float:
        return tr.at_m / self.arm_length_m

    def lines(self) -> list[str]:
        out = ["Trajectory accuracy benchmark (Table 4; AT = RMS TCP error, ρ_AT = AT/L)"]
        out.append(f"  L = {self.arm_length_m * 1000:.0f} mm ({self.arm_length_source})")
        if not self.trajectories:
            out.append(
                f"  not in this run: no {TCP_TOPIC} samples of segment "
                f"{' or '.join(TRACKED_SEGMENTS)} ({self.tcp_samples} {TCP_TOPIC} samples in all)"
            )
        else:
            out.append(
                f"  {'trajectory':<22} {'n':>6} {'A [mm]':>7} {'T [s]':>6} {'AT [mm]':>8} "
                f"{'mean [mm]':>9} {'max [mm]':>8} {'ρ_AT':>7}"
            )
            rows = [*self.trajectories]
            overall = self.overall
            for tr in rows:
                name = f"{tr.segment}@{tr.inspection_point or '-'}"
                out.append(
                    f"  {name:<22} {tr.samples:>6} {tr.amplitude_m * 1000:>7.0f} "
                    f"{tr.t_max_s:>6.1f} "
                    f"{tr.at_m * 1000:>8.1f} {tr.mean_m * 1000:>9.1f} {tr.max_m * 1000:>8.1f} "
                    f"{self.rho_at(tr):>7.3f}"
                )
            if overall is not None and len(rows) > 1:
                out.append(
                    f"  {'all':<22} {overall.samples:>6} {'':>7} {'':>6} "
                    f"{overall.at_m * 1000:>8.1f} "
                    f"{overall.mean_m * 1000:>9.1f} {overall.max_m * 1000:>8.1f} "
                    f"{self.rho_at(overall):>7.3f}"
                )
        out.append("Lift load benchmark (Table 5)")
        if not self.lift_load:
            out.append(f"  not in this run (no {LIFT_LOAD_TOPIC} messages)")
        else:
            keys: dict[str, None] = {}
            for row in self.lift_load:
                keys.update(dict.fromkeys(row))
            out.append("  " + "  ".join(f"{k:>12}" for k in keys))
            for row in self.lift_load:
                out.append("  " + "  ".join(f"{_cell(row.get(k)):>12}" for k in keys))
        return out


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return "" if v is None else str(v)


def arm_length(rec: Recording) -> tuple[float, str]:
    cfg = rec.pipebotd_config()
    if cfg is not None:
        arm = cfg.get("arm_control") or {}
        try:
            length = float(arm["upper_arm_m"]) + float(arm["forearm_m"])
            return length, "upper arm + forearm from the recording's config"
        except (KeyError, TypeError, ValueError):
            pass
    return DEFAULT_ARM_LENGTH_M, "default: the recording holds no arm lengths"


def bench(path: Path) -> BenchReport:
    with Recording.open(path) as rec:
        length, source = arm_length(rec)
        trajectories: list[Trajectory] = []
        current: Trajectory | None = None
        last_t = math.inf
        n = 0
        for m in rec.messages([TCP_TOPIC]):
            n += 1
            b = m.body
            seg = b.get("segment")
            if seg not in TRACKED_SEGMENTS:
                current = None
                continue
            t_s = float(b.get("t_s", 0.0))
            ip = b.get("inspection_point")
            # a new trajectory when the segment or point changes or its clock restarts
            if (
                current is None
                or current.segment != seg
                or current.inspection_point != ip
                or t_s < last_t
            ):
                current = Trajectory(seg, ip)
                trajectories.append(current)
            last_t = t_s
            current.add(t_s, b["reference_0"], b["measured_0"])
        lift = [dict(m.body) for m in rec.messages([LIFT_LOAD_TOPIC])]
    return BenchReport(length, source, trajectories, lift, n)
