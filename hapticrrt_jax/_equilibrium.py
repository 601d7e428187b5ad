"""Projection onto the equilibrium manifold ``Wz(z, u) = 0`` at fixed control.

Newton's method on the force balance: ``z <- z - Wzz^-1 Wz``. Each iteration is
accepted only when it lowers ``|Wz|`` and stays finite (otherwise the step is
halved, up to a few times), so the iteration never leaves a good point for a NaN.
A plain Newton step may converge to a saddle or a maximum of ``W`` in ``z``;
callers check stability separately.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from ._derivatives import Potential3


def _residual(W3: Potential3, z, u, params):
    g = jax.grad(W3, argnums=0)(z, u, params)
    r = jnp.max(jnp.abs(g))
    return g, jnp.where(jnp.isfinite(r), r, jnp.inf)


def _halved_step(W3: Potential3, z, u, params, dz, g, r, halvings: int, skip):
    """The Newton step ``z - dz``, halved up to ``halvings - 1`` times, taken at the first scale that
    lowers the residual ``r`` and stays finite; ``(z, g, r)`` unchanged if none does or ``skip``."""

    def try_scale(k, best):
        zb, gb, rb, done = best
        s = 0.5**k
        zn = z - s * dz
        gn, rn = _residual(W3, zn, u, params)
        take = (~done) & (rn < rb) & jnp.all(jnp.isfinite(zn))
        return jnp.where(take, zn, zb), jnp.where(take, gn, gb), jnp.where(take, rn, rb), done | take

    zb, gb, rb, _ = jax.lax.fori_loop(0, halvings, try_scale, (z, g, r, skip))
    return zb, gb, rb


def newton_project(W3: Potential3, z, u, params, *, iters: int, halvings: int = 6):
    """Project ``z`` onto ``Wz(., u) = 0`` with at most ``iters`` Newton steps.

    Returns ``(z, residual)`` with ``residual = max_i |Wz_i|`` at the returned
    point (``inf`` if non-finite). Static ``iters`` so that this unrolls into a
    fixed-length loop under ``jit`` / ``vmap``. The step is solved with an LU
    factor, so that Newton converges to any root (e.g. from a start guess on
    the far side of a fold); the caller's stability test decides what the root
    is worth. (The extension's end-point polish, which must be fast under vmap,
    uses its own Cholesky steps.)
    """

    def step(_, carry):
        z, g, r = carry
        H = jax.hessian(W3, argnums=0)(z, u, params)
        H = 0.5 * (H + H.T)
        dz = jsl.solve(H, g, assume_a="sym")
        return _halved_step(W3, z, u, params, dz, g, r, halvings, r == 0.0)

    g, r = _residual(W3, z, u, params)
    z, _, r = jax.lax.fori_loop(0, iters, step, (z, g, r))
    return z, r
