"""Tests of ampc.invariance: MPI/RPI sets, mRPI outer approximation, contractive sets."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.optimize
import scipy.spatial
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ampc.errors import ConvergenceError, EmptySetError, InfeasibleProblemError
from ampc.invariance import (
    contractive_polytope,
    invariant_recursion,
    is_invariant,
    maximal_positive_invariant,
    minimal_rpi_outer,
    nonnegative_multipliers,
    tube_shape_matrix,
)
from ampc.models.examples import ch3_linear_example
from ampc.sets.polytope import Polytope

TOL = 1e-7

# Thesis Section 3.5 example (one source of the data: ampc.models.examples).
_EX = ch3_linear_example()
A0, (A1, A2) = _EX.system.A0, _EX.system.A_list
B0, (B1, B2) = _EX.system.B0, _EX.system.B_list
K_THESIS = _EX.K
THETA_STAR = _EX.theta_true


def phi(theta):
    A = A0 + A1 * theta[0] + A2 * theta[1]
    B = B0 + B1 * theta[0] + B2 * theta[1]
    return A + B @ K_THESIS


def circumscribed_polygon(m):
    r = 1.0 / np.cos(np.pi / m)
    ang = 2 * np.pi * np.arange(m) / m
    return r * np.column_stack([np.cos(ang), np.sin(ang)])


def thesis_constraints():
    H = np.vstack([np.eye(2), -np.eye(2), K_THESIS, -K_THESIS])
    return Polytope(H, np.r_[17.0, 17.0, 17.0, 17.0, 4.0, 4.0])


def random_schur(rng, n, rho_max=0.9):
    M = rng.standard_normal((n, n))
    return M * (rho_max * rng.uniform(0.3, 1.0) / np.max(np.abs(np.linalg.eigvals(M))))


def random_contraction(rng, n, norm_max=0.9):
    """Spectral norm < norm_max: any family of these has joint spectral radius < norm_max."""
    M = rng.standard_normal((n, n))
    return M * (norm_max * rng.uniform(0.5, 1.0) / np.linalg.norm(M, 2))


def random_box(rng, n):
    return Polytope.box(-rng.uniform(0.5, 3.0, n), rng.uniform(0.5, 3.0, n))


def in_poly(P, x, tol=TOL):
    """Row-normalised membership with slack tol (vectorised over rows of x)."""
    norms = np.linalg.norm(P.A, axis=1)
    return np.all(np.atleast_2d(x) @ P.A.T - P.b <= tol * norms, axis=1)


def max_violation(P, x):
    norms = np.linalg.norm(P.A, axis=1)
    return np.max((np.atleast_2d(x) @ P.A.T - P.b) / norms, axis=1)


# --------------------------------------------------------------------------- MPI, one matrix


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 3))
@example(seed=362880, n=3)  # cddlib's Gordan LP failed on this bounded set (is_bounded)
def test_mpi_is_invariant_and_inside_X(seed, n):
    rng = np.random.default_rng(seed)
    A = random_schur(rng, n)
    X = random_box(rng, n)
    O = maximal_positive_invariant(A, X)
    assert O.is_subset(X, tol=TOL)
    V = O.vertices
    assert np.all(in_poly(O, V @ A.T))
    assert is_invariant(A, O)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 3))
def test_mpi_is_maximal_on_samples(seed, n):
    rng = np.random.default_rng(seed)
    A = random_schur(rng, n)
    X = random_box(rng, n)
    res = invariant_recursion(A, X)
    O = res.set
    xs = X.sample(200, rng)
    outside = xs[max_violation(O, xs) > 1e-6]
    # O = O_k = {x : A^i x in X, i <= k}: a point outside leaves X within k steps.
    for x in outside:
        traj = [np.linalg.matrix_power(A, i) @ x for i in range(res.iterations + 1)]
        assert np.any(max_violation(X, np.array(traj)) > 0.0)
    inside = xs[max_violation(O, xs) <= 0.0]
    for x in inside:
        traj = np.array([np.linalg.matrix_power(A, i) @ x for i in range(60)])
        assert np.all(in_poly(X, traj))


# --------------------------------------------------------------------------- MPI, vertex family


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 3), m=st.integers(2, 3))
def test_robust_mpi_for_vertex_family(seed, n, m):
    rng = np.random.default_rng(seed)
    mats = [random_contraction(rng, n) for _ in range(m)]
    X = random_box(rng, n)
    res = invariant_recursion(mats, X)
    O = res.set
    assert O.is_subset(X, tol=TOL)
    V = O.vertices
    for M in mats:
        assert np.all(in_poly(O, V @ M.T))
    # Invariant for the convex hull as well (sampled convex combinations).
    for _ in range(5):
        w = rng.dirichlet(np.ones(m))
        Mw = sum(wi * M for wi, M in zip(w, mats, strict=True))
        assert np.all(in_poly(O, V @ Mw.T))
    # Maximality: a sample outside O leaves X under some product of length <= k.
    if m ** (res.iterations + 1) <= 2000:
        xs = X.sample(60, rng)
        for x in xs[max_violation(O, xs) > 1e-6]:
            frontier, left = x[None, :], False
            for _ in range(res.iterations + 1):
                if np.any(max_violation(X, frontier) > 0.0):
                    left = True
                    break
                frontier = np.vstack([frontier @ M.T for M in mats])
            left = left or bool(np.any(max_violation(X, frontier) > 0.0))
            assert left


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 3))
def test_maximal_rpi_with_disturbance(seed, n):
    rng = np.random.default_rng(seed)
    A = random_schur(rng, n, 0.8)
    X = Polytope.box(-np.full(n, 3.0), np.full(n, 3.0))
    W = Polytope.box(-rng.uniform(0.01, 0.2, n), rng.uniform(0.01, 0.2, n))
    O = maximal_positive_invariant(A, X, W=W)
    assert O.is_subset(X, tol=TOL)
    V, VW = O.vertices, W.vertices
    succ = (V @ A.T)[:, None, :] + VW[None, :, :]
    assert np.all(in_poly(O, succ.reshape(-1, n)))
    assert is_invariant(A, O, W=W)
    # The RPI set with W is inside the PI set without it.
    assert O.is_subset(maximal_positive_invariant(A, X), tol=TOL)


def test_rpi_empty_when_disturbance_too_large():
    A = 0.5 * np.eye(2)
    X = Polytope.box([-1.0, -1.0], [1.0, 1.0])
    W = Polytope.box([-0.8, -0.8], [0.8, 0.8])
    with pytest.raises(EmptySetError):
        maximal_positive_invariant(A, X, W=W)


# --------------------------------------------------------------------------- errors


def test_mpi_errors():
    X = Polytope.box([-1.0, -1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="Schur"):
        maximal_positive_invariant(np.diag([1.1, 0.5]), X)
    with pytest.raises(ValueError, match="origin"):
        maximal_positive_invariant(0.5 * np.eye(2), Polytope.box([0.1, -1.0], [1.0, 1.0]))
    with pytest.raises(ValueError, match="origin"):
        maximal_positive_invariant(0.5 * np.eye(2), Polytope.box([0.0, -1.0], [1.0, 1.0]))
    with pytest.raises(ValueError, match="dimension"):
        maximal_positive_invariant(0.5 * np.eye(3), X)
    with pytest.raises(ValueError, match="NaN"):
        maximal_positive_invariant(np.array([[np.nan, 0.0], [0.0, 0.5]]), X)
    with pytest.raises(ValueError, match="square"):
        maximal_positive_invariant(np.ones((2, 3)), X)
    with pytest.raises(ValueError, match=r"A\[1\]"):
        maximal_positive_invariant([0.5 * np.eye(2), 0.5 * np.eye(3)], X)
    with pytest.raises(ValueError, match="max_iter"):
        maximal_positive_invariant(0.5 * np.eye(2), X, max_iter=0)
    with pytest.raises(TypeError, match="X"):
        maximal_positive_invariant(0.5 * np.eye(2), np.eye(2))


def test_unstable_vertex_family_is_rejected():
    # Each vertex is nilpotent (Schur), their product has spectral radius 4.
    M1 = np.array([[0.0, 2.0], [0.0, 0.0]])
    X = Polytope.box([-1.0, -1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="product"):
        maximal_positive_invariant([M1, M1.T], X)


def test_mpi_convergence_error_names_iterations():
    # A slow rotation-contraction needs many steps; cap it at 2.
    c, s = np.cos(0.3), np.sin(0.3)
    A = 0.99 * np.array([[c, -s], [s, c]])
    X = Polytope.box([-1.0, -0.1], [1.0, 0.1])
    with pytest.raises(ConvergenceError, match="max_iter=2"):
        maximal_positive_invariant(A, X, max_iter=2)


# --------------------------------------------------------------------------- mRPI


def sum_support(A, W, D, i0, i1):
    """Support of the Minkowski sum (+)_{i0 <= i < i1} A^i W in the rows of D (exact)."""
    VW = W.vertices
    total = np.zeros(len(D))
    for i in range(i0, i1):
        Ai = np.linalg.matrix_power(A, i)
        total += np.max(D @ Ai @ VW.T, axis=1)
    return total


def hrep_vertices(P):
    """Vertices of a bounded polytope with the origin inside, by Qhull's halfspace
    intersection (independent of the library's vertex enumeration)."""
    return scipy.spatial.HalfspaceIntersection(
        np.hstack([P.A, -P.b[:, None]]), np.zeros(P.dim)
    ).intersections


def vsupport(P, D):
    return np.max(D @ hrep_vertices(P).T, axis=1)


def hull_hrep(V):
    eq = scipy.spatial.ConvexHull(V).equations
    return eq[:, :-1], -eq[:, -1]


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 3),
    eps=st.sampled_from([1e-1, 1e-2, 1e-3]),
)
def test_minimal_rpi_outer_bounds(seed, n, eps):
    rng = np.random.default_rng(seed)
    A = random_schur(rng, n, 0.7)
    W = Polytope.box(-rng.uniform(0.05, 0.5, n), rng.uniform(0.05, 0.5, n))
    res = minimal_rpi_outer(A, W, eps)
    S, s, alpha = res
    assert S is res.set and s == res.s and alpha == res.alpha
    assert 0.0 <= alpha < 1.0 and s >= 1
    assert res.error_bound <= eps * (1 + 1e-12)
    # A^s W subset alpha W (checked on the vertices of A^s W).
    As = np.linalg.matrix_power(A, s)
    assert np.all((W.vertices @ As.T) @ W.A.T <= alpha * W.b + 1e-12)
    # res.F_s is F_s = (+)_{i<s} A^i W: F_s inside it (support of the sum on its facets) and
    # it inside F_s (support on random directions, from the vertices of its H-rep).
    F_s = res.F_s
    assert np.all(sum_support(A, W, F_s.A, 0, s) <= F_s.b + 1e-9)
    D = rng.standard_normal((100, n))
    assert np.all(vsupport(F_s, D) <= sum_support(A, W, D, 0, s) + 1e-9)
    # M(s) bounds F_s in the infinity norm.
    assert np.max(np.abs(res.F_s_vertices)) <= res.M_s + 1e-12
    # F_s subset S = (1 - alpha)^{-1} F_s.
    assert np.all(sum_support(A, W, S.A, 0, s) <= S.b + 1e-9)
    # Promised accuracy: S subset F_s (+) eps B_inf (facets of the sum from Qhull).
    box = np.array(list(itertools.product([-eps, eps], repeat=n)))
    HD, hD = hull_hrep((res.F_s_vertices[:, None, :] + box[None, :, :]).reshape(-1, n))
    assert np.all(vsupport(S, HD) <= hD + 1e-9)
    # RPI: A S (+) W subset S, by the library and independently (on the vertices of S).
    assert is_invariant(A, S, W=W)
    # max over vertex pairs (v, w) of a_i'(A v + w) = max_v a_i'A v + max_w a_i'w.
    SV = hrep_vertices(S)
    lhs = np.max(S.A @ A @ SV.T, axis=1) + np.max(S.A @ W.vertices.T, axis=1)
    assert np.all(lhs <= S.b + 1e-9 * np.linalg.norm(S.A, axis=1))
    # Contains a longer partial sum F_{3s} (a subset of the mRPI set F_inf).
    assert np.all(sum_support(A, W, S.A, 0, 3 * s) <= S.b + 1e-9)


def test_minimal_rpi_outer_is_smallest_s():
    A = np.array([[0.5, 0.3], [-0.1, 0.6]])
    W = Polytope.box([-0.1, -0.2], [0.1, 0.2])
    eps = 1e-3
    _, s, _ = minimal_rpi_outer(A, W, eps)
    VW = W.vertices
    # Recompute the stopping test for s - 1 from the definitions.
    r = s - 1
    Ar = np.linalg.matrix_power(A, r)
    alpha_r = np.max((VW @ Ar.T @ W.A.T) / W.b)
    Fr_vertices = Polytope.from_vertices(np.zeros((1, 2))) if r == 0 else W
    for i in range(1, r):
        Fr_vertices = Fr_vertices + np.linalg.matrix_power(A, i) @ W
    M_r = np.max(np.abs(Fr_vertices.vertices))
    assert alpha_r * M_r > eps * (1 - alpha_r)


def test_minimal_rpi_outer_errors():
    W = Polytope.box([-0.1, -0.1], [0.1, 0.1])
    with pytest.raises(ValueError, match="Schur"):
        minimal_rpi_outer(np.diag([1.0, 0.5]), W, 1e-2)
    with pytest.raises(ValueError, match="epsilon"):
        minimal_rpi_outer(0.5 * np.eye(2), W, 0.0)
    with pytest.raises(ValueError, match="origin"):
        minimal_rpi_outer(0.5 * np.eye(2), Polytope.box([0.0, -0.1], [0.1, 0.1]), 1e-2)
    with pytest.raises(ValueError, match="dimension"):
        minimal_rpi_outer(0.5 * np.eye(3), W, 1e-2)
    with pytest.raises(ConvergenceError, match="max_s=2"):
        minimal_rpi_outer(0.95 * np.eye(2), W, 1e-6, max_s=2)


# --------------------------------------------------------------------------- contractive sets


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 3),
    m=st.integers(1, 3),
    lam=st.sampled_from([0.8, 0.9, 1.0]),
)
def test_contractive_polytope(seed, n, m, lam):
    rng = np.random.default_rng(seed)
    mats = [random_contraction(rng, n, 0.75) for _ in range(m)]
    X = random_box(rng, n)
    S = contractive_polytope(mats, lam, X)
    assert S.is_subset(X, tol=TOL)
    V = S.vertices
    for M in mats:
        assert np.all(in_poly(S.scale(lam), V @ M.T))
    assert is_invariant(mats, S, lam=lam)
    # Shape matrix and the multipliers of Proposition 3.1.
    Vs = tube_shape_matrix(S)
    assert np.allclose(np.max(V @ Vs.T, axis=0), 1.0, atol=1e-7)  # every row is a facet
    assert np.all(V @ Vs.T <= 1.0 + 1e-7)
    for M in mats:
        Hj = nonnegative_multipliers(Vs, Vs @ M)
        assert np.all(Hj >= 0)
        np.testing.assert_allclose(Hj @ Vs, Vs @ M, atol=1e-7)
        # Row sums equal the support of S in each row of V M, hence ||H^j||_inf <= lam.
        supp = np.max(V @ (Vs @ M).T, axis=0)
        np.testing.assert_allclose(Hj.sum(axis=1), supp, atol=1e-7)
        assert np.max(Hj.sum(axis=1)) <= lam + 1e-7


def test_contractive_polytope_errors():
    X = Polytope.box([-1.0, -1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="lam"):
        contractive_polytope([0.5 * np.eye(2)], 0.0, X)
    with pytest.raises(ValueError, match="lam"):
        contractive_polytope([0.5 * np.eye(2)], 1.5, X)
    # Contraction factor 0.6 is impossible for a matrix with eigenvalue 0.7.
    with pytest.raises(ValueError, match="lam=0.6"):
        contractive_polytope([np.diag([0.7, 0.1])], 0.6, X)
    with pytest.raises(ValueError, match="origin"):
        contractive_polytope([0.5 * np.eye(2)], 0.9, Polytope.box([0.2, -1.0], [1.0, 1.0]))


def test_tube_shape_and_multiplier_errors():
    with pytest.raises(ValueError, match="origin"):
        tube_shape_matrix(Polytope.box([0.0, -1.0], [1.0, 1.0]))
    # S = {e : e_1 <= 1} is unbounded in direction e_2: no H >= 0 with H V = [0, 1].
    with pytest.raises(InfeasibleProblemError, match=r"M\[0\]"):
        nonnegative_multipliers(np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]]))
    with pytest.raises(ValueError, match="columns"):
        nonnegative_multipliers(np.eye(2), np.ones((1, 3)))
    with pytest.raises(ValueError, match="NaN"):
        nonnegative_multipliers(np.eye(2), np.array([[np.nan, 1.0]]))


def test_is_invariant_detects_non_invariance():
    X = Polytope.box([-1.0, -1.0], [1.0, 1.0])
    rot = np.array([[0.0, -0.9], [0.9, 0.0]])
    assert is_invariant(rot, X)
    assert not is_invariant(rot, X, lam=0.5)
    assert not is_invariant(np.array([[0.9, 0.9], [0.0, 0.5]]), X)


# --------------------------------------------------------------------------- thesis example


def test_thesis_example_mpi_for_true_parameter():
    X = thesis_constraints()
    Phi = phi(THETA_STAR)
    res = invariant_recursion(Phi, X)
    O = res.set
    assert O.is_subset(X, tol=TOL)
    assert np.all(in_poly(O, O.vertices @ Phi.T))
    # x0 = [8, 8] of Section 3.5: is it inside? (It violates |K x| <= 4: K x0 = 5.9.)
    assert not O.contains(np.array([8.0, 8.0]))


def test_thesis_example_robust_mpi_and_contractive_shape():
    X = thesis_constraints()
    mats = [phi(t) for t in circumscribed_polygon(8)]
    O = maximal_positive_invariant(mats, X)
    for M in mats:
        assert np.all(in_poly(O, O.vertices @ M.T))
    S = contractive_polytope(mats, 0.9, X)
    Vs = tube_shape_matrix(S)
    norms = [np.abs(nonnegative_multipliers(Vs, Vs @ M)).sum(axis=1).max() for M in mats]
    assert max(norms) <= 0.9 + 1e-7


def test_mpi_with_unbounded_X_is_finitely_determined_when_observable():
    # X = {|x_1| <= 1} is unbounded; (e_1', A) is observable, so O_inf is bounded.
    A = np.array([[0.5, 1.0], [0.0, 0.5]])
    X = Polytope(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0]))
    res = invariant_recursion(A, X)
    O = res.set
    assert O.is_bounded
    assert np.all(in_poly(O, O.vertices @ A.T))
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (300, 2)) * np.array([1.0, 3.0])
    for x in pts[max_violation(O, pts) > 1e-6]:
        traj = np.array([np.linalg.matrix_power(A, i) @ x for i in range(res.iterations + 1)])
        assert np.any(np.abs(traj[:, 0]) > 1.0)


def test_matrix_family_forms_agree():
    rng = np.random.default_rng(2)
    mats = [random_contraction(rng, 2) for _ in range(2)]
    X = Polytope.box([-1.0, -2.0], [2.0, 1.0])
    from_list = maximal_positive_invariant(mats, X)
    from_stack = maximal_positive_invariant(np.stack(mats), X)
    assert from_list == from_stack
    single = maximal_positive_invariant(mats[0].tolist(), X)
    assert single == maximal_positive_invariant(mats[0], X)


# --------------------------------------------------------------------------- the set kernel


def highs_support(H, h, D):
    """max d'x over {H x <= h} for each row d of D, by scipy's HiGHS (independent)."""
    out = []
    for d in D:
        res = scipy.optimize.linprog(
            -d, A_ub=H, b_ub=h, bounds=[(None, None)] * H.shape[1], method="highs"
        )
        assert res.status == 0
        out.append(-res.fun)
    return np.array(out)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 3))
def test_mpi_is_the_set_of_its_definition(seed, n):
    """O_k = {x : A^j x in X, j = 0..k} for the returned k, both inclusions by HiGHS."""
    rng = np.random.default_rng(seed)
    A = random_schur(rng, n)
    X = random_box(rng, n)
    res = invariant_recursion(A, X)
    H = np.vstack([X.A @ np.linalg.matrix_power(A, j) for j in range(res.iterations + 1)])
    h = np.concatenate([X.b] * (res.iterations + 1))
    O = res.set
    assert np.all(highs_support(H, h, O.A) <= O.b + 1e-7)  # definition inside O
    assert np.all(highs_support(O.A, O.b, H) <= h + 1e-7)  # O inside the definition


def test_invariance_does_not_depend_on_row_scaling_or_zero_rows():
    """The recursions see normalised rows only: scaled rows and a 0 x <= 1 row change nothing."""
    X = thesis_constraints()
    scale = np.array([1.0, 3.0, 0.5, 7.0, 2.0, 0.1])
    Xs = Polytope(np.vstack([X.A * scale[:, None], np.zeros((1, 2))]), np.r_[X.b * scale, 1.0])
    mats = [phi(t) for t in circumscribed_polygon(8)]
    a, b = invariant_recursion(mats, X), invariant_recursion(mats, Xs)
    assert a.iterations == b.iterations and a.set == b.set
    np.testing.assert_allclose(tube_shape_matrix(Xs.minimal()), tube_shape_matrix(X.minimal()))
    with pytest.raises(EmptySetError, match="0 x <= b"):
        maximal_positive_invariant(mats, Polytope(np.vstack([X.A, [[0.0, 0.0]]]), np.r_[X.b, -1]))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 3))
def test_nonnegative_multipliers_are_optimal_by_highs(seed, n):
    """H >= 0, H V = M and the row sums equal the optimum of HiGHS's LP (same problem)."""
    rng = np.random.default_rng(seed)
    pts = rng.standard_normal((2 * n + 3, n))
    V = tube_shape_matrix(Polytope.from_vertices(pts - pts.mean(axis=0)))  # origin inside
    M = V @ random_contraction(rng, n)
    Hm = nonnegative_multipliers(V, M)
    assert np.all(Hm >= 0.0)
    np.testing.assert_allclose(Hm @ V, M, rtol=0, atol=1e-9)
    for i, m_i in enumerate(M):
        ref = scipy.optimize.linprog(
            np.ones(V.shape[0]), A_eq=V.T, b_eq=m_i, bounds=(0, None), method="highs"
        )
        assert ref.status == 0
        assert Hm[i].sum() == pytest.approx(ref.fun, rel=1e-7, abs=1e-9)
