"""OMPL's AtlasRRT on the pushed pendulum's kinematic contact constraint (paper Sec. IV, Table I).

AtlasRRT (Jaillet & Porta 2012, as implemented in OMPL: RRT on an
``AtlasStateSpace``) plans in the ambient space ``q = (s0 * theta, u_x, u_y)``
(the rod angle, scaled by the start's contact radius ``s0`` so that all three
coordinates are lengths in metres, and the finger's commanded centre) on the
one-dimensional-codimension constraint "the commanded finger centre lies on
the rod's contact face, pushed ``offset`` into it"::

    f(q) = n(theta) . u + (w/2 + r) - offset = 0,   n = (-sin theta, cos theta)

(the face on the rod's body ``-y`` side, inflated by the finger radius ``r``;
``n . u`` is the signed distance of ``u`` from the rod's axis). Its Jacobian
is analytic: ``df/dq = (-(e . u) / s0, -sin theta, cos theta)`` with
``e = (cos theta, sin theta)``. States are valid where the contact point lies
on the face, ``e . u`` in ``s_range * L``, the angle is within ``theta_margin``
of the start-goal interval, and ``u`` is inside the task's control box.

The plan is purely kinematic: the one manual setting ``offset`` (how far the
finger's set-point is pushed into the face, i.e. how hard it pushes) is the
same for every mass, as in the paper. Its control path (OMPL's path,
geodesically interpolated on the atlas, after the task's own start control)
is judged like every other planner's by :func:`hapticrrt_jax.execute`.

Needs the optional extra ``atlas`` (``pip install "hapticrrt_jax[atlas]"``,
OMPL >= 2 from PyPI); everything else in the package works without it.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

__all__ = ["AtlasSettings", "AtlasResult", "Geometry", "geometry", "constraint_function",
           "constraint_jacobian", "plan", "require_ompl"]


def require_ompl():
    """Import OMPL's ``base``, ``geometric`` and ``util``, or raise a clear error naming the extra."""
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as exc:  # pragma: no cover - exercised where ompl is absent
        raise ImportError(
            "AtlasRRT needs OMPL's Python bindings: install the optional extra with "
            "`pip install \"hapticrrt_jax[atlas]\"` (ompl >= 2 from PyPI)") from exc
    if not hasattr(ob, "AtlasStateSpace"):  # pragma: no cover
        raise ImportError("this ompl has no AtlasStateSpace; install ompl >= 2 "
                          "(`pip install \"hapticrrt_jax[atlas]\"`)")
    return ob, og, ou


@dataclasses.dataclass(frozen=True)
class AtlasSettings:
    """The baseline's settings (all keyword, documented units).

    ``offset`` (m): set-point depth into the rod's face; the manual pushing
    setting of the paper, the same for every mass. Default 0.002 m: with the
    impedance pendulum's ``Kc = 500 N/m`` a push of ~1 N, 1.3x what the light
    rod needs at its hardest (horizontal, 2/3 of its length), a fifth of what
    the heavy one needs. ``s_range`` (fractions of ``L``): where along the face
    the contact may be. ``theta_margin`` (rad): how far the angle may go beyond
    the start-goal interval. ``time_limit`` (s): OMPL's planning time limit.
    ``rrt_range`` (m, ambient units; None = OMPL's default, a fraction of the
    space's extent). ``goal_bias``: RRT's goal bias (OMPL default 0.05).
    Atlas parameters ``delta``, ``epsilon``, ``rho``, ``alpha``,
    ``exploration``: None keeps OMPL's defaults. ``tolerance`` (m): OMPL's
    constraint projection tolerance ``|f| <=`` (OMPL's default 1e-4 m is 5 %
    of the default offset; 1e-6 m keeps the executed push what was set).
    ``interpolate``: return the
    geodesically interpolated path (what is executed) rather than the
    tree's vertices only.
    """

    offset: float = 0.002
    s_range: tuple[float, float] = (0.1, 0.95)
    theta_margin: float = 0.2
    time_limit: float = 10.0
    rrt_range: float | None = None
    goal_bias: float = 0.05
    delta: float | None = None
    epsilon: float | None = None
    rho: float | None = None
    alpha: float | None = None
    exploration: float | None = None
    tolerance: float = 1e-6
    interpolate: bool = True

    def __post_init__(self):
        lo, hi = self.s_range
        if not (0.0 <= lo < hi <= 1.0):
            raise ValueError(f"s_range must satisfy 0 <= lo < hi <= 1, got {self.s_range}")
        if not (self.time_limit > 0 and math.isfinite(self.time_limit)):
            raise ValueError(f"time_limit must be positive, got {self.time_limit}")
        if not math.isfinite(self.offset):
            raise ValueError("offset must be finite")
        if not (self.tolerance > 0 and math.isfinite(self.tolerance)):
            raise ValueError(f"tolerance must be positive, got {self.tolerance}")


@dataclasses.dataclass(frozen=True)
class Geometry:
    """The pendulum's kinematics as the constraint sees it (metres, radians)."""

    L: float  # rod length
    a2: float  # face offset from the axis: w/2 + r
    s0: float  # start contact radius e . u0 (the angle's scale)
    theta0: float  # start angle
    theta_goal: float  # goal angle (centre of the goal interval)
    theta_tol: float  # goal half-width
    u_low: np.ndarray
    u_high: np.ndarray


def geometry(task) -> Geometry:
    """Read the constraint's geometry from a pendulum task (``pendulum_push``, ``pendulum_impedance``).

    Needs params ``L``, ``w``, ``r``, the rod angle as ``z[0]`` and a goal
    bounding it on both sides.
    """
    p = task.params or {}
    missing = [k for k in ("L", "w", "r") if k not in p]
    if missing or task.goal is None:
        raise ValueError(f"AtlasRRT plans the pushed pendulum only: task {task.name!r} lacks "
                         f"params {missing}" + (" and a goal" if task.goal is None else ""))
    lo, hi = float(task.goal.z_low[0]), float(task.goal.z_high[0])
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError("AtlasRRT needs a goal interval on the rod angle z[0]")
    theta0 = float(task.z0[0])
    u0 = np.asarray(task.u0, dtype=np.float64)
    s0 = float(np.cos(theta0) * u0[0] + np.sin(theta0) * u0[1])
    return Geometry(L=float(p["L"]), a2=0.5 * float(p["w"]) + float(p["r"]), s0=s0, theta0=theta0,
                    theta_goal=0.5 * (lo + hi), theta_tol=0.5 * (hi - lo),
                    u_low=np.asarray(task.u_low, dtype=np.float64),
                    u_high=np.asarray(task.u_high, dtype=np.float64))


def constraint_function(q, geom: Geometry, offset: float) -> float:
    """``f(q) = n(theta) . u + a2 - offset`` (m); zero on the constraint."""
    th = q[0] / geom.s0
    return float(-math.sin(th) * q[1] + math.cos(th) * q[2] + geom.a2 - offset)


def constraint_jacobian(q, geom: Geometry) -> np.ndarray:
    """``df/dq`` (1, 3), analytic."""
    th = q[0] / geom.s0
    c, s = math.cos(th), math.sin(th)
    return np.array([[-(c * q[1] + s * q[2]) / geom.s0, -s, c]])


def _face_point(geom: Geometry, theta: float, s: float, offset: float) -> np.ndarray:
    """The ambient point at angle ``theta``, ``s`` along the face, ``offset`` into it."""
    e = np.array([math.cos(theta), math.sin(theta)])
    n = np.array([-math.sin(theta), math.cos(theta)])
    u = s * e - (geom.a2 - offset) * n
    return np.array([geom.s0 * theta, u[0], u[1]])


@dataclasses.dataclass
class AtlasResult:
    """What :func:`plan` returns.

    ``solved``: OMPL found an exact solution within the time limit;
    ``plan_s``: wall time of OMPL's ``solve`` (s; the setup of spaces and
    charts is ``setup_s``); ``theta_path (M,)`` and ``finger_path (M, 2)``: the
    planned kinematic path; ``control_path (M + 1, 2)``: the task's start
    control, then the planned set-points (what is executed); ``max_violation``:
    ``max |f|`` over the returned path (m); ``charts``: atlas charts created;
    ``seed``, ``settings``.
    """

    solved: bool
    plan_s: float
    setup_s: float
    theta_path: np.ndarray
    finger_path: np.ndarray
    control_path: np.ndarray
    max_violation: float
    charts: int
    seed: int
    settings: AtlasSettings

    def to_trajectory(self):
        """The planned set-points as a :class:`~hapticrrt_jax.Trajectory` of controls only.

        AtlasRRT plans on its kinematic constraint: no object state in the task's
        coordinates (``object_path`` has no columns) and no forces (NaN) until the
        path is executed, ``as_trajectory(result, task)``.
        """
        from .._trajectory import Trajectory

        u = np.asarray(self.control_path, dtype=np.float64).reshape(-1, 2)
        return Trajectory(u, np.zeros((u.shape[0], 0)), np.full(u.shape, np.nan), np.nan, self.solved, False,
                          "atlas-rrt")


def plan(task, *, seed: int = 0, settings: AtlasSettings | None = None, **overrides) -> AtlasResult:
    """Plan the pendulum push with OMPL's AtlasRRT (seeded through OMPL's RNG, console silenced).

    ``settings`` (or keyword overrides of :class:`AtlasSettings`) as documented
    there. Raises ImportError naming the ``atlas`` extra when OMPL is absent.
    """
    ob, og, ou = require_ompl()
    s = dataclasses.replace(settings or AtlasSettings(), **overrides)
    geom = geometry(task)
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(seed) % 0x7FFFFFFF + 1)  # OMPL seeds must be positive
    t0 = time.perf_counter()

    class _Face(ob.Constraint):
        def __init__(self):
            super().__init__(3, 1)

        def function(self, x, out):
            out[0] = constraint_function(x, geom, s.offset)

        def jacobian(self, x, out):
            out[:, :] = constraint_jacobian(x, geom)

    th_lo = min(geom.theta0, geom.theta_goal) - s.theta_margin
    th_hi = max(geom.theta0, geom.theta_goal) + s.theta_margin
    space = ob.RealVectorStateSpace(3)
    bounds = ob.RealVectorBounds(3)
    bounds.setLow(0, geom.s0 * th_lo)
    bounds.setHigh(0, geom.s0 * th_hi)
    for i in (1, 2):
        bounds.setLow(i, float(geom.u_low[i - 1]))
        bounds.setHigh(i, float(geom.u_high[i - 1]))
    space.setBounds(bounds)
    constraint = _Face()
    constraint.setTolerance(float(s.tolerance))
    css = ob.AtlasStateSpace(space, constraint)
    for name in ("delta", "epsilon", "rho", "alpha", "exploration"):
        v = getattr(s, name)
        if v is not None:
            getattr(css, "set" + name.capitalize())(float(v))
    csi = ob.ConstrainedSpaceInformation(css)
    ss = og.SimpleSetup(csi)
    s_lo, s_hi = s.s_range[0] * geom.L, s.s_range[1] * geom.L
    box = [float(geom.u_low[0]), float(geom.u_low[1]), float(geom.u_high[0]), float(geom.u_high[1])]

    def valid(state) -> bool:
        th = state[0] / geom.s0
        ux, uy = state[1], state[2]
        along = math.cos(th) * ux + math.sin(th) * uy
        # a Python bool: the bindings cannot cast numpy's bool (std::bad_cast)
        return bool(s_lo <= along <= s_hi and th_lo <= th <= th_hi
                    and box[0] <= ux <= box[2] and box[1] <= uy <= box[3])

    ss.setStateValidityChecker(valid)
    start, goal = css.allocState(), css.allocState()
    start.copy(_face_point(geom, geom.theta0, geom.s0, s.offset).tolist())
    goal.copy(_face_point(geom, geom.theta_goal, geom.s0, s.offset).tolist())
    css.anchorChart(start)
    css.anchorChart(goal)
    ss.setStartAndGoalStates(start, goal)
    rrt = og.RRT(csi)
    rrt.setGoalBias(float(s.goal_bias))
    if s.rrt_range is not None:
        rrt.setRange(float(s.rrt_range))
    ss.setPlanner(rrt)
    # (SimpleSetup.setup() runs inside solve)
    setup_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    status = ss.solve(float(s.time_limit))
    plan_s = time.perf_counter() - t1
    solved = bool(status) and str(status) == "Exact solution"
    if solved:
        path = ss.getSolutionPath()
        if s.interpolate:
            path.interpolate()
        q = np.array([[path.getState(i)[j] for j in range(3)] for i in range(path.getStateCount())])
    else:
        q = np.zeros((0, 3))
    theta = q[:, 0] / geom.s0
    finger = q[:, 1:3]
    viol = max((abs(constraint_function(x, geom, s.offset)) for x in q), default=math.nan)
    control = np.concatenate([np.asarray(task.u0, dtype=np.float64)[None], finger], axis=0) if solved \
        else np.zeros((0, 2))
    return AtlasResult(solved=solved, plan_s=plan_s, setup_s=setup_s, theta_path=theta,
                       finger_path=finger, control_path=control, max_violation=float(viol),
                       charts=int(css.getChartCount()), seed=int(seed), settings=s)
