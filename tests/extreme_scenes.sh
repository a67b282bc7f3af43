#!/usr/bin/env bash
# Extreme scenes, table-driven: each either runs to a sane, finite result (exit 0, finite energies in report.json)
# or stops with the expected exit status and a clear one-line message -- never a crash or a hang.
# Usage: tests/extreme_scenes.sh path/to/granular
set -uo pipefail
bin=$1
here=$(cd "$(dirname "$0")" && pwd)
mpirun=("$here/../scripts/mpirun")
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
short="--set run.steps=400 --set analysis.samples=4"
# ranks | expected exit | message pattern for a failure, or "finite" | what | arguments (--set ...)
cases=(
  "1|2|fewer than 3 neighbour cells|N = 1 in its own box|--set system.particles=1"
  "1|0|finite|N = 1 in a box of 20|--set system.particles=1 --set system.box=20"
  "2|0|finite|N = 2 in a box of 20, 2 ranks|--set system.particles=2 --set system.box=20"
  "1|0|finite|alpha = 1e-5 (32768 particles, L = 2390)|--set system.volume_fraction=1e-5"
  "1|2|more than the cubic start lattice holds|alpha = 0.5 with jitter|--set system.particles=4096 --set system.volume_fraction=0.5"
  "1|2|volume_fraction must be in \(0, 0\.74\)|alpha = 0.8|--set system.volume_fraction=0.8"
  "2|0|finite|alpha = 0.5 on an exact lattice, 2 ranks|--set system.particles=4096 --set system.volume_fraction=0.5 --set initial.perturbation=0"
  "1|0|finite|r = 1 (elastic)|--set system.particles=4096 --set contact.restitution=1"
  "1|0|finite|r = 0.01|--set system.particles=4096 --set contact.restitution=0.01"
  "1|2|beyond the integrator's stability limit|gamma far past critical at dt = 4e-4|--set system.particles=4096 --set contact.normal_damping=1e5"
  "1|0|finite|gamma far past critical, resolved dt|--set system.particles=4096 --set contact.normal_damping=1e5 --set run.dt=1e-5"
  "1|0|finite|Y = 1e7, resolved dt|--set system.particles=4096 --set contact.stiffness=1e7 --set run.dt=4e-5"
  "1|2|beyond the integrator's stability limit|Y = 1e7, dt = 1e-3|--set system.particles=4096 --set contact.stiffness=1e7 --set run.dt=1e-3"
  "1|3|more than the neighbour skin|velocities crossing the skin in a step|--set system.particles=4096 --set initial.velocity_variance=1e8"
  "1|2|fewer than 3 neighbour cells|box smaller than two cutoffs|--set system.particles=1 --set system.box=5"
  "4|0|finite|ranks left with no particles (8 particles, 4 ranks)|--set system.particles=8 --set system.box=30"
  "1|0|finite|2D, N = 1 in a box of 20|--set system.dimension=2 --set system.particles=1 --set system.box=20"
  "1|0|finite|2D, alpha = 1e-5|--set system.dimension=2 --set system.volume_fraction=1e-5"
  "1|0|finite|2D, area fraction 0.7 on an exact lattice|--set system.dimension=2 --set system.particles=4096 --set system.volume_fraction=0.7 --set initial.perturbation=0"
  "1|2|more than the cubic start lattice holds|2D, area fraction 0.85|--set system.dimension=2 --set system.volume_fraction=0.85"
  "1|0|finite|2D, r = 1|--set system.dimension=2 --set system.particles=4096 --set contact.restitution=1"
  "1|0|finite|2D, gamma far past critical, resolved dt|--set system.dimension=2 --set system.particles=4096 --set contact.normal_damping=1e5 --set run.dt=1e-5"
  "1|3|more than the neighbour skin|2D, velocities crossing the skin|--set system.dimension=2 --set system.particles=4096 --set initial.velocity_variance=1e8"
  "3|0|finite|2D, ranks left with no particles|--set system.dimension=2 --set system.particles=4 --set system.box=40"
)
pass=0
fail=0
for c in "${cases[@]}"; do
  IFS='|' read -r np code pattern what args <<<"$c"
  read -r -a argv <<<"$args $short"
  rm -rf "$tmp/run"
  OMP_NUM_THREADS=1 timeout 300 "${mpirun[@]}" -np "$np" "$bin" run "${argv[@]}" --quiet --out "$tmp/run" \
    >"$tmp/out" 2>"$tmp/err"
  rc=$?
  ok=0
  if [[ $rc -eq $code ]]; then
    if [[ $pattern == finite ]]; then
      # every number in the report's energy block is finite (JSON has no NaN: a null would show a problem)
      if grep -A8 '"energy"' "$tmp/run/report.json" | grep -q '"final": [-0-9]' &&
        ! grep -qiE 'nan|inf' "$tmp/run/series.csv"; then ok=1; fi
    elif [[ $(grep -c '^error:' "$tmp/err") -eq 1 ]] && grep '^error:' "$tmp/err" | grep -Eq -- "$pattern"; then
      ok=1
    fi
  fi
  if [[ $ok -eq 1 ]]; then
    pass=$((pass + 1))
    echo "ok: $what (exit $rc)"
  else
    fail=$((fail + 1))
    echo "FAIL: $what: np=$np granular run $args -> exit $rc (want $code, $pattern)"
    sed 's/^/    /' "$tmp/err" | head -n 4
  fi
done
echo "extreme scenes: $pass passed, $fail failed"
[[ $fail -eq 0 ]]
