#!/usr/bin/env python3
"""The energies of series.csv against the states they describe, recomputed from the checkpoints alone.

The engine sums the kinetic energy of the sleeping particles once per wake bucket at the rebuild, and the elastic
energy over the awake particles' gated list entries only (app/rebuild.cpp, app/diagnostics.cpp).
Both shortcuts are claimed exact.
This test runs the paper's scene (a dissipative gas with contacts and sleepers), on 2 ranks x 1 thread and on
1 rank x 2 threads, with a sample and a checkpoint every 150 steps. Then it checks every sampled row against the
checkpoint of its step, independently of the code's lists and buckets:
  - E == (m/2) sum v^2 over all particles of the checkpoint;
  - contacts == the number of pairs closer than 2R (brute force over all pairs, minimum image);
  - E_el == m sum (k/2) (2R - r)^2 over those pairs, with k = s Y (s = 1/2 in the paper convention);
  - both runs wrote the same series bits, and some particles slept (report.json active_fraction < 1).
"""
import argparse
import csv
import glob
import json
import os
import shutil
import subprocess
import sys
import unittest

import h5py
import numpy as np

ARGS = None
N, STEPS, EVERY = 4096, 1500, 150  # a sample and a checkpoint every EVERY steps


def run(ranks, threads, out):
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    cmd = [ARGS.mpiexec, "--oversubscribe", "-n", str(ranks), ARGS.granular, "run", "--quiet",
           "--set", "system.dimension=3", "--set", f"system.particles={N}", "--set", "system.volume_fraction=0.074",
           "--set", "contact.stiffness=1e5", "--set", "contact.normal_damping=102",
           "--set", "contact.tangential_damping=51", "--set", "contact.convention=paper",
           "--set", "initial.velocity_variance=4", "--set", "run.dt=4e-4", "--set", f"run.steps={STEPS}",
           "--set", "analysis.enabled=false", "--set", "neighbor.skin=0.6", "--set", "initial.perturbation=0.1",
           "--set", "analysis.samples=10", "--set", "analysis.spacing=linear",
           "--set", f"output.checkpoint_steps={EVERY}", "--set", "output.keep=100",
           "--set", "output.checkpoint_at_end=true", "--out", out]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    with open(os.path.join(out, "series.csv")) as f:
        rows = list(csv.DictReader(f))
    with open(os.path.join(out, "report.json")) as f:
        report = json.load(f)
    ckpts = {int(os.path.basename(p)[11:21]): p for p in glob.glob(os.path.join(out, "checkpoints", "checkpoint_*.h5"))}
    return rows, report, ckpts


def pairs_closer_than(x, L, cut):
    """Distances of all pairs i < j closer than cut (minimum image), by brute force in row blocks."""
    out = []
    for b in range(0, len(x), 512):
        d = x[b:b + 512, None, :] - x[None, :, :]
        d -= L * np.round(d / L)
        r = np.sqrt((d * d).sum(axis=2))
        i, j = np.nonzero(r < cut)
        keep = (b + i) < j
        out.append(r[i[keep], j[keep]])
    return np.concatenate(out)


class EnergySamples(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        shutil.rmtree(ARGS.workdir, ignore_errors=True)
        os.makedirs(ARGS.workdir)
        cls.runs = {cfg: run(*cfg, os.path.join(ARGS.workdir, f"np{cfg[0]}_t{cfg[1]}")) for cfg in ((2, 1), (1, 2))}

    def test_runs_had_sleepers_and_contacts(self):
        for cfg, (rows, report, _) in self.runs.items():
            self.assertLess(float(report["active_fraction"]), 0.9, cfg)
            self.assertGreater(max(int(float(r["contacts"])) for r in rows), 0, cfg)

    def test_same_series_bits_on_both_decompositions(self):
        a, b = (self.runs[c][0] for c in ((2, 1), (1, 2)))
        self.assertEqual(a, b)

    def test_rows_match_the_checkpoints(self):
        for cfg, (rows, report, ckpts) in self.runs.items():
            sc = report["scene"]
            m, R, Y = sc["system"]["mass"], sc["system"]["radius"], sc["contact"]["stiffness"]
            k = (0.5 if sc["contact"]["convention"] == "paper" else 1.0) * Y
            checked = 0
            for row in rows:
                step = int(float(row["step"]))
                if step == 0 or step not in ckpts:
                    continue
                with h5py.File(ckpts[step], "r") as f:
                    x = f["particles/position"][...]
                    v = f["particles/velocity"][...]
                    L = float(f.attrs["box"])
                self.assertEqual(len(v), N)
                ke = 0.5 * m * float(np.sum(v.astype(np.longdouble) ** 2))
                self.assertAlmostEqual(float(row["E"]) / ke, 1.0, delta=1e-12, msg=f"{cfg} step {step}: E")
                r = pairs_closer_than(x, L, 2 * R)
                self.assertEqual(int(float(row["contacts"])), len(r), f"{cfg} step {step}: contacts")
                el = m * float(np.sum(0.5 * k * (2 * R - r.astype(np.longdouble)) ** 2))
                if el == 0.0:
                    self.assertEqual(float(row["E_el"]), 0.0, f"{cfg} step {step}")
                else:
                    self.assertAlmostEqual(float(row["E_el"]) / el, 1.0, delta=1e-9, msg=f"{cfg} step {step}: E_el")
                checked += 1
            self.assertEqual(checked, STEPS // EVERY, cfg)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--granular", required=True)
    p.add_argument("--mpiexec", required=True)
    p.add_argument("--workdir", required=True)
    ARGS, rest = p.parse_known_args()
    unittest.main(argv=[sys.argv[0]] + rest)
