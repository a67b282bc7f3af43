#!/usr/bin/env python3
"""A small synthetic run folder, shaped like granular's outputs (docs/REFERENCE.md), to test the plotting scripts.

    make_fake_outdir.py DIR [--grid 16] [--no-h5]
    make_fake_outdir.py --scaling DIR      # report.json files of a fake 1/2/4-core sweep under DIR/r<R>_t<T>/

Writes DIR/report.json (fit: beta = 1.5; fractal: d_f per threshold), series.csv (E = E0/(1+t/t_c)^1.5,
drho2 ~ t^0.55 and drho2_excess = drho2 - 1/27, lambda ~ t^0.13), fields.h5 (/frames/NNNNNN with attribute t and
density, fractal_density (a 2x finer grid), pdf_edges, pdf, spectrum_k, spectrum: Gaussian clusters that sharpen
with time, the last with cells above 3.5 rho_m) and snapshot.h5 (/position, /velocity, /id).
Deterministic (fixed seed). Needs numpy, and h5py unless --no-h5.
"""
import argparse
import json
import math
import os

import numpy as np


def density_grid(rng, g, t, centres):
    """rho/rho_m on g^3 periodic cells: clusters of width shrinking with t, normalised to mean 1."""
    x = (np.arange(g) + 0.5) / g
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    width = max(0.07, 0.25 / (1 + t) ** 0.3)
    rho = np.zeros((g, g, g))
    for c in centres:
        d2 = np.zeros_like(rho)
        for A, ci in zip((X, Y, Z), c):
            d = np.abs(A - ci)
            d = np.minimum(d, 1 - d)
            d2 += d * d
        rho += np.exp(-d2 / (2 * width * width))
    amp = min(0.8, t / 20)
    rho = (1 - amp) + amp * rho / rho.mean()
    rho *= 1 + 0.02 * rng.standard_normal(rho.shape)
    return rho / rho.mean()


def spectrum(rho):
    g = rho.shape[0]
    f = np.fft.fftn(rho - rho.mean()) / rho.size
    k = np.fft.fftfreq(g, 1.0 / g)
    KX, KY, KZ = np.meshgrid(k, k, k, indexing="ij")
    kk = np.sqrt(KX**2 + KY**2 + KZ**2)
    shells = np.arange(1, g // 2)
    e = np.array([np.sum(np.abs(f[(kk > K - 0.5) & (kk <= K + 0.5)]) ** 2) for K in shells])
    return shells.astype(float), e


def make_run(d, grid, with_h5):
    os.makedirs(d, exist_ok=True)
    rng = np.random.default_rng(7)
    n, e0, tc, beta = 32768, 6.0 * 32768, 3.0, 1.5
    ts = np.concatenate([[0.0], np.geomspace(0.05, 200.0, 30)])
    rows = []
    for t in ts:
        e = e0 / (1 + t / tc) ** beta
        drho2 = 0.0 if t == 0 else 0.05 * t**0.55
        lam = math.nan if t < 0.2 else 2.0 * t**0.13
        rows.append((t, e, 0.9 * e, 0.1 * e, int(0.01 * n), 0.02, drho2, lam))
    with open(os.path.join(d, "series.csv"), "w") as f:
        f.write("t,E,E_k,E_f,contacts,max_overlap,drho2,drho2_excess,lambda,step\n")
        for i, r in enumerate(rows):
            lam = "" if math.isnan(r[7]) else f"{r[7]:.8g}"
            f.write(f"{r[0]:.8g},{r[1]:.10g},{r[2]:.10g},{r[3]:.10g},{r[4]},{r[5]},{r[6]:.8g},{r[6] - 1 / 27:.8g},"
                    f"{lam},{i * 100}\n")
    timers = {ph: {"min": v * 0.9, "avg": v, "max": v * 1.1}
              for ph, v in dict(force=10.0, neighbor=1.0, comm=2.0, integrate=3.0, analysis=0.5, io=0.2,
                                other=0.1).items()}
    report = {
        "version": "0.0.0-fake", "scene": {"run": {"dt": 4e-4, "t_end": 200.0, "steps": 0}},
        "ranks": 2, "threads": 1, "particles": n, "steps": 500000, "time": 200.0, "wall_seconds": 16.8,
        "particle_steps_per_second": n * 500000 / 16.8, "collision_time": 0.01007, "steps_per_collision": 25.2,
        "restitution": {"normal": 0.5985, "tangential": 0.5985, "effective": 0.5985, "normal_measured": 0.596,
                        "tangential_measured": 0.599, "effective_measured": 0.598},
        "energy": {"initial": e0, "final": rows[-1][1]},
        # E0/(1+t/tc)^beta = E_s/(1+(t-t_s)/(tc+t_s))^beta: the fit form about the window start t_s = 1
        "fit": {"beta": beta, "beta_stderr": 0.01, "t_c": tc + 1.0, "window": [1.0, 200.0]},
        "fractal": {"t": 200.0, "grid": 2 * grid, "per_threshold": [
            {"threshold": c, "box_sizes": [30.0 / (2 * grid) * s for s in (1, 2, 4, 8)], "counts": [800, 150, 30, 6],
             "d_f": df, "d_f_err": 0.1, "fit_range": [30.0 / (2 * grid), 240.0 / (2 * grid)]}
            for c, df in ((1.0, 2.2), (3.5, 1.3))]},
        "timers": timers, "state_hash": "0" * 32,
    }
    with open(os.path.join(d, "report.json"), "w") as f:
        json.dump(report, f, indent=1)
    if not with_h5:
        return
    import h5py

    centres = rng.random((6, 3))
    with h5py.File(os.path.join(d, "fields.h5"), "w") as f:
        fr = f.create_group("frames")
        for i, t in enumerate(ts[::5]):
            rho = density_grid(rng, grid, t, centres)
            g = fr.create_group(f"{i:06d}")
            g.attrs["t"] = t
            g["density"] = rho
            g["fractal_density"] = density_grid(rng, 2 * grid, t, centres)
            edges = np.linspace(0, max(6.0, rho.max()), 41)
            pdf, _ = np.histogram(rho, bins=edges, density=True)
            g["pdf_edges"] = edges
            g["pdf"] = pdf
            k, e = spectrum(rho)
            g["spectrum_k"] = k
            g["spectrum"] = e
    pos = np.concatenate([c * 30 + rng.normal(0, 1.5, (300, 3)) for c in centres]) % 30
    with h5py.File(os.path.join(d, "snapshot.h5"), "w") as f:
        f.attrs["time"] = 200.0
        f["id"] = np.arange(len(pos), dtype=np.uint64)
        f["position"] = pos
        f["velocity"] = rng.normal(0, 0.1, pos.shape)


def make_scaling(d):
    """Fake strong-scaling reports: 1x1, 2x1, 1x2, 4x1, 2x2 with 90% efficiency per doubling."""
    n, steps = 65536, 1000
    for r, t in ((1, 1), (2, 1), (1, 2), (4, 1), (2, 2)):
        c = r * t
        wall = 100.0 / c / 0.9 ** math.log2(c)
        sub = os.path.join(d, f"r{r}_t{t}")
        os.makedirs(sub, exist_ok=True)
        timers = {ph: {"min": wall * w * 0.95, "avg": wall * w, "max": wall * w * (1 + 0.05 * r)}
                  for ph, w in dict(force=0.6, neighbor=0.1, comm=0.1 * math.log2(2 * c), integrate=0.15,
                                    analysis=0.0, io=0.01, other=0.01).items()}
        with open(os.path.join(sub, "report.json"), "w") as f:
            json.dump({"ranks": r, "threads": t, "particles": n, "steps": steps, "wall_seconds": wall,
                       "particle_steps_per_second": n * steps / wall, "timers": timers}, f)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir")
    ap.add_argument("--grid", type=int, default=16)
    ap.add_argument("--no-h5", action="store_true", help="only report.json and series.csv")
    ap.add_argument("--scaling", action="store_true", help="write fake sweep reports instead")
    a = ap.parse_args()
    if a.scaling:
        make_scaling(a.dir)
    else:
        make_run(a.dir, a.grid, not a.no_h5)
    print(f"wrote {a.dir}")


if __name__ == "__main__":
    main()
