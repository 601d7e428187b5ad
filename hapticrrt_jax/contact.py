"""Building blocks for contact potentials: superellipses, a tanh stiffness, rigid transforms.

Every function is written in ``jax.numpy`` so that a potential built from them
is differentiated by ``jax.grad`` / ``jax.hessian`` like any other. Units:
lengths in metres, angles in radians, stiffnesses in N/m (energies in J).

Naming: the superellipse exponent is ``shape`` (the paper's ``varepsilon`` in
Eq. 10-11), never ``epsilon`` (the planner's haptic step).

Powers of ``|x|`` are taken as ``(x^2)^(p/2)`` through :func:`safe_pow`, whose
value and first two derivatives are finite at ``x = 0`` for ``p >= 2`` (the
box-like superellipses, ``shape <= 1``, that contact models use).
"""

from __future__ import annotations

import jax.numpy as jnp


def safe_pow(s, q):
    """``s^q`` for ``s >= 0`` with a gradient of 0 (not NaN) at ``s = 0``.

    Uses the double-``where`` idiom so that the unused branch never produces
    NaN in reverse mode. For ``q == 1`` (a Python number) it is ``s`` itself,
    whose derivative at 0 is 1, not 0.
    """
    if isinstance(q, (int, float)) and q == 1:
        return s
    pos = s > 0
    return jnp.where(pos, jnp.where(pos, s, 1.0) ** q, 0.0)


def rotation(theta):
    """2-D rotation matrix ``R(theta)``, shape ``(2, 2)``."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s], [s, c]])


def to_body(p, pose):
    """World point ``p (2,)`` in the frame of a body at ``pose = (x, y, theta)``."""
    pose = jnp.asarray(pose)
    return rotation(pose[2]).T @ (jnp.asarray(p) - pose[:2])


def to_world(q, pose):
    """Body-frame point ``q (2,)`` of a body at ``pose = (x, y, theta)`` in the world."""
    pose = jnp.asarray(pose)
    return rotation(pose[2]) @ jnp.asarray(q) + pose[:2]


def inside_outside(q, a1, a2, shape):
    """Inside-outside function of paper Eq. (11) at body-frame point ``q (2,)``.

    ``F = (|x|/a1)^(2/shape) + (|y|/a2)^(2/shape) - 1``: negative inside,
    zero on the surface, positive outside. Dimensionless; grows like
    ``(r/a)^(2/shape)`` far away, which is why contacts use
    :func:`radial_distance` instead.
    """
    q = jnp.asarray(q)
    e = 1.0 / shape
    return safe_pow((q[0] / a1) ** 2, e) + safe_pow((q[1] / a2) ** 2, e) - 1.0


def radial_distance(q, a1, a2, shape):
    """Signed distance (m) from ``q`` to the surface along the ray from the centre.

    With ``lam = (F + 1)^(shape / 2)``, ``q / lam`` is the surface point on the
    ray through ``q`` (``F`` is homogeneous of degree ``2 / shape``), so
    ``d = |q| (1 - 1 / lam)``: positive outside, negative inside, equal to the
    Euclidean distance for a circle and well scaled for any size and shape.
    Smooth except at the centre itself (deep inside any contact).
    """
    q = jnp.asarray(q)
    lam = safe_pow(inside_outside(q, a1, a2, shape) + 1.0, 0.5 * shape)
    r = safe_pow(jnp.sum(q * q), 0.5)
    return jnp.where(lam > 0, r - r / jnp.where(lam > 0, lam, 1.0), -jnp.sqrt(a1 * a2))


def surface_point(alpha, a1, a2, shape):
    """Surface point (body frame) on the ray at polar angle ``alpha`` from the centre.

    ``rho(alpha) = (|cos a / a1|^(2/shape) + |sin a / a2|^(2/shape))^(-shape/2)``:
    unlike the classic ``(a1 sgn(cos) |cos|^shape, ...)`` parametrisation, whose
    derivative is infinite at the middle of each side when ``shape < 1``, this
    one has finite first and second derivatives for ``shape <= 1``. Use it for
    proxy contact points kept as internal states.
    """
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    e = 1.0 / shape
    rho = safe_pow(safe_pow((c / a1) ** 2, e) + safe_pow((s / a2) ** 2, e), -0.5 * shape)
    return jnp.stack([rho * c, rho * s])


def tanh_stiffness(d, k_min, k_max, d0):
    """Contact stiffness of paper Eq. (12): ``k_min + (1 - tanh(d / d0)) / 2 * k_max``.

    ``d`` is a signed distance (m, positive = separated), ``d0`` the transition
    width (m), ``k_min``, ``k_max`` in N/m (``k_max >> k_min``). Note the
    penalty ``k(g) g^2 / 2`` built from it is not convex for ``g / d0`` between
    about 0.4 and 1.8; check the contact energy's second derivative when using it.
    """
    return k_min + 0.5 * (1.0 - jnp.tanh(d / d0)) * k_max
