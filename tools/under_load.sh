#!/usr/bin/env bash
# Run a command while CPU-bound processes compete for the cores (a busy machine):
#   tools/under_load.sh [-n N] COMMAND [ARG...]
# N (default 2, or $UNDER_LOAD_PROCS) busy loops at the same priority as the command;
# they are killed when the command ends, fails or is interrupted. Exit status: the command's.
set -u
n=${UNDER_LOAD_PROCS:-2}
if [ "${1:-}" = "-n" ]; then n=$2; shift 2; fi
if [ $# -eq 0 ]; then echo "usage: $0 [-n N] COMMAND [ARG...]" >&2; exit 2; fi
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
    for p in "${pids[@]}"; do wait "$p" 2>/dev/null; done
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
for ((i = 0; i < n; i++)); do
    python3 -c 'while True: pass' &
    pids+=($!)
done
echo "under_load: $n CPU-bound processes (pids ${pids[*]}) on $(nproc) cores; running: $*" >&2
"$@"
rc=$?
echo "under_load: $* exited $rc; load average $(cut -d' ' -f1-3 /proc/loadavg)" >&2
exit $rc
