"""Small dense linear algebra, unrolled for the static sizes of a task.

Why not ``jnp.linalg.cholesky`` / ``cho_solve``: on XLA:CPU each of those is a
LAPACK custom call, and a batch of tiny (N <= 16) matrices under ``vmap`` pays
a per-call overhead that dominated the whole extension (measured: 17 us for one
batched vector-field evaluation of 32 one-dimensional lanes). Unrolled in
``jax.numpy`` the same factorisation is a few fused elementwise ops that
vectorise across lanes. Larger matrices use LAPACK (see ``UNROLL_MAX``).
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl

#: Largest size that is unrolled; above it LAPACK is used. Measured on the
#: N = 9 synthetic task: unrolled, the extension compiled in 40 s instead of
#: 14 s and ran no faster; for N = 1 unrolling is 2-3x faster at run time.
UNROLL_MAX = 3


def cholesky(A):
    """Lower Cholesky factor of a symmetric ``(n, n)`` matrix.

    Returns ``(L, pd)``: ``pd`` is True iff every pivot is positive and finite
    (``A`` positive definite). Where ``pd`` is False, ``L`` holds NaN, as
    LAPACK's factor would, so that nothing computed from it passes silently.
    """
    n = A.shape[-1]
    if n > UNROLL_MAX:
        L = jnp.linalg.cholesky(A)
        d = jnp.diagonal(L)
        return L, jnp.all(jnp.isfinite(d) & (d > 0))
    cols = []
    pd = jnp.asarray(True)
    Lrows = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - Lrows[j][k] * Lrows[j][k]
        ok = jnp.isfinite(s) & (s > 0)
        pd = pd & ok
        ljj = jnp.sqrt(jnp.where(ok, s, jnp.nan))
        Lrows[j][j] = ljj
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t = t - Lrows[i][k] * Lrows[j][k]
            Lrows[i][j] = t / ljj
    zero = jnp.zeros((), A.dtype)
    L = jnp.stack([jnp.stack([Lrows[i][j] if j <= i else zero for j in range(n)]) for i in range(n)])
    del cols
    return L, pd


def cho_solve(L, B):
    """Solve ``(L L^T) X = B`` for ``B`` of shape ``(n,)`` or ``(n, m)``."""
    n = L.shape[-1]
    if n > UNROLL_MAX:
        return jsl.cho_solve((L, True), B)
    vec = B.ndim == 1
    Bm = B[:, None] if vec else B
    # forward: L y = b
    y = [None] * n
    for i in range(n):
        s = Bm[i]
        for k in range(i):
            s = s - L[i, k] * y[k]
        y[i] = s / L[i, i]
    # backward: L^T x = y
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - L[k, i] * x[k]
        x[i] = s / L[i, i]
    X = jnp.stack(x)
    return X[:, 0] if vec else X


def logdet_from_cholesky(L, pd, sentinel):
    """``log det A`` from its Cholesky factor; ``sentinel`` where not positive definite."""
    d = jnp.diagonal(L)
    val = 2.0 * jnp.sum(jnp.log(jnp.where(pd, d, 1.0)))
    return jnp.where(pd, val, sentinel)
