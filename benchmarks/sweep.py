"""Sweeps: plans per second of plan_many against plan() one seed after another, on 1 and 2 devices.

For each task and batch size P (seeds ``seed0 .. seed0 + P - 1``): the wall time
of P sequential ``plan()`` calls (compiled before; host overhead included: what
a loop over seeds costs), and of one ``plan_many`` over the same seeds, per
``--batching`` mode, each the median (min-max) of ``--reps`` runs; plans per
second and the batched / sequential throughput ratio; compile times apart;
memory: the loop state of one lane (the tree's arrays at their compiled
capacity) and of one device's block. The same is then measured in a child
process with ``XLA_FLAGS=--xla_force_host_platform_device_count=D`` for each
``--devices`` D > 1 (the CPU split into D devices; on a GPU machine or
after ``jax.distributed.initialize`` the same ``plan_many`` call uses every
real device unchanged).

    python benchmarks/sweep.py [--tasks pendulum,clip] [--sizes 1,8,32,128] [--reps 3] [--seed0 100]
        [--batching map,vmap] [--vmap-max 32] [--devices 2] [--json out.json]

Target (issue 33, this 2-core CPU): batched throughput >= sequential throughput.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import jax

import hapticrrt_jax as h

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from planner_speed import load  # noqa: E402


def med(xs):
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def fmt(d, scale=1.0, unit="s"):
    return f"{d['median'] * scale:.4g} {unit} ({d['min'] * scale:.3g}-{d['max'] * scale:.3g})"


def measure(task_name, sizes, reps, seed0, modes, vmap_max):
    """Rows of one task on this process's devices."""
    task = load(task_name)
    rows = []
    t = time.perf_counter()
    h.plan(task, key=seed0)
    seq_compile = time.perf_counter() - t
    compiles = {}
    for P in sizes:
        seeds = list(range(seed0, seed0 + P))
        seq = []
        for _ in range(reps):
            t = time.perf_counter()
            for s in seeds:
                h.plan(task, key=s)
            seq.append(time.perf_counter() - t)
        for mode in modes:
            if mode == "vmap" and P > vmap_max:
                continue
            b = h.plan_many(task, seeds, batching=mode)   # compiles once per mode and padded size
            compiles.setdefault(mode, 0.0)
            compiles[mode] += b.compile_s
            wall = []
            for _ in range(reps):
                t = time.perf_counter()
                b = h.plan_many(task, seeds, batching=mode)
                wall.append(time.perf_counter() - t)
            rows.append({
                "task": task_name, "P": P, "batching": mode, "devices": b.devices,
                "lanes_per_device": b.lanes_per_device,
                "sequential_s": med(seq), "batched_s": med(wall),
                "sequential_plans_per_s": P / statistics.median(seq),
                "batched_plans_per_s": P / statistics.median(wall),
                "ratio": statistics.median(seq) / statistics.median(wall),
                "goal_reached": int(sum(r.goal_reached for r in b)),
                "state_bytes_per_lane": b.state_bytes,
                "state_bytes_per_device": b.state_bytes * b.lanes_per_device,
            })
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return {"rows": rows, "compile_s": {"plan": seq_compile, **compiles}}


def table(results):
    lines = ["| task | P | devices | batching | sequential, plans/s | batched, plans/s | ratio | batched wall "
             "| solved | state per lane / per device |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for res in results:
        for r in res["rows"]:
            lines.append(
                f"| {r['task']} | {r['P']} | {r['devices']} | {r['batching']} | {r['sequential_plans_per_s']:.1f} "
                f"| {r['batched_plans_per_s']:.1f} | {r['ratio']:.2f} | {fmt(r['batched_s'])} "
                f"| {r['goal_reached']}/{r['P']} "
                f"| {r['state_bytes_per_lane'] / 1e6:.2f} MB / {r['state_bytes_per_device'] / 1e6:.1f} MB |")
    lines.append("")
    for res in results:
        task = res["rows"][0]["task"] if res["rows"] else "?"
        c = ", ".join(f"{k} {v:.1f} s" for k, v in res["compile_s"].items())
        lines.append(f"compile ({task}, {res['rows'][0]['devices'] if res['rows'] else '?'} devices): {c}")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default="pendulum,clip")
    p.add_argument("--sizes", default="1,8,32,128")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--seed0", type=int, default=100)
    p.add_argument("--batching", default="map,vmap")
    p.add_argument("--vmap-max", type=int, default=32,
                   help="largest P measured with vmap batching (its block waits for its slowest plan: the clip's "
                        "32 plans took 48 s as one vmap against 8.8 s as one lax.map)")
    p.add_argument("--devices", default="2", help="also measure with these forced host device counts (CPU)")
    p.add_argument("--json", default=None)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    sizes = [int(x) for x in a.sizes.split(",") if x]
    modes = [x for x in a.batching.split(",") if x]
    tasks = [x for x in a.tasks.split(",") if x]
    results = [measure(t, sizes, a.reps, a.seed0, modes, a.vmap_max) for t in tasks]
    if a.child:
        print(json.dumps(results))
        return 0
    for d in [int(x) for x in a.devices.split(",") if x]:
        if d <= 1 or jax.default_backend() != "cpu":
            continue
        env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") +
                                          f" --xla_force_host_platform_device_count={d}").strip())
        cmd = [sys.executable, os.path.abspath(__file__), "--child", "--tasks", a.tasks, "--sizes", a.sizes,
               "--reps", str(a.reps), "--seed0", str(a.seed0), "--batching", a.batching,
               "--vmap-max", str(a.vmap_max)]
        out = subprocess.run(cmd, env=env, check=True, stdout=subprocess.PIPE, text=True).stdout
        results += json.loads(out.strip().splitlines()[-1])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__}, backend {jax.default_backend()}; seeds {a.seed0}..; reps {a.reps}")
    print(table(results))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
