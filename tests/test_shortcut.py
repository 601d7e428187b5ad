"""Shortening control paths in the haptic metric (hapticrrt_jax.shortcut)."""

import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from conftest import G_DIAG, LAMBDA_CUSP, ZIGZAG, cusp

def test_haptic_matrix_of_the_linear_task_is_constant(linear_task):
    for u in ZIGZAG:
        z = np.array([u[0] + 0.5 * u[1]])
        np.testing.assert_allclose(np.asarray(h.haptic_matrix(linear_task, z, u)), np.diag(G_DIAG), atol=1e-12)


def test_zigzag_shortens_to_the_straight_segment_with_the_analytic_haptic_distance(linear_task):
    # constant G: a polyline's haptic distance is sum |G du| >= |G (u_end - u_start)|, equal for the
    # straight segment, which every shortcut of this path keeps in the goal
    before = sum(np.linalg.norm(G_DIAG * d) for d in np.diff(ZIGZAG, axis=0))
    s = h.shortcut(linear_task, ZIGZAG, tries=64, subdivide=1, seed=0)
    assert s.haptic_distance_before == pytest.approx(before, rel=1e-3)
    assert list(s.kept) == [0, 4]
    np.testing.assert_array_equal(s.control_path, ZIGZAG[[0, 4]])
    assert s.haptic_distance == pytest.approx(np.linalg.norm(G_DIAG * (ZIGZAG[-1] - ZIGZAG[0])), rel=1e-3)
    np.testing.assert_allclose(s.object_path[:, 0], ZIGZAG[[0, 4], 0] + 0.5 * ZIGZAG[[0, 4], 1], atol=1e-7)
    # stopped early, down to its two ends: no interior vertex is left to move
    assert s.accepted >= 1 and s.accepted <= s.tries
    assert s.tries < 64            # the early stop: fewer tries than allowed
    assert s.moves == 0
    assert s.execution.goal_reached
    assert s.object_path.shape == (2, 1) and s.forces.shape == (2, 2) and s.kept.dtype.kind == "i"
    # refined first (the same polyline with midpoints): the same straight answer, indices into the refinement
    s3 = h.shortcut(linear_task, ZIGZAG, tries=64, subdivide=3, seed=0)
    assert list(s3.kept) == [0, 12] and s3.haptic_distance == pytest.approx(s.haptic_distance, rel=1e-6)
    assert s3.haptic_distance_before == pytest.approx(before, rel=1e-3)


def test_vertex_moves_straighten_a_bent_path_towards_the_analytic_bound(linear_task):
    # no shortcuts: the one interior vertex, off the straight line, is only moved. Each kept move lowers
    # sum |G du| of the two segments, never below |G (u_end - u_start)|; the ends stay where they were
    path = np.array([ZIGZAG[0], [0.5, -0.4], ZIGZAG[-1]])
    bound = np.linalg.norm(G_DIAG * (ZIGZAG[-1] - ZIGZAG[0]))
    before = sum(np.linalg.norm(G_DIAG * d) for d in np.diff(path, axis=0))
    s = h.shortcut(linear_task, path, tries=0, subdivide=1, moves=200, seed=0)
    assert s.moves == 200 and s.moved >= 5 and s.accepted == 0 and list(s.kept) == [0, 1, 2]
    assert bound * (1 - 1e-3) <= s.haptic_distance < before - 0.5 * (before - bound)
    np.testing.assert_array_equal(s.control_path[[0, 2]], path[[0, 2]])
    hd = sum(np.linalg.norm(G_DIAG * d) for d in np.diff(s.control_path, axis=0))
    assert s.haptic_distance == pytest.approx(hd, rel=1e-3) and s.execution.goal_reached


def test_subdivided_is_the_same_polyline():
    r = h._shortcut.subdivided(ZIGZAG, 3)
    assert r.shape == (13, 2)
    np.testing.assert_array_equal(r[::3], ZIGZAG)
    np.testing.assert_allclose(r[1], ZIGZAG[0] + (ZIGZAG[1] - ZIGZAG[0]) / 3, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(np.diff(r, axis=0), axis=1).sum(),
                               np.linalg.norm(np.diff(ZIGZAG, axis=0), axis=1).sum(), rtol=1e-12)
    assert h._shortcut.subdivided(ZIGZAG, 1) is not None and h._shortcut.subdivided(ZIGZAG, 1).shape == (5, 2)


def test_shortcuts_across_a_fold_are_refused(cusp_task):
    # cusp (tests/conftest.py): from u = (1, 0.6), where only the upper sheet exists, to (1, -0.6),
    # where only the lower one does. The detour round the cusp point (u0 < 0, one sheet) is the
    # only way: every shortcut runs through the bistable wedge and off its far edge, a fold, where
    # the tracked branch is lost; so each is executed and refused, and the path stays as it is.
    path = np.array([[1.0, 0.6], [-0.5, 0.6], [-0.5, -0.6], [1.0, -0.6]])
    z_goal = min(np.roots([1.0, 0.0, -1.0, 0.6]).real)          # z^3 - u0 z - u1 = 0, lower sheet
    z_start = max(np.roots([1.0, 0.0, -1.0, -0.6]).real)
    task = h.Task(cusp, z0=jnp.array([z_start]), u0=jnp.asarray(path[0]), u_low=cusp_task.u_low,
                  u_high=cusp_task.u_high, haptic_threshold=LAMBDA_CUSP, name="cusp-across",
                  goal=h.Goal.around(z=[z_goal], z_tol=[0.01], u=path[-1], u_tol=[0.01, 0.01]))
    assert h.execute(task, path).goal_reached
    for cut in ([0, 3], [0, 2, 3], [0, 1, 3]):
        assert h.execute(task, path[cut]).lost
    s = h.shortcut(task, path, tries=20, subdivide=1, moves=0, seed=0)
    assert s.tries == 20 and s.accepted == 0 and list(s.kept) == [0, 1, 2, 3]
    assert s.haptic_distance == s.haptic_distance_before
    np.testing.assert_allclose(s.object_path[[0, -1], 0], [z_start, z_goal], atol=1e-7)
    # vertex moves may tighten the detour round the cusp, but every kept path still executes into the goal
    sm = h.shortcut(task, path, tries=20, subdivide=1, seed=0)
    assert sm.haptic_distance <= s.haptic_distance and sm.accepted == 0
    ex = h.execute(task, sm.control_path)
    assert ex.goal_reached and not ex.lost and ex.haptic_distance == pytest.approx(sm.haptic_distance, rel=1e-9)


def test_planned_pendulum_path_gets_no_longer_and_stays_valid(pendulum_task, pendulum_tree):
    r = pendulum_tree
    assert r.goal_reached
    s = h.shortcut(pendulum_task, r.control_path, tries=32, moves=0, seed=1)        # subdivide=2
    assert s.haptic_distance <= s.haptic_distance_before
    assert s.haptic_distance_before == pytest.approx(r.haptic_distance, rel=1e-3)
    assert s.kept[0] == 0 and s.kept[-1] == 2 * (r.path.size - 1) and np.all(np.diff(s.kept) > 0)
    np.testing.assert_array_equal(s.control_path, h._shortcut.subdivided(r.control_path, 2)[s.kept])
    again = h.execute(pendulum_task, s.control_path)       # the shortened path, executed on its own
    assert again.goal_reached and not again.lost
    assert again.haptic_distance == pytest.approx(s.haptic_distance, rel=1e-9)
    np.testing.assert_allclose(again.rollout.z, s.object_path, atol=1e-9)
    # deterministic in the seed; no tries, no change
    s2 = h.shortcut(pendulum_task, r.control_path, tries=32, moves=0, seed=1)
    np.testing.assert_array_equal(s2.kept, s.kept)
    # with the vertex moves (default 64): no longer again, still valid, deterministic
    sm = h.shortcut(pendulum_task, r.control_path, tries=32, seed=1)
    assert sm.moves == 64 and sm.haptic_distance <= s.haptic_distance
    assert h.execute(pendulum_task, sm.control_path).haptic_distance == pytest.approx(sm.haptic_distance, rel=1e-9)
    np.testing.assert_array_equal(h.shortcut(pendulum_task, r.control_path, tries=32, seed=1).control_path,
                                  sm.control_path)
    s0 = h.shortcut(pendulum_task, r.control_path, tries=0, subdivide=1, moves=0)
    assert s0.tries == 0 and s0.accepted == 0 and s0.kept.size == r.path.size
    assert s0.haptic_distance == s0.haptic_distance_before


def test_shortcut_bad_input(linear_task):
    with pytest.raises(ValueError, match="shape"):
        h.shortcut(linear_task, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="shape"):
        h.shortcut(linear_task, np.zeros((1, 2)))
    with pytest.raises(ValueError, match="finite"):
        h.shortcut(linear_task, np.array([[0.0, 0.0], [np.inf, 0.0]]))
    with pytest.raises(ValueError, match="tries"):
        h.shortcut(linear_task, ZIGZAG, tries=-1)
    with pytest.raises(ValueError, match="subdivide"):
        h.shortcut(linear_task, ZIGZAG, subdivide=0)
    with pytest.raises(ValueError, match="moves"):
        h.shortcut(linear_task, ZIGZAG, moves=-2)
    with pytest.raises(ValueError, match="move_scale"):
        h.shortcut(linear_task, ZIGZAG, move_scale=0.0)
    with pytest.raises(ValueError, match="seed"):
        h.shortcut(linear_task, ZIGZAG, seed=0.5)
    with pytest.raises(ValueError, match="does not reach the task's goal"):
        h.shortcut(linear_task, ZIGZAG[:3])
