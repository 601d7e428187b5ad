"""Inserting a book into a crowded shelf (paper Sec. VI, Eq. 16), top view.

The shelf's depth runs along +y; books stand side by side along x. Two
neighbouring books (superellipses of width ``wn`` and depth ``D``) rest with
their centres at ``(-(w2 + wn) / 2, 0)`` and ``((w2 + wn) / 2, 0)``: the slot
between them is ``w2`` wide, narrower than the book to insert (width ``w1``),
so it cannot go straight in. Each neighbour is held about its rest pose by a
spring ``K_i = diag(kx, ky, kth)`` (the books beyond it and the shelf's back).
The robot holds the book with an impedance ``Kc = diag(kc, kc, kc_th)`` about
the commanded pose ``u``. Potential (paper Eq. 16)::

    W = 1/2 (u - z_b)^T Kc (u - z_b) + sum_i 1/2 (z_i - z_i0)^T K_i (z_i - z_i0)
      + sum_j E_j

with four proxy contacts ``E_j`` (:func:`hapticrrt_jax.contact.proxy_energy`):
the book's two front corners against the left and the right neighbour, and
each neighbour's front inner corner against the book.

==============  =====  =====  ====================================================
symbol          shape  unit   meaning
==============  =====  =====  ====================================================
``z[0:3]``      (13,)  m,m,rad book pose z_b = (zx, zy, ztheta) of its centre;
                              zy = 0 is fully inserted
``z[3:6]``             m,m,rad left neighbour pose z_1
``z[6:9]``             m,m,rad right neighbour pose z_2
``z[9:13]``            rad    proxies: book front-left corner on z_1, book
                              front-right corner on z_2, z_1's corner on the
                              book, z_2's corner on the book
``u``           (3,)   m,m,rad commanded book pose (ux, uy, utheta)
``w1``          ()     m      0.03, book width (``big`` variant: 0.036)
``w2``          ()     m      0.024, slot width (6 mm short)
``wn``          ()     m      0.03, neighbour width
``D``           ()     m      0.1, depth of every book
``shape``       ()     1      0.2, superellipse exponent (square-ish corners,
                              rounded over ~7 % of each semi-axis)
``kx, ky, kth`` ()     N/m,   500, 5000, 5: the neighbours give way sideways,
                       N/m,   hardly backwards (the shelf's back), and tilt
                       N m    (per rad)
``kc, kc_th``   ()     N/m,   2000, 20: the gripper's impedance
                       N m
``k_max``       ()     N/m    20000; ``k_min`` 1 N/m; ``d0`` 0.0002 m
``x0``          ()     m      0.0, the book's initial x offset from the slot
``tol``         ()     m      0.005, goal tolerance on zy
==============  =====  =====  ====================================================

Start: the book straight (``theta = 0``) with its front face 10 mm in front of
the shelf (``zy = -D - 0.01``), at ``x = x0``; the neighbours at rest;
nothing in contact. Control box: ``ux`` in ``[-0.08, 0.08]`` m, ``uy`` in
``[-D - 0.03, 0.02]`` m, ``utheta`` in ``[-0.6, 0.6]`` rad.
Goal: fully inserted, ``|zy| <= tol``.

Planner setting: ``epsilon = 0.5 N`` (``options``): nothing touches at the
start, so the default derived from ``G(start)`` is meaningless.

Branches: *stuck* — pushing straight, the book's front face meets both
neighbours' front faces, ``zy`` plateaus near ``-D`` while ``W`` keeps rising
with the gripper's spring; *wedge-in* — the book tilted and one corner put
into the slot first, the neighbours pushed aside, ``zy`` reaches 0 and ``W``
falls after insertion. The successful force profile ``-Wu`` has the paper's
three phases: push aside (lateral force and torque), push forward (rising
forward force), slide in.

Variants (paper Table V): ``x-0.05``, ``x-0.025``, ``x0`` (default),
``x+0.025``, ``x+0.05`` (initial x offset, m) and ``big`` (``w1 = 0.036``).
"""

import jax.numpy as jnp
import numpy as np

from hapticrrt_jax import Goal, Task
from hapticrrt_jax.contact import closest_gamma, proxy_energy, to_world

PARAMS = {
    "w1": 0.03, "w2": 0.024, "wn": 0.03, "D": 0.1, "shape": 0.1,
    "kx": 500.0, "ky": 5000.0, "kth": 50.0, "kc": 2000.0, "kc_th": 20.0,
    "k_max": 20000.0, "k_min": 1.0, "d0": 0.0002, "x0": 0.0, "tol": 0.005,
}


def rest_poses(p):
    """Rest poses ``(2, 3)`` of the left and right neighbour."""
    x = 0.5 * (p["w2"] + p["wn"])
    return jnp.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]) * jnp.array([x, 0.0, 0.0])


def corners(p):
    """Body-frame contact corners: book front-left, front-right; z_1's and z_2's front inner corner."""
    h1, hn, hD = 0.5 * p["w1"], 0.5 * p["wn"], 0.5 * p["D"]
    return (jnp.stack([-h1, hD]), jnp.stack([h1, hD]), jnp.stack([hn, -hD]), jnp.stack([-hn, -hD]))


def potential(z, u, p):
    zb, z1, z2, g = z[0:3], z[3:6], z[6:9], z[9:13]
    kc = jnp.stack([p["kc"], p["kc"], p["kc_th"]])
    kn = jnp.stack([p["kx"], p["ky"], p["kth"]])
    rest = rest_poses(p)
    ctrl = 0.5 * jnp.sum(kc * (u - zb) ** 2)
    resist = 0.5 * jnp.sum(kn * (z1 - rest[0]) ** 2) + 0.5 * jnp.sum(kn * (z2 - rest[1]) ** 2)
    k = (p["k_min"], p["k_max"], p["d0"])
    hb = (0.5 * p["w1"], 0.5 * p["D"])
    hn = (0.5 * p["wn"], 0.5 * p["D"])
    cFL, cFR, c1, c2 = corners(p)
    e = (proxy_energy(to_world(cFL, zb), g[0], z1, *hn, p["shape"], *k)
         + proxy_energy(to_world(cFR, zb), g[1], z2, *hn, p["shape"], *k)
         + proxy_energy(to_world(c1, z1), g[2], zb, *hb, p["shape"], *k)
         + proxy_energy(to_world(c2, z2), g[3], zb, *hb, p["shape"], *k))
    return ctrl + resist + e


def make_task(name="book", **overrides):
    """The book task with some parameters replaced."""
    p = dict(PARAMS, **overrides)
    jp = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in p.items()}
    D = p["D"]
    zb = jnp.array([p["x0"], -D - 0.01, 0.0])
    rest = rest_poses(jp)
    hb = (0.5 * p["w1"], 0.5 * D)
    hn = (0.5 * p["wn"], 0.5 * D)
    cFL, cFR, c1, c2 = corners(jp)
    g = [closest_gamma(to_world(cFL, zb), rest[0], *hn, p["shape"]),
         closest_gamma(to_world(cFR, zb), rest[1], *hn, p["shape"]),
         closest_gamma(to_world(c1, rest[0]), zb, *hb, p["shape"]),
         closest_gamma(to_world(c2, rest[1]), zb, *hb, p["shape"])]
    z0 = jnp.concatenate([zb, rest[0], rest[1], jnp.asarray(g)])
    nan = np.nan
    return Task(
        potential,
        z0=z0,
        u0=zb,
        u_low=jnp.array([-0.08, -D - 0.03, -0.6]),
        u_high=jnp.array([0.08, 0.02, 0.6]),
        goal=Goal.around(z=[nan, 0.0] + [nan] * 11, z_tol=[0.0, p["tol"]] + [0.0] * 11),
        params=jp,
        name=name,
        options={"epsilon": 0.5},
        z_names=["book zx (m)", "book zy (m)", "book ztheta (rad)",
                 "left z1x (m)", "left z1y (m)", "left z1theta (rad)",
                 "right z2x (m)", "right z2y (m)", "right z2theta (rad)",
                 "proxy book FL on z1 (rad)", "proxy book FR on z2 (rad)",
                 "proxy z1 corner on book (rad)", "proxy z2 corner on book (rad)"],
        u_names=["ux (m)", "uy (m)", "utheta (rad)"],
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
