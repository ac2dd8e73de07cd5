"""Tests of ampc.sets.ellipsoid: the set (3.10) and Pol(·) of Section 3.4.1."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.errors import UnboundedSetError
from ampc.sets.ellipsoid import Ellipsoid, default_directions
from ampc.sets.polytope import Polytope

SETTINGS = settings(max_examples=25, deadline=None)


@st.composite
def ellipsoids(draw, min_dim: int = 1, max_dim: int = 5) -> Ellipsoid:
    n = draw(st.integers(min_dim, max_dim))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    # Condition numbers up to ~1e4: thin ellipsoids like late RLS parameter sets.
    rot = np.linalg.qr(rng.standard_normal((n, n)))[0]
    axes = 10.0 ** rng.uniform(-2.0, 2.0, n)
    return Ellipsoid(rng.uniform(-3.0, 3.0, n), rot @ np.diag(axes) @ rot.T)


def _unit(seed: int, k: int, n: int) -> np.ndarray:
    d = np.random.default_rng(seed).standard_normal((k, n))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _boundary(e: Ellipsoid, seed: int, k: int) -> np.ndarray:
    """``c + L u / ||u||`` with ``L`` the Cholesky factor of the shape matrix."""
    u = np.random.default_rng(seed).standard_normal((k, e.dim))
    lower = np.linalg.cholesky(e.shape)
    return e.center + (u / np.linalg.norm(u, axis=1, keepdims=True)) @ lower.T


# ------------------------------------------------------------ contains and support


@SETTINGS
@given(ellipsoids(), st.integers(0, 2**32 - 1))
def test_contains_separates_inside_from_outside(e: Ellipsoid, seed: int) -> None:
    pts = _boundary(e, seed, 20)
    assert np.all(e.contains(pts))
    assert np.all(e.contains(e.center + 0.999 * (pts - e.center), tol=0.0))
    assert not np.any(e.contains(e.center + 1.001 * (pts - e.center)))
    assert e.contains(e.center) is True


@SETTINGS
@given(ellipsoids(), st.integers(0, 2**32 - 1))
def test_support_is_the_maximum_over_the_ellipsoid(e: Ellipsoid, seed: int) -> None:
    dirs = _unit(seed, 8, e.dim)
    h = e.support(dirs)
    pts = _boundary(e, seed + 1, 200)
    # No boundary point exceeds the support value ...
    assert np.all((pts @ dirs.T).max(axis=0) <= h + 1e-9 * (1 + np.abs(h)))
    # ... and it is attained at the point c + Q d / sqrt(d'Qd) of the ellipsoid.
    for d, hd in zip(dirs, h, strict=True):
        x = e.center + e.shape @ d / math.sqrt(d @ e.shape @ d)
        assert e.contains(x, tol=1e-9)
        assert d @ x == pytest.approx(hd, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_support_against_cvxpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 3
    a = rng.standard_normal((n, n))
    e = Ellipsoid(rng.standard_normal(n), a @ a.T + 0.1 * np.eye(n))
    d = rng.standard_normal(n)
    x = cp.Variable(n)
    inv_chol = np.linalg.inv(np.linalg.cholesky(e.shape))
    prob = cp.Problem(cp.Maximize(d @ x), [cp.norm(inv_chol @ (x - e.center), 2) <= 1])
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    assert e.support(d) == pytest.approx(prob.value, rel=1e-6, abs=1e-6)


@SETTINGS
@given(ellipsoids(), st.integers(0, 2**32 - 1))
def test_bounding_box_is_tight_and_sample_is_inside(e: Ellipsoid, seed: int) -> None:
    lb, ub = e.bounding_box()
    eye = np.eye(e.dim)
    np.testing.assert_allclose(ub, e.support(eye), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lb, -e.support(-eye), rtol=1e-12, atol=1e-12)
    pts = e.sample(50, seed)
    assert pts.shape == (50, e.dim)
    assert np.all(e.contains(pts))
    assert np.all((pts >= lb - 1e-9) & (pts <= ub + 1e-9))
    assert np.all(e.contains(e.boundary_points(10, seed), tol=1e-9))


def test_sample_is_uniform_in_a_disc() -> None:
    # For the uniform distribution on the unit disc P(|x| <= 1/2) = 1/4.
    pts = Ellipsoid.ball(np.zeros(2), 1.0).sample(20000, 0)
    frac = float(np.mean(np.linalg.norm(pts, axis=1) <= 0.5))
    assert frac == pytest.approx(0.25, abs=0.015)
    np.testing.assert_array_equal(pts, Ellipsoid.ball(np.zeros(2), 1.0).sample(20000, 0))


# -------------------------------------------------------------- constructors, maps


@SETTINGS
@given(st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_from_quadratic_is_the_rls_set(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    gamma = a @ a.T + 0.5 * np.eye(n)
    theta_hat, level = rng.standard_normal(n), float(rng.uniform(0.1, 3.0))
    e = Ellipsoid.from_quadratic(theta_hat, gamma, level)
    np.testing.assert_allclose(e.shape, level * np.linalg.inv(gamma), rtol=1e-10, atol=1e-12)
    pts = theta_hat + rng.uniform(-3, 3, (200, n))
    q = np.einsum("ij,jk,ik->i", pts - theta_hat, gamma, pts - theta_hat)
    clear = np.abs(q - level) > 1e-6 * level
    np.testing.assert_array_equal(e.contains(pts[clear], tol=0.0), q[clear] <= level)


def test_volume_and_ball() -> None:
    e = Ellipsoid([1.0, 2.0], np.diag([4.0, 9.0]))
    assert e.volume() == pytest.approx(math.pi * 2.0 * 3.0)
    assert Ellipsoid.ball(np.zeros(3), 2.0).volume() == pytest.approx(4.0 / 3.0 * math.pi * 8.0)
    assert Ellipsoid([0.0], [[0.25]]).volume() == pytest.approx(1.0)


@SETTINGS
@given(ellipsoids(), st.integers(0, 2**32 - 1))
def test_linear_map_and_translation(e: Ellipsoid, seed: int) -> None:
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, e.dim + 1))
    mat = rng.standard_normal((k, e.dim))
    image = mat @ e
    assert image.dim == k
    pts = e.sample(30, rng)
    assert np.all(image.contains(pts @ mat.T, tol=1e-9))
    dirs = _unit(seed, 4, k)
    np.testing.assert_allclose(image.support(dirs), e.support(dirs @ mat), rtol=1e-8, atol=1e-9)
    if k == e.dim:
        assert image.volume() == pytest.approx(abs(np.linalg.det(mat)) * e.volume(), rel=1e-8)
    v = rng.standard_normal(e.dim)
    for moved in (e + v, v + e):
        np.testing.assert_allclose(moved.center, e.center + v)
        np.testing.assert_array_equal(moved.shape, e.shape)
    np.testing.assert_allclose((e - v).center, e.center - v)


# ------------------------------------------------------------------- Pol(·)


@SETTINGS
@given(ellipsoids(), st.integers(0, 2**32 - 1))
def test_outer_polytope_contains_the_ellipsoid(e: Ellipsoid, seed: int) -> None:
    poly = e.outer_polytope()
    assert isinstance(poly, Polytope)
    assert poly.is_bounded
    assert np.all(poly.contains(_boundary(e, seed, 100), tol=1e-9))
    # Each facet is tangent: it touches the ellipsoid.
    a = poly.A / np.linalg.norm(poly.A, axis=1, keepdims=True)
    np.testing.assert_allclose(
        poly.b / np.linalg.norm(poly.A, axis=1), e.support(a), rtol=1e-9, atol=1e-9
    )


def test_outer_polytope_tightens_with_more_directions() -> None:
    e = Ellipsoid([0.5, -1.0], [[2.0, 0.7], [0.7, 1.0]])
    volumes = [e.outer_polytope(k).volume() for k in (4, 8, 32, 128)]
    assert all(v1 > v2 for v1, v2 in zip(volumes, volumes[1:], strict=False))
    assert volumes[-1] == pytest.approx(e.volume(), rel=1e-3)
    assert all(v >= e.volume() for v in volumes)


def test_outer_polytope_with_explicit_directions() -> None:
    e = Ellipsoid(np.zeros(2), np.diag([4.0, 1.0]))
    poly = e.outer_polytope(directions=[[2.0, 0.0], [-1.0, 0.0], [0.0, 3.0], [0.0, -1.0]])
    lb, ub = poly.bounding_box()
    np.testing.assert_allclose(lb, [-2.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(ub, [2.0, 1.0], atol=1e-9)


@pytest.mark.parametrize(("dim", "k"), [(1, 2), (2, 3), (2, 16), (3, 6), (3, 20), (5, 10), (6, 40)])
def test_default_directions_positively_span(dim: int, k: int) -> None:
    dirs = default_directions(dim, k)
    assert dirs.shape == (k, dim)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    poly = Ellipsoid(np.zeros(dim), np.eye(dim)).outer_polytope(directions=dirs)
    assert poly.is_bounded


@SETTINGS
@given(ellipsoids(max_dim=4), st.integers(0, 2**32 - 1))
def test_intersect_contains_the_intersection(e: Ellipsoid, seed: int) -> None:
    rng = np.random.default_rng(seed)
    # A box through the centre that cuts the ellipsoid.
    lb, ub = e.bounding_box()
    cut = rng.uniform(lb, ub)
    box = Polytope.box(lb - 1.0, np.where(rng.random(e.dim) < 0.5, cut, ub + 1.0))
    out = e.intersect(box)
    pts = e.sample(200, rng)
    both = pts[box.contains(pts)]
    assert np.all(out.contains(both, tol=1e-9))
    # ... and the result lies in both Pol(E) and the polytope.
    assert out.is_subset(box)
    assert out.is_subset(e.outer_polytope())


def test_recursive_parameter_set_update_keeps_the_true_parameter() -> None:
    # Θ̄_k = Pol(Θ̂_k) ∩ Θ̄_{k-1} (Section 3.4.1) with shrinking ellipsoids around θ*.
    rng = np.random.default_rng(4)
    theta_star = np.array([0.3, -0.2])
    theta_bar = Polytope.box([-1.0, -1.0], [1.0, 1.0])
    gamma, level = np.eye(2), 2.0
    for _ in range(6):
        w = rng.standard_normal((2, 2))
        gamma = 0.9 * gamma + w.T @ w
        level *= 0.9
        # An estimate inside the (3.10) ball around θ*: θ* ∈ Θ̂_k holds by construction.
        step = rng.standard_normal(2)
        step *= 0.9 * math.sqrt(level / (step @ gamma @ step))
        theta_hat = Ellipsoid.from_quadratic(theta_star + step, gamma, level)
        assert theta_hat.contains(theta_star)
        theta_bar = theta_hat.intersect(theta_bar).minimal()
        assert theta_bar.contains(theta_star)
    assert theta_bar.volume() < 4.0


# ------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("center", "shape", "match"),
    [
        ([0.0, 0.0], [[1.0, 0.5], [0.0, 1.0]], "symmetric"),
        ([0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]], "positive definite"),
        ([0.0, 0.0], [[1.0, 0.0], [0.0, 0.0]], "positive definite"),
        ([0.0, 0.0], [[1.0, 0.0], [0.0, 1e-20]], "positive definite"),
        ([0.0, 0.0], np.eye(3), "shape"),
        ([0.0, 0.0], np.ones(2), "shape"),
        ([0.0, np.nan], np.eye(2), "center"),
        ([0.0, 0.0], [[np.inf, 0.0], [0.0, 1.0]], "shape"),
        ([[0.0]], [[1.0]], "center"),
        ([], np.zeros((0, 0)), "center"),
    ],
)
def test_constructor_rejects_bad_input(center, shape, match) -> None:
    with pytest.raises(ValueError, match=match):
        Ellipsoid(center, shape)


def test_operations_reject_bad_input() -> None:
    e = Ellipsoid(np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="level"):
        Ellipsoid.from_quadratic(np.zeros(2), np.eye(2), 0.0)
    with pytest.raises(ValueError, match="P"):
        Ellipsoid.from_quadratic(np.zeros(2), -np.eye(2), 1.0)
    with pytest.raises(ValueError, match="radius"):
        Ellipsoid.ball(np.zeros(2), -1.0)
    with pytest.raises(ValueError, match="x"):
        e.contains(np.ones(3))
    with pytest.raises(ValueError, match="tol"):
        e.contains(np.ones(2), tol=np.nan)
    with pytest.raises(ValueError, match="d"):
        e.support([np.inf, 0.0])
    with pytest.raises(ValueError, match="full row rank"):
        e.linear_map([[1.0, 1.0], [2.0, 2.0]])
    with pytest.raises(ValueError, match="rows"):
        e.linear_map(np.ones((3, 2)))
    with pytest.raises(ValueError, match="M"):
        e.linear_map(np.ones((1, 3)))
    with pytest.raises(ValueError, match="vector"):
        _ = e + np.ones(3)
    with pytest.raises(ValueError, match="zero rows"):
        e.outer_polytope(directions=[[1.0, 0.0], [0.0, 0.0], [-1.0, 1.0]])
    with pytest.raises(ValueError, match="directions"):
        e.outer_polytope(directions=np.ones((3, 3)))
    with pytest.raises(UnboundedSetError, match="positively span"):
        e.outer_polytope(directions=[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    with pytest.raises(ValueError, match="either"):
        e.outer_polytope(4, directions=np.eye(2))
    with pytest.raises(ValueError, match="n_directions"):
        e.outer_polytope(2)
    with pytest.raises(ValueError, match="n_directions"):
        Ellipsoid(np.zeros(3), np.eye(3)).outer_polytope(5)
    with pytest.raises(ValueError, match="dimension mismatch"):
        e.intersect(Polytope.box(np.zeros(3), np.ones(3)))
    with pytest.raises(TypeError, match="Polytope"):
        e.intersect(np.eye(2))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_samples"):
        e.sample(-2)
    with pytest.raises(AttributeError):
        e.center = np.ones(2)  # type: ignore[misc]
    with pytest.raises(ValueError):
        e.shape[0, 0] = 2.0


def test_pontryagin_difference_of_a_polytope_by_an_ellipsoid() -> None:
    # Polytope.pontryagin_difference duck-types on support((k, n)); check the contract.
    diff = Polytope.box([-2.0, -2.0], [2.0, 2.0]) - Ellipsoid(np.zeros(2), np.diag([1.0, 0.25]))
    lb, ub = diff.bounding_box()
    np.testing.assert_allclose(lb, [-1.0, -1.5], atol=1e-9)
    np.testing.assert_allclose(ub, [1.0, 1.5], atol=1e-9)
