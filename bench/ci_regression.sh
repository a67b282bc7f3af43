#!/usr/bin/env bash
# Benchmark regression against a stored baseline, for a CI job on a machine of the baseline's kind. It times
# things, so it is not in the default test run: `ctest --preset perf` (label perf) or this script directly.
#
#   bench/ci_regression.sh [-b BASELINE.json] [-t FRACTION] [-r REPS] [-u] [BUILD_DIR]
#
# In BUILD_DIR (default build/, a release build): the kernels of KERNELS below (Google Benchmark, REPS
# repetitions each, default 5), and the end to end run of the paper's scene at 64000 particles, 1000 steps from
# the lattice, REPS times (1x2 through scripts/mpirun on two or more cores, else 1x1).
# A case regresses when even its best repetition is slower than the baseline's median by more than FRACTION
# (default 0.25): noise only ever slows a run, so the best of several is the fair side to compare, and the threshold
# leaves room for a shared machine's drift between the baseline's day and today. Exit 1 if any case regresses, 2 on a usage or run error, else 0. For a
# change between two revisions on a noisy machine the interleaved A/B scripts are the finer test
# (bench/compare_builds.sh for the kernels, bench/ab_engine.sh end to end).
#
# -u writes the measured medians as the new baseline (BASELINE, default bench/baseline/ci_2core.json) instead of
# comparing. A baseline records the machine (model name, cores) and the commit; comparing against one from
# another kind of machine is refused (exit 2) unless -f.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
baseline=$here/bench/baseline/ci_2core.json threshold=0.25 reps=5 update=0 force=0
while getopts "b:t:r:uf" o; do
  case $o in
    b) baseline=$OPTARG ;; t) threshold=$OPTARG ;; r) reps=$OPTARG ;; u) update=1 ;; f) force=1 ;;
    *) echo "usage: $0 [-b BASELINE.json] [-t FRACTION] [-r REPS] [-u] [-f] [BUILD_DIR]" >&2; exit 2 ;;
  esac
done
shift $((OPTIND - 1))
build=${1:-$here/build}
bench=$build/bench/granular_bench gran=$build/app/granular
for f in "$bench" "$gran"; do [[ -x $f ]] || { echo "error: $f not found: build the release preset first" >&2; exit 2; }; done
[[ $update == 1 || -f $baseline ]] || { echo "error: no baseline $baseline (make one with -u)" >&2; exit 2; }
# shellcheck source=SCRIPTDIR/../jobscripts/common.sh
source "$here/jobscripts/common.sh"
py=/usr/bin/python3
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
KERNELS='^(BM_StreamTriad|BM_CellSort|BM_NeighborBuild|BM_ContactForce<3,full>|BM_Integrate|BM_Step/32768)'
cores=$(env -u OMP_NUM_THREADS nproc)
threads=$((cores >= 2 ? 2 : 1))
OMP_NUM_THREADS=$threads OMP_PROC_BIND=close OMP_PLACES=cores "$bench" --benchmark_filter="$KERNELS" \
  --benchmark_repetitions="$reps" --benchmark_min_time=0.2 --benchmark_out="$work/kernels.json" \
  --benchmark_out_format=json >/dev/null 2>"$work/bench.err" || { echo "error: granular_bench failed: $(tail -1 "$work/bench.err")" >&2; exit 2; }
gr_paper_scene 64000 1000
: >"$work/rates"
for ((k = 0; k < reps; k++)); do
  rm -rf "$work/run"
  OMP_NUM_THREADS=$threads "$here/scripts/mpirun" -np 1 "$gran" run "${GR_SCENE[@]}" --out "$work/run" --quiet \
    >/dev/null 2>"$work/run.err" || { echo "error: the end-to-end run failed: $(tail -1 "$work/run.err")" >&2; exit 2; }
  gr_json "$work/run/report.json" particle_steps_per_second >>"$work/rates"
done
commit=$(git -C "$here" rev-parse --short HEAD 2>/dev/null || echo unknown)
git -C "$here" diff --quiet HEAD -- . 2>/dev/null || commit="$commit+changes"  # the measured tree is not a commit
model=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//' || echo unknown)
"$py" - "$work/kernels.json" "$work/rates" "$baseline" "$threshold" "$update" "$force" "$commit" "$model" "$cores" "$threads" <<'PY'
import json, statistics as st, sys, datetime
kfile, rfile, base, thr, update, force, commit, model, cores, threads = sys.argv[1:]
thr, cores = float(thr), int(cores)
runs = {}
for b in json.load(open(kfile))["benchmarks"]:
    if b.get("run_type") == "iteration":
        runs.setdefault(b["run_name"], []).append(float(b["real_time"]) * {"ns": 1e-9, "us": 1e-6, "ms": 1e-3, "s": 1.0}[b["time_unit"]])
rates = [float(x) for x in open(rfile).read().split()]
cur = {k: {"median": st.median(v), "best": min(v), "unit": "s"} for k, v in runs.items()}
cur["end_to_end_64000_1000"] = {"median": st.median(rates), "best": max(rates), "unit": "particle-steps/s"}
machine = {"model": model, "cores": cores, "threads": int(threads)}
if update == "1":
    out = {"machine": machine, "commit": commit, "date": datetime.date.today().isoformat(),
           "cases": {k: {"median": v["median"], "unit": v["unit"]} for k, v in cur.items()}}
    json.dump(out, open(base, "w"), indent=1)
    print(f"wrote {base}: {len(cur)} cases at {commit}")
    sys.exit(0)
ref = json.load(open(base))
if (ref["machine"]["model"], ref["machine"]["cores"]) != (model, cores) and force != "1":
    print(f"error: the baseline is from {ref['machine']['model']} ({ref['machine']['cores']} cores), this is {model} ({cores}); pass -f to compare anyway", file=sys.stderr)
    sys.exit(2)
bad = 0
print(f"{'case':<58} {'baseline':>11} {'best now':>11} {'ratio':>7}  (baseline {ref['commit']}, {ref['date']}; threshold {thr:.0%})")
for k, r in ref["cases"].items():
    if k not in cur:
        print(f"{k:<58} missing from this run"); bad = 1; continue
    c = cur[k]
    if not (r["median"] > 0 and c["best"] > 0):
        print(f"{k:<58} no measure (a benchmark that skipped?)"); bad = 1; continue
    # ratio > 1: slower (time up, or rate down)
    ratio = c["best"] / r["median"] if r["unit"] == "s" else r["median"] / c["best"]
    flag = "REGRESSED" if ratio > 1 + thr else ""
    bad |= ratio > 1 + thr
    print(f"{k:<58} {r['median']:11.4g} {c['best']:11.4g} {ratio:7.3f}  {flag}")
sys.exit(1 if bad else 0)
PY
