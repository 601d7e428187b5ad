"""Property-based tests (hypothesis): random smooth potentials through ``plan`` and ``rollout``.

The potentials are coupled quartic wells, single wells and double wells (whose folds are the
cusp's), ``N = 1..4`` objects, ``K = 1..3`` controls, random boxes, starts and keys:

    W(z, u) = sum_i (a_i z_i^4 / 4 + b_i z_i^2 / 2) + c z^T S z / 2 - z^T M u + 0.1 |u|^2 / 2

with the coefficients a traced ``params`` pytree (one compiled planner per shape). The
properties: every live node on the manifold and stable, every node's flags consistent with its
status, each sampled edge's phi within 1 % of an independent quadrature, the same key growing the
same tree, and the rollout of a path reproducing its nodes.

Example counts: the "ci" profile (default, derandomized: the same examples every run) keeps the
suite CI-sized; ``pytest tests/test_properties.py --hypothesis-profile=thorough`` runs many more.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import hapticrrt_jax as h  # noqa: E402
from hapticrrt_jax._result import path_to  # noqa: E402

from conftest import check_tree_invariants  # noqa: E402
from test_planner import _quadrature_phi  # noqa: E402

pytestmark = pytest.mark.slow  # the whole module: `pytest -m "not slow"` skips it

# the profiles ("ci", the default, and "thorough") are registered in conftest.py

SHAPES = [(1, 1), (1, 2), (2, 2), (2, 3), (3, 2), (4, 3)]


def quartic(z, u, p):
    return (jnp.sum(p["a"] * z**4 / 4 + p["b"] * z**2 / 2) + 0.5 * z @ p["S"] @ z - z @ p["M"] @ u
            + 0.05 * jnp.sum(u**2))


@st.composite
def potentials(draw):
    N, K = draw(st.sampled_from(SHAPES))
    f = st.floats(-1.0, 1.0, allow_nan=False)
    a = np.array([draw(st.floats(0.2, 2.0)) for _ in range(N)])
    b = np.array([draw(st.floats(-1.0, 2.0)) for _ in range(N)])
    R = np.array([[draw(f) for _ in range(N)] for _ in range(N)])
    S = 0.1 * (R + R.T) / 2                                   # a weak symmetric coupling
    M = np.array([[draw(f) for _ in range(K)] for _ in range(N)])
    assume(np.linalg.norm(M) > 0.2)                            # the controls move the objects
    # the start: each object in a well (the right one of a double well), u = 0
    z0 = np.where(b < 0, np.sqrt(np.maximum(-b, 0.0) / a), 0.0)
    # and not (nearly) at a fold: Wzz there clearly positive definite (a start with b ~ 0 at z = 0
    # sits on the cusp point itself: z*(u) ~ u^(1/3), G unbounded there, and a Gauss quadrature
    # of phi along its first edges is no reference)
    assume(np.linalg.eigvalsh(np.diag(3 * a * z0**2 + b) + S).min() >= 0.1)
    half = np.array([draw(st.floats(0.3, 1.5)) for _ in range(K)])
    params = {k: jnp.asarray(v) for k, v in dict(a=a, b=b, S=S, M=M).items()}
    return N, K, params, z0, half


def _task(N, K, params, z0, half):
    t = h.Task(quartic, z0=jnp.asarray(z0), u0=jnp.zeros(K), u_low=-jnp.asarray(half), u_high=jnp.asarray(half),
               params=params, name=f"quartic{N}x{K}")
    try:
        t.check()
    except ValueError:
        assume(False)                                          # a start that is not a stable equilibrium
    return t


@given(potentials(), st.integers(0, 2**31 - 1))
def test_random_potentials_grow_trustworthy_trees(pot, seed):
    t = _task(*pot)
    r = h.plan(t, key=seed, max_nodes=120, batch=8, stop_at_goal=False)
    assert r.n > 1
    # live nodes on the manifold and stable, dead ends flagged, costs add up
    check_tree_invariants(t, r)
    S = h.Status
    dead_status = np.isin(r.status, [S.HAPTIC_OBSTACLE, S.NONFINITE, S.SOLVER_LIMIT, S.FORCE_LIMIT])
    assert np.all(r.dead_end[dead_status])                    # every dead-end status is a dead end
    # the same key grows the same tree
    again = h.plan(t, key=seed, max_nodes=120, batch=8, stop_at_goal=False)
    for f in ("z", "u", "parent", "phi", "status"):
        np.testing.assert_array_equal(getattr(again, f), getattr(r, f))
    rng = np.random.default_rng(seed)
    live = np.flatnonzero(~r.dead_end[1:]) + 1
    # phi of sampled live edges against 16-point quadrature along the edge
    for i in rng.choice(live, size=min(3, live.size), replace=False):
        q = _quadrature_phi(t, r.z[r.parent[i]], r.u[r.parent[i]], r.u[i])
        assert q == pytest.approx(r.phi[i], rel=0.01, abs=1e-6 * r.config["settings"]["epsilon"])
    # a path to a live node, executed: it reproduces the tree's states
    leaf = int(live[np.argmax(r.cost[live])])
    path = path_to(r.parent, leaf)
    ro = h.rollout(t, r.u[path])
    assert not ro.lost
    np.testing.assert_allclose(ro.z, r.z[path], atol=1e-6)
    # (to 1 %, the quadrature's bound: the rollout takes its own steps along the whole path)
    assert ro.haptic_distance == pytest.approx(r.cost[leaf], rel=0.01, abs=1e-9)


def test_the_ci_profile_runs_derandomized_examples():
    """The default profile is CI-sized and reproducible (a failure shows the same example again)."""
    prof = settings.get_profile("ci")
    assert prof.derandomize and prof.max_examples <= 10
    assert settings.get_profile("thorough").max_examples >= 100
    jax.block_until_ready(jnp.zeros(()))
