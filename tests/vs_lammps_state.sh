#!/usr/bin/env bash
# bench/vs_lammps --state end to end on a tiny state: granular writes a checkpoint of a melted gas, both codes continue
# it for 20 steps (LAMMPS through scripts/to_lammps_data.py and bench/lammps/in.granular.data), and their final
# kinetic energies must agree to 2e-6 relative: the same state and the same model (gran/hooke with kn = Y/2 is the
# paper convention; both put the dashpot at the half-step velocity). What differs: LAMMPS recomputes the first force
# from the full-step velocity, granular carries the half-step one in its checkpoint, a dashpot difference of order
# dt gamma in the first step (measured 3.6e-7 at this state); a wrong stiffness, damping or conversion is far larger.
# Needs GRANULAR_BIN, LMP and a python3 with h5py (the ctest registration checks for them).
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$here/scripts/mpirun" -np 1 "$GRANULAR_BIN" run --quiet --set system.particles=1000 --set system.volume_fraction=0.2 \
  --set contact.damping=half_step --set run.steps=3000 --set analysis.enabled=false --out "$work/gen" > /dev/null
ck=$(find "$work/gen/checkpoints" -name "*.h5" | sort | tail -1)
"$here/bench/vs_lammps" --state "$ck" --steps 20 --reps 1 --ranks 1 --out "$work/cmp" > "$work/cmp.log" 2>&1 || {
  cat "$work/cmp.log"
  exit 1
}
cat "$work/cmp.log"
grep -q "median ratio" "$work/cmp.log" || { echo "FAIL: no ratio printed"; exit 1; }
py=$(command -v /usr/bin/python3 || command -v python3)
"$py" - "$work/cmp/results.csv" << 'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
e = {(r["code"], r["variant"]): float(r["E_final"]) for r in rows}
el, eg = e[("lammps", "mpi")], e[("granular", "mpi")]
rel = abs(el - eg) / el
print(f"E_final LAMMPS {el:.10g} granular {eg:.10g} relative difference {rel:.2e}")
sys.exit(0 if rel < 2e-6 else 1)
PY
