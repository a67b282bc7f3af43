#!/usr/bin/env bash
# The energy-decay exponent beta against the volume fraction (paper Fig. 3a, r = 0.43) or against the restitution
# (Fig. 3b, alpha = 0.09): one run per value, each with --set, then a table of beta +- stderr and the fit window
# read back from the runs' report.json files.
#
# Usage: scripts/sweep_beta.sh [options] alpha|r VALUE...
#   alpha VALUE...   sets system.volume_fraction per run  (default scene scenes/beta_alpha_small.toml)
#   r VALUE...       sets contact.restitution per run     (default scene scenes/beta_r_small.toml)
# Options:
#   -b BINARY   the granular executable (default build/app/granular)
#   -s SCENE    base scene (default: as above; the _paper scenes are the paper's sizes)
#   -o DIR      output folder; run k goes to DIR/<alpha|r>_<VALUE> (default out/sweep_<alpha|r>)
#   -n RANKS    MPI ranks per run, through scripts/mpirun (default 1; threads from OMP_NUM_THREADS)
#   -p N        override system.particles
#   -t T_END    override run.t_end
#   -H M        run.t_end = M initial Haff times of that run (from `granular info --json`): the same number of
#               collisions per particle at every alpha or r; overrides -t
#   -x KEY=VAL  any further scene override (repeatable)
#   -R          do not run: only print the table from the existing report.json files
# Examples:
#   OMP_NUM_THREADS=1 scripts/sweep_beta.sh alpha 0.011 0.03 0.05 0.07 0.09
#   OMP_NUM_THREADS=1 scripts/sweep_beta.sh r 0.2 0.43 0.6 0.8 0.95
#   scripts/sweep_beta.sh -n 64 -s scenes/beta_alpha_paper.toml -o out/fig3a alpha 0.011 0.02 0.04 0.06 0.074 0.09
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
binary=build/app/granular
scene=""
outdir=""
ranks=1
particles=""
t_end=""
haff_mult=""
report_only=0
extra=()

usage() { sed -n '2,23p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }

while getopts "b:s:o:n:p:t:H:x:Rh" opt; do
  case $opt in
    b) binary=$OPTARG ;;
    s) scene=$OPTARG ;;
    o) outdir=$OPTARG ;;
    n) ranks=$OPTARG ;;
    p) particles=$OPTARG ;;
    t) t_end=$OPTARG ;;
    H) haff_mult=$OPTARG ;;
    x) extra+=(--set "$OPTARG") ;;
    R) report_only=1 ;;
    h) usage; exit 0 ;;
    *) usage >&2; exit 2 ;;
  esac
done
shift $((OPTIND - 1))

if (($# < 2)); then
  usage >&2
  exit 2
fi
kind=$1
shift
case $kind in
  alpha) key=system.volume_fraction; scene=${scene:-scenes/beta_alpha_small.toml} ;;
  r) key=contact.restitution; scene=${scene:-scenes/beta_r_small.toml} ;;
  *) echo "error: first argument must be 'alpha' or 'r', got '$kind'" >&2; exit 2 ;;
esac
outdir=${outdir:-out/sweep_$kind}
[[ -n $particles ]] && extra+=(--set "system.particles=$particles")
[[ -n $t_end ]] && extra+=(--set "run.t_end=$t_end")

if ((!report_only)); then
  [[ -x $binary ]] || { echo "error: $binary is not an executable (build it, or pass -b)" >&2; exit 2; }
  [[ -f $scene ]] || { echo "error: scene $scene not found" >&2; exit 2; }
  mkdir -p "$outdir"
  for v in "$@"; do
    dir=$outdir/${kind}_$v
    sets=(--set "$key=$v" "${extra[@]}")
    if [[ -n $haff_mult ]]; then
      t0=$("$binary" info "$scene" "${sets[@]}" --json |
        python3 -c 'import json, sys; print(json.load(sys.stdin)["haff_t0_initial"])')
      sets+=(--set "run.t_end=$(python3 -c "print(round($haff_mult * $t0, 3))")")
    fi
    echo "== $kind = $v -> $dir" >&2
    start=$SECONDS
    "$here/mpirun" -np "$ranks" "$binary" run "$scene" "${sets[@]}" --overwrite --out "$dir" >"$dir.log" 2>&1 ||
      { echo "error: run $kind = $v failed (exit $?), see $dir.log" >&2; exit 1; }
    echo "   done in $((SECONDS - start)) s" >&2
  done
fi

# the table, one row per value, from the report.json files
python3 - "$kind" "$outdir" "$@" <<'EOF'
import json, os, sys
kind, outdir, values = sys.argv[1], sys.argv[2], sys.argv[3:]
def f(x, spec):
    return format(x, spec) if isinstance(x, (int, float)) else "-"
print(f"{kind:>6} {'r_eff':>6} {'N':>8} {'L':>7} {'t_end':>7} {'beta':>6} {'+-':>6} {'window':>15} "
      f"{'t_c':>7} {'drho2~t^':>9} {'wall_s':>7}")
for v in values:
    path = os.path.join(outdir, f"{kind}_{v}", "report.json")
    try:
        with open(path) as fh:
            r = json.load(fh)
    except (OSError, ValueError) as e:
        print(f"{v:>6} (no report: {e})")
        continue
    s, fit = r["scene"], r["fit"]
    g = (r.get("growth") or {}).get("drho2") or {}
    w = fit.get("window") or [None, None]
    print(f"{v:>6} {f(r['restitution']['effective'], '6.3f')} {r['particles']:>8} "
          f"{f(s['system']['box'], '7.1f')} {f(r['time'], '7.1f')} {f(fit['beta'], '6.3f')} "
          f"{f(fit['beta_stderr'], '6.3f')} {f(w[0], '7.2f')}-{f(w[1], '<7.1f')} {f(fit['t_c'], '7.3f')} "
          f"{f(g.get('exponent'), '9.3f')} {f(r['wall_seconds'], '7.0f')}")
EOF
