#!/usr/bin/env python3
"""The reproduction table: each of the paper's numbers beside ours, as Markdown rows.

    paper_table.py FIG145_DIR [--fig3a SWEEP_DIR] [--fig3b SWEEP_DIR]

FIG145_DIR is a run of the Figs. 1, 2, 4, 5 scene (report.json, series.csv); the sweep folders are those of
scripts/sweep_beta.sh (beta_alpha_summary.csv, beta_r_summary.csv). Every number is read from those files, with its
error (the fit's stderr, or the standard deviation over seeds where a sweep has several) and its window.
"""
import argparse
import csv
import json
import math
import os
import sys


def g(d, *keys):
    for k in keys:
        d = d.get(k) if isinstance(d, dict) else None
    return d


def num(x, spec=".3f"):
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else "-"


def span(w):
    if not w or w[0] is None or w[1] is None:
        return "-"
    dec = math.log10(w[1] / w[0]) if w[0] > 0 else float("nan")
    return f"{num(w[0], '.3g')}-{num(w[1], '.4g')} ({num(dec, '.1f')} decades)"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("fig145")
    ap.add_argument("--fig3a")
    ap.add_argument("--fig3b")
    a = ap.parse_args()
    try:
        with open(os.path.join(a.fig145, "report.json")) as fh:
            r = json.load(fh)
        with open(os.path.join(a.fig145, "series.csv"), newline="") as fh:
            series = list(csv.DictReader(fh))
    except (OSError, ValueError) as e:
        sys.exit(f"error: {a.fig145}: {e}")
    n, L, t = r["particles"], g(r, "scene", "system", "box"), r["time"]
    size = f"{n}, {num(L, '.1f')}"
    fit, gr = r["fit"], r.get("growth") or {}
    rows = []

    def fitrow(name, paper, block, key="beta", err="beta_stderr"):
        rows.append([name, paper, num(g(block, key)), f"stderr {num(g(block, err))}", size, span(g(block, "window"))])

    fitrow("beta, Fig. 1 scene: E_s / (1 + (t - t_s)/t_c)^beta over the window", "~1.5", fit)
    fitrow("beta, Fig. 1 scene: log-log slope of E over the last decade", "~1.5", fit.get("last_decade"))
    fitrow("beta, Fig. 1 scene: Eq. (1) from t = 0, E(0) fixed", "~1.5", fit.get("eq1_from_zero"))
    fitrow("D of Eq. (2), E_k ~ t^(-D/2)", "3 (D/2 = 1.5)", gr.get("E_k"), "D", "D_stderr")
    fitrow("delta rho^2 ~ t^x (raw)", "x = 0.55, three decades", gr.get("drho2"), "exponent", "exponent_stderr")
    fitrow("delta rho^2 - 1/n_bar ~ t^x (shot noise removed)", "x = 0.55", gr.get("drho2_excess"), "exponent",
           "exponent_stderr")
    fitrow("lambda ~ t^z (units of L)", "z = 0.13, two decades (t > 5)", gr.get("lambda"), "exponent",
           "exponent_stderr")
    frac = r.get("fractal") or {}
    for p in frac.get("per_threshold", []):
        paper = {1.0: "2.2", 3.5: "1.3"}.get(p["threshold"], "-")
        fr = p.get("fit_range") or [None, None]
        boxes = len(p.get("box_sizes") or [])
        rows.append([f"d_f of rho >= {p['threshold']:g} rho_m (box counting, {frac.get('grid')}^3 grid)", paper,
                     num(p.get("d_f")), f"+- {num(p.get('d_f_err'))}", size,
                     f"t = {num(frac.get('t'), '.4g')}; boxes {num(fr[0], '.3g')}-{num(fr[1], '.3g')} of {boxes}"])
    last = series[-1] if series else {}
    if "pdf_slope" in last:
        rows.append(["density PDF, high side: ln PDF slope in rho/rho_m", "exponential tail",
                     num(float(last["pdf_slope"]), ".2f"), "-", size, f"t = {num(float(last['t']), '.4g')}"])
    # Fig. 3: one row per value, the mean over the seeds with their standard deviation (the error to quote: the fits'
    # own stderr understates it), and the last decade's slope beside it
    for fig, path, kind, fixed in (("3a", a.fig3a, "alpha", "r = 0.43"), ("3b", a.fig3b, "r", "alpha = 0.09")):
        if not path:
            continue
        try:
            with open(os.path.join(path, f"beta_{kind}_summary.csv"), newline="") as fh:
                summary = list(csv.DictReader(fh))
            with open(os.path.join(path, f"beta_{kind}.csv"), newline="") as fh:
                runs = list(csv.DictReader(fh))
        except OSError as e:
            sys.exit(f"error: {path}: {e}")
        def val(row, key):
            return float(row[key]) if row.get(key) not in (None, "") else None
        summary.sort(key=lambda row: float(row[kind]))
        lo, hi = float(summary[0][kind]), float(summary[-1][kind])
        for sm in summary:
            v = float(sm[kind])
            first = next(x for x in runs if float(x[kind]) == v)  # N, L and the window are the same for every seed
            b, bsd, d, dsd = (val(sm, k) for k in ("beta", "beta_seed_sd", "beta_last_decade", "beta_last_decade_seed_sd"))
            # the paper's text: 2 for low density or large restitution, 1.4-1.5 for high density and small restitution
            homogeneous = v == lo if kind == "alpha" else v == hi
            clustered = v == hi if kind == "alpha" else v <= 0.43
            paper = "2" if homogeneous else "1.4-1.5" if clustered else "between"
            err = (f"seeds' s.d. {num(bsd)} ({sm['runs']} seeds)" if bsd is not None
                   else f"one seed: stderr {num(val(sm, 'beta_fit_stderr'))}")
            last = f"; last decade {num(d)}" + (f" +- {num(dsd)}" if dsd is not None else "")
            rows.append([f"beta, Fig. {fig}: {kind} = {v:g} ({fixed})", paper, f"{num(b)}{last}", err,
                         f"{first['N']}, {num(val(first, 'L'), '.1f')}",
                         f"{num(val(first, 'fit_t0'), '.3g')}-{num(val(first, 'fit_t1'), '.4g')}"])
    print("| quantity | paper | ours | error | N, L | window |")
    print("| --- | --- | --- | --- | --- | --- |")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print(f"\n(run to t = {num(t, '.4g')}, {r['steps']} steps)")


if __name__ == "__main__":
    main()
