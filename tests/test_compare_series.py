#!/usr/bin/env python3
"""scripts/compare_series.py: a rerun's prefix matches; a changed digit, other columns or no shared step do not."""
import os
import subprocess
import sys
import tempfile

here = os.path.dirname(os.path.abspath(__file__))
tool = os.path.join(here, "..", "scripts", "compare_series.py")
header = "t,E,drho2,step\n"
rows = [f"{0.05 * i:.17g},{1.0 / (1 + i):.17g},{0.01 * i * i:.17g},{125 * i}\n" for i in range(10)]


def run(ref, rerun):
    with tempfile.TemporaryDirectory() as d:
        paths = []
        for name, text in (("a.csv", ref), ("b.csv", rerun)):
            paths.append(os.path.join(d, name))
            with open(paths[-1], "w") as fh:
                fh.write(text)
        p = subprocess.run([sys.executable, tool] + paths, capture_output=True, text=True)
        return p.returncode, p.stdout + p.stderr


failures = 0


def expect(what, got, rc):
    global failures
    ok = got[0] == rc
    failures += not ok
    print(f"{'ok' if ok else 'FAIL'}: {what} (exit {got[0]}: {got[1].strip()})")


full = header + "".join(rows)
expect("a rerun's first rows match", run(full, header + "".join(rows[:4])), 0)
changed = rows[:3] + [rows[3].replace(rows[3].split(",")[1], "0.25000000000000006")] + rows[4:5]
expect("one changed number is found", run(full, header + "".join(changed)), 1)
expect("other columns differ", run(full, "t,E,step\n0,1,0\n"), 1)
expect("no shared step differs", run(full, header + "0,1,0,7\n"), 1)
expect("a file without a step column is refused", run(full, "t,E\n0,1\n"), 2)
sys.exit(1 if failures else 0)
