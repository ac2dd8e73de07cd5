"""Assumption 2.1 checks with numbers and the terminal-ingredient design (Ch.4)."""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

from ampc.control.minmax_design import (
    TerminalIngredients,
    check_terminal_ingredients,
    design_terminal_ingredients,
    guaranteed_cost_terminal,
    quasi_lpv_vertices,
)
from ampc.models import AffineNonlinearSystem, ch4_nonlinear_example
from ampc.sets import Polytope, Zonotope

#: The repaired Sec. 4.4 ingredients (``ampc.experiments.ch4_self_triggered``):
#: found by ``design_terminal_ingredients`` for ||d||_inf <= 0.008, stored rounded.
REPAIRED_S = np.array([[12.9, -10.77], [-10.77, 87.79]])
REPAIRED_P = np.array([[211.4, -176.5], [-176.5, 1438.67]])
REPAIRED_K = np.array([[-0.55315331, -5.14845344]])


def _sets(reading: str = "positive", d_max: float | None = None):
    ex = ch4_nonlinear_example()
    V = Zonotope.from_box(*ex.parameter_box(reading))
    d = ex.d_max if d_max is None else d_max
    return ex, V, Zonotope.from_box([-d, -d], [d, d])


@pytest.mark.parametrize("reading", ["positive", "symmetric"])
def test_printed_terminal_set_breaks_assumption_2_1(reading: str) -> None:
    """Sec. 4.4's X_f = {x'Px <= 2.171} with κ_f is not robustly invariant, (5) fails."""
    ex, V, D = _sets(reading)
    printed = TerminalIngredients(ex.P, ex.c_f, ex.K_f)
    chk = check_terminal_ingredients(ex.system, printed, ex.Q, ex.R, V, D, ex.x_max, ex.u_max)
    assert not chk.holds
    assert chk.invariance_margin < -0.2  # the next level exceeds 2.171 by > 20 %
    assert chk.decrease_max > 1.0
    assert chk.input_margin > 0 and chk.state_margin > 0  # (2) and X_f ⊆ X do hold
    # the reported worst case is a real point of X_f × V × D with that next level
    x, v, d = chk.worst_invariance
    assert x @ ex.P @ x <= ex.c_f * (1 + 1e-6)
    assert np.all(V.contains(v, tol=1e-9)) and np.all(D.contains(d, tol=1e-9))
    y = ex.system.step(x, ex.K_f @ x, v, d)
    assert y @ ex.P @ y == pytest.approx(chk.max_next_level, rel=1e-6)
    assert chk.max_next_level >= chk.sampled_next_level


def test_repaired_ingredients_satisfy_assumption_2_1() -> None:
    ex, V, D = _sets(d_max=0.008)
    ing = TerminalIngredients(REPAIRED_P, 1.0, REPAIRED_K, S=REPAIRED_S)
    chk = check_terminal_ingredients(ex.system, ing, ex.Q, ex.R, V, D, ex.x_max, ex.u_max)
    assert chk.holds
    assert chk.invariance_margin > 0.01
    assert chk.decrease_max <= 1e-12
    # and they fail for the printed disturbance bound 0.01 (no design exists there)
    _, _, D10 = _sets()
    chk10 = check_terminal_ingredients(ex.system, ing, ex.Q, ex.R, V, D10, ex.x_max, ex.u_max)
    assert chk10.invariance_margin < 0


def test_guaranteed_cost_lmi_reproduces_the_printed_ingredients_approximately() -> None:
    ex, V, _ = _sets()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        P, K = guaranteed_cost_terminal(ex.system, ex.Q, ex.R, V)
    assert np.max(np.abs(P - ex.P) / np.abs(ex.P)) < 0.1
    assert np.max(np.abs(K - ex.K_f) / np.abs(ex.K_f)) < 0.3
    # it is the exact guaranteed-cost certificate on the linearisation's vertices
    for A, B in quasi_lpv_vertices(ex.system, V, np.zeros(2), np.zeros(1)):
        Acl = A + B @ K
        M = Acl.T @ P @ Acl - P + ex.Q + K.T @ ex.R @ K
        assert np.linalg.eigvalsh(M).max() <= 1e-4 * np.abs(P).max()


def test_quasi_lpv_vertices_contain_the_increments() -> None:
    """F(x, u, v, 0) - F(0, 0, v, 0) ∈ {A x + B u} over the vertex hull (entrywise)."""
    ex, V, _ = _sets()
    box = np.array([0.3, 0.3])
    verts = quasi_lpv_vertices(ex.system, V, box, ex.u_max)
    A = np.array([a for a, _ in verts])
    B = np.array([b for _, b in verts])
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.uniform(-box, box)
        u = rng.uniform(-ex.u_max, ex.u_max)
        v = rng.uniform(*ex.parameter_box())
        inc = ex.system.step(x, u, v) - ex.system.step(np.zeros(2), np.zeros(1), v)
        # this system is exactly x + B(x) u + G(v) x: the increment is A(v) x + B(x) u
        lo = (np.minimum(A.min(0) @ np.maximum(x, 0), A.max(0) @ np.maximum(x, 0))
              + np.minimum(A.min(0) @ np.minimum(x, 0), A.max(0) @ np.minimum(x, 0)))
        hi = A.max(0) @ np.maximum(x, 0) + A.min(0) @ np.minimum(x, 0)
        blo = np.minimum(B.min(0) @ u, B.max(0) @ u)
        bhi = np.maximum(B.min(0) @ u, B.max(0) @ u)
        assert np.all(inc >= lo + blo - 1e-12) and np.all(inc <= hi + bhi + 1e-12)


def _bilinear_system() -> AffineNonlinearSystem:
    """A double integrator with multiplicative uncertainty g(x) v = 0.05 diag(x) v."""
    return AffineNonlinearSystem(
        lambda x, u: ca.vertcat(x[0] + 0.1 * x[1] + 0.005 * u[0], x[1] + 0.1 * u[0]),
        lambda x, u: 0.05 * ca.diag(x), 2, 1, 2,
    )


def test_design_by_lmi_passes_its_own_verification() -> None:
    sys = _bilinear_system()
    V = Zonotope.from_box([-1.0, -1.0], [1.0, 1.0])
    D = Zonotope.from_box([-0.001, -0.001], [0.001, 0.001])
    Q, R = np.eye(2), np.eye(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ing, chk = design_terminal_ingredients(
            sys, Q, R, V, D, [5.0, 5.0], [2.0], regions=[5.0], lambdas=[0.8, 0.9, 0.95],
            search=False,
        )
    assert chk.holds and chk.invariance_margin >= 0
    again = check_terminal_ingredients(sys, ing, Q, R, V, D, [5.0, 5.0], [2.0], seed=7)
    assert again.holds
    # sampled closed loop under the terminal law stays in X_f (Assumption 2.1 (1))
    rng = np.random.default_rng(1)
    L = np.linalg.cholesky(np.linalg.inv(ing.S))
    for _ in range(300):
        z = rng.standard_normal(2)
        x = L @ (z / np.linalg.norm(z)) * np.sqrt(ing.level)
        y = sys.step(x, ing.K @ x, rng.uniform(-1, 1, 2), rng.uniform(-0.001, 0.001, 2))
        assert y @ ing.S @ y <= ing.level


def test_design_refuses_an_uncertainty_acting_at_the_origin() -> None:
    sys = AffineNonlinearSystem.from_linear([[1.0]], [[1.0]], [[1.0]])
    V = Zonotope.from_box([-1.0], [1.0])
    with pytest.raises(ValueError, match="g\\(0, 0\\) = 0"):
        design_terminal_ingredients(sys, np.eye(1), np.eye(1), V, Zonotope.from_box([-1e-3],
                                    [1e-3]), [1.0], [1.0])


def test_checks_validate_their_input() -> None:
    ex, V, D = _sets()
    ing = TerminalIngredients(ex.P, ex.c_f, ex.K_f)
    with pytest.raises(TypeError, match="V must be an ampc.sets.Zonotope"):
        check_terminal_ingredients(ex.system, ing, ex.Q, ex.R, Polytope.box([0, 0], [1, 1]),
                                   D, ex.x_max, ex.u_max)
    with pytest.raises(ValueError, match="level"):
        TerminalIngredients(ex.P, -1.0, ex.K_f)
    with pytest.raises(ValueError, match="P"):
        TerminalIngredients(-ex.P, 1.0, ex.K_f)
