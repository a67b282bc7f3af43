#!/usr/bin/env bash
# Fault suite: the real binary against what goes wrong in practice. Each case names what it checks; a case fails
# on a wrong exit status, a missing or extra "error:" line, a message that does not name the problem, or a state
# that is not bitwise the unbroken run's (report.json state_hash, as tests/signal_restart.sh compares them).
# Usage: tests/fault_suite.sh path/to/granular path/to/write_test_checkpoint [disk_full]
#   disk_full: only the full-disk case, on a small tmpfs (exit 77, skipped, when not root or the mount fails)
set -uo pipefail
bin=$(realpath "$1")  # absolute: some cases run from another folder
writer=$(realpath "$2")
here=$(cd "$(dirname "$0")" && pwd)
mpirun=("$here/../scripts/mpirun")
tmp=$(mktemp -d)
mnt=
cleanup() {
  [[ -n $mnt ]] && umount "$mnt" 2> /dev/null
  rm -rf "$tmp"
}
trap cleanup EXIT
export OMP_NUM_THREADS=1
tiny=(--set system.particles=1000 --set run.t_end=0.05 --set analysis.enabled=false --quiet)
hash_of() { sed -n 's/.*"state_hash": "\([0-9a-f]*\)".*/\1/p' "$1/report.json" 2> /dev/null; }
last_ckpt() { sed -n 's/.*"last_checkpoint": "\([^"]*\)".*/\1/p' "$1/report.json" 2> /dev/null; }
pass=0
fail=0
ok() {
  pass=$((pass + 1))
  echo "ok: $1"
}
bad() {
  fail=$((fail + 1))
  echo "FAIL: $1"
  [[ -f $tmp/err ]] && sed 's/^/    /' "$tmp/err" | head -n 5
}
# expect NAME CODE PATTERN CMD...: exit CODE, exactly one error: line (for CODE != 0) matching PATTERN
expect() {
  local name=$1 code=$2 pattern=$3 rc nerr
  shift 3
  timeout 120 "$@" > "$tmp/out" 2> "$tmp/err"
  rc=$?
  nerr=$(grep -c '^error:' "$tmp/err")
  if [[ $rc -eq $code ]] && { [[ $code -eq 0 && $nerr -eq 0 ]] ||
    { [[ $nerr -eq 1 ]] && grep '^error:' "$tmp/err" | grep -Eq -- "$pattern"; }; }; then
    ok "$name"
  else
    bad "$name: exit $rc (want $code), $nerr error lines"
  fi
}
wait_for() {  # wait_for CONDITION: up to 30 s
  for _ in $(seq 300); do
    eval "$1" && return 0
    sleep 0.1
  done
  return 1
}

disk_full() {
  [[ $(id -u) -eq 0 ]] || { echo "skipped: not root (no tmpfs mount)"; exit 77; }
  mkdir -p "$tmp/small"
  mount -t tmpfs -o size=700k tmpfs "$tmp/small" 2> /dev/null || { echo "skipped: cannot mount a tmpfs"; exit 77; }
  mnt=$tmp/small
  # checkpoints of about 100 kB every 10 steps, all kept (output.keep = 1000), until the disk is full
  expect "a full disk ends the run with exit 4 and one error line" 4 "disk full|No space|write|fsync|cannot" \
    "$bin" run "${tiny[@]}" --set run.t_end=0.4 --set output.checkpoint_steps=10 --set output.keep=1000 --out "$mnt/run"
  local newest
  newest=$(find "$mnt/run/checkpoints" -name 'checkpoint_*.h5' | sort | tail -n 1)
  if [[ -z $(find "$mnt/run/checkpoints" -name '*.tmp') && -n $newest ]]; then
    ok "no temporary left, the newest complete checkpoint is kept ($(basename "$newest"))"
  else
    bad "the full disk left a temporary or no checkpoint"
  fi
  expect "the newest checkpoint on the full disk restarts elsewhere" 0 "" \
    "$bin" run --restart "$mnt/run" --set run.t_end=0.45 --quiet --out "$tmp/after_full"
  echo "fault suite (disk full): $pass passed, $fail failed"
  [[ $fail -eq 0 ]]
  exit
}
[[ ${3:-} == disk_full ]] && disk_full

# ---- fixtures: a finished tiny run (checkpoints at steps 50, 100 and 125), crafted checkpoints from it ---------
"$bin" run "${tiny[@]}" --set output.checkpoint_steps=50 --set output.keep=5 --out "$tmp/ref" > /dev/null 2>&1 ||
  { echo "could not make the reference run"; exit 1; }
ck=$tmp/ref/checkpoints/checkpoint_0000000125.h5
for spec in nan:position:17:0:nan inf:velocity:3:1:inf out:position:5:2:1e9 neg:position:8:0:-0.25; do
  name=${spec%%:*}
  "$writer" --out "$tmp/ck_$name" --from "$ck" --poison "${spec#*:}" > /dev/null ||
    { echo "could not write the $name checkpoint"; exit 1; }
done

# ---- a run owns its folder ----------------------------------------------------------------------------------
expect "a new run into a folder with another run's results is refused" 2 "holds another run's results.*--overwrite" \
  "$bin" run "${tiny[@]}" --out "$tmp/ref"
cp -r "$tmp/ref" "$tmp/longer"
"$bin" run --restart "$tmp/longer" --set run.t_end=0.1 --quiet --out "$tmp/longer" > /dev/null 2>&1
expect "--overwrite replaces an older, longer run" 0 "" "$bin" run "${tiny[@]}" --set output.keep=1 --overwrite \
  --out "$tmp/longer"
lc=$(last_ckpt "$tmp/longer")
if [[ -n $lc && -f $lc && $(find "$tmp/longer/checkpoints" -name 'checkpoint_*.h5' | wc -l) -eq 1 ]]; then
  ok "report.json's last_checkpoint exists and the older run's checkpoints are gone"
else
  bad "last_checkpoint '$lc' missing, or the old run's checkpoints left"
fi
expect "--restart DIR continues into its own folder" 0 "" \
  "$bin" run --restart "$tmp/longer" --set run.t_end=0.075 --quiet --out "$tmp/longer"
# shellcheck disable=SC2016  # the inner shell expands them
expect "--restart DIR without --out continues in DIR" 0 "" \
  bash -c 'cd "$1" && shift && exec "$@"' - "$tmp" "$bin" run --restart "$tmp/longer" --set run.t_end=0.1 --quiet
lc=$(last_ckpt "$tmp/longer")
if [[ $lc == */checkpoint_0000000250.h5 && -f $lc && ! -d $tmp/out ]]; then ok "it wrote there ($lc)"; else bad "it wrote '$lc'"; fi
cp -r "$tmp/ref" "$tmp/older"
expect "a restart from an older checkpoint into a folder with later ones is refused" 2 "past the restart's step 50" \
  "$bin" run --restart "$tmp/older/checkpoints/checkpoint_0000000050.h5" --set run.t_end=0.1 --quiet --out "$tmp/older"
expect "retention never removes the run's own checkpoints (restart with output.keep=1)" 0 "" \
  "$bin" run --restart "$tmp/older/checkpoints/checkpoint_0000000050.h5" --set run.t_end=0.1 --set output.keep=1 \
  --overwrite --quiet --out "$tmp/older"
lc=$(last_ckpt "$tmp/older")
if [[ $lc == */checkpoint_0000000250.h5 && -f $lc ]]; then ok "its last_checkpoint ($lc) exists"; else bad "last_checkpoint '$lc'"; fi

# two runs at once: the second is refused, naming the holder; the first goes on and stops cleanly
"$bin" run --set system.particles=1000 --set run.t_end=1e4 --set analysis.enabled=false --quiet --out "$tmp/busy" &
first=$!
wait_for "[[ -s '$tmp/busy/.lock' ]]"
expect "a second run into a folder in use is refused, naming the holder" 2 "in use by another run \(host .* pid $first" \
  "$bin" run "${tiny[@]}" --overwrite --out "$tmp/busy"
# the folder vanishes under the running first run: series.csv is written again, the stop checkpoint lands
wait_for "[[ -s '$tmp/busy/series.csv' ]]"
rm -rf "$tmp/busy"
sleep 1
kill -TERM "$first"
wait "$first"
rc=$?
if [[ $rc -eq 0 && -s $tmp/busy/series.csv && -f $(last_ckpt "$tmp/busy") ]]; then
  ok "the first run, its folder removed under it, stops on SIGTERM with exit 0, series.csv and checkpoint rewritten"
else
  bad "first run after its folder went: exit $rc, series $(ls "$tmp/busy" 2>&1)"
fi

# ---- memory admission ---------------------------------------------------------------------------------------
avail_kb=$(sed -n 's/^MemAvailable: *\([0-9]*\) kB/\1/p' /proc/meminfo)
if ((avail_kb < 100 * 1024 * 1024)); then
  expect "N = 1e9 is refused with the estimate, the limit and the largest N" 2 \
    "needs about .* GiB per rank.*more than the .* GiB.*at most about .* particles fit" \
    "$bin" run "${tiny[@]}" --set system.particles=1000000000 --out "$tmp/big"
else
  echo "skipped: N = 1e9 fits the $((avail_kb / 1048576)) GiB here"
fi
expect "N = 1e12 on 2 ranks is refused once" 2 "needs about .* GiB per rank.*at most about" \
  "${mpirun[@]}" -np 2 "$bin" run "${tiny[@]}" --set system.particles=1000000000000 --out "$tmp/huge"
[[ -e $tmp/big/report.json || -e $tmp/huge/report.json ]] && bad "an oversized run wrote a report"
# admitted, but the address space is capped below what it needs: the allocation fails, a clear exit 2 (not with
# AddressSanitizer, whose shadow memory alone exceeds any such cap)
if grep -q __asan_init "$bin"; then
  echo "skip: the allocation under ulimit -v (a sanitizer build)"
else
  expect "an allocation that fails anyway (ulimit -v) is exit 2 with one line" 2 "out of memory: a rank could not allocate" \
    bash -c 'ulimit -v 1500000 && exec "$@"' - "$bin" run "${tiny[@]}" --set system.particles=20000000 --out "$tmp/oom"
fi

# ---- values in checkpoints ----------------------------------------------------------------------------------
expect "a NaN position is refused, naming particle and field" 2 "particle 17: position\[0\] = nan is not finite" \
  "${mpirun[@]}" -np 2 "$bin" run --restart "$tmp/ck_nan" --set run.t_end=0.1 --quiet --out "$tmp/r_nan"
expect "an infinite velocity is refused" 2 "particle 3: velocity\[1\] = inf is not finite" \
  "$bin" run --restart "$tmp/ck_inf" --set run.t_end=0.1 --quiet --out "$tmp/r_inf"
expect "a position outside the box is refused" 2 "particle 5: position\[2\] = 1000000000 is outside the box" \
  "$bin" run --restart "$tmp/ck_out" --set run.t_end=0.1 --quiet --out "$tmp/r_out"
expect "a negative position is refused" 2 "particle 8: position\[0\] = -0.25 is outside the box \[0, " \
  "$bin" run --restart "$tmp/ck_neg" --set run.t_end=0.1 --quiet --out "$tmp/r_neg"

# ---- a corrupt newest checkpoint: the newest valid one, with a warning; the bits of the unbroken run -----------
"$bin" run "${tiny[@]}" --set run.t_end=0.1 --out "$tmp/unbroken" > /dev/null 2>&1
cp -r "$tmp/ref" "$tmp/corrupt"
size=$(stat -c %s "$ck")
printf 'X' | dd of="$tmp/corrupt/checkpoints/checkpoint_0000000125.h5" bs=1 seek=$((size - 200)) conv=notrunc 2> /dev/null
expect "a corrupt newest checkpoint is skipped" 0 "" \
  "$bin" run --restart "$tmp/corrupt" --set run.t_end=0.1 --quiet --out "$tmp/corrupt"
if grep -q "warning: checkpoint .*checkpoint_0000000125.h5: .*skipped" "$tmp/err" &&
  grep -q "restarting from .*checkpoint_0000000100.h5" "$tmp/err" &&
  [[ $(hash_of "$tmp/corrupt") == "$(hash_of "$tmp/unbroken")" && -n $(hash_of "$tmp/unbroken") ]]; then
  ok "the warning names the bad file, the restart from the older one ends bitwise on the unbroken run"
else
  bad "corrupt newest: warning or hash ($(hash_of "$tmp/corrupt") vs $(hash_of "$tmp/unbroken"))"
fi

# ---- kill -9 during a checkpoint write: the previous checkpoint restarts bitwise --------------------------------
# a checkpoint every 10 steps, each write held for 1 s half-way (test hook): once one checkpoint is whole and the
# next one's temporary exists, the kill lands inside that write
caught=0
rm -rf "$tmp/k9"
"$bin" run --test-hook stall_checkpoint_write=1 --set system.particles=8000 --set run.steps=100000 \
  --set analysis.enabled=false --set output.checkpoint_steps=10 --set output.keep=2 --quiet --out "$tmp/k9" \
  > /dev/null 2>&1 &
pid=$!
if wait_for "compgen -G '$tmp/k9/checkpoints/checkpoint_*.h5' > /dev/null && compgen -G '$tmp/k9/checkpoints/*.tmp' > /dev/null"; then
  kill -9 "$pid"
  wait "$pid" 2> /dev/null
  compgen -G "$tmp/k9/checkpoints/*.tmp" > /dev/null && caught=1
else
  kill -9 "$pid" 2> /dev/null
fi
if [[ $caught -eq 1 ]]; then ok "kill -9 landed inside a checkpoint write"; else bad "kill -9 never hit a write"; fi
newest=$(find "$tmp/k9/checkpoints" -name 'checkpoint_*.h5' | sort | tail -n 1)
s=$((10#$(basename "$newest" .h5 | sed 's/checkpoint_//')))
"$bin" run --set system.particles=8000 --set run.steps=$((s + 100)) --set analysis.enabled=false --quiet \
  --out "$tmp/k9_unbroken" > /dev/null 2>&1
expect "the run killed in a write restarts from the folder" 0 "" \
  "$bin" run --restart "$tmp/k9" --set run.steps=$((s + 100)) --set output.checkpoint_steps=0 --quiet --out "$tmp/k9"
if [[ $(hash_of "$tmp/k9") == "$(hash_of "$tmp/k9_unbroken")" && -n $(hash_of "$tmp/k9") ]]; then
  ok "after kill -9 at step $s the restart ends bitwise on the unbroken run"
else
  bad "kill -9 restart hash $(hash_of "$tmp/k9") vs unbroken $(hash_of "$tmp/k9_unbroken")"
fi

# ---- signals during startup ---------------------------------------------------------------------------------
# during the scene's read: the scene is a FIFO, so the run is inside its read when the writer's open returns
mkfifo "$tmp/scene.fifo"
"$bin" run "$tmp/scene.fifo" --quiet --out "$tmp/sig_parse" > /dev/null 2> "$tmp/err" &
pid=$!
exec 3> "$tmp/scene.fifo"
kill -TERM "$pid"
sleep 0.2
trap '' PIPE  # a run that died of the signal has closed the FIFO: the write must not end this script
printf '[system]\nparticles = 1000\n[run]\nt_end = 0.05\n' >&3 2> /dev/null
exec 3>&-
trap - PIPE
wait "$pid"
rc=$?
if [[ $rc -eq 0 ]] && grep -q "stopped by SIGTERM before the run started" "$tmp/err" && [[ ! -e $tmp/sig_parse ]]; then
  ok "SIGTERM during the scene's read: exit 0, said so, nothing written"
else
  bad "SIGTERM during the scene's read: exit $rc"
fi
# during the restitution calibration (about 3 s at this dt and phase count)
slow=(--set system.particles=1000 --set run.dt=1e-6 --set run.steps=100 --set analysis.restitution_phases=1024)
"$bin" run "${slow[@]}" --set analysis.enabled=false --quiet --out "$tmp/sig_cal" > /dev/null 2> "$tmp/err" &
pid=$!
wait_for "[[ -d '$tmp/sig_cal/checkpoints' ]]"
sleep 0.5
kill -TERM "$pid"
wait "$pid"
rc=$?
if [[ $rc -eq 0 ]] && grep -q "during the restitution calibration" "$tmp/err" &&
  [[ -z $(ls "$tmp/sig_cal/checkpoints") && ! -e $tmp/sig_cal/report.json ]]; then
  ok "SIGTERM during the calibration: exit 0, nothing half-written"
else
  bad "SIGTERM during the calibration: exit $rc"
fi
# the same on 2 ranks through mpirun, which forwards SIGUSR1 (what Slurm's --signal=B:USR1 reaches); SIGTERM to
# mpirun itself ends the job by Open MPI's rule, SIGTERM to the ranks (srun, scancel) is caught as above
"${mpirun[@]}" -np 2 "$bin" run "${slow[@]}" --set analysis.enabled=false --quiet --out "$tmp/sig_cal2" \
  > /dev/null 2> "$tmp/err" &
pid=$!
wait_for "[[ -d '$tmp/sig_cal2/checkpoints' ]]"
sleep 0.5
kill -USR1 "$pid"
wait "$pid"
rc=$?
if [[ $rc -eq 0 && $(grep -c "stopped by SIGUSR1 before the run started" "$tmp/err") -eq 1 ]] &&
  [[ -z $(ls "$tmp/sig_cal2/checkpoints") && ! -e $tmp/sig_cal2/report.json ]]; then
  ok "SIGUSR1 to mpirun during the calibration on 2 ranks: exit 0, said once, nothing written"
else
  bad "SIGUSR1 to mpirun during the calibration on 2 ranks: exit $rc"
fi
# a restart stopped in its calibration leaves its checkpoint as it was
"$bin" run "${slow[@]}" --set analysis.restitution_phases=1 --set analysis.enabled=false --quiet \
  --out "$tmp/sig_rs" > /dev/null 2>&1
cp "$tmp/sig_rs/checkpoints/checkpoint_0000000100.h5" "$tmp/sig_rs.h5"
"$bin" run --restart "$tmp/sig_rs" --set run.steps=200 --set analysis.restitution_phases=1024 --quiet \
  --out "$tmp/sig_rs" > /dev/null 2> "$tmp/err" &
pid=$!
sleep 1.5
kill -USR1 "$pid"
wait "$pid"
rc=$?
if [[ $rc -eq 0 ]] && grep -q "stopped by SIGUSR1 before the run started" "$tmp/err" &&
  cmp -s "$tmp/sig_rs.h5" "$tmp/sig_rs/checkpoints/checkpoint_0000000100.h5" &&
  [[ $(find "$tmp/sig_rs/checkpoints" -type f | wc -l) -eq 1 ]]; then
  ok "SIGUSR1 during a restart's calibration: exit 0, the checkpoint intact, nothing new"
else
  bad "SIGUSR1 during a restart's calibration: exit $rc"
fi

# ---- the command line means what it says --------------------------------------------------------------------
mkdir -p "$tmp/adir"
long=$(printf 'x%.0s' $(seq 300))
cli=(
  "a folder as the scene|2|adir: is a folder, not a scene file|run $tmp/adir"
  "a scene file with --restart|2|the scene comes from the checkpoint.*would not be read|run $tmp/ref.toml --restart $ck --set run.t_end=1"
  "restitution and damping both by --set|2|contact\.restitution = 0\.5 was given together with --set contact\.normal_damping|run --set contact.restitution=0.5 --set contact.normal_damping=50"
  "t_end whose step count overflows|2|run\.t_end = 1e\+20 is .* steps .*64-bit step count|run --set run.t_end=1e20"
  "a new particle count on restart|2|system\.particles comes from the checkpoint \(1000 particles.*cannot change on restart|run --restart $ck --set system.particles=2000 --set run.t_end=1"
  "a long bad value is cut|2|system\.xxxxxxxxxx.*\.\.\. is not a known key|run --set system.$long=1"
  "a long unknown argument is cut|2|not expected: --xxxxxxxxxx.*\.\.\.|run --$long"
)
touch "$tmp/ref.toml"
for c in "${cli[@]}"; do
  IFS='|' read -r name code pattern args <<< "$c"
  read -r -a argv <<< "$args"
  expect "$name" "$code" "$pattern" "$bin" "${argv[@]}" --quiet --out "$tmp/cli"
  if [[ $(grep '^error:' "$tmp/err" | wc -c) -gt 300 ]]; then bad "$name: the error line is $(wc -c < "$tmp/err") characters"; fi
done
expect "--out \"\" is refused" 2 "--out: must not be empty" "$bin" run "${tiny[@]}" --out ""

echo "fault suite: $pass passed, $fail failed"
[[ $fail -eq 0 ]]
