"""Task construction: projection of the start, validation, clear errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from conftest import BOX2, coupled, fold
from hapticrrt_jax import _derivatives as _d
from hapticrrt_jax._equilibrium import newton_project


def test_start_is_projected_onto_the_manifold():
    t = h.Task(fold, z0=[0.9], u0=[0.1, 0.0], **BOX2)
    assert abs(float(t.z0[0]) - 0.9) > 1e-3  # moved
    assert float(t.z0[0] ** 3 - t.z0[0] - 0.1) == pytest.approx(0.0, abs=1e-12)
    assert bool(t.on_manifold(t.z0, t.u0))
    assert t.z0.dtype == jnp.float64 and t.u0.dtype == jnp.float64


def test_default_threshold_is_relative_to_the_start():
    t = h.Task(fold, z0=[1.0], u0=[0.0, 0.0], **BOX2)
    assert t.haptic_threshold == pytest.approx(1e-3 * 2.0)  # det Wzz = 3 z^2 - 1 = 2
    t2 = h.Task(lambda z, u: 1e6 * fold(z, u), z0=[1.0], u0=[0.0, 0.0], **BOX2)
    assert t2.haptic_threshold == pytest.approx(1e-3 * 2e6)


def test_params_are_traced_data():
    t = h.Task(lambda z, u, p: p["k"] * fold(z, u), z0=[1.0], u0=[0.0, 0.0], params={"k": 2.0}, **BOX2)
    t3 = t.with_params(k=3.0)
    assert float(t3.W(t3.z0, t3.u0)) == pytest.approx(1.5 * float(t.W(t.z0, t.u0)))
    with pytest.raises(KeyError):
        t.with_params(mass=1.0)


@pytest.mark.parametrize("kwargs,match", [
    (dict(potential=lambda z, u: jnp.stack([z[0], u[0]])), "scalar"),
    (dict(potential=lambda z, u: jnp.nan * z[0] ** 2), "not finite"),
    (dict(potential=lambda z, u: fold(z, u).astype(jnp.float32)), "float64"),
    (dict(potential=lambda z, u: fold(z, u) + 0j), "real"),
    (dict(z0=[[1.0]]), "1-D"),
    (dict(u0=[0.0, 0.0, 0.0]), "shape"),
    (dict(u_low=[1.0, -1.0], u_high=[-1.0, 1.0]), "u_low < u_high"),
    (dict(u0=[2.0, 0.0]), "outside the control box"),
    (dict(z0=[np.nan]), "finite"),
    (dict(potential=lambda z, u: z[0] + u[0]), "did not converge"),
    (dict(potential=lambda z, u: -0.5 * z[0] ** 2 + u[0] * z[0]), "not stable"),
    (dict(potential=lambda z, u: 0.5 * z[0] ** 2, haptic_threshold=10.0), "haptic obstacle"),
    (dict(potential=lambda z, u, p: fold(z, u)), "params is None"),
    (dict(params={"a": 1.0}), "W\\(z, u, params\\)"),
    (dict(potential=lambda z, u: z @ jnp.ones(3) + u[0]), "evaluating W"),
])
def test_bad_input_is_a_clear_error(kwargs, match):
    """Shapes, bounds and W's output at construction; the start's convergence and stability at the
    start check (``check()``, or first use)."""
    base = dict(potential=fold, z0=[1.0], u0=[0.0, 0.0], **BOX2)
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        h.Task(**base).check()


def test_construction_compiles_nothing_and_the_start_check_runs_once(monkeypatch):
    """A Task is built without evaluating W's derivatives; the start check runs on first use, once."""
    from hapticrrt_jax import _task

    calls = []
    real = _task._start_check
    monkeypatch.setattr(_task, "_start_check", lambda *a: calls.append(1) or real(*a))
    t = h.Task(lambda z, u: -0.5 * z[0] ** 2 + u[0] * z[0], z0=[1.0], u0=[0.0, 0.0], **BOX2)  # unstable start
    assert calls == []
    with pytest.raises(ValueError, match="not stable"):
        t.z0
    good = h.Task(fold, z0=[1.0], u0=[0.0, 0.0], **BOX2)
    assert len(calls) == 1
    good.haptic_threshold, good.force_scale, good.z0, good.G_start
    assert len(calls) == 2


def test_unstable_start_names_the_reason():
    # The pendulum pointing up (a maximum of W in z) at the hanging control.
    from hapticrrt_jax.tasks import pendulum as P
    with pytest.raises(ValueError, match="positive definite"):
        h.Task(P.potential, z0=[np.pi / 2], u0=[0.0, -0.3], u_low=[-0.45, -0.45], u_high=[0.45, 0.45],
               params=P.PARAMS).check()


def test_goal_region_and_predicate():
    g = h.Goal.around(z=[1.2], z_tol=[0.1])
    t = h.Task(fold, z0=[1.0], u0=[0.0, 0.0], goal=g, **BOX2)
    assert bool(t.goal.contains(jnp.array([1.25]), jnp.zeros(2)))
    assert not bool(t.goal.contains(jnp.array([1.35]), jnp.zeros(2)))
    assert float(t.goal.distance(jnp.array([1.5]), jnp.zeros(2))) == pytest.approx(2.0)
    t2 = h.Task(fold, z0=[1.0], u0=[0.0, 0.0], goal=lambda z, u: u[0] > 0.5, **BOX2)
    assert bool(t2.goal.contains(t2.z0, jnp.array([0.6, 0.0])))
    # on host values with numpy as the array module (execute's test): the same answers
    for goal, z, u in [(t.goal, [1.25], [0.0, 0.0]), (t.goal, [1.35], [0.0, 0.0]),
                       (t2.goal, [1.0], [0.6, 0.0]), (t2.goal, [1.0], [0.4, 0.0])]:
        z, u = np.array(z), np.array(u)
        assert bool(goal.contains(z, u, xp=np)) == bool(goal.contains(jnp.asarray(z), jnp.asarray(u)))
    assert not bool(t2.goal.contains(np.array([1.0]), np.array([0.4, 0.0]), xp=np))
    one_sided = h.Goal(z_low=[1.2], z_high=[np.inf], u_low=[-np.inf, 0.1], u_high=[np.inf, 0.3])
    for goal in (t.goal, one_sided):
        for z, u in [([1.5], [0.0, 0.0]), ([1.21], [0.0, 0.2]), ([0.2], [3.0, -1.0])]:
            z, u = np.array(z), np.array(u)
            assert float(goal.distance(z, u, xp=np)) == pytest.approx(
                float(goal.distance(jnp.asarray(z), jnp.asarray(u))), rel=1e-14, abs=0.0)
    with pytest.raises(TypeError):
        h.Task(fold, z0=[1.0], u0=[0.0, 0.0], goal="z>1", **BOX2)
    with pytest.raises(ValueError, match="goal bounds"):
        h.Task(fold, z0=[1.0], u0=[0.0, 0.0], goal=h.Goal.around(z=[1.0, 2.0], z_tol=0.1), **BOX2)


@pytest.mark.parametrize("W, z0, u", [(fold, [0.9], [0.1, 0.0]), (coupled, [0.3, -0.4], [0.2, 0.5])])
def test_start_check_projection_equals_newton_and_its_derivatives(W, z0, u):
    """The start check's projection: newton_project's point, and the derivatives there."""
    W3 = lambda z, u, p: W(z, u)  # noqa: E731
    z0, u = jnp.asarray(z0, jnp.float64), jnp.asarray(u, jnp.float64)
    z_ref, r_ref = jax.jit(lambda z: newton_project(W3, z, u, None, iters=30))(z0)
    t = h.Task(W, z0=z0, u0=u, u_low=[-1.0, -1.0], u_high=[1.0, 1.0])
    z = np.asarray(t.z0)
    np.testing.assert_allclose(z, z_ref, rtol=0, atol=1e-12)
    assert float(r_ref) <= 1e-12 and np.max(np.abs(np.asarray(t.Wz(z, u)))) <= 1e-12
    assert np.max(np.abs(z - np.asarray(z0))) > 1e-3  # it moved
    ref = _d.split_hessian(W3, jnp.asarray(z), u, None)
    assert t.W_start == pytest.approx(float(ref.W), rel=1e-13)
    _, logdet = _d.cholesky_logdet(ref.Wzz)
    assert t.logdet_start == pytest.approx(float(logdet), rel=1e-12)
    np.testing.assert_allclose(t.G_start, h.haptic_matrix(t, z, u), rtol=1e-12, atol=1e-14)


def test_start_check_first_read_inside_a_traced_function():
    """A task's derived values read first inside ``jit`` are the same as read outside it."""
    fresh = lambda: h.Task(fold, z0=[1.0], u0=[0.1, 0.0], **BOX2)  # noqa: E731
    t_in = fresh()
    inside = jax.jit(lambda x: x + t_in.z0 * t_in.force_scale)(jnp.zeros(1))
    t_out = fresh()
    outside = np.asarray(t_out.z0) * t_out.force_scale
    np.testing.assert_allclose(np.asarray(inside), outside, rtol=1e-12)
    assert t_in.haptic_threshold == pytest.approx(t_out.haptic_threshold, rel=1e-12)


NO_COMPILE = """
from jax import monitoring
compiles = []
monitoring.register_event_duration_secs_listener(
    lambda ev, d, **kw: compiles.append(1) if ev == "/jax/core/compile/backend_compile_duration" else None)
import hapticrrt_jax as h
from hapticrrt_jax._registry import BUILTIN
for name, (_, variants) in BUILTIN.items():
    for v in (None,) + tuple(variants):
        h.load_task(name, v)
print(len(compiles))
"""


def test_importing_the_package_and_every_built_in_task_compiles_nothing():
    """A fresh process: import, then load_task of every built-in task and variant, compiles no XLA program
    (not even a conversion: host values go to the device by device_put)."""
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", NO_COMPILE], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "0"


def test_a_callable_start_guess_is_evaluated_at_the_start_check_and_follows_params():
    calls = []

    def W(z, u, p):
        return 0.5 * p["k"] * (z[0] - u[0]) ** 2 + 0.5 * z[0] ** 2

    def z0(p):
        calls.append(1)
        return jnp.stack([p["k"] * 0.01])

    t = h.Task(W, z0=z0, u0=[0.0, 0.0], params={"k": 2.0}, **BOX2)
    assert calls == [1] and t.N == 1          # traced once for its shape (eval_shape), not run
    np.testing.assert_allclose(t.z0_given, [0.02])
    assert float(t.z0[0]) == pytest.approx(0.0, abs=1e-12)     # projected: the equilibrium at u = 0
    t2 = t.with_params(k=4.0)
    np.testing.assert_allclose(t2.z0_given, [0.04])          # re-evaluated for the new params
    same = h.Task(W, z0=[0.02], u0=[0.0, 0.0], params={"k": 2.0}, **BOX2)
    np.testing.assert_array_equal(same.z0, t.z0)
    with pytest.raises(ValueError, match=r"z0\(params\)"):
        h.Task(W, z0=lambda p: jnp.zeros((2, 2)), u0=[0.0, 0.0], params={"k": 2.0}, **BOX2)
    with pytest.raises(ValueError, match=r"z0\(params\) failed"):
        h.Task(W, z0=lambda p: p["missing"], u0=[0.0, 0.0], params={"k": 2.0}, **BOX2)
