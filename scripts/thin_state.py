#!/usr/bin/env python3
"""Makes a slab-scale density contrast out of a granular checkpoint: a test state for the load balancer.

    thin_state.py CHECKPOINT.h5 -o OUT.h5 [--keep 0.25] [--axis 0] [--from 0.5] [--to 1.0] [--seed 1]

Removes particles from the band from*L <= x_axis < to*L of the box, keeping each with probability --keep (a seeded
draw: the same file every time). The kept particles are renumbered 0..N'-1 in their id order (checkpoints hold
ids 0..N-1); positions, velocities and accelerations are copied bit for bit. The scene text gets the new
system.particles and the matching system.volume_fraction (the box stays), and the checksum of io/checkpoint.hpp is
recomputed, so `granular run --restart OUT.h5` accepts it. With --axis 0 (the slab axis) the slabs of an even
decomposition hold unequal loads: the case balance.enabled exists for. The stored accelerations still include the
contacts with removed particles; the first half kick uses them, which is physics nobody should quote: the file is
for measuring the balancer, not for physics.
Needs only h5py and numpy.
"""
import argparse
import math
import re
import sys

import h5py
import numpy as np

M64 = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15


def mix_int(z):
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return z ^ (z >> 31)


def mix_np(z):
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def bits(x):
    return int(np.array(x, dtype="<f8").view("<u8"))


def checksum(attrs, ids, fields):
    """io/checkpoint.hpp's checksum: particle hashes summed mod 2^64, mixed with the attributes' chain."""
    with np.errstate(over="ignore"):
        h = mix_np(ids.astype(np.uint64) + np.uint64(GOLDEN))
        for data in fields:
            u = np.ascontiguousarray(data, dtype="<f8").view("<u8")
            for k in range(u.shape[1]):
                h = mix_np(h ^ u[:, k])
        s = int(h.sum(dtype=np.uint64))
    words = [int(attrs["format_version"]), int(attrs["step"]) & M64, bits(attrs["time"]), bits(attrs["box"]),
             int(attrs["dimension"]), int(attrs["particles"]), int(attrs["seed"]), int(attrs["rebuilds"]) & M64]
    scene = attrs["scene"]
    for i in range(0, len(scene), 8):
        words.append(int.from_bytes(scene[i:i + 8].ljust(8, b"\0"), "little"))
    words.append(len(scene))
    m = GOLDEN
    for w in words:
        m = mix_int(m ^ w)
    return mix_int(s ^ m)


def set_key(scene, section, key, value):
    """Replaces `key = ...` inside [section] of the resolved scene text."""
    pat = re.compile(r"(^\[" + re.escape(section) + r"\]\n(?:(?!^\[).*\n)*?)^" + re.escape(key) + r" = .*$", re.M)
    out, n = pat.subn(lambda mo: mo.group(1) + key + " = " + value, scene, count=1)
    if n != 1:
        sys.exit(f"thin_state.py: no {section}.{key} in the checkpoint's scene")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("-o", "--out", required=True)
    ap.add_argument("--keep", type=float, default=0.25, help="fraction kept inside the band (0..1]")
    ap.add_argument("--axis", type=int, default=0, help="0 = x (the slab axis), 1 = y, 2 = z")
    ap.add_argument("--from", dest="lo", type=float, default=0.5, help="band start, fraction of the box")
    ap.add_argument("--to", dest="hi", type=float, default=1.0, help="band end, fraction of the box")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    if not 0 < a.keep <= 1 or not 0 <= a.lo < a.hi <= 1:
        sys.exit("thin_state.py: need 0 < --keep <= 1 and 0 <= --from < --to <= 1")
    try:
        f = h5py.File(a.checkpoint, "r")
    except OSError as e:
        sys.exit(f"thin_state.py: cannot open {a.checkpoint}: {e}")
    with f:
        at = {k: f.attrs[k] for k in f.attrs}
        if "particles" not in f or "scene" not in at:
            sys.exit(f"thin_state.py: {a.checkpoint} is not a granular checkpoint")
        ids = f["particles/id"][...]
        x = f["particles/position"][...]
        v = f["particles/velocity"][...]
        acc = f["particles/acceleration"][...]
    d = int(at["dimension"])
    if not 0 <= a.axis < d:
        sys.exit(f"thin_state.py: --axis {a.axis} in a {d}D state")
    L = float(at["box"])
    rng = np.random.default_rng(a.seed)
    u = rng.random(len(ids))
    c = x[:, a.axis]
    band = (c >= a.lo * L) & (c < a.hi * L)
    keep = ~band | (u < a.keep)
    order = np.argsort(ids[keep], kind="stable")
    x, v, acc = x[keep][order], v[keep][order], acc[keep][order]
    n = int(keep.sum())
    new_ids = np.arange(n, dtype=np.uint64)
    scene = at["scene"]
    scene = scene.decode() if isinstance(scene, (bytes, np.bytes_)) else str(scene)
    scene = set_key(scene, "system", "particles", str(n))
    rad = float(re.search(r"^\[system\]\n(?:(?!^\[).*\n)*?^radius = (.*)$", scene, re.M).group(1))
    vol1 = 4.0 / 3.0 * math.pi * rad ** 3 if d == 3 else math.pi * rad ** 2
    scene = set_key(scene, "system", "volume_fraction", repr(n * vol1 / L ** d))
    at["scene"] = scene.encode()
    at["particles"] = np.int64(n)
    at["checksum"] = np.uint64(checksum(at, new_ids, (x, v, acc)))
    with h5py.File(a.out, "w") as g:
        grp = g.create_group("particles")
        grp.create_dataset("id", data=new_ids)
        grp.create_dataset("position", data=x)
        grp.create_dataset("velocity", data=v)
        grp.create_dataset("acceleration", data=acc)
        for k, val in at.items():
            if k == "scene":
                g.attrs.create(k, val, dtype=h5py.string_dtype("ascii", len(val)))
            else:
                g.attrs[k] = val
    print(f"{a.out}: {n} of {len(ids)} particles (band {a.lo:g}..{a.hi:g} of axis {a.axis} kept at {a.keep:g})")


if __name__ == "__main__":
    main()
