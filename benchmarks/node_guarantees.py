"""What the stored nodes of whole trees guarantee, per status: on the manifold, stable, at lambda.

For each task (``name`` or ``name:variant``) and seed, the paper's planner (``goal_steer = 0``)
grows a whole tree (``stop_at_goal=False``); every node's ``max |Wz|`` and ``Wzz`` are recomputed
from the potential (``jax.grad`` / ``jax.hessian``, eigenvalues by numpy) and counted per status:
off the manifold (``max |Wz| > 1e-8 force_scale``), ``Wzz`` not positive definite, ``det Wzz``
below ``lambda (1 - 1e-6)``; for HAPTIC_OBSTACLE nodes how many are at lambda (``|log det Wzz -
log lambda| <= 1e-5``) and how many are the fall-back state (the start of the last accepted step).

    python benchmarks/node_guarantees.py pendulum_push pendulum_impedance clip book --nodes 1000
"""

from __future__ import annotations

import argparse
import math

import jax
import jax.numpy as jnp
import numpy as np

import hapticrrt_jax as h
from hapticrrt_jax import _task
from hapticrrt_jax._extend import OBSTACLE_SLACK
from hapticrrt_jax._status import Status


def count(spec: str, seeds, nodes: int) -> dict:
    name, _, variant = spec.partition(":")
    task = h.load_task(name, variant or None)
    tol = _task.MANIFOLD_TOL * task.force_scale
    grad = jax.jit(jax.vmap(jax.grad(lambda z, u: task.W3(z, u, task.params))))
    hess = jax.jit(jax.vmap(jax.hessian(lambda z, u: task.W3(z, u, task.params))))
    out: dict = {}
    for s in seeds:
        r = h.plan(task, key=jax.random.key(s), goal_steer=0.0, stop_at_goal=False, max_nodes=nodes,
                   progress=None)
        lam = math.log(r.config["settings"]["lam"])
        res = np.max(np.abs(np.asarray(grad(jnp.asarray(r.z), jnp.asarray(r.u)))), axis=1)
        ev = np.linalg.eigvalsh(np.asarray(hess(jnp.asarray(r.z), jnp.asarray(r.u))))
        pd = ev[:, 0] > 0
        ld = np.where(pd, np.sum(np.log(np.abs(ev)), axis=1), -np.inf)
        for st in np.unique(r.status):
            m = r.status == st
            row = out.setdefault("ROOT" if st < 0 else Status(int(st)).name, np.zeros(6, np.int64))
            at = m & (np.abs(ld - lam) <= 1e-5)
            row += [m.sum(), (m & (res > tol)).sum(), (m & ~pd).sum(), (m & pd & (ld < lam - OBSTACLE_SLACK)).sum(),
                    at.sum(), (m & r.dead_end).sum()]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tasks", nargs="+")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--nodes", type=int, default=1000)
    a = ap.parse_args(argv)
    seeds = range(a.seed0, a.seed0 + a.seeds)
    print(f"seeds {a.seed0}-{a.seed0 + a.seeds - 1}, {a.nodes} nodes, goal_steer 0, stop_at_goal False")
    print("| task | status | nodes | off manifold | Wzz not PD | det below lambda | at lambda | dead ends |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for spec in a.tasks:
        for st, row in count(spec, seeds, a.nodes).items():
            print(f"| {spec} | {st} | " + " | ".join(str(int(x)) for x in row) + " |")


if __name__ == "__main__":
    main()
