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
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp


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
