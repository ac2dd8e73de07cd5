"""Tests of the parametric QP layer :mod:`ampc.control.ocp.qp`."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.control.base import SolveStatus
from ampc.control.ocp import DEFAULT_QP_SOLVER, QP_SOLVERS, ParametricQP, primal_residual


def random_qp(seed: int, n: int = 8, m: int = 12, psd: bool = False):
    """A feasible random QP ``l <= Az <= u`` with equalities, one-sided and free rows."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n if not psd else n // 2))
    P = M @ M.T + (0.0 if psd else 0.1) * np.eye(n)
    q = rng.standard_normal(n)
    A = sp.random(m, n, density=0.4, random_state=seed, format="csc") + sp.eye(m, n)
    z_feas = rng.standard_normal(n)
    Az = A @ z_feas
    l = Az - rng.random(m)
    u = Az + rng.random(m)
    l[0] = u[0] = Az[0]  # an equality
    l[3] = -np.inf
    u[5] = np.inf
    if psd:  # keep a PSD problem bounded: box every variable through the rows of A
        A = sp.vstack([A, sp.eye(n)], format="csc")
        l = np.concatenate([l, np.full(n, -5.0) + np.minimum(z_feas, 0)])
        u = np.concatenate([u, np.full(n, 5.0) + np.maximum(z_feas, 0)])
    return sp.csc_matrix(P), q, sp.csc_matrix(A), l, u


def cvxpy_solution(P, q, A, l, u):
    z = cp.Variable(P.shape[0])
    Ad = A.toarray()
    fin_u, fin_l = np.isfinite(u), np.isfinite(l)
    cons = [Ad[fin_u] @ z <= u[fin_u], Ad[fin_l] @ z >= l[fin_l]]
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(P.toarray())) + q @ z),
                      cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    assert prob.status == cp.OPTIMAL
    return z.value, prob.value


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), psd=st.booleans())
def test_every_backend_agrees_with_cvxpy_on_random_qps(seed: int, psd: bool) -> None:
    P, q, A, l, u = random_qp(seed, psd=psd)
    z_ref, f_ref = cvxpy_solution(P, q, A, l, u)
    for solver in QP_SOLVERS:
        sol = ParametricQP(P, q, A, l, u, solver=solver).solve()
        assert sol.ok, (solver, sol.solver_status, sol.primal_residual)
        assert sol.primal_residual <= 1e-7
        assert sol.objective == pytest.approx(f_ref, rel=1e-6, abs=1e-6), solver
        if not psd:  # strictly convex: the minimiser is unique
            np.testing.assert_allclose(sol.z, z_ref, atol=1e-5, err_msg=solver)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_duals_follow_the_osqp_convention(solver: str) -> None:
    """Stationarity ``Pz + q + A'y = 0`` and sign: y > 0 at an active upper bound."""
    P, q, A, l, u = random_qp(3)
    sol = ParametricQP(P, q, A, l, u, solver=solver).solve()
    assert np.max(np.abs(P @ sol.z + q + A.T @ sol.y)) <= 1e-6
    Az = A @ sol.z
    up = np.isclose(Az, u, atol=1e-7) & (l < u)
    lo = np.isclose(Az, l, atol=1e-7) & (l < u)
    assert np.all(sol.y[up] >= -1e-7) and np.all(sol.y[lo] <= 1e-7)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_named_parameter_updates_equal_a_fresh_build(solver: str) -> None:
    P, q, A, l, u = random_qp(7)
    qp = ParametricQP(P, q, A, l, u, solver=solver)
    qp.solve()
    A_coo = A.tocoo()
    entries = (A_coo.row[:3], A_coo.col[:3])
    qp.add_parameter("x0", "bounds", [0])
    qp.add_parameter("upper", "u", [1, 2])
    qp.add_parameter("cost", "q", [0, 4])
    qp.add_parameter("model", "A", entries)
    qp.add_parameter("weight", "P", ([1, 0], [1, 0]))
    assert qp.parameters == ("x0", "upper", "cost", "model", "weight")
    new = {"x0": [0.1], "upper": u[1:3] + 0.5, "cost": [1.0, -2.0],
           "model": A_coo.data[:3] * 1.1, "weight": [P[1, 1] + 1.0, P[0, 0] + 2.0]}
    qp.set_parameters(**new)
    sol = qp.solve()
    A2 = A.tolil()
    for i, j, v in zip(*entries, new["model"], strict=True):
        A2[i, j] = v
    P2 = P.tolil()
    P2[1, 1], P2[0, 0] = new["weight"]
    l2, u2, q2 = l.copy(), u.copy(), q.copy()
    l2[0] = u2[0] = 0.1
    u2[1:3] = new["upper"]
    q2[[0, 4]] = new["cost"]
    fresh = ParametricQP(sp.csc_matrix(P2), q2, sp.csc_matrix(A2), l2, u2, solver=solver).solve()
    assert sol.ok and fresh.ok
    np.testing.assert_allclose(sol.z, fresh.z, atol=1e-6)
    assert sol.objective == pytest.approx(fresh.objective, rel=1e-8, abs=1e-8)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_changing_which_rows_are_equalities_is_handled(solver: str) -> None:
    P, q, A, l, u = random_qp(11)
    qp = ParametricQP(P, q, A, l, u, solver=solver)
    assert qp.solve().ok
    l2, u2 = l.copy(), u.copy()
    l2[0] = u2[0] - 0.5  # the equality becomes an inequality ...
    mid = 0.5 * (l[2] + u[2])
    l2[2] = u2[2] = mid  # ... and an inequality an equality
    qp.update(l=l2, u=u2)
    sol = qp.solve()
    ref = ParametricQP(P, q, A, l2, u2, solver="clarabel").solve()
    assert sol.ok and ref.ok
    np.testing.assert_allclose(sol.z, ref.z, atol=1e-6)


def test_residual_is_recomputed_not_taken_from_the_backend() -> None:
    """A loose OSQP run says "solved" but its point violates the rows: not optimal."""
    P, q, A, l, u = random_qp(5, n=20, m=30)
    loose = {"eps_abs": 1e-2, "eps_rel": 1e-2, "polishing": False}
    sol = ParametricQP(P, q, A, l, u, solver="osqp", settings=loose).solve()
    assert sol.solver_status == "solved"
    assert sol.primal_residual == pytest.approx(primal_residual(A, sol.z, l, u))
    assert sol.primal_residual > 1e-7
    assert sol.status == SolveStatus.FAILED and not sol.ok


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_infeasible_qp_is_a_failure(solver: str) -> None:
    P = sp.eye(2, format="csc")
    A = sp.csc_matrix(np.array([[1.0, 0.0], [1.0, 0.0]]))
    sol = ParametricQP(P, np.zeros(2), A, [1.0, -np.inf], [np.inf, 0.0], solver=solver).solve()
    assert not sol.ok and sol.status != SolveStatus.OPTIMAL


def test_bad_inputs_raise_clear_errors() -> None:
    P, q, A, l, u = random_qp(1)
    with pytest.raises(ValueError, match="solver"):
        ParametricQP(P, q, A, l, u, solver="gurobi")
    l_bad = l.copy()
    l_bad[1] = u[1] + 1.0
    with pytest.raises(ValueError, match="l > u"):
        ParametricQP(P, q, A, l_bad, u)
    with pytest.raises(ValueError, match="semidefinite"):
        ParametricQP(-P, q, A, l, u)
    with pytest.raises(ValueError, match="shape"):
        ParametricQP(P, q, A[:, :3], l, u)
    with pytest.raises(ValueError, match="non-finite"):
        ParametricQP(P, q * np.nan, A, l, u)
    with pytest.raises(ValueError, match="non-finite"):
        ParametricQP(P, q, A, np.full_like(l, np.inf), u)
    qp = ParametricQP(P, q, A, l, u)
    qp.add_parameter("x0", "bounds", [0, 1])
    with pytest.raises(KeyError, match="unknown parameter 'y0'"):
        qp.set_parameters(y0=[1.0, 2.0])
    with pytest.raises(ValueError, match="shape"):
        qp.set_parameters(x0=[1.0])
    with pytest.raises(ValueError, match="non-finite"):
        qp.set_parameters(x0=[np.nan, 1.0])
    with pytest.raises(ValueError, match="already declared"):
        qp.add_parameter("x0", "q", [0])
    empty = np.argwhere(A.toarray() == 0)[0]
    with pytest.raises(ValueError, match="sparsity pattern"):
        qp.add_parameter("a", "A", ([empty[0]], [empty[1]]))
    with pytest.raises(ValueError, match="target"):
        qp.add_parameter("b", "c", [0])
    with pytest.raises(ValueError, match="sparsity pattern"):
        qp.update(A=sp.eye(A.shape[0], A.shape[1], format="csc"))


def test_default_solver_is_a_known_backend() -> None:
    assert DEFAULT_QP_SOLVER in QP_SOLVERS
