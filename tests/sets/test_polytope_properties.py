"""Property tests of ampc.sets.Polytope: every set operation against its definition.

Strategies: random boxes, point clouds -> from_vertices in dims 1-4 (integer grids give
exact degeneracies such as segments and points; Gaussian clouds give generic hulls),
random H-polytopes (random rows around the origin, bounded by a box) and random maps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from ampc.sets import Polytope

SETTINGS = settings(max_examples=30, deadline=None)
DIMS = st.integers(1, 4)
SEEDS = st.integers(0, 2**32 - 1)


@st.composite
def boxes(draw: st.DrawFn, dim: int | None = None) -> Polytope:
    n = draw(DIMS) if dim is None else dim
    rng = np.random.default_rng(draw(SEEDS))
    lb = rng.uniform(-3.0, 3.0, n)
    return Polytope.box(lb, lb + rng.uniform(0.2, 4.0, n))


@st.composite
def grid_clouds(draw: st.DrawFn, dim: int | None = None) -> np.ndarray:
    """Points on a half-integer grid: exact lower-dimensional cases appear often."""
    n = draw(DIMS) if dim is None else dim
    k = draw(st.integers(1, 8))
    flat = draw(st.lists(st.integers(-4, 4), min_size=k * n, max_size=k * n))
    return 0.5 * np.array(flat, dtype=float).reshape(k, n)


@st.composite
def gauss_clouds(draw: st.DrawFn, dim: int | None = None) -> np.ndarray:
    n = draw(DIMS) if dim is None else dim
    k = draw(st.integers(n + 1, 3 * n + 4))
    rng = np.random.default_rng(draw(SEEDS))
    return rng.normal(size=(k, n)) * rng.uniform(0.3, 3.0)


@st.composite
def h_polytopes(draw: st.DrawFn, dim: int | None = None) -> Polytope:
    """Random rows a_i·x <= b_i with b_i > 0 (origin inside), cut by a box."""
    n = draw(DIMS) if dim is None else dim
    rng = np.random.default_rng(draw(SEEDS))
    m = int(rng.integers(n + 1, 4 * n + 3))
    A = rng.normal(size=(m, n))
    b = rng.uniform(0.5, 3.0, m)
    return Polytope(A, b) & Polytope.box(-4.0 * np.ones(n), 4.0 * np.ones(n))


def polytopes(dim: int | None = None) -> st.SearchStrategy[Polytope]:
    return st.one_of(
        boxes(dim),
        grid_clouds(dim).map(Polytope.from_vertices),
        gauss_clouds(dim).map(Polytope.from_vertices),
        h_polytopes(dim),
    )


@st.composite
def polytope_pairs(draw: st.DrawFn) -> tuple[Polytope, Polytope]:
    n = draw(DIMS)
    return draw(polytopes(n)), draw(polytopes(n))


def _lp_support(P: Polytope, d: np.ndarray) -> float:
    """Independent support value: scipy's HiGHS dual simplex on the raw rows."""
    res = linprog(-d, A_ub=P.A, b_ub=P.b, bounds=[(None, None)] * P.dim, method="highs-ds")
    assert res.status == 0
    return float(-res.fun)


def _margin(P: Polytope, X: np.ndarray) -> np.ndarray:
    """Largest normalised row violation at each point (<= 0 inside)."""
    norms = np.linalg.norm(P.A, axis=1)
    return ((X @ P.A.T - P.b) / norms).max(axis=1)


def _points_around(P: Polytope, k: int, rng: np.random.Generator) -> np.ndarray:
    lb, ub = P.bounding_box()
    pad = 0.3 * (ub - lb) + 0.1
    return rng.uniform(lb - pad, ub + pad, size=(k, P.dim))


# --------------------------------------------------------------------------- V/H agreement


@SETTINGS
@given(st.one_of(grid_clouds(), gauss_clouds()))
def test_from_vertices_contains_points_and_vertices_are_input_points(V: np.ndarray) -> None:
    P = Polytope.from_vertices(V)
    assert np.all(P.contains(V, tol=1e-7))
    # Each vertex of the hull is one of the input points.
    dist = np.abs(P.vertices[:, None, :] - V[None, :, :]).max(axis=2).min(axis=1)
    assert np.all(dist <= 1e-7)


@SETTINGS
@given(st.one_of(grid_clouds(), gauss_clouds()))
def test_bounding_box_of_hull_is_vertex_min_max(V: np.ndarray) -> None:
    lb, ub = Polytope.from_vertices(V).bounding_box()
    np.testing.assert_allclose(lb, V.min(axis=0), atol=1e-7)
    np.testing.assert_allclose(ub, V.max(axis=0), atol=1e-7)


@SETTINGS
@given(polytopes(), SEEDS)
def test_vertices_roundtrip_gives_same_set(P: Polytope, seed: int) -> None:
    Q = Polytope.from_vertices(P.vertices)
    assert Q == P
    # Membership agrees on random points away from the boundary.
    X = _points_around(P, 200, np.random.default_rng(seed))
    clear = np.abs(_margin(P, X)) > 1e-6
    assert np.array_equal(P.contains(X)[clear], Q.contains(X)[clear])


# --------------------------------------------------------------------------- support function


@SETTINGS
@given(polytopes(), SEEDS)
def test_support_matches_independent_lp_and_vertex_max(P: Polytope, seed: int) -> None:
    D = np.random.default_rng(seed).normal(size=(5, P.dim))
    h = P.support(D)
    assert h.shape == (5,)
    h_vertex = (D @ P.vertices.T).max(axis=1)
    np.testing.assert_allclose(h, h_vertex, atol=1e-7)
    for d, hd in zip(D, h, strict=True):
        assert math.isclose(hd, _lp_support(P, d), abs_tol=1e-6)
        # The single-direction call goes through the LP path.
        assert math.isclose(P.support(d), hd, abs_tol=1e-7)


# --------------------------------------------------------------------------- Minkowski sum


@SETTINGS
@given(polytope_pairs(), SEEDS)
def test_minkowski_sum_vertices_and_support(pair: tuple[Polytope, Polytope], seed: int) -> None:
    P, Q = pair
    S = P + Q
    sums = (P.vertices[:, None, :] + Q.vertices[None, :, :]).reshape(-1, P.dim)
    # Every vertex of P ⊕ Q is a sum of a vertex of P and a vertex of Q ...
    dist = np.abs(S.vertices[:, None, :] - sums[None, :, :]).max(axis=2).min(axis=1)
    assert np.all(dist <= 1e-7)
    # ... and every pairwise sum lies in P ⊕ Q.
    assert np.all(S.contains(sums, tol=1e-7))
    # Support functions add.
    D = np.random.default_rng(seed).normal(size=(6, P.dim))
    np.testing.assert_allclose(S.support(D), P.support(D) + Q.support(D), atol=1e-7)


@SETTINGS
@given(polytopes(), SEEDS)
def test_translation_is_exact_in_both_operand_orders(P: Polytope, seed: int) -> None:
    v = np.random.default_rng(seed).normal(size=P.dim)
    for T in (P + v, v + P, P.minkowski_sum(v)):
        np.testing.assert_allclose(T.A, P.A)
        np.testing.assert_allclose(T.b, P.b + P.A @ v)
    X = P.sample(20, seed)
    assert np.all((P + v).contains(X + v, tol=1e-7))
    assert (P - v) == (P + (-v))


# --------------------------------------------------------------------------- Pontryagin


@SETTINGS
@given(polytope_pairs(), SEEDS)
def test_pontryagin_difference_is_sound_and_maximal(
    pair: tuple[Polytope, Polytope], seed: int
) -> None:
    P, Q0 = pair
    # Shrink and centre Q so that P ⊖ Q is often non-empty.
    c, _ = Q0.chebyshev_center()
    Q = 0.3 * (Q0 - c)
    D = P - Q
    rng = np.random.default_rng(seed)
    if not D.is_empty:
        # Soundness: (P ⊖ Q) ⊕ Q ⊆ P.
        assert (D + Q).is_subset(P, tol=1e-7)
    X = _points_around(P, 100, rng)
    inside_D = D.contains(X)
    for x, ok in zip(X, inside_D, strict=True):
        shifted = x + Q.vertices
        if ok:
            assert np.all(P.contains(shifted, tol=1e-7))
        elif _margin(D, x[None])[0] > 1e-6:
            # Maximality: a point clearly outside P ⊖ Q is pushed out of P by a vertex of Q.
            assert not np.all(P.contains(shifted, tol=1e-9))


def test_pontryagin_difference_empty_result_and_point_result() -> None:
    P = Polytope.box([-1.0, -1.0], [1.0, 1.0])
    assert (P - 2.0 * P).is_empty
    assert (P - 2.0 * P).minimal() == Polytope.empty(2)
    point = P - P
    assert not point.is_empty
    np.testing.assert_allclose(point.vertices, [[0.0, 0.0]], atol=1e-12)
    assert point.volume() == 0.0


def test_pontryagin_difference_with_unbounded_subtrahend_is_empty() -> None:
    P = Polytope.box([-1.0, -1.0], [1.0, 1.0])
    half_plane = Polytope([[1.0, 0.0]], [0.0])
    assert (P - half_plane).is_empty


# --------------------------------------------------------------------------- intersection


@SETTINGS
@given(polytope_pairs(), SEEDS)
def test_intersection_membership_on_samples(pair: tuple[Polytope, Polytope], seed: int) -> None:
    P, Q = pair
    I_ = P & Q
    assert I_.n_constraints == P.n_constraints + Q.n_constraints
    rng = np.random.default_rng(seed)
    X = np.vstack([_points_around(P, 100, rng), _points_around(Q, 100, rng)])
    clear = (np.abs(_margin(P, X)) > 1e-7) & (np.abs(_margin(Q, X)) > 1e-7)
    both = P.contains(X) & Q.contains(X)
    assert np.array_equal(I_.contains(X)[clear], both[clear])
    if not I_.is_empty:
        assert I_.is_subset(P, tol=1e-7) and I_.is_subset(Q, tol=1e-7)


# --------------------------------------------------------------------------- linear map


@st.composite
def polytope_and_matrix(draw: st.DrawFn) -> tuple[Polytope, np.ndarray]:
    n = draw(DIMS)
    P = draw(polytopes(n))
    rng = np.random.default_rng(draw(SEEDS))
    p = draw(st.sampled_from([n, n, 1, n + 1, max(1, n - 1)]))
    M = rng.normal(size=(p, n))
    if draw(st.booleans()) and p == n and n > 1:
        M[-1] = M[0]  # singular square map
    return P, M


@SETTINGS
@given(polytope_and_matrix(), SEEDS)
def test_linear_map_contains_images_of_samples(
    case: tuple[Polytope, np.ndarray], seed: int
) -> None:
    P, M = case
    MP = M @ P
    assert MP.dim == M.shape[0]
    X = P.sample(50, seed)
    assert np.all(MP.contains(X @ M.T, tol=1e-6))
    assert np.all(MP.contains(P.vertices @ M.T, tol=1e-6))


@SETTINGS
@given(polytopes(), SEEDS)
def test_invertible_linear_map_membership_is_exact(P: Polytope, seed: int) -> None:
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(P.dim, P.dim)) + 2.0 * np.eye(P.dim)
    if np.linalg.cond(M) > 1e6:
        M = np.eye(P.dim) * 1.5
    MP = P.linear_map(M)
    Y = _points_around(MP, 200, rng)
    X = np.linalg.solve(M, Y.T).T
    clear = np.abs(_margin(P, X)) > 1e-7
    assert np.array_equal(MP.contains(Y)[clear], P.contains(X)[clear])


def test_projection_and_lifting_through_vertices() -> None:
    P = Polytope.box([0.0, -1.0, 2.0], [1.0, 1.0, 5.0])
    proj = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ P
    assert proj == Polytope.box([0.0, 2.0], [1.0, 5.0])
    seg = Polytope.box([-1.0], [2.0])
    lifted = np.array([[1.0], [2.0]]) @ seg
    np.testing.assert_allclose(
        np.sort(lifted.vertices, axis=0), [[-1.0, -2.0], [2.0, 4.0]], atol=1e-12
    )
    assert lifted.volume() == 0.0
    assert (-P) == Polytope.box([-1.0, -1.0, -5.0], [0.0, 1.0, -2.0])


# --------------------------------------------------------------------------- scale / hull


@SETTINGS
@given(polytopes(), st.floats(0.1, 5.0))
def test_scale_multiplies_vertices_and_support(P: Polytope, a: float) -> None:
    aP = a * P
    assert aP == Polytope.from_vertices(a * P.vertices)
    d = np.ones(P.dim)
    assert math.isclose(aP.support(d), a * P.support(d), rel_tol=1e-9, abs_tol=1e-9)
    assert (P * a) == aP


@SETTINGS
@given(polytope_pairs())
def test_hull_contains_both_and_uses_their_vertices(pair: tuple[Polytope, Polytope]) -> None:
    P, Q = pair
    H = P.hull(Q)
    assert P.is_subset(H, tol=1e-7) and Q.is_subset(H, tol=1e-7)
    union = np.vstack([P.vertices, Q.vertices])
    dist = np.abs(H.vertices[:, None, :] - union[None, :, :]).max(axis=2).min(axis=1)
    assert np.all(dist <= 1e-7)


# --------------------------------------------------------------------------- minimal


@SETTINGS
@given(polytopes(), SEEDS)
def test_minimal_same_set_fewer_rows_unit_norm(P: Polytope, seed: int) -> None:
    rng = np.random.default_rng(seed)
    # Add rows that are redundant by construction: shifted-out copies and a big box.
    extra_A = P.A[rng.integers(0, P.n_constraints, 3)] * rng.uniform(0.5, 2.0, (3, 1))
    extra_b = P.support(extra_A) + rng.uniform(0.0, 1.0, 3)
    R = Polytope(np.vstack([P.A, extra_A]), np.concatenate([P.b, extra_b]))
    lb, ub = P.bounding_box()
    R = R & Polytope.box(lb - (ub - lb) - 1.0, ub + (ub - lb) + 1.0)
    Rm = R.minimal()
    assert Rm == R
    assert Rm.n_constraints <= P.n_constraints + P.dim * 2  # equalities come as pairs
    assert Rm.n_constraints <= R.n_constraints - 3
    np.testing.assert_allclose(np.linalg.norm(Rm.A, axis=1), 1.0)
    assert Rm.minimal() is Rm
    # Every remaining row is a supporting half-space (touches the set).
    np.testing.assert_allclose(Rm.support(Rm.A), Rm.b, atol=1e-7)


def test_minimal_of_box_with_duplicates_is_the_box() -> None:
    P = Polytope.box([0.0, 0.0], [1.0, 2.0])
    R = Polytope(np.vstack([P.A, 3.0 * P.A, [[1.0, 1.0]]]), np.concatenate([P.b, 3 * P.b, [9]]))
    Rm = R.minimal()
    assert Rm.n_constraints == 4
    assert Rm == P


# --------------------------------------------------------------------------- scalar quantities


@SETTINGS
@given(boxes())
def test_box_volume_center_and_contains(P: Polytope) -> None:
    lb, ub = -P.b[P.dim :], P.b[: P.dim]
    assert math.isclose(P.volume(), float(np.prod(ub - lb)), rel_tol=1e-9)
    c, r = P.chebyshev_center()
    assert math.isclose(r, float(np.min(ub - lb)) / 2.0, rel_tol=1e-9)
    # Along the narrowest axis the centre is the midpoint.
    i = int(np.argmin(ub - lb))
    assert math.isclose(c[i], (lb[i] + ub[i]) / 2.0, abs_tol=1e-9)
    assert P.contains(c)
    assert P.contains((lb + ub) / 2.0)
    assert not P.contains(ub + 1e-3)
    assert P.contains(ub + 1e-10)
    assert not P.contains(ub + 1e-10, tol=0.0)
    box_lb, box_ub = P.bounding_box()
    np.testing.assert_allclose(box_lb, lb, atol=1e-12)
    np.testing.assert_allclose(box_ub, ub, atol=1e-12)


@SETTINGS
@given(st.integers(1, 5), SEEDS)
def test_simplex_volume_is_det_over_factorial(n: int, seed: int) -> None:
    V = np.random.default_rng(seed).normal(size=(n + 1, n))
    expected = abs(np.linalg.det(V[1:] - V[0])) / math.factorial(n)
    if expected < 1e-3:
        V[1:] += np.eye(n)
        expected = abs(np.linalg.det(V[1:] - V[0])) / math.factorial(n)
    assert math.isclose(Polytope.from_vertices(V).volume(), expected, rel_tol=1e-8)


@SETTINGS
@given(polytopes())
def test_chebyshev_ball_is_inside(P: Polytope) -> None:
    c, r = P.chebyshev_center()
    assert P.contains(c, tol=1e-7)
    # The ball of radius r around c is inside: support of the ball <= b.
    norms = np.linalg.norm(P.A, axis=1)
    assert np.all(P.A @ c + r * norms <= P.b + 1e-7)


def test_lower_dimensional_volume_and_center() -> None:
    seg = Polytope.from_vertices([[0.0, 0.0], [1.0, 1.0]])
    assert seg.volume() == 0.0
    c, r = seg.chebyshev_center()
    assert r == pytest.approx(0.0, abs=1e-9)
    assert seg.contains(c, tol=1e-7)
    assert Polytope.box([2.0], [5.0]).volume() == pytest.approx(3.0)
    assert Polytope.empty(3).volume() == 0.0


# --------------------------------------------------------------------------- inclusion / equality


@SETTINGS
@given(polytopes(), st.floats(1.05, 3.0))
def test_is_subset_of_scaled_chebyshev_centered_copy(P: Polytope, a: float) -> None:
    c, _ = P.chebyshev_center()
    P0 = P - c  # centred so that scaling grows it around an interior point
    big = a * P0
    assert P0.is_subset(big) and P0 <= big
    if P.volume() > 1e-6:
        assert not big.is_subset(P0)
        assert P0 != big
    assert P0 == P0.minimal()


def test_empty_and_full_space_inclusion() -> None:
    P = Polytope.box([0.0], [1.0])
    E = Polytope.empty(1)
    R = Polytope.full_space(1)
    assert E.is_empty and E <= P and not (P <= E)
    assert P <= R and not (R <= P)
    assert not R.is_bounded and R.contains([1e6])
    assert (P & R) == P
    assert E.minimal() == E
    assert P != "not a polytope"


# --------------------------------------------------------------------------- sampling


@SETTINGS
@given(polytopes(), SEEDS)
def test_samples_are_inside_and_reproducible(P: Polytope, seed: int) -> None:
    X = P.sample(40, seed)
    assert X.shape == (40, P.dim)
    assert np.all(P.contains(X, tol=1e-7))
    np.testing.assert_array_equal(X, P.sample(40, seed))
    assert P.sample(0, seed).shape == (0, P.dim)


def test_samples_are_uniform_on_a_triangle_and_a_segment() -> None:
    tri = Polytope.from_vertices([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    X = tri.sample(20000, 1)
    np.testing.assert_allclose(X.mean(axis=0), [2 / 3, 2 / 3], atol=0.02)
    # The sub-triangle x+y <= 1 has a quarter of the area.
    assert abs(np.mean(X.sum(axis=1) <= 1.0) - 0.25) < 0.015
    seg = Polytope.from_vertices([[0.0, 0.0], [1.0, 2.0]])
    S = seg.sample(20000, 2)
    assert np.all(seg.contains(S, tol=1e-7))
    assert abs(np.mean(S[:, 0] <= 0.25) - 0.25) < 0.015


# --------------------------------------------------------------------------- value semantics


def test_arrays_are_read_only_and_instances_immutable() -> None:
    P = Polytope.box([0.0, 0.0], [1.0, 1.0])
    for arr in (P.A, P.b, P.vertices):
        assert not arr.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 5.0
    with pytest.raises(AttributeError, match="immutable"):
        P.foo = 1  # type: ignore[attr-defined]
    A = np.eye(2)
    Q = Polytope(A, [1.0, 1.0])
    A[0, 0] = 7.0  # the caller's array is copied, not aliased
    assert Q.A[0, 0] == 1.0
    with pytest.raises(TypeError, match="unhashable"):
        hash(P)


def test_pickle_roundtrip_and_repr() -> None:
    import pickle

    P = Polytope.from_vertices([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    Q = pickle.loads(pickle.dumps(P))
    assert Q == P
    assert "dim=2" in repr(P) and "n_constraints=3" in repr(P) and "bounded=True" in repr(P)
    assert "empty" in repr(Polytope.empty(2))
    assert "bounded=False" in repr(Polytope([[1.0, 0.0]], [1.0]))


# --------------------------------------------------------------------------- thin sets from H


@SETTINGS
@given(st.integers(2, 4).flatmap(h_polytopes), SEEDS)
def test_hyperplane_cut_is_lower_dimensional_and_exact(P: Polytope, seed: int) -> None:
    rng = np.random.default_rng(seed)
    c, _ = P.chebyshev_center()
    a = rng.normal(size=P.dim)
    a /= np.linalg.norm(a)
    cut = P & Polytope(np.vstack([a, -a]), [a @ c, -(a @ c)])
    V = cut.vertices
    np.testing.assert_allclose(V @ a, a @ c, atol=1e-8)
    assert np.all(P.contains(V, tol=1e-8))
    assert cut.volume() == 0.0
    assert cut.chebyshev_center()[1] == pytest.approx(0.0, abs=1e-9)
    D = rng.normal(size=(4, P.dim))
    for d, hd in zip(D, cut.support(D), strict=True):
        res = linprog(-d, A_ub=cut.A, b_ub=cut.b, bounds=[(None, None)] * P.dim, method="highs")
        assert math.isclose(hd, -res.fun, abs_tol=1e-6)
    assert np.all(cut.contains(cut.sample(20, seed), tol=1e-8))
    assert Polytope.from_vertices(V) == cut


class _Ball:
    """A Euclidean ball exposing only ``dim`` and ``support`` (duck-typed subtrahend)."""

    def __init__(self, centre: np.ndarray, radius: float) -> None:
        self.centre, self.radius, self.dim = centre, radius, centre.shape[0]

    def support(self, D: np.ndarray) -> np.ndarray:
        return D @ self.centre + self.radius * np.linalg.norm(D, axis=1)


@SETTINGS
@given(polytopes(), st.floats(0.0, 0.5), SEEDS)
def test_pontryagin_difference_with_any_support_set(P: Polytope, r: float, seed: int) -> None:
    centre = np.random.default_rng(seed).normal(size=P.dim) * 0.1
    D = P - _Ball(centre, r)
    norms = np.linalg.norm(P.A, axis=1)
    np.testing.assert_allclose(D.b, P.b - P.A @ centre - r * norms, atol=1e-12)
    np.testing.assert_array_equal(D.A, P.A)


def test_one_dimensional_point_and_interval() -> None:
    point = Polytope([[1.0], [-1.0]], [0.5, -0.5])
    np.testing.assert_allclose(point.vertices, [[0.5]])
    assert point.volume() == 0.0
    interval = Polytope([[2.0], [-1.0], [1.0]], [4.0, 1.0, 3.0])
    np.testing.assert_allclose(np.sort(interval.vertices, axis=0), [[-1.0], [2.0]])
    assert interval.volume() == pytest.approx(3.0)
    assert interval.minimal().n_constraints == 2


@SETTINGS
@given(st.one_of(gauss_clouds(), grid_clouds()), SEEDS)
def test_minimal_from_vertices_and_from_lps_agree(V: np.ndarray, seed: int) -> None:
    P = Polytope.from_vertices(V)  # vertices cached: facets read off the vertices
    rng = np.random.default_rng(seed)
    extra = rng.normal(size=(3, P.dim))
    R = Polytope(np.vstack([P.A, extra]), np.concatenate([P.b, P.support(extra) + 0.5]))
    fresh = Polytope(R.A, R.b)  # no cached vertices: cddlib's LP canonicalisation
    via_vertices = Polytope._raw(R.A, R.b, vertices=P.vertices).minimal()
    via_lps = fresh.minimal()
    assert via_vertices == via_lps == P
    assert via_vertices.n_constraints == via_lps.n_constraints


def test_sampling_paths_are_uniform_thin_sliver_and_embedded_triangle() -> None:
    # A diagonal sliver: under 1e-3 of its bounding box, so rejection gives way to the
    # triangulation; the mean must still be the centroid.
    sliver = Polytope.from_vertices([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0 + 1e-4]])
    X = sliver.sample(20000, 3)
    assert np.all(sliver.contains(X, tol=1e-9))
    np.testing.assert_allclose(X.mean(axis=0), sliver.vertices.mean(axis=0), atol=0.01)
    # A triangle in R^3 (affine rank 2): uniform on its plane.
    V = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 2.0, 1.0]])
    tri = Polytope.from_vertices(V)
    Y = tri.sample(20000, 4)
    np.testing.assert_allclose(Y[:, 2], 1.0, atol=1e-12)
    np.testing.assert_allclose(Y.mean(axis=0), V.mean(axis=0), atol=0.02)
    assert abs(np.mean(Y[:, 0] + Y[:, 1] <= 1.0) - 0.25) < 0.015
