#!/bin/bash
#SBATCH --job-name=granular-chain
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=32
#SBATCH --exclusive
#SBATCH --time=04:00:00
#SBATCH --signal=B:USR1@120
#SBATCH --dependency=singleton
#SBATCH --output=granular-chain-%j.out
#SBATCH --open-mode=append
#
# A long cooling run as a chain of allocations. Each job (link):
#   1. restarts from the newest checkpoint in CHAIN_OUT/checkpoints, or starts fresh if there is none;
#   2. runs until Slurm's warning: --signal=B:USR1@120 sends SIGUSR1 to this batch shell (B:) 120 s before the
#      time limit; the shell passes it to mpirun/srun, which forward it to every rank; granular writes a
#      checkpoint and exits 0 (120 s is ample for a parallel-HDF5 checkpoint of 1e6 particles: 48 MB);
#   3. checks whether run.t_end was reached (report.json's time against the scene's run.t_end, or CHAIN_T_END);
#      if so it writes CHAIN_OUT/CHAIN_DONE, if not it submits the next link with --dependency=afterok on itself,
#      so the next link starts only if this one ended cleanly.
# Safe to resubmit by hand at any point: a link only ever continues from the newest checkpoint; --dependency=
# singleton keeps two links (same job name) from running at once, and a lock file in CHAIN_OUT does the same
# without a scheduler; a chain that is done does nothing (raise CHAIN_T_END to extend it); a link that ends
# without a new checkpoint stops the chain instead of resubmitting forever; CHAIN_MAX_LINKS bounds it.
#
# Usage:   sbatch --export=ALL,CHAIN_OUT=$PWD/out/cool,CHAIN_SCENE=$PWD/scenes/fig145_paper.toml jobscripts/slurm/chain.sbatch
# Without Slurm (no SLURM_JOB_ID) it runs the links in a loop right here, emulating the time limit by sending
# SIGUSR1 after CHAIN_LOCAL_SECONDS (default 30) seconds:
#          CHAIN_OUT=out/chain CHAIN_SET="system.particles=4096 run.t_end=2" jobscripts/slurm/chain.sbatch
# Environment: CHAIN_OUT (output folder), CHAIN_SCENE, CHAIN_SET, CHAIN_T_END, CHAIN_THREADS (per rank; default 4
# on a node, 1 locally), CHAIN_NP (default cores / threads), CHAIN_MAX_LINKS (50), CHAIN_SBATCH_ARGS (extra
# sbatch options for the next links; nodes, tasks per node, time, partition, account and job name are passed on
# from this job), GR_LAUNCHER=srun, GRANULAR_BIN.
# Several chains at once: give each its own job name (-J) and CHAIN_OUT; singleton serialises links per name.
set -uo pipefail

# Slurm runs a copy of this script from its spool folder, so find the repository from the submit folder.
for _d in "${GRANULAR_ROOT:-}" "${SLURM_SUBMIT_DIR:-}" "$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"; do
  if [[ -n $_d && -f $_d/jobscripts/common.sh ]]; then
    GRANULAR_ROOT=$(cd "$_d" && pwd)
    break
  fi
done
# shellcheck source=SCRIPTDIR/../common.sh
source "${GRANULAR_ROOT:?set GRANULAR_ROOT to the repository}/jobscripts/common.sh"

link=${CHAIN_LINK:-1}
max_links=${CHAIN_MAX_LINKS:-50}
out=${CHAIN_OUT:-$GRANULAR_ROOT/out/chain}
[[ $out == /* ]] || out=$PWD/$out
cores=$(gr_cores)
if [[ $(gr_scheduler) == slurm ]]; then
  nt=${CHAIN_THREADS:-$((cores >= 4 ? 4 : 1))}
else
  nt=${CHAIN_THREADS:-1}
fi
np=${CHAIN_NP:-$((cores / nt > 0 ? cores / nt : 1))}

if [[ $(gr_scheduler) == slurm ]]; then
  gr_log "link $link of at most $max_links, job $SLURM_JOB_ID, $np ranks x $nt threads, output $out"
  rc=0
  gr_chain_link "$out" 0 "$np" "$nt" || rc=$?
  if ((rc == 10)); then
    if ((link >= max_links)); then
      gr_log "CHAIN_MAX_LINKS = $max_links reached; resubmit by hand to go on"
      exit 0
    fi
    script=${CHAIN_SCRIPT:-$GRANULAR_ROOT/jobscripts/slurm/chain.sbatch}
    # The next link gets this link's allocation: options given on the first sbatch command line (-N, --time,
    # -p, -A, -J) are not in the script's #SBATCH header, so they are passed on explicitly. The job name matters
    # twice: singleton serialises the links of one chain only, so chains with different names run side by side.
    # CHAIN_SBATCH_ARGS adds anything else (e.g. "--qos=long --constraint=cpu").
    resub=(--job-name="${SLURM_JOB_NAME:-granular-chain}" --nodes="${SLURM_JOB_NUM_NODES:-1}")
    [[ -n ${SLURM_NTASKS_PER_NODE:-} ]] && resub+=(--ntasks-per-node="${SLURM_NTASKS_PER_NODE%%(*}")
    [[ -n ${SLURM_JOB_PARTITION:-} ]] && resub+=(--partition="$SLURM_JOB_PARTITION")
    [[ -n ${SLURM_JOB_ACCOUNT:-} ]] && resub+=(--account="$SLURM_JOB_ACCOUNT")
    tl=$(squeue -h -j "$SLURM_JOB_ID" -o %l 2>/dev/null || true)
    [[ $tl =~ ^[0-9:-]+$ ]] && resub+=(--time="$tl")
    read -ra extra <<< "${CHAIN_SBATCH_ARGS:-}"
    # afterok: the next link waits for this job to end with status 0; singleton: and for any other link.
    next=$(sbatch --parsable --dependency="afterok:$SLURM_JOB_ID,singleton" "${resub[@]}" "${extra[@]}" \
      --export="ALL,CHAIN_LINK=$((link + 1)),CHAIN_OUT=$out,GRANULAR_ROOT=$GRANULAR_ROOT" "$script") ||
      gr_die "sbatch of the next link failed; resubmit by hand: sbatch $script"
    gr_log "submitted link $((link + 1)) as job $next"
    exit 0
  fi
  exit "$rc"
fi

# No scheduler: run the links one after another, each cut short by a SIGUSR1 after CHAIN_LOCAL_SECONDS.
limit=${CHAIN_LOCAL_SECONDS:-30}
while :; do
  gr_log "local link $link (time limit emulated: SIGUSR1 after $limit s), $np ranks x $nt threads, output $out"
  rc=0
  gr_chain_link "$out" "$limit" "$np" "$nt" || rc=$?
  ((rc == 10)) || exit "$rc"
  if ((link >= max_links)); then
    gr_log "CHAIN_MAX_LINKS = $max_links reached"
    exit 0
  fi
  link=$((link + 1))
done
