"""The ``nominal-linear`` experiment: nominal MPC on the Sec. 3.5 system with theta = theta*."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.experiments import get
from ampc.experiments.nominal_linear import design, sample_parameters
from ampc.experiments.registry import RunSpec
from ampc.experiments.results import load_summary, write_run
from ampc.models import ch3_linear_example


@pytest.fixture(scope="module")
def experiment():
    return get("nominal-linear")


@pytest.fixture(scope="module")
def full(experiment):
    return experiment.run(RunSpec(seed=0))


def test_registered_with_no_thesis_table(experiment) -> None:
    assert experiment.thesis == {}
    assert experiment.controllers == ("MPC",)
    import ampc.experiments.nominal_linear as module

    # The docstring says why there is no table.
    assert "Thesis table: none" in module.__doc__


def test_quick_run_has_10_steps_and_a_clean_audit(experiment) -> None:
    out = experiment.run(RunSpec(seed=0, quick=True))
    result = out.results["MPC"]
    assert result.state.shape == (11, 2) and result.input.shape == (10, 1)
    np.testing.assert_array_equal(result.state[0], [8.0, 8.0])
    assert out.audit["MPC"] == {
        "constraint_violations": 0, "solver_failures": 0,
        "estimator_excluded_truth": None,  # no estimator: not checked
        "slack_steps": 0, "set_growth_steps": 0,
        # the nominal MPC knows theta* exactly: no uncertainty, no premise to check
        "parameter_outside_prior": None, "disturbance_outside_set": None,
        "parameter_rate_exceeded": None}
    assert set(result.solver_status) <= {"optimal", "suboptimal"}


def test_metrics_follow_the_section_3_5_definitions(full) -> None:
    ex = ch3_linear_example()
    result = full.results["MPC"]
    x, u = result.state, result.input
    T = 30
    stage = np.einsum("ki,ij,kj->k", x, ex.Q, x)
    total = stage.sum() + np.einsum("ki,ij,kj->", u, ex.R, u)
    metrics = full.metrics["MPC"]
    assert metrics["J_p_bar"] == pytest.approx(total / T)
    assert metrics["J_cumulative"] == pytest.approx(total)
    assert metrics["MSE_x"] == pytest.approx(np.sum(x**2) / T)
    assert metrics["MSE_u"] == pytest.approx(np.sum(u**2) / T)
    assert metrics["solves"] == 30


def test_closed_loop_respects_constraints_and_converges(full) -> None:
    result = full.results["MPC"]
    assert np.max(np.abs(result.state)) <= 17 + 1e-6
    assert np.max(np.abs(result.input)) <= 4 + 1e-6
    assert np.linalg.norm(result.state[-1]) < 1e-3 * np.linalg.norm(result.state[0])
    # The MPC predicts with the plant's own model: the optimal cost decreases along the
    # closed loop (it is a Lyapunov function of the nominal system).
    assert np.all(np.diff(result.cost) <= 1e-6 * result.cost[0])


def test_terminal_set_is_invariant_under_the_lqr_law_and_admissible() -> None:
    d = design(ch3_linear_example().theta_true)
    Xf, K = d["terminal_set"], d["K"]
    A_cl = d["A"] + d["B"] @ K
    rng = np.random.default_rng(0)
    points = rng.uniform(-17, 17, size=(4000, 2))
    inside = np.array([p for p in points if Xf.contains(p)])
    assert len(inside) > 10
    for p in inside:
        assert Xf.contains(A_cl @ p, tol=1e-7)
        assert np.all(np.abs(p) <= 17 + 1e-9) and np.all(np.abs(K @ p) <= 4 + 1e-9)


def test_sample_parameters_draw_theta_in_the_unit_disc() -> None:
    draws = [sample_parameters(np.random.default_rng(s)) for s in range(300)]
    theta = np.array([[d["theta_1"], d["theta_2"]] for d in draws])
    x0 = np.array([[d["x0_1"], d["x0_2"]] for d in draws])
    assert np.all(np.linalg.norm(theta, axis=1) <= 1.0)
    # Uniform in the disc: about a quarter of the draws have radius below 1/2.
    assert 0.15 < np.mean(np.linalg.norm(theta, axis=1) < 0.5) < 0.35
    assert np.all(np.abs(x0 - 8.0) <= 1.0)
    assert sample_parameters(np.random.default_rng(7)) == sample_parameters(
        np.random.default_rng(7)
    )


def test_sampled_parameters_drive_plant_and_model(experiment) -> None:
    params = sample_parameters(np.random.default_rng(3))
    out = experiment.run(RunSpec(seed=3, quick=True, parameters=params))
    result = out.results["MPC"]
    theta = np.array([params["theta_1"], params["theta_2"]])
    np.testing.assert_allclose(out.extra["theta"], theta)
    np.testing.assert_allclose(result.state[0], [params["x0_1"], params["x0_2"]])
    # The plant moved with A(theta), B(theta) of the sampled theta.
    system = ch3_linear_example().system
    x1 = system.A(theta) @ result.state[0] + system.B(theta) @ result.input[0]
    np.testing.assert_allclose(result.state[1], x1, atol=1e-12)
    assert out.audit["MPC"]["constraint_violations"] == 0


def test_result_folder_of_a_quick_run(experiment, tmp_path) -> None:
    spec = RunSpec(seed=0, quick=True)
    folder = write_run(experiment, spec, experiment.run(spec), tmp_path)
    summary = load_summary(folder)
    assert summary["thesis"] == {}
    assert set(summary["metrics"]["MPC"]) == set(experiment.metrics)
    assert summary["figures"] == ["nominal_linear_state_input.png"]
    assert (folder / "nominal_linear_state_input.png").stat().st_size > 1000


def test_unknown_parameters_are_refused_not_ignored():
    experiment = get("nominal-linear")
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) theta_3 .*known: theta_1"):
        experiment.run(RunSpec(quick=True, parameters={"theta_3": 0.1}))
