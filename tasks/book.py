"""DRAFT, not a built-in task yet: inserting a book into a crowded shelf (paper Sec. VI, Eq. 16), top view.

Status (what was measured, for whoever continues):

* The straight push has the stuck branch (Newton continuation along u = (0, uy, 0)):
  zy plateaus at -0.098 .. -0.089 (the neighbours pushed back up to 9 mm), W rises
  to 4 J at 86 N, and the symmetric stuck state finally loses stability (a
  pitchfork: the book would slip to one side).
* With the superellipse exponent 0.1 (rounder corners) the same push slid both
  neighbours aside and the book went straight in: no stuck branch. Hence 0.05.
* Geometry: the book's front face only fits into the slot when tilted by
  ``w1 cos(theta) < w2``, i.e. ``|theta| > 0.64 rad`` here, so the control box
  allows +-0.9 rad. At a smaller tilt the trailing front corner lands on the
  neighbour's flat front face: the leading corner enters, the trailing one blocks,
  and going on is a snap (a fold, which HapticRRT never crosses).
* At theta = 0.7 rad, x = +32 mm the tilted front enters the slot pushing the right
  neighbour aside (zy -0.095 -> -0.082, 4 N); pushed further, a neighbour's corner
  penetrates the book deeply and the first-order corner contact pushes it out
  through the wrong face (the left neighbour is drawn 15 mm into the slot, Wzz
  becomes indefinite). Corner-point contacts are not enough here: a body-body
  contact (e.g. the deepest point of one superellipse in another, or several
  points along each face) is the next thing to try.
* HapticRRT, 3000 nodes, seeds 0 and 1 (before the +-0.9 rad box): no goal; the
  tree stayed in front of the slot (zy <= -0.081). Planner compile 229-326 s, run
  59-94 s per 3000 nodes on 2 cores.
* With the +-0.9 rad box and the goal bounding u (goal bias), seeds 0 and 1:
  seed 0 no goal in 3000 nodes (zy <= -0.070; its deepest node wedges the book
  between the left neighbour and the fixed block, pushing the neighbour 10 mm
  INTO the slot: the neighbours' outer corners are not contact points);
  seed 1 "reached the goal" in 1044 nodes (17.5 s, executed: yes, haptic
  distance 15.0) through an unphysical state: the right neighbour's centre
  ended at x = 10.2 mm, level with the book's (10.1 mm): two equal boxes
  overlapping almost exactly put every corner near the other's surface, so
  corner-only contacts let one body pass through the other. A body-body
  contact (or face sampling) is required before this task can be trusted.

The shelf's depth runs along +y; books stand side by side along x. Two
neighbouring books (superellipses of width ``wn`` and depth ``D``) rest with
their centres at ``(-(w2 + wn) / 2, 0)`` and ``((w2 + wn) / 2, 0)``: the slot
between them is ``w2`` wide, narrower than the book to insert (width ``w1``),
so it cannot go straight in. Each neighbour is held about its rest pose by a
spring ``K_i = diag(kx, ky, kth)`` (the books beyond it and the shelf's back).
The robot holds the book with an impedance ``Kc = diag(kc, kc, kc_th)`` about
the commanded pose ``u``. Potential (paper Eq. 16)::

    W = 1/2 (u - z_b)^T Kc (u - z_b)                                   (W_ctrl)
      + sum_i 1/2 (z_i - z_i0)^T K_i (z_i - z_i0)                      (W_resist)
      + sum_j E_j                                                      (W_contact)

with ``E_j`` = :func:`hapticrrt_jax.contact.point_energy` of a corner against
a body: each of the book's four corners against each neighbour and against
the fixed rest of the shelf beyond each neighbour (a block of width ``wo``),
and each neighbour's two inner corners (front and back) against the book: 20
contacts, no proxy states (a corner is the point of the body's own surface on its
diagonal, ``2^(-shape/2)`` of the semi-axes from the centre).

==============  =====  =======  ==================================================
symbol          shape  unit     meaning
==============  =====  =======  ==================================================
``z[0:3]``      (9,)   m,m,rad  book pose z_b = (zx, zy, ztheta) of its centre;
                                zy = 0: fully inserted, level with the neighbours
``z[3:6]``             m,m,rad  left neighbour pose z_1
``z[6:9]``             m,m,rad  right neighbour pose z_2
``u``           (3,)   m,m,rad  commanded book pose (ux, uy, utheta)
``w1``          ()     m        0.03, book width (variant ``big``: 0.036)
``w2``          ()     m        0.024, slot width: 6 mm narrower than the book
``wn``          ()     m        0.03, neighbour width
``wo``          ()     m        0.1, width of the fixed block beyond each
                                neighbour (the rest of the shelf: without it
                                the book goes round the neighbours)
``D``           ()     m        0.1, depth of every book
``shape``       ()     1        0.05, superellipse exponent: nearly square
                                corners, so that a straight push meets the
                                neighbours' flat front faces (normal within
                                0.1 deg of +y) and cannot wedge them apart:
                                with 0.1 the corners are round enough (normal
                                ~6 deg) that a straight push always slid the
                                neighbours aside, and there was no stuck branch
``kx, ky, kth`` ()     N/m,     500, 5000, 50: the neighbours give way
                       N/m,     sideways (1.2 N to open the slot by 2.4 mm
                       N m/rad  each side), much less backwards (the shelf's
                                back), and tilt
``kc, kc_th``   ()     N/m,     1000, 20: the gripper's impedance (a 30 mm
                       N m/rad  lag of the set-point pushes with 30 N)
``k_max``       ()     N/m      1e5: a 50 N contact penetrates ~0.7 mm
``k_min``       ()     N/m      0.01: the far-field stiffness, small enough
                                that the bodies hardly attract (< 2 mN at the
                                start)
``d0``          ()     m        0.0002, width of the tanh transition
``x0``          ()     m        0.0, the book's initial x offset from the slot
``tol``         ()     m        0.005, goal tolerance on zy
==============  =====  =======  ==================================================

Start: the book straight (``ztheta = 0``) with its front face 10 mm in front
of the shelf (``zy = -D - 0.01``), at ``zx = x0``; the neighbours at rest;
nothing in contact. Control box: ``ux`` in ``[-0.08, 0.08]`` m, ``uy`` in
``[-D - 0.03, 0.01]`` m, ``utheta`` in ``[-0.9, 0.9]`` rad.
Goal: fully inserted, ``|zy| <= tol``, the book within 0.1 rad of straight
and between the neighbours (``|zx| <= 0.01`` m), the gripper's set-point there
too (``|ux| <= 0.01``, ``|uy| <= 0.01``, ``|utheta| <= 0.1``; bounding ``u``
turns on the planner's goal bias).

Planner setting: ``epsilon = 0.5 N`` (``options``): nothing touches at the
start, so the default derived from ``G(start)`` (the bare gripper) does not
measure contact work.

Branches (both stable at the same control, tests/test_book.py): *stuck* —
pushing straight, the book's front corners meet both neighbours' front
faces, ``zy`` plateaus near ``-D + 0.01`` (the neighbours pushed back a few
mm) while ``W`` keeps rising with the gripper's spring (4 J at 86 N), until
the symmetric stuck state buckles; *wedge-in* — the book tilted so that one
front corner leads into the slot, its slanted front face pushes the left
neighbour aside, then straightened and pushed in: ``zy`` reaches 0 and ``W``
falls to the squeeze of the two neighbours (~3 mJ).

Variants (paper Table V): ``x-0.05``, ``x-0.025``, ``x0`` (default),
``x+0.025``, ``x+0.05`` (initial x offset, m) and ``big`` (``w1 = 0.036``).
"""

import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Task
from hapticrrt_jax.contact import point_energy, to_world

PARAMS = {
    "w1": 0.03, "w2": 0.024, "wn": 0.03, "wo": 0.1, "D": 0.1, "shape": 0.05,
    "kx": 500.0, "ky": 5000.0, "kth": 50.0, "kc": 1000.0, "kc_th": 20.0,
    "k_max": 1e5, "k_min": 0.01, "d0": 0.0002, "x0": 0.0, "tol": 0.005,
}


def rest_poses(p):
    """Rest poses ``(2, 3)`` of the left and right neighbour."""
    x = 0.5 * (p["w2"] + p["wn"])
    zero = 0.0 * x
    return jnp.stack([jnp.stack([-x, zero, zero]), jnp.stack([x, zero, zero])])


def potential(z, u, p):
    zb, z1, z2 = z[0:3], z[3:6], z[6:9]
    kc = jnp.stack([p["kc"], p["kc"], p["kc_th"]])
    kn = jnp.stack([p["kx"], p["ky"], p["kth"]])
    rest = rest_poses(p)
    w_ctrl = 0.5 * jnp.sum(kc * (u - zb) ** 2)
    w_resist = 0.5 * jnp.sum(kn * (z1 - rest[0]) ** 2) + 0.5 * jnp.sum(kn * (z2 - rest[1]) ** 2)
    t = 2.0 ** (-0.5 * p["shape"])  # a superellipse's diagonal point, in semi-axes
    ab, an, hD, ao = 0.5 * p["w1"], 0.5 * p["wn"], 0.5 * p["D"], 0.5 * p["wo"]
    outer = jnp.stack([0.5 * p["w2"] + p["wn"] + ao, 0.0 * ao, 0.0 * ao])
    k = (p["k_min"], p["k_max"], p["d0"])
    w_contact = 0.0
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            c = to_world(jnp.stack([sx * t * ab, sy * t * hD]), zb)
            w_contact = (w_contact + point_energy(c, z1, an, hD, p["shape"], *k)
                         + point_energy(c, z2, an, hD, p["shape"], *k))
        for side in (-1.0, 1.0):  # the rest of the shelf: fixed blocks beyond the neighbours
            w_contact = w_contact + point_energy(c, side * outer, ao, hD, p["shape"], *k)
    for sy in (-1.0, 1.0):  # the neighbours' inner corners against the book
        w_contact = w_contact + point_energy(to_world(jnp.stack([t * an, sy * t * hD]), z1), zb, ab, hD,
                                             p["shape"], *k)
        w_contact = w_contact + point_energy(to_world(jnp.stack([-t * an, sy * t * hD]), z2), zb, ab, hD,
                                             p["shape"], *k)
    return w_ctrl + w_resist + w_contact


def make_task(name="book", **overrides):
    """The book task with some parameters replaced (plain data: a benchmark can sweep them)."""
    p = dict(PARAMS, **overrides)
    jp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in p.items()}
    D = p["D"]
    zb = jnp.array([p["x0"], -D - 0.01, 0.0])
    z0 = jnp.concatenate([zb, rest_poses(jp).ravel()])
    nan = np.nan
    return Task(
        potential,
        z0=z0,
        u0=zb,
        u_low=jnp.array([-0.08, -D - 0.03, -0.9]),
        u_high=jnp.array([0.08, 0.01, 0.9]),
        goal=Goal.around(z=[0.0, 0.0, 0.0] + [nan] * 6, z_tol=[0.01, p["tol"], 0.1] + [0.0] * 6,
                         u=[0.0, 0.0, 0.0], u_tol=[0.01, 0.01, 0.1]),
        params=jp,
        name=name,
        options={"epsilon": 0.5},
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
