"""A continuous stirred tank reactor with an uncertain heat of reaction: self-triggered
adaptive vs periodic robust min-max MPC (Ch. 4 of the thesis).

A user's own system, not in the thesis, in dimensionless deviations from its operating
point (concentration ``c``, temperature ``T``, coolant input ``u``). The reaction rate's
deviation ``r(c, T) = ks ((1 + c) e^{gamma T / (1 + T)} - 1)`` consumes the reactant and
heats the tank by ``theta r``, the heat of reaction ``theta`` unknown in ``[0.5, 1.5]``::

    c' = -c / tau - r(c, T)
    T' = -T / tau - kappa T + theta r(c, T) + u

:func:`ampc.models.expressions.expression_system` parses the expressions into CasADi and
samples them with ``dt = 0.1`` by forward Euler (affine in ``theta``: the form (2.13)),
with an additive disturbance ``|d|_inf <= 0.001``. Controllers: the self-triggered
adaptive :class:`~ampc.control.SelfTriggeredMinMaxMPC` (Algorithm 4.2, its parameter set
from :class:`~ampc.estimation.ZonotopicSetMembership`) and the periodic robust P0
(``H_max = 1``, ``adaptive=False``). The terminal ingredients (Assumption 2.1) were
designed for these data by :func:`ampc.control.minmax_design.design_terminal_ingredients`
(``--design`` runs it again, minutes) and are verified at every run. Prints ``J_p``,
``H_s`` and the audit of each controller and saves ``cstr.png``.

Run: ``python examples/cstr.py [--quick] [--out DIR]``; the same loop from the
configuration file: ``ampc run --config examples/cstr.yaml``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ampc.control import MinMaxConfig, SelfTriggeredMinMaxMPC
from ampc.control.minmax_design import (
    TerminalIngredients,
    check_terminal_ingredients,
    design_terminal_ingredients,
)
from ampc.estimation import ZonotopicSetMembership
from ampc.models import NonlinearPlant
from ampc.models.expressions import expression_system
from ampc.plots import plot_results
from ampc.sets import Polytope, Zonotope
from ampc.sim import ConstraintSpec, UniformBox, simulate
from ampc.sim import metrics as m

DT = 0.1
RATE = "ks*((1 + c)*exp(gamma*T/(1 + T)) - 1)"
DYNAMICS = [f"-c/tau - {RATE}", f"-T/tau - kappa*T + theta*{RATE} + u"]
CONSTANTS = {"tau": 1.0, "ks": 0.5, "gamma": 2.0, "kappa": 1.0}
THETA_LOW, THETA_HIGH, THETA_TRUE = 0.5, 1.5, 1.2
DBAR = 0.001
X_MAX, U_MAX = np.array([0.5, 0.5]), np.array([1.0])
Q, R = np.eye(2), 0.1 * np.eye(1)
X0 = np.array([0.3, -0.2])
N = 5

#: design_terminal_ingredients(system(), Q, R, V, D, X_MAX, U_MAX) for the data above.
TERMINAL = {
    "P": [[10.907190975712656, -1.4156524367715406], [-1.4156524367715406, 14.204884778670689]],
    "K": [[0.9755486609736324, -5.0649035973471035]],
    "S": [[27.071498764418607, 1.7662076591754126e-05],
          [1.7662076591754126e-05, 27.071498764430565]],
    "level": 1.0,
}


def system():
    """The sampled reactor in the form (2.13), with named signals."""
    return expression_system(
        ["c", "T"], ["u"], DYNAMICS, parameters=["theta"], constants=CONSTANTS,
        outputs={"temperature": "T"}, continuous=True, dt=DT, method="euler")


def audit_clean(audit: dict[str, int | None]) -> bool:
    """Every audited count is zero (``None``: not checked)."""
    return all(v in (0, None) for v in audit.values())


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few steps only")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"),
                    help="folder of the figure (default: examples/out/)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--design", action="store_true",
                    help="design the terminal ingredients again (minutes)")
    args = ap.parse_args(argv)
    steps = 3 if args.quick else 30
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    sys_ = system()
    V = Zonotope.from_box([THETA_LOW], [THETA_HIGH])
    D = Zonotope.from_box(-DBAR * np.ones(2), DBAR * np.ones(2))
    if args.design:
        term, chk = design_terminal_ingredients(sys_, Q, R, V, D, X_MAX, U_MAX)
    else:
        term = TerminalIngredients(np.array(TERMINAL["P"]), TERMINAL["level"],
                                   np.array(TERMINAL["K"]), S=np.array(TERMINAL["S"]))
        chk = check_terminal_ingredients(sys_, term, Q, R, V, D, X_MAX, U_MAX)
    print(f"terminal ingredients (Assumption 2.1) hold: {chk.holds}")
    if not chk.holds:
        print(f"check: {chk.as_dict()}")
        return 3

    cons = ConstraintSpec(state=Polytope.box(-X_MAX, X_MAX), input=Polytope.box(-U_MAX, U_MAX))
    results, clean = {}, True
    for label, adaptive, h_max in (("ST-AMPC (adaptive)", True, 4),
                                   ("P0 (periodic robust)", False, 1)):
        cfg = MinMaxConfig(H_max=h_max, adaptive=adaptive, name=label)
        ctrl = SelfTriggeredMinMaxMPC(sys_, Q, R, N, term, V, D, 0.0, X_MAX, U_MAX, cfg)
        plant = NonlinearPlant(sys_, [THETA_TRUE], UniformBox.symmetric(DBAR, 2), dt=DT)
        est = ZonotopicSetMembership(sys_, V, D, 0.0) if adaptive else None
        res = simulate(plant, ctrl, X0, steps, estimator=est, constraints=cons,
                       seed=args.seed)
        results[label] = res
        J_p = m.cumulative_quadratic_cost(res.state, res.input, Q, R)
        H_s = steps / m.number_of_solves(res.sampled)
        audit = res.audit.as_dict()
        clean = clean and audit_clean(audit)
        print(f"{label:22s} J_p = {J_p:8.4f}  H_s = {H_s:5.2f}   audit {audit}")

    path = plot_results(results, out / "cstr.png", input_bounds=[(-U_MAX[0], U_MAX[0])],
                        title=f"CSTR, heat of reaction theta* = {THETA_TRUE}")
    print(f"figure: {path}")
    return 0 if clean else 3


if __name__ == "__main__":
    sys.exit(main())
