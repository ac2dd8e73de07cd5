"""Tests of :mod:`ampc.control.ocp.nlp` and :mod:`ampc.control.ocp.solve_policy`."""

from __future__ import annotations

import logging

import casadi as ca
import numpy as np
import pytest

from ampc.control.base import SolveInfo, SolveStatus
from ampc.control.ocp import (
    FallbackPolicy,
    ParametricNLP,
    jit_available,
    shift_stages,
    solve_info,
)
from ampc.control.ocp import nlp as nlp_module


def rosenbrock(solver: str = "ipopt", **kw) -> ParametricNLP:
    """``min (a - x)^2 + b (y - x^2)^2`` s.t. ``x^2 + y^2 <= r^2``, ``x <= c``."""
    w = ca.SX.sym("w", 2)
    a, b, r = ca.SX.sym("a"), ca.SX.sym("b"), ca.SX.sym("r")
    f = (a - w[0]) ** 2 + b * (w[1] - w[0] ** 2) ** 2
    g = ca.sumsqr(w) - r**2
    return ParametricNLP(w, f, g, {"a": a, "b": b, "r": r}, lbw=[-np.inf, -np.inf],
                         ubw=[0.9, np.inf], lbg=[-np.inf], ubg=[0.0], solver=solver, **kw)


PARAMS = {"a": 1.0, "b": 100.0, "r": 1.2}


def test_ipopt_and_sqp_reach_the_same_kkt_point() -> None:
    ref = rosenbrock("ipopt").solve(PARAMS, w0=[0.0, 0.0])
    sqp = rosenbrock("sqp").solve(PARAMS, w0=[0.0, 0.0])
    assert ref.ok and sqp.ok, (ref.solver_status, sqp.solver_status)
    np.testing.assert_allclose(sqp.w, ref.w, atol=1e-6)
    assert ref.w @ ref.w == pytest.approx(PARAMS["r"] ** 2, abs=1e-7)  # the disc is active
    assert ref.max_violation <= 1e-6


def test_parameters_by_name_change_the_solution() -> None:
    nlp = rosenbrock()
    assert nlp.parameters == ("a", "b", "r")
    res = nlp.solve({"a": 0.5, "b": 100.0, "r": 1.2}, w0=[0.0, 0.0])
    np.testing.assert_allclose(res.w, [0.5, 0.25], atol=1e-6)  # unconstrained minimiser
    assert res.f == pytest.approx(0.0, abs=1e-10)


def test_matrix_parameters_are_stacked_column_major() -> None:
    w = ca.SX.sym("w", 2)
    M = ca.SX.sym("M", 2, 2)
    c = ca.SX.sym("c", 2)
    nlp = ParametricNLP(w, ca.sumsqr(ca.mtimes(M, w) - c), None, {"M": M, "c": c})
    Mv = np.array([[2.0, 1.0], [0.0, 1.0]])
    res = nlp.solve({"M": Mv, "c": [3.0, 1.0]})
    np.testing.assert_allclose(res.w, np.linalg.solve(Mv, [3.0, 1.0]), atol=1e-8)


def test_set_bounds_changes_the_problem() -> None:
    nlp = rosenbrock()
    nlp.set_bounds(ubw=[0.5, np.inf])
    assert nlp.solve(PARAMS).w[0] == pytest.approx(0.5, abs=1e-7)
    with pytest.raises(ValueError, match="lbw > ubw"):
        nlp.set_bounds(lbw=[1.0, 0.0])


def test_warm_start_reaches_the_same_point_faster() -> None:
    opts = {"warm_start_init_point": "yes", "mu_init": 1e-6}
    nlp = rosenbrock(warm_options=opts)
    cold = nlp.solve(PARAMS, w0=[0.0, 0.0])
    warm = nlp.solve(PARAMS, w0=cold.w, lam_w0=cold.lam_w, lam_g0=cold.lam_g)
    assert warm.ok and warm.iterations <= cold.iterations
    np.testing.assert_allclose(warm.w, cold.w, atol=1e-7)


def test_infeasible_and_stopped_solves_are_not_optimal() -> None:
    nlp = rosenbrock()
    nlp.set_bounds(lbw=[1.5, -np.inf], ubw=[2.0, np.inf])  # outside the disc of radius 1.2
    bad = nlp.solve(PARAMS)
    assert bad.status == SolveStatus.FAILED and not bad.ok
    short = rosenbrock(options={"max_iter": 2}).solve(PARAMS, w0=[-1.0, 1.0])
    assert short.solver_status == "Maximum_Iterations_Exceeded"
    assert short.status != SolveStatus.OPTIMAL


@pytest.mark.skipif(not jit_available(), reason="no C compiler")
def test_jit_compiled_problem_gives_the_same_solution() -> None:
    plain = rosenbrock("sqp").solve(PARAMS, w0=[0.0, 0.0])
    nlp = rosenbrock("sqp", jit=True)
    assert nlp.jit
    fast = nlp.solve(PARAMS, w0=[0.0, 0.0])
    np.testing.assert_allclose(fast.w, plain.w, atol=1e-12)


def test_jit_without_compiler_falls_back_cleanly(monkeypatch, caplog) -> None:
    monkeypatch.setattr(nlp_module, "jit_available", lambda: False)
    monkeypatch.setattr(nlp_module, "_JIT_WARNED", [])
    with caplog.at_level(logging.WARNING, logger=nlp_module.__name__):
        nlp = rosenbrock(jit=True)
        rosenbrock(jit=True)
    assert not nlp.jit and nlp.solve(PARAMS).ok
    assert sum("no C compiler" in r.message for r in caplog.records) == 1  # logged once


def test_bad_inputs_raise_clear_errors() -> None:
    with pytest.raises(ValueError, match="solver"):
        rosenbrock("snopt")
    nlp = rosenbrock()
    with pytest.raises(KeyError, match="unknown"):
        nlp.solve({**PARAMS, "d": 1.0})
    with pytest.raises(KeyError, match="missing"):
        nlp.solve({"a": 1.0, "b": 1.0})
    with pytest.raises(ValueError, match="shape"):
        nlp.solve({**PARAMS, "a": [1.0, 2.0]})
    with pytest.raises(ValueError, match="non-finite"):
        nlp.solve({**PARAMS, "r": np.inf})
    w = ca.SX.sym("w", 2)
    with pytest.raises(ValueError, match="entries"):
        ParametricNLP(w, ca.sumsqr(w), None, {}, lbw=[0.0, 0.0, 0.0])


# ------------------------------------------------------------------------ solve policy


def test_shift_stages_shifts_each_block_and_keeps_the_tail() -> None:
    v = np.array([0, 1, 2, 3, 4, 5, 10, 11, 12, 99], dtype=float)  # 3x2 block, 3x1, tail
    out = shift_stages(v, [(3, 2), (3, 1)])
    np.testing.assert_array_equal(out, [2, 3, 4, 5, 4, 5, 11, 12, 12, 99])
    with pytest.raises(ValueError, match="need"):
        shift_stages(v, [(6, 2)])


def test_fallback_policy_shifted_plan_then_clipped_terminal_law() -> None:
    pol = FallbackPolicy([-1.0], [1.0], terminal_law=lambda x: 5.0 * x[:1])
    ok = SolveInfo(SolveStatus.OPTIMAL)
    bad = SolveInfo(SolveStatus.FAILED, "Infeasible_Problem_Detected")
    x = np.array([1.0, 0.0])
    act = pol.action(np.array([[0.1], [0.2], [0.3]]), ok, x, 0, "test")
    assert act.inputs[0, 0] == 0.1 and act.info.status == SolveStatus.OPTIMAL
    seq = [pol.action(None, bad, x, k, "test") for k in (1, 2, 3)]
    assert [a.info.fallback for a in seq] == ["shifted_previous", "shifted_previous",
                                              "terminal_law"]
    assert [a.inputs[0, 0] for a in seq] == [0.2, 0.3, 1.0]  # 5 x clipped to 1
    assert all(a.info.status == SolveStatus.FALLBACK and a.info.failed for a in seq)
    pol.reset()
    none = FallbackPolicy([-1.0], [1.0])
    assert none.action(None, bad, x, 0, "t").info.fallback == "zero_input"


def test_solve_info_maps_results() -> None:
    res = rosenbrock().solve(PARAMS)
    info = solve_info(res, extra={"x": 1})
    assert info.status == SolveStatus.OPTIMAL and info.cost == pytest.approx(res.f)
    assert info.extra["iterations"] == res.iterations and info.extra["x"] == 1
    nlp = rosenbrock()
    nlp.set_bounds(lbw=[1.5, -np.inf], ubw=[2.0, np.inf])
    failed = solve_info(nlp.solve(PARAMS))
    assert failed.status == SolveStatus.FAILED and np.isnan(failed.cost)
