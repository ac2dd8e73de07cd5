"""Tests of the Ch.6 robustness-constraint MPC: ALMPC (Alg. 6.1) and RMPC."""

from __future__ import annotations

import functools
import math
import warnings

import numpy as np
import pytest

from ampc.control import SolveStatus
from ampc.control.almpc import (
    ALMPC,
    RMPC,
    ALMPCConfig,
    NLPSolution,
    RobustnessConstraintNLP,
    robustness_bound,
    robustness_bounds,
    shrinkage_rate,
)
from ampc.control.ocp import NLPResult
from ampc.estimation import ParameterEstimate
from ampc.estimation.deadzone_rls import DeadZoneRLS
from ampc.models.agv import AGVPlant, agv_regression, euler_step, lemniscate_reference
from ampc.models.agv import position_error as f_p
from ampc.sim import simulate

X0 = np.array([0.2, -0.2, math.pi / 2])
REF = lemniscate_reference()


PRIOR = ParameterEstimate(theta_hat=np.array([0.7]), radius=0.25)  # r0_bar, sigma_check


def _failed(solver_status: str) -> NLPSolution:
    """An NLPSolution of a solve that did not converge."""
    nan = np.full(16, np.nan)
    res = NLPResult(nan, nan, np.zeros(6), np.nan, np.zeros(6), SolveStatus.FAILED,
                    solver_status, 3, np.inf, 0.0)
    return NLPSolution(res, np.zeros((5, 2)), np.zeros(6), np.nan, 0.0, np.zeros((6, 3)),
                       np.zeros((6, 2)))


def _estimator() -> DeadZoneRLS:
    return DeadZoneRLS(0.7, 0.25, 0.004, functools.partial(agv_regression, dt=0.1))


@pytest.fixture(scope="module")
def rmpc_run():
    """A 60-step RMPC loop (states along which the NLP is probed)."""
    ctl = RMPC(ALMPCConfig(solver="ipopt"), REF)
    return simulate(AGVPlant(0.47), ctl, X0, 60, seed=4)


def test_shrinkage_rate_and_robustness_bounds_by_hand():
    # (6.14): alpha = exp(xi_e (sigma_check - sigma)) / xi_alpha
    assert shrinkage_rate(0.25, 0.0346, 1.0457, 0.25) == pytest.approx(1 / 1.0457)
    assert shrinkage_rate(0.0, 0.0346, 1.0457, 0.25) == pytest.approx(
        math.exp(0.0346 * 0.25) / 1.0457)
    # (6.15): b_l = alpha eps ((T - l) xi_x + l) / T
    a = 1 / 1.0457
    assert robustness_bound(0, 5, a, 0.0996, 2.0823) == pytest.approx(a * 0.0996 * 2.0823)
    assert robustness_bound(5, 5, a, 0.0996, 2.0823) == pytest.approx(a * 0.0996)
    b = robustness_bounds(5, a, 0.0996, 2.0823)
    assert b.shape == (6,) and np.all(np.diff(b) < 0)
    assert b[0] == pytest.approx(0.19833, abs=1e-5)


def test_validation_errors():
    with pytest.raises(ValueError, match="xi_x"):
        ALMPCConfig(xi_x=1.0)
    with pytest.raises(ValueError, match="T"):
        ALMPCConfig(T=0)
    with pytest.raises(ValueError, match="solver"):
        ALMPCConfig(solver="nope")
    with pytest.raises(ValueError, match="Q"):
        ALMPCConfig(Q=-np.eye(2))
    with pytest.raises(ValueError, match="sigma"):
        shrinkage_rate(-0.1, 0.03, 1.0, 0.25)
    with pytest.raises(ValueError, match="l must"):
        robustness_bound(6, 5, 1.0, 0.1, 2.0)
    with pytest.raises(TypeError, match="reference"):
        ALMPC(ALMPCConfig(), reference="lemniscate")  # type: ignore[arg-type]
    ctl = ALMPC(ALMPCConfig(), REF)
    with pytest.raises(ValueError, match="x must"):
        ctl.act(np.zeros(2), 0)
    with pytest.raises(ValueError, match="k must"):
        ctl.act(X0, -1)
    with pytest.raises(ValueError, match="r_hat"):
        ctl.act(X0, 0, ParameterEstimate(theta_hat=np.array([-0.1]), radius=0.1))
    with pytest.raises(ValueError, match="sigma"):
        ctl.act(X0, 0, ParameterEstimate(theta_hat=np.array([0.6])))


def test_prediction_matches_euler_rollout_and_inputs_in_bounds(rmpc_run):
    cfg = ALMPCConfig()
    ctl = ALMPC(cfg, REF)
    est = ParameterEstimate(theta_hat=np.array([0.55]), radius=0.1)
    for k in (0, 10, 30, 55):
        x = rmpc_run.state[k]
        act = ctl.act(x, k, est)
        ex = act.info.extra
        U = ex["inputs"]
        assert np.all(np.abs(U[:, 0]) <= cfg.v_max + 1e-9)
        assert np.all(np.abs(U[:, 1]) <= cfg.omega_max + 1e-9)
        np.testing.assert_array_equal(act.inputs[0], U[0])
        eta = x.copy()
        eta_s, _ = REF.window(k, cfg.T, cfg.dt)
        for l in range(cfg.T + 1):
            np.testing.assert_allclose(ex["predicted_eta"][l], eta, atol=1e-12)
            np.testing.assert_allclose(ex["predicted_p_e"][l], f_p(eta, eta_s[l]), atol=1e-12)
            if l < cfg.T:
                eta = euler_step(eta, U[l], ex["r_hat"], cfg.dt)
        assert ex["r_hat"] == 0.55
        assert ex["alpha"] == pytest.approx(shrinkage_rate(0.1, cfg.xi_e, cfg.xi_alpha, 0.25))


def test_exact_penalty_is_zero_where_the_hard_problem_is_feasible(rmpc_run):
    cfg = ALMPCConfig(solver="ipopt")
    nlp = RobustnessConstraintNLP(cfg)
    bounds = robustness_bounds(cfg.T, 1 / cfg.xi_alpha, cfg.epsilon, cfg.xi_x)
    n_feasible = 0
    for k in range(5, 60, 6):
        eta_s, u_s = REF.window(k, cfg.T, cfg.dt)
        params = nlp.parameters(rmpc_run.state[k], eta_s, u_s, 0.7, bounds)
        hard, _ = nlp.solve(params, hard=True)
        if not hard.success:
            continue
        n_feasible += 1
        soft, _ = nlp.solve(params)
        assert soft.success
        assert np.max(soft.slack) <= 1e-9
        np.testing.assert_allclose(soft.inputs, hard.inputs, atol=1e-7)
        assert soft.cost == pytest.approx(hard.cost, rel=1e-7, abs=1e-12)
        # exactness: the penalty exceeds every multiplier of the hard constraints
        assert np.max(np.abs(hard.lam_g)) < cfg.penalty
    assert n_feasible >= 5


def test_hard_problem_infeasible_at_k0_and_slack_reported():
    cfg = ALMPCConfig()
    nlp = RobustnessConstraintNLP(cfg, solver="ipopt")
    b = robustness_bounds(cfg.T, 1 / cfg.xi_alpha, cfg.epsilon, cfg.xi_x)
    eta_s, u_s = REF.window(0, cfg.T, cfg.dt)
    params = nlp.parameters(X0, eta_s, u_s, 0.7, b)
    pe0 = np.linalg.norm(f_p(X0, eta_s[0]))
    assert pe0 == pytest.approx(math.hypot(0.2, 0.2)) and pe0 > b[0]
    hard, _ = nlp.solve(params, hard=True)
    assert not hard.success
    act = RMPC(cfg, REF).act(X0, 0)
    assert act.info.slack_active and act.info.status == SolveStatus.OPTIMAL
    # the l = 0 slack is fixed by the measurement: s_0 = ||p_e(0)||^2 - b_0^2
    assert act.info.extra["slack"][0] == pytest.approx(pe0**2 - b[0] ** 2, rel=1e-6)


def test_fallback_shifted_previous_then_terminal_law(monkeypatch):
    cfg = ALMPCConfig()
    ctl = RMPC(cfg, REF)
    ctl.reset(X0)
    first = ctl.act(X0, 0)
    assert not first.info.failed
    failed = _failed("Maximum_Iterations_Exceeded")
    monkeypatch.setattr(ctl.nlp, "solve", lambda *a, **k: (failed, {}))
    names = []
    for k in range(1, 7):
        act = ctl.act(X0, k)
        assert act.info.status == SolveStatus.FALLBACK and act.info.failed
        assert abs(act.inputs[0, 0]) <= cfg.v_max and abs(act.inputs[0, 1]) <= cfg.omega_max
        names.append(act.info.fallback)
        if k == 1:
            np.testing.assert_array_equal(act.inputs[0], first.info.extra["inputs"][1])
    assert names[:4] == ["shifted_previous"] * 4 and names[4:] == ["terminal_law"] * 2

    def boom(*a, **k):
        raise RuntimeError("evaluation failed")

    monkeypatch.setattr(ctl.nlp, "solve", boom)
    ctl.reset(X0)
    act = ctl.act(X0, 0)
    assert act.info.fallback == "terminal_law" and "error" in act.info.solver_status


def test_rmpc_ignores_estimate_and_uses_constant_shrinkage():
    cfg = ALMPCConfig()
    ctl = RMPC(cfg, REF)
    est = ParameterEstimate(theta_hat=np.array([0.5]), radius=0.01)
    act = ctl.act(X0, 0, est)
    assert act.info.extra["r_hat"] == cfg.r_nominal
    assert act.info.extra["alpha"] == pytest.approx(1 / cfg.xi_alpha)
    adaptive = ALMPC(cfg, REF).act(X0, 0, est)
    assert adaptive.info.extra["r_hat"] == 0.5
    assert adaptive.info.extra["alpha"] > 1 / cfg.xi_alpha  # (6.14) enlarges X(l|k)


def test_fast_sqp_closed_loop_identical_to_ipopt():
    """The sqpmethod/qrqp loop reproduces the IPOPT loop (same optimum each step)."""
    runs = {}
    for solver in ("ipopt", "sqp"):
        ctl = ALMPC(ALMPCConfig(solver=solver), REF)
        runs[solver] = simulate(AGVPlant(0.47), ctl, X0, 150, estimator=_estimator(), seed=11)
    du = np.max(np.abs(runs["sqp"].input - runs["ipopt"].input))
    assert du <= 1e-5
    assert runs["sqp"].audit.solver_failures == 0 and runs["ipopt"].audit.solver_failures == 0


def test_sqp_failure_is_retried_with_ipopt_before_any_fallback(monkeypatch):
    ctl = ALMPC(ALMPCConfig(solver="sqp"), REF)
    reference = ALMPC(ALMPCConfig(solver="ipopt"), REF).act(X0, 0, PRIOR)
    original = ctl.nlp.solve
    failed = _failed("Search_Direction_Becomes_Too_Small")
    calls = []

    def flaky(*args, use_ipopt=False, **kwargs):
        calls.append(use_ipopt)
        return original(*args, use_ipopt=True, **kwargs) if use_ipopt else (failed, {})

    monkeypatch.setattr(ctl.nlp, "solve", flaky)
    act = ctl.act(X0, 0, PRIOR)
    assert calls == [False, True]
    assert act.info.status == SolveStatus.OPTIMAL and not act.info.failed
    assert "->ipopt" in act.info.solver_status
    np.testing.assert_allclose(act.inputs, reference.inputs, atol=1e-8)


def test_almpc_without_estimate_warns_once_and_uses_the_prior():
    cfg = ALMPCConfig()
    ctl = ALMPC(cfg, REF)
    with pytest.warns(RuntimeWarning, match="no parameter estimate"):
        first = ctl.act(X0, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctl.act(X0, 1)  # no second warning
    assert first.info.extra["r_hat"] == cfg.r_nominal
    np.testing.assert_allclose(first.inputs, ALMPC(cfg, REF).act(X0, 0, PRIOR).inputs,
                               atol=1e-12)


def test_config_names_terminal_ingredients_like_the_other_controllers():
    cfg = ALMPCConfig()
    np.testing.assert_array_equal(cfg.terminal_cost, cfg.P)
    np.testing.assert_array_equal(cfg.terminal_gain, cfg.K)
