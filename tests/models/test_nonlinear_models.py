"""Tests of :mod:`ampc.models.nonlinear`, :mod:`ampc.models.discretisation` and Sec. 4.4 data."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla

from ampc.models import (
    AffineNonlinearSystem,
    NonlinearPlant,
    ch4_nonlinear_example,
    discretise_euler,
    discretise_rk4,
)
from ampc.models.discretisation import as_casadi_function
from ampc.sim.uncertainty import DriftingParameter, UniformBox


def pend_f(x, u):
    return ca.vertcat(x[0] + 0.1 * x[1], x[1] - 0.1 * ca.sin(x[0]) + 0.1 * u[0])


def pend_g(x, u):
    return ca.vertcat(ca.horzcat(x[1], 0), ca.horzcat(0, x[0] * u[0]))


def test_callable_and_function_forms_agree():
    s1 = AffineNonlinearSystem(pend_f, pend_g, 2, 1, 2)
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    s2 = AffineNonlinearSystem(
        ca.Function("f", [x, u], [pend_f(x, u)]), ca.Function("g", [x, u], [pend_g(x, u)]),
        2, 1, 2,
    )
    xv, uv, v, d = np.array([0.3, -0.2]), np.array([0.7]), np.array([0.1, -0.2]), np.array(
        [0.01, 0.0]
    )
    expected = np.array(
        [0.3 + 0.1 * -0.2 + -0.2 * 0.1 + 0.01, -0.2 - 0.1 * np.sin(0.3) + 0.07 + 0.3 * 0.7 * -0.2]
    )
    for s in (s1, s2):
        np.testing.assert_allclose(s.step(xv, uv, v, d), expected, atol=1e-14)
        np.testing.assert_allclose(
            np.asarray(s.F_fun(xv, uv, v, d)).ravel(), expected, atol=1e-14
        )
        np.testing.assert_allclose(s.eval_g(xv, uv), [[-0.2, 0], [0, 0.21]], atol=1e-14)


def test_from_linear():
    A, B, G = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]), np.eye(2)
    s = AffineNonlinearSystem.from_linear(A, B, G)
    x, u, v = np.array([1.0, 2.0]), np.array([3.0]), np.array([0.5, -0.5])
    np.testing.assert_allclose(s.step(x, u, v), A @ x + B @ u + G @ v)
    s0 = AffineNonlinearSystem.from_linear(A, B)
    assert s0.n_v == 0
    np.testing.assert_allclose(s0.step(x, u), A @ x + B @ u)


def test_system_validation():
    with pytest.raises(ValueError, match="g is required"):
        AffineNonlinearSystem(pend_f, None, 2, 1, 2)
    with pytest.raises(ValueError, match="f output"):
        AffineNonlinearSystem(lambda x, u: x[0], None, 2, 1)
    with pytest.raises(ValueError, match="g output"):
        AffineNonlinearSystem(pend_f, pend_g, 2, 1, 3)
    with pytest.raises(ValueError, match="n_x"):
        AffineNonlinearSystem(pend_f, None, -1, 1)
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    with pytest.raises(ValueError, match="f inputs"):
        AffineNonlinearSystem(ca.Function("f", [x, u], [x[:2]]), None, 2, 1)
    s = AffineNonlinearSystem(pend_f, pend_g, 2, 1, 2)
    with pytest.raises(ValueError, match="x must"):
        s.step(np.ones(3), [0.0])
    with pytest.raises(ValueError, match="v must"):
        s.step(np.ones(2), [0.0], np.ones(3))
    with pytest.raises(ValueError, match="d must"):
        s.step(np.ones(2), [0.0], np.ones(2), np.ones(1))


def test_rk4_fourth_order_on_linear_ode():
    Ac = np.array([[0.0, 1.0], [-2.0, -0.3]])
    Bc = np.array([[0.0], [1.0]])

    def fc(x, u):
        return ca.mtimes(ca.DM(Ac), x) + ca.mtimes(ca.DM(Bc), u)

    x0, u0, dt = np.array([1.0, -0.5]), np.array([0.2]), 0.4
    # exact zero-order-hold solution
    M = sla.expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * dt)
    exact = M[:2, :2] @ x0 + M[:2, 2:] @ u0
    errs = []
    for n in (1, 2, 4, 8):
        F = discretise_rk4(fc, dt, n_substeps=n, sizes=(2, 1))
        errs.append(np.linalg.norm(np.asarray(F(x0, u0)).ravel() - exact))
    # global error O(h^4): halving h divides the error by ~16
    for coarse, fine in zip(errs[:-1], errs[1:], strict=True):
        assert coarse / fine == pytest.approx(16, rel=0.25)
    Fe = discretise_euler(fc, dt, sizes=(2, 1))
    np.testing.assert_allclose(
        np.asarray(Fe(x0, u0)).ravel(), x0 + dt * (Ac @ x0 + Bc @ u0), atol=1e-14
    )


def test_rk4_keeps_extra_parameter_inputs():
    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    fc = ca.Function("fc", [x, u, p], [-p * x + u])
    F = discretise_rk4(fc, 0.1, n_substeps=5)
    assert F.n_in() == 3
    val = float(F(1.0, 0.0, 2.0))
    assert val == pytest.approx(np.exp(-0.2), rel=1e-7)
    # symbolic use inside an expression
    assert isinstance(F(ca.MX.sym("y"), 0.0, 2.0), ca.MX)


def test_discretisation_validation():
    with pytest.raises(ValueError, match="dt"):
        discretise_rk4(lambda x, u: x, -0.1, sizes=(1, 1))
    with pytest.raises(ValueError, match="n_substeps"):
        discretise_rk4(lambda x, u: x, 0.1, n_substeps=0, sizes=(1, 1))
    with pytest.raises(ValueError, match="sizes"):
        discretise_rk4(lambda x, u: x, 0.1)
    with pytest.raises(ValueError, match="xdot"):
        discretise_rk4(lambda x, u: ca.vertcat(x, x), 0.1, sizes=(1, 1))
    with pytest.raises(TypeError, match="callable"):
        as_casadi_function(3.0, (1,))


def test_nonlinear_plant_seeded_and_time_varying():
    s = AffineNonlinearSystem(pend_f, pend_g, 2, 1, 2)
    drift = DriftingParameter([-0.2, -0.2], [0.2, 0.2], 0.004)
    plant = NonlinearPlant(s, drift, disturbance=UniformBox([-0.01, -0.01], [0.01, 0.01]))
    plant.reset(3)
    x1 = plant.step(np.array([0.3, 0.1]), np.array([0.2]), 0)
    v0, d0 = plant.true_parameter(0), plant.disturbance(0)
    np.testing.assert_allclose(x1, s.step([0.3, 0.1], [0.2], v0, d0))
    assert np.all(np.abs(d0) <= 0.01)
    vs = np.array([plant.true_parameter(k) for k in range(100)])
    assert np.all(np.linalg.norm(np.diff(vs, axis=0), axis=1) <= 0.004 + 1e-12)
    plant.reset(3)
    np.testing.assert_array_equal(plant.step(np.array([0.3, 0.1]), np.array([0.2]), 0), x1)
    with pytest.raises(ValueError, match="v_true is required"):
        NonlinearPlant(s)
    with pytest.raises(TypeError, match="system"):
        NonlinearPlant(pend_f, np.zeros(2))


def test_ch4_example_dynamics_as_in_text():
    ex = ch4_nonlinear_example()
    x, u, v, d = np.array([1.0, -2.0]), np.array([0.5]), np.array([0.2, 0.3]), np.array(
        [0.01, -0.01]
    )
    S = 0.4
    expected = [
        x[0] + S / 2 * (1 + x[0]) * u[0] - x[1] * v[0] + d[0],
        x[1] + S / 2 * (1 - 4 * x[1]) * u[0] + x[0] * v[1] + d[1],
    ]
    np.testing.assert_allclose(ex.system.step(x, u, v, d), expected, atol=1e-14)
    assert ex.N == 6 and ex.c_f == pytest.approx(2.171)
    assert np.all(np.linalg.eigvalsh(ex.P) > 0)
