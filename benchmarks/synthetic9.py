"""A book-sized synthetic task for benchmarks: N = 9 object coordinates, K = 3 controls.

Three planar bodies ``z = [x_i, y_i, theta_i] for i = 0, 1, 2`` (m, m, rad),
each held near its rest pose by springs; the robot's commanded pose
``u = [ux, uy, utheta]`` (m, m, rad) pulls body 0 through an impedance spring;
neighbouring bodies repel each other with a smooth Gaussian contact-like
energy, and each orientation couples weakly to its position. Smooth, with
non-trivial coupling among all nine coordinates, and stable around the start.
"""

import jax.numpy as jnp

from hapticrrt_jax import Task

REST = jnp.array([[0.0, 0.0, 0.0], [0.12, 0.0, 0.0], [-0.12, 0.0, 0.0]])
K_REST = jnp.array([20.0, 20.0, 0.5])     # N/m, N/m, N m/rad
K_CTRL = jnp.array([300.0, 300.0, 2.0])   # N/m, N/m, N m/rad
REPEL = 0.4                                # J
WIDTH = 0.08                               # m


def potential(z, u):
    q = z.reshape(3, 3)
    rest = 0.5 * jnp.sum(K_REST * (q - REST) ** 2)
    ctrl = 0.5 * jnp.sum(K_CTRL * (u - q[0]) ** 2)
    rep = 0.0
    for i, j in ((0, 1), (0, 2), (1, 2)):
        dx = q[i, :2] - q[j, :2]
        rep = rep + REPEL * jnp.exp(-jnp.sum(dx**2) / WIDTH**2)
    tilt = 0.05 * jnp.sum(jnp.sin(q[:, 2]) * q[:, 0]) + 0.02 * jnp.sum(jnp.cos(q[:, 2]) * q[:, 1] ** 2)
    return rest + ctrl + rep + tilt


task = Task(
    potential,
    z0=REST.reshape(-1),
    u0=jnp.zeros(3),
    u_low=jnp.array([-0.05, -0.05, -0.3]),
    u_high=jnp.array([0.05, 0.05, 0.3]),
    name="synthetic9",
)
