"""Refining control paths by gradient descent through the equilibrium map (hapticrrt_jax.refine)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax import _refine as R
from hapticrrt_jax._equilibrium import newton_project
from hapticrrt_jax._task import box_sq_distance
from conftest import G_DIAG, LAMBDA_CUSP, ZIGZAG


def _hyper(task, U, Z, *, rho=1.0, mu=0.01):
    g = task.goal
    gz, gu = R._goal_box(g.z_low, g.z_high, Z), R._goal_box(g.u_low, g.u_high, U)
    hy = {"log_lambda": math.log(task.haptic_threshold), "mu": mu, "rho": rho, "gz_low": gz[0],
          "gz_high": gz[1], "gz_scale": gz[2], "gu_low": gu[0], "gu_high": gu[1], "gu_scale": gu[2],
          "u_low": task.u_low, "u_high": task.u_high}
    return {k: jnp.asarray(v, dtype=jnp.float64) for k, v in hy.items()}


def _equilibria(task, U, Z_guess):
    """Every knot's equilibrium, Newton to convergence from a guess on the same branch."""
    proj = jax.jit(jax.vmap(lambda z, u: newton_project(task.W3, z, u, task.params, iters=30)))
    Z, r = proj(jnp.asarray(Z_guess), jnp.asarray(U))
    assert float(jnp.max(r)) < 1e-9 * task.force_scale
    return Z


def _check_total_gradient(task, U, Z, hyper, coords, h_fd):
    """The implicit total gradient of the cost against central differences of cost(z*(U), U)."""
    _, _, _, S, g, _ = jax.jit(lambda Z, U: R.cost_and_grad(task.W3, task.params, Z, U, hyper))(Z, U)
    cost = jax.jit(lambda Z, U: R.objective(task.W3, task.params, Z, U, hyper)[0])
    for (i, k) in coords:
        e = np.zeros(U.shape)
        e[i, k] = h_fd
        Up, Um = U + e, U - e
        fd = (float(cost(_equilibria(task, Up, Z), Up)) - float(cost(_equilibria(task, Um, Z), Um))) / (2 * h_fd)
        assert float(g[i, k]) == pytest.approx(fd, rel=2e-5, abs=1e-7 * max(1.0, abs(fd))), (i, k)
    # dz*/du at the knots: the columns of S against differences of the equilibria
    e = np.zeros(U.shape)
    i, k = coords[0]
    e[i, k] = h_fd
    dZ = (np.asarray(_equilibria(task, U + e, Z)) - np.asarray(_equilibria(task, U - e, Z)))[i] / (2 * h_fd)
    np.testing.assert_allclose(np.asarray(S)[i, :, k], dZ, rtol=1e-5, atol=1e-8)


def test_total_gradient_matches_finite_differences_on_the_pendulum(pendulum_task):
    task = pendulum_task
    r = h.plan(task, key=0)
    U = R.resample(r.control_path, 12)
    ex = h.execute(task, U)
    Z = jnp.asarray(ex.rollout.z)
    # a goal weight and a barrier large enough to matter; the goal box moved past the last knot's
    # state, so that the goal term is active there and its chain through dz*/du is checked too
    hyper = _hyper(task, U, np.asarray(Z), rho=5.0, mu=0.5)
    hyper["gz_low"] = Z[-1] + 0.05
    hyper["gz_high"] = Z[-1] + 0.2
    assert float(box_sq_distance(Z[-1], hyper["gz_low"], hyper["gz_high"], hyper["gz_scale"])) > 0
    coords = [(1, 0), (4, 1), (7, 0), (10, 1), (11, 0), (11, 1)]
    _check_total_gradient(task, U, Z, hyper, coords, 1e-6)


@pytest.mark.slow
def test_total_gradient_matches_finite_differences_on_a_contact_task():
    task = h.load_task("pendulum_push")
    r = h.plan(task, key=0)
    assert r.goal_reached
    U = R.resample(r.control_path, 10)
    ex = h.execute(task, U)
    assert ex.goal_reached
    Z = jnp.asarray(ex.rollout.z)
    hyper = _hyper(task, U, np.asarray(Z), rho=1.0, mu=0.1)
    # knots in contact (the finger pushes the rod: G is not the free-space one) among those checked
    G = np.stack([np.asarray(h.haptic_matrix(task, z, u)) for z, u in zip(np.asarray(Z), U)])
    in_contact = np.flatnonzero(np.abs(G[:, 0, 0] - G[0, 0, 0]) > 1e-3 * np.abs(G).max())
    assert in_contact.size >= 2
    coords = [(int(in_contact[0]), 0), (int(in_contact[len(in_contact) // 2]), 1), (int(in_contact[-1]), 0), (3, 1)]
    _check_total_gradient(task, U, Z, hyper, coords, 1e-7)


def test_refine_straightens_a_zigzag_to_the_analytic_bound(linear_task):
    # constant G: every path's haptic distance is at least |G (u_end - u_start)|, the straight segment's
    task = linear_task
    before = sum(np.linalg.norm(G_DIAG * d) for d in np.diff(ZIGZAG, axis=0))
    bound = np.linalg.norm(G_DIAG * (ZIGZAG[-1] - ZIGZAG[0]))
    rf = h.refine(task, ZIGZAG, knots=16, rounds=40)
    # the zigzag split into 16 knots: the same path, its vertices kept
    assert rf.haptic_distance_before == pytest.approx(before, rel=1e-6)
    assert np.all([np.any(np.all(R.subdivide(ZIGZAG, 16) == v, axis=1)) for v in ZIGZAG])
    # the end may move inside the goal box (u within 0.01): the bound less that much
    slack = np.linalg.norm(G_DIAG * 0.01) * 2
    assert bound - slack <= rf.haptic_distance < bound + 0.05 * (before - bound)
    assert rf.execution.goal_reached and rf.kept >= 1 and rf.rounds >= rf.kept
    np.testing.assert_array_equal(rf.control_path[0], ZIGZAG[0])
    assert rf.control_path.shape == (16, 2) and rf.object_path.shape == (16, 1) and rf.forces.shape == (16, 2)
    hd = sum(np.linalg.norm(G_DIAG * d) for d in np.diff(rf.control_path, axis=0))
    assert rf.haptic_distance == pytest.approx(hd, rel=1e-3)                # pure haptic distance, no penalty
    # the anytime curve: times increasing, best distance never increasing, from before to the answer
    t, d = rf.history[:, 0], rf.history[:, 1]
    assert rf.history.shape == (rf.rounds + 1, 2) and np.all(np.diff(t) >= 0) and np.all(np.diff(d) <= 0)
    assert d[0] == pytest.approx(rf.haptic_distance_before) and d[-1] == rf.haptic_distance
    assert rf.to_trajectory().method == "refine" and rf.to_trajectory().executed


def test_refine_compiles_one_descent_program_beside_the_first_executions(linear_task):
    # the program traced before the inputs' executions (compiled by XLA beside them) is the one
    # the rounds call: one program per task and shapes, none compiled again
    from hapticrrt_jax import _xla
    W, p = linear_task.W3, linear_task.params
    task = linear_task.replace(potential=lambda z, u: W(z, u, p))   # a new potential: nothing compiled
    rf = h.refine(task, ZIGZAG, knots=16, rounds=2)
    assert rf.compile_s > 0 and rf.rounds >= 1
    assert len([k for k in _xla._COMPILED if k[0] == "refine" and k[1] == (task.W3,)]) == 1
    again = h.refine(task, ZIGZAG, knots=16, rounds=2)
    assert again.compile_s == 0.0 and again.haptic_distance == rf.haptic_distance


def test_programs_compiled_ahead_are_the_ones_refine_runs(linear_task, monkeypatch):
    # compile_ahead (hapticrrt plan --refine: beside the planner's compile) traces the rollout
    # and the descent program without the start check; a refine then compiles nothing of its own,
    # it waits for those compiles, and answers as a refine that compiled them itself
    import concurrent.futures
    from hapticrrt_jax import _xla
    W, p = linear_task.W3, linear_task.params
    fresh = lambda: linear_task.replace(potential=lambda z, u: W(z, u, p))  # noqa: E731  (nothing compiled)
    calls = []
    real = _xla.compile_lowered
    monkeypatch.setattr(_xla, "compile_lowered", lambda low, quick=False: (calls.append(quick), real(low, quick))[1])
    task = fresh()
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        assert R.compile_ahead(task, knots=16, executor=pool) > 0
        assert not task.checked                                      # nothing of the task evaluated
        rf = h.refine(task, ZIGZAG, knots=16, rounds=2)
    # the rollout and the descent, once each (besides the start check's quick kernel)
    assert calls.count(False) == 2 and not _xla._PENDING
    alone = h.refine(fresh(), ZIGZAG, knots=16, rounds=2)
    assert calls.count(False) == 4
    assert rf.haptic_distance == alone.haptic_distance and rf.steps == alone.steps
    np.testing.assert_array_equal(rf.control_path, alone.control_path)
    with pytest.raises(ValueError, match="knots"):
        R.compile_ahead(task, knots=1, executor=None)


def test_refine_keeps_the_last_knot_in_the_goals_bounds_on_u(linear_task):
    # a one-sided goal on u0 alone: the shortest path runs straight to the bound. The last knot is
    # projected into the bound shrunk by GOAL_SHRINK / 4 of u0's range along the input (0.8),
    # where a penalty let the haptic gradient pull it back to the bound's edge
    inf = np.inf
    path = np.array([[0.0, 0.0], [0.3, 0.5], [0.5, -0.4], [0.8, 0.2]])
    task = h.Task(linear_task.potential, z0=jnp.array([0.0]), u0=jnp.array([0.0, 0.0]), name="linear-u0",
                  u_low=linear_task.u_low, u_high=linear_task.u_high,
                  goal=h.Goal(z_low=[-inf], z_high=[inf], u_low=[0.6, -inf], u_high=[inf, inf]))
    rf = h.refine(task, path, rounds=40)
    edge = 0.6 + 0.25 * R.GOAL_SHRINK * 0.8
    assert edge - 1e-12 <= rf.control_path[-1, 0] <= edge + 0.01
    bound = np.linalg.norm(G_DIAG * np.array([edge, 0.0]))
    assert rf.execution.goal_reached and bound <= rf.haptic_distance < 1.05 * bound


def test_refined_pendulum_path_is_shorter_executed_and_deterministic(pendulum_task, pendulum_tree):
    task, r = pendulum_task, pendulum_tree
    rf = h.refine(task, r)
    assert rf.haptic_distance < 0.7 * rf.haptic_distance_before
    assert rf.haptic_distance_before == pytest.approx(h.execute(task, R.subdivide(r.control_path, 16)).haptic_distance)
    again = h.execute(task, rf.control_path)
    assert again.goal_reached and not again.lost
    assert again.haptic_distance == pytest.approx(rf.haptic_distance, rel=1e-12)
    np.testing.assert_allclose(again.rollout.z, rf.object_path, atol=1e-12)
    lo, hi = np.asarray(task.u_low), np.asarray(task.u_high)
    assert np.all(rf.control_path >= lo) and np.all(rf.control_path <= hi)
    np.testing.assert_array_equal(rf.control_path[0], np.asarray(task.u0))
    # every node of the executed path on the manifold and clear of the haptic obstacle
    for z, u in zip(rf.object_path, rf.control_path):
        assert float(jnp.max(jnp.abs(h.Wz(task, z, u)))) < 1e-6 * task.force_scale
        assert bool(h.is_stable(task, z, u))
    rf2 = h.refine(task, r.control_path)
    np.testing.assert_array_equal(rf2.control_path, rf.control_path)
    assert rf2.compile_s == 0.0 and rf2.haptic_distance == rf.haptic_distance
    # one round, fewer steps: no better than the full call, and still a valid answer
    rf1 = h.refine(task, r, rounds=1)
    assert rf1.rounds == 1 and rf.haptic_distance <= rf1.haptic_distance <= rf1.haptic_distance_before



def test_refine_many_refines_each_path_as_refine_does(pendulum_task, pendulum_tree, monkeypatch):
    """Several paths descend as one batch per round, each with its own step size and stopping: every
    answer is the one refine gives its path alone (up to the batch's rounding), executed."""
    task = pendulum_task
    paths = [pendulum_tree, h.plan(task, key=1).control_path, pendulum_tree.control_path]
    many = h.refine_many(task, paths, rounds=4)
    assert len(many) == 3 and many[0].compile_s == many[1].compile_s and many[0].run_s == many[2].run_s
    for p, rf in zip(paths, many):
        alone = h.refine(task, p, rounds=4)
        assert (rf.rounds, rf.kept, rf.steps) == (alone.rounds, alone.kept, alone.steps)
        assert rf.haptic_distance == pytest.approx(alone.haptic_distance, rel=1e-9)
        np.testing.assert_allclose(rf.control_path, alone.control_path, rtol=0, atol=1e-9)
        assert rf.haptic_distance < rf.haptic_distance_before
        ex = h.execute(task, rf.control_path)
        assert ex.goal_reached and ex.haptic_distance == pytest.approx(rf.haptic_distance, rel=1e-12)
        assert rf.history.shape == (rf.rounds + 1, 2) and np.all(np.diff(rf.history[:, 1]) <= 0)
    np.testing.assert_array_equal(many[0].control_path, many[2].control_path)  # the same path, the same answer
    # a path is split to the knots, its vertices kept (the same path, executed); one with more
    # vertices than knots whose resampled knots miss the goal descends from its own: a second
    # batch of another knot count, in the same rounds
    real, five = R.resample, R.resample(pendulum_tree.control_path, 5)
    monkeypatch.setattr(R, "resample", lambda u, m: real(u, m) + (1.0 if u is five else 0.0))
    split = h.refine(task, five, rounds=1)
    assert split.control_path.shape == (16, 2)
    assert split.haptic_distance_before == pytest.approx(h.execute(task, R.subdivide(five, 16)).haptic_distance,
                                                         rel=1e-12)
    mixed = h.refine_many(task, [pendulum_tree.control_path, five], knots=4, rounds=2)
    assert mixed[0].control_path.shape == (4, 2) and mixed[1].control_path.shape[0] == 5
    assert all(h.execute(task, rf.control_path).goal_reached for rf in mixed)
    with pytest.raises(ValueError, match="empty"):
        h.refine_many(task, [])

def test_refine_keeps_to_its_branch_round_a_cusp(cusp_task):
    # the only way from the upper sheet to the lower one goes round the cusp point (tests/test_shortcut.py):
    # the straight way runs off a fold. Every kept round was executed: the answer still goes round.
    path = np.array([[1.0, 0.6], [-0.5, 0.6], [-0.5, -0.6], [1.0, -0.6]])
    z_goal = min(np.roots([1.0, 0.0, -1.0, 0.6]).real)
    z_start = max(np.roots([1.0, 0.0, -1.0, -0.6]).real)
    task = h.Task(cusp_task.potential, z0=jnp.array([z_start]), u0=jnp.asarray(path[0]), u_low=cusp_task.u_low,
                  u_high=cusp_task.u_high, haptic_threshold=LAMBDA_CUSP, name="cusp-refine",
                  goal=h.Goal.around(z=[z_goal], z_tol=[0.01], u=path[-1], u_tol=[0.01, 0.01]))
    rf = h.refine(task, path, knots=24)
    assert rf.haptic_distance <= rf.haptic_distance_before
    ex = h.execute(task, rf.control_path)
    assert ex.goal_reached and not ex.lost
    assert np.min(rf.control_path[:, 0]) < 0.0       # still round the cusp point (u0 < 0 there)


def test_refine_bad_input(linear_task, pendulum_task):
    with pytest.raises(ValueError, match="shape"):
        h.refine(linear_task, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="shape"):
        h.refine(linear_task, np.zeros((1, 2)))
    with pytest.raises(ValueError, match="finite"):
        h.refine(linear_task, np.array([[0.0, 0.0], [np.inf, 0.0]]))
    with pytest.raises(ValueError, match="goal"):
        h.refine(linear_task, ZIGZAG[:3])                      # does not end in the goal
    with pytest.raises(ValueError, match="knots"):
        h.refine(linear_task, ZIGZAG, knots=1)
    with pytest.raises(ValueError, match="knots"):
        h.refine(linear_task, ZIGZAG, rounds=0)
    with pytest.raises(ValueError, match="learning_rate"):
        h.refine(linear_task, ZIGZAG, learning_rate=0.0)
    with pytest.raises(ValueError, match="min_improvement"):
        h.refine(linear_task, ZIGZAG, min_improvement=-1.0)
    no_goal = h.Task(lambda z, u: 0.5 * (z[0] - u[0]) ** 2, z0=jnp.array([0.0]), u0=jnp.array([0.0]),
                     u_low=jnp.array([-1.0]), u_high=jnp.array([1.0]), name="no-goal")
    with pytest.raises(ValueError, match="no goal"):
        h.refine(no_goal, np.array([[0.0], [0.5]]))
    with pytest.raises(TypeError):
        h.refine(pendulum_task, "not a path")


def test_resample_is_even_in_arc_length_and_keeps_the_ends():
    u = R.resample(ZIGZAG, 9)
    np.testing.assert_array_equal(u[[0, -1]], ZIGZAG[[0, -1]])
    steps = np.linalg.norm(np.diff(u, axis=0), axis=1)
    total = np.linalg.norm(np.diff(ZIGZAG, axis=0), axis=1).sum()
    # on the polyline: straight pieces the same length; across a corner the chord is shorter
    assert np.all(steps <= total / 8 + 1e-12) and steps.sum() > 0.8 * total
    assert R.resample(np.zeros((3, 2)), 4).shape == (4, 2)


def test_subdivide_keeps_the_vertices_and_splits_each_segment_evenly():
    u = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 1.0]])   # a repeated vertex, lengths 3 and 1
    v = R.subdivide(u, 9)
    assert v.shape == (9, 2)
    # the distinct vertices are knots, in order; 8 pieces shared 6 : 2 (proportional to the lengths)
    np.testing.assert_array_equal(v[[0, 6, 8]], u[[0, 1, 3]])
    np.testing.assert_allclose(np.diff(v[:7, 0]), 0.5)
    np.testing.assert_allclose(np.diff(v[6:, 1]), 0.5)
    # every segment split at least once: a short one keeps its own knot
    w = R.subdivide(np.array([[0.0], [10.0], [10.001]]), 4)
    np.testing.assert_array_equal(w[[0, -1]], [[0.0], [10.001]])
    assert 10.0 in w[:, 0]
    np.testing.assert_array_equal(R.subdivide(u[:2], 2), u[:2])
    assert R.subdivide(np.zeros((3, 2)), 4).shape == (4, 2)
    with pytest.raises(ValueError, match="m >= 3"):
        R.subdivide(u, 2)


def test_even_spacing_moves_knots_along_the_path_towards_even_arc_length():
    v = jnp.array([[0.0, 0.0], [0.1, 0.1], [0.2, 0.2], [1.0, 1.0]])     # uneven, on a straight line
    d = np.asarray(R.even_spacing(v, 1.0))
    np.testing.assert_array_equal(d[[0, -1]], 0.0)                        # the ends stay
    np.testing.assert_allclose(d[:, 0], d[:, 1])                           # along the line
    assert d[2, 0] > 0 and d[1, 0] == pytest.approx(0.0, abs=1e-15)        # towards the longer side
    seg = lambda x: np.linalg.norm(np.diff(x, axis=0), axis=1)             # noqa: E731
    spread = lambda x: np.ptp(seg(x))                                      # noqa: E731
    x = np.asarray(v)
    for _ in range(40):                                                    # Jacobi steps: even spacing
        x = x + np.asarray(R.even_spacing(jnp.asarray(x), 1.0))
    assert spread(x) < 1e-3 * spread(np.asarray(v))
    np.testing.assert_allclose(x[:, 0], x[:, 1])
    # an even polyline does not move; a move never exceeds the step size
    even = jnp.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0]])
    np.testing.assert_allclose(R.even_spacing(even, 1.0), 0.0, atol=1e-15)
    assert np.max(np.abs(np.asarray(R.even_spacing(v, 0.01)))) <= 0.01


def test_a_descent_round_ends_at_its_last_finite_step(linear_task):
    # a potential that is NaN in a small ball where one knot will be after step k + 1: the round
    # stops there and returns the knots, equilibria and momentum of its step k, and k (the old
    # loop carried the NaN through every later step and the round's execution was skipped)
    task = linear_task
    U = jnp.asarray(R.subdivide(ZIGZAG, 16))
    Z = U[:, :1] + 0.5 * U[:, 1:]                         # z*(u) of the linear potential
    hyper = _hyper(task, np.asarray(U), np.asarray(Z))
    free = jnp.ones((16, 1)).at[0].set(0.0)
    tx = R._optimizer()

    def descent(W3, n):
        return jax.jit(lambda Z, U, n: R._descent_round(W3, Z, U, tx.init(U), n, free, 0.02, task.params,
                                                        hyper))(Z, U, n)

    k = 4
    path = [np.asarray(descent(task.W3, n)[1]) for n in range(k + 2)]
    moved = np.linalg.norm(path[k + 1] - path[k], axis=1)
    j = int(np.argmax(moved))
    p, r = path[k + 1][j], 0.25 * moved[j]
    # the ball holds no knot of the steps before
    assert min(np.min(np.linalg.norm(q - p, axis=1)) for q in path[:k + 1]) > 2 * r

    def W_nan(z, u, params):
        return task.W3(z, u, params) + jnp.where(jnp.sum((u - p) ** 2) < r ** 2, jnp.nan, 0.0) * z[0] ** 3

    Z_k, U_k, state_k, taken_k = descent(task.W3, k)
    Z_s, U_s, state_s, taken = descent(W_nan, 12)
    assert int(taken) == k and int(taken_k) == k
    np.testing.assert_array_equal(np.asarray(U_s), np.asarray(U_k))
    np.testing.assert_array_equal(np.asarray(Z_s), np.asarray(Z_k))
    # the momentum to rounding (the two programs fuse the same arithmetic differently)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-15),
                 state_s, state_k)


def test_speculated_rounds_give_the_answers_of_rounds_one_after_another(pendulum_task, pendulum_tree):
    # beside each round the one that follows its rejection runs on the other core; used only where
    # the round is rejected, it is what the next round computes: the same answers, bit for bit
    task = pendulum_task
    seq = h.refine(task, pendulum_tree, rounds=16, speculate=False)
    spec = h.refine(task, pendulum_tree, rounds=16, speculate=True)
    assert np.sum(np.diff(seq.history[:, 1]) == 0) >= 2          # rejected rounds, where it matters
    assert (spec.rounds, spec.kept, spec.steps) == (seq.rounds, seq.kept, seq.steps)
    np.testing.assert_array_equal(spec.control_path, seq.control_path)
    np.testing.assert_array_equal(spec.history[:, 1], seq.history[:, 1])
    assert spec.haptic_distance == seq.haptic_distance
    # the round budget holds where the speculated round would pass it; and over a batch of paths
    for rounds in (3, 6):
        a, b = (h.refine(task, pendulum_tree, rounds=rounds, speculate=s) for s in (False, True))
        assert a.rounds == b.rounds <= rounds and a.haptic_distance == b.haptic_distance
    paths = [pendulum_tree, h.plan(task, key=1).control_path]
    for a, b in zip(*(h.refine_many(task, paths, rounds=8, speculate=s) for s in (False, True))):
        assert (a.rounds, a.kept) == (b.rounds, b.kept)
        np.testing.assert_array_equal(a.control_path, b.control_path)


def test_speculation_counts_cores_where_the_platform_has_no_affinity(monkeypatch):
    import os

    monkeypatch.delattr(os, "sched_getaffinity", raising=False)    # macOS, Windows
    monkeypatch.setattr(os, "cpu_count", lambda: 3)
    assert R._usable_cores() == 3
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert R._usable_cores() == 1
