#!/usr/bin/env bash
# A run stopped by SIGUSR1 (what Slurm's --signal sends) checkpoints and exits 0; continued from that checkpoint on
# another decomposition it ends bitwise where an unbroken run ends. A run stopped by its wall-time budget does
# the same. Usage: tests/signal_restart.sh path/to/granular
set -uo pipefail
bin=$1
here=$(cd "$(dirname "$0")" && pwd)
mpirun=("$here/../scripts/mpirun")
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
scene=(--set system.particles=4000 --set system.volume_fraction=0.1 --set run.steps=30000 --set analysis.samples=12)
# shellcheck disable=SC2317  # called through eval in check
field() { sed -n "s/.*\"$2\": \"\{0,1\}\([^\",]*\)\"\{0,1\},\{0,1\}$/\1/p" "$1/report.json" | head -n 1; }
# shellcheck source=SCRIPTDIR/check_lib.sh
source "$here/check_lib.sh"

OMP_NUM_THREADS=1 "${mpirun[@]}" -np 2 "$bin" run "${scene[@]}" --quiet --out "$tmp/full" || fail=1
full=$(hash_of "$tmp/full")

# a real SIGUSR1 from outside, once the run is under way: checkpoint, exit 0, say so
OMP_NUM_THREADS=1 "${mpirun[@]}" -np 2 "$bin" run "${scene[@]}" --set run.steps=10000000 --quiet --out "$tmp/kill" &
pid=$!
for _ in $(seq 600); do
  [[ -f $tmp/kill/series.csv && $(wc -l <"$tmp/kill/series.csv") -ge 4 ]] && break
  sleep 0.1
done
kill -USR1 "$pid"
wait "$pid"
rc=$?
check "SIGUSR1 stop exits 0 (got $rc)" "[[ $rc -eq 0 && \$(field '$tmp/kill' stop_reason) == signal ]]"
check "a checkpoint was written on the signal" "ls '$tmp'/kill/checkpoints/checkpoint_*.h5 >/dev/null 2>&1"

# the same stop at a known step (test hook: rank 0 sees the signal at step 12345), on 2 ranks x 1 thread
OMP_NUM_THREADS=1 "${mpirun[@]}" -np 2 "$bin" run "${scene[@]}" --test-hook signal_at_step=12345 --quiet --out "$tmp/sig"
rc=$?
check "signal stop exits 0 (got $rc)" "[[ $rc -eq 0 && \$(field '$tmp/sig' stop_reason) == signal ]]"
check "stopped at the signal's step" "[[ \$(field '$tmp/sig' steps_this_run) -eq 12345 && -f '$tmp'/sig/checkpoints/checkpoint_0000012345.h5 ]]"
# continue on 3 ranks x 2 threads
OMP_NUM_THREADS=2 "${mpirun[@]}" -np 3 "$bin" run --restart "$tmp/sig/checkpoints" --quiet --out "$tmp/sig" || fail=1
check "restart on 3x2 ends bitwise where the unbroken 2x1 run ends" "[[ '$(hash_of "$tmp/sig")' == '$full' && -n '$full' ]]"

# stopped by its wall-time budget, continued on 1 rank. A cadence checkpoint every 3000 steps, each held 0.25 s
# (test hook), makes the run outlast its 1 s budget on a machine of any speed.
OMP_NUM_THREADS=1 "${mpirun[@]}" -np 2 "$bin" run "${scene[@]}" --set output.walltime=1 --set output.checkpoint_steps=3000 \
  --test-hook stall_checkpoint_write=0.25 --quiet --out "$tmp/wall"
rc=$?
check "wall-time stop exits 0 (got $rc)" "[[ $rc -eq 0 && \$(field '$tmp/wall' stop_reason) == walltime ]]"
# the budget is an output setting carried by the checkpoint's scene: lift it for the last link
OMP_NUM_THREADS=1 "$bin" run --restart "$tmp/wall/checkpoints" --set output.walltime=0 --set output.checkpoint_steps=0 \
  --quiet --out "$tmp/wall" || fail=1
check "restart on 1x1 ends bitwise where the unbroken run ends" "[[ '$(hash_of "$tmp/wall")' == '$full' ]]"
rows=$(($(wc -l <"$tmp/wall/series.csv") - 1))
full_rows=$(($(wc -l <"$tmp/full/series.csv") - 1))
check "the continued series.csv has the unbroken run's rows ($rows vs $full_rows)" "[[ $rows -eq $full_rows ]]"
[[ $fail -eq 0 ]] && echo "signal_restart: 9 passed, 0 failed" || echo "signal_restart: failed"
exit $fail
