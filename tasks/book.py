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
another corner, on exact geometry. Why not the paper's superellipses (the
model of an earlier version of this file, measured): a superellipse's corner
rounding grows with its semi-axes, so on a 30 x 100 mm book its front face
bulges near the corners unless the exponent is tiny (0.1: the straight push
slid the neighbours aside, no stuck branch; 0.05: a stuck branch, but points
sampled along the faces made a bump wherever a corner passed one, and the
wedge path folded there; HapticRRT solved 0 of 7 runs). Why not corners
alone on superellipses: their first-order distance is wrong deep inside, and
two equal boxes passed through each other.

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
                                (the book's centre, this file's model until
                                2026-12-17) a tilt of 0.64 rad swings it
                                30 mm sideways, onto a neighbour.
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

Planner settings (``options``): ``epsilon = 2 N``: nothing touches at the
start, so the default derived from ``G(start)`` (the bare gripper: G = 0)
does not measure contact work. With 0.5 N no run reached the goal (seed 0,
3000 and 10000 nodes); with 2 N seed 1 does, in 859 nodes.
``z_weight = 8``: the planner's state term (see ``hapticrrt_jax.plan``), so
that nodes whose book pose is unusual for their control get extended too
(1 until 2026-12-20; the measurements below, at the end of Status), over
``z_dims = [0, 1, 2, 3, 6]``: the book's pose and each neighbour's ``x``
(how far it was pushed aside), not the neighbours' ``y`` and tilt, which
the shelf's back holds (the book's pose alone, ``branch_z``, until
2026-12-20).
``force_limit = (15 N, 15 N, 1.2 N m)``: the robot pushes no harder than
that (a node beyond it is a dead end). The wedge-in paths found without a
limit pushed with at most 6 / 11 N and 1.1 N m; the trees that failed
spent their nodes on a jam that takes 45-80 N (the book tilted against a
neighbour's front face and a fixed block, the neighbour shoved 29 mm
aside and 10 mm back). The paper's experiments failed where "the book was
pushed too hard, causing deformation and slippage".
``batch = 8`` extensions per iteration (the default is 32): an iteration
lasts as long as its slowest lane's solve, and a tree grown in smaller
batches picks each node knowing more of the tree. Measured (x0, seeds 0-9,
5000 nodes, one process on an idle 2-core machine, 2026-12-18): B = 16
9/10, 21.1 s median; **B = 8 10/10, 11.0 s (5.4-23.1), 1470 nodes**; B = 4
10/10, 15.6 s, 2520 nodes. B = 32: 9/10, 36.4 s (2026-12-17, two
benchmarks sharing the cores; alone on 2026-12-18, seeds 0-4: 15.3-39.7 s,
seed 2 unsolved). ``lanes = "map"``: the 8 extensions of an iteration run
one after another inside the compiled loop instead of as one ``vmap``
(:class:`hapticrrt_jax._planner.Settings`). A lane takes 11.7 ODE steps on
average and the slowest of each 8 takes 37, which under ``vmap`` every lane
pays for; ``map`` ran the same seeds' plans 2.2x faster (x0, seeds 0-4:
median 9.6 -> 4.4 s, the same paths on four of them). ``max_nodes = 5000``:
the node budget of the measurements below, and so of ``hapticrrt plan
book`` (x0 needs 833-4233 nodes over seeds 0-9; 1000, the planner's
default, would leave 7 of 10 unsolved).

Branches: *stuck* — pushing straight, the book's front face meets both
neighbours' front faces, ``zy`` plateaus in front of the shelf (the
neighbours pushed back a few mm) while ``W`` keeps rising with the
gripper's spring; *wedge-in* — the book tilted so that one front corner
leads into the slot, its side pushes a neighbour aside, then it is
straightened and pushed in: ``zy`` reaches 0 and ``W`` falls to the squeeze
of the neighbours.

Variants (paper Table V): ``x-0.05``, ``x-0.025``, ``x0`` (default),
``x+0.025``, ``x+0.05`` (initial x offset, m) and ``big`` (``w1 = 0.036``).

Status (measured 2026-12-17 on a 2-core CPU, float64; tests/test_book.py):

* Both branches exist at the same control ``u = p(0, -0.07, 0)``: *stuck*,
  continued from the start along the straight push (``zy = -0.097``, the
  neighbours pushed back 2.7 mm, ``W = 0.40 J`` and rising), and *wedge-in*,
  continued from the book placed in the slot with the neighbours 3 mm
  aside (``zy = -0.070``, ``W`` 98x lower); continued on to ``u = p(0)`` the
  wedge-in branch reaches the goal (``W`` = the neighbours' squeeze).
* HapticRRT with this file's settings, 5000 nodes, seeds 0-9
  (``hapticrrt bench --tasks book:x-0.05,...,book:big --budget 5000``,
  2026-12-18, ``lanes = "map"``, the machine idle but for ~20 s of
  tests): **59 of 60 runs reach the goal** (10/10 for every variant
  but big, 9/10; the target, 9 of 10 each: met). Run to the goal, medians (min-max): x-0.05 7.9 s
  (3.1-15.1), x-0.025 10.1 s (5.4-15.8), x0 5.1 s (3.2-15.2), x+0.025
  10.4 s (1.2-20.0), x+0.05 5.9 s (0.9-10.4), big 8.4 s (2.4-14.8); nodes
  medians 1453-2813; haptic distance medians 22.8-35.2 (paper: 35.78).
  Before, under ``vmap`` (the same day, test runs sharing the cores part
  of the time): 60 of 60, medians 12.1-22.7 s. With ``batch = 32`` (until
  2026-12-18): x0 and x+0.025 9/10, the others 10/10, medians 28-44 s. The path of ``x0`` seed 2 (1173 nodes) tilts the
  book 0.34 rad, shoves a neighbour aside with up to 9 N, pushes it 40 mm
  deeper with a rising forward force (2.5 N), then slides in and
  straightens: the paper's three force phases (tested). The B = 8 paths
  push more gently than the B = 32 ones (forward forces 2.2-3.7 N at their
  peak on x0 seeds 0-4 and x-0.05 seeds 0, 3, 8, against 6.4 N on the
  earlier x+0.025 seed 3 path).
* How it got there (3000 nodes, seeds 0-9, variant ``x0`` unless said):
  until 2026-12-17 this task had ``c = 0``, no force limit and no state
  term: x0 1/10, x+0.025 3/10, x-0.05 3/10, x-0.025 1/10, x+0.05 0/10,
  big 0/10. The force limit alone (20 N, 20 N, 1.5 N m): 3/10. ``c = D/2``
  alone: 0/10 (the trees jam at 45-60 N). Both, (20, 20, 1.5): 5/10;
  (15, 15, 1.2): 7/10; 5000 nodes: x0 8/10, x+0.025 8/10, x-0.025 7/10,
  x-0.05 5/10, x+0.05 9/10, big 8/10. The failing trees then jammed within
  the limit (the book tilted 0.8-0.9 rad, its front on the left
  neighbour's face, ``zy`` about -0.067). Adding the planner's state term
  ``z_weight = 1`` (a Voronoi bias over the book's pose) grows the second
  branch under controls the jam already covers: the numbers above. Worse:
  ``goal_connect = 0.1`` (5/10 with the limit), ``u_theta_max = 0.78``
  (2/10), a 10 N limit (x0 seed 1 still failed). Nodes past the limit are
  about a third to a half of each tree (dead ends); not inserting them
  grows the same trees but runs out of time instead of nodes.
* Tried before, with ``c = 0`` and no limit, none of which cured the jam:
  epsilon 4 N, goal_bias 0.2, u_theta_max 0.75 or 0.65, energy_scale 0.1 or
  0.02 J, 8000 nodes, blocks that move with the neighbours or that stop
  them, the state term ``z_weight = 1`` (x0 1/10, x+0.025 0/7), ``batch = 2``
  (x0 1/10; 300-node trees: 1 of 30), ``goal_connect = 0.1`` (0/5).
* Cost: planner compile 10.9 s cold (B = 8, ``map``; 10.0 s under
  ``vmap``; 12.8 s at B = 32 with two benchmarks sharing the cores), 3.5-3.7
  s from the persistent cache; the target of 2 s per solve is MISSED
  (medians 5.1-10.4 s). After the extension got faster (no YNNPACK dots,
  an unrolled Cholesky, the stored obstacle margin; 2026-12-18, night,
  ``hapticrrt bench --tasks book:x-0.05,...,book:big --budget 5000``):
  59 of 60, medians x-0.05 4.6 s, x-0.025 6.4 s, x0 3.4 s, x+0.025 7.0 s,
  x+0.05 3.8 s, big 5.5 s (big 9/10); compile 12.7 s cold: still MISSED.
  With ``stall_rejections = 8`` (an extension creeping into a fold stops
  after 8 steps rejected for an indefinite ``Wzz`` instead of taking all 64;
  they were ~20 % of the ODE steps) and two cheaper obstacle events
  (2026-12-18, evening, the same command): 59 of 60, medians x-0.05 3.5 s,
  x-0.025 4.3 s, x0 2.8 s, x+0.025 5.1 s, x+0.05 3.0 s, big 4.2 s, the
  same node medians; compile 13.2 s cold: still MISSED (x0 1.4x over).
  ``phi_tol = 1e-5`` (an extension's haptic distance held to ``1e-5
  epsilon`` in the step-size control, the accuracy ``rtol`` gives ``z``,
  instead of ``atol = 1e-8`` N, which set the step size on contact edges)
  with ``stall_rejections = 16`` (at 8 the larger steps made 14 of 832
  edges false dead ends): x0 seed 0's edges 9200 -> 6654 ODE steps,
  statuses as before against a reference solved at ``rtol = 1e-8``. Both
  in one process, alternating, x0 seeds 0-29: 29/30 -> 28/30, nodes mean
  2207 -> 2370, time per node -23 %, summed run time -17 %; seeds 0-9 drew
  larger trees (1453 -> 2109 nodes median) and got slower (3.54 -> 3.86 s).
  The same ``hapticrrt bench`` afterwards: **60 of 60** (big 10/10), medians
  x-0.05 2.8 s, x-0.025 4.2 s, x0 3.0 s, x+0.025 4.2 s, x+0.05 2.0 s, big
  3.3 s; compile 13.0 s cold; 2 s still MISSED (x0 1.5x over).
  Tried and not kept: ``rtol = 1e-4`` (x0 seed 9's planned path jumped a
  fold and did not execute).
  ``domain_radius = 0.1`` (dynamic-domain sampling, 2026-12-20): after a
  node's first dead-end child, 86-93 % of its later children had been dead
  ends too (x0 seeds 0, 1, 3; 21-39 % of each tree), the node nearest to a
  region behind the force limit drawing every sample there. Now a node
  whose extension failed keeps only a ball of radius 0.1 (the search's
  distance) as its sampling domain. In one process, alternating, x0 seeds
  0-29: 28/30 -> **30/30**, nodes mean 2370 -> 1468, dead ends 35 % -> 6 %,
  summed run time -31 %. ``hapticrrt bench`` afterwards: 60 of 60, medians
  x-0.05 1.7 s, x-0.025 2.5 s, **x0 1.5 s**, x+0.025 2.0 s, x+0.05 1.7 s,
  big 2.4 s: x0's 2 s target MET, three variants above it.
  ``max_length = 0.27`` (2026-12-20; 15 % of the box diagonal, three times
  the planner's default of 0.0906, in the units of ``u``, whose diagonal the
  tilt's 1.8 rad dominates): longer extensions. In one process, alternating,
  x0 seeds 0-29: 30/30 both, nodes mean 1468 -> 818, summed run time 70.4 ->
  49.8 s (-29 %), haptic distance median 26.9 -> 26.7, dead ends 5.6 % ->
  7.9 %. The same way: 0.18 -16 %, 0.45 -27 % (haptic distance 29.9), 0.9
  -13 %; ``epsilon = 3 N`` -7 % alone, -33 % with 0.18 and -37 % with 0.45
  (haptic distance 30.0 and 33.0): not kept. ``hapticrrt bench`` afterwards
  (benchmarks/README.md, "Longer extensions"): 60 of 60; x0 2.14 s median
  in a slow phase of the machine (2.7 ms per node) and 1.29 s (the same
  trees, 765.5 nodes median) 20 minutes later: 2 s met in one run of two;
  the other variants 1.0-3.4 s in the slow run.
  ``z_weight = 8`` (2026-12-20, late; the state term 8 times as heavy as
  before): the nearest node is then chosen mostly by how far its book pose
  is from a random pose in the tree's bounding box, so the nodes that got
  furthest (deepest, most tilted, furthest aside) get extended more. In one
  process, alternating, x0 seeds 20-59: 40/40 both, nodes mean 1009 -> 686,
  summed run time 74.3 -> 51.0 s (-31 %), haptic distance median 31.0 ->
  18.3 (-41 %); ``z_weight = 4`` the same (679 nodes, 51.0 s, 16.9), 16 the
  same as 8 (x0 seeds 0-29: 536 against 537 nodes mean). The other
  variants, seeds 0-9, 1 -> 8: all 10/10 both; summed run time x-0.05 24.7
  -> 20.4 s, x-0.025 20.3 -> 13.1, x+0.025 9.7 -> 17.0, x+0.05 20.9 -> 18.1,
  big 23.6 -> 27.3 (together -3 %); haptic distance medians 31.0 -> 18.4,
  29.1 -> 18.8, 25.0 -> 14.0, 30.8 -> 14.7, 34.0 -> 27.3. The clip is not
  helped by the state term (clothespin5 seeds 0-29: 257 nodes mean at its
  ``z_weight = 0``, 1902 at 1, 886 at 4). ``hapticrrt bench`` afterwards
  (benchmarks/README.md, "The book's state term"): 60 of 60, medians
  x-0.05 1.36 s, x-0.025 1.12 s, **x0 0.62 s**, x+0.025 1.43 s, x+0.05
  1.46 s, big 3.20 s; compile 14.0 s cold. The 2 s target: met on x0 and
  four more variants, missed on big.
  ``z_dims = [0, 1, 2, 3, 6]`` (the same evening): the state term over the
  book's pose and both neighbours' ``x`` instead of the book's pose alone.
  In one process, alternating, x0 seeds 0-29: 30/30 both, nodes mean 537
  -> 360, summed run time 31.3 -> 19.1 s (-39 %), haptic distance median
  18.0 -> 12.6; all nine coordinates of ``z``: 24/30, 2554 nodes mean. The
  other variants, seeds 0-9: x-0.05 17.5 -> 8.9 s summed (852 -> 396 nodes
  mean), x-0.025 14.3 -> 6.2 s, x+0.025 17.8 -> 7.3 s, x+0.05 14.0 -> 5.5
  s, big 27.1 -> 14.3 s, all 10/10 both; haptic distance medians within
  -15 % to +9 %. ``hapticrrt bench`` afterwards: 60 of 60, medians x-0.05
  0.66 s, x-0.025 0.35 s, **x0 0.43 s**, x+0.025 0.53 s, x+0.05 0.43 s, big
  1.70 s: the 2 s target met on every variant; compile 12.6-17.2 s cold in
  three runs (15 s: met in one).
"""

import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Task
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
    jp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in p.items()}
    D = p["D"]
    zb = jnp.array([p["x0"], -D - 0.01, 0.0])
    z0 = jnp.concatenate([zb, rest_poses(jp).ravel()])
    c = p["c"]
    nan = np.nan
    return Task(
        potential,
        z0=z0,
        u0=zb + jnp.array([0.0, c, 0.0]),
        u_low=jnp.array([-0.08, -D - 0.03 + c, -u_theta_max]),
        u_high=jnp.array([0.08, 0.01 + c, u_theta_max]),
        goal=Goal.around(z=[0.0, 0.0, 0.0] + [nan] * 6, z_tol=[0.01, p["tol"], 0.1] + [0.0] * 6,
                         u=[0.0, c, 0.0], u_tol=[0.01, 0.01, 0.1]),
        params=jp,
        name=name,
        options={"epsilon": 2.0, "goal_steer": 0.0, "max_length": 0.27, "force_limit": [15.0, 15.0, 1.2], "z_weight": 8.0, "batch": 8,
                 "lanes": "map", "max_nodes": 5000, "stall_rejections": 16,
                 "phi_tol": 1e-5, "domain_radius": 0.1, "z_dims": [0, 1, 2, 3, 6]},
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
