"""Tests of the dead-zone RLS set-membership estimator (6.11a)-(6.11f) and Lemma 6.1."""

from __future__ import annotations

import functools
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.errors import EmptySetError, InconsistentDataError
from ampc.estimation import (
    DeadZoneRLS,
    DeadZoneRLSState,
    ParameterEstimate,
    deadzone_rls_step,
    initial_state,
)
from ampc.estimation.deadzone_rls import residual_rounding
from ampc.models.agv import AGVPlant, agv_regression, euler_step

SETTINGS = settings(max_examples=60, deadline=None)
#: Rounding allowance for comparisons of quantities of size ~1 after tens of updates.
EPS = 1e-10

# regressor entries: bounded, exactly zero with positive probability, otherwise not so tiny
# that G = g' psi g drowns in rounding (|g| >= 1e-3)
g_entry = st.one_of(
    st.just(0.0),
    st.floats(1e-3, 1.0),
    st.floats(-1.0, -1e-3),
)


@st.composite
def scenario(draw, n=None):
    """Prior, true parameter inside R(0), regressors and bounded noise (uniform or +-d)."""
    n = draw(st.integers(1, 3)) if n is None else n
    theta0 = np.array(draw(st.lists(st.floats(-1, 1), min_size=n, max_size=n)))
    sigma0 = draw(st.floats(0.05, 1.0))
    psi0 = draw(st.floats(0.2, 5.0))
    dbar = draw(st.floats(1e-3, 0.1))
    steps = draw(st.integers(1, 40))
    seed = draw(st.integers(0, 2**32 - 1))
    worst_case = draw(st.booleans())
    rng = np.random.default_rng(seed)
    # theta* = theta0 + sqrt(psi0) sigma0 z with ||z|| <= 1: inside R(0)
    z = rng.normal(size=n)
    z *= draw(st.floats(0.0, 1.0)) / max(np.linalg.norm(z), 1e-300)
    theta_star = theta0 + np.sqrt(psi0) * sigma0 * z
    gs = np.array([draw(st.lists(g_entry, min_size=n, max_size=n)) for _ in range(steps)])
    gs[rng.uniform(size=steps) < 0.15] = 0.0  # whole regressor zero now and then
    if worst_case:
        d = dbar * rng.choice([-1.0, 1.0], size=steps)
    else:
        d = rng.uniform(-dbar, dbar, size=steps)
    hs = gs @ theta_star + d
    return dict(
        n=n, theta0=theta0, sigma0=sigma0, psi0=psi0, dbar=dbar,
        theta_star=theta_star, gs=gs, hs=hs, d=d,
    )


def _run(sc):
    states = [initial_state(sc["theta0"], sc["sigma0"], sc["psi0"])]
    for h, g in zip(sc["hs"], sc["gs"], strict=True):
        states.append(deadzone_rls_step(states[-1], h, g, sc["dbar"]))
    return states


def _inside(state, theta, tol=1e-9):
    """theta in R(k) up to tol (quadratic form normalised by sigma_hat(0)^2 ~ 1)."""
    return state.lyapunov(theta) <= state.sigma_hat_sq + tol


@SETTINGS
@given(scenario())
def test_lemma_6_1_true_parameter_stays_in_the_set(sc):
    """Lemma 6.1, 1): theta* in R(0) implies theta* in R(k) for all k."""
    for state in _run(sc):
        assert _inside(state, sc["theta_star"]), (state, sc["theta_star"])


@SETTINGS
@given(scenario())
def test_monotonicity_of_sigma_hat_psi_and_lyapunov(sc):
    """sigma_hat non-increasing; psi^{-1} non-decreasing (Loewner); V(theta*) non-increasing;
    the half-widths sqrt(psi_ii) sigma_hat (sigma(k) for n = 1) non-increasing."""
    states = _run(sc)
    for a, b in zip(states[:-1], states[1:], strict=True):
        assert b.sigma_hat_sq <= a.sigma_hat_sq + EPS * a.sigma_hat_sq
        assert np.linalg.eigvalsh(b.psi_inv - a.psi_inv).min() >= -EPS * np.abs(a.psi_inv).max()
        assert b.lyapunov(sc["theta_star"]) <= a.lyapunov(sc["theta_star"]) + EPS
        assert np.all(b.half_widths <= a.half_widths * (1 + EPS) + 1e-15)


@SETTINGS
@given(scenario(n=1))
def test_scalar_case_error_non_increasing(sc):
    """Lemma 6.1, 2) for n = 1: |r_tilde(k)| non-increasing and bounded by sigma(k)."""
    states = _run(sc)
    err = [abs(sc["theta_star"][0] - s.theta_hat[0]) for s in states]
    assert all(b <= a + EPS for a, b in zip(err[:-1], err[1:], strict=True))
    for s, e in zip(states, err, strict=True):
        assert e <= s.half_widths[0] + EPS
        np.testing.assert_allclose(s.half_widths[0], np.sqrt(s.psi[0, 0]) * s.sigma_hat)


@SETTINGS
@given(scenario())
def test_update_identities(sc):
    """Per update: the dead zone changes nothing; otherwise the Lyapunov identity of the
    proof of Lemma 6.1, the closed form of (6.11f) and the dead-zone edge residual hold."""
    states = _run(sc)
    dbar = sc["dbar"]
    for a, b, h, g, d in zip(states[:-1], states[1:], sc["hs"], sc["gs"], sc["d"], strict=True):
        h_tilde = h - g @ a.theta_hat
        in_dead_zone = h_tilde**2 <= dbar**2
        if in_dead_zone or abs(h_tilde) - dbar <= residual_rounding(h, g, a.theta_hat, dbar):
            # inside the dead zone, or on its edge to within the rounding of h_tilde
            assert b.lambda_f == 0.0
            np.testing.assert_array_equal(b.theta_hat, a.theta_hat)
            np.testing.assert_array_equal(b.psi, a.psi)
            assert b.sigma_hat_sq == a.sigma_hat_sq
            continue
        G = g @ a.psi @ g
        lam = b.lambda_f
        assert np.isclose(lam, (abs(h_tilde) - dbar) / (dbar * G), rtol=1e-12)
        np.testing.assert_allclose(b.psi_inv, a.psi_inv + lam * np.outer(g, g), rtol=1e-12)
        np.testing.assert_allclose(b.psi @ b.psi_inv, np.eye(sc["n"]), atol=1e-8)
        # V+ = V + lambda d^2 - lambda h_tilde^2 / (1 + lambda G)
        v_a, v_b = a.lyapunov(sc["theta_star"]), b.lyapunov(sc["theta_star"])
        scale = 1.0 + v_a + lam * h_tilde**2
        assert abs(v_b - (v_a + lam * d**2 - lam * h_tilde**2 / (1 + lam * G))) <= EPS * scale
        # sigma_hat^2+ = sigma_hat^2 - (|h_tilde| - d)^2 / G
        closed = a.sigma_hat_sq - (abs(h_tilde) - dbar) ** 2 / G
        assert abs(b.sigma_hat_sq - max(closed, 0.0)) <= EPS * (1 + lam * h_tilde**2)
        # the new residual sits on the edge of the dead zone
        assert np.isclose(h - g @ b.theta_hat, np.sign(h_tilde) * dbar, rtol=1e-8, atol=1e-12)


@SETTINGS
@given(scenario(), st.integers(0, 2**32 - 1))
def test_consistent_set_is_kept(sc, seed):
    """S(k+1) cap R(k) is inside R(k+1) (the design goal of Sec. 6.3.1), by sampling."""
    rng = np.random.default_rng(seed)
    states = _run(sc)
    n = sc["n"]
    for a, b, h, g in zip(states[:-1], states[1:], sc["hs"], sc["gs"], strict=True):
        if a.sigma_hat_sq <= 0:
            continue
        L = np.linalg.cholesky(a.sigma_hat_sq * a.psi)
        z = rng.normal(size=(50, n))
        z *= rng.uniform(size=(50, 1)) ** (1 / n) / np.linalg.norm(z, axis=1, keepdims=True)
        pts = a.theta_hat + z @ L.T
        consistent = pts[np.abs(h - pts @ g) <= sc["dbar"]]
        for p in consistent:
            assert _inside(b, p)


def _exact_slack(state, theta):
    """V_k(theta) - sigma_hat^2(k) of the computed state, evaluated exactly (rationals)."""
    e = [Fraction(float(t)) - Fraction(float(c)) for t, c in zip(theta, state.theta_hat,
                                                                strict=True)]
    n = state.n
    v = sum(e[i] * Fraction(float(state.psi_inv[i, j])) * e[j] for i in range(n)
            for j in range(n))
    return v - Fraction(state.sigma_hat_sq)


@SETTINGS
@given(scenario())
def test_rounding_bound_covers_the_accumulated_drift(sc):
    """The forward error bound epsilon(k) of the whole recursion holds: the true parameter
    satisfies V_k(theta*) <= sigma_hat^2(k) + epsilon(k) for the computed state, checked in
    exact rational arithmetic; and epsilon(k) stays at rounding level (<= 1e-8 sigma_0^2),
    so it cannot hide a real violation of the noise bound."""
    for state in _run(sc):
        assert _exact_slack(state, sc["theta_star"]) <= Fraction(state.rounding)
        assert state.rounding <= 1e-8 * sc["sigma0"] ** 2


@SETTINGS
@given(scenario(), st.floats(-1, 1), st.floats(1e-6, 1.0))
def test_inconsistent_measurement_after_a_history_raises(sc, sign_x, violation):
    """After any consistent history, a measurement no parameter of R(k) explains (by
    sigma_hat^2 + violation sigma_0^2 in the squared excess) raises EmptySetError."""
    state = _run(sc)[-1]
    n = sc["n"]
    g = np.ones(n)
    G = g @ state.psi @ g
    excess = np.sqrt((state.sigma_hat_sq + violation * sc["sigma0"] ** 2) * G)
    h = g @ state.theta_hat + np.copysign(sc["dbar"] + excess, sign_x if sign_x else 1.0)
    with pytest.raises(EmptySetError, match="Assumption 6.1"):
        deadzone_rls_step(state, h, g, sc["dbar"])


@SETTINGS
@given(
    st.integers(1, 3),
    st.floats(0.05, 1.0),
    st.floats(1e-3, 0.1),
    st.floats(-1, 1),
    st.floats(0.02, 3.0),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_empty_set_raised_iff_measurement_inconsistent(n, sigma0, dbar, sign_x, gap, empty, seed):
    """The update raises EmptySetError exactly when no theta in R(k) explains h with
    |d| <= d_check, i.e. when |h_tilde| > d_check + sigma_hat sqrt(g' psi g)."""
    rng = np.random.default_rng(seed)
    state = initial_state(rng.uniform(-1, 1, n), sigma0, rng.uniform(0.5, 2.0))
    g = rng.uniform(-1, 1, n)
    g[0] = 0.1 + abs(g[0])
    edge = dbar + state.sigma_hat * np.sqrt(g @ state.psi @ g)
    # stay a relative 1e-6 away from the boundary so rounding cannot decide the outcome
    offset = edge * (1 + gap) if empty else edge * (1 - 1e-6) * min(gap, 1.0)
    h = g @ state.theta_hat + np.copysign(offset, sign_x if sign_x != 0 else 1.0)
    if empty:
        with pytest.raises(InconsistentDataError, match="Assumption 6.1"):
            deadzone_rls_step(state, h, g, dbar)
    else:
        new = deadzone_rls_step(state, h, g, dbar)
        assert new.sigma_hat_sq >= 0


def test_zero_regressor_outside_dead_zone_raises():
    state = initial_state([0.7], 0.25)
    with pytest.raises(EmptySetError, match=r"Assumption 6.1.*G = g' psi g = 0"):
        deadzone_rls_step(state, 0.01, [0.0], 0.004)
    # |h| <= d_check with a zero regressor is fine and changes nothing
    same = deadzone_rls_step(state, 0.004, [0.0], 0.004)
    assert same.sigma_hat_sq == state.sigma_hat_sq and same.lambda_f == 0.0


def test_set_collapsed_onto_the_true_parameter_survives_edge_measurements():
    """Worst case: theta* on the edge of R(0) and d = +-d_check push R(k) onto the single
    point theta*; later measurements exactly on the dead-zone edge must not empty it."""
    dbar = 0.0625
    s = initial_state([0.0], 1.0)
    s = deadzone_rls_step(s, 1.0 + dbar, [1.0], dbar)  # theta* = 1, d = +d_check
    assert s.sigma_hat_sq == 0.0
    np.testing.assert_allclose(s.theta_hat, [1.0])
    for g, d in [(-1.0, dbar), (0.001, -dbar), (-1.0, -dbar), (0.5, dbar)]:
        s = deadzone_rls_step(s, g * 1.0 + d, [g], dbar)
        assert s.sigma_hat_sq == 0.0
        assert abs(s.theta_hat[0] - 1.0) < 1e-12
    with pytest.raises(EmptySetError, match="empty"):
        deadzone_rls_step(s, 1.0 + 1.01 * dbar, [1.0], dbar)


def test_worked_scalar_example():
    """A hand-computed update: theta_hat = 0, psi = 1, sigma_hat = 1, g = 1, d_check = 0.1,
    h = 0.5: lambda = 4, psi+ = 1/5, theta_hat+ = 0.4, sigma_hat^2+ = 1 - 0.16 = 0.84."""
    s = deadzone_rls_step(initial_state([0.0], 1.0), 0.5, [1.0], 0.1)
    assert np.isclose(s.lambda_f, 4.0)
    assert np.isclose(s.psi[0, 0], 0.2)
    assert np.isclose(s.theta_hat[0], 0.4)
    assert np.isclose(s.sigma_hat_sq, 0.84)


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda s: deadzone_rls_step(s, np.nan, [1.0, 0.0], 0.1), ValueError, "h"),
        (lambda s: deadzone_rls_step(s, 0.1, [1.0], 0.1), ValueError, "g"),
        (lambda s: deadzone_rls_step(s, 0.1, [1.0, np.inf], 0.1), ValueError, "g"),
        (lambda s: deadzone_rls_step(s, 0.1, [1.0, 0.0], 0.0), ValueError, "noise_bound"),
        (lambda s: deadzone_rls_step(s, 0.1, [1.0, 0.0], -1.0), ValueError, "noise_bound"),
        (lambda s: deadzone_rls_step("s", 0.1, [1.0, 0.0], 0.1), TypeError, "state"),
        (lambda s: initial_state([0.0, 0.0], 0.0), ValueError, "sigma0"),
        (lambda s: initial_state([0.0, 0.0], 1.0, -1.0), ValueError, "psi0"),
        (lambda s: initial_state([0.0, 0.0], 1.0, np.eye(3)), ValueError, "psi0"),
        (lambda s: initial_state([0.0, 0.0], 1.0, -np.eye(2)), ValueError, "psi0"),
        (lambda s: initial_state([0.0, 0.0], 1.0, [[1, 0.5], [0, 1]]), ValueError, "psi0"),
        (lambda s: initial_state([np.nan], 1.0), ValueError, "theta0"),
        (lambda s: DeadZoneRLSState(np.zeros(2), np.eye(2), np.eye(2), -1.0), ValueError,
         "sigma_hat_sq"),
        (lambda s: DeadZoneRLSState(np.zeros(2), np.eye(3), np.eye(2), 1.0), ValueError,
         "psi_inv"),
    ],
)
def test_step_validation(call, exc, match):
    with pytest.raises(exc, match=match):
        call(initial_state([0.0, 0.0], 1.0))


def test_state_is_immutable():
    s = initial_state([0.0], 1.0)
    with pytest.raises(ValueError):
        s.theta_hat[0] = 1.0
    with pytest.raises(AttributeError):
        s.sigma_hat_sq = 0.0  # type: ignore[misc]


# ----------------------------------------------------------------------------- the class
def _agv_estimator(**kw):
    return DeadZoneRLS(0.7, 0.25, 0.004, functools.partial(agv_regression, dt=0.1), **kw)


def test_estimator_interface_and_reset():
    est = _agv_estimator()
    e0 = est.estimate
    assert isinstance(e0, ParameterEstimate)
    np.testing.assert_array_equal(e0.theta_hat, [0.7])
    assert np.isclose(e0.size, 0.25) and np.isclose(e0.radius, 0.25)
    assert e0.bound == 0.25 and est.state.psi[0, 0] == 1.0
    assert est.state.lambda_f == 0.0
    lo, hi = e0.set.bounding_box()
    np.testing.assert_allclose([lo[0], hi[0]], [0.45, 0.95])
    assert est.contains(np.array([0.45])) and est.contains(np.array([0.95]))
    assert not est.contains(np.array([0.96]))
    assert est.contains(np.array([0.95 + 5e-10]), tol=1e-9)
    plant = AGVPlant(0.47, disturbance="boundary", seed=0)
    x = np.array([0.2, -0.2, np.pi / 2])
    for k in range(50):
        u = np.array([0.1, np.pi / 8 * np.cos(0.1 * k)])
        x_next = plant.step(x, u, k)
        est.update(x, u[None, :], x_next)
        x = x_next
    assert est.n_updates == 50 and est.estimate.size < 0.25
    est.reset()
    assert est.n_updates == 0
    np.testing.assert_array_equal(est.estimate.theta_hat, [0.7])
    assert est.estimate.size == 0.25


def test_estimate_set_is_the_ellipsoid_when_available():
    ellipsoid = pytest.importorskip("ampc.sets.ellipsoid")
    est = DeadZoneRLS([0.0, 1.0], 0.5, 0.01, lambda xp, u, x: (x[0], np.array([1.0, 0.5])))
    est.update(np.zeros(1), np.zeros((1, 1)), np.array([0.4]))
    e = est.estimate
    assert isinstance(e.set, ellipsoid.Ellipsoid)
    rng = np.random.default_rng(0)
    for p in rng.uniform(-1.5, 2.5, size=(200, 2)):
        assert bool(e.set.contains(p, tol=0.0)) == est.contains(p, tol=0.0)
    lo, hi = e.set.bounding_box()
    np.testing.assert_allclose(e.theta_hat - e.radius, lo, atol=1e-12)
    np.testing.assert_allclose(e.theta_hat + e.radius, hi, atol=1e-12)
    np.testing.assert_allclose(e.radius, (hi - lo) / 2)
    assert np.isclose(e.size, np.max((hi - lo) / 2))


def test_update_validation():
    est = _agv_estimator()
    x = np.array([0.2, -0.2, np.pi / 2])
    with pytest.raises(ValueError, match="periodic"):
        est.update(x, np.zeros((3, 2)), x)
    with pytest.raises(ValueError, match="inputs"):
        est.update(x, np.zeros((1, 2, 1)), x)
    with pytest.raises(ValueError, match="inputs"):
        est.update(x, np.array([[np.nan, 0.0]]), x)
    with pytest.raises(ValueError, match="eta"):
        est.update(x[:2], np.zeros((1, 2)), x)
    u = np.array([0.1, 0.2])
    est.update(x, u, euler_step(x, u, 0.47, 0.1))  # a 1-D input is taken as one input
    assert est.n_updates == 1
    with pytest.raises(ValueError, match="tol"):
        est.contains(np.array([0.7]), tol=-1.0)
    with pytest.raises(ValueError, match="theta"):
        est.contains(np.array([0.7, 0.1]))
    with pytest.raises(TypeError, match="regressor"):
        DeadZoneRLS(0.7, 0.25, 0.004, regressor=None)
    with pytest.raises(ValueError, match="noise_bound"):
        DeadZoneRLS(0.7, 0.25, 0.0, regressor=agv_regression)
    with pytest.raises(ValueError, match="sigma0"):
        DeadZoneRLS(0.7, -0.25, 0.004, regressor=agv_regression)


def test_violated_disturbance_bound_in_the_loop_raises():
    """A plant disturbed beyond the bound the estimator assumes ends in EmptySetError."""
    plant = AGVPlant(0.47, disturbance_bound=0.2, disturbance="boundary", seed=1)
    est = _agv_estimator()
    x = np.array([0.2, -0.2, np.pi / 2])
    with pytest.raises(EmptySetError, match="Assumption 6.1"):
        for k in range(500):
            u = np.array([0.1, np.pi / 8 * (-1) ** (k // 7)])
            x_next = plant.step(x, u, k)
            est.update(x, u, x_next)
            x = x_next


@settings(max_examples=12, deadline=None)
@given(
    st.floats(0.46, 0.94),
    st.sampled_from(["uniform_disc", "boundary"]),
    st.integers(0, 2**32 - 1),
)
def test_closed_chain_with_agv_plant(r_star, kind, seed):
    """AGVPlant + random bounded inputs: r* in R(k) and sigma(k) non-increasing for all k."""
    plant = AGVPlant(r_star, dt=0.1, disturbance_bound=0.004, disturbance=kind, seed=seed)
    est = _agv_estimator()
    rng = np.random.default_rng(seed)
    x = np.array([0.2, -0.2, np.pi / 2])
    sigma_prev = est.estimate.size
    for k in range(300):
        u = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-np.pi / 8, np.pi / 8)])
        x_next = plant.step(x, u, k)
        est.update(x, u[None, :], x_next)
        x = x_next
        e = est.estimate
        assert est.contains(np.array([r_star]), tol=1e-12)
        assert abs(e.theta_hat[0] - r_star) <= e.size + 1e-12
        assert e.size <= sigma_prev * (1 + 1e-12)
        sigma_prev = e.size


def test_estimate_is_built_once_per_update_and_cannot_be_altered():
    est = _agv_estimator()
    first = est.estimate
    assert est.estimate is first  # no update in between: the same record
    with pytest.raises(ValueError):
        first.theta_hat[0] = 0.0  # read-only: a caller cannot corrupt the estimator
    plant = AGVPlant(0.47, seed=1)
    x0 = np.array([0.0, 0.0, 0.3])
    u = np.array([0.1, 0.3])
    est.update(x0, u[None, :], plant.step(x0, u, 0))
    second = est.estimate
    assert second is not first and est.estimate is second
    assert est.set_monotone is True


def _edge_worst_case(seed):
    """theta* exactly on the edge of R(0) and d = +-d_check at every step (fixed seed)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 4))
    theta0, sigma0, psi0 = rng.uniform(-1, 1, n), rng.uniform(0.05, 1), rng.uniform(0.2, 5)
    dbar, steps = rng.uniform(1e-3, 0.1), int(rng.integers(1, 41))
    z = rng.normal(size=n)
    theta_star = theta0 + np.sqrt(psi0) * sigma0 * z / np.linalg.norm(z)
    gs = rng.uniform(-1, 1, (steps, n))
    gs[rng.uniform(size=steps) < 0.15] = 0.0
    hs = gs @ theta_star + dbar * rng.choice([-1.0, 1.0], size=steps)
    return initial_state(theta0, sigma0, psi0), hs, gs, dbar, theta_star


# the seeds of range(5000) whose consistent data a rounding allowance per update (instead
# of the error bound of the whole recursion) declares inconsistent: all ten of them
_SEEDS_A_PER_UPDATE_ALLOWANCE_REJECTS = [1063, 1125, 1136, 1315, 1317, 2067, 2231, 3309,
                                         3853, 4015]


@pytest.mark.parametrize("seeds", [_SEEDS_A_PER_UPDATE_ALLOWANCE_REJECTS, range(400)])
def test_worst_case_consistent_data_never_raise(seeds):
    """Monte Carlo, fixed seeds: the worst case of the noise bound never empties the set,
    and the true parameter stays in R(k) enlarged by its rounding bound."""
    for seed in seeds:
        state, hs, gs, dbar, theta_star = _edge_worst_case(seed)
        for h, g in zip(hs, gs, strict=True):
            state = deadzone_rls_step(state, h, g, dbar)
            assert _exact_slack(state, theta_star) <= Fraction(state.rounding), seed
