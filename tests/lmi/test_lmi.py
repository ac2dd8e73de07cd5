"""Tests of ampc.lmi: LQR, Lyapunov cost, Lemma 3.2 LMI, quadratic stability, robust gain."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.errors import InfeasibleProblemError
from ampc.lmi import (
    augmented_dynamics,
    augmented_stage_cost,
    common_lyapunov_matrix,
    lqr,
    lyapunov_cost,
    robust_cost_matrix,
    robust_state_feedback,
    shift_matrices,
    spectral_radius,
    terminal_cost_matrix,
)
from ampc.models.examples import ch3_linear_example

# Thesis Section 3.5 example (one source of the data: ampc.models.examples).
_EX = ch3_linear_example()
A0, (A1, A2) = _EX.system.A0, _EX.system.A_list
B0, (B1, B2) = _EX.system.B0, _EX.system.B_list
K_THESIS = _EX.K
THETA_STAR = _EX.theta_true


def ab(theta):
    return A0 + A1 * theta[0] + A2 * theta[1], B0 + B1 * theta[0] + B2 * theta[1]


def circumscribed_polygon(m):
    """Vertices of a regular m-gon containing the unit disc (edges tangent to it)."""
    r = 1.0 / np.cos(np.pi / m)
    ang = 2 * np.pi * np.arange(m) / m
    return r * np.column_stack([np.cos(ang), np.sin(ang)])


def random_schur(rng, n, rho=0.9):
    M = rng.standard_normal((n, n))
    r = spectral_radius(M)
    return M * (rho * rng.uniform(0.2, 1.0) / r) if r > 0 else M


def min_eig(M):
    return float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])


# --------------------------------------------------------------------------- lqr


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4), m=st.integers(1, 3))
def test_lqr_matches_scipy_and_satisfies_riccati(seed, n, m):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    G = rng.standard_normal((n, n))
    Q = G @ G.T + 0.1 * np.eye(n)
    H = rng.standard_normal((m, m))
    R = H @ H.T + 0.1 * np.eye(m)
    P, K = lqr(A, B, Q, R)
    np.testing.assert_allclose(P, scipy.linalg.solve_discrete_are(A, B, Q, R), rtol=1e-8, atol=1e-8)
    # Riccati identity P = A'PA - A'PB (R + B'PB)^{-1} B'PA + Q, and K = -(R+B'PB)^{-1}B'PA.
    S = R + B.T @ P @ B
    rhs = A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A) + Q
    np.testing.assert_allclose(P, rhs, rtol=1e-7, atol=1e-7 * max(1, np.abs(P).max()))
    np.testing.assert_allclose(K, -np.linalg.solve(S, B.T @ P @ A), rtol=1e-9, atol=1e-9)
    assert spectral_radius(A + B @ K) < 1.0
    # P is also the closed-loop cost matrix of Q + K'RK.
    np.testing.assert_allclose(
        lyapunov_cost(A + B @ K, Q + K.T @ R @ K), P, rtol=1e-6, atol=1e-6 * np.abs(P).max()
    )


def test_lqr_errors():
    A, B, Q, R = np.eye(2), np.ones((2, 1)), np.eye(2), np.eye(1)
    with pytest.raises(ValueError, match="B"):
        lqr(A, np.ones((3, 1)), Q, R)
    with pytest.raises(ValueError, match="R"):
        lqr(A, B, Q, -np.eye(1))
    with pytest.raises(ValueError, match="Q"):
        lqr(A, B, -np.eye(2), R)
    with pytest.raises(ValueError, match="NaN"):
        lqr(np.array([[np.nan, 0], [0, 1]]), B, Q, R)
    with pytest.raises(ValueError, match="square"):
        lqr(np.ones((2, 3)), B, Q, R)
    with pytest.raises(ValueError, match="symmetric"):
        lqr(A, B, np.array([[1.0, 0.5], [0.0, 1.0]]), R)
    with pytest.raises(ValueError):  # unstabilisable: unstable mode not reachable
        lqr(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), Q, R)


# --------------------------------------------------------------------------- lyapunov_cost


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 5))
def test_lyapunov_cost_equation_and_series(seed, n):
    rng = np.random.default_rng(seed)
    A = random_schur(rng, n)
    G = rng.standard_normal((n, n))
    Qb = G @ G.T
    W = lyapunov_cost(A, Qb)
    np.testing.assert_allclose(A.T @ W @ A - W + Qb, 0, atol=1e-8 * max(1, np.abs(W).max()))
    x = rng.standard_normal(n)
    series, xi = 0.0, x.copy()
    for _ in range(600):
        series += xi @ Qb @ xi
        xi = A @ xi
    assert x @ W @ x == pytest.approx(series, rel=1e-6, abs=1e-9)


def test_lyapunov_cost_errors():
    with pytest.raises(ValueError, match="Schur"):
        lyapunov_cost(np.diag([1.0, 0.5]), np.eye(2))
    with pytest.raises(ValueError, match="Qbar"):
        lyapunov_cost(0.5 * np.eye(2), np.eye(3))
    with pytest.raises(ValueError, match="Qbar"):
        lyapunov_cost(0.5 * np.eye(2), -np.eye(2))
    with pytest.raises(ValueError, match="NaN"):
        lyapunov_cost(np.array([[0.5, np.inf], [0, 0.5]]), np.eye(2))


# --------------------------------------------------------------------------- Section 3.4.3


def test_shift_matrices_and_augmented_cost_reproduce_stage_cost():
    rng = np.random.default_rng(0)
    N, m, n = 4, 2, 3
    E, T = shift_matrices(N, m)
    v = rng.standard_normal(N * m)
    np.testing.assert_array_equal(E @ v, v[:m])
    np.testing.assert_array_equal(T @ v, np.concatenate([v[m:], np.zeros(m)]))
    A = random_schur(rng, n)
    B = rng.standard_normal((n, m))
    K = 0.1 * rng.standard_normal((m, n))
    Q, R = np.eye(n), 2.0 * np.eye(m)
    Psi = augmented_dynamics(A, B, K, N)
    Qbar = augmented_stage_cost(Q, R, K, N)
    z = rng.standard_normal(n)
    xi = np.concatenate([z, v])
    # One step of Psi is the closed loop u = K z + v_0, and xi' Qbar xi is the stage cost.
    u = K @ z + v[:m]
    np.testing.assert_allclose(Psi @ xi, np.concatenate([A @ z + B @ u, T @ v]))
    assert xi @ Qbar @ xi == pytest.approx(z @ Q @ z + u @ R @ u)
    # Cost of the whole prediction equals the Lyapunov cost of Psi (eq. (3.21)).
    W = lyapunov_cost(Psi, Qbar)
    total, zz = 0.0, z.copy()
    for i in range(400):
        ui = K @ zz + (v[i * m : (i + 1) * m] if i < N else 0.0)
        total += zz @ Q @ zz + ui @ R @ ui
        zz = A @ zz + B @ ui
    assert xi @ W @ xi == pytest.approx(total, rel=1e-8)


def test_shift_matrices_errors():
    with pytest.raises(ValueError, match="N"):
        shift_matrices(0, 1)
    with pytest.raises(ValueError, match="nu"):
        shift_matrices(2, 1.5)
    with pytest.raises(ValueError, match="K"):
        augmented_dynamics(np.eye(2), np.ones((2, 1)), np.ones((2, 2)), 3)


# --------------------------------------------------------------------------- Lemma 3.2


def thesis_vertices_psi(K, N, m_gon=4):
    return [augmented_dynamics(*ab(t), K, N) for t in circumscribed_polygon(m_gon)]


def test_lemma32_single_vertex_is_lyapunov_solution():
    K = K_THESIS
    N = 3
    Psi = augmented_dynamics(*ab((-0.2, 0.5)), K, N)
    Qbar = augmented_stage_cost(np.eye(2), np.eye(1), K, N)
    res = robust_cost_matrix([Psi], Qbar, margin=0.0)
    W_lyap = lyapunov_cost(Psi, Qbar)
    np.testing.assert_allclose(res.W, W_lyap, rtol=1e-5, atol=1e-5 * np.abs(W_lyap).max())
    assert res.objective == pytest.approx(np.trace(W_lyap), rel=1e-6)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 3), nv=st.integers(1, 4))
def test_lemma32_solution_satisfies_every_vertex_inequality(seed, n, nv):
    rng = np.random.default_rng(seed)
    base = random_schur(rng, n, 0.5)
    mats = [base + 0.15 * random_schur(rng, n, 1.0) for _ in range(nv)]
    G = rng.standard_normal((n, n))
    Qbar = G @ G.T + 0.01 * np.eye(n)
    try:
        res = robust_cost_matrix(mats, Qbar)
    except (InfeasibleProblemError, ValueError):
        # A random family need not admit a common W (or may contain a non-Schur vertex):
        # then no quadratic Lyapunov function exists; verify that this is indeed the case.
        with pytest.raises((InfeasibleProblemError, ValueError)):
            common_lyapunov_matrix(mats)
        return
    for M in mats:
        assert min_eig(res.W - M.T @ res.W @ M - Qbar) >= -1e-7
    assert min_eig(res.W) > 0
    assert res.min_slack >= -1e-7
    # W bounds every vertex's own Lyapunov cost (the Lemma's J_k >= Jbar_k).
    for M in mats:
        assert min_eig(res.W - lyapunov_cost(M, Qbar)) >= -1e-6 * np.abs(res.W).max()


def test_lemma32_thesis_example_and_recursive_update():
    N = 3
    Qbar = augmented_stage_cost(np.eye(2), np.eye(1), K_THESIS, N)
    big = thesis_vertices_psi(K_THESIS, N, 8)
    res0 = robust_cost_matrix(big, Qbar)
    for M in big:
        assert min_eig(res0.W - M.T @ res0.W @ M - Qbar) >= -1e-7
    # A shrunken parameter set (scaled polygon around theta* = (-0.2, 0.5)).
    theta_star = np.array([-0.2, 0.5])
    small_thetas = theta_star + 0.3 * (circumscribed_polygon(8) - theta_star)
    small = [augmented_dynamics(*ab(t), K_THESIS, N) for t in small_thetas]
    res1 = robust_cost_matrix(small, Qbar, W_prev=res0.W)
    for M in small:
        assert min_eig(res1.W - M.T @ res1.W @ M - Qbar) >= -1e-7
    assert min_eig(res0.W - res1.W) >= -1e-7
    assert res1.min_slack_prev is not None and res1.min_slack_prev >= -1e-7
    assert res1.objective <= res0.objective + 1e-6
    # The bound holds at sampled parameters inside the small polygon (vertex argument).
    rng = np.random.default_rng(1)
    for _ in range(20):
        w = rng.dirichlet(np.ones(len(small_thetas)))
        M = augmented_dynamics(*ab(w @ small_thetas), K_THESIS, N)
        assert min_eig(res1.W - M.T @ res1.W @ M - Qbar) >= -1e-7


def test_lemma32_infeasible_and_bad_input():
    # Both vertices Schur, but their hull is not quadratically stable.
    M1 = np.array([[0.0, 2.0], [0.0, 0.0]])
    M2 = M1.T
    with pytest.raises(InfeasibleProblemError, match="status"):
        robust_cost_matrix([M1, M2], np.eye(2))
    # W <= W_prev impossible when W_prev is smaller than the Lyapunov solution.
    A = 0.9 * np.eye(2)
    with pytest.raises(InfeasibleProblemError):
        robust_cost_matrix([A], np.eye(2), W_prev=np.eye(2))
    with pytest.raises(ValueError, match="Schur"):
        robust_cost_matrix([np.eye(2)], np.eye(2))
    with pytest.raises(ValueError, match="Psi\\[1\\]"):
        robust_cost_matrix([0.5 * np.eye(2), 0.5 * np.eye(3)], np.eye(2))
    with pytest.raises(ValueError, match="Qbar"):
        robust_cost_matrix([0.5 * np.eye(2)], np.eye(3))
    with pytest.raises(ValueError, match="W_prev"):
        robust_cost_matrix([0.5 * np.eye(2)], np.eye(2), W_prev=-np.eye(2))
    with pytest.raises(ValueError, match="NaN"):
        robust_cost_matrix([np.full((2, 2), np.nan)], np.eye(2))
    with pytest.raises(ValueError, match="margin"):
        robust_cost_matrix([0.5 * np.eye(2)], np.eye(2), margin=-1.0)


# --------------------------------------------------------------------------- quadratic stability


def test_common_lyapunov_detects_hull_instability():
    M1 = np.array([[0.0, 2.0], [0.0, 0.0]])
    with pytest.raises(InfeasibleProblemError):
        common_lyapunov_matrix([M1, M1.T])
    mats = [np.array([[0.5, 0.2], [0.0, 0.4]]), np.array([[0.3, -0.1], [0.1, 0.6]])]
    res = common_lyapunov_matrix(mats, rate=0.9)
    for M in mats:
        assert min_eig(0.81 * res.P - M.T @ res.P @ M) >= -1e-7
    with pytest.raises(ValueError, match="rate"):
        common_lyapunov_matrix(mats, rate=1.5)


def test_thesis_gain_is_schur_on_sampled_unit_ball():
    rng = np.random.default_rng(3)
    thetas = rng.standard_normal((400, 2))
    thetas *= (rng.uniform(0, 1, 400) ** 0.5 / np.linalg.norm(thetas, axis=1))[:, None]
    thetas = np.vstack([thetas, circumscribed_polygon(64) * np.cos(np.pi / 64)])
    rhos = [spectral_radius(A + B @ K_THESIS) for A, B in (ab(t) for t in thetas)]
    assert max(rhos) < 1.0


@pytest.mark.parametrize("m_gon", [4, 8])
def test_thesis_gain_quadratically_stable_on_outer_polygon(m_gon):
    mats = [A + B @ K_THESIS for A, B in (ab(t) for t in circumscribed_polygon(m_gon))]
    res = common_lyapunov_matrix(mats)
    for M in mats:
        assert min_eig(res.P - M.T @ res.P @ M) > 0


def test_robust_state_feedback_certificate_on_thesis_example():
    pairs = [ab(t) for t in circumscribed_polygon(8)]
    Q, R = np.eye(2), np.eye(1)
    res = robust_state_feedback(pairs, Q, R)
    QK = Q + res.K.T @ R @ res.K
    for A, B in pairs:
        Phi = A + B @ res.K
        assert min_eig(res.P - Phi.T @ res.P @ Phi - QK) >= -1e-6 * np.abs(res.P).max()
    # the reported margins are those of the returned K and P
    margins = [(min_eig(res.P - F.T @ res.P @ F), min_eig(res.P - F.T @ res.P @ F - QK))
               for F in (A + B @ res.K for A, B in pairs)]
    assert res.decrease_margin == pytest.approx(min(m[0] for m in margins), abs=1e-12)
    assert res.cost_margin == pytest.approx(min(m[1] for m in margins), abs=1e-12)
    assert res.decrease_margin > 0
    x0 = np.array([8.0, 8.0])
    res_x0 = robust_state_feedback(pairs, Q, R, x0=x0, u_max=4.0)
    assert x0 @ res_x0.P @ x0 <= res_x0.gamma * (1 + 1e-6)
    QK = Q + res_x0.K.T @ R @ res_x0.K
    for A, B in pairs:
        Phi = A + B @ res_x0.K
        assert min_eig(res_x0.P - Phi.T @ res_x0.P @ Phi - QK) >= -1e-6 * np.abs(res_x0.P).max()


def test_robust_state_feedback_errors():
    pairs = [(0.5 * np.eye(2), np.ones((2, 1)))]
    with pytest.raises(ValueError, match="vertex_pairs"):
        robust_state_feedback([], np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="vertex_pairs\\[1\\]"):
        robust_state_feedback(pairs + [(np.eye(3), np.ones((3, 1)))], np.eye(2), np.eye(1))
    with pytest.raises(ValueError, match="u_max"):
        robust_state_feedback(pairs, np.eye(2), np.eye(1), u_max=1.0)
    with pytest.raises(ValueError, match="x0"):
        robust_state_feedback(pairs, np.eye(2), np.eye(1), x0=[1.0, np.nan])
    # Uncontrollable unstable mode in every vertex: infeasible.
    bad = [(np.diag([1.5, 0.5]), np.array([[0.0], [1.0]]))]
    with pytest.raises(InfeasibleProblemError):
        robust_state_feedback(bad, np.eye(2), np.eye(1))


def test_robust_state_feedback_refuses_a_solver_answer_that_is_no_certificate(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The gain is checked on the returned K and P, not on the solver's word: an answer
    that does not stabilise a vertex (here K = 0 for an unstable one, as an inaccurate
    solve could return) raises instead of being handed out."""
    import ampc.lmi as lmi_mod

    def inaccurate_solve(prob, var, what):
        for v in prob.variables():
            square = v.ndim == 2 and v.shape[0] == v.shape[1]
            v.value = np.eye(v.shape[0]) if square else np.zeros(v.shape)
        return np.eye(2)

    monkeypatch.setattr(lmi_mod, "solve_lmi", inaccurate_solve)
    unstable = [(np.diag([1.5, 0.5]), np.array([[1.0], [1.0]]))]
    with pytest.raises(InfeasibleProblemError, match="not certified stabilising"):
        robust_state_feedback(unstable, np.eye(2), np.eye(1))


def test_terminal_cost_matrix_bounds_true_cost_inside_parameter_set():
    N = 4
    Q, R = np.eye(2), np.eye(1)
    thetas = THETA_STAR + 0.2 * (circumscribed_polygon(6) - THETA_STAR)
    res = terminal_cost_matrix([ab(t) for t in thetas], K_THESIS, Q, R, N)
    Qbar = augmented_stage_cost(Q, R, K_THESIS, N)
    # Lemma 3.2: J_k >= Jbar_k, i.e. W >= W*(theta) for every theta in the polygon.
    rng = np.random.default_rng(5)
    for _ in range(15):
        theta = rng.dirichlet(np.ones(len(thetas))) @ thetas
        W_star = lyapunov_cost(augmented_dynamics(*ab(theta), K_THESIS, N), Qbar)
        assert min_eig(res.W - W_star) >= -1e-7
    with pytest.raises(ValueError, match="vertex_pairs"):
        terminal_cost_matrix([], K_THESIS, Q, R, N)
