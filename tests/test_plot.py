"""Pictures render headless and show what they claim."""

import matplotlib

matplotlib.use("Agg")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import LineCollection, PathCollection  # noqa: E402

from matplotlib.patches import Ellipse  # noqa: E402

import hapticrrt_jax as h  # noqa: E402
from hapticrrt_jax import plot as P  # noqa: E402
from hapticrrt_jax.plot import plot_tree  # noqa: E402


def test_tree_picture(pendulum_tree):
    r = pendulum_tree
    fig = plot_tree(r)
    ax = fig.axes[0]
    edges = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(edges) == 1 and len(edges[0].get_segments()) == r.n - 1
    points = [c for c in ax.collections if isinstance(c, PathCollection)]
    n_alive = int((~r.dead_end).sum())
    assert points[0].get_offsets().shape == (n_alive, 2)
    np.testing.assert_allclose(points[0].get_array(), r.z[~r.dead_end, 0])
    assert ax.get_xlabel() == "robot x u_x (m)" and ax.get_ylabel() == "robot y u_y (m)"
    assert "pendulum angle" in fig.axes[1].get_ylabel()  # colour bar
    x0, x1 = ax.get_xlim()
    assert x0 <= r.u[:, 0].min() and x1 >= r.u[:, 0].max()


def test_tree_picture_with_a_refined_path_beside_the_planned(pendulum_task, pendulum_tree):
    rf = h.refine(pendulum_task, pendulum_tree, rounds=2)
    ax = plot_tree(pendulum_tree, paths=[rf]).axes[0]
    (line,) = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    np.testing.assert_array_equal(np.asarray(line.get_xydata()), rf.control_path[:, :2])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "path to goal" in labels and f"refined path (haptic distance {rf.haptic_distance:.3g})" in labels


def test_dead_ends_marked(fold_tree):
    fig = plot_tree(fold_tree)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lbl.startswith("dead ends (") for lbl in labels)
    crosses = [c for c in ax.collections if isinstance(c, PathCollection)][1]
    assert crosses.get_offsets().shape[0] == int(fold_tree.dead_end.sum())
    assert ax.get_xlabel() == "u[0]"


# --- manifold, ellipses, meshes, paths ------------------------------------------------------


def test_manifold_picture_with_backdrop(cusp_task, cusp_trees):
    r = cusp_trees[0]
    b = h.branches(r)
    fig = P.plot_manifold(r, cusp_task, branches=b)
    ax = fig.axes[0]
    assert ax.name == "3d"
    assert ax.get_xlabel() == "u0 (m)" and ax.get_ylabel() == "u1 (N)" and ax.get_zlabel() == "z (m)"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:3] == ["stable equilibria (grid)", "branch 0", "branch 1"]
    assert any(t.startswith("dead ends (") for t in labels)
    # backdrop points are stable equilibria: on both sheets inside the wedge
    bd = P.manifold_backdrop(cusp_task, ((-1, 1.5), (-1, 1)), (-2, 2), grid=20)
    u0, u1, z = bd.T
    np.testing.assert_allclose(z**3 - u0 * z - u1, 0.0, atol=2e-3)
    assert np.all(3 * z**2 - u0 > 0)
    at = (np.abs(u0 - 1.5) < 1e-9) & (np.abs(u1) < 0.06)
    assert (z[at] > 1).any() and (z[at] < -1).any()  # two sheets at u = (1.5, +-0.05)
    with pytest.raises(ValueError, match="N = 1 and K = 2"):
        P.manifold_backdrop(h.Task(lambda z, u: 0.5 * ((z - u[:2]) ** 2).sum() + u[2] ** 2, z0=np.zeros(2),
                                   u0=np.zeros(3), u_low=-np.ones(3), u_high=np.ones(3)), ((0, 1),) * 2, (0, 1))


def test_metric_ellipses_to_scale(pendulum_task, pendulum_tree):
    r = pendulum_tree
    fig = P.plot_metric_ellipses(pendulum_task, r, grid=5)
    ax = fig.axes[0]
    ells = [p for p in ax.patches if isinstance(p, Ellipse)]
    pts = ax.collections[0].get_offsets()
    assert 5 <= len(ells) == pts.shape[0] <= 25
    c = fig.metric_scale
    # each unclipped ellipse's semi-axes are c / sqrt(eig(G^2)) at its node
    checked = 0
    for e in ells:
        if e.get_linestyle() != "-":
            continue
        i = int(np.argmin(np.linalg.norm(r.u - np.asarray(e.center), axis=1)))
        G = np.asarray(h.haptic_matrix(pendulum_task, r.z[i], r.u[i]))
        lam = np.linalg.eigvalsh(G @ G)
        np.testing.assert_allclose(sorted([e.width / 2, e.height / 2]), sorted(c / np.sqrt(lam)), rtol=1e-9)
        # a boundary point v satisfies |G v| = c
        th = np.radians(e.angle)
        v = e.width / 2 * np.array([np.cos(th), np.sin(th)])
        assert np.linalg.norm(G @ v) == pytest.approx(c, rel=1e-9)
        checked += 1
    assert checked >= 3
    assert ax.get_xlabel() == "robot x u_x (m)"


def test_branch_mesh_one_surface_per_branch(cusp_trees):
    r = cusp_trees[0]
    b = h.branches(r)
    fig = P.plot_branch_mesh(r, b)
    assert len(fig.axes) == 2 and all(a.name == "3d" for a in fig.axes)
    assert set(fig.surfaces) == {"z", "W"}
    for q in ("z", "W"):
        assert set(fig.surfaces[q]) == {0, 1} and all(n > 50 for n in fig.surfaces[q].values())
    assert fig.axes[1].get_zlabel() == "W(z*, u) (J)"
    for ax in fig.axes:
        assert len(ax.collections) == 2  # one Poly3DCollection per branch
    # the z panel's surfaces span the nodes' z range
    zs = np.concatenate([np.asarray(c._faces)[..., 2].ravel() for c in fig.axes[0].collections])
    assert zs.min() == pytest.approx(r.z[:, 0].min()) and zs.max() == pytest.approx(r.z[:, 0].max())


def test_force_profile_and_object_path(pendulum_task):
    r = h.plan(pendulum_task, key=jax.random.key(0), max_nodes=400)
    assert r.goal_reached
    fig = P.plot_forces(r)
    ax = fig.axes[0]
    lines = [ln for ln in ax.get_lines() if ln.get_label().startswith("-dW/d")]
    assert len(lines) == 2
    np.testing.assert_allclose(lines[0].get_ydata(), r.forces[:, 0])
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(r.control_path, axis=0), axis=1))])
    np.testing.assert_allclose(lines[1].get_xdata(), s)
    # an object path with orientation ticks: a body moving right while turning
    t = np.linspace(0, 1, 30)
    path = h.RolloutResult(u=np.zeros((30, 1)), z=np.stack([t, 0.2 * t, np.pi / 2 * t], 1),
                           forces=np.zeros((30, 1)), W=np.zeros(30), phi=np.zeros(29),
                           status=np.zeros(29, np.int64), haptic_distance=0.0, lost=False, lost_segment=-1,
                           z_end=np.zeros(3), u_end=np.zeros(1), left_box=False)
    fig = P.plot_object_path(path, xy=(0, 1), theta=2, ticks=7)
    ax = fig.axes[0]
    (ticks,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    segs = np.asarray(ticks.get_segments())
    assert segs.shape == (7, 2, 2)
    d = segs[:, 1] - segs[:, 0]
    ang = np.arctan2(d[:, 1], d[:, 0])
    k = np.unique(np.linspace(0, 29, 7).round().astype(int))
    np.testing.assert_allclose(ang, np.pi / 2 * t[k], atol=1e-12)
    assert ax.get_xlabel() == "z[0]"
    with pytest.raises(ValueError, match="empty"):
        P.plot_forces(h.plan(pendulum_task, key=jax.random.key(0), max_nodes=2))


def test_benchmark_plot_labels_its_log_time_axis_in_plain_seconds():
    """The run-time axis spans decades: labels at the decades in plain seconds, none at the minor ticks."""
    from hapticrrt_jax.plot import plot_benchmark

    recs = [dict(task="t", method=m, goal_reached=True, run_s=x, haptic_distance=y)
            for m, x, y in [("a", 3.97, 15.2), ("a", 21.7, 41.5), ("b", 14.0, 11.2), ("b", 68.7, 10.8)]]
    fig = plot_benchmark(recs)
    ax = fig.axes[0]
    fig.canvas.draw()
    assert ax.get_xscale() == "log"
    assert [t.get_text() for t in ax.get_xticklabels(minor=True) if t.get_text()] == []
    assert "10" in [t.get_text() for t in ax.get_xticklabels()]
    matplotlib.pyplot.close(fig)


def test_importing_plot_leaves_the_backend_alone():
    """Importing hapticrrt_jax.plot imports no pyplot and switches no backend; the first figure
    replaces a GUI backend that has no display by Agg (a subprocess with MPLBACKEND=TkAgg, no DISPLAY)."""
    import os
    import subprocess
    import sys

    code = ("import sys, matplotlib, hapticrrt_jax, hapticrrt_jax.plot as P; "
            "print(matplotlib.get_backend().lower(), 'matplotlib.pyplot' in sys.modules); "
            "P._subplots(); print(matplotlib.get_backend().lower())")
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["MPLBACKEND"] = "TkAgg"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["tkagg", "False", "agg"]
