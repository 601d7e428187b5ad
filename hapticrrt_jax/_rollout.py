"""Quasi-static execution of any control path.

``rollout`` tracks the equilibrium ``z*(u)`` along a polyline of controls with
the same ODE and solver as the planner's extension (each segment is one
extension of the segment's length with the ``phi = epsilon`` stop and the box
stop switched off), so re-executing a planned control path reproduces the
tree's states. It reports the haptic distance, the forces, and where the
tracked branch was lost (the haptic obstacle: a fold of the manifold, where the
real system would jump).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ._extend import ExtendConfig, ExtendParams, extend
from ._status import Status
from ._settings import ETA_REL, Settings, force_limit_vector
from ._xla import compiled as _compiled
from ._task import MANIFOLD_TOL, Task, newton_steps


@dataclasses.dataclass
class RolloutResult:
    """Outcome of :func:`rollout` for a path of ``M`` controls (``M - 1`` segments).

    ``u (M, K)`` the path; ``z (M, N)`` the tracked equilibrium at each vertex
    (NaN after the branch was lost); ``forces (M, K)`` the control force
    ``-Wu`` there (NaN after a loss); ``W (M,)``; ``phi (M-1,)`` haptic distance
    of each segment (up to the loss point for the segment where it happened, 0
    after); ``status (M-1,)`` :class:`Status` per segment (``MAX_LENGTH`` =
    completed, ``HAPTIC_OBSTACLE`` = branch lost, -1 = not executed);
    ``haptic_distance`` total; ``lost`` whether the branch was lost;
    ``lost_segment`` its index (-1 if none); ``z_end`` / ``u_end`` the last
    tracked state (the loss point, or the path's end); ``left_box`` whether any
    control of the path lies outside the task's box; ``compile_s`` the seconds
    this call spent compiling (0 when the program was compiled before).
    """

    u: np.ndarray
    z: np.ndarray
    forces: np.ndarray
    W: np.ndarray
    phi: np.ndarray
    status: np.ndarray
    haptic_distance: float
    lost: bool
    lost_segment: int
    z_end: np.ndarray
    u_end: np.ndarray
    left_box: bool
    compile_s: float = 0.0

    def to_trajectory(self):
        """The executed polyline as a :class:`~hapticrrt_jax.Trajectory` (a rollout tests no goal:
        ``goal_reached`` False; :func:`execute` judges it)."""
        from ._trajectory import Trajectory

        return Trajectory(self.u, self.z, self.forces, self.haptic_distance, False, True, "rollout")


def rollout_fn(W3, cfg, z0, u_path, params, eta, log_lambda, rtol, atol, skip_idle=True,
                stall_rejections=math.inf):
    """The rollout program; ``z0`` is on the manifold at ``u_path[0]`` already (callers project it
    outside, so the program holds one copy of the potential's Hessian, the extension's)."""
    u_path = jnp.asarray(u_path)
    seg = u_path[1:] - u_path[:-1]
    lengths = jnp.linalg.norm(seg, axis=1)
    inf = jnp.full(u_path.shape[1], jnp.inf)

    def step(carry, xs):
        z, u, logdet, lost = carry  # logdet: log det Wzz at (z, u), from the segment before (-inf: unknown)
        d_raw, L = xs
        d = d_raw / jnp.where(L > 0, L, 1.0)
        ep = ExtendParams(epsilon=jnp.inf, eta=eta, log_lambda=log_lambda, max_length=L,
                          u_low=-inf, u_high=inf, rtol=rtol, atol=atol, stall_rejections=stall_rejections)
        run = ~lost & (L > 0)

        def go(_):
            r = extend(W3, params, z, u, d, ep, cfg, use_epsilon=False, use_box=False)
            return r.z, r.u, r.logdet.astype(z.dtype), r.status.astype(jnp.int32), r.phi.astype(z.dtype)

        def skip(_):
            return z, u, logdet, jnp.asarray(Status.MAX_LENGTH, jnp.int32), jnp.zeros((), z.dtype)

        # skip_idle: a padding (zero-length) segment or one after the loss is not integrated at
        # all (an extension of length 0 still costs ~10 ms on the clip). Under vmap a cond
        # becomes a select that runs both branches, so vmapped callers (DMP-BBO's cost) pass
        # skip_idle=False and keep the plain program.
        r_z, r_u, r_logdet, r_status, r_phi = jax.lax.cond(run, go, skip, None) if skip_idle else go(None)
        failed = run & (r_status != Status.MAX_LENGTH)
        z_new = jnp.where(run, r_z, z)
        u_new = jnp.where(run, r_u, u)
        status = jnp.where(lost, -1, jnp.where(L > 0, r_status, Status.MAX_LENGTH))
        phi = jnp.where(run, r_phi, 0.0)
        logdet_new = jnp.where(run, r_logdet, logdet)
        return (z_new, u_new, logdet_new, lost | failed), (z_new, status, phi, lost | failed)

    (z_end, u_end, _, lost), (zs, status, phi, lost_after) = jax.lax.scan(
        step, (z0, u_path[0], jnp.asarray(-jnp.inf, z0.dtype), jnp.asarray(False)), (seg, lengths))
    z_all = jnp.concatenate([z0[None], zs], axis=0)
    lost_v = jnp.concatenate([jnp.zeros((1,), bool), lost_after])
    # the vertex that ends the failing segment is not reached
    z_all = jnp.where(lost_v[:, None], jnp.nan, z_all)
    grad_u = jax.vmap(lambda z, u: jax.grad(W3, argnums=1)(z, u, params))(z_all, u_path)
    Ws = jax.vmap(lambda z, u: W3(z, u, params))(z_all, u_path)
    return z_all, -grad_u, Ws, phi, status, lost, z_end, u_end


def _config(solver: str | None = None, max_steps: int | None = None) -> ExtendConfig:
    """The extension's static settings in a rollout: the planner's defaults, ``4 x`` its steps."""
    d = Settings()
    return ExtendConfig(max_steps=int(max_steps or 4 * d.max_steps), polish_iters=d.polish_iters,
                        solver=solver or d.solver)


def _padded_length(M: int) -> int:
    """The vertices a path of ``M`` is padded to: the next power of two, at least 8."""
    return max(8, 1 << (M - 1).bit_length())


def _program(task: Task, cfg: ExtendConfig):
    """The function :func:`rollout` compiles (one per task and ``cfg``, whatever its shapes)."""
    def fn(z0, u_path, params, eta, log_lambda, rtol, atol, stall):
        return rollout_fn(task.W3, cfg, z0, u_path, params, eta, log_lambda, rtol, atol,
                          stall_rejections=stall)
    return fn


def _compile(task: Task, cfg: ExtendConfig, *args, executor=None):
    """:func:`~hapticrrt_jax._xla.compiled` of :func:`_program` for ``args``: the one key
    :func:`rollout` and :func:`compile_ahead` share."""
    return _compiled("rollout", (task.W3, cfg), _program(task, cfg), *args, executor=executor)


def compile_ahead(task: Task, M: int, executor) -> float:
    """Start compiling the program :func:`rollout` (default settings) runs for paths of ``M``
    vertices: traced here, compiled by XLA in ``executor``; a rollout of such a path waits for
    it. Placeholder values of the call's shapes: nothing of the task is evaluated (no start
    check). Returns the seconds spent tracing."""
    N, K = task.N, task.K
    s = np.zeros(())
    args = (np.zeros(N), np.zeros((_padded_length(int(M)), K)), task.params, s, s, s, s, s)
    return _compile(task, _config(), *args, executor=executor)[1]


def rollout(task: Task, u_path, z0=None, *, eta: float | None = None, lam: float | None = None,
            rtol: float | None = None, atol: float | None = None, solver: str | None = None,
            max_steps: int | None = None, stall_rejections: float = math.inf) -> RolloutResult:
    """Execute the control polyline ``u_path (M, K)`` quasi-statically from ``z0``.

    ``z0`` (default: the task's start) is first projected onto the manifold at
    ``u_path[0]`` (:func:`hapticrrt_jax._task.newton_steps`, outside the compiled
    program). Settings default as in :func:`plan` (``eta``, ``lam``:
    the task's haptic threshold, ``rtol``, ``atol``, ``solver``, ``max_steps``);
    each segment may use up to ``max_steps`` solver steps, and stops (lost, ``SOLVER_LIMIT``)
    after ``stall_rejections`` steps rejected for a non-positive-definite ``Wzz`` (default
    inf: never; traced, no recompile). Compiled once per
    bucket of path lengths (``M`` is padded to the next power of two with
    zero-length segments, which are skipped, and the outputs trimmed back).
    """
    u_path = np.asarray(u_path, dtype=np.float64)
    if u_path.ndim != 2 or u_path.shape[1] != task.K or u_path.shape[0] < 1:
        raise ValueError(f"u_path must have shape (M, {task.K}) with M >= 1, got {u_path.shape}")
    if not np.all(np.isfinite(u_path)):
        raise ValueError("u_path must be finite")
    if not stall_rejections >= 1:
        raise ValueError(f"stall_rejections must be at least 1 (inf: no limit), got {stall_rejections}")
    # host values stay numpy up to the compiled call: jnp.asarray of a host array compiles a
    # conversion per shape (a program of its own, outside compile_s)
    z0 = task.z0 if z0 is None else np.asarray(z0, dtype=np.float64)
    if z0.shape != (task.N,):
        raise ValueError(f"z0 must have shape ({task.N},), got {z0.shape}")
    diag = float(np.linalg.norm(np.asarray(task.u_high) - np.asarray(task.u_low)))
    f = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
    d = Settings()  # the planner's defaults
    eta = f(ETA_REL / diag if eta is None else eta)
    lam = task.haptic_threshold if lam is None else float(lam)
    rtol = f(d.rtol if rtol is None else rtol)
    atol = f(d.atol if atol is None else atol)
    cfg = _config(solver, max_steps)
    log_lambda = f(math.log(lam))
    # The start's force residual max|Wz(z0, u_path[0])|: the task's own start passed its start
    # check; another is projected here, with the start check's compiled kernel, which returns it
    # (a call of task.Wz instead would compile a program of its own: 0.5-1.1 s on the book).
    res0 = 0.0
    if not (z0 is task.z0 and np.array_equal(u_path[0], np.asarray(task.u0))):  # the start is projected
        z_p, _, _, _, res0 = newton_steps(task.W3, z0, u_path[0], task.params, task.newton_iters)
        z0 = np.asarray(z_p) if np.all(np.isfinite(z_p)) else np.full(task.N, np.nan)

    M = u_path.shape[0]
    m_pad = _padded_length(M)
    padded = np.concatenate([u_path, np.repeat(u_path[-1:], m_pad - M, axis=0)], axis=0)
    args = (z0, padded, task.params, eta, log_lambda, rtol, atol, f(stall_rejections))
    compiled, compile_s = _compile(task, cfg, *args)
    z_all, forces, Ws, phi, status, lost, z_end, u_end = jax.device_get(compiled(*args))
    z_all, forces, Ws = z_all[:M], forces[:M], Ws[:M]
    phi, status = phi[:M - 1], status[:M - 1]
    res0 = res0 if np.all(np.isfinite(z_all[0])) else math.inf
    if not res0 <= MANIFOLD_TOL * task.force_scale * 1e3:
        raise ValueError("z0 could not be projected onto the equilibrium manifold at u_path[0] "
                         f"(max|Wz| = {res0:.3g})")
    lost = bool(lost)
    bad = np.flatnonzero(status != Status.MAX_LENGTH)
    lost_segment = int(bad[0]) if lost and bad.size else -1
    left = bool(np.any(u_path < np.asarray(task.u_low)) or np.any(u_path > np.asarray(task.u_high)))
    return RolloutResult(u=u_path, z=np.asarray(z_all), forces=np.asarray(forces), W=np.asarray(Ws),
                         phi=np.asarray(phi), status=np.asarray(status, dtype=np.int64),
                         haptic_distance=float(np.sum(phi)), lost=lost, lost_segment=lost_segment,
                         z_end=np.asarray(z_end), u_end=np.asarray(u_end), left_box=left,
                         compile_s=float(compile_s))


@dataclasses.dataclass
class Execution:
    """Outcome of :func:`execute`: how a planner's control path fares under the task's physics.

    ``goal_reached``: the branch was never lost and the final state is in the
    task's goal region; ``final_error``: Euclidean distance (in the units of
    ``z``) from the final state to the goal box's centre over the ``z``
    coordinates the goal bounds on both sides (for the pendulums: the angle
    error, rad; NaN if the goal bounds none); ``z_end``, ``u_end``: the final
    tracked state; ``lost``, ``haptic_distance``; ``rollout``: the full
    :class:`RolloutResult`; ``peak_force (K,)``: the largest ``|-Wu_k|`` over
    the executed vertices (those before a loss); ``force_limit (K,)``: the
    limit it was judged by (``inf``: none); ``within_force_limit``: no
    executed vertex beyond it.
    """

    goal_reached: bool
    final_error: float
    z_end: np.ndarray
    u_end: np.ndarray
    lost: bool
    haptic_distance: float
    rollout: RolloutResult
    peak_force: np.ndarray | None = None
    force_limit: np.ndarray | None = None
    within_force_limit: bool = True

    def to_trajectory(self):
        """The executed path as a :class:`~hapticrrt_jax.Trajectory` (``executed`` True)."""
        from ._trajectory import Trajectory

        r = self.rollout
        return Trajectory(r.u, r.z, r.forces, self.haptic_distance, self.goal_reached, True, "execute")


#: Relative slack of :func:`execute`'s force-limit test: a planner's node exactly at the limit,
#: re-executed, comes out a few ODE tolerances (rtol 1e-5 of the state) either side of it.
FORCE_LIMIT_RTOL = 1e-6


def vertex_forces_within(forces, limit, xp=jnp):
    """``(peak (K,), within, executed (p,))`` of a rollout's vertex forces ``(p, K)`` against ``limit (K,)``.

    ``executed``: the vertices with finite forces (those before a loss); ``peak``: the largest
    ``|-Wu_k|`` over them (0 if none); ``within``: none beyond ``limit`` by more than
    :data:`FORCE_LIMIT_RTOL`. The one test of the limit, for :func:`execute` and DMP-BBO's
    traced cost alike; ``xp`` the array module (``jax.numpy`` where traced, ``numpy`` on the
    host, as :func:`execute` calls it).
    """
    F = xp.abs(xp.asarray(forces))
    executed = xp.all(xp.isfinite(F), axis=1)
    peak = xp.max(xp.where(executed[:, None], F, 0.0), axis=0, initial=0.0)
    return peak, xp.all(peak <= limit * (1.0 + FORCE_LIMIT_RTOL)), executed


def execute(task: Task, u_path, z0=None, *, force_limit=None, **rollout_kw) -> Execution:
    """Judge any control path the same way: execute it quasi-statically and test the goal.

    The one success criterion of the benchmarks, for HapticRRT's own paths
    (re-executed, not read from the tree) as for the baselines': the path is
    rolled out from ``z0`` (default the task's start) with :func:`rollout`
    under the task's potential, and it succeeds when the tracked equilibrium
    is never lost, the control force ``|-Wu|`` at every vertex stays within
    the force limit, and its final ``(z, u)`` lies in ``task.goal``.
    ``force_limit``: a scalar or ``(K,)`` (``inf``: none); default the task's
    planner setting ``task.settings.force_limit`` (the planner makes a node
    beyond it a dead end), else none. The test allows
    :data:`FORCE_LIMIT_RTOL` (relative) above the limit.
    """
    if task.goal is None:
        raise ValueError(f"task {task.name!r} has no goal: nothing to execute against")
    limit = np.asarray(force_limit_vector(task.settings.force_limit if force_limit is None else force_limit,
                                          task.K), dtype=np.float64)
    if not np.all(limit > 0):
        raise ValueError(f"force_limit must be positive (inf: no limit), got {limit}")
    r = rollout(task, u_path, z0, **rollout_kw)
    g = task.goal
    # on the host in numpy: eager jax ops here compiled ~40 ms each per new path length, counted
    # as run time (the predicate, if any, is the task's own jax function)
    peak, within, _ = vertex_forces_within(r.forces, limit, xp=np)
    within = bool(within)
    reached = (not r.lost) and within and bool(g.contains(np.asarray(r.z_end), np.asarray(r.u_end), xp=np))
    both = np.isfinite(g.z_low) & np.isfinite(g.z_high)
    if np.any(both):
        centre = 0.5 * (g.z_low[both] + g.z_high[both])
        final_error = float(np.linalg.norm(np.asarray(r.z_end)[both] - centre))
    else:
        final_error = math.nan
    return Execution(goal_reached=reached, final_error=final_error, z_end=np.asarray(r.z_end),
                     u_end=np.asarray(r.u_end), lost=r.lost, haptic_distance=r.haptic_distance,
                     rollout=r, peak_force=peak, force_limit=limit, within_force_limit=within)
