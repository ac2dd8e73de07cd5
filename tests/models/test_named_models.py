"""Models as engineers write them: names and units, zero-order hold, python-control, outputs.

* names are validated (identifiers, unique, right count) and reach the engine's errors,
  the result table, CSV / DataFrame columns, the result files and the plot labels;
* the ZOH matrices equal :func:`scipy.signal.cont2discrete`; an uncertain ``A`` is refused
  with the reason (not affine after sampling), an uncertain ``B`` is exact;
* python-control ``StateSpace`` / ``TransferFunction`` build a LinearMPC and a tube MPC;
* the output map ``y = h(x, u)`` is recorded in the run.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.signal as ss
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.control import ElasticTubeMPC, LinearMPC, TubeMPCProblem
from ampc.models import (
    AffineNonlinearSystem,
    LinearParametricPlant,
    LinearParametricSystem,
    NonlinearPlant,
    Variables,
    linear_system,
    zero_order_hold,
)
from ampc.sets import Polytope
from ampc.sim import ConstraintSpec, simulate

A_C = np.array([[0.0, 1.0], [0.0, -0.5]])
B_C = np.array([[0.0], [1.0]])
NAMES = {"state_names": ["p", "v"], "input_names": ["F"],
         "units": {"p": "m", "v": "m/s", "F": "N", "time": "s"}}


def double_integrator(**extra):
    return LinearParametricSystem.from_continuous(A_C, B_C, 0.1, [[1.0, 0.0]],
                                                  output_names=["position"], **NAMES, **extra)


# ---------------------------------------------------------------------------- names


@pytest.mark.parametrize("kwargs, match", [
    ({"state_names": ["p", "p"]}, "unique"),
    ({"state_names": ["p"]}, "expected 2 names"),
    ({"state_names": ["p", "2v"]}, "not a valid name"),
    ({"state_names": ["p", "lambda"]}, "not a valid name"),
    ({"state_names": ["p", "v"], "input_names": ["v"]}, "already the name of a state"),
    ({"units": {"q": "m"}}, "not a name of the model"),
    ({"state_names": ["p", "time"]}, "reserved"),
])
def test_names_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LinearParametricSystem(np.eye(2), (), np.ones((2, 1)), (), **kwargs)


def test_names_given_as_one_string_are_refused():
    with pytest.raises(TypeError, match="list of names"):
        Variables.build(2, 1, state_names="pv")


def test_default_names_and_labels():
    v = LinearParametricSystem(np.eye(2), (np.eye(2),), np.ones((2, 1)), (np.zeros((2, 1)),),
                               units={"x1": "m"}).variables
    assert v.states == ("x1", "x2") and v.inputs == ("u1",) and v.parameters == ("theta1",)
    assert v.state_labels == ("x1 [m]", "x2")


def test_nonlinear_system_names_and_output_map():
    sys = AffineNonlinearSystem(lambda x, u: ca.vertcat(x[1], -x[0] + u[0]), None, 2, 1,
                                state_names=["q", "w"], input_names=["tau"],
                                h=lambda x, u: x[0] ** 2, output_names=["q2"])
    assert sys.variables.outputs == ("q2",) and sys.n_y == 1
    np.testing.assert_allclose(sys.output([3.0, 0.0], [0.0]), [9.0])


# ------------------------------------------------------------------- zero-order hold


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 4), st.integers(1, 3),
       st.floats(1e-3, 2.0))
def test_zoh_matches_scipy_cont2discrete(seed, n, m, dt):
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    Ad, Bd = zero_order_hold(A, B, dt)
    Ad_ref, Bd_ref, *_ = ss.cont2discrete((A, B, np.eye(n), np.zeros((n, m))), dt,
                                          method="zoh")
    np.testing.assert_allclose(Ad, Ad_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Bd, Bd_ref, rtol=1e-12, atol=1e-12)


def test_zoh_of_an_uncertain_b_is_exact_for_every_parameter():
    B1 = np.array([[0.0], [0.4]])
    sys = LinearParametricSystem.from_continuous(A_C, B_C, 0.2, B_list=[B1])
    for theta in (-1.0, 0.3, 2.0):
        Ad, Bd, *_ = ss.cont2discrete((A_C, B_C + theta * B1, np.eye(2), np.zeros((2, 1))),
                                      0.2)
        np.testing.assert_allclose(sys.A(theta), Ad, atol=1e-13)
        np.testing.assert_allclose(sys.B(theta), Bd, atol=1e-13)


def test_zoh_refuses_an_uncertain_a_with_the_reason():
    with pytest.raises(ValueError, match="not affine in theta"):
        LinearParametricSystem.from_continuous(A_C, B_C, 0.1, A_list=[np.eye(2)])


def test_euler_keeps_an_uncertain_a_affine():
    sys = LinearParametricSystem.from_continuous(A_C, B_C, 0.1, A_list=[np.eye(2)],
                                                 method="euler")
    np.testing.assert_allclose(sys.A(0.5), np.eye(2) + 0.1 * (A_C + 0.5 * np.eye(2)))
    np.testing.assert_allclose(sys.B(0.5), 0.1 * B_C)


def test_output_map_passes_through_sampling():
    sys = double_integrator()
    np.testing.assert_allclose(sys.output([2.0, 1.0], [5.0]), [2.0])
    assert sys.variables.outputs == ("position",)


# ------------------------------------------------------------------- python-control

control = pytest.importorskip("control")


def test_state_space_and_transfer_function_convert_by_zoh():
    Ad_ref, Bd_ref, *_ = ss.cont2discrete((A_C, B_C, np.eye(2), np.zeros((2, 1))), 0.1)
    sys = linear_system(control.ss(A_C, B_C, [[1.0, 0.0]], [[0.0]]), 0.1, **NAMES)
    np.testing.assert_allclose(sys.A0, Ad_ref, atol=1e-13)
    np.testing.assert_allclose(sys.B0, Bd_ref, atol=1e-13)
    assert sys.variables.states == ("p", "v")
    tf = linear_system(control.tf([1.0], [1.0, 0.5, 0.0]), 0.1)  # 1 / (s (s + 0.5))
    assert tf.n_x == 2 and tf.n_u == 1 and tf.n_y == 1
    np.testing.assert_allclose(sorted(np.linalg.eigvals(tf.A0).real),
                               sorted(np.exp(0.1 * np.array([-0.5, 0.0]))), atol=1e-12)
    discrete = control.ss(Ad_ref, Bd_ref, [[1.0, 0.0]], [[0.0]], 0.1)
    np.testing.assert_allclose(linear_system(discrete).A0, Ad_ref)
    with pytest.raises(ValueError, match="sampling period"):
        linear_system(control.ss(A_C, B_C, [[1.0, 0.0]], [[0.0]]))
    with pytest.raises(ValueError, match="contradicts"):
        linear_system(discrete, 0.2)


def test_state_space_builds_a_linear_mpc_and_a_tube_mpc_with_clean_audits():
    model = control.ss(A_C, B_C, [[1.0, 0.0]], [[0.0]])
    X = Polytope.box([-2.0, -2.0], [2.0, 2.0])
    U = Polytope.box([-1.0], [1.0])
    mpc = LinearMPC.from_model(model, np.eye(2), np.eye(1), 10, dt=0.1, state_constraints=X,
                               input_constraints=U)
    plant = LinearParametricPlant(model, dt=0.1)
    res = simulate(plant, mpc, [1.5, 0.0], 15, constraints=ConstraintSpec(state=X, input=U))
    assert res.audit.clean and res.output is not None
    np.testing.assert_allclose(res.output[:, 0], res.state[:-1, 0])

    system = linear_system(model, 0.1, B_list=[[[0.0], [0.3]]], **NAMES)
    F = np.vstack([np.kron(np.eye(2), [[1.0], [-1.0]]) / 2.0, np.zeros((2, 2))])
    G = np.vstack([np.zeros((4, 1)), [[1.0], [-1.0]]])
    pb = TubeMPCProblem(system, F=F, G=G, theta_set=Polytope.box([-1.0], [1.0]),
                        Q=np.eye(2), R=np.eye(1), N=8, contraction=0.97)
    tube = ElasticTubeMPC(pb)
    true_plant = LinearParametricPlant(system, theta_true=[0.7], dt=0.1)
    res = simulate(true_plant, tube, [1.0, 0.0], 10,
                   constraints=ConstraintSpec(mixed=(F, G)))
    assert res.audit.clean
    assert res.variables.states == ("p", "v")


def test_tube_problem_points_a_certain_model_to_linear_system():
    model = linear_system(control.ss(A_C, B_C, [[1.0, 0.0]], [[0.0]]), 0.1)
    with pytest.raises(ValueError, match="linear_system"):
        TubeMPCProblem(model, F=np.eye(2), G=np.zeros((2, 1)),
                       theta_set=Polytope.box([-1.0], [1.0]), Q=np.eye(2), R=np.eye(1))


# ------------------------------------------------------------ results with names


def _run():
    sys = double_integrator()
    mpc = LinearMPC.from_model(sys, np.eye(2), np.eye(1), 8,
                               input_constraints=Polytope.box([-1.0], [1.0]))
    return simulate(LinearParametricPlant(sys, dt=0.1), mpc, [1.0, 0.0], 6)


def test_result_records_outputs_and_names():
    res = _run()
    assert res.output.shape == (6, 1)
    assert res.variables.units["p"] == "m"
    columns, values = res.table()
    assert columns == ["k", "time", "p", "v", "F", "position", "sampled"]
    assert values.shape == (7, 7) and np.isnan(values[-1, 4])


def test_csv_export_has_named_columns_with_units(tmp_path):
    res = _run()
    path = res.to_csv(tmp_path / "run.csv")
    header, *rows = path.read_text().splitlines()
    assert header == "k,time [s],p [m],v [m/s],F [N],position,sampled"
    data = np.genfromtxt(path, delimiter=",", skip_header=1)
    np.testing.assert_allclose(data[:, 2:4], res.state, rtol=1e-15)
    np.testing.assert_allclose(data[:-1, 4], res.input[:, 0], rtol=1e-15)
    assert len(rows) == 7


def test_dataframe_export_has_named_columns():
    pytest.importorskip("pandas")
    frame = _run().to_dataframe()
    assert list(frame.columns) == ["time", "p", "v", "F", "position", "sampled"]
    assert frame.index.name == "k" and frame.attrs["units"]["v"] == "m/s"
    assert frame["sampled"].iloc[:-1].all()


def test_plot_labels_carry_names_and_units(tmp_path):
    from ampc.plots import plot_results

    fig = plot_results(_run())
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert labels == ["p [m]", "v [m/s]", "F [N]", "position"]
    assert fig.axes[-1].get_xlabel() == "time [s]"
    assert plot_results(_run(), tmp_path / "f.png").is_file()


def test_trajectory_file_keeps_the_column_labels():
    from ampc.experiments.results import trajectory_arrays

    arrays = trajectory_arrays({"MPC": _run()})
    assert list(arrays["MPC/state_labels"]) == ["p [m]", "v [m/s]"]
    assert arrays["MPC/output"].shape == (6, 1)


def test_engine_errors_name_the_states():
    sys = double_integrator()
    mpc = LinearMPC.from_model(sys, np.eye(2), np.eye(1), 5)
    with pytest.raises(ValueError, match="the states are p, v"):
        simulate(LinearParametricPlant(sys, dt=0.1), mpc, [1.0, 0.0, 0.0], 3)
    with pytest.raises(ValueError, match=r"\(p non-finite\)"):
        simulate(LinearParametricPlant(sys, dt=0.1), mpc, [np.nan, 0.0], 3)


def test_nonlinear_plant_output_is_recorded():
    sys = AffineNonlinearSystem.from_linear(np.eye(2) * 0.9, np.ones((2, 1)))
    named = AffineNonlinearSystem(sys.f_fun, None, 2, 1, state_names=["a", "b"],
                                  h=lambda x, u: x[0] + x[1])
    mpc = LinearMPC(np.eye(2) * 0.9, np.ones((2, 1)), np.eye(2), np.eye(1), 5)
    res = simulate(NonlinearPlant(named), mpc, [1.0, -0.5], 4)
    np.testing.assert_allclose(res.output[:, 0], res.state[:-1].sum(axis=1), atol=1e-12)
    assert res.names.states == ("a", "b")
