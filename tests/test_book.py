"""The bookshelf task (paper Sec. VI): its stuck and wedge-in branches at the same control, by continuation."""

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


@pytest.fixture(scope="module")
def branches_at_the_slot(book):
    """Both histories reach u_c = (0, -0.07, 0): a straight push from the start, and the book
    already in the slot between the neighbours (pushed aside) pulled back to u_c and pushed in again."""
    uc = np.array([0.0, -0.07, 0.0])
    stuck = h.continue_branch(book, book.z0, _lin(book.u0, uc, 16))
    r = book.params["w2"] / 2 + book.params["wn"] / 2 + 0.003   # each neighbour 3 mm aside
    inside = np.array([0.0, -0.02, 0.0, -float(r), 0.0, 0.0, float(r), 0.0, 0.0])
    back = h.continue_branch(book, inside, _lin([0.0, -0.02, 0.0], uc, 16))
    wedge = h.continue_branch(book, back.z[-1], _lin(uc, [0.0, 0.0, 0.0], 16))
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
    """Face sampling: pressing a neighbour into the inserted book stores energy all the way to
    half overlap (with corner points alone, equal boxes could overlap at almost no cost).

    Measured: 1.9 J at 3 mm, 16 J at 6 mm, 200 J at 15 mm; exactly coincident bodies put every
    sample on the other's surface and cost nothing again (a limit of sampled contact that a
    quasi-static path cannot reach without crossing that barrier)."""
    u = np.zeros(3)
    W = []
    for dx in (0.0, 0.003, 0.006, 0.010, 0.015):   # the right neighbour moved left into the book
        z = np.array([0, 0, 0, -0.030, 0, 0, 0.030 - dx, 0, 0])
        W.append(float(book.W(z, u)))
    W = np.array(W)
    assert np.all(np.diff(W) > 0)
    assert W[1] > 1.0 and W[2] > 10.0 and W[-1] > 100.0
    # the book's front face pushed into a neighbour's front face, off the slot: rising as deep
    # (the first value is the gripper spring's, 5.4 J, nothing in contact yet)
    Wf = [float(book.W(np.array([0.027, -0.1 + dy, 0, -0.027, 0, 0, 0.027, 0, 0]), u))
          for dy in (0.0, 0.005, 0.02, 0.04)]
    assert np.all(np.diff(Wf) > 0) and Wf[-1] > Wf[0] + 50.0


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
