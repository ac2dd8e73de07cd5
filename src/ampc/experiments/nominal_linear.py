"""Experiment ``nominal-linear``: nominal MPC on the linear example of Section 3.5.

The system of Section 3.5 (``ampc.models.ch3_linear_example``) with the parameter known
exactly, ``theta = theta* = [-0.2, 0.5]``: no estimation, no adaptation, no tube. It is
the reference point of the Chapter 3 comparison (the performance an adaptive MPC
approaches as its estimate converges) and the smallest end-to-end check of the engine,
the result files and the campaigns.

Controller ``"MPC"``: :class:`ampc.control.nominal.LinearMPC` (problem (2.12)) on
``A(theta*)``, ``B(theta*)`` with the example's ``Q = I_2``, ``R = 1``, ``N = 10``, the
constraints ``|x|_inf <= 17``, ``|u| <= 4``, terminal cost ``P`` from the discrete
algebraic Riccati equation (:func:`ampc.lmi.lqr`) and terminal set the maximal
positively invariant set of ``A + B K_lqr`` inside
``{x : |x|_inf <= 17, |K_lqr x| <= 4}`` (:func:`ampc.invariance.maximal_positive_invariant`),
which makes (2.12) recursively feasible and the origin asymptotically stable.
``x0 = [8, 8]``; 30 steps (quick: 10).

Metrics, per run: ``J_p_bar`` (the index of Sec. 3.5, ``sum_{k=0}^{T} (x'Qx + u'Ru) / T``,
:func:`ampc.sim.metrics.average_quadratic_cost`), ``J_cumulative`` (the sum itself),
``MSE_x`` (``sum_{k=0}^{T} |x_k|^2 / T``, as Sec. 6.5 defines it), ``MSE_u``
(``sum_{k=0}^{T-1} |u_k|^2 / T``: the same normalisation; no input is applied at ``T``)
and ``solves`` (number of QPs).

Thesis table: none. The thesis reports no numbers for a nominal MPC with the true
parameter (Table 3.1 lists only the adaptive and robust controllers), so ``thesis`` is
``{}`` and the report shows our values only.

Campaigns: :func:`sample_parameters` draws ``theta*`` uniformly in the unit disc
``Theta_0`` and perturbs ``x0`` uniformly within ``+-1`` per component; plant *and* MPC
use the sampled ``theta`` (the nominal MPC has the exact model).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from ampc.experiments.registry import (
    Experiment,
    ExperimentOutput,
    ExperimentParameters,
    ParameterError,
    RunSpec,
    parameter,
    register,
)

__all__ = [
    "EXPERIMENT", "NominalLinearParameters", "design", "run", "sample_parameters", "warm_up",
]

#: The solver stack, imported on first use so that ``ampc list`` stays fast (CVXPY and
#: CasADi take seconds to import); campaign workers import it early through warm_up().
_HEAVY_MODULES = ("ampc.control.nominal", "ampc.invariance", "ampc.lmi", "ampc.models",
                  "ampc.sets", "ampc.sim")


def warm_up() -> None:
    """Import the modules a run needs (called on campaign workers before timing starts)."""
    for module in _HEAVY_MODULES:
        importlib.import_module(module)

STEPS = 30
QUICK_STEPS = 10
FIGURE = "nominal_linear_state_input.png"


def design(theta: np.ndarray) -> dict[str, Any]:
    """Model, terminal ingredients and constraints of the nominal MPC for ``theta``.

    Returns
    -------
    dict
        ``example`` (the Sec. 3.5 data), ``A``, ``B``, ``P`` (DARE), ``K`` (LQR gain,
        ``u = K x``), ``X`` and ``U`` (constraint boxes), ``terminal_set``.
    """
    from ampc.invariance import maximal_positive_invariant
    from ampc.lmi import lqr
    from ampc.models import ch3_linear_example
    from ampc.sets import Polytope

    ex = ch3_linear_example()
    A, B = ex.system.A(theta), ex.system.B(theta)
    P, K = lqr(A, B, ex.Q, ex.R)
    X = Polytope.box(-ex.x_max, ex.x_max)
    U = Polytope.box(-ex.u_max, ex.u_max)
    # Under u = K x the input constraint becomes |K x| <= u_max: a state constraint.
    XK = Polytope(np.vstack([X.A, K, -K]), np.concatenate([X.b, ex.u_max, ex.u_max]))
    terminal = maximal_positive_invariant(A + B @ K, XK)
    return {"example": ex, "A": A, "B": B, "P": P, "K": K, "X": X, "U": U,
            "terminal_set": terminal}


#: The data of Sec. 3.5 the parameters default to and are bounded by (the values of
#: ``ampc.models.ch3_linear_example``, repeated here so that declaring them imports no
#: solver stack; a test checks that they agree).
THETA_TRUE = (-0.2, 0.5)
X0 = (8.0, 8.0)
X_MAX = 17.0
#: Bound of the initial state accepted: wider than X, so that a start outside the
#: constraint set can be studied (the audit then reports the violations and failures).
X0_MAX = 100.0


@dataclass(frozen=True)
class NominalLinearParameters(ExperimentParameters):
    """The true parameter (in ``Theta_0``, the unit disc) and the initial state.

    ``x0`` may start outside ``X = {|x|_inf <= 17}`` (up to ``|x0_i| <= 100``): such a run
    is meaningful as a study of infeasible starts, and its audit is not clean.
    """

    theta_1: float = parameter(THETA_TRUE[0], ge=-1.0, le=1.0,
                               doc="theta*_1; (theta_1, theta_2) in the unit disc Theta_0")
    theta_2: float = parameter(THETA_TRUE[1], ge=-1.0, le=1.0,
                               doc="theta*_2; (theta_1, theta_2) in the unit disc Theta_0")
    x0_1: float = parameter(X0[0], ge=-X0_MAX, le=X0_MAX,
                            doc="x0_1 (X is |x|_inf <= 17; outside it the audit is not clean)")
    x0_2: float = parameter(X0[1], ge=-X0_MAX, le=X0_MAX,
                            doc="x0_2 (X is |x|_inf <= 17; outside it the audit is not clean)")

    def check(self) -> None:
        """``theta*`` lies in ``Theta_0`` (the set the thesis's parameter is known to be in)."""
        norm = float(np.hypot(self.theta_1, self.theta_2))
        if norm > 1.0:
            raise ParameterError(
                f"parameters theta_1, theta_2: expected a point of the unit disc Theta_0, "
                f"got ({self.theta_1:g}, {self.theta_2:g}) of norm {norm:.4g}"
            )


def _parameters(spec: RunSpec) -> tuple[np.ndarray, np.ndarray]:
    p = cast(NominalLinearParameters, EXPERIMENT.resolve_parameters(spec.parameters))
    return np.array([p.theta_1, p.theta_2]), np.array([p.x0_1, p.x0_2])


def run(spec: RunSpec) -> ExperimentOutput:
    """Run the nominal MPC closed loop (see the module docstring)."""
    from ampc.control.nominal import LinearMPC
    from ampc.models import LinearParametricPlant
    from ampc.sim import ConstraintSpec, simulate
    from ampc.sim import metrics as m

    theta, x0 = _parameters(spec)
    d = design(theta)
    ex = d["example"]
    mpc = LinearMPC(
        d["A"], d["B"], ex.Q, ex.R, ex.N,
        state_constraints=d["X"],
        input_constraints=d["U"],
        terminal_set=d["terminal_set"],
        terminal_cost=d["P"],
        terminal_gain=d["K"],
        name="MPC",
    )
    plant = LinearParametricPlant(ex.system, theta_true=theta)
    steps = QUICK_STEPS if spec.quick else STEPS
    result = simulate(
        plant, mpc, x0, steps,
        constraints=ConstraintSpec(state=d["X"], input=d["U"]),
        seed=spec.seed,
        progress=spec.progress,
        weights=(ex.Q, ex.R),
    )
    T = result.steps
    metrics = {
        "J_p_bar": m.average_quadratic_cost(result.state, result.input, ex.Q, ex.R),
        "J_cumulative": m.cumulative_quadratic_cost(result.state, result.input, ex.Q, ex.R),
        "MSE_x": m.mse(result.state),
        "MSE_u": float(np.sum(result.input**2) / T),
        "solves": int(m.number_of_solves(result.sampled)),
    }
    return ExperimentOutput(
        results={"MPC": result},
        metrics={"MPC": metrics},
        audit={"MPC": result.audit.as_dict()},
        extra={
            "theta": theta,
            "x0": x0,
            "P": d["P"],
            "K": d["K"],
            "terminal_set": (np.asarray(d["terminal_set"].A), np.asarray(d["terminal_set"].b)),
        },
    )


def figures(output: ExperimentOutput, out_dir: Path) -> list[str]:
    """States and input of the closed loop, with the input bounds."""
    # matplotlib is imported only where figures are drawn (not on campaign workers).
    from ampc.plots import state_input_figure

    state_input_figure(
        output.results,
        Path(out_dir) / FIGURE,
        state_labels=["$x_1$", "$x_2$"],
        input_labels=["$u$"],
        input_bounds=[(-4.0, 4.0)],
        title=r"Nominal MPC, Sec. 3.5 system with $\theta = \theta^*$",
    )
    return [FIGURE]


def sample_parameters(rng: np.random.Generator) -> dict[str, float]:
    """``theta*`` uniform in the unit disc ``Theta_0`` and ``x0 = [8, 8] + U(-1, 1)^2``."""
    # Uniform in the disc: radius sqrt(U(0,1)) (area element), angle U(0, 2 pi).
    radius = float(np.sqrt(rng.uniform()))
    angle = float(rng.uniform(0.0, 2.0 * np.pi))
    dx = rng.uniform(-1.0, 1.0, size=2)
    return {
        "theta_1": radius * np.cos(angle),
        "theta_2": radius * np.sin(angle),
        "x0_1": 8.0 + float(dx[0]),
        "x0_2": 8.0 + float(dx[1]),
    }


EXPERIMENT = register(
    Experiment(
        name="nominal-linear",
        title="Nominal MPC on the Sec. 3.5 linear system with the true parameter",
        thesis_reference="Section 3.5 (system data); no thesis table",
        thesis={},
        controllers=("MPC",),
        metrics=("J_p_bar", "J_cumulative", "MSE_x", "MSE_u", "solves"),
        run=run,
        figures=figures,
        sample_parameters=sample_parameters,
        parameters=NominalLinearParameters,
    )
)
