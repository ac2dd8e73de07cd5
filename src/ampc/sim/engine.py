"""The closed-loop engine: :func:`simulate` wires plant, estimator and controller.

It is the only place that knows about time (``docs/architecture.md``, "Interfaces"). At
each sampling instant ``k`` it

1. updates the estimator with the previous sample, the inputs applied since and ``x_k``
   (for ``k > 0``);
2. asks the controller for a :class:`~ampc.control.base.ControlAction`;
3. applies the action's input rows open loop, one plant step each (a self-triggered
   controller returns ``m > 1`` rows; the steps in between are not sampled), truncating
   at ``steps``;

and logs every step into a :class:`~ampc.sim.result.SimulationResult` with the guarantee
:class:`~ampc.sim.result.Audit` and the metrics of :mod:`ampc.sim.metrics`. At every
plant step it also checks the true system against the declared
:class:`~ampc.models.base.Premises` (prior parameter set, disturbance set, rate bound).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from ampc._validation import as_int, as_scalar, as_vector
from ampc.control.base import ControlAction, Controller, SolveStatus
from ampc.estimation.base import Estimator
from ampc.models.base import Plant, Premises
from ampc.models.naming import Variables
from ampc.sim import metrics as _metrics
from ampc.sim.result import Audit, ConstraintSpec, SimulationResult

__all__ = ["count_constraint_violations", "count_set_growth", "simulate"]

log = logging.getLogger(__name__)


def _contains(s: Any, p: np.ndarray, tol: float) -> bool:
    return bool(np.all(s.contains(p, tol=tol)))


def _violates(constraints: ConstraintSpec, x: np.ndarray, u: np.ndarray | None) -> bool:
    tol = constraints.tol
    if constraints.state is not None and not _contains(constraints.state, x, tol):
        return True
    if u is None:
        return False
    if constraints.input is not None and not _contains(constraints.input, u, tol):
        return True
    if constraints.mixed is not None:
        F, G = constraints.mixed
        if np.any(np.asarray(F) @ x + np.asarray(G) @ u > 1.0 + tol):
            return True
    return False


#: Relative tolerance of the set-growth audit (rounding of the size measure).
SET_GROWTH_RTOL = 1e-12


def count_set_growth(set_size: np.ndarray, rtol: float = SET_GROWTH_RTOL) -> int:
    """Instants at which a set the thesis proves non-increasing grew (``size`` increased).

    ``set_size[j+1] > set_size[j] (1 + rtol)`` counts as growth; ``rtol`` absorbs the
    rounding of the size measure (e.g. ``sigma = sqrt(psi) sigma_hat``).
    """
    size = np.asarray(set_size, dtype=float)
    if size.size < 2:
        return 0
    return int(np.count_nonzero(size[1:] > size[:-1] + rtol * np.abs(size[:-1])))


def count_constraint_violations(
    state: np.ndarray, inputs: np.ndarray, constraints: ConstraintSpec | None
) -> int | None:
    """Number of steps ``k`` at which ``x_k``, ``u_k`` or ``(x_k, u_k)`` break a constraint.

    ``state`` has ``K + 1`` rows and ``inputs`` ``K`` rows; the final state ``x_K`` is
    checked against the state constraint alone (it counts as one more step). ``None``
    without constraints: nothing was checked (not "no violation").
    """
    if constraints is None:
        return None
    x = np.asarray(state, dtype=float)
    u = np.asarray(inputs, dtype=float)
    if x.ndim != 2 or u.ndim != 2 or x.shape[0] != u.shape[0] + 1:
        raise ValueError(
            f"state must have one more row than inputs, got {x.shape} and {u.shape}"
        )
    n = sum(_violates(constraints, x[k], u[k]) for k in range(u.shape[0]))
    return int(n + _violates(constraints, x[-1], None))


class _PremiseCheck:
    """Counts the plant steps at which the true system broke a declared premise.

    Each count stays ``None`` while nothing was checked (no such premise declared, or
    the plant reports no true parameter / no disturbance).
    """

    def __init__(self, premises: Premises) -> None:
        self.premises = premises
        self.outside_prior: int | None = None
        self.outside_disturbance: int | None = None
        self.rate_exceeded: int | None = None
        self._previous: np.ndarray | None = None

    @staticmethod
    def _add(count: int | None, broken: bool) -> int:
        return (count or 0) + int(broken)

    def step(self, plant: Plant, k: int) -> None:
        """Check the parameter acting over step ``k`` and the disturbance it added."""
        p = self.premises
        if p.parameter_set is not None or p.parameter_rate is not None:
            truth = plant.true_parameter(k)
            theta = None if truth is None else np.asarray(truth, dtype=float).ravel()
            if theta is not None and p.parameter_set is not None:
                inside = _contains(p.parameter_set, theta, p.tol)
                self.outside_prior = self._add(self.outside_prior, not inside)
            if theta is not None and p.parameter_rate is not None and self._previous is not None:
                change = float(np.linalg.norm(theta - self._previous, ord=p.rate_norm))
                self.rate_exceeded = self._add(self.rate_exceeded,
                                               change > p.parameter_rate + p.tol)
            elif theta is not None and p.parameter_rate is not None:
                self.rate_exceeded = self.rate_exceeded or 0
            self._previous = theta
        if p.disturbance_set is not None:
            d = plant.applied_disturbance(k)
            if d is not None:
                inside = _contains(p.disturbance_set, np.asarray(d, dtype=float).ravel(), p.tol)
                self.outside_disturbance = self._add(self.outside_disturbance, not inside)


def _plant_variables(plant: Plant, n_x: int, n_u: int) -> Variables | None:
    """The plant's signal names when they fit its dimensions (``None`` otherwise)."""
    variables = getattr(plant, "variables", None)
    if not isinstance(variables, Variables):
        return None
    if len(variables.states) != n_x or len(variables.inputs) != n_u:
        return None
    return variables


def _named_vector(name: str, value: Any, n_x: int, variables: Variables | None) -> np.ndarray:
    """``value`` as a state vector; an error names the states (and a non-finite one)."""
    try:
        return as_vector(name, value, n_x)
    except ValueError as exc:
        if variables is None:
            raise
        arr = np.asarray(value, dtype=float).ravel()
        bad = [n for n, v in zip(variables.states, arr, strict=False) if not np.isfinite(v)]
        where = f" ({', '.join(bad)} non-finite)" if bad and arr.size == n_x else ""
        raise type(exc)(f"{exc}{where}; the states are {', '.join(variables.states)}") from None


def _outputs(plant: Plant, X: np.ndarray, U: np.ndarray) -> np.ndarray | None:
    """``y_k = h(x_k, u_k)`` for every step with an input (``None``: no output map)."""
    output = getattr(plant, "output", None)
    if output is None or U.shape[0] == 0 or output(X[0], U[0]) is None:
        return None
    return np.vstack([np.asarray(output(X[k], U[k]), dtype=float).ravel()
                      for k in range(U.shape[0])])


def simulate(
    plant: Plant,
    controller: Controller,
    x0: Sequence[float] | np.ndarray,
    steps: int,
    estimator: Estimator | None = None,
    constraints: ConstraintSpec | None = None,
    seed: int | None = None,
    progress: bool = False,
    weights: tuple[np.ndarray, np.ndarray] | None = None,
    premises: Premises | None = None,
) -> SimulationResult:
    """Run one closed loop for ``steps`` plant steps.

    Parameters
    ----------
    plant
        The true system; ``plant.reset(seed)`` is called first. Its ``dt`` attribute,
        if any, is the sampling period (default 1.0).
    controller
        Reset with ``x0``, then asked for an action at each sampling instant.
    x0
        Initial state, shape ``(n_x,)``.
    steps
        Number of plant steps ``K >= 1``.
    estimator
        Optional; reset first, updated at every sampling instant ``k > 0`` and once more
        at the final instant ``K`` (so the log holds ``S + 1`` estimates). Without one
        the audit's ``estimator_excluded_truth`` is ``None`` ("not checked"); a
        controller that declares ``requires_estimate`` refuses to run without one.
    constraints
        What the audit checks (``None``: no constraint audit; the audit's
        ``constraint_violations`` is then ``None``, "not checked").
    seed
        Seed of the plant's disturbance / parameter generators.
    progress
        Show a tqdm progress bar.
    weights
        ``(Q, R)``: when given, the metrics include the cumulative and the average
        quadratic cost (Sec. 3.5) of the run.
    premises
        The assumptions the run's guarantee rests on (:class:`~ampc.models.base.Premises`:
        prior parameter set, disturbance set, rate bound), checked against the true
        system at every plant step. A premise not given here is taken from the
        estimator's :attr:`~ampc.estimation.base.Estimator.premises`; one that neither
        declares is not checked (its audit count is ``None``). A run that breaks one is
        "without a guarantee" (:attr:`Audit.guaranteed` is False, :attr:`Audit.clean`
        too).

    Returns
    -------
    SimulationResult
        Every field filled (``output``: ``y_k = plant.output(x_k, u_k)`` when the plant
        has an output map; ``variables``: the plant's signal names and units);
        ``metrics`` holds ``number_of_solves``, ``average_sampling_interval``,
        ``solver_failures``, ``median_solve_ms``,
        ``p95_solve_ms``, ``max_solve_ms`` (and the costs with ``weights``).

    Raises
    ------
    TypeError
        For a plant, controller, estimator, constraints or premises of the wrong type.
    ValueError
        For invalid ``x0``, ``steps`` or ``plant.dt``, and for a missing ``estimator``
        when the controller declares ``requires_estimate`` (checked before any work).

    Notes
    -----
    The audit's containment check at sampling instant ``k`` asks whether the estimator's
    set (after the update with ``x_k``) contains ``plant.true_parameter(k)``, the
    parameter acting over the next step; for constant parameters this is ``theta*``.
    An estimator's :class:`~ampc.errors.EmptySetError` propagates: it means an
    assumption was violated and the run is not meaningful.
    """
    if not isinstance(plant, Plant):
        raise TypeError(f"plant must be an ampc Plant, got {type(plant).__name__}")
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must be an ampc Controller, got {type(controller).__name__}")
    if estimator is not None and not isinstance(estimator, Estimator):
        raise TypeError(f"estimator must be an ampc Estimator, got {type(estimator).__name__}")
    if estimator is None and getattr(controller, "requires_estimate", False):
        raise ValueError(
            f"estimator is required: controller "
            f"{getattr(controller, 'name', type(controller).__name__)!r} "
            f"({type(controller).__name__}) acts on the estimator's estimate; pass "
            "estimator=... to simulate()"
        )
    as_int("steps", steps)
    if constraints is not None and not isinstance(constraints, ConstraintSpec):
        raise TypeError("constraints must be an ampc.sim.ConstraintSpec or None")
    if premises is not None and not isinstance(premises, Premises):
        raise TypeError("premises must be an ampc.sim.Premises or None")
    declared = premises if premises is not None else Premises()
    if estimator is not None:
        declared = declared.merged(estimator.premises)
    check = _PremiseCheck(declared)
    steps = int(steps)
    n_x = int(getattr(plant, "n_x", np.asarray(x0).size))
    n_u = int(plant.n_u)
    variables = _plant_variables(plant, n_x, n_u)
    x0a = _named_vector("x0", x0, n_x, variables)
    name = str(getattr(controller, "name", type(controller).__name__))
    dt = float(getattr(plant, "dt", 1.0))
    as_scalar("plant.dt", dt, positive=True)

    plant.reset(seed)
    controller.reset(x0a.copy())
    if estimator is not None:
        estimator.reset()

    X = np.empty((steps + 1, n_x))
    U = np.empty((steps, n_u))
    X[0] = x0a
    sampled = np.zeros(steps, dtype=bool)
    infos: list[Any] = []
    theta_hat: list[np.ndarray] = []
    set_size: list[float] = []
    truths: list[np.ndarray | None] = []
    excluded = 0
    checked = 0  # instants at which the containment of the truth was checked

    def observe(k: int) -> None:
        nonlocal excluded, checked
        truth = plant.true_parameter(k)
        truths.append(None if truth is None else np.asarray(truth, dtype=float).ravel())
        if estimator is None:
            return
        est = estimator.estimate
        theta_hat.append(np.asarray(est.theta_hat, dtype=float).ravel())
        set_size.append(float(est.size))
        if truth is not None:
            checked += 1
            if not estimator.contains(np.asarray(truth, dtype=float)):
                excluded += 1

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc=name, leave=False)

    observe(0)
    k = 0
    k_prev = 0
    try:
        while k < steps:
            if k > 0 and estimator is not None:
                estimator.update(X[k_prev], U[k_prev:k], X[k])
                observe(k)
            elif k > 0:
                observe(k)
            action = controller.act(X[k].copy(), k, estimator.estimate if estimator else None)
            if not isinstance(action, ControlAction):
                raise TypeError(
                    f"controller {name!r} returned {type(action).__name__}, not a ControlAction"
                )
            u = np.asarray(action.inputs, dtype=float)
            if u.ndim != 2 or u.shape[1] != n_u:
                raise ValueError(
                    f"controller {name!r} returned inputs of shape {u.shape}; "
                    f"expected (m, {n_u}) for a plant with n_u = {n_u}"
                )
            infos.append(action.info)
            k_prev = k
            sampled[k] = True
            for row in u[: steps - k]:
                U[k] = row
                x_next = np.asarray(plant.step(X[k].copy(), row.copy(), k), dtype=float)
                X[k + 1] = _named_vector(f"plant.step(x, u, {k})", x_next.ravel(), n_x,
                                         variables)
                check.step(plant, k)
                k += 1
                if bar is not None:
                    bar.update(1)
        if estimator is not None:
            estimator.update(X[k_prev], U[k_prev:steps], X[steps])
        observe(steps)
    finally:
        if bar is not None:
            bar.close()

    Y = _outputs(plant, X, U)
    S = len(infos)
    solve_time = np.array([float(getattr(i, "solve_time", np.nan)) for i in infos])
    status = np.array([str(getattr(i, "status", "")) for i in infos])
    cost = np.array([float(getattr(i, "cost", np.nan)) for i in infos])
    failures = int(sum(bool(getattr(i, "failed", False)) for i in infos))
    slack = int(sum(bool(getattr(i, "slack_active", False)) for i in infos))
    for j, info in enumerate(infos):
        if getattr(info, "status", None) == SolveStatus.FALLBACK:
            log.debug("%s: decision %d used fallback %s", name, j, info.fallback)

    true_par = None
    if truths and all(t is not None for t in truths):
        true_par = np.vstack([t for t in truths if t is not None])  # all are, see above
    growth = (
        count_set_growth(np.array(set_size))
        if estimator is not None and getattr(estimator, "set_monotone", False)
        else 0
    )
    audit = Audit(
        constraint_violations=count_constraint_violations(X, U, constraints),
        solver_failures=failures,
        # None: no estimator, or no true parameter to check (not "never excluded")
        estimator_excluded_truth=excluded if checked else None,
        slack_steps=slack,
        set_growth_steps=growth,
        parameter_outside_prior=check.outside_prior,
        disturbance_outside_set=check.outside_disturbance,
        parameter_rate_exceeded=check.rate_exceeded,
        tolerances={
            "constraint": float(constraints.tol) if constraints is not None else float("nan"),
            "estimator_contains": 1e-9,
            "set_growth_relative": SET_GROWTH_RTOL,
            "premises": float(declared.tol),
        },
    )

    met: dict[str, float] = {
        "number_of_solves": float(S),
        "average_sampling_interval": _metrics.average_sampling_interval(sampled, dt),
        "solver_failures": float(failures),
    }
    if S and np.all(np.isfinite(solve_time)) and np.all(solve_time >= 0):
        st = _metrics.solve_time_stats(solve_time)
        met.update({f"{k_.replace('_ms', '')}_solve_ms": v for k_, v in st.items()})
    if weights is not None:
        Q, R = weights
        met["cumulative_cost"] = _metrics.cumulative_quadratic_cost(X, U, Q, R)
        met["average_cost"] = _metrics.average_quadratic_cost(X, U, Q, R)

    return SimulationResult(
        controller=name,
        dt=dt,
        time=dt * np.arange(steps + 1),
        state=X,
        input=U,
        sampled=sampled,
        solve_time=solve_time,
        solver_status=status,
        cost=cost,
        theta_hat=np.vstack(theta_hat) if estimator is not None else None,
        set_size=np.array(set_size) if estimator is not None else None,
        true_parameter=true_par,
        infos=tuple(infos),
        audit=audit,
        metrics=met,
        output=Y,
        variables=variables,
    )
