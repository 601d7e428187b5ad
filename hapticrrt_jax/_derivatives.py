"""Every derivative of the manipulation potential, all obtained from ``W`` alone.

Notation (paper Sec. II): ``z`` (shape ``(N,)``) is the passive objects' state,
``u`` (shape ``(K,)``) the robot's commanded pose. ``W(z, u, params)`` is a
scalar energy. Derivatives are taken with ``jax.grad`` / ``jax.jacfwd`` of one
gradient over the stacked vector ``x = (z, u)``, so a single forward-over-reverse
pass gives the gradient and the full ``(N+K, N+K)`` Hessian together (the
extension's vector field takes ``Wuu`` only along its direction: ``N + 1``
tangents, :func:`directional_hessian`).

Nothing in this module is hand-differentiated; nothing inverts a matrix:
``Wzz`` is factored once by Cholesky and every ``Wzz^-1 b`` is a triangular
solve with that factor.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _linalg as _la

Array = jax.Array
# W(z, u, params) -> scalar. The params argument is always present internally;
# a user potential W(z, u) is wrapped by Task.
Potential3 = Callable[[Array, Array, Any], Array]

# Log-determinant assigned to a Wzz that is not positive definite. Finite (so
# that event functions and nearest-node costs never see NaN or -inf), and far
# below the log of any threshold a task can sensibly use.
LOGDET_NOT_PD = -1.0e3


class Local(NamedTuple):
    """All first and second derivatives of ``W`` at one point ``(z, u)``.

    Shapes for ``N = len(z)``, ``K = len(u)``: ``W ()``, ``Wz (N,)``, ``Wu (K,)``,
    ``Wzz (N, N)``, ``Wzu (N, K)`` (``Wuz = Wzu.T``), ``Wuu (K, K)``.
    Units: those of W divided by the units of the coordinates differentiated.
    """

    W: Array
    Wz: Array
    Wu: Array
    Wzz: Array
    Wzu: Array
    Wuu: Array


# The two kernels below are jitted with the potential static: a compiled program
# that evaluates them many times (the extension's vector field, its events,
# root finder and polish) then traces the potential once per kernel and reuses
# that trace, instead of re-tracing the user's Python potential at every call
# site (measured on the clip, the planner's lowering 23 s -> 6 s). XLA inlines
# them as before.
@functools.partial(jax.jit, static_argnums=0)
def split_hessian(W3: Potential3, z: Array, u: Array, params: Any) -> Local:
    """Value, gradient and Hessian of ``W`` at ``(z, u)``, split into blocks."""
    n = z.shape[0]

    def f(x):
        return W3(x[:n], x[n:], params)

    def grad_with_aux(x):
        val, g = jax.value_and_grad(f)(x)
        return g, (g, val)

    x = jnp.concatenate([z, u])
    H, (g, val) = jax.jacfwd(grad_with_aux, has_aux=True)(x)
    H = 0.5 * (H + H.T)  # exact symmetry for the Cholesky factor
    return Local(
        W=val, Wz=g[:n], Wu=g[n:], Wzz=H[:n, :n], Wzu=H[:n, n:], Wuu=H[n:, n:]
    )


class Directional(NamedTuple):
    """What an extension's vector field needs of ``W`` at ``(z, u)`` along a control direction ``d``.

    ``W ()``, ``Wz (N,)``, ``Wu (K,)``, ``Wzz (N, N)``, ``Wzu (N, K)`` as in :class:`Local`,
    and ``Wuu_d (K,)`` = ``Wuu d`` (the whole ``Wuu`` is never formed).
    """

    W: Array
    Wz: Array
    Wu: Array
    Wzz: Array
    Wzu: Array
    Wuu_d: Array


@functools.partial(jax.jit, static_argnums=0)
def directional_hessian(W3: Potential3, z: Array, u: Array, d: Array, params: Any) -> Directional:
    """:class:`Directional` at ``(z, u)`` along ``d (K,)``: ``N + 1`` tangents of the gradient, not ``N + K``.

    The Hessian's columns along the ``N`` coordinates of ``z`` hold ``Wzz`` and, in their ``u``
    rows, ``Wzu`` transposed; one more column, along ``(0, d)``, gives ``Wuu d``. One
    forward-over-reverse pass, as :func:`split_hessian`, with ``K - 1`` fewer tangents (the
    book's extension ~8-15 % faster, the clip's ~3-5 %).
    """
    n = z.shape[0]

    def grad_with_aux(x):
        val, g = jax.value_and_grad(lambda x: W3(x[:n], x[n:], params))(x)
        return g, (g, val)

    x = jnp.concatenate([z, u])
    tangents = jnp.concatenate([jnp.eye(x.shape[0], n, dtype=x.dtype),
                                jnp.concatenate([jnp.zeros_like(z), d])[:, None]], axis=1)   # (N + K, N + 1)
    g, cols, (_, val) = jax.vmap(lambda t: jax.jvp(grad_with_aux, (x,), (t,), has_aux=True),
                                 in_axes=1, out_axes=(None, 1, None))(tangents)
    Hz = cols[:, :n]
    return Directional(W=val, Wz=g[:n], Wu=g[n:], Wzz=0.5 * (Hz[:n] + Hz[:n].T),  # exact symmetry for Cholesky
                       Wzu=Hz[n:].T, Wuu_d=cols[n:, n])


@functools.partial(jax.jit, static_argnums=0)
def z_grad_hessian(W3: Potential3, z: Array, u: Array, params: Any) -> tuple[Array, Array, Array]:
    """``(W, Wz, Wzz)`` at ``(z, u)``: derivatives in ``z`` only (N tangents, not N + K)."""

    def grad_with_aux(zz):
        val, g = jax.value_and_grad(W3)(zz, u, params)
        return g, (g, val)

    H, (g, val) = jax.jacfwd(grad_with_aux, has_aux=True)(z)
    return val, g, 0.5 * (H + H.T)


def cholesky_logdet(Wzz: Array) -> tuple[Array, Array]:
    """Cholesky factor of ``Wzz`` and ``log det Wzz``.

    Returns ``(L, logdet)``. When ``Wzz`` is not positive definite the factor
    contains NaN and ``logdet`` is the finite sentinel ``-1000`` (so a
    threshold test ``logdet > log(lambda)`` is False for it, and two negative
    eigenvalues can never pass as a positive determinant).
    """
    L, pd = _la.cholesky(Wzz)
    return L, _la.logdet_from_cholesky(L, pd, LOGDET_NOT_PD)


def haptic_from_local(loc: Local, L: Array) -> Array:
    """Haptic matrix ``G = Wuu - Wuz Wzz^-1 Wzu`` from derivatives and ``chol(Wzz)``."""
    X = _la.cho_solve(L, loc.Wzu)
    G = loc.Wuu - loc.Wzu.T @ X
    return 0.5 * (G + G.T)


@functools.partial(jax.jit, static_argnums=0)
def _forces_padded(W3: Potential3, Z: Array, U: Array, params: Any) -> Array:
    return -jax.vmap(lambda z, u: jax.grad(W3, argnums=1)(z, u, params))(Z, U)


def control_forces_along(W3: Potential3, Z, U, params) -> np.ndarray:
    """``-Wu`` at each row of ``Z (p, N)``, ``U (p, K)``, as numpy.

    Rows are padded to the next power of two (at least 8, repeating the last
    row), so paths of different lengths share a handful of compiled programs
    instead of compiling one per length.
    """
    Z = np.asarray(Z, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    p = Z.shape[0]
    if p == 0:
        return np.zeros((0, U.shape[1]))
    size = max(8, 1 << (p - 1).bit_length())
    pad = lambda A: np.concatenate([A, np.repeat(A[-1:], size - p, axis=0)])  # noqa: E731
    return np.asarray(_forces_padded(W3, pad(Z), pad(U), params))[:p]


def safe_norm(v: Array) -> Array:
    """Euclidean norm whose derivative is 0 (not NaN) at ``v = 0``."""
    sq = jnp.sum(v * v)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


# ----------------------------------------------------------------------------
# Public, task-bound helpers. ``task`` is a hapticrrt_jax.Task; imported lazily
# in signatures only, so this module stays below _task in the import order.
# ----------------------------------------------------------------------------


def as_points(task, z, u):
    z = jnp.asarray(z, dtype=jnp.float64)
    u = jnp.asarray(u, dtype=jnp.float64)
    if z.shape != (task.N,) or u.shape != (task.K,):
        raise ValueError(
            f"expected z of shape ({task.N},) and u of shape ({task.K},), "
            f"got {z.shape} and {u.shape}"
        )
    return z, u


# The public helpers below call these jitted kernels (the potential is static,
# keyed by the hashable W3 wrapper of the Task), so that a call outside jit is
# one compiled program, not an op-by-op evaluation of the Hessian (seconds for
# a contact potential). Inside jit or vmap they inline as usual.


@functools.partial(jax.jit, static_argnums=0)
def local_jit(W3: Potential3, z: Array, u: Array, params: Any):
    """``(Local, L, log det Wzz, G)`` at one point."""
    loc = split_hessian(W3, z, u, params)
    L, logdet = cholesky_logdet(loc.Wzz)
    return loc, L, logdet, haptic_from_local(loc, L)


@functools.partial(jax.jit, static_argnums=(0, 1))
def grad_jit(W3: Potential3, argnum: int, z: Array, u: Array, params: Any) -> Array:
    return jax.grad(W3, argnums=argnum)(z, u, params)


def derivatives(task, z, u) -> Local:
    """All first and second derivatives of ``task``'s potential at ``(z, u)``.

    Returns a :class:`Local` named tuple ``(W, Wz, Wu, Wzz, Wzu, Wuu)``.
    Works under ``jit`` and ``vmap`` (over ``z`` and ``u``).
    """
    z, u = as_points(task, z, u)
    return local_jit(task.W3, z, u, task.params)[0]


def Wz(task, z, u) -> Array:
    """Generalised force balance ``dW/dz`` at ``(z, u)``, shape ``(N,)``.

    Zero exactly on the equilibrium manifold.
    """
    z, u = as_points(task, z, u)
    return grad_jit(task.W3, 0, z, u, task.params)


def control_force(task, z, u) -> Array:
    """Force the robot feels, ``-dW/du`` at ``(z, u)``, shape ``(K,)``."""
    z, u = as_points(task, z, u)
    return -grad_jit(task.W3, 1, z, u, task.params)


def haptic_matrix(task, z, u) -> Array:
    """Haptic matrix ``G = Wuu - Wuz Wzz^-1 Wzu`` (paper Eq. 5), shape ``(K, K)``.

    The Schur complement of the Hessian of ``W``: the Hessian of the reduced
    potential ``W(z*(u), u)`` when ``(z, u)`` is a stable equilibrium. Computed
    with a Cholesky solve, never an inverse; NaN where ``Wzz`` is not positive
    definite.
    """
    z, u = as_points(task, z, u)
    return local_jit(task.W3, z, u, task.params)[3]


def haptic_metric(task, z, u) -> Array:
    """Haptic metric ``G^2`` (paper Eq. 6), shape ``(K, K)``, symmetric PSD."""
    G = haptic_matrix(task, z, u)
    return G @ G


def stability_margin(task, z, u, lam=None) -> Array:
    """``log det Wzz - log lambda``: positive iff ``(z, u)`` is clear of the haptic obstacle.

    ``lam`` defaults to the task's ``haptic_threshold``. The margin is the
    finite sentinel ``-1000 - log(lambda)`` when ``Wzz`` is not positive
    definite.
    """
    z, u = as_points(task, z, u)
    logdet = local_jit(task.W3, z, u, task.params)[2]
    lam = task.haptic_threshold if lam is None else lam
    return logdet - jnp.log(jnp.asarray(lam, dtype=jnp.float64))


def is_stable(task, z, u, lam=None) -> Array:
    """True iff ``Wzz`` is positive definite and ``det Wzz > lambda``.

    The corrected form of the paper's Eq. (3) / Alg. 2 test: a state with
    ``det Wzz <= lambda`` (or a ``Wzz`` that is not positive definite, whatever
    its determinant) is on the haptic obstacle.
    """
    return stability_margin(task, z, u, lam) > 0
