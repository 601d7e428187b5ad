"""One extension: statuses, landing on epsilon, the haptic obstacle, vmap consistency."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax._extend import ExtendConfig, ExtendParams, extend
from hapticrrt_jax._settings import settings_for
from conftest import LAMBDA_FOLD, fold_dead_u0, nan_region

S = h.Status


def params_for(task, epsilon, max_length, lam=None):
    lam = task.haptic_threshold if lam is None else lam
    return ExtendParams(epsilon=jnp.asarray(epsilon), eta=jnp.asarray(3.0), log_lambda=jnp.asarray(math.log(lam)),
                        max_length=jnp.asarray(max_length), u_low=task.u_low, u_high=task.u_high,
                        rtol=jnp.asarray(1e-5), atol=jnp.asarray(1e-8))


@functools.lru_cache(maxsize=None)
def _ext(W3):
    return jax.jit(lambda z, u, d, ep, p: extend(W3, p, z, u, d, ep, ExtendConfig()))


def run(task, z, u, d, ep):
    return _ext(task.W3)(jnp.asarray(z), jnp.asarray(u), jnp.asarray(d, dtype=jnp.float64), ep, task.params)


def test_lands_on_epsilon(pendulum_task):
    eps = 0.5
    for d in ([1.0, 0.0], [0.0, 1.0], [np.sqrt(0.5), -np.sqrt(0.5)]):
        r = run(pendulum_task, pendulum_task.z0, pendulum_task.u0, d, params_for(pendulum_task, eps, 0.3))
        assert int(r.status) == S.REACHED_EPSILON
        assert abs(float(r.phi) - eps) < 0.01 * eps
        assert float(r.residual) <= 1e-8 * pendulum_task.force_scale
        assert not bool(r.dead_end)
        np.testing.assert_allclose(np.linalg.norm(r.u - pendulum_task.u0), float(r.length), rtol=1e-12)


def test_phi_is_controlled_relative_to_epsilon(pendulum_task):
    """``phi_atol``: phi's error is measured against ``max(atol, phi_atol)``, not ``atol`` alone.

    On this edge the step size was set by ``phi`` at ``atol = 1e-8``, a relative
    accuracy of 2e-8 of epsilon against ``rtol = 1e-5`` on ``z``: with ``phi_atol
    = rtol * epsilon`` it takes fewer steps and ends
    where ``phi = epsilon`` to the same relative accuracy. Below ``atol`` it
    changes nothing. The planner's setting ``phi_tol`` (default 0) sets it to ``phi_tol * epsilon``.
    """
    t, eps = pendulum_task, 0.5
    f = jax.jit(lambda ep: extend(t.W3, t.params, t.z0, t.u0, jnp.array([1.0, 0.0]), ep, ExtendConfig()))
    ep = params_for(t, eps, 0.3)
    tight, rel = f(ep), f(ep._replace(phi_atol=ep.rtol * eps))
    assert int(tight.status) == int(rel.status) == S.REACHED_EPSILON
    assert int(rel.num_steps) < int(tight.num_steps)
    assert abs(float(rel.length) - float(tight.length)) <= 1e-5 * float(tight.length)
    assert abs(float(rel.phi) - eps) <= 1e-6 * eps
    below = f(ep._replace(phi_atol=0.5 * ep.atol))
    for a, b in zip(below, tight):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    P = h._planner
    assert float(P._plan_params(t, settings_for(t, 100), True).ext.phi_atol) == 0.0  # the default
    s = settings_for(t, 100, phi_tol=1e-5)
    assert float(P._plan_params(t, s, True).ext.phi_atol) == 1e-5 * s.epsilon
    with pytest.raises(ValueError, match="phi_tol"):
        settings_for(t, 100, phi_tol=-1.0)


def test_max_length_and_left_box(pendulum_task):
    # a huge epsilon: the control travels max_length
    r = run(pendulum_task, pendulum_task.z0, pendulum_task.u0, [1.0, 0.0], params_for(pendulum_task, 1e6, 0.05))
    assert int(r.status) == S.MAX_LENGTH and float(r.length) == pytest.approx(0.05, rel=1e-12)
    # heading for the box edge at x = 0.45
    r = run(pendulum_task, pendulum_task.z0, pendulum_task.u0, [1.0, 0.0], params_for(pendulum_task, 1e6, 10.0))
    assert int(r.status) == S.LEFT_BOX
    assert float(r.u[0]) == pytest.approx(0.45, abs=1e-12)
    # on the edge and heading out: zero length
    r = run(pendulum_task, pendulum_task.z0, jnp.array([0.45, -0.3]), [1.0, 0.0], params_for(pendulum_task, 1e6, 1.0))
    assert int(r.status) == S.LEFT_BOX and float(r.length) == 0.0


def test_haptic_obstacle_at_the_closed_form_fold(fold_task):
    u0_d, z_d = fold_dead_u0()
    r = run(fold_task, fold_task.z0, fold_task.u0, [-1.0, 0.0], params_for(fold_task, 1e6, 2.0))
    assert int(r.status) == S.HAPTIC_OBSTACLE and bool(r.dead_end)
    # the fold itself is at u0 = -2 / (3 sqrt 3) = -0.3849002; det = lambda 6e-7 before it
    assert float(r.u[0]) == pytest.approx(u0_d, abs=1e-7)
    assert float(r.u[0]) > -2 / (3 * np.sqrt(3))
    # z ~ sqrt(u - u_fold) is so sensitive here that 2e-5 is tight
    assert float(r.z[0]) == pytest.approx(z_d, abs=2e-5)
    # the returned node is the last stable state: on the manifold, Wzz ~ lambda > 0
    assert float(r.residual) <= 1e-8 * fold_task.force_scale
    assert 3 * float(r.z[0]) ** 2 - 1 == pytest.approx(LAMBDA_FOLD, rel=0.05)


def test_nan_ahead_is_a_status_not_a_crash():
    t = h.Task(nan_region, z0=[1.0], u0=[0.0, 0.0], u_low=[-1.0, -1.0], u_high=[1.0, 1.0])
    r = run(t, t.z0, t.u0, [0.0, 1.0], params_for(t, 1e6, 2.0))
    assert int(r.status) in (S.NONFINITE, S.HAPTIC_OBSTACLE, S.SOLVER_LIMIT)
    assert bool(r.dead_end)
    assert np.all(np.isfinite(r.z)) and float(r.u[1]) <= 0.5
    assert float(r.residual) <= 1e-8 * t.force_scale


def test_vmap_equals_single(coupled_task):
    rng = np.random.default_rng(3)
    D = rng.standard_normal((6, 2))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    ep = params_for(coupled_task, 0.2, 0.3)
    batched = jax.jit(jax.vmap(lambda d: extend(coupled_task.W3, None, coupled_task.z0, coupled_task.u0, d, ep)))(
        jnp.asarray(D))
    for i in range(6):
        single = run(coupled_task, coupled_task.z0, coupled_task.u0, D[i], ep)
        for name in ("z", "u", "phi", "status", "dead_end"):
            np.testing.assert_allclose(np.asarray(getattr(batched, name))[i], np.asarray(getattr(single, name)),
                                       rtol=1e-9, atol=1e-12, err_msg=name)


def test_extension_program_holds_no_host_callback(coupled_task):
    """JAX's persistent compilation cache refuses any program with a host callback. Lowered only."""
    ep = params_for(coupled_task, 0.1, 0.5)
    lowered = jax.jit(lambda z, u, d, ep: extend(coupled_task.W3, None, z, u, d, ep)).lower(
        coupled_task.z0, coupled_task.u0, jnp.array([1.0, 0.0]), ep)
    text = lowered.as_text()
    assert "stablehlo.while" in text  # the solve is in there
    assert "callback" not in text


def test_the_potential_is_differentiated_at_one_place_in_the_program(coupled_task):
    """XLA's compile time follows the program's size, and W's second derivatives are its largest
    part: the extension's one loop evaluates them at one call site, for every stage, look-ahead,
    root-finder candidate and polish step (a marker operation in W counts them)."""
    def W3(z, u, p):
        return coupled_task.W3(z, u, p) + 0.0 * jnp.sinh(z[0])

    ep = params_for(coupled_task, 0.1, 0.5)
    text = jax.jit(lambda z, u, d: extend(W3, None, z, u, d, ep)).lower(
        coupled_task.z0, coupled_task.u0, jnp.array([1.0, 0.0])).as_text()
    assert text.count("call @directional_hessian") == 1
    assert "z_grad_hessian" not in text and "split_hessian" not in text
    # W itself (and so its sinh) appears only inside that one Hessian kernel
    body = text[text.index("func.func private @directional_hessian"):]
    assert text.count("sinh") == body.count("sinh") >= 1


def test_force_is_minus_the_control_gradient_at_the_new_node(coupled_task):
    t = coupled_task
    r = run(t, t.z0, t.u0, [0.6, 0.8], params_for(t, 0.1, 0.5))
    np.testing.assert_allclose(r.force, -jax.grad(t.W3, argnums=1)(r.z, r.u, t.params), rtol=1e-12, atol=1e-14)


def test_solvers_agree_and_bosh3_takes_more_steps(pendulum_task):
    """The Runge-Kutta pairs integrate the same ODE: the same node to their tolerances."""
    t = pendulum_task
    ep = params_for(t, 0.5, 0.3)
    out = {s: jax.jit(lambda ep, s=s: extend(t.W3, t.params, t.z0, t.u0, jnp.array([1.0, 0.0]), ep,
                                              ExtendConfig(solver=s)))(ep) for s in ("dopri5", "bosh3")}
    assert int(out["dopri5"].status) == int(out["bosh3"].status) == S.REACHED_EPSILON
    np.testing.assert_allclose(out["bosh3"].u, out["dopri5"].u, rtol=0, atol=1e-4)
    assert int(out["bosh3"].num_steps) > int(out["dopri5"].num_steps)
    with pytest.raises(ValueError, match="unknown solver"):
        extend(t.W3, t.params, t.z0, t.u0, jnp.array([1.0, 0.0]), ep, ExtendConfig(solver="euler"))


def test_look_ahead_only_near_the_obstacle_changes_nothing(fold_task, monkeypatch):
    """The obstacle margin's Newton look-ahead runs only where det Wzz < LOOKAHEAD_FACTOR * lambda.

    Lanes towards the fold (the look-ahead matters there) and away from it, in
    one vmap: each lane equals the same extension alone, and equals the
    extension that looks ahead at every margin evaluation (the rule before the
    gate), so skipping it far from the obstacle changes no node.
    """
    from hapticrrt_jax import _extend

    ep = params_for(fold_task, 1e6, 2.0)
    D = jnp.asarray([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-np.sqrt(0.5), np.sqrt(0.5)]])

    def batch():
        f = jax.vmap(lambda d: extend(fold_task.W3, fold_task.params, fold_task.z0, fold_task.u0, d, ep))
        return jax.jit(f)(D)

    gated = batch()
    assert [int(gated.status[i]) for i in (0, 3)] == [S.HAPTIC_OBSTACLE] * 2  # the fold lanes need the look-ahead
    # two lanes stay far from it the whole way (det Wzz >= 650 lambda at their ends): gated there
    assert [int(c) for c in gated.status[1:3]] == [S.LEFT_BOX, S.LEFT_BOX]
    assert np.all(np.asarray(gated.logdet[1:3]) - math.log(LAMBDA_FOLD) > math.log(_extend.LOOKAHEAD_FACTOR))
    monkeypatch.setattr(_extend, "_LOG_LOOKAHEAD", math.inf)  # read when traced: every margin looks ahead
    always = batch()
    for i in range(D.shape[0]):
        single = jax.jit(lambda d: extend(fold_task.W3, fold_task.params, fold_task.z0, fold_task.u0, d, ep))(D[i])
        for name in ("z", "u", "phi", "status", "dead_end"):
            np.testing.assert_allclose(np.asarray(getattr(gated, name))[i], np.asarray(getattr(always, name))[i],
                                       rtol=1e-12, atol=1e-14, err_msg=f"lane {i} {name}: gated vs always")
            np.testing.assert_allclose(np.asarray(getattr(single, name)), np.asarray(getattr(always, name))[i],
                                       rtol=1e-12, atol=1e-14, err_msg=f"lane {i} {name}: single vs batch")


def test_polish_goes_on_until_the_node_is_on_the_manifold_or_makes_it_a_dead_end(coupled_task):
    """``res_tol``: without Newton steps of its own (``polish_iters=0``) the node keeps the ODE's drift;
    with a finite ``res_tol`` the polish steps on until ``max|Wz| <= res_tol``; one it cannot meet is a dead end."""
    t = coupled_task
    cfg = ExtendConfig(polish_iters=0)
    f = jax.jit(lambda ep: extend(t.W3, t.params, t.z0, t.u0, jnp.array([0.6, 0.8]), ep, cfg))
    ep = params_for(t, 0.1, 0.5)._replace(rtol=jnp.asarray(1e-3), atol=jnp.asarray(1e-6))
    drift = f(ep)
    assert int(drift.status) == S.REACHED_EPSILON and not bool(drift.dead_end)
    assert float(drift.residual) > 1e-9  # the integrator's own error, nothing polished
    tol = 1e-12
    tight = f(ep._replace(res_tol=jnp.asarray(tol)))
    assert float(tight.residual) <= tol and not bool(tight.dead_end)
    np.testing.assert_allclose(tight.u, drift.u, rtol=0, atol=0)  # the same control: only z is polished
    assert 0 < np.max(np.abs(np.asarray(tight.z - drift.z))) < 1e-3  # a drift of rtol 1e-3, corrected
    unmeetable = f(ep._replace(res_tol=jnp.asarray(-1.0)))
    assert bool(unmeetable.dead_end) and int(unmeetable.status) == S.REACHED_EPSILON


def test_polish_backtracks_where_the_full_newton_step_overshoots():
    """A refused Newton step is halved for the next pass instead of being tried again.

    ``W = sqrt(1 + z^2) - u z`` (convex, minimum at ``z = u / sqrt(1 - u^2)``): from ``z = 2`` the
    full Newton step lands at ``-z^3 = -8`` and its half at ``-3``, both with a larger ``|Wz|``;
    the quarter step lands at ``-0.5``, and Newton converges from there. Without backtracking
    the polish kept ``z = 2`` (``|Wz| = 0.89``) and the node was a dead end.
    """
    def W3(z, u, p):
        return jnp.sqrt(1.0 + z[0] ** 2) - u[0] * z[0]

    ep = ExtendParams(epsilon=jnp.asarray(1e3), eta=jnp.asarray(3.0), log_lambda=jnp.asarray(math.log(1e-12)),
                      max_length=jnp.asarray(1e-9), u_low=jnp.array([-1.0]), u_high=jnp.array([1.0]),
                      rtol=jnp.asarray(1e-5), atol=jnp.asarray(1e-8), res_tol=jnp.asarray(1e-12))
    r = jax.jit(lambda z: extend(W3, None, z, jnp.array([0.0]), jnp.array([1.0]), ep, ExtendConfig()))(
        jnp.array([2.0]))
    assert int(r.status) == S.MAX_LENGTH and not bool(r.dead_end)
    assert float(r.residual) <= 1e-12
    u = float(r.u[0])
    np.testing.assert_allclose(float(r.z[0]), u / math.sqrt(1.0 - u * u), rtol=0, atol=1e-12)


def test_stall_rejections_stop_a_solve_creeping_into_a_fold(fold_task):
    """``stall_rejections``: a solve whose steps keep reaching past a fold stops early, at the same place.

    With a threshold far below any ``det Wzz`` the event cannot see the fold, every step that reaches
    past it has an indefinite ``Wzz`` at a stage and is rejected, and the solve creeps up to the fold
    until ``max_steps``. With the budget it stops after that many such rejections, as ``SOLVER_LIMIT``
    short of the fold; a solve that meets no fold is the same, bit for bit.
    """
    t = fold_task
    u_fold = -2 / (3 * np.sqrt(3))
    f = jax.jit(lambda d, stall: extend(t.W3, t.params, t.z0, t.u0, d,
                                        params_for(t, 1e6, 2.0, lam=1e-300)._replace(stall_rejections=stall)))
    towards, away = jnp.asarray([-1.0, 0.0]), jnp.asarray([1.0, 0.0])
    creep = f(towards, jnp.inf)
    stop = f(towards, jnp.asarray(8.0))
    assert int(creep.status) == int(stop.status) == S.SOLVER_LIMIT
    assert int(creep.num_steps) == ExtendConfig().max_steps and int(stop.num_steps) < 32
    assert abs(float(creep.u[0]) - u_fold) < 1e-6  # crept up to the fold
    # stopped short of it (this fold is smooth: 5.5e-3 of the 0.185 travelled; the book's sharp folds
    # moved the nodes by 7e-4 at most)
    assert float(creep.u[0]) < float(stop.u[0]) < u_fold + 0.01
    assert bool(stop.dead_end) and 3 * float(stop.z[0]) ** 2 - 1 > 0  # on the branch, a dead end
    for stall in (8.0, 1.0):
        same = f(away, jnp.asarray(stall))
        for name in ("z", "u", "phi", "status", "num_steps"):
            np.testing.assert_array_equal(np.asarray(getattr(same, name)), np.asarray(getattr(f(away, jnp.inf), name)))
    with pytest.raises(ValueError, match="stall_rejections"):
        h.plan(t, key=0, max_nodes=10, stall_rejections=0)


def test_integration_equals_diffrax_dopri5_on_the_same_ode(coupled_task):
    """Without an event the extension is diffrax's ``Dopri5`` with its ``PIDController``: the same
    steps and the same end state (the reference the loop was written against)."""
    import diffrax

    t = coupled_task
    d = jnp.array([0.6, 0.8])
    ep = params_for(t, 1e9, 0.4)._replace(log_lambda=jnp.asarray(-700.0))  # no event: the whole interval
    cfg = ExtendConfig(polish_iters=0, max_steps=256)
    r = jax.jit(lambda: extend(t.W3, t.params, t.z0, t.u0, d, ep, cfg))()
    assert int(r.status) == S.MAX_LENGTH

    def vf(s, y, args):
        loc = h.derivatives(t, y[:-1], t.u0 + s * d)
        a = jnp.linalg.solve(loc.Wzz, jnp.stack([loc.Wzu @ d, loc.Wz], axis=1))
        zdot = -(a[:, 0] + 3.0 * a[:, 1])
        return jnp.concatenate([zdot, jnp.linalg.norm(loc.Wuu @ d - loc.Wzu.T @ a[:, 0])[None]])

    sol = jax.jit(lambda: diffrax.diffeqsolve(
        diffrax.ODETerm(vf), diffrax.Dopri5(), 0.0, 0.4, 0.05, jnp.concatenate([t.z0, jnp.zeros(1)]),
        stepsize_controller=diffrax.PIDController(rtol=1e-5, atol=1e-8), max_steps=256))()
    assert int(r.num_steps) == int(sol.stats["num_steps"])
    np.testing.assert_allclose(r.phi, sol.ys[-1, -1], rtol=1e-10)
    # the end state before the polish: the residual there is the ODE's own drift, the same in both
    np.testing.assert_allclose(float(r.residual), float(jnp.max(jnp.abs(h.Wz(t, sol.ys[-1, :-1], r.u)))),
                               rtol=1e-6, atol=1e-15)


def test_grouped_while_loop_is_the_same_loop():
    """grouped_while_loop packs the carry's scalars into vectors: the same values as lax.while_loop, for a
    carry of float, int and bool scalars and arrays, alone and under vmap."""
    from hapticrrt_jax._extend import grouped_while_loop

    def body(c):
        i, x, flag, v, y = c["i"], c["x"], c["flag"], c["v"], c["y"]
        x = jnp.where(flag, x * 1.5 + 0.1, x - 0.3)
        return {"i": i + 1, "x": x, "flag": x < 2.0, "v": v * x, "y": [y[0] / 3.0, y[1] + i]}

    def init(x0):
        return {"i": jnp.int32(0), "x": x0, "flag": jnp.asarray(True), "v": jnp.arange(3.0),
                "y": [jnp.float64(1.0), jnp.int32(2)]}

    def cond(c):
        return c["i"] < 12

    for group in (1, 2, 8):
        for x0 in (0.2, 1.9, -4.0):
            a = jax.jit(lambda x0: jax.lax.while_loop(cond, body, init(x0)))(jnp.float64(x0))
            b = jax.jit(lambda x0: grouped_while_loop(cond, body, init(x0), group=group))(jnp.float64(x0))
            for p, q in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
                assert p.dtype == q.dtype and p.shape == q.shape
                np.testing.assert_array_equal(p, q)
        xs = jnp.asarray([0.2, 1.9, -4.0])
        a = jax.jit(jax.vmap(lambda x0: jax.lax.while_loop(cond, body, init(x0))))(xs)
        b = jax.jit(jax.vmap(lambda x0: grouped_while_loop(cond, body, init(x0), group=group)))(xs)
        for p, q in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_array_equal(p, q)


def test_the_extension_with_a_grouped_carry_is_the_plain_loop_bit_for_bit(pendulum_task, monkeypatch):
    """The extension's state machine gives the same bits whether its carry travels grouped or not."""
    from hapticrrt_jax import _extend

    rng = np.random.default_rng(7)
    D = rng.standard_normal((6, 2))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    t = pendulum_task
    eps = [params_for(t, 0.3, 0.2), params_for(t, 50.0, 0.6)]  # ends at epsilon; at the length or the box

    def go():
        return [jax.jit(jax.vmap(lambda d: extend(t.W3, t.params, t.z0, t.u0, d, ep)))(jnp.asarray(D)) for ep in eps]

    grouped = go()
    monkeypatch.setattr(_extend, "grouped_while_loop", lambda c, b, i, group=8: jax.lax.while_loop(c, b, i))
    plain = go()
    assert len(set(np.concatenate([np.asarray(r.status) for r in plain]).tolist())) >= 2  # kinds of ending
    for p, q in zip(jax.tree.leaves(plain), jax.tree.leaves(grouped)):
        np.testing.assert_array_equal(p, q)
