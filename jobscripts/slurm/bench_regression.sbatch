#!/bin/bash
#SBATCH --job-name=granular-bench
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=64
#SBATCH --exclusive
#SBATCH --time=00:30:00
#SBATCH --output=granular-bench-%j.out
#
# Throughput regression check (jobscripts/common.sh, gr_bench_regression): granular on the paper's scene with
# BENCH_PARTICLES (default 262144) x BENCH_STEPS (2000), analysis and the final checkpoint off, BENCH_REPS (3)
# times on BENCH_CONFIG = RxT (default one rank per core, bound as in the scaling scripts); the median
# particle-steps/s goes to BENCH_OUT/bench.json and is compared with BENCH_BASELINE (an earlier bench.json):
# exit 1 if it dropped by more than BENCH_TOL (0.10). Then the Google Benchmark kernels in build/bench/ (if built)
# with repetitions, compared by compare.py with BENCH_KERNELS_BASELINE (a folder of earlier kernels_*.json).
# Run it on an exclusive node: busy-polling MPI ranks lose orders of magnitude when anything else shares a core.
# Without a scheduler it runs here at 32768 particles, 300 steps, on all local cores.
set -uo pipefail

# The scheduler runs a copy of this script from its spool folder, so find the repository from the submit folder.
for _d in "${GRANULAR_ROOT:-}" "${SLURM_SUBMIT_DIR:-}" "${PBS_O_WORKDIR:-}" "$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"; do
  if [[ -n $_d && -f $_d/jobscripts/common.sh ]]; then
    GRANULAR_ROOT=$(cd "$_d" && pwd)
    break
  fi
done
# shellcheck source=SCRIPTDIR/../common.sh
source "${GRANULAR_ROOT:?set GRANULAR_ROOT to the repository}/jobscripts/common.sh"
if [[ -n ${PBS_O_WORKDIR:-} ]]; then cd "$PBS_O_WORKDIR" || exit 2; fi

out=${BENCH_OUT:-$GRANULAR_ROOT/out/bench}
[[ $out == /* ]] || out=$PWD/$out
if [[ $(gr_scheduler) == local ]]; then
  export BENCH_PARTICLES=${BENCH_PARTICLES:-32768} BENCH_STEPS=${BENCH_STEPS:-300}
fi
gr_bench_regression "$out"
