"""Tests of experiment ``ch6-agv`` (Sec. 6.5): guarantees, campaign, ALMPC advantage."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.experiments import ch6_agv
from ampc.experiments.registry import RunSpec, get

R0 = (0.45, 0.95)


@pytest.fixture(scope="module")
def quick_output():
    return get("ch6-agv").run(RunSpec(seed=1, quick=True))


def _check_guarantees(m: dict, res, r_star: float, adaptive: bool) -> None:
    assert res.audit.solver_failures == 0
    assert res.audit.constraint_violations == 0
    # Assumption 6.1 holds by construction: r* in R0, ||d|| <= d_check; checked
    assert res.audit.parameter_outside_prior == 0
    assert res.audit.disturbance_outside_set == 0
    assert np.all(np.abs(res.input[:, 0]) <= 0.6 + 1e-9)
    assert np.all(np.abs(res.input[:, 1]) <= np.pi / 8 + 1e-9)
    if adaptive:
        sigma, r_hat = m["sigma"], m["r_hat"]
        assert np.all(np.diff(sigma) <= 1e-12)  # sigma(k) non-increasing (Lemma 6.1)
        assert np.all(np.abs(r_hat - r_star) <= sigma + 1e-9)  # r* in R(k) for every k
        assert res.audit.estimator_excluded_truth == 0


def test_registered_with_thesis_table():
    e = get("ch6-agv")
    assert e.controllers == ("ALMPC", "RMPC")
    assert e.metrics == ("J_p", "MSE_x", "MSE_u", "V_bar", "r_hat_final", "sigma_final",
                         "slack_steps", "M")
    assert e.thesis["ALMPC"] == {"J_p": 0.3066, "MSE_x": 0.0045, "MSE_u": 0.0015, "V_bar": 2.86}
    assert e.thesis["RMPC"] == {"J_p": 0.4520, "MSE_x": 0.0068, "MSE_u": 0.0021, "V_bar": 4.29}
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = e.sample_parameters(rng)["r_star"]
        assert R0[0] <= r <= R0[1]


def test_quick_run_guarantees_metrics_and_figures(quick_output, tmp_path):
    out = quick_output
    for name in ("ALMPC", "RMPC"):
        m = out.metrics[name]
        assert set(m) == set(ch6_agv.METRICS)
        assert all(np.isfinite(v) for v in m.values())
        assert m["M"] == 200
        _check_guarantees(out.extra["traces"][name], out.results[name], 0.47, name == "ALMPC")
        assert out.audit[name]["solver_failures"] == 0
        # MSE_x is the sum of ||p_e||^2 over M+1 states over M, by definition
        pe = out.extra["traces"][name]["p_e"]
        assert m["MSE_x"] == pytest.approx(np.sum(pe**2) / 200)
        assert m["J_p"] == pytest.approx(200 * (0.02 * m["MSE_x"] + 0.1 * m["MSE_u"]))
        # V_bar is the sum of the optimal costs
        assert m["V_bar"] == pytest.approx(float(np.sum(out.results[name].cost)))
    assert out.results["RMPC"].theta_hat is None
    design = out.details["design"]
    assert design["robustness_choice"]["unsatisfiable"] == ["6.20a"]
    assert design["initial_robustness"]["p_e0_norm"] > design["initial_robustness"]["b_0"]
    files = get("ch6-agv").figures(out, tmp_path)
    assert len(files) == 5
    for f in files:
        assert (tmp_path / f).stat().st_size > 1000


def test_parameters_override_and_validation():
    with pytest.raises(ValueError, match="unknown"):
        ch6_agv.run(RunSpec(parameters={"foo": 1.0}))
    with pytest.raises(ValueError, match="r_star"):
        ch6_agv.run_controller("ALMPC", 0.2, 10, 0)
    with pytest.raises(ValueError, match="name"):
        ch6_agv.run_controller("MPC", 0.47, 10, 0)
    out = ch6_agv.run(RunSpec(seed=0, parameters={"r_star": 0.8, "M": 30,
                                                   "disturbance": "boundary"}))
    assert out.metrics["ALMPC"]["M"] == 30 and out.extra["r_star"] == 0.8


@pytest.mark.parametrize("runs", [4, pytest.param(30, marks=pytest.mark.slow)])
def test_campaign_of_30_seeded_runs_guarantees_hold(tmp_path, runs):
    """30 runs (4 in the fast tier), r* sampled in R0, seeded disturbances, on 2 Dask
    workers (quick length)."""
    from ampc.experiments.campaign import read_runs, run_campaign

    summary = run_campaign("ch6-agv", runs=runs, out_dir=tmp_path, workers=2, quick=True)
    assert summary.ok == runs and summary.failed == 0
    runs_read = read_runs(tmp_path)
    assert len({r["parameters"]["r_star"] for r in runs_read}) == runs
    for r in runs_read:
        for name in ("ALMPC", "RMPC"):
            a = r["audit"][name]
            assert a["constraint_violations"] == 0
            assert a["solver_failures"] == 0
            # RMPC has no estimator: not checked (None), not "never excluded"
            assert a["estimator_excluded_truth"] == (0 if name == "ALMPC" else None)
            assert a["set_growth_steps"] == 0  # sigma(k) non-increasing at every step
            assert a["slack_steps"] == 2  # k = 0, 1: (6.15) unsatisfiable, see the notes
        m = r["metrics"]["ALMPC"]
        assert abs(m["r_hat_final"] - r["parameters"]["r_star"]) <= m["sigma_final"] + 1e-9
        assert m["sigma_final"] <= 0.25


@pytest.mark.parametrize("seeds", [range(10), pytest.param(range(10, 30),
                                                             marks=pytest.mark.slow)])
def test_sigma_monotone_and_truth_inside_in_30_sampled_runs(seeds):
    """The per-step guarantees of the estimator in the 30 campaign runs (shorter length;
    the first 10 in the fast tier)."""
    for seed in seeds:
        r_star = ch6_agv.sample_parameters(np.random.default_rng(seed))["r_star"]
        res, m = ch6_agv.run_controller("ALMPC", r_star, 80, seed)
        _check_guarantees(m, res, r_star, adaptive=True)


@pytest.mark.slow
def test_almpc_advantage_in_every_one_of_30_seeds_at_full_length(tmp_path):
    """The >= 25 % advantage (J_p and MSE_x) at r* = 0.47 in each of 30 seeds, M = 1300.

    A campaign on 2 Dask workers with r* fixed and the disturbance sequence varying with
    the seed; the audit of every run is clean as well.
    """
    from ampc.experiments.campaign import read_runs, run_campaign

    summary = run_campaign(
        "ch6-agv", runs=30, out_dir=tmp_path, workers=2, quick=False,
        fixed={"r_star": 0.47}, sample=False,
    )
    assert summary.ok == 30 and summary.failed == 0
    for r in read_runs(tmp_path):
        a, rm = r["metrics"]["ALMPC"], r["metrics"]["RMPC"]
        assert a["M"] == 1300
        assert a["J_p"] <= 0.75 * rm["J_p"], r["seed"]
        assert a["MSE_x"] <= 0.75 * rm["MSE_x"], r["seed"]
        # The guaranteed bound (Lemma 6.1); the 0.01 accuracy of the main run is not
        # reached in every seed (docs/reproduction.md), so it is asserted on seeds 0-4 below.
        assert abs(a["r_hat_final"] - 0.47) <= a["sigma_final"], r["seed"]
        for name in ("ALMPC", "RMPC"):
            assert r["audit"][name]["constraint_violations"] == 0
            assert r["audit"][name]["solver_failures"] == 0
            assert r["audit"][name]["estimator_excluded_truth"] == (
                0 if name == "ALMPC" else None)  # RMPC: no estimator, not checked
            assert r["audit"][name]["set_growth_steps"] == 0


@pytest.mark.parametrize("seeds", [(0,), pytest.param((1, 2, 3, 4), marks=pytest.mark.slow)])
def test_almpc_advantage_over_rmpc_at_full_length(seeds):
    """Table 6.1 claim: ALMPC J_p and MSE_x at least 25 % below RMPC's, r* = 0.47, in each
    of seeds 0-4 (seed 0 in the fast tier).

    The claim is made over the table's run (M ~ 1300); over short runs the initial
    transient (identical for both) dominates J_p and the J_p advantage is smaller
    (about 10 % at M = 300, 25-30 % from M ~ 700, see docs/reproduction.md).
    """
    for seed in seeds:
        out = ch6_agv.run(RunSpec(seed=seed))
        a, r = out.metrics["ALMPC"], out.metrics["RMPC"]
        assert a["J_p"] <= 0.75 * r["J_p"]
        assert a["MSE_x"] <= 0.75 * r["MSE_x"]
        assert abs(a["r_hat_final"] - 0.47) <= 0.01
        for name in ("ALMPC", "RMPC"):
            _check_guarantees(out.extra["traces"][name], out.results[name], 0.47,
                              name == "ALMPC")
