#!/usr/bin/env bash
# End-to-end A/B of two granular binaries on the paper's scene, interleaved: per round and layout, A then B (B then
# A on odd rounds), each STEPS steps from the lattice; the value is particle-steps/s from report.json and the
# round's ratio B / A. Prints per layout and size the median ratio over the rounds and its [min, max] (with 5
# rounds, [min, max] covers the true median ratio with probability 94%, whatever the noise), and each side's
# median rate. Both must end on the same state_hash (else exit 1).
#
#   bench/ab_engine.sh [-n ROUNDS] [-s STEPS] [-N "64000 262144"] [-l "1x2 2x1"] [-e "KEY=VALUE ..."]
#                      [-b "KEY=VALUE ..."] [-r CHECKPOINT.h5] BIN_A BIN_B
#
# -r: both continue a checkpoint (a clustered late state, a thinned one) for STEPS steps instead of starting
# from the lattice (the scene is the checkpoint's; -N is ignored).
# A layout RxT is R ranks of T threads, through scripts/mpirun (each rank gets T cores). -e adds --set overrides
# to both sides (a scene variant: a clustered state, a thinned one), -b to B only (a key A does not know).
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
# shellcheck source=SCRIPTDIR/../jobscripts/common.sh
source "$here/jobscripts/common.sh"
rounds=5 steps=2000 sizes="64000" layouts="1x2 2x1" extra="" bonly="" ckpt=""
while getopts "n:s:N:l:e:b:r:" o; do
  case $o in
    n) rounds=$OPTARG ;; s) steps=$OPTARG ;; N) sizes=$OPTARG ;; l) layouts=$OPTARG ;; e) extra=$OPTARG ;; b) bonly=$OPTARG ;; r) ckpt=$OPTARG ;;
    *) echo "usage: $0 [-n ROUNDS] [-s STEPS] [-N SIZES] [-l LAYOUTS] [-e SETS] [-b B_SETS] BIN_A BIN_B" >&2; exit 2 ;;
  esac
done
shift $((OPTIND - 1))
[[ $# -eq 2 ]] || { echo "usage: $0 [options] BIN_A BIN_B" >&2; exit 2; }
bins=("$1" "$2")
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
sets=() bsets=()
for kv in $extra; do sets+=(--set "$kv"); done
for kv in $bonly; do bsets+=(--set "$kv"); done
run_one() {  # BIN RANKS THREADS N [B] -> "rate hash"
  local out="$work/run" own=() scene=()
  rm -rf "$out"
  if [[ -n $ckpt ]]; then
    scene=(--restart "$ckpt" --set "run.steps=$((start + steps))" --set output.checkpoint_at_end=false)
  else
    gr_paper_scene "$4" "$steps"
    scene=("${GR_SCENE[@]}")
  fi
  [[ ${5:-} == B ]] && own=("${bsets[@]}")
  OMP_NUM_THREADS=$3 "$here/scripts/mpirun" -np "$2" "$1" run "${scene[@]}" "${sets[@]}" "${own[@]}" --out "$out" --quiet \
    >/dev/null 2>"$work/err" || { echo "run failed: $1 $2x$3 N=$4: $(tail -1 "$work/err")" >&2; exit 1; }
  echo "$(gr_json "$out/report.json" particle_steps_per_second) $(gr_json "$out/report.json" state_hash)"
}
start=0
if [[ -n $ckpt ]]; then
  start=$(/usr/bin/python3 -c "import h5py, sys; print(int(h5py.File(sys.argv[1], 'r').attrs['step']))" "$ckpt")
  sizes="state"
fi
status=0
printf "%-6s %9s %8s %18s %12s %12s\n" layout N ratio "[min, max]" "A rate" "B rate"
for n in $sizes; do
  for lay in $layouts; do
    r=${lay%x*} t=${lay#*x}
    ratios=() ra=() rb=()
    for ((k = 0; k < rounds; k++)); do
      if ((k % 2 == 0)); then a=$(run_one "${bins[0]}" "$r" "$t" "$n"); b=$(run_one "${bins[1]}" "$r" "$t" "$n" B)
      else b=$(run_one "${bins[1]}" "$r" "$t" "$n" B); a=$(run_one "${bins[0]}" "$r" "$t" "$n"); fi
      [[ ${a#* } == "${b#* }" ]] || { echo "state_hash differs at $lay N=$n: ${a#* } vs ${b#* }" >&2; status=1; }
      ra+=("${a%% *}") rb+=("${b%% *}")
      ratios+=("$(/usr/bin/python3 -c "print(${b%% *} / ${a%% *})")")
    done
    /usr/bin/python3 - "$lay" "$n" "${#ratios[@]}" "${ratios[@]}" "${ra[@]}" "${rb[@]}" <<'PY'
import statistics as s, sys
lay, n, k = sys.argv[1], sys.argv[2], int(sys.argv[3])
v = [float(x) for x in sys.argv[4:]]
q, a, b = v[:k], v[k:2 * k], v[2 * k:]
print(f"{lay:<6} {n:>9} {s.median(q):8.3f}   [{min(q):.3f}, {max(q):.3f}] {s.median(a):12.4g} {s.median(b):12.4g}")
PY
  done
done
exit $status
