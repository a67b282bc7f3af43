#!/bin/bash
#SBATCH --job-name=granular-weak
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=64
#SBATCH --exclusive
#SBATCH --time=02:00:00
#SBATCH --output=granular-weak-%j.out
#
# Weak scaling of granular over ranks x threads on one node (more nodes: raise the node count; the sweep
# uses every core of the allocation). For each cores count c = 1, 2, 4, ..., all and each thread count t = 1, 2,
# 4, ... up to the cores of a socket that divides c, it runs c/t ranks x t threads:
#   N = SWEEP_PER_CORE x c (default 32768 per core, the default scene per core): efficiency = throughput per
#   core against the smallest run (ideal: flat);
#   SWEEP_STEPS steps (default 2000), analysis off, SWEEP_REPS repetitions (default 1), SWEEP_SET extra --set.
# Placement (jobscripts/common.sh, gr_bind_args): Open MPI
#   mpirun -np R --map-by ppr:K:socket:PE=T --bind-to core
# puts K = R / sockets ranks on each socket and gives each T consecutive cores (PE = processing elements), so
# ranks are spread evenly over the sockets and their memory controllers and a rank's threads share one L3;
# --bind-to core pins each rank to exactly those T cores, so it cannot migrate away from its first-touch memory.
# Inside a rank OMP_PLACES=cores, OMP_PROC_BIND=close pin thread i to the i-th of those cores, one thread per
# physical core. GR_REPORT_BINDINGS=1 prints the bindings; GR_LAUNCHER=srun uses srun -c T --cpu-bind=cores.
# The allocation asks for one task slot per core (ntasks-per-node = cores, exclusive) so that any R x T <= cores
# fits Open MPI's slot count.
# Results: SWEEP_OUT (default out/weak) / weak_r<R>_t<T>_<rep>/report.json, then scripts/scaling_report.py
# writes weak.csv, weak_speedup.png and weak_phases.png there.
# Without a scheduler it runs here at a small size: 4096 per core, 200 steps (override with the same variables).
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

out=${SWEEP_OUT:-$GRANULAR_ROOT/out/weak}
[[ $out == /* ]] || out=$PWD/$out
if [[ $(gr_scheduler) == local ]]; then
  export SWEEP_PER_CORE=${SWEEP_PER_CORE:-4096}
  export SWEEP_STEPS=${SWEEP_STEPS:-200}
fi
gr_sweep weak "$out"
