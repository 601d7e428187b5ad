"""OMPL's AtlasRRT baseline on the pushed pendulum, and the executed success of any planner.

The OMPL tests are skipped, with the reason, where the optional extra
``atlas`` is not installed; CI installs it.
"""

import builtins
import math

import jax
import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax.baselines import atlas

try:
    atlas.require_ompl()
    HAVE_OMPL = True
except ImportError:
    HAVE_OMPL = False
needs_ompl = pytest.mark.skipif(not HAVE_OMPL, reason="ompl is not installed: pip install \"hapticrrt_jax[atlas]\"")


@pytest.fixture(scope="module")
def impedance():
    light = h.load_task("pendulum_impedance", "light")
    return light, light.with_params(m=0.5)


def test_constraint_jacobian_matches_finite_differences(impedance):
    geom = atlas.geometry(impedance[0])
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = np.array([geom.s0 * rng.uniform(-1.8, 1.0), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])
        J = atlas.constraint_jacobian(q, geom)
        assert J.shape == (1, 3)
        h_ = 1e-6
        fd = [(atlas.constraint_function(q + h_ * e, geom, 0.002) - atlas.constraint_function(q - h_ * e, geom, 0.002))
              / (2 * h_) for e in np.eye(3)]
        np.testing.assert_allclose(J[0], fd, rtol=1e-7, atol=1e-9)


def test_start_lies_on_the_constraint_without_offset(impedance):
    t = impedance[0]
    geom = atlas.geometry(t)
    q0 = np.array([geom.s0 * float(t.z0[0]), *np.asarray(t.u0)])
    # the projected start hangs a few microradians off -pi/2 (the residual contact stiffness)
    assert abs(atlas.constraint_function(q0, geom, 0.0)) < 1e-5
    assert abs(atlas.constraint_function(q0, geom, 0.002) + 0.002) < 1e-5


def test_geometry_rejects_a_task_without_the_pendulum_parameters():
    with pytest.raises(ValueError, match="pushed pendulum only"):
        atlas.geometry(h.load_task("pendulum"))


def test_settings_are_validated():
    with pytest.raises(ValueError, match="s_range"):
        atlas.AtlasSettings(s_range=(0.5, 0.2))
    with pytest.raises(ValueError, match="time_limit"):
        atlas.AtlasSettings(time_limit=0.0)


def test_missing_ompl_is_a_clear_error_naming_the_extra(monkeypatch):
    real_import = builtins.__import__

    def no_ompl(name, *args, **kwargs):
        if name == "ompl" or name.startswith("ompl."):
            raise ImportError("No module named 'ompl'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ompl)
    with pytest.raises(ImportError, match=r"hapticrrt_jax\[atlas\]"):
        atlas.require_ompl()


@needs_ompl
def test_planned_path_satisfies_the_constraint_and_is_seeded(impedance):
    t = impedance[0]
    geom = atlas.geometry(t)
    r = atlas.plan(t, seed=3)
    assert r.solved and r.plan_s > 0
    q = np.column_stack([geom.s0 * r.theta_path, r.finger_path])
    viol = np.array([atlas.constraint_function(x, geom, r.settings.offset) for x in q])
    assert np.max(np.abs(viol)) <= 2 * r.settings.tolerance and r.max_violation == pytest.approx(np.max(np.abs(viol)))
    along = np.cos(r.theta_path) * r.finger_path[:, 0] + np.sin(r.theta_path) * r.finger_path[:, 1]
    lo, hi = r.settings.s_range
    assert np.all(along >= lo * geom.L - 1e-9) and np.all(along <= hi * geom.L + 1e-9)
    assert r.theta_path[0] == pytest.approx(geom.theta0, abs=1e-9)
    assert r.theta_path[-1] == pytest.approx(geom.theta_goal, abs=1e-9)
    np.testing.assert_allclose(r.control_path[0], np.asarray(t.u0))
    assert r.control_path.shape == (len(r.theta_path) + 1, 2)
    # its answer is a Trajectory of controls alone until executed on the task
    tr = h.as_trajectory(r)
    assert tr.method == "atlas-rrt" and not tr.executed and tr.object_path.shape == (len(r.control_path), 0)
    ex = h.as_trajectory(r, t)
    assert ex.executed and ex.object_path.shape == (len(r.control_path), t.N)
    np.testing.assert_array_equal(ex.control_path, r.control_path)
    again = atlas.plan(t, seed=3)
    np.testing.assert_array_equal(again.finger_path, r.finger_path)
    other = atlas.plan(t, seed=4)
    assert other.finger_path.shape != r.finger_path.shape or not np.allclose(other.finger_path, r.finger_path)


@needs_ompl
def test_same_pushing_setting_lifts_the_light_rod_but_not_the_heavy_one(impedance):
    light, heavy = impedance
    r = atlas.plan(light, seed=0)
    ok = h.execute(light, r.control_path)
    miss = h.execute(heavy, r.control_path)
    assert ok.goal_reached and ok.final_error < 0.02
    assert not miss.goal_reached and miss.final_error > 0.05
    # the heavy rod lags: it ends below the target, it does not overshoot
    assert miss.z_end[0] < ok.z_end[0] or miss.lost


def test_hapticrrt_path_re_executes_to_its_tree_states_for_both_masses(impedance):
    # N = 4 runs the column-loop Cholesky; with batched LAPACK inside the
    # planner's loop about half of this task's edges did not reproduce.
    for t in impedance:
        r = h.plan(t, key=jax.random.key(1), max_nodes=2000)
        assert r.goal_reached
        ex = h.execute(t, r.control_path)
        assert ex.goal_reached and not ex.lost
        np.testing.assert_allclose(ex.rollout.z, r.object_path, atol=1e-8)
        # phi is integrated to rtol 1e-5 along differently stepped segments
        assert ex.haptic_distance == pytest.approx(r.haptic_distance, rel=1e-4)
        assert ex.final_error == pytest.approx(abs(r.object_path[-1, 0] - math.pi / 4), abs=1e-9)


def test_execute_needs_a_goal():
    t = h.load_task("pendulum").replace(goal=None)
    with pytest.raises(ValueError, match="no goal"):
        h.execute(t, np.tile(np.asarray(t.u0), (2, 1)))
