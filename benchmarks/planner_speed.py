"""Planner speed: compile time, plan run times, extensions per second.

For each task: the compile time of the planner (AOT, reported apart from run
time), the median (min-max) run time of a 100-, 1000- and (pendulum only)
10,000-node plan grown to capacity, and extensions per second at
B in {1, 8, 32, 128} (a 1024-node plan at each B; compilation excluded).

    python benchmarks/planner_speed.py [--tasks pendulum,synthetic9] [--reps 7] [--json out.json]
        [--solve pendulum_push,pendulum_push:heavy,clip,clip:clothespin3,... --seeds 10 --budget 5000]

``--solve``: time to the goal (``stop_at_goal``) for each task[:variant] over
``--seeds`` seeds from ``--seed0`` within ``--budget`` nodes: successes, median
(min-max) run time of the successful runs, nodes used; compile time apart;
once per value of ``--goal-steer`` (e.g. ``task,0``: the task's settings, then
the paper's planner, in the same run). ``--tasks ""`` skips the speed section.

Targets (issue 2, this 2-core CPU, float64): pendulum 100 nodes <= 2 ms,
10,000 nodes <= 0.3 s, >= 50,000 nodes/s at B = 32; synthetic9 >= 3,000
extensions/s at B = 128; compile <= 10 s per task. Issue 3 (contact tasks):
clip solved in <= 0.3 s median, book in <= 2 s median, compile <= 15 s each.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys

import jax

import hapticrrt_jax as h
from hapticrrt_jax import _xla

HERE = os.path.dirname(os.path.abspath(__file__))


def load(name):
    if ":" in name:
        base, variant = name.split(":", 1)
        return h.load_task(base, variant)
    if name == "synthetic9":
        sys.path.insert(0, HERE)
        import synthetic9

        return synthetic9.task
    return h.load_task(name)


def timed(task, nodes, batch, reps, seed0=0):
    """Compile once, then ``reps`` runs; returns (compile_s, [run_s], last result)."""
    _xla._COMPILED.clear()
    first = h.plan(task, key=jax.random.key(seed0), max_nodes=nodes, batch=batch, stop_at_goal=False)
    runs = []
    last = first
    for i in range(reps):
        last = h.plan(task, key=jax.random.key(seed0 + 1 + i), max_nodes=nodes, batch=batch, stop_at_goal=False)
        assert last.compile_s == 0.0
        runs.append(last.run_s)
    return first.compile_s, runs, last


def fmt(xs, scale=1e3, unit="ms"):
    return f"{statistics.median(xs) * scale:9.2f} {unit} ({min(xs) * scale:.2f}-{max(xs) * scale:.2f})"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="pendulum,synthetic9")
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--batches", default="1,8,32,128")
    p.add_argument("--json", default=None, help="write all numbers to this JSON file")
    p.add_argument("--solve", default="", help="task[:variant],... timed to the goal over seeds")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--budget", type=int, default=5000, help="node budget of each --solve run")
    p.add_argument("--seed0", type=int, default=0, help="first seed of the --solve runs")
    p.add_argument("--goal-steer", default="task",
                   help="comma-separated goal_steer values of the --solve runs, each in the same run "
                        "('task': the task's setting, else the default; 0: the paper's planner)")
    a = p.parse_args(argv)
    out = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "jax": jax.__version__,
                       "backend": jax.default_backend()}, "tasks": {}}
    for name in [t for t in a.tasks.split(",") if t]:
        task = load(name)
        rec = {"plans": {}, "throughput": {}}
        print(f"\n== {name} (N={task.N}, K={task.K}), float64, {jax.default_backend()} ==")
        sizes = [100, 1000] + ([10000] if name == "pendulum" else [])
        for nodes in sizes:
            c, runs, r = timed(task, nodes, None, a.reps)
            rec["plans"][nodes] = {"compile_s": c, "run_s": runs, "median_run_s": statistics.median(runs),
                                   "nodes": r.n, "dead_ends": r.dead_ends}
            print(f"plan {nodes:6d} nodes  B=32: compile {c:6.2f} s   run {fmt(runs)}   "
                  f"{r.n / statistics.median(runs):10.0f} nodes/s")
        for B in [int(b) for b in a.batches.split(",")]:
            c, runs, r = timed(task, 1024, B, max(3, a.reps // 2))
            eps = [r.extensions / t for t in runs]
            rec["throughput"][B] = {"compile_s": c, "run_s": runs, "extensions": r.extensions,
                                    "median_ext_per_s": statistics.median(eps)}
            print(f"B={B:4d}: {statistics.median(eps):10.0f} extensions/s ({min(eps):.0f}-{max(eps):.0f})  "
                  f"compile {c:5.2f} s")
        out["tasks"][name] = rec
    out["solve"] = {}
    steer_values = [v for v in a.goal_steer.split(",") if v]
    for name in [t for t in a.solve.split(",") if t]:
        task = load(name)
        for sv in steer_values:
            kw = {} if sv == "task" else {"goal_steer": float(sv)}
            _xla._COMPILED.clear()
            runs = []
            for seed in range(a.seed0, a.seed0 + a.seeds):
                r = h.plan(task, key=jax.random.key(seed), max_nodes=a.budget, **kw)
                runs.append({"seed": seed, "goal_reached": r.goal_reached, "run_s": r.run_s,
                             "compile_s": r.compile_s, "nodes": r.n, "haptic_distance": r.haptic_distance,
                             "goal_steer": r.config["settings"]["goal_steer"]})
            ok = [x for x in runs if x["goal_reached"]]
            comp = runs[0]["compile_s"]
            label = f"{name} (goal_steer {runs[0]['goal_steer']:g})"
            line = f"solve {label:40s} {len(ok):2d}/{a.seeds} within {a.budget} nodes  compile {comp:6.1f} s"
            if ok:
                line += (f"   run {fmt([x['run_s'] for x in ok], 1e3, 'ms')}   nodes median "
                         f"{statistics.median([x['nodes'] for x in ok]):.0f} "
                         f"(max {max(x['nodes'] for x in ok)})")
            print(line, flush=True)
            out["solve"][label] = runs
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
        print(f"\nwritten {a.json}")


if __name__ == "__main__":
    main()
