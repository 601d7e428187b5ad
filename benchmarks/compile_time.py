"""From potential to first plan: cold compile time per task, and the whole process's wall time.

Each measurement is a fresh process with JAX's persistent compilation cache off
(``hapticrrt plan TASK --nodes 50 --no-cache --json``): ``compile_s`` is what the
planner reports (tracing, lowering and XLA compilation of its programs), ``wall_s``
the whole process (import, task, compile, plan, exit). Also: the package import plus
``load_task("book")`` beyond importing jax, the rollout's and DMP-BBO's rollout
program's compile, and the user-written contact task of ``benchmarks/peg_contact.py``
with 5, 10, 20 and 40 contact terms. Every figure is a median with min-max over
``--repeats`` processes, printed beside its target.

    python benchmarks/compile_time.py [--repeats 3] [--quick]

``--quick``: one variant per task and the peg with 20 terms only.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
PEG = os.path.join(HERE, "peg_contact.py")

#: (label, task, variant, target compile_s)
PLANS = [
    ("pendulum", "pendulum", None, 2.0),
    ("pendulum_push", "pendulum_push", None, 5.0),
    ("pendulum_impedance", "pendulum_impedance", None, 5.0),
    ("clip", "clip", None, 5.0),
    ("book x0", "book", "x0", 5.0),
    ("book x-0.05", "book", "x-0.05", 5.0),
    ("book x-0.025", "book", "x-0.025", 5.0),
    ("book x+0.025", "book", "x+0.025", 5.0),
    ("book x+0.05", "book", "x+0.05", 5.0),
    ("book big", "book", "big", 5.0),
]
WALL_TARGET = 10.0
IMPORT_TARGET = 1.5

_IMPORT = """
import time, json
t0 = time.perf_counter()
import jax
t1 = time.perf_counter()
import hapticrrt_jax
from hapticrrt_jax import load_task
task = load_task("book")
t2 = time.perf_counter()
print(json.dumps({"jax_s": t1 - t0, "beyond_jax_s": t2 - t1}))
"""

# Each cold, in a process of its own.
_ROLLOUT = """
import json
import time
import numpy as np
import hapticrrt_jax as h
task = h.load_task({task!r})
task.check()
path = np.linspace(np.asarray(task.u0), np.asarray(task.u0) + 0.2 * (np.asarray(task.u_high) - np.asarray(task.u0)), 20)
t = time.perf_counter()
r = h.rollout(task, path)
print(json.dumps({{"rollout_compile_s": r.compile_s, "first_call_s": time.perf_counter() - t}}))
"""

# DMP-BBO's default program (16 samples, the task's lanes: map on the clip and the book); one
# update: the update count sizes only its learning curves
_DMP_BBO = """
import json
import hapticrrt_jax as h
from hapticrrt_jax.baselines import dmp_bbo
task = h.load_task({task!r})
task.check()
print(json.dumps({{"dmp_bbo_compile_s": dmp_bbo.optimize(task, max_updates=1, key=0).compile_s}}))
"""


def _run(cmd, env=None):
    t = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1]), wall


def _stats(xs):
    return f"{statistics.median(xs):6.2f} ({min(xs):.2f}-{max(xs):.2f})"


def _plan(task, variant, repeats):
    cmd = ["hapticrrt", "plan", task, "--nodes", "50", "--no-cache", "--json"]
    if variant:
        cmd += ["--variant", variant]
    comp, wall = [], []
    for _ in range(repeats):
        d, w = _run(cmd)
        comp.append(d["compile_s"])
        wall.append(w)
    return comp, wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--parts", default="plans,peg,import,rollout",
                    help="comma-separated subset of: plans, peg, import, rollout")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    plans = PLANS[:5] if args.quick else PLANS
    peg_terms = [20] if args.quick else [5, 10, 20, 40]
    print(f"# cold processes, --no-cache, {args.repeats} each; median (min-max) seconds; "
          f"{os.cpu_count()} CPUs")
    print(f"{'task':22s} {'compile_s':>18s} {'target':>7s} {'wall_s':>18s} {'target':>7s}")
    for label, task, variant, target in (plans if "plans" in parts else []):
        comp, wall = _plan(task, variant, args.repeats)
        ok = lambda x, t: "met" if statistics.median(x) <= t else "MISSED"  # noqa: E731
        print(f"{label:22s} {_stats(comp)} {target:5.1f} {ok(comp, target):6s} {_stats(wall)} "
              f"{WALL_TARGET:5.1f} {ok(wall, WALL_TARGET)}", flush=True)
    for n in (peg_terms if "peg" in parts else []):
        comp, wall = _plan(PEG, str(n), args.repeats)
        ok = "met" if statistics.median(comp) <= 5.0 else "MISSED"
        print(f"{'peg, ' + str(n) + ' terms':22s} {_stats(comp)} {5.0:5.1f} {ok:6s} {_stats(wall)}", flush=True)
    if "import" in parts:
        imp = [_run([sys.executable, "-c", _IMPORT])[0] for _ in range(args.repeats)]
        beyond = [d["beyond_jax_s"] for d in imp]
        ok = "met" if statistics.median(beyond) <= IMPORT_TARGET else "MISSED"
        print(f"{'import + load_task(book)':22s} {_stats(beyond)} {IMPORT_TARGET:5.1f} {ok:6s} "
              f"(import jax {_stats([d['jax_s'] for d in imp])})")
    rollout_tasks = ("pendulum",) if args.quick else ("pendulum", "clip", "book")
    for task in (rollout_tasks if "rollout" in parts else ()):
        for key, script in (("rollout_compile_s", _ROLLOUT), ("dmp_bbo_compile_s", _DMP_BBO)):
            ds = [_run([sys.executable, "-c", script.format(task=task)])[0] for _ in range(args.repeats)]
            xs = [d[key] for d in ds]
            ok = "met" if statistics.median(xs) <= 5.0 else "MISSED"
            # the rollout's first call whole: its compile and anything else the call pays once
            first = f" (first call {_stats([d['first_call_s'] for d in ds])})" if "first_call_s" in ds[0] else ""
            print(f"{task + ' ' + key:22s} {_stats(xs)} {5.0:5.1f} {ok}{first}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
