"""Zonotopic reachable sets, Sec. 2.4.2: interval extension, G_F and Remark 4.1."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.models import AffineNonlinearSystem, ch4_nonlinear_example
from ampc.sets import Polytope, Zonotope
from ampc.sets.reachability import (
    ZonotopicReachability,
    interval_evaluate,
    polytope_as_zonotope_intersection,
)

SETTINGS = settings(max_examples=30, deadline=None)

_z = ca.SX.sym("z", 2)
_EXPRESSIONS = {
    "poly": ca.vertcat(_z[0] * _z[1] - 3 * _z[0] ** 2, _z[1] ** 3 - _z[0]),
    "trig": ca.vertcat(ca.sin(_z[0]) * _z[1], ca.cos(_z[0] - 2 * _z[1])),
    "exp_div": ca.vertcat(ca.exp(_z[0]) / (1 + _z[1] ** 2), ca.tanh(_z[0] * _z[1])),
    "abs_sqrt": ca.vertcat(ca.fabs(_z[0] - _z[1]), ca.sqrt(1 + _z[0] ** 2)),
}


@SETTINGS
@given(
    name=st.sampled_from(sorted(_EXPRESSIONS)),
    seed=st.integers(0, 2**32 - 1),
    width=st.floats(0.0, 4.0),
)
def test_interval_evaluate_encloses_every_value(name: str, seed: int, width: float) -> None:
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-3, 3, 2)
    hi = lo + width * rng.uniform(0, 1, 2)
    fun = ca.Function("f", [_z], [_EXPRESSIONS[name]])
    ((blo, bhi),) = interval_evaluate(fun, [lo], [hi])
    pts = np.vstack([rng.uniform(lo, hi, (300, 2)), lo, hi, [lo[0], hi[1]], [hi[0], lo[1]]])
    vals = np.array([np.asarray(fun(p)).ravel() for p in pts])
    assert np.all(vals >= blo.ravel() - 1e-12)
    assert np.all(vals <= bhi.ravel() + 1e-12)


def test_interval_evaluate_is_tight_for_a_single_occurrence() -> None:
    x = ca.SX.sym("x")
    fun = ca.Function("f", [x], [ca.vertcat(ca.sin(x), x**2, ca.exp(x))])
    ((lo, hi),) = interval_evaluate(fun, [[-1.0]], [[2.0]])
    np.testing.assert_allclose(
        lo.ravel(), [np.sin(-1.0), 0.0, np.exp(-1.0)], rtol=1e-12, atol=1e-300
    )
    np.testing.assert_allclose(hi.ravel(), [1.0, 4.0, np.exp(2.0)], rtol=1e-12)


def test_interval_evaluate_rejects_bad_bounds_and_unknown_operations() -> None:
    x = ca.SX.sym("x")
    fun = ca.Function("f", [x], [x * 2])
    with pytest.raises(ValueError, match="lower\\[0\\] exceeds upper"):
        interval_evaluate(fun, [[1.0]], [[0.0]])
    with pytest.raises(ValueError, match="1 inputs"):
        interval_evaluate(fun, [[0.0], [1.0]], [[1.0], [2.0]])
    with pytest.raises(NotImplementedError, match="operation"):
        interval_evaluate(ca.Function("g", [x], [ca.floor(x)]), [[0.0]], [[1.0]])


def _ch4_sets() -> tuple[object, Zonotope, Zonotope]:
    ex = ch4_nonlinear_example()
    return ex, Zonotope.from_box(*ex.parameter_box()), Zonotope.from_box(*ex.disturbance_box())


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.0, 1.0))
def test_G_F_contains_the_exact_image(seed: int, scale: float) -> None:
    """F(X, u, V, D) ⊆ G_F(X, u, V, D) (Alamo et al. 2005, Theorem 4) on Sec. 4.4's system."""
    ex, V, D = _ch4_sets()
    rng = np.random.default_rng(seed)
    X = Zonotope(rng.uniform(-4, 4, 2), scale * rng.standard_normal((2, 3)))
    u = rng.uniform(-1.5, 1.5, 1)
    lo = rng.uniform(0.1, 0.3, 2)
    Vs = Zonotope.from_box(lo, lo + rng.uniform(0, 0.05, 2))
    reach = ZonotopicReachability(ex.system)
    Y = reach(X, u, Vs, D)
    xs, vs, ds = X.sample(40, rng), Vs.sample(40, rng), D.sample(40, rng)
    vertices = [
        (X.center + X.generators @ s, Vs.bounds()[1], D.bounds()[0])
        for s in np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
    ]
    pairs = list(zip(xs, vs, ds, strict=True)) + vertices
    ys = np.array([ex.system.step(x, u, v, d) for x, v, d in pairs])
    assert np.all(Y.contains(ys, tol=1e-9))


def test_G_F_is_exact_for_a_linear_system() -> None:
    A = np.array([[1.0, 0.3], [-0.2, 0.9]])
    B = np.array([[0.0], [1.0]])
    G = np.array([[1.0, 0.0], [0.5, 1.0]])
    sys = AffineNonlinearSystem.from_linear(A, B, G)
    X = Zonotope([1.0, -1.0], [[0.2, 0.1], [0.0, 0.3]])
    V = Zonotope.from_box([-0.1, 0.0], [0.1, 0.2])
    D = Zonotope.from_box([-0.01, -0.01], [0.01, 0.01])
    Y = ZonotopicReachability(sys)(X, [0.5], V, D)
    exact = X.linear_map(A) + (B @ [0.5]) + V.linear_map(G) + D
    np.testing.assert_allclose(Y.bounds(), exact.bounds(), atol=1e-12)
    np.testing.assert_allclose(
        np.sort(Y.support(np.eye(2)[[0, 1]] + 0.3)), np.sort(exact.support(np.eye(2)[[0, 1]] + 0.3))
    )


def test_G_F_validates_its_arguments() -> None:
    ex, V, D = _ch4_sets()
    reach = ZonotopicReachability(ex.system)
    with pytest.raises(TypeError, match="X must be a Zonotope"):
        reach(Polytope.box([0, 0], [1, 1]), [0.0], V, D)
    with pytest.raises(TypeError, match="V must be a Zonotope"):
        reach(Zonotope([0.0, 0.0]), [0.0], Polytope.box([0, 0], [1, 1]), D)
    with pytest.raises(TypeError, match="V must be a Zonotope"):
        reach.point_image([0.0, 0.0], [0.0], None, D)
    with pytest.raises(TypeError, match="system must provide"):
        ZonotopicReachability(object())


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 3))
def test_remark_4_1_zonotopes_intersect_to_the_polytope(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    P = Polytope.from_vertices(rng.standard_normal((n + 4, n))).minimal()
    zonos = polytope_as_zonotope_intersection(P)
    assert len(zonos) == P.n_constraints
    for Z, a, b in zip(zonos, P.A, P.b, strict=True):
        # contains P (every vertex) and lies in the facet's half-space
        assert np.all(Z.contains(P.vertices, tol=1e-7))
        assert Z.support(a) <= b + 1e-9
    lb, ub = P.bounding_box()
    pts = rng.uniform(lb - 0.2, ub + 0.2, (200, n))
    in_all = np.all([Z.to_polytope().contains(pts, tol=1e-9) for Z in zonos], axis=0)
    np.testing.assert_array_equal(in_all, P.contains(pts, tol=1e-9))


def test_G_F_contains_the_exact_image_nearly_degenerate_case() -> None:
    """Seed 1, scale 1e-9 of the hypothesis test: the image of an X vertex lies inside G_F
    by 4e-11 (support function), while HiGHS reports a distance of 1.1e-9."""
    test_G_F_contains_the_exact_image.hypothesis.inner_test(seed=1, scale=1e-9)
