#!/usr/bin/env python3
"""Performance model of granular's slab decomposition, calibrated from report.json files (docs/SCALING.md).

    scaling_model.py --calibrate REPORTS... [--save-calibration FILE]    calibrate from runs, then predict
    scaling_model.py --calibration FILE                                 predict from a saved calibration
    options: --particles N... --cores C... --threads T --mode strong|weak|both --per-core N0
             --latency S --bandwidth B/S --alltoall bruck|linear --overlap F --steps-per-rebuild K
             --cost SCENE.toml... [--granular BIN] [--rate PSS_PER_CORE]   core-hours of whole scenes
             --plot PNG (matplotlib, optional)

Per step and rank, with P ranks of T threads on C = P x T cores, N particles in a box of side L:
    t_step = t_compute * imbalance + t_halo + t_allreduce + (t_rebuild + t_migrate + t_alltoall) / k
  t_compute   = c_step * N / (P * T * e_T)          force + integrate, core-seconds per particle-step c_step
  t_rebuild   = c_nbr * N / (P * T * e_T)           cell sort + neighbour lists, once per rebuild (every k steps)
                + 4 alpha + 2 * (N / nL) * 56 B / beta      the rebuild's ghost exchange (counts, id+x+v)
  t_halo      = 2 alpha + 2 faces * (N / nL) * b_ghost / beta     ghost refresh: x and v, b_ghost = 48 B
                (N / nL = n L^2 w is one cell layer of ghosts: face L^2, width w = L / nL >= 2R + skin)
  t_allreduce = ceil(log2 P) * (alpha + 56 B / beta)                   the per-step MAX of 7 doubles
  t_migrate   = 2 alpha + 2 * m_face * 80 B / beta, m_face = lambda_m * n * L^2 particles per face and rebuild
  t_alltoall  = one MPI_Alltoall of P ints per rebuild: bruck ceil(log2 P) * alpha + 2 P log2(P) B / beta,
                linear (P - 1) * alpha
  imbalance   = ceil(nL / P) / (nL / P) * (1 + delta)   whole cell layers per rank, delta = density residual
  slab limit  nL = floor(L / (2R + skin)) ranks; past it the extra cores become threads (T = C / nL).
Efficiency: strong t_step(1 core) / (C * t_step(C)); weak (N = N0 * C) t_step(1 core, N0) / t_step(C).
Only the standard library is needed; --plot needs matplotlib.
"""
import argparse
import glob
import json
import math
import os
import statistics
import subprocess
import sys

BYTES_REFRESH = 48.0  # x and v of a ghost (3 doubles each): the per-step refresh when damping needs v
BYTES_BUILD = 56.0    # id + x + v at a rebuild
BYTES_MIGRANT = 80.0  # id + x + v + a
DEFAULTS = {  # used when a calibration cannot tell (documented in docs/SCALING.md)
    "c_step": 25e-9, "c_nbr": 1.0e-6, "steps_per_rebuild": 70.0, "bytes_per_ghost": BYTES_REFRESH,
    "ghost_messages_per_rank_step": 2.0, "migrate_length": 0.02, "imbalance_residual": 0.0,
    "thread_efficiency": 1.0, "alpha_volume_fraction": 0.074, "radius": 1.0, "cell": 2.6, "dimension": 3,
}


def reports(paths):
    out = []
    for a in paths:
        for m in sorted(glob.glob(a)) or [a]:
            p = os.path.join(m, "report.json") if os.path.isdir(m) else m
            if not p.endswith(".json"):
                continue  # a log beside the run folders, matched by the same glob
            if os.path.isfile(p):
                try:
                    with open(p) as f:
                        r = json.load(f)
                except (OSError, ValueError) as e:
                    print(f"scaling_model: {p}: {e}, skipped", file=sys.stderr)
                    continue
                r["_path"] = p
                out.append(r)
            else:
                print(f"scaling_model: no report.json at {m}, skipped", file=sys.stderr)
    return out


def geometry(r):
    sc = r.get("scene") or {}
    sy, nb = sc.get("system") or {}, sc.get("neighbor") or {}
    R = float(sy.get("radius") or 1.0)
    cell = 2 * R + float(nb.get("skin") or 0.6)
    L = float(sy["box"])
    return L, cell, R, int(sy.get("dimension") or 3), float(sy.get("volume_fraction") or 0.074)


def calibrate(reps):
    """The model's constants from measured runs: compute from the run(s) with the fewest cores, message sizes from
    every run (the byte counts do not depend on contention), imbalance from the most ranks."""
    if not reps:
        raise SystemExit("scaling_model: no reports to calibrate from")
    c = dict(DEFAULTS)
    c["sources"] = [r["_path"] for r in reps]
    cores = lambda r: int(r["ranks"]) * int(r["threads"])
    fewest = min(cores(r) for r in reps)
    base = [r for r in reps if cores(r) == fewest]
    cs, cn, kr = [], [], []
    for r in base:
        t, n = r["timers"], float(r["particles"])
        steps = float(r.get("steps_this_run") or r["steps"])
        rb = max(int(r.get("rebuilds") or 1), 1)
        cs.append((t["force"]["max"] + t["integrate"]["max"]) * cores(r) / (n * steps))
        cn.append(t["neighbor"]["max"] * cores(r) / (n * rb))
        kr.append(steps / rb)
    c["c_step"], c["c_nbr"], c["steps_per_rebuild"] = statistics.median(cs), statistics.median(cn), statistics.median(kr)
    c["measured_particle_steps_per_second_per_core"] = statistics.median(
        float(r["particle_steps_per_second"]) / cores(r) for r in base)
    c["base_config"] = f"{base[0]['ranks']}x{base[0]['threads']}, N = {base[0]['particles']}"
    L, cell, R, dim, alpha = geometry(reps[0])
    c.update(cell=cell, radius=R, dimension=dim, alpha_volume_fraction=alpha)
    bpg, msg, lam, resid, per_rank = [], [], [], [], []
    for r in reps:
        cm = r.get("comm") or {}
        if not cm:
            continue
        L, cell, R, dim, alpha = geometry(r)
        n_layers = int(math.floor(L / cell + 1e-9))
        N, P = float(r["particles"]), int(r["ranks"])
        steps = float(r.get("steps_this_run") or r["steps"])
        ghosts_face = N / n_layers  # one cell layer
        g = cm["ghost_bytes"] / (steps * P)
        per_rank.append({"ranks": P, "particles": int(N), "ghost_bytes_per_rank_step": g,
                         "predicted": 2 * ghosts_face * BYTES_REFRESH,
                         "ghost_messages_per_rank_step": cm["ghost_messages"] / (steps * P)})
        bpg.append(g / (2 * ghosts_face))
        msg.append(cm["ghost_messages"] / (steps * P))
        if P > 1:
            rb = max(int(r.get("rebuilds") or 1), 1)
            scatter = 0.0 if r.get("restart") else N * (P - 1) / P  # the first rebuild scatters the id blocks
            moved = max(float(cm["migrated"]) - scatter, 0.0)
            nL2 = N / L ** 3 * L ** (dim - 1)
            lam.append((moved / (2 * P * max(rb - 1, 1)) / nL2, P))
            ppr = r.get("particles_per_rank") or {}
            if ppr.get("avg"):
                q = math.ceil(n_layers / P) / (n_layers / P)
                resid.append(max(float(ppr["max"]) / float(ppr["avg"]) / q - 1.0, 0.0))
    if bpg:
        # weighted by ranks: a run with more ranks samples more faces (the lattice start is not uniform in x)
        w = [g["ranks"] for g in per_rank]
        c["bytes_per_ghost"] = sum(b * x for b, x in zip(bpg, w)) / sum(w)
        c["ghost_messages_per_rank_step"] = statistics.median(msg)
    if lam:  # weighted by ranks, like the ghost bytes
        c["migrate_length"] = sum(v * w for v, w in lam) / sum(w for _, w in lam)
    if resid:
        c["imbalance_residual"] = max(resid)
    # thread efficiency from 1 x T runs of the base run's N: (throughput(1 x T) / throughput(1 x 1)) / T
    one = [float(r["particle_steps_per_second"]) for r in reps if int(r["ranks"]) == 1 and int(r["threads"]) == 1]
    eff = []
    for r in reps:
        if int(r["ranks"]) == 1 and int(r["threads"]) > 1 and one:
            same = [float(q["particle_steps_per_second"]) for q in reps if int(q["ranks"]) == 1
                    and int(q["threads"]) == 1 and q["particles"] == r["particles"]]
            if same:
                eff.append(float(r["particle_steps_per_second"]) / statistics.median(same) / int(r["threads"]))
    if eff:
        c["thread_efficiency"] = min(statistics.median(eff), 1.0)
    c["ghost_bytes_check"] = per_rank
    return c


def n_layers(c, N):
    L = box(c, N)
    return max(int(math.floor(L / c["cell"] + 1e-9)), 1), L


def box(c, N):
    d, R, a = int(c["dimension"]), c["radius"], c["alpha_volume_fraction"]
    vol = (4.0 / 3.0 * math.pi * R ** 3) if d == 3 else math.pi * R ** 2
    return (N * vol / a) ** (1.0 / d)


def alltoall(P, m):
    if P <= 1:
        return 0.0
    if m.alltoall == "linear":
        return (P - 1) * m.latency
    lg = math.ceil(math.log2(P))
    return lg * m.latency + 2 * P * lg / m.bandwidth  # Bruck: log2 P rounds of about P/2 ints each


def step_time(c, m, N, cores, threads):
    """Seconds per step (max over ranks) and its parts, for N particles on `cores` cores of `threads` threads."""
    nL, L = n_layers(c, N)
    T = max(min(threads, cores), 1)
    P = max(cores // T, 1)
    if P > nL:  # the slab limit: no more ranks than cell layers; the remaining cores become threads
        P = nL
        T = max(cores // P, 1)
    eT = c["thread_efficiency"] if T > 1 else 1.0
    work = N / (P * T * eT)
    k = m.steps_per_rebuild or c["steps_per_rebuild"]
    comp = c["c_step"] * work
    imb = (math.ceil(nL / P) / (nL / P)) * (1.0 + c["imbalance_residual"]) if P > 1 else 1.0
    ghosts_face = N / nL
    d = int(c["dimension"])
    net = P > 1
    halo = (2 * m.latency + 2 * ghosts_face * c["bytes_per_ghost"] / m.bandwidth) if net else 0.0
    halo = max(halo - m.overlap * comp, 0.0) if m.overlap else halo
    allred = math.ceil(math.log2(P)) * (m.latency + 56.0 / m.bandwidth) if net else 0.0
    reb_comp = c["c_nbr"] * work * imb
    reb_comm = (4 * m.latency + 2 * ghosts_face * BYTES_BUILD / m.bandwidth) if net else 0.0
    mface = c["migrate_length"] * (N / L ** d) * L ** (d - 1)
    migr = (2 * m.latency + 2 * mface * BYTES_MIGRANT / m.bandwidth) if net else 0.0
    a2a = alltoall(P, m)
    parts = {
        "compute": comp, "imbalance": comp * (imb - 1.0), "halo": halo, "allreduce": allred,
        "rebuild": (reb_comp + reb_comm) / k, "migration": migr / k, "alltoall": a2a / k,
    }
    return sum(parts.values()), parts, P, T, nL


def predict(c, m, mode, N_or_N0, cores_list):
    rows = []
    for C in cores_list:
        N = N_or_N0 * C if mode == "weak" else N_or_N0
        t, parts, P, T, nL = step_time(c, m, N, C, m.threads)
        if mode == "weak":
            t1, *_ = step_time(c, m, N_or_N0, 1, 1)
            eff = t1 / t
        else:
            t1, *_ = step_time(c, m, N, 1, 1)
            eff = t1 / (C * t)
        rows.append({"mode": mode, "cores": C, "ranks": P, "threads": T, "particles": N, "slab_layers": nL,
                     "per_rank": N / P, "t_step": t, "efficiency": eff, **parts,
                     "particle_steps_per_second": N / t})
    return rows


def print_rows(rows, title):
    print(title)
    print(f"{'cores':>6} {'ranks':>5} {'thr':>3} {'N':>9} {'N/rank':>9} {'step us':>9} {'comp':>8} {'imbal':>8} "
          f"{'halo':>8} {'allred':>7} {'rebuild':>8} {'migr':>7} {'a2a':>7} {'eff':>5}")
    us = 1e6
    for r in rows:
        print(f"{r['cores']:>6} {r['ranks']:>5} {r['threads']:>3} {r['particles']:>9.3g} {r['per_rank']:>9.3g} "
              f"{r['t_step'] * us:>9.1f} {r['compute'] * us:>8.1f} {r['imbalance'] * us:>8.1f} {r['halo'] * us:>8.1f} "
              f"{r['allreduce'] * us:>7.2f} {r['rebuild'] * us:>8.2f} {r['migration'] * us:>7.2f} "
              f"{r['alltoall'] * us:>7.2f} {r['efficiency']:>5.2f}")


def scene_cost(paths, granular, rate, c):
    """Core-hours of whole scenes: N x steps / (particle-steps per second per core), N and steps from granular info."""
    print(f"cost at {rate:.3g} particle-steps/s per core (measured here; see docs/SCALING.md for the late-time factor)")
    print(f"{'scene':<34} {'N':>9} {'steps':>10} {'p-steps':>9} {'core-h':>8} {'slab limit':>10}")
    for s in paths:
        try:
            out = subprocess.run([granular, "info", s, "--json"], check=True, capture_output=True, text=True).stdout
            info = json.loads(out)
        except (OSError, subprocess.CalledProcessError, ValueError) as e:
            print(f"{s:<34} cannot read ({e})")
            continue
        N, steps = float(info["particles"]), float(info["steps"])
        ch = N * steps / rate / 3600.0
        print(f"{os.path.basename(s):<34} {N:>9.3g} {steps:>10.4g} {N * steps:>9.3g} {ch:>8.1f} "
              f"{info.get('max_ranks', info.get('slab_layers', '?')):>10}")


def plot(rows_by_title, png):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("scaling_model: matplotlib not importable, no plot", file=sys.stderr)
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for title, rows in rows_by_title.items():
        ax.plot([r["cores"] for r in rows], [r["efficiency"] for r in rows], "o-", label=title)
    ax.set_xscale("log", base=2)
    ax.set_xlabel("cores")
    ax.set_ylabel("predicted parallel efficiency")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    print(f"wrote {png}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calibrate", nargs="+", metavar="REPORT", help="report.json files, run folders or globs")
    ap.add_argument("--calibration", help="a calibration JSON written by --save-calibration")
    ap.add_argument("--save-calibration", metavar="FILE")
    ap.add_argument("--particles", nargs="+", type=float, default=[1e6, 1e8])
    ap.add_argument("--cores", "--ranks", nargs="+", type=int, dest="cores",
                    default=[1, 16, 64, 128, 147, 256, 1024, 4096])
    ap.add_argument("--threads", type=int, default=1, help="threads per rank (raised past the slab limit)")
    ap.add_argument("--mode", choices=["strong", "weak", "both"], default="strong")
    ap.add_argument("--per-core", type=float, default=32768, help="weak scaling: particles per core")
    ap.add_argument("--latency", type=float, default=1.5e-6, help="seconds per message (default 1.5 us)")
    ap.add_argument("--bandwidth", type=float, default=10e9, help="bytes/s per link (default 10 GB/s)")
    ap.add_argument("--alltoall", choices=["bruck", "linear"], default="bruck")
    ap.add_argument("--overlap", type=float, default=0.0,
                    help="fraction of the compute time that hides the ghost refresh (0: none, pessimistic)")
    ap.add_argument("--steps-per-rebuild", type=float, default=0.0, help="override the calibrated value")
    ap.add_argument("--thread-efficiency", type=float)
    ap.add_argument("--cost", nargs="+", metavar="SCENE", help="core-hours of these scenes")
    ap.add_argument("--granular", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "build",
                                                       "app", "granular"))
    ap.add_argument("--rate", type=float, help="particle-steps/s per core for --cost (default: calibrated)")
    ap.add_argument("--plot", metavar="PNG")
    m = ap.parse_args()

    if m.calibrate:
        c = calibrate(reports(m.calibrate))
    elif m.calibration:
        with open(m.calibration) as f:
            c = {**DEFAULTS, **json.load(f)}
    else:
        c = dict(DEFAULTS)
        print("scaling_model: no calibration given, using the defaults", file=sys.stderr)
    if m.thread_efficiency:
        c["thread_efficiency"] = m.thread_efficiency
    if m.save_calibration:
        with open(m.save_calibration, "w") as f:
            json.dump(c, f, indent=2)
        print(f"wrote {m.save_calibration}")

    print(f"calibration: c_step {c['c_step'] * 1e9:.1f} ns/particle-step, c_nbr {c['c_nbr'] * 1e9:.0f} ns/particle "
          f"per rebuild, every {c['steps_per_rebuild']:.0f} steps; ghost {c['bytes_per_ghost']:.1f} B "
          f"(nominal {BYTES_REFRESH:.0f}), {c['ghost_messages_per_rank_step']:.2f} messages/rank/step; "
          f"migration length {c['migrate_length']:.3g}; imbalance residual {c['imbalance_residual']:.3f}; "
          f"thread efficiency {c['thread_efficiency']:.2f}")
    for g in c.get("ghost_bytes_check", []):
        print(f"  measured {g['ranks']:>3} ranks x {g['particles']}: {g['ghost_bytes_per_rank_step']:.0f} ghost B per "
              f"rank and step, slab-surface law 2 x L^2 x w x n x 48 B = {g['predicted']:.0f} "
              f"({g['ghost_bytes_per_rank_step'] / g['predicted'] - 1:+.1%})")
    print(f"network: latency {m.latency * 1e6:.2f} us, {m.bandwidth / 1e9:.3g} GB/s per link, Alltoall {m.alltoall}, "
          f"overlap {m.overlap:.2f}; times per step in microseconds")
    res = {}
    modes = ["strong", "weak"] if m.mode == "both" else [m.mode]
    for mode in modes:
        if mode == "strong":
            for N in m.particles:
                nL, L = n_layers(c, N)
                title = f"strong N = {N:.3g} (L = {L:.0f}, slab limit {nL} ranks), {m.threads} thread(s)/rank"
                rows = predict(c, m, "strong", N, m.cores)
                print_rows(rows, title)
                res[title] = rows
        else:
            title = f"weak {m.per_core:.0f} particles/core, {m.threads} thread(s)/rank"
            rows = predict(c, m, "weak", m.per_core, m.cores)
            print_rows(rows, title)
            res[title] = rows
    P = max(m.cores)
    print(f"MPI_Alltoall of {P} ints per rebuild: bruck {alltoall(P, argparse.Namespace(alltoall='bruck', latency=m.latency, bandwidth=m.bandwidth)) * 1e6:.1f} us, "
          f"linear {(P - 1) * m.latency * 1e6:.0f} us")
    if m.cost:
        scene_cost(m.cost, m.granular, m.rate or c.get("measured_particle_steps_per_second_per_core")
                   or 1.0 / (c["c_step"] + c["c_nbr"] / c["steps_per_rebuild"]), c)
    if m.plot:
        plot(res, m.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
