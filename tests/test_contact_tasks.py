"""The contact tasks: pendulum_push and clip (paper Sec. IV-V) planned, their branches and forces."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from conftest import check_tree_invariants

S = h.Status


@pytest.fixture(scope="module")
def push_plans():
    """Both masses, one compiled program (the mass is a traced parameter)."""
    out = {}
    for v in ("light", "heavy"):
        task = h.load_task("pendulum_push", v)
        # the paper's planner: with goal steering the goal is reached before any fold is met
        out[v] = (task, h.plan(task, key=jax.random.key(0), max_nodes=1500, goal_steer=0.0))
    return out


@pytest.mark.parametrize("variant", ["light", "heavy"])
def test_pendulum_push_reaches_the_goal_on_the_manifold(push_plans, variant):
    task, r = push_plans[variant]
    assert r.goal_reached
    check_tree_invariants(task, r)  # every node, dead ends too, on the manifold to 1e-8 force_scale
    theta_end = r.object_path[-1, 0]
    assert abs(theta_end - np.pi / 4) <= 0.05
    # contact only: the finger must stay on the rod while lifting it, so the
    # path's final contact force holds the rod's weight against gravity:
    # torque balance about the hinge, |F| * lever >= m g (L/2) cos(theta)
    F = r.forces[-1]
    p = task.params
    assert np.linalg.norm(F) * np.linalg.norm(r.control_path[-1]) >= (
        0.99 * float(p["m"] * p["g"] * 0.5 * p["L"] * np.cos(theta_end)))


def test_pendulum_push_dead_ends_mark_lost_contact_or_lost_equilibrium(push_plans):
    task, r = push_plans["heavy"]
    obstacle = r.status == S.HAPTIC_OBSTACLE
    assert obstacle.sum() >= 5
    # the event stops on the threshold: det Wzz within 10 % of lambda for most obstacle
    # nodes (measured on this seed: 98 %; at the sharpest contact releases a few land
    # further from it, one of 187 even past the fold, flagged a dead end all the same)
    lam = np.log(task.haptic_threshold)
    near = np.abs(r.logdet[obstacle] - lam) <= 0.1
    assert near.mean() >= 0.9
    assert np.all(r.dead_end[obstacle])


# --- clip ----------------------------------------------------------------------------------

def _lin(a, b, n):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return [a + (b - a) * s for s in np.linspace(0, 1, n)]


def _path(*vertices, n=6):
    pts = [np.asarray(vertices[0], float)]
    for a, b in zip(vertices[:-1], vertices[1:]):
        pts += _lin(a, b, n)[1:]
    return np.array(pts)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pendulum", "pendulum_impedance", "book"])
def test_every_node_of_a_built_in_tree_keeps_its_status_guarantee(name):
    """The paper's planner's whole tree (no goal stop, 600 nodes): every node, live or dead, on the
    manifold with Wzz positive definite, a haptic obstacle's at lambda (conftest.check_tree_invariants).
    pendulum_push and clip are checked on their fixtures' trees above and below."""
    task = h.load_task(name)
    r = h.plan(task, key=jax.random.key(0), max_nodes=600, stop_at_goal=False, goal_steer=0.0)
    assert r.n == 600
    check_tree_invariants(task, r)
    # a haptic obstacle's node is at lambda, or (where the polish there cannot reach the manifold
    # without passing lambda) the extension's previous accepted state, further from the fold;
    # measured with 1000 nodes: pendulum_push 349 of 356 at lambda, pendulum_impedance 330 of 408
    obstacle = r.status == S.HAPTIC_OBSTACLE
    at_lambda = np.abs(r.logdet - np.log(r.config["settings"]["lam"])) <= 1e-5
    assert obstacle.sum() == 0 or np.mean(at_lambda[obstacle]) >= 0.7


@pytest.fixture(scope="module")
def clip_branches(clip_task):
    """Two histories ending at the same control: push first (stuck) vs open, insert, release."""
    u0 = np.asarray(clip_task.u0)
    u_end = np.array([0.002, -0.02])
    # both paths have 22 vertices: one compiled rollout
    stuck = h.rollout(clip_task, _path(u0, u_end, n=22))
    success = h.rollout(clip_task, _path(u0, [-0.03, 0.02], [-0.03, -0.02], u_end, n=8))
    return stuck, success, u_end


def test_clip_has_a_stuck_and_a_success_branch_at_the_same_control(clip_task, clip_branches):
    stuck, success, u_end = clip_branches
    assert not stuck.lost and not success.lost
    np.testing.assert_allclose(stuck.u_end, u_end)
    np.testing.assert_allclose(success.u_end, u_end)
    th0 = float(clip_task.params["theta0"])
    zs, zo = stuck.z_end, success.z_end
    for z in (zs, zo):
        assert bool(clip_task.is_stable(z, u_end))
        assert float(np.max(np.abs(np.asarray(clip_task.Wz(z, u_end))))) <= 1e-8 * clip_task.force_scale
    # stuck: clip closed, the object held at the nose; success: inserted past the goal depth, jaw on it
    assert zs[0] < th0 + 0.05 and zs[2] > -0.002
    assert zo[0] > th0 + 0.1 and zo[2] < -float(clip_task.params["depth"])
    assert stuck.W[-1] > 5 * success.W[-1]
    # the success end is a goal state, the stuck end is not
    assert clip_task.goal.contains(zo, u_end) and not clip_task.goal.contains(zs, u_end)
    # stuck: W keeps rising while u_rx pushes on
    W_push = stuck.W[np.asarray(stuck.z)[:, 2] > -0.002][-4:]
    assert np.all(np.diff(W_push) > 0)


@pytest.fixture(scope="module")
def clip_plan(clip_task):
    # a plan with the task's own settings (seed 0, stopped at the goal: 167 nodes); the success
    # rate over seeds is a benchmark matter (benchmarks/bench.py), this test checks what a found
    # path looks like (the force test below passed on seeds 0-9 alike, 145-691 nodes). A budget of
    # 3000 shares the compiled planner of conftest's clip_trees (their settings differ only in
    # traced values); the task's 5000 would compile a larger tree's program
    return h.plan(clip_task, key=jax.random.key(0), max_nodes=3000)


def test_clip_plan_on_the_manifold_and_reaches_the_goal(clip_task, clip_plan):
    r = clip_plan
    assert r.goal_reached
    # live nodes meet 1e-8 force_scale; dead ends where the solver ran out of steps at a
    # sharp contact transition stop up to ~6e-6 force_scale off the manifold (measured on
    # this seed; the guarded Newton polish cannot reduce their residual) — a known gap
    check_tree_invariants(clip_task, r)
    z_end = r.object_path[-1]
    assert z_end[2] <= -float(clip_task.params["depth"])


def test_clip_left_arm_force_near_zero_far_away_and_large_at_the_nose(clip_plan):
    r = clip_plan
    F_left = r.forces[:, 0]            # -dW/du_ly: the left arm's pushing force (N)
    z_rx = r.object_path[:, 2]
    assert abs(F_left[0]) < 0.05       # the object far away: the arm hardly pushes
    first_in = int(np.argmax(z_rx < 0.0))
    assert z_rx[first_in] < 0.0
    # passing the nose the jaw is open by >= ~0.2 rad: k_theta * 0.2 / (s_L Ll) ~ 4 N at the finger
    assert F_left[first_in] > 3.0
    assert F_left[first_in] > 100 * abs(F_left[0])


@jax.jit
def _jaw_closing_energy(p, u, thetas):
    """W (J) at each fixed jaw angle, the arms at their set-points and the proxies at equilibrium."""
    from hapticrrt_jax.tasks import clip

    def one(th):
        g0 = clip.closest_proxies(th, u[0], u[1], p)

        def W(g):
            return clip.potential(jnp.concatenate([jnp.stack([th, u[0], u[1]]), g]), u, p)
        # Newton on the three proxies from the dense search's closest points
        g = jax.lax.fori_loop(0, 8, lambda _, g: g - jnp.linalg.solve(jax.hessian(W)(g), jax.grad(W)(g)), g0)
        return W(g), jnp.max(jnp.abs(jax.grad(W)(g)))
    return jax.vmap(one)(thetas)


def test_clip_jaw_released_on_the_object_cannot_close_through_it():
    """The nose rests on the inserted object: closing the jaw through it costs far more than the spring has.

    The jaw's nose presses on the object through one corner; against the
    object's own superellipse a 1 mm object let it cross the mid-plane for
    ~2 mJ, less than the clip spring stores at rest (~3 mJ), and the planner's
    trees closed the jaw through it. The nose's body is the object plus the
    solid under it (``t_support``): the barrier is now about 60 mJ for every
    thickness. Measured: barrier / spring energy 6.2, 10.3, 20.4 for 5, 3, 1 mm
    (3.5 and 0.68 for 3 and 1 mm without the support).
    """
    u = jnp.array([0.002, -0.02])  # the finger released, the object 20 mm in
    for name in ("clothespin5", "clothespin3", "clothespin1"):
        task = h.load_task("clip", name)
        p = task.params
        th0 = float(p["theta0"])
        thetas = np.linspace(th0, -0.1, 301)
        W, residual = (np.asarray(a) for a in _jaw_closing_energy(p, u, jnp.asarray(thetas)))
        assert np.all(np.isfinite(W)) and residual.max() < 1e-10
        # the rest angle: the last local minimum (the jaw on the object, open by more than the object's
        # thickness at the nose)
        d = np.diff(W)
        (mins,) = np.nonzero((d[:-1] < 0) & (d[1:] > 0))
        i_rest = mins[-1] + 1
        assert thetas[i_rest] > th0 + float(p["t"]) / float(p["Lj"]), name
        barrier = W[:i_rest].max() - W[i_rest]
        spring = 0.5 * float(p["k_theta"]) * (thetas[i_rest] - th0) ** 2
        assert barrier > 5 * spring, (name, barrier, spring)
        assert barrier > 0.04, name  # J
