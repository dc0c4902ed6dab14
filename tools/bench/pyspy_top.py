"""Top functions of one thread from a ``py-spy record --threads --format raw`` profile.

py-spy's raw format is one collapsed stack per line, ``thread (TID);frame;…;leaf COUNT``,
outermost frame first. Without ``--idle`` a sample is taken only while the thread
runs, so ``COUNT / rate`` approximates its CPU seconds. Printed per function: *self*
(the leaf) and *total* (anywhere on the stack, counted once per stack), as a share of
the thread's samples.

    python tools/bench/pyspy_top.py PROFILE.txt [--thread TID] [--top 25] [--rate 200]
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from pathlib import Path

_THREAD = re.compile(r"^thread \((0x[0-9a-fA-F]+|\d+)\)")
_LINE = re.compile(r" \((.*?):\d+\)$")


def _function(frame: str) -> str:
    """``name (file.py:123)`` → ``name (file.py)``: one row per function, not per line."""
    return _LINE.sub(r" (\1)", frame)


def parse(text: str) -> dict[str, list[tuple[list[str], int]]]:
    """``{thread: [(frames outermost first, count)]}``."""
    out: dict[str, list[tuple[list[str], int]]] = {}
    for line in text.splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        frames = stack.split(";")
        m = _THREAD.match(frames[0])
        thread = m.group(1) if m else "?"
        if m:
            frames = frames[1:]
        out.setdefault(thread, []).append(([_function(f) for f in frames], int(count)))
    return out


def summarise(text: str, thread: int | str | None = None, top: int = 25, rate: float = 200) -> str:
    threads = parse(text)
    if not threads:
        return "(empty profile)"
    totals = {t: sum(c for _, c in s) for t, s in threads.items()}
    lines = ["samples per thread: " + ", ".join(f"{t}: {n}" for t, n in totals.items())]
    key = str(thread) if thread is not None else max(totals, key=lambda t: totals[t])
    stacks = threads.get(key)
    if not stacks:
        return "\n".join([*lines, f"(no samples for thread {key})"])
    n = totals[key]
    self_c: Counter[str] = Counter()
    total_c: Counter[str] = Counter()
    for frames, c in stacks:
        if frames:
            self_c[frames[-1]] += c
        for f in set(frames):
            total_c[f] += c
    lines.append(f"thread {key}: {n} samples ≈ {n / rate:.1f} CPU s at {rate:g} Hz")
    lines.append(f"  top {top} by self:")
    for f, c in self_c.most_common(top):
        lines.append(f"    {100.0 * c / n:5.1f} %  self  {f}")
    lines.append(f"  top {top} by total (inclusive):")
    for f, c in total_c.most_common(top):
        lines.append(f"    {100.0 * c / n:5.1f} %  total {f}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("profile", type=Path)
    ap.add_argument("--thread", default=None, help="TID (default: the thread with most samples)")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--rate", type=float, default=200.0)
    args = ap.parse_args()
    print(summarise(args.profile.read_text(), args.thread, args.top, args.rate))
    return 0


if __name__ == "__main__":
    sys.exit(main())
