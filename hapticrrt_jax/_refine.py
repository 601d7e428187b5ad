"""Refining a control path to a shorter haptic distance by gradient descent through the equilibrium map.

A control path is a polyline of ``M`` knots ``U (M, K)``. Executed
quasi-statically it has one equilibrium ``z_i = z*(u_i)`` per knot, on the
branch its execution tracks, and a haptic distance. :func:`refine` lowers that
distance over the knots with an optax optimiser (heavy-ball momentum,
``optax.trace``, on a box-normalised steepest-descent direction), by the exact
gradient of a discrete haptic length

    ``D(U) = sum_i 1/2 (|G_i (u_{i+1} - u_i)| + |G_{i+1} (u_{i+1} - u_i)|)``,
    ``G_i = G(z*(u_i), u_i)`` (the haptic matrix, paper Eq. 5),

plus two penalties: a barrier on the stability margin ``m_i = log det Wzz_i -
log lambda`` (``softplus(margin - m_i)`` per knot, so that descent keeps away
from the haptic obstacle) and the squared distance of the last knot's state to
the goal box shrunk by :data:`GOAL_SHRINK` of its half-widths (the knot ends
inside the goal, not on its edge). Knots stay in the control box (each step is
clipped to it), the last one also in the goal's bounds on ``u`` (shrunk the same
way; the robot commands them, so they are kept by projection, not a penalty);
the first knot is the start.

**The gradient** is taken through ``z*(u)`` by the implicit function theorem,
``dz*/du = -Wzz^-1 Wzu``, with reverse-mode differentiation of ``G`` and
``log det Wzz`` at each knot: never through a solver's iterations. Reverse
mode because the cost is one scalar of ``M K`` inputs; ``G``'s derivative
needs the potential's third derivatives, once per knot (``vmap``), in one
call site of one compiled program. Between two steps the knots' equilibria
are followed by a first-order predictor (``z + dz*/du du``) and
:data:`NEWTON_STEPS` guarded chord-Newton corrections (with ``Wzz``'s factor at
the knot's previous point, which the gradient computed already), all knots at
once.

**Knot spacing.** The haptic length does not see where a knot sits along its
segment; left alone, knots bunch up. Each step therefore also moves every
interior knot along its path's tangent by half the difference of its two
segments' lengths (:func:`even_spacing`, at most the step size). The path is
never resampled between rounds: resampling cuts its corners, and where a
corner skirts a haptic obstacle (the book) the cut path loses its branch.

**Every reported number is executed.** After each round of ``steps`` descent
steps the path is executed whole, as it is, with
:func:`~hapticrrt_jax.execute` (the rollout's ODE, the branch test, the force
limit, the goal test; the planner's ``stall_rejections`` rule too, so that a
candidate creeping into a fold fails early, as the planner's node would). The round is kept only if that execution reaches the
goal with a shorter haptic distance than the best kept so far; otherwise the
descent restarts from the best path with half the step size. What is returned
is the best executed path and its pure haptic distance (never the penalised
cost), with the anytime curve ``history``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import os
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import _derivatives as _d
from . import _linalg as _la
from ._rollout import Execution, execute
from ._rollout import compile_ahead as _rollout_ahead
from ._task import Task, box_sq_distance
from ._trajectory import as_trajectory
from ._xla import compiled as _compiled

#: Newton corrections of each knot's equilibrium after each descent step (after the
#: first-order predictor; the step moves a knot by at most ``learning_rate`` of the box, so
#: the previous point's ``Wzz`` serves as the Newton matrix).
NEWTON_STEPS = 1
#: The goal box the last knot is pulled into is the task's shrunk by this fraction of each
#: half-width (coordinates bounded on both sides), so that the executed path ends inside it.
GOAL_SHRINK = 0.2
#: Stability margin (log units, ``log det Wzz - log lambda``) below which the barrier starts
#: to pay; ``e`` times the threshold.
MARGIN = 1.0
#: Momentum of the descent (``optax.trace``'s decay).
MOMENTUM = 0.5


@dataclasses.dataclass
class RefineResult:
    """What :func:`refine` returns (arrays numpy).

    ``control_path (M, K)``, ``object_path (M, N)``, ``forces (M, K)``
    (``-Wu``) of the best path, as executed; ``haptic_distance`` its haptic
    distance (executed from the start) and ``haptic_distance_before`` that of
    the input path, executed; ``steps`` descent steps taken, ``rounds`` rounds
    executed, ``kept`` of them improving the best path; ``history (r + 1, 2)``
    seconds since the call started against the best executed haptic distance
    then (the input's first), the anytime curve; ``run_s`` seconds of the
    whole call less ``compile_s`` (compiling the descent program and the
    rollout, 0 when compiled before); ``execution`` the best path's
    :class:`~hapticrrt_jax.Execution`.
    """

    control_path: np.ndarray
    object_path: np.ndarray
    forces: np.ndarray
    haptic_distance: float
    haptic_distance_before: float
    steps: int
    rounds: int
    kept: int
    history: np.ndarray
    run_s: float
    compile_s: float
    execution: Execution

    def to_trajectory(self):
        """The refined path as a :class:`~hapticrrt_jax.Trajectory` (executed)."""
        from ._trajectory import Trajectory

        return Trajectory(self.control_path, self.object_path, self.forces, self.haptic_distance,
                          self.execution.goal_reached, True, "refine")


def resample(u, m: int):
    """``m`` knots evenly spaced in control arc length along the polyline ``u (q, K)``, ends kept."""
    u = np.asarray(u, dtype=np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(u, axis=0), axis=1))])
    if s[-1] == 0.0:
        return np.repeat(u[:1], m, axis=0)
    t = np.linspace(0.0, s[-1], m)
    return np.stack([np.interp(t, s, u[:, k]) for k in range(u.shape[1])], axis=1)


def _distinct(u):
    """The polyline ``u (q, K)`` without its repeated consecutive vertices."""
    return u[np.concatenate([[True], np.any(np.diff(u, axis=0) != 0.0, axis=1)])]


def subdivide(u, m: int):
    """``m`` knots on the polyline ``u (q, K)`` that keep its vertices: its segments split evenly.

    The same path as ``u`` (executed, the same equilibria to the rollout's tolerances), unlike
    :func:`resample`, which cuts its corners. Each of the ``q - 1`` segments (repeated vertices
    dropped first) is split into pieces of equal length, their numbers about proportional to the
    segments' lengths, at least one each; ``m`` must be at least the number of distinct vertices.
    """
    u = _distinct(np.asarray(u, dtype=np.float64))
    q = u.shape[0]
    if q == 1:
        return np.repeat(u, m, axis=0)
    if m < q:
        raise ValueError(f"subdivide needs m >= {q} (the path's distinct vertices), got {m}")
    L = np.linalg.norm(np.diff(u, axis=0), axis=1)
    # pieces per segment: one each, the rest by largest remainder of the length-proportional share
    share = (m - 1 - (q - 1)) * L / L.sum()
    n = 1 + np.floor(share).astype(int)
    rest = (m - 1) - int(n.sum())
    n[np.argsort(-(share - np.floor(share)), kind="stable")[:rest]] += 1
    out = [u[:1]]
    for a, b, k in zip(u[:-1], u[1:], n):
        t = np.arange(1, k)[:, None] / k
        out.append(np.concatenate([a + t * (b - a), b[None]]))   # the vertex itself, not a + 1 (b - a)
    return np.concatenate(out, axis=0)


def _goal_box(lo, hi, along):
    """The goal bounds ``[lo, hi]`` pulled inwards, and the scale each coordinate is measured in.

    ``along (q, n)``: the coordinate's values along the input path. Scale: the half-width where
    both sides are finite, else the coordinate's range along the input path (its magnitude
    where it does not vary, else 1). The bounds move inwards by :data:`GOAL_SHRINK` times the
    scale (one-sided bounds by a quarter of that).
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    both = np.isfinite(lo) & np.isfinite(hi)
    half = np.where(both, 0.5 * (np.where(both, hi, 0.0) - np.where(both, lo, 0.0)), 0.0)
    rng = np.ptp(along, axis=0) if along.shape[0] else np.zeros_like(lo)
    mag = np.max(np.abs(along), axis=0) if along.shape[0] else np.zeros_like(lo)
    other = np.where(rng > 0, rng, np.where(mag > 0, mag, 1.0))
    scale = np.where(both & (half > 0), half, other)
    inset = np.where(both, GOAL_SHRINK, 0.25 * GOAL_SHRINK) * scale
    return lo + inset, hi - inset, scale


def _knot_terms(W3, params, z, u):
    """``G``, ``log det Wzz``, ``dz*/du = -Wzz^-1 Wzu`` and ``Wzz``'s Cholesky factor at one knot."""
    loc = _d.split_hessian(W3, z, u, params)
    L, logdet = _d.cholesky_logdet(loc.Wzz)
    return _d.haptic_from_local(loc, L), logdet, -_la.cho_solve(L, loc.Wzu), L


def haptic_length(G, U):
    """The discrete haptic length of knots ``U (M, K)`` with haptic matrices ``G (M, K, K)``: trapezoidal."""
    dU = U[1:] - U[:-1]
    seg = lambda g, d: _d.safe_norm(g @ d)  # noqa: E731
    return 0.5 * jnp.sum(jax.vmap(seg)(G[:-1], dU) + jax.vmap(seg)(G[1:], dU))


def objective(W3, params, Z, U, hyper):
    """The penalised cost of knots ``U`` with equilibria ``Z`` held fixed: ``(cost, (length, margins, S, L))``.

    ``S (M, N, K)``: ``dz*/du`` per knot, ``L (M, N, N)``: ``Wzz``'s Cholesky factors (both
    without gradient). Its gradient in ``Z`` and ``U`` is chained through ``dz*/du`` by
    :func:`cost_and_grad`.
    """
    G, logdet, S, L = jax.vmap(lambda z, u: _knot_terms(W3, params, z, u))(Z, U)
    length = haptic_length(G, U)
    m = logdet - hyper["log_lambda"]
    barrier = hyper["mu"] * jnp.sum(jax.nn.softplus(MARGIN - m))
    goal = (box_sq_distance(Z[-1], hyper["gz_low"], hyper["gz_high"], hyper["gz_scale"])
            + box_sq_distance(U[-1], hyper["gu_low"], hyper["gu_high"], hyper["gu_scale"]))
    return length + barrier + hyper["rho"] * goal, (length, m, jax.lax.stop_gradient(S), jax.lax.stop_gradient(L))


def cost_and_grad(W3, params, Z, U, hyper):
    """``(cost, length, margins, S, dcost/dU, L)``: the total derivative of :func:`objective` in the knots.

    ``dcost/du_i = d/du_i + (dz*/du_i)^T d/dz_i`` (the equilibria follow the knots); ``S`` and
    ``L`` as :func:`objective` returns them.
    """
    (cost, (length, m, S, L)), (gZ, gU) = jax.value_and_grad(
        lambda Z, U: objective(W3, params, Z, U, hyper), argnums=(0, 1), has_aux=True)(Z, U)
    return cost, length, m, S, gU + jnp.einsum("mnk,mn->mk", S, gZ), L


def _optimizer():
    """The optax transformation of the normalised gradient: heavy-ball momentum."""
    return optax.trace(decay=MOMENTUM)


def even_spacing(v, lr):
    """The move ``(M, K)`` of each interior knot of ``v (M, K)`` along the tangent of its path
    (the chord of its two neighbours) by half the difference of its two segments' lengths, at
    most ``lr``: one Jacobi step towards knots evenly spaced in arc length. The ends stay."""
    t = v[2:] - v[:-2]
    tau = t / jnp.maximum(jnp.sqrt(jnp.sum(t * t, axis=1, keepdims=True)), 1e-300)
    seg = jnp.sqrt(jnp.sum(jnp.square(v[1:] - v[:-1]), axis=1))
    d = 0.5 * (seg[1:] - seg[:-1])
    d = jnp.clip(d, -lr, lr)
    z = jnp.zeros_like(v[:1])
    return jnp.concatenate([z, d[:, None] * tau, z], axis=0)


def _descent_round(W3, Z, U, state, n_steps, free, lr, params, hyper):
    """``n_steps`` (traced) descent steps from knots ``U (M, K)`` with equilibria ``Z (M, N)``.

    Returns ``(Z, U, state, taken)``, ``taken`` the steps taken: fewer than ``n_steps`` where
    a step's gradient or equilibria came out non-finite (the round ends before it). Each step: the total gradient (:func:`cost_and_grad`), made a
    steepest-descent direction in box-normalised controls whose largest knot step is 1,
    through ``optax.trace`` (momentum), scaled by ``lr`` (a fraction of the box per coordinate),
    plus the spacing move (:func:`even_spacing`), clipped into the box; then every knot's
    equilibrium followed (predictor, guarded Newton).
    """
    tx = _optimizer()
    w = hyper["u_high"] - hyper["u_low"]

    def follow(z_pred, z_old, u, L):
        # Two candidates per pass, their forces in one call: first the predictor and the old
        # state, then a Newton step from the better one and its half, chord Newton with the
        # old knot's factor L (no Hessian here: its call site cost as much compile time as the
        # whole descent's gradient). A candidate is taken only where it balances the forces
        # better and is finite; the first pass always takes one.
        def one(i, c):
            cand, z, g, r = c
            gs = jax.vmap(lambda zc: jax.grad(W3, argnums=0)(zc, u, params))(cand)
            rs = jnp.max(jnp.abs(gs), axis=1)
            rs = jnp.where(jnp.isfinite(rs) & jnp.all(jnp.isfinite(cand), axis=1), rs, jnp.inf)
            j = jnp.argmin(rs)
            take = (rs[j] < r) | (i == 0)
            z, g, r = jnp.where(take, cand[j], z), jnp.where(take, gs[j], g), jnp.where(take, rs[j], r)
            dz = _la.cho_solve(L, g)
            return jnp.stack([z - dz, z - 0.5 * dz]), z, g, r

        c0 = (jnp.stack([z_pred, z_old]), z_old, jnp.zeros_like(z_old), jnp.asarray(jnp.inf, z_old.dtype))
        _, z, _, r = jax.lax.fori_loop(0, 1 + NEWTON_STEPS, one, c0)
        return jnp.where(jnp.isfinite(r), z, jnp.nan)   # no candidate with finite forces: failed

    def step(carry):
        i, Z, U, state, _ = carry
        _, _, _, S, g, L = cost_and_grad(W3, params, Z, U, hyper)
        gn = g * free * w
        gn = gn / jnp.maximum(jnp.max(jnp.sqrt(jnp.sum(gn * gn, axis=1))), 1e-300)
        upd, state_new = tx.update(gn, state)
        # the haptic length does not see where a knot sits along its segment: left alone knots
        # bunch up; the spacing move keeps them spread without changing the path's corners much
        U_new = jnp.clip(U - lr * upd * w * free + w * free * even_spacing(U / w, lr), hyper["u_low"],
                         hyper["u_high"])
        # the goal's bounds on u are the robot's own to keep: the last knot is projected into them
        # (shrunk), not pulled by the penalty, which the haptic gradient can outweigh
        U_new = U_new.at[-1].set(jnp.clip(U_new[-1], hyper["gu_low"], hyper["gu_high"]))
        Z_new = jax.vmap(follow)(Z + jnp.einsum("mnk,mk->mn", S, U_new - U), Z, U_new, L)
        # a step whose gradient or followed equilibria are not finite ends the round where it
        # stood (its knots are executed), instead of poisoning every later step with NaN
        good = jnp.all(jnp.isfinite(Z_new)) & jnp.all(jnp.isfinite(U_new)) & jnp.all(jnp.isfinite(g))
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(good, a, b), new, old)  # noqa: E731
        return (i + 1, *keep((Z_new, U_new, state_new), (Z, U, state)), good)

    c0 = (jnp.asarray(0, jnp.int32), Z, U, state, jnp.asarray(True))
    taken, Z, U, state, good = jax.lax.while_loop(lambda c: (c[0] < n_steps) & c[4], step, c0)
    return Z, U, state, taken - (~good).astype(taken.dtype)


def refine(task: Task, path, *, knots: int = 16, steps: int = 10, rounds: int = 16,
           learning_rate: float = 0.01, min_improvement: float = 1e-3, z0=None,
           speculate: bool | None = None) -> RefineResult:
    """Shorten ``path`` in the haptic metric by gradient descent through the equilibrium map.

    **Arguments:**

    - ``task``: the :class:`Task` (it needs a goal: every kept path passes its test).
    - ``path``: a plan (:class:`~hapticrrt_jax.PlanResult`), a
      :class:`~hapticrrt_jax.ShortcutResult`, any result with
      ``to_trajectory()``, or a ``(q, K)`` control path. It must reach the
      goal when executed from ``z0`` (default the task's start); otherwise
      ``ValueError``.
    - ``knots``: knots of the refined polyline (default 16): the path is
      split to them with its vertices kept (:func:`subdivide`: the same
      path); one with more vertices is resampled to them evenly in control
      arc length (:func:`resample`), or taken as it is where that path, its
      corners cut, fails the goal test. More knots: a finer
      path and a closer discrete length, each step and each execution
      costlier (an execution, the dearer, integrates every segment).
    - ``steps``: descent steps per round (default 10), one compiled call.
    - ``rounds``: most rounds (default 16); each ends with one execution of
      the whole path. The call stops earlier once a kept round improved the
      best executed haptic distance by less than ``min_improvement``
      (relative, default 1e-3) or the step size fell below 1/16 of
      ``learning_rate``.
    - ``learning_rate``: the largest knot step, as a fraction of the control
      box's side in each coordinate (default 0.01: a round moves a knot at
      most 10 % of the box). A rejected round halves it.
    - ``z0``: the start state (default the task's).
    - ``speculate``: compute and execute, beside each round on a second CPU core, the
      round that follows its rejection (from the same best path, without momentum, at half
      the step), used where the round is rejected: the same answer as rounds run one after
      another, in less time where rounds are often rejected. Default None: on where JAX's
      backend is the CPU and the process may use two or more cores.

    The barrier weight is 1 % of the input's haptic distance per knot and the
    goal weight the input's haptic distance per squared goal scale, so both
    scale with the task's units. The first knot stays at the start; the last
    is free where the goal bounds ``z`` or ``u`` (its state pulled into the
    goal by the penalty, its control projected into the goal's bounds) and
    fixed where the goal is a predicate alone.

    **Returns:** a :class:`RefineResult`; its path is the split (or resampled)
    input when no round improved on it. :func:`refine_many` refines several paths
    at once.
    """
    return refine_many(task, [path], knots=knots, steps=steps, rounds=rounds, learning_rate=learning_rate,
                       min_improvement=min_improvement, z0=z0, speculate=speculate)[0]


@dataclasses.dataclass
class _Run:
    """One path's refinement in progress (host values)."""

    U: np.ndarray          # (m, K) the best executed knots
    ex: Execution          # their execution
    ex_in: Execution       # the input's
    hyper: dict            # the cost's weights and goal box
    free: np.ndarray       # (m, 1) 1 where a knot moves
    lr: float
    history: list
    steps: int = 0
    rounds: int = 0
    kept: int = 0
    active: bool = True


def refine_many(task: Task, paths, *, knots: int = 16, steps: int = 10, rounds: int = 16,
                learning_rate: float = 0.01, min_improvement: float = 1e-3, z0=None,
                speculate: bool | None = None) -> list[RefineResult]:
    """:func:`refine` for several paths at once: each round's descent of every path as one ``vmap``.

    ``paths``: a sequence of what :func:`refine` takes (several plans, e.g. a
    :class:`~hapticrrt_jax.PlanBatch`, or restarts of one task); the other
    arguments as :func:`refine`'s, the same for every path. Each path keeps its
    own step size, best path and stopping; a round runs the descent of all
    paths still going in one compiled call (paths with the same number of
    knots share it; those that stopped take no steps), then executes each of
    them, one after another (two at a time where ``speculate``). Every result is what :func:`refine` reports for
    its path alone, to the batch's rounding (its ``run_s`` and ``compile_s``
    are the whole call's). Worth it where the descent, not the executions,
    dominates (many knots, a GPU); on the CPU the executions run one by one.

    **Returns:** a list of :class:`RefineResult`, in the order of ``paths``.
    """
    t_start = time.perf_counter()
    if task.goal is None:
        raise ValueError(f"task {task.name!r} has no goal: refine keeps only paths that reach one")
    knots, steps, rounds = int(knots), int(steps), int(rounds)
    if knots < 2 or steps < 1 or rounds < 1:
        raise ValueError(f"knots must be >= 2 and steps, rounds >= 1; got {knots}, {steps}, {rounds}")
    if not (0 < learning_rate < math.inf):
        raise ValueError(f"learning_rate must be positive, got {learning_rate}")
    if not (0 <= min_improvement < math.inf):
        raise ValueError(f"min_improvement must be non-negative, got {min_improvement}")
    paths = [_control_path(task, p) for p in paths]   # validated before anything compiles
    if not paths:
        raise ValueError("paths is empty: nothing to refine")
    compile_s = 0.0
    lock = threading.Lock()
    if speculate is None:
        speculate = jax.default_backend() == "cpu" and _usable_cores() >= 2
    speculate = bool(speculate)

    def run(U, stall=task.settings.stall_rejections):
        # a candidate with the planner's stall rule: one creeping into a fold is rejected as the
        # planner makes such a node a dead end, without grinding through the solver's step limit
        # (a kept path executes the same without the rule: it only adds a way to fail); the
        # input is judged as execute judges it
        nonlocal compile_s
        ex = execute(task, U, z0, stall_rejections=stall)
        with lock:   # (executions run in two threads where rounds are speculated)
            compile_s += ex.rollout.compile_s
        return ex

    def now():
        return time.perf_counter() - t_start - compile_s

    tx = _optimizer()
    f = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731

    # The descent program of the usual case (every path split to `knots` knots, one batch) is
    # traced here and compiled by XLA in a worker thread while the inputs' executions compile
    # the rollout: the two compiles side by side (cold: the clip's refine ~4.7 s less, the book's
    # ~1 s; XLA's compile of one program already keeps part of a second core busy).
    compiler = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="hapticrrt-refine-compile")
    try:
        early, c = _descent(task, *_placeholders(task, len(paths), knots), executor=compiler)
        compile_s += c
        runs = [_start(task, p, knots, lambda U: run(U, math.inf), learning_rate) for p in paths]
        for r in runs:
            r.history.append((now(), r.ex.haptic_distance))
        # paths with the same number of knots descend as one batch, with one optimiser state
        groups: dict = {}
        for i, r in enumerate(runs):
            groups.setdefault(r.U.shape[0], []).append(i)
        if list(groups) == [knots] and c > 0:   # compiling now, the loop's program: wait for it
            t = time.perf_counter()
            early()
            compile_s += time.perf_counter() - t
    finally:
        compiler.shutdown(wait=False)   # (a program no loop uses finishes in the background)
    fixed = {m: jax.device_put((f(np.stack([runs[i].free for i in ix])),
                                {k: f(np.stack([runs[i].hyper[k] for i in ix])) for k in runs[ix[0]].hyper}))
             for m, ix in groups.items()}
    zeros_of = {m: _zero_state(tx, f(np.stack([runs[i].U for i in ix]))) for m, ix in groups.items()}
    states = dict(zeros_of)
    pool = concurrent.futures.ThreadPoolExecutor(2, thread_name_prefix="hapticrrt-refine") if speculate else None
    try:
        while any(r.active for r in runs):
            for m, ix in groups.items():
                go = [runs[i].active for i in ix]
                if not any(go):
                    continue
                free, hyper = fixed[m]
                # one device_put per round for the host values; stopped paths take no steps
                Z, U, n, lr = jax.device_put((f(np.stack([runs[i].ex.rollout.z for i in ix])),
                                              f(np.stack([runs[i].U for i in ix])),
                                              np.asarray([steps if g else 0 for g in go], np.int32),
                                              f([runs[i].lr for i in ix])))
                prog, c = _descent(task, Z, U, states[m], n, lr, free, task.params, hyper)
                compile_s += c
                # The round (A) and, beside it on the other core, the round that follows A's
                # rejection (B: from the same best path, without momentum, half the step), where
                # that round would run. B is what the next round computes when A is rejected, so
                # the answers are those of rounds run one after another.
                nb = [g and runs[i].rounds + 1 < rounds and 0.5 * runs[i].lr >= learning_rate / 16
                      for g, i in zip(go, ix)] if speculate else [False] * len(ix)
                if any(nb):
                    n_b, lr_b = jax.device_put((np.asarray([steps if b else 0 for b in nb], np.int32),
                                                f([0.5 * runs[i].lr for i in ix])))
                    fa = pool.submit(lambda: jax.block_until_ready(
                        prog(Z, U, states[m], n, lr, free, task.params, hyper)))
                    out_b = jax.block_until_ready(prog(Z, U, zeros_of[m], n_b, lr_b, free, task.params, hyper))
                    out_a = fa.result()
                else:
                    out_a = prog(Z, U, states[m], n, lr, free, task.params, hyper)
                    out_b = None
                U_a, taken_a = np.asarray(out_a[1]), np.asarray(out_a[3])
                U_b, taken_b = (np.asarray(out_b[1]), np.asarray(out_b[3])) if out_b is not None else (None, None)
                # the executions of both, two at a time
                todo = [(j, "a", U_a[j]) for j in range(len(ix)) if go[j] and _worth(U_a[j], taken_a[j])]
                todo += [(j, "b", U_b[j]) for j in range(len(ix)) if nb[j] and _worth(U_b[j], taken_b[j])]
                if pool is not None and len(todo) > 1:
                    done = dict(zip([(j, w) for j, w, _ in todo], pool.map(lambda t: run(t[2]), todo)))
                else:
                    done = {(j, w): run(Ur) for j, w, Ur in todo}
                use_b = np.zeros(len(ix), bool)
                reset = np.zeros(len(ix), bool)
                for j, i in enumerate(ix):
                    if not go[j]:
                        continue
                    reset[j] = _round_done(runs[i], U_a[j], done.get((j, "a")), now, int(taken_a[j]), learning_rate,
                                           min_improvement, rounds)
                    if reset[j] and nb[j] and runs[i].active:
                        use_b[j] = True
                        reset[j] = _round_done(runs[i], U_b[j], done.get((j, "b")), now, int(taken_b[j]),
                                               learning_rate, min_improvement, rounds)
                # each path's momentum: none after a rejected round, else its kept round's (B's where used)
                def pick(a, b):
                    a, b = np.asarray(a), np.asarray(b)
                    mask = lambda v: v.reshape((-1,) + (1,) * (a.ndim - 1))  # noqa: E731
                    return np.where(mask(reset), 0.0, np.where(mask(use_b), b, a)).astype(a.dtype)

                states[m] = jax.tree.map(pick, out_a[2], out_a[2] if out_b is None else out_b[2])
    finally:
        if pool is not None:
            pool.shutdown()
    run_s = time.perf_counter() - t_start - compile_s
    out = []
    for r in runs:
        b = r.ex.rollout
        out.append(RefineResult(control_path=np.asarray(r.U), object_path=np.asarray(b.z), forces=np.asarray(b.forces),
                                haptic_distance=float(r.ex.haptic_distance),
                                haptic_distance_before=float(r.ex_in.haptic_distance), steps=r.steps,
                                rounds=r.rounds, kept=r.kept, history=np.asarray(r.history), run_s=run_s,
                                compile_s=compile_s, execution=r.ex))
    return out


def _program(task: Task):
    """The function :func:`refine_many` compiles: a round of descent steps of a batch of paths."""
    def fn(Z, U, state, n_steps, lr, free, params, hyper):
        one = lambda Z, U, state, n, lr, free, hyper: _descent_round(  # noqa: E731
            task.W3, Z, U, state, n, free, lr, params, hyper)
        if Z.shape[0] == 1:   # one path (refine): no batching transform to trace and compile
            out = one(*jax.tree.map(lambda x: x[0], (Z, U, state, n_steps, lr, free, hyper)))
            return jax.tree.map(lambda x: x[None], out)
        return jax.vmap(one)(Z, U, state, n_steps, lr, free, hyper)
    return fn


def _descent(task: Task, *args, executor=None):
    """:func:`~hapticrrt_jax._xla.compiled` of :func:`_program` for ``args``: the one key (kind,
    static parts) the loop, its early compile and :func:`compile_ahead` share."""
    return _compiled("refine", (task.W3,), _program(task), *args, executor=executor)


def _placeholders(task: Task, B: int, knots: int) -> tuple:
    """Arguments of the shapes :func:`refine_many`'s loop passes its program for ``B`` paths of
    ``knots`` knots (they select the same program); zeros: nothing of the task is evaluated."""
    N, K = task.N, task.K
    one_like = _hyper(None, (np.zeros(N),) * 3, (np.zeros(K),) * 3, 1.0, knots, K=K)
    hyper_like = {k: np.zeros((B,) + v.shape) for k, v in one_like.items()}
    return (np.zeros((B, knots, N)), np.zeros((B, knots, K)), _zero_state(_optimizer(), np.zeros((B, knots, K))),
            np.zeros(B, np.int32), np.zeros(B), np.zeros((B, knots, 1)), task.params, hyper_like)


def compile_ahead(task: Task, *, knots: int = 16, paths: int = 1, executor) -> float:
    """Start compiling what a cold :func:`refine_many` of ``paths`` plans split to ``knots`` knots
    compiles: the rollout that executes its paths (needed first), then its descent program.

    Both are traced here, in the caller's thread, and compiled by XLA in ``executor`` (a
    :class:`concurrent.futures.Executor`; with one worker, one after the other) beside whatever
    the caller does next (``hapticrrt plan --refine``: the plan). A :func:`refine` that needs
    one of them before it is done waits for it (and counts the wait in its ``compile_s``).
    Nothing of the task is evaluated (no start check). Returns the seconds spent tracing."""
    knots, paths = int(knots), int(paths)
    if knots < 2 or paths < 1:
        raise ValueError(f"knots must be >= 2 and paths >= 1; got {knots}, {paths}")
    c = _rollout_ahead(task, knots, executor)
    return c + _descent(task, *_placeholders(task, paths, knots), executor=executor)[1]


def _control_path(task: Task, path) -> np.ndarray:
    """The ``(q, K)`` control path of what :func:`refine` takes, validated."""
    u_in = (np.asarray(path, dtype=np.float64) if isinstance(path, (np.ndarray, list, tuple))
            else as_trajectory(path).control_path)
    if u_in.ndim != 2 or u_in.shape[1] != task.K or u_in.shape[0] < 2:
        raise ValueError(f"path must have shape (q, {task.K}) with q >= 2, got {u_in.shape}")
    if not np.all(np.isfinite(u_in)):
        raise ValueError("path must be finite")
    return u_in


def _start(task: Task, u_in, knots: int, run, learning_rate: float) -> _Run:
    """A path's refinement before its first round: its knots executed, its cost's weights and goal box."""
    # the input's own path split to `knots` knots where it has no more vertices (the same path);
    # else evenly in arc length, which cuts corners: where a cut corner mattered, its own vertices
    distinct = _distinct(u_in).shape[0]
    U = subdivide(u_in, knots) if distinct <= knots else resample(u_in, knots)
    ex = run(U)
    if not ex.goal_reached and distinct > knots:
        U = u_in
        ex = run(U)
    if not ex.goal_reached:
        raise ValueError("the path does not reach the goal when executed: nothing to refine")
    m = U.shape[0]
    g = task.goal
    zs = ex.rollout.z[np.all(np.isfinite(ex.rollout.z), axis=1)]
    gz, gu = _goal_box(g.z_low, g.z_high, zs), _goal_box(g.u_low, g.u_high, U)
    free = np.ones((m, 1))
    free[0] = 0.0
    if not any(np.any(np.isfinite(b)) for b in (g.z_low, g.z_high, g.u_low, g.u_high)):
        free[-1] = 0.0
    hyper = _hyper(task, gz, gu, max(ex.haptic_distance, 1e-12), m)
    return _Run(U=U, ex=ex, ex_in=ex, hyper=hyper, free=free, lr=learning_rate, history=[])


def _hyper(task: Task | None, gz, gu, scale: float, m: int, K: int = 0) -> dict:
    """A path's cost weights and bounds (host float64): ``gz``, ``gu`` its goal boxes on ``z`` and
    ``u`` (:func:`_goal_box`), ``scale`` its input's haptic distance, ``m`` its knots. ``task``
    None: placeholders of the same shapes for ``K`` controls (no start check)."""
    log_lambda, box = (0.0, (np.zeros(K),) * 2) if task is None else (
        math.log(task.haptic_threshold), (task.u_low, task.u_high))
    hyper = {"log_lambda": log_lambda, "mu": 0.01 * scale / m, "rho": scale,
             "gz_low": gz[0], "gz_high": gz[1], "gz_scale": gz[2], "gu_low": gu[0], "gu_high": gu[1],
             "gu_scale": gu[2], "u_low": box[0], "u_high": box[1]}
    return {k: np.asarray(v, dtype=np.float64) for k, v in hyper.items()}


def _zero_state(tx, U):
    """The optimiser's momentum state for knots ``U`` as host zeros (``tx.init`` by shape: an
    eager init would compile kernels in run time)."""
    return jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), jax.eval_shape(tx.init, U))


def _usable_cores() -> int:
    """CPU cores this process may run on (its affinity where the platform tells it)."""
    if hasattr(os, "sched_getaffinity"):   # Linux; not on macOS or Windows
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _worth(U_r, steps) -> bool:
    """Whether a round's knots are executed: it took a step and its knots are finite."""
    return steps > 0 and bool(np.all(np.isfinite(U_r)))


def _round_done(r: _Run, U_r, ex, now, steps: int, learning_rate: float, min_improvement: float,
                rounds: int) -> bool:
    """A path's round ``U_r`` with its execution ``ex`` (None where :func:`_worth` says it is not
    executed): kept if it reaches the goal shorter, else the step halves. Returns whether the
    next round starts without momentum (this one was rejected)."""
    r.steps, r.rounds = r.steps + steps, r.rounds + 1
    if r.rounds >= rounds:
        r.active = False
    if ex is not None and ex.goal_reached and ex.haptic_distance < r.ex.haptic_distance:
        gain = 1.0 - ex.haptic_distance / r.ex.haptic_distance
        r.ex, r.U = ex, ex.rollout.u
        r.kept += 1
        r.history.append((now(), ex.haptic_distance))
        if gain < min_improvement:
            r.active = False
        return False
    # lost the branch, missed the goal or got longer: back to the best, smaller steps
    r.history.append((now(), r.ex.haptic_distance))
    r.lr = 0.5 * r.lr
    if r.lr < learning_rate / 16:
        r.active = False
    return True


__all__ = ["RefineResult", "even_spacing", "refine", "refine_many", "resample", "subdivide"]
