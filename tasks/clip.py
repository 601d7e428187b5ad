"""Opening a spring-loaded clip with one arm and inserting an object with the other (paper Sec. V).

Planar model (metres, radians, world +x to the right, +y up). The clip's
lower half is fixed to the table. Its upper half is one rigid body hinged at
``H``: a jaw (superellipse, semi-axes ``Lj/2``, ``tj/2``) from the hinge to
its nose, and a lever (``Ll/2``, ``tl/2``) on the other side of the hinge,
at the angle ``lever_angle`` to the jaw. ``z_theta`` is the absolute angle of
the jaw's axis; a rotational spring ``k_theta`` holds it at the closed angle
``theta0``, where the nose stands in front of the gap at height ``y_nose``.

The left arm presses the lever with a round finger (radius ``r``) that moves
on a fixed line through ``P_L`` along the unit vector ``e_L`` (it retracts
along ``+e_L``); the right arm holds a flat object (a superellipse of length
``2 ao`` and thickness ``t``, its bottom at height ``delta``) and moves it
along x. Both arms are impedance-controlled: ``u`` are the commanded
positions, ``z_ly``, ``z_rx`` the actual ones, springs ``Kc``. Potential
(paper Eq. 15)::

    W = 1/2 Kc_l (u_ly - z_ly)^2 + 1/2 Kc_r (u_rx - z_rx)^2     (W_ctrl)
      + 1/2 k_theta (z_theta - theta0)^2                        (W_clip)
      + E(c1 | jaw, g1) + E(c2 | object, g2) + E(f | lever+r, g3) (W_contact)

with ``E`` the proxy energy of :func:`hapticrrt_jax.contact.proxy_energy`:
``c1`` the object's front-top corner against the jaw, ``c2`` the jaw's
lower nose corner against the object and the solid under it (the clip
holding it; :func:`support_pose`), ``f`` the finger's centre against the
lever inflated by ``r``. The three are one
``vmap`` (:func:`hapticrrt_jax.contact.proxies_energy`), not a Python sum,
which would unroll each into the Hessian (half the compile time).

================  =====  =====  =================================================
symbol            shape  unit   meaning
================  =====  =====  =================================================
``z[0]``          (6,)   rad    z_theta, jaw angle from +x (closed: theta0 = -0.4)
``z[1]``                 m      z_ly, left finger position along e_L (0: touching
                                the closed lever)
``z[2]``                 m      z_rx, x of the object's front face (0: at the
                                nose)
``z[3:6]``               rad    proxies g1 (on the jaw), g2 (on the object),
                                g3 (on the inflated lever)
``u[0]``          (2,)   m      u_ly, commanded left finger position along e_L
``u[1]``                 m      u_rx, commanded x of the object's front face
``t``             ()     m      object thickness: 0.005 (default), 0.003, 0.001
``delta``         ()     m      0.0005, gap between the object and the lower half
``ao``            ()     m      0.02, object half length
``Lj``, ``tj``    ()     m      0.05, 0.014: jaw length (hinge to nose) and
                                thickness; the nose spans -4 to 10 mm in height
                                when closed, so a flat object meets a nearly
                                vertical face and cannot wedge the jaw open
``y_nose``        ()     m      0.003, height of the nose's centre when closed
``Ll``, ``tl``    ()     m      0.03, 0.01: lever length and thickness
``lever_angle``   ()     rad    pi: lever straight behind the hinge (clothespin)
``s_L``           ()     1      0.8: the finger presses at 0.8 Ll from the hinge
``e_L``           (2,)   1      (0, 1): the finger presses down (clothespin)
``r``             ()     m      0.005, finger radius
``theta0``        ()     rad    -0.4, closed angle (the paper's z_theta ~ -0.4)
``k_theta``       ()     N m    1.0 per rad: opening the jaw by 0.3 rad takes
                                0.3 N m, ~12 N at the finger
``Kc_l``, ``Kc_r`` ()    N/m    500, 500: impedance stiffness of the two arms
``k_max``         ()     N/m    20000 (a 10 N contact penetrates ~0.5 mm)
``k_min``         ()     N/m    1.0
``d0``            ()     m      0.0001, width of the tanh transition (the
                                stiffness reaches k_max / 2 at 0.2 mm)
``depth``         ()     m      0.015, insertion depth of the goal
``t_support``     ()     m      0.005: the body the nose presses on is the
                                object with the clip's lower half under it,
                                at least this thick (top face = the
                                object's), so that the jaw cannot close
                                through a thin object
================  =====  =====  =================================================

Start: clip closed, left finger 2 mm above the lever (``u_ly = 0.002``),
object 20 mm in front of the nose (``u_rx = 0.02``), nothing in contact.
Control box: ``u_ly`` in ``[-0.03, 0.01]``, ``u_rx`` in ``[-0.03, 0.03]`` m.
Goal ("inserted and held"): the object's front face at least ``depth``
behind the nose (``z_rx <= -depth``), the jaw resting on it, open by at
least half the object's thickness at the nose (``z_theta >= theta0 + 0.5 t /
Lj``), and the left finger off the lever (``u_ly >= 0``), so that the clip
holds the object by its own spring.

Planner settings (``settings``; the figures behind each: benchmarks/README.md):

======================  ============  =============================================
setting                 value         why
======================  ============  =============================================
``epsilon``             1.25 N        nothing touches at the start, so the default
                                      derived from ``G(start)`` measures no contact
``max_length``          0.015 m       20 % of the box diagonal: fewer nodes to the goal
``energy_scale``        0.02 J        the energy gap between the branches, so that the
                                      nearest-node cost prefers the low-energy one
``batch``               2             a node picked knowing more of the tree
``goal_connect``        0.1           carries an inserted node on to the release
``lanes``               ``"map"``     an iteration does not wait for its slowest lane
``max_nodes``           5000          clipboard needs up to ~4400 nodes
``stall_rejections``    8             a solve creeping into a fold stops early
``phi_tol``             1e-5          phi held to the accuracy rtol gives z
``domain_radius``       0.1           a blocked node stops drawing samples
``goal_steer``          0             the way leads away from the goal first
``dmp_bbo``             epsilon 0.5   DMP-BBO's cost weights where it was tuned
======================  ============  =============================================

Branches: *stuck* — the object pushed before the clip is opened stops at the
nose (``z_rx ~ 0``, ``z_theta ~ theta0``) while ``W`` grows with the right
arm's spring; *success* — the lever pressed first, the object slides under
the nose, ``W`` lower.

Variants (paper Table III): ``clothespin5`` (default), ``clothespin3``,
``clothespin1`` (object 5, 3, 1 mm) and ``clipboard`` (5 mm object; a longer
jaw and stiffer spring, and the left arm grasps a tab standing up behind the
hinge, pressing it horizontally, ``e_L = (1, 0)``, instead of pressing a
lever down).
"""

import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Settings, Task
from hapticrrt_jax.contact import closest_gamma, proxies_energy, to_world

PARAMS = {
    "t": 0.005, "delta": 0.0005, "ao": 0.02,
    "Lj": 0.05, "tj": 0.014, "y_nose": 0.003,
    "Ll": 0.03, "tl": 0.01, "lever_angle": float(np.pi), "s_L": 0.8,
    "e_L": (0.0, 1.0), "r": 0.005, "shape": 0.3,
    "theta0": -0.4, "k_theta": 0.5, "Kc_l": 500.0, "Kc_r": 500.0,
    "k_max": 20000.0, "k_min": 1.0, "d0": 0.0001, "depth": 0.015, "t_support": 0.005,
}


def hinge(p):
    """Hinge position (m): the nose's centre sits at ``(0, y_nose)`` when closed."""
    th = p["theta0"]
    return jnp.stack([-p["Lj"] * jnp.cos(th), p["y_nose"] - p["Lj"] * jnp.sin(th)])


def jaw_pose(theta, p):
    h = hinge(p)
    return jnp.stack([h[0] + 0.5 * p["Lj"] * jnp.cos(theta), h[1] + 0.5 * p["Lj"] * jnp.sin(theta), theta])


def lever_pose(theta, p):
    h = hinge(p)
    a = theta + p["lever_angle"]
    return jnp.stack([h[0] + 0.5 * p["Ll"] * jnp.cos(a), h[1] + 0.5 * p["Ll"] * jnp.sin(a), a])


def object_pose(x_front, p):
    return jnp.stack([x_front + p["ao"], p["delta"] + 0.5 * p["t"], 0.0 * x_front])


def support_half_thickness(p):
    """Half thickness (m) of the body the jaw's nose rests on: the object and the solid under it.

    ``max(t, t_support) / 2``. Below the object is the clip's lower half, so
    the nose can no more enter there than the object itself; a body at least
    ``t_support`` thick keeps the nose's corner from crossing a thin object's
    mid-plane, beyond which the penalty pushes it out through the bottom
    (crossing a 1 mm object costs only ~1/2 k_max (t/2)^2 = 2.5 mJ, the clip
    spring's energy at 0.1 rad). Equal to ``t / 2`` (the object alone, the
    same floats) where ``t >= t_support``.
    """
    return 0.5 * p["t"] + 0.5 * jnp.maximum(p["t_support"] - p["t"], 0.0)


def support_pose(x_front, p):
    """Pose of the support body: the object's top face, extended downwards into the lower half."""
    extra = support_half_thickness(p) - 0.5 * p["t"]
    return jnp.stack([x_front + p["ao"], p["delta"] + 0.5 * p["t"] - extra, 0.0 * x_front])


def finger_base(p):
    """``P_L``: the finger centre touching the closed lever at ``s_L Ll`` from the hinge (m)."""
    e = jnp.asarray(p["e_L"])
    pose = lever_pose(p["theta0"], p)
    # lever-frame point at s_L * Ll from the hinge, on the side the finger comes from
    x_loc = p["s_L"] * p["Ll"] - 0.5 * p["Ll"]
    side = jnp.sign(jnp.dot(jnp.stack([-jnp.sin(pose[2]), jnp.cos(pose[2])]), e))
    return to_world(jnp.stack([x_loc, side * (0.5 * p["tl"] + p["r"])]), pose)


def finger(z_ly, p):
    return finger_base(p) + z_ly * jnp.asarray(p["e_L"])


def contacts(theta, z_ly, z_rx, p):
    """The three proxy contacts ``(point, body pose, a1, a2)`` at jaw angle ``theta``."""
    jaw, lev, sup = jaw_pose(theta, p), lever_pose(theta, p), support_pose(z_rx, p)
    c1 = jnp.stack([z_rx, p["delta"] + p["t"]])                              # object front-top corner
    c2 = to_world(jnp.stack([0.5 * p["Lj"], -0.5 * p["tj"]]), jaw)            # jaw's lower nose corner
    return ((c1, jaw, 0.5 * p["Lj"], 0.5 * p["tj"]),                          # ... on the jaw
            (c2, sup, p["ao"], support_half_thickness(p)),                    # ... on the object
            (finger(z_ly, p), lev, 0.5 * p["Ll"] + p["r"], 0.5 * p["tl"] + p["r"]))  # finger on lever


def potential(z, u, p):
    theta, z_ly, z_rx = z[0], z[1], z[2]
    ctrl = 0.5 * p["Kc_l"] * (u[0] - z_ly) ** 2 + 0.5 * p["Kc_r"] * (u[1] - z_rx) ** 2
    clip = 0.5 * p["k_theta"] * (theta - p["theta0"]) ** 2
    # the three contacts as one vmap (a Python sum would unroll each into the Hessian)
    c, pose, a1, a2 = (jnp.stack([jnp.asarray(x) for x in col]) for col in zip(*contacts(theta, z_ly, z_rx, p)))
    contact = proxies_energy(c, z[3:6], pose, a1, a2, p["shape"], p["k_min"], p["k_max"], p["d0"])
    return ctrl + clip + contact


def closest_proxies(theta, z_ly, z_rx, p):
    """The three proxies ``(3,)`` (rad) at the closest surface points of :func:`contacts` (dense search)."""
    return jnp.stack([closest_gamma(c, pose, a1, a2, p["shape"])
                      for c, pose, a1, a2 in contacts(theta, z_ly, z_rx, p)])


#: The start control: left finger and object pusher (m).
U0 = np.array([0.002, 0.02])


def start_state(p):
    """Start guess at :data:`U0`: clip closed, proxies at the closest points (a dense search, in
    ``jax.numpy``; the task evaluates it at its start check, not when it is built)."""
    theta0 = p["theta0"]
    u0 = jnp.asarray(U0)
    return jnp.concatenate([jnp.stack([jnp.asarray(theta0), u0[0], u0[1]]),
                            closest_proxies(theta0, u0[0], u0[1], p)])


def make_task(name="clip", **overrides):
    """The clip task with some parameters replaced (a plain function of the parameters)."""
    p = dict(PARAMS, **overrides)
    jp = {k: np.asarray(v, dtype=np.float64) for k, v in p.items()}
    u0 = U0
    z0 = start_state
    inf = np.inf
    goal = Goal(z_low=[p["theta0"] + 0.5 * p["t"] / p["Lj"], -inf, -inf, -inf, -inf, -inf],
                z_high=[inf, inf, -p["depth"], inf, inf, inf],
                u_low=[0.0, -inf], u_high=[inf, inf])
    return Task(
        potential,
        z0=z0,
        u0=u0,
        u_low=np.array([-0.035, -0.03]),
        u_high=np.array([0.01, 0.03]),
        goal=goal,
        params=jp,
        name=name,
        settings=Settings(epsilon=1.25, max_length=0.015, energy_scale=0.02, batch=2, goal_connect=0.1,
                          lanes="map", max_nodes=5000, stall_rejections=8, phi_tol=1e-5, domain_radius=0.1,
                          goal_steer=0.0),
        # DMP-BBO's cost weights are 50-100 x epsilon: keep them where the baseline was tuned
        dmp_bbo={"epsilon": 0.5},
        z_names=["jaw angle z_theta (rad)", "left finger z_ly (m)", "object front z_rx (m)",
                 "proxy g1, object corner on jaw (rad)", "proxy g2, nose corner on object (rad)",
                 "proxy g3, finger on lever (rad)"],
        u_names=["left finger u_ly (m)", "object u_rx (m)"],
        branch_z=[0, 1, 2],  # the proxies are internal states, not what tells stuck from success
    )


task = make_task("clip")

#: Named variants (paper Table III).
variants = {
    "clothespin5": task,
    "clothespin3": make_task("clip-clothespin3", t=0.003),
    "clothespin1": make_task("clip-clothespin1", t=0.001),
    "clipboard": make_task("clip-clipboard", Lj=0.08, k_theta=2.0, lever_angle=float(np.pi / 2 + 0.3),
                           Ll=0.025, e_L=(1.0, 0.0)),
}
