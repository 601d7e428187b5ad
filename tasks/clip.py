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
which unrolled each into the Hessian: measured on one 2-core machine, the
Hessian's XLA compile 6.7 -> 3.6 s, the planner's compile 47 -> 23 s, and
``hapticrrt bench --tasks clip --seeds 10`` 6.23 -> 4.60 ms per node (the
same trees to rounding).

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
                                object's). Against a 1 mm object alone the
                                nose's corner crossed its mid-plane for
                                ~2 mJ, less than the spring stores with the
                                jaw resting on it (2.9 mJ), and the planner's
                                trees closed the jaw through the object
                                (clothespin1 0/10); now closing it through
                                costs ~60 mJ for 1, 3 and 5 mm alike. Equal
                                to the object alone for ``t >= t_support``
================  =====  =====  =================================================

Start: clip closed, left finger 2 mm above the lever (``u_ly = 0.002``),
object 20 mm in front of the nose (``u_rx = 0.02``), nothing in contact.
Control box: ``u_ly`` in ``[-0.03, 0.01]``, ``u_rx`` in ``[-0.03, 0.03]`` m.
Goal ("inserted and held"): the object's front face at least ``depth``
behind the nose (``z_rx <= -depth``), the jaw resting on it, open by at
least half the object's thickness at the nose (``z_theta >= theta0 + 0.5 t /
Lj``), and the left finger off the lever (``u_ly >= 0``), so that the clip
holds the object by its own spring.

Planner settings (``options``): ``epsilon = 1.25 N`` (0.5 N, 5 % of the ~10 N
the lever needs, until 2026-12-20; see the end of this paragraph). The
default, 2 % of ``|G(start)|`` times the box diagonal, is meaningless here:
nothing touches at the start, so ``G(start)`` is only the residual contact
stiffness. ``energy_scale = 0.02 J``, the size of
the energy gap between the branches (stuck ~0.1-0.2 J, success ~0.01 J), so
that the nearest-node cost ``W~^beta |u - u_rand|`` prefers the low-energy
branch where the two overlap in ``u``; with the default (1.9 J here) the
energy term was inert. Measured (10 seeds, 5000 nodes): clothespin5 6/10 ->
10/10, clothespin3 10/10. ``batch = 2`` extensions per iteration: a tree
grown in smaller batches picks each node knowing more of the tree, and the
clip needs far fewer nodes (clothespin5, seeds 0-9, all 10/10, run to the
goal median (min-max), nodes median): B = 32 5.95 s (4.21-6.96), 1876;
B = 16 4.07 s, 1455; B = 8 3.65 s, 1591; B = 4 2.99 s, 1246; B = 2 2.51 s
(1.64-4.23), 897; B = 1 2.50 s (1.23-5.76), 962. clothespin3 at B = 2: 10/10,
2.73 s (1.39-4.83), 1009 nodes. ``goal_connect = 0.1``: one extension in ten
starts from the node whose state is nearest the goal and heads for the
goal's controls. The release is the hard part: the inserted states lie under
controls the stuck branch already covers, so nearest-neighbour growth in
``u`` keeps extending the stuck nodes, while the greedy extension carries an
inserted node on to ``u_ly >= 0``. Measured with B = 2 (``hapticrrt bench
--tasks clip,clip:clothespin3,clip:clipboard,clip:clothespin1 --seeds 10``,
5000 nodes, machine idle; run to the goal, median (min-max), nodes median):
clothespin5 10/10, 1.72 s (0.87-3.21), 661 (was 2.51 s, 897);
clothespin3 10/10, 1.83 s (0.94-2.64), 605; clipboard 10/10 (was 0/5),
7.57 s (5.59-9.96), 3241; clothespin1 0/10. The greedy paths are longer
in haptic distance: clothespin5 15.3 median (12.8 without). With
``t_support`` (2026-12-16, a ~2x slower machine, idle; ``hapticrrt bench
--tasks clip:clothespin1,clip:clothespin3 --seeds 10 --no-cache``):
clothespin1 **10/10** (was 0/10), 4.50 s (0.96-7.77), 422.5 nodes, haptic
distance 13.0; clothespin3 10/10, 3.39 s (2.12-5.37), 516.5 nodes (3.37 s
and 604.5 nodes before on that machine); compile 27.8 s; clothespin5 and
clipboard the same trees as before (660.5 and 3241 nodes: their model is
unchanged to the last bit).

``lanes = "map"``: the two extensions of an iteration run one after the
other instead of as one ``vmap`` (an iteration under ``vmap`` lasts as long
as its slower lane's solve). Measured (2026-12-18, idle machine, 5000
nodes, seeds 0-9, one process per variant, ``vmap`` then ``map``; run to
the goal, median (min-max)): clothespin5 0.685 s (0.44-1.29) -> 0.615 s
(0.31-1.17), clothespin3 0.763 -> 0.673 s, clipboard 2.98 -> 2.70 s,
clothespin1 0.881 -> 0.729 s; all 10/10 both ways, the same median haptic
distances; compile 13.1 -> 11.1 s. ``max_nodes = 5000``: the node budget
of those measurements and so of ``hapticrrt plan clip`` (with ``map``,
seeds 0-9: clothespin5 349-1059 nodes, clipboard 2607-4368; within 1000,
the planner's default, 7 and 0 of 10 would be solved).
``stall_rejections = 8``: an extension creeping into a fold stops (a
``SOLVER_LIMIT`` dead end) after 8 steps rejected for an indefinite ``Wzz``
instead of taking all 64 (clothespin5 seed 0: 8 of its 616 extensions, 19 %
of the ODE steps). Measured with the two cheaper obstacle events of the same
day (``hapticrrt bench --tasks clip,clip:clothespin3,clip:clipboard,clip:clothespin1
--seeds 10``, 2026-12-18, evening; the same trees as before): clothespin5
0.354 s (0.21-0.58), clothespin3 0.311 s, clipboard 1.67 s, clothespin1
0.424 s, all 10/10; the target of 0.3 s is still MISSED (1.2x over).
``phi_tol = 1e-5`` (the planner's default is 0): an extension's haptic
distance is held to ``1e-5 epsilon`` in the step-size control, the same
relative accuracy as ``rtol`` gives ``z``, instead of ``atol = 1e-8`` N,
which set the step size on contact edges (clothespin5 seed 0's 616 edges:
2436 -> 2045 ODE steps, statuses as before against a reference solved at
``rtol = 1e-8``). Both settings in one process, alternating, seeds 0-49:
50/50 both, 742 -> 736 nodes mean, summed run time -8 %. The same
``hapticrrt bench`` afterwards: clothespin5 0.330 s (0.18-0.53), clothespin3
0.286 s, clipboard 1.58 s, clothespin1 0.387 s, all 10/10; 0.3 s still
MISSED on clothespin5 (1.1x over).
``domain_radius = 0.1`` (dynamic-domain sampling, see ``hapticrrt_jax.plan``;
the planner's default is none): a node whose extension ended in a dead end
keeps only a ball of that radius as its sampling domain. The clip's trees
have few dead ends (1.6 %), so it gains little: seeds 0-29 in one process,
749 -> 706 nodes mean, summed run time -5 %. ``hapticrrt bench`` afterwards
(2026-12-20): clothespin5 0.334 s (0.19-0.53), clothespin3 0.263 s,
clipboard 1.39 s, clothespin1 0.228 s, all 10/10; 0.3 s still MISSED on
clothespin5.
``epsilon = 1.25 N`` and ``max_length = 0.015 m`` (20 % of the box
diagonal; the planner's default, 5 %, is 3.75 mm), 2026-12-20: longer
extensions, so fewer nodes to the goal for a little more time per node.
In one process, the settings alternating seed by seed, seeds 0-29, 5000
nodes (before -> after; all 30/30 solved and executed both ways): summed
run time clothespin5 10.67 -> 6.18 s (-42 %), clothespin3 7.90 -> 4.78 s,
clothespin1 6.28 -> 2.94 s, clipboard 39.0 -> 17.8 s (-54 %); nodes mean
706 -> 257, 553 -> 176, 354 -> 94, 3175 -> 973; haptic distance medians
15.72 -> 15.39, 14.00 -> 15.01, 12.02 -> 11.62, 30.71 -> 29.76. Other
pairs, clothespin5 (summed run time relative to the old settings; haptic
distance median): ``max_length`` 0.0075 / 0.015 m alone 0.89 / 0.89
(13.8, 12.7: longer edges, straighter paths); ``epsilon`` 0.75 / 1.0 /
2.0 / 3.0 N with 0.015 m 0.76 / 0.63-0.69 / 0.49 / 0.42 (15.4, 16.5,
17.3, 18.6: larger ``epsilon``, longer paths). ``hapticrrt bench``
afterwards (benchmarks/README.md, "Longer extensions"): clothespin5
0.206 s (0.11-0.70) and 0.203 s median in two runs, 0.308 s in a third
whose later seeds ran 1.5-2x slower than the same trees in the other two:
the 0.3 s target MET in two of three; clothespin3 0.180 s, clipboard 0.963
s, clothespin1 0.128 s; all 10/10. The DMP-BBO baseline's cost
weights are 50-100 x ``epsilon`` (``hapticrrt_jax.baselines.dmp_bbo``);
``dmp_bbo = {"epsilon": 0.5}`` keeps them where it was tuned and measured.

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

import jax
import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Task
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


@jax.jit
def _start(p, u0):
    """Start state at control ``u0``: clip closed, proxies at the closest points (one compiled program)."""
    theta0 = p["theta0"]
    return jnp.concatenate([jnp.stack([jnp.asarray(theta0), u0[0], u0[1]]),
                            closest_proxies(theta0, u0[0], u0[1], p)])


def make_task(name="clip", **overrides):
    """The clip task with some parameters replaced (a plain function of the parameters)."""
    p = dict(PARAMS, **overrides)
    jp = {k: (jnp.asarray(v, dtype=jnp.float64)) for k, v in p.items()}
    u0 = jnp.array([0.002, 0.02])
    z0 = _start(jp, u0)
    inf = np.inf
    goal = Goal(z_low=[p["theta0"] + 0.5 * p["t"] / p["Lj"], -inf, -inf, -inf, -inf, -inf],
                z_high=[inf, inf, -p["depth"], inf, inf, inf],
                u_low=[0.0, -inf], u_high=[inf, inf])
    return Task(
        potential,
        z0=z0,
        u0=u0,
        u_low=jnp.array([-0.035, -0.03]),
        u_high=jnp.array([0.01, 0.03]),
        goal=goal,
        params=jp,
        name=name,
        options={"epsilon": 1.25, "max_length": 0.015, "energy_scale": 0.02, "batch": 2, "goal_connect": 0.1,
                 "lanes": "map", "max_nodes": 5000, "stall_rejections": 8, "phi_tol": 1e-5,
                 "domain_radius": 0.1, "goal_steer": 0.0,
                 # DMP-BBO's cost weights are 50-100 x epsilon: keep them where the baseline was tuned
                 "dmp_bbo": {"epsilon": 0.5}},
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
