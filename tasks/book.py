"""Inserting a book into a crowded shelf (paper Sec. VI, Eq. 16), top view.

The shelf's depth runs along +y; books stand side by side along x. Two
neighbouring books (superellipses of width ``wn`` and depth ``D``) rest with
their centres at ``(-(w2 + wn) / 2, 0)`` and ``((w2 + wn) / 2, 0)``: the slot
between them is ``w2`` wide, narrower than the book to insert (width ``w1``),
so it cannot go straight in. Each neighbour is held about its rest pose by a
spring ``K_i = diag(kx, ky, kth)`` (the books beyond it and the shelf's back).
Beyond each neighbour a fixed block of width ``wo`` (the rest of the shelf)
keeps the book from going round the neighbours. The robot holds the book with
an impedance ``Kc = diag(kc, kc, kc_th)`` about the commanded pose ``u``.
Potential (paper Eq. 16)::

    W = 1/2 (u - z_b)^T Kc (u - z_b)                                   (W_ctrl)
      + sum_i 1/2 (z_i - z_i0)^T K_i (z_i - z_i0)                      (W_resist)
      + sum_j 1/2 k(d_j + onset) d_j^2                                 (W_contact)

``W_contact`` is body-body contact by face sampling
(:func:`hapticrrt_jax.contact.points_energy`, ``d_j`` the
:func:`~hapticrrt_jax.contact.surface_distance` of a sample point of one
body in another, ``k`` the tanh stiffness of Eq. 12): the book's front face
(``N_FRONT = 5`` points, both front corners included) and its two back
corners against each neighbour, its front face against each fixed block, and
each neighbour's inner face (``N_SIDE = 6`` points, its front and back inner
corners included) against the book: 36 pairs in one ``vmap``, no proxy
states. Why not the paper's proxies or corners alone: a flat face on a flat
face (the stuck push) and a face sliding along a corner (the wedge) both
need points *along* the faces; with the four corners only, two equal boxes
could pass through each other (an earlier draft of this task "solved" one
seed that way). Both directions are sampled, so for two convex bodies of
these sizes any overlap puts a sample of one inside the other.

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
                                neighbour
``D``           ()     m        0.1, depth of every book
``kx, ky, kth`` ()     N/m,     500, 5000, 50: the neighbours give way
                       N/m,     sideways (1.5 N to open the slot by 3 mm
                       N m/rad  each side), much less backwards (the shelf's
                                back), and tilt
``kc, kc_th``   ()     N/m,     1000, 20: the gripper's impedance (a 30 mm
                       N m/rad  lag of the set-point pushes with 30 N)
``k_max``       ()     N/m      1e5 per sample point
``k_min``       ()     N/m      0.01: the far-field stiffness, small enough
                                that the bodies hardly attract (< 2 mN at the
                                start)
``d0``          ()     m        0.0002, width of the tanh transition
``x0``          ()     m        0.0, the book's initial x offset from the slot
``tol``         ()     m        0.005, goal tolerance on zy
``SHAPE``       --     1        0.05 (module constant, ``make_task(shape=)``),
                                superellipse exponent of every body: nearly
                                square corners, so that a straight push meets
                                the neighbours' flat front faces and cannot
                                wedge them apart (with 0.1 on corner contacts
                                a straight push slid the neighbours aside: no
                                stuck branch). A Python number, so that
                                ``|x|^(2/shape)`` is an integer power (cheap
                                Hessians); hence not in ``params``.
``ONSET``       --     d0       4: contacts start ``4 d0 = 0.8 mm`` inside the
                                surface. With the default ``2 d0`` the
                                attracting band outside each point
                                (-0.004 k_max = -400 N/m) summed over the
                                points of a face reaching a flat face made a
                                spurious fold at first touch of the straight
                                push; with 4 d0 it is -7 N/m per point.
==============  =====  =======  ==================================================

Start: the book straight (``ztheta = 0``) with its front face 10 mm in front
of the shelf (``zy = -D - 0.01``), at ``zx = x0``; the neighbours at rest;
nothing in contact. Control box: ``ux`` in ``[-0.08, 0.08]`` m, ``uy`` in
``[-D - 0.03, 0.01]`` m, ``utheta`` in ``[-0.9, 0.9]`` rad (``make_task(u_theta_max=)``).
Geometry: the book's front face only fits into the unopened slot when
tilted by ``w1 cos(theta) < w2``, i.e. ``|theta| > 0.64 rad``.
Goal: fully inserted, ``|zy| <= tol``, the book within 0.1 rad of straight
and between the neighbours (``|zx| <= 0.01`` m), the gripper's set-point there
too (``|ux| <= 0.01``, ``|uy| <= 0.01``, ``|utheta| <= 0.1``; bounding ``u``
turns on the planner's goal bias).

Planner setting: ``epsilon = 0.5 N`` (``options``): nothing touches at the
start, so the default derived from ``G(start)`` (the bare gripper: G = 0)
does not measure contact work.

Branches: *stuck* — pushing straight, the book's front face meets both
neighbours' front faces, ``zy`` plateaus in front of the shelf (the
neighbours pushed back a few mm) while ``W`` keeps rising with the
gripper's spring; *wedge-in* — the book tilted so that one front corner
leads into the slot, its side pushes a neighbour aside, then it is
straightened and pushed in: ``zy`` reaches 0 and ``W`` falls to the squeeze
of the neighbours.

Variants (paper Table V): ``x-0.05``, ``x-0.025``, ``x0`` (default),
``x+0.025``, ``x+0.05`` (initial x offset, m) and ``big`` (``w1 = 0.036``).

Status (measured on a 2-core CPU, float64; tests/test_book.py):

* Both branches exist at the same control ``u = (0, -0.07, 0)``: *stuck*,
  continued from the start along the straight push (``zy = -0.096``, the
  neighbours pushed back 2.6 mm, ``W = 0.375 J`` and rising), and
  *wedge-in*, continued from the book placed in the slot with the
  neighbours 3 mm aside (``zy = -0.070``, ``W = 3.9 mJ``); continued on to
  ``u = 0`` the wedge-in branch reaches the goal (``W`` = the neighbours'
  squeeze, 4 mJ).
* HapticRRT does NOT reach the goal yet: 0 of 6 runs (variant ``x0``, seeds
  0-2, 3000-6000 nodes, epsilon 0.5 and 2 N, energy_scale default and
  0.02 J, goal_bias 0.05-0.2, max_steps 64 and 256; variant ``x+0.025``,
  seed 0, 3000 nodes: deepest zy -0.078). Its trees stay on one branch: the book
  tilted 0.6-0.8 rad with its leading front corner at most 27 mm past the
  neighbours' front (``zy <= -0.071``), one neighbour shoved up to 25 mm
  aside, jammed (W up to 3 J). From the deepest such node, rotating back or
  pushing straight to the goal both end at a haptic obstacle: the tree has
  not found the continuous transition from outside the slot to the
  wedge-in branch. 10-17 % of the extensions in contact end at the solver's
  step limit (SOLVER_LIMIT dead ends).
* A hand-made wedge path (shift to ux = -31 mm, tilt to -0.7 rad, push in
  while moving left and turning back to 0, then straight in; 9 vertices)
  gets the book to zy = -0.066 with the left neighbour 11 mm aside
  (W = 0.07 J), then the continuation stalls (SOLVER_LIMIT at the same
  control with 64 or 512 solver steps, with d0 0.2 or 0.4 mm, and with 21
  instead of 6 samples per face): a sharp-corner transition. With
  ``make_task(shape=1/12)`` or ``shape=0.1`` the same path reaches the goal,
  but the straight push then folds after 5 mm (u_y = -0.0945 / -0.0958, the
  rounder corners wedge the neighbours apart: the stuck branch's W only
  reaches 5 mJ against the wedge-in branch's 3 mJ); with ``shape=1/16`` the
  stuck branch reaches u_y = -0.076 but the hand path meets a haptic
  obstacle at the same place as with 0.05. HapticRRT with ``shape=1/12``,
  seed 0, 3000 nodes: no goal either (zy <= -0.077). Hence the default
  stays 0.05 (the paper's long stuck branch); the planner's failure is a
  search problem in a narrow corridor of the 3-D control space (the tree
  reaches the hand path's tilted entry, 80 % of its nodes are in contact at
  0.5 N steps) as much as a modelling one.
* Cost: planner compile 44-59 s, 3000 nodes in 135-160 s (target 2 s per
  solve: MISSED); import ~10 s (six variants, one compiled start check).
"""

import functools

import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Task
from hapticrrt_jax.contact import face_points, points_energy, points_to_world

PARAMS = {
    "w1": 0.03, "w2": 0.024, "wn": 0.03, "wo": 0.1, "D": 0.1,
    "kx": 500.0, "ky": 5000.0, "kth": 50.0, "kc": 1000.0, "kc_th": 20.0,
    "k_max": 1e5, "k_min": 0.01, "d0": 0.0002, "x0": 0.0, "tol": 0.005,
}

#: Superellipse exponent of every body (a Python number, see the module docstring).
SHAPE = 0.05
#: Contact onset, in units of ``d0`` (see :func:`hapticrrt_jax.contact.points_energy`).
ONSET = 4.0
#: Sample points: on the book's front face, on a neighbour's inner face.
N_FRONT, N_SIDE = 5, 6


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


def contact_pairs(z, p, shape=SHAPE):
    """Every contact pair as arrays: world points ``(P, 2)``, body poses ``(P, 3)``, semi-axes ``(P,)``, ``(P,)``.

    The book's front face (``N_FRONT`` points, both front corners included)
    and its two back corners against each neighbour; its front face against
    each fixed block; each neighbour's inner face (``N_SIDE`` points, its
    front and back inner corners included) against the book.
    """
    zb, z1, z2 = z[0:3], z[3:6], z[6:9]
    ab, an, hD, ao = 0.5 * p["w1"], 0.5 * p["wn"], 0.5 * p["D"], 0.5 * p["wo"]
    front = points_to_world(face_points(ab, hD, shape, N_FRONT, "+y"), zb)
    back = points_to_world(face_points(ab, hD, shape, 2, "-y"), zb)
    book = jnp.concatenate([front, back])
    left = points_to_world(face_points(an, hD, shape, N_SIDE, "+x"), z1)
    right = points_to_world(face_points(an, hD, shape, N_SIDE, "-x"), z2)
    blocks = block_poses(p)
    nb, nf = book.shape[0], front.shape[0]

    def rep(pose, n):
        return jnp.broadcast_to(pose, (n, 3))

    pts = jnp.concatenate([book, book, front, front, left, right])
    poses = jnp.concatenate([rep(z1, nb), rep(z2, nb), rep(blocks[0], nf), rep(blocks[1], nf),
                             rep(zb, 2 * N_SIDE)])
    a1 = jnp.concatenate([jnp.full(2 * nb, an), jnp.full(2 * nf, ao), jnp.full(2 * N_SIDE, ab)])
    return pts, poses, a1, jnp.full(pts.shape[0], hD)


def potential_for(shape=SHAPE):
    """The potential ``W(z, u, params)`` for superellipse exponent ``shape`` (one function object per value,
    however it is passed, so that every task with that value shares one compiled planner)."""
    return _potential_for(float(shape))


@functools.cache
def _potential_for(shape):
    def potential(z, u, p):
        zb, z1, z2 = z[0:3], z[3:6], z[6:9]
        kc = jnp.stack([p["kc"], p["kc"], p["kc_th"]])
        kn = jnp.stack([p["kx"], p["ky"], p["kth"]])
        rest = rest_poses(p)
        w_ctrl = 0.5 * jnp.sum(kc * (u - zb) ** 2)
        w_resist = 0.5 * jnp.sum(kn * (z1 - rest[0]) ** 2) + 0.5 * jnp.sum(kn * (z2 - rest[1]) ** 2)
        pts, poses, a1, a2 = contact_pairs(z, p, shape)
        w_contact = points_energy(pts, poses, a1, a2, shape, p["k_min"], p["k_max"], p["d0"],
                                  onset=ONSET * p["d0"])
        return w_ctrl + w_resist + w_contact

    potential.__name__ = potential.__qualname__ = "book_potential"
    return potential


potential = potential_for(SHAPE)


def make_task(name="book", shape=SHAPE, u_theta_max=0.9, **overrides):
    """The book task with some parameters replaced (plain data: a benchmark can sweep them).

    ``shape`` (the superellipse exponent) and ``u_theta_max`` (rad, the
    control box's tilt) are keywords of their own: ``shape`` is compiled in
    (one program per value), the box is not a parameter of ``W``.
    """
    p = dict(PARAMS, **overrides)
    unknown = set(p) - set(PARAMS)
    if unknown:
        raise ValueError(f"unknown book parameter(s) {sorted(unknown)}; known: {sorted(PARAMS)}")
    jp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in p.items()}
    D = p["D"]
    zb = jnp.array([p["x0"], -D - 0.01, 0.0])
    z0 = jnp.concatenate([zb, rest_poses(jp).ravel()])
    nan = np.nan
    return Task(
        potential_for(shape),
        z0=z0,
        u0=zb,
        u_low=jnp.array([-0.08, -D - 0.03, -u_theta_max]),
        u_high=jnp.array([0.08, 0.01, u_theta_max]),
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
