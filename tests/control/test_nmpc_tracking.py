"""A user's own nonlinear plant tracks a time-varying reference with NonlinearMPC (fast path).

The plant is not one of ampc's models: a damped pendulum written by the user as a CasADi
function (RK4 discretisation), wrapped as an :class:`ampc.models.base.Plant`. The
reference is a sinusoidal swing with its feed-forward torque; the controller is
:class:`ampc.control.NonlinearMPC` on the SQP + ``qrqp`` path with JIT (when a compiler is
present).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ampc.control import NonlinearMPC, SolveStatus
from ampc.models.base import Plant
from ampc.sets import Polytope
from ampc.sim import ConstraintSpec, simulate

DT = 0.05
G, L, M, DAMP = 9.81, 1.0, 1.0, 0.2
U_MAX = 8.0
N = 15


def pendulum_rhs(x, u):
    """``theta'' = (u - b theta' - m g l sin(theta)) / (m l^2)``."""
    return ca.vertcat(x[1], (u[0] - DAMP * x[1] - M * G * L * ca.sin(x[0])) / (M * L**2))


def pendulum_step() -> ca.Function:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    k1 = pendulum_rhs(x, u)
    k2 = pendulum_rhs(x + DT / 2 * k1, u)
    k3 = pendulum_rhs(x + DT / 2 * k2, u)
    k4 = pendulum_rhs(x + DT * k3, u)
    return ca.Function("pendulum", [x, u], [x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


class PendulumPlant(Plant):
    n_x, n_u = 2, 1

    def __init__(self) -> None:
        self.F = pendulum_step()

    def step(self, x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        return np.asarray(self.F(x, u)).ravel()


def swing(t: np.ndarray) -> np.ndarray:
    """Reference angle, rate and acceleration: ``0.6 sin(1.5 t) + 0.3``."""
    return np.stack([0.6 * np.sin(1.5 * t) + 0.3, 0.9 * np.cos(1.5 * t),
                     -1.35 * np.sin(1.5 * t)], axis=-1)


def reference(k: int) -> tuple[np.ndarray, np.ndarray]:
    """States over the horizon and the feed-forward torque of the continuous dynamics."""
    s = swing(DT * np.arange(k, k + N + 1))
    u_ff = M * L**2 * s[:-1, 2] + DAMP * s[:-1, 1] + M * G * L * np.sin(s[:-1, 0])
    return s[:, :2], u_ff[:, None]


@pytest.fixture(scope="module")
def tracking_run():
    box = (np.array([[1.0], [-1.0]]), np.array([U_MAX, U_MAX]))
    nmpc = NonlinearMPC(pendulum_step(), np.diag([100.0, 1.0]), np.array([[0.01]]), N,
                        terminal_cost=np.diag([100.0, 1.0]), input_constraints=box,
                        reference=reference, solver="sqp", jit=True, name="pendulum")
    x0 = np.array([-0.5, 0.0])  # far from the reference start (0.3, 0.9)
    cons = ConstraintSpec(input=Polytope(*box), tol=1e-7)
    res = simulate(PendulumPlant(), nmpc, x0, 160, constraints=cons)
    return nmpc, res


def test_pendulum_tracks_the_time_varying_reference(tracking_run) -> None:
    nmpc, res = tracking_run
    assert res.audit.solver_failures == 0 and res.audit.constraint_violations == 0
    assert np.all(res.solver_status == SolveStatus.OPTIMAL)
    theta_ref = swing(DT * np.arange(res.state.shape[0]))[:, 0]
    err = np.abs(res.state[:, 0] - theta_ref)
    assert err[0] > 0.7  # starts far off
    # after the transient (2 s) the angle follows the moving reference closely
    assert np.max(err[40:]) < 1e-3
    # the reference really moves over the tail: tracking, not regulation to a point
    assert np.ptp(theta_ref[40:]) > 1.0


def test_pendulum_input_saturates_during_the_transient(tracking_run) -> None:
    _, res = tracking_run
    assert np.max(np.abs(res.input)) <= U_MAX + 1e-7
    assert np.max(np.abs(res.input[:10])) >= U_MAX - 1e-6  # the bound is active early


def test_fast_path_and_ipopt_give_the_same_plan() -> None:
    box = (np.array([[1.0], [-1.0]]), np.array([U_MAX, U_MAX]))
    args = (pendulum_step(), np.diag([100.0, 1.0]), np.array([[0.01]]), N)
    kw = {"terminal_cost": np.diag([100.0, 1.0]), "input_constraints": box,
          "reference": reference}
    x0 = np.array([-0.5, 0.0])
    xr, ur = reference(0)
    U_sqp, i_sqp = NonlinearMPC(*args, solver="sqp", **kw).solve(x0, x_ref=xr, u_ref=ur)
    U_ip, i_ip = NonlinearMPC(*args, solver="ipopt", **kw).solve(x0, x_ref=xr, u_ref=ur)
    assert i_sqp.status == i_ip.status == SolveStatus.OPTIMAL
    np.testing.assert_allclose(U_sqp, U_ip, atol=1e-5)
