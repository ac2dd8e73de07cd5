"""Scenario min-max MPC P0/P1 (2.14), (4.6), scheduler (4.7), adaptive β (4.8)."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.control.minmax import (
    MinMaxConfig,
    SelfTriggeredMinMaxMPC,
    adaptive_beta,
    scenario_values,
)
from ampc.control.minmax_design import TerminalIngredients
from ampc.experiments.ch4_self_triggered import REPAIRED
from ampc.models import ch4_nonlinear_example
from ampc.sets import Polytope, Zonotope


def _repaired(**cfg):
    ex = ch4_nonlinear_example()
    V = Zonotope.from_box(*ex.parameter_box())
    d = REPAIRED["d_max"]
    D = Zonotope.from_box([-d, -d], [d, d])
    term = TerminalIngredients(np.array(REPAIRED["P"]), 1.0, np.array(REPAIRED["K"]),
                               S=np.array(REPAIRED["S"]))
    ctrl = SelfTriggeredMinMaxMPC(ex.system, ex.Q, ex.R, REPAIRED["N"], term, V, D,
                                  ex.delta_bar, ex.x_max, ex.u_max, MinMaxConfig(**cfg))
    return ex, V, D, term, ctrl


def test_scenarios_lie_in_the_predicted_parameter_sets() -> None:
    """v_l^s ∈ V_{l|t_k} = (V_{t_k} ⊕ l δ̄ B) ∩ V, d^s ∈ D."""
    ex = ch4_nonlinear_example()
    lb, ub = ex.parameter_box()
    V = Polytope.box(lb, ub)
    D = Zonotope.from_box([-0.01, -0.01], [0.01, 0.01])
    rng = np.random.default_rng(0)
    V_tk = Polytope.from_vertices(rng.uniform(0.15, 0.3, (6, 2)))
    delta = 0.02  # large, so that the inflation and the clipping both act
    for d_points in ("paired", "corners", "corners+centre"):
        v, d = scenario_values(V_tk, (lb, ub), D, delta, 8, d_points=d_points)
        assert v.shape[1:] == (8, 2) and d.shape == (v.shape[0], 8, 2)
        for s in range(v.shape[0]):
            for l in range(8):
                box = Polytope.box([-l * delta] * 2, [l * delta] * 2) if l else None
                Vl = (V_tk.minkowski_sum(box) if box is not None else V_tk) & V
                assert Vl.contains(v[s, l], tol=1e-9)
                assert D.contains(d[s, l], tol=1e-12)
    assert scenario_values(V_tk, (lb, ub), D, delta, 8)[0].shape[0] == 5  # N_a = 5


def test_adaptive_beta_range() -> None:
    """β̄ <= β_{t_k} <= β̄ e^{ξ̄}, and a smaller set gives a larger β (Remark 4.2)."""
    xi_bar = 0.25 * np.sqrt(2)
    assert adaptive_beta(1.07, xi_bar, xi_bar) == pytest.approx(1.07)
    assert adaptive_beta(1.07, xi_bar, 0.0) == pytest.approx(1.07 * np.exp(xi_bar))
    assert adaptive_beta(1.07, xi_bar, 0.1) > adaptive_beta(1.07, xi_bar, 0.2)


def test_one_trigger_returns_a_checked_solution_and_the_scheduler_rule() -> None:
    ex, V, D, term, ctrl = _repaired(H_max=5, adaptive=False, name="ST-RMPC")
    x = np.array([0.4, -0.2])
    ctrl.reset(x)
    act = ctrl.act(x, 0)
    info = act.info
    H = info.extra["H"]
    assert info.status == "optimal" and not info.slack_active
    assert 1 <= H <= 5 and act.inputs.shape == (H, 1)
    assert np.all(np.abs(act.inputs) <= ex.u_max)  # projected onto U exactly
    # (4.7) searched from H_max down: H is the first M with V^M <= V^1 (within rtol)
    values = info.extra["values"]
    for M in range(5, H, -1):
        assert values[M] > values[1] * (1 + ctrl.config.value_rtol)
    if H > 1:
        assert values[H] <= values[1] * (1 + ctrl.config.value_rtol) + 1e-12
    # the solution satisfies its constraints in every scenario (recomputed here)
    states = info.extra["predicted_states"]
    assert np.all(np.abs(states) <= ex.x_max + 1e-6)
    terminal = np.einsum("si,ij,sj->s", states[:, -1], term.S, states[:, -1])
    assert np.all(terminal <= term.level + 1e-6)
    # the shared open-loop inputs drive every scenario: re-simulate scenario 0
    v, d = scenario_values(ctrl.V_poly, ctrl.V_box, D, ex.delta_bar, ctrl.N)
    xs = x
    for j in range(H):
        xs = ex.system.step(xs, act.inputs[j], v[0, j], d[0, j])
    np.testing.assert_allclose(xs, states[0, H], atol=1e-6)


def test_periodic_form_is_P0_with_beta_one() -> None:
    ex, V, D, term, ctrl = _repaired(H_max=1, adaptive=False, name="P-RMPC")
    x = np.array([0.4, -0.2])
    ctrl.reset(x)
    act = ctrl.act(x, 0)
    assert act.inputs.shape == (1, 1) and act.info.extra["beta"] == 1.0
    assert act.info.extra["n_solves"] == 1


def test_bad_input_is_refused() -> None:
    ex = ch4_nonlinear_example()
    V = Zonotope.from_box(*ex.parameter_box())
    D = Zonotope.from_box([-0.01, -0.01], [0.01, 0.01])
    term = TerminalIngredients(ex.P, ex.c_f, ex.K_f)
    args = (ex.system, ex.Q, ex.R, ex.N, term)
    tail = (ex.delta_bar, ex.x_max, ex.u_max)
    with pytest.raises(ValueError, match="H_max"):
        SelfTriggeredMinMaxMPC(*args, V, D, *tail, MinMaxConfig(H_max=0))
    with pytest.raises(ValueError, match="H_max"):
        SelfTriggeredMinMaxMPC(*args, V, D, *tail, MinMaxConfig(H_max=6))
    with pytest.raises(TypeError, match="Zonotope"):
        SelfTriggeredMinMaxMPC(*args, Polytope.box([0.1, 0.1], [0.35, 0.35]), D, *tail)
    with pytest.raises(ValueError, match="delta_bar"):
        SelfTriggeredMinMaxMPC(*args, V, D, -0.1, ex.x_max, ex.u_max)
    ctrl = SelfTriggeredMinMaxMPC(*args, V, D, *tail, MinMaxConfig(H_max=2))
    with pytest.raises(ValueError, match="outside the state constraints"):
        ctrl.reset(np.array([6.0, 0.0]))
