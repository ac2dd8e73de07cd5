"""The shared kernel of the set layer: half-space normalisation, LPs, boundedness.

These are the pieces ``ampc.invariance`` runs on; each is checked against an independent
computation (scipy's HiGHS, numpy) on hypothesis-drawn data.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import linprog

from ampc.sets import Polytope, lp_max, normalise_halfspaces

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(
    A=st.integers(1, 8).flatmap(
        lambda m: st.integers(1, 4).flatmap(
            lambda n: hnp.arrays(np.float64, (m, n), elements=finite)
        )
    ),
    seed=st.integers(0, 2**31 - 1),
)
def test_normalise_halfspaces_keeps_each_half_space(A: np.ndarray, seed: int) -> None:
    rng = np.random.default_rng(seed)
    b = rng.uniform(-5.0, 5.0, A.shape[0])
    A = A.copy()
    A[rng.uniform(size=A.shape[0]) < 0.2] = 0.0  # some zero rows
    unit = normalise_halfspaces(A, b)
    # the Euclidean norms, accurate also for tiny rows (1e-160: a^2 is subnormal)
    exact = np.array([math.hypot(*row) for row in A])
    np.testing.assert_allclose(unit.norms, exact, rtol=1e-15, atol=0)
    # kept: the non-zero rows, except those whose distance b/||a|| overflows (subnormal a)
    with np.errstate(divide="ignore", over="ignore"):
        nz = (exact > 0.0) & np.isfinite(b / exact)
    np.testing.assert_allclose(np.linalg.norm(unit.A, axis=1), 1.0, rtol=0, atol=1e-12)
    assert unit.A.shape[0] == int(nz.sum())
    assert unit.dropped_min_b == (b[~nz].min() if (~nz).any() else np.inf)
    # same half-spaces: the slack of the unit row is the raw slack over the row norm
    X = rng.uniform(-5.0, 5.0, (50, A.shape[1]))
    slack_raw = (X @ A[nz].T - b[nz]) / exact[nz]
    np.testing.assert_allclose(X @ unit.A.T - unit.b, slack_raw, rtol=1e-9, atol=1e-9)


def test_normalise_halfspaces_of_tiny_and_huge_rows_gives_unit_rows():
    # Found with random hypothesis examples: a row 7.36e-160 came out with norm 0.9999985
    # (its square is subnormal). Scaling by the largest entry keeps every digit.
    A = np.array([[7.35842834e-160, 0.0], [3e-170, -4e-170], [3e200, 4e200], [1.0, 1.0]])
    unit = normalise_halfspaces(A, np.ones(4))
    np.testing.assert_allclose(np.linalg.norm(unit.A, axis=1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(unit.norms, [7.35842834e-160, 5e-170, 5e200, math.sqrt(2)],
                               rtol=1e-15)
    # ordinary rows are normalised exactly as before (bit for bit)
    np.testing.assert_array_equal(unit.norms[3], np.linalg.norm(A[3]))
    # a subnormal row is a zero row to float precision (b / ||a|| overflows)
    sub = normalise_halfspaces(np.array([[1e-320, 0.0], [0.0, 1.0]]), np.array([-1.0, 2.0]))
    np.testing.assert_array_equal(sub.A, [[0.0, 1.0]])
    assert sub.dropped_min_b == -1.0


def test_normalise_halfspaces_zero_tol():
    A = np.array([[1e-13, 0.0], [0.0, 2.0]])
    unit = normalise_halfspaces(A, np.array([-1.0, 4.0]), zero_tol=1e-12)
    np.testing.assert_array_equal(unit.A, [[0.0, 1.0]])
    np.testing.assert_array_equal(unit.b, [2.0])
    assert unit.dropped_min_b == -1.0  # a row 0 x <= -1: the set is empty


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4), m=st.integers(1, 60))
def test_is_bounded_agrees_with_highs(seed: int, n: int, m: int) -> None:
    """Bounded iff max/min of every coordinate is finite (HiGHS, independently).

    ``m`` up to 60 rows covers both of ``is_bounded``'s LPs (Gordan's for ``m <= 6 n``).
    """
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((m, n))
    if rng.uniform() < 0.5:  # half the draws: rows in a half-space of directions only
        A[:, 0] = np.abs(A[:, 0])
    P = Polytope(A, np.ones(m))
    expected = True
    for d in np.vstack([np.eye(n), -np.eye(n)]):
        res = linprog(-d, A_ub=A, b_ub=np.ones(m), bounds=[(None, None)] * n, method="highs")
        expected &= res.status == 0
    assert P.is_bounded == expected


def test_support_allow_unbounded():
    half = Polytope(np.array([[1.0, 0.0]]), np.array([1.0]))
    with pytest.raises(ValueError, match="unbounded"):
        half.support([0.0, 1.0])
    h = half.support(np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]), allow_unbounded=True)
    assert h[0] == pytest.approx(1.0) and np.isinf(h[1]) and np.isinf(h[2])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4))
def test_lp_max_with_equalities_agrees_with_highs(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    m, k = 3 * n + 2, max(1, n - 1)
    A = rng.standard_normal((m, n))
    x0 = rng.standard_normal(n)
    b = A @ x0 + rng.uniform(0.1, 1.0, m)
    E = rng.standard_normal((k, n))
    e = E @ x0  # x0 is feasible
    c = rng.standard_normal(n)
    res = lp_max(c, np.vstack([A, E]), np.concatenate([b, e]), frozenset(range(m, m + k)))
    ref = linprog(-c, A_ub=A, b_ub=b, A_eq=E, b_eq=e, bounds=[(None, None)] * n, method="highs")
    if ref.status == 3:
        assert res.status == "unbounded"
    else:
        assert ref.status == 0 and res.status == "optimal"
        assert res.value == pytest.approx(-ref.fun, rel=1e-7, abs=1e-7)
        assert np.all(A @ res.x <= b + 1e-9) and np.allclose(E @ res.x, e, atol=1e-9)
