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
from ampc.errors import InfeasibleProblemError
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
    with pytest.raises(ValueError, match="starts"):
        SelfTriggeredMinMaxMPC(*args, V, D, *tail, MinMaxConfig(H_max=2, starts=("random",)))
    with pytest.raises(ValueError, match="min_starts"):
        SelfTriggeredMinMaxMPC(*args, V, D, *tail, MinMaxConfig(H_max=2, min_starts=0))


def test_hard_constraints_refuse_an_x0_outside_X_N_at_reset() -> None:
    """soft=False: x0 = [4, 4] with the printed ingredients and N = 6 is not in X_N (the
    scenario P0 needs slack 2.5), so reset raises naming x0, as the Ch.3 tubes do;
    soft=True runs it softened."""
    ex = ch4_nonlinear_example()
    V = Zonotope.from_box(*ex.parameter_box())
    D = Zonotope.from_box([-ex.d_max] * 2, [ex.d_max] * 2)
    term = TerminalIngredients(ex.P, ex.c_f, ex.K_f)
    args = (ex.system, ex.Q, ex.R, ex.N, term, V, D, ex.delta_bar, ex.x_max, ex.u_max)
    hard = SelfTriggeredMinMaxMPC(*args, MinMaxConfig(H_max=1, soft=False))
    with pytest.raises(InfeasibleProblemError, match=r"x0 = \[4\. 4\.\].*not in X_N"):
        hard.reset(ex.x0)
    hard.reset(np.array([0.1, -0.05]))  # inside X_f: accepted
    soft = SelfTriggeredMinMaxMPC(*args, MinMaxConfig(H_max=1, soft=True))
    soft.reset(ex.x0)
    assert soft.act(ex.x0, 0).info.slack_active


def _reference_value(ctrl, x, M, beta, v, d, seed) -> float:
    """Best of 10 starts: rollouts of κ_f, 0, ±u_max and of 6 random affine laws."""
    rng = np.random.default_rng(seed)
    K, u_max = ctrl.terminal.K, ctrl.u_max
    laws = [lambda z: K @ z, lambda z: np.zeros(1), lambda z: u_max, lambda z: -u_max]
    for _ in range(6):
        gain, offset = K * rng.uniform(0.0, 1.5), rng.uniform(-u_max, u_max)
        laws.append(lambda z, g=gain, o=offset: g @ z + o)
    values = []
    for law in laws:
        sol = ctrl.nlp.solve(x, M, beta, v, d, ctrl.nlp.rollout(x, v, d, law))
        if sol.status in ("optimal", "suboptimal"):
            values.append(sol.value)
    return min(values)


@pytest.mark.parametrize("n_drawn", [5, pytest.param(11, marks=pytest.mark.slow)])
def test_protocol_median_gap_to_the_multistart_reference_is_below_1pct(n_drawn: int) -> None:
    """On problems drawn from a closed loop, solved with the warm starts they had there,
    the median gap of the protocol's optimal value to the best of 10 starts is below 1 %
    (5 drawn problems in the fast tier, 11 in the slow one); every problem got its starts
    (2 with a chain start, 3 without).

    Not asserted: a bound on every problem. The problems are strongly multimodal: in
    this 12-step loop 1 of 16 problems ends 2.7 % above the reference, and on 100
    problems drawn from the self-triggered loops 2 % end more than 1 % above it
    (docs/reproduction.md, Ch.4, speed)."""
    from ampc.models import NonlinearPlant
    from ampc.sim import simulate
    from ampc.sim.uncertainty import DriftingParameter, UniformBox

    ex, V, D, term, ctrl = _repaired(H_max=5, adaptive=False, name="ST-RMPC")
    drawn = []
    inner = ctrl.solve_p1
    starts = []
    solve = ctrl.nlp.solve

    def counting(*args):
        starts[-1] += 1
        return solve(*args)

    def recording(x, M, beta, v, d, chain=None):
        starts.append(0)
        rollouts = [s for s in ctrl.config.starts if s not in ("chain", "warm")]
        available = len(rollouts) + (M in ctrl._prev) + (chain is not None)
        sol = inner(x, M, beta, v, d, chain=chain)
        drawn.append((x.copy(), M, beta, v.copy(), d.copy(), sol.value, chain is None,
                      available))
        return sol

    ctrl.nlp.solve = counting
    ctrl.solve_p1 = recording
    lb, ub = ex.parameter_box()
    dm = REPAIRED["d_max"]
    plant = NonlinearPlant(ex.system, DriftingParameter(lb, ub, ex.delta_bar),
                           UniformBox([-dm, -dm], [dm, dm]), dt=ex.S)
    simulate(plant, ctrl, ex.x0, 12, seed=0)
    for (*_, chainless, available), n in zip(drawn, starts, strict=True):
        need = ctrl.config.min_starts_without_chain if chainless else ctrl.config.min_starts
        assert n >= min(need, available)
    ref_ctrl = _repaired(H_max=5, adaptive=False)[-1]
    assert len(drawn) >= 15
    # the loop's problems, drawn seeded (the reference costs 10 solves each)
    pick = np.sort(np.random.default_rng(0).choice(len(drawn), size=n_drawn, replace=False))
    gaps = []
    for i in pick:
        x, M, beta, v, d, value, *_ = drawn[i]
        best = min(value, _reference_value(ref_ctrl, x, M, beta, v, d, seed=int(i)))
        gaps.append((value - best) / abs(best))
    assert np.median(gaps) < 0.01, np.round(gaps, 4)


def test_reported_value_is_the_objective_of_a_feasible_point() -> None:
    """V_N^M is recomputed from the solution: max_s J_s(u^s, x^s) (+ ρ Σ σ_s, here 0).

    IPOPT relaxes the bounds σ_s >= 0 by ~1e-8; its own objective γ + ρ Σ σ then lies
    ~ρ·S·1e-8 = 5e-4 below the worst scenario cost, more than the (4.7) tolerance."""
    ex, V, D, term, ctrl = _repaired(H_max=5, adaptive=False, name="ST-RMPC")
    x = np.array([0.4, -0.2])
    v, d = scenario_values(ctrl.V_poly, ctrl.V_box, D, ex.delta_bar, ctrl.N)
    M, beta = 2, 1.07
    sol = ctrl.solve_p1(x, M, beta, v, d)
    assert sol is not None and sol.status == "optimal"
    S, N = v.shape[0], ctrl.N
    U = sol.w[: S * N].reshape(S, N, 1)
    weight = np.where(np.arange(N) < M, 1.0 / beta, 1.0)
    costs = []
    for s in range(S):
        xs, J = x, 0.0
        for j in range(N):
            J += weight[j] * (xs @ ex.Q @ xs + U[s, j] @ ex.R @ U[s, j])
            xs = ex.system.step(xs, U[s, j], v[s, j], d[s, j])
        costs.append(J + xs @ term.P @ xs)
    assert sol.value == pytest.approx(max(costs), rel=1e-7, abs=1e-7)
    assert sol.slack == 0.0  # no slack needed here; a negative one is reported as 0


def test_open_loop_inputs_are_shared_and_the_chain_start_is_feasible() -> None:
    """P1 (4.6): the first M inputs are one input for every scenario; the solution for
    M + 1 is feasible for M (one open-loop equality fewer), so with β = 1 V^M <= V^{M+1}."""
    ex, V, D, term, ctrl = _repaired(H_max=5, adaptive=False, name="ST-RMPC")
    nlp = ctrl.nlp
    x = np.array([0.6, -0.3])
    v, d = scenario_values(ctrl.V_poly, ctrl.V_box, D, ex.delta_bar, ctrl.N)
    S, N = v.shape[0], ctrl.N
    upper = nlp.solve(x, 4, 1.0, v, d, nlp.rollout(x, v, d, ctrl._law))
    assert upper.status == "optimal" and upper.slack == 0.0
    U = upper.w[: S * N].reshape(S, N)
    assert np.all(U[:, :4] == U[:1, :4])  # shared: one variable, not equal to tolerance
    assert np.ptp(U[:, 4:], axis=0).max() > 1e-6  # per-scenario (feedback) afterwards
    lower = nlp.solve(x, 3, 1.0, v, d, upper.w)
    assert lower.status == "optimal"
    assert lower.value <= upper.value * (1 + 1e-9)


def test_first_input_starts_saturate_once_then_follow_the_terminal_law() -> None:
    """``"upper_first"``/``"lower_first"``: ±u_max at l = 0, then κ_f, in every scenario."""
    ex, V, D, term, ctrl = _repaired(
        H_max=2, starts=("warm", "zero", "terminal_law", "upper_first", "lower_first"),
        min_starts_without_chain=5)
    x = np.array([0.6, -0.3])
    v, d = scenario_values(ctrl.V_poly, ctrl.V_box, D, ex.delta_bar, ctrl.N)
    S, N = v.shape[0], ctrl.N
    for name, sign in (("upper_first", 1.0), ("lower_first", -1.0)):
        w0 = ctrl._start(name, x, 1, v, d, None)
        U = w0[: S * N].reshape(S, N)
        X = w0[S * N : S * N + 2 * S * N].reshape(S, N, 2)
        assert np.all(U[:, 0] == sign * ctrl.u_max[0])
        for s in range(S):
            for j in range(1, N):
                assert U[s, j] == pytest.approx(ctrl._law(X[s, j - 1])[0], abs=1e-12)
    sol = ctrl.solve_p1(x, 1, 1.0, v, d)
    assert sol is not None and sol.status == "optimal"


def test_rollout_is_each_scenario_simulated_by_the_system_step() -> None:
    """The batched rollout (f and g of every scenario in one call) is, bit for bit, each
    scenario's sequence of ``system.step`` under the clipped law, with its cost, the
    epigraph start and the slacks that make it feasible."""
    ex, V, D, term, ctrl = _repaired(H_max=2)
    nlp = ctrl.nlp
    v, d = scenario_values(ctrl.V_poly, ctrl.V_box, D, ex.delta_bar, ctrl.N)
    S, N = v.shape[0], ctrl.N
    rng = np.random.default_rng(4)
    for law, first in ((ctrl._law, None), (lambda z: np.array([9.0]), None),
                       (ctrl._law, -ctrl.u_max)):
        x0 = rng.uniform(-4.5, 4.5, 2)
        w0 = nlp.rollout(x0, v, d, law, first_input=first)
        U = w0[: S * N].reshape(S, N, 1)
        X = w0[S * N : 3 * S * N].reshape(S, N, 2)
        costs, slacks = [], []
        for s in range(S):
            x, cost, slack = x0.copy(), 0.0, 0.0
            for j in range(N):
                u = np.clip(law(x) if j or first is None else first, -ctrl.u_max, ctrl.u_max)
                assert U[s, j].tobytes() == u.tobytes()
                cost += x @ ex.Q @ x + u @ np.atleast_2d(ex.R) @ u
                x = np.clip(ex.system.step(x, u, v[s, j], d[s, j]), -1e3, 1e3)
                assert X[s, j].tobytes() == x.tobytes()
                slack = max(slack, float(np.max(np.abs(x) - ctrl.x_max)))
            costs.append(cost + x @ term.P @ x)
            slacks.append(max(slack, float(x @ term.S @ x - term.level)))
        assert w0[-S - 1] == pytest.approx(max(costs) * 1.01 + 1e-6, rel=1e-12)
        np.testing.assert_allclose(w0[-S:], np.maximum(slacks, 0.0) + 1e-6, rtol=1e-12)


def test_reset_checks_x0_in_XN_once_per_x0() -> None:
    """soft=False: the x0 ∈ X_N solve runs at the first reset to an x0, not again for a
    repeat from the same x0 (nothing else it depends on can change), and again for a new
    x0; warm starts and the log are cleared every time."""
    ex, V, D, term, ctrl = _repaired(H_max=1, soft=False)
    calls = []
    solve = ctrl.nlp.solve
    ctrl.nlp.solve = lambda *a: calls.append(1) or solve(*a)  # type: ignore[method-assign]
    ctrl.reset(ex.x0)
    first = len(calls)
    assert first >= 1
    ctrl.act(ex.x0, 0)
    assert ctrl._prev and ctrl.log
    after_act = len(calls)
    ctrl.reset(ex.x0.copy())
    assert len(calls) == after_act and not ctrl._prev and not ctrl.log
    ctrl.reset(np.array([3.9, 4.0]))
    assert len(calls) > after_act


def _counted_act(ctrl, x):
    """One trigger at ``x`` after ``reset``, with the number of NLP solves it made."""
    solves = [0]
    inner = ctrl.nlp.solve

    def counted(*args):
        solves[0] += 1
        return inner(*args)

    ctrl.nlp.solve = counted
    ctrl.reset(x)
    solves[0] = 0
    act = ctrl.act(x, 0)
    return act, solves[0]


@pytest.mark.parametrize("x", [[0.1, -0.1], [0.4, -0.2]])
def test_screened_protocol_keeps_one_start_only_where_the_rule_cannot_pick_it(x) -> None:
    """screen_margin: an M left at its first start lies above V^1 (1 + margin) (or below
    the H that (4.7) picked); (4.7) holds on the values it reports; it solves fewer NLPs
    than the full protocol at the same state."""
    x = np.array(x)
    margin = 0.05
    *_, full = _repaired(H_max=5, adaptive=False, name="ST-RMPC")
    *_, scr = _repaired(H_max=5, adaptive=False, name="ST-RMPC", screen_margin=margin)
    act_full, n_full = _counted_act(full, x)
    act, n_scr = _counted_act(scr, x)
    info = act.info
    H, values, left = info.extra["H"], info.extra["values"], info.extra["screened_out"]
    assert info.status == "optimal" and act.inputs.shape == (H, 1)
    rtol = scr.config.value_rtol
    for M in left:
        assert M < H or values[M] > values[1] * (1 + margin)
    for M in range(5, H, -1):
        assert values[M] > values[1] * (1 + rtol)
    if H > 1:
        assert H not in left and values[H] <= values[1] * (1 + rtol) + 1e-12
    # M = 1 has the full protocol in both (the same chain only if nothing was screened)
    assert n_scr < n_full
    assert act_full.info.extra["screened_out"] == ()


def test_screen_margin_is_checked() -> None:
    with pytest.raises(ValueError, match="screen_margin"):
        _repaired(screen_margin=-0.1)
