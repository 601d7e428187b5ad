"""A box pushed against a wall by a compliant finger, written as a new user would: plain ``jax.numpy``.

The goal-steering benchmark's second user task (beside ``peg_contact.py``): a different kind
of contact (the robot pushes; nothing holds the box but a tether and the wall), only
``epsilon`` set.

=============  =====  ======  ====================================================
symbol         shape  unit    meaning
=============  =====  ======  ====================================================
``z[0:2]``     (5,)   m       the box's centre (x right, y up)
``z[2]``              rad     the box's rotation (counter-clockwise)
``z[3:5]``            m       the finger tip's actual position
``u``          (2,)   m       the finger's commanded position (impedance set-point)
=============  =====  ======  ====================================================

The box (half-sizes ``A`` x ``B``) is tethered to the origin by a spring (``K_BOX``,
``K_ROT``): without friction in a quasi-static model, that is what keeps it where it is
left. The finger tip follows the set-point through a spring ``K_FINGER``. Contacts, each a
term ``1/2 k (tau softplus(-d / tau))^2`` of a signed distance ``d``: the finger tip (radius
``R``) against the box (a smooth maximum of its faces' half-planes), and each of the box's
four corners against the wall ``x = X_WALL``. Goal: the box against the wall, straight,
level: ``x >= X_WALL - A - 3 mm``, ``|theta| <= 0.05``, ``|y| <= 1 cm``.
"""

import jax.numpy as jnp

from hapticrrt_jax import Goal, Settings, Task

A, B, R, X_WALL = 0.03, 0.02, 0.005, 0.08           # m
K_BOX, K_ROT, K_FINGER = 50.0, 0.5, 200.0          # N/m, N m/rad, N/m
K_CONTACT, TAU = 5.0e3, 1e-3                       # N/m, m


def _penalty(d):
    return 0.5 * K_CONTACT * (TAU * jnp.logaddexp(-d / TAU, 0.0)) ** 2


def potential(z, u):
    x, y, th, fx, fy = z[0], z[1], z[2], z[3], z[4]
    c, s = jnp.cos(th), jnp.sin(th)
    W = 0.5 * K_BOX * (x**2 + y**2) + 0.5 * K_ROT * th**2 + 0.5 * K_FINGER * ((fx - u[0]) ** 2 + (fy - u[1]) ** 2)
    # the finger tip in the box's frame; its distance to the box: the larger of the face distances
    qx = c * (fx - x) + s * (fy - y)
    qy = -s * (fx - x) + c * (fy - y)
    faces = jnp.stack([qx - A, -qx - A, qy - B, -qy - B])
    W = W + _penalty(TAU * jnp.log(jnp.sum(jnp.exp(faces / TAU))) - R)
    for px, py in ((A, B), (A, -B), (-A, B), (-A, -B)):
        W = W + _penalty(X_WALL - (x + c * px - s * py))
    return W


task = Task(
    potential,
    z0=jnp.array([0.0, 0.0, 0.0, -0.05, 0.005]),
    u0=jnp.array([-0.05, 0.005]),
    u_low=jnp.array([-0.1, -0.08]), u_high=jnp.array([0.15, 0.08]),
    goal=Goal(z_low=jnp.array([X_WALL - A - 0.003, -0.01, -0.05, -jnp.inf, -jnp.inf]),
              z_high=jnp.array([jnp.inf, 0.01, 0.05, jnp.inf, jnp.inf]), u_low=None, u_high=None),
    name="box_wall", settings=Settings(epsilon=0.05),
    z_names=["box x (m)", "box y (m)", "box theta (rad)", "finger x (m)", "finger y (m)"],
    u_names=["set-point x (m)", "set-point y (m)"],
)
