"""Black-box optimisation of a parameter vector by reward-weighted averaging (PI-BB, CEM, CMA-ES ranks).

The updater has optax's shape: a pair of pure functions ``init`` / ``update``
over a NamedTuple state (plus ``sample``). One update:

1. ``sample``: ``K`` perturbations ``theta_k ~ N(mean, diag(var))``;
2. the caller evaluates all ``K`` costs (in one ``vmap``);
3. ``update``: costs -> weights (``weighting``), the reward-weighted average
   ``sum_k w_k theta_k``; its direction from the mean goes through an optax
   ``GradientTransformation`` (as the negative gradient: ``optax.sgd(1.0)``
   reproduces the classic update ``mean <- sum_k w_k theta_k``; ``optax.adam``
   or any other becomes one argument); the covariance decays or adapts.

Weightings: ``"pi-bb"`` ``exp(-h (c - c_min) / (c_max - c_min))`` (Stulp &
Sigaud 2012, default ``h = 10``); ``"cem"`` uniform over the ``elite``
fraction of lowest costs; ``"cma-es"`` the CMA-ES rank weights
``log(mu + 1/2) - log(rank)`` over the best ``mu = K / 2``. Covariance
(diagonal): ``"decay"`` ``var <- max(decay * var, var_min)``; ``"adapt"`` the
weighted second moment of the samples about the old mean (PI-BB's/CEM's
covariance matrix adaptation, diagonal), floored at ``var_min``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

WEIGHTINGS = ("pi-bb", "cem", "cma-es")
COVARIANCES = ("decay", "adapt")


class BBOState(NamedTuple):
    mean: jax.Array  # (D,)
    var: jax.Array  # (D,) diagonal covariance
    opt_state: optax.OptState
    count: jax.Array  # updates done


class BBO(NamedTuple):
    """``init(mean, var) -> state``, ``sample(state, key, K) -> (K, D)``,
    ``update(state, samples, costs) -> state`` (all pure, jittable)."""

    init: callable
    sample: callable
    update: callable


def cost_weights(costs, weighting: str = "pi-bb", *, h: float = 10.0, elite: float = 0.25):
    """Normalised weights (sum 1) from costs ``(K,)``; lower cost, higher weight. Non-finite costs get 0."""
    K = costs.shape[0]
    finite = jnp.isfinite(costs)
    c = jnp.where(finite, costs, jnp.inf)
    if weighting == "pi-bb":
        cmin = jnp.min(c)
        cmax = jnp.max(jnp.where(finite, c, -jnp.inf))
        span = jnp.where(cmax > cmin, cmax - cmin, 1.0)
        w = jnp.where(finite, jnp.exp(-h * (c - cmin) / span), 0.0)
    else:
        rank = jnp.argsort(jnp.argsort(c))  # 0 = best
        if weighting == "cem":
            n_elite = max(1, int(round(elite * K)))
            w = jnp.where((rank < n_elite) & finite, 1.0, 0.0)
        elif weighting == "cma-es":
            mu = max(1, K // 2)
            w = jnp.where((rank < mu) & finite, jnp.log(mu + 0.5) - jnp.log(rank + 1.0), 0.0)
        else:
            raise ValueError(f"unknown weighting {weighting!r}; choose from {WEIGHTINGS}")
    total = jnp.sum(w)
    return jnp.where(total > 0, w / jnp.where(total > 0, total, 1.0), jnp.full(K, 1.0 / K))


def bbo(*, weighting: str = "pi-bb", h: float = 10.0, elite: float = 0.25, covariance: str = "decay",
        decay: float = 0.9, var_min: float = 1e-6, optimizer: optax.GradientTransformation | None = None) -> BBO:
    """The updater (see the module docstring for each option)."""
    if weighting not in WEIGHTINGS:
        raise ValueError(f"unknown weighting {weighting!r}; choose from {WEIGHTINGS}")
    if covariance not in COVARIANCES:
        raise ValueError(f"unknown covariance update {covariance!r}; choose from {COVARIANCES}")
    if not (0.0 < decay <= 1.0):
        raise ValueError(f"decay must be in (0, 1], got {decay}")
    opt = optimizer if optimizer is not None else optax.sgd(1.0)

    def init(mean, var) -> BBOState:
        mean = jnp.asarray(mean, jnp.float64)
        var = jnp.broadcast_to(jnp.asarray(var, jnp.float64), mean.shape)
        return BBOState(mean=mean, var=var, opt_state=opt.init(mean), count=jnp.asarray(0, jnp.int32))

    def sample(state: BBOState, key, K: int):
        eps = jax.random.normal(key, (K,) + state.mean.shape, dtype=jnp.float64)
        return state.mean + jnp.sqrt(state.var) * eps

    def update(state: BBOState, samples, costs) -> BBOState:
        w = cost_weights(costs, weighting, h=h, elite=elite)
        target = jnp.sum(w[:, None] * samples, axis=0)
        grad = -(target - state.mean)  # descent direction of optax = towards the weighted average
        updates, opt_state = opt.update(grad, state.opt_state, state.mean)
        mean = optax.apply_updates(state.mean, updates)
        if covariance == "decay":
            var = jnp.maximum(decay * state.var, var_min)
        else:
            dev = samples - state.mean
            var = jnp.maximum(jnp.sum(w[:, None] * dev ** 2, axis=0), var_min)
        return BBOState(mean=mean, var=var, opt_state=opt_state, count=state.count + 1)

    return BBO(init=init, sample=sample, update=update)
