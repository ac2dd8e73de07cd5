"""Tests of the filtered RLS estimator (3.4)-(3.11) and Lemma 3.1."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.estimation import FilteredRLSEstimator
from ampc.models import LinearParametricSystem, ch3_linear_example
from ampc.sets import Ellipsoid, Polytope

SETTINGS = settings(max_examples=25, deadline=None)


@st.composite
def random_case(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    n_x = draw(st.integers(1, 3))
    n_u = draw(st.integers(1, 2))
    n_th = draw(st.integers(1, 3))
    rng = np.random.default_rng(seed)
    A0 = rng.normal(size=(n_x, n_x))
    A0 *= 0.7 / max(1e-9, np.max(np.abs(np.linalg.eigvals(A0))))
    As = tuple(0.2 * rng.normal(size=(n_x, n_x)) for _ in range(n_th))
    B0 = rng.normal(size=(n_x, n_u))
    Bs = tuple(0.2 * rng.normal(size=(n_x, n_u)) for _ in range(n_th))
    system = LinearParametricSystem(A0, As, B0, Bs)
    polytopic = draw(st.booleans())
    if polytopic:
        half = rng.uniform(0.3, 1.0, size=n_th)
        Theta0 = Polytope.box(-half, half)
        theta_star = rng.uniform(-half, half)
    else:
        r0 = float(rng.uniform(0.3, 1.5))
        Theta0 = Ellipsoid.ball(np.zeros(n_th), r0)
        z = rng.normal(size=n_th)
        theta_star = r0 * rng.uniform() ** (1 / n_th) * z / np.linalg.norm(z)
    lam = draw(st.floats(0.3, 0.95))
    beta = draw(st.floats(0.05, 2.0))
    ke = draw(st.floats(-0.8, 0.8))
    steps = draw(st.integers(1, 30))
    return dict(system=system, Theta0=Theta0, theta_star=theta_star, lam=lam, beta=beta,
                K_e=ke * np.eye(n_x), steps=steps, rng=rng)


def _simulate(case, eps=0.0):
    s = case["system"]
    est = FilteredRLSEstimator(s, case["Theta0"], K_e=case["K_e"], lam=case["lam"],
                               Gamma0=case["beta"], eps_x=eps, eps_r=eps)
    rng = case["rng"]
    x = rng.normal(size=s.n_x)
    sets, inside, errs = [est.estimate.set], [est.contains(case["theta_star"])], []
    for _ in range(case["steps"]):
        u = rng.normal(size=s.n_u)
        xn = s.step(x, u, case["theta_star"])
        est.update(x, u[None, :], xn)
        th = case["theta_star"] - est.theta_hat
        errs.append(float(th @ est.Gamma_bar @ th))  # (theta~' Gamma theta~) / V_k
        x = np.clip(xn, -5, 5)
        sets.append(est.estimate.set)
        inside.append(est.contains(case["theta_star"], tol=1e-7))
    return est, sets, inside, errs


@SETTINGS
@given(random_case())
def test_lemma_3_1_true_parameter_in_every_set_and_sets_shrink(case):
    est, sets, inside, errs = _simulate(case)
    assert all(inside)  # Lemma 3.1
    for a, b in zip(sets[:-1], sets[1:], strict=True):  # Theta_{k+1} subset Theta_k
        # same fixed directions, offsets never larger
        assert np.array_equal(a.A, b.A) and np.all(b.b <= a.b + 1e-12)
    # the error bound of (3.10): theta_tilde' Gamma_k theta_tilde <= V_k
    assert all(e <= 1.0 + 1e-6 for e in errs)


@SETTINGS
@given(random_case())
def test_auxiliary_error_identity(case):
    """(3.7)-(3.8): x_tilde_k - eta_k = w_k theta_tilde_k along the run."""
    s = case["system"]
    est = FilteredRLSEstimator(s, case["Theta0"], K_e=case["K_e"], lam=case["lam"],
                               Gamma0=case["beta"])
    rng = case["rng"]
    x = rng.normal(size=s.n_x)
    for _ in range(case["steps"]):
        u = rng.normal(size=s.n_u)
        xn = s.step(x, u, case["theta_star"])
        th_k = est.theta_hat.copy()  # theta_hat_k, the one x_hat_k was built with
        est.update(x, u[None, :], xn)
        lhs = est.x_tilde - est.eta
        rhs = est.w @ (case["theta_star"] - th_k)
        assert np.allclose(lhs, rhs, atol=1e-8 * (1 + np.abs(rhs).max()))
        x = np.clip(xn, -5, 5)


def test_thesis_example_converges_and_terminates():
    ex = ch3_linear_example()
    est = FilteredRLSEstimator(ex.system, Ellipsoid.ball(ex.theta_center, ex.theta_radius),
                               lam=ex.lam, Gamma0=ex.Gamma0, eps_x=ex.eps_x, eps_r=ex.eps_r)
    x = ex.x0.copy()
    rng = np.random.default_rng(0)
    for _ in range(40):
        u = ex.K @ x + rng.normal(scale=0.5, size=1)
        xn = ex.system.step(x, u, ex.theta_true)
        est.update(x, u[None, :], xn)
        x = xn
    assert est.contains(ex.theta_true)
    assert np.linalg.norm(est.theta_hat - ex.theta_true) < 0.1 * np.linalg.norm(ex.theta_true)
    assert est.V < ex.eps_r  # V_k = lam^k V_0 below eps_r ...
    assert est.updates < 40  # ... and the updates stopped (Algorithm 3.1, step 6)
    assert est.estimate.bound == est.V
    # without the termination tolerances the excited estimate converges to theta*
    free = FilteredRLSEstimator(ex.system, Ellipsoid.ball(ex.theta_center, 1.0),
                                lam=ex.lam, Gamma0=ex.Gamma0)
    x = ex.x0.copy()
    for _ in range(40):
        u = ex.K @ x + rng.normal(scale=0.5, size=1)
        xn = ex.system.step(x, u, ex.theta_true)
        free.update(x, u[None, :], xn)
        x = xn
    assert np.linalg.norm(free.theta_hat - ex.theta_true) < 1e-6


def test_disturbance_means_no_bound_claimed():
    ex = ch3_linear_example()
    W = Polytope.box(-0.05 * np.ones(2), 0.05 * np.ones(2))
    with pytest.warns(UserWarning, match="learns no set: Lemma 3.1 assumes no disturbance"):
        est = FilteredRLSEstimator(ex.system, Ellipsoid.ball(np.zeros(2), 1.0), lam=0.5,
                                   Gamma0=0.15, disturbance_set=W)
    x = ex.x0.copy()
    b0 = est.estimate.set.b.copy()
    for _ in range(5):
        u = ex.K @ x
        xn = ex.system.step(x, u, ex.theta_true, np.array([0.05, -0.05]))
        est.update(x, u[None, :], xn)
        x = xn
    assert np.isnan(est.estimate.bound) and np.isnan(est.estimate.radius)
    assert np.array_equal(est.estimate.set.b, b0)


def test_bad_inputs():
    ex = ch3_linear_example()
    B = Ellipsoid.ball(np.zeros(2), 1.0)
    with pytest.raises(ValueError, match="K_e"):
        FilteredRLSEstimator(ex.system, B, K_e=2 * np.eye(2))
    with pytest.raises(ValueError, match="lam"):
        FilteredRLSEstimator(ex.system, B, lam=1.5)
    with pytest.raises(ValueError, match="theta_set"):
        FilteredRLSEstimator(ex.system, Ellipsoid.ball(np.zeros(3), 1.0))
    with pytest.raises(ValueError, match="theta_hat0"):
        FilteredRLSEstimator(ex.system, B, theta_hat0=[2.0, 0.0])
    with pytest.raises(ValueError, match="Gamma0"):
        FilteredRLSEstimator(ex.system, B, Gamma0=-1.0)
    est = FilteredRLSEstimator(ex.system, B)
    with pytest.raises(ValueError, match="x_prev"):
        est.update(np.zeros(3), np.zeros((1, 1)), np.zeros(2))


def test_theta_star_outside_theta0_is_a_clear_error():
    """Lemma 3.1 assumes theta* in Theta_0: with theta* outside, the set update empties
    Theta_bar and the estimator raises, naming the assumption (no silent wrong set)."""
    from ampc.errors import EmptySetError

    ex = ch3_linear_example()
    s = ex.system
    est = FilteredRLSEstimator(s, Ellipsoid.ball(np.zeros(2), 1.0), lam=ex.lam,
                               Gamma0=ex.Gamma0)
    theta_out = np.array([2.5, -2.0])  # ||theta*|| = 3.2 > 1
    rng = np.random.default_rng(0)
    x = np.array([1.0, -1.0])
    with pytest.raises(EmptySetError, match="theta\\* is not in Theta_0"):
        for _ in range(60):
            u = rng.uniform(-1, 1, size=1)
            x_next = s.step(x, u, theta_out)
            est.update(x, u[None, :], x_next)
            x = x_next


class _WithoutConsistencyCheck(FilteredRLSEstimator):
    """The estimator as it would run without the check of theta_hat (the reference)."""

    def _check_consistent(self, theta_new: np.ndarray) -> None:
        return None


def _outside_own_set(est: FilteredRLSEstimator) -> bool:
    P = est.estimate.set
    return bool(np.max(P.A @ est.theta_hat - P.b) > 1e-9)


@SETTINGS
@given(random_case(), st.floats(1.2, 4.0))
def test_inconsistent_data_raise_before_any_wrong_set_is_returned(case, factor):
    """theta* outside Theta_0 (a ball around theta_hat_0 with Gamma_0 = beta I, so that
    Theta_bar is the intersection of the Pol(Theta_hat_j)): every update either raises
    InconsistentDataError or returns a set that holds its own point estimate, and it
    raises no later than the unchecked estimator's set empties."""
    from ampc.errors import InconsistentDataError

    s = case["system"]
    r0 = float(case["rng"].uniform(0.3, 1.5))
    Theta0 = Ellipsoid.ball(np.zeros(s.n_theta), r0)
    z = case["rng"].normal(size=s.n_theta)
    theta_out = factor * r0 * z / np.linalg.norm(z)
    kw = dict(K_e=case["K_e"], lam=case["lam"], Gamma0=case["beta"])
    checked = FilteredRLSEstimator(s, Theta0, **kw)
    reference = _WithoutConsistencyCheck(s, Theta0, **kw)
    rng = case["rng"]
    x = rng.normal(size=s.n_x)
    detected = emptied = None
    for k in range(1, 41):
        u = rng.normal(size=s.n_u)
        xn = s.step(x, u, theta_out)
        if detected is None:
            try:
                checked.update(x, u[None, :], xn)
                assert not _outside_own_set(checked), k
            except InconsistentDataError:
                detected = k
        try:
            reference.update(x, u[None, :], xn)
        except InconsistentDataError:
            emptied = k
            break
        if detected is None:
            # the check passes exactly while the reference returns the same estimate
            assert np.allclose(reference.theta_hat, checked.theta_hat)
        x = np.clip(xn, -5, 5)
    if emptied is not None:
        assert detected is not None and detected <= emptied


def test_theta_star_outside_theta0_is_found_before_the_set_empties():
    """On the Sec. 3.5 example with theta* outside Theta_0 the check of theta_hat raises
    at the first update whose estimate lies outside its own set, several updates before
    the unchecked set empties (which would return wrong sets until then)."""
    from ampc.errors import InconsistentDataError

    ex = ch3_linear_example()
    Theta0 = Ellipsoid.ball(ex.theta_center, ex.theta_radius)
    theta_out = np.array([1.5, 0.5])
    checked = FilteredRLSEstimator(ex.system, Theta0, lam=ex.lam, Gamma0=ex.Gamma0)
    reference = _WithoutConsistencyCheck(ex.system, Theta0, lam=ex.lam, Gamma0=ex.Gamma0)
    rng = np.random.default_rng(0)
    x = rng.uniform(-5, 5, 2)
    first_wrong = detected = emptied = None
    for k in range(1, 31):
        u = rng.uniform(-3, 3, 1)
        xn = ex.system.step(x, u, theta_out)
        if detected is None:
            try:
                checked.update(x, u[None, :], xn)
            except InconsistentDataError as exc:
                detected = k
                assert "theta* is not in Theta_0" in str(exc)
        try:
            reference.update(x, u[None, :], xn)
        except InconsistentDataError:
            emptied = k
            break
        if first_wrong is None and _outside_own_set(reference):
            first_wrong = k
        x = xn
    assert detected is not None and emptied is not None and first_wrong is not None
    assert detected <= first_wrong < emptied
