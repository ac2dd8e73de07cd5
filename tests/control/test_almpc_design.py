"""Tests of the offline design of Ch.6: Lemma 6.2 (6.18) and Theorem 6.1 (6.20)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ampc.control.almpc_design import (
    Lemma62Data,
    RobustnessTuning,
    Theorem61Data,
    check_terminal_ingredients,
    choose_robustness_parameters,
    constraint_bound_hf,
    feasibility_conditions,
    lipschitz_and_deviation,
    terminal_ingredients,
)
from ampc.errors import InfeasibleProblemError

I2 = np.eye(2)
Q, R = 0.02 * I2, 0.1 * I2
P_PR, K_PR, EPS_PR = 0.4656 * I2, -0.4449 * I2, 0.0996
W = math.pi / 8
VS = math.hypot(0.05, 0.1)  # max |v_s| of the lemniscate, at t = 0
DESIGN = {"dt": 0.1, "v_max": 0.6, "omega_max": W, "r_min": 0.45, "v_s_max": VS}
LEMMA62 = Lemma62Data(Q, R, **DESIGN)
DATA = (5, 0.1, 0.6, W, 0.95, 0.25, 0.004)  # T, dt, v, w, r_check, sigma_check, d_check
THM61 = Theorem61Data(*DATA, EPS_PR, P_PR, Q, R, K_PR)  # the printed design of Sec. 6.5


def test_lmi_reproduces_the_printed_terminal_ingredients():
    ti = terminal_ingredients(LEMMA62)
    # printed to 4 digits: P = 0.4656 I, K = -0.4449 I, epsilon = 0.0996
    np.testing.assert_allclose(ti.P, P_PR, atol=6e-5)
    np.testing.assert_allclose(ti.K, K_PR, atol=6e-5)
    assert ti.epsilon == pytest.approx(EPS_PR, abs=6e-5)
    assert ti.lmi_margin > -1e-8  # (6.18b) holds at both omega vertices


def test_printed_design_is_on_the_boundary_of_6_18b():
    chk = check_terminal_ingredients(LEMMA62, P_PR, K_PR, EPS_PR)
    # by hand for scalar P = p I, K = -k I: p((1 - dt k)^2 + (dt w)^2 - 1) + q + r_w k^2
    by_hand = 0.4656 * ((1 - 0.04449) ** 2 + (0.1 * W) ** 2 - 1) + 0.02 + 0.1 * 0.4449**2
    assert chk.decrease_margin == pytest.approx(-by_hand, rel=1e-9)
    assert abs(chk.decrease_margin) < 1e-5  # equality up to the 4-digit rounding
    # epsilon = h_f,2 sqrt(p) / k with h_f,2 = r_min w - v_s
    eps_hand = (0.45 * W - VS) * math.sqrt(0.4656) / 0.4449
    assert chk.epsilon_max == pytest.approx(eps_hand, rel=1e-12)
    assert chk.containment_margin == pytest.approx(0.4449 * (eps_hand - EPS_PR) / math.sqrt(
        0.4656), rel=1e-9)


def test_terminal_law_keeps_omega_inside_input_bounds_and_decreases_cost():
    """Lemma 6.2 on samples: tau_f in U and the cost decrease for p_e in Omega."""
    from ampc.models.agv import error_dynamics, terminal_control_law

    ti = terminal_ingredients(LEMMA62)
    rng = np.random.default_rng(3)
    Pinv_half = np.linalg.cholesky(np.linalg.inv(ti.P))
    for _ in range(300):
        z = rng.normal(size=2)
        p = ti.epsilon * rng.uniform() * Pinv_half @ (z / np.linalg.norm(z))
        r_hat = rng.uniform(0.45, 0.95)
        th_e = rng.uniform(-np.pi, np.pi)
        u_s = np.array([rng.uniform(0, VS), 0.0])
        u = terminal_control_law(p, th_e, u_s, r_hat, ti.K)
        assert abs(u[0]) <= 0.6 + 1e-9 and abs(u[1]) <= W + 1e-9
        p_next = error_dynamics(p, u, u_s, th_e, r_hat, 0.1)
        ue = ti.K @ p
        dec = p_next @ ti.P @ p_next - p @ ti.P @ p + p @ Q @ p + ue @ R @ ue
        assert dec <= 1e-10


def test_feasibility_margins_match_hand_computation_for_printed_tuning():
    fc = feasibility_conditions(THM61, RobustnessTuning(2.0823, 0.0346, 1.0457))
    L = 0.1 * math.sqrt(2 * (0.6**2 + W**2 * 0.95**2))
    D = 5 * W * 0.25 + 0.1 * W * 0.25 + 0.004
    assert fc.L_check == pytest.approx(L, rel=1e-12)
    assert fc.Delta_check == pytest.approx(D, rel=1e-12)
    assert fc.L_check == pytest.approx(0.09992, abs=1e-5)
    assert fc.Delta_check == pytest.approx(0.50469, abs=1e-5)
    a_lhs, a_rhs = 1.0457 * 5 * D * math.exp(4 * L), 0.0996 * (2.0823 - 1)
    assert (fc.a.lhs, fc.a.rhs) == (pytest.approx(a_lhs), pytest.approx(a_rhs))
    assert fc.a.margin == pytest.approx(a_rhs - a_lhs)
    assert not fc.a.holds  # (6.20a) fails by a factor ~36 with the printed data
    b_lhs = math.sqrt(0.4656) * math.exp(0.0346 * 0.25) * (5 + 2.0823 - 1)
    assert fc.b.lhs == pytest.approx(b_lhs) and fc.b.rhs == pytest.approx(5 * 1.0457)
    assert fc.b.holds
    qbar = 0.02 + 0.1 * 0.4449**2
    assert fc.c.lhs == pytest.approx(1.0457 * math.sqrt(0.4656 - qbar))
    assert fc.c.rhs == pytest.approx(math.sqrt(0.4656))
    # printed xi_alpha = 1.0457 is sqrt(lmin P / lmax(P - Qbar)) rounded up: equality
    assert abs(fc.c.margin) < 2e-5
    d = fc.as_dict()
    assert d["6.20a_margin"] == pytest.approx(fc.a.margin)


def test_xi_alpha_from_6_20c_makes_it_an_equality():
    qbar = 0.02 + 0.1 * 0.4449**2
    xa = math.sqrt(0.4656 / (0.4656 - qbar))
    assert xa == pytest.approx(1.0457, abs=5e-5)
    fc = feasibility_conditions(THM61, RobustnessTuning(2.0823, 0.0346, xa))
    assert fc.c.margin == pytest.approx(0.0, abs=1e-12) and fc.c.holds


def test_choose_parameters_reports_6_20a_unsatisfiable_for_thesis_data():
    rp = choose_robustness_parameters(THM61)
    assert rp.unsatisfiable == ("6.20a",)
    assert rp.delta_admissible < rp.conditions.Delta_check
    assert rp.conditions.b.holds and rp.conditions.c.holds
    assert rp.xi_x > 1 and rp.xi_e > 0
    assert "6.20a" in rp.explanation


def test_choose_parameters_satisfies_all_when_uncertainty_is_small():
    small = (5, 0.1, 0.6, W, 0.95, 0.001, 0.0001)
    rp = choose_robustness_parameters(Theorem61Data(*small, EPS_PR, P_PR, Q, R, K_PR))
    assert rp.unsatisfiable == ()
    assert rp.conditions.all_satisfied
    assert rp.conditions.Delta_check <= rp.delta_admissible


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"T": 0}, "T"),
        ({"dt": -0.1}, "dt"),
        ({"d_max": -1.0}, "d_max"),
        ({"P": np.diag([1.0, -1.0])}, "P"),
        ({"xi_x": float("nan")}, "xi_x"),
        ({"xi_x": 1.0}, "xi_x"),
        ({"xi_e": -0.1}, "xi_e"),
        ({"xi_alpha": 0.0}, "xi_alpha"),
        ({"epsilon": 0.0}, "epsilon"),
        ({"K": np.ones((3, 3))}, "K"),
        ({"P": 0.01 * I2}, "P - Q_bar"),
    ],
)
def test_design_data_validate_their_fields(kwargs, match):
    data = {"T": 5, "dt": 0.1, "v_max": 0.6, "omega_max": W, "r_max": 0.95,
            "sigma_max": 0.25, "d_max": 0.004, "epsilon": EPS_PR, "P": P_PR, "Q": Q,
            "R": R, "K": K_PR}
    tuning = {"xi_x": 2.0, "xi_e": 0.01, "xi_alpha": 1.0}
    data.update({k: v for k, v in kwargs.items() if k in data})
    tuning.update({k: v for k, v in kwargs.items() if k in tuning})
    with pytest.raises(ValueError, match=match):
        feasibility_conditions(Theorem61Data(**data), RobustnessTuning(**tuning))


def test_design_data_are_frozen_and_derive_the_6_19_constants():
    assert THM61.L_check == pytest.approx(0.1 * math.sqrt(2 * (0.6**2 + W**2 * 0.95**2)))
    np.testing.assert_allclose(THM61.Q_bar, Q + K_PR.T @ R @ K_PR)
    assert THM61.lambda_min_P == pytest.approx(0.4656)
    assert not THM61.P.flags.writeable
    scalar = Theorem61Data(*DATA, EPS_PR, 0.4656, 0.02, 0.1, -0.4449)  # a means a I
    assert scalar.lambda_max_P_minus_Q_bar == pytest.approx(THM61.lambda_max_P_minus_Q_bar)
    with pytest.raises(AttributeError):
        THM61.T = 3  # type: ignore[misc]
    with pytest.raises(TypeError, match="data"):
        feasibility_conditions(DATA, RobustnessTuning(2.0, 0.01, 1.0))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="tuning"):
        feasibility_conditions(THM61, (2.0, 0.01, 1.0))  # type: ignore[arg-type]
    rp = choose_robustness_parameters(THM61)
    assert rp.tuning == RobustnessTuning(rp.xi_x, rp.xi_e, rp.xi_alpha)
    assert feasibility_conditions(THM61, rp.tuning) == rp.conditions


def test_design_validation_errors():
    with pytest.raises(ValueError, match="xi_u"):
        constraint_bound_hf(0.6, W, 0.45, VS, xi_u=1.5)
    with pytest.raises(InfeasibleProblemError, match="h_f"):
        constraint_bound_hf(0.6, W, 0.45, 0.5)
    with pytest.raises(ValueError, match="Q"):
        Lemma62Data(np.ones((3, 3)), R, **DESIGN)
    with pytest.raises(ValueError, match="xi_u"):
        Lemma62Data(Q, R, **DESIGN, xi_u=0.0)
    with pytest.raises(InfeasibleProblemError, match="h_f"):
        Lemma62Data(Q, R, **{**DESIGN, "v_s_max": 0.5})
    with pytest.raises(TypeError, match="data"):
        terminal_ingredients(Q)  # type: ignore[arg-type]
    assert LEMMA62.omega_vertex == W and not LEMMA62.h_f.flags.writeable
    with pytest.raises(TypeError, match="dt"):
        lipschitz_and_deviation(5, "x", 0.6, W, 0.95, 0.25, 0.004)
    with pytest.raises(ValueError, match="xi_e_fraction"):
        choose_robustness_parameters(THM61, xi_e_fraction=1.0)
