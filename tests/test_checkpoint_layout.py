#!/usr/bin/env python3
"""The checkpoint layout as a user sees it, with h5py and no knowledge of the code (but scripts/thin_state.py's checksum).

Runs tests/write_test_checkpoint (on 1 and 2 ranks, 3D and 2D), then checks with h5py: the root attributes and
their types, dataset names, dtypes and shapes, ids 0..N-1 in order, the values the writer put there (a formula of
the id), the checksum recomputed from the file alone (the recipe in io/checkpoint.hpp), that 1 and 2 ranks wrote
the same bytes, that h5dump reads it, and that scripts/to_lammps_data.py turns it into a LAMMPS data file.
"""
import argparse
import os
import shutil
import subprocess
import sys
import unittest

import h5py
import numpy as np

ARGS = None
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "scripts"))
import thin_state  # noqa: E402  (scripts/thin_state.py: the checksum recipe of io/checkpoint.hpp, in numpy)


def checksum(f):
    """The checksum of io/checkpoint.hpp, from the file alone (scripts/thin_state.py's implementation, which
    this test thereby checks against the C++ writer)."""
    a = {k: f.attrs[k] for k in f.attrs}
    a["scene"] = bytes(a["scene"]).rstrip(b"\0")
    fields = [f["particles/" + name][...] for name in ("position", "velocity", "acceleration")]
    return thin_state.checksum(a, f["particles/id"][...], fields)


def expected_value(ids, field, k, box):
    """The writer's particle_value (tests/write_test_checkpoint.cpp)."""
    frac = ((ids * 7919 + 104729 * k + 31 * field) % 65536).astype(np.float64) / 65536.0
    return frac * box if field == 0 else (frac - 0.5) * (2.0 if field == 1 else 0.25)


def write(ranks, out, n, dim, step=42):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [ARGS.mpiexec, "--oversubscribe", "-n", str(ranks), ARGS.writer, "--out", out, "--particles", str(n),
           "--dim", str(dim), "--step", str(step)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    path = r.stdout.strip().splitlines()[-1]
    assert os.path.basename(path) == f"checkpoint_{step:010d}.h5", path
    return path


class Layout(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        shutil.rmtree(ARGS.workdir, ignore_errors=True)
        os.makedirs(ARGS.workdir)
        cls.files = {}
        for dim, n in ((3, 1001), (2, 100)):
            for ranks in (1, 2):
                cls.files[(dim, ranks)] = (write(ranks, os.path.join(ARGS.workdir, f"d{dim}_np{ranks}"), n, dim), n)

    def test_layout(self):
        for (dim, ranks), (path, n) in self.files.items():
            with self.subTest(dim=dim, ranks=ranks), h5py.File(path, "r") as f:
                a = f.attrs
                self.assertEqual(bytes(a["creator"]).rstrip(b"\0"), b"granular")
                want_types = {"format_version": np.int32, "step": np.int64, "time": np.float64, "box": np.float64,
                              "dimension": np.int32, "particles": np.int64, "seed": np.uint64,
                              "rebuilds": np.int64, "checksum": np.uint64}
                for name, t in want_types.items():
                    self.assertIn(name, a)
                    self.assertEqual(np.asarray(a[name]).dtype, np.dtype(t), name)
                    self.assertEqual(np.asarray(a[name]).shape, (), name)
                self.assertEqual(int(a["format_version"]), 1)
                self.assertEqual(int(a["step"]), 42)
                self.assertEqual(float(a["time"]), 0.125 * 42)
                self.assertEqual(int(a["dimension"]), dim)
                self.assertEqual(int(a["particles"]), n)
                self.assertEqual(int(a["seed"]), 12345)
                self.assertEqual(int(a["rebuilds"]), 7)
                self.assertIn(f"particles = {n}", bytes(a["scene"]).decode())
                self.assertEqual(sorted(f.keys()), ["particles"])
                g = f["particles"]
                self.assertEqual(sorted(g.keys()), ["acceleration", "id", "position", "velocity"])
                self.assertEqual(g["id"].dtype, np.dtype("<u8"))
                self.assertEqual(g["id"].shape, (n,))
                for name in ("position", "velocity", "acceleration"):
                    self.assertEqual(g[name].dtype, np.dtype("<f8"), name)
                    self.assertEqual(g[name].shape, (n, dim), name)
                ids = g["id"][...]
                np.testing.assert_array_equal(ids, np.arange(n, dtype=np.uint64))  # id order
                box = float(a["box"])
                for field, name in enumerate(("position", "velocity", "acceleration")):
                    data = g[name][...]
                    for k in range(dim):
                        np.testing.assert_array_equal(data[:, k], expected_value(ids, field, k, box), name)
                self.assertTrue(np.all((g["position"][...] >= 0) & (g["position"][...] < box)))
                self.assertEqual(checksum(f), int(a["checksum"]), "checksum recomputed from the file")

    def test_checksum_detects_change(self):
        path, _ = self.files[(3, 2)]
        copy = os.path.join(ARGS.workdir, "changed.h5")
        shutil.copy(path, copy)
        with h5py.File(copy, "r+") as f:
            f["particles/velocity"][5, 1] = np.nextafter(f["particles/velocity"][5, 1], 1.0)
            self.assertNotEqual(checksum(f), int(f.attrs["checksum"]))

    def test_same_bytes_on_any_rank_count(self):
        for dim in (3, 2):
            with self.subTest(dim=dim):
                with open(self.files[(dim, 1)][0], "rb") as a, open(self.files[(dim, 2)][0], "rb") as b:
                    self.assertTrue(a.read() == b.read(), "1-rank and 2-rank files differ")

    def test_h5dump_reads_it(self):
        if shutil.which("h5dump") is None:
            self.skipTest("no h5dump")
        r = subprocess.run(["h5dump", "-H", self.files[(3, 2)][0]], capture_output=True, text=True, timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        for word in ('GROUP "particles"', 'DATASET "position"', 'ATTRIBUTE "checksum"', "H5T_STD_U64LE",
                     "SIMPLE { ( 1001, 3 ) / ( 1001, 3 ) }"):
            self.assertIn(word, r.stdout)

    def test_lammps_data(self):
        for dim in (3, 2):
            with self.subTest(dim=dim):
                self.check_lammps_data(dim)

    def check_lammps_data(self, dim):
        path, n = self.files[(dim, 2)]
        out = os.path.join(ARGS.workdir, f"d{dim}.data")
        r = subprocess.run([sys.executable, ARGS.converter, path, "-o", out], capture_output=True, text=True,
                           timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as o:
            lines = o.read().splitlines()
        self.assertIn(f"{n} atoms", lines)
        self.assertIn("1 atom types", lines)
        self.assertEqual("dimension 2" in lines[0], dim == 2)
        with h5py.File(path, "r") as f:
            box = float(f.attrs["box"])
            x = f["particles/position"][...]
            v = f["particles/velocity"][...]
        self.assertIn(f"0 {box!r} xlo xhi", lines)
        self.assertIn("-0.5 0.5 zlo zhi" if dim == 2 else f"0 {box!r} zlo zhi", lines)
        a = lines.index("Atoms # sphere")
        atoms = np.loadtxt(lines[a + 2:a + 2 + n])
        self.assertEqual(atoms.shape, (n, 7))
        np.testing.assert_array_equal(atoms[:, 0], np.arange(1, n + 1))
        np.testing.assert_array_equal(atoms[:, 1], 1)
        np.testing.assert_array_equal(atoms[:, 2], 2.0)  # R = 1 by default
        np.testing.assert_allclose(atoms[:, 3] * 4 / 3 * np.pi, 1.0)  # m = 1
        np.testing.assert_array_equal(atoms[:, 4:4 + dim], x)  # %.17g round-trips doubles
        if dim == 2:
            np.testing.assert_array_equal(atoms[:, 6], 0)
        b = lines.index("Velocities")
        vel = np.loadtxt(lines[b + 2:b + 2 + n])
        self.assertEqual(vel.shape, (n, 7))
        np.testing.assert_array_equal(vel[:, 1:1 + dim], v)
        np.testing.assert_array_equal(vel[:, 4:], 0)

def main():
    global ARGS
    ap = argparse.ArgumentParser()
    ap.add_argument("--writer", required=True)
    ap.add_argument("--mpiexec", required=True)
    ap.add_argument("--converter", required=True)
    ap.add_argument("--workdir", required=True)
    ARGS, rest = ap.parse_known_args()
    unittest.main(argv=[sys.argv[0]] + rest, verbosity=2)


if __name__ == "__main__":
    main()
