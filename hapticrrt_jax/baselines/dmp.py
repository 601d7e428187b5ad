"""Dynamic Movement Primitives (Ijspeert et al. 2002), one per control dimension, in JAX.

Transformation system, per dimension ``k`` (time ``t`` in [0, T], ``tau = T``)::

    tau z' = alpha (beta (g - y) - z) + f(s),   tau y' = z,   y(0) = y0,  z(0) = 0

critically damped (``beta = alpha / 4``, default ``alpha = 20``). Phase: the
exponential canonical system of Ijspeert 2002, ``tau s' = -alpha_s s``,
``s(0) = 1``, with ``alpha_s`` such that ``s(T) = s_end`` (default 0.01), so
the forcing term fades out and ``y`` converges to ``g``. Forcing term::

    f(s) = alpha beta * scale_k * s * sum_i psi_i(s) w_ki / sum_i psi_i(s)

with ``n_basis`` Gaussian RBFs ``psi_i(s) = exp(-h_i (s - c_i)^2)`` whose
centres are evenly spaced in *time* (``c_i = exp(-alpha_s t_i / T)``) and
whose widths make neighbours intersect at height ``intersection`` (default
0.5). ``scale_k`` (a length per control dimension, e.g. the control box's
width) makes the weights dimensionless: a constant weight ``w`` displaces the
trajectory by about ``w * scale_k * s``, so one exploration ``sigma`` suits
every task. Integrated on a fixed grid (semi-implicit Euler with ``substeps``
sub-steps per output interval). Pure functions of arrays: jit and vmap them.
:func:`fit` learns weights and goal from a demonstrated trajectory.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class DMPConfig:
    """Static shape and constants of a DMP (hashable: one compile per config)."""

    n_dims: int
    n_basis: int = 10
    alpha: float = 20.0
    s_end: float = 0.01
    intersection: float = 0.5
    n_points: int = 33
    substeps: int = 8

    def __post_init__(self):
        if self.n_dims < 1 or self.n_basis < 1:
            raise ValueError("n_dims and n_basis must be >= 1")
        if not (0.0 < self.s_end < 1.0):
            raise ValueError(f"s_end must be in (0, 1), got {self.s_end}")
        if not (0.0 < self.intersection < 1.0):
            raise ValueError(f"intersection must be in (0, 1), got {self.intersection}")
        if self.n_points < 2 or self.substeps < 1:
            raise ValueError("n_points must be >= 2 and substeps >= 1")

    @property
    def beta(self) -> float:
        return self.alpha / 4.0

    @property
    def alpha_s(self) -> float:
        return -math.log(self.s_end)

    def centres_widths(self):
        """RBF centres ``c (n_basis,)`` in phase, and widths ``h (n_basis,)``."""
        t = jnp.linspace(0.0, 1.0, self.n_basis)
        c = jnp.exp(-self.alpha_s * t)
        if self.n_basis == 1:
            return c, jnp.ones(1)
        gaps = jnp.abs(jnp.diff(c))
        gaps = jnp.concatenate([gaps, gaps[-1:]])
        h = -math.log(self.intersection) / (0.5 * gaps) ** 2
        return c, h


def phase(cfg: DMPConfig, t):
    """``s(t)`` for ``t`` in units of the duration (0..1)."""
    return jnp.exp(-cfg.alpha_s * t)


def forcing(cfg: DMPConfig, weights, scale, s):
    """``f(s) (n_dims,)`` for ``weights (n_dims, n_basis)``, ``scale (n_dims,)``."""
    c, h = cfg.centres_widths()
    psi = jnp.exp(-h * (s - c) ** 2)
    return cfg.alpha * cfg.beta * scale * s * (weights @ psi) / jnp.sum(psi)


def integrate(cfg: DMPConfig, weights, goal, y0, scale):
    """The trajectory ``y (n_points, n_dims)`` on the grid ``t = linspace(0, 1, n_points)``.

    ``weights (n_dims, n_basis)``, ``goal (n_dims,)``, ``y0 (n_dims,)``,
    ``scale (n_dims,)`` (lengths). Duration ``tau = 1`` (time is
    dimensionless: the rollout executes the path quasi-statically, only its
    shape matters).
    """
    weights, goal, y0, scale = (jnp.asarray(a, jnp.float64) for a in (weights, goal, y0, scale))
    n_int = (cfg.n_points - 1) * cfg.substeps
    dt = 1.0 / n_int

    def step(carry, i):
        y, z = carry
        s = phase(cfg, i * dt)
        zdot = cfg.alpha * (cfg.beta * (goal - y) - z) + forcing(cfg, weights, scale, s)
        z = z + dt * zdot
        y = y + dt * z
        return (y, z), y

    _, ys = jax.lax.scan(step, (y0, jnp.zeros_like(y0)), jnp.arange(n_int))
    ys = jnp.concatenate([y0[None], ys], axis=0)
    return ys[:: cfg.substeps]


def critically_damped(cfg: DMPConfig, goal, y0, t):
    """Closed-form zero-weight solution ``g + (y0 - g)(1 + w t) exp(-w t)``, ``w = alpha / 2``."""
    w = cfg.alpha / 2.0
    t = jnp.asarray(t)[:, None]
    return goal + (y0 - goal) * (1.0 + w * t) * jnp.exp(-w * t)


def resample(demo, n_points: int):
    """A demonstration ``(M, n_dims)`` (``M >= 2`` points equally spaced in time) on the DMP's grid.

    The grid is ``linspace(0, 1, n_points)``. Piecewise-linear interpolation in time (NumPy; demonstrations are data).
    """
    demo = np.asarray(demo, dtype=np.float64)
    if demo.ndim != 2 or demo.shape[0] < 2:
        raise ValueError(f"a demonstration must have shape (M, n_dims) with M >= 2, got {demo.shape}")
    if not np.all(np.isfinite(demo)):
        raise ValueError("a demonstration must be finite")
    t_demo = np.linspace(0.0, 1.0, demo.shape[0])
    t = np.linspace(0.0, 1.0, n_points)
    return np.stack([np.interp(t, t_demo, demo[:, k]) for k in range(demo.shape[1])], axis=1)


def fit(cfg: DMPConfig, demo, scale, *, reg: float = 1e-9):
    """Weights ``(n_dims, n_basis)`` and goal ``(n_dims,)`` whose :func:`integrate` best matches ``demo``.

    Imitation learning, as dmpbbo trains a DMP from a demonstration before
    optimising it. The demonstration ``(M, n_dims)`` is resampled onto the
    DMP's grid (:func:`resample`) and starts the DMP (``y0 = demo[0]``). The
    integrator is linear in the weights and the goal, so the fit is exact
    least squares *on the discretised trajectory itself* (not on a target
    forcing term from finite-differenced accelerations): per dimension
    ``y = y0 a + g b + scale_k R w_k``, ``a``, ``b``, ``R (n_points,
    n_basis)`` the responses to the start, the goal and each basis
    function, solved for ``(w_k, g_k)`` with a ridge of ``reg`` times
    ``trace(R^T R) / n_basis`` on the weights (the late basis functions,
    where the phase has faded, barely move the trajectory). The goal is
    fitted, not set to the demonstration's last point: a DMP reaches its
    goal only asymptotically.
    """
    y = resample(demo, cfg.n_points)
    if y.shape[1] != cfg.n_dims:
        raise ValueError(f"the demonstration has {y.shape[1]} dimensions, the DMP {cfg.n_dims}")
    scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (cfg.n_dims,))
    if not np.all(scale > 0):
        raise ValueError("scale must be positive")
    one = dataclasses.replace(cfg, n_dims=1)
    z1, o1 = jnp.zeros(1), jnp.ones(1)
    R = jax.vmap(lambda w: integrate(one, w[None], z1, z1, o1)[:, 0])(jnp.eye(cfg.n_basis))
    R = np.asarray(R).T  # (n_points, n_basis)
    b = np.asarray(integrate(one, jnp.zeros((1, cfg.n_basis)), o1, z1, o1))[:, 0]  # goal response
    a = np.asarray(integrate(one, jnp.zeros((1, cfg.n_basis)), z1, o1, o1))[:, 0]  # start response
    ridge = np.zeros(cfg.n_basis + 1)
    ridge[:-1] = reg * np.trace(R.T @ R) / cfg.n_basis
    weights, goal = np.empty((cfg.n_dims, cfg.n_basis)), np.empty(cfg.n_dims)
    for k in range(cfg.n_dims):
        M = np.concatenate([scale[k] * R, b[:, None]], axis=1)
        sol = np.linalg.solve(M.T @ M + np.diag(ridge), M.T @ (y[:, k] - y[0, k] * a))
        weights[k], goal[k] = sol[:-1], sol[-1]
    return weights, goal
