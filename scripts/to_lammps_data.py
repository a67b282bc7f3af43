#!/usr/bin/env python3
"""Converts a granular checkpoint (HDF5) into a LAMMPS data file, atom_style sphere.

    to_lammps_data.py CHECKPOINT.h5 [-o OUT.data] [--diameter D] [--density RHO]

Atoms lines are "id type diameter density x y z" with LAMMPS ids = granular ids + 1 (LAMMPS ids start at 1), one
atom type, the box 0..L in every direction. The Velocities section is "id vx vy vz wx wy wz" (atom_style sphere also
takes the angular velocity, which granular does not store: written as 0). The radius and mass come from the
checkpoint's scene (system.radius, system.mass, default 1); the density is the mass over the sphere volume
4/3 pi R^3, which is how read_data turns it back into the mass. A 2D checkpoint gets z = 0 in a slab
-0.5 <= z < 0.5 and says in the header comment that the LAMMPS input needs `dimension 2`.
Needs only h5py and numpy.
"""
import argparse
import math
import sys

import h5py
import numpy as np

try:
    import tomllib  # Python 3.11+
except ImportError:  # pragma: no cover
    tomllib = None


def attr_text(v):
    return v.decode("utf-8") if isinstance(v, (bytes, np.bytes_)) else str(v)


def scene_value(scene, section, key, default):
    if tomllib is None or not scene:
        return default
    try:
        return float(tomllib.loads(scene).get(section, {}).get(key, default))
    except (tomllib.TOMLDecodeError, TypeError, ValueError):
        return default


def convert(path, out, diameter=None, density=None):
    with h5py.File(path, "r") as f:
        if attr_text(f.attrs.get("creator", b"")) != "granular" or "particles/id" not in f:
            raise SystemExit(f"error: {path}: not a granular checkpoint")
        dim = int(f.attrs["dimension"])
        box = float(f.attrs["box"])
        step = int(f.attrs["step"])
        time = float(f.attrs["time"])
        scene = attr_text(f.attrs.get("scene", b""))
        ids = f["particles/id"][...]
        x = f["particles/position"][...]
        v = f["particles/velocity"][...]
    n = ids.shape[0]
    radius = scene_value(scene, "system", "radius", 1.0)
    mass = scene_value(scene, "system", "mass", 1.0)
    if diameter is None:
        diameter = 2.0 * radius
    if density is None:
        density = mass / (4.0 / 3.0 * math.pi * (diameter / 2.0) ** 3)
    if dim == 2:  # pad to 3 columns with z = 0
        x = np.hstack([x, np.zeros((n, 1))])
        v = np.hstack([v, np.zeros((n, 1))])
    lid = ids.astype(np.int64) + 1
    with open(out, "w") as o:
        note = " dimension 2 (use `dimension 2` in the LAMMPS input)" if dim == 2 else " dimension 3"
        o.write(f"LAMMPS data file from granular checkpoint {path}: step {step} time {time!r}{note}\n\n")
        o.write(f"{n} atoms\n1 atom types\n\n")
        o.write(f"0 {box!r} xlo xhi\n0 {box!r} ylo yhi\n")
        o.write(f"0 {box!r} zlo zhi\n" if dim == 3 else "-0.5 0.5 zlo zhi\n")
        o.write("\nAtoms # sphere\n\n")
        cols = np.column_stack([lid, np.ones(n), np.full(n, diameter), np.full(n, density), x])
        np.savetxt(o, cols, fmt=["%d", "%d", "%.17g", "%.17g", "%.17g", "%.17g", "%.17g"])
        o.write("\nVelocities\n\n")
        cols = np.column_stack([lid, v, np.zeros((n, 3))])
        np.savetxt(o, cols, fmt=["%d"] + ["%.17g"] * 6)
    return n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("-o", "--output", help="output file (default: CHECKPOINT with .data)")
    ap.add_argument("--diameter", type=float, help="particle diameter (default 2 * system.radius)")
    ap.add_argument("--density", type=float, help="particle density (default system.mass / sphere volume)")
    a = ap.parse_args(argv)
    out = a.output or (a.checkpoint[:-3] if a.checkpoint.endswith(".h5") else a.checkpoint) + ".data"
    n = convert(a.checkpoint, out, a.diameter, a.density)
    print(f"wrote {n} atoms to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
