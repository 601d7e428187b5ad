"""Planner compile time without and with JAX's persistent compilation cache.

For each task, ``--reps`` times: a fresh empty cache folder, then two new
Python processes, each planning ``--nodes`` nodes with that folder as the
cache (:func:`hapticrrt_jax.enable_compilation_cache`). The first compiles
and stores the planner ("cold"), the second loads it ("warm": tracing and
lowering remain, XLA's compilation does not). Printed per task: the median
(min-max) of the planner's ``compile_s`` and of the whole process (Python
start, imports, task, compile, run), cold and warm; the run time is one
number for both (the same program).

    python benchmarks/compile_cache.py [--tasks pendulum,pendulum_push,book,clip] [--reps 3]
        [--nodes 200] [--json out.json]

Target (issue 3, this 2-core CPU, float64): compile <= 15 s per task.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

CHILD = r"""
import json, sys, time
import hapticrrt_jax as h
h.enable_compilation_cache(sys.argv[1])
name, variant = (sys.argv[2].split(":", 1) + [None])[:2]
r = h.plan(h.load_task(name, variant), key=0, max_nodes=int(sys.argv[3]), stop_at_goal=False)
print(json.dumps({"compile_s": r.compile_s, "run_s": r.run_s, "nodes": r.n}))
"""


def child(folder, task, nodes):
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, folder, task, str(nodes)], capture_output=True,
                         text=True, check=True)
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    rec["process_s"] = time.perf_counter() - t
    return rec


def fmt(xs):
    return f"{statistics.median(xs):6.2f} s ({min(xs):.2f}-{max(xs):.2f})"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="pendulum,pendulum_push,book,clip")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--nodes", type=int, default=200)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}; {a.reps} cold/warm pairs per task, {a.nodes} nodes")
    print(f"{'task':16s} {'compile cold':>24s} {'compile warm':>24s} {'process cold':>24s} "
          f"{'process warm':>24s} {'run':>10s}")
    report = {}
    for task in [t for t in a.tasks.split(",") if t]:
        cold, warm = [], []
        for _ in range(a.reps):
            with tempfile.TemporaryDirectory() as folder:
                cold.append(child(folder, task, a.nodes))
                warm.append(child(folder, task, a.nodes))
        row = {"compile_cold": [r["compile_s"] for r in cold], "compile_warm": [r["compile_s"] for r in warm],
               "process_cold": [r["process_s"] for r in cold], "process_warm": [r["process_s"] for r in warm],
               "run": [r["run_s"] for r in cold + warm]}
        report[task] = row
        print(f"{task:16s} {fmt(row['compile_cold']):>24s} {fmt(row['compile_warm']):>24s} "
              f"{fmt(row['process_cold']):>24s} {fmt(row['process_warm']):>24s} "
              f"{statistics.median(row['run']):8.3f} s", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(report, fh, indent=1)


if __name__ == "__main__":
    main()
