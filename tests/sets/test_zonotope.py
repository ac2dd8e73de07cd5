"""Tests of ampc.sets.zonotope: Definition 2.15, the ■/◇ operations of Section 2.4.2."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import linprog

from ampc.sets.polytope import Polytope
from ampc.sets.zonotope import Zonotope, interval_matrix_zonotope_product

SETTINGS = settings(max_examples=25, deadline=None)

# Quarter-integer entries produce zero and exactly parallel generators often, which are
# the degenerate cases the conversions must handle.
_grid = st.integers(-8, 8).map(lambda v: v / 4.0)


@st.composite
def zonotopes(draw, min_dim: int = 1, max_dim: int = 4, max_gens: int = 6) -> Zonotope:
    n = draw(st.integers(min_dim, max_dim))
    m = draw(st.integers(0, max_gens))
    if draw(st.booleans()):
        center = draw(hnp.arrays(float, (n,), elements=_grid))
        gens = draw(hnp.arrays(float, (n, m), elements=_grid))
    else:
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        center = rng.uniform(-3.0, 3.0, n)
        gens = rng.standard_normal((n, m))
    return Zonotope(center, gens)


def _directions(seed: int, k: int, n: int) -> np.ndarray:
    d = np.random.default_rng(seed).standard_normal((k, n))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _gauge(z: Zonotope, x: np.ndarray) -> float:
    """min ||ξ||_∞ with p + S ξ = x (inf if x - p is outside range S), by LP."""
    n, m = z.generators.shape
    if m == 0:
        return 0.0 if np.allclose(x, z.center, atol=1e-12) else math.inf
    cost = np.r_[np.zeros(m), 1.0]
    a_ub = np.block([[np.eye(m), -np.ones((m, 1))], [-np.eye(m), -np.ones((m, 1))]])
    a_eq = np.hstack([z.generators, np.zeros((n, 1))])
    res = linprog(
        cost, A_ub=a_ub, b_ub=np.zeros(2 * m), A_eq=a_eq, b_eq=x - z.center,
        bounds=[(None, None)] * m + [(0, None)], method="highs",
    )
    return float(res.fun) if res.status == 0 else math.inf


# ------------------------------------------------------------------------- containment


@SETTINGS
@given(zonotopes(), st.integers(0, 2**32 - 1))
def test_contains_sampled_generator_combinations(z: Zonotope, seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = z.n_generators
    xi = np.vstack([rng.uniform(-1, 1, (5, m)), rng.choice([-1.0, 1.0], (5, m))])
    pts = z.center + xi @ z.generators.T
    assert np.all(z.contains(pts))
    assert z.contains(pts[0]) is True


@SETTINGS
@given(zonotopes(), st.integers(0, 2**32 - 1))
def test_contains_rejects_points_beyond_a_support_hyperplane(z: Zonotope, seed: int) -> None:
    d = _directions(seed, 4, z.dim)
    # The support point p + S sign(S'd) pushed by 0.05 along d violates d'x <= h(d).
    support_pts = z.center + np.sign(d @ z.generators) @ z.generators.T
    outside = support_pts + 0.05 * d
    assert not np.any(z.contains(outside))


def test_contains_of_a_point_zonotope() -> None:
    z = Zonotope([1.0, 2.0])
    assert z.n_generators == 0
    assert z.contains([1.0, 2.0])
    assert not z.contains([1.0, 2.1])
    assert z.contains([1.0, 2.0 + 1e-3], tol=1e-2)


def test_contains_tolerance_is_infinity_norm_distance() -> None:
    z = Zonotope.from_box([0.0, 0.0], [1.0, 1.0])
    assert not z.contains([1.01, 0.5])
    assert z.contains([1.01, 0.5], tol=0.02)


# ------------------------------------------------------------------- support function


@SETTINGS
@given(zonotopes(), st.integers(0, 2**32 - 1))
def test_support_equals_lp_over_the_unit_box(z: Zonotope, seed: int) -> None:
    dirs = _directions(seed, 3, z.dim)
    values = z.support(dirs)
    assert values.shape == (3,)
    for d, h in zip(dirs, values, strict=True):
        m = z.n_generators
        if m == 0:
            expected = float(d @ z.center)
        else:
            res = linprog(-(z.generators.T @ d), bounds=[(-1, 1)] * m, method="highs")
            assert res.status == 0
            expected = float(d @ z.center - res.fun)
        assert h == pytest.approx(expected, abs=1e-9)
        assert z.support(d) == pytest.approx(h)


@SETTINGS
@given(zonotopes(), st.integers(0, 2**32 - 1))
def test_bounds_and_interval_hull_over_bound_the_zonotope(z: Zonotope, seed: int) -> None:
    lb, ub = z.bounds()
    eye = np.eye(z.dim)
    np.testing.assert_allclose(ub, z.support(eye), atol=1e-12)
    np.testing.assert_allclose(lb, -z.support(-eye), atol=1e-12)
    box = z.interval_hull()
    assert box.n_generators == z.dim
    assert np.count_nonzero(box.generators - np.diag(np.diag(box.generators))) == 0
    np.testing.assert_allclose(box.bounds()[0], lb)
    np.testing.assert_allclose(box.bounds()[1], ub)
    assert np.all(box.contains(z.sample(10, seed)))
    assert z.bounding_box()[0] == pytest.approx(lb)


def test_from_box() -> None:
    z = Zonotope.from_box([-1.0, 0.0, 2.0], [1.0, 4.0, 2.0])
    np.testing.assert_allclose(z.center, [0.0, 2.0, 2.0])
    np.testing.assert_allclose(z.generators, np.diag([1.0, 2.0, 0.0]))
    lb, ub = z.bounds()
    np.testing.assert_allclose(lb, [-1.0, 0.0, 2.0])
    np.testing.assert_allclose(ub, [1.0, 4.0, 2.0])


# ------------------------------------------------------------------ maps and sums


@SETTINGS
@given(zonotopes(), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_linear_map_contains_mapped_points(z: Zonotope, k: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    mat = rng.standard_normal((k, z.dim))
    image = mat @ z
    assert image.dim == k
    assert image.n_generators == z.n_generators
    pts = z.sample(6, rng)
    assert np.all(image.contains(pts @ mat.T))
    dirs = _directions(seed, 3, k)
    np.testing.assert_allclose(image.support(dirs), z.support(dirs @ mat), atol=1e-9)
    assert image.linear_map(np.eye(k)).support(dirs[0]) == pytest.approx(image.support(dirs[0]))


@SETTINGS
@given(zonotopes(), st.integers(0, 2**32 - 1))
def test_minkowski_sum_and_translation(z: Zonotope, seed: int) -> None:
    rng = np.random.default_rng(seed)
    w = Zonotope(rng.standard_normal(z.dim), rng.standard_normal((z.dim, 2)))
    total = z + w
    assert total.n_generators == z.n_generators + 2
    pts = z.sample(5, rng) + w.sample(5, rng)
    assert np.all(total.contains(pts))
    dirs = _directions(seed, 3, z.dim)
    np.testing.assert_allclose(total.support(dirs), z.support(dirs) + w.support(dirs))
    v = rng.standard_normal(z.dim)
    for moved in (z + v, v + z, z.translate(v)):
        np.testing.assert_allclose(moved.center, z.center + v)
        np.testing.assert_array_equal(moved.generators, z.generators)
    np.testing.assert_allclose((z - v).center, z.center - v)


def test_scale() -> None:
    z = Zonotope([1.0, -1.0], [[1.0, 2.0], [0.0, 1.0]])
    for s in (z.scale(-2.0), -2.0 * z, z * -2.0):
        np.testing.assert_allclose(s.center, [-2.0, 2.0])
        np.testing.assert_allclose(s.generators, -2.0 * z.generators)


# -------------------------------------------------------------------- reduction


@SETTINGS
@given(zonotopes(max_gens=10), st.sampled_from([1.0, 1.5, 2.0, 3.0]),
       st.sampled_from(["girard", "combastel"]), st.integers(0, 2**32 - 1))
def test_reduce_over_approximates(z: Zonotope, order: float, method: str, seed: int) -> None:
    red = z.reduce(order, method=method)
    assert red.n_generators == min(z.n_generators, math.floor(order * z.dim))
    np.testing.assert_array_equal(red.center, z.center)
    dirs = _directions(seed, 40, z.dim)
    assert np.all(red.support(dirs) >= z.support(dirs) - 1e-9)
    assert np.all(red.contains(z.sample(5, seed)))


def test_reduce_keeps_the_dominant_generator() -> None:
    gens = np.array([[10.0, 0.1, 0.0, 0.2], [10.0, 0.0, 0.1, -0.2]])
    red = Zonotope(np.zeros(2), gens).reduce(1.5)
    assert red.n_generators == 3
    assert any(np.allclose(g, [10.0, 10.0]) for g in red.generators.T)
    np.testing.assert_allclose(red.generators[:, 1:], np.diag([0.3, 0.3]))


def test_reduce_returns_self_when_small_enough() -> None:
    z = Zonotope(np.zeros(2), np.eye(2))
    assert z.reduce(1) is z


# ---------------------------------------------------------------- conversions


@SETTINGS
@given(zonotopes(max_dim=3, max_gens=5), st.integers(0, 2**32 - 1))
def test_to_polytope_is_exact(z: Zonotope, seed: int) -> None:
    poly = z.to_polytope()
    dirs = _directions(seed, 10, z.dim)
    # Same support in every direction = same convex set.
    np.testing.assert_allclose(
        [poly.support(d) for d in dirs], z.support(dirs), atol=1e-7
    )
    rng = np.random.default_rng(seed)
    lb, ub = z.bounds()
    pts = rng.uniform(lb - 0.5, ub + 0.5, (25, z.dim))
    pts = np.vstack([pts, z.sample(5, rng)])
    for x in pts:
        g = _gauge(z, x)
        if abs(g - 1.0) < 1e-6:
            continue  # on the boundary: both answers are right
        assert bool(poly.contains(x, 1e-9)) == (g <= 1.0), (x, g)


def test_to_polytope_of_a_square_and_a_hexagon() -> None:
    sq = Zonotope.from_box([0.0, 0.0], [2.0, 1.0]).to_polytope()
    assert sq.A.shape == (4, 2)
    eye = np.eye(2)
    assert [sq.support(d) for d in (eye[0], eye[1], -eye[0], -eye[1])] == pytest.approx(
        [2.0, 1.0, 0.0, 0.0], abs=1e-12
    )
    hexagon = Zonotope(np.zeros(2), [[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]).to_polytope()
    assert hexagon.A.shape[0] == 6


def test_to_polytope_refuses_too_many_facets() -> None:
    z = Zonotope(np.zeros(4), np.random.default_rng(0).standard_normal((4, 30)))
    with pytest.raises(ValueError, match="max_facets"):
        z.to_polytope(max_facets=1000)


@SETTINGS
@given(zonotopes(max_dim=3, max_gens=6), st.integers(0, 2**32 - 1))
def test_vertices_generate_the_zonotope(z: Zonotope, seed: int) -> None:
    verts = z.vertices
    assert verts.shape[1] == z.dim
    assert np.all(z.contains(verts))
    dirs = _directions(seed, 10, z.dim)
    np.testing.assert_allclose((verts @ dirs.T).max(axis=0), z.support(dirs), atol=1e-9)


def test_vertices_of_a_general_planar_zonotope() -> None:
    gens = np.random.default_rng(3).standard_normal((2, 5))
    assert Zonotope(np.zeros(2), gens).vertices.shape == (10, 2)
    np.testing.assert_allclose(Zonotope([1.0, 2.0]).vertices, [[1.0, 2.0]])


# ------------------------------------------------------------ interval matrices


@SETTINGS
@given(zonotopes(max_gens=4), st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_interval_matrix_inclusion(z: Zonotope, k: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    jc = rng.standard_normal((k, z.dim))
    jr = rng.uniform(0.0, 0.5, (k, z.dim))
    out = interval_matrix_zonotope_product(jc, jr, z)
    assert out.dim == k
    assert out.n_generators == z.n_generators + k
    assert z.interval_matrix_map(jc, jr).support(np.ones(k)) == pytest.approx(
        out.support(np.ones(k))
    )
    pts = z.sample(6, rng)
    for x in pts:
        # A random matrix of the interval, including its vertices (sign extremes).
        delta = rng.uniform(-1.0, 1.0, jr.shape) if rng.random() < 0.5 else rng.choice(
            [-1.0, 1.0], jr.shape
        )
        assert out.contains((jc + delta * jr) @ x)


def test_interval_matrix_inclusion_is_exact_for_a_point_matrix() -> None:
    z = Zonotope([1.0, -1.0], [[1.0, 0.5], [0.0, 1.0]])
    m = np.array([[2.0, 1.0], [0.0, 1.0]])
    out = interval_matrix_zonotope_product(m, np.zeros((2, 2)), z)
    np.testing.assert_allclose(out.center, m @ z.center)
    np.testing.assert_allclose(out.generators[:, :2], m @ z.generators)
    np.testing.assert_allclose(out.generators[:, 2:], 0.0)


def test_interval_matrix_q_formula() -> None:
    z = Zonotope([1.0, -2.0], [[1.0], [0.5]])
    jr = np.array([[0.1, 0.2], [0.0, 0.3]])
    out = interval_matrix_zonotope_product(np.eye(2), jr, z)
    # Q_ii = Σ_j jr[i,j] (|p_j| + Σ_k |S_jk|) with |p|+Σ|S| = (2, 2.5).
    np.testing.assert_allclose(out.generators[:, 1:], np.diag([0.1 * 2 + 0.2 * 2.5, 0.75]))


# ---------------------------------------------------------------- sampling etc.


def test_sample_is_seeded_and_inside() -> None:
    z = Zonotope([0.0, 1.0], [[1.0, 1.0, 0.0], [0.0, 1.0, 2.0]])
    a, b = z.sample(20, 7), z.sample(20, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (20, 2)
    assert np.all(z.contains(a))
    assert z.sample(0, 1).shape == (0, 2)


def test_attributes_and_immutability() -> None:
    z = Zonotope([0.0, 0.0, 0.0], np.ones((3, 6)))
    assert (z.dim, z.n_generators, z.order) == (3, 6, 2.0)
    with pytest.raises(AttributeError):
        z.center = np.ones(3)  # type: ignore[misc]
    with pytest.raises(ValueError):
        z.center[0] = 1.0
    with pytest.raises(ValueError):
        z.generators[0, 0] = 1.0
    assert "Zonotope" in repr(z)


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("center", "generators", "match"),
    [
        ([[0.0]], None, "center"),
        ([], None, "center"),
        ([np.nan, 0.0], None, "center"),
        ([0.0, 0.0], np.ones((3, 2)), "generators"),
        ([0.0, 0.0], np.ones(2), "generators"),
        ([0.0, 0.0], [[np.inf, 0.0], [0.0, 1.0]], "generators"),
    ],
)
def test_constructor_rejects_bad_input(center, generators, match) -> None:
    with pytest.raises(ValueError, match=match):
        Zonotope(center, generators)


def test_operations_reject_bad_input() -> None:
    z = Zonotope(np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="dimension mismatch"):
        _ = z + Zonotope(np.zeros(3))
    with pytest.raises(ValueError, match="vector"):
        _ = z + np.ones(3)
    with pytest.raises(ValueError, match="M"):
        z.linear_map(np.ones((2, 3)))
    with pytest.raises(ValueError, match="M"):
        z.linear_map([[np.nan, 0.0]])
    with pytest.raises(ValueError, match="alpha"):
        z.scale(np.inf)
    with pytest.raises(ValueError, match="order"):
        z.reduce(0.5)
    with pytest.raises(ValueError, match="method"):
        z.reduce(2, method="pca")
    with pytest.raises(ValueError, match="x"):
        z.contains(np.ones(3))
    with pytest.raises(ValueError, match="x"):
        z.contains([np.nan, 0.0])
    with pytest.raises(ValueError, match="tol"):
        z.contains(np.zeros(2), tol=-1.0)
    with pytest.raises(ValueError, match="d"):
        z.support(np.ones((2, 3)))
    with pytest.raises(ValueError, match="n_samples"):
        z.sample(-1)
    with pytest.raises(TypeError, match="rng"):
        z.sample(2, rng="seed")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="lb"):
        Zonotope.from_box([1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="ub"):
        Zonotope.from_box([0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match="MAX_VERTEX_GENERATORS"):
        _ = Zonotope(np.zeros(3), np.random.default_rng(0).standard_normal((3, 20))).vertices
    with pytest.raises(TypeError):
        _ = z + "a"  # type: ignore[operator]


def test_interval_matrix_rejects_bad_input() -> None:
    z = Zonotope(np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="J_center"):
        interval_matrix_zonotope_product(np.eye(3), np.zeros((3, 3)), z)
    with pytest.raises(ValueError, match="J_radius"):
        interval_matrix_zonotope_product(np.eye(2), np.zeros((3, 2)), z)
    with pytest.raises(ValueError, match="J_radius"):
        interval_matrix_zonotope_product(np.eye(2), -np.ones((2, 2)), z)
    with pytest.raises(ValueError, match="J_center"):
        interval_matrix_zonotope_product([[np.nan, 0.0]], np.zeros((1, 2)), z)
    with pytest.raises(TypeError, match="Zonotope"):
        interval_matrix_zonotope_product(np.eye(2), np.zeros((2, 2)), np.zeros(2))  # type: ignore[arg-type]


def test_pontryagin_difference_of_a_polytope_by_a_zonotope() -> None:
    # Polytope.pontryagin_difference duck-types on support((k, n)); check the contract.
    p = Polytope.box([-2.0, -2.0], [2.0, 2.0])
    diff = p - Zonotope.from_box([-0.5, -1.0], [0.5, 1.0])
    lb, ub = diff.bounding_box()
    np.testing.assert_allclose(lb, [-1.5, -1.0], atol=1e-9)
    np.testing.assert_allclose(ub, [1.5, 1.0], atol=1e-9)
