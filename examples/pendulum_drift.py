"""A damped pendulum whose gravity and damping coefficients drift slowly: self-triggered
adaptive vs robust min-max MPC (Ch. 4 of the thesis).

A user's own system, not in the thesis: ``phi'' = -a sin(phi) - b phi' + u`` with
``v = (a, b)`` unknown and drifting inside a box ``V`` at a rate ``||v+ - v|| <= delta``,
discretised by forward Euler (period ``dt``, ``x = (phi, phi')``) into the form (2.13)
``x+ = f(x, u) + g(x, u) v + d`` with ``f = (phi + dt phi', phi' + dt u)``,
``g = [[0, 0], [-dt sin(phi), -dt phi']]`` and ``||d||_inf <= dbar``.

Controllers: :class:`~ampc.control.SelfTriggeredMinMaxMPC` with ``adaptive=True`` (its
parameter set from :class:`~ampc.estimation.ZonotopicSetMembership`) against the same
with ``adaptive=False`` (robust, the whole ``V``). The terminal ingredients (Assumption 2.1)
were designed for these data by :func:`ampc.control.minmax_design.
design_terminal_ingredients` (``--design`` runs it again, ~10 s) and are verified at
every run by :func:`~ampc.control.minmax_design.check_terminal_ingredients`.
Prints ``J_p`` (cumulative cost), ``H_s`` (mean triggering interval) and the audit of
each controller and saves ``pendulum_drift.png``.

Run: ``python examples/pendulum_drift.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import casadi as ca  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ampc.control import MinMaxConfig, SelfTriggeredMinMaxMPC  # noqa: E402
from ampc.control.minmax_design import (  # noqa: E402
    TerminalIngredients,
    check_terminal_ingredients,
    design_terminal_ingredients,
)
from ampc.estimation import ZonotopicSetMembership  # noqa: E402
from ampc.models import AffineNonlinearSystem, NonlinearPlant  # noqa: E402
from ampc.sets import Polytope, Zonotope  # noqa: E402
from ampc.sim import ConstraintSpec, DriftingParameter, UniformBox, simulate  # noqa: E402
from ampc.sim import metrics as m  # noqa: E402

DT = 0.1
V_LOW, V_HIGH = np.array([0.5, 0.0]), np.array([2.0, 0.6])   # box V of v = (a, b)
DELTA = 0.005        # drift rate bound ||v_{k+1} - v_k||
DBAR = 0.002         # ||d||_inf
X_MAX, U_MAX = np.array([1.0, 2.0]), np.array([2.0])
Q, R = np.eye(2), 0.1 * np.eye(1)
X0 = np.array([0.9, -0.6])
N = 5
H_MAX = 4            # at most N - 1

#: design_terminal_ingredients(system(), Q, R, V, D, X_MAX, U_MAX) for the data above.
TERMINAL = {
    "P": [[51.52942586683814, 20.839116277151955], [20.839116277151955, 19.567257715262524]],
    "K": [[-0.0059510922979913615, -2.00115619855996]],
    "S": [[1.0398472259173386, 0.2035559341040033], [0.2035559341040033, 1.0398472248060666]],
    "level": 1.0,
}


def system() -> AffineNonlinearSystem:
    """The discretised pendulum in the form (2.13)."""

    def f(x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.vertcat(x[0] + DT * x[1], x[1] + DT * u[0])

    def g(x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.vertcat(ca.horzcat(0, 0), ca.horzcat(-DT * ca.sin(x[0]), -DT * x[1]))

    return AffineNonlinearSystem(f, g, 2, 1, 2)



def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few steps only")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"),
                    help="folder of the figure (default: examples/out/)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--design", action="store_true",
                    help="design the terminal ingredients again (~10 s)")
    args = ap.parse_args(argv)
    steps = 4 if args.quick else 40
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    sys_ = system()
    V = Zonotope.from_box(V_LOW, V_HIGH)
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
    for label, adaptive in (("ST-AMPC (adaptive)", True), ("ST-RMPC (robust)", False)):
        cfg = MinMaxConfig(H_max=H_MAX, adaptive=adaptive,
                           name="ST-AMPC" if adaptive else "ST-RMPC")
        ctrl = SelfTriggeredMinMaxMPC(sys_, Q, R, N, term, V, D, DELTA, X_MAX, U_MAX, cfg)
        plant = NonlinearPlant(sys_, DriftingParameter(V_LOW, V_HIGH, DELTA),
                               UniformBox.symmetric(DBAR, 2), dt=DT)
        est = ZonotopicSetMembership(sys_, V, D, DELTA) if adaptive else None
        res = simulate(plant, ctrl, X0, steps, estimator=est, constraints=cons,
                       seed=args.seed)
        results[label] = res
        J_p = m.cumulative_quadratic_cost(res.state, res.input, Q, R)
        H_s = steps / m.number_of_solves(res.sampled)
        audit = res.audit.as_dict()
        clean = clean and res.audit.clean
        print(f"{label:20s} J_p = {J_p:8.4f}  H_s = {H_s:5.2f}   audit {audit}")

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 7))
    for label, res in results.items():
        t = DT * np.arange(res.state.shape[0])
        axes[0].plot(t, res.state[:, 0], label=label)
        axes[1].plot(t, res.state[:, 1], label=label)
        axes[2].step(t[:-1], res.input[:, 0], where="post", label=label)
        trig = np.flatnonzero(res.sampled)
        axes[2].plot(t[trig], res.input[trig, 0], "o", ms=3, color=axes[2].lines[-1].get_color())
    for ax, name, bound in zip(axes, ("angle phi", "rate phi'", "torque u (o: solve)"),
                               (X_MAX[0], X_MAX[1], U_MAX[0]), strict=True):
        ax.axhline(bound, color="k", lw=0.5, ls="--")
        ax.axhline(-bound, color="k", lw=0.5, ls="--")
        ax.set_ylabel(name)
    axes[0].legend()
    axes[2].set_xlabel("time [s]")
    fig.suptitle(f"pendulum, v = (a, b) drifting at <= {DELTA:g} per step")
    fig.tight_layout()
    path = out / "pendulum_drift.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"figure: {path}")
    return 0 if clean else 3


if __name__ == "__main__":
    sys.exit(main())
