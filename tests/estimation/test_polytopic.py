"""Tests of the polytopic set-membership estimator, eqs. (2.16)-(2.17)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.errors import InconsistentDataError
from ampc.estimation import PolytopicSetMembership, set_membership_update
from ampc.estimation.polytopic import support_lp
from ampc.models import LinearParametricSystem, ch3_linear_example
from ampc.sets import Ellipsoid, Polytope

SETTINGS = settings(max_examples=25, deadline=None)


@st.composite
def random_system(draw):
    """Random stable A0, A_i, B0, B_i; box Theta_0; box W; theta* in Theta_0."""
    seed = draw(st.integers(0, 2**31 - 1))
    n_x = draw(st.integers(1, 3))
    n_u = draw(st.integers(1, 2))
    n_th = draw(st.integers(1, 3))
    rng = np.random.default_rng(seed)
    A0 = rng.normal(size=(n_x, n_x))
    A0 *= 0.8 / max(1e-9, np.max(np.abs(np.linalg.eigvals(A0))))
    As = [0.2 * rng.normal(size=(n_x, n_x)) for _ in range(n_th)]
    B0 = rng.normal(size=(n_x, n_u))
    Bs = [0.2 * rng.normal(size=(n_x, n_u)) for _ in range(n_th)]
    system = LinearParametricSystem(A0, tuple(As), B0, tuple(Bs))
    half = rng.uniform(0.2, 1.0, size=n_th)
    Theta0 = Polytope.box(-half, half)
    theta_star = rng.uniform(-half, half)
    wbar = draw(st.floats(1e-3, 0.2))
    W = Polytope.box(-wbar * np.ones(n_x), wbar * np.ones(n_x))
    steps = draw(st.integers(1, 25))
    worst = draw(st.booleans())
    return dict(system=system, Theta0=Theta0, theta_star=theta_star, W=W, wbar=wbar,
                steps=steps, rng=rng, worst=worst)


def _run(case, drift=0.0, directions=None, theta_seq=None):
    s = case["system"]
    est = PolytopicSetMembership(s, case["Theta0"], case["W"], drift=drift,
                                 directions=directions)
    rng = case["rng"]
    x = rng.normal(size=s.n_x)
    sets = [est.estimate.set]
    inside = [est.contains(case["theta_star"] if theta_seq is None else theta_seq[0])]
    for k in range(case["steps"]):
        u = rng.normal(size=s.n_u)
        if case["worst"]:
            w = case["wbar"] * rng.choice([-1.0, 1.0], size=s.n_x)
        else:
            w = rng.uniform(-case["wbar"], case["wbar"], size=s.n_x)
        th = case["theta_star"] if theta_seq is None else theta_seq[k]
        x_next = s.step(x, u, th, w)
        est.update(x, u[None, :], x_next)
        x = x_next
        th_next = case["theta_star"] if theta_seq is None else theta_seq[k + 1]
        inside.append(est.contains(th_next, tol=1e-7))
        sets.append(est.estimate.set)
        x = np.clip(x, -10, 10)
    return est, sets, inside


@SETTINGS
@given(random_system(), st.booleans())
def test_true_parameter_always_inside_and_sets_never_grow(case, fixed):
    D = None
    if fixed:
        n = case["system"].n_theta
        D = np.vstack([np.eye(n), -np.eye(n), np.ones((1, n)), -np.ones((1, n))])
    est, sets, inside = _run(case, directions=D)
    assert all(inside)
    for a, b in zip(sets[:-1], sets[1:], strict=True):
        # Theta_{k+1} subset Theta_k: the new set's support in every row of the old one
        assert np.all(support_lp(b, np.asarray(a.A)) <= np.asarray(a.b) + 1e-7)
    assert est.set_monotone


@SETTINGS
@given(random_system())
def test_fixed_directions_bounds_never_exceed_the_previous_ones(case):
    """With fixed directions Theta_k and Theta_{k-1} share their rows, and Theta_k ⊆
    Theta_{k-1} means each bound is at most the previous one, exactly (the support LP
    alone overshot by 1.6e-7 in a random-mode case)."""
    n = case["system"].n_theta
    D = np.vstack([np.eye(n), -np.eye(n), np.ones((1, n)), -np.ones((1, n))])
    _, sets, inside = _run(case, directions=D)
    assert all(inside)
    for a, b in zip(sets[:-1], sets[1:], strict=True):
        assert np.array_equal(np.asarray(a.A), np.asarray(b.A))
        assert np.all(np.asarray(b.b) <= np.asarray(a.b))


@SETTINGS
@given(random_system(), st.floats(1e-3, 0.05))
def test_drift_keeps_a_drifting_parameter_inside(case, delta):
    """(2.17): with ``||theta_{k+1} - theta_k||_inf <= delta`` the set keeps theta_k."""
    n = case["system"].n_theta
    half = case["Theta0"].b[:n]
    rng = np.random.default_rng(1)
    seq = [case["theta_star"]]
    for _ in range(case["steps"]):
        step = rng.uniform(-delta, delta, size=n)
        seq.append(np.clip(seq[-1] + step, -half, half))
    est, sets, inside = _run(case, drift=delta, theta_seq=seq)
    assert all(inside)
    assert not est.set_monotone
    for S in sets:
        T0 = case["Theta0"]  # ... cap Theta_0
        assert np.all(support_lp(S, np.asarray(T0.A)) <= np.asarray(T0.b) + 1e-7)


def test_parameter_set_rows_match_definition():
    ex = ch3_linear_example()
    s = ex.system
    x, u = np.array([1.0, -2.0]), np.array([0.5])
    th = np.array([0.3, -0.1])
    W = Polytope.box(-0.1 * np.ones(2), 0.1 * np.ones(2))
    w = np.array([0.1, -0.05])
    xn = s.step(x, u, th, w)
    y = xn - s.A0 @ x - s.B0 @ u
    S = set_membership_update(Polytope.box([-1, -1], [1, 1]), y, s.regressor(x, u), W)
    assert S.contains(th, tol=1e-9)
    # a parameter that explains y only with |w| > 0.1 is excluded
    g = s.regressor(x, u)
    far = th + np.linalg.pinv(g) @ np.array([0.5, 0.5])
    if np.all(np.abs(far) <= 1):
        assert not S.contains(far)


def test_empty_set_names_assumption():
    ex = ch3_linear_example()
    W = Polytope.box(-0.01 * np.ones(2), 0.01 * np.ones(2))
    est = PolytopicSetMembership(ex.system, Ellipsoid.ball(np.zeros(2), 1.0), W)
    x, u = np.array([5.0, 5.0]), np.array([1.0])
    x_next = ex.system.step(x, u, np.array([3.0, -3.0]))  # theta* far outside Theta_0
    # at this first update already: no parameter of Theta_0 explains the measurement
    with pytest.raises(InconsistentDataError, match="assumption"):
        est.update(x, u[None, :], x_next)


def test_bad_inputs():
    ex = ch3_linear_example()
    W = Polytope.box(-0.01 * np.ones(2), 0.01 * np.ones(2))
    T0 = Polytope.box([-1, -1], [1, 1])
    with pytest.raises(ValueError, match="theta_set"):
        PolytopicSetMembership(ex.system, Polytope.box([-1], [1]), W)
    with pytest.raises(TypeError, match="disturbance_set"):
        PolytopicSetMembership(ex.system, T0, 0.01)
    with pytest.raises(ValueError, match="drift"):
        PolytopicSetMembership(ex.system, T0, W, drift=-1.0)
    with pytest.raises(ValueError, match="origin"):
        PolytopicSetMembership(ex.system, T0, Polytope.box([1, 1], [2, 2]))
    est = PolytopicSetMembership(ex.system, T0, W)
    with pytest.raises(ValueError, match="x_prev"):
        est.update(np.zeros(3), np.zeros((1, 1)), np.zeros(2))


def test_nonlinear_system_with_drift_sec_2_3_3():
    """The P-AMPC set update of Sec. 2.3.3 on the Ch.4 system: v_k drifts, stays inside."""
    from ampc.models import ch4_nonlinear_example

    ex = ch4_nonlinear_example()
    s = ex.system
    V0 = Polytope.box(-ex.v_max * np.ones(2), ex.v_max * np.ones(2))
    W = Polytope.box(-ex.d_max * np.ones(2), ex.d_max * np.ones(2))
    est = PolytopicSetMembership(s, V0, W, drift=ex.delta_bar)
    rng = np.random.default_rng(0)
    v = np.array([0.2, -0.15])
    x = np.array([1.0, -1.0])
    for _ in range(15):
        u = rng.uniform(-1.5, 1.5, size=1)
        d = rng.uniform(-ex.d_max, ex.d_max, size=2)
        x_next = s.step(x, u, v, d)
        est.update(x, u[None, :], x_next)
        v = np.clip(v + rng.uniform(-ex.delta_bar, ex.delta_bar, size=2), -ex.v_max, ex.v_max)
        assert est.contains(v, tol=1e-9)
        x = np.clip(x_next, -5, 5)
    assert est.estimate.size < ex.v_max  # it learnt something
