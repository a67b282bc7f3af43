#!/bin/bash
# Two-particle check that bench/lammps/in.granular.template's pair_style line is the model granular integrates.
#
# Two spheres (R = 1, m = 1) collide head-on (plus a small tangential relative velocity, for r_s) in a large
# periodic box, with exactly the pair_style / fix / timestep lines of the benchmark input. The measured
#     r_n = -(v_rel . n)_after / (v_rel . n)_before,     r_s = (v_rel . t)_after / (v_rel . t)_before
# are averaged over PHASES contact-onset phases (the initial gap is shifted by fractions of v_rel*dt), because
# velocity Verlet's restitution error is first order in dt and depends on where in a step the contact starts
# (a spread of about +-0.02 and a bias of about -0.007 at dt = 4e-4).
#
# Exact values (docs/PHYSICS.md): paper convention xi'' + gamma xi' + Y xi = 0 -> r_n = r_s = 0.5985;
# literal convention xi'' + 2 gamma xi' + 2 Y xi = 0 -> 0.4791 (phase-averaged Verlet value 0.4725).
# Exit 0 when |<r_n> - exact| and |<r_s> - exact| are both below TOL (default 0.02).
#
# usage: bench/lammps/check_restitution.sh [--convention paper|literal] [--phases N] [--tol X] [--keep DIR]
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
template=$here/in.granular.template
convention=paper
phases=8
tol=0.02
keep=""
Y=1.0e5 gamma=102.0 gamma_s=51.0 dt=4.0e-4
while [[ $# -gt 0 ]]; do
  case $1 in
    --convention) convention=$2; shift 2 ;;
    --phases) phases=$2; shift 2 ;;
    --tol) tol=$2; shift 2 ;;
    --keep) keep=$2; shift 2 ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) echo "error: unknown argument $1" >&2; exit 2 ;;
  esac
done

LMP=${LMP:-lmp}
if ! command -v "$LMP" >/dev/null 2>&1; then
  echo "error: LAMMPS ($LMP) not found; install it with: apt-get install -y lammps" >&2
  exit 2
fi

# The benchmark's pair_style line, verbatim: the check is only worth something if it tests the same line.
pair_line=$(grep -E '^pair_style[[:space:]]+gran/hooke' "$template")
case $convention in
  # kn = Y/2 with reduced mass 1/2 gives omega0^2 = 2 kn = Y; gamma_n = gamma gives b = gamma/2 (see template).
  paper) kn_scale=0.5 damp_scale=1 ;;
  # literal: each particle feels Y xi and gamma v_n, i.e. kn = Y, gamma_n = 2 gamma, gamma_t = 2 gamma_s.
  literal) kn_scale=1 damp_scale=2 ;;
  *) echo "error: --convention must be paper or literal" >&2; exit 2 ;;
esac

# Exact restitution of the unclamped linear spring-dashpot: r_n = exp(-pi b / w), w = sqrt(omega0^2 - b^2),
# r_s = exp(-gamma_t t_coll) with t_coll = pi / w (all in the relative coordinate).
read -r exact_n exact_s tcoll < <(awk -v Y="$Y" -v g="$gamma" -v gs="$gamma_s" -v ks="$kn_scale" -v ds="$damp_scale" 'BEGIN {
  w0sq = 2 * ks * Y; b = ds * g / 2; w = sqrt(w0sq - b * b); pi = atan2(0, -1); tc = pi / w
  printf "%.6f %.6f %.6f\n", exp(-pi * b / w), exp(-ds * gs * tc), tc }')

work=${keep:-$(mktemp -d)}
mkdir -p "$work"
[[ -n $keep ]] || trap 'rm -rf "$work"' EXIT

vn=2.0     # relative normal speed
vt=0.1     # relative tangential speed (small, so the contact normal turns by ~vt*t_coll/2 = 5e-4 rad only)
cat > "$work/in.two" <<LMP
units           lj
dimension       3
boundary        p p p
atom_style      sphere
atom_modify     map array
comm_modify     vel yes
region          box block -20 20 -20 20 -20 20
create_box      1 box
create_atoms    1 single \${x1} 0.0 0.0 units box
create_atoms    1 single \${x2} 0.0 0.0 units box
set             type 1 diameter 2.0
set             type 1 density 0.238732414637843
set             atom 1 vx  $(awk -v v=$vn 'BEGIN{print v/2}') vy  $(awk -v v=$vt 'BEGIN{print v/2}') vz 0.0
set             atom 2 vx -$(awk -v v=$vn 'BEGIN{print v/2}') vy -$(awk -v v=$vt 'BEGIN{print v/2}') vz 0.0
$pair_line
pair_coeff      * *
neighbor        0.5 bin
neigh_modify    delay 0 every 1 check yes
fix             1 all nve
timestep        \${dt}
thermo          0
run             60
print           "TWOBODY \$(vx[1]:%.12g) \$(vy[1]:%.12g) \$(vx[2]:%.12g) \$(vy[2]:%.12g) \$(x[1]:%.12g) \$(y[1]:%.12g) \$(x[2]:%.12g) \$(y[2]:%.12g)"
LMP

results=$work/results.txt
: > "$results"
kn=$(awk -v Y=$Y -v s=$kn_scale 'BEGIN{printf "%.10g", Y*s}')
gn=$(awk -v g=$gamma -v s=$damp_scale 'BEGIN{printf "%.10g", g*s}')
gt=$(awk -v g=$gamma_s -v s=$damp_scale 'BEGIN{printf "%.10g", g*s}')
for ((p = 0; p < phases; p++)); do
  # initial gap = (20 + p/phases) steps of approach: contact starts at phase p/phases within a step
  gap=$(awk -v p=$p -v n="$phases" -v v=$vn -v dt=$dt 'BEGIN{printf "%.12g", (20 + p / n) * v * dt}')
  x1=$(awk -v g="$gap" 'BEGIN{printf "%.12g", -(2 + g) / 2}')
  x2=$(awk -v g="$gap" 'BEGIN{printf "%.12g", (2 + g) / 2}')
  "$LMP" -nocite -log "$work/log.$p" -echo none -in "$work/in.two" -var x1 "$x1" -var x2 "$x2" \
        -var kn "$kn" -var gamma "$gn" -var gamma_s "$gt" -var dt "$dt" > "$work/screen.$p" 2>&1 || {
    echo "error: LAMMPS failed, see $work/screen.$p" >&2; cat "$work/screen.$p" >&2; exit 1; }
  line=$(grep '^TWOBODY' "$work/screen.$p" || true)
  [[ -n $line ]] || { echo "error: no TWOBODY line in $work/screen.$p" >&2; exit 1; }
  # Relative velocity v1 - v2 projected on the contact normal at mid-contact, n = normalize(n_0 + n_end), with
  # n_0 = -x (r1 - r2 at the start) and n_end = (r1 - r2)/|r1 - r2| read 60 steps in, i.e. ~14 steps after the
  # contact ended. The normal turns by ~vt*t_coll/2 during the contact; projecting on the mid-contact normal
  # cancels that to first order (projecting on the x axis instead would shift r_s by ~1%).
  awk -v vn=$vn -v vt=$vt -v p=$p '{
    dvx = $2 - $4; dvy = $3 - $5; dx = $6 - $8; dy = $7 - $9; r = sqrt(dx*dx + dy*dy)
    mx = dx/r - 1; my = dy/r; m = sqrt(mx*mx + my*my); nx = mx/m; ny = my/m
    an = dvx*nx + dvy*ny; at = dvy*nx - dvx*ny
    # before: v_rel = (vn, vt) and n = -x, so v_n,before = -vn (approaching) and v_t,before = (vt)(-1) = -vt
    printf "%d %.6f %.6f\n", p, an / vn, -at / vt }' <<< "$line" >> "$results"
done

summary=$(awk -v en="$exact_n" -v es="$exact_s" -v tol="$tol" '
  { n += 1; sn += $2; ss += $3; if (n == 1 || $2 < mnn) mnn = $2; if (n == 1 || $2 > mxn) mxn = $2
    if (n == 1 || $3 < mns) mns = $3; if (n == 1 || $3 > mxs) mxs = $3 }
  END { an = sn / n; as = ss / n
        ok = (an - en < tol && en - an < tol && as - es < tol && es - as < tol)
        printf "r_n measured %.4f (min %.4f, max %.4f over %d onset phases), exact %.4f, bias %+.4f\n", an, mnn, mxn, n, en, an - en
        printf "r_s measured %.4f (min %.4f, max %.4f), exact %.4f, bias %+.4f\n", as, mns, mxs, es, as - es
        printf "%s\n", ok ? "PASS" : "FAIL" }' "$results")
echo "convention $convention: kn = $kn, gamma_n = $gn, gamma_t = $gt, dt = $dt, t_coll = $tcoll"
echo "$summary"
[[ $(tail -n1 <<< "$summary") == PASS ]]
