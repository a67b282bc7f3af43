#!/usr/bin/env bash
# Table-driven bad-input test: each case runs granular (some on 2 or 6 ranks) and must end with the expected exit
# status, exactly one "error:" line on stderr, and that line must name what is wrong.
# Usage: tests/bad_inputs.sh path/to/granular
set -uo pipefail
bin=$1
here=$(cd "$(dirname "$0")" && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mpirun=("$here/../scripts/mpirun")
printf '[system]\nparticles = 1000\nvolume_fraction = 0.074\n[run]\nt_end = 0.01\n[output]\ndir = "%s/ok"\n' "$tmp" >"$tmp/ok.toml"
printf '[system]\nparticles = = 3\n' >"$tmp/syntax.toml"
printf '[system]\nparticlez = 30\n' >"$tmp/unknown.toml"
printf 'this is not HDF5\n' >"$tmp/not.h5"
# a real checkpoint for the restart cases
OMP_NUM_THREADS=1 "$bin" run "$tmp/ok.toml" --quiet --set analysis.enabled=false >/dev/null 2>&1 ||
  { echo "could not make the reference checkpoint"; exit 1; }
cks=("$tmp"/ok/checkpoints/checkpoint_*.h5)
ckpt=${cks[0]}
head -c 2000 "$ckpt" >"$tmp/truncated.h5"

# ranks | expected exit | message pattern (grep -E) | arguments...
cases=(
  "1|2|system\.foo is not a known key|run --set system.foo=1"
  "2|2|system\.particles must be an integer|run --set system.particles=1.5"
  "1|2|not valid TOML|run --set system.particles=abc"
  "2|2|system\.particles must be in \[1|run --set system.particles=0"
  "1|2|system\.volume_fraction must be in \(0, 0\.74\)|run --set system.volume_fraction=0.8"
  "1|2|run\.dt must be in \(0|run --set run.dt=0"
  "1|2|run\.dt must be in \(0|run --set run.dt=-1e-4"
  "1|2|system\.dimension must be in \[2, 3\]|run --set system.dimension=4"
  "2|2|run\.dt must be finite|run --set run.dt=nan"
  "1|2|contact\.stiffness must be finite|run --set contact.stiffness=inf"
  "1|2|contact\.convention must be one of paper.literal|run --set contact.convention=sideways"
  "1|2|contact\.restitution must be in|run --set contact.restitution=1.5"
  "1|2|contact\.restitution = 0\.5 cannot be reached with contact\.tangential_ratio = 0|run --set contact.restitution=0.5 --set contact.tangential_ratio=0"
  "1|2|analysis\.fractal_grid must be 0 \(automatic\) or at least 2|run --set analysis.fractal_grid=1"
  "1|2|expected SECTION\.KEY=VALUE|run --set system.particles"
  "1|2|cannot open the scene file|run $tmp/missing.toml"
  "1|2|syntax\.toml:2:|run $tmp/syntax.toml"
  "2|2|system\.particlez is not a known key|run $tmp/unknown.toml"
  "1|2|fewer than 3 neighbour cells|run --set system.particles=1"
  "8|2|8 ranks exceed the 6 slab layers|run --set system.particles=100"
  "2|2|beyond the integrator's stability limit|run --set run.dt=0.01"
  "1|2|more than the cubic start lattice holds|run --set system.volume_fraction=0.6"
  "1|2|shorter than one time step|run --set run.t_end=1e-5"
  "1|2|The following argument was not expected: --bogus|run --bogus"
  "2|2|no such file|run --restart $tmp/nothing.h5"
  "2|2|not an HDF5 file|run --restart $tmp/not.h5"
  "1|2|truncated|run --restart $tmp/truncated.h5"
  "2|2|change the physics \(contact\.stiffness|run --restart $ckpt --set contact.stiffness=2e5 --set run.t_end=1"
  "1|2|already at or past run\.t_end|run --restart $ckpt"
  "1|2|--levels must be at least 5|converge --levels 3"
  "1|2|--test-hook 'bogus=1': unknown key bogus|run --test-hook bogus=1"
  "2|2|--test-hook 'slow_rank=1': slow_rank must be RANK:FACTOR|run --test-hook slow_rank=1"
  "1|2|--test-hook 'stall_checkpoint_write=-1': stall_checkpoint_write must be a number of seconds|run --test-hook stall_checkpoint_write=-1"
  "1|2|analysis\.grid must be in \[2|info --set analysis.grid=1"
)
pass=0
fail=0
# check NP CODE PATTERN ENV ARGS...: granular ARGS on NP ranks, with the variable assignments ENV (space-separated)
check() {
  local np=$1 code=$2 pattern=$3 envs=$4
  shift 4
  local argv=("$@") out=() vars=()
  [[ ${argv[0]} == info ]] || out=(--out "$tmp/run")
  read -r -a vars <<<"$envs"
  env "${vars[@]}" OMP_NUM_THREADS=1 timeout 120 "${mpirun[@]}" -np "$np" "$bin" "${argv[@]}" "${out[@]}" >"$tmp/out" 2>"$tmp/err"
  local rc=$?
  local nerr
  nerr=$(grep -c '^error:' "$tmp/err")
  if [[ $rc -eq $code && $nerr -eq 1 ]] && grep '^error:' "$tmp/err" | grep -Eq -- "$pattern"; then
    pass=$((pass + 1))
  else
    fail=$((fail + 1))
    echo "FAIL: np=$np $envs granular ${argv[*]} -> exit $rc (want $code), $nerr error lines:"
    sed 's/^/    /' "$tmp/err" | head -n 5
  fi
}
for c in "${cases[@]}"; do
  IFS='|' read -r np code pattern args <<<"$c"
  read -r -a argv <<<"$args"
  check "$np" "$code" "$pattern" "" "${argv[@]}"
done
# the test hooks of the environment are read as those of --test-hook
check 2 2 "GRANULAR_TEST_HOOKS 'fail_checkpoint_write=maybe': fail_checkpoint_write must be true" \
  "GRANULAR_TEST_HOOKS=verbose_balance=1,fail_checkpoint_write=maybe" run
check 1 2 "GRANULAR_TEST_HOOKS 'signal_at_step': expected KEY=VALUE" "GRANULAR_TEST_HOOKS=signal_at_step" run
echo "bad inputs: $pass passed, $fail failed"
[[ $fail -eq 0 ]]
