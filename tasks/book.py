"""Inserting a book into a crowded shelf (paper Sec. VI, Eq. 16), top view.

The shelf's depth runs along +y; books stand side by side along x. Two
neighbouring books (rounded boxes of width ``wn`` and depth ``D``) rest with
their centres at ``(-(w2 + wn) / 2, 0)`` and ``((w2 + wn) / 2, 0)``: the slot
between them is ``w2`` wide, narrower than the book to insert (width ``w1``),
so it cannot go straight in. Each neighbour is held about its rest pose by a
spring ``K_i = diag(kx, ky, kth)`` (the books beyond it and the shelf's back).
Beyond each neighbour a fixed block of width ``wo`` (the rest of the shelf)
keeps the book from going round the neighbours. The robot holds the book with
an impedance ``Kc = diag(kc, kc, kc_th)`` about the commanded pose ``u`` of
its compliance frame, ``c`` ahead of the book's centre on its axis (the pose
``p(z_b)`` of :func:`compliance_frame`; ``c = D/2``: the book's front face).
Potential (paper Eq. 16, the book's pose taken at the compliance frame)::

    W = 1/2 (u - p(z_b))^T Kc (u - p(z_b))                             (W_ctrl)
      + sum_i 1/2 (z_i - z_i0)^T K_i (z_i - z_i0)                      (W_resist)
      + sum_j 1/2 k(d_j + onset) d_j^2                                 (W_contact)

``W_contact`` is body-body contact between rounded boxes
(:func:`hapticrrt_jax.contact.rounded_box_distance`: flat faces, corners of
radius ``r``): each corner of one body, a disk of radius ``r``
(:func:`~hapticrrt_jax.contact.rounded_box_corners`), against the other body
(:func:`~hapticrrt_jax.contact.rounded_box_energy`; ``d_j`` the distance
from the disk to the body, ``k`` the tanh stiffness of Eq. 12). The book's
four corners against each neighbour and each fixed block, each neighbour's
four corners against the book: 24 pairs in one ``vmap``, no proxy states.
Between two convex boxes this is vertex-face contact: the straight push is
the book's front corners on the neighbours' flat front faces and the
neighbours' inner corners on the book's flat front face (a push along the
normal, no wedging), and the wedge is a corner sliding along a face or round
another corner, on exact geometry. Rounded boxes rather than the paper's superellipses: a superellipse's corner
rounding grows with its semi-axes, which bulges a thin book's front face.

==============  =====  =======  ==================================================
symbol          shape  unit     meaning
==============  =====  =======  ==================================================
``z[0:3]``      (9,)   m,m,rad  book pose z_b = (zx, zy, ztheta) of its centre;
                                zy = 0: fully inserted, level with the neighbours
``z[3:6]``             m,m,rad  left neighbour pose z_1
``z[6:9]``             m,m,rad  right neighbour pose z_2
``u``           (3,)   m,m,rad  commanded pose (ux, uy, utheta) of the
                                compliance frame; at rest ``u = p(z_b)``:
                                ``(zx - c sin ztheta, zy + c cos ztheta, ztheta)``
``w1``          ()     m        0.03, book width (variant ``big``: 0.036)
``w2``          ()     m        0.024, slot width: 6 mm narrower than the book
``wn``          ()     m        0.03, neighbour width
``wo``          ()     m        0.1, width of the fixed block beyond each
                                neighbour
``D``           ()     m        0.1, depth of every book
``kx, ky, kth`` ()     N/m,     500, 5000, 50: the neighbours give way
                       N/m,     sideways (1.5 N to open the slot by 3 mm
                       N m/rad  each side), much less backwards (the shelf's
                                back), and tilt
``kc, kc_th``   ()     N/m,     1000, 20: the gripper's impedance (a 30 mm
                       N m/rad  lag of the set-point pushes with 30 N)
``c``           ()     m        0.05 = D/2: the compliance centre at the
                                book's front face, a remote centre of
                                compliance as in peg-in-hole insertion
                                (Whitney 1982). Turning the set-point turns
                                the book about its front, so a tilt does not
                                swing the front off the slot; with ``c = 0``
                                (the book's centre) a tilt of 0.64 rad swings
                                it 30 mm sideways, onto a neighbour.
``k_max``       ()     N/m      1e5 per corner contact
``k_min``       ()     N/m      0.01: the far-field stiffness, small enough
                                that the bodies hardly attract (< 2 mN at the
                                start)
``d0``          ()     m        0.0002, width of the tanh transition
``x0``          ()     m        0.0, the book's initial x offset from the slot
``tol``         ()     m        0.005, goal tolerance on zy
``r``           ()     m        0.0015, corner radius of every body (a
                                bit less than the 3 mm by which the book
                                overlaps each neighbour: larger corners let
                                the straight push wedge the neighbours apart;
                                with r = 3 mm it folds after 13 mm)
``ONSET``       --     d0       4: contacts start ``4 d0 = 0.8 mm`` inside the
                                surface, so that the attracting band outside
                                each contact (-7e-5 k_max instead of
                                -0.004 k_max with the default 2 d0) cannot
                                sum to a spurious fold when several corners
                                touch a face at once. Its price: the penalty
                                turns concave inside where one contact pushes
                                with 146 N (:func:`~hapticrrt_jax.contact.penalty`),
                                far above the gripper's forces on the planned
                                paths (< 15 N).
==============  =====  =======  ==================================================

Start: the book straight (``ztheta = 0``) with its front face 10 mm in front
of the shelf (``zy = -D - 0.01``), at ``zx = x0``; the neighbours at rest;
nothing in contact; ``u = p(z_b) = (x0, -D - 0.01 + c, 0)``. Control box:
``ux`` in ``[-0.08, 0.08]`` m, ``uy`` in ``[-D - 0.03 + c, 0.01 + c]`` m,
``utheta`` in ``[-0.9, 0.9]`` rad (``make_task(u_theta_max=)``).
Geometry: the book's front face only fits into the unopened slot when
tilted by ``w1 cos(theta) < w2``, i.e. ``|theta| > 0.64 rad``.
Goal: fully inserted, ``|zy| <= tol``, the book within 0.1 rad of straight
and between the neighbours (``|zx| <= 0.01`` m), the gripper's set-point there
too (``|ux| <= 0.01``, ``|uy - c| <= 0.01``, ``|utheta| <= 0.1``; bounding ``u``
turns on the planner's goal bias).

Planner settings (``settings``; the figures behind each: benchmarks/README.md):

======================  =====================  =====================================
setting                 value                  why
======================  =====================  =====================================
``epsilon``             2 N                    nothing touches at the start, so the
                                               default from ``G(start)`` is 0
``max_length``          0.27                   15 % of the box diagonal: fewer nodes
``force_limit``         15 N, 15 N, 1.2 N m    the robot pushes no harder: prunes the
                                               jam that takes 45-80 N
``z_weight``            8                      extends nodes whose book pose is
                                               unusual for their control
``z_dims``              ``[0, 1, 2, 3, 6]``    the book's pose and how far each
                                               neighbour was pushed aside
``batch``               8                      a node picked knowing more of the tree
``lanes``               ``"map"``              an iteration does not wait for its
                                               slowest lane
``max_nodes``           5000                   the budget the variants are solved in
``stall_rejections``    16                     a solve creeping into a fold stops early
``phi_tol``             1e-5                   phi held to the accuracy rtol gives z
``domain_radius``       0.1                    a blocked node stops drawing samples
``goal_steer``          0                      the way leads away from the goal first
======================  =====================  =====================================

Branches: *stuck* — pushing straight, the book's front face meets both
neighbours' front faces, ``zy`` plateaus in front of the shelf (the
neighbours pushed back a few mm) while ``W`` keeps rising with the
gripper's spring; *wedge-in* — the book tilted so that one front corner
leads into the slot, its side pushes a neighbour aside, then it is
straightened and pushed in: ``zy`` reaches 0 and ``W`` falls to the squeeze
of the neighbours.

Variants (paper Table V): ``x-0.05``, ``x-0.025``, ``x0`` (default),
``x+0.025``, ``x+0.05`` (initial x offset, m) and ``big`` (``w1 = 0.036``).
"""

import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Settings, Task
from hapticrrt_jax.contact import (
    points_to_world,
    rounded_box_corners,
    rounded_box_distances,
    rounded_box_energy,
)

PARAMS = {
    "w1": 0.03, "w2": 0.024, "wn": 0.03, "wo": 0.1, "D": 0.1, "r": 0.0015,
    "kx": 500.0, "ky": 5000.0, "kth": 50.0, "kc": 1000.0, "kc_th": 20.0,
    "k_max": 1e5, "k_min": 0.01, "d0": 0.0002, "x0": 0.0, "tol": 0.005, "c": 0.05,
}

#: Contact onset, in units of ``d0`` (see :func:`hapticrrt_jax.contact.penalty`).
ONSET = 4.0


def _mirrored(x):
    """Poses ``(2, 3)`` at ``(-x, 0, 0)`` and ``(x, 0, 0)``."""
    zero = 0.0 * x
    return jnp.stack([jnp.stack([-x, zero, zero]), jnp.stack([x, zero, zero])])


def rest_poses(p):
    """Rest poses ``(2, 3)`` of the left and right neighbour."""
    return _mirrored(0.5 * (p["w2"] + p["wn"]))


def block_poses(p):
    """Poses ``(2, 3)`` of the fixed blocks beyond the left and right neighbour."""
    return _mirrored(0.5 * p["w2"] + p["wn"] + 0.5 * p["wo"])


def contact_pairs(z, p):
    """Every contact pair: corner-disk centres ``(24, 2)`` (world), body poses ``(24, 3)``, half-widths.

    The half-widths are two arrays ``(24,)``.

    The book's four corners against the left neighbour, the right neighbour
    and the two fixed blocks; the left and then the right neighbour's four
    corners against the book.
    """
    zb, z1, z2 = z[0:3], z[3:6], z[6:9]
    ab, an, hD, ao, r = 0.5 * p["w1"], 0.5 * p["wn"], 0.5 * p["D"], 0.5 * p["wo"], p["r"]
    book = points_to_world(rounded_box_corners(ab, hD, r), zb)
    left = points_to_world(rounded_box_corners(an, hD, r), z1)
    right = points_to_world(rounded_box_corners(an, hD, r), z2)
    blocks = block_poses(p)

    def rep(pose, n=4):
        return jnp.broadcast_to(pose, (n, 3))

    centres = jnp.concatenate([book, book, book, book, left, right])
    poses = jnp.concatenate([rep(z1), rep(z2), rep(blocks[0]), rep(blocks[1]), rep(zb, 8)])
    a1 = jnp.concatenate([jnp.full(8, an), jnp.full(8, ao), jnp.full(8, ab)])
    return centres, poses, a1, jnp.full(24, hD)


def contact_distances(z, p):
    """Signed distances ``(24,)`` (m, negative = overlap) of every corner disk to the body it faces, in
    :func:`contact_pairs` order (a check that a path stays physical: a contact pushing with force ``F``
    sits ``ONSET * d0`` plus a little deep)."""
    centres, poses, a1, a2 = contact_pairs(z, p)
    return rounded_box_distances(centres, poses, a1, a2, p["r"], disk_radius=p["r"])


def compliance_frame(zb, p):
    """Pose ``(3,)`` of the gripper's compliance frame on a book at pose ``zb``: ``c`` ahead of its centre."""
    return jnp.stack([zb[0] - p["c"] * jnp.sin(zb[2]), zb[1] + p["c"] * jnp.cos(zb[2]), zb[2]])


def potential(z, u, p):
    """Paper Eq. (16): ``W_ctrl + W_resist + W_contact`` (J)."""
    zb, z1, z2 = z[0:3], z[3:6], z[6:9]
    kc = jnp.stack([p["kc"], p["kc"], p["kc_th"]])
    kn = jnp.stack([p["kx"], p["ky"], p["kth"]])
    rest = rest_poses(p)
    w_ctrl = 0.5 * jnp.sum(kc * (u - compliance_frame(zb, p)) ** 2)
    w_resist = 0.5 * jnp.sum(kn * (z1 - rest[0]) ** 2) + 0.5 * jnp.sum(kn * (z2 - rest[1]) ** 2)
    centres, poses, a1, a2 = contact_pairs(z, p)
    w_contact = rounded_box_energy(centres, poses, a1, a2, p["r"], p["k_min"], p["k_max"], p["d0"],
                                   onset=ONSET * p["d0"], disk_radius=p["r"])
    return w_ctrl + w_resist + w_contact


potential.__name__ = potential.__qualname__ = "book_potential"


def make_task(name="book", u_theta_max=0.9, **overrides):
    """The book task with some parameters replaced (plain data: a benchmark can sweep them).

    ``u_theta_max`` (rad, the control box's tilt) is a keyword of its own: the
    box is not a parameter of ``W``. Every parameter is traced, so all
    variants share one compiled planner.
    """
    p = dict(PARAMS, **overrides)
    unknown = set(p) - set(PARAMS)
    if unknown:
        raise ValueError(f"unknown book parameter(s) {sorted(unknown)}; known: {sorted(PARAMS)}")
    if not 0.0 < p["r"] <= 0.5 * min(p["w1"], p["wn"]):
        raise ValueError(f"corner radius r must be in (0, min(w1, wn) / 2], got {p['r']}")
    jp = {k: np.asarray(v, dtype=np.float64) for k, v in p.items()}
    D = p["D"]
    zb = np.array([p["x0"], -D - 0.01, 0.0])
    x_rest = 0.5 * (p["w2"] + p["wn"])   # rest_poses(p), in numpy: building the task computes nothing
    z0 = np.concatenate([zb, [-x_rest, 0.0, 0.0, x_rest, 0.0, 0.0]])
    c = p["c"]
    nan = np.nan
    return Task(
        potential,
        z0=z0,
        u0=zb + np.array([0.0, c, 0.0]),
        u_low=np.array([-0.08, -D - 0.03 + c, -u_theta_max]),
        u_high=np.array([0.08, 0.01 + c, u_theta_max]),
        goal=Goal.around(z=[0.0, 0.0, 0.0] + [nan] * 6, z_tol=[0.01, p["tol"], 0.1] + [0.0] * 6,
                         u=[0.0, c, 0.0], u_tol=[0.01, 0.01, 0.1]),
        params=jp,
        name=name,
        settings=Settings(epsilon=2.0, goal_steer=0.0, max_length=0.27, force_limit=[15.0, 15.0, 1.2], z_weight=8.0,
                          batch=8, lanes="map", max_nodes=5000, stall_rejections=16, phi_tol=1e-5,
                          domain_radius=0.1, z_dims=[0, 1, 2, 3, 6]),
        z_names=["book zx (m)", "book zy (m)", "book ztheta (rad)",
                 "left z1x (m)", "left z1y (m)", "left z1theta (rad)",
                 "right z2x (m)", "right z2y (m)", "right z2theta (rad)"],
        u_names=["ux (m)", "uy (m)", "utheta (rad)"],
        branch_z=[0, 1, 2],
    )


task = make_task("book")

#: Named variants (paper Table V).
variants = {
    "x-0.05": make_task("book-x-0.05", x0=-0.05),
    "x-0.025": make_task("book-x-0.025", x0=-0.025),
    "x0": task,
    "x+0.025": make_task("book-x+0.025", x0=0.025),
    "x+0.05": make_task("book-x+0.05", x0=0.05),
    "big": make_task("book-big", w1=0.036),
}
