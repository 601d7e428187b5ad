"""The outcome of a planning run: the tree, the best path, timings; saving and loading."""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import jax
import numpy as np

from ._derivatives import control_forces_along
from ._status import Status


#: What :meth:`PlanResult.save` writes: these arrays, and the scalars below as one JSON "meta" entry.
_SAVED_ARRAYS = ("z", "u", "W", "logdet", "parent", "dead_end", "phi", "cost", "length", "status", "goal", "path",
                 "control_path", "object_path", "forces")
_SAVED_META = ("goal_reached", "haptic_distance", "compile_s", "run_s", "iterations", "extensions")


@dataclasses.dataclass
class PlanResult:
    """What :func:`plan` returns. Arrays are numpy, trimmed to the ``n`` nodes grown.

    Tree (node ``i``; the root is 0):
      ``z (n, N)``, ``u (n, K)``, ``W (n,)``, ``logdet (n,)`` (log det Wzz),
      ``parent (n,)`` int (-1 for the root), ``dead_end (n,)`` bool,
      ``phi (n,)`` edge haptic distance (0 for the root), ``cost (n,)`` haptic
      distance from the root, ``length (n,)`` control length of the edge,
      ``status (n,)`` :class:`Status` code of the creating extension (-1 root),
      ``goal (n,)`` bool.
    Path (empty when no goal was reached):
      ``path (p,)`` node indices root -> best goal node (least haptic distance),
      ``control_path (p, K)``, ``object_path (p, N)``, ``forces (p, K)`` = ``-Wu``,
      ``haptic_distance`` = sum of the path's edge ``phi``.
    Run: ``goal_reached``, ``compile_s``, ``run_s`` (seconds, compilation
    excluded), ``iterations``, ``extensions`` (attempted), ``config`` (dict of
    every setting, the task description and the key).
    """

    z: np.ndarray
    u: np.ndarray
    W: np.ndarray
    logdet: np.ndarray
    parent: np.ndarray
    dead_end: np.ndarray
    phi: np.ndarray
    cost: np.ndarray
    length: np.ndarray
    status: np.ndarray
    goal: np.ndarray
    goal_reached: bool
    path: np.ndarray
    control_path: np.ndarray
    object_path: np.ndarray
    forces: np.ndarray
    haptic_distance: float
    compile_s: float
    run_s: float
    iterations: int
    extensions: int
    config: dict

    def to_trajectory(self):
        """The best path as a :class:`~hapticrrt_jax.Trajectory` (the tree's own states: ``executed`` False)."""
        from ._trajectory import Trajectory

        return Trajectory(self.control_path, self.object_path, self.forces, self.haptic_distance,
                          self.goal_reached, False, "hapticrrt")

    # -- construction --------------------------------------------------------
    @classmethod
    def from_state(cls, task, settings, state, *, compile_s, run_s, stop_at_goal, max_nodes):
        t = state.tree
        n = int(t.n)
        arr = {f: np.asarray(getattr(t, f))[:n] for f in
               ("z", "u", "W", "logdet", "parent", "dead_end", "phi", "cost", "length", "status", "goal")}
        path = best_path(arr["parent"], arr["goal"], arr["cost"])
        if path.size:
            zp, up = arr["z"][path], arr["u"][path]
            forces = control_forces_along(task.W3, zp, up, task.params)
            hd = float(arr["phi"][path[1:]].sum())
        else:
            zp = np.zeros((0, task.N))
            up = np.zeros((0, task.K))
            forces = np.zeros((0, task.K))
            hd = float("nan")
        try:
            key_data = np.asarray(jax.random.key_data(state.key)).tolist()
        except Exception:  # noqa: BLE001
            key_data = None
        config = {
            "settings": settings.to_dict(),
            "task": task.describe(),
            "max_nodes": int(max_nodes),
            "stop_at_goal": bool(stop_at_goal),
            "final_key_data": key_data,
        }
        return cls(**arr, goal_reached=bool(path.size), path=path, control_path=up, object_path=zp,
                   forces=forces, haptic_distance=hd, compile_s=float(compile_s), run_s=float(run_s),
                   iterations=int(state.iterations), extensions=int(state.extensions), config=config)

    # -- summaries -----------------------------------------------------------
    @property
    def n(self) -> int:
        return int(self.z.shape[0])

    @property
    def dead_ends(self) -> int:
        return int(self.dead_end.sum())

    def status_counts(self) -> dict:
        return {s.name: int((self.status == s).sum()) for s in Status}

    def summary(self) -> dict:
        """The JSON summary printed by ``hapticrrt plan --json``."""
        return {
            "task": self.config.get("task", {}).get("name"),
            "goal_reached": bool(self.goal_reached),
            "nodes": self.n,
            "dead_ends": self.dead_ends,
            "haptic_distance": None if not self.goal_reached else float(self.haptic_distance),
            "path_nodes": int(self.path.size),
            "compile_s": float(self.compile_s),
            "run_s": float(self.run_s),
            "iterations": int(self.iterations),
            "extensions": int(self.extensions),
            "status_counts": self.status_counts(),
        }

    # -- persistence -----------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write an ``.npz`` atomically (temporary file in the same folder, then rename)."""
        path = os.fspath(path)
        folder = os.path.dirname(os.path.abspath(path))
        os.makedirs(folder, exist_ok=True)
        payload = {f: getattr(self, f) for f in _SAVED_ARRAYS}
        meta = {f: getattr(self, f) for f in _SAVED_META}
        payload["config"] = np.asarray(json.dumps(self.config))
        payload["meta"] = np.asarray(json.dumps(meta))
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".npz.tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **payload)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PlanResult":
        """Read a file written by :meth:`save`.

        Raises ``FileNotFoundError`` for a missing file and ``ValueError``,
        naming the file, for one that is truncated, damaged or not a tree
        saved by this package.
        """
        path = os.fspath(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                data = {k: f[k] for k in f.files}
        except FileNotFoundError:
            raise
        except Exception as exc:  # zipfile.BadZipFile, EOFError, ValueError, OSError: not a readable .npz
            raise ValueError(f"{path}: not a readable .npz file (truncated or damaged?): "
                             f"{type(exc).__name__}: {exc}") from None
        missing = sorted(({"config", "meta"} | set(_SAVED_ARRAYS)) - set(data))
        if missing:
            raise ValueError(f"{path}: not a tree saved by hapticrrt_jax (no {', '.join(missing)})")
        try:
            config = json.loads(str(data.pop("config")))
            meta = json.loads(str(data.pop("meta")))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: a damaged tree file (its config does not parse: {exc})") from None
        meta["haptic_distance"] = float("nan") if meta["haptic_distance"] is None else meta["haptic_distance"]
        return cls(**data, **meta, config=config)


def load(path) -> PlanResult:
    """Read a tree saved by :meth:`PlanResult.save`."""
    return PlanResult.load(path)


def path_to(parent: np.ndarray, node: int) -> np.ndarray:
    """Node indices from the root to ``node``."""
    out = []
    i = int(node)
    while i >= 0:
        out.append(i)
        i = int(parent[i])
        if len(out) > parent.shape[0]:
            raise ValueError("parent array has a cycle")
    return np.asarray(out[::-1], dtype=np.int64)


def best_path(parent, goal, cost) -> np.ndarray:
    """Path to the goal node with the least haptic distance from the root (empty if none)."""
    g = np.flatnonzero(goal)
    if g.size == 0:
        return np.zeros((0,), dtype=np.int64)
    return path_to(parent, int(g[np.argmin(cost[g])]))

