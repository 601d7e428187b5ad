"""Pendulum held at its tip by the robot's impedance spring (paper Sec. IV).

A rod of length ``L0`` hinged at the origin, its angle ``z`` measured from the
+x axis (counter-clockwise). The robot's commanded point ``u`` pulls the tip
through a spring of stiffness ``k``. Potential (paper Sec. IV-B, exactly)::

    W(z, u) = 1/2 m g L0 sin z + 1/2 k ((ux - L0 cos z)^2 + (uy - L0 sin z)^2)

=============  =====  ======  ===================================================
symbol         shape  unit    meaning
=============  =====  ======  ===================================================
``z[0]``       (1,)   rad     pendulum angle from +x; -pi/2 hangs straight down
``u[0]``       (2,)   m       commanded robot x (impedance set-point)
``u[1]``              m       commanded robot y
``m``          ()     kg      pendulum mass: 0.1 (variant ``light``), 0.5 (``heavy``)
``g``          ()     m/s^2   9.81
``L0``         ()     m       0.3, a hand-sized pendulum as in the paper's set-up
``k``          ()     N/m     50, a soft robot impedance: m g / (2 k) is 1-5 cm,
                              so gravity visibly shifts the equilibrium
=============  =====  ======  ===================================================

Start: hanging, ``z = -pi/2``, robot at the tip ``u = (0, -L0)``.
Control box: ``[-0.45, 0.45] m`` in x and y (1.5 ``L0``).
Goal: ``z = pi/4`` (45 deg above horizontal, lifted through 135 deg) within
``+- 0.05 rad``.

Analytic equilibrium (the stable branch, for every ``u`` except the singular
point ``u_s = (0, m g / 2k)``): ``z* = atan2(k uy - m g / 2, k ux)``.
"""

import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Task

PARAMS = {"m": 0.1, "g": 9.81, "L0": 0.3, "k": 50.0}
Z_GOAL = jnp.pi / 4
Z_TOL = 0.05


def potential(z, u, p):
    th = z[0]
    grav = 0.5 * p["m"] * p["g"] * p["L0"] * jnp.sin(th)
    spring = 0.5 * p["k"] * ((u[0] - p["L0"] * jnp.cos(th)) ** 2 + (u[1] - p["L0"] * jnp.sin(th)) ** 2)
    return grav + spring


task = Task(
    potential,
    z0=np.array([-np.pi / 2]),
    u0=np.array([0.0, -PARAMS["L0"]]),
    u_low=np.array([-0.45, -0.45]),
    u_high=np.array([0.45, 0.45]),
    goal=Goal.around(z=[Z_GOAL], z_tol=[Z_TOL], K=2),
    params=PARAMS,
    name="pendulum",
    z_names=["pendulum angle z (rad)"],
    u_names=["robot x u_x (m)", "robot y u_y (m)"],
)

#: Named variants: the same potential with other parameters.
variants = {
    "light": task,
    "heavy": task.with_params(m=0.5).replace(name="pendulum-heavy"),
}
