"""Task: one potential, a start, a control box, an optional goal.

A task is validated once, at construction: shapes, bounds, that ``W`` returns a
real float64 scalar that is finite at the start, and that the start can be
projected onto the equilibrium manifold and is stable there. Every later step
(the planner, the rollout, the plots) can then rely on these invariants.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from . import _derivatives as _d
from . import _xla
from ._equilibrium import newton_project
from ._settings import Settings

Array = jax.Array

#: Default relative haptic-obstacle threshold: ``lambda = LAMBDA_REL * det Wzz(start)``.
LAMBDA_REL = 1e-3
#: Default on-manifold tolerance: ``max|Wz| <= MANIFOLD_TOL * task.force_scale``.
MANIFOLD_TOL = 1e-8


# ----------------------------------------------------------------------------
# Potentials with and without parameters, normalised to W(z, u, params).
# Frozen dataclasses hash by the wrapped function, so two Tasks built from the
# same user function share every compiled program.
# ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _NoParams:
    fn: Callable

    def __call__(self, z, u, params):
        return self.fn(z, u)


@dataclasses.dataclass(frozen=True)
class _WithParams:
    fn: Callable

    def __call__(self, z, u, params):
        return self.fn(z, u, params)


def _positional_arity(fn) -> int | None:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return None
    n = 0
    for p in sig.parameters.values():
        if p.kind is p.VAR_POSITIONAL:
            return None
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty:
            n += 1
    return n


def z_indices(name: str, value, N: int) -> list:
    """``value`` as a list of distinct int indices into the ``N`` coordinates of ``z`` (``ValueError`` otherwise)."""
    a = np.asarray(value)
    if a.ndim != 1 or a.size == 0 or a.dtype.kind not in "iu":
        raise ValueError(f"{name} must be a non-empty sequence of int indices into z, got {value!r}")
    idx = [int(i) for i in a]
    if min(idx) < 0 or max(idx) >= N or len(set(idx)) != len(idx):
        raise ValueError(f"{name} must be distinct indices into the {N} coordinates of z, got {idx}")
    return idx


def _f64_vector(name: str, x) -> jnp.ndarray:
    arr = np.asarray(x)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 1 or arr.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return _device(arr)


def _call_jit(fn, params):
    """``fn(params)`` compiled once per function and parameter shapes (a task's start guess, evaluated
    once: compiled without LLVM's optimisation, :data:`hapticrrt_jax._xla.QUICK_OPTIONS`); inside a
    traced function, traced with it."""
    if isinstance(jnp.zeros(()), jax.core.Tracer):
        return fn(params)
    kernel, _ = _xla.compiled("z0", (fn,), fn, params, quick=True)
    return kernel(params)


def _device(x):
    """A float64 host value on the default device (``device_put``: no compiled conversion)."""
    return jax.device_put(np.asarray(x, dtype=np.float64))


# ----------------------------------------------------------------------------
# Goal
# ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Goal:
    """A target region on ``z`` and/or ``u``; planning stops when a node enters it.

    The region is a box: node ``(z, u)`` is in the goal when
    ``z_low <= z <= z_high`` and ``u_low <= u <= u_high`` coordinate-wise.
    Unconstrained coordinates have infinite bounds. Build it with
    :meth:`Goal.around` (target +- tolerance) or pass the bounds directly.

    ``predicate``, if given, is an extra condition ``predicate(z, u) -> bool``
    written in ``jax.numpy`` (traced inside the planner). A node is in the goal
    when it is in the box *and* the predicate holds.

    ``u_target``, when finite, is where the goal-biased samples of the planner
    go (defaults to the centre of a finite ``u`` box).
    """

    z_low: np.ndarray
    z_high: np.ndarray
    u_low: np.ndarray
    u_high: np.ndarray
    predicate: Callable | None = None

    @staticmethod
    def around(*, z=None, z_tol=None, u=None, u_tol=None, predicate=None,
               N: int | None = None, K: int | None = None) -> "Goal":
        """Goal ``|z_i - z[i]| <= z_tol[i]`` (and likewise for ``u``).

        ``z`` / ``u`` may contain NaN for coordinates left free. ``N`` / ``K``
        are only needed when one of ``z`` / ``u`` is omitted entirely; they are
        otherwise filled in by :class:`Task`.
        """

        def box(c, tol, n):
            if c is None:
                return (None, None) if n is None else (np.full(n, -np.inf), np.full(n, np.inf))
            c = np.atleast_1d(np.asarray(c, dtype=np.float64))
            if tol is None:
                raise ValueError("a goal target needs a tolerance")
            tol = np.broadcast_to(np.asarray(tol, dtype=np.float64), c.shape)
            if np.any(tol[np.isfinite(c)] < 0):
                raise ValueError("goal tolerances must be non-negative")
            lo = np.where(np.isfinite(c), c - tol, -np.inf)
            hi = np.where(np.isfinite(c), c + tol, np.inf)
            return lo, hi

        zl, zh = box(z, z_tol, N)
        ul, uh = box(u, u_tol, K)
        return Goal(z_low=zl, z_high=zh, u_low=ul, u_high=uh, predicate=predicate)

    def _completed(self, N: int, K: int) -> "Goal":
        def fill(lo, hi, n, what):
            if lo is None:
                return np.full(n, -np.inf), np.full(n, np.inf)
            lo = np.asarray(lo, dtype=np.float64)
            hi = np.asarray(hi, dtype=np.float64)
            if lo.shape != (n,) or hi.shape != (n,):
                raise ValueError(f"goal bounds on {what} must have shape ({n},), got {lo.shape}, {hi.shape}")
            if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
                raise ValueError(f"goal bounds on {what} must be ordered and not NaN")
            return lo, hi

        zl, zh = fill(self.z_low, self.z_high, N, "z")
        ul, uh = fill(self.u_low, self.u_high, K, "u")
        return Goal(zl, zh, ul, uh, self.predicate)

    @property
    def u_target(self) -> np.ndarray:
        finite = np.isfinite(self.u_low) & np.isfinite(self.u_high)
        return np.where(finite, 0.5 * (np.where(finite, self.u_low, 0.0) + np.where(finite, self.u_high, 0.0)),
                        np.nan)

    def contains(self, z, u, xp=jnp):
        """True where ``(z, u)`` is in the goal (traceable, works under vmap).

        ``xp``: the array module of the box test (``numpy`` on host values: no compiled
        kernels; the predicate, if any, is the task's own function either way)."""
        inside = (
            xp.all(z >= self.z_low) & xp.all(z <= self.z_high)
            & xp.all(u >= self.u_low) & xp.all(u <= self.u_high)
        )
        if self.predicate is not None:
            inside = inside & xp.asarray(self.predicate(jnp.asarray(z), jnp.asarray(u)), dtype=bool)
        return inside

    def distance(self, z, u, xp=jnp):
        """Distance to the goal box, each coordinate scaled by the box's half-width.

        Zero inside the box (the predicate is ignored). Coordinates with an
        unbounded side contribute only through their bounded side, in units of
        that coordinate. Used as the goal term of trajectory costs. ``xp``: the
        array module, as :meth:`contains`'s (``numpy`` on host values).
        """
        return box_distance(z, u, self.z_low, self.z_high, self.u_low, self.u_high, xp=xp)

    def describe(self) -> dict:
        return {
            "z_low": self.z_low.tolist(), "z_high": self.z_high.tolist(),
            "u_low": self.u_low.tolist(), "u_high": self.u_high.tolist(),
            "predicate": None if self.predicate is None else getattr(self.predicate, "__name__", "predicate"),
        }


def box_sq_distance(x, lo, hi, scale=None, xp=jnp):
    """Squared distance of ``x`` to the box ``[lo, hi]``, each coordinate in units of its half-width.

    Bounds are NumPy or traced arrays, ``+-inf`` for no bound; a coordinate
    with an unbounded side counts in its own units. ``scale``: the units of
    each coordinate instead (same shape as the bounds). ``xp``: the array module
    (``numpy`` for host values: eager ``jax.numpy`` would compile a kernel per operation).
    """
    lo, hi = xp.asarray(lo), xp.asarray(hi)
    f_lo, f_hi = xp.isfinite(lo), xp.isfinite(hi)
    lo0, hi0 = xp.where(f_lo, lo, 0.0), xp.where(f_hi, hi, 0.0)
    half = xp.where(f_lo & f_hi & (hi > lo), 0.5 * (hi0 - lo0), 1.0) if scale is None else scale
    below = xp.where(f_lo, xp.maximum(lo0 - x, 0.0), 0.0)
    above = xp.where(f_hi, xp.maximum(x - hi0, 0.0), 0.0)
    return xp.sum(((below + above) / half) ** 2, axis=-1)


def box_distance(z, u, z_low, z_high, u_low, u_high, xp=jnp):
    """:meth:`Goal.distance` for bounds given as arrays (NumPy or traced; ``+-inf`` for no bound)."""
    return xp.sqrt(box_sq_distance(z, z_low, z_high, xp=xp) + box_sq_distance(u, u_low, u_high, xp=xp))


# ----------------------------------------------------------------------------
# Task
# ----------------------------------------------------------------------------


class Task:
    """A quasi-static manipulation task: one potential and its setting.

    Parameters
    ----------
    potential : callable
        ``W(z, u)`` or, when ``params`` is given, ``W(z, u, params)``: a scalar
        energy written in ``jax.numpy``. ``params`` is any pytree of arrays; it is
        a traced argument of every compiled program, so one compilation serves a
        whole parameter sweep (e.g. a mass).
    z0 : array (N,) or callable
        Approximate start state; projected onto ``Wz = 0`` at ``u0`` by Newton's
        method. The projected start is ``task.z0``. A callable ``z0(params) ->
        (N,)`` (``jax.numpy``) is evaluated at the start check, not when the
        task is built: a start guess that takes a search (the clip's proxies)
        then costs nothing until the task is used, and follows ``params`` in
        :meth:`with_params` and :func:`~hapticrrt_jax.plan_many`.
    u0 : array (K,)
        Start control, inside ``[u_low, u_high]``.
    u_low, u_high : array (K,)
        Control box (sampling region of the planner; the tree never leaves it).
    goal : Goal, callable or None
        Where planning stops: a :class:`Goal` region, or a predicate
        ``goal(z, u) -> bool`` (``jax.numpy``), or None (grow the whole tree).
    params : pytree or None
        Passed as third argument to ``potential``.
    haptic_threshold : float or None
        ``lambda`` of the haptic-obstacle test ``det Wzz <= lambda``. Default:
        ``1e-3 * det Wzz(start)`` (units vary between tasks, a relative
        threshold does not).
    force_scale : float or None
        Scale of generalised forces, used only for the on-manifold criterion
        ``max_i |Wz_i| <= 1e-8 * force_scale``. Default:
        ``||Wzu(start)||_F * ||u_high - u_low||_2`` (the change of force on the
        objects that moving the control across the box causes, to first order),
        or ``||Wzz(start)||_F`` times one unit of z if that is zero.
    name : str
        Label used in summaries and saved files.
    settings : Settings or None
        The task's planner settings (:class:`~hapticrrt_jax.Settings`; default
        ``Settings()``): what :func:`plan` uses unless given others. Its
        ``max_nodes`` is the task's node budget (the default of ``plan``'s
        ``max_nodes`` and of ``hapticrrt plan --nodes``).
    dmp_bbo : mapping or None
        Defaults for :func:`hapticrrt_jax.baselines.dmp_bbo.optimize`'s keywords
        (explicit keywords take precedence), e.g. ``{"epsilon": 0.5}`` to keep
        the baseline's cost weights where it was tuned when the planner's own
        ``epsilon`` changes.
    newton_iters : int
        Newton iterations allowed to project ``z0`` (default 50).
    z_names, u_names : sequence of str or None
        Axis labels with units, e.g. ``["angle (rad)"]``, used by plots.
    branch_z : sequence of int or None
        The coordinates of ``z`` that tell branches of the manifold apart
        (:func:`~hapticrrt_jax.branches`); default all. Leave out internal
        states such as contact proxies.

    Raises
    ------
    ValueError
        Wrong shapes, unordered bounds, ``u0`` outside the box, a ``W`` that is
        not a real scalar or is not finite at the start, a start that does not
        converge onto the manifold, or a start that is not stable (``Wzz`` not
        positive definite, or ``det Wzz <= haptic_threshold``). The message says which.
    """

    def __init__(self, potential: Callable, z0, u0, u_low, u_high, goal=None, params=None,
                 *, haptic_threshold: float | None = None, force_scale: float | None = None,
                 name: str = "task", settings: Settings | None = None, dmp_bbo: Mapping[str, Any] | None = None,
                 newton_iters: int = 50, z_names=None, u_names=None, branch_z=None):
        if not callable(potential):
            raise TypeError("potential must be a callable W(z, u) or W(z, u, params)")
        arity = _positional_arity(potential)
        if params is None:
            if arity is not None and arity > 2:
                raise ValueError(
                    f"potential takes {arity} required positional arguments but params is None; "
                    "pass params=... or write W(z, u)")
            W3 = _NoParams(potential)
        else:
            if arity is not None and arity < 3:
                raise ValueError("params were given but the potential takes only (z, u); "
                                 "write W(z, u, params)")
            W3 = _WithParams(potential)
        # device_put of float64 host arrays: jnp.asarray would compile a conversion per shape
        params = jax.tree_util.tree_map(lambda x: _device(x) if np.asarray(x).dtype.kind in "fiu" else x, params)

        explicit_threshold, explicit_force_scale = haptic_threshold, force_scale
        z0_fn = z0 if callable(z0) else None
        if z0_fn is not None:
            try:
                z0 = jax.eval_shape(z0_fn, params)   # traced, not compiled
            except Exception as exc:  # noqa: BLE001 - re-raised with context
                raise ValueError(f"evaluating z0(params) failed: {type(exc).__name__}: {exc}") from exc
            if getattr(z0, "ndim", None) != 1 or z0.shape[0] == 0 or not jnp.issubdtype(z0.dtype, jnp.floating):
                raise ValueError(f"z0(params) must return a non-empty 1-D float array, got "
                                 f"{getattr(z0, 'shape', type(z0))}")
            z0 = jax.ShapeDtypeStruct(z0.shape, jnp.float64)
        else:
            z0 = _f64_vector("z0", z0)
        u0 = _f64_vector("u0", u0)
        u_low = _f64_vector("u_low", u_low)
        u_high = _f64_vector("u_high", u_high)
        K = u0.shape[0]
        N = z0.shape[0]
        if u_low.shape != (K,) or u_high.shape != (K,):
            raise ValueError(f"u_low and u_high must have the shape of u0 ({K},), "
                             f"got {u_low.shape} and {u_high.shape}")
        if not np.all(np.asarray(u_low) < np.asarray(u_high)):
            raise ValueError(f"control bounds must satisfy u_low < u_high, got u_low={np.asarray(u_low)}, "
                             f"u_high={np.asarray(u_high)}")
        if not np.all((np.asarray(u0) >= np.asarray(u_low)) & (np.asarray(u0) <= np.asarray(u_high))):
            raise ValueError(f"u0={np.asarray(u0)} is outside the control box")

        # W must be a real float64 scalar.
        try:
            out = jax.eval_shape(W3, z0, u0, params)
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise ValueError(f"evaluating W(z0, u0) failed: {type(exc).__name__}: {exc}") from exc
        if not hasattr(out, "shape") or out.shape != ():
            raise ValueError(f"W must return a scalar, got shape {getattr(out, 'shape', type(out))}")
        if not jnp.issubdtype(out.dtype, jnp.floating):
            raise ValueError(f"W must return a real floating-point scalar, got dtype {out.dtype}")
        if out.dtype != jnp.float64:
            raise ValueError(f"W returned {out.dtype}; hapticrrt_jax computes in float64 only "
                             "(do not cast inside the potential)")
        if goal is not None and not isinstance(goal, Goal):
            if callable(goal):
                goal = Goal(None, None, None, None, predicate=goal)
            else:
                raise TypeError("goal must be a Goal, a callable predicate(z, u) or None")
        if goal is not None:
            goal = goal._completed(N, K)
            try:
                gout = jax.eval_shape(goal.contains, z0, u0)
            except Exception as exc:  # noqa: BLE001
                raise ValueError(f"evaluating the goal predicate failed: {exc}") from exc
            if gout.shape != ():
                raise ValueError(f"the goal predicate must return a scalar, got shape {gout.shape}")

        self.potential = potential
        self.W3 = W3
        self.params = params
        self._z0_fn = z0_fn
        self._z0_given = None if z0_fn is not None else z0
        self.u0 = u0
        self.u_low = u_low
        self.u_high = u_high
        self.goal = goal
        self._explicit = (explicit_threshold, explicit_force_scale)
        self._start = None  # the start check's results, computed on first use (see check())
        self.name = str(name)
        if settings is None:
            settings = Settings()
        if not isinstance(settings, Settings):
            raise TypeError(f"settings must be a hapticrrt_jax.Settings, got {type(settings).__name__}")
        self.settings = settings
        if dmp_bbo is not None and not isinstance(dmp_bbo, Mapping):
            raise TypeError(f"dmp_bbo must be a mapping of optimize() keywords, got {type(dmp_bbo).__name__}")
        self.dmp_bbo = dict(dmp_bbo or {})
        self.newton_iters = int(newton_iters)
        for what, names, n in (("z_names", z_names, N), ("u_names", u_names, K)):
            if names is not None and len(names) != n:
                raise ValueError(f"{what} must have {n} entries, got {len(names)}")
        self.z_names = None if z_names is None else [str(x) for x in z_names]
        self.u_names = None if u_names is None else [str(x) for x in u_names]
        self.branch_z = None if branch_z is None else z_indices("branch_z", branch_z, N)
        self._init_kwargs = dict(potential=potential, z0=z0 if z0_fn is None else z0_fn, u0=u0, u_low=u_low, u_high=u_high,
                                 goal=goal, params=params, haptic_threshold=explicit_threshold,
                                 force_scale=explicit_force_scale, name=name, settings=settings, dmp_bbo=dmp_bbo,
                                 newton_iters=newton_iters, z_names=z_names, u_names=u_names,
                                 branch_z=branch_z)

    # -- shapes -------------------------------------------------------------
    @property
    def N(self) -> int:
        """Dimension of the object state ``z`` (the start guess's: reading it runs no start check)."""
        return int(self.z0_given.shape[0])

    @property
    def checked(self) -> bool:
        """Whether the start check has run (:meth:`check`)."""
        return self._start is not None

    @property
    def K(self) -> int:
        """Dimension of the control ``u``."""
        return int(self.u0.shape[0])

    # -- the start check, on first use -------------------------------------
    def check(self) -> "Task":
        """Run the start check now (it runs on first use otherwise); returns the task.

        Projects ``z0`` onto the manifold at ``u0`` (guarded Newton steps) and
        checks that the start is finite, converged (``max|Wz| <= 1e-8 *
        force_scale``) and stable (``Wzz`` positive definite, ``det Wzz >
        haptic_threshold``); derives the default ``haptic_threshold`` and
        ``force_scale``. Constructing a task compiles nothing: this check
        evaluates ``W``'s derivatives with one small compiled program
        (:func:`hapticrrt_jax.derivatives`'), the first time any of
        ``z0``, ``haptic_threshold``, ``force_scale``, ``W_start``,
        ``logdet_start``, ``G_start`` is read, or ``plan`` is called.

        Raises
        ------
        ValueError
            The start is not finite, does not converge, or is not stable.
        """
        if self._start is None:
            args = (self.W3, self.z0_given, self.u0, self.u_low, self.u_high, self.params, self.newton_iters,
                    *self._explicit)
            if isinstance(jnp.zeros(()), jax.core.Tracer):
                # first read inside a traced function: evaluate the check eagerly there (slower)
                with jax.ensure_compile_time_eval():
                    self._start = _start_check(*args, compiled=False)
            else:
                self._start = _start_check(*args)
        return self

    @property
    def z0_given(self):
        """``(N,)`` the start guess as given (a callable ``z0`` evaluated for ``params``: a small program)."""
        if self._z0_given is None:
            self._z0_given = _f64_vector("z0(params)", _call_jit(self._z0_fn, self.params))
        return self._z0_given

    @property
    def z0(self):
        """``(N,)`` the start state projected onto the manifold at ``u0``."""
        return self.check()._start["z0"]

    @property
    def haptic_threshold(self) -> float:
        """``lambda`` of the haptic-obstacle test ``det Wzz <= lambda``."""
        return self.check()._start["haptic_threshold"]

    @property
    def force_scale(self) -> float:
        """Scale of generalised forces for the on-manifold criterion (units of W per unit of z)."""
        return self.check()._start["force_scale"]

    @property
    def W_start(self) -> float:
        """``W`` at the projected start."""
        return self.check()._start["W"]

    @property
    def logdet_start(self) -> float:
        """``log det Wzz`` at the projected start."""
        return self.check()._start["logdet"]

    @property
    def G_start(self) -> np.ndarray:
        """``(K, K)`` haptic matrix at the projected start."""
        return self.check()._start["G"]

    @property
    def J_start(self) -> np.ndarray:
        """``(N, K)`` sensitivity ``dz*/du = -Wzz^-1 Wzu`` of the equilibrium at the projected start."""
        return self.check()._start["J"]

    # -- derived copies -------------------------------------------------------
    def replace(self, **changes) -> "Task":
        """A new, re-validated Task with some constructor arguments changed.

        A haptic threshold or force scale that was derived from the old start
        (not given explicitly) is derived again for the new one.
        """
        kw = dict(self._init_kwargs)
        kw.update(changes)
        return Task(**kw)

    def with_params(self, **updates) -> "Task":
        """Copy with entries of a dict ``params`` changed, e.g. ``task.with_params(m=0.5)``."""
        if not isinstance(self.params, Mapping):
            raise TypeError("with_params needs a dict of params; use replace(params=...)")
        p = dict(self.params)
        unknown = set(updates) - set(p)
        if unknown:
            raise KeyError(f"unknown params {sorted(unknown)}; known: {sorted(p)}")
        p.update(updates)
        return self.replace(params=p)

    # -- local quantities, bound to this task ---------------------------------
    def W(self, z, u):
        """The potential at ``(z, u)``."""
        z, u = _d.as_points(self, z, u)
        return self.W3(z, u, self.params)

    def derivatives(self, z, u):
        """See :func:`hapticrrt_jax.derivatives`."""
        return _d.derivatives(self, z, u)

    def Wz(self, z, u):
        """See :func:`hapticrrt_jax.Wz`."""
        return _d.Wz(self, z, u)

    def haptic_matrix(self, z, u):
        """See :func:`hapticrrt_jax.haptic_matrix`."""
        return _d.haptic_matrix(self, z, u)

    def haptic_metric(self, z, u):
        """See :func:`hapticrrt_jax.haptic_metric`."""
        return _d.haptic_metric(self, z, u)

    def control_force(self, z, u):
        """See :func:`hapticrrt_jax.control_force`."""
        return _d.control_force(self, z, u)

    def is_stable(self, z, u, lam=None):
        """See :func:`hapticrrt_jax.is_stable`."""
        return _d.is_stable(self, z, u, lam)

    def on_manifold(self, z, u, tol: float = MANIFOLD_TOL):
        """True iff ``max_i |Wz_i| <= tol * force_scale`` at ``(z, u)``."""
        return jnp.max(jnp.abs(self.Wz(z, u))) <= tol * self.force_scale

    def equilibrium(self, u, z_guess=None, iters: int = 50):
        """Equilibrium near ``z_guess`` (default: the start) at control ``u``.

        Returns ``(z, residual)``; check stability with :meth:`is_stable`.
        """
        z_guess = self.z0 if z_guess is None else z_guess
        z, u = _d.as_points(self, z_guess, u)
        return _project_jit(self.W3, z, u, self.params, iters)

    def describe(self) -> dict:
        """JSON-serialisable description (saved with every result)."""
        return {
            "name": self.name, "N": self.N, "K": self.K,
            "z_names": self.z_names, "u_names": self.u_names, "branch_z": self.branch_z,
            "z0": np.asarray(self.z0).tolist(), "u0": np.asarray(self.u0).tolist(),
            "u_low": np.asarray(self.u_low).tolist(), "u_high": np.asarray(self.u_high).tolist(),
            "haptic_threshold": self.haptic_threshold, "force_scale": self.force_scale,
            "goal": None if self.goal is None else self.goal.describe(),
            "params": jax.tree_util.tree_map(lambda x: np.asarray(x).tolist(), self.params),
        }

    def __repr__(self) -> str:
        return (f"Task(name={self.name!r}, N={self.N}, K={self.K}, "
                f"z0={np.asarray(self.z0)}, u0={np.asarray(self.u0)})")


@functools.partial(jax.jit, static_argnums=(0, 4))
def _project_jit(W3, z, u, params, iters):
    return newton_project(W3, z, u, params, iters=iters)


def _residual(g) -> float:
    r = float(np.max(np.abs(g)))
    return r if math.isfinite(r) else math.inf


def _local(W3, z, u, params, compiled=True):
    """``(Local, log det Wzz, G)`` at one point, as host arrays, from one AOT-compiled kernel
    (``_derivatives.local_jit`` with the package's CPU options, :mod:`._xla`); ``compiled=False``:
    the jitted kernel itself (eagerly evaluated under ``jax.ensure_compile_time_eval``)."""
    z = jnp.asarray(z, jnp.float64)
    if compiled:
        kernel, _ = _xla.compiled("start_check", (W3,), lambda z, u, p: _d.local_jit(W3, z, u, p), z, u, params,
                                   quick=True)
    else:
        kernel = functools.partial(_d.local_jit, W3)
    loc, _, logdet, G = kernel(z, u, params)
    return jax.device_get((loc, logdet, G))


def newton_steps(W3, z0, u, params, iters: int, compiled: bool = True, at_z0=None):
    """Project ``z0`` onto ``Wz(., u) = 0``: ``(z, Local, log det Wzz, G, max|Wz|)`` at the result.

    Newton's method, each step solved with an LU factor of ``Wzz`` (so it converges
    to any root; a stability test then judges it) and taken at the first of the
    scales ``1, 1/2, ..., 1/32`` that lowers ``max|Wz|`` and stays finite; it stops
    at ``iters`` steps, at a zero residual, or where no scale lowers it. Each
    evaluation is one call of a compiled derivative kernel (:func:`_local`): a
    Python loop of small calls, so that no compiled program holds a second copy of
    the potential's derivatives for it. ``at_z0``: :func:`_local`'s result at ``z0``, if known.
    """
    z = np.asarray(z0, dtype=np.float64)
    loc, logdet, G = _local(W3, z, u, params, compiled) if at_z0 is None else at_z0
    r = _residual(loc.Wz)
    for _ in range(int(iters)):
        if r == 0.0:
            break
        try:
            dz = np.linalg.solve(np.asarray(loc.Wzz), np.asarray(loc.Wz))
        except np.linalg.LinAlgError:
            break
        for k in range(6):
            zn = z - 0.5**k * dz
            if not np.all(np.isfinite(zn)):
                continue
            new = _local(W3, zn, u, params, compiled)
            rn = _residual(new[0].Wz)
            if rn < r:
                z, (loc, logdet, G), r = zn, new, rn
                break
        else:
            break  # no scale lowers the residual: the next step would be the same
    return z, loc, logdet, G, r


def _start_check(W3, z0, u0, u_low, u_high, params, newton_iters, haptic_threshold, force_scale,
                 compiled: bool = True) -> dict:
    """The start check of :meth:`Task.check` (the projection: :func:`newton_steps`); returns its results."""
    start = _local(W3, z0, u0, params, compiled)
    W_given = float(start[0].W)
    if not math.isfinite(W_given):
        raise ValueError(f"W is not finite at the start (W(z0, u0) = {W_given})")
    z, loc, logdet, G, r = newton_steps(W3, z0, u0, params, newton_iters, compiled, at_z0=start)
    if force_scale is None:
        fs = float(np.linalg.norm(np.asarray(loc.Wzu)) * np.linalg.norm(np.asarray(u_high - u_low)))
        if not (fs > 0 and math.isfinite(fs)):
            fs = float(np.linalg.norm(np.asarray(loc.Wzz)))
        if not (fs > 0 and math.isfinite(fs)):
            fs = 1.0
        force_scale = fs
    force_scale = float(force_scale)
    if not (force_scale > 0 and math.isfinite(force_scale)):
        raise ValueError(f"force_scale must be positive and finite, got {force_scale}")
    if not (r <= MANIFOLD_TOL * force_scale):
        raise ValueError(
            f"the start did not converge onto the equilibrium manifold: after {newton_iters} "
            f"Newton steps max|Wz| = {r:.3g} > {MANIFOLD_TOL:g} * force_scale ({force_scale:.3g}); "
            "give a z0 closer to a stable equilibrium at u0")
    logdet = float(logdet)
    if logdet <= _d.LOGDET_NOT_PD:
        eig = np.linalg.eigvalsh(np.asarray(loc.Wzz))
        raise ValueError(
            f"the start is not stable: Wzz is not positive definite at the projected start "
            f"z={z} (eigenvalues {eig})")
    if haptic_threshold is None:
        haptic_threshold = LAMBDA_REL * math.exp(logdet)
    haptic_threshold = float(haptic_threshold)
    if not (haptic_threshold > 0 and math.isfinite(haptic_threshold)):
        raise ValueError(f"haptic_threshold must be positive and finite, got {haptic_threshold}")
    if logdet <= math.log(haptic_threshold):
        raise ValueError(
            f"the start is not stable: det Wzz = {math.exp(logdet):.3g} <= haptic_threshold "
            f"lambda = {haptic_threshold:.3g} (the start lies on the haptic obstacle)")
    J = -np.linalg.solve(np.asarray(loc.Wzz), np.asarray(loc.Wzu))
    return dict(z0=jnp.asarray(z), haptic_threshold=haptic_threshold, force_scale=force_scale,
                W=float(loc.W), logdet=logdet, G=np.asarray(G), J=J)
