"""Tests of the Ch.6 AGV model: kinematics (6.1)/(6.2)/(6.7), error dynamics (6.4)/(6.5)/(6.8),
terminal law (6.13), reference (6.3), plant (6.6) and the regression of Sec. 6.3.1."""

from __future__ import annotations

import pickle

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ampc.models.agv import (
    AGVPlant,
    PathReference,
    agv_regression,
    error_dynamics,
    error_state_matrix,
    euler_step,
    head_point_kinematics,
    input_error,
    lemniscate_reference,
    midpoint_kinematics,
    position_error,
    rotation,
    terminal_control_law,
    tracking_error,
)

SETTINGS = settings(max_examples=40, deadline=None)
REF = lemniscate_reference()

real = st.floats(-3.0, 3.0, allow_nan=False)
angle = st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False)
pos_r = st.floats(0.05, 2.0)


def vec(n: int, elems=real):
    return st.lists(elems, min_size=n, max_size=n).map(np.array)


def eta_strategy():
    return st.tuples(real, real, angle).map(np.array)


def rhs_65(eta_e, u, u_s, r):
    """Right-hand side of (6.5), written out independently of the module."""
    x_e, y_e, th_e = eta_e
    v, w = u
    v_s, w_s = u_s
    return np.array(
        [
            w * y_e + v_s * np.cos(th_e) - v,
            -w * x_e + v_s * np.sin(th_e) - r * w,
            w_s - w,
        ]
    )


# ----------------------------------------------------------------------------- kinematics
def test_head_point_is_midpoint_plus_r_ahead():
    """(6.2) follows from (6.1): p_h = p_o + r [cos th, sin th] differentiated along (6.1)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        eta_o = rng.uniform(-2, 2, 3)
        u = rng.uniform(-1, 1, 2)
        r = rng.uniform(0.1, 1.0)
        th = eta_o[2]
        fo = midpoint_kinematics(eta_o, u)
        # d/dt (p_o + r [c, s]) = f_o[:2] + r omega [-s, c]
        expected = np.array(
            [fo[0] - r * u[1] * np.sin(th), fo[1] + r * u[1] * np.cos(th), fo[2]]
        )
        eta_h = np.array([eta_o[0] + r * np.cos(th), eta_o[1] + r * np.sin(th), th])
        np.testing.assert_allclose(head_point_kinematics(eta_h, u, r), expected, atol=1e-14)


@SETTINGS
@given(eta_strategy(), vec(2), pos_r, st.floats(1e-3, 0.5))
def test_euler_step_is_eta_plus_delta_fh(eta, u, r, dt):
    """Nominal model (6.7): eta + delta f_h(eta, u, r)."""
    np.testing.assert_allclose(
        euler_step(eta, u, r, dt), eta + dt * head_point_kinematics(eta, u, r), atol=1e-14
    )


def _sym_fun(fn, shapes):
    syms = [ca.SX.sym(f"a{i}", *s) for i, s in enumerate(shapes)]
    return ca.Function("f", syms, [fn(*syms)])


@SETTINGS
@given(eta_strategy(), eta_strategy(), vec(2), vec(2), pos_r, st.floats(1e-3, 0.5), real)
def test_casadi_and_numpy_paths_agree(eta, eta_s, u, u_s, r, dt, theta_e):
    """Every math function gives the same numbers on SX symbols as on numpy arrays."""
    K = np.array([[-0.4, 0.1], [0.05, -0.3]])
    p_e = eta_s[:2] - eta[:2]
    cases = [
        (head_point_kinematics, [eta, u, r], [(3, 1), (2, 1), (1, 1)]),
        (midpoint_kinematics, [eta, u], [(3, 1), (2, 1)]),
        (euler_step, [eta, u, r, dt], [(3, 1), (2, 1), (1, 1), (1, 1)]),
        (tracking_error, [eta, eta_s], [(3, 1), (3, 1)]),
        (position_error, [eta, eta_s], [(3, 1), (3, 1)]),
        (input_error, [u, u_s, theta_e, r], [(2, 1), (2, 1), (1, 1), (1, 1)]),
        (
            error_dynamics,
            [p_e, u, u_s, theta_e, r, dt],
            [(2, 1), (2, 1), (2, 1), (1, 1), (1, 1), (1, 1)],
        ),
        (
            lambda p, t, us, rh: terminal_control_law(p, t, us, rh, K),
            [p_e, theta_e, u_s, r],
            [(2, 1), (1, 1), (2, 1), (1, 1)],
        ),
    ]
    for fn, args, shapes in cases:
        num = fn(*args)
        f = _sym_fun(fn, shapes)
        sym = np.asarray(f(*args)).reshape(-1)
        assert num.ndim == 1
        np.testing.assert_allclose(sym, num, atol=1e-12, err_msg=str(fn))
    np.testing.assert_allclose(
        np.asarray(_sym_fun(rotation, [(1, 1)])(eta[2])), rotation(eta[2]), atol=1e-14
    )


def test_symbolic_outputs_are_columns_and_mixed_inputs_work():
    x = ca.SX.sym("x", 3)
    u = ca.MX.sym("u", 2)
    assert euler_step(x, np.array([0.1, 0.2]), 0.5, 0.1).shape == (3, 1)
    assert head_point_kinematics(np.zeros(3), u, 0.5).shape == (3, 1)
    assert position_error(x, np.zeros(3)).shape == (2, 1)
    assert rotation(ca.SX.sym("t")).shape == (2, 2)
    # a row symbol is accepted and treated as the column vector
    assert tracking_error(ca.SX.sym("e", 1, 3), np.zeros(3)).shape == (3, 1)
    with pytest.raises(ValueError, match="eta"):
        euler_step(ca.SX.sym("x", 4), np.zeros(2), 0.5, 0.1)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: head_point_kinematics(np.zeros(2), np.zeros(2), 0.5), "eta"),
        (lambda: head_point_kinematics(np.zeros(3), np.zeros(3), 0.5), "u"),
        (lambda: head_point_kinematics(np.zeros(3), np.zeros(2), np.nan), "r"),
        (lambda: head_point_kinematics(np.zeros(3), [np.inf, 0.0], 0.5), "u"),
        (lambda: midpoint_kinematics(np.zeros((3, 3)), np.zeros(2)), "eta_o"),
        (lambda: euler_step(np.zeros(3), np.zeros(2), 0.5, 0.0), "dt"),
        (lambda: euler_step(np.zeros(3), np.zeros(2), 0.5, -0.1), "dt"),
        (lambda: rotation(np.zeros(2)), "theta"),
        (lambda: tracking_error(np.zeros(3), np.zeros(2)), "eta_s"),
        (lambda: position_error([np.nan, 0, 0], np.zeros(3)), "eta"),
        (lambda: input_error(np.zeros(2), np.zeros(2), np.zeros(2), 0.5), "theta_e"),
        (lambda: error_dynamics(np.zeros(3), np.zeros(2), np.zeros(2), 0, 0.5, 0.1), "p_e"),
        (lambda: error_state_matrix(0.1, 0.0), "dt"),
        (lambda: terminal_control_law(np.zeros(2), 0, np.zeros(2), 0.0, np.eye(2)), "r_hat"),
        (lambda: terminal_control_law(np.zeros(2), 0, np.zeros(2), 0.5, np.eye(3)), "K"),
        (
            lambda: terminal_control_law(np.zeros(2), 0, np.zeros(2), 0.5, np.full((2, 2), np.nan)),
            "K",
        ),
    ],
)
def test_invalid_arguments_name_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_non_numeric_argument_is_a_type_error():
    with pytest.raises(TypeError, match="eta"):
        head_point_kinematics("abc", np.zeros(2), 0.5)


# ----------------------------------------------------------------------------- error dynamics
@SETTINGS
@given(eta_strategy(), eta_strategy(), vec(2), vec(2, st.floats(0.01, 2.0)), pos_r)
def test_continuous_error_dynamics_65_follow_from_64(eta, eta_s, u, u_s, r):
    """d/dt eta_e along (6.2) and (6.3) equals (6.5) exactly (chain rule via casadi AD)."""
    e, es = ca.SX.sym("e", 3), ca.SX.sym("es", 3)
    err = tracking_error(e, es)
    jac = ca.Function("J", [e, es], [ca.jacobian(err, e), ca.jacobian(err, es)])
    j_e, j_s = (np.asarray(m) for m in jac(eta, eta_s))
    deta = head_point_kinematics(eta, u, r)
    deta_s = midpoint_kinematics(eta_s, u_s)
    d_err = j_e @ deta + j_s @ deta_s
    np.testing.assert_allclose(
        d_err, rhs_65(tracking_error(eta, eta_s), u, u_s, r), atol=1e-11
    )


def test_printed_sign_of_fp_contradicts_65():
    """p_e = Psi(theta)(p_h - p_s), as printed in Sec. 6.2.2, does not satisfy (6.5)."""
    rng = np.random.default_rng(1)
    eta, eta_s = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
    u, u_s, r = np.array([0.3, 0.2]), np.array([0.4, -0.1]), 0.5
    e, es = ca.SX.sym("e", 3), ca.SX.sym("es", 3)
    flipped = ca.mtimes(rotation(e[2]), e[0:2] - es[0:2])
    jac = ca.Function("J", [e, es], [ca.jacobian(flipped, e), ca.jacobian(flipped, es)])
    j_e, j_s = (np.asarray(m) for m in jac(eta, eta_s))
    d_flipped = j_e @ head_point_kinematics(eta, u, r) + j_s @ midpoint_kinematics(eta_s, u_s)
    eta_e_flipped = np.concatenate([-position_error(eta, eta_s), [eta_s[2] - eta[2]]])
    mismatch = d_flipped - rhs_65(eta_e_flipped, u, u_s, r)[:2]
    assert np.linalg.norm(mismatch) > 1e-2


def test_finite_difference_of_64_along_a_trajectory_equals_65():
    """Along a solution of (6.2) and the lemniscate (6.3), d/dt eta_e (central differences)
    equals (6.5) up to the O(h^2) differencing error."""
    r = 0.47

    def u_of(t):
        return np.array([0.1 + 0.05 * np.sin(0.3 * t), 0.3 * np.cos(0.2 * t)])

    sol = solve_ivp(
        lambda t, x: head_point_kinematics(x, u_of(t), r),
        (0.0, 40.0),
        np.array([0.2, -0.2, np.pi / 2]),
        rtol=1e-12,
        atol=1e-12,
        dense_output=True,
    )
    h = 1e-3
    for t in np.linspace(1.0, 39.0, 9):
        e_plus = tracking_error(sol.sol(t + h), REF.state(t + h))
        e_minus = tracking_error(sol.sol(t - h), REF.state(t - h))
        fd = (e_plus - e_minus) / (2 * h)
        expected = rhs_65(tracking_error(sol.sol(t), REF.state(t)), u_of(t), REF.input(t), r)
        np.testing.assert_allclose(fd, expected, atol=1e-6)


def _one_step_mismatch(eta, eta_s, u, u_s, r, dt, sign=1.0):
    """|| p_e(k+1) from the full Euler models - (6.8) ||; sign=-1 uses the printed f_p."""
    eta_next = euler_step(eta, u, r, dt)
    eta_s_next = eta_s + dt * midpoint_kinematics(eta_s, u_s)
    p_next = sign * position_error(eta_next, eta_s_next)
    theta_e = eta_s[2] - eta[2]
    pred = error_dynamics(sign * position_error(eta, eta_s), u, u_s, theta_e, r, dt)
    return float(np.linalg.norm(p_next - pred))


def test_discrete_error_dynamics_68_is_second_order_accurate():
    """One Euler step of (6.7) with the reference advanced by an Euler step of (6.1) gives
    p_e(k+1) = (6.8) + O(delta^2): the mismatch shrinks ~4x when delta halves."""
    rng = np.random.default_rng(2)
    for _ in range(10):
        eta, eta_s = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3)
        u, u_s = rng.uniform(-1, 1, 2), rng.uniform(0.1, 1, 2)
        r = rng.uniform(0.2, 1.0)
        errs = [_one_step_mismatch(eta, eta_s, u, u_s, r, dt) for dt in (0.02, 0.01, 0.005)]
        ratios = [errs[0] / errs[1], errs[1] / errs[2]]
        assert all(3.6 < q < 4.4 for q in ratios), (errs, ratios)
        # with the printed sign the mismatch is only O(delta)
        bad = [_one_step_mismatch(eta, eta_s, u, u_s, r, dt, -1) for dt in (0.02, 0.01)]
        assert 1.8 < bad[0] / bad[1] < 2.2


@SETTINGS
@given(
    vec(2, st.floats(-1, 1)),
    angle,
    vec(2, st.floats(0.0, 1.0)),
    pos_r,
    st.floats(1e-3, 0.5),
    vec(4, st.floats(-2, 2)),
)
def test_terminal_law_gives_closed_loop_A_plus_delta_K(p_e, theta_e, u_s, r_hat, dt, kk):
    """Under tau_f of (6.13) (sign corrected), (6.8) with r = r_hat is (A(omega) + delta K) p_e."""
    K = kk.reshape(2, 2)
    tau = terminal_control_law(p_e, theta_e, u_s, r_hat, K)
    np.testing.assert_allclose(input_error(tau, u_s, theta_e, r_hat), K @ p_e, atol=1e-10)
    p_next = error_dynamics(p_e, tau, u_s, theta_e, r_hat, dt)
    expected = (error_state_matrix(tau[1], dt) + dt * K) @ p_e
    np.testing.assert_allclose(p_next, expected, atol=1e-10)


def test_printed_terminal_law_gives_A_minus_delta_K():
    """The printed tau_f = D_r (K p_e + D_v) yields u_e = -K p_e, i.e. A(omega) - delta K."""
    p_e, theta_e, u_s, r_hat, dt = np.array([0.05, -0.03]), 0.2, np.array([0.1, 0.0]), 0.6, 0.1
    K = -0.4449 * np.eye(2)
    d_v = u_s[0] * np.array([np.cos(theta_e), np.sin(theta_e)])
    printed = np.array([1.0, 1.0 / r_hat]) * (K @ p_e + d_v)
    np.testing.assert_allclose(input_error(printed, u_s, theta_e, r_hat), -K @ p_e, atol=1e-14)
    p_next = error_dynamics(p_e, printed, u_s, theta_e, r_hat, dt)
    np.testing.assert_allclose(
        p_next, (error_state_matrix(printed[1], dt) - dt * K) @ p_e, atol=1e-14
    )
    ours = terminal_control_law(p_e, theta_e, u_s, r_hat, K)
    assert not np.allclose(ours, printed)


def test_rotation_is_orthogonal_and_matches_tracking_error():
    rng = np.random.default_rng(3)
    for th in rng.uniform(-7, 7, 10):
        R = rotation(th)
        np.testing.assert_allclose(R @ R.T, np.eye(2), atol=1e-14)
        assert np.isclose(np.linalg.det(R), 1.0)
        eta, eta_s = np.array([0.3, -0.1, th]), np.array([1.0, 2.0, 0.5])
        np.testing.assert_allclose(
            position_error(eta, eta_s), R @ (eta_s[:2] - eta[:2]), atol=1e-14
        )


# ----------------------------------------------------------------------------- reference
def test_reference_satisfies_63():
    """Finite differences of (x_s, y_s, theta_s) equal f_o(eta_s, u_s) of (6.1)."""
    h = 1e-4
    ts = np.linspace(0.01, 400.0, 157)
    fd = (REF.state(ts + h) - REF.state(ts - h)) / (2 * h)
    pairs = zip(REF.state(ts), REF.input(ts), strict=True)
    fo = np.array([midpoint_kinematics(e, u) for e, u in pairs])
    np.testing.assert_allclose(fd, fo, atol=1e-7)


def _path_derivatives(path, orders):
    """``t -> [d^k f/dt^k for f in (x_s, y_s, theta_s)]`` for each ``k`` in ``orders``,
    exact (CasADi AD of the path; ``theta_s = atan2(ydot_s, xdot_s)`` up to its constant
    branch offset, which no derivative sees). Returns a function of a 1-D time array
    giving an array of shape ``(len(orders), len(t), 3)``."""
    t = ca.SX.sym("t")
    x, y = path(t)
    heading = ca.atan2(ca.jacobian(y, t), ca.jacobian(x, t))
    rows = []
    for order in orders:
        for f in (x, y, heading):
            for _ in range(order):
                f = ca.jacobian(f, t)
            rows.append(f)
    fun = ca.Function("derivatives", [t], [ca.vertcat(*rows)])
    n_rows = 3 * len(orders)

    def evaluate(ts):
        ts = np.asarray(ts, dtype=float)
        out = np.array(fun.map(ts.size)(ts[None, :]))  # (3 len(orders), len(t))
        assert out.shape == (n_rows, ts.size)
        return out.reshape(len(orders), 3, ts.size).transpose(0, 2, 1)

    return evaluate


@settings(max_examples=15, deadline=None)
@given(
    st.floats(0.05, 1.0),
    st.floats(0.1, 2.0),
    st.floats(-1.0, 1.0),
    st.floats(0.1, 2.0),
    st.floats(0.1, 1.0),
    st.booleans(),
)
def test_random_regular_paths_satisfy_63(c, b1, a2, b2, frac, backwards):
    """For random regular paths (xdot_s never 0, so v_s > 0), the reference meets (6.3):
    finite differences of eta_s equal f_o(eta_s, u_s), omega_s included.

    The tolerance is the error bound of the finite difference, point by point: where
    ``v_s`` is small the heading turns fast (``|omega_s|`` in the hundreds of rad/s) and
    its higher derivatives are large, so no fixed tolerance fits every path.
    """
    a1 = frac * c / b1 * 0.9  # |a1 b1| <= 0.9 c keeps xdot_s = c + a1 b1 cos(b1 t) >= 0.1 c
    sgn = -1.0 if backwards else 1.0

    def path(t):
        return sgn * (c * t + a1 * ca.sin(b1 * t)), a2 * ca.sin(b2 * t) + 0.3 * ca.cos(t)

    ref = PathReference(path, name="random")
    ts = np.linspace(0.01, 30.0, 41)

    def central(h):
        return (ref.state(ts + h) - ref.state(ts - h)) / (2 * h)

    # Richardson extrapolation of central differences, R = (4 D(h/2) - D(h)) / 3. With
    # D(h) = f' + h^2 f^(3) / 6 + h^4 f^(5)(xi) / 120 (xi in [t-h, t+h]) the h^2 terms
    # cancel: |R - f'| <= (h^4/120) (1/4 + 1) / 3 max|f^(5)| = h^4 max|f^(5)| / 288, plus
    # (4 delta/(h/2) + delta/h) / 3 = 3 delta / h from evaluation errors delta of f.
    h = 1e-4
    fd = (4.0 * central(h / 2) - central(h)) / 3.0
    pairs = zip(ref.state(ts), ref.input(ts), strict=True)
    fo = np.array([midpoint_kinematics(e, u) for e, u in pairs])

    derivatives = _path_derivatives(path, (1, 5))
    f1 = derivatives(ts)[0]
    # max |f^(5)| over [t - h, t + h], sampled; the bound's 480/288 margin over the
    # leading term h^4 |f^(5)(t)| / 480 absorbs its variation between the samples
    f5 = np.max([np.abs(derivatives(ts + s * h)[1]) for s in np.linspace(-1, 1, 9)], axis=0)
    truncation = h**4 * f5 / 288.0
    # delta: a few ulps of the value and of the rounded argument t +- h (|t| eps |f'|)
    eps = np.finfo(float).eps
    delta = 8 * eps * (1.0 + np.abs(ref.state(ts)) + np.abs(ts)[:, None] * np.abs(f1))
    tolerance = truncation + 3.0 * delta / h
    np.testing.assert_allclose(f1, fo, rtol=1e-9, atol=1e-12)  # the AD reference agrees
    assert np.all(np.abs(fd - fo) <= tolerance), np.max(np.abs(fd - fo) / tolerance)
    assert np.all(ref.input(ts)[:, 0] > 0)


def test_lemniscate_values_and_printed_atan2_order_is_inconsistent():
    t = np.linspace(0, 200, 51)
    eta = REF.state(t)
    u = REF.input(t)
    np.testing.assert_allclose(eta[:, 0], np.sin(0.05 * t), atol=1e-14)
    np.testing.assert_allclose(eta[:, 1], np.sin(0.1 * t), atol=1e-14)
    xd, yd = 0.05 * np.cos(0.05 * t), 0.1 * np.cos(0.1 * t)
    np.testing.assert_allclose(u[:, 0], np.hypot(xd, yd), atol=1e-14)
    np.testing.assert_allclose(np.cos(eta[:, 2]) * u[:, 0], xd, atol=1e-13)
    np.testing.assert_allclose(np.sin(eta[:, 2]) * u[:, 0], yd, atol=1e-13)
    printed = np.arctan2(xd, yd)  # atan2(xdot, ydot) as printed in Sec. 6.5
    assert np.max(np.abs(np.cos(printed) * u[:, 0] - xd)) > 1e-2


def test_reference_heading_is_continuous_and_order_independent():
    ts = np.arange(0, 5000) * 0.1
    th = REF.state(ts)[:, 2]
    assert np.max(np.abs(np.diff(th))) < 0.1  # no 2 pi jumps
    fresh = lemniscate_reference()
    # querying a late time first gives the same branch as a sequential sweep
    np.testing.assert_allclose(fresh.state(ts[-1]), REF.state(ts[-1]), atol=1e-12)
    np.testing.assert_allclose(fresh.state(ts[::-7]), REF.state(ts[::-7]), atol=1e-12)

    # a circle traversed many times: theta_s grows without bound (integral of omega_s)
    circle = PathReference(lambda t: (ca.cos(0.5 * t), ca.sin(0.5 * t)), name="circle")
    t = np.linspace(0, 100, 1001)
    np.testing.assert_allclose(circle.state(t)[:, 2], np.pi / 2 + 0.5 * t, atol=1e-9)
    np.testing.assert_allclose(circle.input(t), np.tile([0.5, 0.5], (t.size, 1)), atol=1e-12)


def test_window_matches_pointwise_evaluation():
    eta_w, u_w = REF.window(37, 5, 0.1)
    assert eta_w.shape == (6, 3) and u_w.shape == (6, 2)
    ts = (37 + np.arange(6)) * 0.1
    np.testing.assert_allclose(eta_w, REF.state(ts), atol=1e-14)
    np.testing.assert_allclose(u_w, REF.input(ts), atol=1e-14)
    np.testing.assert_allclose(eta_w[2], REF.state(3.9), atol=1e-14)
    assert REF.state(1.0).shape == (3,) and REF.input(1.0).shape == (2,)


def test_max_speed_of_lemniscate():
    # v_s^2 = 0.0025 cos^2(0.05 t) + 0.01 cos^2(0.1 t), largest at t = 0
    assert np.isclose(REF.max_speed(130.0), np.sqrt(0.0125), rtol=1e-12)
    # on [5, 20] the maximum is interior: check against a very fine grid
    shifted = PathReference(lambda t: (ca.sin(0.05 * (t + 5)), ca.sin(0.1 * (t + 5))))
    fine = np.linspace(0, 15, 300001)
    assert np.isclose(shifted.max_speed(15.0), shifted.input(fine)[:, 0].max(), rtol=1e-9)


def test_reference_errors():
    with pytest.raises(ValueError, match="v_s = 0"):
        PathReference(lambda t: (t**2, 0 * t)).state(0.0)
    with pytest.raises(ValueError, match="v_s = 0"):
        PathReference(lambda t: (ca.SX(1.0), ca.SX(2.0))).input(3.0)
    with pytest.raises(TypeError, match="path"):
        PathReference(lambda t: np.sin(np.array([1.0, 2.0]) @ "x"))
    with pytest.raises(TypeError, match="callable"):
        PathReference(3.0)
    with pytest.raises(ValueError, match="grid_step"):
        PathReference(lambda t: (t, t), grid_step=0.0)
    with pytest.raises(ValueError, match=">= 0"):
        REF.state(-1.0)
    with pytest.raises(ValueError, match="finite"):
        REF.input(np.nan)
    with pytest.raises(ValueError, match="k"):
        REF.window(-1, 5, 0.1)
    with pytest.raises(ValueError, match="T"):
        REF.window(0, 2.5, 0.1)
    with pytest.raises(ValueError, match="dt"):
        REF.window(0, 5, 0.0)
    with pytest.raises(ValueError, match="t_end"):
        REF.max_speed(-1.0)
    hopeless = PathReference(lambda t: (ca.cos(1e9 * t), ca.sin(1e9 * t)), grid_step=0.01)
    with pytest.raises(ValueError, match="heading cannot be resolved"):
        hopeless.state(1.0)


def test_fast_turns_are_resolved_by_local_refinement():
    """A circle at 400 rad/s turns 4 rad per grid step: the table refines, theta_s stays
    continuous (theta_s = pi/2 + 400 t exactly)."""
    fast = PathReference(lambda t: (ca.cos(400 * t), ca.sin(400 * t)), grid_step=0.01)
    ts = np.array([0.0, 0.37, 1.0, 2.5])
    np.testing.assert_allclose(fast.state(ts)[:, 2], np.pi / 2 + 400 * ts, atol=1e-9)


def test_reference_pickles():
    clone = pickle.loads(pickle.dumps(REF))
    np.testing.assert_allclose(clone.state(123.4), REF.state(123.4), atol=1e-14)


# ----------------------------------------------------------------------------- plant
def test_plant_step_is_66_with_position_only_disturbance():
    plant = AGVPlant(0.47, dt=0.1, disturbance_bound=0.004, seed=0)
    x = np.array([0.2, -0.2, np.pi / 2])
    for k in range(200):
        u = np.array([0.1, 0.3 * np.sin(0.1 * k)])
        x_next = plant.step(x, u, k)
        d = plant.last_disturbance
        assert d[2] == 0.0 and np.linalg.norm(d) <= 0.004
        np.testing.assert_allclose(x_next, euler_step(x, u, 0.47, 0.1) + d, atol=1e-15)
        x = x_next
    assert plant.n_x == 3 and plant.n_u == 2
    np.testing.assert_array_equal(plant.true_parameter(5), [0.47])


def test_disturbance_kinds():
    n = 4000
    disc = AGVPlant(0.5, disturbance_bound=0.01, disturbance="uniform_disc", seed=1)
    ring = AGVPlant(0.5, disturbance_bound=0.01, disturbance="boundary", seed=1)
    none = AGVPlant(0.5, disturbance_bound=0.01, disturbance="none", seed=1)
    dd = np.array([disc.sample_disturbance() for _ in range(n)])
    dr = np.array([ring.sample_disturbance() for _ in range(n)])
    rad = np.linalg.norm(dd, axis=1)
    assert rad.max() <= 0.01
    # uniform in the disc: P(rho <= b / sqrt 2) = 1/2 (binomial std ~ 0.008)
    assert abs(np.mean(rad <= 0.01 / np.sqrt(2)) - 0.5) < 0.04
    np.testing.assert_allclose(np.linalg.norm(dr, axis=1), 0.01, rtol=1e-12)
    assert np.all(dd[:, 2] == 0) and np.all(dr[:, 2] == 0)
    assert np.all(none.sample_disturbance() == 0)
    # both angular distributions are centred
    assert np.all(np.abs(dr[:, :2].mean(axis=0)) < 0.001)


def test_plant_seeding_and_reset():
    def run(plant):
        x = np.zeros(3)
        out = []
        for k in range(20):
            x = plant.step(x, np.array([0.1, 0.2]), k)
            out.append(x)
        return np.array(out)

    a, b = AGVPlant(0.5, seed=7), AGVPlant(0.5, seed=7)
    first = run(a)
    np.testing.assert_array_equal(first, run(b))
    a.reset()
    np.testing.assert_array_equal(run(a), first)
    a.reset(8)
    second = run(a)
    assert not np.array_equal(second, first)
    b.reset(8)
    np.testing.assert_array_equal(run(b), second)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"r_star": 0.0}, "r_star"),
        ({"r_star": -1.0}, "r_star"),
        ({"r_star": np.nan}, "r_star"),
        ({"r_star": 0.5, "dt": 0.0}, "dt"),
        ({"r_star": 0.5, "disturbance_bound": -0.1}, "disturbance_bound"),
        ({"r_star": 0.5, "disturbance": "gaussian"}, "disturbance"),
    ],
)
def test_plant_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AGVPlant(**kwargs)


def test_plant_step_validation():
    plant = AGVPlant(0.5)
    with pytest.raises(ValueError, match="x"):
        plant.step(np.zeros(2), np.zeros(2), 0)
    with pytest.raises(ValueError, match="u"):
        plant.step(np.zeros(3), np.array([np.nan, 0.0]), 0)


# ----------------------------------------------------------------------------- regression
@pytest.mark.parametrize("kind", ["uniform_disc", "boundary"])
def test_regression_residual_is_d_y(kind):
    """h(k+1) - g(k) r* = d_y(k) on plant data (Sec. 6.3.1), to rounding."""
    plant = AGVPlant(0.47, dt=0.1, disturbance_bound=0.004, disturbance=kind, seed=3)
    rng = np.random.default_rng(4)
    x = np.array([0.2, -0.2, np.pi / 2])
    for k in range(300):
        u = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-np.pi / 8, np.pi / 8)])
        x_next = plant.step(x, u, k)
        h, g = agv_regression(x, u, x_next, 0.1)
        assert g.shape == (1,)
        assert abs(h - g[0] * 0.47 - plant.last_disturbance[1]) < 1e-15
        # the alternative index choice (regressor at theta(k+1)) does not give d_y
        if abs(u[1]) > 0.1 and k > 0:
            g_wrong = 0.1 * u[1] * np.cos(x_next[2])
            assert abs(h - g_wrong * 0.47 - plant.last_disturbance[1]) > 1e-9
        x = x_next


def test_regression_validation():
    with pytest.raises(ValueError, match="eta_prev"):
        agv_regression(np.zeros(2), np.zeros(2), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="u_prev"):
        agv_regression(np.zeros(3), np.zeros(3), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="eta"):
        agv_regression(np.zeros(3), np.zeros(2), [0, 0, np.inf], 0.1)
    with pytest.raises(ValueError, match="dt"):
        agv_regression(np.zeros(3), np.zeros(2), np.zeros(3), -0.1)


def test_windows_served_from_chunks_equal_direct_evaluation_in_any_order():
    """window() caches the sampled reference in chunks; the values must not depend on the
    order of the requests or on the chunk boundaries (k = 0 .. 1300, then back)."""
    ref = lemniscate_reference()
    ks = [0, 1, 2, 511, 512, 513, 1299, 700, 3, 2000]
    for k in ks:
        eta_w, u_w = ref.window(k, 5, 0.1)
        ts = (k + np.arange(6)) * 0.1
        np.testing.assert_array_equal(eta_w, ref.state(ts))
        np.testing.assert_array_equal(u_w, ref.input(ts))
    eta_w, _ = ref.window(4, 5, 0.1)
    eta_w[0, 0] = 99.0  # the caller's copy: the cache is not altered
    assert ref.window(4, 5, 0.1)[0][0, 0] != 99.0
    assert ref.window(4, 3, 0.05)[0].shape == (4, 3)  # another dt has its own chunk
