#!/usr/bin/env bash
# The placement warning tells the truth: two threads on a rank that Open MPI binds to one core (plain mpirun -np 1)
# are warned about; the same rank given two cores (scripts/mpirun, which also binds each thread to its core) is
# not, although the runtime has bound the master thread to one core by the time the check runs.
# Usage: GRANULAR_BIN=... tests/placement_warning.sh   (needs 2 cores; skips with exit 77 on fewer)
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
bin=${GRANULAR_BIN:?set GRANULAR_BIN}
(($(env -u OMP_NUM_THREADS nproc) >= 2)) || { echo "fewer than 2 cores: nothing to tell apart"; exit 77; }
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMP_NUM_THREADS=2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
scene=(--set system.particles=4000 --set run.steps=5 --set analysis.enabled=false --set output.checkpoint_at_end=false)
env -u OMP_PROC_BIND -u OMP_PLACES mpirun -np 1 "$bin" run "${scene[@]}" --out "$work/a" 2>"$work/a.err" >/dev/null
grep -q "warning: 2 OpenMP threads per rank, but 1 rank(s)" "$work/a.err" ||
  { echo "FAIL: no warning for 2 threads on one core"; cat "$work/a.err"; exit 1; }
env -u OMP_PROC_BIND -u OMP_PLACES "$here/scripts/mpirun" -np 1 "$bin" run "${scene[@]}" --out "$work/b" 2>"$work/b.err" >/dev/null
if grep -q "warning: .* OpenMP threads per rank" "$work/b.err"; then
  echo "FAIL: a warning although scripts/mpirun gave the rank 2 cores"
  cat "$work/b.err"
  exit 1
fi
echo "ok: warned on one core, silent on two"
