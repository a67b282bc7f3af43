#!/usr/bin/env bash
# A chain of allocations run locally by the job script itself (no scheduler): each link is stopped by SIGUSR1,
# checkpoints, and the next link restarts from the newest checkpoint; the chain must end bitwise where an
# unbroken run of the same scene ends (report.json state_hash).
#
# Usage: tests/chain_local.sh MODE SCRIPT GRANULAR [WORKDIR]
#   MODE hook:   exactly two links. Link 1 is stopped at a known step by the engine's test hook
#                (GRANULAR_TEST_HOOKS=signal_at_step=STEP, an absolute step, so link 2 runs through to the end).
#   MODE signal: a real SIGUSR1 sent by the job script's timer (CHAIN_LOCAL_SECONDS, sized from the unbroken run:
#                start-up plus half its step loop) to mpirun, which forwards it to the ranks, as Slurm's --signal=B:USR1@T does; at least two
#                links, as many as the timer makes.
#   SCRIPT: jobscripts/slurm/chain.sbatch or jobscripts/pbs/chain.pbs.
set -uo pipefail
mode=${1:?usage: chain_local.sh hook|signal SCRIPT GRANULAR [WORKDIR]}
script=${2:?chain script}
bin=${3:?granular binary}
work=${4:-$(mktemp -d)}
here=$(cd "$(dirname "$0")" && pwd)
rm -rf "$work"
mkdir -p "$work"

np=2
case $mode in
  hook) steps=3000 ;;
  signal) steps=${CHAIN_TEST_STEPS:-8000} ;;
  *)
    echo "unknown mode $mode" >&2
    exit 2
    ;;
esac
# a small scene that still migrates particles between the two slabs; analysis on at a few times so that the
# series and the analysis state cross the restart too
particles=4096
kv="system.particles=$particles run.steps=$steps analysis.samples=12 analysis.growth_start=0.05 output.checkpoint_at_end=true"
# shellcheck source=SCRIPTDIR/check_lib.sh
source "$here/check_lib.sh"

# the unbroken run, same ranks and threads (each sizing round replaces the last one's: --overwrite). In signal
# mode it also sizes the timer: its step loop must last at least 4 s (more steps, then more particles, on a fast
# machine), and the timer fires after the start-up time plus half the loop, so the first link is cut near the
# middle and there are two or three links. (With 2 s, the timer's rounding up to whole seconds and a link that
# started faster than the unbroken run let the first link finish before the signal.)
while :; do
  sets=()
  for s in $kv; do sets+=(--set "$s"); done
  t0=$(date +%s%N)
  OMP_NUM_THREADS=1 "$here/../scripts/mpirun" -np "$np" "$bin" run "${sets[@]}" --quiet --overwrite --out "$work/full" \
    > "$work/full.log" 2>&1 || {
    echo "FAIL: the unbroken run (see $work/full.log)"
    cat "$work/full.log"
    exit 1
  }
  elapsed=$(awk -v a="$t0" -v b="$(date +%s%N)" 'BEGIN { print (b - a) / 1e9 }')
  loop=$(sed -n 's/.*"wall_seconds": \([0-9.e+-]*\).*/\1/p' "$work/full/report.json")
  [[ $mode == signal && $(awk -v l="$loop" 'BEGIN { print (l < 4) }') == 1 ]] || break
  # longer first, then (past 200000 steps, t = 80) larger, up to a few seconds of loop on any machine
  if ((steps < 200000)); then
    steps=$((steps * 3))
  elif ((particles < 300000)); then
    particles=$((particles * 3))
  else
    break
  fi
  kv="system.particles=$particles run.steps=$steps analysis.samples=12 analysis.growth_start=0.05 output.checkpoint_at_end=true"
done
full=$(hash_of "$work/full")
limit=$(awk -v e="$elapsed" -v l="$loop" 'BEGIN { t = (e - l) + l / 2; t = int(t + 0.999); print (t < 2 ? 2 : t) }')
echo "unbroken run: $particles particles, $steps steps, ${elapsed} s (step loop ${loop} s); timer ${limit} s"

env_extra=()
if [[ $mode == hook ]]; then
  # link 1 stops at step 1234 (the hook), link 2 starts there and is not stopped again
  env_extra=(GRANULAR_TEST_HOOKS=signal_at_step=1234 CHAIN_LOCAL_SECONDS=0)
else
  env_extra=(CHAIN_LOCAL_SECONDS="${CHAIN_TEST_SECONDS:-$limit}")
fi
rc=0
env GRANULAR_BIN="$bin" CHAIN_OUT="$work/chain" CHAIN_NP=$np CHAIN_THREADS=1 CHAIN_MAX_LINKS=20 CHAIN_SET="$kv" \
  "${env_extra[@]}" "$script" > "$work/chain.log" 2>&1 || rc=$?
cat "$work/chain.log"
links=$(grep -c 'local link [0-9]* ' "$work/chain.log")
check "the chain script exits 0 (got $rc)" "[[ $rc -eq 0 ]]"
check "the chain wrote CHAIN_DONE" "[[ -f '$work/chain/CHAIN_DONE' ]]"
if [[ $mode == hook ]]; then
  check "exactly two links ($links)" "[[ $links -eq 2 ]]"
  check "link 2 restarted from the signal's checkpoint" "grep -q 'restarting from .*checkpoint_0000001234.h5' '$work/chain.log'"
else
  check "at least two links ($links)" "[[ $links -ge 2 ]]"
  check "a link was stopped by the forwarded SIGUSR1" "grep -q 'restarting from .*checkpoint_' '$work/chain.log'"
fi
check "the last link ended at t_end" "grep -q '\"stop_reason\": \"t_end\"' '$work/chain/report.json'"
check "the chain ends bitwise where the unbroken run ends ($(hash_of "$work/chain") vs $full)" \
  "[[ -n '$full' && '$(hash_of "$work/chain")' == '$full' ]]"
check "the chain's series.csv is the unbroken run's, row for row" "cmp -s '$work/full/series.csv' '$work/chain/series.csv'"
# the fits read the whole series, the earlier links' rows included: the same numbers as the unbroken run's
same_fits=0
"${PYTHON:-python3}" - "$work/full/report.json" "$work/chain/report.json" << 'PY' && same_fits=1
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
sys.exit(0 if all(a.get(k) == b.get(k) and a.get(k) for k in ("fit", "growth")) else 1)
PY
check "the chain's energy and growth fits are the unbroken run's" "[[ $same_fits -eq 1 ]]"
checks_done "chain_local $mode ($links links)" "$work" "${4:-}"
