"""Pictures render headless and show what they claim."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection, PathCollection  # noqa: E402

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


def test_dead_ends_marked(fold_tree):
    fig = plot_tree(fold_tree)
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lbl.startswith("dead ends (") for lbl in labels)
    crosses = [c for c in ax.collections if isinstance(c, PathCollection)][1]
    assert crosses.get_offsets().shape[0] == int(fold_tree.dead_end.sum())
    assert ax.get_xlabel() == "u[0]"
