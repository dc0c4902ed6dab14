"""Run ``pipebotd`` with the event loop's thread under cProfile, timed in thread CPU time.

cProfile profiles the thread that enables it only, and with ``time.thread_time`` as
its timer a function's figures are the CPU the main thread (the asyncio loop) spent
in it, not wall time: waiting in epoll or for a CPU on a busy machine costs nothing.
Profiling slows Python calls down (most for small, frequent ones), so read the
shares, not the absolute figures.

    python tools/bench/cprofile_daemon.py OUT.pstats -- --dry-run [pipebotd args]
    python -c "import pstats; pstats.Stats('OUT.pstats').sort_stats('tottime').print_stats(30)"
"""

from __future__ import annotations

import cProfile
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def main() -> int:
    out, sep, *rest = sys.argv[1:]
    if sep != "--":
        raise SystemExit(__doc__)
    from pipebotd.cli import main as cli_main

    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    try:
        return cli_main(rest)
    finally:
        prof.disable()
        prof.dump_stats(out)


if __name__ == "__main__":
    sys.exit(main())
