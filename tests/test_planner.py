"""The batched planner: manifold invariants, the fold, determinism, compilation, results."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hapticrrt_jax as h
from hapticrrt_jax import _nearest
from hapticrrt_jax._settings import DEFAULT_MAX_NODES, Resolved, settings_for
from hapticrrt_jax import _planner, _xla
from conftest import BEAM_K2, BEAM_K3, LAMBDA_FOLD, beam_ab, check_tree_invariants as _check_tree_invariants, cusp_wedge, fold_dead_u0, nan_region

S = h.Status


@pytest.mark.parametrize("which", ["pendulum", "fold", "coupled"])
def test_nodes_on_manifold_and_stable(which, request):
    task = request.getfixturevalue(f"{which}_task")
    r = request.getfixturevalue(f"{which}_tree")
    assert r.n == 400
    _check_tree_invariants(task, r)


def _quadrature_phi(task, z_a, u_a, u_b, order=16):
    """|G u'| integrated along the straight control edge, z* found by continuation."""
    x, w = np.polynomial.legendre.leggauss(order)
    s = 0.5 * (x + 1)
    L = np.linalg.norm(u_b - u_a)
    d = (u_b - u_a) / L
    z = jnp.asarray(z_a)
    total = 0.0
    # continuation: each quadrature node's Newton solve starts from the previous one
    for sk, wk in sorted(zip(s, w)):
        u = jnp.asarray(u_a + sk * L * d)
        z, res = task.equilibrium(u, z)
        assert float(res) < 1e-9
        G = np.asarray(task.haptic_matrix(z, u))
        total += 0.5 * wk * L * np.linalg.norm(G @ d)
    return total


@pytest.mark.parametrize("which", ["pendulum", "coupled"])
def test_edge_phi_matches_independent_quadrature(which, request):
    task = request.getfixturevalue(f"{which}_task")
    r = request.getfixturevalue(f"{which}_tree")
    rng = np.random.default_rng(0)
    edges = rng.choice(np.arange(1, r.n), size=12, replace=False)
    for i in edges:
        p = r.parent[i]
        q = _quadrature_phi(task, r.z[p], r.u[p], r.u[i])
        assert q == pytest.approx(r.phi[i], rel=0.01, abs=1e-6 * r.config["settings"]["epsilon"])


def test_dead_ends_exactly_at_the_fold(fold_task, fold_tree):
    r = fold_tree
    u0_d, z_d = fold_dead_u0()
    u_fold = -2 / (3 * np.sqrt(3))
    dead = r.dead_end
    assert dead.sum() >= 3, "the tree should run into the fold several times"
    assert np.all(r.status[dead] == S.HAPTIC_OBSTACLE)
    np.testing.assert_allclose(r.u[dead, 0], u0_d, atol=1e-9)
    np.testing.assert_allclose(3 * r.z[dead, 0] ** 2 - 1, LAMBDA_FOLD, rtol=1e-6)
    # never past the fold, never on the other branch
    assert np.all(r.u[:, 0] > u_fold)
    assert np.all(r.z[:, 0] > 1 / np.sqrt(3))
    # only nodes near the fold are dead ends
    alive = ~dead
    assert np.all(3 * r.z[alive, 0] ** 2 - 1 > LAMBDA_FOLD)


_CLOSED_FORM_DET = {
    "beam": lambda r: (BEAM_K2 + BEAM_K3) * (3 * r.z[:, 0] ** 2 - beam_ab(r.u)[0]),
    "magnet": lambda r: 1 + 18 * r.u[:, 1] * np.cos(6 * r.z[:, 0]),
}


@pytest.mark.slow
@pytest.mark.parametrize("which", [pytest.param(w, marks=pytest.mark.xdist_group(w)) for w in ("beam", "magnet")])
def test_haptic_obstacle_nodes_sit_at_lambda_on_closed_form_folds(which, request, closed_form_trees):
    """Every HAPTIC_OBSTACLE node of seeds 0-9 is the last stable state before its fold: on the
    manifold, and det Wzz (in closed form) at lambda to 1e-6 (measured: 20 beam nodes within
    -1.1e-7 .. +8.4e-8 of lambda, relative; 1608 magnet nodes within -9.6e-7 .. +1.0e-7)."""
    task = request.getfixturevalue(f"{which}_task")
    lam = float(task.haptic_threshold)
    count = 0
    for r in closed_form_trees(which):
        obstacle = r.status == S.HAPTIC_OBSTACLE
        det = _CLOSED_FORM_DET[which](r)
        assert np.all(np.abs(det[obstacle] / lam - 1) <= 1e-6)
        assert np.all(det[~r.dead_end] > lam)
        _check_tree_invariants(task, r)
        count += int(obstacle.sum())
    assert count >= 15


@pytest.mark.parametrize("seed", [0, 2, 3, 4])
def test_fold_dead_ends_at_lambda_on_every_seed(fold_task, seed):
    """The tilted double well: each obstacle node at the closed-form control and state of det = lambda
    (measured seeds 0-4: the control within 6.5e-11, det within 9.6e-7 relative)."""
    r = h.plan(fold_task, key=jax.random.key(seed), max_nodes=400, stop_at_goal=False)
    u0_d, z_d = fold_dead_u0()
    dead = r.dead_end
    assert dead.sum() >= 3 and np.all(r.status[dead] == S.HAPTIC_OBSTACLE)
    np.testing.assert_allclose(r.u[dead, 0], u0_d, atol=1e-9)
    assert np.all(np.abs((3 * r.z[dead, 0] ** 2 - 1) / LAMBDA_FOLD - 1) <= 1e-6)
    _check_tree_invariants(fold_task, r)


def test_pendulum_analytic_equilibrium(pendulum_task, pendulum_tree):
    p = {k: float(v) for k, v in pendulum_task.params.items()}
    r = pendulum_tree
    z_star = np.arctan2(p["k"] * r.u[:, 1] - p["m"] * p["g"] / 2, p["k"] * r.u[:, 0])
    diff = np.angle(np.exp(1j * (z_star - r.z[:, 0])))
    np.testing.assert_allclose(diff, 0.0, atol=1e-9)


@pytest.mark.parametrize("variant", ["light", "heavy"])
def test_pendulum_reaches_goal_for_both_masses(variant):
    from hapticrrt_jax.tasks import pendulum as P
    task = P.variants[variant]
    r = h.plan(task, key=jax.random.key(0), max_nodes=1000)
    assert r.goal_reached
    assert abs(r.object_path[-1, 0] - P.Z_GOAL) <= P.Z_TOL
    assert r.path[0] == 0 and np.all(r.parent[r.path[1:]] == r.path[:-1])
    np.testing.assert_allclose(r.haptic_distance, r.phi[r.path[1:]].sum())
    # forces are -Wu along the path
    f = np.asarray(jax.vmap(lambda z, u: -jax.grad(task.W3, argnums=1)(z, u, task.params))(
        r.object_path, r.control_path))
    np.testing.assert_allclose(r.forces, f)
    assert r.forces.shape == (r.path.size, 2)


def test_determinism_and_key_dependence(fold_task, fold_tree):
    again = h.plan(fold_task, key=jax.random.key(1), max_nodes=400, stop_at_goal=False)
    for f in ("z", "u", "parent", "dead_end", "phi", "W", "status"):
        np.testing.assert_array_equal(getattr(again, f), getattr(fold_tree, f))
    other = h.plan(fold_task, key=jax.random.key(2), max_nodes=400, stop_at_goal=False)
    assert not np.array_equal(other.u, fold_tree.u)
    # the progress (chunked) mode grows the identical tree: chunks sized by time, or a fixed number
    for chunks in (None, 7, 60):
        seen = []
        chunked = h.plan(fold_task, key=jax.random.key(1), max_nodes=400, stop_at_goal=False,
                         progress=lambda n, c: seen.append(n), progress_chunks=chunks)
        for f in ("u", "parent", "phi"):
            np.testing.assert_array_equal(getattr(chunked, f), getattr(fold_tree, f))
        assert seen[0] == 1 and seen[-1] == 400 and seen == sorted(seen)
        if chunks is not None:
            assert 2 <= len(seen) <= chunks + 1


def test_no_recompilation_on_second_call(fold_task, fold_tree):
    before = dict(_planner.TRACE_COUNT)
    r = h.plan(fold_task, key=jax.random.key(5), max_nodes=400, stop_at_goal=False, epsilon=0.03,
               beta=0.0, lam=0.003)
    assert r.compile_s == 0.0
    assert _planner.TRACE_COUNT == before
    # a Task with other params but the same potential shares the compiled planner
    t2 = fold_task.replace(u0=jnp.array([0.1, 0.2]), haptic_threshold=None)
    r2 = h.plan(t2, key=jax.random.key(5), max_nodes=400, stop_at_goal=False)
    assert r2.compile_s == 0.0 and _planner.TRACE_COUNT == before
    # another budget on the same rung of the capacity ladder (1024 rows) shares the program too,
    # and stops at its own budget
    r3 = h.plan(fold_task, key=jax.random.key(5), max_nodes=64, stop_at_goal=False)
    assert r3.compile_s == 0.0 and _planner.TRACE_COUNT == before and r3.n == 64
    # a budget beyond it does compile
    r4 = h.plan(fold_task, key=jax.random.key(5), max_nodes=1100, stop_at_goal=False)
    assert r4.compile_s > 0 and _planner.TRACE_COUNT["grow"] == before["grow"] + 1


def test_capacity_ladder():
    cap = _planner.tree_capacity
    assert [cap(n) for n in (1, 400, 1024, 1025, 1536, 1537, 3000, 5000, 10000)] == \
        [1024, 1024, 1024, 1536, 1536, 2048, 3072, 6144, 12288]
    for n in range(1, 20000, 37):  # every budget fits, with less than half as many rows again (above the floor)
        assert n <= cap(n) and (cap(n) == 1024 or cap(n) < 1.5 * n)


def test_tree_is_the_same_in_any_capacity(fold_task, fold_tree, monkeypatch):
    """The budget, not the capacity, ends the tree: a 400-node tree in 1024 rows equals the one in 512.

    B = 32 does not divide 400, so the last iteration's extra extensions are cut at the budget.
    """
    assert fold_tree.config["settings"]["batch"] > 1 and 400 % fold_tree.config["settings"]["batch"]
    monkeypatch.setattr(_planner, "MIN_CAPACITY", 1)
    assert _planner.tree_capacity(400) == 512
    small = h.plan(fold_task, key=jax.random.key(1), max_nodes=400, stop_at_goal=False)
    assert small.compile_s > 0  # a program of its own
    assert fold_tree.n == small.n == 400
    for f in ("z", "u", "W", "parent", "dead_end", "phi", "status"):
        np.testing.assert_array_equal(getattr(small, f), getattr(fold_tree, f))


def test_jitted_batch_equals_single_extension(coupled_task, coupled_tree):
    """A node grown in the batched, jitted loop equals a single extension re-run from its parent."""
    from hapticrrt_jax._extend import ExtendConfig, extend
    r = coupled_tree
    s = r.config["settings"]
    pp = _planner._plan_params(coupled_task, Resolved.from_dict(s), False)
    i = int(np.flatnonzero(r.status == S.REACHED_EPSILON)[5])
    p = r.parent[i]
    d = (r.u[i] - r.u[p]) / np.linalg.norm(r.u[i] - r.u[p])
    single = jax.jit(lambda: extend(coupled_task.W3, None, jnp.asarray(r.z[p]), jnp.asarray(r.u[p]),
                                    jnp.asarray(d), pp.ext, ExtendConfig()))()
    np.testing.assert_allclose(single.z, r.z[i], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(single.phi, r.phi[i], rtol=1e-9)


@pytest.fixture(scope="module")
def fold_map_tree(fold_task):
    return h.plan(fold_task, key=jax.random.key(1), max_nodes=400, stop_at_goal=False, lanes="map")


def _mixed_lanes(task, r, max_steps):
    """One extension ``(z, u, d) -> ExtendResult`` with ``max_steps`` solver steps, and a batch of
    three edges of ``r`` of each of REACHED_EPSILON, HAPTIC_OBSTACLE, MAX_LENGTH: their parents and
    directions."""
    from hapticrrt_jax._extend import ExtendConfig, extend
    s = r.config["settings"]
    pp = _planner._plan_params(task, Resolved.from_dict(s), False)
    # with the sensitivity dz*/du (goal steering's): its J must be the lane's own too
    cfg = ExtendConfig(max_steps=max_steps, sensitivity=True)
    one = lambda z, u, d: extend(task.W3, None, z, u, d, pp.ext, cfg)  # noqa: E731
    idx = np.concatenate([np.flatnonzero(r.status == k)[:3]
                          for k in (S.REACHED_EPSILON, S.HAPTIC_OBSTACLE, S.MAX_LENGTH)])
    p = r.parent[idx]
    d = (r.u[idx] - r.u[p]) / np.linalg.norm(r.u[idx] - r.u[p], axis=1, keepdims=True)
    return one, r.z[p], r.u[p], d


def test_map_lanes_solve_each_lane_on_its_own(fold_task, fold_map_tree):
    """``lanes="map"``: every lane's extension is, to the last bit, the one it would be alone.

    Two ODE steps per lane: lanes that reach epsilon (an event) share the batch with lanes that run
    out of steps (``SOLVER_LIMIT``, no event) and with lanes that travel ``max_length``.
    """
    r = fold_map_tree
    assert r.config["settings"]["lanes"] == "map" and r.n == 400
    _check_tree_invariants(fold_task, r)
    assert (r.status == S.HAPTIC_OBSTACLE).sum() >= 5  # the fold is found in this mode too
    one, z, u, d = _mixed_lanes(fold_task, r, 2)
    mapped = jax.jit(_planner.over_lanes(one, "map"))(z, u, d)
    assert {S.REACHED_EPSILON, S.SOLVER_LIMIT, S.MAX_LENGTH} <= set(np.asarray(mapped.status).tolist())
    single = jax.jit(one)
    for i in range(len(d)):
        alone = single(z[i], u[i], d[i])
        for f in alone._fields:
            np.testing.assert_array_equal(np.asarray(getattr(mapped, f))[i], np.asarray(getattr(alone, f)))


@pytest.mark.parametrize("max_steps", [2, 3, 5])
def test_vmap_lanes_out_of_steps_keep_their_last_accepted_state(fold_task, fold_map_tree, max_steps):
    """Under ``vmap`` a lane that runs out of steps beside lanes that stop on an event is what it is alone.

    diffrax root-finds for every lane once any lane has an event, and a lane without one used to get
    the interpolant of its last, rejected, step: non-finite, so the extension became ``NONFINITE``
    with a NaN node (dropped by the planner) instead of a ``SOLVER_LIMIT`` dead end at its last
    accepted state. ``max_steps = 2`` leaves those lanes no accepted step at all.
    """
    one, z, u, d = _mixed_lanes(fold_task, fold_map_tree, max_steps)
    batched = jax.jit(_planner.over_lanes(one, "vmap"))(z, u, d)
    single = jax.jit(one)
    alone = [single(z[i], u[i], d[i]) for i in range(len(d))]
    statuses = [int(a.status) for a in alone]
    assert S.SOLVER_LIMIT in statuses and S.REACHED_EPSILON in statuses
    np.testing.assert_array_equal(np.asarray(batched.status), statuses)
    for i, a in enumerate(alone):
        for f in ("z", "u", "phi", "length", "W", "residual"):
            np.testing.assert_allclose(np.asarray(getattr(batched, f))[i], np.asarray(getattr(a, f)),
                                       rtol=1e-9, atol=1e-12)


def test_nan_mid_extension_keeps_the_tree_valid():
    t = h.Task(nan_region, z0=[1.0], u0=[0.0, 0.4], u_low=[-1.0, -1.0], u_high=[1.0, 1.0], name="nan")
    r = h.plan(t, key=jax.random.key(0), max_nodes=200, stop_at_goal=False)
    assert r.n == 200
    assert np.all(r.u[:, 1] <= 0.5)
    assert (r.status == S.NONFINITE).sum() + (r.status == S.SOLVER_LIMIT).sum() >= 1
    _check_tree_invariants(t, r)


def test_save_load_roundtrip(tmp_path, fold_tree):
    path = tmp_path / "sub" / "tree.npz"
    fold_tree.save(path)
    assert os.listdir(path.parent) == ["tree.npz"]  # atomic: no temporary left behind
    with np.load(path) as f:
        assert {"z", "u", "parent", "dead_end", "phi", "W", "config"} <= set(f.files)
        assert f["z"].shape == fold_tree.z.shape and f["parent"].dtype.kind == "i"
        assert f["dead_end"].dtype == bool
        cfg = json.loads(str(f["config"]))
    assert cfg["settings"]["epsilon"] == fold_tree.config["settings"]["epsilon"]
    assert cfg["task"]["name"] == "fold"
    back = h.load(path)
    for fld in ("z", "u", "parent", "dead_end", "phi", "W", "path"):
        np.testing.assert_array_equal(getattr(back, fld), getattr(fold_tree, fld))
    assert back.summary() == fold_tree.summary() | {"haptic_distance": back.summary()["haptic_distance"]}


def test_settings_validation(fold_task):
    with pytest.raises(ValueError, match="epsilon"):
        h.plan(fold_task, key=0, max_nodes=10, epsilon=-1.0)
    with pytest.raises(ValueError, match="unknown"):
        settings_for(fold_task, 10, bogus=1)
    with pytest.raises(ValueError, match="sigma"):
        h.plan(fold_task, key=0, max_nodes=10, sigma=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ValueError, match="max_nodes"):
        h.plan(fold_task, key=0, max_nodes=0)
    with pytest.raises(ValueError, match="haptic obstacle"):
        h.plan(fold_task, key=0, max_nodes=10, lam=10.0)
    with pytest.raises(ValueError, match="key"):
        h.plan(fold_task, key=np.zeros(3, np.uint32), max_nodes=10)
    with pytest.raises(ValueError, match="z_weight"):
        h.plan(fold_task, key=0, max_nodes=10, z_weight=-1.0)
    with pytest.raises(ValueError, match="lanes"):
        h.plan(fold_task, key=0, max_nodes=10, lanes="pmap")
    with pytest.raises(TypeError):
        h.plan("fold", key=0)


def test_goal_stops_planning(fold_task):
    t = fold_task.replace(goal=h.Goal.around(z=[1.2], z_tol=[0.02]))
    r = h.plan(t, key=jax.random.key(0), max_nodes=400)
    assert r.goal_reached and r.n < 400
    assert abs(r.object_path[-1, 0] - 1.2) <= 0.02
    # the default goal bias is off when the goal does not bound u
    assert r.config["settings"]["goal_bias"] == 0.0


# --- the state term of the nearest-node distance (z_weight) ----------------------------------

def test_nearest_with_state_coordinates_picks_by_state_where_controls_tie():
    from hapticrrt_jax._tree import Tree
    t = Tree.empty(8, 1, 2)
    z = jnp.array([[0.0], [1.0], [2.0], [3.0]])
    u = jnp.zeros((4, 2))  # every node at the same control
    one = jnp.ones(4, bool)
    t = t.insert(one, z=z, u=u, W=jnp.zeros(4), logdet=jnp.zeros(4), parent=jnp.zeros(4, jnp.int32),
                 dead_end=~one, phi=jnp.zeros(4), cost=jnp.zeros(4), length=jnp.zeros(4),
                 status=jnp.zeros(4, jnp.int32), goal=~one)
    expandable = jnp.arange(8) < 4
    u_rand = jnp.array([[0.5, 0.5], [0.5, 0.5]])
    sig = jnp.eye(2)   # (Sigma^-1's factor)
    # control only: a tie, the lowest index wins
    np.testing.assert_array_equal(_nearest.nearest(t, u_rand, sig, jnp.ones(8), expandable), [0, 0])
    extra = (t.z[:, :1], jnp.array([[2.2], [2.9]]))
    np.testing.assert_array_equal(_nearest.nearest(t, u_rand, sig, jnp.ones(8), expandable, extra), [2, 3])
    # the dead-end / empty slots stay excluded whatever their state
    extra = (jnp.where(expandable[:, None], t.z[:, :1], 2.9), jnp.array([[2.9], [2.9]]))
    assert set(np.asarray(_nearest.nearest(t, u_rand, sig, jnp.ones(8), expandable, extra))) == {3}


def test_first_min_is_min_and_first_argmin():
    """``_nearest.first_min`` gives ``argmin``'s index (the first of ties, a NaN the least) and the
    minimum, along any axis, over values with many ties, infs and NaNs."""
    rng = np.random.default_rng(5)
    fn = jax.jit(_nearest.first_min, static_argnums=1)
    for shape, axis in (((7,), 0), ((4, 9), 1), ((4, 9), 0), ((3, 5, 6), -1), ((3, 5, 6), 1)):
        for trial in range(8):
            x = rng.integers(0, 4, size=shape).astype(float)            # many ties
            if trial % 2:
                x[rng.random(shape) < 0.3] = np.inf
            if trial % 4 == 3:
                x[rng.random(shape) < 0.2] = np.nan
            if trial == 4:
                x[:] = np.inf
            m, i = fn(jnp.asarray(x), axis)
            assert i.dtype == jnp.int32 and i.shape == np.argmin(x, axis=axis).shape
            np.testing.assert_array_equal(i, np.argmin(x, axis=axis))
            np.testing.assert_array_equal(m, np.where(np.isnan(x).any(axis=axis), -np.inf, np.nanmin(
                np.where(np.isnan(x), np.inf, x), axis=axis)))


def test_appended_rows_are_those_a_scatter_writes():
    """_tree.appender writes the masked lanes, in order, to rows n, n + 1, ... below the limit and
    leaves every other row as it was: the same arrays as the scatter it replaces, where its block
    is clamped against the capacity (n near it), with rows dropped at the limit, with no lane
    taken, and where the batch exceeds the capacity (the scatter itself)."""
    from hapticrrt_jax._tree import appender
    rng = np.random.default_rng(3)

    def reference(arr, val, n, mask, limit, C):
        pos = n + np.cumsum(mask) - 1
        out = arr.copy()
        for lane in np.flatnonzero(mask & (pos < limit)):
            out[pos[lane]] = val[lane]
        return out

    for C, B in ((9, 4), (9, 9), (8, 12), (16, 1)):
        fn = jax.jit(lambda n, mask, limit, arr, val, C=C: appender(n, mask, limit, C)[0](arr, val))
        for trial in range(6):
            n = int(rng.integers(0, C + 1)) if trial else C - 1
            limit = int(rng.integers(n, C + 1))
            mask = rng.random(B) < (0.0 if trial == 1 else 0.6)
            for shape, dtype in (((), np.float64), ((2,), np.float64), ((), np.int32), ((), bool)):
                arr = rng.normal(size=(C,) + shape).astype(dtype)
                val = rng.normal(size=(B,) + shape).astype(dtype) + (1 if dtype is bool else 0)
                got = np.asarray(fn(jnp.int32(n), jnp.asarray(mask), jnp.int32(limit), jnp.asarray(arr), jnp.asarray(val)))
                np.testing.assert_array_equal(got, reference(arr, val, n, mask, limit, C))
                assert got.dtype == arr.dtype
            pos = n + np.cumsum(mask) - 1
            rows = jax.jit(lambda n, mask, limit, C=C: appender(n, mask, limit, C)[1])(
                jnp.int32(n), jnp.asarray(mask), jnp.int32(limit))
            np.testing.assert_array_equal(rows, np.where(mask & (pos < limit), pos, C))


def test_nearest_reads_blocks_of_rows_as_the_whole_arrays_would():
    """The planner hands ``_nearest`` its per-node weight, expandability and state coordinates as
    functions of a block of rows (nothing capacity-sized per iteration); over several blocks, with
    the last one overlapping, they pick the same nodes as the same values given as arrays."""
    from hapticrrt_jax._tree import Tree
    C, n = 700, 613                                   # 3 blocks of 256, the last overlapping
    rng = np.random.default_rng(0)
    z, u = jnp.asarray(rng.normal(size=(n, 2))), jnp.asarray(rng.normal(size=(n, 3)))
    dead = jnp.asarray(rng.random(n) < 0.3)
    t = Tree.empty(C, 2, 3).insert(jnp.ones(n, bool), z=z, u=u, W=jnp.asarray(rng.random(n)),
                                   logdet=jnp.zeros(n), parent=jnp.zeros(n, jnp.int32), dead_end=dead,
                                   phi=jnp.zeros(n), cost=jnp.zeros(n), length=jnp.zeros(n),
                                   status=jnp.zeros(n, jnp.int32), goal=jnp.zeros(n, bool))
    weight = 1.0 + t.W ** 1.5
    expandable = (jnp.arange(C) < t.n) & ~t.dead_end
    X = 0.7 * t.z
    u_rand, x_rand = jnp.asarray(rng.normal(size=(5, 3))), jnp.asarray(rng.normal(size=(5, 2)))
    Lw = np.linalg.cholesky(np.array([[1.0, 0.3, 0.0], [0.3, 4.0, -0.5], [0.0, -0.5, 0.25 + 0.1]]))
    sig = jnp.asarray(Lw)   # Sigma^-1's factor
    rows = _nearest.rows
    a = _nearest.nearest(t, u_rand, sig, weight, expandable, (X, x_rand))
    b = _nearest.nearest(t, u_rand, sig, lambda s, m: 1.0 + rows(t.W)(s, m) ** 1.5,
                          lambda s, m: (rows(jnp.arange(C))(s, m) < t.n) & ~rows(t.dead_end)(s, m),
                          (lambda s, m: 0.7 * rows(t.z)(s, m), x_rand))
    np.testing.assert_array_equal(a, b)
    # and both are the brute-force answer
    d2 = (((np.asarray(u)[None] - np.asarray(u_rand)[:, None]) @ Lw) ** 2).sum(-1) \
        + ((0.7 * np.asarray(z)[None] - np.asarray(x_rand)[:, None]) ** 2).sum(-1)
    cost = np.where(np.asarray(dead)[None], np.inf, np.asarray(weight[:n])[None] ** 2 * d2)
    np.testing.assert_array_equal(a, cost.argmin(axis=1))
    assert np.all(~np.asarray(dead)[np.asarray(a)])


def _sheets(r):
    """Nodes inside the cusp's bistable wedge on the upper and on the lower sheet."""
    inside = np.abs(r.u[:, 1]) < cusp_wedge(r.u[:, 0])
    return int((inside & (r.z[:, 0] > 0)).sum()), int((inside & (r.z[:, 0] < 0)).sum())


def test_state_weight_grows_the_second_sheet_the_control_distance_starves(cusp_task, cusp_trees):
    """On the cusp both sheets coexist over the wedge; the control-only rule mostly grows one of them.

    Measured (1500 nodes, seeds 0-7): z_weight 0 puts 9/272, 247/16, 10/251, 62/158, 1/286,
    260/11, 264/15, 6/296 wedge nodes on the upper/lower sheet; z_weight 1 gives 291/296,
    306/271, 279/295, 303/280, 310/314, 322/285, 294/283, 306/296.
    """
    def balance(r):
        up, lo = _sheets(r)
        return min(up, lo) / max(up, lo), up + lo

    plain = [balance(h.plan(cusp_task, key=jax.random.key(s), max_nodes=1500, stop_at_goal=False))
             for s in range(4)]
    assert np.median([b for b, _ in plain]) < 0.2
    for seed, r in enumerate(cusp_trees):  # z_weight 1
        assert r.config["settings"]["z_weight"] == 1.0
        b, total = balance(r)
        assert b > 0.7 and total > 400
        _check_tree_invariants(cusp_task, r)
        again = h.plan(cusp_task, key=jax.random.key(seed), max_nodes=1500, stop_at_goal=False, z_weight=1.0)
        assert again.compile_s == 0.0  # a traced setting: one program for both
        np.testing.assert_array_equal(again.z, r.z)


def test_z_dims_choose_the_state_terms_coordinates_in_place_of_branch_z():
    """``z_dims`` replaces the task's ``branch_z`` in the state term: a plan with ``z_dims=[0]``
    grows the same tree as the task whose ``branch_z`` is ``[0]`` (pendulum_impedance's is
    ``[0, 2, 3]``), and the resolved coordinates are saved with the result; bad indices raise."""
    task = h.load_task("pendulum_impedance")
    assert task.branch_z == [0, 2, 3] and task.N == 4
    a = h.plan(task, key=3, max_nodes=200, stop_at_goal=False, z_weight=4.0, z_dims=[0])
    b = h.plan(task.replace(branch_z=[0]), key=3, max_nodes=200, stop_at_goal=False, z_weight=4.0)
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(a.parent, b.parent)
    assert a.config["settings"]["z_dims"] == [0] and b.config["settings"]["z_dims"] == [0]
    assert settings_for(task, 10).z_dims == (0, 2, 3)          # the task's branch_z
    assert settings_for(h.load_task("pendulum"), 10).z_dims == (0,)  # no branch_z: all of z
    for bad in ([], [4], [-1], [0, 0], [0.5], [[0, 1]]):
        with pytest.raises(ValueError, match="z_dims"):
            h.plan(task, key=0, max_nodes=10, z_dims=bad)


# --- greedy extensions from the node nearest the goal (goal_connect) ------------------------------

def test_goal_connect_extends_the_node_nearest_the_goal_towards_the_goal_controls(cusp_task):
    """With goal_connect = 1 and one extension per iteration, every node's parent is the expandable
    node whose state is nearest the goal at the time, ties broken by the control's distance, and the
    control heads for the goal's controls."""
    goal = h.Goal(z_low=[-np.inf], z_high=[-0.8], u_low=[1.0, -0.1], u_high=[np.inf, 0.1])
    t = cusp_task.replace(goal=goal)
    r = h.plan(t, key=jax.random.key(3), max_nodes=120, batch=1, stop_at_goal=False, goal_connect=1.0, goal_steer=0.0)
    assert r.config["settings"]["goal_connect"] == 1.0 and r.n == 120
    _check_tree_invariants(t, r)
    d_z = np.maximum(r.z[:, 0] - (-0.8), 0.0)  # the goal's z side: z <= -0.8, one-sided (units of z)
    d_u = np.hypot(np.maximum(1.0 - r.u[:, 0], 0.0),  # u0 >= 1 (one-sided), |u1| <= 0.1 (half-width 0.1)
                   np.maximum(np.abs(r.u[:, 1]) - 0.1, 0.0) / 0.1)
    ties = 0
    for i in range(1, r.n):
        older = np.flatnonzero(~r.dead_end[:i])
        best = older[d_z[older] <= d_z[older].min() * (1 + 1e-9) + 1e-300]
        ties += len(best) > 1
        assert r.parent[i] == best[np.argmin(d_u[best])], i
    assert ties > 10  # nodes on the goal's side of z: the control's distance picks among them
    # towards the goal's controls: u0 up to its bound, u1 to the centre of [-0.1, 0.1] (plus a jitter
    # of 1 % of the box), wherever the parent is far from them
    p = r.parent[1:]
    du = r.u[1:] - r.u[p]
    far = r.u[p, 0] < 0.9
    assert far.sum() > 10 and np.all(du[far, 0] > 0)
    assert np.all(np.abs(du[far, 1]) < np.abs(du[far, 0]) + np.abs(r.u[p][far, 1]))
    # (goal steering off throughout: the greedy lanes alone)
    # goal_connect = 0 (the default) leaves the paper's planner untouched; its program holds no
    # greedy lanes (a smaller program), and one that does, at a probability no draw meets, grows
    # the same tree (to the last bits: XLA fuses the two programs differently); any other value is
    # traced (the same program as 1.0)
    r0 = h.plan(t, key=jax.random.key(3), max_nodes=120, batch=1, stop_at_goal=False, goal_steer=0.0)
    assert r0.config["settings"]["goal_connect"] == 0.0
    assert not np.all(r0.parent[1:] == r0.parent[1]) and not np.array_equal(r0.parent, r.parent)
    r_tiny = h.plan(t, key=jax.random.key(3), max_nodes=120, batch=1, stop_at_goal=False, goal_connect=1e-300, goal_steer=0.0)
    assert r_tiny.compile_s == 0.0
    np.testing.assert_array_equal(r_tiny.parent, r0.parent)
    np.testing.assert_allclose(r_tiny.u, r0.u, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="goal_connect must be in"):
        h.plan(t, key=0, max_nodes=10, goal_connect=1.5)
    with pytest.raises(ValueError, match="needs a task with a goal"):
        h.plan(cusp_task, key=0, max_nodes=10, goal_connect=0.5)


def test_cpu_compiler_options_apply_and_unknown_ones_are_dropped(monkeypatch):
    """The planner's XLA options reach XLA; one this jaxlib does not know is dropped, a bad value raises."""
    if jax.default_backend() != "cpu":
        pytest.skip("CPU_COMPILER_OPTIONS apply to the CPU backend only")
    rejected = set()
    monkeypatch.setattr(_xla, "_REJECTED_OPTIONS", rejected)
    low = jax.jit(lambda x: jnp.sin(x) * 2.0).lower(jnp.asarray(0.5))
    monkeypatch.setattr(_xla, "CPU_COMPILER_OPTIONS",
                        dict(_xla.CPU_COMPILER_OPTIONS, xla_no_such_option_for_this_test=True))
    out = _xla.compile_lowered(low)(jnp.asarray(0.5))
    assert float(out) == pytest.approx(2.0 * np.sin(0.5), rel=1e-15)
    # the package's own options are known to this jaxlib (else their measured effect is gone)
    assert rejected == {"xla_no_such_option_for_this_test"}
    # another error (a value of the wrong type) is not mistaken for an unknown option
    monkeypatch.setattr(_xla, "CPU_COMPILER_OPTIONS", {"xla_cpu_use_fusion_emitters": "maybe"})
    with pytest.raises(Exception, match="not a valid bool"):
        _xla.compile_lowered(low)


def test_a_program_compiled_in_an_executor_is_lowered_here_and_kept(monkeypatch):
    """``compiled(..., executor=pool)``: traced and lowered in the caller's thread, XLA's compile in
    the pool's; ``wait()`` gives the program, which is then kept (a second call compiles nothing
    and hands back the same program, with or without an executor)."""
    import concurrent.futures
    import threading
    monkeypatch.setattr(_xla, "_COMPILED", {})
    where = {}
    real = _xla.compile_lowered
    monkeypatch.setattr(_xla, "compile_lowered",
                        lambda low, quick=False: (where.setdefault("compile", threading.current_thread()),
                                                  real(low, quick))[1])

    def f(x):
        where["trace"] = threading.current_thread()
        return jnp.cos(x) * 3.0
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        wait, lowering_s = _xla.compiled("t_executor", (f,), f, jnp.asarray(0.25), executor=pool)
        prog = wait()
    assert where["trace"] is threading.main_thread() and where["compile"] is not threading.main_thread()
    assert lowering_s > 0
    assert float(prog(jnp.asarray(0.25))) == pytest.approx(3.0 * np.cos(0.25), rel=1e-15)
    where.clear()
    again, s = _xla.compiled("t_executor", (f,), f, jnp.asarray(0.25))
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        wait2, s2 = _xla.compiled("t_executor", (f,), f, jnp.asarray(0.25), executor=pool)
    assert again is prog and wait2() is prog and s == 0.0 and s2 == 0.0 and not where


def test_a_request_for_a_program_compiling_in_an_executor_waits_for_that_compile(monkeypatch):
    """While XLA compiles a program in an executor, a request for the same program (with or
    without an executor) waits for that compile instead of compiling again; the wait counts as
    its seconds. A compile that fails, or was cancelled before it started, is forgotten: the next
    request compiles afresh."""
    import concurrent.futures
    import threading
    monkeypatch.setattr(_xla, "_COMPILED", {})
    monkeypatch.setattr(_xla, "_PENDING", {})
    gate, calls = threading.Event(), []
    real = _xla.compile_lowered

    def slow(low, quick=False):
        calls.append(threading.current_thread())
        gate.wait(30)
        return real(low, quick)
    monkeypatch.setattr(_xla, "compile_lowered", slow)
    f = lambda x: jnp.sin(x) + 1.0  # noqa: E731
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        wait, _ = _xla.compiled("t_pending", (f,), f, jnp.asarray(0.5), executor=pool)
        wait_b, s_b = _xla.compiled("t_pending", (f,), f, jnp.asarray(0.5), executor=pool)
        assert s_b == 0.0 and len(_xla._PENDING) == 1
        threading.Timer(0.2, gate.set).start()
        prog, s = _xla.compiled("t_pending", (f,), f, jnp.asarray(0.5))   # blocks until the pool's is done
    assert len(calls) == 1 and calls[0] is not threading.main_thread()
    assert s >= 0.1 and prog is wait() is wait_b() and not _xla._PENDING
    assert float(prog(jnp.asarray(0.5))) == pytest.approx(np.sin(0.5) + 1.0, rel=1e-15)

    def broken(low, quick=False):
        raise RuntimeError("XLA failed")
    g = lambda x: jnp.cos(x) * 2.0  # noqa: E731
    monkeypatch.setattr(_xla, "compile_lowered", broken)
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        wait, _ = _xla.compiled("t_pending", (g,), g, jnp.asarray(0.5), executor=pool)
        with pytest.raises(RuntimeError, match="XLA failed"):
            _xla.compiled("t_pending", (g,), g, jnp.asarray(0.5))
    assert not _xla._PENDING
    monkeypatch.setattr(_xla, "compile_lowered", real)
    prog, s = _xla.compiled("t_pending", (g,), g, jnp.asarray(0.5))
    assert s > 0 and float(prog(jnp.asarray(0.5))) == pytest.approx(2.0 * np.cos(0.5), rel=1e-15)
    # a compile cancelled before it started (its executor shut down): compiled afresh on request
    q = lambda x: jnp.tan(x) - 1.0  # noqa: E731
    gate.clear()
    monkeypatch.setattr(_xla, "compile_lowered", slow)
    pool = concurrent.futures.ThreadPoolExecutor(1)
    _xla.compiled("t_pending", (f, 1), f, jnp.asarray(1.5), executor=pool)   # holds the worker
    _xla.compiled("t_pending", (q,), q, jnp.asarray(0.5), executor=pool)     # queued behind it
    pool.shutdown(wait=False, cancel_futures=True)
    gate.set()
    prog, s = _xla.compiled("t_pending", (q,), q, jnp.asarray(0.5))
    assert s > 0 and float(prog(jnp.asarray(0.5))) == pytest.approx(np.tan(0.5) - 1.0, rel=1e-15)
    pool.shutdown(wait=True)


def test_pack_and_unpack_restore_the_tree_inside_a_program():
    """_xla.pack: one vector per dtype and a hashable layout; unpack (traced) restores every leaf's
    value, shape and dtype, None leaves and named tuples included; another shape is another layout."""
    tree = (np.arange(6.0).reshape(2, 3), None, {"a": np.asarray(True), "b": np.int32(7)},
            _planner.PlanParams._make([np.float64(i) for i in range(len(_planner.PlanParams._fields))]))
    layout, vecs = _xla.pack(tree)
    hash(layout)
    assert [v.dtype for v in vecs] == sorted({np.dtype(bool), np.dtype(np.int32), np.dtype(np.float64)},
                                             key=lambda d: d.str)
    assert sum(v.size for v in vecs) == 6 + 1 + 1 + len(_planner.PlanParams._fields)
    back = jax.jit(lambda v: _xla.unpack(layout, v))(jax.device_put(vecs))
    flat, flat_back = jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(back)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(tree)
    for a, b in zip(flat, flat_back):
        assert np.shape(a) == b.shape and np.asarray(a).dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert _xla.pack((np.zeros(3),))[0] != _xla.pack((np.zeros(4),))[0]


def _fresh_quartic(**kw):
    """A new task (a new potential function: nothing of it compiled yet)."""
    kw = {"z0": [0.0], **kw}
    return h.Task(lambda z, u, p: 0.5 * p["k"] * (z[0] - u[0]) ** 2 + 0.25 * z[0] ** 4 + 0.1 * u[1] * z[0],
                  u0=[0.0, 0.0], params={"k": 2.0}, name="quartic", u_low=[-1.0, -1.0], u_high=[1.0, 1.0], **kw)


def test_quick_programs_compile_unoptimised_and_the_start_check_is_one(monkeypatch):
    """``quick=True`` adds QUICK_OPTIONS to the CPU options (and keys its own program); the start
    check's derivative kernel and a callable start guess are compiled that way, the planner is not."""
    if jax.default_backend() != "cpu":
        pytest.skip("CPU_COMPILER_OPTIONS apply to the CPU backend only")
    seen = []
    real = _xla.compile_lowered
    monkeypatch.setattr(_xla, "compile_lowered", lambda low, quick=False: (seen.append(quick), real(low, quick))[1])
    f = lambda x: jnp.sin(x) * 2.0  # noqa: E731
    fast, _ = _xla.compiled("t_quick", (f,), f, jnp.asarray(0.5), quick=True)
    slow, _ = _xla.compiled("t_quick", (f,), f, jnp.asarray(0.5))
    assert seen == [True, False] and fast is not slow
    assert float(fast(jnp.asarray(0.5))) == pytest.approx(2.0 * np.sin(0.5), rel=1e-15)
    # a fresh task: its start check (a callable z0 as well) compiles quick programs only; the plan does not
    task = _fresh_quartic(z0=lambda p: jnp.asarray([0.1 * p["k"]]))
    seen.clear()
    task.check()
    assert seen and all(seen)
    seen.clear()
    h.plan(task, key=0, max_nodes=5)
    assert seen and not any(seen)


def test_plan_on_an_unchecked_task_runs_the_check_beside_the_compile(monkeypatch):
    """plan() on a task whose start check has not run compiles the planner while the check runs in a
    worker thread: the two planner programs are compiled once, the tree is the one grown on a checked
    task by programs compiled afresh, and the check's error reaches the caller."""
    seen = []
    real = _xla.compile_lowered
    monkeypatch.setattr(_xla, "compile_lowered", lambda low, quick=False: (seen.append(quick), real(low, quick))[1])
    monkeypatch.setattr(_xla, "_COMPILED", {})
    goal = h.Goal.around(z=[0.6], z_tol=[0.05])
    a = _fresh_quartic(goal=goal)
    assert not a.checked
    ra = h.plan(a, key=3, max_nodes=60)
    assert a.checked and seen.count(False) == 2 and ra.compile_s > 0
    monkeypatch.setattr(_xla, "_COMPILED", {})
    b = _fresh_quartic(goal=goal).check()
    rb = h.plan(b, key=3, max_nodes=60)
    assert seen.count(False) == 4
    assert ra.n == rb.n > 1 and ra.goal_reached == rb.goal_reached
    for fld in ("z", "u", "logdet", "parent", "dead_end", "phi", "path"):
        np.testing.assert_array_equal(getattr(ra, fld), getattr(rb, fld))
    # an unstable start (W's curvature in z negative at the start): the check's error, from plan()
    bad = h.Task(lambda z, u: -0.5 * z[0] ** 2 + u[0] * z[0], z0=[1.0], u0=[0.0, 0.0],
                 u_low=[-1.0, -1.0], u_high=[1.0, 1.0])
    with pytest.raises(ValueError, match="not stable"):
        h.plan(bad, key=0, max_nodes=10)
    assert not bad.checked


# --- the force limit ---------------------------------------------------------------------------

def _control_forces(task, r):
    from hapticrrt_jax._derivatives import control_forces_along

    return control_forces_along(task.W3, r.z, r.u, task.params)


def test_force_limit_makes_nodes_past_it_dead_ends(coupled_task, coupled_tree):
    """Nodes where |dW/du_k| > force_limit_k are dead ends (FORCE_LIMIT), never extended, and at most
    their edge's haptic distance past the limit (dF = -G du along an extension); inf is no limit."""
    same = h.plan(coupled_task, key=jax.random.key(2), max_nodes=400, stop_at_goal=False, force_limit=np.inf)
    np.testing.assert_array_equal(same.z, coupled_tree.z)
    np.testing.assert_array_equal(same.parent, coupled_tree.parent)
    F_free = np.abs(_control_forces(coupled_task, coupled_tree))
    limit = np.quantile(F_free, 0.4, axis=0)          # a limit that the free tree crosses often
    r = h.plan(coupled_task, key=jax.random.key(2), max_nodes=400, stop_at_goal=False, force_limit=limit)
    _check_tree_invariants(coupled_task, r)
    assert r.config["settings"]["force_limit"] == pytest.approx(list(limit))
    F = np.abs(_control_forces(coupled_task, r))
    limited = r.status == h.Status.FORCE_LIMIT
    assert 10 <= limited.sum() < r.n - 10
    assert np.all(r.dead_end[limited])
    assert np.all(np.any(F[limited] > limit, axis=1))
    eps = r.config["settings"]["epsilon"]
    assert np.all(F[limited] <= limit + r.phi[limited, None] + 1e-6 * eps)
    assert np.all(r.phi[limited] <= eps * (1 + 1e-6))
    # every node extended from is within the limit; nodes past it have no children
    parents = np.unique(r.parent[1:])
    assert np.all(F[parents] <= limit * (1 + 1e-9))
    assert not np.any(limited[parents])
    # the free tree went beyond the limit where this one stops
    assert np.max(F_free) > np.max(F)


def test_force_limit_validation(fold_task):
    with pytest.raises(ValueError, match="force_limit must be positive"):
        h.plan(fold_task, key=0, max_nodes=10, force_limit=-1.0)
    with pytest.raises(ValueError, match="force_limit must be positive"):
        h.plan(fold_task, key=0, max_nodes=10, force_limit=[1.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        h.plan(fold_task, key=0, max_nodes=10, force_limit=[1.0, 2.0, 3.0])


# --- dynamic domains (domain_radius) ------------------------------------------------------------

def _children_after_first_failure(r):
    """Per node with a dead-end child: how many children it got after that first one."""
    first, later = {}, {}
    for i in range(1, r.n):
        p = int(r.parent[i])
        if p in first:
            later[p] += 1
        elif r.dead_end[i]:
            first[p], later[p] = i, 0
    return later


def test_dynamic_domain_stops_drawing_a_node_whose_extension_failed(coupled_task, coupled_tree):
    """A node whose extension ended in a dead end gets the domain radius: a sample farther from it is
    rejected (its lane idles). With a radius no sample can meet, such a node gets no more children;
    without one, the same force limit makes nodes with many dead-end children."""
    limit = np.quantile(np.abs(_control_forces(coupled_task, coupled_tree)), 0.4, axis=0)
    free = h.plan(coupled_task, key=jax.random.key(2), max_nodes=400, stop_at_goal=False, force_limit=limit)
    r = h.plan(coupled_task, key=jax.random.key(2), max_nodes=400, stop_at_goal=False, force_limit=limit,
               batch=1, lanes="map", domain_radius=1e-9, max_iterations=20000)  # most samples rejected
    _check_tree_invariants(coupled_task, r)
    assert r.n == 400 and r.config["settings"]["domain_radius"] == 1e-9
    later_free = _children_after_first_failure(free)
    later = _children_after_first_failure(r)
    assert sum(later_free.values()) >= 50  # the free tree keeps drawing the nodes that failed
    assert len(later) >= 20 and sum(later.values()) == 0
    # rejected samples idle their lane: fewer extensions than lanes, one node per extension that moved
    assert r.extensions < r.iterations
    assert r.n - 1 <= r.extensions
    assert (r.dead_end.sum() / r.n) < 0.5 * (free.dead_end.sum() / free.n)


def test_dynamic_domain_radius_that_rejects_nothing_grows_the_same_tree(coupled_task, coupled_tree):
    """A finite radius larger than any distance rejects no sample: the tree of the plain planner."""
    r = h.plan(coupled_task, key=jax.random.key(2), max_nodes=400, stop_at_goal=False, domain_radius=1e9)
    for f in ("z", "u", "parent", "status", "phi"):
        np.testing.assert_array_equal(getattr(r, f), getattr(coupled_tree, f))
    assert r.extensions == coupled_tree.extensions


def test_active_lanes_run_each_lane_as_alone_and_leave_idle_lanes_zero(fold_task, fold_map_tree):
    one, z, u, d = _mixed_lanes(fold_task, fold_map_tree, 2)
    active = jnp.asarray(np.arange(len(d)) % 3 != 1)
    out = jax.jit(_planner._lanes_active(one, "map"))(active, z, u, d)
    single = jax.jit(one)
    for i in range(len(d)):
        alone = single(z[i], u[i], d[i])
        for f in alone._fields:
            got = np.asarray(getattr(out, f))[i]
            want = np.asarray(getattr(alone, f)) if active[i] else np.zeros_like(got)
            np.testing.assert_array_equal(got, want)


def test_domain_radius_validation(fold_task):
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="domain_radius"):
            h.plan(fold_task, key=0, max_nodes=10, domain_radius=bad)


def test_nearest_goal_scans_the_filled_blocks_lexicographically():
    """The greedy lanes' node: least state distance to the goal box, ties (here: many nodes inside
    it, in different blocks, one in the overlapping last block) broken by the control's distance,
    then by the lowest index; non-expandable rows never; nothing scanned, 0, when inactive."""
    import types

    C, n = 700, 690
    rng = np.random.default_rng(1)
    z = rng.normal(size=(C, 2))
    z[:, 0] -= 3.0                                    # every node below the goal box ...
    u = rng.normal(size=(C, 3))
    pp = types.SimpleNamespace(goal_z_low=jnp.array([0.5, -jnp.inf]), goal_z_high=jnp.array([1.0, jnp.inf]),
                               goal_u_low=jnp.array([-0.1, -0.1, -jnp.inf]),
                               goal_u_high=jnp.array([0.1, 0.1, jnp.inf]))
    z[[10, 300, 650, 680], 0] = 0.75                  # ... but four, inside it: tied at distance 0
    u[[10, 300, 650, 680]] = [[0.5, 0.0, 0.0], [0.3, 0.0, 0.0], [0.2, 0.0, 0.0], [0.2, 0.0, 9.0]]
    ok = np.arange(C) < n
    ok[650] = False                                   # the best of the ties, but a dead end
    zj, uj, okj = jnp.asarray(z), jnp.asarray(u), jnp.asarray(ok)
    got = int(_nearest.nearest_goal(pp, zj, uj, okj, jnp.asarray(n, jnp.int32), jnp.asarray(True)))

    def box(x, lo, hi):
        from hapticrrt_jax._task import box_sq_distance
        return np.asarray(box_sq_distance(jnp.asarray(x), lo, hi))

    d_z = np.where(ok, box(z, pp.goal_z_low, pp.goal_z_high), np.inf)
    tie = ok & (d_z <= d_z.min() * (1 + 1e-9) + 1e-300)
    want = int(np.argmin(np.where(tie, box(u, pp.goal_u_low, pp.goal_u_high), np.inf)))
    # 680 ties with 650 in u (the third coordinate is unbounded), and 650 is a dead end
    assert got == want and got == 680
    rows = lambda s, m: jax.lax.dynamic_slice_in_dim(okj, s, m)  # noqa: E731
    assert int(_nearest.nearest_goal(pp, zj, uj, rows, jnp.asarray(n, jnp.int32), jnp.asarray(True))) == 680
    assert int(_nearest.nearest_goal(pp, zj, uj, okj, jnp.asarray(n, jnp.int32), jnp.asarray(False))) == 0
    ok[650] = True                                    # equal in both distances: the lower index
    assert int(_nearest.nearest_goal(pp, zj, uj, jnp.asarray(ok), jnp.asarray(n, jnp.int32), True)) == 650
    ok[[650, 680]] = False
    assert int(_nearest.nearest_goal(pp, zj, uj, jnp.asarray(ok), jnp.asarray(n, jnp.int32), True)) == 300


def test_the_node_budget_defaults_to_the_tasks_max_nodes_option(fold_task):
    """``plan(max_nodes=None)``: the task's ``settings.max_nodes``, else 1000; an explicit budget wins."""
    assert DEFAULT_MAX_NODES == 1000
    full = dict(stop_at_goal=False)
    assert h.plan(fold_task, key=0, **full).n == 1000
    t = fold_task.replace(settings=h.Settings(max_nodes=300))
    assert h.plan(t, key=0, **full).n == 300
    assert h.plan(t, key=0, max_nodes=200, **full).n == 200
    assert "max_nodes" not in settings_for(t, 300).to_dict()  # a budget, saved beside the settings
    with pytest.raises(ValueError, match="max_nodes"):
        h.Settings(max_nodes=0)
    with pytest.raises(ValueError, match="max_nodes"):
        h.plan(fold_task, key=0, max_nodes=0)


def test_a_start_no_extension_leaves_is_a_warning():
    """A start on the cusp point itself (Wzz ~ 1e-150: it passes the start check, which is relative to the
    start): every extension fails, and plan says so instead of returning the bare root in silence."""
    def W(z, u):
        return jnp.sum(z**4 / 4 + 1e-150 * z**2 / 2) - z[0] * u[0] + 0.05 * jnp.sum(u**2)

    t = h.Task(W, z0=jnp.zeros(1), u0=jnp.zeros(1), u_low=-jnp.ones(1), u_high=jnp.ones(1), name="cusp-point")
    with pytest.warns(RuntimeWarning, match="none of .* extensions from the start moved"):
        r = h.plan(t, key=0, max_nodes=50, stop_at_goal=False)
    assert r.n == 1


def test_iteration_draws_are_uniform_and_normal_and_fixed_by_the_key():
    """One iteration's randomness (:func:`_planner.draws`): the shapes and dtypes the planner
    reads, uniforms in [0, 1), normals with mean 0 and variance 1 (the tail of the same draw
    through erf_inv), the same numbers for the same key and others for another."""
    B, K, nz = 4000, 2, 3
    d = _planner.draws(jax.random.key(0), B, K, nz)
    shapes = {"u": (B, K), "z": (B, nz), "bias": (B,), "greedy": (B,), "steer": (B,), "jitter": (B, K), "d": (B, K)}
    for name, shape in shapes.items():
        x = np.asarray(getattr(d, name))
        assert x.shape == shape and x.dtype == np.float64 and np.all(np.isfinite(x)), name
    for name in ("u", "z", "bias", "greedy", "steer"):
        x = np.asarray(getattr(d, name))
        assert x.min() >= 0.0 and x.max() < 1.0
        assert abs(x.mean() - 0.5) < 0.02 and abs(x.var() - 1 / 12) < 0.005, name
    for name in ("jitter", "d"):
        x = np.asarray(getattr(d, name)).ravel()
        assert abs(x.mean()) < 0.05 and abs(x.std() - 1.0) < 0.05, name
        assert abs(np.mean(np.abs(x) < 1.0) - 0.6827) < 0.02  # the normal's mass within one sigma
    # the parts are independent draws, not copies of each other
    assert abs(np.corrcoef(np.asarray(d.u)[:, 0], np.asarray(d.bias))[0, 1]) < 0.05
    again = _planner.draws(jax.random.key(0), B, K, nz)
    other = _planner.draws(jax.random.key(1), B, K, nz)
    for name in shapes:
        np.testing.assert_array_equal(getattr(again, name), getattr(d, name))
        assert not np.array_equal(getattr(other, name), getattr(d, name))
