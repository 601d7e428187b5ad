"""How an extension, a rollout segment or a planner's node ended: :class:`Status`."""

from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """How an extension (or a rollout segment) ended. Stored as ``int32``."""

    REACHED_EPSILON = 0
    HAPTIC_OBSTACLE = 1
    LEFT_BOX = 2
    MAX_LENGTH = 3
    NONFINITE = 4
    SOLVER_LIMIT = 5
    FORCE_LIMIT = 6

    @property
    def is_dead_end(self) -> bool:
        return self in (Status.HAPTIC_OBSTACLE, Status.NONFINITE, Status.SOLVER_LIMIT, Status.FORCE_LIMIT)


def status_name(code) -> str:
    """Name of an integer status code."""
    return Status(int(code)).name


__all__ = ["Status", "status_name"]
