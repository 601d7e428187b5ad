"""What does a progress report cost a plan? ``run_s`` with and without ``plan(progress=...)``.

For each task and node budget: plans grown to the budget (``stop_at_goal=False``), alternating
without and with a progress callback (a no-op: the cost is the chunked growth, not the bar's
drawing), the same seeds both ways; median (min-max) ``run_s`` and the ratio of the medians.
Compilation is excluded (one warm-up plan each way).

    python benchmarks/progress_cost.py [--tasks pendulum:100,pendulum:1000,clip:1000] [--reps 9]
        [--seed0 0] [--chunks N]     # N: a fixed number of chunks instead of time-sized ones

Target (issue 35): with progress on, ``run_s`` within 10 % of a plan without it.
"""

from __future__ import annotations

import argparse
import statistics

from planner_speed import fmt  # median (min-max) in ms, as every speed script prints

import hapticrrt_jax as h


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="pendulum:100,pendulum:1000,clip:1000")
    p.add_argument("--reps", type=int, default=9)
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--chunks", type=int, default=None)
    a = p.parse_args(argv)
    for spec in a.tasks.split(","):
        name, nodes = spec.rsplit(":", 1)
        task, nodes = h.load_task(name), int(nodes)
        calls = []

        def cb(n, cap):
            calls.append(n)

        kw = dict(max_nodes=nodes, stop_at_goal=False)
        h.plan(task, key=a.seed0, **kw)
        h.plan(task, key=a.seed0, progress=cb, progress_chunks=a.chunks, **kw)
        off, on, n_calls = [], [], []
        for i in range(a.reps):
            seed = a.seed0 + 1 + i
            off.append(h.plan(task, key=seed, **kw).run_s)
            calls.clear()
            on.append(h.plan(task, key=seed, progress=cb, progress_chunks=a.chunks, **kw).run_s)
            n_calls.append(len(calls))
        ratio = statistics.median(on) / statistics.median(off)
        print(f"{spec:18s} without {fmt(off)}   with {fmt(on)}   ratio {ratio:5.2f}   "
              f"progress calls median {statistics.median(n_calls):.0f}", flush=True)


if __name__ == "__main__":
    main()
