"""A peg pushed into a hole by a compliant gripper, written as a new user would: plain ``jax.numpy``.

The compile-time benchmark's user task (``benchmarks/compile_time.py``): no contact bricks of
``hapticrrt_jax.contact``, every contact a smooth penalty term written out in a Python loop, so
the potential's size grows with the number of terms.

=============  =====  ======  ====================================================
symbol         shape  unit    meaning
=============  =====  ======  ====================================================
``z[0:2]``     (3,)   m       the peg's bottom-centre point (x right, y up)
``z[2]``              rad     the peg's tilt (counter-clockwise)
``u``          (3,)   m, rad  the gripper's commanded pose of that point and tilt
=============  =====  ======  ====================================================

The hole is ``2 (w/2 + c)`` wide and ``H`` deep, its mouth at ``y = 0``; the solid to its
left (``x < -(w/2 + c), y < 0``), to its right and its floor (``y < -H``) are the three
surfaces. Contact points lie along the peg's two sides and its bottom; each (point,
surface) pair is one term ``1/2 k (tau softplus(-d / tau))^2`` of the signed distance ``d``
(a smooth maximum of the surface's two half-planes for the blocks). ``variants`` hold 5,
10, 20 and 40 terms; ``task`` has 20.
"""

import jax.numpy as jnp

from hapticrrt_jax import Goal, Settings, Task

W_PEG, L_PEG, CLEAR, DEPTH = 0.02, 0.08, 0.002, 0.05   # m
K_GRIP, K_TILT, K_CONTACT, TAU = 500.0, 2.0, 5.0e4, 5e-4  # N/m, N m/rad, N/m, m


def _softplus(x):
    return jnp.logaddexp(x, 0.0)


def _smooth_max(a, b):
    return TAU * jnp.logaddexp(a / TAU, b / TAU)


def contact_points(n_points):
    """Points on the peg's outline in its own frame: its bottom corners, then up its two sides."""
    pts = [(-W_PEG / 2, 0.0), (W_PEG / 2, 0.0)]
    k = 1
    while len(pts) < n_points:
        s = L_PEG * k / (n_points // 2 + 1)
        pts += [(-W_PEG / 2, s), (W_PEG / 2, s)]
        k += 1
    return pts[:n_points]


def make_task(n_terms=20):
    a = W_PEG / 2 + CLEAR
    points = contact_points(-(-n_terms // 3))
    # one term per (point, surface) pair, the first n_terms of them
    pairs = [(p, s) for p in points for s in ("left", "right", "floor")][:n_terms]

    def potential(z, u):
        x, y, th = z[0], z[1], z[2]
        c, s = jnp.cos(th), jnp.sin(th)
        W = 0.5 * K_GRIP * ((x - u[0]) ** 2 + (y - u[1]) ** 2) + 0.5 * K_TILT * (th - u[2]) ** 2
        for (px, py), surface in pairs:
            wx = x + c * px - s * py
            wy = y + s * px + c * py
            if surface == "left":      # inside the left block: x < -a and y < 0
                d = _smooth_max(wx + a, wy)
            elif surface == "right":   # inside the right block: x > a and y < 0
                d = _smooth_max(a - wx, wy)
            else:                      # below the floor
                d = wy + DEPTH
            W = W + 0.5 * K_CONTACT * (TAU * _softplus(-d / TAU)) ** 2
        return W

    z0 = jnp.array([0.003, 0.01, 0.0])
    return Task(
        potential, z0=z0, u0=z0,
        u_low=jnp.array([-0.03, -0.06, -0.3]), u_high=jnp.array([0.03, 0.04, 0.3]),
        goal=Goal(z_low=jnp.array([-0.01, -0.06, -0.3]), z_high=jnp.array([0.01, -0.035, 0.3]),
                  u_low=None, u_high=None),
        name=f"peg{n_terms}", settings=Settings(epsilon=0.5, max_nodes=5000),
        z_names=["peg x (m)", "peg y (m)", "peg tilt (rad)"], u_names=["ux (m)", "uy (m)", "utheta (rad)"],
    )


task = make_task(20)
variants = {str(n): make_task(n) for n in (5, 10, 20, 40)}
