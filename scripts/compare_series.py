#!/usr/bin/env python3
"""Whether a rerun reproduces a committed series.csv: the rows of the same steps, compared as text.

    compare_series.py REFERENCE RERUN

Both files are series.csv files of granular runs of the same scene (for example docs/results/fig145_paper/series.csv
and a rerun of its first minute, stopped by output.walltime). The rows are matched by their step column; every step
the two files share must have the same bytes in every column (granular writes each number with 17 significant
digits, so equal text is equal bits). Exits 0 and prints the number of rows compared when they all match, 1 on the
first difference (named by step and column) or when the files share no step, 2 when a file cannot be read.
"""
import csv
import sys


def read(path):
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as e:
        print(f"error: {path}: {e.strerror}", file=sys.stderr)
        sys.exit(2)
    if not rows or "step" not in rows[0]:
        print(f"error: {path}: not a series.csv (no header with a step column)", file=sys.stderr)
        sys.exit(2)
    k = rows[0].index("step")
    return rows[0], {r[k]: r for r in rows[1:] if len(r) == len(rows[0])}


def main():
    if len(sys.argv) != 3:
        print(__doc__.split("\n\n")[1].strip(), file=sys.stderr)
        sys.exit(2)
    (h1, a), (h2, b) = read(sys.argv[1]), read(sys.argv[2])
    if h1 != h2:
        print(f"differ: the columns are not the same ({len(h1)} against {len(h2)})")
        sys.exit(1)
    shared = [s for s in a if s in b]
    if not shared:
        print("differ: the files share no step")
        sys.exit(1)
    for s in shared:
        for name, x, y in zip(h1, a[s], b[s]):
            if x != y:
                print(f"differ: step {s}, column {name}: {x} against {y}")
                sys.exit(1)
    last = max(shared, key=float)
    print(f"same: {len(shared)} rows (steps up to {last}) equal in all {len(h1)} columns")


if __name__ == "__main__":
    main()
