"""Branches of the equilibrium manifold: which sheet each node of a tree lies on.

A quasi-static task can have several stable equilibria at one control (paper
Sec. III-B): the object state reached depends on the control history (the
clip pushed before it was opened stays *stuck*; opened first, it lets the
object in). The manifold then has several *branches* (sheets) over the same
control region, and they meet only where the multiplicity ends (a fold or a
cusp), so no path of stable equilibria joins them at a fixed control.

:func:`branches` labels the nodes of a tree with the sheet they lie on, from
the tree's data alone (no potential needed); :func:`continue_branch` follows
one sheet along a control path with the task's potential and reports where it
ends.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._status import status_name
from ._rollout import rollout
from ._task import Task


@dataclasses.dataclass
class Branch:
    """One branch: the nodes labelled ``label`` and their extent.

    ``nodes (m,)`` node indices (ascending); ``u_min``, ``u_max (K,)`` the
    control region they cover (bounding box, units of ``u``); ``z_min``,
    ``z_max (N,)`` the range of each object coordinate; ``W_min``, ``W_max``
    the range of the potential (NaN when the input had no ``W``); ``goal``
    whether the branch holds a goal node; ``dead_ends`` how many of its nodes
    are dead ends.
    """

    label: int
    nodes: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    z_min: np.ndarray
    z_max: np.ndarray
    W_min: float
    W_max: float
    goal: bool
    dead_ends: int

    @property
    def size(self) -> int:
        return int(self.nodes.size)

    def summary(self) -> dict:
        """A JSON-serialisable dict (what ``hapticrrt branches --json`` prints per branch)."""
        f = lambda x: None if not math.isfinite(x) else float(x)  # noqa: E731
        return {"label": self.label, "nodes": self.size, "u_min": self.u_min.tolist(),
                "u_max": self.u_max.tolist(), "z_min": self.z_min.tolist(), "z_max": self.z_max.tolist(),
                "W_min": f(self.W_min), "W_max": f(self.W_max), "goal": bool(self.goal),
                "dead_ends": int(self.dead_ends)}


@dataclasses.dataclass
class Branches:
    """What :func:`branches` returns.

    ``labels (n,)`` int: the branch of every node, ``0 .. len(branches) - 1``,
    or ``-1`` for a node left in a group smaller than ``min_size`` that could
    not be joined to a branch (too few nodes to tell; see :func:`branches`).
    ``core (n,)`` bool: the nodes with a jump partner, i.e. where another
    branch was seen at nearly the same control; their label is the sheet they
    lie on. The other nodes carry the label of the core nearest along the
    manifold: where one sheet joins two coexisting ones (round a cusp), where
    it is split between them is not physical and moves with the tree's
    sampling. ``branches``: the :class:`Branch` list, ordered by their first node
    (the branch holding the root is 0). ``jumps (B, B)`` int: number of
    neighbour pairs that are *jumps* between branch ``a`` and ``b``: nodes at
    nearly the same control in clearly different states; a positive entry
    says the two branches coexist over part of the control box, and
    :meth:`coexisting` gives those controls. ``max_slope``: the slope bound
    used (normalised units). ``settings``: the parameters.
    """

    labels: np.ndarray
    core: np.ndarray
    branches: list
    jumps: np.ndarray
    pairs: np.ndarray
    pair_jump: np.ndarray
    u: np.ndarray
    max_slope: float
    settings: dict

    def __len__(self) -> int:
        return len(self.branches)

    def __iter__(self):
        return iter(self.branches)

    def __getitem__(self, i) -> Branch:
        return self.branches[i]

    def jump_pairs(self, a: int, b: int) -> np.ndarray:
        """Node indices ``(p, 2)`` of the jumps between branches ``a`` and ``b``.

        Column 0 holds the node on branch ``a``, column 1 its neighbour on
        branch ``b``: two states at nearly the same control, one per branch
        (compare e.g. ``W[p[:, 0]]`` with ``W[p[:, 1]]``).
        """
        la, lb = self.labels[self.pairs[:, 0]], self.labels[self.pairs[:, 1]]
        p = self.pairs[self.pair_jump & (((la == a) & (lb == b)) | ((la == b) & (lb == a)))]
        flip = self.labels[p[:, 0]] != a
        return np.where(flip[:, None], p[:, ::-1], p)

    def coexisting(self, a: int, b: int) -> np.ndarray:
        """Controls ``(p, K)`` (midpoints of jump pairs) where branches ``a`` and ``b`` both have nodes."""
        p = self.jump_pairs(a, b)
        return 0.5 * (self.u[p[:, 0]] + self.u[p[:, 1]])

    def summary(self) -> list[dict]:
        return [b.summary() for b in self.branches]


def _get(tree, name, default=None):
    if isinstance(tree, dict):
        return tree.get(name, default)
    return getattr(tree, name, default)


def _scale(x: np.ndarray) -> np.ndarray:
    """Per-coordinate spread of the nodes (max - min), guarded against a constant coordinate."""
    span = x.max(axis=0) - x.min(axis=0)
    floor = 1e-12 * np.maximum(1.0, np.abs(x).max(axis=0))
    return np.where(span > floor, span, 1.0)


def _knn_pairs(us: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique pairs (i < j) of each node with its ``k`` nearest other nodes in normalised control."""
    from scipy.spatial import cKDTree

    n = us.shape[0]
    k = min(k, n - 1)
    _, nn = cKDTree(us).query(us, k=k + 1)  # the first hit is mostly the node itself
    rows = np.repeat(np.arange(n), k + 1)
    p = np.stack([rows, np.asarray(nn).reshape(-1)], 1)
    p = p[p[:, 0] != p[:, 1]]
    p = np.unique(np.sort(p, axis=1), axis=0)
    return p[:, 0], p[:, 1]


class _Components:
    """Union-find whose components keep the set of components they must never join."""

    def __init__(self, n):
        self.root = np.arange(n)
        self.forbid = [set() for _ in range(n)]

    def find(self, i):
        r = i
        while self.root[r] != r:
            r = self.root[r]
        while self.root[i] != r:  # path compression
            self.root[i], i = r, self.root[i]
        return r

    def forbid_pair(self, i, j):
        a, b = self.find(i), self.find(j)
        if a != b:
            self.forbid[a].add(b)
            self.forbid[b].add(a)

    def try_union(self, i, j) -> bool:
        a, b = self.find(i), self.find(j)
        if a == b:
            return True
        if b in self.forbid[a]:
            return False
        if len(self.forbid[a]) < len(self.forbid[b]):
            a, b = b, a
        self.root[b] = a
        for c in self.forbid[b]:  # b's enemies become a's
            self.forbid[c].discard(b)
            self.forbid[c].add(a)
        self.forbid[a] |= self.forbid[b]
        self.forbid[b] = set()
        return True


def _sheet_groups(n, us, zs, e_i, e_j, p_i, p_j, is_jump, is_link, min_size):
    """Each node's group (an index) and the core mask: steps 3-6 of :func:`branches`."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components, dijkstra

    comp = _Components(n)
    for a, b in zip(p_i[is_jump], p_j[is_jump]):
        comp.forbid_pair(int(a), int(b))
    l_i = np.concatenate([e_i, p_i[is_link]])
    l_j = np.concatenate([e_j, p_j[is_link]])
    l_w = np.hypot(np.linalg.norm(us[l_j] - us[l_i], axis=1), np.linalg.norm(zs[l_j] - zs[l_i], axis=1))
    # step 3: the sheets where they coexist. A node with a jump partner is a core node; core nodes
    # linked to each other form the cores, merged in increasing |dz| (never across a jump).
    core = np.zeros(n, bool)
    core[p_i[is_jump]] = True
    core[p_j[is_jump]] = True
    both = core[l_i] & core[l_j]
    l_dz = np.linalg.norm(zs[l_j] - zs[l_i], axis=1)
    for k in np.flatnonzero(both)[np.argsort(l_dz[both], kind="stable")]:
        comp.try_union(int(l_i[k]), int(l_j[k]))
    # step 4: every other node joins the core nearest along the links (geodesic in normalised (u, z))
    graph = coo_matrix((np.maximum(l_w, 1e-300), (l_i, l_j)), shape=(n, n)).tocsr()
    roots = np.full(n, -1, np.int64)
    seeds = np.flatnonzero(core)
    if seeds.size:
        dist, _, src = dijkstra(graph, directed=False, indices=seeds, min_only=True, return_predecessors=True)
        reached = np.isfinite(dist)
        roots[reached] = [comp.find(int(q)) for q in src[reached]]
    # nodes no core reaches (no jump at all, or a part of the tree linked to none): their own groups
    rest = roots < 0
    if rest.any():
        sub = graph[rest][:, rest]
        _, cc = connected_components(sub, directed=False)
        idx = np.flatnonzero(rest)
        _, first, inv = np.unique(cc, return_index=True, return_inverse=True)
        roots[idx] = idx[first][inv]
    # step 5: merge groups that hold no jump between them, those with most common enemies first
    # (two pieces of one sheet, both coexisting with the same other sheet), then those that only
    # border each other along links (pieces of one sheet, or sheets that never coexist)
    ids, roots = np.unique(roots, return_inverse=True)
    G = ids.size
    J = np.zeros((G, G), np.int64)
    ja, jb = roots[p_i[is_jump]], roots[p_j[is_jump]]
    np.add.at(J, (ja, jb), 1)
    np.add.at(J, (jb, ja), 1)
    L = np.zeros((G, G), np.int64)
    la, lb = roots[l_i], roots[l_j]
    np.add.at(L, (la, lb), 1)
    np.add.at(L, (lb, la), 1)
    alive = np.ones(G, bool)

    def merge(a, b):
        """Group ``b`` into group ``a``: their jump and link counts add up."""
        for M in (J, L):
            M[a] += M[b]
            M[:, a] += M[:, b]
            M[b] = M[:, b] = 0
            M[a, a] = 0
        alive[b] = False
        roots[roots == b] = a

    np.fill_diagonal(L, 0)
    while True:
        E = (J > 0).astype(np.int64)
        common = E @ E.T
        ok = (J == 0) & alive[:, None] & alive[None, :] & ~np.eye(G, dtype=bool) & ((common > 0) | (L > 0))
        if not ok.any():
            break
        # lexicographic (common enemies, shared links), then the lowest indices: deterministic
        score = np.where(ok, common * (L.max() + 1) + L, -1)
        merge(*np.unravel_index(int(np.argmax(score)), score.shape))
    # step 6: a group smaller than min_size joins the group it shares most links with, if no jump
    # forbids it (smallest groups first; ties to the lower index)
    size = np.bincount(roots, minlength=G)
    for r in sorted(np.flatnonzero(alive & (size < min_size)), key=lambda r: (size[r], r)):
        for c in np.lexsort((np.arange(G), -L[r])):
            if L[r, c] == 0:
                break
            if alive[c] and size[c] >= min_size and J[r, c] == 0:
                size[c] += size[r]
                merge(c, r)
                break
    return roots, core


def branches(tree, *, neighbours: int = 10, jump: float = 0.1, slope_quantile: float = 0.99,
             slope_factor: float = 3.0, max_slope: float | None = None,
             min_size: int | None = None, z_dims=None) -> Branches:
    """Label every node of a tree with the branch of the equilibrium manifold it lies on.

    ``tree``: a :class:`~hapticrrt_jax.PlanResult` (or anything with the
    arrays ``z (n, N)``, ``u (n, K)`` and ``parent (n,)``; ``W``, ``goal``,
    ``dead_end`` are used when present; a dict works too). Any ``N >= 1`` and
    ``K >= 1``. ``z_dims``: the coordinates of ``z`` that tell branches apart
    (default: the task's ``branch_z`` saved with a :class:`PlanResult`, else
    all). Leave out internal states such as contact proxies: a closest-point
    parameter can sweep round a corner along a continuous path, which would
    make every branch look steep.

    Method (everything in normalised units: each coordinate of ``u`` and of
    ``z`` divided by its spread over the nodes, so the defaults are scale-free):

    1. *Continuity bound.* Every tree edge is one continuous extension through
       stable equilibria, so the edges show how steep a branch can be:
       ``max_slope = slope_factor * quantile(|dz| / |du| over the edges,
       slope_quantile)`` (or the ``max_slope`` given). Edges into dead ends
       are left out: they end where the sheet is steepest (at a fold).
    2. *Neighbour pairs.* Each node is paired with its ``neighbours`` nearest
       nodes in control. A pair is a **jump** when the state differs by more
       than ``jump`` (norm of the normalised ``dz``) and by more than
       ``max_slope * |du|`` and ``slope_factor`` times the steepest live tree
       edge at either node or its neighbours (so that one sheet turning over
       steeply near a cusp point is not taken for two): the two nodes are
       distinct equilibria at (nearly) the same control. A pair is a
       **link** when ``|dz| <= max_slope * |du|`` and ``|dz| <= jump`` (where
       the nodes are sparse, two sheets can be within the slope bound of each
       other); tree edges are links.
    3. *Cores.* The nodes with a jump partner (:attr:`Branches.core`), joined
       along the links between them in increasing ``|dz|``, never across a jump.
    4. *The rest.* Every other node takes the core nearest to it along the
       links (shortest path, length ``|(du, dz)|``).
    5. *Merging.* Groups with no jump between them merge, first those that
       share most other groups they jump to (two patches of one sheet that
       both coexist with a second sheet), then those that border each other
       along links (patches of one sheet, or sheets that never coexist).
    6. Groups smaller than ``min_size`` (default ``max(3, n // 200)``) are
       joined to the linked group they share most links with, if no jump
       forbids it; otherwise their nodes get label ``-1``.

    On potentials whose sheets are known in closed form (``tests/test_branches.py``:
    the cusp, a buckled beam with a sprung mass, an easy-axis bar on a
    torsion spring; seeds 0-9, 1500 nodes) this gives two branches on every
    seed and each node inside the bistable region the label of its sheet.
    Two branches thus differ where they coexist (``Branches.jumps > 0``). How
    a single-sheet region between them is split is not physical: it is where
    their cores are equally far along the manifold, and moves with the
    tree's sampling (on those potentials, 85-99 % of the nodes where two
    seeds' trees overlap carry corresponding labels; inside the bistable
    region all). A node's label is its sheet's for sure where it is a core
    node (``Branches.core``). Deterministic: no randomness.
    """
    z = np.asarray(_get(tree, "z"), np.float64)
    u = np.asarray(_get(tree, "u"), np.float64)
    if z.ndim != 2 or u.ndim != 2 or z.shape[0] != u.shape[0]:
        raise ValueError(f"z and u must be (n, N) and (n, K) arrays of the same n, got {z.shape}, {u.shape}")
    n = z.shape[0]
    if n < 2:
        raise ValueError(f"need at least 2 nodes, got {n}")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(u))):
        raise ValueError("z and u must be finite")
    if neighbours < 1 or not jump > 0 or not 0 < slope_quantile <= 1 or not slope_factor > 0:
        raise ValueError("neighbours >= 1, jump > 0, 0 < slope_quantile <= 1 and slope_factor > 0 required")
    parent = _get(tree, "parent")
    parent = None if parent is None else np.asarray(parent, np.int64)
    W = _get(tree, "W")
    W = np.full(n, np.nan) if W is None else np.asarray(W, np.float64)
    goal = _get(tree, "goal")
    goal = np.zeros(n, bool) if goal is None else np.asarray(goal, bool)
    dead = _get(tree, "dead_end")
    dead = np.zeros(n, bool) if dead is None else np.asarray(dead, bool)
    min_size = max(3, n // 200) if min_size is None else int(min_size)

    if z_dims is None:
        cfg = _get(tree, "config") or {}
        z_dims = (cfg.get("task") or {}).get("branch_z") if isinstance(cfg, dict) else None
    if z_dims is not None:
        z_dims = [int(d) for d in z_dims]
        if not z_dims or min(z_dims) < 0 or max(z_dims) >= z.shape[1]:
            raise ValueError(f"z_dims must index the {z.shape[1]} coordinates of z, got {z_dims}")
    zd = z if z_dims is None else z[:, z_dims]
    us, zs = u / _scale(u), zd / _scale(zd)
    child = np.flatnonzero(parent >= 0) if parent is not None else np.zeros(0, np.int64)
    e_i, e_j = (parent[child], child) if child.size else (np.zeros(0, np.int64),) * 2
    du_e = np.linalg.norm(us[e_j] - us[e_i], axis=1)
    dz_e = np.linalg.norm(zs[e_j] - zs[e_i], axis=1)
    # an edge into a dead end reaches the steepest part of its sheet (det Wzz = lambda at a fold):
    # the slopes are the live edges'
    live_e = ~dead[e_j]
    if max_slope is None:
        if child.size == 0:
            raise ValueError("without tree edges (parent), give max_slope")
        ok = (du_e > 0) & (live_e | ~live_e.any())
        slopes = dz_e[ok] / du_e[ok]
        max_slope = slope_factor * float(np.quantile(slopes, slope_quantile)) if slopes.size else math.inf
    max_slope = float(max_slope)

    p_i, p_j = _knn_pairs(us, neighbours)
    du = np.linalg.norm(us[p_j] - us[p_i], axis=1)
    dz = np.linalg.norm(zs[p_j] - zs[p_i], axis=1)
    # A sheet can be steeper locally than max_slope (near a cusp point, where it turns over): a jump
    # must also be steeper than slope_factor times the steepest tree edge at either end or at any of
    # their neighbours, so that one steep sheet is not taken for two.
    local = np.zeros(n)
    if child.size:
        e_slope = np.where((du_e > 0) & live_e, dz_e / np.where(du_e > 0, du_e, 1.0), 0.0)
        np.maximum.at(local, e_i, e_slope)
        np.maximum.at(local, e_j, e_slope)
        near = local.copy()
        np.maximum.at(near, p_i, local[p_j])
        np.maximum.at(near, p_j, local[p_i])
        local = near
    steep = np.maximum(max_slope, slope_factor * np.maximum(local[p_i], local[p_j]))
    is_jump = (dz > jump) & (dz > steep * du)
    is_link = (dz <= max_slope * du) & (dz <= jump)

    roots, core = _sheet_groups(n, us, zs, e_i, e_j, p_i, p_j, is_jump, is_link, min_size)
    ids, counts = np.unique(roots, return_counts=True)
    size = dict(zip(ids.tolist(), counts.tolist()))

    labels = np.full(n, -1, np.int64)
    big = sorted((r for r in size if size[r] >= min_size), key=lambda r: int(np.flatnonzero(roots == r)[0]))
    for lab, r in enumerate(big):
        labels[roots == r] = lab
    out = []
    for lab in range(len(big)):
        idx = np.flatnonzero(labels == lab)
        Wb = W[idx]
        out.append(Branch(label=lab, nodes=idx, u_min=u[idx].min(0), u_max=u[idx].max(0),
                          z_min=z[idx].min(0), z_max=z[idx].max(0),
                          W_min=float(np.min(Wb)) if np.all(np.isfinite(Wb)) else math.nan,
                          W_max=float(np.max(Wb)) if np.all(np.isfinite(Wb)) else math.nan,
                          goal=bool(goal[idx].any()), dead_ends=int(dead[idx].sum())))
    B = len(out)
    jumps = np.zeros((B, B), np.int64)
    la, lb = labels[p_i[is_jump]], labels[p_j[is_jump]]
    keep = (la >= 0) & (lb >= 0) & (la != lb)
    np.add.at(jumps, (la[keep], lb[keep]), 1)
    jumps = jumps + jumps.T
    settings = dict(neighbours=neighbours, jump=jump, slope_quantile=slope_quantile,
                    slope_factor=slope_factor, min_size=min_size, z_dims=z_dims)
    return Branches(labels=labels, core=core, branches=out, jumps=jumps, pairs=np.stack([p_i, p_j], 1),
                    pair_jump=is_jump, u=u, max_slope=max_slope, settings=settings)


@dataclasses.dataclass
class BranchTrace:
    """What :func:`continue_branch` returns for a control path of ``M`` vertices.

    ``u (M, K)`` the path; ``z (M, N)``, ``W (M,)``, ``forces (M, K)`` (``-Wu``)
    on the followed branch at each vertex (NaN past its end); ``completed``:
    the branch exists along the whole path; otherwise ``end_u``, ``end_z`` are
    the last stable state before it ends (a fold: the haptic obstacle
    ``det Wzz = lambda``, or where the equilibrium stopped being stable),
    ``end_segment`` the index of the segment where that happened,
    ``end_arc`` the control arc length from ``u[0]`` to ``end_u`` (units of
    ``u``), ``end_status`` the name of the stopping :class:`Status`.
    ``haptic_distance`` along the followed part.
    """

    u: np.ndarray
    z: np.ndarray
    W: np.ndarray
    forces: np.ndarray
    completed: bool
    end_u: np.ndarray
    end_z: np.ndarray
    end_segment: int
    end_arc: float
    end_status: str
    haptic_distance: float

    def to_trajectory(self):
        """The traced branch as a :class:`~hapticrrt_jax.Trajectory` (a continuation: ``executed`` True,
        ``goal_reached`` False: it tests no goal)."""
        from ._trajectory import Trajectory

        return Trajectory(self.u, self.z, self.forces, self.haptic_distance, False, True, "branch")


def continue_branch(task: Task, z, u_path, **rollout_kw) -> BranchTrace:
    """Follow the branch through the equilibrium near ``z`` along the control polyline ``u_path (M, K)``.

    ``z (N,)`` is projected onto the manifold at ``u_path[0]`` (so it selects
    the branch: start from a stuck state and you follow the stuck branch).
    The continuation is the core's :func:`~hapticrrt_jax.rollout` (the same
    ODE and fold detection as the planner); settings as there. Two branches
    coexist along a path when both traces complete with different states.
    """
    u_path = np.asarray(u_path, np.float64)
    r = rollout(task, u_path, z, **rollout_kw)
    seg = np.linalg.norm(np.diff(u_path, axis=0), axis=1)
    if r.lost:
        k = r.lost_segment
        arc = float(seg[:k].sum() + np.linalg.norm(r.u_end - u_path[k]))
        end_status = status_name(int(r.status[k]))
    else:
        k, arc, end_status = -1, float(seg.sum()), "COMPLETED"
    return BranchTrace(u=u_path, z=r.z, W=r.W, forces=r.forces, completed=not r.lost, end_u=r.u_end,
                       end_z=r.z_end, end_segment=k, end_arc=arc, end_status=end_status,
                       haptic_distance=r.haptic_distance)
