#!/usr/bin/env bash
# The committed paper-size results are this code's: the first 500 steps of scenes/fig145_paper.toml, run again here
# (1 rank, stopped at step 500 by the engine's test hook, which leaves the scene and its sample times as they are),
# give the same series.csv rows, every column as text, as docs/results/fig145_paper/series.csv, which came from the
# full run to t = 1000 (made in links, on 1 rank x 2 threads). At least 10 rows must match.
#
# Usage: tests/paper_first_rows.sh GRANULAR PYTHON [WORKDIR]
set -uo pipefail
bin=${1:?usage: paper_first_rows.sh GRANULAR PYTHON [WORKDIR]}
py=${2:?python3}
work=${3:-$(mktemp -d)}
here=$(cd "$(dirname "$0")/.." && pwd)
ref=$here/docs/results/fig145_paper/series.csv
rm -rf "$work"
mkdir -p "$work"
GRANULAR_TEST_HOOKS=signal_at_step=500 OMP_NUM_THREADS=${OMP_NUM_THREADS:-2} "$here/scripts/mpirun" -np 1 "$bin" \
  run "$here/scenes/fig145_paper.toml" --out "$work/run" --quiet --set analysis.fields=false \
  --set analysis.snapshot=false > "$work/run.log" 2>&1 || {
  echo "FAIL: the run failed (see $work/run.log)"
  tail -5 "$work/run.log"
  exit 1
}
rm -rf "$work/run/checkpoints"  # the stop wrote one: 70 MB that nothing here reads
out=$("$py" "$here/scripts/compare_series.py" "$ref" "$work/run/series.csv")
rc=$?
echo "$out"
rows=$(sed -n 's/^same: \([0-9]*\) rows.*/\1/p' <<< "$out")
if ((rc == 0)) && [[ -n $rows ]] && ((rows >= 10)); then
  echo "paper_first_rows: passed ($rows rows)"
  [[ -z ${3:-} ]] && rm -rf "$work"
  exit 0
fi
echo "paper_first_rows: failed (outputs in $work)"
exit 1
