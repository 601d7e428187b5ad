"""Trajectory: one path type for every answer; as_trajectory; bench and plots take any of them."""

import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax import bench


def test_a_plans_best_path_is_a_trajectory_of_the_trees_states(pendulum_task, pendulum_tree):
    r = pendulum_tree
    assert r.goal_reached
    t = r.to_trajectory()
    assert isinstance(t, h.Trajectory) and t.method == "hapticrrt" and not t.executed
    assert t.control_path.shape == (r.path.size, pendulum_task.K) and t.object_path.shape == (r.path.size,
                                                                                            pendulum_task.N)
    np.testing.assert_array_equal(t.forces, r.forces)
    assert t.haptic_distance == r.haptic_distance and t.goal_reached and len(t) == r.path.size
    assert h.as_trajectory(r) == t or h.as_trajectory(r).haptic_distance == t.haptic_distance


def test_with_a_task_every_answer_is_executed_and_judged_the_same_way(pendulum_task, pendulum_tree):
    r = pendulum_tree
    ex = h.as_trajectory(r, pendulum_task)
    assert ex.executed and ex.method == "execute" and ex.goal_reached
    # re-executing the planned controls reproduces the tree's states and haptic distance
    np.testing.assert_allclose(ex.object_path, r.object_path, rtol=0, atol=1e-6)
    assert ex.haptic_distance == pytest.approx(r.haptic_distance, rel=1e-4)
    # a bare control path, an Execution and a rollout give the same executed trajectory
    bare = h.as_trajectory(r.control_path, pendulum_task)
    np.testing.assert_array_equal(bare.object_path, ex.object_path)
    again = h.as_trajectory(h.execute(pendulum_task, r.control_path))
    assert again.executed and again.haptic_distance == ex.haptic_distance
    ro = h.as_trajectory(h.rollout(pendulum_task, r.control_path))
    assert ro.method == "rollout" and not ro.goal_reached      # a rollout tests no goal
    np.testing.assert_array_equal(ro.forces, ex.forces)
    # an executed answer given with a task is not executed again
    assert h.as_trajectory(ex, pendulum_task) is ex
    # the benchmark judges a result, its trajectory and its controls alike
    a, b, c = (bench._executed(pendulum_task, x) for x in (r, r.to_trajectory(), r.control_path))
    assert a == b == c and a["goal_reached"]
    assert bench._executed(pendulum_task, None)["goal_reached"] is False


def test_a_shortcut_is_an_executed_trajectory(pendulum_task, pendulum_tree):
    s = h.shortcut(pendulum_task, pendulum_tree.control_path, seed=0, tries=4, moves=0)
    t = h.as_trajectory(s)
    assert t.method == "shortcut" and t.executed and t.goal_reached
    assert t.haptic_distance == s.haptic_distance


def test_bad_input(pendulum_task):
    with pytest.raises(ValueError, match="needs a task"):
        h.as_trajectory(np.zeros((3, pendulum_task.K)))
    with pytest.raises(ValueError, match=r"shape \(M, 2\)"):
        h.as_trajectory(np.zeros((3, 5)), pendulum_task)
    with pytest.raises(TypeError, match="Trajectory"):
        h.as_trajectory("a path")
    with pytest.raises(ValueError, match="control_path"):
        h.Trajectory(np.zeros((3, 2)), np.zeros((4, 1)), np.zeros((3, 2)), 1.0, True, True, "x")


def test_plots_take_any_answer(pendulum_task, pendulum_tree):
    from hapticrrt_jax.plot import plot_forces

    for x in (pendulum_tree, pendulum_tree.to_trajectory(), h.as_trajectory(pendulum_tree, pendulum_task)):
        fig = plot_forces(x)
        assert len(fig.axes[0].lines) == pendulum_task.K + 1   # one per control and the zero line
