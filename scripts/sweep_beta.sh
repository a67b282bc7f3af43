#!/usr/bin/env bash
# The energy-decay exponent beta against the volume fraction (paper Fig. 3a, r = 0.43) or against the restitution
# (Fig. 3b, alpha = 0.09): one run per value and seed, each with --set, then a table of beta and the fit window
# read back from the runs' report.json files, per run and per value (the mean and spread over the seeds).
#
# Usage: scripts/sweep_beta.sh [options] alpha|r VALUE...
#   alpha VALUE...   sets system.volume_fraction per run  (default scene scenes/beta_alpha_small.toml)
#   r VALUE...       sets contact.restitution per run     (default scene scenes/beta_r_small.toml)
# Options:
#   -b BINARY   the granular executable (default build/app/granular)
#   -s SCENE    base scene (default: as above; the _paper scenes are the paper's sizes)
#   -o DIR      output folder; run k goes to DIR/<alpha|r>_<VALUE>[_s<SEED>] (default out/sweep_<alpha|r>)
#   -n RANKS    MPI ranks per run, through scripts/mpirun (default 1; threads from OMP_NUM_THREADS)
#   -p N        override system.particles
#   -t T_END    override run.t_end
#   -H M        run.t_end = M initial Haff times of that run (from `granular info --json`): the same number of
#               collisions per particle at every alpha or r; overrides -t
#   -S "SEEDS"  one run per value and initial.seed (e.g. -S "1 2"); the table's per-value rows give the mean and
#               the standard deviation over the seeds
#   -W SECONDS  wall-clock budget of the whole sweep: each run gets the time left as output.walltime, checkpoints
#               and stops when it runs out; the sweep then exits 10, and the same command continues it
#   -x KEY=VAL  any further scene override (repeatable)
#   -R          do not run: only print the table from the existing report.json files
# A run that has reached its t_end is not run again; one that stopped early (the budget, a signal, a lost
# allocation) continues from its newest checkpoint; any other folder is started afresh. The table also goes to
# DIR/beta_<alpha|r>.csv (one row per run) and DIR/beta_<alpha|r>_summary.csv (one row per value).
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
seeds=""
budget=0
report_only=0
extra=()

usage() { sed -n '2,31p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }

while getopts "b:s:o:n:p:t:H:S:W:x:Rh" opt; do
  case $opt in
    b) binary=$OPTARG ;;
    s) scene=$OPTARG ;;
    o) outdir=$OPTARG ;;
    n) ranks=$OPTARG ;;
    p) particles=$OPTARG ;;
    t) t_end=$OPTARG ;;
    H) haff_mult=$OPTARG ;;
    S) seeds=$OPTARG ;;
    W) budget=$OPTARG ;;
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
  alpha) key=system.volume_fraction; scene=${scene:-$here/../scenes/beta_alpha_small.toml} ;;
  r) key=contact.restitution; scene=${scene:-$here/../scenes/beta_r_small.toml} ;;
  *) echo "error: first argument must be 'alpha' or 'r', got '$kind'" >&2; exit 2 ;;
esac
outdir=${outdir:-out/sweep_$kind}
[[ -n $particles ]] && extra+=(--set "system.particles=$particles")
[[ -n $t_end ]] && extra+=(--set "run.t_end=$t_end")

[[ $budget =~ ^[0-9]+$ ]] || { echo "error: -W takes whole seconds, got '$budget'" >&2; exit 2; }
for seed in $seeds; do
  [[ $seed =~ ^[0-9]+$ ]] || { echo "error: -S takes whole-number seeds, got '$seed'" >&2; exit 2; }
done
# one folder name per run: <kind>_<value>, or <kind>_<value>_s<seed> with -S
runs=()
for v in "$@"; do
  if [[ -n $seeds ]]; then
    for seed in $seeds; do runs+=("$v:$seed"); done
  else
    runs+=("$v:")
  fi
done
run_dir() { echo "$outdir/${kind}_$1${2:+_s$2}"; }

if ((!report_only)); then
  # shellcheck source=SCRIPTDIR/../jobscripts/common.sh
  source "$here/../jobscripts/common.sh"
  [[ -x $binary ]] || { echo "error: $binary is not an executable (build it, or pass -b)" >&2; exit 2; }
  [[ -f $scene ]] || { echo "error: scene $scene not found" >&2; exit 2; }
  mkdir -p "$outdir"
  for run in "${runs[@]}"; do
    v=${run%%:*}
    seed=${run#*:}
    dir=$(run_dir "$v" "$seed")
    if [[ -f $dir/report.json ]] && gr_is_done "$dir" "$t_end" > /dev/null; then
      echo "== $kind = $v${seed:+, seed $seed}: done before ($dir)" >&2
      continue
    fi
    left=0
    if ((budget > 0)); then
      left=$((budget - SECONDS))
      if ((left < 10)); then
        echo "budget spent: the same command continues the sweep" >&2
        exit 10
      fi
    fi
    if [[ -n $(gr_newest_checkpoint "$dir") ]]; then
      # the scene comes from the checkpoint: only the budget (and a new end time) may change
      args=(run --restart "$dir" --out "$dir")
      [[ -n $t_end ]] && args+=(--set "run.t_end=$t_end")
      echo "== $kind = $v${seed:+, seed $seed} -> $dir (continued from its newest checkpoint)" >&2
    else
      sets=(--set "$key=$v" "${extra[@]}")
      [[ -n $seed ]] && sets+=(--set "initial.seed=$seed")
      if [[ -n $haff_mult ]]; then
        t0=$("$binary" info "$scene" "${sets[@]}" --json |
          python3 -c 'import json, sys; print(json.load(sys.stdin)["haff_t0_initial"])')
        sets+=(--set "run.t_end=$(python3 -c "print(round($haff_mult * $t0, 3))")")
      fi
      args=(run "$scene" "${sets[@]}" --overwrite --out "$dir")
      echo "== $kind = $v${seed:+, seed $seed} -> $dir" >&2
    fi
    ((left > 0)) && args+=(--set "output.walltime=$left")
    start=$SECONDS
    "$here/mpirun" -np "$ranks" "$binary" "${args[@]}" >> "$dir.log" 2>&1 ||
      { echo "error: run $kind = $v${seed:+, seed $seed} failed (exit $?), see $dir.log" >&2; exit 1; }
    if ! seen=$(gr_is_done "$dir" "$t_end"); then
      echo "   stopped at $seen after $((SECONDS - start)) s: the same command continues it" >&2
      exit 10
    fi
    echo "   done in $((SECONDS - start)) s" >&2
  done
fi

# the tables, one row per run and one per value, from the report.json files
table_args=()
for run in "${runs[@]}"; do table_args+=("$run:$(run_dir "${run%%:*}" "${run#*:}")"); done
python3 - "$kind" "$outdir" "${table_args[@]}" << 'EOF'
import csv, json, math, os, sys
kind, outdir, runs = sys.argv[1], sys.argv[2], [r.split(":", 2) for r in sys.argv[3:]]
def f(x, spec):
    return format(x, spec) if isinstance(x, (int, float)) else "-"
def get(d, *keys):
    for k in keys:
        d = d.get(k) if isinstance(d, dict) else None
    return d
cols = [kind, "seed", "r_eff", "N", "L", "t_end", "beta", "beta_stderr", "fit_t0", "fit_t1", "t_c",
        "beta_last_decade", "beta_eq1_from_zero", "drho2_exponent", "wall_s"]
rows = []
print(f"{kind:>6} {'seed':>6} {'r_eff':>6} {'N':>8} {'L':>7} {'t_end':>7} {'beta':>6} {'+-':>6} {'window':>15} "
      f"{'t_c':>7} {'last_dec':>8} {'eq1(0)':>6} {'drho2~t^':>9} {'wall_s':>7}")
for v, seed, run_dir in runs:
    path = os.path.join(run_dir, "report.json")
    try:
        with open(path) as fh:
            r = json.load(fh)
    except (OSError, ValueError) as e:
        print(f"{v:>6} {seed or '-':>6} (no report: {e})")
        continue
    fit = r["fit"]
    w = fit.get("window") or [None, None]
    row = dict(zip(cols, [v, seed or None, r["restitution"]["effective"], r["particles"], r["scene"]["system"]["box"],
                          r["time"], fit["beta"], fit["beta_stderr"], w[0], w[1], fit["t_c"],
                          get(fit, "last_decade", "beta"), get(fit, "eq1_from_zero", "beta"),
                          get(r, "growth", "drho2", "exponent"), r["wall_seconds"]]))
    rows.append(row)
    print(f"{v:>6} {seed or '-':>6} {f(row['r_eff'], '6.3f')} {row['N']:>8} {f(row['L'], '7.1f')} "
          f"{f(row['t_end'], '7.1f')} {f(row['beta'], '6.3f')} {f(row['beta_stderr'], '6.3f')} "
          f"{f(w[0], '7.2f')}-{f(w[1], '<7.1f')} {f(row['t_c'], '7.3f')} {f(row['beta_last_decade'], '8.3f')} "
          f"{f(row['beta_eq1_from_zero'], '6.3f')} {f(row['drho2_exponent'], '9.3f')} {f(row['wall_s'], '7.0f')}")
if not rows:
    sys.exit(0)
with open(os.path.join(outdir, f"beta_{kind}.csv"), "w", newline="") as fh:
    wr = csv.DictWriter(fh, cols)
    wr.writeheader()
    wr.writerows(rows)
# per value: the mean over the seeds, their sample standard deviation, and the mean of the fits' own stderr
summary = []
for v in dict.fromkeys(v for v, _, _ in runs):
    got = [r for r in rows if r[kind] == v]
    def stats(key):
        xs = [r[key] for r in got if isinstance(r[key], (int, float))]
        if not xs:
            return None, None
        m = sum(xs) / len(xs)
        sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else None
        return m, sd
    b, bsd = stats("beta")
    ld, ldsd = stats("beta_last_decade")
    se, _ = stats("beta_stderr")
    summary.append({kind: v, "runs": len(got), "beta": b, "beta_seed_sd": bsd, "beta_fit_stderr": se,
                    "beta_last_decade": ld, "beta_last_decade_seed_sd": ldsd})
with open(os.path.join(outdir, f"beta_{kind}_summary.csv"), "w", newline="") as fh:
    wr = csv.DictWriter(fh, list(summary[0]))
    wr.writeheader()
    wr.writerows(summary)
print(f"\n{kind:>6} {'runs':>4} {'beta':>6} {'seed_sd':>7} {'stderr':>6} {'last_dec':>8} {'seed_sd':>7}")
for srow in summary:
    print(f"{srow[kind]:>6} {srow['runs']:>4} {f(srow['beta'], '6.3f')} {f(srow['beta_seed_sd'], '7.3f')} "
          f"{f(srow['beta_fit_stderr'], '6.3f')} {f(srow['beta_last_decade'], '8.3f')} "
          f"{f(srow['beta_last_decade_seed_sd'], '7.3f')}")
print(f"tables: {outdir}/beta_{kind}.csv, {outdir}/beta_{kind}_summary.csv")
EOF
