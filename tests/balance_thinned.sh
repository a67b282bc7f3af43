#!/usr/bin/env bash
# The load balancer on a state whose slabs are uneven: granular writes a checkpoint of a small 3D gas,
# scripts/thin_state.py keeps a quarter of the particles in the half x >= L/2 (renumbered, checksum rewritten), and
# the thinned state continues on 2 ranks with balance.enabled false and true (checked at every rebuild; the load by
# work, balance.by = work, so that the loads asserted are exact counts, not measured times). Asserts:
# restart accepts the thinned file; the balanced run moved the slab boundaries (rebalances >= 1), its first load
# max/avg is the even split's imbalance (> 1.3) and its last is within 1.15; both runs end in the same state_hash
# (moving boundaries changes no bit). The force-time max/avg of both runs is printed, not asserted (timing).
# Needs GRANULAR_BIN and GRANULAR_PYTHON (numpy, h5py); the ctest registration checks for them.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$here/scripts/mpirun" -np 1 "$GRANULAR_BIN" run --quiet --set system.particles=8000 --set run.steps=400 \
  --set analysis.enabled=false --out "$work/gen" > /dev/null
ck=$(find "$work/gen/checkpoints" -name "*.h5" | sort | tail -1)
"$GRANULAR_PYTHON" "$here/scripts/thin_state.py" "$ck" -o "$work/thin.h5" --keep 0.25
step0=$("$GRANULAR_PYTHON" -c 'import h5py, sys; print(int(h5py.File(sys.argv[1], "r").attrs["step"]))' "$work/thin.h5")
for bal in false true; do
  OMP_NUM_THREADS=1 "$here/scripts/mpirun" -np 2 "$GRANULAR_BIN" run --quiet --restart "$work/thin.h5" \
    --set "run.steps=$((step0 + 600))" --set analysis.enabled=false --set output.checkpoint_at_end=false \
    --set "balance.enabled=$bal" --set balance.by=work --set balance.every=1 --out "$work/run_$bal" > "$work/run_$bal.log" 2>&1 || {
    cat "$work/run_$bal.log"
    exit 1
  }
done
"$GRANULAR_PYTHON" - "$work/run_false/report.json" "$work/run_true/report.json" << 'PY'
import json, sys
off, on = (json.load(open(p)) for p in sys.argv[1:3])
ok = True
def check(cond, what):
    global ok
    print(("ok   " if cond else "FAIL ") + what)
    ok = ok and cond
for name, r in (("balance off", off), ("balance on", on)):
    f = r["timers"]["force"]
    print(f"{name}: force time max/avg {f['max'] / f['avg']:.3f}, balance {r['balance']}")
b = on["balance"]
check(b["rebalances"] >= 1, f"the balanced run moved the boundaries ({b['rebalances']} times)")
check(b["load_max_over_avg_first"] > 1.3, f"first load max/avg {b['load_max_over_avg_first']:.3f} > 1.3 (uneven slabs)")
check(b["load_max_over_avg_last"] < 1.15, f"last load max/avg {b['load_max_over_avg_last']:.3f} < 1.15")
check(off["balance"]["rebalances"] == 0, "balance.enabled = false moved nothing")
check(off["state_hash"] == on["state_hash"], f"same state_hash with and without balancing ({on['state_hash']})")
sys.exit(0 if ok else 1)
PY
