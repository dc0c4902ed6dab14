"""``pipebot-log``: review pipebotd's MCAP recordings."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipebot_log.recover import recover


def _cmd_recover(args: argparse.Namespace) -> int:
    src: Path = args.file
    if not src.exists():
        print(f"pipebot-log: {src}: no such file", file=sys.stderr)
        return 2
    report = recover(src, args.out)
    for line in report.lines():
        print(line)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pipebot-log", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("recover", help="make a killed recording readable again")
    r.add_argument("file", type=Path)
    r.add_argument(
        "--out", type=Path, default=None, help="output file (default FILE.recovered.mcap)"
    )
    r.set_defaults(func=_cmd_recover)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    rc: int = args.func(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
