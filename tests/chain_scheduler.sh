#!/usr/bin/env bash
# The scheduler branches of the chain scripts, with stand-ins for sbatch/squeue and qsub/qstat that record what
# they are asked: link 1 runs inside a "job" (SLURM_JOB_ID or PBS_JOBID set), is stopped by the signal (the engine's
# test hook at a known step), and must submit link 2 with afterok on itself and the same allocation (nodes, tasks,
# time, partition/queue, name); link 2, run as the next "job", ends the run (CHAIN_DONE, no further submission)
# bitwise where an unbroken run ends.
# Usage: tests/chain_scheduler.sh slurm|pbs GRANULAR [WORKDIR]
set -uo pipefail
sched=${1:?usage: chain_scheduler.sh slurm|pbs GRANULAR [WORKDIR]}
bin=${2:?granular binary}
work=${3:-$(mktemp -d)}
root=$(cd "$(dirname "$0")/.." && pwd)
rm -rf "$work"
mkdir -p "$work/stubs"
kv="system.particles=2048 run.steps=1500 analysis.enabled=false"

# stand-ins: each records its arguments, one line per call
cat > "$work/stubs/sbatch" << EOF
#!/bin/sh
echo "\$*" >> "$work/submitted"
echo 4242
EOF
printf '#!/bin/sh\necho 12:00:00\n' > "$work/stubs/squeue"
cat > "$work/stubs/qsub" << EOF
#!/bin/sh
echo "\$*" >> "$work/submitted"
echo 4243.server
EOF
cat > "$work/stubs/qstat" << 'EOF'
#!/bin/sh
printf '    Resource_List.select = 8:ncpus=64:mpiprocs=64\n    Resource_List.place = excl\n'
printf '    Resource_List.walltime = 12:00:00\n'
EOF
# mpirun must not see the fake job's variables (Open MPI would ask Slurm or PBS for the allocation), and the
# placement for the fake 8-node job is replaced by the local one of scripts/mpirun
cat > "$work/stubs/mpirun-local" << EOF
#!/usr/bin/env bash
for v in \$(env | sed -n 's/^\\(SLURM_[A-Z_]*\\|PBS_[A-Z_]*\\)=.*/\\1/p'); do unset "\$v"; done
args=()
while ((\$#)); do
  case \$1 in
    --oversubscribe) ;;
    --bind-to | --map-by) shift ;;
    *) args+=("\$1") ;;
  esac
  shift
done
exec "$root/scripts/mpirun" "\${args[@]}"
EOF
chmod +x "$work"/stubs/*

# shellcheck source=SCRIPTDIR/check_lib.sh
source "$root/tests/check_lib.sh"

sets=()
for s in $kv; do sets+=(--set "$s"); done
OMP_NUM_THREADS=1 "$root/scripts/mpirun" -np 2 "$bin" run "${sets[@]}" --quiet --out "$work/full" > "$work/full.log" 2>&1 ||
  fail=1
full=$(hash_of "$work/full")

common=(PATH="$work/stubs:$PATH" MPIRUN="$work/stubs/mpirun-local" GR_BIND=0 GRANULAR_BIN="$bin"
  GRANULAR_ROOT="$root" CHAIN_OUT="$work/chain" CHAIN_NP=2 CHAIN_THREADS=1 CHAIN_SET="$kv")
if [[ $sched == slurm ]]; then
  script=$root/jobscripts/slurm/chain.sbatch
  job1=(SLURM_JOB_ID=99 SLURM_JOB_NAME=fig145 SLURM_JOB_NUM_NODES=8 SLURM_NTASKS_PER_NODE=64 SLURM_CPUS_ON_NODE=2
    SLURM_JOB_PARTITION=cpu SLURM_SUBMIT_DIR="$root")
  job2=(SLURM_JOB_ID=100 SLURM_JOB_NAME=fig145 SLURM_JOB_NUM_NODES=8 SLURM_CPUS_ON_NODE=2 CHAIN_LINK=2)
  expect=("--dependency=afterok:99,singleton" "--job-name=fig145" "--nodes=8" "--ntasks-per-node=64"
    "--partition=cpu" "--time=12:00:00" "CHAIN_LINK=2")
else
  script=$root/jobscripts/pbs/chain.pbs
  job1=(PBS_JOBID=77.server PBS_JOBNAME=fig145 PBS_QUEUE=workq NCPUS=2 PBS_O_WORKDIR="$work" CHAIN_WALLTIME=3600)
  job2=(PBS_JOBID=78.server PBS_JOBNAME=fig145 NCPUS=2 PBS_O_WORKDIR="$work" CHAIN_WALLTIME=3600 CHAIN_LINK=2)
  expect=("-W depend=afterok:77.server" "-N fig145" "-q workq" "-l select=8:ncpus=64:mpiprocs=64" "-l place=excl"
    "-l walltime=12:00:00" "CHAIN_LINK=2")
fi

rc=0
env "${common[@]}" "${job1[@]}" GRANULAR_TEST_HOOKS=signal_at_step=700 "$script" > "$work/link1.log" 2>&1 || rc=$?
cat "$work/link1.log"
check "link 1 exits 0 after the signal (got $rc)" "[[ $rc -eq 0 ]]"
check "link 1 checkpointed at the signal's step" "[[ -f '$work/chain/checkpoints/checkpoint_0000000700.h5' ]]"
check "link 1 submitted exactly one next link" "[[ \$(wc -l < '$work/submitted' 2>/dev/null) -eq 1 ]]"
sub=$(cat "$work/submitted" 2>/dev/null)
echo "submitted: $sub"
for e in "${expect[@]}"; do
  check "the next link is submitted with $e" "[[ \"\$sub\" == *'$e'* ]]"
done
rc=0
env "${common[@]}" "${job2[@]}" GRANULAR_TEST_HOOKS=signal_at_step=700 "$script" > "$work/link2.log" 2>&1 || rc=$?
cat "$work/link2.log"
check "link 2 exits 0 (got $rc)" "[[ $rc -eq 0 ]]"
check "link 2 finished the run (CHAIN_DONE) and submitted nothing" \
  "[[ -f '$work/chain/CHAIN_DONE' && \$(wc -l < '$work/submitted') -eq 1 ]]"
check "the chain ends bitwise where the unbroken run ends" "[[ -n '$full' && '$(hash_of "$work/chain")' == '$full' ]]"
checks_done "chain_scheduler $sched" "$work" "${3:-}"
