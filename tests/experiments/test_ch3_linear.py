"""The ``ch3-linear`` experiment (quick form): summary keys, audit, verdicts, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.experiments import get
from ampc.experiments.ch3_linear import (
    CONTROLLERS,
    METRICS,
    THESIS,
    Ch3Parameters,
    lq_lower_bound,
)
from ampc.experiments.registry import ParameterError, RunSpec
from ampc.models import ch3_linear_example

# The module-scoped quick run is computed once: every test of this file on one worker.
pytestmark = pytest.mark.xdist_group("ch3-quick-run")


@pytest.fixture(scope="module")
def quick():
    return get("ch3-linear").run(RunSpec(seed=0, quick=True))


def test_summary_has_every_controller_and_metric(quick):
    assert tuple(quick.metrics) == CONTROLLERS == ("Alg3.1", "Remark3.4", "RMPC1", "RMPC2")
    for n in CONTROLLERS:
        assert set(METRICS) <= set(quick.metrics[n])
        assert quick.metrics[n]["T_stp"] == 12.0


def test_audit_clean_in_run_and_campaign(quick):
    for n in CONTROLLERS:
        a = quick.audit[n]
        assert a["constraint_violations"] == 0 and a["campaign_constraint_violations"] == 0
        assert a["solver_failures"] == 0 and a["campaign_solver_failures"] == 0
        assert a["estimator_excluded_truth"] == 0
        # the premises hold by construction (theta* in Theta_0, no disturbance), checked
        assert a["parameter_outside_prior"] == 0 and a["disturbance_outside_set"] == 0
        assert a["campaign_parameter_outside_prior"] == 0
        assert a["campaign_disturbance_outside_set"] == 0


def test_regions_and_costs_are_consistent(quick):
    m = quick.metrics
    # the same data at k = 0: Alg. 3.1, Remark 3.4 and RMPC1 share the initial region
    assert m["Alg3.1"]["roa_area_k0"] == pytest.approx(m["RMPC1"]["roa_area_k0"], rel=1e-6)
    # learning never shrinks a region; RMPC1 learns nothing
    for n in CONTROLLERS:
        assert m[n]["roa_area_final"] >= m[n]["roa_area_k0"] * (1 - 1e-6)
    assert m["RMPC1"]["roa_area_final"] == pytest.approx(m["RMPC1"]["roa_area_k0"])
    # no controller beats the unconstrained LQ bound with theta* known
    ex = ch3_linear_example()
    A, B = ex.system.A(ex.theta_true), ex.system.B(ex.theta_true)
    lb = lq_lower_bound(A, B, ex.Q, ex.R, ex.x0, 12)
    for n in CONTROLLERS:
        assert m[n]["J_total"] >= lb * (1 - 1e-9)
    checks = quick.details["data_checks"]
    assert checks["K_x0"] == pytest.approx(5.9)
    assert checks["K_x0_exceeds_u_max"]


def test_figures(quick, tmp_path):
    names = get("ch3-linear").figures(quick, tmp_path)
    assert len(names) == 5
    for n in names:
        assert (tmp_path / n).stat().st_size > 1000


def test_bad_parameters_are_refused():
    e = get("ch3-linear")
    with pytest.raises(ValueError, match="unknown parameter"):
        e.run(RunSpec(quick=True, parameters={"nonsense": 1}))
    with pytest.raises(ValueError, match="theta"):
        e.run(RunSpec(quick=True, parameters={"theta_1": 2.0}))
    with pytest.raises(ValueError, match="disturbance"):
        e.run(RunSpec(quick=True, parameters={"disturbance": -1.0}))
    with pytest.raises(ValueError, match="steps"):
        e.run(RunSpec(quick=True, parameters={"steps": 0}))


def test_lower_bound_is_a_lower_bound():
    ex = ch3_linear_example()
    A, B = ex.system.A(ex.theta_true), ex.system.B(ex.theta_true)
    K = ex.K
    x, total = ex.x0.copy(), 0.0
    for _ in range(10):
        u = K @ x
        total += x @ ex.Q @ x + u @ ex.R @ u
        x = A @ x + B @ u
    total += x @ ex.Q @ x
    assert lq_lower_bound(A, B, ex.Q, ex.R, ex.x0, 10) <= total
    assert np.isfinite(lq_lower_bound(A, B, ex.Q, ex.R, ex.x0, 1))


def test_declared_parameters_keep_the_defaults():
    p = Ch3Parameters()
    assert (p.disturbance, p.N, p.terminal_steps, p.contraction) == (0.0, 10, 0, 0.9)
    quick, full = p.resolved(quick=True), p.resolved(quick=False)
    assert (quick.steps, quick.campaign_runs, quick.campaign_steps, quick.n_rays) == (
        12, 2, 10, 12)
    assert (full.steps, full.campaign_runs, full.campaign_steps, full.n_rays) == (
        30, 50, 30, 64)
    with pytest.raises(ParameterError, match="parameter steps: expected an integer >= 1"):
        Ch3Parameters.from_mapping({"steps": "2.5"})
    with pytest.raises(ParameterError, match="parameter contraction"):
        Ch3Parameters.from_mapping({"contraction": "1"})


def test_claims_are_those_of_table_3_1():
    claims = get("ch3-linear").claims
    assert [(c.metric, c.better, c.baseline) for c in claims] == [
        ("J_p", "Alg3.1", "RMPC1"), ("J_p", "Alg3.1", "RMPC2")]
    # Table 3.1: J_p of Alg. 3.1 is 0.5 % below RMPC1 and 1.8 % below RMPC2
    assert claims[0].reduction(THESIS) == pytest.approx(1 - 9.2023 / 9.2524)
    assert claims[1].reduction(THESIS) == pytest.approx(1 - 9.2023 / 9.3747)
