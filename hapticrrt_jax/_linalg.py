"""Small dense linear algebra, unrolled for the static sizes of a task.

Why not ``jnp.linalg.cholesky`` / ``cho_solve``: on XLA:CPU each of those is a
LAPACK custom call, and a batch of tiny (N <= 16) matrices under ``vmap`` pays
a per-call overhead that dominated the whole extension (measured: 17 us for one
batched vector-field evaluation of 32 one-dimensional lanes). Unrolled in
``jax.numpy`` the same factorisation is a few fused elementwise ops that
vectorise across lanes. Up to ``UNROLL_MAX`` every scalar operation is
unrolled; up to ``OUTER_MAX`` the Cholesky factor is an unrolled sequence of
whole-matrix updates (the solves loop); larger matrices use
``lax.fori_loop`` over columns. Never LAPACK: batched LAPACK
Cholesky / triangular solves inside the planner's compiled while-loop gave
results that differed from the same extension compiled alone (measured on the
N = 4 impedance pendulum: 291 of 599 tree edges did not reproduce when
re-extended from their parent; 0-1 with these loops), so a planned path could
not be re-executed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

#: Largest size that is unrolled; above it the column loops are used. Measured
#: on the N = 9 synthetic task: unrolled, the extension compiled in 40 s instead
#: of 14 s and ran no faster; for N = 1 unrolling is 2-3x faster at run time.
UNROLL_MAX = 3

#: Largest size whose Cholesky factor is the unrolled outer-product (right-looking)
#: form, :func:`_cholesky_outer`: ``n`` steps of whole-matrix vector operations
#: instead of a ``fori_loop`` over columns. Measured on a 2-core CPU (XLA:CPU,
#: float64): a 9 x 9 factor 6.6 -> 2.3 us, 6 x 6 1.2 -> 0.7 us; the book's
#: extension (N = 9, 832 edges of one tree re-run) 3.20 -> 2.82 ms, its XLA
#: compile +0.4 s. Above it the column loop (compile time grows with ``n`` when
#: unrolled).
OUTER_MAX = 16


def _cholesky_loop(A):
    """Column-by-column Cholesky (``lax.fori_loop``, masked vector ops; NaN where not PD)."""
    n = A.shape[-1]
    idx = jnp.arange(n)

    def col(j, carry):
        L, pd = carry
        lj = jnp.where(idx < j, L[j], 0.0)  # row j left of the diagonal
        s = A[j, j] - jnp.dot(lj, lj)
        ok = jnp.isfinite(s) & (s > 0)
        ljj = jnp.sqrt(jnp.where(ok, s, jnp.nan))
        below = (A[:, j] - L @ lj) / ljj
        column = jnp.where(idx > j, below, jnp.where(idx == j, ljj, 0.0))
        return L.at[:, j].set(column), pd & ok

    return jax.lax.fori_loop(0, n, col, (jnp.zeros_like(A), jnp.asarray(True)))


def _cholesky_outer(A):
    """Outer-product Cholesky, unrolled over columns: column ``j`` from the Schur complement ``S``,
    then ``S -= l_j l_j^T`` (masked whole-matrix operations; NaN where not PD)."""
    n = A.shape[-1]
    idx = jnp.arange(n)
    L = jnp.zeros_like(A)
    S = A
    pd = jnp.asarray(True)
    for j in range(n):
        s = S[j, j]
        ok = jnp.isfinite(s) & (s > 0)
        pd = pd & ok
        ljj = jnp.sqrt(jnp.where(ok, s, jnp.nan))
        column = jnp.where(idx > j, S[:, j] / ljj, jnp.where(idx == j, ljj, 0.0))
        L = L.at[:, j].set(column)
        below = jnp.where(idx > j, column, 0.0)
        S = S - below[:, None] * below[None, :]
    return L, pd


def _cho_solve_loop(L, Bm):
    """Forward then backward substitution for ``(n, m)`` right-hand sides (``lax.fori_loop``)."""
    n = L.shape[-1]
    idx = jnp.arange(n)

    def fwd(i, y):
        li = jnp.where(idx < i, L[i], 0.0)
        return y.at[i].set((Bm[i] - li @ y) / L[i, i])

    def bwd(k, x):
        i = n - 1 - k
        ci = jnp.where(idx > i, L[:, i], 0.0)
        return x.at[i].set((y[i] - ci @ x) / L[i, i])

    y = jax.lax.fori_loop(0, n, fwd, jnp.zeros_like(Bm))
    return jax.lax.fori_loop(0, n, bwd, jnp.zeros_like(Bm))


def cholesky(A):
    """Lower Cholesky factor of a symmetric ``(n, n)`` matrix.

    Returns ``(L, pd)``: ``pd`` is True iff every pivot is positive and finite
    (``A`` positive definite). Where ``pd`` is False, ``L`` holds NaN, as
    LAPACK's factor would, so that nothing computed from it passes silently.
    """
    n = A.shape[-1]
    if n > UNROLL_MAX:
        L, pd = _cholesky_outer(A) if n <= OUTER_MAX else _cholesky_loop(A)
        return jnp.where(pd, L, jnp.nan), pd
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
    vec = B.ndim == 1
    Bm = B[:, None] if vec else B
    if n > UNROLL_MAX:
        X = _cho_solve_loop(L, Bm)
        return X[:, 0] if vec else X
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
