#!/usr/bin/env bash
# Benchmark regression check between two revisions (A/B), for CI and for people.
#
#   bench/compare_builds.sh [options] BASE_REV [HEAD_REV]      (HEAD_REV defaults to HEAD)
#
# Both revisions are checked out with `git worktree` into a temporary folder and built with the release preset's
# cache variables (read from CMakePresets.json; Release + GRANULAR_NATIVE=ON if there is none). By default the
# benchmark sources (bench/CMakeLists.txt, bench/bench_kernels.cpp) of HEAD_REV are used for both builds, so the
# same benchmark code measures the two libraries, and a baseline older than the benchmarks can be compared
# (-o: each revision's own benchmark sources instead).
#
# The two binaries run interleaved, ROUNDS times (A B, B A, A B, ...: drift of the machine, thermal or a neighbour's
# compile, falls on both sides), each run with --benchmark_repetitions=REPS. Per benchmark and round, the value
# is the median real time over the repetitions and the round's ratio is HEAD / BASE. The table shows the median
# ratio over rounds and its spread [min, max] over rounds; with 5 rounds, [min, max] covers the true median
# ratio with probability 1 - 2 * 2^-5 = 94% (sign-test interval), whatever the noise distribution.
# Exit status: 1 if some benchmark's median ratio is beyond 1 + THRESHOLD (slower) AND its whole spread lies above
# 1.0 (the slowdown is real, not noise); 2 on a usage or build error; 0 otherwise. A slowdown inside the noise is
# reported as "noisy" and does not fail.
#
# Options:
#   -n ROUNDS     interleaved rounds (default 5)
#   -r REPS       --benchmark_repetitions per run (default 3)
#   -m SECONDS    --benchmark_min_time (default 0.2)
#   -f REGEX      --benchmark_filter (default: all)
#   -t FRACTION   slowdown threshold (default 0.10, i.e. 10% slower)
#   -j JOBS       build jobs (default 2)
#   -o            build each revision's own benchmark sources
#   -k            keep the temporary folder (worktrees, builds, JSON) and print its path
# Environment: MPIEXEC (default mpiexec; empty runs the binary directly as an MPI singleton), OMP_NUM_THREADS.
set -euo pipefail

rounds=5
reps=3
min_time=0.2
filter=""
threshold=0.10
jobs=2
own_bench=0
keep=0

usage() {
  sed -n '2,/^set -euo/p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'
  exit 2
}

while getopts "n:r:m:f:t:j:okh" opt; do
  case "$opt" in
    n) rounds=$OPTARG ;;
    r) reps=$OPTARG ;;
    m) min_time=$OPTARG ;;
    f) filter=$OPTARG ;;
    t) threshold=$OPTARG ;;
    j) jobs=$OPTARG ;;
    o) own_bench=1 ;;
    k) keep=1 ;;
    *) usage ;;
  esac
done
shift $((OPTIND - 1))
[[ $# -ge 1 && $# -le 2 ]] || usage
base_rev=$1
head_rev=${2:-HEAD}
[[ $rounds =~ ^[1-9][0-9]*$ ]] || { echo "compare_builds: -n needs a positive integer" >&2; exit 2; }
[[ $reps =~ ^[1-9][0-9]*$ ]] || { echo "compare_builds: -r needs a positive integer" >&2; exit 2; }

py=/usr/bin/python3
[[ -x $py ]] || py=python3
script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(git -C "$script_dir" rev-parse --show-toplevel)
base_sha=$(git -C "$repo" rev-parse --verify "${base_rev}^{commit}") || { echo "compare_builds: no revision $base_rev" >&2; exit 2; }
head_sha=$(git -C "$repo" rev-parse --verify "${head_rev}^{commit}") || { echo "compare_builds: no revision $head_rev" >&2; exit 2; }

work=$(mktemp -d "${TMPDIR:-/tmp}/granular_ab.XXXXXX")
# shellcheck disable=SC2317  # reached through the EXIT trap
cleanup() {
  local side
  for side in base head; do
    if [[ -d $work/src_$side ]]; then
      git -C "$repo" worktree remove --force "$work/src_$side" >/dev/null 2>&1 || true
    fi
  done
  git -C "$repo" worktree prune >/dev/null 2>&1 || true
  if [[ $keep -eq 1 ]]; then
    echo "compare_builds: kept $work (JSON under $work/json)"
  else
    rm -rf "$work"
  fi
}
trap cleanup EXIT

# The release preset's cache variables as -D flags (falls back to the values it had when this was written).
preset_flags() {
  "$py" - "$1/CMakePresets.json" <<'EOF'
import json, sys
try:
    presets = json.load(open(sys.argv[1]))["configurePresets"]
    cache = next(p for p in presets if p["name"] == "release")["cacheVariables"]
except (OSError, KeyError, StopIteration, ValueError):
    cache = {"CMAKE_BUILD_TYPE": "Release", "GRANULAR_NATIVE": "ON"}
for k, v in cache.items():
    print(f"-D{k}={v}")
EOF
}

build() {  # side sha
  local side=$1 sha=$2 src="$work/src_$1" bld="$work/build_$1" flags
  echo "compare_builds: $side = $(git -C "$repo" log -1 --format='%h %s' "$sha")"
  git -C "$repo" worktree add --detach "$src" "$sha" >/dev/null 2>&1 \
    || { echo "compare_builds: git worktree add failed for $sha" >&2; exit 2; }
  if [[ $own_bench -eq 0 ]]; then
    git -C "$repo" show "$head_sha:bench/CMakeLists.txt" >"$src/bench/CMakeLists.txt"
    git -C "$repo" show "$head_sha:bench/bench_kernels.cpp" >"$src/bench/bench_kernels.cpp"
  fi
  mapfile -t flags < <(preset_flags "$src")
  if ! cmake -S "$src" -B "$bld" "${flags[@]}" -DGRANULAR_BUILD_TESTS=OFF -DGRANULAR_BUILD_BENCH=ON \
      >"$work/configure_$side.log" 2>&1; then
    tail -20 "$work/configure_$side.log" >&2
    echo "compare_builds: configure of $side failed" >&2
    exit 2
  fi
  if ! cmake --build "$bld" -j "$jobs" --target granular_bench >"$work/build_$side.log" 2>&1; then
    tail -30 "$work/build_$side.log" >&2
    echo "compare_builds: build of $side failed (log: $work/build_$side.log; -k keeps it)" >&2
    exit 2
  fi
}

git -C "$repo" show "$head_sha:bench/bench_kernels.cpp" >/dev/null 2>&1 \
  || { echo "compare_builds: $head_rev has no bench/bench_kernels.cpp" >&2; exit 2; }
build base "$base_sha"
build head "$head_sha"

mkdir -p "$work/json"
if [[ $(id -u) -eq 0 ]]; then
  export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
fi
mpiexec_cmd=()
if [[ -n ${MPIEXEC-mpiexec} ]]; then
  mpiexec_cmd=("${MPIEXEC:-mpiexec}" -n 1)
fi
bench_args=(--benchmark_format=json "--benchmark_repetitions=$reps" "--benchmark_min_time=$min_time"
  --benchmark_report_aggregates_only=true)
if [[ -n $filter ]]; then
  bench_args+=("--benchmark_filter=$filter")
fi

run_side() {  # side round
  local out="$work/json/$1_$2.json"
  if ! "${mpiexec_cmd[@]}" "$work/build_$1/bench/granular_bench" "${bench_args[@]}" \
      "--benchmark_out=$out" --benchmark_out_format=json >/dev/null 2>"$work/run_$1_$2.err"; then
    cat "$work/run_$1_$2.err" >&2
    echo "compare_builds: the $1 benchmark failed in round $2" >&2
    exit 2
  fi
}

for ((r = 1; r <= rounds; r++)); do
  echo "compare_builds: round $r / $rounds"
  if ((r % 2 == 1)); then
    run_side base "$r"
    run_side head "$r"
  else
    run_side head "$r"
    run_side base "$r"
  fi
done

# compare.py (libbenchmark-tools) for the human view: all repetitions of all rounds, with its U test.
compare_py=""
for cand in /usr/share/benchmark/compare.py "$(command -v compare.py 2>/dev/null || true)"; do
  if [[ -n $cand && -f $cand ]]; then
    compare_py=$cand
    break
  fi
done
# One value per benchmark and round (the median over its repetitions, or the single run when REPS = 1), as
# plain runs named after the benchmark: compare.py then treats the rounds as repetitions for its U test, and the
# table below reads the same files.
"$py" - "$work/json" "$rounds" <<'EOF'
import json, os, sys
d, rounds = sys.argv[1], int(sys.argv[2])
for side in ("base", "head"):
    merged = None
    for r in range(1, rounds + 1):
        j = json.load(open(os.path.join(d, f"{side}_{r}.json")))
        runs = [b for b in j["benchmarks"] if not b.get("error_occurred")]
        medians = [b for b in runs if b.get("run_type") == "aggregate" and b.get("aggregate_name") == "median"]
        picked = medians or [b for b in runs if b.get("run_type", "iteration") == "iteration"]
        for b in picked:
            b["name"] = b.get("run_name", b["name"])
            b["run_type"] = "iteration"
            b.pop("aggregate_name", None)
            b["round"] = r
        if merged is None:
            merged = j
            merged["benchmarks"] = []
        merged["benchmarks"] += picked
    json.dump(merged, open(os.path.join(d, f"{side}_all.json"), "w"), indent=1)
EOF
if [[ -n $compare_py ]]; then
  echo
  echo "compare.py (one median per round; its U test treats the rounds as repetitions):"
  "$py" "$compare_py" --no-color benchmarks "$work/json/base_all.json" "$work/json/head_all.json" \
    || echo "compare_builds: compare.py failed (needs numpy and scipy); the table below does not" >&2
fi

echo
set +e
"$py" - "$work/json" "$rounds" "$threshold" <<'EOF'
# Per benchmark: per-round value = median real time over the repetitions (in ns), round ratio = head / base,
# then the median ratio over rounds and its spread (min, max, and the IQR when there are >= 4 rounds).
import json, os, statistics, sys
d, rounds, thr = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
scale = {"ns": 1.0, "us": 1e3, "ms": 1e6, "s": 1e9}

def load(side):
    per_round = [dict() for _ in range(rounds)]
    for b in json.load(open(os.path.join(d, f"{side}_all.json")))["benchmarks"]:
        per_round[b["round"] - 1][b["name"]] = b["real_time"] * scale[b.get("time_unit", "ns")]
    return per_round

base, head = load("base"), load("head")
names = [n for n in head[0] if all(n in b for b in base) and all(n in h for h in head)]
missing = sorted(set().union(*base, *head) - set(names))
rows, failed = [], []
for n in names:
    ratios = sorted(h[n] / b[n] for b, h in zip(base, head))
    med, lo, hi = statistics.median(ratios), ratios[0], ratios[-1]
    iqr = statistics.quantiles(ratios, n=4) if len(ratios) >= 4 else [lo, med, hi]
    if med > 1 + thr and lo > 1.0:
        verdict = "SLOWER"
        failed.append(n)
    elif med > 1 + thr:
        verdict = "noisy"
    elif med < 1 - thr and hi < 1.0:
        verdict = "faster"
    else:
        verdict = "same"
    rows.append((n, statistics.median(b[n] for b in base), statistics.median(h[n] for h in head), med, lo, hi,
                 iqr[0], iqr[2], verdict))
w = max([len(r[0]) for r in rows] + [9])
print(f"{'benchmark':<{w}}  {'base ns':>12}  {'head ns':>12}  {'ratio':>6}  {'[min,':>7} {'max]':>6}"
      f"  {'[q1,':>6} {'q3]':>6}  verdict")
for r in rows:
    print(f"{r[0]:<{w}}  {r[1]:>12.4g}  {r[2]:>12.4g}  {r[3]:>6.3f}  {r[4]:>7.3f} {r[5]:>6.3f}"
          f"  {r[6]:>6.3f} {r[7]:>6.3f}  {r[8]}")
print(f"\n{rounds} interleaved rounds; ratio = head / base time (median over rounds of per-round medians); "
      f"fails when ratio > {1 + thr:.3f} and min > 1")
if missing:
    print("not in both builds (not compared): " + ", ".join(missing))
if failed:
    print("REGRESSION: " + ", ".join(failed))
    sys.exit(1)
EOF
status=$?
set -e
exit "$status"
