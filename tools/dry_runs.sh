#!/usr/bin/env bash
# N paper dry-runs in a row (default 5), each outcome on one line, exit 1 if any failed:
#   tools/dry_runs.sh [N]        (make dry-run-under-load runs it under tools/under_load.sh)
set -u
n=${1:-5}
bin=${BIN:-.venv/bin}
dir=$(mktemp -d -t pipebot-dry-runs-XXXXXX)
ok=0
for ((i = 1; i <= n; i++)); do
    out="$dir/run-$i"
    mkdir -p "$out"
    start=$(date +%s)
    "$bin/pipebotd" --dry-run --record-dir "$out" --summary-json "$out/summary.json" \
        >"$out/console.txt" 2>&1
    rc=$?
    line=$(grep -E "^== mission|^pipebotd: |mission FAILED" "$out/console.txt" | head -2 | tr '\n' ' ')
    echo "dry-run $i/$n: exit $rc in $(($(date +%s) - start)) s: ${line:-(no outcome line; see $out/console.txt)}"
    [ $rc -eq 0 ] && ok=$((ok + 1))
done
echo "dry-runs: $ok of $n succeeded (consoles and recordings in $dir)"
[ $ok -eq "$n" ]
