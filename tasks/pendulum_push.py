"""A rectangular pendulum pushed by a round finger through contact only (paper Sec. IV, Fig. 5).

A rectangular rod of length ``L`` and width ``w`` is hinged at the origin
and hangs under gravity; its angle ``theta`` is measured from +x
(counter-clockwise, ``-pi/2`` hangs straight down). The robot commands the
centre ``u`` of a round finger of radius ``r`` (stiff position control); the
finger touches the rod only through contact, there is no spring between them.
The disc-against-rectangle contact is modelled as the finger's centre against
the rod inflated by ``r`` (a superellipse with semi-axes ``L/2 + r``,
``w/2 + r``: the offset of a rounded rectangle is again one, up to the shape
of its corners), with one proxy ``gamma`` (paper Eq. 14) kept in ``z``::

    W(z, u) = 1/2 m g L sin(theta) + 1/2 k(d) |u - p(gamma)|^2

with ``k`` the tanh stiffness of Eq. (12) and ``d`` the finger's radial
distance to the inflated rod (:func:`hapticrrt_jax.contact.proxy_energy`).

==============  =====  =====  ==================================================
symbol          shape  unit   meaning
==============  =====  =====  ==================================================
``z[0]``        (2,)   rad    rod angle theta from +x; -pi/2 hangs down
``z[1]``               rad    proxy gamma: polar angle (rod frame, about its
                              centre) of the contact point on the inflated rod
``u[0]``        (2,)   m      finger centre x
``u[1]``               m      finger centre y
``m``           ()     kg     rod mass: 0.1 (default, ``light``), 0.5 (``heavy``)
``g``           ()     m/s^2  9.81
``L``           ()     m      0.3, rod length (as the spring pendulum)
``w``           ()     m      0.04, rod width
``r``           ()     m      0.01, finger radius
``shape``       ()     1      0.3, superellipse exponent (a rectangle with
                              rounded corners whose radius of curvature stays
                              above the ~1 mm penetration; smaller values make
                              the proxy unstable inside the corners)
``k_max``       ()     N/m    20000: lifting 0.5 kg at 2/3 of the rod needs
                              ~4 N, a penetration of ~1.2 mm (with 5000 N/m
                              and d0 = 1 mm the heavy rod failed 10/10 seeds)
``k_min``       ()     N/m    0.5, the residual stiffness out of contact
``d0``          ()     m      0.0005, width of the tanh transition (the
                              stiffness is evaluated at d + 2 d0, see
                              :func:`~hapticrrt_jax.contact.proxy_energy`)
==============  =====  =====  ==================================================

Start: hanging (``theta = -pi/2``), the finger touching the rod's left face
at 2/3 of its length, ``u = (-(w/2 + r), -0.2)``.
Control box: ``[-0.45, 0.45] m`` in x and y (1.5 ``L``).
Goal: ``theta = pi/4`` (lifted through 135 deg, the finger now under the
rod) within ``+- 0.05 rad``.

Haptic obstacles (dead ends), as in the paper's Fig. 5: where the finger is
about to lose contact (the contact stiffness, and with it ``det Wzz``, falls
towards ``k_min``),
and where the rod is about to slip off the finger past its tip.
"""

import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Task
from hapticrrt_jax.contact import closest_gamma, proxy_energy, to_world

PARAMS = {"m": 0.1, "g": 9.81, "L": 0.3, "w": 0.04, "r": 0.01, "shape": 0.3,
          "k_max": 20000.0, "k_min": 0.5, "d0": 0.0005}
THETA_GOAL = jnp.pi / 4
THETA_TOL = 0.05


def rod_pose(theta, p):
    """Pose ``(x, y, theta)`` of the rod's centre (m, m, rad)."""
    return jnp.stack([0.5 * p["L"] * jnp.cos(theta), 0.5 * p["L"] * jnp.sin(theta), theta])


def potential(z, u, p):
    theta, gamma = z[0], z[1]
    grav = 0.5 * p["m"] * p["g"] * p["L"] * jnp.sin(theta)
    contact = proxy_energy(u, gamma, rod_pose(theta, p), 0.5 * p["L"] + p["r"], 0.5 * p["w"] + p["r"],
                           p["shape"], p["k_min"], p["k_max"], p["d0"])
    return grav + contact


THETA0 = -np.pi / 2  # hanging


def start_control(p) -> np.ndarray:
    """The start control (numpy): the finger on the rod's left face (body -y side), 2/3 of the
    way from the hinge, the rod hanging (``theta = -pi/2``: body x points down, body y to +x)."""
    q = np.array([2.0 * p["L"] / 3 - 0.5 * p["L"], -(0.5 * p["w"] + p["r"])])
    c, s = np.cos(THETA0), np.sin(THETA0)
    centre = 0.5 * p["L"] * np.array([c, s])
    return np.array([c * q[0] - s * q[1], s * q[0] + c * q[1]]) + centre


def start_state(p):
    """Start guess ``z0 = [theta, gamma]`` (``jax.numpy``; the proxy by a dense search): hanging,
    the proxy at the surface point nearest the finger. The task evaluates it at its start check."""
    pose = rod_pose(THETA0, p)
    a1, a2 = 0.5 * p["L"] + p["r"], 0.5 * p["w"] + p["r"]
    u0 = to_world(jnp.stack([2.0 * p["L"] / 3 - 0.5 * p["L"], -a2]), pose)
    return jnp.stack([jnp.asarray(THETA0), closest_gamma(u0, pose, a1, a2, p["shape"])])


_u0 = start_control(PARAMS)

task = Task(
    potential,
    z0=start_state,
    u0=_u0,
    u_low=np.array([-0.45, -0.45]),
    u_high=np.array([0.45, 0.45]),
    goal=Goal.around(z=[THETA_GOAL, float("nan")], z_tol=[THETA_TOL, 0.0], K=2),
    params=PARAMS,
    name="pendulum_push",
    z_names=["rod angle theta (rad)", "proxy gamma (rad)"],
    branch_z=[0],
    u_names=["finger x u_x (m)", "finger y u_y (m)"],
)

#: Named variants: the same potential with other parameters.
variants = {
    "light": task,
    "heavy": task.with_params(m=0.5).replace(name="pendulum_push-heavy"),
}
