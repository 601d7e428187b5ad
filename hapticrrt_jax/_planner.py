"""HapticRRT: sample, nearest node, batched extension, insertion (paper Alg. 1-3).

One iteration samples ``B`` control targets, picks for each the nearest
non-dead-end node by the cost ``W~^beta * |u - u_rand|_Sigma``, extends all ``B``
with ``vmap`` of :func:`._extend.extend`, and appends every extension that moved
to the tree with its dead-end flag, parent and edge haptic distance. The whole
loop (``lax.while_loop``) is one compiled program; every numerical setting is a
traced argument, so changing epsilon, lambda, the goal or the task's ``params``
never recompiles. Only the capacity (the rung of :func:`tree_capacity` that
holds ``max_nodes``, not ``max_nodes`` itself), ``B``, the solver and the
potential do.

``W~`` is the potential shifted to be positive:
``W~ = 1 + (W - min_tree W) / energy_scale`` (the paper's ``W^beta`` is
undefined for the negative ``W`` of gravity).
"""

from __future__ import annotations

import concurrent.futures
import math
import time
import warnings
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _linalg as _la
from . import _task
from . import _xla
from ._extend import ExtendConfig, ExtendParams, extend
from ._nearest import nearest, nearest_goal, rows
from ._status import Status
from ._settings import Resolved, Settings, budget, resolve
from ._task import Task
from ._tree import Tree, appender


class PlanParams(NamedTuple):
    """Traced arguments of the compiled planner."""

    ext: ExtendParams
    beta: jax.Array
    whiten: jax.Array         # (K, K) lower Cholesky factor of Sigma^-1 (the nearest-node metric)
    energy_scale: jax.Array
    goal_bias: jax.Array
    z_weight: jax.Array
    goal_connect: jax.Array
    force_limit: jax.Array
    goal_u: jax.Array
    goal_z_low: jax.Array
    goal_z_high: jax.Array
    goal_u_low: jax.Array
    goal_u_high: jax.Array
    stop_at_goal: jax.Array
    max_iterations: jax.Array
    max_nodes: jax.Array
    domain_radius2: jax.Array
    goal_steer: jax.Array
    connect: jax.Array


def _plan_params(task: Task, s: Resolved, stop_at_goal: bool, max_nodes: int | None = None,
                 force_scale: float | None = None) -> PlanParams:
    """The traced arguments, as host (numpy) values: the caller puts them on the device in one call
    (a jnp.asarray per field was one dispatched conversion each: ~5 ms of a 6 ms pendulum plan).
    ``force_scale``: default the task's (from its start check)."""
    f = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    g = task.goal
    inf = np.full(task.N, np.inf), np.full(task.K, np.inf)
    has_u = g is not None and bool(np.all(np.isfinite(g.u_target)))
    return PlanParams(
        ext=ExtendParams(epsilon=f(s.epsilon), eta=f(s.eta), log_lambda=f(math.log(s.lam)),
                         max_length=f(s.max_length), u_low=f(task.u_low), u_high=f(task.u_high),
                         rtol=f(s.rtol), atol=f(s.atol),
                         res_tol=f(_task.MANIFOLD_TOL * (task.force_scale if force_scale is None else force_scale)),
                         stall_rejections=f(s.stall_rejections), phi_atol=f(s.phi_tol * s.epsilon)),
        beta=f(s.beta), whiten=f(np.linalg.cholesky(np.linalg.inv(np.asarray(s.sigma)))),
        energy_scale=f(s.energy_scale), goal_bias=f(s.goal_bias if has_u else 0.0), z_weight=f(s.z_weight),
        goal_connect=f(s.goal_connect), force_limit=f(s.force_limit),
        goal_u=f(g.u_target if has_u else np.zeros(task.K)),
        goal_z_low=f(g.z_low if g is not None else -inf[0]), goal_z_high=f(g.z_high if g is not None else inf[0]),
        goal_u_low=f(g.u_low if g is not None else -inf[1]), goal_u_high=f(g.u_high if g is not None else inf[1]),
        stop_at_goal=np.asarray(bool(stop_at_goal and g is not None)),
        max_iterations=np.asarray(s.max_iterations, np.int32),
        max_nodes=np.asarray(np.iinfo(np.int32).max if max_nodes is None else max_nodes, np.int32),
        domain_radius2=f(s.domain_radius ** 2),
        goal_steer=f(s.goal_steer), connect=np.asarray(s.connect, np.int32),
    )


#: The smallest tree capacity the planner compiles for.
MIN_CAPACITY = 1024


def tree_capacity(max_nodes: int) -> int:
    """Capacity of the compiled tree arrays for a budget of ``max_nodes`` nodes.

    The capacity is static (one program each), the budget is not: it is the
    traced limit the loop stops at and the tree's insertions are cut at, so a
    tree of ``max_nodes`` nodes is the same in any capacity. Budgets share one
    program per rung of the ladder ``1024, 1536, 2048, 3072, 4096, 6144, ...``
    (``2^k`` and ``3 * 2^(k-1)``, fewer than 1.5 times the rows asked for): a
    planner compile costs 10-35 s on a 2-core CPU, and budgets of 10, 400
    and 1000 nodes all use the 1024-row program. The cost of a larger
    capacity is memory and a few elementwise passes over the rows per
    iteration; the nearest-node search runs over the filled rows only.
    """
    n = max(int(max_nodes), MIN_CAPACITY)
    k = (n - 1).bit_length()                      # 2^(k-1) < n <= 2^k
    mid = 3 << (k - 2)                            # 1.5 * 2^(k-1)
    return mid if n <= mid else 1 << k


# ----------------------------------------------------------------------------
# The compiled loop
# ----------------------------------------------------------------------------


class LoopState(NamedTuple):
    tree: Tree
    key: jax.Array
    iterations: jax.Array
    extensions: jax.Array
    W_min: jax.Array
    z_lo: jax.Array   # bounding box of the nodes' branch coordinates (for z_weight)
    z_hi: jax.Array
    radius2: jax.Array  # (C,) squared dynamic-domain radius of each node (inf: unbounded)
    # goal steering only (None in a program without it):
    J: Any = None        # (C, N, K) each node's sensitivity dz*/du
    # (C,) squared goal distance of each node a steer may start from (inf: a dead end, a node
    # that started a steer already, or no node): kept row by row, so that choosing the steered
    # nodes costs no pass over every row's coordinates
    steer_d2: Any = None


def _in_goal(pp: PlanParams, predicate, z, u):
    inside = (jnp.all(z >= pp.goal_z_low) & jnp.all(z <= pp.goal_z_high)
              & jnp.all(u >= pp.goal_u_low) & jnp.all(u <= pp.goal_u_high))
    if predicate is not None:
        inside = inside & jnp.asarray(predicate(z, u), dtype=bool)
    return inside


class Draws(NamedTuple):
    """One iteration's random numbers (:func:`draws`), per lane: uniforms in ``[0, 1)`` and
    standard normals."""

    u: jax.Array        # (B, K) the control target's coordinates
    z: jax.Array        # (B, nz) the state target's coordinates
    bias: jax.Array     # (B,) goal bias
    greedy: jax.Array   # (B,) greedy lane
    steer: jax.Array    # (B,) steered lane
    jitter: jax.Array   # (B, K) normal: the goal target's jitter
    d: jax.Array        # (B, K) normal: a random direction where the target is the node


def draws(key, batch: int, K: int, nz: int) -> Draws:
    """All of one iteration's randomness from ``key``: one call of ``uniform``, the normals
    from the tail of the same draw by the inverse error function (as ``jax.random.normal``
    draws them), whatever the program uses (the streams do not depend on which features
    are compiled). Why one call: every ``jax.random`` call site is its own threefry
    program, and a dozen of them took ~1.3 s of the planner's compile."""
    n_n = 2 * batch * K
    uni = jax.random.uniform(key, (batch * (K + nz + 3) + n_n,), dtype=jnp.float64)
    u, z, bias, greedy, steer, tail = jnp.split(uni, np.cumsum([batch * K, batch * nz, batch, batch, batch]))
    # (-1, 1): the lowest uniform, 0, would give erfinv(-1) = -inf
    normal = np.sqrt(2.0) * jax.lax.erf_inv(jnp.maximum(2.0 * tail - 1.0, np.nextafter(-1.0, 0.0)))
    jitter, d = jnp.split(normal, 2)
    return Draws(u=u.reshape(batch, K), z=z.reshape(batch, nz), bias=bias, greedy=greedy, steer=steer,
                 jitter=jitter.reshape(batch, K), d=d.reshape(batch, K))


#: Relative Levenberg damping of the steering's least squares: singular values of the scaled
#: Jacobian below ~1e-2 of its largest contribute nothing (a coordinate the controls barely move).
STEER_DAMPING = 1e-4

#: A steered extension's control travel is at most this multiple of the first-order distance
#: to the goal's target: a little past it, so that a one-sided bound is crossed, not met.
STEER_OVERSHOOT = 1.1


def goal_sq_distance(z, u, z_low, z_high, u_low, u_high):
    """Squared :meth:`~hapticrrt_jax.Goal.distance` (half-width units; the predicate ignored)."""
    return _task.box_sq_distance(z, z_low, z_high) + _task.box_sq_distance(u, u_low, u_high)


def steer_step(J, z, u, z_low, z_high, u_low, u_high, width):
    """The control step that moves a node into the goal box to first order (least norm, damped).

    With ``x = (z, u)`` and the goal box ``[lo, hi]`` over it, every coordinate
    outside its box asks for the change ``e_i`` to its target: the box's centre
    where both bounds are finite, else its one finite bound. To first order
    ``dz = J du`` and ``du = du``, so the step solves

        min |diag(s) (A du - e)|^2 + mu |du / width|^2,   A = [J; I],

    over the coordinates outside their box only (those inside, or unbounded,
    are left free), each scaled by ``s_i`` = 1 / its half-width (1 for a
    one-sided bound: :func:`goal_sq_distance`'s units), the controls measured
    in units of the control box's ``width``. ``mu`` is :data:`STEER_DAMPING`
    times the trace of the scaled normal matrix: a goal coordinate that the
    controls cannot move at first order (a contact not yet made: its row of
    ``J`` is zero) contributes nothing, and where no coordinate outside the
    box can be moved the step is zero.

    Arguments: ``J (N, K)`` the node's ``dz*/du``; ``z (N,)``, ``u (K,)`` the node;
    goal bounds ``(N,)`` / ``(K,)`` (``+-inf``: unbounded); ``width (K,)``.
    Returns ``du (K,)`` in units of ``u`` (zeros where nothing can be steered).
    """
    K = u.shape[0]
    x = jnp.concatenate([z, u])
    lo = jnp.concatenate([z_low, u_low])
    hi = jnp.concatenate([z_high, u_high])
    f_lo, f_hi = jnp.isfinite(lo), jnp.isfinite(hi)
    lo0, hi0 = jnp.where(f_lo, lo, 0.0), jnp.where(f_hi, hi, 0.0)
    both = f_lo & f_hi
    target = jnp.where(both, 0.5 * (lo0 + hi0), jnp.where(f_lo, lo0, hi0))
    outside = (f_lo & (x < lo0)) | (f_hi & (x > hi0))
    half = jnp.where(both & (hi0 > lo0), 0.5 * (hi0 - lo0), 1.0)
    w_row = jnp.where(outside, 1.0 / half, 0.0)
    A = jnp.concatenate([J, jnp.eye(K, dtype=J.dtype)], axis=0) * width[None, :] * w_row[:, None]
    b = jnp.where(outside, target - x, 0.0) * w_row
    AtA = A.T @ A
    mu = STEER_DAMPING * jnp.trace(AtA) + jnp.finfo(J.dtype).tiny
    # the project's unrolled Cholesky (a LAPACK call per lane costs more than the whole step)
    L, _ = _la.cholesky(AtA + mu * jnp.eye(K, dtype=J.dtype))
    v = _la.cho_solve(L, A.T @ b)
    du = v * width
    return jnp.where(jnp.all(jnp.isfinite(du)), du, 0.0)


def _init_state(predicate, capacity, z0, u0, W0, logdet, pp: PlanParams, key, has_goal, bz, J0=None):
    """The tree holding the root ``(z0, u0)``; ``W0``, ``logdet``: ``W`` and ``log det Wzz`` there (the
    task's start check has them: no derivative of ``W`` in this program); ``J0``: ``dz*/du`` there,
    for a program with goal steering (else None)."""
    N, K = z0.shape[0], u0.shape[0]
    tree = Tree.empty(capacity, N, K)
    goal0 = _in_goal(pp, predicate, z0, u0) if has_goal else jnp.asarray(False)
    tree = tree.insert(
        jnp.ones((1,), bool), z=z0[None], u=u0[None], W=W0[None], logdet=logdet[None],
        parent=jnp.full((1,), -1, jnp.int32), dead_end=jnp.zeros((1,), bool),
        phi=jnp.zeros((1,)), cost=jnp.zeros((1,)), length=jnp.zeros((1,)),
        status=jnp.full((1,), -1, jnp.int32), goal=goal0[None])
    return LoopState(tree=tree, key=key, iterations=jnp.asarray(0, jnp.int32),
                     extensions=jnp.asarray(0, jnp.int32), W_min=W0, z_lo=z0[bz], z_hi=z0[bz],
                     radius2=jnp.full((capacity,), jnp.inf, jnp.float64),
                     J=None if J0 is None else jnp.zeros((capacity,) + J0.shape, jnp.float64).at[0].set(J0),
                     steer_d2=None if J0 is None else jnp.full((capacity,), jnp.inf).at[0].set(
                         goal_sq_distance(z0, u0, pp.goal_z_low, pp.goal_z_high, pp.goal_u_low, pp.goal_u_high)))


def over_lanes(fn, lanes: str):
    """``fn`` over a leading batch axis: one vectorised call (``vmap``) or one lane after another (``map``)."""
    if lanes == "vmap":
        return jax.vmap(fn)
    return lambda *xs: jax.lax.map(lambda a: fn(*a), xs)


def _lanes_active(fn, lanes: str):
    """``fn`` over a leading batch axis where only some lanes are wanted: ``(active (B,), *xs)``.

    ``"map"``: the active lanes one after another (a loop with a traced trip
    count: an idle lane costs nothing), each exactly as alone; an idle lane's
    result is zeros. ``"vmap"``: every lane is computed (the caller masks the
    idle ones).
    """
    if lanes == "vmap":
        every = over_lanes(fn, lanes)
        return lambda active, *xs: every(*xs)

    fn_j = jax.jit(fn)  # traced once: eval_shape's trace is reused by the loop body

    def run(active, *xs):
        order = jnp.argsort(~active, stable=True)  # the active lanes first
        shapes = jax.eval_shape(fn_j, *(x[0] for x in xs))
        out0 = jax.tree.map(lambda x: jnp.zeros(active.shape + x.shape, x.dtype), shapes)

        def one(i, out):
            lane = order[i]
            return jax.tree.map(lambda o, v: o.at[lane].set(v), out, fn_j(*(x[lane] for x in xs)))
        return jax.lax.fori_loop(0, jnp.sum(active), one, out0)
    return run


# A lane's part in a round of a steered iteration.
_IDLE, _STEER, _RANDOM = 0, 1, 2


def _grow(W3, predicate, batch, cfg: ExtendConfig, has_goal, bz, state: LoopState, target_n, params,
          pp: PlanParams, lanes: str = "vmap", dynamic_domain: bool = False, greedy_lanes: bool = True,
          steering: bool = False) -> LoopState:
    capacity = state.tree.capacity
    K = state.tree.u.shape[1]
    idx = jnp.arange(capacity)

    goal_box = (pp.goal_z_low, pp.goal_z_high, pp.goal_u_low, pp.goal_u_high)
    if steering:
        # each lane its own travel limit (a steered one stops near the goal); idle lanes get 0
        def ext_one(z, u, d, L):
            return extend(W3, params, z, u, d, pp.ext._replace(max_length=L), cfg)

        # one lane after another whatever ``lanes`` says: a round of one steered lane then costs one
        # lane, not the batch's vectorised solve (pendulum to the goal: 2.2 ms against 7.3 ms)
        ext = _lanes_active(ext_one, "map")
    else:
        def ext_one(z, u, d):
            return extend(W3, params, z, u, d, pp.ext, cfg)

        if dynamic_domain:
            ext = _lanes_active(ext_one, lanes)
        else:  # every lane active: the plain program
            ext_all = over_lanes(ext_one, lanes)
            ext = lambda active, *xs: ext_all(*xs)  # noqa: E731

    def expandable(tree):
        return (idx < tree.n) & ~tree.dead_end

    def cond(st: LoopState):
        t = st.tree
        found = jnp.any(t.goal & (idx < t.n))
        return ((t.n < jnp.minimum(target_n, pp.max_nodes)) & (st.iterations < pp.max_iterations)
                & jnp.any(expandable(t)) & ~(pp.stop_at_goal & found))

    def body(st: LoopState):
        t = st.tree
        key, k_it = jax.random.split(st.key)
        dr = draws(k_it, batch, K, bz.shape[0])
        lo, hi = pp.ext.u_low, pp.ext.u_high
        u_rand = lo + (hi - lo) * dr.u
        biased = dr.bias < pp.goal_bias
        jitter = 0.01 * (hi - lo) * dr.jitter
        u_rand = jnp.where(biased[:, None], jnp.clip(pp.goal_u + jitter, lo, hi), u_rand)

        # Nearest expandable node by W~^beta * |u - u_rand|_Sigma, every per-node quantity
        # computed on the blocks of rows the search visits (functions of (start, size)).
        def weight(start, size):
            W_rel = 1.0 + jnp.maximum(rows(t.W)(start, size) - st.W_min, 0.0) / pp.energy_scale
            return jnp.where(pp.beta == 0, 1.0, W_rel ** pp.beta)

        def expandable_rows(start, size):
            return (start + jnp.arange(size) < t.n) & ~rows(t.dead_end)(start, size)
        # State targets in the tree's bounding box (goal-biased lanes: within the
        # goal's finite z bounds), coordinates scaled by the box widths.
        width = st.z_hi - st.z_lo
        scale = jnp.sqrt(pp.z_weight) / jnp.where(width > 0, width, 1.0)
        z_rand = st.z_lo + (st.z_hi - st.z_lo) * dr.z
        g_lo, g_hi = pp.goal_z_low[bz], pp.goal_z_high[bz]
        z_rand = jnp.where(biased[:, None], jnp.clip(z_rand, g_lo, g_hi), z_rand)  # unbounded: +-inf
        x_rand = (z_rand - st.z_lo) * scale
        extra = (lambda start, size: (rows(t.z)(start, size)[:, bz] - st.z_lo) * scale, x_rand)
        near = nearest(t, u_rand, pp.whiten, weight, expandable_rows, extra)
        near = jnp.minimum(near, capacity - 1)  # cond guarantees a candidate exists
        active = jnp.ones((batch,), bool)
        if dynamic_domain:
            # Dynamic domain (Yershova et al. 2005): a sample farther from its nearest node than
            # that node's domain radius is rejected, and its lane idles this iteration. The
            # distance is the search's, without the energy weight.
            du = (t.u[near] - u_rand) @ pp.whiten
            dx = (t.z[near][:, bz] - st.z_lo) * scale - x_rand
            active = jnp.sum(du * du, axis=1) + jnp.sum(dx * dx, axis=1) <= st.radius2[near]
        if has_goal and greedy_lanes:
            # Greedy lanes: from the expandable node nearest the goal, towards the goal's controls.
            greedy = dr.greedy < pp.goal_connect
            # scans of the filled rows, only in iterations with a greedy lane (none at goal_connect = 0)
            g_near = nearest_goal(pp, t.z, t.u, expandable_rows, t.n, jnp.any(greedy))
            u_g = t.u[g_near]
            lo_g, hi_g = pp.goal_u_low, pp.goal_u_high
            both = jnp.isfinite(lo_g) & jnp.isfinite(hi_g)
            u_goal = jnp.where(both, 0.5 * (jnp.where(both, lo_g, 0.0) + jnp.where(both, hi_g, 0.0)),
                               jnp.clip(u_g, lo_g, hi_g))
            u_goal = jnp.clip(u_goal[None] + jitter, lo, hi)
            near = jnp.where(greedy, g_near, near)
            u_rand = jnp.where(greedy[:, None], u_goal, u_rand)
            active = active | greedy

        z_near, u_near = t.z[near], t.u[near]
        step = u_rand - u_near
        norm = jnp.linalg.norm(step, axis=1, keepdims=True)
        rnd = dr.d / jnp.linalg.norm(dr.d, axis=1, keepdims=True)
        d = jnp.where(norm > 0, step / jnp.where(norm > 0, norm, 1.0), rnd)
        st = st._replace(key=key, iterations=st.iterations + 1)
        if steering:
            return steer_rounds(st, near, d, active, dr.steer)

        r = ext(active, z_near, u_near, d)
        st, *_ = settle(st, near, r, active, active)
        return st

    def settle(st: LoopState, near, r, active, domain):
        """Insert the lanes' extensions from the nodes ``near``; ``domain``: the lanes whose failures bound
        their start node's dynamic domain. Returns the state, each lane's new row (or the capacity where
        none) and whether it is in the goal."""
        t = st.tree
        # Force limit: a node where the robot would push harder than allowed is a dead end.
        over = jnp.any(jnp.abs(r.force) > pp.force_limit, axis=1) & ~r.dead_end
        r = r._replace(dead_end=r.dead_end | over,
                       status=jnp.where(over, jnp.int32(Status.FORCE_LIMIT), r.status))
        # per lane: one lane ending non-finite must not discard the whole batch
        moved = (r.length > 0) & jnp.all(jnp.isfinite(r.z), axis=1) & jnp.isfinite(r.W) & jnp.isfinite(r.phi)
        moved = moved & active
        if has_goal:
            in_goal = jax.vmap(lambda z, u: _in_goal(pp, predicate, z, u))(r.z, r.u) & ~r.dead_end
        else:
            in_goal = jnp.zeros((batch,), bool)
        tree = t.insert(moved, z=r.z, u=r.u, W=r.W, logdet=r.logdet, parent=near.astype(jnp.int32),
                        dead_end=r.dead_end, phi=r.phi, cost=t.cost[near] + r.phi,
                        length=r.length, status=r.status, goal=in_goal, limit=pp.max_nodes)
        radius2 = st.radius2
        if dynamic_domain:
            # an extension that ended in a dead end or did not move bounds its start node's domain
            failed = domain & (r.dead_end | ~moved)
            radius2 = radius2.at[near].min(jnp.where(failed, pp.domain_radius2, jnp.inf))
        W_min = jnp.minimum(st.W_min, jnp.min(jnp.where(moved, r.W, jnp.inf)))
        zb = r.z[:, bz]
        z_lo = jnp.minimum(st.z_lo, jnp.min(jnp.where(moved[:, None], zb, jnp.inf), axis=0))
        z_hi = jnp.maximum(st.z_hi, jnp.max(jnp.where(moved[:, None], zb, -jnp.inf), axis=0))
        st = st._replace(tree=tree, extensions=st.extensions + jnp.sum(active).astype(jnp.int32),
                         W_min=W_min, z_lo=z_lo, z_hi=z_hi, radius2=radius2)
        # the rows insert() gave the moved lanes (the capacity for the others and those dropped),
        # and a writer of the same rows for the steering arrays (their goal distances: round_'s)
        put, row = appender(t.n, moved, jnp.minimum(pp.max_nodes, capacity), capacity)
        if steering:
            d2 = jax.vmap(lambda z, u: goal_sq_distance(z, u, *goal_box))(r.z, r.u)
            st = st._replace(J=put(st.J, r.J))
            return st, row, in_goal, r.dead_end, d2, put
        return st, row, in_goal, r.dead_end, None, None

    def steer_rounds(st: LoopState, near, d, active, u_steer):
        """One iteration with goal steering: rounds of extensions, the steered lanes first.

        A lane is steered with probability ``goal_steer``; the steered lanes start at the
        expandable nodes nearest the goal (:func:`goal_sq_distance`) that never started a
        steered extension, one node each (a steer from a node is deterministic), and head
        along :func:`steer_step`, for at most ``STEER_OVERSHOOT`` times its length. A steer
        that got nearer the goal without a dead end continues from its new node in the next
        round, up to ``connect`` extensions; one that did not (or found no direction: zero
        ``steer_step``) falls back to its lane's random target. The random lanes run in one
        round after the last steered one, so that where steering reaches the goal they cost
        nothing.
        """
        g = goal_box
        width = pp.ext.u_high - pp.ext.u_low
        lane = u_steer < pp.goal_steer

        def pick(j, c):
            # the j-th steered lane takes the nearest node left (ties: the lowest index)
            steer_d2, cur, d_cur, ok = c
            i = jnp.argmin(steer_d2).astype(jnp.int32)
            good = jnp.isfinite(steer_d2[i])
            ln = order[j]
            return (jnp.where(good, steer_d2.at[i].set(jnp.inf), steer_d2),
                    cur.at[ln].set(jnp.where(good, i, cur[ln])), d_cur.at[ln].set(steer_d2[i]),
                    ok.at[ln].set(good))

        order = jnp.argsort(~lane, stable=True)  # the steered lanes first
        steer_d2, cur, d_cur, ok = jax.lax.fori_loop(
            0, jnp.sum(lane), pick,
            (st.steer_d2, near.astype(jnp.int32), jnp.full((batch,), jnp.inf), jnp.zeros((batch,), bool)))
        fallback = jnp.where(active, _RANDOM, _IDLE)
        mode = jnp.where(ok, _STEER, fallback).astype(jnp.int32)
        st = st._replace(steer_d2=steer_d2)

        def round_(carry):
            st, mode, cur, d_cur, count = carry
            t = st.tree
            z_c, u_c = t.z[cur], t.u[cur]
            du = jax.vmap(lambda J, z, u: steer_step(J, z, u, *g, width))(st.J[cur], z_c, u_c)
            nd = jnp.linalg.norm(du, axis=1)
            mode = jnp.where((mode == _STEER) & ~(nd > 0), fallback, mode)
            is_s = mode == _STEER
            run = jnp.where(jnp.any(is_s), is_s, mode == _RANDOM)  # the steered lanes first
            start = jnp.where(is_s, cur, near)
            dd = jnp.where(is_s[:, None], du / jnp.where(nd > 0, nd, 1.0)[:, None], d)
            L = jnp.where(is_s, jnp.minimum(pp.ext.max_length, STEER_OVERSHOOT * nd), pp.ext.max_length)
            r = ext(run, t.z[start], t.u[start], dd, jnp.where(run, L, 0.0))
            st, row, in_goal, dead, d_new, put = settle(st, start, r, run, run & ~is_s)
            inserted = row < capacity
            # (the lanes' own flags: a read of the tree just written would copy it every round)
            progress = is_s & inserted & ~dead & (d_new < d_cur)
            cont = progress & (count + 1 < pp.connect)
            # a new node's goal distance, for the steers to come; inf at a dead end and at a node a
            # chain goes on from (it has started its steer)
            st = st._replace(steer_d2=put(st.steer_d2, jnp.where(dead | cont, jnp.inf, d_new)))
            mode = jnp.where(is_s, jnp.where(cont, _STEER, jnp.where(progress, _IDLE, fallback)),
                             jnp.where(run, _IDLE, mode))
            # an iteration is whole whatever the loop's target_n (the tree is the same grown in
            # chunks): it stops at the budget, or at the goal
            stop = (st.tree.n >= pp.max_nodes) | (pp.stop_at_goal & jnp.any(in_goal))
            mode = jnp.where(stop, _IDLE, mode).astype(jnp.int32)
            return (st, mode, jnp.where(cont, row, cur).astype(jnp.int32), jnp.where(cont, d_new, d_cur),
                    count + is_s)

        st, *_ = jax.lax.while_loop(lambda c: jnp.any(c[1] != _IDLE), round_,
                                    (st, mode, cur, d_cur, jnp.zeros((batch,), jnp.int32)))
        return st

    return jax.lax.while_loop(cond, body, state)


TRACE_COUNT = {"init": 0, "grow": 0}


def as_key(key):
    if isinstance(key, (int, np.integer)):
        return jax.random.key(int(key))
    if not isinstance(key, jax.Array):
        if isinstance(key, (str, bytes)) or np.asarray(key).dtype.kind not in "ui":
            raise ValueError("key must be jax.random.key(seed), a legacy PRNGKey, or an int seed")
        key = jnp.asarray(key)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        if key.shape != ():
            raise ValueError(f"key must be a single PRNG key, got shape {key.shape}")
        return key
    if key.shape == (2,) and key.dtype == jnp.uint32:
        return jax.random.wrap_key_data(key)
    raise ValueError("key must be jax.random.key(seed), a legacy PRNGKey, or an int seed")


#: Seconds between the calls of :func:`plan`'s ``progress`` (when ``progress_chunks`` is None): each
#: chunk is one call of the compiled loop, so that a progress bar costs ~one call per this period.
PROGRESS_PERIOD = 0.1

_any_goal = jax.jit(jnp.any)

class Program(NamedTuple):
    """One planning run's compiled-program recipe, before its key: resolved settings, traced
    arguments and the static parts that select a program (:func:`program`)."""

    settings: Resolved
    pp: PlanParams       # host values
    max_nodes: int
    has_goal: bool
    static: tuple        # everything that selects a compiled program (part of its cache key)
    start: tuple         # (z0, u0, W0, logdet0, J0): the root, from the task's start check (host values)
    init_fn: Callable    # (z0, u0, W0, logdet0, J0, pp, key) -> LoopState
    grow_fn: Callable    # (state, target_n, params, pp) -> LoopState


def program(task: Task, max_nodes, stop_at_goal: bool, settings: Settings | None, overrides: dict,
            *, start: bool = True) -> Program:
    """Validate the budget and settings of a run of :func:`plan` on ``task`` and build its program recipe.

    ``settings``: the run's :class:`Settings` (None: ``task.settings``); ``overrides``: keyword
    changes of single fields (None values: not given). ``start=False``: the recipe without the
    task's start check (:func:`~hapticrrt_jax._settings.resolve`'s ``start``): the same
    programs and argument shapes, stand-in values (zeros, ones) for everything the check
    derives; for compiling while the check runs."""
    if not isinstance(task, Task):
        raise TypeError("plan() needs a hapticrrt_jax.Task")
    if settings is not None and not isinstance(settings, Settings):
        raise TypeError(f"settings must be a hapticrrt_jax.Settings, got {type(settings).__name__}")
    user = (task.settings if settings is None else settings).replace(**overrides)
    max_nodes = budget(task, max_nodes, user)
    s = resolve(user, task, max_nodes, stop_at_goal=stop_at_goal, start=start)
    if start and math.log(s.lam) >= task.logdet_start:
        raise ValueError(f"the start lies on the haptic obstacle for lam={s.lam:g} "
                         "(det Wzz(start) <= lam)")
    pp = _plan_params(task, s, stop_at_goal, max_nodes, force_scale=None if start else 1.0)
    # goal steering is compiled only where goal_steer > 0 (its value and connect are traced);
    # its extensions also return each new node's dz*/du
    steering = s.goal_steer > 0
    cfg = ExtendConfig(max_steps=s.max_steps, polish_iters=s.polish_iters, solver=s.solver, sensitivity=steering)
    predicate = task.goal.predicate if task.goal is not None else None
    has_goal = task.goal is not None
    capacity = tree_capacity(max_nodes)
    bz = np.asarray(s.z_dims, dtype=np.int32)
    dynamic = math.isfinite(s.domain_radius)
    # greedy lanes are compiled only where goal_connect > 0 (at 0 there are none: the same tree,
    # a smaller program); its value is traced, so only a change from or to 0 recompiles
    greedy_lanes = s.goal_connect > 0

    def init_fn(z0, u0, W0, logdet0, J0, pp, key):
        TRACE_COUNT["init"] += 1
        return _init_state(predicate, capacity, z0, u0, W0, logdet0, pp, key, has_goal, bz, J0)

    def grow_fn(state, target_n, params, pp):
        TRACE_COUNT["grow"] += 1
        return _grow(task.W3, predicate, s.batch, cfg, has_goal, bz, state, target_n, params, pp, s.lanes,
                     dynamic, greedy_lanes, steering)

    static = (task.W3, predicate, capacity, cfg, has_goal, s.static)
    f = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    if start:
        root = (f(task.z0), f(task.u0), f(task.W_start), f(task.logdet_start), f(task.J_start) if steering else None)
    else:
        N, K = task.N, task.K
        root = (np.zeros(N), f(task.u0), f(0.0), f(0.0), np.zeros((N, K)) if steering else None)
    return Program(s, pp, max_nodes, has_goal, static, root, init_fn, grow_fn)


def _compile(task: Task, prog: Program, key, on_lowered=None):
    """``(init, grow, seconds, host_args)``: :func:`plan`'s two compiled programs for ``prog``,
    called as ``init(args, key)`` and ``grow(state, target_n, params, args)`` with ``args`` the
    root and :class:`PlanParams` packed (:func:`hapticrrt_jax._xla.pack`; here as host values,
    for one ``device_put``); ``seconds``: the wall time spent compiling them now (0 where both
    were compiled before in this process). ``on_lowered``: :func:`hapticrrt_jax._xla.compiled`'s,
    for the growth program."""
    layout, host = _xla.pack((prog.start, prog.pp))
    static = prog.static + (layout,)

    # (named as the programs they wrap: the name is the persistent cache's file name)
    def init_fn(args, key):
        start, pp = _xla.unpack(layout, args)
        return prog.init_fn(*start, pp, key)

    def grow_fn(state, target_n, params, args):
        return prog.grow_fn(state, target_n, params, _xla.unpack(layout, args)[1])

    t = time.perf_counter()
    target = np.asarray(prog.max_nodes, np.int32)
    # The small init program is lowered here and compiled by XLA in a worker thread (GIL
    # released) while this thread traces the growth program: ~0.1-0.2 s off every cold start.
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="hapticrrt-init") as pool:
        init_wait, c1 = _xla.compiled("init", static, init_fn, host, key, executor=pool)
        # the loop state is donated: its tree's buffers are grown in place, not copied in per call
        grow_c, c2 = _xla.compiled(
            "grow", static, grow_fn, None, target, task.params, host, donate_argnums=(0,), on_lowered=on_lowered,
            abstract_args=lambda: (jax.eval_shape(init_fn, host, key), target, task.params, host))
        init_c = init_wait()
    return init_c, grow_c, (time.perf_counter() - t if c1 or c2 else 0.0), host


def plan(task: Task, *, key, settings: Settings | None = None, max_nodes: int | None = None,
         stop_at_goal: bool = True, progress: Callable[[int, int], Any] | None = None,
         progress_chunks: int | None = None, **overrides):
    """Grow a HapticRRT tree on ``task``'s equilibrium manifold.

    **Arguments:**

    - ``task``: the :class:`Task`.
    - ``key``: a jax PRNG key or an int seed. All randomness comes from it: the
      same key gives the same tree.
    - ``settings``: a :class:`Settings` (default ``task.settings``, the task's
      own; a given one replaces it whole: ``task.settings.replace(...)`` keeps
      the task's and changes some).
    - ``max_nodes``: the node budget, root included (default
      ``settings.max_nodes``, else 1000). Growth stops there, or at the first
      goal node when ``stop_at_goal`` and the task has a goal.
    - ``stop_at_goal``: stop at the first goal node (default True); False grows
      the whole budget (and makes the default ``goal_steer`` 0).
    - ``progress``: ``callable(n_nodes, max_nodes)`` or None, called before
      growth and between chunks of it (each chunk one call of the compiled
      loop; the tree is identical to one grown in a single call).
    - ``progress_chunks``: None (default): chunks sized from the growth rate
      seen so far, about :data:`PROGRESS_PERIOD` (0.1 s) each. An int: that many
      chunks of equal node targets (an anytime curve's resolution).
    - ``**overrides``: single fields of :class:`Settings` (``epsilon=0.5``,
      ``batch=8``, ...) over ``settings``; None means "not given". An unknown
      name is a ``ValueError``.

    **Returns:** a :class:`PlanResult`; its ``config["settings"]`` holds every
    resolved setting (:class:`~hapticrrt_jax._settings.Resolved`).

    On a task whose start check has not run (:attr:`Task.checked`), the check runs in a worker
    thread while XLA compiles the planner (~1 s less to wait on a contact task); call
    ``task.check()`` first where it must run in the caller's thread (thread-local JAX settings).
    """
    from ._result import PlanResult  # result sits above the planner

    key = as_key(key)
    compile_s = None   # seconds, where compiled beside the start check
    if isinstance(task, Task) and not task.checked:
        # The start check (a compiled derivative kernel and Newton steps, ~1 s on a contact task)
        # runs in a worker thread while XLA compiles the planner's growth program (GIL released),
        # whose programs and argument shapes do not depend on what the check derives; it starts
        # once that program is lowered, so the two do not contend for the GIL while tracing.
        # Its error, if any, is raised here.
        shapes = program(task, max_nodes, stop_at_goal, settings, overrides, start=False)
        with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="hapticrrt-start-check") as pool:
            checking = []
            compile_s = _compile(task, shapes, key, on_lowered=lambda: checking.append(pool.submit(task.check)))[2]
            if checking:
                checking[0].result()
        task.check()   # (runs here when the growth program was cached)
    prog = program(task, max_nodes, stop_at_goal, settings, overrides)
    s, max_nodes, has_goal = prog.settings, prog.max_nodes, prog.has_goal
    init_c, grow_c, seconds, host = _compile(task, prog, key)   # (compiled above: cached)
    compile_s = seconds if compile_s is None else compile_s
    args, target = jax.device_put((host, np.asarray(max_nodes, np.int32)))   # one call
    t0 = time.perf_counter()
    state = init_c(args, key)
    if progress is None:
        state = grow_c(state, target, task.params, args)
        jax.block_until_ready(state)
    else:
        # Growth in chunks, the same tree (an iteration is never split). A chunk ends at a node
        # target; the loop stopped short of it only at the goal, with no expandable node or at
        # the iteration cap. Only the node count and the goal flag come back to the host per chunk.
        fixed = progress_chunks is not None
        chunks = max(1, int(progress_chunks)) if fixed else 0
        progress(1, max_nodes)
        i, n_now = 1, 1
        tgt = max(1, round(max_nodes / chunks)) if fixed else min(max_nodes, 1 + s.batch)
        while True:
            t_chunk = time.perf_counter()
            state = grow_c(state, jnp.asarray(tgt, jnp.int32), task.params, args)
            n_before, n_now = n_now, int(state.tree.n)
            progress(n_now, max_nodes)
            if n_now >= max_nodes or n_now < tgt or (fixed and i >= chunks):
                break
            if stop_at_goal and has_goal and bool(_any_goal(state.tree.goal)):
                break
            i += 1
            if fixed:
                tgt = max(1, round(max_nodes * i / chunks))
            else:  # the next chunk sized to take about PROGRESS_PERIOD at the rate just seen
                rate = (n_now - n_before) / max(time.perf_counter() - t_chunk, 1e-9)
                tgt = min(max_nodes, n_now + max(s.batch, int(rate * PROGRESS_PERIOD)))
    t_run = time.perf_counter() - t0
    result = PlanResult.from_state(task, s, state, compile_s=compile_s, run_s=t_run,
                                   stop_at_goal=stop_at_goal, max_nodes=max_nodes)
    if result.n == 1 and result.extensions > 0 and max_nodes > 1:
        warnings.warn(
            f"plan({task.name}): none of {result.extensions} extensions from the start moved, the tree is "
            f"the root alone. The start may sit on a fold (log det Wzz = {task.logdet_start:.3g} there; "
            f"epsilon = {s.epsilon:.3g} was derived from its haptic matrix), or the settings stop every "
            "extension at once", RuntimeWarning, stacklevel=2)
    return result
