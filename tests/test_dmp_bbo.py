"""DMP-BBO: the DMP (closed form, shapes, vmap), the optax-shaped BBO updater, the optimiser on a task."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import hapticrrt_jax as h
from hapticrrt_jax.baselines import bbo, dmp, dmp_bbo


def _zero(cfg, g, y0):
    return dmp.integrate(cfg, jnp.zeros((cfg.n_dims, cfg.n_basis)), g, y0, jnp.ones(cfg.n_dims))


def test_zero_weight_dmp_is_the_critically_damped_solution_first_order_in_the_step():
    g, y0 = jnp.array([1.0, -2.0]), jnp.array([0.0, 0.5])
    errs = []
    for sub in (10, 20, 40):
        cfg = dmp.DMPConfig(n_dims=2, n_points=51, substeps=sub)
        y = _zero(cfg, g, y0)
        assert y.shape == (51, 2) and y.dtype == jnp.float64
        ref = dmp.critically_damped(cfg, g, y0, jnp.linspace(0.0, 1.0, 51))
        errs.append(float(jnp.max(jnp.abs(y - ref))))
    assert errs[-1] < 0.01 * float(jnp.max(jnp.abs(g - y0)))
    # semi-implicit Euler is first order: halving the step halves the error (measured: 2.003, 2.001;
    # a second-order scheme would give ~4, an error floor ~1)
    for coarse, fine in zip(errs[:-1], errs[1:]):
        assert 1.7 < coarse / fine < 2.3
    np.testing.assert_allclose(y[0], y0)


def test_forcing_fades_so_any_weights_end_at_the_goal():
    cfg = dmp.DMPConfig(n_dims=1, n_points=65, substeps=16)
    w = jnp.full((1, 10), 0.5)
    y = dmp.integrate(cfg, w, jnp.array([0.3]), jnp.array([0.0]), jnp.array([1.0]))
    y0 = _zero(cfg, jnp.array([0.3]), jnp.array([0.0]))
    assert float(jnp.max(jnp.abs(y - y0))) > 0.1  # the weights shape the path ...
    assert abs(float(y[-1, 0]) - 0.3) < 0.02  # ... but it still converges to g


def test_rbf_widths_intersect_at_the_given_height():
    cfg = dmp.DMPConfig(n_dims=1, n_basis=6, intersection=0.5)
    c, hw = cfg.centres_widths()
    mid = 0.5 * (c[0] + c[1])
    assert float(jnp.exp(-hw[0] * (mid - c[0]) ** 2)) == pytest.approx(0.5, rel=1e-12)
    assert np.all(np.diff(np.asarray(c)) < 0)  # evenly spaced in time, decreasing in phase


def test_integrate_vmaps_over_weights():
    cfg = dmp.DMPConfig(n_dims=2, n_points=17)
    ws = jax.random.normal(jax.random.key(0), (5, 2, 10))
    f = lambda w: dmp.integrate(cfg, w, jnp.ones(2), jnp.zeros(2), jnp.ones(2))  # noqa: E731
    batched = jax.jit(jax.vmap(f))(ws)
    for i in range(5):
        np.testing.assert_allclose(batched[i], f(ws[i]), rtol=1e-12, atol=1e-14)


def test_fit_recovers_a_dmp_from_its_own_trajectory_and_follows_a_polyline():
    cfg = dmp.DMPConfig(n_dims=2)
    scale, y0, g = np.array([0.04, 0.06]), np.array([0.002, 0.02]), np.array([0.0, -0.02])
    w = 0.3 * np.asarray(jax.random.normal(jax.random.key(3), (2, 10)))
    y = np.asarray(dmp.integrate(cfg, w, g, y0, scale))
    wf, gf = dmp.fit(cfg, y, scale)
    assert wf.shape == (2, 10) and gf.shape == (2,) and wf.dtype == np.float64
    np.testing.assert_allclose(dmp.integrate(cfg, wf, gf, y0, scale), y, atol=1e-6)  # m; the ridge costs < 1 um
    # without the ridge the weights themselves come back, and the goal is fitted, not the last
    # point (the trajectory has not converged to it at t = 1)
    assert abs(y[-1, 0] - g[0]) > 1e-4
    w0, g0 = dmp.fit(cfg, y, scale, reg=0.0)
    np.testing.assert_allclose(w0, w, atol=1e-6)
    np.testing.assert_allclose(g0, g, atol=1e-10)
    # a press-push-release polyline (corners a DMP cannot follow) is matched to about a millimetre,
    # and better with more basis functions
    P = np.array([[0.002, 0.02], [-0.015, 0.02], [-0.015, -0.02], [0.002, -0.02]])
    demo = np.concatenate([np.linspace(P[i], P[i + 1], 11, endpoint=False) for i in range(3)] + [P[-1:]])
    errs = []
    for nb in (10, 30):
        c = dmp.DMPConfig(n_dims=2, n_basis=nb)
        wf, gf = dmp.fit(c, demo, scale)
        errs.append(np.max(np.abs(np.asarray(dmp.integrate(c, wf, gf, demo[0], scale)) - dmp.resample(demo, 33))))
    assert errs[0] < 1.5e-3 and errs[1] < 0.1 * errs[0]


def test_resample_and_fit_reject_bad_demonstrations():
    np.testing.assert_allclose(dmp.resample([[0.0], [1.0]], 5)[:, 0], [0, 0.25, 0.5, 0.75, 1.0])
    with pytest.raises(ValueError, match="M >= 2"):
        dmp.resample(np.zeros((1, 2)), 5)
    with pytest.raises(ValueError, match="finite"):
        dmp.resample([[0.0], [np.nan]], 5)
    with pytest.raises(ValueError, match="3 dimensions, the DMP 2"):
        dmp.fit(dmp.DMPConfig(n_dims=2), np.zeros((4, 3)), 1.0)
    with pytest.raises(ValueError, match="scale"):
        dmp.fit(dmp.DMPConfig(n_dims=1), np.zeros((4, 1)), 0.0)


def test_dmp_config_rejects_bad_values():
    with pytest.raises(ValueError):
        dmp.DMPConfig(n_dims=0)
    with pytest.raises(ValueError):
        dmp.DMPConfig(n_dims=1, s_end=1.5)


@pytest.mark.parametrize("weighting", bbo.WEIGHTINGS)
def test_cost_weights_prefer_low_costs(weighting):
    costs = jnp.array([3.0, 1.0, 2.0, jnp.nan, 5.0, 4.0, 0.5, 6.0])
    w = bbo.cost_weights(costs, weighting)
    assert float(jnp.sum(w)) == pytest.approx(1.0)
    assert float(w[3]) == 0.0  # non-finite cost
    assert float(w[6]) == float(jnp.max(w)) > 0  # the best (CEM: tied with the other elite)
    order = np.argsort(np.asarray(costs)[[0, 1, 2, 4, 5, 6, 7]])
    wf = np.asarray(w)[[0, 1, 2, 4, 5, 6, 7]]
    assert np.all(np.diff(wf[order]) <= 1e-15)  # non-increasing with cost


def test_pi_bb_weights_formula():
    c = jnp.array([1.0, 2.0, 3.0])
    w = bbo.cost_weights(c, "pi-bb", h=10.0)
    raw = np.exp(-10.0 * (np.array([1.0, 2.0, 3.0]) - 1.0) / 2.0)
    np.testing.assert_allclose(w, raw / raw.sum(), rtol=1e-12)


def test_sgd_one_is_the_classic_reward_weighted_average_and_update_is_pure():
    opt = bbo.bbo(weighting="pi-bb", covariance="decay", decay=0.5)
    st = opt.init(jnp.zeros(3), 0.04)
    samples = opt.sample(st, jax.random.key(1), 8)
    assert samples.shape == (8, 3)
    costs = jnp.sum(samples ** 2, axis=1)
    new = opt.update(st, samples, costs)
    w = bbo.cost_weights(costs, "pi-bb")
    np.testing.assert_allclose(new.mean, jnp.sum(w[:, None] * samples, axis=0), rtol=1e-12)
    np.testing.assert_allclose(new.var, 0.02)
    assert int(new.count) == 1 and float(jnp.max(jnp.abs(st.mean))) == 0.0
    adam = bbo.bbo(optimizer=optax.adam(0.05))
    st2 = adam.update(adam.init(jnp.zeros(3), 0.04), samples, costs)
    assert not np.allclose(st2.mean, new.mean)
    adapt = bbo.bbo(covariance="adapt")
    st3 = adapt.update(adapt.init(jnp.zeros(3), 0.04), samples, costs)
    np.testing.assert_allclose(st3.var, jnp.sum(w[:, None] * samples ** 2, axis=0), rtol=1e-12)


def test_bbo_minimises_a_quadratic():
    opt = bbo.bbo(covariance="decay", decay=0.97)
    target = jnp.array([0.7, -0.3, 0.2])

    @jax.jit
    def run(key):
        def step(st, k):
            x = opt.sample(st, k, 16)
            return opt.update(st, x, jnp.sum((x - target) ** 2, axis=1)), None
        st, _ = jax.lax.scan(step, opt.init(jnp.zeros(3), 0.25), jax.random.split(key, 150))
        return st.mean

    assert float(jnp.max(jnp.abs(run(jax.random.key(0)) - target))) < 0.05


def test_bad_updater_options():
    with pytest.raises(ValueError, match="weighting"):
        bbo.bbo(weighting="x")
    with pytest.raises(ValueError, match="covariance"):
        bbo.bbo(covariance="x")


@pytest.fixture(scope="module")
def pendulum_runs():
    t = h.load_task("pendulum")
    return t, dmp_bbo.optimize(t, key=0, max_updates=60), dmp_bbo.optimize(t, key=0, max_updates=60)


def test_optimize_reaches_the_goal_and_reports_the_pure_haptic_distance(pendulum_runs):
    t, r, again = pendulum_runs
    assert r.goal_reached
    assert r.control_path.shape == (33, t.K) and r.object_path.shape == (33, t.N)
    tr = h.as_trajectory(r)
    assert tr.method == "dmp-bbo" and tr.executed and tr.goal_reached and tr.haptic_distance == r.haptic_distance
    assert r.learning_curve.shape == (r.updates,) and r.rollouts == r.updates * 17 + (not r.converged)
    assert r.learning_curve[-1] < 0.1 * r.learning_curve[0]
    ex = h.execute(t, r.control_path)
    assert ex.goal_reached
    assert ex.haptic_distance == pytest.approx(r.haptic_distance, rel=1e-6)
    assert r.cost == pytest.approx(r.haptic_distance, rel=1e-9)  # at the goal, no penalty remains
    assert again.compile_s == 0.0 and r.compile_s > 0
    np.testing.assert_array_equal(again.theta, r.theta)  # same key, same answer


def test_the_answer_is_the_last_evaluated_mean_if_converged_else_the_updated_mean(pendulum_runs):
    """One rollout call site: converged, the answer is the mean's rollout of the last round (no
    rollout more); at the budget, one more round rolls out the mean after the last update."""
    t, _, _ = pendulum_runs
    c = dmp_bbo.optimize(t, key=0, max_updates=60, tol=10.0, window=2)
    assert c.converged and 2 <= c.updates < 60 and c.rollouts == c.updates * 17
    assert c.cost == c.learning_curve[-1] and c.haptic_distance == c.haptic_curve[-1]
    assert c.goal_reached and c.reached_curve[-1]
    b = dmp_bbo.optimize(t, key=0, max_updates=60, tol=0.0, window=2)   # the same program (tol is traced)
    assert b.compile_s == 0.0 and not b.converged and b.updates == 60 and b.rollouts == 60 * 17 + 1
    np.testing.assert_array_equal(b.learning_curve[:c.updates], c.learning_curve)
    assert b.cost != b.learning_curve[-1]   # the updated mean, not the last evaluated one
    for r in (c, b):
        ex = h.execute(t, r.control_path)
        assert ex.goal_reached == r.goal_reached
        assert ex.haptic_distance == pytest.approx(r.haptic_distance, rel=1e-6)


def test_force_limit_is_part_of_the_cost_and_of_the_goal_test(pendulum_runs):
    """The task's force limit (a planner setting that makes nodes beyond it dead ends) binds DMP-BBO too."""
    t, r, _ = pendulum_runs
    peak = np.abs(r.forces).max(axis=0)
    assert r.config["force_limit"] == [math.inf] * t.K  # the pendulum has none: the same run as before
    unlimited = dmp_bbo.optimize(t, key=0, max_updates=60, force_limit=math.inf)
    assert unlimited.compile_s == 0.0  # the limit is traced: the same program
    np.testing.assert_array_equal(unlimited.learning_curve, r.learning_curve)
    f = 0.5 * peak
    m = dmp_bbo.optimize(t, key=0, max_updates=60, force_limit=f)
    assert m.compile_s == 0.0 and m.config["force_limit"] == pytest.approx(list(f))
    assert m.learning_curve[0] == r.learning_curve[0]  # the same start (its rollout lost before the limit binds)
    assert not np.array_equal(m.learning_curve[1:], r.learning_curve[1:m.updates])  # then penalised samples
    ex = h.execute(t, m.control_path, force_limit=f)
    assert ex.goal_reached == m.goal_reached
    if m.goal_reached:
        assert np.all(ex.peak_force <= f * (1 + 1e-6))
    else:
        assert m.cost > m.haptic_distance
    assert not h.execute(t, r.control_path, force_limit=f).goal_reached  # the unlimited answer fails it


def test_map_lanes_give_the_vmap_answer(pendulum_runs):
    """``lanes="map"`` (rollouts one after another) optimises exactly as the one ``vmap`` does, up to round-off."""
    t, r, _ = pendulum_runs
    assert r.config["lanes"] == "vmap"  # the pendulum's planner setting (the default)
    m = dmp_bbo.optimize(t, key=0, max_updates=60, lanes="map")
    assert m.config["lanes"] == "map" and m.compile_s > 0
    assert m.updates == r.updates and m.goal_reached == r.goal_reached
    np.testing.assert_allclose(m.theta, r.theta, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(m.learning_curve, r.learning_curve, rtol=1e-6)
    with pytest.raises(ValueError, match="lanes"):
        dmp_bbo.optimize(t, key=0, lanes="pmap")


def test_task_option_dmp_bbo_gives_defaults_that_keywords_override(pendulum_runs):
    """The task's ``dmp_bbo`` holds defaults for optimize()'s keywords; the planner ignores it."""
    from hapticrrt_jax._settings import settings_for
    t, r, _ = pendulum_runs
    eps = r.config["epsilon"]
    tt = t.replace(dmp_bbo={**t.dmp_bbo, "epsilon": 2.0 * eps, "max_updates": 1})
    a = dmp_bbo.optimize(tt, key=0)
    assert a.config["epsilon"] == 2.0 * eps and a.config["w_goal"] == pytest.approx(100.0 * eps)
    assert a.config["max_updates"] == 1 and a.updates == 1
    b = dmp_bbo.optimize(tt, key=0, epsilon=eps)  # an explicit keyword wins
    assert b.config["epsilon"] == eps and b.config["max_updates"] == 1
    np.testing.assert_allclose(b.learning_curve, r.learning_curve[:1], rtol=1e-9)  # the same first update
    assert settings_for(tt, 10).to_dict() == settings_for(t, 10).to_dict()  # not a planner setting
    with pytest.raises(ValueError, match="unknown optimize"):
        dmp_bbo.optimize(t.replace(dmp_bbo={"sigmaa": 0.1}), key=0)
    with pytest.raises(TypeError, match="mapping"):
        t.replace(dmp_bbo=0.5)


def test_optimize_rejects_bad_input():
    t = h.load_task("pendulum")
    with pytest.raises(ValueError, match="no goal"):
        dmp_bbo.optimize(t.replace(goal=None), key=0)
    with pytest.raises(ValueError, match="samples"):
        dmp_bbo.optimize(t, key=0, samples=1)
    with pytest.raises(ValueError, match="u_goal must be 2 finite"):
        dmp_bbo.optimize(t, key=0, u_goal=[0.0])
    with pytest.raises(ValueError, match="outside the control box"):
        dmp_bbo.optimize(t, key=0, u_goal=np.asarray(t.u_high) + 1.0)


def test_u_goal_is_the_initial_dmp_goal(caplog):
    """Without a learnt goal and with no exploration, the mean's trajectory is the zero-weight DMP to u_goal."""
    t = h.load_task("pendulum")
    g = np.asarray(t.u0) + 0.3 * (np.asarray(t.u_high) - np.asarray(t.u_low))
    key = jax.random.key(0)
    t.check()
    with jax.log_compiles(True), caplog.at_level("WARNING"):
        caplog.clear()
        r = dmp_bbo.optimize(t, key=key, max_updates=1, sigma=1e-12, learn_goal=False, u_goal=g)
        compiled = [m.getMessage()[:40] for m in caplog.records if m.getMessage().startswith("Compiling")]
    # its program and nothing else (host values stay numpy: no eager kernels outside compile_s)
    assert len(compiled) == (1 if r.compile_s > 0 else 0), compiled
    assert r.config["u_goal_init"] == pytest.approx(list(g))
    np.testing.assert_allclose(r.control_path[0], t.u0, atol=1e-12)
    np.testing.assert_allclose(r.control_path[-1], g, atol=1e-3 * float(np.max(t.u_high - t.u_low)))


def test_demo_sets_the_initial_dmp_and_is_validated():
    """With no exploration the mean stays the DMP fitted to the demonstration."""
    t = h.load_task("pendulum")
    lo, hi = np.asarray(t.u_low), np.asarray(t.u_high)
    u0 = np.asarray(t.u0)
    bend = u0 + np.array([0.3, 0.1]) * (hi - lo)
    end = u0 + np.array([-0.1, 0.5]) * (hi - lo)
    demo = np.concatenate([np.linspace(u0, bend, 8, endpoint=False), np.linspace(bend, end, 9)])
    r = dmp_bbo.optimize(t, key=0, max_updates=1, sigma=1e-12, demo=demo)
    assert r.config["demo"] is True
    fitted = dmp.resample(demo, 33)
    assert np.max(np.abs(r.control_path - fitted)) < 0.03 * float(np.max(hi - lo))
    # it passes the bend, which a zero-weight DMP from the start to the demo's end never does
    assert np.min(np.abs(r.control_path - bend).sum(axis=1)) < 0.05 * float(np.max(hi - lo))
    with pytest.raises(ValueError, match="not both"):
        dmp_bbo.optimize(t, key=0, demo=demo, u_goal=end)
    with pytest.raises(ValueError, match=r"shape \(M, 2\)"):
        dmp_bbo.optimize(t, key=0, demo=demo[:, :1])
    with pytest.raises(ValueError, match="start at the task's start"):
        dmp_bbo.optimize(t, key=0, demo=demo[1:])
    with pytest.raises(ValueError, match="control box"):
        dmp_bbo.optimize(t, key=0, demo=np.concatenate([demo, [hi + 1.0]]))
    with pytest.raises(ValueError, match="finite"):
        dmp_bbo.optimize(t, key=0, demo=np.concatenate([demo, [[np.nan, 0.0]]]))


def test_cli_optimize_json(pendulum_runs, capsys):
    import json

    from hapticrrt_jax.cli import main

    assert main(["optimize", "pendulum", "--updates", "60", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["goal_reached"] is True and out["compile_s"] == 0.0  # the fixture's program, reused
    assert out["haptic_distance"] == pytest.approx(pendulum_runs[1].haptic_distance)


def test_optimize_batch_runs_every_seed_as_one_program_and_matches_single_runs(pendulum_runs):
    t, r0, _ = pendulum_runs
    singles = [r0] + [dmp_bbo.optimize(t, key=s, max_updates=60) for s in (1, 2)]
    batch = dmp_bbo.optimize_batch(t, keys=[0, 1, 2], max_updates=60)
    assert len(batch) == 3
    assert batch[0].compile_s > 0 and all(b.compile_s == batch[0].compile_s for b in batch)
    assert all(b.config["batch"] == 3 for b in batch)
    assert batch[0].run_s == pytest.approx(batch[0].config["batch_run_s"] / 3)
    for s, b in zip(singles, batch):
        # each lane is optimize()'s loop: same number of updates, same answer up to round-off
        assert b.updates == s.updates and b.goal_reached == s.goal_reached
        np.testing.assert_allclose(b.theta, s.theta, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(b.learning_curve, s.learning_curve, rtol=1e-6)
        assert b.haptic_distance == pytest.approx(s.haptic_distance, rel=1e-6)
    assert len({b.updates for b in batch}) > 1 or not np.allclose(batch[0].theta, batch[1].theta)
    # a second batch of the same size reuses the program; an empty one is an error
    again = dmp_bbo.optimize_batch(t, keys=[5, 6, 7], max_updates=60)
    assert again[0].compile_s == 0.0
    with pytest.raises(ValueError, match="at least one key"):
        dmp_bbo.optimize_batch(t, keys=[])
