"""The nearest-node searches of the planner: over blocks of the tree's filled rows.

Both read per-node quantities block by block (arrays, or functions of a block
of rows ``(start, size)``), so that an iteration computes nothing the size of
the tree's capacity, and loop over the filled blocks only (a traced trip count).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import _task
from ._tree import Tree

#: Rows per block of the searches.
NEAREST_BLOCK = 256


def rows(x):
    """``x`` as a function of a block of rows ``(start, size)``: a callable as it is, an array sliced."""
    if callable(x):
        return x
    return lambda start, size: jax.lax.dynamic_slice_in_dim(x, start, size, axis=0)


def blocks(C: int, n):
    """Block size, number of blocks covering the first ``n`` of ``C`` rows, and each block's first row
    (the last block may overlap its neighbour, so that every block is whole)."""
    blk = min(NEAREST_BLOCK, C)
    return blk, (n + blk - 1) // blk, lambda b: jnp.minimum(b * blk, C - blk)


def first_min(x, axis: int = -1):
    """``(min, first index of it)`` of ``x`` along ``axis``: ``jnp.min`` and ``jnp.argmin`` (int32),
    a NaN counting as the least, as in ``jnp.argmin``.

    Two plain reductions, which XLA:CPU vectorises: it runs ``argmin`` (a reduction over
    value-index pairs) 2-3x slower on the planner's blocks of 256 rows. With it the
    nearest-node search of a pendulum iteration (32 samples) took 119 us, 16 us with this.
    Where ``x`` holds a NaN the minimum returned is ``-inf``.
    """
    key = jnp.where(jnp.isnan(x), -jnp.inf, x)
    m = jnp.min(key, axis=axis, keepdims=True)
    ax = axis % x.ndim
    iota = jax.lax.broadcasted_iota(jnp.int32, x.shape, ax)
    return jnp.squeeze(m, ax), jnp.min(jnp.where(key == m, iota, x.shape[ax]), axis=ax)


def nearest(tree: Tree, u_rand, whiten, weight, expandable, extra=None):
    """Index of the expandable node minimising ``weight * |u - u_rand|_Sigma``, per sample.

    ``whiten``: ``(K, K)`` lower Cholesky factor ``Lw`` of ``Sigma^-1 = Lw Lw^T`` (computed on the
    host by the planner: a factorisation in the program is a LAPACK call, whose first lowering in
    a process loads SciPy's LAPACK bindings, ~0.15 s of every task's compile).

    ``weight``, ``expandable``: per node, ``(C,)`` arrays or functions of a
    block of rows ``(start, size)`` returning that block's values (the
    planner's, so that the search computes nothing the size of the tree's
    capacity per iteration: such passes, whitened controls, weights and
    state coordinates of every row, cost the clip ~0.13 ms per iteration
    at 6144 rows, 8 % of its run). ``extra``: optional ``(X, X_rand (B, D))`` of
    further coordinates, already scaled, whose squared differences add to
    the squared distance; ``X`` a ``(C, D)`` array or a function of a block.

    Minimises the equivalent ``weight^2 * |u - u_rand|^2_Sigma`` (no square
    root), in coordinates whitened by the Cholesky factor of ``Sigma^-1`` (so
    the distance is a sum over the K coordinates of squared differences: one
    fused elementwise loop; a matmul with inner dimension K = 2 or 3 was 8x
    slower on XLA:CPU), non-expandable nodes excluded by an ``inf`` weight.
    One ``fori_loop`` over blocks of ``NEAREST_BLOCK`` nodes up to ``tree.n``
    (a traced trip count: the cost grows with the tree, not its capacity)
    keeps each sample's least cost and its row per block (:func:`first_min`),
    then the block with the least. Ties go to the lowest index (a NaN cost
    counts as the least, as in ``jnp.argmin``).
    """
    C, K = tree.u.shape
    blk, n_blocks, start_of = blocks(C, tree.n)
    max_blocks = -(-C // blk)
    Lw = whiten                                      # Sigma^-1 = Lw Lw^T
    R = u_rand @ Lw                                  # (B, K) whitened samples
    u_of, w_of, ok_of = rows(tree.u), rows(weight), rows(expandable)
    x_of = None
    if extra is not None:
        x_of = rows(extra[0])
        R = jnp.concatenate([R, extra[1]], axis=1)
    D = R.shape[1]

    def block_cost(start, rows):
        U = u_of(start, blk) @ Lw                                            # (blk, K) whitened
        cols = [U[:, k] for k in range(K)]
        if x_of is not None:
            X = x_of(start, blk)
            cols += [X[:, k] for k in range(D - K)]
        w = w_of(start, blk)
        w2 = jnp.where(ok_of(start, blk), w * w, jnp.inf)
        d2 = sum((rows[..., k, None] - cols[k]) ** 2 for k in range(D))
        return w2 * d2

    def body(b, carry):
        start = start_of(b)
        m, i = first_min(block_cost(start, R), axis=-1)                     # (B,) each
        return tuple(jax.lax.dynamic_update_slice_in_dim(x, v[:, None], b, axis=1)
                     for x, v in zip(carry, (m, (start + i).astype(jnp.int32))))

    B = u_rand.shape[0]
    mins, at = jax.lax.fori_loop(0, n_blocks, body, (jnp.full((B, max_blocks), jnp.inf),
                                                        jnp.zeros((B, max_blocks), jnp.int32)))
    best_block = first_min(mins, axis=1)[1]
    return jnp.take_along_axis(at, best_block[:, None], axis=1)[:, 0]


def nearest_goal(pp, z, u, expandable, n=None, active=True):
    """The expandable node whose state is nearest the goal, ties broken by its control.

    Lexicographic: first the state's distance to the goal's ``z`` box, then,
    among the nodes that share the least, the control's distance to the
    goal's ``u`` box (both :func:`~hapticrrt_jax._task.box_sq_distance`). The
    robot commands ``u``; ``z`` is what it must bring about, so a node whose
    object is where the goal wants it but whose control is not (the clip:
    inserted, the finger still pressing) is nearer than one at the goal's
    controls with its object stuck.

    ``z``, ``u``, ``expandable``: arrays over the rows, or (``expandable``)
    a function of a block of rows (:func:`rows`). Two scans over the blocks
    of the first ``n`` rows (default all), as :func:`nearest`, none where
    ``active`` is false (then 0): the planner calls it every iteration
    and only its greedy lanes use it, and a ``lax.cond`` around a pass over
    every row cost the clip ~6 % of its run at 6144 rows. Ties go to the
    lowest index; 0 when no row is expandable.
    """
    C = z.shape[0]
    blk, n_blocks, start_of = blocks(C, C if n is None else n)
    n_blocks = jnp.where(active, n_blocks, 0)
    z_of, u_of, ok_of = rows(z), rows(u), rows(expandable)

    def d_z_of(start, ok):
        return jnp.where(ok, _task.box_sq_distance(z_of(start, blk), pp.goal_z_low, pp.goal_z_high), jnp.inf)

    def least(b, m):
        start = start_of(b)
        return jnp.minimum(m, jnp.min(d_z_of(start, ok_of(start, blk))))

    best = jax.lax.fori_loop(0, n_blocks, least, jnp.asarray(jnp.inf, z.dtype))

    def body(b, carry):
        val, idx = carry
        start = start_of(b)
        ok = ok_of(start, blk)
        d_z = d_z_of(start, ok)
        tie = ok & (d_z <= best * (1.0 + 1e-9) + 1e-300)
        d_u = jnp.where(tie, _task.box_sq_distance(u_of(start, blk), pp.goal_u_low, pp.goal_u_high), jnp.inf)
        i = first_min(d_u)[1]
        better = d_u[i] < val
        return jnp.where(better, d_u[i], val), jnp.where(better, (start + i).astype(jnp.int32), idx)

    _, idx = jax.lax.fori_loop(0, n_blocks, body, (jnp.asarray(jnp.inf, z.dtype), jnp.asarray(0, jnp.int32)))
    return idx


__all__ = ["first_min", "nearest", "nearest_goal", "rows", "blocks", "NEAREST_BLOCK"]
