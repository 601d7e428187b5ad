"""Contact bricks: values with closed forms, derivatives and Hessians against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hapticrrt_jax import contact as C

H = 1e-5


def fd_grad(f, x, h=H):
    x = np.asarray(x, float)
    return np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])


def fd_hess(f, x, h=H):
    x = np.asarray(x, float)
    n = x.size
    E = np.eye(n) * h
    return np.array([[(f(x + E[i] + E[j]) - f(x + E[i] - E[j]) - f(x - E[i] + E[j]) + f(x - E[i] - E[j]))
                      / (4 * h * h) for j in range(n)] for i in range(n)])


def check_derivatives(fn, x, rtol=2e-4, atol=2e-5, h=H):
    f = lambda v: float(fn(jnp.asarray(v)))  # noqa: E731
    g = np.asarray(jax.grad(fn)(jnp.asarray(x)))
    Hm = np.asarray(jax.hessian(fn)(jnp.asarray(x)))
    assert np.all(np.isfinite(g)) and np.all(np.isfinite(Hm))
    np.testing.assert_allclose(g, fd_grad(f, x, h), rtol=rtol, atol=atol)
    np.testing.assert_allclose(Hm, fd_hess(f, x, h), rtol=rtol * 10, atol=atol * 100)


A1, A2 = 0.05, 0.02  # m


@pytest.mark.parametrize("shape", [1.0, 0.5, 0.2])
def test_inside_outside_and_radial_distance_values(shape):
    # on the axes the surface is at a1 and a2 for every shape
    assert float(C.inside_outside(jnp.array([A1, 0.0]), A1, A2, shape)) == pytest.approx(0.0, abs=1e-12)
    assert float(C.inside_outside(jnp.array([0.0, A2]), A1, A2, shape)) == pytest.approx(0.0, abs=1e-12)
    assert float(C.inside_outside(jnp.zeros(2), A1, A2, shape)) == -1.0
    assert float(C.radial_distance(jnp.array([A1 + 0.01, 0.0]), A1, A2, shape)) == pytest.approx(0.01, rel=1e-9)
    assert float(C.radial_distance(jnp.array([0.0, A2 - 0.005]), A1, A2, shape)) == pytest.approx(-0.005, rel=1e-9)
    # points of the surface parametrisation are on the surface, at the right angle
    for a in np.linspace(-np.pi, np.pi, 13):
        p = C.surface_point(a, A1, A2, shape)
        assert float(C.inside_outside(p, A1, A2, shape)) == pytest.approx(0.0, abs=1e-9)
        assert np.arctan2(p[1], p[0]) == pytest.approx(np.angle(np.exp(1j * a)), abs=1e-9)


def test_circle_distance_is_euclidean():
    rng = np.random.default_rng(0)
    for q in rng.normal(scale=0.05, size=(10, 2)):
        assert float(C.radial_distance(jnp.asarray(q), 0.03, 0.03, 1.0)) == pytest.approx(np.linalg.norm(q) - 0.03)


@pytest.mark.parametrize("shape", [1.0, 0.5, 0.3])
@pytest.mark.parametrize("where", ["outside", "on", "inside", "near_corner", "on_axis"])
def test_brick_derivatives(shape, where):
    q = {"outside": [0.07, 0.01], "on": list(np.asarray(C.surface_point(0.7, A1, A2, shape))),
         "inside": [0.02, -0.005], "near_corner": [A1 * 1.001, A2 * 0.999], "on_axis": [0.06, 0.0]}[where]
    check_derivatives(lambda v: C.radial_distance(v, A1, A2, shape), q)
    check_derivatives(lambda v: C.inside_outside(v, A1, A2, shape), q, atol=1e-3)


@pytest.mark.parametrize("shape", [1.0, 0.5, 0.3])
def test_surface_point_is_twice_differentiable(shape):
    for a in [0.0, 0.3, np.pi / 2, np.arctan2(A2, A1), 2.5]:
        for i in range(2):
            check_derivatives(lambda v: C.surface_point(v[0], A1, A2, shape)[i], [a], atol=1e-6)


def test_contact_energy_across_the_transition():
    """A tanh-stiffness contact energy of a finger crossing a box surface: smooth, FD-exact."""
    pose = jnp.array([0.01, -0.02, 0.3])

    def energy(p):
        q = C.to_body(p, pose)
        d = C.radial_distance(q, A1, A2, 0.3)
        gap = jnp.minimum(d, 0.0) - 0.002  # penetration-like coordinate
        return 0.5 * C.tanh_stiffness(d, 1.0, 1000.0, 0.002) * gap**2

    surf = C.to_world(C.surface_point(0.4, A1, A2, 0.3), pose)
    normal = surf - pose[:2]
    normal = normal / jnp.linalg.norm(normal)
    for s in [-0.004, -0.001, 0.0005, 0.003, 0.01]:  # inside, contact onset, outside
        check_derivatives(energy, np.asarray(surf + s * normal), rtol=1e-3, atol=1e-3)


def test_no_nan_over_a_grid():
    xs = np.linspace(-0.1, 0.1, 41)
    pts = jnp.asarray(np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2))
    for shape in (1.0, 0.5, 0.2):
        f = jax.vmap(jax.hessian(lambda q: C.radial_distance(q, A1, A2, shape)))
        assert np.all(np.isfinite(np.asarray(f(pts))))


def test_transforms_roundtrip_and_stiffness_limits():
    pose = jnp.array([0.3, -0.1, 1.2])
    p = jnp.array([0.05, 0.2])
    np.testing.assert_allclose(C.to_world(C.to_body(p, pose), pose), p, atol=1e-15)
    np.testing.assert_allclose(C.to_world(jnp.zeros(2), pose), pose[:2])
    assert float(C.tanh_stiffness(1.0, 2.0, 500.0, 1e-3)) == pytest.approx(2.0)
    assert float(C.tanh_stiffness(-1.0, 2.0, 500.0, 1e-3)) == pytest.approx(502.0)
    assert float(C.tanh_stiffness(0.0, 2.0, 500.0, 1e-3)) == pytest.approx(252.0)


# --- proxies and the well-scaled distance -----------------------------------------------------

def test_surface_distance_is_euclidean_near_the_surface_of_a_thin_body():
    """Beside the long face of a 40:1 body the radial distance is ~17x too large; this one is not."""
    a1, a2 = 0.02, 0.0005
    for x, gap in [(0.01, 1e-4), (0.0, -1e-4), (-0.015, 2e-4)]:
        q = jnp.array([x, a2 + gap])
        assert float(C.surface_distance(q, a1, a2, 0.3)) == pytest.approx(gap, rel=0.05)
    # circle: exact everywhere
    for q in np.random.default_rng(1).normal(scale=0.05, size=(8, 2)):
        assert float(C.surface_distance(jnp.asarray(q), 0.03, 0.03, 1.0)) == pytest.approx(
            np.linalg.norm(q) - 0.03, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("shape", [0.5, 0.3, 0.1])
def test_surface_distance_derivatives_and_finiteness(shape):
    for q in ([0.07, 0.01], [0.02, -0.005], [A1 * 0.999, A2 * 0.999], [0.0, A2 + 1e-4]):
        check_derivatives(lambda v: C.surface_distance(v, A1, A2, shape), q, rtol=1e-3, atol=1e-4)
    xs = np.linspace(-0.1, 0.1, 41)  # includes the centre
    pts = jnp.asarray(np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2))
    H = jax.vmap(jax.hessian(lambda q: C.surface_distance(q, A1, A2, shape)))(pts)
    assert np.all(np.isfinite(np.asarray(H)))


K_MIN, K_MAX, D0 = 1.0, 1e4, 5e-4
POSE = jnp.array([0.01, -0.02, 0.4])


def _energy(x, shape=0.3):
    """Proxy energy as a function of (c_x, c_y, gamma)."""
    return C.proxy_energy(x[:2], x[2], POSE, A1, A2, shape, K_MIN, K_MAX, D0)


@pytest.mark.parametrize("shape", [0.5, 0.3])
@pytest.mark.parametrize("s", [-0.001, -0.0003, 0.0, 0.0004, 0.001, 0.003, 0.02])
def test_proxy_energy_derivatives_across_contact_onset(shape, s):
    """Gradient and Hessian in (c, gamma) against finite differences, inside, at onset and outside."""
    for alpha in (0.3, np.arctan2(A2, A1), 1.4):  # side, corner, top
        p = C.to_world(C.surface_point(alpha, A1, A2, shape), POSE)
        n = jax.grad(lambda c: C.surface_distance(C.to_body(c, POSE), A1, A2, shape))(p)
        c = p + s * n / jnp.linalg.norm(n)
        g = C.closest_gamma(c, POSE, A1, A2, shape)
        check_derivatives(lambda v: _energy(v, shape), np.r_[np.asarray(c), g + 0.01],
                          rtol=1e-3, atol=1e-4 * K_MAX * 1e-4)


@pytest.mark.parametrize("shape", [1.0, 0.5, 0.3])
def test_proxy_stationary_point_is_the_closest_point(shape):
    """dE/dgamma = 0 exactly where p(gamma) is the closest surface point (Eq. 14), in and out of contact."""
    f = lambda gg, c: C.proxy_energy(c, gg, POSE, A1, A2, shape, K_MIN, K_MAX, D0)  # noqa: E731
    dE, d2E = jax.jit(jax.grad(f)), jax.jit(jax.hessian(f))
    gs = np.linspace(-np.pi, np.pi, 20000, endpoint=False)
    pts = np.asarray(jax.vmap(lambda a: C.surface_point(a, A1, A2, shape))(jnp.asarray(gs)))
    rng = np.random.default_rng(2)
    for _ in range(6):
        alpha = rng.uniform(-np.pi, np.pi)
        p = C.to_world(C.surface_point(alpha, A1, A2, shape), POSE)
        n = jax.grad(lambda c: C.surface_distance(C.to_body(c, POSE), A1, A2, shape))(p)
        c = p + rng.choice([-0.0005, 0.002, 0.01]) * n / jnp.linalg.norm(n)
        g = jnp.asarray(C.closest_gamma(c, POSE, A1, A2, shape))
        for _ in range(20):  # Newton on the proxy alone
            g = g - dE(g, c) / d2E(g, c)
        assert abs(float(dE(g, c))) < 1e-10
        assert float(d2E(g, c)) > 0  # a minimum: the proxy state is stable
        # brute force: the closest of 20000 surface points
        q = np.asarray(C.to_body(c, POSE))
        dist = np.linalg.norm(pts - q, axis=1)
        pg = np.asarray(C.surface_point(g, A1, A2, shape))
        assert np.linalg.norm(pg - q) <= dist.min() + 1e-6
        assert np.linalg.norm(pg - q) == pytest.approx(abs(float(C.surface_distance(q, A1, A2, shape))), rel=0.05)


def test_contact_penalty_is_convex_inside_and_nearly_convex_outside():
    """The onset shift: 1/2 k(d + 2 d0) d^2 has curvature >= 0 inside and >= -0.004 k_max outside."""
    d = np.linspace(-20 * D0, 20 * D0, 4001)

    def pen(x):
        return 0.5 * C.tanh_stiffness(x + 2 * D0, K_MIN, K_MAX, D0) * x**2

    curv = np.asarray(jax.vmap(jax.grad(jax.grad(pen)))(jnp.asarray(d)))
    assert curv[d < 0].min() >= 0.0
    assert curv[d > 0].min() >= -0.004 * K_MAX
    # without the shift (Eq. 12 as printed) the outside band is strongly concave
    curv0 = np.asarray(jax.vmap(jax.grad(jax.grad(
        lambda x: 0.5 * C.tanh_stiffness(x, K_MIN, K_MAX, D0) * x**2)))(jnp.asarray(d)))
    assert curv0[d > 0].min() < -0.1 * K_MAX


def test_proxy_energy_finite_over_a_grid_with_every_gamma():
    xs = np.linspace(-0.1, 0.1, 21)
    pts = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    gs = np.linspace(-np.pi, np.pi, 9)
    X = jnp.asarray(np.array([[x, y, g] for x, y in pts for g in gs]))
    H = jax.vmap(jax.hessian(lambda v: _energy(v, 0.3)))(X)
    assert np.all(np.isfinite(np.asarray(H)))


@pytest.mark.parametrize("shape", [0.3, 0.05])
@pytest.mark.parametrize("s", [-0.0005, 0.0, 0.0004, 0.003])
def test_point_energy_derivatives_across_contact_onset(shape, s):
    """The proxy-free contact: value by its definition, derivatives in (c, pose) against finite differences."""
    for alpha in (0.3, np.arctan2(A2, A1), 1.4):  # side, corner, top
        p = C.to_world(C.surface_point(alpha, A1, A2, shape), POSE)
        n = jax.grad(lambda c: C.surface_distance(C.to_body(c, POSE), A1, A2, shape))(p)
        c = p + s * n / jnp.linalg.norm(n)
        d = float(C.surface_distance(C.to_body(c, POSE), A1, A2, shape))
        k = float(C.tanh_stiffness(d + 2 * D0, K_MIN, K_MAX, D0))
        e = float(C.point_energy(c, POSE, A1, A2, shape, K_MIN, K_MAX, D0))
        assert e == pytest.approx(0.5 * k * d * d, rel=1e-12, abs=1e-300)
        # derivatives in the point and in the body's pose, as a potential's Hessian sees them
        fn = lambda v: C.point_energy(v[:2], v[2:], A1, A2, shape, K_MIN, K_MAX, D0)  # noqa: E731
        check_derivatives(fn, np.r_[np.asarray(c), np.asarray(POSE)], rtol=2e-3, atol=1e-4 * K_MAX * 1e-4)


def test_safe_pow_integer_path_matches_the_general_power():
    s = jnp.asarray([0.0, 1e-3, 0.3, 1.0, 2.5])
    for q in (2, 20.0, 39.0):
        f = lambda x: C.safe_pow(x, q)  # noqa: E731
        np.testing.assert_allclose(np.asarray(f(s)), np.asarray(s) ** q, rtol=1e-13)
        g = np.asarray(jax.vmap(jax.grad(f))(s))
        np.testing.assert_allclose(g, q * np.asarray(s) ** (q - 1), rtol=1e-12)
        assert np.all(np.isfinite(np.asarray(jax.vmap(jax.hessian(f))(s))))
    # a traced exponent and a non-integer Python one keep the general (exp/log) form, with the same value
    assert float(C.safe_pow(0.3, 20.0)) == pytest.approx(float(C.safe_pow(0.3, jnp.asarray(20.0))), rel=1e-13)
    assert float(C.safe_pow(0.3, 2.5)) == pytest.approx(0.3**2.5, rel=1e-13)
    # the static and traced superellipse exponent give the same surface distance and Hessian
    q = jnp.asarray([0.052, 0.013])
    for fn in (C.surface_distance, jax.hessian(C.surface_distance)):
        np.testing.assert_allclose(np.asarray(fn(q, A1, A2, 0.05)), np.asarray(fn(q, A1, A2, jnp.asarray(0.05))),
                                   rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("shape", [0.05, 0.3])
def test_face_points_lie_on_the_surface_from_corner_to_corner(shape):
    t = 2.0 ** (-0.5 * shape)  # the diagonal corner, in semi-axes
    for face, (axis, sign) in {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1)}.items():
        q = np.asarray(C.face_points(A1, A2, shape, 7, face))
        assert q.shape == (7, 2)
        F = np.array([float(C.inside_outside(p, A1, A2, shape)) for p in q])
        np.testing.assert_allclose(F, 0.0, atol=1e-12)
        assert np.all(np.sign(q[:, axis]) == sign)               # all on that side
        other = 1 - axis
        np.testing.assert_allclose(sorted(q[[0, -1], other]), np.array([-1, 1]) * t * (A1, A2)[other], rtol=1e-12)
        assert np.all(np.diff(q[:, other]) > 0)                  # ordered from corner to corner
    with pytest.raises(ValueError, match="face"):
        C.face_points(A1, A2, shape, 5, "front")
    with pytest.raises(ValueError, match="n >= 2"):
        C.face_points(A1, A2, shape, 1, "+x")


def test_points_energy_is_the_sum_of_point_energies_with_its_derivatives():
    shape = 0.05
    src = jnp.asarray([0.01, 0.045, 0.2])     # a body whose -y face presses on the body at POSE
    qb = C.face_points(0.03, 0.01, shape, 6, "-y")

    def total(x):
        c = C.points_to_world(qb, x[:3])
        return C.points_energy(c, x[3:], A1, A2, shape, K_MIN, K_MAX, D0, onset=4 * D0)

    def loop(x):
        return sum(C.point_energy(C.to_world(q, x[:3]), x[3:], A1, A2, shape, K_MIN, K_MAX, D0, onset=4 * D0)
                   for q in qb)

    x = np.r_[np.asarray(src), np.asarray(POSE)]
    total = jax.jit(total)   # one compile for the ~150 finite-difference evaluations per point
    for dy in (0.004, 0.0, -0.01, -0.02):   # apart, touching, pressed in
        xi = x + np.r_[0, dy, 0, 0, 0, 0]
        assert float(total(jnp.asarray(xi))) == pytest.approx(float(loop(jnp.asarray(xi))), rel=1e-12, abs=1e-300)
        check_derivatives(total, xi, rtol=2e-3, atol=1e-4 * K_MAX * 1e-4)
    # per-point poses and semi-axes broadcast like the scalars
    c = C.points_to_world(qb, src)
    P = qb.shape[0]
    a = float(C.points_energy(c, jnp.broadcast_to(POSE, (P, 3)), jnp.full(P, A1), jnp.full(P, A2), shape,
                              K_MIN, K_MAX, D0))
    assert a == pytest.approx(float(C.points_energy(c, POSE, A1, A2, shape, K_MIN, K_MAX, D0)), rel=1e-14)


def test_proxies_energy_is_the_sum_of_proxy_energies_with_its_derivatives():
    """Three contacts on different bodies, each with its own proxy: the vmap equals the Python sum."""
    shape = 0.5   # integer powers: the two Hessians compile in seconds
    poses = jnp.asarray([[0.0, 0.0, 0.3], [0.05, 0.01, -0.2], [-0.02, 0.04, 1.1]])
    a1, a2 = jnp.asarray([0.03, 0.02, 0.01]), jnp.asarray([0.01, 0.015, 0.01])

    def total(x):
        c, g = x[:6].reshape(3, 2), x[6:]
        return C.proxies_energy(c, g, poses, a1, a2, shape, K_MIN, K_MAX, D0)

    def loop(x):
        c, g = x[:6].reshape(3, 2), x[6:]
        return sum(C.proxy_energy(c[i], g[i], poses[i], a1[i], a2[i], shape, K_MIN, K_MAX, D0) for i in range(3))

    hess_total, hess_loop = jax.jit(jax.hessian(total)), jax.jit(jax.hessian(loop))
    total = jax.jit(total)
    for pen in (-2e-3, 0.0, 1e-3):   # pressed in, at the surface, apart
        g = np.array([0.2, 2.0, -1.3])
        surf = np.stack([np.asarray(C.proxy_point(g[i], poses[i], a1[i], a2[i], shape)) for i in range(3)])
        centre = np.asarray(poses[:, :2])
        out = (surf - centre) / np.linalg.norm(surf - centre, axis=1, keepdims=True)
        x = np.r_[(surf + pen * out).ravel(), g + 0.05]
        assert float(total(jnp.asarray(x))) == pytest.approx(float(loop(jnp.asarray(x))), rel=1e-12, abs=1e-300)
        H1, H2 = hess_total(jnp.asarray(x)), hess_loop(jnp.asarray(x))
        np.testing.assert_allclose(np.asarray(H1), np.asarray(H2), rtol=1e-10, atol=1e-9 * K_MAX)
        if pen < 0:   # in contact: against finite differences too
            check_derivatives(total, x, rtol=2e-3, atol=1e-4 * K_MAX * 1e-4)
    # one pose and scalar semi-axes broadcast to every pair
    c = jnp.asarray([[0.04, 0.0], [0.0, 0.02], [-0.03, 0.0]])
    a = float(C.proxies_energy(c, jnp.zeros(3), jnp.broadcast_to(poses[0], (3, 3)), jnp.full(3, 0.03),
                               jnp.full(3, 0.01), shape, K_MIN, K_MAX, D0))
    assert a == pytest.approx(float(C.proxies_energy(c, jnp.zeros(3), poses[0], 0.03, 0.01, shape, K_MIN, K_MAX,
                                                     D0)), rel=1e-14)


def test_a_larger_onset_bounds_the_attracting_band_of_many_points():
    """The onset in points_energy's note: 4 d0 makes the outside curvature >= -7e-5 k_max per point."""
    d = np.linspace(0.0, 20 * D0, 4001)
    curv = np.asarray(jax.vmap(jax.grad(jax.grad(
        lambda x: 0.5 * C.tanh_stiffness(x + 4 * D0, K_MIN, K_MAX, D0) * x**2)))(jnp.asarray(d)))
    assert curv.min() >= -7e-5 * K_MAX
    # the k_max part alone (k_min adds exactly k_min): still a small attracting band, 50x weaker than at 2 d0
    assert -7e-5 * K_MAX <= (curv - K_MIN).min() < -1e-5 * K_MAX
    # the price, inside: the penalty turns concave at a depth of 4.6 d0, where one contact pushes with
    # 7.3 k_max d0 (146 N for the book's k_max = 1e5 N/m, d0 = 0.2 mm); with 2 d0 it is convex inside
    d_in = np.linspace(-12 * D0, 0.0, 6001)
    e4 = lambda x: C.penalty(x, 0.0, K_MAX, D0, onset=4 * D0)  # noqa: E731
    c4 = np.asarray(jax.vmap(jax.grad(jax.grad(e4)))(jnp.asarray(d_in)))
    f4 = -np.asarray(jax.vmap(jax.grad(e4))(jnp.asarray(d_in)))
    first_concave = d_in[c4 < 0].max()
    assert -4.7 * D0 < first_concave < -4.5 * D0
    assert np.all(c4[d_in > first_concave] >= 0)
    assert 7.0 * K_MAX * D0 < f4[d_in == first_concave][0] < 7.6 * K_MAX * D0
    c2 = jax.vmap(jax.grad(jax.grad(lambda x: C.penalty(x, 0.0, K_MAX, D0, onset=2 * D0))))(jnp.asarray(d_in))
    assert float(c2.min()) > 0


# ---------------------------------------------------------------------------- rounded boxes
RB = (0.015, 0.05, 0.0015)   # half-widths and corner radius (m): the book's


def _l4_corner(q, a1, a2, r):
    """Reference: distance beside the (+,+) corner, (|p_x|^4 + |p_y|^4)^(1/4) - r."""
    p = np.abs(q) - (np.array([a1, a2]) - r)
    return float(np.sum(np.maximum(p, 0) ** 4) ** 0.25 - r)


def test_rounded_box_distance_values():
    a1, a2, r = RB
    d = lambda *q: float(C.rounded_box_distance(jnp.array(q), a1, a2, r))  # noqa: E731
    # flat faces: the Euclidean distance, outside and inside (down to a depth of r), up to the corner
    for x in (0.0, 0.01, a1 - r):
        assert d(x, a2 + 0.004) == pytest.approx(0.004, abs=1e-15)
        assert d(-x, -(a2 - 0.001)) == pytest.approx(-0.001, abs=1e-15)
    for y in (0.0, 0.03, -(a2 - r)):
        assert d(a1 + 0.02, y) == pytest.approx(0.02, abs=1e-15)
        assert d(-(a1 - 0.0012), y) == pytest.approx(-0.0012, abs=1e-15)
    assert d(0.0, 0.0) == pytest.approx(-a1)                  # the centre: the nearer face
    # beside a corner: the quartic-norm distance; on the corner's diagonal 2^(-1/4) of the Euclidean
    rng = np.random.default_rng(1)
    for p in rng.uniform(0.0, 0.004, size=(8, 2)):
        q = np.array([a1 - r, a2 - r]) + p
        assert d(*q) == pytest.approx(_l4_corner(q, a1, a2, r), abs=1e-15)
    t = 0.002
    assert d(a1 - r + t, a2 - r + t) + r == pytest.approx(2 ** 0.25 * t, rel=1e-12)
    # symmetric in both axes
    assert d(-0.016, 0.0493) == pytest.approx(d(0.016, -0.0493), abs=1e-15)


@pytest.mark.parametrize("q", [
    (0.0, 0.052),                        # beside the middle of the long face
    (0.0135, 0.0505),                    # at the face / corner junction (p_x = 0), outside
    (0.01345, 0.0492), (0.01355, 0.0492),  # either side of the junction, inside
    (0.0142, 0.0497), (-0.0152, -0.0505),  # on and outside a rounded corner
    (0.0, 0.0496),                       # just inside the face
])
def test_rounded_box_distance_derivatives(q):
    a1, a2, r = RB
    # step 1e-6 m: the corner's features are 1 mm wide (the default 1e-5 m step's truncation error
    # at the junction, ~h^2 / (distance to the corner)^3, is 1e-2 there; Hessians are ~1/r = 667 1/m)
    check_derivatives(lambda v: C.rounded_box_distance(v, a1, a2, r), np.asarray(q), rtol=2e-4, atol=1e-5,
                      h=1e-6)


def test_rounded_box_distance_is_twice_continuously_differentiable_across_the_corner_junction():
    a1, a2, r = RB
    hess = jax.hessian(lambda v: C.rounded_box_distance(v, a1, a2, r))
    for y in (0.0505, 0.0492):            # outside and inside the face, crossing p_x = 0
        h_lo = np.asarray(hess(jnp.array([a1 - r - 1e-7, y])))
        h_hi = np.asarray(hess(jnp.array([a1 - r + 1e-7, y])))
        assert np.all(np.isfinite(h_lo)) and np.abs(h_hi - h_lo).max() < 1e-3  # vs curvature ~1/r = 667
    # no NaN anywhere over a grid covering the body and its surroundings
    g = np.linspace(-0.07, 0.07, 29)
    Q = jnp.asarray(np.stack(np.meshgrid(g, g), -1).reshape(-1, 2))
    vals = jax.vmap(lambda v: C.rounded_box_distance(v, a1, a2, r))(Q)
    Hs = jax.vmap(hess)(Q)
    assert bool(jnp.all(jnp.isfinite(vals))) and bool(jnp.all(jnp.isfinite(Hs)))


def test_corner_disks_of_two_rounded_boxes_touch_exactly_at_zero_distance():
    a1, a2, r = RB
    corners = C.rounded_box_corners(a1, a2, r)
    np.testing.assert_allclose(np.asarray(corners), [[a1 - r, a2 - r], [-(a1 - r), a2 - r],
                                                     [-(a1 - r), -(a2 - r)], [a1 - r, -(a2 - r)]])
    # each corner disk lies inside its own box, touching both faces
    for c in np.asarray(corners):
        assert float(C.rounded_box_distance(jnp.asarray(c), a1, a2, r)) == pytest.approx(-r, abs=1e-15)
    # two boxes side by side with a gap g: the facing corner disks are exactly g from the other box
    for gap in (0.003, 0.0):
        other = jnp.array([2 * a1 + gap, 0.01, 0.0])
        cw = C.points_to_world(corners, other)
        dist = [float(C.rounded_box_distance(c, a1, a2, r)) - r for c in cw]
        assert min(dist) == pytest.approx(gap, abs=1e-15)
        np.testing.assert_allclose(np.asarray(C.rounded_box_distances(cw, jnp.zeros(3), a1, a2, r, disk_radius=r)),
                                   dist, rtol=0, atol=1e-15)   # the vmapped form, one pose for all
    # corner to corner along the diagonal: touching when the quartic norm of the offset is 2 r beyond
    for s in (1.0, 1.3):
        off = np.array([a1 - r, a2 - r]) + s * 2 * r * 2 ** -0.25
        pose = jnp.array([off[0] + (a1 - r), off[1] + (a2 - r), 0.0])  # its (-,-) corner disk at `off`
        c = C.points_to_world(corners, pose)[2]
        assert float(C.rounded_box_distance(c, a1, a2, r)) - r == pytest.approx((s - 1) * 2 * r, abs=1e-12)


def test_rounded_box_energy_is_the_sum_of_penalties_with_its_derivatives():
    a1, a2, r = RB
    corners = C.rounded_box_corners(a1, a2, r)

    def total(x):       # x = pose of the box whose corners press on a box at x[3:]
        c = C.points_to_world(corners, x[:3])
        return C.rounded_box_energy(c, x[3:], a1, a2, r, K_MIN, K_MAX, D0, onset=4 * D0, disk_radius=r)

    def loop(x):
        c = C.points_to_world(corners, x[:3])
        return sum(C.penalty(C.rounded_box_distance(C.to_body(ci, x[3:]), a1, a2, r) - r,
                             K_MIN, K_MAX, D0, onset=4 * D0) for ci in c)

    base = np.array([0.012, 0.0995, 0.15, 0.0, 0.0, 0.0])   # tilted, its lower corner at the top face
    total = jax.jit(total)   # one compile for the ~150 finite-difference evaluations per point
    for dy in (0.003, 0.0, -0.0006, -0.002):    # apart, touching, pressed in across the onset, deep
        xi = base + np.r_[0, dy, 0, 0, 0, 0]
        assert float(total(jnp.asarray(xi))) == pytest.approx(float(loop(jnp.asarray(xi))), rel=1e-12, abs=1e-300)
        check_derivatives(total, xi, rtol=2e-3, atol=1e-4 * K_MAX * 1e-4)
    # the front-to-front push of two aligned boxes (no far-field k_min): the force on the upper box
    # pushes it up, more the deeper, and purely along the faces' common normal (flat faces do not wedge)
    def pressed(x):
        c = C.points_to_world(corners, x[:3])
        return C.rounded_box_energy(c, x[3:], a1, a2, r, 0.0, K_MAX, D0, onset=4 * D0, disk_radius=r)

    fy = []
    for dy in (-0.0015, -0.002):   # depths 3 and 4 d0: below where the 4 d0 onset's penalty turns concave
        f = np.asarray(jax.grad(pressed)(jnp.asarray(np.array([0.02, 2 * a2 + dy, 0.0, 0.0, 0.0, 0.0]))))
        assert f[1] < 0 and f[0] == 0.0 and f[2] != 0.0   # one corner on the face: a torque too
        fy.append(f[1])
    assert fy[1] < fy[0]
