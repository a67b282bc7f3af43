#!/usr/bin/env bash
# initial.from: a run started from a state file.
# Round trip: a run writes a checkpoint, scripts/to_lammps_data.py turns it into a LAMMPS data file; a short run from
# the checkpoint (as an HDF5 initial state), from the data file, from the data file with its lines reversed and from
# the HDF5 file with its rows permuted (and /particles/id saying so) must end with the same state_hash, on 1, 2 and
# 3 ranks, in 3D and 2D. Bad files: each must end with exit 2 and one error: line naming what is wrong. Good ones: a
# box shifted to [-L, 0), a cold state with live contacts, and a restart of a run whose state file is gone.
# Usage: tests/initial_from.sh path/to/granular [python3 with numpy and h5py]
set -uo pipefail
bin=$1
py=${2:-python3}
here=$(cd "$(dirname "$0")" && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mpirun=("$here/../scripts/mpirun")
export OMP_NUM_THREADS=1
fail=0
pass=0

hash_of() { grep -o '"state_hash": *"[0-9a-f]*"' "$1/report.json" | grep -o '[0-9a-f]\{16,\}'; }

# scene for the continued runs: everything but N and L, which come from the file
scene() {  # dim from -> file
  printf '[system]\ndimension = %s\n[initial]\nfrom = "%s"\n[run]\nt_end = 0.1\n[analysis]\nenabled = false\n' "$1" "$2"
}

for dim in 3 2; do
  d="$tmp/d$dim"
  mkdir -p "$d"
  n=1000
  [[ $dim == 2 ]] && n=900
  OMP_NUM_THREADS=1 "$bin" run --quiet --set system.dimension=$dim --set system.particles=$n \
    --set run.t_end=0.2 --set analysis.enabled=false --out "$d/ref" >/dev/null 2>&1 ||
    { echo "FAIL: could not make the ${dim}D reference checkpoint"; exit 1; }
  cks=("$d"/ref/checkpoints/checkpoint_*.h5)
  ckpt=${cks[0]}
  "$py" "$here/../scripts/to_lammps_data.py" "$ckpt" -o "$d/state.data" >/dev/null || { echo "FAIL: to_lammps_data.py"; exit 1; }
  # the same state, other orders: data lines reversed; HDF5 rows permuted with /particles/id
  "$py" - "$ckpt" "$d/state.data" "$d" <<'EOF' || { echo "FAIL: could not write the permuted states"; exit 1; }
import sys, h5py, numpy as np
ckpt, data, d = sys.argv[1:4]
lines = open(data).read().split("\n")
out, sec, body = [], None, []
def flush():
    global body
    rows = [l for l in body if l.strip()]
    out.extend([""] + rows[::-1] + [""]) if rows else out.extend(body)
    body = []
for l in lines:
    if l.startswith("Atoms") or l.startswith("Velocities"):
        if sec: flush()
        out.append(l); sec = l
    elif sec: body.append(l)
    else: out.append(l)
flush()
open(d + "/reversed.data", "w").write("\n".join(out) + "\n")
with h5py.File(ckpt, "r") as f:
    ids, x, v, box = f["particles/id"][...], f["particles/position"][...], f["particles/velocity"][...], f.attrs["box"]
perm = np.random.default_rng(7).permutation(len(ids))
with h5py.File(d + "/permuted.h5", "w") as g:
    g["particles/position"] = x[perm]; g["particles/velocity"] = v[perm]; g["particles/id"] = ids[perm].astype(np.uint64)
    g.attrs["box"] = box
EOF
  ref=""
  for c in "1 $ckpt" "2 $d/state.data" "3 $d/reversed.data" "2 $d/permuted.h5" "1 $d/state.data"; do
    read -r np file <<<"$c"
    tag=$(basename "$file")_$np
    scene "$dim" "$file" >"$d/$tag.toml"
    if ! "${mpirun[@]}" -np "$np" "$bin" run "$d/$tag.toml" --quiet --out "$d/run_$tag" >"$d/out" 2>"$d/err"; then
      echo "FAIL: ${dim}D from $file on $np ranks exited $?:"; sed 's/^/    /' "$d/err" | head -n 5
      fail=$((fail + 1)); continue
    fi
    h=$(hash_of "$d/run_$tag")
    [[ -z $ref ]] && ref=$h
    if [[ -n $h && $h == "$ref" ]]; then pass=$((pass + 1)); else
      echo "FAIL: ${dim}D from $file on $np ranks: state_hash $h, from the checkpoint $ref"; fail=$((fail + 1))
    fi
  done
  # N and L are the file's
  if grep -q "\"particles\": *$n\b" "$d/run_state.data_2/report.json"; then pass=$((pass + 1)); else
    echo "FAIL: ${dim}D report.json does not hold the file's $n particles"; fail=$((fail + 1))
  fi
done

# ---- bad files ------------------------------------------------------------------------------------------------
d="$tmp/d3"
cks=("$d"/ref/checkpoints/checkpoint_*.h5)
ckpt=${cks[0]}
"$py" - "$ckpt" "$d" <<'EOF' || { echo "FAIL: could not write the bad states"; exit 1; }
import sys, h5py, numpy as np
ckpt, d = sys.argv[1:3]
with h5py.File(ckpt, "r") as f:
    ids, x, v, box = f["particles/id"][...], f["particles/position"][...], f["particles/velocity"][...], f.attrs["box"]
def write(name, x=x, v=v, ids=ids, box=box, skip=()):
    with h5py.File(f"{d}/{name}.h5", "w") as g:
        for key, val in (("position", x), ("velocity", v), ("id", ids)):
            if key not in skip and val is not None: g["particles/" + key] = val
        if box is not None: g.attrs["box"] = box
write("cold", v=0.1 * v)  # good: its contacts' stored energy turns kinetic as they open
write("no_velocity", skip=("velocity",))
write("no_box", box=None)
write("flat", x=x[:, :2])
write("short_v", v=v[:-1])
xn = v.copy(); xn[3, 1] = np.nan; write("nan", v=xn)
xo = x.copy(); xo[5, 2] = box; write("outside", x=xo)
dup = ids.copy(); dup[700] = dup[10]; write("dup_ids", ids=dup)
big = ids.copy(); big[0] = len(ids); write("big_id", ids=big)
xc = x.copy(); xc[1] = xc[0] + [0.5, 0, 0]; write("overlap", x=xc)
sm = np.random.default_rng(1).uniform(0, 5, (10, 3)); write("small_box", x=sm, v=np.zeros((10, 3)), ids=None, box=5.0)
text = open(f"{d}/state.data").read()
open(f"{d}/no_velocities.data", "w").write(text[: text.index("\nVelocities")] + "\n")
lines = text.split("\n"); i = lines.index("Atoms # sphere") + 2
lines[i + 1] = lines[i].split(" ", 1)[0] + " " + lines[i + 1].split(" ", 1)[1]
open(f"{d}/dup_atom.data", "w").write("\n".join(lines))
open(f"{d}/garbage.txt", "w").write("hello\nthis is no state\n1 2 3\n")
open(f"{d}/atomic.data", "w").write(text.replace("Atoms # sphere", "Atoms # atomic"))
h = text.split("\n")  # h[5:8]: the xlo xhi, ylo yhi, zlo zhi lines
open(f"{d}/not_cubic.data", "w").write("\n".join(h[:7] + ["0 50 zlo zhi"] + h[8:]))
# a good file: the box shifted to [-L, 0), the positions x - L
L = float(box)
out, sec = [], None
for k, l in enumerate(h):
    t = l.split()
    if 5 <= k <= 7:
        l = f"{-L!r} 0.0 {t[2]} {t[3]}"
    elif l.startswith(("Atoms", "Velocities")):
        sec = t[0]
    elif sec == "Atoms" and len(t) == 7:
        l = " ".join(t[:4] + [repr(float(c) - L) for c in t[4:]])
    out.append(l)
open(f"{d}/shifted.data", "w").write("\n".join(out))
EOF
f="$d"
# ranks | message pattern (grep -E) | file | extra arguments
cases=(
  "1|missing dataset /particles/velocity|$f/no_velocity.h5|"
  "2|missing root attribute 'box'|$f/no_box.h5|"
  "1|/particles/position has shape \(1000 x 2\), expected \(N x 3\)|$f/flat.h5|"
  "2|/particles/velocity has shape \(999 x 3\), expected \(1000 x 3\)|$f/short_v.h5|"
  "2|particle 3 \(row 3\): /particles/velocity\[1\] = nan is not finite|$f/nan.h5|"
  "1|particle 5 \(row 5\): /particles/position\[2\] = [0-9.e+]+ is outside the box \[0, |$f/outside.h5|"
  "3|/particles/id holds id 10 twice \(rows 10 and 700\)|$f/dup_ids.h5|"
  "2|/particles/id\[0\] = 1000 is outside 0\.\.999|$f/big_id.h5|"
  "2|particles overlap by [0-9.]+ R at the start, deeper than stability\.max_overlap = 0\.2 R|$f/overlap.h5|"
  "1|fewer than 3 neighbour cells|$f/small_box.h5|"
  "2|system\.particles = 999 disagrees with initial\.from .*state\.data \(LAMMPS data\), which holds 1000 particles|$f/state.data|--set system.particles=999"
  "1|system\.box = 30 disagrees with initial\.from .*, whose box is|$ckpt|--set system.box=30"
  "1|system\.volume_fraction = 0\.1 disagrees with initial\.from .* give 0\.07|$ckpt|--set system.volume_fraction=0.1"
  "1|particle 0 \(LAMMPS atom 1\): diameter 2 but system\.radius = 1\.5|$f/state.data|--set system.radius=1.5"
  "2|the LAMMPS data file has no Velocities section|$f/no_velocities.data|"
  "2|atom id 1 appears twice in the Atoms section|$f/dup_atom.data|"
  "1|the Atoms section is atom_style atomic, expected sphere|$f/atomic.data|"
  "1|the LAMMPS box is not cubic: xhi - xlo = [0-9.]+, zhi - zlo = 50|$f/not_cubic.data|"
  "2|garbage\.txt: is neither an HDF5 file .* nor a LAMMPS data file|$f/garbage.txt|"
  "1|initial\.from .*nothing\.h5: cannot open the file|$f/nothing.h5|"
)
k=0
for c in "${cases[@]}"; do
  IFS='|' read -r np pattern file extra <<<"$c"
  read -r -a more <<<"$extra"
  k=$((k + 1))
  "${mpirun[@]}" -np "$np" "$bin" run --set "initial.from=$file" --set run.t_end=0.01 --set analysis.enabled=false \
    "${more[@]}" --out "$tmp/bad$k" >"$tmp/out" 2>"$tmp/err"
  rc=$?
  nerr=$(grep -c '^error:' "$tmp/err")
  # a refused input leaves no results behind
  if [[ -e $tmp/bad$k/series.csv || -e $tmp/bad$k/report.json ]]; then
    echo "FAIL: initial.from=$file $extra left results in its folder"
    fail=$((fail + 1))
  elif [[ $rc -eq 2 && $nerr -eq 1 ]] && grep '^error:' "$tmp/err" | grep -Eq -- "$pattern"; then
    pass=$((pass + 1))
  else
    fail=$((fail + 1))
    echo "FAIL: np=$np initial.from=$(basename "$file") $extra -> exit $rc (want 2), $nerr error lines, want /$pattern/:"
    sed 's/^/    /' "$tmp/err" | head -n 5
  fi
done
# a shifted box is mapped into [0, L)
if "${mpirun[@]}" -np 2 "$bin" run --set "initial.from=$f/shifted.data" --set run.t_end=0.01 \
  --set analysis.enabled=false --out "$tmp/shifted" >"$tmp/out" 2>"$tmp/err"; then pass=$((pass + 1)); else
  echo "FAIL: a LAMMPS box shifted to [-L, 0) was refused:"; sed 's/^/    /' "$tmp/err" | head -n 5
  fail=$((fail + 1))
fi
# a state with live contacts and slow particles: the kinetic energy rises at first, the total does not
if "${mpirun[@]}" -np 2 "$bin" run --set "initial.from=$f/cold.h5" --set run.t_end=0.5 \
  --set analysis.enabled=false --out "$tmp/cold" >"$tmp/out" 2>"$tmp/err"; then pass=$((pass + 1)); else
  echo "FAIL: a cold state with contacts was stopped:"; sed 's/^/    /' "$tmp/err" | head -n 5
  fail=$((fail + 1))
fi
# a restart of such a run continues from its own checkpoint and does not read the state file again
cp "$f/state.data" "$tmp/gone.data"
if "$bin" run --set "initial.from=$tmp/gone.data" --set run.t_end=0.02 --set analysis.enabled=false --quiet \
  --out "$tmp/chain" >"$tmp/out" 2>"$tmp/err" && rm "$tmp/gone.data" &&
  "$bin" run --restart "$tmp/chain/checkpoints" --set run.t_end=0.04 --quiet --out "$tmp/chain" >"$tmp/out" 2>"$tmp/err"; then
  pass=$((pass + 1))
else
  echo "FAIL: a restart of a run from a state file that is gone:"; sed 's/^/    /' "$tmp/err" | head -n 5
  fail=$((fail + 1))
fi
echo "initial.from: $pass passed, $fail failed"
[[ $fail -eq 0 ]]
