#!/usr/bin/env python3
"""Would per-particle neighbour skins hold? A study on a run's checkpoints (numpy and h5py only).

Verlet lists whose pair (i, j) is listed while r < 2R + s_i + s_j stay complete only while every particle's
displacement D_i since the build stays below its own skin s_i. With s_i = max(T |v_i| dt, sigma) (each particle's
own free flight over the T steps of the interval, with a floor sigma), a collision that speeds a slow particle up
breaks the bound. For every pair of checkpoints T steps apart this prints in how many intervals some particle broke
it, and the median and largest worst ratio max_i D_i / s_i (D_i from the two checkpoints' positions, v_i from the
first). A ratio above 1 in an interval means that interval would have needed an early rebuild.

usage: bench/skin_study.py RUN_DIR [--T 75 150] [--sigma 0 0.05 0.1 0.2]
RUN_DIR holds checkpoints/checkpoint_*.h5 of one run, e.g. the paper's scene at 64000 with
--set output.checkpoint_steps=25 --set output.keep=100 (RESULTS.md, 2026-12-22, session 18).
"""
import argparse
import glob
import os
import sys

import h5py
import numpy as np


def load(path):
    with h5py.File(path, "r") as h:
        p = h["particles"]
        x, v, ids = p["position"][...], p["velocity"][...], p["id"][...]
        box = float(np.atleast_1d(h.attrs["box"])[0])
    order = np.argsort(ids)
    return x[order], v[order], box


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--T", type=int, nargs="+", default=[75, 150])
    ap.add_argument("--sigma", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2])
    ap.add_argument("--dt", type=float, default=4e-4, help="the run's time step (default 4e-4, the paper's)")
    a = ap.parse_args()
    files = sorted(glob.glob(os.path.join(a.run_dir, "checkpoints", "checkpoint_*.h5")))
    if len(files) < 2:
        sys.exit(f"error: {a.run_dir}/checkpoints holds {len(files)} checkpoints; this needs a series of them")
    data = {int(os.path.basename(f)[len("checkpoint_"):-3]): load(f) for f in files}
    for T in a.T:
        for sigma in a.sigma:
            worst = []
            for s0 in sorted(data):
                if s0 + T not in data:
                    continue
                x1, v1, box = data[s0]
                x2 = data[s0 + T][0]
                d = x2 - x1
                d -= box * np.round(d / box)  # minimum image: no particle moves half a box in T steps
                D = np.linalg.norm(d, axis=1)
                skin = np.maximum(T * np.linalg.norm(v1, axis=1) * a.dt, sigma)
                worst.append(float((D / np.maximum(skin, 1e-300)).max()))
            if not worst:
                sys.exit(f"error: no two checkpoints are {T} steps apart")
            broken = sum(w > 1 for w in worst)
            print(f"T {T:4d}  sigma {sigma:5.3f}  intervals {len(worst):3d}  broken {broken:3d}  "
                  f"worst ratio median {np.median(worst):.2f}  max {max(worst):.2f}")


if __name__ == "__main__":
    main()
