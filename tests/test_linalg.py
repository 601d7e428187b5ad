"""The small dense linear algebra of ``_linalg`` against numpy, on every code path.

Sizes 1-3 are unrolled into scalar operations, 4-``OUTER_MAX`` factor in the
unrolled outer-product form, larger ones in a column loop: each size range is
covered, so a change to one path cannot hide behind another.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hapticrrt_jax import _linalg as la

SIZES = [1, 2, 3, 4, 6, 9, la.OUTER_MAX, la.OUTER_MAX + 1, 20]


def _spd(n, seed, cond=1e3):
    """A symmetric positive definite matrix with a set condition number."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    ev = np.geomspace(1.0, cond, n)
    return (Q * ev) @ Q.T


@pytest.mark.parametrize("n", SIZES)
def test_cholesky_and_solve_match_numpy(n):
    A = _spd(n, n)
    L, pd = jax.jit(la.cholesky)(jnp.asarray(A))
    assert bool(pd)
    assert L.dtype == jnp.float64 and L.shape == (n, n)
    np.testing.assert_allclose(np.asarray(L), np.linalg.cholesky(A), rtol=1e-10, atol=1e-12)
    assert np.all(np.triu(np.asarray(L), 1) == 0.0)
    B = np.random.default_rng(100 + n).normal(size=(n, 3))
    X = jax.jit(la.cho_solve)(L, jnp.asarray(B))
    np.testing.assert_allclose(np.asarray(X), np.linalg.solve(A, B), rtol=1e-9, atol=1e-11)
    x = la.cho_solve(L, jnp.asarray(B[:, 0]))
    assert x.shape == (n,)
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(A, B[:, 0]), rtol=1e-9, atol=1e-11)
    logdet = la.logdet_from_cholesky(L, pd, -1000.0)
    np.testing.assert_allclose(float(logdet), np.linalg.slogdet(A)[1], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", SIZES)
def test_not_positive_definite_is_flagged_and_nan(n):
    A = _spd(n, n)
    w, V = np.linalg.eigh(A)
    w[n // 2] = -0.5  # one negative eigenvalue
    A_ind = (V * w) @ V.T
    L, pd = jax.jit(la.cholesky)(jnp.asarray(A_ind))
    assert not bool(pd)
    # nothing computed from the factor passes silently: every solve is NaN
    assert np.any(np.isnan(np.diagonal(np.asarray(L))))
    assert np.all(np.isnan(np.asarray(la.cho_solve(L, jnp.ones((n, 2))))))
    assert float(la.logdet_from_cholesky(L, pd, -1000.0)) == -1000.0
    # a NaN entry is not positive definite either
    A_nan = A.copy()
    A_nan[n - 1, n - 1] = np.nan
    assert not bool(la.cholesky(jnp.asarray(A_nan))[1])


@pytest.mark.parametrize("n", [3, 9, la.OUTER_MAX + 1])
def test_vmap_equals_one_by_one(n):
    As = jnp.asarray(np.stack([_spd(n, s) for s in range(4)]))
    Ls, pds = jax.vmap(la.cholesky)(As)
    for i in range(4):
        L, pd = la.cholesky(As[i])
        assert bool(pds[i]) and bool(pd)
        np.testing.assert_allclose(np.asarray(Ls[i]), np.asarray(L), rtol=1e-12, atol=1e-13)
