"""The extension's event root finder (Illinois regula falsi)."""

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from hapticrrt_jax._rootfind import Illinois


def _solve(fn, lower, upper, **tol):
    solver = Illinois(**{"rtol": 1e-12, "atol": 1e-12, "ftol": 1e-7, **tol})
    return optx.root_find(lambda t, _: fn(t), solver, y0=jnp.asarray(upper),
                          options={"lower": jnp.asarray(lower), "upper": jnp.asarray(upper)}, throw=False)


@pytest.mark.parametrize("fn, root", [
    (lambda t: 1.0 - t**2, 1.0),                          # smooth, simple root
    (lambda t: jnp.log(2.0 - t) + 0.1, 2.0 - np.exp(-0.1)),  # steep near the upper end (a log-det margin)
    (lambda t: jnp.cos(t), np.pi / 2),
])
def test_root_on_the_safe_side_of_a_sign_change(fn, root):
    sol = _solve(fn, 0.0, 1.9)
    t = float(sol.value)
    f = float(fn(t))
    assert sol.result == optx.RESULTS.successful
    assert 0.0 <= f <= 1e-7                # never past the event
    assert t <= root and abs(t - root) < 1e-6
    assert int(sol.stats["num_steps"]) < 40   # superlinear: bisection needs ~40 halvings to 1e-12


def test_exact_zero_at_the_upper_end_is_returned():
    sol = _solve(lambda t: 1.0 - t, 0.0, 1.0)
    assert float(sol.value) == 1.0


def test_function_is_compiled_in_one_place():
    """init evaluates nothing, so the (expensive) function appears once in the program.

    Counted in the lowered program by a marker operation (optimistix traces the
    function once, so counting Python calls would not tell).
    """
    def fn(t):
        return 0.5 - t + 0.0 * jnp.sinh(t)

    lowered = jax.jit(lambda lo, hi: _solve(fn, lo, hi).value).lower(0.0, 1.0)
    assert lowered.as_text().count("sinh") == 1  # an init evaluating both ends: 3
    assert float(lowered.compile()(0.0, 1.0)) == pytest.approx(0.5, abs=1e-7)


def test_vmapped_lanes_are_independent():
    roots = jnp.array([0.2, 0.5, 0.9])
    got = jax.vmap(lambda r: _solve(lambda t: r - t, 0.0, 1.0).value)(roots)
    np.testing.assert_allclose(got, roots, atol=1e-7)
    assert np.all(np.asarray(got) <= np.asarray(roots))
