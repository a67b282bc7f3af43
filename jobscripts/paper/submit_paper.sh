#!/usr/bin/env bash
# Submits the paper's full-size runs as chains of allocations (jobscripts/slurm/chain.sbatch or
# jobscripts/pbs/chain.pbs), one chain per run, each with its own job name and output folder:
#   fig145      scenes/fig145_paper.toml                          Figs. 1, 2, 4, 5 (1 run)
#   beta_alpha  scenes/beta_alpha_paper.toml, alpha per run       Fig. 3a (6 runs: ALPHAS)
#   beta_r      scenes/beta_r_paper.toml, r per run                Fig. 3b (7 runs: RS)
# Cost (docs/SCALING.md): 2.5e12 particle-steps per run, 16-27 core-hours each at the throughput measured here,
# before the late-time factor; about 14 runs, 230-380 core-hours in all.
#
# Usage: jobscripts/paper/submit_paper.sh [-s slurm|pbs] [-n] [-N NODES] [-c CORES_PER_NODE] [-t THREADS]
#                                          [-w WALLTIME] [-o OUTDIR] [-A ACCOUNT] [-q PARTITION] fig145|beta_alpha|beta_r|all
#   -s  scheduler (default: slurm if sbatch is on PATH, else pbs if qsub is, else print only)
#   -n  print the submission lines, submit nothing (the default when neither scheduler is found)
#   -N nodes per run (1), -c cores per node (64), -t threads per rank (4; ranks = N x c / t, at most the slab
#   limit L / (2R + skin) = 138..278 for these scenes), -w walltime per link (04:00:00), -o output root (out/paper)
# ALPHAS and RS (environment) override the swept values. The chains restart from their newest checkpoint, so
# re-running this script after a failure resubmits only what is not done (a finished chain does nothing).
# Afterwards: scripts/plot_figures.py OUTDIR/fig145; scripts/sweep_beta.sh -R -o OUTDIR/fig3a alpha VALUES...
# (and -o OUTDIR/fig3b r VALUES...) for the beta tables.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(cd "$here/../.." && pwd)

sched=""
dry=0
nodes=1
cpn=64
threads=4
walltime=04:00:00
outroot=$root/out/paper
account=""
partition=""
usage() { sed -n '2,19p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
while getopts "s:nN:c:t:w:o:A:q:h" opt; do
  case $opt in
    s) sched=$OPTARG ;;
    n) dry=1 ;;
    N) nodes=$OPTARG ;;
    c) cpn=$OPTARG ;;
    t) threads=$OPTARG ;;
    w) walltime=$OPTARG ;;
    o) outroot=$OPTARG ;;
    A) account=$OPTARG ;;
    q) partition=$OPTARG ;;
    h)
      usage
      exit 0
      ;;
    *)
      usage >&2
      exit 2
      ;;
  esac
done
shift $((OPTIND - 1))
[[ $# -ge 1 ]] || {
  usage >&2
  exit 2
}
[[ $outroot == /* ]] || outroot=$PWD/$outroot
if [[ -z $sched ]]; then
  if command -v sbatch > /dev/null; then
    sched=slurm
  elif command -v qsub > /dev/null; then
    sched=pbs
  else
    sched=slurm
    dry=1
  fi
fi
np=$((nodes * cpn / threads))

# submit NAME DIR SCENE [KEY=VALUE]: one chain, output in OUTDIR/DIR (the beta runs in the layout
# scripts/sweep_beta.sh -R reads: fig3a/alpha_<VALUE>, fig3b/r_<VALUE>)
submit() {
  local name=$1 out=$outroot/$2 scene=$3 set=${4:-}
  local -a cmd
  [[ -f $scene ]] || {
    echo "error: $scene is missing" >&2
    exit 2
  }
  if [[ $sched == slurm ]]; then
    cmd=(sbatch -J "granular-$name" -N "$nodes" --ntasks-per-node="$cpn" --time="$walltime")
    [[ -n $account ]] && cmd+=(-A "$account")
    [[ -n $partition ]] && cmd+=(-p "$partition")
    cmd+=(--export="ALL,GRANULAR_ROOT=$root,CHAIN_OUT=$out,CHAIN_SCENE=$scene,CHAIN_THREADS=$threads,CHAIN_NP=$np${set:+,CHAIN_SET=$set}"
      "$root/jobscripts/slurm/chain.sbatch")
  else
    cmd=(qsub -N "gr-$name" -l "select=$nodes:ncpus=$cpn:mpiprocs=$((cpn / threads)):ompthreads=$threads"
      -l place=excl -l "walltime=$walltime")
    [[ -n $account ]] && cmd+=(-A "$account")
    [[ -n $partition ]] && cmd+=(-q "$partition")
    cmd+=(-v "GRANULAR_ROOT=$root,CHAIN_OUT=$out,CHAIN_SCENE=$scene,CHAIN_THREADS=$threads,CHAIN_NP=$np${set:+,CHAIN_SET=$set}"
      "$root/jobscripts/pbs/chain.pbs")
  fi
  if ((dry)); then
    printf '%q ' "${cmd[@]}"
    echo
  else
    mkdir -p "$out"
    echo "$name: $("${cmd[@]}")"
  fi
}

for what in "$@"; do
  case $what in
    fig145 | all) submit fig145 fig145 "$root/scenes/fig145_paper.toml" ;;&
    beta_alpha | all)
      for a in ${ALPHAS:-0.011 0.02 0.04 0.06 0.074 0.09}; do
        submit "beta_alpha_$a" "fig3a/alpha_$a" "$root/scenes/beta_alpha_paper.toml" "system.volume_fraction=$a"
      done
      ;;&
    beta_r | all)
      for r in ${RS:-0.2 0.3 0.43 0.6 0.8 0.9 0.95}; do
        submit "beta_r_$r" "fig3b/r_$r" "$root/scenes/beta_r_paper.toml" "contact.restitution=$r"
      done
      ;;&
    fig145 | beta_alpha | beta_r | all) ;;
    *)
      echo "error: unknown run set '$what' (fig145, beta_alpha, beta_r, all)" >&2
      exit 2
      ;;
  esac
done
