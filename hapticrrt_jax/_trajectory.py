"""One path type for every planner's and baseline's answer: :class:`Trajectory`.

HapticRRT (:class:`~hapticrrt_jax.PlanResult`), its shortcut, DMP-BBO, OMPL's
AtlasRRT, an execution (:class:`~hapticrrt_jax.Execution`), a rollout and a
branch trace each answer with a path; :func:`as_trajectory` turns any of them
(or a bare ``(M, K)`` control path, executed on a task) into a
:class:`Trajectory`, which the benchmark and the plots take.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A manipulation path: controls, the object's states under them, the forces felt.

    ``control_path (M, K)``: the robot's commanded poses, in order.
    ``object_path (M, N)``: the object's equilibrium state at each (NaN after
    the branch was lost). ``forces (M, K)``: the control force ``-dW/du`` at
    each (units of W per unit of u: N, N m). ``haptic_distance``: the path's
    haptic distance (W per unit of u; NaN for an empty path). ``goal_reached``.
    ``executed``: True where ``object_path``, ``forces``, ``haptic_distance``
    and ``goal_reached`` come from re-executing the controls under the task's
    potential (:func:`~hapticrrt_jax.execute`), False where they are the
    planner's own claim (a HapticRRT tree's nodes, AtlasRRT's kinematic
    path). ``method``: who produced it (``"hapticrrt"``, ``"shortcut"``,
    ``"dmp-bbo"``, ``"atlas-rrt"``, ``"execute"``, ``"rollout"``, ``"branch"``).
    """

    control_path: np.ndarray
    object_path: np.ndarray
    forces: np.ndarray
    haptic_distance: float
    goal_reached: bool
    executed: bool
    method: str

    def __post_init__(self):
        u = np.asarray(self.control_path, dtype=np.float64)
        z = np.asarray(self.object_path, dtype=np.float64)
        f = np.asarray(self.forces, dtype=np.float64)
        if u.ndim != 2 or z.ndim != 2 or f.shape != u.shape or z.shape[0] != u.shape[0]:
            raise ValueError(f"a trajectory needs control_path (M, K), object_path (M, N) and forces (M, K); got "
                             f"{u.shape}, {z.shape} and {f.shape}")
        object.__setattr__(self, "control_path", u)
        object.__setattr__(self, "object_path", z)
        object.__setattr__(self, "forces", f)
        object.__setattr__(self, "haptic_distance", float(self.haptic_distance))
        object.__setattr__(self, "goal_reached", bool(self.goal_reached))
        object.__setattr__(self, "executed", bool(self.executed))

    def __len__(self) -> int:
        return int(self.control_path.shape[0])

    def to_trajectory(self) -> "Trajectory":
        return self


def as_trajectory(path, task=None) -> Trajectory:
    """Any planner's or baseline's answer as a :class:`Trajectory`.

    ``path``: a :class:`Trajectory`; anything with a ``to_trajectory()``
    (:class:`~hapticrrt_jax.PlanResult`, :class:`~hapticrrt_jax.ShortcutResult`,
    DMP-BBO's and AtlasRRT's results, :class:`~hapticrrt_jax.Execution`,
    :class:`~hapticrrt_jax.RolloutResult`, a branch trace); or an ``(M, K)``
    array of controls, executed on ``task`` (required then). With ``task``
    given, an answer whose states are not from an execution (``executed``
    False) is executed too, so that every trajectory compared on a task is
    judged the same way.
    """
    if hasattr(path, "to_trajectory"):
        t = path.to_trajectory()
        if task is not None and not t.executed and len(t):
            return as_trajectory(t.control_path, task)
        return t
    if isinstance(path, (list, tuple, np.ndarray)) or hasattr(path, "__array__"):
        if task is None:
            raise ValueError("a bare control path needs a task to be executed on: as_trajectory(u, task)")
        from ._rollout import execute

        u = np.asarray(path, dtype=np.float64)
        if u.ndim != 2 or u.shape[1] != task.K or u.shape[0] < 1:
            raise ValueError(f"a control path must have shape (M, {task.K}) with M >= 1, got {u.shape}")
        return execute(task, u).to_trajectory()
    raise TypeError(f"cannot make a Trajectory of a {type(path).__name__}: give a result of this package, "
                    "a Trajectory or an (M, K) control path")


__all__ = ["Trajectory", "as_trajectory"]
