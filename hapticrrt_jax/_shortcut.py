"""Shortening a control path in the haptic metric by random shortcuts, every candidate executed.

An RRT's path zig-zags in control space: every edge heads for a random
sample. :func:`shortcut` removes the detours the way sampling planners'
post-processing does (random shortcuts, Geraerts and Overmars 2007): pick
two vertices ``i < j - 1`` of the current path at random, replace the
vertices between them by the straight control segment ``u_i -> u_j``, and
keep the change only if that segment, executed quasi-statically from the
path's state at ``u_i``, never loses its equilibrium branch, costs less
haptic distance than the detour it replaces and ends in the same equilibrium
at ``u_j`` (so the rest of the path is unchanged). The shortened path is
then executed whole from the start by :func:`hapticrrt_jax.execute` under
the task's potential: what is returned passed the goal test and its haptic
distance is the pure haptic distance of that execution. A straight segment
between two controls inside the (box-shaped) control box stays inside it.
Then the few vertices left are moved by a local random search, each move
executed and kept on the same conditions.

Every execution, of one segment or of a whole path, keeps the input's
length (removed vertices replaced by copies of the last one: zero-length
segments, which :func:`rollout` does not integrate), so one compiled rollout
program serves the whole call.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ._rollout import FORCE_LIMIT_RTOL, Execution, execute, rollout
from ._task import Task


@dataclasses.dataclass
class ShortcutResult:
    """What :func:`shortcut` returns (arrays numpy).

    ``control_path (q, K)``, ``object_path (q, N)`` and ``forces (q, K)``
    (``-Wu``) of the shortened path, as executed; ``kept (q,)`` the indices of
    its vertices in the input path refined by ``subdivide`` (a subsequence,
    first and last kept);
    ``haptic_distance`` of the shortened path and ``haptic_distance_before``
    of the input, both executed from the start; ``tries`` candidates
    executed, ``accepted`` of them kept; ``moves`` vertex moves executed,
    ``moved`` of them kept (a moved vertex is no longer the refined path's
    vertex ``kept[k]``: ``control_path`` holds where it went); ``run_s``
    seconds of the whole call less ``compile_s`` (compiling the rollout, 0 when compiled before);
    ``execution`` the :class:`~hapticrrt_jax.Execution` of the shortened path.
    """

    control_path: np.ndarray
    object_path: np.ndarray
    forces: np.ndarray
    kept: np.ndarray
    haptic_distance: float
    haptic_distance_before: float
    tries: int
    accepted: int
    moves: int
    moved: int
    run_s: float
    compile_s: float
    execution: Execution

    def to_trajectory(self):
        """The shortened path as a :class:`~hapticrrt_jax.Trajectory` (executed)."""
        from ._trajectory import Trajectory

        return Trajectory(self.control_path, self.object_path, self.forces, self.haptic_distance,
                          self.execution.goal_reached, True, "shortcut")


def _padded(v, m):
    """The vertices ``v (q, K)``, then copies of the last up to ``m`` rows."""
    return np.concatenate([v, np.repeat(v[-1:], m - v.shape[0], axis=0)], axis=0)


#: A shortcut's end state is the state the path had there when every coordinate differs by at most
#: this fraction of its scale (its magnitude or its range along the input path, the larger): far
#: above the rollout's accuracy (rtol 1e-5), far below the distance between two equilibria.
SAME_STATE_RTOL = 1e-3


def subdivided(u, k: int):
    """The polyline ``u (M, K)`` with each segment cut into ``k`` equal pieces: ``((M - 1) k + 1, K)``."""
    u = np.asarray(u, dtype=np.float64)
    if k == 1 or u.shape[0] < 2:
        return u
    f = (np.arange(k) / k)[None, :, None]
    inner = u[:-1, None, :] + f * (u[1:] - u[:-1])[:, None, :]
    return np.concatenate([inner.reshape(-1, u.shape[1]), u[-1:]], axis=0)


def shortcut(task: Task, control_path, *, tries: int = 64, subdivide: int = 2, moves: int = 64,
             move_scale: float = 0.3, seed: int = 0, z0=None, **rollout_kw) -> ShortcutResult:
    """Shorten ``control_path (M, K)`` in the haptic metric by up to ``tries`` random shortcuts.

    ``subdivide`` first cuts every segment into that many equal pieces (the
    same polyline, more vertices), so that a shortcut can also leave or join
    the path part way along a segment; ``kept`` then indexes that refined
    path (:func:`subdivided`; input vertex ``i`` is refined vertex
    ``i * subdivide``).

    ``control_path`` must reach the task's goal when executed from ``z0``
    (default the task's start; a planner's ``result.control_path`` does);
    otherwise there is nothing to keep and ``ValueError`` is raised. ``seed``
    (an int) draws the vertex pairs, so a call is deterministic. Each try
    draws ``i`` uniformly among the current path's vertices that have one
    beyond the next, then ``j`` uniformly in ``i + 2 .. q - 1`` (``q`` the
    current length), and executes the straight segment ``u_i -> u_j`` from
    the path's state at ``u_i``. It is kept when the branch is not lost, its
    haptic distance is less than the path's from ``i`` to ``j``, and it ends
    in the path's state at ``u_j`` (:data:`SAME_STATE_RTOL`; another
    equilibrium there would change the rest of the path). The loop stops
    early when the path is down to its two ends. The shortened path is then
    executed whole from the start; should it fail the goal test or not be
    shorter (the kept segments' small state errors adding up), the kept
    shortcuts are replayed in order, each executed whole, and only those
    that pass stay.

    Then up to ``moves`` vertex moves (a local search on the few vertices
    left): an interior vertex ``k`` drawn uniformly is displaced by a normal
    step of ``move_scale`` times its shorter adjacent segment (clipped to
    the control box), the two segments ``u_{k-1} -> u_k' -> u_{k+1}``
    executed from the state at ``u_{k-1}``, and the move kept on the same
    three conditions and when the control force at the moved vertex is within
    the task's ``settings.force_limit`` (if it is finite; a shortcut ends in
    the path's own state, so its force there is the path's). Every path
    returned passed :func:`~hapticrrt_jax.execute`'s goal test, which checks
    that limit at every vertex. A moved path is executed whole like a shortened one;
    if it fails, the moves are dropped (the shortcuts alone are checked as
    above). ``rollout_kw`` go to :func:`~hapticrrt_jax.rollout` (``eta``,
    ``lam``, ``rtol``, ...).
    """
    t_start = time.perf_counter()
    u = np.asarray(control_path, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != task.K or u.shape[0] < 2:
        raise ValueError(f"control_path must have shape (M, {task.K}) with M >= 2, got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("control_path must be finite")
    if isinstance(tries, bool) or not isinstance(tries, (int, np.integer)) or tries < 0:
        raise ValueError(f"tries must be an int >= 0, got {tries!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an int, got {seed!r}")
    if isinstance(subdivide, bool) or not isinstance(subdivide, (int, np.integer)) or subdivide < 1:
        raise ValueError(f"subdivide must be an int >= 1, got {subdivide!r}")
    if isinstance(moves, bool) or not isinstance(moves, (int, np.integer)) or moves < 0:
        raise ValueError(f"moves must be an int >= 0, got {moves!r}")
    if not (math.isfinite(move_scale) and move_scale > 0):
        raise ValueError(f"move_scale must be positive and finite, got {move_scale!r}")
    u = subdivided(u, int(subdivide))
    m = u.shape[0]
    first = execute(task, u, z0, **rollout_kw)
    compile_s = first.rollout.compile_s
    if not first.goal_reached:
        why = (f" (branch lost on segment {first.rollout.lost_segment})" if first.lost else
               f" (control force {first.peak_force} beyond the task's force limit {first.force_limit})"
               if not first.within_force_limit else "")
        raise ValueError("control_path does not reach the task's goal when executed: nothing to shorten" + why)
    limit = first.force_limit * (1.0 + FORCE_LIMIT_RTOL)  # the task's, as execute judges it
    zs = np.array(first.rollout.z)                         # (m, N): the state at each kept vertex
    cost = np.concatenate([[0.0], np.cumsum(first.rollout.phi)])   # haptic distance from the start
    scale = np.maximum(np.abs(zs).max(axis=0), np.ptp(zs, axis=0))
    keep = np.arange(m)
    rng = np.random.default_rng(int(seed))

    def same_state(z_new, k):
        return np.all(np.abs(z_new - zs[k]) <= SAME_STATE_RTOL * scale)

    done = 0
    cuts = []                                              # (i, j) in vertex indices of u, in order
    while done < tries and keep.size > 2:
        q = keep.size
        i = int(rng.integers(0, q - 2))
        j = int(rng.integers(i + 2, q))
        a, b = keep[i], keep[j]
        seg = rollout(task, _padded(u[[a, b]], m), zs[a], **rollout_kw)   # the whole paths' program
        compile_s += seg.compile_s
        done += 1
        phi = float(seg.phi[0])
        if not seg.lost and same_state(seg.z_end, b) and phi < cost[b] - cost[a]:
            keep = np.concatenate([keep[:i + 1], keep[j:]])
            cost[b:] -= cost[b] - cost[a] - phi
            cuts.append((a, b))

    um = u.copy()                                          # the vertices, moved
    lo, hi = np.asarray(task.u_low, dtype=np.float64), np.asarray(task.u_high, dtype=np.float64)
    n_moves = n_moved = 0
    while n_moves < moves and keep.size > 2:
        k = int(rng.integers(1, keep.size - 1))
        a, c, b = keep[k - 1], keep[k], keep[k + 1]
        step = min(np.linalg.norm(um[c] - um[a]), np.linalg.norm(um[b] - um[c]))
        cand = np.clip(um[c] + move_scale * step * rng.standard_normal(task.K), lo, hi)
        seg = rollout(task, _padded(np.stack([um[a], cand, um[b]]), m), zs[a], **rollout_kw)
        compile_s += seg.compile_s
        n_moves += 1
        phi = float(seg.phi[0] + seg.phi[1])
        if (not seg.lost and same_state(seg.z_end, b) and phi < cost[b] - cost[a]
                and np.all(np.abs(seg.forces[1]) <= limit)):
            um[c], zs[c] = cand, seg.z[1]
            cost[b:] -= cost[b] - cost[a] - phi
            cost[c] = cost[a] + float(seg.phi[0])
            n_moved += 1
    best = first
    final = keep
    if cuts or n_moved:
        ex = execute(task, _padded(um[keep], m), z0, **rollout_kw)
        compile_s += ex.rollout.compile_s
        if ex.goal_reached and ex.haptic_distance < first.haptic_distance:
            best, u = ex, um
        else:                                              # drop the moves, replay the cuts, each checked whole
            n_moved = 0
            final, kept_cuts = np.arange(m), []
            for a, b in cuts:
                cand = final[(final <= a) | (final >= b)]
                ex = execute(task, _padded(u[cand], m), z0, **rollout_kw)
                compile_s += ex.rollout.compile_s
                if ex.goal_reached and ex.haptic_distance < best.haptic_distance:
                    final, best = cand, ex
                    kept_cuts.append((a, b))
            cuts = kept_cuts
    q = final.size
    r = best.rollout
    return ShortcutResult(control_path=u[final], object_path=r.z[:q], forces=r.forces[:q], kept=final,
                          haptic_distance=float(best.haptic_distance),
                          haptic_distance_before=float(first.haptic_distance), tries=done, accepted=len(cuts),
                          moves=n_moves, moved=n_moved,
                          run_s=time.perf_counter() - t_start - compile_s, compile_s=float(compile_s),
                          execution=best)
