#!/usr/bin/env python3
"""Figures in the style of the paper (Chen, Deng, Nie, Tu) from one run's output folder.

    plot_figures.py OUTDIR [--dest DIR] [--iso 3.5]

Reads OUTDIR/report.json, series.csv, fields.h5 and snapshot*.h5 (as docs/REFERENCE.md describes them) and writes
into DIR (default OUTDIR):
  fig1_particles.png  3D scatter of the particles of the snapshot (datasets /position or /particles/position)
  fig2_isosurface.png iso-surface rho = 3.5 rho_m of the last box-counting grid (fractal_density, g_f^3, as the
                      paper's 50^3; the density grid when a frame has none), with d_f from report.json (skimage
                      marching cubes if importable, else a 3D scatter of the cells at or above the threshold)
  fig3_energy.png     E(t) on log axes with the fit E_s / (1 + (t - t_s)/t_c)^beta over report.json's window
  fig4_pdf.png        density PDFs at several times (log y), beside them delta rho^2(t) on log-log axes, raw and
                      with the shot noise 1/n_bar subtracted (series.csv drho2_excess)
  fig5_lambda.png     mean cluster size lambda(t) on log-log axes, inset spectra E(K) at several times
A figure whose inputs are missing is skipped with a message; the script fails only if it can draw none.
Needs numpy and matplotlib; h5py for figures 1, 2, 4 and 5's inset (run it with /usr/bin/python3 on Debian).
"""
import argparse
import csv
import glob
import json
import math
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402,F401
import numpy as np  # noqa: E402

try:
    import h5py
except ImportError:  # figures that need HDF5 are skipped
    h5py = None


class Skip(Exception):
    """A figure cannot be drawn from what the folder holds."""


def read_series(outdir):
    path = os.path.join(outdir, "series.csv")
    if not os.path.isfile(path):
        raise Skip("no series.csv")
    cols = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            for k, v in row.items():
                try:
                    x = float(v) if v not in ("", None) else math.nan
                except ValueError:
                    x = math.nan
                cols.setdefault(k, []).append(x)
    return {k: np.asarray(v) for k, v in cols.items()}


def read_report(outdir):
    path = os.path.join(outdir, "report.json")
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        return json.load(f)


def read_frames(outdir):
    """[(t, group)] of fields.h5, sorted by t; the file handle stays open with the groups."""
    if h5py is None:
        raise Skip("h5py not importable")
    path = os.path.join(outdir, "fields.h5")
    if not os.path.isfile(path):
        raise Skip("no fields.h5")
    f = h5py.File(path, "r")
    if "frames" not in f:
        raise Skip("fields.h5 has no /frames")
    frames = [(float(g.attrs.get("t", math.nan)), g) for g in f["frames"].values()]
    frames.sort(key=lambda x: x[0])
    if not frames:
        raise Skip("fields.h5 has no frames")
    return frames


def pick(items, n):
    """n items spread over the list (log-spaced analysis times are already log-spread)."""
    if len(items) <= n:
        return list(items)
    idx = sorted({int(round(i)) for i in np.linspace(0, len(items) - 1, n)})
    return [items[i] for i in idx]


def valid(x, y):
    m = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    return x[m], y[m]


def free_corner(ax, x, y, w, h, avoid=()):
    """([x0, y0, w, h], corner name) of the inset corner of ax that covers the fewest of the points (x, y), so an inset never
    hides the data (a growth curve usually runs into the lower right corner); corners named in avoid (a legend's
    'upper left', ...) are not used."""
    ax.autoscale_view()
    pts = ax.transAxes.inverted().transform(ax.transData.transform(np.column_stack([x, y])))
    best = None
    for name, (x0, y0) in (("lower left", (0.14, 0.1)), ("lower right", (0.97 - w, 0.1)),
                           ("upper left", (0.14, 0.97 - h)), ("upper right", (0.97 - w, 0.97 - h))):
        if name in avoid:
            continue
        inside = int(np.sum((pts[:, 0] >= x0 - 0.05) & (pts[:, 0] <= x0 + w + 0.02) &
                            (pts[:, 1] >= y0 - 0.05) & (pts[:, 1] <= y0 + h + 0.02)))
        if best is None or inside < best[0]:
            best = (inside, [x0, y0, w, h], name)
    return best[1], best[2]


def log_ticks_readable(ax, v, axis="y"):
    """On a log axis spanning less than a decade matplotlib labels every minor tick and the labels overlap:
    keep no minor labels and, when no major tick falls inside, label the two ends only."""
    a = ax.yaxis if axis == "y" else ax.xaxis
    a.set_minor_formatter(matplotlib.ticker.NullFormatter())
    lo, hi = float(np.min(v)), float(np.max(v))
    if math.floor(math.log10(hi)) == math.floor(math.log10(lo)) and lo > 0:
        ticks = [lo, hi]
        (ax.set_yticks if axis == "y" else ax.set_xticks)(ticks)
        (ax.set_yticklabels if axis == "y" else ax.set_xticklabels)([f"{q:.3g}" for q in ticks])


def fig3_energy(outdir, dest, rep, **_):
    s = read_series(outdir)
    if "t" not in s or "E" not in s:
        raise Skip("series.csv lacks t or E")
    t, e = valid(s["t"], s["E"])
    if len(t) < 2:
        raise Skip("fewer than two positive (t, E) points")
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.loglog(t, e, "o", ms=3, label="E(t)")
    for k, style in (("E_k", "-"), ("E_f", "--")):
        if k in s:
            tk, ek = valid(s["t"], s[k])
            if len(tk):
                ax.loglog(tk, ek, style, lw=1, label=k)
    fit = rep.get("fit") or {}
    beta, tc, win = fit.get("beta"), fit.get("t_c"), fit.get("window")
    if beta is not None and tc is not None and win:
        ts, te = float(win[0]), float(win[1])
        es = float(np.interp(ts, t, e))
        tt = np.geomspace(max(ts, t[0]), max(te, ts * 1.0001), 200)
        err = fit.get("beta_stderr")
        lab = rf"fit $\beta$ = {beta:.3f}" + (rf" $\pm$ {err:.3f}" if err is not None else "") + f", $t_c$ = {tc:.3g}"
        ax.loglog(tt, es / (1 + (tt - ts) / tc) ** beta, "r-", lw=2, label=lab)
        ax.axvspan(ts, te, color="r", alpha=0.07)
    else:
        ax.text(0.03, 0.05, "no fit in report.json", transform=ax.transAxes, fontsize=8)
    ax.set_xlabel("t")
    ax.set_ylabel(r"E(t) = $\frac{1}{2}\sum v^2$")
    ax.set_title("Energy decay (Fig. 3 inset)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(dest, "fig3_energy.png"), dpi=120)
    plt.close(fig)


def fig4_pdf(outdir, dest, **_):
    frames = [(t, g) for t, g in read_frames(outdir) if "pdf" in g and "pdf_edges" in g]
    if not frames:
        raise Skip("no frame has pdf and pdf_edges")
    try:
        s = read_series(outdir)
        t, d = valid(s.get("t", np.array([])), s.get("drho2", np.array([])))
        tx, dx = valid(s.get("t", np.array([])), s.get("drho2_excess", np.array([])))
    except Skip:
        t = d = tx = dx = np.array([])
    # delta rho^2(t) in a panel beside the PDFs: as an inset it hides the PDFs' low-density wings, which fill every
    # corner once the PDF widens
    if len(t) >= 2:
        fig, (ax, ins) = plt.subplots(1, 2, figsize=(9, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    else:
        fig, ax = plt.subplots(figsize=(5.5, 4.2))
        ins = None
    for tt, g in pick(frames, 6):
        edges = np.asarray(g["pdf_edges"])
        pdf = np.asarray(g["pdf"])
        mid = 0.5 * (edges[1:] + edges[:-1])
        m = pdf > 0
        ax.semilogy(mid[m], pdf[m], "-", marker=".", ms=3, label=f"t = {tt:.3g}")
    ax.set_xlabel(r"$\rho / \rho_m$")
    ax.set_ylabel("PDF")
    ax.set_title("Density PDF (Fig. 4)")
    ax.legend(fontsize=7, loc="upper right")
    if ins is not None:
        ins.loglog(t, d, "k.-", ms=3, lw=0.8, label="raw")
        if len(tx) >= 2:
            ins.loglog(tx, dx, "r.-", ms=3, lw=0.8, label="minus shot noise")
            ins.legend(fontsize=7)
        log_ticks_readable(ins, d, "y")
        ins.set_xlabel("t")
        ins.set_ylabel(r"$\delta\rho^2 = \langle(\rho-\rho_m)^2\rangle$")
        ins.set_title(r"$\delta\rho^2(t)$ (Fig. 4 inset)")
    else:
        print("fig4_pdf: no positive drho2 in series.csv, no inset")
    fig.tight_layout()
    fig.savefig(os.path.join(dest, "fig4_pdf.png"), dpi=120)
    plt.close(fig)


def fig5_lambda(outdir, dest, **_):
    s = read_series(outdir)
    if "lambda" not in s:
        raise Skip("series.csv has no lambda column")
    t, lam = valid(s["t"], s["lambda"])
    if len(t) < 2:
        raise Skip("fewer than two positive lambda values")
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    ax.loglog(t, lam, "o-", ms=3, label=r"$\lambda(t)$")
    log_ticks_readable(ax, lam, "y")
    ax.set_xlabel("t")
    ax.set_ylabel(r"$\lambda = \sum E / \sum K E$")
    ax.set_title("Mean cluster size (Fig. 5)")
    try:
        frames = [(tt, g) for tt, g in read_frames(outdir) if "spectrum" in g and "spectrum_k" in g]
    except Skip as e:
        print(f"fig5_lambda: {e}, no spectra inset")
        frames = []
    frames = [(tt, g) for tt, g in frames if np.any(np.asarray(g["spectrum"]) > 0)]
    if frames:
        box, corner = free_corner(ax, t, lam, 0.38, 0.38)
        ins = ax.inset_axes(box)
        for tt, g in pick(frames, 5):
            k, e = valid(np.asarray(g["spectrum_k"], dtype=float), np.asarray(g["spectrum"], dtype=float))
            ins.loglog(k, e, "-", lw=0.8, label=f"{tt:.3g}")
        ins.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ins.set_xlabel("K", fontsize=7)
        ins.set_ylabel(r"$E_\rho(K)$", fontsize=7)
        ins.tick_params(labelsize=6)
        ins.legend(fontsize=5, title="t", title_fontsize=5)
    else:
        corner = None
    # the curve's legend in the free corner the inset did not take
    ax.legend(fontsize=8, loc=free_corner(ax, t, lam, 0.2, 0.1, avoid=(corner,))[1])
    fig.tight_layout()
    fig.savefig(os.path.join(dest, "fig5_lambda.png"), dpi=120)
    plt.close(fig)


def fig2_isosurface(outdir, dest, iso=3.5, rep=None, **_):
    frames = [(t, g) for t, g in read_frames(outdir) if "density" in g or "fractal_density" in g]
    if not frames:
        raise Skip("no frame has a density grid")
    t, g = frames[-1]
    rho = np.asarray(g["fractal_density"] if "fractal_density" in g else g["density"], dtype=float)
    if rho.ndim != 3:
        raise Skip(f"density grid is {rho.ndim}-dimensional; the iso-surface needs 3")
    fig = plt.figure(figsize=(5.5, 5))
    ax = fig.add_subplot(projection="3d")
    n = rho.shape[0]
    how = ""
    if rho.max() < iso:
        how = f"(max rho/rho_m = {rho.max():.2f} < {iso}: nothing to show)"
    else:
        try:
            from skimage.measure import marching_cubes

            # periodic box: pad one layer so surfaces crossing the boundary close
            padded = np.pad(rho, 1, mode="wrap")
            verts, faces, _, _ = marching_cubes(padded, level=iso)
            ax.plot_trisurf(verts[:, 0] - 1, verts[:, 1] - 1, faces, verts[:, 2] - 1, color="tab:orange",
                            lw=0, alpha=0.8)
            how = "marching cubes"
        except ImportError:
            idx = np.argwhere(rho >= iso)
            ax.scatter(idx[:, 0], idx[:, 1], idx[:, 2], s=4, c=rho[rho >= iso], cmap="viridis", alpha=0.6)
            how = f"cells with rho >= {iso} rho_m (skimage not installed)"
    ax.set_xlim(0, n)
    ax.set_ylim(0, rho.shape[1])
    ax.set_zlim(0, rho.shape[2])
    df = ""
    for p in ((rep or {}).get("fractal") or {}).get("per_threshold") or []:
        if p.get("d_f") is not None and abs(p.get("threshold", -1) - iso) < 1e-9:
            df = f", d_f = {p['d_f']:.2f} +- {p.get('d_f_err') or 0:.2f}"
    ax.set_title(f"rho = {iso} rho_m at t = {t:.3g}, {n}^3 grid{df}\n{how}", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(dest, "fig2_isosurface.png"), dpi=120)
    plt.close(fig)


def fig1_particles(outdir, dest, **_):
    if h5py is None:
        raise Skip("h5py not importable")
    files = sorted(glob.glob(os.path.join(outdir, "snapshot*.h5")))
    if not files:
        raise Skip("no snapshot*.h5")
    path = files[-1]
    with h5py.File(path, "r") as f:
        ds = f.get("position") if "position" in f else f.get("particles/position")
        if ds is None:
            raise Skip(f"{os.path.basename(path)} has no /position")
        pos = np.asarray(ds, dtype=float)
        t = f.attrs.get("time")
    if pos.ndim != 2 or pos.shape[1] < 2 or len(pos) == 0:
        raise Skip("empty or malformed position dataset")
    fig = plt.figure(figsize=(5.5, 5))
    if pos.shape[1] >= 3:
        ax = fig.add_subplot(projection="3d")
        ax.scatter(pos[:, 0], pos[:, 1], pos[:, 2], s=1.5, c=pos[:, 2], cmap="viridis", depthshade=True)
    else:
        ax = fig.add_subplot()
        ax.scatter(pos[:, 0], pos[:, 1], s=1.5)
        ax.set_aspect("equal")
    when = f" at t = {float(t):.3g}" if t is not None else ""
    ax.set_title(f"{len(pos)} particles{when} ({os.path.basename(path)})", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(dest, "fig1_particles.png"), dpi=120)
    plt.close(fig)


FIGURES = [fig1_particles, fig2_isosurface, fig3_energy, fig4_pdf, fig5_lambda]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("outdir", help="a run's output folder")
    ap.add_argument("--dest", help="where the PNGs go (default: OUTDIR)")
    ap.add_argument("--iso", type=float, default=3.5, help="iso-surface level in units of rho_m (default 3.5)")
    a = ap.parse_args()
    if not os.path.isdir(a.outdir):
        print(f"plot_figures: {a.outdir} is not a folder", file=sys.stderr)
        return 2
    dest = a.dest or a.outdir
    os.makedirs(dest, exist_ok=True)
    rep = read_report(a.outdir)
    drawn = 0
    for fig in FIGURES:
        name = fig.__name__
        try:
            fig(a.outdir, dest, rep=rep, iso=a.iso)
            print(f"wrote {os.path.join(dest, name + '.png')}")
            drawn += 1
        except Skip as e:
            print(f"{name}: skipped ({e})")
        plt.close("all")
    return 0 if drawn else 1


if __name__ == "__main__":
    sys.exit(main())
