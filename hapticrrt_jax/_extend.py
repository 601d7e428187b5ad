"""One node's extension along the equilibrium manifold (paper Alg. 2, Eq. 8).

The independent variable ``t`` is arc length in control space, ``|u'| = 1``.
Along the unit direction ``d`` the control is ``u(t) = u_near + t d``: the
``u' = d`` row of Eq. (8) is integrated exactly (in closed form) and the ODE
solved by diffrax is the remaining ``(z, phi)`` system::

    z'   = -Wzz^-1 (Wzu d + eta Wz)      (tangent step + Newton pull back onto M)
    phi' = |G d|,   G = Wuu - Wuz Wzz^-1 Wzu

with ``(z, phi)(0) = (z_near, 0)``. ``Wzz`` is factored once per evaluation
(Cholesky) and every ``Wzz^-1 b`` is a triangular solve with that factor. The
solver's state carries one more component, ``m = log det Wzz`` at the last
step's end, taken from the factor of the step's last stage (see
:func:`_stored_margin`), so that the obstacle event costs no Hessian of its
own at the step ends, nor in the root finder on a step whose ends are both
clear of the obstacle.

The solve ends, in this order of precedence, with one :class:`Status`:

* ``REACHED_EPSILON`` - ``phi`` reached ``epsilon`` (root-found: the node lands on it);
* ``HAPTIC_OBSTACLE`` - ``det Wzz`` fell to ``lambda`` (root-found on
  ``log det Wzz - log lambda``); the node returned is the last stable state, on
  the obstacle's boundary, and is a dead end;
* ``LEFT_BOX`` - the control reached the boundary of the control box;
* ``MAX_LENGTH`` - the control travelled ``max_length`` without ``phi`` reaching
  ``epsilon`` (where ``G`` is small, e.g. out of contact);
* ``NONFINITE`` - the potential or its derivatives are NaN/inf just ahead; the
  node returned is the last finite state (the edge of that region is located
  by the same root finder), a dead end;
* ``SOLVER_LIMIT`` - the solver used all its steps without any of the above
  (extremely stiff region), or stalled against a fold
  (``ExtendParams.stall_rejections``); the node returned is the last accepted
  state, a dead end.

``FORCE_LIMIT`` is never returned by :func:`extend`: the planner gives it to a
node whose control force exceeds its ``force_limit`` (a dead end).

After the solve ``z`` is polished at the final control by a few guarded Newton
steps (``polish_iters``; a step that does not lower ``max_i |Wz_i|`` is
refused and halved for the next), and by up to :data:`POLISH_EXTRA` more while
``max_i |Wz_i|`` is above ``ExtendParams.res_tol``. The planner sets
``res_tol = 1e-8 * force_scale``; a node still above it is a dead end, so
every node the planner may extend is on the manifold (the returned
``residual`` says what was reached).
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import optimistix as optx

from . import _derivatives as _d
from . import _linalg as _la
from ._rootfind import Illinois


class Status(enum.IntEnum):
    """How an extension (or a rollout segment) ended. Stored as ``int32``."""

    REACHED_EPSILON = 0
    HAPTIC_OBSTACLE = 1
    LEFT_BOX = 2
    MAX_LENGTH = 3
    NONFINITE = 4
    SOLVER_LIMIT = 5
    FORCE_LIMIT = 6

    @property
    def is_dead_end(self) -> bool:
        return self in (Status.HAPTIC_OBSTACLE, Status.NONFINITE, Status.SOLVER_LIMIT, Status.FORCE_LIMIT)


def status_name(code) -> str:
    """Name of an integer status code."""
    return Status(int(code)).name


class ExtendParams(NamedTuple):
    """Traced (runtime) settings of one extension; changing them never recompiles.

    ``epsilon`` haptic distance per extension (units of W / units of u, i.e. force);
    ``eta`` Newton pull-back gain (1 / units of u); ``log_lambda`` log of the
    haptic-obstacle threshold on ``det Wzz``; ``max_length`` longest control
    travel of one extension (units of u); ``u_low`` / ``u_high`` control box;
    ``rtol`` / ``atol`` step-size control of the ODE solver; ``res_tol`` the
    on-manifold criterion on ``max |Wz|`` (units of W / units of z): the
    polish goes on past its ``polish_iters`` steps, up to
    :data:`POLISH_EXTRA` more, while the node's residual is above it, and a
    node still above it is a dead end (``inf``, the default: neither);
    ``stall_rejections`` the solve stops (``SOLVER_LIMIT``) once this many of
    its steps were rejected because a stage's field was NaN, i.e. ``Wzz`` was
    not positive definite at a stage point (``inf``, the default: no limit).
    Such a solve is creeping towards a fold too sharp for the ``det Wzz =
    lambda`` event to see in time: each step that reaches past it is rejected,
    the next accepted one ends a little closer, and the node stays at the same
    place to 4 digits whether the solver gives up after 64 or 2048 steps.
    ``phi_atol`` the absolute tolerance of ``phi``'s error in the step-size
    control (units of ``epsilon``), in place of ``atol`` where it is larger:
    ``phi`` runs from 0 to ``epsilon``, so ``atol``, in the units of ``z``, can
    be far tighter on it than ``rtol`` is on ``z`` (0, the default: ``atol``).
    The planner passes ``phi_tol * epsilon`` (its setting ``phi_tol``).
    """

    epsilon: jax.Array
    eta: jax.Array
    log_lambda: jax.Array
    max_length: jax.Array
    u_low: jax.Array
    u_high: jax.Array
    rtol: jax.Array
    atol: jax.Array
    res_tol: jax.Array = math.inf
    stall_rejections: jax.Array = math.inf
    phi_atol: jax.Array = 0.0


#: Most guarded Newton steps the polish takes beyond ``polish_iters`` while a
#: node's residual is above ``res_tol``. Measured on the book (x0 seed 3,
#: 4233 nodes): 2 of the tree's live nodes ended 1.7e-7 and 7.5e-7
#: ``force_scale`` off the manifold after the 2 steps (the ODE had drifted
#: 1-2e-5 m), 8 Newton steps took both below 1e-16.
POLISH_EXTRA = 6


class ExtendResult(NamedTuple):
    """Outcome of one extension. Shapes for one lane; batched under vmap."""

    z: jax.Array          # (N,) new object state (polished onto the manifold)
    u: jax.Array          # (K,) new control
    phi: jax.Array        # () haptic distance of the edge
    length: jax.Array     # () control arc length travelled
    status: jax.Array     # () int32 Status code
    dead_end: jax.Array   # () bool
    W: jax.Array          # () potential at the new node
    logdet: jax.Array     # () log det Wzz at the new node (sentinel -1000 if not PD)
    residual: jax.Array   # () max |Wz| at the new node
    num_steps: jax.Array  # () ODE steps taken (accepted + rejected)


def _vector_field(W3, n):
    def vf(t, y, args):
        params, u0, d, eta = args
        z = y[:n]
        u = u0 + t * d
        loc = _d.split_hessian(W3, z, u, params)
        L, pd = _la.cholesky(loc.Wzz)
        a = loc.Wzu @ d
        sol = _la.cho_solve(L, jnp.stack([a, loc.Wz], axis=1))
        zdot = -(sol[:, 0] + eta * sol[:, 1])
        Gd = loc.Wuu @ d - loc.Wzu.T @ sol[:, 0]
        phidot = _d.safe_norm(Gd)
        out = jnp.concatenate([zdot, phidot[None]])
        # Where W's own derivatives are non-finite the field is zero, so that the
        # solver steps on and the obstacle event (whose margin is negative there)
        # locates the edge of that region. A merely indefinite Wzz (past a fold)
        # still gives NaN, so such steps are rejected and the fold is located
        # on an uncontaminated interpolant.
        out = jnp.where(_finite_local(loc), out, 0.0)
        # Last component: not a derivative but log det Wzz here (the sentinel where Wzz is
        # not positive definite or not finite), from the factor just computed. The solver
        # (_StoredMargin) keeps it from the step's last stage, which is at the step's end.
        logdet = _la.logdet_from_cholesky(L, pd, _d._LOGDET_NOT_PD)
        return jnp.concatenate([out, logdet[None]])

    return vf


def _residual(g):
    r = jnp.max(jnp.abs(g))
    return jnp.where(jnp.isfinite(r), r, jnp.inf)


def _finite_local(loc) -> jax.Array:
    return (jnp.all(jnp.isfinite(loc.Wz)) & jnp.all(jnp.isfinite(loc.Wzz))
            & jnp.all(jnp.isfinite(loc.Wzu)) & jnp.all(jnp.isfinite(loc.Wuu)))


def _box_exit_length(u0, d, u_low, u_high):
    """Arc length along ``u0 + t d`` until the control box is left (inf if never)."""
    safe_d = jnp.where(d == 0, 1.0, d)
    t_hi = (u_high - u0) / safe_d
    t_lo = (u_low - u0) / safe_d
    t = jnp.where(d > 0, t_hi, jnp.where(d < 0, t_lo, jnp.inf))
    return jnp.maximum(jnp.min(t), 0.0)


class ExtendConfig(NamedTuple):
    """Static settings: a change recompiles. Hashable."""

    max_steps: int = 64
    polish_iters: int = 2
    solver: str = "dopri5"


class _EighthFirstStep(diffrax.PIDController):
    """A PID controller whose first step is an eighth of the interval ``t1 - t0``.

    The same first step as ``diffeqsolve(..., dt0=(t1 - t0) / 8)``, bit for
    bit, but taken with ``dt0=None``: with a traced ``dt0`` diffeqsolve adds a
    run-time sign check of ``(t1 - t0) * dt0`` that is a host callback
    (equinox's ``error_if``), and JAX's persistent compilation cache refuses
    every program that holds a host callback. Here ``t1 - t0 > 0`` always.

    It also counts the steps it rejects because the step's solution or error
    estimate is not finite (a stage where ``Wzz`` was not positive definite),
    and stops the solve (diffrax's ``dt_min_reached``, the extension's
    ``SOLVER_LIMIT``) at ``stall_rejections`` of them
    (:class:`ExtendParams`). Otherwise the steps are diffrax's, bit for bit.
    """

    stall_rejections: float | jax.Array = math.inf

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        if dt0 is None:
            dt0 = (t1 - t0) / 8.0
        t, state = super().init(terms, t0, t1, y0, dt0, args, func, error_order)
        return t, (state, jnp.zeros((), jnp.result_type(y0)))

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        state, stalls = controller_state
        keep, t_next0, t_next1, jump, state, result = super().adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, state)
        nan = ~keep & ~(jnp.all(jnp.isfinite(y1_candidate[:-1])) & jnp.all(jnp.isfinite(y_error[:-1])))
        stalls = stalls + nan.astype(stalls.dtype)
        result = diffrax.RESULTS.where(stalls >= self.stall_rejections, diffrax.RESULTS.dt_min_reached, result)
        return keep, t_next0, t_next1, jump, (state, stalls), result


#: The obstacle margin's Newton look-ahead is evaluated only where ``det Wzz``
#: is below this multiple of ``lambda``. Measured on a 2-core CPU: re-running
#: the extensions of one tree (613 clip / 1326 book / 890 pendulum_push edges),
#: the same nodes and statuses to the last bit on clip and book and to 4e-16
#: on pendulum_push, 18 % / 13 % / 0 % less time per extension; whole plans
#: (``hapticrrt bench``, seeds 0-9 / 0-4 / 0-9, the same trees) 7 % / 6 % / 5 %
#: less run time (median of the per-seed ratios).
LOOKAHEAD_FACTOR = 100.0
_LOG_LOOKAHEAD = math.log(LOOKAHEAD_FACTOR)

try:  # a batch-wide "any" that keeps a loop's predicate unbatched under vmap (diffrax uses it too)
    from equinox.internal import unvmap_any as _unvmap_any
except ImportError:  # pragma: no cover - then every margin looks ahead, as before
    def _unvmap_any(x):
        return jnp.asarray(True)


def _stored_margin(base):
    """``base`` (an explicit Runge-Kutta solver) that keeps ``log det Wzz`` at the step's end.

    The state is ``(z, phi, m)``; the vector field's last component is ``log det Wzz`` at the
    stage's point, not a derivative. A first-same-as-last method (Dopri5, Tsit5, Bosh3)
    evaluates its last stage at ``(t1, y1)``, so after each step ``m`` is set to that value:
    the obstacle event then reads ``log det Wzz`` at the step's end from the state instead of
    computing a Hessian of its own (one z-Hessian and factor per step, also after a rejected
    step, whose state is the previous one). ``m`` has no error (the controller's norm leaves it
    out). A solver without that property stores ``-inf``: nothing stored.

    The dense output of ``m``, which the root finder evaluates the event on, is not an
    interpolant of ``log det Wzz``. It is the constant ``m_clear + 1`` on a step whose start
    and end both hold ``m >= m_clear`` (the extension passes ``log lambda`` plus the
    look-ahead band, where the obstacle margin exceeds 1 and so every value of the
    normalised phi margin), and NaN on any other step, where the event computes the margin
    itself. On a clear step the event found by the root finder is the ``phi`` one, whose
    margin is the smaller wherever the obstacle's is above 1, so the root finder need not
    compute a Hessian per evaluation: the same roots wherever ``log det Wzz`` does not dip
    into the band inside a step whose ends are both clear of it (a dip the event, which
    looks at step ends, would miss anyway).
    """

    class StoredMargin(base):
        m_clear: float | jax.Array = math.inf

        def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
            y1, y_error, dense_info, new_state, result = super().step(
                terms, t0, t1, y0, args, solver_state, made_jump)
            fsal = isinstance(new_state, tuple) and len(new_state) == 2
            m1 = new_state[1][-1] if fsal else -jnp.inf
            y1 = y1.at[-1].set(m1)
            y_error = y_error.at[-1].set(0.0)
            clear = (y0[-1] >= self.m_clear) & (m1 >= self.m_clear)
            nan = jnp.asarray(jnp.nan, y1.dtype)
            # a constant on a clear step: both ends m_clear + 1 and zero stage increments, which
            # every interpolant diffrax's explicit Runge-Kutta solvers use reproduces exactly
            marker = {"y0": jnp.where(clear, self.m_clear + 1.0, nan), "k": jnp.where(clear, 0.0, nan)}
            marker["y1"] = marker["y0"]
            dense_info = {k: v.at[..., -1].set(marker.get(k, nan)) for k, v in dense_info.items()}
            return y1, y_error, dense_info, new_state, result

    StoredMargin.__name__ = StoredMargin.__qualname__ = f"StoredMargin{base.__name__}"
    return StoredMargin


_SOLVERS = {
    "tsit5": _stored_margin(diffrax.Tsit5),
    "dopri5": _stored_margin(diffrax.Dopri5),
    "bosh3": _stored_margin(diffrax.Bosh3),
    "dopri8": _stored_margin(diffrax.Dopri8),
}


def _norm_without_margin(x):
    """The controller's RMS norm (diffrax's default) over ``(z, phi)``: ``m`` is not solved for."""
    return optx.rms_norm(x[:-1])


def extend(W3, params, z0, u0, d, ep: ExtendParams, cfg: ExtendConfig = ExtendConfig(),
           *, use_epsilon: bool = True, use_box: bool = True, logdet0=None) -> ExtendResult:
    """Extend one node ``(z0, u0)`` along unit control direction ``d``.

    Pure and traceable: call it under ``jit``; batch it with ``vmap``.
    ``use_epsilon=False`` disables the ``phi = epsilon`` stop and
    ``use_box=False`` the control-box stop (used by the rollout, which follows a
    given control segment of length ``ep.max_length``). ``logdet0``, if given,
    is ``log det Wzz`` at ``(z0, u0)`` (the node's :attr:`ExtendResult.logdet`):
    the obstacle event then starts from it instead of computing it.
    """
    n = z0.shape[0]
    vf = _vector_field(W3, n)
    args = (params, u0, d, ep.eta)

    t_box = _box_exit_length(u0, d, ep.u_low, ep.u_high) if use_box else jnp.inf
    t1 = jnp.minimum(ep.max_length, t_box)
    hit_box = t_box <= ep.max_length
    nonzero = t1 > 0
    t1s = jnp.where(nonzero, t1, 1.0)  # a valid interval for the zero-length case

    def obstacle_margin(t, y):
        """``log det Wzz - log lambda``, evaluated one Newton step closer to the manifold.

        Near a fold ``z`` is so sensitive to ``u`` that the ODE's own small drift
        would otherwise put the stop measurably past ``det Wzz = lambda`` on the
        true manifold. Negative (the sentinel) where ``Wzz`` is not positive
        definite or not finite.
        """
        u = u0 + t * d

        # Up to two passes of one loop body (so the Hessian is compiled once
        # per margin, not twice): pass 0 at the state, giving log det and the
        # Newton step; pass 1 at the stepped state, only where the state is
        # near the obstacle (det Wzz < LOOKAHEAD_FACTOR lambda): far from it the
        # look-ahead cannot change the margin's sign, and skipping it saves one
        # z-Hessian per evaluation. At a step's end the state holds log det Wzz
        # (``m``, from the solver's last stage): far from the obstacle neither
        # pass runs; on the interpolant of a step whose ends are both far from
        # it, ``m`` is a constant beyond the band, and again neither runs.
        # Under vmap a pass runs for every lane when any lane needs it, and
        # the lanes that do not keep their own log det, so a lane's result
        # does not depend on the other lanes.
        stored = y[-1]
        have = jnp.isfinite(stored)

        def look(c):
            i, z, lds = c
            _, Wz, Wzz = _d.z_grad_hessian(W3, z, u, params)
            L, logdet = _d.cholesky_logdet(Wzz)
            return i + 1, z - _la.cho_solve(L, Wz), lds.at[i].set(logdet)

        def again(c):
            i, _, lds = c
            return (((i == 0) & _unvmap_any(~have | _near(stored)))
                    | ((i == 1) & _unvmap_any(_near(jnp.where(have, stored, lds[0])))))

        _near = lambda logdet: logdet - ep.log_lambda < _LOG_LOOKAHEAD  # noqa: E731
        _, _, (logdet0, logdet1) = jax.lax.while_loop(
            again, look, (jnp.asarray(0), y[:n], jnp.zeros(2, y.dtype)))
        logdet0 = jnp.where(have, stored, logdet0)
        logdet1 = jnp.where(_near(logdet0), logdet1, logdet0)
        # Where the Newton step itself overshoots into a region where Wzz is not
        # positive definite (a sharp contact transition ahead, while the state is
        # well clear of any fold), the look-ahead says nothing about this state:
        # fall back to the state's own log det. Without this, such overshoots
        # stopped extensions as "haptic obstacles" at states with det Wzz many
        # orders of magnitude above lambda (clip task).
        lookahead_pd = logdet1 > _d._LOGDET_NOT_PD
        logdet = jnp.where(lookahead_pd, logdet1, logdet0)
        return logdet - ep.log_lambda

    def phi_margin(y):
        return (ep.epsilon - y[n]) / ep.epsilon if use_epsilon else jnp.inf

    def cond(t, y, args, **kw):
        # One real-valued event (the root finder takes a scalar): the minimum of
        # the two margins is continuous and crosses zero when either does.
        return jnp.minimum(phi_margin(y), obstacle_margin(t, y))

    # Illinois regula falsi on the dense interpolant (see _rootfind: superlinear
    # where bisection needed ~30 margin evaluations; per lane at B = 32 on the
    # pendulum the whole extension went from ~41 to ~31-33 us); it returns the
    # safe end of its bracket, so the node is never past the event.
    event = diffrax.Event(cond, root_finder=Illinois(rtol=1e-12, atol=1e-12, ftol=1e-7),
                          direction=False)
    m0 = -jnp.inf if logdet0 is None else logdet0  # -inf: nothing stored
    y0 = jnp.concatenate([z0, jnp.zeros((1,), z0.dtype), jnp.full((1,), m0, z0.dtype)])
    solver = _SOLVERS[cfg.solver](m_clear=ep.log_lambda + _LOG_LOOKAHEAD)
    atol = jnp.asarray(ep.atol, z0.dtype)
    atol = jnp.concatenate([jnp.full((n,), atol), jnp.maximum(atol, ep.phi_atol)[None], atol[None]])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vf), solver, 0.0, t1s, None, y0, args=args,
        stepsize_controller=_EighthFirstStep(rtol=ep.rtol, atol=atol, norm=_norm_without_margin,
                                             stall_rejections=ep.stall_rejections),
        event=event, max_steps=cfg.max_steps, throw=False,
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(t1=True), diffrax.SubSaveAt(steps=True)]),
    )
    (ts_1, ts_steps), (ys_1, ys_steps) = sol.ts, sol.ys
    # A lane without an event ends at its last accepted step. Alone, diffrax returns exactly
    # that; under vmap, once any lane has an event, it root-finds for every lane, and a lane
    # without one gets the interpolant of its last *attempted* step, which is non-finite when
    # that step was rejected (a lane out of steps near a fold): its node was then lost
    # instead of kept as a SOLVER_LIMIT dead end. The saved steps give it back.
    k = sol.stats["num_accepted_steps"]
    t_acc = jnp.where(k > 0, ts_steps[jnp.maximum(k - 1, 0)], 0.0)
    y_acc = jnp.where(k > 0, ys_steps[jnp.maximum(k - 1, 0)], y0)
    t_end = jnp.where(nonzero, jnp.where(sol.event_mask, ts_1[-1], t_acc), 0.0)
    y_end = jnp.where(nonzero, jnp.where(sol.event_mask, ys_1[-1], y_acc), y0)
    event_hit = sol.event_mask & nonzero
    # Which margin stopped the solve: phi lands within 1e-7 (relative) below epsilon.
    ev_phi = event_hit & (phi_margin(y_end) <= 1e-6)
    ev_obs = event_hit & ~ev_phi
    R = diffrax.RESULTS
    ok = (sol.result == R.successful) | (sol.result == R.event_occurred)
    ok = ok | (event_hit & (sol.result == R.nonlinear_max_steps_reached)) | ~nonzero

    # One loop, so the Hessian of W is compiled once for all of the following.
    # Pass 0 looks just ahead of the end point: non-finite derivatives there
    # mean the obstacle event stopped at (or a failed solve stalled before) a
    # region where W is not finite, and the end steps back past the root
    # finder's bracket so the node returned is the last finite state. Any other
    # end (phi reached epsilon, or the whole interval travelled) has a finite
    # margin at its step's end, and pass 0 is skipped there. Pass 1 evaluates
    # y_end at that end control (a zero gradient and unit Hessian in the carry
    # make its step zero; always kept). Later passes polish z there: guarded
    # Newton steps, kept only if they lower max|Wz| and stay finite, each
    # reusing the previous evaluation; a step not kept is halved for the next
    # pass (backtracking from the same point: the full step would only be
    # refused again), and a kept one restores the full step.
    bracket = 1e-12 + 1e-12 * t_end
    t_ahead = t_end + 2.0 * bracket + 1e-9 * t1s
    t_back = jnp.maximum(t_end - 4.0 * bracket - 1e-9 * t1s, 0.0)
    phi_end = y_end[n]

    def polish(i, c):
        z_pol, W_pol, g, Wzz, res, t_at, ahead, alpha = c
        L, _ = _la.cholesky(Wzz)
        z_try = z_pol - alpha * _la.cho_solve(L, g)  # passes 0 and 1: y_end (zero step)
        u_at = u0 + jnp.where(i == 0, t_ahead, t_at) * d
        W_t, g_t, Wzz_t = _d.z_grad_hessian(W3, z_try, u_at, params)
        finite_t = jnp.all(jnp.isfinite(g_t)) & jnp.all(jnp.isfinite(Wzz_t))
        ahead = jnp.where(i == 0, finite_t, ahead)
        t_at = jnp.where(i == 0, jnp.where(finite_t & ok, t_end, t_back), t_at)
        r_t = _residual(g_t)
        take = (i == 1) | ((i > 1) & (r_t < res) & jnp.all(jnp.isfinite(z_try)) & finite_t)
        pick = lambda new, old: jnp.where(take, new, old)  # noqa: E731
        alpha = jnp.where(take | (i < 1), 1.0, 0.5 * alpha)
        return (pick(z_try, z_pol), pick(W_t, W_pol), pick(g_t, g), pick(Wzz_t, Wzz), pick(r_t, res),
                t_at, ahead, alpha)

    zero = jnp.zeros_like(z0)
    eye = jnp.eye(n, dtype=y_end.dtype)
    n_polish = cfg.polish_iters + 2

    def polish_more(c):  # the first n_polish passes always; then only while the residual is above res_tol
        i, carry = c
        return (i < n_polish) | ((i < n_polish + POLISH_EXTRA) & (carry[4] > ep.res_tol))

    first_pass = jnp.where(ev_obs | ~ok, 0, 1)  # pass 0 only after an obstacle event or a failed solve
    _, (z_pol, W_pol, g, Wzz, res, t_end, ahead_finite, _) = jax.lax.while_loop(
        polish_more, lambda c: (c[0] + 1, polish(c[0], c[1])),
        (first_pass, (y_end[:n], jnp.zeros((), y_end.dtype), zero, eye, jnp.inf, t_end, jnp.asarray(True),
                      jnp.ones((), y_end.dtype))))
    u_end = u0 + t_end * d
    _, logdet = _d.cholesky_logdet(Wzz)
    finite = jnp.all(jnp.isfinite(y_end[:n + 1])) & jnp.all(jnp.isfinite(z_pol)) & jnp.isfinite(W_pol)

    S = Status
    status = jnp.where(
        ~finite | ~ahead_finite, S.NONFINITE,
        jnp.where(~ok, S.SOLVER_LIMIT,
                  jnp.where(ev_phi, S.REACHED_EPSILON,
                            jnp.where(ev_obs, S.HAPTIC_OBSTACLE,
                                      jnp.where(hit_box, S.LEFT_BOX, S.MAX_LENGTH))))).astype(jnp.int32)
    dead = (status == S.HAPTIC_OBSTACLE) | (status == S.NONFINITE) | (status == S.SOLVER_LIMIT)
    dead = dead | (logdet <= ep.log_lambda) | ~(res <= ep.res_tol)
    return ExtendResult(
        z=z_pol, u=u_end, phi=phi_end, length=t_end, status=status, dead_end=dead,
        W=W_pol, logdet=logdet, residual=res,
        num_steps=jnp.asarray(sol.stats["num_steps"], jnp.int32),
    )
