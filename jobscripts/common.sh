# shellcheck shell=bash
# Shared helpers for jobscripts/ and bench/: the MPI environment, finding the binary and a Python with the right
# modules, launching P ranks x T threads with binding, reading report.json and checkpoints, and running a child
# so that a "time is nearly up" signal reaches it (the chain jobs). Source it; it only defines gr_* functions and
# GRANULAR_ROOT.
#
# Every script works in three places, chosen by gr_scheduler: inside a Slurm job (SLURM_JOB_ID set), inside a PBS
# job (PBS_JOBID set), or locally with neither, where it runs plain mpirun at small sizes so that it can be tested
# on a laptop or in CI.

GRANULAR_ROOT=${GRANULAR_ROOT:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}
# a relative GRANULAR_BIN is taken from where the script was started (the scripts may cd to the submit folder)
if [[ -n ${GRANULAR_BIN:-} && $GRANULAR_BIN != /* && -x $GRANULAR_BIN ]]; then
  GRANULAR_BIN=$PWD/$GRANULAR_BIN
fi

gr_log() { printf '[%s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
gr_die() {
  printf 'error: %s\n' "$*" >&2
  exit 2
}

# slurm | pbs | local
gr_scheduler() {
  if [[ -n ${SLURM_JOB_ID:-} ]]; then
    echo slurm
  elif [[ -n ${PBS_JOBID:-} ]]; then
    echo pbs
  else
    echo local
  fi
}

# Open MPI refuses to run as root without these two (containers, CI); CMA single-copy is often blocked there
# (ptrace scope), so use plain shared-memory copies. Messages of up to 32 KB between ranks of a node go eagerly:
# a step's ghost refresh then moves while the interior forces run, instead of waiting in a rendezvous for the
# sender's next MPI call. Harmless for a normal user on a cluster; a value set beforehand wins.
gr_mpi_env() {
  if [[ $(id -u) -eq 0 ]]; then
    export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
  fi
  export OMPI_MCA_btl_vader_single_copy_mechanism=${OMPI_MCA_btl_vader_single_copy_mechanism:-none}
  export OMPI_MCA_btl_vader_eager_limit=${OMPI_MCA_btl_vader_eager_limit:-32768}
}

# Cores available to this job (all nodes together).
gr_cores() {
  local nodes
  case $(gr_scheduler) in
    slurm)
      nodes=${SLURM_JOB_NUM_NODES:-1}
      # SLURM_CPUS_ON_NODE counts the CPUs allocated on this node (hardware threads if hyperthreading is on).
      echo $((${SLURM_CPUS_ON_NODE:-$(env -u OMP_NUM_THREADS nproc)} * nodes))
      ;;
    pbs)
      nodes=1
      [[ -n ${PBS_NODEFILE:-} && -r $PBS_NODEFILE ]] && nodes=$(sort -u "$PBS_NODEFILE" | wc -l)
      echo $((${NCPUS:-$(env -u OMP_NUM_THREADS nproc)} * nodes))
      ;;
    *) env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc ;; # nproc obeys OMP_NUM_THREADS: ignore it here
  esac
}

# Sockets per node (for the ppr:N:socket mapping); 1 if lscpu cannot tell.
gr_sockets() {
  local s
  s=$(lscpu 2>/dev/null | awk -F: '/^Socket\(s\)/ {gsub(/ /, "", $2); print $2}')
  [[ $s =~ ^[0-9]+$ && $s -gt 0 ]] && echo "$s" || echo 1
}

gr_nodes() {
  case $(gr_scheduler) in
    slurm) echo "${SLURM_JOB_NUM_NODES:-1}" ;;
    pbs) if [[ -n ${PBS_NODEFILE:-} && -r $PBS_NODEFILE ]]; then sort -u "$PBS_NODEFILE" | wc -l; else echo 1; fi ;;
    *) echo 1 ;;
  esac
}

# The granular executable: $GRANULAR_BIN, the release build in the repo, or granular on PATH.
gr_find_granular() {
  local c
  for c in "${GRANULAR_BIN:-}" "$GRANULAR_ROOT/build/app/granular" "$(command -v granular 2>/dev/null || true)"; do
    if [[ -n $c && -x $c ]]; then
      echo "$c"
      return 0
    fi
  done
  return 1
}

# A Python that imports the given modules (default: json only). The python3 first on PATH may be a private one
# without Debian's numpy/h5py/matplotlib, so candidates are tried in order and checked by importing.
gr_find_python() {
  local mods=${*:-json} c imports
  imports=$(tr ' ' ',' <<< "$mods")
  for c in "${GRANULAR_PYTHON:-}" /usr/bin/python3 python3 python; do
    [[ -n $c ]] || continue
    c=$(command -v "$c" 2>/dev/null) || continue
    if "$c" -c "import $imports" >/dev/null 2>&1; then
      echo "$c"
      return 0
    fi
  done
  return 1
}

# gr_paper_scene N STEPS [SEED] [SKIN] [JITTER]: the paper's scene (alpha = 0.074, Y = 1e5, gamma = 102, gamma_s =
# 51, dt = 4e-4, the velocity variance and conventions of bench/lammps/in.granular) as granular's --set arguments,
# into the array GR_SCENE, for N particles and STEPS steps (seed 12345, skin 0.6, initial.perturbation 0.1 unless
# given; no analysis, no final checkpoint). bench/vs_lammps, bench/scaling_2core and bench/floor run it.
gr_paper_scene() {
  local n=$1 steps=$2 seed=${3:-12345} skin=${4:-0.6} jitter=${5:-0.1}
  # shellcheck disable=SC2034  # (read by the caller)
  GR_SCENE=(--set system.dimension=3 --set "system.particles=$n" --set system.volume_fraction=0.074
    --set contact.stiffness=1e5 --set contact.normal_damping=102 --set contact.tangential_damping=51
    --set contact.convention=paper --set contact.damping=half_step --set initial.velocity_variance=4
    --set "initial.seed=$seed" --set run.dt=4e-4 --set "run.steps=$steps" --set analysis.enabled=false
    --set "neighbor.skin=$skin" --set "initial.perturbation=$jitter" --set output.checkpoint_at_end=false)
}

# gr_json FILE KEY.PATH: prints the value (numbers and strings as is, null/missing as empty, objects as JSON).
gr_json() {
  local py
  py=$(gr_find_python json) || gr_die "no python3 found (needed to read $1)"
  "$py" - "$1" "$2" << 'PY'
import json, sys
try:
    v = json.load(open(sys.argv[1]))
    for k in sys.argv[2].split("."):
        v = v[k] if isinstance(v, dict) else None
except (OSError, ValueError, KeyError):
    v = None
if v is None:
    pass
elif isinstance(v, (dict, list)):
    print(json.dumps(v))
else:
    print(v)
PY
}

# The newest checkpoint in DIR/checkpoints (names carry a zero-padded 10-digit step, so they sort by step).
gr_newest_checkpoint() {
  local f
  f=$(find "$1/checkpoints" -maxdepth 1 -name 'checkpoint_??????????.h5' 2>/dev/null | sort | tail -n 1)
  [[ -n $f ]] && echo "$f"
}

# gr_h5_attr FILE NAME: an attribute of the checkpoint's root group (or of /particles), via h5py.
gr_h5_attr() {
  local py
  py=$(gr_find_python h5py) || return 1
  "$py" - "$1" "$2" << 'PY'
import sys, h5py
with h5py.File(sys.argv[1], "r") as f:
    for g in (f, f.get("particles")):
        if g is not None and sys.argv[2] in g.attrs:
            v = g.attrs[sys.argv[2]]
            print(v.decode() if isinstance(v, bytes) else (v.item() if hasattr(v, "item") else v))
            break
PY
}

# gr_bind_args NP NT: Open MPI placement for NP ranks x NT threads, on stdout one argument per line.
#  --map-by ppr:K:socket:PE=NT  K ranks per socket, each given NT consecutive cores (processing elements), so the
#                               ranks spread evenly over sockets (and their memory controllers) and each rank's
#                               threads sit on cores of one socket, sharing its L3;
#  --bind-to core               each rank is pinned to exactly its NT cores, so the OS cannot migrate it (and its
#                               first-touch memory) to the other socket;
#  OMP_PLACES=cores, OMP_PROC_BIND=close (set by gr_launch): inside its NT cores, thread i is pinned to core i,
#                               one thread per physical core, neighbours on neighbouring cores.
# If NP x NT exceeds the cores (a local test), binding would make threads share a core in a fixed and unhelpful
# way, so then it oversubscribes without binding.
gr_bind_args() {
  local np=$1 nt=$2 cores sockets nodes ppr
  cores=$(gr_cores)
  sockets=$(gr_sockets)
  nodes=$(gr_nodes)
  if ((np * nt <= cores)) && [[ ${GR_BIND:-1} == 1 ]]; then
    ppr=$(((np + sockets * nodes - 1) / (sockets * nodes)))
    printf '%s\n' --map-by "ppr:$ppr:socket:PE=$nt" --bind-to core
  else
    printf '%s\n' --oversubscribe --bind-to none
  fi
  [[ ${GR_REPORT_BINDINGS:-0} == 1 ]] && printf '%s\n' --report-bindings
  return 0
}

# gr_launch_prefix NP NT: sets the array GR_LAUNCH to the launcher prefix for NP ranks x NT threads and exports
# the MPI and OpenMP environment. GR_LAUNCHER=srun uses Slurm's launcher (cpus-per-task = NT, bound to cores);
# the default is mpirun (Open MPI reads the Slurm or PBS allocation itself).
gr_launch_prefix() {
  local np=$1 nt=$2
  export OMP_NUM_THREADS=$nt OMP_PLACES=${OMP_PLACES:-cores} OMP_PROC_BIND=${OMP_PROC_BIND:-close}
  gr_mpi_env
  if ((np * nt > $(gr_cores))); then
    # more ranks x threads than cores (a local test): busy-waiting ranks and threads would steal the cores the
    # others need, so yield in MPI and sleep in OpenMP barriers (as scripts/mpirun does)
    export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-PASSIVE} OMPI_MCA_mpi_yield_when_idle=${OMPI_MCA_mpi_yield_when_idle:-1}
  fi
  if [[ ${GR_LAUNCHER:-mpirun} == srun ]]; then
    GR_LAUNCH=(srun -n "$np" -c "$nt" --cpu-bind=cores)
  else
    local -a bind
    mapfile -t bind < <(gr_bind_args "$np" "$nt")
    # -x: export the OpenMP settings to ranks on other nodes too
    GR_LAUNCH=("${MPIRUN:-mpirun}" -np "$np" "${bind[@]}" -x OMP_NUM_THREADS -x OMP_PLACES -x OMP_PROC_BIND)
  fi
}

# gr_launch NP NT CMD...: runs CMD on NP ranks x NT threads in the foreground.
gr_launch() {
  local np=$1 nt=$2
  shift 2
  gr_launch_prefix "$np" "$nt"
  gr_log "${GR_LAUNCH[*]} $*"
  "${GR_LAUNCH[@]}" "$@" < /dev/null
}

# gr_run_signalled LIMIT CMD...: runs CMD in the background and waits for it. A SIGUSR1 or SIGTERM that reaches
# this shell (Slurm's --signal=B:USR1@T, a scancel, a PBS qdel) is passed on to CMD; mpirun and srun forward
# SIGUSR1 to every rank, and granular then writes a checkpoint and exits 0. With LIMIT > 0 the shell sends the
# SIGUSR1 itself after LIMIT seconds (PBS has no --signal, and a local run emulates a time limit this way).
# Returns CMD's exit status.
gr_run_signalled() {
  local limit=$1
  shift
  local child timer="" rc=0
  "$@" < /dev/null &
  child=$!
  # shellcheck disable=SC2064 # expand $child now: the trap must signal this child
  trap "gr_log 'time limit near: SIGUSR1 to $child'; kill -USR1 $child 2>/dev/null" USR1
  # shellcheck disable=SC2064
  trap "gr_log 'SIGTERM: passing it on to $child'; kill -TERM $child 2>/dev/null" TERM
  if ((limit > 0)); then
    # the timer's sleep must die with the timer: an orphaned sleep would keep the chain's lock file open
    # (inherited descriptor) and block the next link
    (
      trap 'kill "$s" 2> /dev/null; exit 0' TERM
      sleep "$limit" &
      s=$!
      wait "$s" && kill -USR1 "$child" 2> /dev/null
    ) &
    timer=$!
  fi
  # wait returns early (>128) when a trapped signal arrives; keep waiting until the child has really exited
  while :; do
    wait "$child"
    rc=$?
    ((rc <= 128)) && break
    if ! kill -0 "$child" 2> /dev/null; then
      wait "$child" # already reaped: bash still returns its recorded status
      rc=$?
      break
    fi
  done
  trap - USR1 TERM
  [[ -n $timer ]] && kill "$timer" 2> /dev/null
  return "$rc"
}

# gr_is_done DIR [T_END]: exit 0 if the run in DIR reached its end (report.json's time >= run.t_end - dt/2, or
# steps >= run.steps for a steps-limited scene); prints what it saw. Falls back to the newest checkpoint's
# attributes when report.json is missing.
gr_is_done() {
  local dir=$1 t_end=${2:-} py ckpt ct=""
  py=$(gr_find_python json) || gr_die "no python3 found"
  ckpt=$(gr_newest_checkpoint "$dir" || true)
  [[ -n $ckpt ]] && ct=$(gr_h5_attr "$ckpt" time 2>/dev/null || true)
  "$py" - "$dir/report.json" "$t_end" "$ct" << 'PY'
import json, sys
rep, t_end, ckpt_time = sys.argv[1], sys.argv[2], sys.argv[3]
try:
    r = json.load(open(rep))
except (OSError, ValueError):
    r = {}
run = (r.get("scene") or {}).get("run") or {}
t = r.get("time")
if t is None and ckpt_time:
    t = float(ckpt_time)
dt = float(run.get("dt") or 0.0)
if t_end:
    target = float(t_end)
elif run.get("t_end") is not None:
    target = float(run["t_end"])
else:
    target = None
steps_target = int(run.get("steps") or 0)  # run.steps > 0 overrides run.t_end
if not t_end and steps_target > 0 and r.get("steps") is not None:
    done = int(r["steps"]) >= int(steps_target)
    print(f"steps {r['steps']} of {steps_target}")
    sys.exit(0 if done else 1)
if t is None or target is None:
    print(f"cannot tell (time {t}, t_end {target})")
    sys.exit(1)
print(f"time {t:.6g} of t_end {target:.6g}")
sys.exit(0 if float(t) >= target - 0.5 * dt - 1e-12 * abs(target) else 1)
PY
}

# gr_chain_link OUT LIMIT NP NT: one link of a chained run in OUT. Restarts from the newest checkpoint in
# OUT/checkpoints (or starts from CHAIN_SCENE / the default scene), runs until the signal, and decides:
#   returns 0  the run has reached t_end (OUT/CHAIN_DONE is written; later links do nothing)
#   returns 10 not yet: submit (or run) the next link
#   otherwise  the run failed, or made no progress: stop the chain
# Environment: CHAIN_SCENE (scene file), CHAIN_T_END (overrides run.t_end; extends a finished run when raised),
# CHAIN_SET ("key=value key=value": extra --set for the first link only; a restart keeps the checkpoint's scene).
gr_chain_link() {
  local out=$1 lockfd rc=0
  mkdir -p "$out"
  # One link at a time per output folder, whatever submitted it (a hand resubmission while a link runs exits here).
  exec {lockfd}> "$out/.chain.lock"
  if ! flock -n "$lockfd"; then
    gr_log "another link is running in $out; nothing to do"
    exec {lockfd}>&-
    return 1
  fi
  _gr_chain_link_locked "$@" || rc=$?
  exec {lockfd}>&-
  return "$rc"
}

_gr_chain_link_locked() {
  local out=$1 limit=$2 np=$3 nt=$4 bin before after rc
  local -a args
  if [[ -f $out/CHAIN_DONE && -z ${CHAIN_T_END:-} ]]; then
    gr_log "$out/CHAIN_DONE exists: $(cat "$out/CHAIN_DONE")"
    return 0
  fi
  if [[ -f $out/CHAIN_DONE ]] && gr_is_done "$out" "$CHAIN_T_END" > /dev/null; then
    gr_log "$out already at t_end = $CHAIN_T_END"
    return 0
  fi
  rm -f "$out/CHAIN_DONE"
  bin=$(gr_find_granular) || gr_die "granular not found: build it (cmake --preset release && cmake --build build -j2) or set GRANULAR_BIN"
  before=$(gr_newest_checkpoint "$out" || true)
  if [[ -n $before ]]; then
    # the folder, not the file: granular takes its newest checkpoint that passes its checks (a corrupt newest one
    # is named in a warning and the one before it continues the chain)
    args=(run --restart "$out/checkpoints")
    gr_log "restarting from $before (or the newest valid one before it)"
  else
    # no checkpoint yet: the chain owns its folder, so whatever an unfinished first link left there goes
    args=(run --overwrite)
    [[ -n ${CHAIN_SCENE:-} ]] && args+=("$CHAIN_SCENE")
    local kv
    for kv in ${CHAIN_SET:-}; do
      args+=(--set "$kv")
    done
    gr_log "starting fresh${CHAIN_SCENE:+ from $CHAIN_SCENE}"
  fi
  [[ -n ${CHAIN_T_END:-} ]] && args+=(--set "run.t_end=$CHAIN_T_END")
  args+=(--out "$out")
  gr_launch_prefix "$np" "$nt"
  gr_log "${GR_LAUNCH[*]} $bin ${args[*]}"
  rc=0
  gr_run_signalled "$limit" "${GR_LAUNCH[@]}" "$bin" "${args[@]}" || rc=$?
  if ((rc != 0)); then
    gr_log "granular exited with $rc: the chain stops here"
    return "$rc"
  fi
  local seen
  if seen=$(gr_is_done "$out" "${CHAIN_T_END:-}"); then
    printf '%s (link finished %s)\n' "$seen" "$(date -Is)" > "$out/CHAIN_DONE"
    gr_log "done: $seen"
    return 0
  fi
  after=$(gr_newest_checkpoint "$out" || true)
  if [[ -z $after || $after == "$before" ]]; then
    gr_log "no new checkpoint in $out after this link ($seen): stopping rather than looping"
    return 3
  fi
  gr_log "not done yet: $seen; newest checkpoint $after"
  return 10
}

# gr_sweep_configs CORES_LIST THREADS_LIST: "RANKSxTHREADS" for every cores count c and thread count t that divides
# it (t <= c), one per line.
gr_sweep_configs() {
  local c t
  for c in $1; do
    for t in $2; do
      ((t <= c && c % t == 0)) && echo "$((c / t))x$t"
    done
  done
  return 0
}

# Powers of two up to N, and N itself: 1 2 4 ... N
gr_pow2_upto() {
  local n=$1 c=1 out=""
  while ((c < n)); do
    out+="$c "
    c=$((c * 2))
  done
  echo "$out$n"
}

# gr_sweep strong|weak OUT: runs every configuration of SWEEP_CONFIGS (default: all cores counts in powers of two,
# threads 1, 2, 4, ... up to the cores of a socket), each SWEEP_REPS times, into OUT/<mode>_r<R>_t<T>_<rep>/,
# then tabulates and plots them with scripts/scaling_report.py.
#   strong: N = SWEEP_PARTICLES fixed;  weak: N = SWEEP_PER_CORE x cores.
#   SWEEP_STEPS steps each; SWEEP_SCENE (a scene file) and SWEEP_SET ("key=value ...") are passed to every run.
gr_sweep() {
  local mode=$1 out=$2 bin cores tps configs cfg r t n rep dir py
  bin=$(gr_find_granular) || gr_die "granular not found: build it or set GRANULAR_BIN"
  cores=$(gr_cores)
  tps=$((cores / ($(gr_sockets) * $(gr_nodes))))
  ((tps < 1)) && tps=1
  configs=${SWEEP_CONFIGS:-$(gr_sweep_configs "$(gr_pow2_upto "$cores")" "$(gr_pow2_upto "$tps")")}
  mkdir -p "$out"
  gr_log "$mode scaling on $cores cores: $(tr '\n' ' ' <<< "$configs")"
  for rep in $(seq 1 "${SWEEP_REPS:-1}"); do
    for cfg in $configs; do
      r=${cfg%x*}
      t=${cfg#*x}
      if [[ $mode == weak ]]; then
        n=$((${SWEEP_PER_CORE:-32768} * r * t))
      else
        n=${SWEEP_PARTICLES:-1000000}
      fi
      dir=$out/${mode}_r${r}_t${t}_$rep
      local -a args=(run)
      [[ -n ${SWEEP_SCENE:-} ]] && args+=("$SWEEP_SCENE")
      args+=(--set "system.particles=$n" --set "run.steps=${SWEEP_STEPS:-2000}" --set analysis.enabled=false
        --set output.checkpoint_at_end=false)
      local kv
      for kv in ${SWEEP_SET:-}; do
        args+=(--set "$kv")
      done
      args+=(--overwrite --out "$dir")  # a sweep run again replaces its runs
      gr_launch "$r" "$t" "$bin" "${args[@]}" > "$dir.log" 2>&1 || {
        gr_log "run $cfg failed (see $dir.log)"
        continue
      }
    done
  done
  py=$(gr_find_python numpy matplotlib) || py=$(gr_find_python json) || gr_die "no python3 found"
  "$py" "$GRANULAR_ROOT/scripts/scaling_report.py" --mode "$mode" --csv "$out/$mode.csv" --png "$out/$mode" \
    "$out/${mode}_r"*/report.json
}

# gr_bench_regression OUT: the throughput regression check.
#   1. granular on the benchmark scene (the paper's parameters, BENCH_PARTICLES, BENCH_STEPS, analysis off) on
#      BENCH_CONFIG = RANKSxTHREADS (default: one rank per core), BENCH_REPS times; median particle-steps/s
#      -> OUT/bench.json (with the commit, host, runs);
#   2. against BENCH_BASELINE (a bench.json of an earlier run), fails (status 1) if the median fell by more than
#      BENCH_TOL (default 0.10);
#   3. the Google Benchmark kernels, if built (BENCH_KERNELS, default build/bench/bench_* executables; none: skip): run with
#      repetitions into OUT/kernels_<name>.json and, given BENCH_KERNELS_BASELINE (a folder of such files),
#      compared with Google Benchmark's tools/compare.py (Debian: /usr/share/benchmark/compare.py).
gr_bench_regression() {
  local out=$1 bin cores cfg r t n steps reps py rep dir rc=0
  bin=$(gr_find_granular) || gr_die "granular not found: build it or set GRANULAR_BIN"
  py=$(gr_find_python json) || gr_die "no python3 found"
  cores=$(gr_cores)
  cfg=${BENCH_CONFIG:-${cores}x1}
  r=${cfg%x*}
  t=${cfg#*x}
  n=${BENCH_PARTICLES:-262144}
  steps=${BENCH_STEPS:-2000}
  reps=${BENCH_REPS:-3}
  mkdir -p "$out"
  for rep in $(seq 1 "$reps"); do
    dir=$out/run_$rep
    rm -rf "$dir"
    gr_launch "$r" "$t" "$bin" run --set "system.particles=$n" --set "run.steps=$steps" \
      --set analysis.enabled=false --set output.checkpoint_at_end=false --out "$dir" > "$dir.log" 2>&1 ||
      gr_die "benchmark run $rep failed: see $dir.log"
  done
  "$py" - "$out" "$reps" "${BENCH_BASELINE:-}" "${BENCH_TOL:-0.10}" "$(git -C "$GRANULAR_ROOT" rev-parse --short HEAD 2>/dev/null || echo unknown)" << 'PY' || rc=$?
import json, os, socket, statistics, sys
out, reps, baseline, tol, commit = sys.argv[1], int(sys.argv[2]), sys.argv[3], float(sys.argv[4]), sys.argv[5]
runs = [json.load(open(os.path.join(out, f"run_{i}", "report.json"))) for i in range(1, reps + 1)]
pss = [r["particle_steps_per_second"] for r in runs]
res = {"commit": commit, "host": socket.gethostname(), "particles": runs[0]["particles"], "steps": runs[0]["steps"],
       "ranks": runs[0]["ranks"], "threads": runs[0]["threads"], "particle_steps_per_second": pss,
       "particle_steps_per_second_median": statistics.median(pss)}
json.dump(res, open(os.path.join(out, "bench.json"), "w"), indent=2)
med = res["particle_steps_per_second_median"]
print(f"benchmark: {res['particles']} particles x {res['steps']} steps on {res['ranks']} x {res['threads']}: "
      f"median {med:.4g} particle-steps/s (min {min(pss):.4g}, max {max(pss):.4g})")
if baseline:
    b = json.load(open(baseline))
    ref = b["particle_steps_per_second_median"]
    change = med / ref - 1
    print(f"against {baseline} (commit {b.get('commit')}): {change:+.1%} (tolerance -{tol:.0%})")
    if change < -tol:
        print("REGRESSION")
        sys.exit(1)
PY
  local k name kpy
  local -a kernels=()
  if [[ ${BENCH_KERNELS:-} == none ]]; then
    kernels=()
  elif [[ -n ${BENCH_KERNELS:-} ]]; then
    read -ra kernels <<< "$BENCH_KERNELS"
  else
    for k in "$GRANULAR_ROOT"/build/bench/bench_*; do
      [[ -x $k && -f $k ]] && kernels+=("$k")
    done
  fi
  for k in "${kernels[@]}"; do
    name=$(basename "$k")
    gr_log "kernel benchmark $name"
    OMP_NUM_THREADS=1 "$k" --benchmark_repetitions="${BENCH_KERNEL_REPS:-3}" \
      --benchmark_out="$out/kernels_$name.json" --benchmark_out_format=json > "$out/kernels_$name.log" 2>&1 || {
      gr_log "$name failed: see $out/kernels_$name.log"
      rc=1
      continue
    }
    if [[ -n ${BENCH_KERNELS_BASELINE:-} && -f $BENCH_KERNELS_BASELINE/kernels_$name.json ]]; then
      kpy=$(gr_find_python numpy scipy) || { gr_log "compare.py needs numpy and scipy: skipped"; continue; }
      "$kpy" "${BENCH_COMPARE:-/usr/share/benchmark/compare.py}" benchmarks \
        "$BENCH_KERNELS_BASELINE/kernels_$name.json" "$out/kernels_$name.json" | tee "$out/compare_$name.txt"
    fi
  done
  return "$rc"
}
