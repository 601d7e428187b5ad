"""Derivatives, the haptic matrix and the metric against finite differences of W alone."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from conftest import bead, coupled, fold

H = 1e-5


def fd_grad(f, x):
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = H
        g[i] = (f(x + e) - f(x - e)) / (2 * H)
    return g


def fd_hess(f, x):
    n = x.size
    Hm = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            ei = np.zeros(n)
            ej = np.zeros(n)
            ei[i] = H
            ej[j] = H
            Hm[i, j] = (f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej) + f(x - ei - ej)) / (4 * H * H)
    return Hm


CASES = [
    ("pendulum", None),
    ("bead", bead),
    ("coupled", coupled),
    ("fold", fold),
]


def _task(name, fn, pendulum_task):
    if name == "pendulum":
        return pendulum_task
    if name == "bead":
        return h.Task(bead, z0=[0.0], u0=[0.0, -0.1], u_low=[-3.0, -1.0], u_high=[3.0, 1.0])
    if name == "coupled":
        return h.Task(coupled, z0=[0.0, 0.0], u0=[0.0, 0.0], u_low=[-1.0, -1.0], u_high=[1.0, 1.0])
    return h.Task(fold, z0=[1.0], u0=[0.0, 0.0], u_low=[-1.0, -1.0], u_high=[1.0, 1.0])


@pytest.mark.parametrize("name,fn", CASES, ids=[c[0] for c in CASES])
def test_blocks_match_finite_differences(name, fn, pendulum_task):
    task = _task(name, fn, pendulum_task)
    N, K = task.N, task.K
    rng = np.random.default_rng(0)

    def Wnp(x):
        return float(task.W(jnp.asarray(x[:N]), jnp.asarray(x[N:])))

    for _ in range(3):
        z = np.asarray(task.z0) + 0.3 * rng.standard_normal(N)
        u = np.asarray(task.u0) + 0.3 * rng.standard_normal(K)
        x = np.concatenate([z, u])
        loc = task.derivatives(z, u)
        g = fd_grad(Wnp, x)
        Hm = fd_hess(Wnp, x)
        np.testing.assert_allclose(loc.W, Wnp(x), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(loc.Wz, g[:N], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(loc.Wu, g[N:], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(task.Wz(z, u), g[:N], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(task.control_force(z, u), -g[N:], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(loc.Wzz, Hm[:N, :N], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(loc.Wzu, Hm[:N, N:], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(loc.Wuu, Hm[N:, N:], rtol=1e-4, atol=1e-4)
        assert loc.Wzz.dtype == jnp.float64 and loc.Wzz.shape == (N, N) and loc.Wzu.shape == (N, K)
        if np.all(np.linalg.eigvalsh(Hm[:N, :N]) > 0):
            G_fd = Hm[N:, N:] - Hm[N:, :N] @ np.linalg.solve(Hm[:N, :N], Hm[:N, N:])
            G = np.asarray(task.haptic_matrix(z, u))
            np.testing.assert_allclose(G, G_fd, rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(task.haptic_metric(z, u), G @ G, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name,fn", CASES, ids=[c[0] for c in CASES])
def test_directional_hessian_matches_finite_differences_and_the_full_hessian(name, fn, pendulum_task):
    """The extension's bundle from N + 1 tangents: Wzz, Wzu as the full Hessian's (finite
    differences, and split_hessian to rounding), Wuu d as the Hessian's along (0, d)."""
    from hapticrrt_jax import _derivatives as _d
    task = _task(name, fn, pendulum_task)
    N, K = task.N, task.K
    rng = np.random.default_rng(1)

    def Wnp(x):
        return float(task.W(jnp.asarray(x[:N]), jnp.asarray(x[N:])))

    bundle = jax.jit(lambda z, u, d: _d.directional_hessian(task.W3, z, u, d, task.params))
    for _ in range(3):
        z = np.asarray(task.z0) + 0.3 * rng.standard_normal(N)
        u = np.asarray(task.u0) + 0.3 * rng.standard_normal(K)
        d = rng.standard_normal(K)
        d /= np.linalg.norm(d)
        x = np.concatenate([z, u])
        b = bundle(jnp.asarray(z), jnp.asarray(u), jnp.asarray(d))
        Hm = fd_hess(Wnp, x)
        full = task.derivatives(z, u)
        assert b.Wzz.shape == (N, N) and b.Wzu.shape == (N, K) and b.Wuu_d.shape == (K,)
        assert b.Wzz.dtype == jnp.float64 and np.array_equal(b.Wzz, b.Wzz.T)
        np.testing.assert_allclose(b.Wzz, Hm[:N, :N], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(b.Wzu, Hm[:N, N:], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(b.Wuu_d, Hm[N:, N:] @ d, rtol=1e-4, atol=1e-4)
        scale = 1e-12 * max(1.0, float(np.max(np.abs(Hm))))
        np.testing.assert_allclose(b.Wzz, full.Wzz, rtol=1e-12, atol=scale)
        np.testing.assert_allclose(b.Wzu, full.Wzu, rtol=1e-12, atol=scale)
        np.testing.assert_allclose(b.Wuu_d, full.Wuu @ d, rtol=1e-12, atol=scale)
        np.testing.assert_allclose(b.Wz, full.Wz, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(b.Wu, full.Wu, rtol=1e-14, atol=1e-14)
        assert float(b.W) == pytest.approx(float(full.W), rel=1e-15, abs=1e-15)


@pytest.mark.parametrize("name,fn", [c for c in CASES if c[0] != "bead"], ids=["pendulum", "coupled", "fold"])
def test_haptic_matrix_is_hessian_of_reduced_potential(name, fn, pendulum_task):
    """G equals the Hessian of W(z*(u), u), here by finite differences through Newton solves."""
    task = _task(name, fn, pendulum_task)
    u0 = np.asarray(task.u0) + 0.05

    def reduced(u):
        z, res = task.equilibrium(jnp.asarray(u), task.z0)
        assert float(res) < 1e-10
        return float(task.W(z, jnp.asarray(u)))

    z_star, _ = task.equilibrium(jnp.asarray(u0), task.z0)
    G = np.asarray(task.haptic_matrix(z_star, u0))
    G_fd = fd_hess(reduced, u0)
    np.testing.assert_allclose(G, G_fd, rtol=2e-4, atol=2e-4)
    M = np.asarray(task.haptic_metric(z_star, u0))
    assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) >= -1e-12)


def test_stability_test(pendulum_task):
    u = jnp.asarray(pendulum_task.u0)
    z_hang = pendulum_task.z0
    assert bool(pendulum_task.is_stable(z_hang, u))
    # The other equilibrium at the same control (pendulum pointing up) is a maximum.
    z_up = jnp.array([jnp.pi / 2])
    assert float(jnp.max(jnp.abs(pendulum_task.Wz(z_up, u)))) < 1e-12
    assert not bool(pendulum_task.is_stable(z_up, u))
    # A determinant above a huge threshold fails the test; positive margin otherwise.
    assert float(h.stability_margin(pendulum_task, z_hang, u)) > 0
    assert not bool(pendulum_task.is_stable(z_hang, u, lam=1e9))


def test_two_negative_eigenvalues_are_not_stable():
    """det > 0 is not enough: where Wzz = -I (N = 2) det is 1 but the point is a maximum."""
    t = h.Task(lambda z, u: 0.5 * jnp.sum((z - u) ** 2) * (1.0 - 2.0 * u[0] ** 2), z0=[0.0, 0.0],
               u0=[0.0, 0.0], u_low=[-1.0, -1.0], u_high=[1.0, 1.0])
    u = jnp.array([1.0, 0.0])
    z = u  # Wz = 0 there
    loc = t.derivatives(z, u)
    np.testing.assert_allclose(loc.Wzz, -np.eye(2), atol=1e-12)
    assert float(jnp.linalg.det(loc.Wzz)) > t.haptic_threshold
    assert not bool(t.is_stable(z, u))
    assert bool(t.is_stable(jnp.zeros(2), jnp.zeros(2)))


def test_jit_and_vmap_consistency(coupled_task):
    rng = np.random.default_rng(1)
    Z = jnp.asarray(rng.standard_normal((5, 2)) * 0.2)
    U = jnp.asarray(rng.standard_normal((5, 2)) * 0.2)
    batched = jax.jit(jax.vmap(lambda z, u: h.haptic_matrix(coupled_task, z, u)))(Z, U)
    for i in range(5):
        np.testing.assert_allclose(batched[i], h.haptic_matrix(coupled_task, Z[i], U[i]), rtol=1e-13,
                                   atol=1e-13)


def test_float64_everywhere(pendulum_task):
    assert jax.config.jax_enable_x64
    G = pendulum_task.haptic_matrix(pendulum_task.z0, pendulum_task.u0)
    assert G.dtype == jnp.float64
    # float32 inputs are promoted
    G32 = pendulum_task.haptic_matrix(np.float32(pendulum_task.z0), np.float32(pendulum_task.u0))
    assert G32.dtype == jnp.float64


def test_wrong_point_shapes(pendulum_task):
    with pytest.raises(ValueError, match="shape"):
        pendulum_task.haptic_matrix(jnp.zeros(2), jnp.zeros(2))
