"""Goal steering through the manifold's sensitivity dz*/du (goal_steer, connect)."""

import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax import _extend, _planner
from hapticrrt_jax._settings import settings_for
from hapticrrt_jax.tasks import pendulum as pend

from conftest import check_tree_invariants
from test_planner import _quadrature_phi

P = pend.PARAMS


def z_star(u):
    """The spring pendulum's closed-form stable equilibrium (tasks/pendulum.py)."""
    return np.array([np.arctan2(P["k"] * u[1] - P["m"] * P["g"] / 2, P["k"] * u[0])])


def fd_jacobian(u, h_=1e-6):
    return np.stack([(z_star(u + h_ * e) - z_star(u - h_ * e)) / (2 * h_) for e in np.eye(2)], axis=1)


def test_start_sensitivity_matches_finite_differences_of_the_closed_form():
    t = pend.task
    np.testing.assert_allclose(t.J_start, fd_jacobian(np.asarray(t.u0)), rtol=1e-6, atol=1e-9)


def test_extension_sensitivity_matches_finite_differences_and_changes_nothing_else():
    t = pend.task
    s = settings_for(t, 100)
    ep = _planner._plan_params(t, s, True).ext
    rng = np.random.default_rng(0)
    for _ in range(5):
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        args = (t.W3, t.params, t.z0, t.u0, jnp.asarray(d), ep)
        plain = _extend.extend(*args, _extend.ExtendConfig())
        sens = _extend.extend(*args, _extend.ExtendConfig(sensitivity=True))
        assert plain.J is None and sens.J.shape == (1, 2)
        for f in ("z", "u", "phi", "length", "status", "W", "logdet"):
            np.testing.assert_array_equal(np.asarray(getattr(plain, f)), np.asarray(getattr(sens, f)))
        np.testing.assert_allclose(np.asarray(sens.J), fd_jacobian(np.asarray(sens.u)), rtol=1e-5, atol=1e-8)


def test_steer_step_moves_the_equilibrium_onto_the_goal_to_first_order():
    """J du = the goal's change for the coordinates outside the box (least norm: du in J's row space)."""
    t = pend.task
    g = t.goal
    rng = np.random.default_rng(1)
    width = np.asarray(t.u_high - t.u_low)
    for _ in range(10):
        u = rng.uniform(-0.3, 0.3, size=2)
        z = z_star(u)
        J = fd_jacobian(u)
        du = np.asarray(_planner.steer_step(jnp.asarray(J), jnp.asarray(z), jnp.asarray(u), g.z_low, g.z_high,
                                            g.u_low, g.u_high, jnp.asarray(width)))
        centre = 0.5 * (g.z_low + g.z_high)
        if g.z_low[0] <= z[0] <= g.z_high[0]:
            np.testing.assert_array_equal(du, 0.0)  # inside: nothing to steer
            continue
        np.testing.assert_allclose(J @ du, centre - z, rtol=1e-3)
        # least norm in box-width units: du / width is parallel to (J * width)^T
        v, row = du / width, (J * width)[0]
        assert abs(v @ row) == pytest.approx(np.linalg.norm(v) * np.linalg.norm(row), rel=1e-9)
        # and the closed form moves that way: a small step along du brings z* nearer the goal
        eps = 1e-4
        assert abs(z_star(u + eps * du)[0] - centre[0]) < abs(z[0] - centre[0])


def test_steer_step_rank_deficient_coordinates_contribute_nothing():
    """A goal coordinate the controls cannot move (zero row of J): the step serves the others, and is
    zero where no coordinate outside the goal can be moved."""
    J = jnp.array([[0.5, 0.0], [0.0, 0.0]])  # z1 moves with u0; z2 does not move at all
    inf = np.inf
    lo, hi = np.array([1.0, 1.0]), np.array([1.2, 1.2])
    du = np.asarray(_planner.steer_step(J, jnp.zeros(2), jnp.zeros(2), lo, hi, np.full(2, -inf), np.full(2, inf),
                                        jnp.ones(2)))
    np.testing.assert_allclose(du, [2.2, 0.0], rtol=1e-3)  # z1 to its centre 1.1, z2 ignored
    lo2, hi2 = np.array([-inf, 1.0]), np.array([inf, 1.2])  # only the unmovable z2 bounded
    du = np.asarray(_planner.steer_step(J, jnp.zeros(2), jnp.zeros(2), lo2, hi2, np.full(2, -inf), np.full(2, inf),
                                        jnp.ones(2)))
    np.testing.assert_array_equal(du, 0.0)
    # a goal on u is steered directly (one-sided bound: to the bound)
    du = np.asarray(_planner.steer_step(J, jnp.zeros(2), jnp.zeros(2), np.full(2, -inf), np.full(2, inf),
                                        np.array([-inf, 0.3]), np.full(2, inf), jnp.ones(2)))
    np.testing.assert_allclose(du, [0.0, 0.3], rtol=1e-3)


def _stuck(z, u):
    """z cannot be moved by u at all: every steer finds a zero direction."""
    return 0.5 * jnp.sum(z**2) + 0.1 * jnp.sum(u**2)


def test_a_steer_without_direction_falls_back_to_its_random_target():
    t = h.Task(_stuck, z0=jnp.zeros(1), u0=jnp.zeros(2), u_low=-jnp.ones(2), u_high=jnp.ones(2),
               goal=h.Goal.around(z=[0.5], z_tol=[0.1], K=2))
    kw = dict(key=4, max_nodes=40, batch=2, lanes="map", stop_at_goal=False, epsilon=0.05)
    plain = h.plan(t, goal_steer=0.0, **kw)
    steer = h.plan(t, goal_steer=1.0, **kw)
    for f in ("z", "u", "parent", "phi", "status"):
        np.testing.assert_array_equal(getattr(plain, f), getattr(steer, f))


def test_steering_program_without_steered_lanes_grows_the_paper_tree(pendulum_task):
    """The steering program's random lanes are the paper's (lanes = "map": each lane as alone); with no
    lane steered (goal_steer tiny) its tree is the plain program's, bit for bit."""
    kw = dict(key=7, max_nodes=150, batch=3, lanes="map", stop_at_goal=False)
    plain = h.plan(pendulum_task, goal_steer=0.0, **kw)
    tiny = h.plan(pendulum_task, goal_steer=1e-300, **kw)
    assert plain.config["settings"]["goal_steer"] == 0.0 and tiny.config["settings"]["goal_steer"] == 1e-300
    for f in ("z", "u", "parent", "phi", "cost", "status", "dead_end"):
        np.testing.assert_array_equal(getattr(plain, f), getattr(tiny, f))


@pytest.fixture(scope="module")
def steered_pendulum():
    return [h.plan(pend.task, key=k, goal_steer=0.25, connect=64) for k in range(3)]


def test_steered_pendulum_reaches_the_goal_in_one_iteration(steered_pendulum):
    """The way is open: the steered chain reaches the goal in the first iteration, in a few dozen nodes,
    and the executed path reaches it too."""
    for r in steered_pendulum:
        assert r.goal_reached and r.iterations == 1 and r.n < 40
        z_goal = float(pend.Z_GOAL)
        assert abs(r.object_path[-1, 0] - z_goal) <= pend.Z_TOL
        ro = h.rollout(pend.task, r.control_path)
        assert not ro.lost and abs(ro.z_end[0] - z_goal) <= pend.Z_TOL + 1e-6


def test_steered_nodes_on_the_manifold_and_phi_matches_quadrature(steered_pendulum):
    for r in steered_pendulum:
        check_tree_invariants(pend.task, r)
        for i in range(1, r.n):
            q = _quadrature_phi(pend.task, r.z[r.parent[i]], r.u[r.parent[i]], r.u[i])
            assert q == pytest.approx(r.phi[i], rel=0.01, abs=1e-6 * r.config["settings"]["epsilon"])


def test_steered_contact_task_nodes_are_trustworthy():
    """pendulum_push (contact): every node on the manifold and stable or a dead end, the goal reached."""
    t = h.load_task("pendulum_push")
    r = h.plan(t, key=0, goal_steer=0.25, connect=64)
    assert r.goal_reached
    check_tree_invariants(t, r)


def test_steering_settings_are_validated_and_saved(pendulum_task):
    with pytest.raises(ValueError, match="goal_steer must be in"):
        h.plan(pendulum_task, key=0, max_nodes=10, goal_steer=1.5)
    with pytest.raises(ValueError, match="connect must be at least 1"):
        h.plan(pendulum_task, key=0, max_nodes=10, goal_steer=0.5, connect=0)
    no_goal = pendulum_task.replace(goal=None)
    with pytest.raises(ValueError, match="goal_steer needs a task with a goal"):
        h.plan(no_goal, key=0, max_nodes=10, goal_steer=0.5)
    assert h.plan(no_goal, key=0, max_nodes=10).config["settings"]["goal_steer"] == 0.0
    # a goal that bounds nothing (a predicate alone) gives steering no direction: off by default
    only_predicate = pendulum_task.replace(goal=lambda z, u: z[0] > 0.5)
    assert h.plan(only_predicate, key=0, max_nodes=10).config["settings"]["goal_steer"] == 0.0
    assert h.plan(pendulum_task, key=0, max_nodes=10).config["settings"]["goal_steer"] == 0.1
    # a whole tree (grown for its coverage) is not steered unless asked
    full = h.plan(pendulum_task, key=0, max_nodes=10, stop_at_goal=False)
    assert full.config["settings"]["goal_steer"] == 0.0
    r = h.plan(pendulum_task, key=0, max_nodes=30, goal_steer=0.3, connect=5)
    assert r.config["settings"]["goal_steer"] == 0.3 and r.config["settings"]["connect"] == 5
    # both traced: another fraction or chain length runs the same compiled program
    r2 = h.plan(pendulum_task, key=0, max_nodes=30, goal_steer=0.7, connect=9)
    assert r2.compile_s == 0.0 and r2.config["settings"]["connect"] == 9


def test_connect_bounds_the_chain_of_one_iteration(pendulum_task):
    """One lane, always steered: the tree is one chain towards the goal, ``connect`` edges per iteration
    (the chain's last node starts the next iteration's steer)."""
    for c in (1, 4, 64):
        r = h.plan(pendulum_task, key=0, batch=1, goal_steer=1.0, connect=c)
        assert r.goal_reached
        np.testing.assert_array_equal(r.parent[1:], np.arange(r.n - 1))
        assert r.iterations == -(-(r.n - 1) // c)


def test_progress_chunks_stop_at_the_goal_with_the_same_tree(pendulum_task):
    """A steered plan that reaches the goal in its first iteration, grown in chunks: the same tree."""
    plain = h.plan(pendulum_task, key=3)
    for chunks in (None, 40):
        seen = []
        r = h.plan(pendulum_task, key=3, progress=lambda n, c: seen.append(n), progress_chunks=chunks)
        np.testing.assert_array_equal(r.u, plain.u)
        assert r.goal_reached and seen[-1] == r.n
