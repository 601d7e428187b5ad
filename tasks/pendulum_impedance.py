"""The pushed pendulum with an impedance-controlled finger (paper Sec. IV, Table I).

The rod, finger and contact of :mod:`pendulum_push`, but the robot commands
the *set-point* ``u`` of a Cartesian impedance controller (stiffness ``Kc``),
as the paper's real robot does, and the finger's actual centre ``f`` is a
state::

    W(z, u) = 1/2 m g L sin(theta) + 1/2 Kc |f - u|^2 + 1/2 k(d) |f - p(gamma)|^2

The force the finger exerts is ``Kc (u - f)``: to lift a heavier rod the
set-point must go deeper into it. This is what a kinematic planner cannot
know (:mod:`hapticrrt_jax.baselines.atlas` plans the set-point on the rod's
face with one fixed pushing offset). With the position-controlled finger of
:mod:`pendulum_push` the same kinematic path lifts either mass (the contact
stiffness of 20000 N/m leaves a lag of < 0.003 rad), so the mass study of the
paper's Table I is run on this task.

==============  =====  =====  ==================================================
symbol          shape  unit   meaning
==============  =====  =====  ==================================================
``z[0]``        (4,)   rad    rod angle theta from +x; -pi/2 hangs down
``z[1]``               rad    proxy gamma (as in :mod:`pendulum_push`)
``z[2]``               m      actual finger centre x, ``f_x``
``z[3]``               m      actual finger centre y, ``f_y``
``u[0]``        (2,)   m      impedance set-point x
``u[1]``               m      impedance set-point y
``Kc``          ()     N/m    500, the Cartesian stiffness (as the clip's
                              arms): lifting the 0.5 kg rod at 2/3 of its
                              length takes up to 3.7 N, a set-point ~7 mm
                              inside the rod; the 0.1 kg rod ~1.5 mm
others                        ``m, g, L, w, r, shape, k_max, k_min, d0`` as
                              :mod:`pendulum_push` (same values)
==============  =====  =====  ==================================================

Start: hanging, the finger (and its set-point) touching the rod's left face
at 2/3 of its length, no force. Control box ``[-0.45, 0.45] m`` in x and y.
Goal: ``theta = pi/4`` within ``+- 0.05 rad`` (as :mod:`pendulum_push`).
Variants: ``light`` (0.1 kg, the default) and ``heavy`` (0.5 kg).
"""

import jax
import jax.numpy as jnp

from hapticrrt_jax import Goal, Task
from hapticrrt_jax.contact import closest_gamma, proxy_energy, to_world
from hapticrrt_jax.tasks.pendulum_push import PARAMS as _PUSH_PARAMS
from hapticrrt_jax.tasks.pendulum_push import THETA_GOAL, THETA_TOL, rod_pose

PARAMS = dict(_PUSH_PARAMS, Kc=200.0)


def potential(z, u, p):
    theta, gamma, f = z[0], z[1], z[2:4]
    grav = 0.5 * p["m"] * p["g"] * p["L"] * jnp.sin(theta)
    ctrl = 0.5 * p["Kc"] * jnp.sum((f - u) ** 2)
    contact = proxy_energy(f, gamma, rod_pose(theta, p), 0.5 * p["L"] + p["r"], 0.5 * p["w"] + p["r"],
                           p["shape"], p["k_min"], p["k_max"], p["d0"])
    return grav + ctrl + contact


@jax.jit
def _start(p):
    theta0 = -jnp.pi / 2
    pose = rod_pose(theta0, p)
    a1, a2 = 0.5 * p["L"] + p["r"], 0.5 * p["w"] + p["r"]
    u0 = to_world(jnp.array([2.0 * p["L"] / 3 - 0.5 * p["L"], -a2]), pose)
    gamma0 = closest_gamma(u0, pose, a1, a2, p["shape"])
    return jnp.concatenate([jnp.stack([jnp.asarray(theta0), gamma0]), u0]), u0


_z0, _u0 = _start({k: jnp.asarray(v, dtype=jnp.float64) for k, v in PARAMS.items()})

task = Task(
    potential,
    z0=_z0,
    u0=_u0,
    u_low=jnp.array([-0.45, -0.45]),
    u_high=jnp.array([0.45, 0.45]),
    goal=Goal.around(z=[THETA_GOAL, float("nan"), float("nan"), float("nan")],
                     z_tol=[THETA_TOL, 0.0, 0.0, 0.0], K=2),
    params=PARAMS,
    name="pendulum_impedance",
    z_names=["rod angle theta (rad)", "proxy gamma (rad)", "finger x f_x (m)", "finger y f_y (m)"],
    u_names=["set-point x u_x (m)", "set-point y u_y (m)"],
)

#: Named variants: the same potential with other parameters.
variants = {
    "light": task,
    "heavy": task.with_params(m=0.5).replace(name="pendulum_impedance-heavy"),
}
