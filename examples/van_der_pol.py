"""A Van der Pol oscillator with an uncertain stiffness, written as engineers write it:
self-triggered adaptive vs periodic robust min-max MPC (Ch. 4 of the thesis).

A user's own system, not in the thesis, given by its continuous-time equations with
named states, input and parameter (and units)::

    x1' = x2
    x2' = -x1 + mu (1 - x1^2) x2 + u + theta x1,   mu = 0.5, theta in [-0.2, 0.2]

:func:`ampc.models.expressions.expression_system` parses the expressions by an
allow-list into CasADi and samples them with ``dt = 0.1`` by forward Euler, which keeps
the model affine in ``theta`` (the form (2.13) ``x+ = f(x, u) + g(x, u) theta``).
Controllers: :class:`~ampc.control.SelfTriggeredMinMaxMPC` with ``adaptive=True`` (its
parameter set from :class:`~ampc.estimation.ZonotopicSetMembership`) and the periodic
robust P0 (``H_max = 1``, ``adaptive=False``). The terminal ingredients (Assumption 2.1)
were designed for these data by :func:`ampc.control.minmax_design.
design_terminal_ingredients` (``--design`` runs it again, about a minute) and are
verified at every run. Prints ``J_p``, ``H_s`` and the audit of each controller, saves
``van_der_pol.png`` (axes named with units) and ``van_der_pol.csv`` (the adaptive run's
time series) and pickles the adaptive controller (``van_der_pol_controller.pkl``) so the
design need not be repeated.

Run: ``python examples/van_der_pol.py [--quick] [--out DIR]``; the same loop from the
configuration file: ``ampc run --config examples/van_der_pol.yaml``.
"""

from __future__ import annotations

import argparse
import pickle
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
from ampc.sim import ConstraintSpec, simulate
from ampc.sim import metrics as m

DT = 0.1
DYNAMICS = ["x2", "-x1 + mu*(1 - x1**2)*x2 + u + theta*x1"]
THETA_LOW, THETA_HIGH, THETA_TRUE = -0.2, 0.2, 0.1
X_MAX, U_MAX = np.array([2.0, 2.0]), np.array([2.0])
Q, R = np.eye(2), np.eye(1)
X0 = np.array([0.5, 0.0])
N = 4

#: design_terminal_ingredients(system(), Q, R, V, {0}, X_MAX, U_MAX) for the data above.
TERMINAL = {
    "P": [[6371.021994203944, 1788.95240544947], [1788.95240544947, 2473.7611693952263]],
    "K": [[-1.3316883507208315, -1.9560921668194038]],
    "S": [[2.4561721140406254, 0.6870851105762837], [0.6870851105762837, 0.957212976219022]],
    "level": 1.0,
}


def system():
    """The sampled oscillator in the form (2.13), with named signals."""
    return expression_system(
        ["x1", "x2"], ["u"], DYNAMICS, parameters=["theta"], constants={"mu": 0.5},
        outputs={"position": "x1"}, units={"x1": "m", "x2": "m/s", "u": "N", "time": "s"},
        continuous=True, dt=DT, method="euler")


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
                    help="design the terminal ingredients again (about a minute)")
    args = ap.parse_args(argv)
    steps = 3 if args.quick else 30
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    sys_ = system()
    V = Zonotope.from_box([THETA_LOW], [THETA_HIGH])
    D = Zonotope(np.zeros(2))  # no additive disturbance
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
    for label, adaptive, h_max in (("ST-AMPC (adaptive)", True, 3),
                                   ("P0 (periodic robust)", False, 1)):
        cfg = MinMaxConfig(H_max=h_max, adaptive=adaptive, name=label)
        ctrl = SelfTriggeredMinMaxMPC(sys_, Q, R, N, term, V, D, 0.0, X_MAX, U_MAX, cfg)
        plant = NonlinearPlant(sys_, [THETA_TRUE], dt=DT)
        est = ZonotopicSetMembership(sys_, V, D, 0.0) if adaptive else None
        res = simulate(plant, ctrl, X0, steps, estimator=est, constraints=cons,
                       seed=args.seed)
        results[label] = res
        J_p = m.cumulative_quadratic_cost(res.state, res.input, Q, R)
        H_s = steps / m.number_of_solves(res.sampled)
        audit = res.audit.as_dict()
        clean = clean and audit_clean(audit)
        print(f"{label:22s} J_p = {J_p:8.4f}  H_s = {H_s:5.2f}   audit {audit}")
        if adaptive:
            res.to_csv(out / "van_der_pol.csv")
            (out / "van_der_pol_controller.pkl").write_bytes(pickle.dumps(ctrl))

    path = plot_results(results, out / "van_der_pol.png",
                        input_bounds=[(-U_MAX[0], U_MAX[0])],
                        title=f"Van der Pol, theta* = {THETA_TRUE} in [{THETA_LOW}, {THETA_HIGH}]")
    print(f"figure: {path}")
    return 0 if clean else 3


if __name__ == "__main__":
    sys.exit(main())
