"""Pictures of planning results (matplotlib; every function returns a Figure).

Import this module only when plotting: it imports matplotlib, and selects the
non-interactive Agg backend when no display is available (a notebook's inline
backend is kept).
"""

from __future__ import annotations

import functools
import os

import matplotlib
import numpy as np
from matplotlib.collections import LineCollection


def _ensure_backend():
    """Before the first figure (not at import): a GUI backend without a display would fail there, so
    it is replaced by Agg; notebook (inline, ``module://...``) and file backends are left alone."""
    backend = matplotlib.get_backend().lower()
    if not os.environ.get("DISPLAY") and backend not in ("agg", "pdf", "svg", "ps", "cairo") \
            and not backend.startswith("module://"):
        matplotlib.use("Agg")


def _subplots(*args, **kw):
    _ensure_backend()
    import matplotlib.pyplot as plt  # imported at the first figure: importing this module changes nothing

    return plt.subplots(*args, **kw)


def _figure(**kw):
    _ensure_backend()
    import matplotlib.pyplot as plt

    return plt.figure(**kw)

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
    # one colour per branch of the manifold (no red or green: those mark dead ends and the start)
    "branches": ["#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#17becf", "#bcbd22", "#e377c2", "#7f7f7f"],
    "backdrop": "#b0b0b0",
    "ellipse": "#1f77b4",
}


def branch_color(label: int) -> str:
    """The colour of branch ``label`` (``-1``, unlabelled nodes: light grey)."""
    if label < 0:
        return STYLE["backdrop"]
    return STYLE["branches"][label % len(STYLE["branches"])]


def _labels(result, kind: str, n: int) -> list[str]:
    names = (result.config.get("task", {}) or {}).get(f"{kind}_names")
    if names and len(names) == n:
        return list(names)
    return [f"{kind}[{i}]" for i in range(n)]


#: How plot_tree labels a path drawn beside the plan's, by the method that made it.
_PATH_LABEL = {"refine": "refined path", "shortcut": "shortcut path"}


def plot_tree(result, *, ax=None, u_dims=(0, 1), color_by: int = 0, show_path: bool = True,
              title: str | None = None, paths=()):
    """The tree over the control space, nodes coloured by ``z[color_by]``.

    Edges are grey segments from parent to child control, dead ends are red
    crosses, the best path (if a goal was reached) a thick blue line. For a
    one-dimensional control, the horizontal axis is ``u[0]`` and the vertical
    ``z[color_by]``. ``paths``: more paths drawn over the tree, dashed, each
    labelled with its method and haptic distance (anything with
    ``to_trajectory()``, e.g. a :class:`~hapticrrt_jax.RefineResult` or a
    :class:`~hapticrrt_jax.ShortcutResult`).
    """
    z, u, parent = np.asarray(result.z), np.asarray(result.u), np.asarray(result.parent)
    K = u.shape[1]
    if ax is None:
        fig, ax = _subplots(figsize=(6.4, 5.2), constrained_layout=True)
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
    from ._trajectory import as_trajectory

    for i, extra in enumerate(paths):
        t = as_trajectory(extra)
        px = t.control_path[:, u_dims[0]] if K >= 2 else t.control_path[:, 0]
        py = t.control_path[:, u_dims[1]] if K >= 2 else t.object_path[:, color_by]
        ax.plot(px, py, ls="--", lw=2.2, color=STYLE["methods"][(i + 1) % len(STYLE["methods"])], zorder=7,
                label=f"{_PATH_LABEL.get(t.method, t.method + ' path')} (haptic distance {t.haptic_distance:.3g})")
    ax.autoscale_view()
    ax.legend(loc="best", fontsize=8)
    name = (result.config.get("task", {}) or {}).get("name", "")
    ax.set_title(title if title is not None else
                 f"HapticRRT {name}: {result.n} nodes, {result.dead_ends} dead ends")
    return fig


# ----------------------------------------------------------------------------
# The manifold and its branches (paper Fig. 5, 8, 10)
# ----------------------------------------------------------------------------


def _new_3d(ax, figsize=(6.4, 5.2)):
    if ax is None:
        fig = _figure(figsize=figsize, constrained_layout=True)
        ax = fig.add_subplot(projection="3d")
    return ax.figure, ax


def manifold_backdrop(task, u_range, z_range, *, grid: int = 40, z_grid: int = 400):
    """Stable equilibria ``(u_a, u_b, z)`` of a task with ``N = 1, K = 2`` on a control grid.

    ``u_range = ((a_lo, a_hi), (b_lo, b_hi))``, ``z_range = (lo, hi)``: for every
    control of a ``grid x grid`` lattice, the roots of ``Wz`` on ``z_grid``
    points of ``z_range`` (sign changes, refined linearly) where ``Wzz > 0``.
    Returns an array ``(m, 3)``; every equilibrium branch present shows up.
    """
    import jax
    import jax.numpy as jnp

    if task.N != 1 or task.K != 2:
        raise ValueError(f"a manifold backdrop needs N = 1 and K = 2, the task has N={task.N}, K={task.K}")
    ua = np.linspace(*u_range[0], grid)
    ub = np.linspace(*u_range[1], grid)
    zz = np.linspace(*z_range, z_grid)
    UA, UB, ZZ = np.meshgrid(ua, ub, zz, indexing="ij")
    # the package's compiled kernels (keyed by the potential): a second call does not retrace
    from ._derivatives import grad_jit, local_jit

    wz = jax.vmap(functools.partial(grad_jit, task.W3, 0), in_axes=(0, 0, None))
    local = jax.vmap(functools.partial(local_jit, task.W3), in_axes=(0, 0, None))
    Zf = jnp.asarray(ZZ.reshape(-1, 1))
    Uf = jnp.asarray(np.stack([UA.ravel(), UB.ravel()], 1))
    g = np.asarray(wz(Zf, Uf, task.params)[:, 0]).reshape(ZZ.shape)
    sign = np.signbit(g)
    cross = sign[..., :-1] != sign[..., 1:]
    i, j, k = np.nonzero(cross & np.isfinite(g[..., :-1]) & np.isfinite(g[..., 1:]))
    g0, g1 = g[i, j, k], g[i, j, k + 1]
    z_root = zz[k] + (zz[k + 1] - zz[k]) * g0 / (g0 - g1)
    pts = np.stack([ua[i], ub[j], z_root], 1)
    if pts.size == 0:
        return pts
    curv = np.asarray(local(jnp.asarray(pts[:, 2:3]), jnp.asarray(pts[:, :2]), task.params)[0].Wzz[:, 0, 0])
    return pts[curv > 0]


def plot_manifold(result, task=None, *, z_dim: int = 0, u_dims=(0, 1), branches=None, ax=None,
                  grid: int = 40, title: str | None = None):
    """The tree over the equilibrium manifold in 3-D (paper Fig. 5): ``z[z_dim]`` over ``u[u_dims]``.

    Stable nodes are green points (coloured by branch when ``branches``, a
    :class:`~hapticrrt_jax.Branches`, is given), edges grey, dead ends red
    crosses, the path to the goal blue. With ``task`` given and ``N = 1, K = 2``
    the task's stable equilibria on a control grid are drawn as a light grey
    backdrop (:func:`manifold_backdrop`); otherwise there is none.
    """
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    z, u, parent = np.asarray(result.z), np.asarray(result.u), np.asarray(result.parent)
    if u.shape[1] < 2:
        raise ValueError("plot_manifold needs K >= 2 (use plot_tree for K = 1)")
    a, b = u_dims
    fig, ax = _new_3d(ax)
    X, Y, Z = u[:, a], u[:, b], z[:, z_dim]
    if task is not None and task.N == 1 and task.K == 2:
        lo, hi = np.asarray(task.u_low), np.asarray(task.u_high)
        zr = (Z.min() - 0.25 * np.ptp(Z) - 1e-9, Z.max() + 0.25 * np.ptp(Z) + 1e-9)
        bd = manifold_backdrop(task, ((lo[a], hi[a]), (lo[b], hi[b])), zr, grid=grid)
        ax.scatter(bd[:, 0], bd[:, 1], bd[:, 2], s=2, c=STYLE["backdrop"], alpha=0.35, depthshade=False,
                   label="stable equilibria (grid)")
    child = np.flatnonzero(parent >= 0)
    P = np.stack([X, Y, Z], 1)
    ax.add_collection3d(Line3DCollection(np.stack([P[parent[child]], P[child]], 1), colors=STYLE["edge"],
                                         linewidths=0.5, alpha=0.6))
    alive = ~np.asarray(result.dead_end, bool)
    if branches is None:
        ax.scatter(X[alive], Y[alive], Z[alive], s=5, c=STYLE["start"], depthshade=False, label="stable nodes")
    else:
        for lab in sorted(set(np.asarray(branches.labels)[alive].tolist())):
            sel = alive & (branches.labels == lab)
            ax.scatter(X[sel], Y[sel], Z[sel], s=5, c=branch_color(lab), depthshade=False,
                       label=f"branch {lab}" if lab >= 0 else "unlabelled")
    if (~alive).any():
        ax.scatter(X[~alive], Y[~alive], Z[~alive], marker="x", s=18, c=STYLE["dead_end"], depthshade=False,
                   label=f"dead ends ({int((~alive).sum())})")
    path = np.asarray(result.path)
    if path.size:
        ax.plot(X[path], Y[path], Z[path], color=STYLE["path"], lw=2.5, label="path to goal")
    ulab, zlab = _labels(result, "u", u.shape[1]), _labels(result, "z", z.shape[1])
    ax.set_xlabel(ulab[a])
    ax.set_ylabel(ulab[b])
    ax.set_zlabel(zlab[z_dim])
    ax.legend(loc="upper left", fontsize=7)
    name = (result.config.get("task", {}) or {}).get("name", "")
    ax.set_title(title if title is not None else f"{name}: tree on the equilibrium manifold")
    return fig


def _grid_nodes(u2: np.ndarray, grid: int) -> np.ndarray:
    """Per cell of a ``grid x grid`` lattice over the points, the point nearest the cell's centre."""
    lo, hi = u2.min(0), u2.max(0)
    span = np.where(hi > lo, hi - lo, 1.0)
    cell = np.minimum(((u2 - lo) / span * grid).astype(int), grid - 1)
    centre = lo + (cell + 0.5) / grid * span
    d = np.linalg.norm((u2 - centre) / span, axis=1)
    key = cell[:, 0] * grid + cell[:, 1]
    chosen = []
    for k in np.unique(key):
        idx = np.flatnonzero(key == k)
        chosen.append(idx[np.argmin(d[idx])])
    return np.asarray(chosen, dtype=np.int64)


def metric_ellipses(task, z, u, *, u_dims=(0, 1), c: float = 1.0):
    """Semi-axes and directions of the ellipses ``v^T M v = c^2``, ``M`` = the haptic metric ``G^2``.

    ``z (m, N)``, ``u (m, K)``: points on the manifold. ``M`` is restricted to
    the plane of ``u_dims``. Returns ``(semi (m, 2), axes (m, 2, 2))``: semi-axis
    lengths (units of ``u``; ``inf`` along a direction of zero haptic cost) and
    the unit axis directions as columns. A control step ``v`` on the ellipse
    costs haptic distance ``|G v| = c`` (units of a force).
    """
    import jax
    import jax.numpy as jnp

    from ._derivatives import local_jit

    G = np.asarray(jax.vmap(lambda zi, ui: local_jit(task.W3, zi, ui, task.params)[3])(
        jnp.asarray(z, jnp.float64), jnp.asarray(u, jnp.float64)))
    M = np.einsum("mij,mjk->mik", G, G)
    d = list(u_dims)
    M = M[:, d][:, :, d]
    lam, vec = np.linalg.eigh(0.5 * (M + np.swapaxes(M, 1, 2)))
    with np.errstate(divide="ignore"):
        semi = np.where(lam > 0, c / np.sqrt(np.maximum(lam, 0)), np.inf)
    return semi, vec


def plot_metric_ellipses(task, result, *, nodes=None, grid: int = 6, u_dims=(0, 1), c: float | None = None,
                         ax=None, title: str | None = None):
    """Haptic-metric ellipses ``v^T G^2 v = c^2`` at a grid of controls on one branch (paper Fig. 6).

    The ellipses sit at tree nodes: ``nodes`` (indices, e.g. one branch's
    ``Branch.nodes``; default every live node), thinned to the node nearest
    the centre of each cell of a ``grid x grid`` lattice over their controls.
    Every ellipse is drawn to the same scale, in control units with equal
    axes: its boundary is the set of control steps whose haptic distance is
    ``c`` (default: the value that makes the median short semi-axis a quarter
    of a cell). The long axis is the cheap direction to move in; an axis
    longer than 1.5 cells is clipped there and drawn dashed.
    """
    from matplotlib.patches import Ellipse

    z, u = np.asarray(result.z), np.asarray(result.u)
    if u.shape[1] < 2:
        raise ValueError("metric ellipses need K >= 2")
    if nodes is None:
        nodes = np.flatnonzero(~np.asarray(result.dead_end, bool))
    nodes = np.asarray(nodes, np.int64)
    if nodes.size == 0:
        raise ValueError("no nodes to draw ellipses at")
    a, b = u_dims
    pick = nodes[_grid_nodes(u[nodes][:, [a, b]], grid)]
    span = np.ptp(u[nodes][:, [a, b]], axis=0)
    cell = float(np.min(np.where(span > 0, span, np.max(span) if np.max(span) > 0 else 1.0))) / grid
    semi1, vec = metric_ellipses(task, z[pick], u[pick], u_dims=u_dims, c=1.0)
    if c is None:
        short = np.nanmin(np.where(np.isfinite(semi1), semi1, np.nan), axis=1)
        c = float(0.25 * cell / np.nanmedian(short)) if np.any(np.isfinite(short)) else 1.0
    semi = semi1 * c
    cap = 1.5 * cell
    if ax is None:
        fig, ax = _subplots(figsize=(6.0, 5.2), constrained_layout=True)
    else:
        fig = ax.figure
    clipped = 0
    for p, s, V in zip(pick, semi, vec):
        w, h = 2 * np.minimum(s, cap)
        is_clipped = bool(np.any(s > cap))
        clipped += is_clipped
        angle = np.degrees(np.arctan2(V[1, 0], V[0, 0]))
        ax.add_patch(Ellipse((u[p, a], u[p, b]), w, h, angle=angle, fill=False, color=STYLE["ellipse"],
                             lw=1.2, ls="--" if is_clipped else "-"))
    ax.scatter(u[pick, a], u[pick, b], s=6, c="k", zorder=3, label=f"{pick.size} nodes")
    ax.set_aspect("equal", adjustable="datalim")
    ulab = _labels(result, "u", u.shape[1])
    ax.set_xlabel(ulab[a])
    ax.set_ylabel(ulab[b])
    ax.autoscale_view()
    ax.legend(loc="best", fontsize=8, title=f"|G v| = {c:.3g} N" + (f"; {clipped} clipped" if clipped else ""),
              title_fontsize=8)
    name = (result.config.get("task", {}) or {}).get("name", "")
    ax.set_title(title if title is not None else f"{name}: haptic-metric ellipses")
    fig.metric_scale = c  # the c used, for callers and tests
    return fig


def _branch_triangulation(x, y, max_edge):
    import matplotlib.tri as mtri

    pts, idx = np.unique(np.stack([x, y], 1), axis=0, return_index=True)
    if pts.shape[0] < 3 or np.linalg.matrix_rank(pts - pts.mean(0)) < 2:
        return None, idx
    tri = mtri.Triangulation(pts[:, 0], pts[:, 1])
    t = tri.triangles
    e = np.stack([np.linalg.norm(pts[t[:, i]] - pts[t[:, (i + 1) % 3]], axis=1) for i in range(3)], 1)
    tri.set_mask(e.max(1) > max_edge)
    if tri.get_masked_triangles().shape[0] == 0:
        return None, idx
    return tri, idx


def _default_max_edge(pts: np.ndarray) -> float:
    """3x the 90th percentile, over the points, of the distance to the third-nearest other point."""
    if pts.shape[0] < 4:
        return np.inf
    from scipy.spatial import cKDTree

    d, _ = cKDTree(pts).query(pts, k=4)
    return 3.0 * float(np.quantile(d[:, 3], 0.9))


def plot_branch_mesh(result, branches, *, z_dim: int = 0, u_dims=(0, 1), quantities=("z", "W"),
                     max_edge: float | None = None, title: str | None = None):
    """One triangulated surface per branch over two controls (paper Fig. 8, 10).

    Panels: ``"z"`` draws ``z[z_dim]`` and ``"W"`` the potential ``W(z*, u)`` at
    the nodes, over ``u[u_dims]``, one surface per branch of ``branches`` (a
    :class:`~hapticrrt_jax.Branches` of the same tree), coloured by branch.
    Each surface is the Delaunay triangulation of its nodes' controls with the
    triangles removed that have an edge longer than ``max_edge`` (default:
    3x the 90th percentile of the distance from a node to its third-nearest
    neighbour in the branch, with each control coordinate scaled by the
    tree's spread), so a surface
    does not bridge regions the branch does not cover. The figure's
    ``surfaces`` attribute maps panel -> ``{label: triangles drawn}``.
    """
    z, u, W = np.asarray(result.z), np.asarray(result.u), np.asarray(result.W)
    if u.shape[1] < 2:
        raise ValueError("branch meshes need K >= 2")
    a, b = u_dims
    scale = np.ptp(u[:, [a, b]], axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    fig = _figure(figsize=(5.6 * len(quantities), 4.8), constrained_layout=True)
    ulab, zlab = _labels(result, "u", u.shape[1]), _labels(result, "z", z.shape[1])
    surfaces = {}
    from matplotlib.patches import Patch

    for k, q in enumerate(quantities):
        if q not in ("z", "W"):
            raise ValueError(f"quantities must be 'z' or 'W', got {q!r}")
        ax = fig.add_subplot(1, len(quantities), k + 1, projection="3d")
        vals = z[:, z_dim] if q == "z" else W
        handles, drawn = [], {}
        for br in branches:
            idx = br.nodes
            x, y = u[idx, a] / scale[0], u[idx, b] / scale[1]
            me = _default_max_edge(np.stack([x, y], 1)) if max_edge is None else max_edge
            tri, uniq = _branch_triangulation(x, y, me)
            if tri is None:
                continue
            tri.x, tri.y = tri.x * scale[0], tri.y * scale[1]
            col = branch_color(br.label)
            ax.plot_trisurf(tri, vals[idx][uniq], color=col, alpha=0.65, linewidth=0.1, edgecolor=col)
            drawn[br.label] = int(tri.get_masked_triangles().shape[0])
            handles.append(Patch(color=col, label=f"branch {br.label} ({br.size} nodes"
                                 + (", goal)" if br.goal else ")")))
        surfaces[q] = drawn
        ax.set_xlabel(ulab[a])
        ax.set_ylabel(ulab[b])
        ax.set_zlabel(zlab[z_dim] if q == "z" else "W(z*, u) (J)")
        ax.legend(handles=handles, loc="upper left", fontsize=7)
    name = (result.config.get("task", {}) or {}).get("name", "")
    fig.suptitle(title if title is not None else f"{name}: branches of the equilibrium manifold")
    fig.surfaces = surfaces
    return fig


# ----------------------------------------------------------------------------
# Along a path (paper Fig. 9, 12)
# ----------------------------------------------------------------------------


def _path_arrays(path_like):
    """(u (p, K), z (p, N), forces (p, K)) of any answer (:func:`~hapticrrt_jax.as_trajectory`)."""
    from ._trajectory import as_trajectory

    t = as_trajectory(path_like)
    return t.control_path, t.object_path, t.forces


def plot_forces(path_like, *, names=None, ax=None, title: str | None = None):
    """The control force ``-Wu`` along a path (paper Fig. 9, 12b), against control arc length.

    ``path_like``: any planner's or baseline's answer, a
    :class:`~hapticrrt_jax.Trajectory`, a :class:`~hapticrrt_jax.RolloutResult`
    or a ``BranchTrace`` (:func:`~hapticrrt_jax.as_trajectory`). One line per
    control coordinate; the horizontal axis is the arc length of the control
    path (units of ``u``; mixed when ``u`` mixes metres and radians).
    """
    u, _, forces = _path_arrays(path_like)
    if u.shape[0] == 0:
        raise ValueError("the path is empty (no goal was reached?)")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(u, axis=0), axis=1))])
    if names is None:
        cfg = getattr(path_like, "config", None)
        names = _labels(path_like, "u", u.shape[1]) if cfg is not None else [f"u[{i}]" for i in range(u.shape[1])]
    if ax is None:
        fig, ax = _subplots(figsize=(6.4, 3.8), constrained_layout=True)
    else:
        fig = ax.figure
    for k in range(u.shape[1]):
        ax.plot(s, forces[:, k], lw=1.8, color=STYLE["methods"][k % len(STYLE["methods"])],
                label=f"-dW/d {names[k]}")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("control arc length along the path (units of u)")
    ax.set_ylabel("control force -Wu (N; N m for angles)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title if title is not None else "force the robot feels along the path")
    return fig


def plot_object_path(path_like, *, xy=(0, 1), theta: int | None = None, ticks: int = 12, tick_length=None,
                     names=None, ax=None, title: str | None = None):
    """The object's path in the plane, ``z[xy[0]]`` vs ``z[xy[1]]`` (paper Fig. 12a).

    With ``theta`` (the index of the body's angle in ``z``, rad), ``ticks``
    short segments along the path show the body's orientation: each points
    along ``(cos z_theta, sin z_theta)``, of length ``tick_length`` (default
    8 % of the path's extent).
    """
    _, z, _ = _path_arrays(path_like)
    if z.shape[0] == 0:
        raise ValueError("the path is empty (no goal was reached?)")
    i, j = xy
    if names is None:
        names = _labels(path_like, "z", z.shape[1]) if getattr(path_like, "config", None) is not None \
            else [f"z[{k}]" for k in range(z.shape[1])]
    if ax is None:
        fig, ax = _subplots(figsize=(5.6, 5.0), constrained_layout=True)
    else:
        fig = ax.figure
    ax.plot(z[:, i], z[:, j], color=STYLE["path"], lw=2, label="object path")
    ax.scatter(z[:1, i], z[:1, j], s=50, facecolors="none", edgecolors=STYLE["start"], lw=2, label="start",
               zorder=4)
    ax.scatter(z[-1:, i], z[-1:, j], marker="*", s=120, c=STYLE["goal"], label="end", zorder=4)
    if theta is not None:
        ext = float(np.max(np.ptp(z[:, [i, j]], axis=0))) or 1.0
        L = 0.08 * ext if tick_length is None else float(tick_length)
        k = np.unique(np.linspace(0, z.shape[0] - 1, min(ticks, z.shape[0])).round().astype(int))
        c, s_ = np.cos(z[k, theta]), np.sin(z[k, theta])
        segs = np.stack([np.stack([z[k, i] - 0.5 * L * c, z[k, j] - 0.5 * L * s_], 1),
                         np.stack([z[k, i] + 0.5 * L * c, z[k, j] + 0.5 * L * s_], 1)], 1)
        ax.add_collection(LineCollection(segs, colors="k", linewidths=1.5, label="orientation"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(names[i])
    ax.set_ylabel(names[j])
    ax.autoscale_view()
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title if title is not None else "object path")
    return fig


# ----------------------------------------------------------------------------
# Baselines and benchmarks
# ----------------------------------------------------------------------------


def plot_learning_curve(result, *, ax=None, title: str | None = None):
    """DMP-BBO's learning curve: the cost of the mean after each update (log scale)."""
    if ax is None:
        fig, ax = _subplots(figsize=(5.0, 3.5), constrained_layout=True)
    else:
        fig = ax.figure
    ax.plot(np.asarray(result.learning_curve), marker=".", color=STYLE["methods"][2])
    ax.set_xlabel("update")
    ax.set_ylabel("cost of the mean (haptic distance + penalties, N)")
    ax.set_yscale("log")
    ax.set_title(title if title is not None else "DMP-BBO learning curve")
    return fig


def _log_seconds_axis(ax):
    """A logarithmic time axis labelled in plain seconds at its decades (no crowded minor labels)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def _task_panels(records, width, height):
    """One panel per task of ``records``: ``(fig, axes, tasks, methods)``, tasks and methods sorted."""
    tasks = sorted({r["task"] for r in records})
    methods = sorted({r["method"] for r in records})
    fig, axes = _subplots(1, max(1, len(tasks)), figsize=(width * max(1, len(tasks)), height), squeeze=False,
                             constrained_layout=True)
    return fig, list(axes[0]), tasks, methods


def plot_benchmark(records):
    """Haptic distance against run time, one panel per task, one colour per method (successful runs)."""
    fig, axes, tasks, methods = _task_panels(records, 4.5, 3.6)
    colors = STYLE["methods"]
    for ax, task in zip(axes, tasks):
        for j, m in enumerate(methods):
            ok = [r for r in records if r["task"] == task and r["method"] == m and r.get("goal_reached")]
            if ok:
                ax.scatter([r["run_s"] for r in ok], [r["haptic_distance"] for r in ok],
                           color=colors[j % len(colors)], label=f"{m} ({len(ok)} solved)", s=18)
        _log_seconds_axis(ax)
        ax.set_xlabel("run time to the answer (s, compile excluded)")
        ax.set_ylabel("haptic distance of the executed path (N)")
        ax.set_title(task)
        ax.legend(fontsize=7)
    return fig


def plot_anytime(curves):
    """Answer quality against compute time (the anytime picture), one panel per task.

    ``curves``: dicts with ``task``, ``method``, ``seed``, ``t`` (s, compile
    excluded) and ``hd`` (haptic distance of the current answer, None where
    there is none yet), as :func:`hapticrrt_jax.bench.anytime` returns. One
    step line per run, one colour per method.
    """
    fig, axes, tasks, methods = _task_panels(curves, 4.8, 3.8)
    colors = STYLE["methods"]
    for ax, task in zip(axes, tasks):
        for j, m in enumerate(methods):
            first = True
            for c in (c for c in curves if c["task"] == task and c["method"] == m):
                t = np.asarray(c["t"], float)
                hd = np.asarray([np.nan if v is None else v for v in c["hd"]], float)
                ax.step(t, hd, where="post", color=colors[j % len(colors)], lw=1.2, alpha=0.8,
                        label=m if first else None)
                first = False
        _log_seconds_axis(ax)
        ax.set_xlabel("run time (s, compile excluded)")
        ax.set_ylabel("haptic distance of the current answer (N)")
        ax.set_title(task)
        ax.legend(fontsize=7)
    return fig
