"""The bookshelf task (paper Sec. VI): its stuck and wedge-in branches at the same control, by continuation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax._registry import task_variants


def _lin(a, b, n):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.array([a + (b - a) * s for s in np.linspace(0, 1, n)])


@pytest.fixture(scope="module")
def book():
    return h.load_task("book")


def _frame(book, zb):
    """The control that holds the book at pose ``zb`` with the gripper's spring at rest."""
    from hapticrrt_jax.tasks.book import compliance_frame

    return np.asarray(compliance_frame(jnp.asarray(zb, dtype=jnp.float64), book.params))


def test_book_control_is_the_pose_of_the_compliance_frame(book):
    """u is the set-point of the frame ``c = D/2`` ahead of the book's centre (its front face): the
    gripper's spring is at rest at u = p(z_b), turning the set-point about that frame turns the book
    about its front face (free of contact), and the start and goal controls are p of their poses."""
    c = float(book.params["c"])
    assert c == pytest.approx(0.5 * float(book.params["D"]))
    zb = np.array([0.01, -0.12, 0.3])
    u = _frame(book, zb)
    np.testing.assert_allclose(u, [0.01 - c * np.sin(0.3), -0.12 + c * np.cos(0.3), 0.3], rtol=1e-12)
    z = np.concatenate([zb, np.asarray(book.z0[3:])])
    np.testing.assert_allclose(book.control_force(z, u), 0.0, atol=1e-12)   # the spring at rest
    D = float(book.params["D"])
    np.testing.assert_allclose(book.u0, _frame(book, [0.0, -D - 0.01, 0.0]), atol=1e-12)   # the start
    np.testing.assert_allclose(book.goal.u_target, _frame(book, [0.0, 0.0, 0.0]), atol=1e-12)
    # the set-point turned by 0.5 rad about the frame: the book follows, its front face stays put
    front = lambda q: q[:2] + c * np.array([-np.sin(q[2]), np.cos(q[2])])  # noqa: E731
    zt, res = book.equilibrium(u + np.array([0.0, 0.0, 0.5]), z_guess=z)
    zt = np.asarray(zt)
    assert float(res) <= 1e-8 * book.force_scale
    assert zt[2] == pytest.approx(0.8, abs=1e-4)
    np.testing.assert_allclose(front(zt[:3]), front(zb), atol=5e-5)   # k_min's far field: ~10 um


@pytest.fixture(scope="module")
def branches_at_the_slot(book):
    """Both histories reach u_c = p(0, -0.07, 0): a straight push from the start, and the book
    already in the slot between the neighbours (pushed aside) pulled back to u_c and pushed in again."""
    uc = _frame(book, [0.0, -0.07, 0.0])
    stuck = h.continue_branch(book, book.z0, _lin(book.u0, uc, 16))
    r = book.params["w2"] / 2 + book.params["wn"] / 2 + 0.003   # each neighbour 3 mm aside
    inside = np.array([0.0, -0.02, 0.0, -float(r), 0.0, 0.0, float(r), 0.0, 0.0])
    back = h.continue_branch(book, inside, _lin(_frame(book, inside[:3]), uc, 16))
    wedge = h.continue_branch(book, back.z[-1], _lin(uc, _frame(book, [0.0, 0.0, 0.0]), 16))
    return uc, stuck, back, wedge


def test_book_has_a_stuck_and_a_wedge_in_branch_at_the_same_control(book, branches_at_the_slot):
    uc, stuck, back, wedge = branches_at_the_slot
    assert stuck.completed and back.completed and wedge.completed
    zs, zw = stuck.z[-1], wedge.z[0]
    np.testing.assert_allclose(stuck.u[-1], wedge.u[0])
    for z in (zs, zw):   # both stable equilibria at u_c
        assert np.max(np.abs(np.asarray(book.Wz(z, uc)))) <= 1e-8 * book.force_scale
        assert h.is_stable(book, z, uc)
    # stuck: the front face stays in front of the shelf (front at zy + D/2 < -0.045), the
    # neighbours pushed back, not aside; W rising all along the push
    D = float(book.params["D"])
    assert zs[1] + D / 2 < -0.045
    assert zs[4] > 0.001 and zs[7] > 0.001 and abs(zs[3] - (-0.027)) < 5e-4
    assert np.all(np.diff(stuck.W[6:]) > 0)
    # wedge-in: at the same control the book is 25 mm deeper, between the neighbours pushed
    # aside (each > 2 mm), and its potential is far lower
    assert zw[1] - zs[1] > 0.02
    assert zw[3] < -0.029 and zw[6] > 0.029
    assert stuck.W[-1] > 20 * wedge.W[0]
    # pushed on, the wedge-in branch reaches the goal (fully inserted) with the potential of
    # the two neighbours' squeeze only
    zg = wedge.z[-1]
    assert bool(book.goal.contains(zg, wedge.u[-1]))
    assert abs(zg[1]) <= float(book.params["tol"])
    squeeze = 0.5 * float(book.params["kx"]) * ((zg[3] + 0.027) ** 2 + (zg[6] - 0.027) ** 2)
    assert wedge.W[-1] == pytest.approx(squeeze, rel=0.2)


def test_book_bodies_cannot_pass_through_each_other(book):
    """Corner-disk contact stores energy as one body is pressed into another.

    Measured: a neighbour pressed sideways into the half-inserted book costs 3.6 J at 6 mm and
    22.5 J at 15 mm (half overlap). Where corners are exactly level (the book fully inserted, a
    neighbour pressed into it) the depth is measured to the nearer face, so it stops growing at the
    disk's diameter (1.8 J from 3 mm on): a limit of vertex contact, behind a barrier that takes
    ~1200 N to cross, far beyond the gripper (1000 N/m over the 0.16 m box)."""
    def W_press(zy, dx):          # the right neighbour moved left into the book by dx
        z = np.array([0, zy, 0, -0.030, 0, 0, 0.030 - dx, 0, 0])
        return float(book.W(z, _frame(book, z[:3])))

    half = np.array([W_press(-0.05, dx) for dx in (0.0, 0.003, 0.006, 0.010, 0.015)])
    assert np.all(np.diff(half) > 0) and half[2] > 3.0 and half[-1] > 20.0
    dxs = np.linspace(0.0005, 0.003, 26)    # (below 0.5 mm the neighbour's spring relaxing dominates)
    level = np.array([W_press(0.0, dx) for dx in dxs])
    assert np.all(np.diff(level) > 0) and level[-1] > 1.7
    assert np.max(np.diff(level) / np.diff(dxs)) > 1000.0          # N: the force to cross
    assert min(W_press(0.0, dx) for dx in (0.006, 0.01, 0.02)) > 1.7
    # the book's front pushed into a neighbour's front face, off the slot: rising (5.2 J is the
    # gripper spring's, nothing in contact yet)
    u = _frame(book, np.zeros(3))
    Wf = [float(book.W(np.array([0.02, -0.1 + dy, 0, -0.027, 0, 0, 0.027, 0, 0]), u))
          for dy in (0.001, 0.002, 0.005, 0.02)]
    assert np.all(np.diff(Wf) > 0) and Wf[-1] > Wf[0] + 8.0


def test_book_variants_and_parameters(book):
    vs = task_variants("book")
    assert sorted(vs) == sorted(["x-0.05", "x-0.025", "x0", "x+0.025", "x+0.05", "big"])
    for v, x0 in (("x-0.05", -0.05), ("x+0.025", 0.025)):
        t = h.load_task("book", v)
        # the start is projected onto the manifold: k_min's far-field pull (~10 mN) moves it < 0.05 mm
        assert float(t.params["x0"]) == x0 and t.z0[0] == pytest.approx(x0, abs=5e-5)
        assert t.potential is book.potential          # one compiled program for every offset
    big = h.load_task("book", "big")
    assert float(big.params["w1"]) == 0.036
    from hapticrrt_jax.tasks.book import make_task
    with pytest.raises(ValueError, match="unknown book parameter"):
        make_task(w3=0.1)


@pytest.fixture(scope="module")
def planned():
    """A HapticRRT plan on the default book (variant x0), which the planner solves for 10 of 10
    seeds within 5000 nodes (see tasks/book.py). Seed 30 reaches the goal in 865 nodes, a path of
    18 vertices (measured with jax 0.10.2 and the task's z_weight = 8 over z_dims = [0, 1, 2, 3, 6]
    of 2026-12-20). Not every path shows the paper's three force phases as clearly as the test
    below asks: the state term finds gentler paths (forward-force peaks of 0.3-3.2 N on seeds
    0-39, all solved within 1500 nodes). Of those 40 seeds 21, 24 and 30 pass all of its checks;
    most others feel less than 0.05 N m of torque before the forward force's peak and do not
    double the forward force (14 seeds), or their largest forward force (~2 N) is the first
    edge's push on the neighbours' front faces before the path backs off, tilts and wedges in
    more gently (13 seeds). With z_weight = 1 over the book's pose alone, seeds 5, 6 and 9 of
    0-9 passed; with z_weight = 8 over it, seeds 3 and 6."""
    task = h.load_task("book", "x0")
    r = h.plan(task, key=30, max_nodes=1500)
    if not r.goal_reached:
        pytest.fail("HapticRRT did not reach the book's goal with seed 30 within 1500 nodes")
    return task, r


def test_book_plan_reaches_the_goal_on_the_manifold_and_stays_physical(planned):
    from hapticrrt_jax.tasks.book import contact_distances

    book, planned = planned
    assert float(book.params["x0"]) == 0.0 and planned.control_path[0][0] == pytest.approx(0.0)
    Z, U = np.asarray(planned.object_path), np.asarray(planned.control_path)
    assert bool(book.goal.contains(Z[-1], U[-1])) and abs(Z[-1, 1]) <= float(book.params["tol"])
    # every path node (one jitted program): on the manifold, stable, and no corner deeper than
    # 1.5 mm in another body (contacts sit ~0.8 mm deep, the onset)
    Wz, stable, deepest = (np.asarray(a) for a in jax.jit(jax.vmap(lambda z, u: (
        jnp.max(jnp.abs(jax.grad(book.W3)(z, u, book.params))), h.is_stable(book, z, u),
        jnp.min(contact_distances(z, book.params)))))(Z, U))
    assert Wz.max() <= 1e-8 * book.force_scale
    assert np.all(stable)
    assert deepest.min() > -0.0015
    # executing the control path from the start follows the same branch to the goal
    ex = h.rollout(book, U)
    assert not ex.lost and bool(book.goal.contains(ex.z_end, U[-1]))


def _three_phases(F, Z) -> bool:
    """Paper Sec. VI-C on one path's forces ``F = -Wu`` and states ``Z``: push aside, push forward, slide in."""
    Fx, Fy, tau = np.abs(F[:, 0]), np.abs(F[:, 1]), np.abs(F[:, 2])
    touching = np.linalg.norm(F[:, :2], axis=1) > 0.5
    c0 = int(np.argmax(touching))                          # first contact
    peak = int(np.argmax(Fy))
    if not (touching.any() and c0 < peak < len(F) - 1):
        return False
    # push aside: between first contact and the forward peak the lateral force dominates somewhere,
    # with a torque, and a neighbour is shoved aside by more than 3 mm
    aside = slice(c0, peak)
    shove = max(-(Z[peak, 3] + 0.027), Z[peak, 6] - 0.027)
    return bool(np.any(Fx[aside] > Fy[aside]) and np.max(tau[aside]) > 0.05 and shove > 0.003
                # push forward: the forward force rises to its peak, more than twice what it was at
                # first contact, while the book goes 10 mm deeper
                and Fy[peak] > 2 * Fy[c0] and Fy[peak] > 2.0 and Z[peak, 1] > Z[c0, 1] + 0.01
                # slide in: the forward force falls back while the book reaches the goal
                and Fy[-1] < 0.5 * Fy[peak] and Z[-1, 1] > Z[peak, 1])


@pytest.mark.slow
def test_book_plan_shows_the_three_phases_of_the_paper(planned):
    """Paper Sec. VI-C: push aside (lateral force and torque), push forward (rising forward
    force), slide in (the forward force falls back), read off the forces -Wu on found paths.

    Not a property of every path: the state term finds gentler ones too (most feel less than
    0.05 N m of torque before the forward force's peak, or their largest forward force is the
    first edge's push on the neighbours' front faces before the path backs off, tilts and
    wedges in more gently); 3 of seeds 0-39 showed all three phases clearly. So: at least one
    of seeds 0-39 (tried in order until one does; each plan is one call of the compiled planner).
    """
    book, _ = planned
    tried = []
    for seed in range(40):
        r = h.plan(book, key=seed, max_nodes=1500)
        tried.append(seed)
        if r.goal_reached and _three_phases(np.asarray(r.forces), np.asarray(r.object_path)):
            return
    pytest.fail(f"no path of seeds {tried[0]}-{tried[-1]} shows the three phases")


def test_book_demonstration_for_dmp_bbo_wedges_the_book_in(book):
    """``benchmarks/demos/book.csv`` (DMP-BBO's start on the book) is executed into the goal: the
    book, tilted about its centre, pushes the right neighbour aside by more than 5 mm and ends fully
    inserted; the same path tilted about the front face instead (the first waypoint's set-point
    not moved left: u_x = 0 at 0.18 rad) stays in front of the shelf and loses its branch."""
    import pathlib

    from hapticrrt_jax.bench import load_demo

    demo = load_demo(str(pathlib.Path(__file__).parents[1] / "benchmarks" / "demos" / "book.csv"))
    assert demo.shape == (41, 3)
    np.testing.assert_allclose(demo[0], book.u0, atol=1e-12)
    ex = h.execute(book, demo)
    assert ex.goal_reached and not ex.lost
    Z = np.asarray(ex.rollout.z)
    assert Z[:, 6].max() - 0.027 > 0.005 and abs(Z[-1, 1]) <= float(book.params["tol"])
    front = demo.copy()
    front[1:11, 0] = 0.0                                  # u_x = 0 while tilting
    front[11:21, 0] = np.linspace(0.0, 0.012, 11)[1:]
    bad = h.execute(book, front)
    assert bad.lost and not bad.goal_reached
    assert np.nanmax(np.asarray(bad.rollout.z)[:, 1]) < -0.08


# The book tree's two branches (paper Fig. 10: jammed and wedge-in, their jump pairs, energies and
# meshes) are asserted in notebooks/equilibrium_branches.ipynb, which grows such a tree to draw them
# and is executed by tests/test_notebooks.py: one tree for both instead of two.
