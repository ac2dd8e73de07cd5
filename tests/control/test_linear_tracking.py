"""LinearMPC tracking: steady-state targets of a setpoint or a reference trajectory,
reached with active constraints and a clean audit; unreachable or inadmissible
setpoints refused with the reason."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from ampc.control import LinearMPC
from ampc.control.nominal import steady_state_targets
from ampc.models import LinearParametricPlant, LinearParametricSystem
from ampc.sets import Polytope
from ampc.sim import ConstraintSpec, simulate

#: A cart, p'' = F - 0.5 p', sampled at 0.1 s by ZOH; position and velocity named.
CART = LinearParametricSystem.from_continuous(
    [[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], 0.1, [[1.0, 0.0]],
    state_names=["p", "v"], input_names=["F"])
X = Polytope.box([-2.0, -0.4], [2.0, 0.4])
U = Polytope.box([-0.3], [0.3])
POSITION = [[1.0, 0.0]]


def _mpc(setpoint, **kw):
    return LinearMPC.from_model(CART, np.diag([10.0, 1.0]), np.eye(1), 20, state_constraints=X,
                                input_constraints=U, setpoint=setpoint, tracked=POSITION, **kw)


def test_targets_are_steady_states_with_the_setpoint():
    X_s, U_s = steady_state_targets(CART.A0, CART.B0, [[1.5], [-0.5]], POSITION)
    for x_s, u_s, r in zip(X_s, U_s, (1.5, -0.5), strict=True):
        np.testing.assert_allclose(CART.A0 @ x_s + CART.B0 @ u_s, x_s, atol=1e-12)
        assert x_s[0] == pytest.approx(r, abs=1e-12)


def test_setpoint_is_reached_with_active_constraints_and_a_clean_audit():
    cons = ConstraintSpec(state=X, input=U)
    res = simulate(LinearParametricPlant(CART, dt=0.1), _mpc([1.5]), [0.0, 0.0], 120,
                   constraints=cons)
    assert res.audit.clean and res.audit.constraint_violations == 0
    assert abs(res.state[-1, 0] - 1.5) < 1e-3 and abs(res.state[-1, 1]) < 1e-3
    # both constraints are active on the way: saturated input, velocity at its bound
    assert np.max(np.abs(res.input)) == pytest.approx(0.3, abs=1e-6)
    assert np.max(np.abs(res.state[:, 1])) == pytest.approx(0.4, abs=1e-6)
    assert res.cost[-1] < 1e-6 < res.cost[0]  # J_N about the target, zero at it


def test_reference_trajectory_reaches_each_setpoint():
    reference = np.repeat([[1.0], [-0.5]], 80, axis=0)  # a step at k = 80
    res = simulate(LinearParametricPlant(CART, dt=0.1), _mpc(reference), [0.0, 0.0], 160,
                   constraints=ConstraintSpec(state=X, input=U))
    assert res.audit.clean
    # settled before the step enters the horizon (k = 60), then at the new setpoint
    assert abs(res.state[59, 0] - 1.0) < 1e-2
    assert res.state[70, 0] < res.state[59, 0]  # preview: it moves before the step
    assert abs(res.state[-1, 0] + 0.5) < 1e-3


def test_regulation_is_unchanged_by_a_zero_setpoint():
    plain = LinearMPC.from_model(CART, np.diag([10.0, 1.0]), np.eye(1), 20,
                                 state_constraints=X, input_constraints=U)
    a = simulate(LinearParametricPlant(CART, dt=0.1), plain, [1.0, 0.0], 30).input
    b = simulate(LinearParametricPlant(CART, dt=0.1), _mpc([0.0]), [1.0, 0.0], 30).input
    np.testing.assert_allclose(a, b, atol=1e-7)


def test_unreachable_and_inadmissible_setpoints_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="unreachable: no steady state"):
        LinearMPC.from_model(CART, np.eye(2), np.eye(1), 10, setpoint=[0.0, 1.0])
    with pytest.raises(ValueError, match="violates the state constraint row 0"):
        _mpc([2.5])
    with pytest.raises(ValueError, match="row 1 .* not admissible"):
        _mpc([[1.0], [-3.0]])
    big = Polytope.box([-1.5, -1.0], [1.5, 1.0])
    with pytest.raises(ValueError, match="terminal_set shifted to the target"):
        _mpc([1.5], terminal_set=big)


def test_tracking_controller_pickles():
    ctrl = _mpc([1.5])
    a = simulate(LinearParametricPlant(CART, dt=0.1), ctrl, [0.0, 0.0], 10).input
    b = simulate(LinearParametricPlant(CART, dt=0.1), pickle.loads(pickle.dumps(ctrl)),
                 [0.0, 0.0], 10).input
    np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------ the tube MPCs

def _cart_with_uncertain_gain():
    from ampc.control import TubeMPCProblem

    system = LinearParametricSystem.from_continuous(
        [[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], 0.1, B_list=[[[0.0], [0.4]]],
        state_names=["p", "v"], input_names=["F"])
    F = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 1.0], [0.0, -1.0], [0.0, 0.0], [0.0, 0.0]])
    G = np.array([[0.0], [0.0], [0.0], [0.0], [1.0], [-1.0]])  # |p| <= 2, |v| <= 1, |F| <= 1
    W = Polytope.box([-0.001, -0.001], [0.001, 0.001])
    pb = TubeMPCProblem(system, F=F, G=G, theta_set=Polytope.box([-1.0], [1.0]),
                        Q=np.diag([10.0, 1.0]), R=np.eye(1), N=10, disturbance_set=W,
                        contraction=0.97)
    return system, pb, F, G, W


@pytest.mark.parametrize("kind", ["ElasticTubeMPC", "AdaptiveElasticTubeMPC"])
def test_tube_mpc_tracks_a_robust_setpoint_with_active_constraints(kind):
    import ampc.control as control
    from ampc.estimation import PolytopicSetMembership
    from ampc.sim import UniformBox

    system, pb, F, G, W = _cart_with_uncertain_gain()
    ctrl = control.TrackingTubeMPC(getattr(control, kind), pb, [0.6], tracked=POSITION)
    np.testing.assert_allclose(ctrl.x_s, [0.6, 0.0], atol=1e-12)
    np.testing.assert_allclose(ctrl.u_s, [0.0], atol=1e-12)
    est = (PolytopicSetMembership(system, pb.Theta0, W, directions=pb.Theta0.A)
           if ctrl.requires_estimate else None)
    plant = LinearParametricPlant(system, theta_true=[0.5],
                                  disturbance=UniformBox.symmetric(0.001, 2), dt=0.1, seed=2)
    res = simulate(plant, ctrl, [0.0, 0.0], 60, estimator=est,
                   constraints=ConstraintSpec(mixed=(F, G)))
    assert res.audit.clean and res.audit.constraint_violations == 0
    assert abs(res.state[-1, 0] - 0.6) < 2e-2
    assert np.max(res.input) == pytest.approx(1.0, abs=1e-6)  # the force saturates


def test_tube_tracking_refuses_a_parameter_dependent_steady_state():
    from ampc.control import ElasticTubeMPC, TrackingTubeMPC, TubeMPCProblem

    # a spring: holding p != 0 needs a force that depends on the uncertain gain
    spring = LinearParametricSystem.from_continuous(
        [[0.0, 1.0], [-1.0, -0.5]], [[0.0], [1.0]], 0.1, B_list=[[[0.0], [0.4]]])
    F = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.0], [0.0, 0.0]])
    G = np.array([[0.0], [0.0], [1.0], [-1.0]])
    pb = TubeMPCProblem(spring, F=F, G=G, theta_set=Polytope.box([-1.0], [1.0]),
                        Q=np.eye(2), R=np.eye(1), N=5, contraction=0.98)
    with pytest.raises(ValueError, match="no steady state for every theta"):
        TrackingTubeMPC(ElasticTubeMPC, pb, [0.5], tracked=POSITION)
    with pytest.raises(ValueError, match="not inside the constraints"):
        TrackingTubeMPC(ElasticTubeMPC, _cart_with_uncertain_gain()[1], [2.0],
                        tracked=POSITION)


def test_tracking_tube_mpc_pickles():
    from ampc.control import ElasticTubeMPC, TrackingTubeMPC

    system, pb, F, G, W = _cart_with_uncertain_gain()
    ctrl = TrackingTubeMPC(ElasticTubeMPC, pb, [0.6], tracked=POSITION)

    def run(c):
        plant = LinearParametricPlant(system, theta_true=[0.5], dt=0.1)
        return simulate(plant, c, [0.0, 0.0], 5).input

    before = run(ctrl)
    np.testing.assert_array_equal(run(pickle.loads(pickle.dumps(ctrl))), before)
