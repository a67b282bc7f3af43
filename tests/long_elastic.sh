#!/usr/bin/env bash
# A long elastic run: 1e6 steps of 512 particles (r = 1) must keep kinetic + elastic energy; the drift is reported
# in report.json (energy.total_relative_drift) and bounded here by 5e-4 (measured: 8e-5 at dt = 4e-4).
# Usage: tests/long_elastic.sh path/to/granular
set -uo pipefail
bin=$1
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
OMP_NUM_THREADS=1 "$bin" run --quiet --set system.particles=512 --set contact.restitution=1 --set run.steps=1000000 \
  --set analysis.enabled=false --set output.checkpoint_at_end=false --out "$tmp" || exit 1
drift=$(sed -n 's/.*"total_relative_drift": \([-0-9.e+]*\).*/\1/p' "$tmp/report.json")
echo "energy drift over 1e6 elastic steps: $drift"
/usr/bin/env awk -v d="$drift" 'BEGIN { if (d == "" || d > 5e-4 || d < -5e-4) { print "long elastic: 0 passed, 1 failed"; exit 1 } print "long elastic: 1 passed, 0 failed" }'
