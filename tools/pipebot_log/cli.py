"""``pipebot-log``: review pipebotd's MCAP recordings.

  pipebot-log info FILE [--json]                   the run at a glance (summary and indexes only)
  pipebot-log plot FILE --out DIR [--only NAME...] the figures of §V as PNG files
  pipebot-log export FILE --topic T [--format csv|jsonl] [--out FILE]
  pipebot-log check FILE                           integrity: CRCs, schemas, every message valid
  pipebot-log bench FILE                           arm benchmarks: AT, ρ_AT (Table 4), lift load
  pipebot-log recover FILE [--out FILE]            make a killed recording readable again

Exit codes: 0 ok, 1 check found problems, 2 the file could not be read or the usage was wrong.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipebot_log.reading import RecordingError


def _exists(path: Path) -> bool:
    if not path.exists():
        print(f"pipebot-log: {path}: no such file", file=sys.stderr)
        return False
    return True


def _cmd_recover(args: argparse.Namespace) -> int:
    from pipebot_log.recover import recover

    if not _exists(args.file):
        return 2
    report = recover(args.file, args.out)
    for line in report.lines():
        print(line)
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from pipebot_log.info import info

    if not _exists(args.file):
        return 2
    report = info(args.file)
    if args.json:
        print(report.to_json())
    else:
        print("\n".join(report.lines()))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from pipebot_log.plot import FIGURES, plot

    if not _exists(args.file):
        return 2
    unknown = [n for n in args.only or [] if n not in FIGURES]
    if unknown:
        print(
            f"pipebot-log plot: unknown figure(s) {unknown}; known: {list(FIGURES)}",
            file=sys.stderr,
        )
        return 2
    result = plot(args.file, args.out, only=args.only, max_points=args.max_points)
    print("\n".join(result.lines()))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from pipebot_log.export import export

    if not _exists(args.file):
        return 2
    if args.out is None:
        n = export(args.file, args.topic, sys.stdout, args.format)
    else:
        with open(args.out, "w", newline="") as out:
            n = export(args.file, args.topic, out, args.format)
        print(f"wrote {n} {args.topic} messages to {args.out}", file=sys.stderr)
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from pipebot_log.check import check

    if not _exists(args.file):
        return 2
    report = check(args.file, max_examples=args.max_examples)
    print("\n".join(report.lines()))
    return 0 if report.ok else 1


def _cmd_bench(args: argparse.Namespace) -> int:
    from pipebot_log.armbench import bench

    if not _exists(args.file):
        return 2
    print("\n".join(bench(args.file).lines()))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pipebot-log",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)

    i = sub.add_parser("info", help="the run at a glance: phases, counts, drops, faults, defects")
    i.add_argument("file", type=Path)
    i.add_argument("--json", action="store_true", help="print the report as JSON")
    i.set_defaults(func=_cmd_info)

    pl = sub.add_parser("plot", help="PNG figures of §V (Fig. 14, 27/29, 28, 31, loop lag)")
    pl.add_argument("file", type=Path)
    pl.add_argument("--out", type=Path, required=True, help="directory for the PNG files")
    pl.add_argument(
        "--only",
        nargs="+",
        default=None,
        help="figures to draw: path pose end_effector base_path loop_lag",
    )
    pl.add_argument(
        "--max-points",
        type=int,
        default=20_000,
        help="points kept per time series (evenly thinned beyond; default 20000)",
    )
    pl.set_defaults(func=_cmd_plot)

    e = sub.add_parser("export", help="one topic out as CSV (flattened) or JSON lines")
    e.add_argument("file", type=Path)
    e.add_argument("--topic", required=True)
    e.add_argument("--format", choices=("csv", "jsonl"), default="csv")
    e.add_argument("--out", type=Path, default=None, help="output file (default: standard output)")
    e.set_defaults(func=_cmd_export)

    c = sub.add_parser("check", help="integrity: readable, chunk CRCs, schemas, valid messages")
    c.add_argument("file", type=Path)
    c.add_argument(
        "--max-examples", type=int, default=3, help="invalid messages shown per channel (default 3)"
    )
    c.set_defaults(func=_cmd_check)

    b = sub.add_parser(
        "bench", help="arm benchmarks of [37]: AT, ρ_AT (Table 4), lift load (Table 5)"
    )
    b.add_argument("file", type=Path)
    b.set_defaults(func=_cmd_bench)

    r = sub.add_parser("recover", help="make a killed recording readable again")
    r.add_argument("file", type=Path)
    r.add_argument(
        "--out", type=Path, default=None, help="output file (default FILE.recovered.mcap)"
    )
    r.set_defaults(func=_cmd_recover)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        rc: int = args.func(args)
    except RecordingError as exc:
        print(f"pipebot-log: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    return rc


if __name__ == "__main__":
    sys.exit(main())
