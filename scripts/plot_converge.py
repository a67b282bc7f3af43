"""Log-log plots of each error of `granular converge` against run time (wall seconds per unit simulated time).

usage: plot_converge.py DIR/converge.csv  -> DIR/converge.png
"""
import csv
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(path):
    rows = list(csv.DictReader(open(path)))
    if not rows:
        sys.exit(f"{path}: no rows")
    cost = [float(r["wall_seconds_per_time"]) for r in rows]
    series = [
        ("restitution_error", "restitution error (this scheme)"),
        ("restitution_error_half_step", "restitution error, half-step dashpot"),
        ("restitution_error_trapezoidal", "restitution error, trapezoidal dashpot"),
        ("energy_error", "energy error (elastic variant)"),
        ("observable_error", "E(t) against the finest run"),
        ("max_overlap", "max overlap / R"),
    ]
    fig, ax = plt.subplots(figsize=(7, 5))
    for key, label in series:
        if key not in rows[0]:
            continue
        pts = [(c, abs(float(r[key]))) for c, r in zip(cost, rows) if r[key] not in ("", "nan") and float(r[key]) != 0]
        if pts:
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=label)
    noise = float(rows[0].get("observable_noise") or "nan")
    if noise == noise:
        ax.axhline(noise, color="grey", ls=":", label="statistical noise of E(t) (another seed)")
    ax.set_xlabel("wall seconds per unit simulated time (this machine)")
    ax.set_ylabel("|error|")
    ax.set_title("error against run time: time steps from coarse (left) to 16x finer")
    ax.legend(fontsize=8)
    out = os.path.join(os.path.dirname(os.path.abspath(path)), "converge.png")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
