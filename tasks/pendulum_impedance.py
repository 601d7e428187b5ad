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

import jax.numpy as jnp

from hapticrrt_jax import Goal, Task
from hapticrrt_jax.tasks import pendulum_push as _push

PARAMS = dict(_push.PARAMS, Kc=200.0)


def potential(z, u, p):
    # the finger's actual centre f = z[2:4] plays the part of pendulum_push's
    # commanded centre; the impedance spring pulls it towards the set-point u
    f = z[2:4]
    return _push.potential(z[:2], f, p) + 0.5 * p["Kc"] * jnp.sum((f - u) ** 2)


# the finger starts at its set-point, touching the rod without force
_u0 = _push.start_control(_push.PARAMS)


def start_state(p):
    """Start guess: pendulum_push's, the finger at its set-point (evaluated at the start check)."""
    return jnp.concatenate([_push.start_state(p), jnp.asarray(_u0)])


task = Task(
    potential,
    z0=start_state,
    u0=_u0,
    u_low=_push.task.u_low,
    u_high=_push.task.u_high,
    goal=Goal.around(z=[_push.THETA_GOAL, float("nan"), float("nan"), float("nan")],
                     z_tol=[_push.THETA_TOL, 0.0, 0.0, 0.0], K=2),
    params=PARAMS,
    name="pendulum_impedance",
    z_names=["rod angle theta (rad)", "proxy gamma (rad)", "finger x f_x (m)", "finger y f_y (m)"],
    branch_z=[0, 2, 3],
    u_names=["set-point x u_x (m)", "set-point y u_y (m)"],
)

#: Named variants: the same potential with other parameters.
variants = {
    "light": task,
    "heavy": task.with_params(m=0.5).replace(name="pendulum_impedance-heavy"),
}
