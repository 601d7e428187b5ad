"""Quasi-static execution of control paths."""

import jax
import numpy as np
import pytest

import hapticrrt_jax as h
from conftest import fold_dead_u0

S = h.Status


def test_reexecuting_a_planned_path_reproduces_the_tree(pendulum_task, pendulum_tree):
    r = pendulum_tree
    # the path to the deepest node of the tree
    from hapticrrt_jax._result import path_to
    leaf = int(np.argmax(r.cost))
    path = path_to(r.parent, leaf)
    ro = h.rollout(pendulum_task, r.u[path])
    assert not ro.lost and ro.lost_segment == -1
    np.testing.assert_allclose(ro.z, r.z[path], atol=1e-6)
    np.testing.assert_allclose(ro.phi, r.phi[path[1:]], rtol=1e-3, atol=1e-9)
    assert ro.haptic_distance == pytest.approx(r.cost[leaf], rel=1e-3)
    assert ro.z.shape == (path.size, 1) and ro.forces.shape == (path.size, 2) and ro.status.shape == (path.size - 1,)
    f = np.asarray(jax.vmap(lambda z, u: -jax.grad(pendulum_task.W3, argnums=1)(z, u, pendulum_task.params))(
        ro.z, ro.u))
    np.testing.assert_allclose(ro.forces, f)


def test_execute_judges_the_force_limit_at_every_vertex(pendulum_task, pendulum_tree):
    r = pendulum_tree
    assert r.goal_reached
    ex = h.execute(pendulum_task, r.control_path)
    F = np.abs(ex.rollout.forces).max(axis=0)
    assert ex.goal_reached and ex.within_force_limit
    np.testing.assert_array_equal(ex.peak_force, F)
    np.testing.assert_array_equal(ex.force_limit, [np.inf, np.inf])  # the pendulum's settings set none
    tight = h.execute(pendulum_task, r.control_path, force_limit=[F[0] * 0.99, np.inf])
    assert not tight.goal_reached and not tight.within_force_limit and not tight.lost
    assert tight.haptic_distance == ex.haptic_distance
    assert h.execute(pendulum_task, r.control_path, force_limit=F).goal_reached  # the peak itself is within
    limited = pendulum_task.replace(settings=pendulum_task.settings.replace(force_limit=float(F.max()) * 0.5))
    assert not h.execute(limited, r.control_path).within_force_limit  # the task's own setting by default
    with pytest.raises(ValueError, match="force_limit"):
        h.execute(pendulum_task, r.control_path, force_limit=0.0)
    with pytest.raises(ValueError, match="force_limit"):
        h.execute(pendulum_task, r.control_path, force_limit=[1.0, 2.0, 3.0])


def test_execute_compiles_nothing_for_a_new_path_length_in_a_compiled_bucket(pendulum_task, caplog):
    # the judge's own tests (force limit, goal box) run in numpy: only the rollout program compiles,
    # once per bucket of lengths, so that its run time holds no compile time
    from hapticrrt_jax._refine import subdivide
    u = np.array([[0.0, 0.0], [0.02, 0.01], [0.05, -0.01]]) + np.asarray(pendulum_task.u0)
    h.execute(pendulum_task, subdivide(u, 9))                   # the bucket of 9-16 vertices
    with jax.log_compiles(True), caplog.at_level("WARNING"):
        caplog.clear()
        ex = h.execute(pendulum_task, subdivide(u, 13))
    assert ex.rollout.compile_s == 0.0
    assert not [r for r in caplog.records if "Compiling" in r.getMessage()]


def test_the_first_execution_of_a_new_task_compiles_only_the_rollout(pendulum_task, caplog):
    # the start's force residual comes from the start check (or its projection, with the start
    # check's kernel), not from a derivative program of its own compiled outside compile_s
    W = pendulum_task.W3
    task = pendulum_task.replace(potential=lambda z, u, p: W(z, u, p))   # a new potential: nothing compiled
    task.check()
    u = np.array([[0.0, 0.0], [0.02, 0.01], [0.05, -0.01]]) + np.asarray(task.u0)
    with jax.log_compiles(True), caplog.at_level("WARNING"):
        caplog.clear()
        ex = h.execute(task, u)
        compiled_first = [r for r in caplog.records if "Compiling" in r.getMessage()]
        caplog.clear()
        moved = h.rollout(task, u, z0=np.asarray(task.z0) + 0.05)        # projected at u[0]
        compiled_then = [r for r in caplog.records if "Compiling" in r.getMessage()]
    assert ex.rollout.compile_s > 0.0 and len(compiled_first) == 1, [r.getMessage()[:60] for r in compiled_first]
    assert moved.compile_s == 0.0 and not compiled_then
    np.testing.assert_allclose(moved.z, ex.rollout.z, atol=1e-8)        # the same start once projected
    with pytest.raises(ValueError, match="could not be projected"):
        h.rollout(task, u, z0=[np.nan])


def test_rollout_stall_rule_is_traced_and_validated(pendulum_task, pendulum_tree):
    u = pendulum_tree.control_path
    plain = h.rollout(pendulum_task, u)
    strict = h.rollout(pendulum_task, u, stall_rejections=4)      # no fold on the way: the same path
    assert strict.compile_s == 0.0                                  # one program for every value
    np.testing.assert_array_equal(strict.z, plain.z)
    assert not strict.lost and strict.haptic_distance == plain.haptic_distance
    with pytest.raises(ValueError, match="stall_rejections"):
        h.rollout(pendulum_task, u, stall_rejections=0)


def test_analytic_pendulum_along_a_circle(pendulum_task):
    p = {k: float(v) for k, v in pendulum_task.params.items()}
    ang = np.linspace(-np.pi / 2, np.pi / 3, 25)
    u = 0.3 * np.stack([np.cos(ang), np.sin(ang)], 1)
    ro = h.rollout(pendulum_task, u)
    z_star = np.arctan2(p["k"] * u[:, 1] - p["m"] * p["g"] / 2, p["k"] * u[:, 0])
    np.testing.assert_allclose(ro.z[:, 0], z_star, atol=1e-7)
    assert not ro.lost


def test_branch_lost_at_the_fold(fold_task):
    u0_d, _ = fold_dead_u0()
    u = np.array([[-0.2, 0.0], [-0.3, 0.0], [-0.5, 0.0], [-0.6, 0.0]])
    ro = h.rollout(fold_task, u)
    assert ro.lost and ro.lost_segment == 1
    assert list(ro.status) == [S.MAX_LENGTH, S.HAPTIC_OBSTACLE, -1]
    assert ro.u_end[0] == pytest.approx(u0_d, abs=1e-6)
    assert np.all(np.isnan(ro.z[2:])) and np.all(np.isfinite(ro.z[:2]))


def test_rollout_bad_input(fold_task):
    with pytest.raises(ValueError, match="shape"):
        h.rollout(fold_task, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        h.rollout(fold_task, np.array([[0.0, 0.0], [np.nan, 0.0]]))
    ro = h.rollout(fold_task, np.array([[-0.2, 0.0], [-0.2, 0.0], [2.0, 0.0]]))  # repeated vertex, outside box
    assert ro.left_box and not ro.lost and ro.phi[0] == 0.0
