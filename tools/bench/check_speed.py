"""Benchmark: `pipebot-log check` against a raw read of the same recording.

The baseline, measured in the same run on the same file, is the least any reader of
the recording does: the mcap reader iterating every message and ``json.loads`` of each
body. ``check`` does that and more (its own record walk, CRCs, the summary's counts,
and every message validated against its channel's schema). Both are timed on a real
recording and on a 10× replica of it (the same messages written ten times back to
back, shifted in time, in zstd chunks of the recorder's configured 1 MiB; the daemon's
own chunks are smaller, as it closes one every second), each the best of
``--repeat`` runs, as CPU time of this process (the machine is shared; wall time is
printed too, and is noisier).

    python tools/bench/check_speed.py [RECORDING] [--copies 10] [--repeat 3]

RECORDING defaults to the newest ``recordings/pipebotd-*.mcap`` (``make dry-run``).
Target (issue 13): check ≤ 2× the raw read.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "tools")]

from mcap.reader import make_reader  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402
from pipebot_log.check import check  # noqa: E402


def raw_read(path: Path) -> int:
    n = 0
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages():
            json.loads(message.data)
            n += 1
    return n


def replicate(src: Path, dst: Path, copies: int) -> None:
    """``copies`` times the messages of ``src``, back to back in log time, into ``dst``."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        span = summary.statistics.message_end_time - summary.statistics.message_start_time + 1
        messages = [
            (m.channel_id, m.log_time, m.publish_time, m.data, m.sequence)
            for _, _, m in reader.iter_messages()
        ]
        with open(dst, "wb") as out:
            w = Writer(out, chunk_size=1 << 20, compression=CompressionType.ZSTD)
            w.start(profile="", library="pipebotd check_speed bench")
            sid = {
                s.id: w.register_schema(s.name, s.encoding, s.data)
                for s in summary.schemas.values()
            }
            cid = {
                c.id: w.register_channel(c.topic, c.message_encoding, sid[c.schema_id])
                for c in summary.channels.values()
            }
            for k in range(copies):
                for ch, log_t, pub_t, data, seq in messages:
                    w.add_message(cid[ch], log_t + k * span, data, pub_t + k * span, sequence=seq)
            w.finish()


def timed(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Best CPU and best wall time of ``repeat`` calls."""
    cpu, wall = [], []
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return min(cpu), min(wall)


def newest_recording() -> Path | None:
    found = sorted((ROOT / "recordings").glob("pipebotd-*.mcap"), key=lambda p: p.stat().st_mtime)
    return found[-1] if found else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", nargs="?", type=Path)
    ap.add_argument("--copies", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    src = args.recording or newest_recording()
    if src is None:
        print("no recording: run `make dry-run` or name one", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / f"x{args.copies}.mcap"
        replicate(src, big, args.copies)
        worst = 0.0
        for label, path in ((src.name, src), (f"{args.copies}× replica", big)):
            rep = check(path)
            n = raw_read(path)
            raw_cpu, raw_wall = timed(lambda p=path: raw_read(p), args.repeat)
            chk_cpu, chk_wall = timed(lambda p=path: check(p), args.repeat)
            ratio = chk_cpu / raw_cpu
            worst = max(worst, ratio)
            size = path.stat().st_size / 1e6
            print(
                f"{label}: {n} messages, {size:.1f} MB, check {'OK' if rep.ok else 'FAILED'}\n"
                f"  raw read (mcap reader + json.loads): {raw_cpu:.3f} s CPU "
                f"({raw_wall:.3f} s wall)\n"
                f"  pipebot-log check:                   {chk_cpu:.3f} s CPU "
                f"({chk_wall:.3f} s wall)\n"
                f"  ratio check / raw read: {ratio:.2f}× CPU ({chk_wall / raw_wall:.2f}× wall)"
            )
    print(f"worst ratio {worst:.2f}× (target ≤ 2×): {'met' if worst <= 2.0 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
