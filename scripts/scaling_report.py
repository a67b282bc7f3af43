#!/usr/bin/env python3
"""Scaling table and plots from the report.json files of a ranks x threads sweep.

    scaling_report.py [--mode strong|weak|auto] [--csv FILE] [--png PREFIX] DIR_OR_REPORT_OR_GLOB...

Each argument is a run folder (holding report.json), a report.json, or a glob of either. Per run it prints and
writes (CSV) ranks, threads, cores = ranks x threads, particles, steps, wall seconds, particle-steps/s, speedup,
efficiency, and per timer phase the imbalance max/avg over ranks. Repetitions of the same (ranks, threads,
particles) are reduced to their median throughput.

speedup and efficiency are taken from throughput (particle-steps per second), relative to the run with the
fewest cores (the 1 x 1 run if there is one):
    speedup = P(c) / P(c0),  efficiency = speedup / (c / c0).
For a strong sweep (fixed N) that is T(c0)/T(c) and the usual parallel efficiency; for a weak sweep (N grows with
c) it is the throughput per core relative to the base run, so ideal weak scaling is an efficiency of 1 as well.
--mode auto picks strong when every run has the same N.

Plots (matplotlib, Agg): PREFIX_speedup.png (speedup and efficiency against cores, one line per thread count),
PREFIX_phases.png (stacked per-phase max-over-ranks seconds per step and particle, one bar per configuration).
Needs only the standard library for the table; plots are skipped (with a message) without matplotlib.
"""
import argparse
import csv
import glob
import json
import os
import statistics
import sys

PHASES = ["force", "neighbor", "comm", "integrate", "analysis", "io", "other"]


def find_reports(args):
    paths = []
    for a in args:
        matches = sorted(glob.glob(a)) or [a]
        for m in matches:
            p = os.path.join(m, "report.json") if os.path.isdir(m) else m
            if os.path.isfile(p):
                paths.append(p)
            else:
                print(f"scaling_report: no report.json at {m}, skipped", file=sys.stderr)
    return paths


def load(path):
    with open(path) as f:
        r = json.load(f)
    timers = r.get("timers") or {}
    row = {
        "path": path,
        "ranks": int(r["ranks"]),
        "threads": int(r["threads"]),
        "particles": int(r["particles"]),
        "steps": int(r.get("steps_this_run") or r["steps"]),
        "wall": float(r["wall_seconds"]),
        "pss": float(r["particle_steps_per_second"]),
    }
    row["cores"] = row["ranks"] * row["threads"]
    for ph in PHASES:
        t = timers.get(ph) or {}
        row[f"{ph}_max"] = float(t.get("max") or 0.0)
        row[f"{ph}_avg"] = float(t.get("avg") or 0.0)
    return row


def reduce_reps(rows):
    """One row per (ranks, threads, particles): the repetition with the median throughput."""
    groups = {}
    for r in rows:
        groups.setdefault((r["ranks"], r["threads"], r["particles"]), []).append(r)
    out = []
    for key, g in groups.items():
        g.sort(key=lambda r: r["pss"])
        med = dict(g[(len(g) - 1) // 2])
        med["reps"] = len(g)
        med["pss_min"] = g[0]["pss"]
        med["pss_max"] = g[-1]["pss"]
        med["pss"] = statistics.median(r["pss"] for r in g)
        out.append(med)
    out.sort(key=lambda r: (r["cores"], r["threads"], r["particles"]))
    return out


def table(rows, mode):
    base = min(rows, key=lambda r: (r["cores"], r["threads"]))
    for r in rows:
        r["speedup"] = r["pss"] / base["pss"]
        r["efficiency"] = r["speedup"] / (r["cores"] / base["cores"])
        for ph in PHASES:
            avg = r[f"{ph}_avg"]
            r[f"{ph}_imbalance"] = r[f"{ph}_max"] / avg if avg > 0 else float("nan")
    return base


def print_table(rows, mode, base):
    print(f"{mode} scaling, base {base['ranks']} x {base['threads']} ({base['cores']} cores, "
          f"{base['pss']:.4g} particle-steps/s)")
    head = (f"{'ranks':>5} {'thr':>3} {'cores':>5} {'N':>9} {'steps':>6} {'wall s':>9} {'p-steps/s':>10} "
            f"{'speedup':>7} {'eff':>5} " + " ".join(f"{ph[:5] + ' imb':>9}" for ph in PHASES))
    print(head)
    for r in rows:
        imb = " ".join(f"{r[f'{ph}_imbalance']:9.3f}" for ph in PHASES)
        print(f"{r['ranks']:>5} {r['threads']:>3} {r['cores']:>5} {r['particles']:>9} {r['steps']:>6} "
              f"{r['wall']:>9.3f} {r['pss']:>10.4g} {r['speedup']:>7.3f} {r['efficiency']:>5.2f} {imb}")


def write_csv(rows, path):
    cols = ["ranks", "threads", "cores", "particles", "steps", "reps", "wall", "pss", "pss_min", "pss_max",
            "speedup", "efficiency"]
    cols += [f"{ph}_{k}" for ph in PHASES for k in ("avg", "max", "imbalance")]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["wall_seconds" if c == "wall" else "particle_steps_per_second" if c == "pss" else c
                    for c in cols])
        for r in rows:
            w.writerow([r.get(c, "") for c in cols])
    print(f"wrote {path}")


def plot(rows, mode, prefix):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("scaling_report: matplotlib not importable, no plots", file=sys.stderr)
        return
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    cores_all = sorted({r["cores"] for r in rows})
    for t in sorted({r["threads"] for r in rows}):
        sel = [r for r in rows if r["threads"] == t]
        c = [r["cores"] for r in sel]
        a1.plot(c, [r["speedup"] for r in sel], "o-", label=f"{t} thread(s)/rank")
        a2.plot(c, [r["efficiency"] for r in sel], "o-", label=f"{t} thread(s)/rank")
    c0 = min(cores_all)
    a1.plot(cores_all, [c / c0 for c in cores_all], "k--", lw=0.8, label="ideal")
    a2.axhline(1.0, color="k", ls="--", lw=0.8)
    for a in (a1, a2):
        a.set_xscale("log", base=2)
        a.set_xlabel("cores (ranks x threads)")
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    a1.set_yscale("log", base=2)
    a1.set_ylabel("speedup (throughput)")
    a2.set_ylabel("efficiency")
    a2.set_ylim(0, max(1.1, max(r["efficiency"] for r in rows) * 1.05))
    fig.suptitle(f"granular {mode} scaling")
    fig.tight_layout()
    fig.savefig(f"{prefix}_speedup.png", dpi=120)
    plt.close(fig)
    print(f"wrote {prefix}_speedup.png")

    # Stacked breakdown: max-over-ranks phase seconds, normalised per particle-step and core (core-ns per
    # particle-step), so strong and weak configurations share one scale and ideal scaling is a flat top.
    fig, ax = plt.subplots(figsize=(max(5, 0.7 * len(rows) + 2), 4))
    labels = [f"{r['ranks']}x{r['threads']}" for r in rows]
    bottom = [0.0] * len(rows)
    for ph in PHASES:
        vals = [r[f"{ph}_max"] * r["cores"] / (r["particles"] * r["steps"]) * 1e9 for r in rows]
        if not any(vals):
            continue
        ax.bar(labels, vals, bottom=bottom, label=ph)
        bottom = [b + v for b, v in zip(bottom, vals)]
    ax.set_xlabel("ranks x threads")
    ax.set_ylabel("core-ns per particle-step (max over ranks)")
    ax.set_title(f"granular {mode} scaling: time per phase")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(f"{prefix}_phases.png", dpi=120)
    plt.close(fig)
    print(f"wrote {prefix}_phases.png")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("paths", nargs="+", help="run folders, report.json files, or globs")
    ap.add_argument("--mode", choices=["strong", "weak", "auto"], default="auto")
    ap.add_argument("--csv", help="write the table here (default: scaling.csv beside the first report)")
    ap.add_argument("--png", help="plot prefix (default: the CSV path without .csv)")
    a = ap.parse_args()
    paths = find_reports(a.paths)
    if not paths:
        print("scaling_report: no report.json found", file=sys.stderr)
        return 2
    rows = []
    for p in paths:
        try:
            rows.append(load(p))
        except (OSError, ValueError, KeyError, TypeError) as e:
            print(f"scaling_report: {p}: {e!r}, skipped", file=sys.stderr)
    if not rows:
        return 2
    rows = reduce_reps(rows)
    mode = a.mode
    if mode == "auto":
        mode = "strong" if len({r["particles"] for r in rows}) == 1 else "weak"
    base = table(rows, mode)
    print_table(rows, mode, base)
    csv_path = a.csv or os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(paths[0]))), "scaling.csv")
    write_csv(rows, csv_path)
    prefix = a.png or (csv_path[:-4] if csv_path.endswith(".csv") else csv_path)
    plot(rows, mode, prefix)
    return 0


if __name__ == "__main__":
    sys.exit(main())
