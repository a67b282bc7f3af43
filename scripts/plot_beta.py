#!/usr/bin/env python3
"""The paper's Fig. 3 from a beta sweep: beta against alpha (Fig. 3a) or against r (Fig. 3b).

    plot_beta.py SWEEP_DIR alpha|r [--dest FILE] [--title TEXT]

Reads SWEEP_DIR/beta_<alpha|r>.csv, the per-run table that scripts/sweep_beta.sh writes, and draws every run's
beta (window fit, small markers) and, per value, the mean over the seeds with the seeds' standard deviation as the
error bar (the fit's own stderr where a value has one run). The late-time slope of the last decade is drawn beside
it. Horizontal lines mark the paper's two regimes: beta = 2 (homogeneous cooling) and beta = D/2 = 1.5 (clustering).
Where the runs' folders are there too (SWEEP_DIR/<alpha|r>_<VALUE>[_s<SEED>]/series.csv), a second panel draws
E(t)/E(0) of each value's first seed on log-log axes, as the paper's insets do. Writes FILE (default
SWEEP_DIR/fig3_beta_<alpha|r>.png). Needs numpy and matplotlib.
"""
import argparse
import csv
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def number(s):
    try:
        return float(s)
    except (TypeError, ValueError):
        return float("nan")


def energy_curves(sweep_dir, kind, rows):
    """(value, t, E / E(0)) of each value's first seed whose folder holds a series.csv, in the table's order."""
    out = []
    for v in dict.fromkeys(r[kind] for r in rows):
        seeds = sorted(r["seed"] for r in rows if r[kind] == v and r["seed"])
        name = f"{kind}_{v}_s{seeds[0]}" if seeds else f"{kind}_{v}"
        try:
            with open(os.path.join(sweep_dir, name, "series.csv")) as fh:
                s = list(csv.DictReader(fh))
        except OSError:
            continue
        t = np.array([number(r["t"]) for r in s])
        e = np.array([number(r["E"]) for r in s])
        keep = (t > 0) & np.isfinite(e) & (e > 0)
        if keep.any() and e[0] > 0:
            out.append((number(v), t[keep], e[keep] / e[0]))
    return sorted(out, key=lambda c: c[0])


def draw_energies(ax, curves, kind):
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, len(curves)))
    for (v, t, e), c in zip(curves, colours):
        ax.loglog(t, e, color=c, lw=1.2, label=(r"$\alpha$" if kind == "alpha" else "$r$") + f" = {v:g}")
    ax.set_xlabel("t")
    ax.set_ylabel("E(t) / E(0)")
    ax.set_title("energy decay, first seed of each value", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep_dir")
    ap.add_argument("kind", choices=["alpha", "r"])
    ap.add_argument("--dest")
    ap.add_argument("--title")
    a = ap.parse_args()
    path = os.path.join(a.sweep_dir, f"beta_{a.kind}.csv")
    try:
        with open(path) as fh:
            rows = list(csv.DictReader(fh))
    except OSError as e:
        sys.exit(f"error: {path}: {e.strerror} (run scripts/sweep_beta.sh first)")
    if not rows:
        sys.exit(f"error: {path} has no runs")
    x = np.array([number(r[a.kind]) for r in rows])
    curves = energy_curves(a.sweep_dir, a.kind, rows)
    if curves:
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10.4, 3.8))
        draw_energies(ax2, curves, a.kind)
    else:
        fig, ax = plt.subplots(figsize=(5.2, 3.8))
    for key, colour, label, shift in (("beta", "C0", "window fit", 0.0),
                                      ("beta_last_decade", "C1", "last-decade slope", 0.01)):
        y = np.array([number(r[key]) for r in rows])
        se = np.array([number(r.get("beta_stderr")) for r in rows]) if key == "beta" else None
        dx = shift * (np.nanmax(x) - np.nanmin(x) if len(x) > 1 else 1.0)
        ax.plot(x + dx, y, ".", color=colour, alpha=0.45, ms=5)
        vals = sorted(set(v for v in x if np.isfinite(v)))
        m, err = [], []
        for v in vals:
            ys = y[(x == v) & np.isfinite(y)]
            if ys.size == 0:
                m.append(np.nan)
                err.append(np.nan)
            elif ys.size > 1:
                m.append(ys.mean())
                err.append(ys.std(ddof=1))
            else:
                m.append(ys[0])
                err.append(se[(x == v) & np.isfinite(y)][0] if se is not None else np.nan)
        err = np.array(err, dtype=float)
        yerr = None if np.all(np.isnan(err)) else np.nan_to_num(err)  # (no bar where a value has no spread to show)
        ax.errorbar(np.array(vals) + dx, m, yerr=yerr, fmt="o-", color=colour, ms=5, capsize=3, label=label)
    ax.axhline(2.0, color="0.4", ls="--", lw=0.8)
    ax.axhline(1.5, color="0.4", ls=":", lw=0.8)
    ax.text(0.02, 2.0, " homogeneous (Haff): 2", transform=ax.get_yaxis_transform(), va="bottom", fontsize=8)
    ax.text(0.02, 1.5, " clustering, D/2: 1.5", transform=ax.get_yaxis_transform(), va="bottom", fontsize=8)
    ax.set_xlabel(r"volume fraction $\alpha$" if a.kind == "alpha" else "restitution $r$")
    ax.set_ylabel(r"energy decay exponent $\beta$")
    n = sorted(set(r["N"] for r in rows))
    seeds = max(sum(1 for r in rows if r[a.kind] == v) for v in set(r[a.kind] for r in rows))
    ax.set_title(a.title or f"N = {', '.join(n)}, up to {seeds} seed(s) a value; bars: seeds' s.d.", fontsize=9)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    dest = a.dest or os.path.join(a.sweep_dir, f"fig3_beta_{a.kind}.png")
    fig.savefig(dest, dpi=120)
    print(f"wrote {dest}")


if __name__ == "__main__":
    main()
