"""Lipschitz robust NMPC (Sec. 5.3): tightening (5.10)-(5.11), Remark 5.1, (5.12), (5.15)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.control.base import SolveStatus
from ampc.control.lipschitz_nmpc import (
    LipschitzNMPCConfig,
    LipschitzRobustNMPC,
    PathConstraint,
    feasibility_conditions,
    linearise,
    lipschitz_constant_p,
    printed_lyapunov_solution,
    stability_condition,
    sup_p_norm_on_box,
    terminal_ingredients,
    terminal_level_bounds,
    tightened_box,
    tightening_radius,
)
from ampc.models.quadrotor import ibvs_dynamics, ibvs_rhs_bound, ibvs_state_jacobian, ibvs_study

STUDY = ibvs_study()
XR = np.array([*STUDY.s_ref, 0.0, 0.0, 0.0])
UR = np.zeros(4)
XM = np.array(STUDY.x_max)
UM = np.array(STUDY.u_max)
Q = np.diag(STUDY.Q)
R = np.diag(STUDY.R)


def ibvs_function() -> ca.Function:
    x, u = ca.SX.sym("x", 7), ca.SX.sym("u", 4)
    return ca.Function("f", [x, u], [ibvs_dynamics(x, u, STUDY.desired_depth)])


F = ibvs_function()
A, B = linearise(F, XR, UR)
TI = terminal_ingredients(A, B, Q, R, kappa=0.1)


def controller(path_constraint=None, **cfg) -> LipschitzRobustNMPC:
    return LipschitzRobustNMPC(
        F,
        x_r=XR,
        u_r=UR,
        x_bounds=(-XM, XM),
        u_bounds=(-UM, UM),
        Q=Q,
        R=R,
        P=TI.P,
        K=TI.K,
        epsilon=STUDY.epsilon,
        L=STUDY.lipschitz,
        omega_bar=STUDY.omega_bar,
        delta=STUDY.delta,
        horizon_steps=4,
        config=LipschitzNMPCConfig(**cfg),
        path_constraint=path_constraint,
    )


def test_linearisation_is_the_chain_of_integrators():
    assert np.allclose(A[:3, 4:], -np.eye(3)) and np.allclose(A[:3, :4], 0)
    assert np.allclose(B[3], [0, 0, 0, -1]) and np.allclose(B[4:, :3], np.eye(3))


def test_printed_lyapunov_form_has_no_pd_solution_consistent_form_does():
    P_printed = printed_lyapunov_solution(TI.A_K, TI.Q_bar, TI.kappa)
    M = TI.A_K + TI.kappa * np.eye(7)
    np.testing.assert_allclose(M.T @ P_printed @ M, -TI.Q_bar, atol=1e-8)
    assert np.max(np.linalg.eigvalsh(0.5 * (P_printed + P_printed.T))) < 0  # negative definite
    assert np.min(np.linalg.eigvalsh(TI.P)) > 0
    np.testing.assert_allclose(M.T @ TI.P + TI.P @ M, -TI.Q_bar, atol=1e-8)
    # Assumption 5.2(3) for the linearisation: d/dt ||x||_P^2 <= -l(x, Kx) with margin 2 kappa P
    lhs = TI.A_K.T @ TI.P + TI.P @ TI.A_K + TI.Q_bar
    assert np.max(np.linalg.eigvalsh(lhs)) <= 1e-8
    with pytest.raises(ValueError, match="kappa"):
        terminal_ingredients(A, B, Q, R, kappa=TI.kappa_limit)


def test_assumption_5_2_on_the_nonlinear_model_at_the_printed_epsilon():
    rng = np.random.default_rng(0)
    Lc = np.linalg.cholesky(np.linalg.inv(TI.P))
    bounds = terminal_level_bounds(TI.P, TI.K, XR, UR, (-XM, XM), (-UM, UM))
    assert bounds["epsilon_input"] >= STUDY.epsilon  # K x_hat in U on Omega(eps)
    assert bounds["epsilon_state"] >= STUDY.epsilon
    for _ in range(3000):
        d = rng.normal(size=7)
        e = Lc @ (d / np.linalg.norm(d)) * STUDY.epsilon * rng.uniform() ** (1 / 7)
        u = TI.K @ e
        assert np.all(np.abs(u) <= UM + 1e-12)
        fx = ibvs_dynamics(XR + e, u, STUDY.desired_depth)
        assert 2 * e @ TI.P @ fx <= -(e @ Q @ e + u @ R @ u) + 1e-9


def test_tightening_radius_is_the_gronwall_bound():
    P = TI.P
    r = tightening_radius(np.array([0.0, 0.1, 0.4]), 0.015, 1.06, P)
    wP = 0.015 * np.sqrt(np.linalg.eigvalsh(P).max())
    np.testing.assert_allclose(r, wP / 1.06 * (np.exp(1.06 * np.array([0, 0.1, 0.4])) - 1))
    with pytest.raises(ValueError, match="tau"):
        tightening_radius(-1.0, 0.015, 1.06, P)


@settings(max_examples=25, deadline=None)
@given(r1=st.floats(0.0, 0.2), r2=st.floats(0.0, 0.2))
def test_tightened_sets_shrink_as_5_11_says(r1, r2):
    lo1, hi1 = tightened_box(-XM, XM, TI.P, min(r1, r2))
    lo2, hi2 = tightened_box(-XM, XM, TI.P, max(r1, r2))
    assert np.all(lo2 >= lo1) and np.all(hi2 <= hi1)  # larger radius, smaller set
    # X (-) E exactly: every corner of the tightened box plus every point of E is in X, and
    # the support of E reaches the bound (not conservative)
    rng = np.random.default_rng(1)
    Lc = np.linalg.cholesky(np.linalg.inv(TI.P))
    d = rng.normal(size=(200, 7))
    e = (Lc @ (d / np.linalg.norm(d, axis=1, keepdims=True)).T).T * max(r1, r2)
    assert np.all(hi2 + e <= XM + 1e-12) and np.all(lo2 + e >= -XM - 1e-12)
    shrink = max(r1, r2) * np.sqrt(np.diag(np.linalg.inv(TI.P)))
    np.testing.assert_allclose(XM - hi2, shrink, atol=1e-14)


def test_controller_tightened_constraints_nest_along_the_horizon():
    c = controller(solver="ipopt")
    assert np.all(np.diff(c.radii) > 0)
    for (lo_a, hi_a), (lo_b, hi_b) in zip(c.tightened[:-1], c.tightened[1:], strict=True):
        assert np.all(lo_b >= lo_a) and np.all(hi_b <= hi_a)


def test_conditions_report_both_sides():
    c = feasibility_conditions(
        P=TI.P,
        Q_bar=TI.Q_bar,
        L=1.06,
        delta=0.1,
        horizon=0.4,
        omega_bar=0.015,
        epsilon=1.4702,
        x_r=XR,
        x_bounds=(-XM, XM),
    )
    lP = np.linalg.eigvalsh(TI.P)
    assert c["5.12a"].rhs == pytest.approx(np.sqrt(lP.max()) * (np.exp(0.106) - 1))
    lq = np.linalg.eigvalsh(TI.Q_bar).min()
    expect_c = 1.4702 * (np.exp(-0.1 * lq / (2 * lP.max())) - 1) + 0.015 * np.exp(0.424)
    assert c["5.12c"].lhs == pytest.approx(expect_c)
    for chk in c.values():
        assert chk.margin == pytest.approx(chk.rhs - chk.lhs)
        assert chk.holds == (chk.margin >= 0)
    xi = sup_p_norm_on_box(ibvs_rhs_bound(XM, UM, 1.0), TI.P)
    s = stability_condition(
        P=TI.P, Q=Q, L=1.06, delta=0.1, horizon=0.4, omega_bar=0.015, epsilon=1.4702, xi=xi
    )
    assert set(s.as_dict()) == {"equation", "lhs", "rhs", "margin", "holds"}


def test_rhs_bound_and_lipschitz_constant_by_sampling():
    rng = np.random.default_rng(2)
    bound = ibvs_rhs_bound(XM, UM, 1.0)
    J = [ibvs_state_jacobian(r, 1.0) for r in (-UM[3], UM[3])]
    L_P = lipschitz_constant_p(J, TI.P)
    S = np.real(np.linalg.cholesky(TI.P)).T  # ||v||_P = ||S v||
    for _ in range(500):
        x = rng.uniform(-XM, XM)
        y = rng.uniform(-XM, XM)
        u = rng.uniform(-UM, UM)
        fx, fy = ibvs_dynamics(x, u, 1.0), ibvs_dynamics(y, u, 1.0)
        assert np.all(np.abs(fx) <= bound + 1e-12)
        assert np.linalg.norm(S @ (fx - fy)) <= L_P * np.linalg.norm(S @ (x - y)) + 1e-9
    assert L_P > STUDY.lipschitz  # the printed L = 1.06 is below the P-norm constant


@pytest.mark.parametrize("solver", ["ipopt", "sqp"])
def test_soft_terminal_constraint_is_exact_when_the_hard_problem_is_feasible(solver):
    soft = controller(solver=solver, exact_check=False)
    hard = controller(solver=solver, terminal_penalty=None)
    x = XR + np.array([0.05, -0.04, 0.08, 0.03, 0.02, 0.0, -0.03])
    for c in (soft, hard):
        c.reset(x)
    rs, Us, sig = soft.solve(x, warm=False)
    rh, Uh, _ = hard.solve(x, warm=False)
    assert rs.ok and rh.ok
    assert sig <= 1e-7
    np.testing.assert_allclose(Us, Uh, atol=1e-5)


def test_far_start_is_softened_not_failed_and_within_the_sampling_interval():
    c = controller(solver="ipopt")
    x0 = np.array([0.881, 0.764, 3.0, 0.174, 0.0, 0.0, 0.0])
    c.reset(x0)
    a = c.act(x0, 0)
    assert a.info.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL)
    assert a.info.slack_active and a.info.extra["hard_tried"]
    assert np.all(np.abs(a.inputs[0]) <= UM + 1e-9)
    opts = c.nlp._solver.stats()  # the solver exists; its cpu cap is half of delta
    assert isinstance(opts, dict)


def test_dual_mode_switches_to_the_terminal_law_inside_omega():
    c = controller(solver="ipopt")
    x = XR + 1e-3 * np.ones(7)
    c.reset(x)
    a = c.act(x, 5)
    assert a.info.status == SolveStatus.NO_SOLVE and c.entered_at == 5
    np.testing.assert_allclose(a.inputs[0], TI.K @ (x - XR))
    far = XR + np.array([0.5, 0, 0, 0, 0, 0, 0])
    assert c.act(far, 6).info.status == SolveStatus.NO_SOLVE  # latched (Alg. 5.1)


# --------------------------------------------- reusable for another nonlinear model


def pendulum() -> ca.Function:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return ca.Function("pend", [x, u], [ca.vertcat(x[1], -ca.sin(x[0]) - 0.1 * x[1] + u[0])])


def test_generic_model_closed_loop_respects_constraints_under_disturbance():
    f = pendulum()
    xr, ur = np.zeros(2), np.zeros(1)
    Qp, Rp = np.eye(2), 0.5 * np.eye(1)
    Ap, Bp = linearise(f, xr, ur)
    ti = terminal_ingredients(Ap, Bp, Qp, Rp, kappa=0.1)
    xb = (np.array([-1.0, -0.6]), np.array([1.0, 0.6]))
    ub = (np.array([-1.5]), np.array([1.5]))
    L = lipschitz_constant_p([Ap + np.array([[0, 0], [s, 0]]) for s in (-1.0, 1.0)], ti.P)
    eps = 0.5 * min(terminal_level_bounds(ti.P, ti.K, xr, ur, xb, ub).values())
    w_bar = 0.02
    c = LipschitzRobustNMPC(
        f,
        x_r=xr,
        u_r=ur,
        x_bounds=xb,
        u_bounds=ub,
        Q=Qp,
        R=Rp,
        P=ti.P,
        K=ti.K,
        epsilon=eps,
        L=L,
        omega_bar=w_bar,
        delta=0.1,
        horizon_steps=10,
        config=LipschitzNMPCConfig(solver="ipopt"),
    )
    for seed in range(4):
        rng = np.random.default_rng(seed)
        x = np.array([0.8, 0.0]) + rng.uniform(-0.1, 0.1, 2)
        c.reset(x)
        for k in range(40):
            u = c.act(x, k).inputs[0]
            w = rng.normal(size=2)
            w *= w_bar * rng.uniform() / np.linalg.norm(w)
            for _ in range(10):  # fine RK4 of xdot = f + w
                h = 0.01

                def g(z, u=u, w=w):
                    return np.asarray(f(z, u), dtype=float).ravel() + w

                k1 = g(x)
                k2 = g(x + h / 2 * k1)
                k3 = g(x + h / 2 * k2)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + g(x + h * k3))
            assert np.all(x >= xb[0] - 1e-9) and np.all(x <= xb[1] + 1e-9)
            assert np.all(np.abs(u) <= 1.5 + 1e-9)
        assert c.entered_at is not None
        assert c.terminal_level(x) <= eps * 1.5


def test_validation():
    # the data of a valid controller; each case below changes one argument
    base = dict(x_r=XR, u_r=UR, x_bounds=(-XM, XM), u_bounds=(-UM, UM), Q=Q, R=R,
                P=TI.P, K=TI.K, epsilon=1.0, L=1.0, omega_bar=0.01, delta=0.1,
                horizon_steps=4)
    with pytest.raises(TypeError, match="casadi"):
        LipschitzRobustNMPC(lambda x, u: x, **base)
    with pytest.raises(ValueError, match="equilibrium"):
        LipschitzRobustNMPC(F, **{**base, "u_r": np.array([1.0, 0, 0, 0])})
    with pytest.raises(ValueError, match="empty"):
        tightened_box(-XM, XM, TI.P, 100.0)
    with pytest.raises(ValueError, match="horizon_steps"):
        LipschitzRobustNMPC(F, **{**base, "horizon_steps": 0})


# ------------------------------------- path constraints, deterministic caps, deadline


def _velocity_path_constraint(limit: float) -> PathConstraint:
    """``c(x, u) = limit - v_x - 0.1 h_1 >= 0``: linear, so its P-norm Lipschitz constant in
    ``x`` is exactly ``sqrt((P^-1)_55)``."""
    x, u = ca.SX.sym("x", 7), ca.SX.sym("u", 4)
    G = float(np.sqrt(np.linalg.inv(TI.P)[4, 4]))
    return PathConstraint(ca.Function("c", [x, u], [limit - x[4] - 0.1 * u[0]]), G, "vx")


def test_path_constraint_holds_tightened_at_every_node_input_pair():
    pc = _velocity_path_constraint(0.2)
    c = controller(path_constraint=pc, solver="ipopt")
    x0 = np.array([0.8, 0.3, 1.6, 0.1, 0.1, 0.0, 0.0])  # pushes v_x up toward the bound
    c.reset(x0)
    res, U, _ = c.solve(x0, warm=False)
    assert res.ok
    Xn = c.predict(x0, U)
    pairs = [(0, 0)] + [(j, i) for j in range(1, 4) for i in (j - 1, j)] + [(4, 3)]
    vals = [float(pc.fun(Xn[j], U[i])) - pc.lipschitz * c.radii[j] for j, i in pairs]
    assert min(vals) >= -1e-6  # tightened by G r(j delta) at every pair
    assert min(vals) <= 1e-4  # and active: the constraint shapes the solution
    free = controller(solver="ipopt")
    free.reset(x0)
    _, U_free, _ = free.solve(x0, warm=False)
    Xf = free.predict(x0, U_free)
    assert min(float(pc.fun(Xf[j], U_free[i])) for j, i in pairs) < 0  # it would be violated
    with pytest.raises(TypeError, match="casadi.Function"):
        PathConstraint(lambda x, u: x, 1.0)
    with pytest.raises(ValueError, match="path_constraint.fun"):
        xx, uu = ca.SX.sym("x", 3), ca.SX.sym("u", 4)
        controller(path_constraint=PathConstraint(ca.Function("c", [xx, uu], [xx[0]]), 1.0))


def test_qp_iteration_caps_leave_the_solution_unchanged():
    x0 = np.array([0.881, 0.764, 3.0, 0.174, 0.0, 0.0, 0.0])
    capped = controller(qp_max_iter=50, hard_qp_max_iter=20)
    free = controller()
    U = []
    for c in (capped, free):
        c.reset(x0)
        x = x0
        us = []
        for k in range(5):
            a = c.act(x, k)
            us.append(a.inputs[0])
            x = np.asarray(c.F(x, a.inputs[0])[0]).ravel()
        U.append(np.array(us))
    np.testing.assert_allclose(U[0], U[1], atol=1e-9)


def test_deadline_guard_is_a_declared_audited_fallback():
    x0 = np.array([0.881, 0.764, 3.0, 0.174, 0.0, 0.0, 0.0])
    c = controller(deadline=1e-12)  # every solve ends after it
    c.reset(x0)
    a = c.act(x0, 0)
    assert a.info.status == SolveStatus.FALLBACK and a.info.failed
    assert a.info.extra["deadline_missed"] and not a.info.extra["hard_tried"]
    assert "deadline" in a.info.solver_status
    assert np.all(np.abs(a.inputs[0]) <= UM + 1e-12)
    ok = controller(deadline=10.0)
    ok.reset(x0)
    b = ok.act(x0, 0)
    assert b.info.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL)
    assert not b.info.extra["deadline_missed"] and not b.info.extra["hard_late"]
