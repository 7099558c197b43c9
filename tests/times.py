"""Sum the per-test CPU times the suite wrote under JAXFRAC_TEST_TIMES (see tests/conftest.py).

    JAXFRAC_TEST_TIMES=/tmp/t python -m pytest; python tests/times.py /tmp/t [--tests 30]

Prints CPU seconds per file (the process's own, its subprocesses', XLA's compile time, what the
compilation cache saved) and the dearest tests. Not collected by pytest (its name does not start with ``test_``).
"""

import argparse
import collections
import glob
import json
import os

ap = argparse.ArgumentParser()
ap.add_argument("dir")
ap.add_argument("--tests", type=int, default=30)
a = ap.parse_args()
rows = [r for f in glob.glob(os.path.join(a.dir, "*.json")) for r in json.load(open(f))]
files = collections.defaultdict(lambda: [0.0, 0.0, 0.0, 0.0, 0, 0])
for node, own, child, comp, saved, hits in rows:
    f = files[node.split("::")[0]]
    f[0] += own; f[1] += child; f[2] += comp; f[3] += saved; f[4] += hits; f[5] += 1
print(f"{'file':40s} {'tests':>5s} {'cpu':>7s} {'child':>7s} {'total':>7s} {'compile':>7s} {'saved':>7s} {'hits':>5s}")
for name, (own, child, comp, saved, hits, n) in sorted(files.items(), key=lambda kv: -(kv[1][0] + kv[1][1])):
    print(f"{name:40s} {n:5d} {own:7.1f} {child:7.1f} {own + child:7.1f} {comp:7.1f} {saved:7.1f} {hits:5d}")
tot = [sum(v[i] for v in files.values()) for i in range(6)]
print(f"{'total':40s} {tot[5]:5d} {tot[0]:7.1f} {tot[1]:7.1f} {tot[0] + tot[1]:7.1f} {tot[2]:7.1f} {tot[3]:7.1f} {tot[4]:5d}")
print("(cpu: the worker's CPU seconds; child: its subprocesses'; compile: XLA compile or cache-read wall")
print(" seconds in the worker; saved: the compile wall seconds its cache hits did not spend, as recorded)")
print()
for node, own, child, comp, saved, hits in sorted(rows, key=lambda r: -(r[1] + r[2]))[:a.tests]:
    print(f"{own + child:7.1f} {child:7.1f} {comp:7.1f} {saved:7.1f} {hits:4d}  {node}")
