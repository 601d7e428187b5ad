"""The extension's event root finder (Illinois regula falsi, one secant step at a time)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hapticrrt_jax import _extend as E


def _solve(fn, lower, upper):
    br = E.bracket(jnp.asarray(lower), jnp.asarray(upper), fn(jnp.asarray(lower)), fn(jnp.asarray(upper)))

    def body(b):
        t = E.secant_point(b)
        return E.secant_update(b, t, fn(t))

    br = jax.lax.while_loop(lambda b: ~E.secant_done(b), body, br)
    return E.secant_root(br), br.k


@pytest.mark.parametrize("fn, root", [
    (lambda t: 1.0 - t**2, 1.0),                          # smooth, simple root
    (lambda t: jnp.log(2.0 - t) + 0.1, 2.0 - np.exp(-0.1)),  # steep near the upper end (a log-det margin)
    (lambda t: jnp.cos(t), np.pi / 2),
])
def test_root_on_the_safe_side_of_a_sign_change(fn, root):
    t, steps = jax.jit(lambda: _solve(fn, 0.0, 1.9))()
    f = float(fn(t))
    assert 0.0 <= f <= E._ROOT_FTOL              # never past the event
    assert float(t) <= root and abs(float(t) - root) < 1e-6
    assert int(steps) < 40   # superlinear: bisection needs ~40 halvings to 1e-12


def test_exact_zero_at_the_upper_end_is_returned():
    t, steps = _solve(lambda t: 1.0 - t, 0.0, 1.0)
    assert float(t) == 1.0 and int(steps) == 0


def test_vmapped_lanes_are_independent():
    roots = jnp.array([0.2, 0.5, 0.9])
    got, _ = jax.vmap(lambda r: _solve(lambda t: r - 1.7 * t + 0.7 * t * t, 0.0, 1.0))(roots)
    for r, g in zip(np.asarray(roots), np.asarray(got)):
        alone, _ = _solve(lambda t: r - 1.7 * t + 0.7 * t * t, 0.0, 1.0)
        assert float(alone) == pytest.approx(float(g), abs=1e-12)
        assert 0.0 <= r - 1.7 * g + 0.7 * g * g <= E._ROOT_FTOL
