"""Building blocks for contact potentials: superellipses, a tanh stiffness, rigid transforms.

Every function is written in ``jax.numpy`` so that a potential built from them
is differentiated by ``jax.grad`` / ``jax.hessian`` like any other. Units:
lengths in metres, angles in radians, stiffnesses in N/m (energies in J).

Naming: the superellipse exponent is ``shape`` (the paper's ``varepsilon`` in
Eq. 10-11), never ``epsilon`` (the planner's haptic step).

Powers of ``|x|`` are taken as ``(x^2)^(p/2)`` through :func:`safe_pow`, whose
value and first two derivatives are finite at ``x = 0`` for ``p >= 2`` (the
box-like superellipses, ``shape <= 1``, that contact models use).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def safe_pow(s, q):
    """``s^q`` for ``s >= 0`` with a gradient of 0 (not NaN) at ``s = 0``.

    Uses the double-``where`` idiom so that the unused branch never produces
    NaN in reverse mode. For ``q == 1`` (a Python number) it is ``s`` itself,
    whose derivative at 0 is 1, not 0. For a Python integer ``q >= 2`` (or a
    float within 1e-9 of one) it is an integer power, i.e. multiplications:
    a superellipse with a Python-number ``shape`` such that ``1 / shape`` is
    an integer (0.05, 0.1, 0.2, 0.5, 1) then costs no ``exp``/``log`` for its
    ``|x|^(2/shape)`` terms, which dominate a many-contact Hessian's run time.
    """
    if isinstance(q, (int, float)):
        if q == 1:
            return s
        n = round(q)
        if n >= 2 and abs(q - n) < 1e-9:
            # integer power: repeated multiplication (no exp/log), exact and smooth at 0
            return jnp.where(s > 0, s, 0.0) ** n
    pos = s > 0
    return jnp.where(pos, jnp.where(pos, s, 1.0) ** q, 0.0)


def rotation(theta):
    """2-D rotation matrix ``R(theta)``, shape ``(2, 2)``."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s], [s, c]])


def to_body(p, pose):
    """World point ``p (2,)`` in the frame of a body at ``pose = (x, y, theta)``."""
    pose = jnp.asarray(pose)
    return rotation(pose[2]).T @ (jnp.asarray(p) - pose[:2])


def to_world(q, pose):
    """Body-frame point ``q (2,)`` of a body at ``pose = (x, y, theta)`` in the world."""
    pose = jnp.asarray(pose)
    return rotation(pose[2]) @ jnp.asarray(q) + pose[:2]


def inside_outside(q, a1, a2, shape):
    """Inside-outside function of paper Eq. (11) at body-frame point ``q (2,)``.

    ``F = (|x|/a1)^(2/shape) + (|y|/a2)^(2/shape) - 1``: negative inside,
    zero on the surface, positive outside. Dimensionless; grows like
    ``(r/a)^(2/shape)`` far away, which is why contacts use
    :func:`surface_distance` instead.
    """
    q = jnp.asarray(q)
    e = 1.0 / shape
    return safe_pow((q[0] / a1) ** 2, e) + safe_pow((q[1] / a2) ** 2, e) - 1.0


def gauge(q, a1, a2, shape):
    """``lam = (F + 1)^(shape / 2)``: 1 on the surface, homogeneous of degree 1 (a norm)."""
    return safe_pow(inside_outside(q, a1, a2, shape) + 1.0, 0.5 * shape)


def radial_distance(q, a1, a2, shape):
    """Signed distance (m) from ``q`` to the surface along the ray from the centre.

    With ``lam = (F + 1)^(shape / 2)``, ``q / lam`` is the surface point on the
    ray through ``q`` (``F`` is homogeneous of degree ``2 / shape``), so
    ``d = |q| (1 - 1 / lam)``: positive outside, negative inside, equal to the
    Euclidean distance for a circle and well scaled for any size and shape.
    Smooth except at the centre itself (deep inside any contact).
    """
    q = jnp.asarray(q)
    lam = gauge(q, a1, a2, shape)
    r = safe_pow(jnp.sum(q * q), 0.5)
    return jnp.where(lam > 0, r - r / jnp.where(lam > 0, lam, 1.0), -jnp.sqrt(a1 * a2))


def surface_distance(q, a1, a2, shape):
    """Signed distance (m) from body-frame ``q`` to the surface, to first order: ``(lam - 1) / |grad lam|``.

    ``lam`` is :func:`gauge`. Near the surface this is the Euclidean distance
    up to second-order terms for every size, aspect ratio and shape (unlike
    :func:`radial_distance`, which overestimates it by up to the aspect ratio
    beside a thin body's long face); far away it grows like the distance;
    inside it is negative. ``|grad lam|`` is written in closed form (it is
    part of the definition of ``d``, so a potential's Hessian needs only
    second derivatives) and regularised by ``1e-3 / max(a1, a2)``, so that
    the centre, where ``grad lam`` is undefined, stays finite (``d`` is
    about ``-1000 max(a1, a2)`` there, deep inside any contact).
    """
    q = jnp.asarray(q)
    e = 1.0 / shape
    X, Y = (q[0] / a1) ** 2, (q[1] / a2) ** 2
    S = safe_pow(X, e) + safe_pow(Y, e)
    lam = safe_pow(S, 0.5 * shape)
    # |grad lam|^2 = S^(shape - 2) (X^(2e-1) / a1^2 + Y^(2e-1) / a2^2), X = (x/a1)^2
    T = safe_pow(X, 2.0 * e - 1.0) / a1**2 + safe_pow(Y, 2.0 * e - 1.0) / a2**2
    tiny = 1e-30
    Ss = jnp.where(S > tiny, S, tiny)
    c = 1e-3 / jnp.maximum(a1, a2)
    # S^(shape - 2) = lam^2 / S^2: one power per point instead of two
    lam_s = jnp.where(S > tiny, lam, tiny ** (0.5 * shape))
    return (lam - 1.0) / jnp.sqrt(T * (lam_s / Ss) ** 2 + c * c)


def surface_point(alpha, a1, a2, shape):
    """Surface point (body frame) on the ray at polar angle ``alpha`` from the centre.

    ``rho(alpha) = (|cos a / a1|^(2/shape) + |sin a / a2|^(2/shape))^(-shape/2)``:
    unlike the classic ``(a1 sgn(cos) |cos|^shape, ...)`` parametrisation, whose
    derivative is infinite at the middle of each side when ``shape < 1``, this
    one has finite first and second derivatives for ``shape <= 1``. Use it for
    proxy contact points kept as internal states.
    """
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    e = 1.0 / shape
    rho = safe_pow(safe_pow((c / a1) ** 2, e) + safe_pow((s / a2) ** 2, e), -0.5 * shape)
    return jnp.stack([rho * c, rho * s])


def tanh_stiffness(d, k_min, k_max, d0):
    """Contact stiffness of paper Eq. (12): ``k_min + (1 - tanh(d / d0)) / 2 * k_max``.

    ``d`` is a signed distance (m, positive = separated), ``d0`` the transition
    width (m), ``k_min``, ``k_max`` in N/m (``k_max >> k_min``). Note the
    penalty ``k(g) g^2 / 2`` built from it is not convex for ``g / d0`` between
    about 0.4 and 1.8; :func:`proxy_energy` shifts its argument by an onset
    to avoid that.
    """
    return k_min + 0.5 * (1.0 - jnp.tanh(d / d0)) * k_max


def proxy_point(gamma, pose, a1, a2, shape):
    """World position of the proxy with parameter ``gamma`` (rad) on a body at ``pose``.

    ``gamma`` is the polar angle, in the body frame, of the surface point
    :func:`surface_point`; a proxy of paper Eq. (14) is such a point kept as
    an internal state in ``z``.
    """
    return to_world(surface_point(gamma, a1, a2, shape), pose)


def proxy_energy(c, gamma, pose, a1, a2, shape, k_min, k_max, d0, onset=None):
    """Contact energy (J) of point ``c`` against a superellipse through its proxy ``gamma``.

    ``1/2 k(d) |c - p(gamma)|^2`` (the summand of paper Eq. 15-16), with
    ``p`` the proxy's surface point and ``d`` the :func:`surface_distance` of
    ``c`` (m, negative inside), which does not depend on ``gamma``.

    Put ``gamma`` into ``z``: then ``dW/dgamma = k(d) (p - c) . dp/dgamma``
    (``k >= k_min > 0``), so at every equilibrium ``p(gamma)`` is a
    stationary point of the distance to ``c`` (Eq. 14): the closest point,
    tracked continuously by the planner, with exact first and second
    derivatives from ``jax.hessian`` and no inner solver. Its curvature in
    ``gamma`` is ``k |dp/dgamma|^2 (1 + kappa delta)`` (``kappa`` the surface
    curvature, ``delta`` the signed distance): positive outside, and inside as
    long as the penetration stays below the radius of curvature, which is why
    contacts keep ``shape`` away from 0 (sharp corners).

    The stiffness is evaluated at ``d + onset`` (default ``onset = 2 d0``):
    with ``onset = 0`` (Eq. 12 as printed) half of ``k_max`` acts already at
    the surface, and the penalty ``1/2 k(d) d^2`` then has a curvature of
    ``-0.16 k_max`` just outside it (an attracting "sticky" band: an
    impedance-controlled finger snaps into contact, a spurious fold). With
    ``onset = 2 d0`` the penalty is convex inside and its curvature outside
    is never below ``-0.004 k_max``; ``k`` reaches ``k_max / 2`` at a
    penetration of ``2 d0``. Measured on a 1-D grid, see ``tests/test_contact.py``.

    ``c`` (2,) world point (m); ``pose`` (3,) the body's ``(x, y, theta)``;
    ``a1``, ``a2`` semi-axes (m); ``k_min``, ``k_max`` (N/m); ``d0``,
    ``onset`` (m).
    """
    q = to_body(c, pose)
    d = surface_distance(q, a1, a2, shape)
    p = surface_point(gamma, a1, a2, shape)
    onset = 2.0 * d0 if onset is None else onset
    return 0.5 * tanh_stiffness(d + onset, k_min, k_max, d0) * jnp.sum((q - p) ** 2)


def point_energy(c, pose, a1, a2, shape, k_min, k_max, d0, onset=None):
    """Contact energy (J) of point ``c`` against a superellipse, without a proxy state.

    ``1/2 k(d + onset) d^2`` with ``d`` the :func:`surface_distance` of ``c``
    (m, negative inside): :func:`proxy_energy` with the proxy already at the
    closest point, to first order in the distance. It adds no state to ``z``
    (a 13-state potential with four proxies becomes a 9-state one), at the
    price of a normal that is the gradient of the inside-outside function
    rather than the exact closest-point normal (the same at the surface).
    ``onset`` as in :func:`proxy_energy` (default ``2 d0``: convex inside,
    curvature outside never below ``-0.004 k_max``). Arguments as there.
    """
    return penalty(surface_distance(to_body(c, pose), a1, a2, shape), k_min, k_max, d0, onset)


def penalty(d, k_min, k_max, d0, onset=None):
    """Contact energy (J) ``1/2 k(d + onset) d^2`` of a signed distance ``d`` (m, negative inside).

    ``k`` is :func:`tanh_stiffness`; ``onset`` defaults to ``2 d0`` (see
    :func:`proxy_energy` for why an onset at all). The summand of
    :func:`point_energy` and :func:`rounded_box_energy`.

    Choosing the onset (measured on a 1-D grid, ``tests/test_contact.py``):
    with ``2 d0`` the penalty is convex inside and its curvature outside is
    never below ``-0.004 k_max`` (an attracting band); with ``4 d0`` the band
    is ``-7e-5 k_max``, but the penalty turns concave inside at a depth of
    ``4.6 d0``, where one contact pushes with ``7.3 k_max d0``: a larger
    onset is only sound while every contact force stays below that.
    """
    onset = 2.0 * d0 if onset is None else onset
    return 0.5 * tanh_stiffness(d + onset, k_min, k_max, d0) * d * d


def closest_gamma(c, pose, a1, a2, shape, n=2048):
    """Proxy parameter (rad, a scalar array) of the surface point closest to ``c``, for start states.

    A dense search over ``n`` parameters (accurate to ``pi / n``); a Task
    refines it with Newton when it projects its start onto the manifold.
    Not differentiable (use the proxy state for that). Compiled once per
    ``n``; usable inside ``jit`` (compute a whole start state in one program).
    """
    return _closest_gamma(c, pose, a1, a2, shape, n)


@functools.partial(jax.jit, static_argnums=5)
def _closest_gamma(c, pose, a1, a2, shape, n):
    g = jnp.linspace(-jnp.pi, jnp.pi, n, endpoint=False)
    pts = jax.vmap(lambda a: surface_point(a, a1, a2, shape))(g)
    return g[jnp.argmin(jnp.sum((pts - to_body(c, pose)) ** 2, axis=1))]


_FACES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0)}


def face_points(a1, a2, shape, n, face):
    """``n`` points ``(n, 2)`` (body frame, m) along one face of a superellipse, on its surface.

    ``face`` is ``"+x"``, ``"-x"``, ``"+y"`` or ``"-y"``: the side whose
    outward normal is that axis. The points are spaced evenly along the
    bounding box's side, from corner to corner (both included, ``n >= 2``),
    and moved onto the surface along the ray from the centre (``q / gauge(q)``),
    so that the first and last are the body's corners on its diagonals.
    Contact between two bodies is then the sum of :func:`point_energy` of one
    body's face points against the other (:func:`points_energy`), in both
    directions: a flat face pressed on a flat face pushes along their common
    normal, which corner points alone do not see.
    """
    if face not in _FACES:
        raise ValueError(f"face must be one of {sorted(_FACES)}, got {face!r}")
    if int(n) < 2:
        raise ValueError(f"a face needs n >= 2 points, got {n}")
    axis, sign = _FACES[face]
    s = jnp.linspace(-1.0, 1.0, int(n))
    if axis == 0:
        q = jnp.stack([sign * a1 * jnp.ones_like(s), s * a2], axis=1)
    else:
        q = jnp.stack([s * a1, sign * a2 * jnp.ones_like(s)], axis=1)
    lam = jax.vmap(lambda p: gauge(p, a1, a2, shape))(q)
    return q / lam[:, None]


def points_to_world(q, pose):
    """Body-frame points ``q (P, 2)`` of a body at ``pose = (x, y, theta)`` in the world, ``(P, 2)``."""
    pose = jnp.asarray(pose)
    return jnp.asarray(q) @ rotation(pose[2]).T + pose[:2]


def points_energy(c, poses, a1, a2, shape, k_min, k_max, d0, onset=None):
    """Total contact energy (J) of world points ``c (P, 2)`` against superellipses, one per point.

    The sum of :func:`point_energy` over ``P`` pairs: point ``c[i]`` against
    the body at ``poses[i]`` (``(P, 3)``, or one ``(3,)`` pose for all) with
    semi-axes ``a1[i]``, ``a2[i]`` (arrays ``(P,)`` or scalars). Evaluated as
    one ``vmap``, so a potential with hundreds of contact pairs compiles as
    fast as one with a single pair (a Python loop over pairs would unroll
    them all into its Hessian). ``shape``, ``k_min``, ``k_max``, ``d0``,
    ``onset`` are shared, as in :func:`point_energy`.

    Note on ``onset``: each point outside its body adds a curvature of up to
    ``-0.004 k_max`` (default ``onset = 2 d0``); when ``m`` points of a face
    reach a flat face together their sum ``-0.004 m k_max`` can exceed what
    holds the bodies apart and make a spurious fold at first touch. An onset
    of ``4 d0`` bounds it by ``-7e-5 k_max`` per point (measured on a 1-D
    grid, tests/test_contact.py).
    """
    one = jax.vmap(lambda ci, pi, b1, b2: point_energy(ci, pi, b1, b2, shape, k_min, k_max, d0, onset))
    return jnp.sum(one(*_pairs(c, poses, a1, a2)))


def proxies_energy(c, gammas, poses, a1, a2, shape, k_min, k_max, d0, onset=None):
    """Total contact energy (J) of world points ``c (P, 2)`` against superellipses through proxies.

    The sum of :func:`proxy_energy` over ``P`` pairs: point ``c[i]`` against
    the body at ``poses[i]`` (``(P, 3)``, or one ``(3,)`` pose for all) with
    semi-axes ``a1[i]``, ``a2[i]`` (arrays ``(P,)`` or scalars) through the
    proxy parameter ``gammas[i]`` (rad, ``(P,)``, internal states of ``z``).
    One ``vmap``, like :func:`points_energy`: a potential that sums its
    proxy contacts in a Python loop unrolls each of them into its Hessian
    (measured on the clip's three contacts: the Hessian's XLA compile took
    6.7 s as a loop, 3.6 s as one ``vmap``, with equal values).
    """
    one = jax.vmap(lambda ci, gi, pi, b1, b2: proxy_energy(ci, gi, pi, b1, b2, shape, k_min, k_max, d0, onset))
    c, poses, a1, a2 = _pairs(c, poses, a1, a2)
    return jnp.sum(one(c, jnp.broadcast_to(jnp.asarray(gammas), a1.shape), poses, a1, a2))


def _pairs(c, poses, a1, a2):
    """Points ``(P, 2)`` with their bodies' poses ``(P, 3)`` and semi-axes ``(P,)``, ``(P,)``, broadcast."""
    c = jnp.asarray(c)
    P = c.shape[0]
    return (c, jnp.broadcast_to(jnp.asarray(poses), (P, 3)), jnp.broadcast_to(jnp.asarray(a1), (P,)),
            jnp.broadcast_to(jnp.asarray(a2), (P,)))


# ----------------------------------------------------------------------------
# Rounded boxes: flat faces, corners of a set radius
# ----------------------------------------------------------------------------


def rounded_box_distance(q, a1, a2, radius):
    """Signed distance (m) from body-frame point ``q (2,)`` to a rounded box, negative inside.

    The body is the rectangle of half-widths ``(a1 - radius, a2 - radius)``
    grown by a quartic disk ``|x|^4 + |y|^4 <= radius^4`` (a Minkowski sum):
    outer half-widths ``a1``, ``a2`` (m), exactly flat faces, and corners that
    are quarter superellipses of exponent 4 (the paper's ``shape = 1/2``) of
    size ``radius`` whatever the aspect ratio. With ``h = (a1, a2) - radius``
    and ``p = |q| - h``::

        d = || max(p, 0) ||_4 + min(max(p_x, p_y), 0) - radius

    Why not a superellipse (:func:`surface_distance`) for box-like bodies: its
    corner rounding scales with the semi-axes, so on a thin, long body the
    long faces are not flat near the corners (they bulge by the aspect ratio
    times ``(x / a)^(2 / shape - 1)``) unless ``shape`` is tiny, and tiny
    shapes make corners that the continuation cannot follow. Here the two are
    independent.

    Accuracy: ``d`` is the Euclidean distance wherever the nearest surface
    point lies on a flat face (outside, and inside down to a depth of
    ``radius``); beside a corner it is the quartic-norm distance, between
    ``2^(-1/4) = 0.84`` and 1 times the Euclidean one to first order.
    Smoothness: twice continuously differentiable everywhere except deeper
    than ``radius`` inside (the inner rectangle's diagonals), where contact
    energies are already far above anything a task reaches. ``0 < radius <=
    min(a1, a2)``.
    """
    q = jnp.asarray(q)
    px = jnp.abs(q[0]) - (a1 - radius)
    py = jnp.abs(q[1]) - (a2 - radius)
    m = jnp.maximum(px, py)
    # outside the inner rectangle (m > 0) the quartic norm of max(p, 0), which is m itself beside a
    # face; inside it m. One expression per region, so that no kink of a max(., 0) appears at the
    # inner rectangle's boundary (the two terms of the printed formula kink there, their sum does not)
    s = jnp.maximum(px, 0.0) ** 4 + jnp.maximum(py, 0.0) ** 4
    return jnp.where(m > 0, safe_pow(s, 0.25), m) - radius


def rounded_box_corners(a1, a2, radius):
    """Centres ``(4, 2)`` (body frame, m) of a rounded box's corner disks, counter-clockwise from ``(+, +)``.

    Every corner of the box is the quartic disk of ``radius`` about one of
    these points, so the contact of that corner with another body is the
    disk's: :func:`rounded_box_energy` with ``disk_radius = radius``.
    """
    hx, hy = a1 - radius, a2 - radius
    return jnp.stack([jnp.stack([hx, hy]), jnp.stack([-hx, hy]), jnp.stack([-hx, -hy]),
                      jnp.stack([hx, -hy])])


def rounded_box_distances(c, poses, a1, a2, radius, disk_radius=0.0):
    """Signed distances ``(P,)`` (m, negative = overlap) of quartic disks to rounded boxes, one ``vmap``.

    Disk ``i``: centre ``c[i]`` (world, m), radius ``disk_radius`` (0 for a
    point); its box: pose ``poses[i]`` (``(P, 3)`` or one ``(3,)``),
    half-widths ``a1[i]``, ``a2[i]`` (scalars or ``(P,)``), corner
    ``radius``. ``d_i = rounded_box_distance(to_body(c_i, pose_i), ...) -
    disk_radius``. Because a quartic disk grown by a quartic disk is a
    quartic disk, ``d_i = 0`` is exactly the disk touching the box.
    """
    one = jax.vmap(lambda ci, pi, b1, b2: rounded_box_distance(to_body(ci, pi), b1, b2, radius))
    return one(*_pairs(c, poses, a1, a2)) - disk_radius


def rounded_box_energy(c, poses, a1, a2, radius, k_min, k_max, d0, onset=None, disk_radius=0.0):
    """Total contact energy (J) of quartic disks (centres ``c (P, 2)``, world, m) against rounded boxes.

    The sum of :func:`penalty` of :func:`rounded_box_distances` (arguments as
    there; ``k_min``, ``k_max``, ``d0``, ``onset`` as in :func:`penalty`).
    For two rounded boxes with the same radius, the corner disks of each
    (:func:`rounded_box_corners`) against the other are vertex-face contact
    without samples along the faces: a corner slides along a face, or round
    the other's corner, on exact geometry (face samples make a bump wherever
    a corner passes one, a spurious fold).
    """
    d = rounded_box_distances(c, poses, a1, a2, radius, disk_radius)
    return jnp.sum(penalty(d, k_min, k_max, d0, onset))
