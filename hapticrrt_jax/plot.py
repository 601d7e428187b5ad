"""Pictures of planning results (matplotlib; every function returns a Figure).

Import this module only when plotting: it imports matplotlib, and selects the
non-interactive Agg backend when no display is available.
"""

from __future__ import annotations

import os

import matplotlib

if not os.environ.get("DISPLAY") and matplotlib.get_backend().lower() not in ("agg", "pdf", "svg"):
    matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

#: One style for every figure of the package.
STYLE = {
    "edge": "#7f8c8d",
    "dead_end": "#d62728",
    "path": "#1f77b4",
    "start": "#2ca02c",
    "goal": "#ff7f0e",
    "cmap": "viridis",
    # one colour per method in benchmark plots
    "methods": ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd"],
}


def _labels(result, kind: str, n: int) -> list[str]:
    names = (result.config.get("task", {}) or {}).get(f"{kind}_names")
    if names and len(names) == n:
        return list(names)
    return [f"{kind}[{i}]" for i in range(n)]


def plot_tree(result, *, ax=None, u_dims=(0, 1), color_by: int = 0, show_path: bool = True,
              title: str | None = None):
    """The tree over the control space, nodes coloured by ``z[color_by]``.

    Edges are grey segments from parent to child control, dead ends are red
    crosses, the best path (if a goal was reached) a thick blue line. For a
    one-dimensional control, the horizontal axis is ``u[0]`` and the vertical
    ``z[color_by]``.
    """
    z, u, parent = np.asarray(result.z), np.asarray(result.u), np.asarray(result.parent)
    K = u.shape[1]
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 5.2), constrained_layout=True)
    else:
        fig = ax.figure
    ulab = _labels(result, "u", K)
    zlab = _labels(result, "z", z.shape[1])
    if K >= 2:
        a, b = u_dims
        X, Y = u[:, a], u[:, b]
        ax.set_xlabel(ulab[a])
        ax.set_ylabel(ulab[b])
    else:
        X, Y = u[:, 0], z[:, color_by]
        ax.set_xlabel(ulab[0])
        ax.set_ylabel(zlab[color_by])
    child = np.flatnonzero(parent >= 0)
    segs = np.stack([np.stack([X[parent[child]], Y[parent[child]]], 1), np.stack([X[child], Y[child]], 1)], 1)
    ax.add_collection(LineCollection(segs, colors=STYLE["edge"], linewidths=0.5, alpha=0.6, zorder=1))
    alive = ~np.asarray(result.dead_end, bool)
    sc = ax.scatter(X[alive], Y[alive], c=z[alive, color_by], s=6, cmap=STYLE["cmap"], zorder=2,
                    label="nodes")
    fig.colorbar(sc, ax=ax, label=zlab[color_by])
    if (~alive).any():
        ax.scatter(X[~alive], Y[~alive], marker="x", s=18, c=STYLE["dead_end"], zorder=3,
                   label=f"dead ends ({int((~alive).sum())})")
    ax.scatter(X[:1], Y[:1], marker="o", s=60, facecolors="none", edgecolors=STYLE["start"],
               linewidths=2, zorder=4, label="start")
    path = np.asarray(result.path)
    if show_path and path.size:
        ax.plot(X[path], Y[path], color=STYLE["path"], lw=2.5, zorder=5, label="path to goal")
        ax.scatter(X[path[-1:]], Y[path[-1:]], marker="*", s=140, c=STYLE["goal"], zorder=6, label="goal node")
    ax.autoscale_view()
    ax.legend(loc="best", fontsize=8)
    name = (result.config.get("task", {}) or {}).get("name", "")
    ax.set_title(title if title is not None else
                 f"HapticRRT {name}: {result.n} nodes, {result.dead_ends} dead ends")
    return fig
