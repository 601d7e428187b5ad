"""The search tree: fixed-capacity arrays, a JAX pytree.

Node ``i`` is valid for ``i < n``; slots at and after ``n`` are padding (their
contents are unspecified and never read). The root is node 0 with parent -1.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Tree(NamedTuple):
    """Arrays of capacity ``C``; ``N`` = dim z, ``K`` = dim u.

    ``z (C, N)``, ``u (C, K)``: the node's equilibrium state and control.
    ``W (C,)``: potential at the node. ``logdet (C,)``: ``log det Wzz``.
    ``parent (C,)`` int32 (-1 for the root). ``dead_end (C,)`` bool.
    ``phi (C,)``: haptic distance of the edge from the parent (0 for the root).
    ``cost (C,)``: haptic distance from the root along the tree.
    ``length (C,)``: control arc length of the edge. ``status (C,)`` int32
    :class:`~hapticrrt_jax.Status` of the extension that created the node
    (``-1`` for the root). ``goal (C,)`` bool: node is in the goal region.
    ``n ()`` int32: number of valid nodes.
    """

    z: jax.Array
    u: jax.Array
    W: jax.Array
    logdet: jax.Array
    parent: jax.Array
    dead_end: jax.Array
    phi: jax.Array
    cost: jax.Array
    length: jax.Array
    status: jax.Array
    goal: jax.Array
    n: jax.Array

    @staticmethod
    def empty(capacity: int, N: int, K: int) -> "Tree":
        f = jnp.float64
        return Tree(
            z=jnp.zeros((capacity, N), f), u=jnp.zeros((capacity, K), f),
            W=jnp.zeros((capacity,), f), logdet=jnp.zeros((capacity,), f),
            parent=jnp.full((capacity,), -1, jnp.int32),
            dead_end=jnp.zeros((capacity,), bool), phi=jnp.zeros((capacity,), f),
            cost=jnp.zeros((capacity,), f), length=jnp.zeros((capacity,), f),
            status=jnp.full((capacity,), -1, jnp.int32), goal=jnp.zeros((capacity,), bool),
            n=jnp.asarray(0, jnp.int32),
        )

    @property
    def capacity(self) -> int:
        return self.z.shape[0]

    def insert(self, mask, *, z, u, W, logdet, parent, dead_end, phi, cost, length, status,
               goal, limit=None) -> "Tree":
        """Append the rows where ``mask`` is True (in order); rows past ``limit`` are dropped.

        ``limit`` (a traced int, at most the capacity; default the capacity)
        is the most rows the tree may hold: a planner's ``max_nodes`` in arrays
        of a larger, shared capacity.
        """
        limit = self.capacity if limit is None else jnp.minimum(limit, self.capacity)
        put, _ = appender(self.n, mask, limit, self.capacity)
        return Tree(
            z=put(self.z, z), u=put(self.u, u), W=put(self.W, W), logdet=put(self.logdet, logdet),
            parent=put(self.parent, parent), dead_end=put(self.dead_end, dead_end),
            phi=put(self.phi, phi), cost=put(self.cost, cost), length=put(self.length, length),
            status=put(self.status, status), goal=put(self.goal, goal),
            n=jnp.minimum(self.n + jnp.sum(mask.astype(jnp.int32)), limit).astype(jnp.int32),
        )


def appender(n, mask, limit, capacity: int):
    """``(put, rows)``: ``put(arr, val)`` is ``arr (capacity, ...)`` with the lanes of ``val (B, ...)``
    where ``mask (B,)`` is True written, in order, to rows ``n, n + 1, ...`` (those at or past
    ``limit`` dropped), every other row as it was; ``rows (B,)`` each lane's row (``capacity``
    where it is not written).

    Why not ``arr.at[rows].set(val, mode="drop")``: XLA:CPU expands a scatter into a loop over
    its ``B`` updates, one per field per insertion (14 loops in the planner's program, ~60 of
    its ~280 kernels to compile). The rows written are consecutive, so here the lanes are
    gathered into order (``B x B`` integer work) and the ``B`` rows from ``min(n, capacity -
    B)`` are read, updated and written back as one block (``dynamic_update_slice``, in place).
    Where ``B`` exceeds the capacity, the scatter.
    """
    B = mask.shape[0]
    mask = mask.astype(jnp.int32)
    rank = jnp.cumsum(mask) - 1                                  # each taken lane's place in order
    rows = jnp.where((mask > 0) & (n + rank < limit), n + rank, capacity)
    if B > capacity:
        return lambda arr, val: arr.at[rows].set(val.astype(arr.dtype), mode="drop"), rows
    start = jnp.minimum(n, capacity - B)
    k = jnp.arange(B)
    # block row k is tree row start + k; it takes the lane of rank start + k - n, if there is one
    want = start + k - n
    src = jnp.sum(jnp.where((mask[None, :] > 0) & (rank[None, :] == want[:, None]), k[None, :], 0), axis=1)
    take = (want >= 0) & (want < jnp.sum(mask)) & (start + k < limit)

    def put(arr, val):
        old = jax.lax.dynamic_slice_in_dim(arr, start, B, axis=0)
        sel = take.reshape((B,) + (1,) * (arr.ndim - 1))
        return jax.lax.dynamic_update_slice_in_dim(arr, jnp.where(sel, val.astype(arr.dtype)[src], old), start, axis=0)
    return put, rows
