"""One node's extension along the equilibrium manifold (paper Alg. 2, Eq. 8).

The independent variable ``t`` is arc length in control space, ``|u'| = 1``.
Along the unit direction ``d`` the control is ``u(t) = u_near + t d``: the
``u' = d`` row of Eq. (8) is integrated exactly (in closed form) and the ODE
solved is the remaining ``(z, phi)`` system::

    z'   = -Wzz^-1 (Wzu d + eta Wz)      (tangent step + Newton pull back onto M)
    phi' = |G d|,   G = Wuu - Wuz Wzz^-1 Wzu

with ``(z, phi)(0) = (z_near, 0)``, by an embedded explicit Runge-Kutta pair
(Dormand-Prince 5(4) by default) with diffrax's step-size rule, a root-found
stop on an event, and a guarded Newton polish of the final state.

**One evaluation per loop iteration.** The whole extension is a single
``lax.while_loop`` whose body evaluates the derivative bundle of ``W``
(``W, Wz, Wu, Wzz, Wzu`` and ``Wuu d``: one forward-over-reverse pass with
``N + 1`` tangents, and one Cholesky factor of ``Wzz``) at one point, and a
small state machine decides what that point is: a Runge-Kutta stage, the
obstacle margin's Newton look-ahead, a root-finder candidate on a step's dense
output, or a polish step. XLA's compile time follows the size of the program and the
potential's second derivatives are by far its largest part; here they appear
once, where a ``diffeqsolve`` with events held them at five call sites (its
stages, the event at the step ends, the root finder, the look-ahead, the
polish). Under ``vmap`` each lane runs its own state machine: a lane in its
root finder does not make the others wait, as a nested solve did.

The solve ends, in this order of precedence, with one :class:`Status`:

* ``REACHED_EPSILON`` - ``phi`` reached ``epsilon`` (root-found: the node lands on it);
* ``HAPTIC_OBSTACLE`` - ``det Wzz`` fell to ``lambda`` (root-found on
  ``log det Wzz - log lambda``); the node returned is the last stable state
  before the fold, ``det Wzz = lambda`` to :data:`OBSTACLE_SLACK`, and is a
  dead end;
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

**What the returned state guarantees**, whatever the status: ``max |Wz| <=
res_tol`` and ``Wzz`` positive definite with ``log det Wzz > log lambda -
OBSTACLE_SLACK``. Where the polish of the end state cannot reach that (near a
fold Newton's method is drawn towards the unstable branch, and after an
obstacle event, a failed solve or a fall back each polish step must keep
``det Wzz`` above lambda), the polish starts again from the start of the last
accepted step (fall back 1: for ``HAPTIC_OBSTACLE`` a state a step before the
fold, ``det Wzz`` above lambda), then from the start node itself (fall back 2:
a zero-length extension, which the planner does not insert). The status is
that of the solve either way. A node that meets the guarantee but not the
planner's own tests (``det Wzz <= lambda``, an obstacle) is a dead end.

After the solve ``z`` is polished at the final control by a few guarded Newton
steps (``polish_iters``; a step that does not lower ``max_i |Wz_i|`` is
refused and halved for the next), and by up to :data:`POLISH_EXTRA` more while
``max_i |Wz_i|`` is above ``ExtendParams.res_tol``. The planner sets
``res_tol = 1e-8 * force_scale``; a node still above it is a dead end, so
every node the planner may extend is on the manifold (the returned
``residual`` says what was reached).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from equinox.internal import unvmap_any

from . import _derivatives as _d
from . import _linalg as _la
from ._status import Status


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
    not positive definite at a stage point (``inf``, the default: no limit):
    such a solve is creeping towards a fold too sharp for the ``det Wzz =
    lambda`` event to see in time. ``phi_atol`` the absolute tolerance of
    ``phi``'s error in the step-size control (units of ``epsilon``), in place
    of ``atol`` where it is larger (0, the default: ``atol``); the planner
    passes ``phi_tol * epsilon``.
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
#: node's residual is above ``res_tol`` (a drift of the ODE of ~1e-5 of the
#: state needs up to 8 in all to reach 1e-16).
POLISH_EXTRA = 6

#: How far below ``log lambda`` a stored node's ``log det Wzz`` may be (a relative 1e-6 of
#: ``det Wzz``): the event is root-found on the look-ahead's one-Newton-step estimate, so the
#: equilibrium at the event's control lies at lambda to about that, on either side.
OBSTACLE_SLACK = 1e-6

#: Most secant steps of the event's root finder (it converges in 3-10).
ROOT_MAX_ITERS = 64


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
    force: jax.Array      # (K,) control force -Wu at the new node
    J: jax.Array | None = None  # (N, K) sensitivity dz*/du = -Wzz^-1 Wzu at the new node
    #                             (ExtendConfig.sensitivity only; else None)


class ExtendConfig(NamedTuple):
    """Static settings: a change recompiles. Hashable.

    ``max_steps`` most ODE steps (accepted and rejected) of one extension;
    ``polish_iters`` guarded Newton steps of the polish; ``solver`` the
    Runge-Kutta pair, one of :data:`SOLVERS`; ``sensitivity``: also return
    the new node's ``dz*/du`` (:attr:`ExtendResult.J`; the goal steering's
    input), from the same evaluation as its ``W`` and ``log det Wzz``.
    """

    max_steps: int = 64
    polish_iters: int = 2
    solver: str = "dopri5"
    sensitivity: bool = False


class _Tableau(NamedTuple):
    """An explicit Runge-Kutta pair whose last stage is at the step's end (first same as last)."""

    A: np.ndarray        # (S, S) stage coefficients, strictly lower triangular; row S-1 = b
    b: np.ndarray        # (S,) solution weights
    b_error: np.ndarray  # (S,) solution minus embedded weights: the error estimate
    c: np.ndarray        # (S,) stage times, c[0] = 0, c[S-1] = 1
    error_order: float   # order of the error estimate (the lower order plus one)
    c_mid: np.ndarray | None  # (S,) dense output at the step's middle; None: cubic Hermite


def _tableau(rows, b, b_hat, c, error_order, c_mid=None):
    S = len(b)
    A = np.zeros((S, S))
    for j, r in enumerate(rows, start=1):
        A[j, :len(r)] = r
    b = np.asarray(b, float)
    return _Tableau(A=A, b=b, b_error=b - np.asarray(b_hat, float), c=np.asarray([0.0, *c]),
                    error_order=error_order, c_mid=None if c_mid is None else np.asarray(c_mid))


#: The Runge-Kutta pairs (``ExtendConfig.solver``). ``"dopri5"``: Dormand and Prince's 5(4)
#: pair with Shampine's (1986) fourth-order dense output, the same method, step-size rule
#: and dense output as diffrax's ``Dopri5`` with a ``PIDController``. ``"bosh3"``: Bogacki and
#: Shampine's 3(2) pair with cubic Hermite dense output (diffrax's ``Bosh3``).
SOLVERS = {
    "dopri5": _tableau(
        rows=[[1 / 5], [3 / 40, 9 / 40], [44 / 45, -56 / 15, 32 / 9],
              [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
              [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
              [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]],
        b=[35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0],
        b_hat=[1951 / 21600, 0, 22642 / 50085, 451 / 720, -12231 / 42400, 649 / 6300, 1 / 60],
        c=[1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0], error_order=5.0,
        c_mid=[6025192743 / 30085553152 / 2, 0, 51252292925 / 65400821598 / 2,
               -2691868925 / 45128329728 / 2, 187940372067 / 1594534317056 / 2,
               -1776094331 / 19743644256 / 2, 11237099 / 235043384 / 2]),
    "bosh3": _tableau(
        rows=[[1 / 2], [0.0, 3 / 4], [2 / 9, 1 / 3, 4 / 9]],
        b=[2 / 9, 1 / 3, 4 / 9, 0.0], b_hat=[7 / 24, 1 / 4, 1 / 3, 1 / 8],
        c=[1 / 2, 3 / 4, 1.0], error_order=3.0),
}

# Step-size rule (diffrax's PIDController defaults: an integral controller).
_SAFETY, _FACTOR_MIN, _FACTOR_MAX = 0.9, 0.2, 10.0

#: The obstacle margin's Newton look-ahead is evaluated only where ``det Wzz``
#: is below this multiple of ``lambda``: far from the obstacle it cannot change
#: the margin's sign. A step whose two ends are both beyond the band is
#: "clear": its event, if any, is ``phi``'s, root-found on the dense output
#: alone without evaluating ``W``.
LOOKAHEAD_FACTOR = 100.0
_LOG_LOOKAHEAD = math.log(LOOKAHEAD_FACTOR)

# The state machine's modes: what the point evaluated in the next iteration is.
_INIT, _STAGE, _LOOK, _ROOT, _POLISH, _DONE = range(6)
# What a look-ahead evaluation is for.
_AT_START, _AT_STEP_END, _AT_ROOT = range(3)


class _Eval(NamedTuple):
    """What an iteration keeps of the derivatives at its point: ``W``, ``Wz``, ``Wu``, and whether
    ``Wz`` and ``Wzz`` are finite."""

    W: jax.Array
    Wz: jax.Array
    Wu: jax.Array
    finite_z: jax.Array
    J: jax.Array | None = None  # (N, K) dz*/du, with ExtendConfig.sensitivity


def _finite_local(loc: _d.Directional) -> jax.Array:
    return (jnp.all(jnp.isfinite(loc.Wz)) & jnp.all(jnp.isfinite(loc.Wzz))
            & jnp.all(jnp.isfinite(loc.Wzu)) & jnp.all(jnp.isfinite(loc.Wuu_d)))


def _residual(g):
    r = jnp.max(jnp.abs(g))
    return jnp.where(jnp.isfinite(r), r, jnp.inf)


def _box_exit_length(u0, d, u_low, u_high):
    """Arc length along ``u0 + t d`` until the control box is left (inf if never)."""
    safe_d = jnp.where(d == 0, 1.0, d)
    t_hi = (u_high - u0) / safe_d
    t_lo = (u_low - u0) / safe_d
    t = jnp.where(d > 0, t_hi, jnp.where(d < 0, t_lo, jnp.inf))
    return jnp.maximum(jnp.min(t), 0.0)


def _dense_coeffs(tab: _Tableau, y0, y1, k):
    """Polynomial coefficients (highest power first, ``(5, n)``) of a step's dense output in
    ``theta = (t - t0) / (t1 - t0)``; ``k (S, n)`` the stage increments ``h f``."""
    f0, f1 = k[0], k[-1]
    if tab.c_mid is None:  # cubic Hermite through (y0, f0), (y1, f1)
        a = f0 + f1 + 2 * y0 - 2 * y1
        b = -2 * f0 - f1 - 3 * y0 + 3 * y1
        return jnp.stack([jnp.zeros_like(y0), a, b, f0, y0])
    ymid = y0 + jnp.asarray(tab.c_mid, y0.dtype) @ k
    a = 2 * (f1 - f0) - 8 * (y1 + y0) + 16 * ymid
    b = 5 * f0 - 3 * f1 + 18 * y0 + 14 * y1 - 32 * ymid
    c = f1 - 4 * f0 - 11 * y0 - 5 * y1 + 16 * ymid
    return jnp.stack([a, b, c, f0, y0])


def _dense_eval(coeffs, t0, t1, t):
    theta = jnp.where(t1 == t0, 0.0, (t - t0) / jnp.where(t1 == t0, 1.0, t1 - t0))
    out = coeffs[0]
    for row in coeffs[1:]:
        out = out * theta + row
    return out


# ----------------------------------------------------------------------------
# Illinois regula falsi, one step at a time (the event's root finder)
# ----------------------------------------------------------------------------


class Bracket(NamedTuple):
    """Root-finder state: ``f(a) > 0 >= f(b)``.

    ``fa`` / ``fb`` are the values the secant uses (the Illinois rule halves
    the value kept at an end that stays twice in a row), ``fa_true`` is
    ``f(a)`` itself, ``side`` which end moved last (+1 a, -1 b, 0 none),
    ``k`` the secant steps taken.
    """

    a: jax.Array
    b: jax.Array
    fa: jax.Array
    fb: jax.Array
    fa_true: jax.Array
    side: jax.Array
    k: jax.Array


def bracket(a, b, fa, fb) -> Bracket:
    """A bracket from its two ends and their values (``fa > 0 >= fb``)."""
    return Bracket(a=a, b=b, fa=fa, fb=fb, fa_true=fa, side=jnp.asarray(0, jnp.int32), k=jnp.asarray(0, jnp.int32))


def secant_point(br: Bracket):
    """The next point to evaluate: the secant's zero, or the midpoint where that is not strictly inside."""
    denom = br.fa - br.fb
    c = jnp.where(denom != 0, (br.b * br.fa - br.a * br.fb) / jnp.where(denom != 0, denom, 1.0),
                  0.5 * (br.a + br.b))
    lo, hi = jnp.minimum(br.a, br.b), jnp.maximum(br.a, br.b)
    return jnp.where(jnp.isfinite(c) & (c > lo) & (c < hi), c, 0.5 * (br.a + br.b))


def secant_update(br: Bracket, c, fc) -> Bracket:
    """``c`` (with ``fc = f(c)``) replaces the end of its sign."""
    pos = fc > 0
    return Bracket(a=jnp.where(pos, c, br.a), b=jnp.where(pos, br.b, c),
                   fa=jnp.where(pos, fc, jnp.where(br.side == -1, 0.5 * br.fa, br.fa)),
                   fb=jnp.where(pos, jnp.where(br.side == 1, 0.5 * br.fb, br.fb), fc),
                   fa_true=jnp.where(pos, fc, br.fa_true), side=jnp.where(pos, 1, -1).astype(jnp.int32),
                   k=br.k + 1)


#: The root finder stops when the bracket is below ``_ROOT_ATOL + _ROOT_RTOL |b|`` (units of
#: arc length) or the positive end's value is at most ``_ROOT_FTOL`` (the margins are
#: normalised: phi's by epsilon, the obstacle's is a log).
_ROOT_RTOL, _ROOT_ATOL, _ROOT_FTOL = 1e-12, 1e-12, 1e-7


def secant_done(br: Bracket):
    small = jnp.abs(br.b - br.a) < _ROOT_ATOL + _ROOT_RTOL * jnp.abs(br.b)
    close = (br.fa_true >= 0) & (br.fa_true <= _ROOT_FTOL)
    return small | close | (br.fb == 0) | (br.k >= ROOT_MAX_ITERS)


def secant_root(br: Bracket):
    """The end of the final bracket on the safe side (``b`` only where ``f(b) == 0`` exactly)."""
    return jnp.where(br.fb == 0, br.b, br.a)


#: Scalars per vector of :func:`grouped_while_loop`'s carry (measured on the extension's state
#: machine: 8 ran a pendulum extension in 0.098 ms against 0.124 ms ungrouped, 4 in 0.104, 16
#: and 32 in 0.118; the clip's 1.72 against 1.94 ms; the book's 1.95 against 1.99 ms).
CARRY_GROUP = 8


def grouped_while_loop(cond_fun, body_fun, init, group: int = CARRY_GROUP):
    """:func:`jax.lax.while_loop` with the carry's scalars travelling in small vectors.

    The same loop, value for value (exact: float scalars in ``float64``
    vectors, integer and boolean ones in ``int32`` vectors, ``group`` to a
    vector; arrays as they are); ``cond_fun`` and ``body_fun`` see and return
    the carry's own structure. Why: XLA:CPU gives every carried buffer of a
    loop body its own fusion (and often a copy) per iteration, and the
    extension's state machine carries ~50 scalars; in vectors of 8 its loop
    body runs ~20 % faster on the pendulum (XLA does not fuse one vector of
    all of them: a concatenation of that many operands stays unfused).
    """
    leaves, treedef = jax.tree.flatten(init)
    dtypes = [jnp.result_type(x) for x in leaves]
    floating = [jnp.issubdtype(dt, jnp.floating) for dt in dtypes]
    groups = []
    for kind in (True, False):
        idx = [i for i, x in enumerate(leaves) if jnp.shape(x) == () and floating[i] == kind]
        groups += [idx[j:j + group] for j in range(0, len(idx), group)]
    grouped = {i for g in groups for i in g}
    rest = [i for i in range(len(leaves)) if i not in grouped]

    def pack(tree):
        xs = jax.tree.leaves(tree)
        vecs = [jnp.stack([jnp.asarray(xs[i]).astype(jnp.float64 if floating[g[0]] else jnp.int32) for i in g])
                for g in groups]
        return vecs, [xs[i] for i in rest]

    def unpack(packed):
        vecs, others = packed
        xs = [None] * len(leaves)
        for g, vec in zip(groups, vecs):
            for k, i in enumerate(g):
                xs[i] = vec[k] != 0 if dtypes[i] == jnp.bool_ else vec[k].astype(dtypes[i])
        for i, x in zip(rest, others):
            xs[i] = x
        return jax.tree.unflatten(treedef, xs)

    out = jax.lax.while_loop(lambda v: cond_fun(unpack(v)), lambda v: pack(body_fun(unpack(v))), pack(init))
    return unpack(out)


def extend(W3, params, z0, u0, d, ep: ExtendParams, cfg: ExtendConfig = ExtendConfig(),
           *, use_epsilon: bool = True, use_box: bool = True) -> ExtendResult:
    """Extend one node ``(z0, u0)`` along unit control direction ``d``.

    Pure and traceable: call it under ``jit``; batch it with ``vmap``.
    ``use_epsilon=False`` disables the ``phi = epsilon`` stop and
    ``use_box=False`` the control-box stop (used by the rollout, which follows a
    given control segment of length ``ep.max_length``).
    """
    if cfg.solver not in SOLVERS:
        raise ValueError(f"unknown solver {cfg.solver!r}; one of {sorted(SOLVERS)}")
    tab = SOLVERS[cfg.solver]
    S = len(tab.c)
    n = z0.shape[0]
    dt = z0.dtype
    A, B, E, Cs = (jnp.asarray(x, dt) for x in (tab.A, tab.b, tab.b_error, tab.c))
    look_band = _LOG_LOOKAHEAD  # read when traced (tests switch the gate off)
    lam = ep.log_lambda
    eta = ep.eta

    t_box = _box_exit_length(u0, d, ep.u_low, ep.u_high) if use_box else jnp.inf
    t1 = jnp.minimum(ep.max_length, t_box)
    hit_box = t_box <= ep.max_length
    nonzero = t1 > 0
    t1s = jnp.where(nonzero, t1, 1.0)  # a valid interval for the zero-length case
    # a step proposed to end within ~100 ulp of t1 ends at t1 (no sliver of a last step)
    t1_floor = t1s - 100 * jnp.finfo(dt).eps * jnp.abs(t1s)
    atol = jnp.asarray(ep.atol, dt)
    atol_vec = jnp.concatenate([jnp.full((n,), atol), jnp.maximum(atol, ep.phi_atol)[None]])
    m_clear = lam + look_band
    n_polish = cfg.polish_iters + 2
    zero = jnp.zeros((), dt)
    # every path through the machine ends: a bound on its evaluations, for safety only
    cap = (S + 1) * cfg.max_steps + 2 * (ROOT_MAX_ITERS + 1) + 3 * (n_polish + POLISH_EXTRA) + 4

    def phi_margin(phi):
        return (ep.epsilon - phi) / ep.epsilon if use_epsilon else jnp.asarray(jnp.inf, dt)

    def evaluate(z, t):
        """Everything one iteration needs at ``(z, u0 + t d)``, from one Hessian and one factor."""
        loc = _d.directional_hessian(W3, z, u0 + t * d, d, params)   # Wuu only as Wuu d
        L, pd = _la.cholesky(loc.Wzz)
        sol = _la.cho_solve(L, jnp.stack([loc.Wzu @ d, loc.Wz], axis=1))
        zdot = -(sol[:, 0] + eta * sol[:, 1])
        phidot = _d.safe_norm(loc.Wuu_d - loc.Wzu.T @ sol[:, 0])
        # Where W's own derivatives are non-finite the field is zero, so that the solver
        # steps on and the obstacle margin (negative there) locates the edge of that
        # region. A merely indefinite Wzz (past a fold) still gives NaN, so such steps
        # are rejected and the fold is located on an uncontaminated dense output.
        f = jnp.where(_finite_local(loc), jnp.concatenate([zdot, phidot[None]]), 0.0)
        logdet = _la.logdet_from_cholesky(L, pd, _d.LOGDET_NOT_PD)
        # only what the transition reads: the carried Hessian blocks would be copied every stage
        finite_z = jnp.all(jnp.isfinite(loc.Wz)) & jnp.all(jnp.isfinite(loc.Wzz))
        # dz*/du: a separate solve, so that the ODE's own arithmetic is the same with or without it
        J = -_la.cho_solve(L, loc.Wzu) if cfg.sensitivity else None
        return _Eval(W=loc.W, Wz=loc.Wz, Wu=loc.Wu, finite_z=finite_z, J=J), f, sol[:, 1], logdet

    def put(c, mask, **kw):
        def sel(new, old):
            return jnp.where(mask, new, old).astype(old.dtype)
        return {**c, **{k: jax.tree.map(sel, v, c[k]) for k, v in kw.items()}}

    def polish_setup(t_end, y_end, event, ok):
        """The fields of the carry that start the polish at ``(t_end, y_end)``."""
        ev_phi = event & (phi_margin(y_end[n]) <= 1e-6)  # phi lands within 1e-7 (relative) below epsilon
        ev_obs = event & ~ev_phi
        margin = 1e-12 + 1e-12 * t_end  # the root finder's bracket
        return dict(t_end=t_end, y_end=y_end, ev_phi=ev_phi, ev_obs=ev_obs, ok=ok,
                    pi=jnp.where(ev_obs | ~ok, 0, 1),  # pass 0 only after an obstacle event or a failed solve
                    z_pol=y_end[:n], nt_pol=jnp.zeros_like(z0), res=jnp.inf, t_at=t_end, alpha=1.0,
                    t_ahead=t_end + 2.0 * margin + 1e-9 * t1s,
                    t_back=jnp.maximum(t_end - 4.0 * margin - 1e-9 * t1s, 0.0))

    def phi_root(coef, ta, tb, mask, br: Bracket):
        """Root of the phi margin alone on a clear step's dense output: no evaluation of ``W``."""
        br = br._replace(k=jnp.where(mask, br.k, ROOT_MAX_ITERS).astype(jnp.int32))

        def body(b):
            t = secant_point(b)
            new = secant_update(b, t, phi_margin(_dense_eval(coef, ta, tb, t)[n]))
            return jax.tree.map(lambda p, q: jnp.where(secant_done(b), q, p), new, b)

        # batch-wide: the loop runs while any lane's bracket is open (a done lane is unchanged),
        # instead of vmap's select of every carried value by each lane's own predicate
        return jax.lax.while_loop(lambda b: unvmap_any(~secant_done(b)), body, br)

    def body(c):
        """Evaluate, then move every lane on. A step's inner stages only store their stage, so
        they run back to back in an inner loop whose carry is just the stages; the loop exits
        at the first evaluation that needs the whole transition (a step's last stage, a NaN
        stage, a look-ahead, a root-finder candidate, a polish step). It holds the program's
        one call site of the potential's derivatives."""
        mode = c["mode"]
        t0, tn = c["t"], c["tn"]
        h = tn - t0
        y_rc = _dense_eval(c["coef"], c["ta"], c["tb"], c["rc"])
        modes = [mode == _INIT, mode == _STAGE, mode == _LOOK, mode == _ROOT]
        z_other = c["z_pol"] - c["alpha"] * c["nt_pol"]
        t_other = jnp.where(c["pi"] == 0, c["t_ahead"], c["t_at"])

        def inner(s):
            j, k, _, _, old, go = s
            zq = jnp.select(modes, [c["y"][:n], (c["y"] + A[j] @ k)[:n], c["look_z"], y_rc[:n]], z_other)
            tq = jnp.select(modes, [t0, t0 + Cs[j] * h, c["look_t"], c["rc"]], t_other)
            # under vmap the loop runs while any lane is inside a step: the others keep theirs
            ev = jax.tree.map(lambda p, q: jnp.where(go, p, q), evaluate(zq, tq), old)
            f = ev[1]
            on = go & (mode == _STAGE) & (j < S - 1) & jnp.all(jnp.isfinite(f))
            return (jnp.where(on, j + 1, j), jnp.where(on, k.at[j].set(h * f), k),
                    jnp.where(go, zq, s[2]), jnp.where(go, tq, s[3]), ev, on)

        ev0 = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(evaluate, z0, zero))
        # a do-while: every lane evaluates at least once (go starts true)
        j, k, zq, tq, ev, _ = jax.lax.while_loop(lambda s: unvmap_any(s[-1]), inner,
                                                 (c["j"], c["k"], z0, zero, ev0, jnp.asarray(True)))
        return transition({**c, "j": j, "k": k}, zq, tq, ev)

    def transition(c, zq, tq, ev):
        """Every lane's next state after evaluating ``ev`` at ``(zq, u0 + tq d)``."""
        mode = c["mode"]
        t0, tn, j = c["t"], c["tn"], c["j"]
        h = tn - t0
        y_rc = _dense_eval(c["coef"], c["ta"], c["tb"], c["rc"])
        loc, f, newton, logdet = ev
        near = logdet - lam < look_band
        m_init, m_stage, m_look, m_root = (mode == _INIT, mode == _STAGE, mode == _LOOK, mode == _ROOT)
        m_pol = mode == _POLISH
        ctx = c["look_ctx"]
        # The obstacle margin of a look-ahead, one Newton step closer to the manifold. Where the
        # Newton step itself lands where Wzz is not positive definite (a sharp contact
        # transition ahead, the state well clear of any fold), it says nothing about the state:
        # the state's own log det is kept.
        obs = jnp.where(m_look, jnp.where(logdet > _d.LOGDET_NOT_PD, logdet, c["look_ld0"]), logdet) - lam

        # -- a Runge-Kutta stage; after the last one (or a NaN one: the step is rejected
        # whatever the rest give) the step's error, acceptance and next size
        k = c["k"].at[j].set(h * f)
        bad = ~jnp.all(jnp.isfinite(f))
        step_over = m_stage & (bad | (j == S - 1))
        y0 = c["y"]
        y1 = jnp.where(bad, jnp.nan, y0 + B @ k)
        err = jnp.where(bad, jnp.inf, E @ k)
        y1_safe = jnp.where(jnp.any(jnp.isnan(y1)), y0, y1)
        scale = atol_vec + ep.rtol * jnp.maximum(jnp.abs(y0), jnp.abs(y1_safe))
        err = jnp.where(jnp.isnan(err), jnp.inf, err)
        scaled = jnp.sqrt(jnp.mean((err / scale) ** 2))
        keep = scaled < 1
        factor = jnp.clip(_SAFETY * (1.0 / scaled) ** (1.0 / tab.error_order),
                          jnp.where(keep, 1.0, _FACTOR_MIN), jnp.where(keep, _FACTOR_MAX, _SAFETY))
        t_next = jnp.minimum(jnp.where(keep, tn, t0), t1s)
        tn_next = t_next + h * factor
        tn_next = jnp.where(tn_next > t1_floor, jnp.where(keep, t1s, t_next + 0.5 * (t1s - t_next)), tn_next)
        stalled = ~keep & ~(jnp.all(jnp.isfinite(y1)) & jnp.all(jnp.isfinite(err)))
        nsteps = c["nsteps"] + step_over
        stalls = c["stalls"] + (step_over & stalled)
        accepted = step_over & keep
        rejected = step_over & ~keep
        fail = rejected & ((nsteps >= cfg.max_steps) | (stalls >= ep.stall_rejections))
        c = put(c, m_stage, k=k, j=j + 1)
        c = put(c, step_over, nsteps=nsteps, stalls=stalls, tn=tn_next)
        c = put(c, accepted, coef=_dense_coeffs(tab, y0, y1_safe, k), ta=t0, tb=tn, t=t_next, y=y1_safe, m1=logdet,
                y_a=y0)
        c = put(c, accepted | m_init, f0=f)

        # -- an accepted step's end (from its last stage, or its look-ahead): an event, or on
        step_end = (m_look & (ctx == _AT_STEP_END)) | (accepted & ~near)
        g_new = jnp.minimum(phi_margin(c["y"][n]), obs)
        event = step_end & (c["g"] > 0) & (g_new <= 0)
        clear = (c["m"] >= m_clear) & (c["m1"] >= m_clear)
        br = bracket(c["ta"], c["tb"], c["g"], g_new)
        # an event on a clear step is phi's: its root on the dense output alone
        br = jax.tree.map(lambda p, q: jnp.where(clear, p, q), phi_root(c["coef"], c["ta"], c["tb"], event & clear, br), br)
        go_on = step_end & ~event
        at_end = c["t"] >= t1s
        out_of_steps = c["nsteps"] >= cfg.max_steps
        # -- a root-finder candidate on the event step's dense output (or its look-ahead)
        at_c = (m_root & ~near) | (m_look & (ctx == _AT_ROOT))
        br_c = secant_update(c["br"], c["rc"], jnp.minimum(phi_margin(y_rc[n]), obs))
        br = jax.tree.map(lambda p, q: jnp.where(event, p, q), br, br_c)
        secant = event | at_c
        found = secant & secant_done(br)
        t_root = secant_root(br)

        # -- where each lane goes next
        start_g = m_init | (m_look & (ctx == _AT_START))
        to_look = near & (m_init | accepted | m_root)
        finish = fail | (go_on & (at_end | out_of_steps)) | found
        start = (start_g & ~to_look) | (rejected & ~fail) | (go_on & ~at_end & ~out_of_steps)
        c = put(c, start_g & ~to_look, g=jnp.minimum(phi_margin(c["y"][n]), obs))
        c = put(c, go_on, g=g_new, m=c["m1"])
        c = put(c, m_init, m=logdet)
        c = put(c, to_look, look_z=zq - newton, look_t=tq, look_ld0=logdet,
                look_ctx=jnp.where(m_init, _AT_START, jnp.where(m_root, _AT_ROOT, _AT_STEP_END)))
        c = put(c, secant & ~found, br=br, rc=secant_point(br))
        # the other rows are zeroed: a NaN row of a rejected step would poison the next stages (0 * NaN)
        c = put(c, start, j=1, k=jnp.zeros_like(c["k"]).at[0].set((c["tn"] - c["t"]) * c["f0"]))
        c = put(c, finish, **polish_setup(jnp.where(found, t_root, c["t"]),
                                          jnp.where(found, _dense_eval(c["coef"], c["ta"], c["tb"], t_root), c["y"]),
                                          found, found | at_end))

        # -- the polish: pass 0 looks just past the end for non-finite derivatives (the node
        # then steps back past the root finder's bracket, to the last finite state); pass 1
        # takes the end state as it is; later passes are guarded Newton steps, each kept only
        # if it lowers max|Wz| and stays finite, a refused one halved for the next pass.
        i = c["pi"]
        finite_t = loc.finite_z
        r_t = _residual(loc.Wz)
        c = put(c, m_pol & (i == 0), ahead=finite_t,
                t_at=jnp.where(finite_t & c["ok"], c["t_end"], c["t_back"]))
        # after an obstacle event, a failed solve or a fall back, a step must also keep the state
        # stable (det Wzz above lambda): Newton's method near a fold is drawn to the unstable branch
        stable_t = logdet > lam - OBSTACLE_SLACK
        take = m_pol & ((i == 1) | ((i > 1) & (r_t < c["res"]) & jnp.all(jnp.isfinite(zq)) & finite_t
                                    & (stable_t | ~(c["ev_obs"] | ~c["ok"] | (c["fb"] > 0)))))
        c = put(c, take, z_pol=zq, W_pol=loc.W, Wu_pol=loc.Wu, nt_pol=newton, ld_pol=logdet, res=r_t)
        if cfg.sensitivity:
            c = put(c, take, J_pol=loc.J)
        pi = i + 1
        more = (pi < n_polish) | ((pi < n_polish + POLISH_EXTRA) & (c["res"] > ep.res_tol))
        # the start node (fall back 2) is on the manifold already: one evaluation, no Newton step
        more = more & (c["fb"] < 2)
        # A polished state off the manifold or past lambda is not stored: the polish starts again
        # (at pass 1, which takes its state as it is) from the start of the last accepted step
        # (fall back 1), then from the extension's start node itself (fall back 2, on the manifold
        # and stable as every node the planner extends). Few fields, so that the loop's every
        # iteration stays cheap.
        trusted = (c["res"] <= ep.res_tol) & (c["ld_pol"] > lam - OBSTACLE_SLACK)
        again = m_pol & ~more & ~trusted & (c["fb"] < 2)
        fb_y = jnp.where(c["fb"] == 0, c["y_a"], y_init)
        c = put(c, m_pol, alpha=jnp.where(take | (i < 1), 1.0, 0.5 * c["alpha"]), pi=jnp.where(again, 1, pi))
        c = put(c, again, fb=c["fb"] + 1, t_at=jnp.where(c["fb"] == 0, c["ta"], zero), y_end=fb_y,
                z_pol=fb_y[:n], nt_pol=jnp.zeros_like(z0))
        more = more | again

        new_mode = jnp.select(
            [m_pol, finish, to_look, secant, start, m_stage],
            [jnp.where(more, _POLISH, _DONE), _POLISH, _LOOK, _ROOT, _STAGE, _STAGE], mode)
        # a lane at the (never reached) evaluation cap stops where it is
        new_mode = jnp.where(c["iters"] + 1 >= cap, _DONE, new_mode)
        return {**c, "mode": new_mode.astype(jnp.int32), "iters": c["iters"] + 1}

    y_init = jnp.concatenate([z0, jnp.zeros((1,), dt)])
    c = dict(
        mode=jnp.int32(_INIT), iters=jnp.int32(0), j=jnp.int32(1),
        t=zero, tn=t1s / 8.0, y=y_init, y_a=y_init, k=jnp.zeros((S, n + 1), dt), f0=jnp.zeros((n + 1,), dt),
        m=zero, m1=zero, g=jnp.ones((), dt), nsteps=jnp.int32(0), stalls=zero,
        coef=jnp.zeros((5, n + 1), dt), ta=zero, tb=zero, rc=zero,
        br=bracket(zero, zero, zero, zero),
        look_z=jnp.zeros_like(z0), look_t=zero, look_ld0=zero, look_ctx=jnp.int32(0),
        t_end=zero, y_end=y_init, ev_phi=jnp.asarray(False), ev_obs=jnp.asarray(False), ok=jnp.asarray(True),
        pi=jnp.int32(0), z_pol=z0, nt_pol=jnp.zeros_like(z0), W_pol=zero, Wu_pol=jnp.zeros_like(u0), ld_pol=zero,
        res=jnp.asarray(jnp.inf, dt), t_at=zero, alpha=jnp.ones((), dt), ahead=jnp.asarray(True),
        t_ahead=zero, t_back=zero, fb=jnp.int32(0),
    )
    if cfg.sensitivity:
        c["J_pol"] = jnp.zeros((n, u0.shape[0]), dt)
    # a zero-length extension (the start on the box's edge, heading out) is only polished
    c = put(c, ~nonzero, mode=_POLISH, **polish_setup(zero, y_init, jnp.asarray(False), jnp.asarray(True)))
    # Batch-wide: under vmap the loop runs while any lane is not done. A done lane passes through
    # the body unchanged (every update is masked by its mode), so the loop needs no select of
    # each carried value by each lane's own predicate: a program half the size. Its ~50 scalars
    # travel in vectors of CARRY_GROUP (grouped_while_loop): the same values, a faster body.
    c = grouped_while_loop(lambda c: unvmap_any((c["mode"] != _DONE) & (c["iters"] < cap)), body, c)

    y_end, t_end = c["y_end"], c["t_at"]
    finite = jnp.all(jnp.isfinite(y_end)) & jnp.all(jnp.isfinite(c["z_pol"])) & jnp.isfinite(c["W_pol"])
    ok, ev_phi, ev_obs = c["ok"], c["ev_phi"], c["ev_obs"]
    St = Status
    status = jnp.where(
        ~finite | ~c["ahead"], St.NONFINITE,
        jnp.where(~ok, St.SOLVER_LIMIT,
                  jnp.where(ev_phi, St.REACHED_EPSILON,
                            jnp.where(ev_obs, St.HAPTIC_OBSTACLE,
                                      jnp.where(hit_box, St.LEFT_BOX, St.MAX_LENGTH))))).astype(jnp.int32)
    logdet = c["ld_pol"]
    dead = (status == St.HAPTIC_OBSTACLE) | (status == St.NONFINITE) | (status == St.SOLVER_LIMIT)
    dead = dead | (logdet <= lam) | ~(c["res"] <= ep.res_tol)
    return ExtendResult(
        z=c["z_pol"], u=u0 + t_end * d, phi=y_end[n], length=t_end, status=status, dead_end=dead,
        W=c["W_pol"], logdet=logdet, residual=c["res"], num_steps=c["nsteps"], force=-c["Wu_pol"],
        J=c["J_pol"] if cfg.sensitivity else None,
    )
