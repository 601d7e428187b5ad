"""DMP-BBO: DMP control trajectories tuned by black-box optimisation of the haptic distance.

The paper's baseline (its authors' earlier method; Tables IV and VI). One
DMP per control dimension (:mod:`.dmp`) maps a parameter vector ``theta``
(RBF weights, and optionally the goal ``g``) to a control polyline from the
task's start control; the core's quasi-static rollout (the same model and
ODE as the planner, :func:`hapticrrt_jax.rollout`) executes it; the cost is::

    c = phi + w_goal * d_goal + w_lost * lost + w_box * v_box + w_force * v_force

``phi`` the pure haptic distance ``integral |G u'|`` (up to where the branch
was lost), ``d_goal`` :meth:`hapticrrt_jax.Goal.distance` of the final state
(each coordinate in units of the goal's half-width), divided by
``min(1, d_goal(start))``: a goal bounded on one side only, like the clip's
``z_rx <= -depth``, has no half-width and its distance is in metres or
radians, which would make the term negligible; so the start counts at least
1. ``lost``
1 if the tracked equilibrium was lost (a haptic obstacle: the real system
would jump), ``v_box`` the mean distance of the path's vertices outside the
control box in box widths (the path is clipped to the box before it is
executed), ``v_force`` the mean over the executed vertices of
``sum_k max(|-Wu_k| - f_k, 0) / f_k`` for the task's force limit ``f``
(its planner setting ``task.settings.force_limit``, which makes the planner's
nodes beyond it dead ends; 0 without one). The weights are in units of the haptic distance, relative to the
task's extension length ``epsilon`` (its haptic distance per planner
extension): ``w_goal = 50 epsilon``, ``w_lost = 100 epsilon``, ``w_box = 100
epsilon``, ``w_force = 100 epsilon`` by default, so missing the goal by one
half-width costs as much as 50 planner extensions. A rollout reaches the
goal when it is not lost, ends in the goal and no vertex is beyond the
force limit (:func:`hapticrrt_jax.execute`'s test). Reported haptic distances are always the pure ``phi``.

The initial mean is zero weights (a critically damped move to the initial
goal) or, given ``demo``, the DMP fitted to a demonstrated control path
(:func:`.dmp.fit`; dmpbbo's imitation-then-optimisation workflow). Each
update samples ``K`` parameter vectors (:mod:`.bbo`), evaluates them
and the current mean in one ``vmap`` of ``K + 1`` rollouts, and updates the
mean and covariance. The whole optimisation is one compiled
``lax.while_loop``. Stopping rule: after at least ``window`` updates, stop
when the mean's rollout reaches the goal and its cost changed by less than
``tol`` (relative) over the last ``window`` updates; else after
``max_updates``. :func:`optimize_batch` runs that loop for many seeds as one
program (``vmap`` over the keys).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import time
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import _planner, _xla
from .._extend import ExtendConfig
from .._rollout import rollout_fn, vertex_forces_within
from .._settings import settings_for
from .._task import Task
from . import bbo as _bbo
from . import dmp as _dmp


@dataclasses.dataclass
class DMPBBOResult:
    """What :func:`optimize` returns (the fields a :class:`~hapticrrt_jax.PlanResult` user reads first).

    ``control_path (M, K)``: the final mean's DMP trajectory (clipped to the
    box); ``object_path (M, N)``: its rollout (NaN after a loss);
    ``forces (M, K)``: ``-Wu`` along it; ``haptic_distance``: its pure
    haptic distance; ``goal_reached``: not lost and the final state in the
    goal; ``cost``: its full cost; ``learning_curve (updates,)``: the mean's
    cost before each update; ``haptic_curve (updates,)``, ``reached_curve
    (updates,)``: the mean's pure haptic distance there and whether it
    reaches the goal (the anytime picture); ``best_cost``; ``updates``; ``rollouts``
    (``updates * (K + 1)``, plus the final mean's where it did not converge: converged, the
    answer is the last evaluated mean); ``converged``; ``theta`` the final mean;
    ``compile_s``, ``run_s`` (compilation excluded); ``config``.
    """

    control_path: np.ndarray
    object_path: np.ndarray
    forces: np.ndarray
    haptic_distance: float
    goal_reached: bool
    cost: float
    learning_curve: np.ndarray
    haptic_curve: np.ndarray
    reached_curve: np.ndarray
    updates: int
    rollouts: int
    converged: bool
    theta: np.ndarray
    compile_s: float
    run_s: float
    config: dict

    def to_trajectory(self):
        """The final mean's path as a :class:`~hapticrrt_jax.Trajectory` (its rollout: ``executed`` True)."""
        from .._trajectory import Trajectory

        return Trajectory(self.control_path, self.object_path, self.forces, self.haptic_distance,
                          self.goal_reached, True, "dmp-bbo")

    def summary(self) -> dict:
        return {"task": self.config.get("task"), "goal_reached": bool(self.goal_reached),
                "haptic_distance": float(self.haptic_distance), "cost": float(self.cost),
                "updates": int(self.updates), "rollouts": int(self.rollouts),
                "converged": bool(self.converged), "compile_s": float(self.compile_s),
                "run_s": float(self.run_s)}




def optimize(task: Task, *, key, **options) -> DMPBBOResult:
    """Tune a DMP for ``task`` by black-box optimisation; see the module docstring.

    Options (keywords, defaults in brackets): ``samples`` (K) per update
    [16]; ``max_updates`` [100]; ``n_basis`` [10] and ``n_points`` [33] of
    the DMP; ``sigma``: initial exploration standard deviation of every
    parameter (weights in box widths, the goal in box widths) [0.2];
    ``learn_goal``: the DMP goal is a free parameter (initialised at the
    goal's ``u_target`` where the task's goal bounds ``u``, else at the start
    control) [True]; ``u_goal``: the initial DMP goal ``(K,)`` instead (a
    user's guess of the final control) [None]; ``demo``: a demonstrated
    control path ``(M, K)`` from the start control, ``M >= 2`` points
    equally spaced in time: the initial weights and goal are fitted to it
    (:func:`hapticrrt_jax.baselines.dmp.fit`, imitation as in dmpbbo),
    and BBO explores about that DMP [None: zero weights]; ``weighting`` ["cma-es"] / ``h`` [10] / ``covariance``
    ["decay"] / ``decay`` [0.95] / ``optimizer`` [sgd(1.0)]:
    :func:`hapticrrt_jax.baselines.bbo.bbo`; ``tol`` [1e-3] / ``window`` [5]:
    the stopping rule; ``w_goal``, ``w_lost``, ``w_box``, ``w_force``: cost
    weights (default 50, 100, 100, 100 x ``epsilon``, the task's planner
    setting); ``force_limit``: scalar or ``(K,)`` [the task's planner
    setting, else inf];
    ``lanes``: the ``K + 1`` rollouts of an update as one ``vmap`` or one
    after another (``"map"``), as the planner's setting of that name [the
    task's planner setting, else ``"vmap"``: both methods run their
    extensions the same way].

    The task's ``dmp_bbo`` mapping (:class:`~hapticrrt_jax.Task`) gives this
    task's defaults for these keywords; keywords passed here take
    precedence.
    """
    return _optimize(task, [key], single=True, **_with_task_defaults(task, options))[0]


def _with_task_defaults(task, options: dict) -> dict:
    """``options`` over the task's ``dmp_bbo`` defaults."""
    if not isinstance(task, Task):
        raise TypeError("optimize() needs a hapticrrt_jax.Task")
    defaults = task.dmp_bbo
    if not isinstance(defaults, Mapping):
        raise ValueError(f"the task's dmp_bbo must be a mapping of optimize() keywords, got {defaults!r}")
    known = set(inspect.signature(_optimize).parameters) - {"task", "keys", "single"}
    unknown = set(defaults) - known
    if unknown:
        raise ValueError(f"the task's dmp_bbo has unknown optimize() keywords {sorted(unknown)}")
    return {**defaults, **options}


def optimize_batch(task: Task, *, keys, **options) -> list[DMPBBOResult]:
    """:func:`optimize` for several keys (seeds) as ONE compiled batch: the whole optimisation ``vmap``-ed.

    ``keys``: a sequence of keys or int seeds (each as :func:`optimize`'s
    ``key``). Each lane runs exactly :func:`optimize`'s loop (a finished lane
    keeps its state while others go on), so lane ``i`` equals
    ``optimize(task, key=keys[i])`` up to round-off. Every result carries the
    batch's ``compile_s`` and, as ``run_s``, the batch's run time divided by
    its size (the amortised time per seed); ``config["batch"]`` holds the
    size and ``config["batch_run_s"]`` the batch's total run time.
    """
    keys = list(keys)
    if not keys:
        raise ValueError("optimize_batch needs at least one key")
    return _optimize(task, keys, single=False, **_with_task_defaults(task, options))


def _optimize(task: Task, keys, *, single, samples: int = 16, max_updates: int = 100, n_basis: int = 10,
              n_points: int = 33, sigma: float = 0.2, learn_goal: bool = True, weighting: str = "cma-es",
              h: float = 10.0, covariance: str = "decay", decay: float = 0.95,
              optimizer: optax.GradientTransformation | None = None, tol: float = 1e-3, window: int = 5,
              w_goal: float | None = None, w_lost: float | None = None, w_box: float | None = None,
              w_force: float | None = None, force_limit=None,
              epsilon: float | None = None, u_goal=None, demo=None,
              lanes: str | None = None) -> list[DMPBBOResult]:
    if task.goal is None:
        raise ValueError(f"task {task.name!r} has no goal: DMP-BBO needs one for its cost")
    if samples < 2 or max_updates < 1 or window < 1:
        raise ValueError("samples must be >= 2, max_updates >= 1, window >= 1")
    if not (sigma > 0 and math.isfinite(sigma)):
        raise ValueError(f"sigma must be positive, got {sigma}")
    keys = [_planner.as_key(k) for k in keys]
    s = settings_for(task, 2, epsilon=epsilon, lanes=lanes, force_limit=force_limit)
    lanes = s.lanes
    eps = float(s.epsilon)
    w_goal = 50.0 * eps if w_goal is None else float(w_goal)
    w_lost = 100.0 * eps if w_lost is None else float(w_lost)
    w_box = 100.0 * eps if w_box is None else float(w_box)
    w_force = 100.0 * eps if w_force is None else float(w_force)
    f_lim = np.asarray(s.force_limit, dtype=np.float64)

    K_u = task.K
    cfg = _dmp.DMPConfig(n_dims=K_u, n_basis=n_basis, n_points=n_points)
    lo, hi = np.asarray(task.u_low), np.asarray(task.u_high)
    # host values stay numpy (constants of the traced program): jnp.asarray of a host array
    # compiles a conversion kernel per shape, outside compile_s
    scale = np.asarray(hi - lo, np.float64)
    u0 = np.asarray(task.u0, np.float64)
    tgt = task.goal.u_target
    w0 = np.zeros((K_u, n_basis))
    if demo is not None:
        if u_goal is not None:
            raise ValueError("give u_goal or demo, not both: a demonstration sets the DMP's goal")
        demo = np.asarray(demo, dtype=np.float64)
        if demo.ndim != 2 or demo.shape[1] != K_u or demo.shape[0] < 2:
            raise ValueError(f"demo must have shape (M, {K_u}) with M >= 2, got {demo.shape}")
        if not np.all(np.isfinite(demo)):
            raise ValueError("demo must be finite")
        if not np.allclose(demo[0], np.asarray(task.u0), rtol=0.0, atol=1e-6 * float(np.max(hi - lo))):
            raise ValueError(f"demo must start at the task's start control {np.asarray(task.u0)}, "
                             f"got {demo[0]}")
        if np.any(demo < lo) or np.any(demo > hi):
            raise ValueError("demo leaves the control box")
        w0, g_fit = _dmp.fit(cfg, demo, hi - lo)
        g0 = np.asarray(g_fit, np.float64)
    elif u_goal is None:
        g0 = np.where(np.isfinite(tgt), tgt, np.asarray(task.u0)).astype(np.float64)
    else:
        g0 = np.asarray(u_goal, dtype=np.float64)
        if g0.shape != (task.K,) or not np.all(np.isfinite(g0)):
            raise ValueError(f"u_goal must be {task.K} finite numbers, got {np.asarray(u_goal)!r}")
        if np.any(g0 < np.asarray(task.u_low)) or np.any(g0 > np.asarray(task.u_high)):
            raise ValueError(f"u_goal {g0} is outside the control box")
    n_w = K_u * n_basis
    D = n_w + (K_u if learn_goal else 0)
    ecfg = ExtendConfig(max_steps=4 * s.max_steps, polish_iters=s.polish_iters, solver=s.solver)
    goal = task.goal
    d_start = float(goal.distance(np.asarray(task.z0), np.asarray(task.u0), xp=np))
    if not d_start > 0:
        raise ValueError(f"task {task.name!r} starts inside its goal: nothing to optimise")
    opt = _bbo.bbo(weighting=weighting, h=h, covariance=covariance, decay=decay, optimizer=optimizer)
    f64 = lambda x: np.asarray(x, np.float64)  # noqa: E731  (host values: no conversion kernels)
    theta0 = np.concatenate([w0.reshape(-1), np.zeros(D - n_w)])
    consts = dict(theta0=f64(theta0), eta=f64(s.eta), log_lambda=f64(math.log(s.lam)), rtol=f64(s.rtol),
                  atol=f64(s.atol), stall_rejections=f64(s.stall_rejections),
                  w_goal=f64(w_goal), w_lost=f64(w_lost), w_box=f64(w_box), w_force=f64(w_force),
                  f_lim=f64(f_lim), tol=f64(tol))

    def path_of(theta):
        W = theta[:n_w].reshape(K_u, n_basis)
        g = g0 + (scale * theta[n_w:] if learn_goal else 0.0)
        u = _dmp.integrate(cfg, W, g, u0, scale)
        viol = jnp.mean(jnp.sum((jnp.maximum(lo - u, 0.0) + jnp.maximum(u - hi, 0.0)) / scale, axis=1))
        return jnp.clip(u, lo, hi), viol

    def evaluate(theta, z0, params, c, skip_idle=False):
        # z0 is the task's projected start and every DMP path starts at task.u0: on the manifold
        u, viol = path_of(theta)
        z_all, forces, Ws, phi, status, lost, z_end, u_end = rollout_fn(
            task.W3, ecfg, z0, u, params, c["eta"], c["log_lambda"], c["rtol"], c["atol"],
            skip_idle=skip_idle,   # False under vmap: a cond would run both branches
            stall_rejections=c["stall_rejections"])
        hd = jnp.sum(phi)
        d_goal = goal.distance(z_end, u_end) / min(1.0, d_start)
        _, within, done_v = vertex_forces_within(forces, c["f_lim"])      # execute's test of the limit
        over = jnp.sum(jnp.maximum(jnp.abs(forces) - c["f_lim"], 0.0) / c["f_lim"], axis=1)  # 0 at inf
        v_force = jnp.sum(jnp.where(done_v, over, 0.0)) / jnp.maximum(jnp.sum(done_v), 1)
        cost = hd + c["w_goal"] * d_goal + c["w_lost"] * lost + c["w_box"] * viol + c["w_force"] * v_force
        reached = ~lost & within & goal.contains(z_end, u_end)
        return cost, hd, reached, u, z_all, forces

    def run(key, z0, params, c):
        state = opt.init(c["theta0"], sigma ** 2)
        curve = jnp.full((max_updates,), jnp.nan)
        hd_curve = jnp.full((max_updates,), jnp.nan)
        ok_curve = jnp.zeros((max_updates,), bool)
        # One call site of the rollout (the program's largest part: a second one for the answer
        # alone compiled ~1.4 s more on the clip, ~2 s on the book): the answer is the mean's
        # lane of the last round. Converged, the mean was not updated after it; at the budget,
        # one more round runs the updated mean alone (under "map" the other lanes are skipped;
        # under "vmap" they are computed and discarded).
        # (jitted: the shapes of the answer below come from the trace the loop's rollouts use)
        one = jax.jit(lambda th: evaluate(th, z0, params, c, skip_idle=lanes == "map"))
        lanes_of = _planner._lanes_active(one, lanes)
        lane_ids = jnp.arange(samples + 1)
        answer0 = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(one, c["theta0"]))

        def cond(carry):
            return ~carry[-1]

        def body(carry):
            st, k, i, curve, hd_curve, ok_curve, done, _, _ = carry
            final = i >= max_updates   # the budget spent: the answer's round
            k, sub = jax.random.split(k)
            thetas = opt.sample(st, sub, samples)
            allt = jnp.concatenate([st.mean[None], thetas], axis=0)
            # under "map" one rollout after another, each its own steps; a lost rollout skips the rest
            out = lanes_of((lane_ids == 0) | ~final, allt)
            costs, hds, reached = out[:3]
            # (the answer's round, i = max_updates, is past the curves' end: dropped)
            curve = curve.at[i].set(costs[0], mode="drop")
            hd_curve = hd_curve.at[i].set(hds[0], mode="drop")
            ok_curve = ok_curve.at[i].set(reached[0], mode="drop")
            past = curve[jnp.maximum(i - window, 0)]
            flat = jnp.abs(costs[0] - past) <= c["tol"] * jnp.abs(past)
            done = ~final & (i >= window) & reached[0] & flat
            st_new = opt.update(st, thetas, costs[1:])
            st = jax.tree_util.tree_map(lambda a, b: jnp.where(done | final, a, b), st, st_new)
            answer = jax.tree.map(lambda x: x[0], out)
            return st, k, jnp.where(final, i, i + 1), curve, hd_curve, ok_curve, done, answer, done | final

        st, _, n, curve, hd_curve, ok_curve, done, answer, _ = jax.lax.while_loop(
            cond, body, (state, key, jnp.asarray(0, jnp.int32), curve, hd_curve, ok_curve, jnp.asarray(False),
                         answer0, jnp.asarray(False)))
        return (st.mean, n, curve, hd_curve, ok_curve, done, *answer)

    # Everything baked into the program as a constant is part of the key; the
    # goal by its bounds (not its id, which a later object may reuse).
    goal_key = (tuple(goal.z_low), tuple(goal.z_high), tuple(goal.u_low), tuple(goal.u_high), goal.predicate)
    static = (task.W3, cfg, ecfg, samples, max_updates, D, learn_goal, weighting, covariance, h,
              decay, float(sigma), window, optimizer, lanes, tuple(lo), tuple(hi), tuple(np.asarray(g0)),
              tuple(np.asarray(u0)), goal_key, d_start)
    if single:
        args = (keys[0], task.z0, task.params, consts)
        compiled, compile_s = _xla.compiled("dmp_bbo", static, run, *args)
    else:
        args = (jnp.stack(keys), task.z0, task.params, consts)
        compiled, compile_s = _xla.compiled("dmp_bbo_batch", static,
                                                 jax.vmap(run, in_axes=(0, None, None, None)), *args)
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    run_s = time.perf_counter() - t0
    out = jax.device_get(out)
    B = len(keys)
    config = {"task": task.name, "samples": samples, "max_updates": max_updates, "n_basis": n_basis,
              "n_points": n_points, "sigma": sigma, "learn_goal": learn_goal, "weighting": weighting,
              "h": h, "covariance": covariance, "decay": decay, "tol": tol, "window": window,
              "w_goal": w_goal, "w_lost": w_lost, "w_box": w_box, "w_force": w_force,
              "force_limit": [float(x) for x in f_lim], "epsilon": eps,
              "u_goal_init": [float(x) for x in np.asarray(g0)], "demo": demo is not None,
              "optimizer": "sgd(1.0)" if optimizer is None else repr(optimizer), "lanes": lanes}
    if not single:
        config.update(batch=B, batch_run_s=run_s)
    results = []
    for i in range(B):
        lane = out if single else [a[i] for a in out]
        theta, n, curve, hd_curve, ok_curve, done, cost, hd, reached, u, z_all, forces = lane
        n = int(n)
        results.append(DMPBBOResult(
            control_path=np.asarray(u), object_path=np.asarray(z_all), forces=np.asarray(forces),
            haptic_distance=float(hd), goal_reached=bool(reached), cost=float(cost),
            learning_curve=np.asarray(curve)[:n], haptic_curve=np.asarray(hd_curve)[:n],
            reached_curve=np.asarray(ok_curve)[:n], updates=n, rollouts=n * (samples + 1) + (not bool(done)),
            converged=bool(done), theta=np.asarray(theta), compile_s=compile_s, run_s=run_s / B,
            config=dict(config)))
    return results
