"""Tests of the nominal MPCs (2.12): :class:`LinearMPC` (ParametricQP) and :class:`NonlinearMPC`."""

from __future__ import annotations

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

from ampc.control import LinearMPC, NonlinearMPC, SolveStatus, dare_terminal, halfspaces
from ampc.control.ocp import QP_SOLVERS
from ampc.models import (
    AffineNonlinearSystem,
    LinearParametricPlant,
    ch3_linear_example,
    ch4_nonlinear_example,
)
from ampc.sim import ConstraintSpec, simulate


class Box:
    """Minimal box set with ``contains`` and ``lower``/``upper``."""

    def __init__(self, lo, hi):
        self.lower, self.upper = np.asarray(lo, float), np.asarray(hi, float)

    def contains(self, x, tol=1e-9):
        x = np.asarray(x, float)
        return bool(np.all(x >= self.lower - tol) and np.all(x <= self.upper + tol))


EX = ch3_linear_example()
A_STAR = EX.system.A(EX.theta_true)
B_STAR = EX.system.B(EX.theta_true)
U_TIGHT = (np.array([[1.0], [-1.0]]), np.array([1.5, 1.5]))  # |u| <= 1.5: active at x0
XF = (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 3.0))  # |x|_inf <= 3 terminal box


def cvxpy_reference(A, B, Q, R, N, P, x0, hx, hu, hf, mixed=None):
    n_x, n_u = B.shape
    X = cp.Variable((N + 1, n_x))
    U = cp.Variable((N, n_u))
    cost = sum(cp.quad_form(X[k], Q) + cp.quad_form(U[k], R) for k in range(N))
    cost += cp.quad_form(X[N], P)
    cons = [X[0] == x0]
    for k in range(N):
        cons += [X[k + 1] == A @ X[k] + B @ U[k]]
        cons += [hx[0] @ X[k] <= hx[1], hu[0] @ U[k] <= hu[1]]
        if mixed is not None:
            cons += [mixed[0] @ X[k] + mixed[1] @ U[k] <= 1]
    if hf is not None:
        cons += [hf[0] @ X[N] <= hf[1]]
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == cp.OPTIMAL
    return prob.value, U.value


@pytest.mark.parametrize("solver", QP_SOLVERS)
@pytest.mark.parametrize("x0", [[8.0, 8.0], [-5.0, 10.0], [12.0, -3.0], [0.5, 0.1]])
def test_qp_matches_cvxpy(x0, solver):
    P, _ = dare_terminal(A_STAR, B_STAR, EX.Q, EX.R)
    mpc = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, EX.N, EX.state_constraints, U_TIGHT, XF,
                    solver=solver)
    U, info = mpc.solve(np.array(x0))
    ref_cost, ref_U = cvxpy_reference(
        A_STAR, B_STAR, EX.Q, EX.R, EX.N, P, np.array(x0), EX.state_constraints, U_TIGHT, XF
    )
    assert info.status == SolveStatus.OPTIMAL
    assert info.cost == pytest.approx(ref_cost, rel=1e-4, abs=1e-4)
    np.testing.assert_allclose(U[0], ref_U[0], atol=1e-4)
    np.testing.assert_allclose(U, ref_U, atol=1e-3)


def test_qp_with_mixed_constraints_matches_cvxpy():
    F, G = EX.mixed_constraints
    P, _ = dare_terminal(A_STAR, B_STAR, EX.Q, EX.R)
    mpc = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 6, mixed_constraints=(F * 4, G * 4))
    x0 = np.array([4.0, 4.0])
    U, info = mpc.solve(x0)
    big = (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 1e3))
    ref_cost, ref_U = cvxpy_reference(
        A_STAR, B_STAR, EX.Q, EX.R, 6, P, x0, big, (np.array([[1.0]]), np.array([1e3])), None,
        mixed=(F * 4, G * 4),
    )
    assert info.cost == pytest.approx(ref_cost, rel=1e-4)
    np.testing.assert_allclose(U[0], ref_U[0], atol=1e-4)
    assert np.abs(U).max() <= 1.0 + 1e-6  # the mixed rows scaled by 4 give |u| <= 1


def test_update_model_equals_fresh_build():
    P, K = dare_terminal(A_STAR, B_STAR, EX.Q, EX.R)
    A0 = np.array([[1.0, 0.0], [0.0, 0.5]])  # zero entries that become non-zero below
    mpc = LinearMPC(A0, B_STAR, EX.Q, EX.R, 8, EX.state_constraints, U_TIGHT, XF,
                    terminal_cost=P, terminal_gain=K)
    mpc.solve(np.array([8.0, 8.0]))
    mpc.update_model(A_STAR, B_STAR)
    fresh = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 8, EX.state_constraints, U_TIGHT, XF,
                      terminal_cost=P, terminal_gain=K)
    for x0 in ([8.0, 8.0], [-3.0, 6.0]):
        U1, i1 = mpc.solve(np.array(x0))
        U2, i2 = fresh.solve(np.array(x0))
        assert i1.cost == pytest.approx(i2.cost, rel=1e-6)
        np.testing.assert_allclose(U1, U2, atol=1e-5)
    np.testing.assert_array_equal(mpc.A_model, A_STAR)
    with pytest.raises(ValueError, match="A"):
        mpc.update_model(np.eye(3), B_STAR)


def test_closed_loop_ch3_at_theta_star_respects_constraints():
    plant = LinearParametricPlant(EX.system, EX.theta_true)
    mpc = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, EX.N, EX.state_constraints, U_TIGHT, XF)
    cons = ConstraintSpec(state=Box(-EX.x_max, EX.x_max), input=Box([-1.5], [1.5]), tol=1e-6)
    res = simulate(plant, mpc, EX.x0, 40, constraints=cons, weights=(EX.Q, EX.R))
    assert res.audit.constraint_violations == 0
    assert res.audit.solver_failures == 0
    assert np.all(res.solver_status == SolveStatus.OPTIMAL)
    assert np.max(np.abs(res.input)) <= 1.5 + 1e-6
    assert np.max(np.abs(res.input)) >= 1.5 - 1e-6  # the input bound is active
    # nominal model = plant: the optimal cost is a Lyapunov function (decreasing)
    assert np.all(np.diff(res.cost) <= 1e-6)
    assert np.linalg.norm(res.state[-1]) < 1e-3
    # predicted first step equals the realised one (no model mismatch)
    np.testing.assert_allclose(res.infos[0].extra["x_pred"][1], res.state[1], atol=1e-6)


def test_infeasible_initial_state_gives_fallback_and_is_audited():
    # N = 2 from x0 = [8, 8] with |u| <= 1.5 cannot reach the terminal box |x| <= 3
    mpc = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 2, EX.state_constraints, U_TIGHT, XF)
    _, info = mpc.solve(EX.x0)
    assert info.status == SolveStatus.FAILED and info.failed
    assert "infeasible" in info.solver_status
    plant = LinearParametricPlant(EX.system, EX.theta_true)
    cons = ConstraintSpec(state=Box(-EX.x_max, EX.x_max), input=Box([-1.5], [1.5]))
    res = simulate(plant, mpc, EX.x0, 15, constraints=cons)
    assert res.audit.solver_failures >= 1
    assert res.audit.solver_failures == sum(i.failed for i in res.infos)
    first = res.infos[0]
    assert first.status == SolveStatus.FALLBACK and first.fallback == "terminal_law"
    # the terminal law is saturated to the input box: no input violation
    assert res.audit.constraint_violations == 0
    # once inside the feasible region the MPC solves again
    assert res.infos[-1].status == SolveStatus.OPTIMAL


def test_fallback_uses_shifted_previous_plan_then_terminal_law():
    mpc = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 3, EX.state_constraints, U_TIGHT)
    mpc.reset(EX.x0)
    a0 = mpc.act(np.array([1.0, 1.0]), 0)
    plan = a0.info.extra["u_pred"]
    outside = np.array([30.0, 0.0])  # violates |x| <= 17 at l = 0: infeasible
    a1 = mpc.act(outside, 1)
    a2 = mpc.act(outside, 2)
    a3 = mpc.act(outside, 3)
    assert [a.info.fallback for a in (a1, a2, a3)] == [
        "shifted_previous", "shifted_previous", "terminal_law"
    ]
    np.testing.assert_allclose(a1.inputs[0], plan[1])
    np.testing.assert_allclose(a2.inputs[0], plan[2])
    np.testing.assert_allclose(a3.inputs[0], np.clip(mpc.K @ outside, -1.5, 1.5))
    assert all(a.info.status == SolveStatus.FALLBACK for a in (a1, a2, a3))


def test_audit_counts_inputs_outside_the_audited_set():
    # the controller is allowed |u| <= 4, the audit checks |u| <= 1.5: violations counted
    mpc = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, EX.N, EX.state_constraints,
                    EX.input_constraints)
    plant = LinearParametricPlant(EX.system, EX.theta_true)
    cons = ConstraintSpec(input=Box([-1.5], [1.5]))
    res = simulate(plant, mpc, EX.x0, 5, constraints=cons)
    expected = int(np.sum(np.abs(res.input[:, 0]) > 1.5 + cons.tol))
    assert expected >= 1
    assert res.audit.constraint_violations == expected


def test_linear_mpc_validation():
    with pytest.raises(ValueError, match="A must be square"):
        LinearMPC(np.ones((2, 3)), B_STAR, EX.Q, EX.R, 5)
    with pytest.raises(ValueError, match="B must have 2 rows"):
        LinearMPC(A_STAR, np.ones((3, 1)), EX.Q, EX.R, 5)
    with pytest.raises(ValueError, match="Q must have shape"):
        LinearMPC(A_STAR, B_STAR, np.eye(3), EX.R, 5)
    with pytest.raises(ValueError, match="R must be positive definite"):
        LinearMPC(A_STAR, B_STAR, EX.Q, np.zeros((1, 1)), 5)
    with pytest.raises(ValueError, match="N must be"):
        LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 0)
    with pytest.raises(ValueError, match="state_constraints"):
        LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 5, (np.ones((2, 3)), np.ones(2)))
    with pytest.raises(ValueError, match="non-finite"):
        LinearMPC(A_STAR * np.nan, B_STAR, EX.Q, EX.R, 5)
    with pytest.raises(ValueError, match="solver"):
        LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 5, solver="gurobi")
    with pytest.raises(ValueError, match="mixed_constraints"):
        LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 5, mixed_constraints=(np.ones((2, 2)),
                                                                     np.ones((3, 1))))
    mpc = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 5)
    with pytest.raises(ValueError, match="x must have shape"):
        mpc.act(np.ones(3), 0)
    with pytest.raises(ValueError, match="non-finite"):
        mpc.act(np.array([np.nan, 0.0]), 0)


def test_halfspaces_accepts_polytope_and_box_objects():
    class Poly:
        A = np.eye(2)
        b = np.ones(2)

    H, h = halfspaces("s", Poly(), 2)
    np.testing.assert_array_equal(H, np.eye(2))
    H, h = halfspaces("s", Box([-1, -np.inf], [2, 3]), 2)
    assert H.shape == (3, 2) and sorted(h) == [1.0, 2.0, 3.0]
    with pytest.raises(TypeError, match="s must be"):
        halfspaces("s", object(), 2)


# ------------------------------------------------------------------------------ NMPC


def test_nmpc_on_linear_model_equals_linear_mpc_along_closed_loop():
    P, K = dare_terminal(A_STAR, B_STAR, EX.Q, EX.R)
    lin = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, EX.N, EX.state_constraints, U_TIGHT, XF)
    nl = NonlinearMPC(
        AffineNonlinearSystem.from_linear(A_STAR, B_STAR), EX.Q, EX.R, EX.N, P,
        EX.state_constraints, U_TIGHT, terminal_set=XF, terminal_gain=K,
    )
    plant = LinearParametricPlant(EX.system, EX.theta_true)
    res_l = simulate(plant, lin, EX.x0, 12)
    res_n = simulate(plant, nl, EX.x0, 12)
    assert np.all(res_n.solver_status == SolveStatus.OPTIMAL)
    np.testing.assert_allclose(res_n.input, res_l.input, atol=1e-4)
    np.testing.assert_allclose(res_n.cost, res_l.cost, rtol=1e-4, atol=1e-6)
    # warm starts after the first decision need fewer IPOPT iterations than the cold one
    iters = [i.extra["iterations"] for i in res_n.infos]
    assert max(iters[1:]) < iters[0]


def test_nmpc_casadi_function_model_and_parameter():
    # the same linear model given as F(x, u, p) with x+ = A x + B u + p
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    F = ca.Function("F", [x, u, p], [ca.mtimes(ca.DM(A_STAR), x) + ca.mtimes(ca.DM(B_STAR), u) + p])
    P, _ = dare_terminal(A_STAR, B_STAR, EX.Q, EX.R)
    nl = NonlinearMPC(F, EX.Q, EX.R, 5, P, input_constraints=U_TIGHT)
    assert nl.n_p == 2
    U0, i0 = nl.solve(np.array([1.0, 1.0]))
    U1, i1 = nl.solve(np.array([1.0, 1.0]), p=np.array([0.5, 0.0]))
    assert i0.status == i1.status == SolveStatus.OPTIMAL
    assert not np.allclose(U0, U1)
    lin = LinearMPC(A_STAR, B_STAR, EX.Q, EX.R, 5, input_constraints=U_TIGHT)
    Ul, _ = lin.solve(np.array([1.0, 1.0]))
    np.testing.assert_allclose(U0, Ul, atol=1e-5)


def test_nmpc_ch4_terminal_ellipsoid_and_bounds_hold():
    ex = ch4_nonlinear_example()
    u_box = (np.array([[1.0], [-1.0]]), np.array([1.5, 1.5]))
    x_box = (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 5.0))
    nl = NonlinearMPC(ex.system, ex.Q, ex.R, ex.N, ex.P, x_box, u_box, ex.c_f,
                      terminal_gain=ex.K_f)
    x0 = np.array([0.5, -0.3])
    U, info = nl.solve(x0)
    assert info.status == SolveStatus.OPTIMAL
    Xp = info.extra["x_pred"]
    assert Xp[-1] @ ex.P @ Xp[-1] <= ex.c_f + 1e-6
    assert np.max(np.abs(U)) <= 1.5 + 1e-6
    # the predicted trajectory obeys the model (multiple-shooting defects closed)
    for k in range(ex.N):
        np.testing.assert_allclose(Xp[k + 1], ex.system.step(Xp[k], U[k]), atol=1e-6)
    # estimate-driven prediction parameter: a different v_hat changes the plan
    from ampc.estimation import ParameterEstimate

    nl.reset(x0)
    a = nl.act(x0, 0, ParameterEstimate(np.array([0.3, -0.3])))
    assert a.info.status == SolveStatus.OPTIMAL
    assert not np.allclose(a.inputs[0], U[0], atol=1e-6)


def test_nmpc_infeasible_gives_fallback():
    ex = ch4_nonlinear_example()
    u_box = (np.array([[1.0], [-1.0]]), np.array([1.5, 1.5]))
    x_box = (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 5.0))
    nl = NonlinearMPC(ex.system, ex.Q, ex.R, 2, ex.P, x_box, u_box, ex.c_f, terminal_gain=ex.K_f)
    nl.reset(ex.x0)
    a = nl.act(np.array([4.0, 4.0]), 0)  # 2 steps cannot reach x'Px <= 2.171 from [4, 4]
    assert a.info.status == SolveStatus.FALLBACK
    assert a.info.fallback == "terminal_law"
    assert np.all(np.abs(a.inputs) <= 1.5)


def test_nmpc_validation():
    P, _ = dare_terminal(A_STAR, B_STAR, EX.Q, EX.R)
    model = AffineNonlinearSystem.from_linear(A_STAR, B_STAR)
    with pytest.raises(TypeError, match="model"):
        NonlinearMPC(object(), EX.Q, EX.R, 5, P)
    with pytest.raises(ValueError, match="terminal_cost must have shape"):
        NonlinearMPC(model, EX.Q, EX.R, 5, np.eye(3))
    with pytest.raises(ValueError, match="terminal_level"):
        NonlinearMPC(model, EX.Q, EX.R, 5, P, terminal_level=-1.0)
    with pytest.raises(TypeError, match="path_constraint"):
        NonlinearMPC(model, EX.Q, EX.R, 5, P, path_constraint=lambda x, u: x)
    nl = NonlinearMPC(model, EX.Q, EX.R, 3, P)
    with pytest.raises(ValueError, match="x must have shape"):
        nl.act(np.ones(1), 0)


def test_nmpc_refuses_unknown_keywords():
    P, _ = dare_terminal(A_STAR, B_STAR, EX.Q, EX.R)
    model = AffineNonlinearSystem.from_linear(A_STAR, B_STAR)
    with pytest.raises(TypeError, match="unexpected keyword argument 'input_bounds'"):
        NonlinearMPC(model, EX.Q, EX.R, 4, P, input_bounds=U_TIGHT)


def test_nmpc_tracks_a_constant_reference_given_as_states():
    """A reference array (T, n_x): the linear model is steered to a set point."""
    P, K = dare_terminal(A_STAR, B_STAR, EX.Q, EX.R)
    u_s = np.array([1.0])  # the set point is the equilibrium x = A x + B u_s
    target = np.linalg.solve(np.eye(2) - A_STAR, B_STAR @ u_s)
    ref = lambda k: (np.tile(target, (7, 1)), np.tile(u_s, (6, 1)))  # noqa: E731
    nl = NonlinearMPC(AffineNonlinearSystem.from_linear(A_STAR, B_STAR), EX.Q, EX.R, 6, P,
                      terminal_gain=K, reference=ref, solver="sqp")
    plant = LinearParametricPlant(EX.system, EX.theta_true)
    res = simulate(plant, nl, np.array([-2.0, 3.0]), 40)
    np.testing.assert_allclose(res.state[-1], target, atol=1e-6)
    arr = NonlinearMPC(AffineNonlinearSystem.from_linear(A_STAR, B_STAR), EX.Q, EX.R, 6, P,
                       reference=np.tile(target, (3, 1)))
    xr, ur = arr.reference_window(10)  # beyond the array: its last row is held
    np.testing.assert_array_equal(xr, np.tile(target, (7, 1)))
    assert np.all(ur == 0)
    with pytest.raises(ValueError, match="reference"):
        NonlinearMPC(AffineNonlinearSystem.from_linear(A_STAR, B_STAR), EX.Q, EX.R, 6, P,
                     reference=np.ones((3, 5)))
