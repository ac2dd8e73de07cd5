"""Tests of :mod:`ampc.models.linear` and the Ch.3 example data (Sec. 3.5)."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from ampc.models import LazySequence, LinearParametricPlant, LinearParametricSystem
from ampc.models.examples import ch3_linear_example
from ampc.sim.uncertainty import DriftingParameter, UniformBall, VertexSwitching

EX = ch3_linear_example()
SYS = EX.system


def test_affine_parameter_dependence_eq_3_1():
    th = np.array([0.3, -0.7])
    A1, A2 = SYS.A_list
    B1, B2 = SYS.B_list
    np.testing.assert_allclose(SYS.A(th), SYS.A0 + 0.3 * A1 - 0.7 * A2)
    np.testing.assert_allclose(SYS.B(th), SYS.B0 + 0.3 * B1 - 0.7 * B2)
    np.testing.assert_allclose(A2, -A1)
    np.testing.assert_allclose(B2, -1.5 * B1)
    x, u, w = np.array([1.0, -2.0]), np.array([0.5]), np.array([0.01, 0.02])
    np.testing.assert_allclose(SYS.step(x, u, th, w), SYS.A(th) @ x + SYS.B(th) @ u + w)


def test_regressor_gives_linear_in_theta_form():
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u, th = rng.normal(size=2), rng.normal(size=1), rng.normal(size=2)
        lhs = SYS.step(x, u, th)
        rhs = SYS.A0 @ x + SYS.B0 @ u + SYS.regressor(x, u) @ th
        np.testing.assert_allclose(lhs, rhs, atol=1e-12)


def test_vertex_matrices_stack_the_vertices():
    V = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]])
    As, Bs = SYS.vertex_matrices(V)
    assert As.shape == (3, 2, 2) and Bs.shape == (3, 2, 1)
    for j in range(3):
        np.testing.assert_allclose(As[j], SYS.A(V[j]))
        np.testing.assert_allclose(Bs[j], SYS.B(V[j]))
    with pytest.raises(ValueError, match="theta_vertices"):
        SYS.vertex_matrices(np.ones((3, 3)))


def test_certain_system_has_no_parameter():
    s = LinearParametricSystem(np.eye(2), (), np.ones((2, 1)), ())
    assert s.n_theta == 0
    np.testing.assert_allclose(s.step([1.0, 2.0], [1.0], None), [2.0, 3.0])
    plant = LinearParametricPlant(s)
    assert plant.true_parameter(0) is None


def test_system_validation():
    with pytest.raises(ValueError, match="A0 must be square"):
        LinearParametricSystem(np.ones((2, 3)), (), np.ones((2, 1)), ())
    with pytest.raises(ValueError, match="B0 must have 2 rows"):
        LinearParametricSystem(np.eye(2), (), np.ones((3, 1)), ())
    with pytest.raises(ValueError, match=r"A_list\[0\]"):
        LinearParametricSystem(np.eye(2), (np.eye(3),), np.ones((2, 1)), (np.ones((2, 1)),))
    with pytest.raises(ValueError, match="equal lengths"):
        LinearParametricSystem(np.eye(2), (np.eye(2),), np.ones((2, 1)), ())
    with pytest.raises(ValueError, match="non-finite"):
        LinearParametricSystem(np.full((2, 2), np.inf), (), np.ones((2, 1)), ())
    with pytest.raises(ValueError, match="theta"):
        SYS.A(np.ones(3))
    with pytest.raises(ValueError, match="x must"):
        SYS.step(np.ones(3), [0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="u must"):
        SYS.step(np.ones(2), [0.0, 1.0], [0.0, 0.0])


def test_plant_constant_theta_and_seeded_disturbance():
    plant = LinearParametricPlant(SYS, EX.theta_true, disturbance=UniformBall(0.1, 2))
    plant.reset(5)
    x1 = plant.step(EX.x0, np.array([1.0]), 0)
    w0 = plant.disturbance(0)
    np.testing.assert_allclose(x1, SYS.step(EX.x0, [1.0], EX.theta_true, w0))
    assert np.linalg.norm(w0) <= 0.1
    np.testing.assert_array_equal(plant.true_parameter(7), EX.theta_true)
    plant.reset(5)
    np.testing.assert_array_equal(plant.step(EX.x0, np.array([1.0]), 0), x1)
    plant.reset(6)
    assert not np.allclose(plant.step(EX.x0, np.array([1.0]), 0), x1)


def test_plant_time_varying_parameter_generators():
    drift = DriftingParameter([-0.5, -0.5], [0.5, 0.5], 0.01)
    plant = LinearParametricPlant(SYS, drift)
    plant.reset(1)
    seq = np.array([plant.true_parameter(k) for k in range(200)])
    assert np.all(np.linalg.norm(np.diff(seq, axis=0), axis=1) <= 0.01 + 1e-12)
    # query order does not matter: the same seed gives the same values
    plant.reset(1)
    late = plant.true_parameter(150)
    np.testing.assert_array_equal(late, seq[150])
    np.testing.assert_array_equal(drift.sequence(200, np.random.default_rng(
        np.random.SeedSequence(1).spawn(2)[0])), seq)
    vs = LinearParametricPlant(SYS, VertexSwitching.from_box([-0.1, -0.1], [0.1, 0.1]))
    vs.reset(0)
    assert np.allclose(np.abs(vs.true_parameter(3)), 0.1)
    given = np.array([[0.1, 0.2], [0.3, 0.4]])
    arr = LinearParametricPlant(SYS, given)
    np.testing.assert_array_equal(arr.true_parameter(1), given[1])
    with pytest.raises(IndexError):
        arr.true_parameter(2)


def test_plant_validation():
    with pytest.raises(TypeError, match="system"):
        LinearParametricPlant("sys", EX.theta_true)
    with pytest.raises(ValueError, match="theta_true is required"):
        LinearParametricPlant(SYS)
    with pytest.raises(ValueError, match="theta_true"):
        LinearParametricPlant(SYS, np.ones(3))
    with pytest.raises(ValueError, match="disturbance"):
        LinearParametricPlant(SYS, EX.theta_true, disturbance=np.ones((4, 3)))
    with pytest.raises(ValueError, match="dt"):
        LinearParametricPlant(SYS, EX.theta_true, dt=0.0)
    with pytest.raises(ValueError, match="generator has dim"):
        LazySequence("w", UniformBall(1.0, 3), 2)


def test_trajectory_helper():
    plant = LinearParametricPlant(SYS, EX.theta_true)
    X = plant.trajectory(EX.x0, np.zeros((3, 1)))
    A = SYS.A(EX.theta_true)
    np.testing.assert_allclose(X[3], np.linalg.matrix_power(A, 3) @ EX.x0)


# --------------------------------------------------------------- Sec. 3.5 data checks


def test_ch3_data_as_in_text():
    np.testing.assert_allclose(SYS.A0, [[0.42, -0.28], [0.02, 0.6]])
    np.testing.assert_allclose(SYS.B0.ravel(), [0.3, -0.4])
    np.testing.assert_allclose(SYS.B_list[0].ravel(), [0.04, -0.08])
    assert EX.N == 10 and EX.M0 == 3 and EX.gamma0 == pytest.approx(0.4266)
    np.testing.assert_allclose(EX.K, [[-0.4187, 1.1562]])
    np.testing.assert_allclose(EX.x0, [8.0, 8.0])
    F, G = EX.mixed_constraints
    # F x + G u <= 1 is the same set as |x|_inf <= 17, |u| <= 4
    for x, u, inside in [([17, -17], [4], True), ([17.1, 0], [0], False), ([0, 0], [-4.1], False)]:
        assert bool(np.all(F @ np.array(x, float) + G @ np.array(u, float) <= 1 + 1e-12)) == inside


def test_ch3_theta_star_in_theta0():
    assert np.linalg.norm(EX.theta_true - EX.theta_center) <= EX.theta_radius
    assert np.linalg.norm(EX.theta_true) == pytest.approx(0.5385, abs=1e-4)


def _phi(theta):
    return SYS.A(theta) + SYS.B(theta) @ EX.K


def test_ch3_prestabilising_gain_is_schur_on_theta0():
    angles = np.linspace(0, 2 * np.pi, 181)
    radii = np.linspace(0, 1, 6)
    rho = max(
        np.max(np.abs(np.linalg.eigvals(_phi(r * np.array([np.cos(a), np.sin(a)])))))
        for a in angles
        for r in radii
    )
    assert rho < 0.7


def test_ch3_prestabilising_gain_is_quadratically_stable():
    # A common P for the vertices of a 32-gon circumscribing the unit ball; phi is affine
    # in theta, so the LMI at the vertices covers the whole polygon (hence Theta_0).
    n = 32
    verts = [np.array([np.cos(a), np.sin(a)]) / np.cos(np.pi / n)
             for a in np.linspace(0, 2 * np.pi, n, endpoint=False)]
    P = cp.Variable((2, 2), symmetric=True)
    cons = [P >> np.eye(2)]
    for v in verts:
        Phi = _phi(v)
        cons.append(cp.bmat([[P, Phi.T @ P], [P @ Phi, P]]) >> 1e-6 * np.eye(4))
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    Pv = P.value
    for v in verts:
        Phi = _phi(v)
        assert np.max(np.linalg.eigvalsh(Phi.T @ Pv @ Phi - Pv)) < 0


def test_linear_plant_is_the_certain_case():
    """LinearPlant(A, B, w) runs x+ = A x + B u + w_k with the plant's own stream."""
    from ampc.models import LinearPlant

    A, B = EX.system.A0, EX.system.B0
    w = np.array([[0.01, -0.02], [0.0, 0.03], [-0.01, 0.0]])
    plant = LinearPlant(A, B, disturbance=w, dt=0.5)
    assert isinstance(plant, LinearParametricPlant)
    assert plant.system.n_theta == 0 and plant.true_parameter(0) is None
    assert (plant.n_x, plant.n_u, plant.dt) == (2, 1, 0.5)
    np.testing.assert_array_equal(plant.A, A)
    np.testing.assert_array_equal(plant.B, B)
    x, u = np.array([1.0, -0.5]), np.array([0.2])
    for k in range(3):
        x_next = plant.step(x, u, k)
        np.testing.assert_allclose(x_next, A @ x + B @ u + w[k], rtol=0, atol=1e-15)
        x = x_next
    # a 1-D B is the column; bad shapes are named
    np.testing.assert_array_equal(LinearPlant(A, B[:, 0]).B, B)
    with pytest.raises(ValueError, match="A must be square"):
        LinearPlant(np.ones((2, 3)), B)
    with pytest.raises(ValueError, match="B must have 2 rows"):
        LinearPlant(A, np.ones((3, 1)))
    with pytest.raises(ValueError, match="disturbance"):
        LinearPlant(A, B, disturbance=np.ones((4, 3)))
