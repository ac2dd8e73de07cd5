"""Closed-loop result objects: trajectory log, audit and the constraints it is checked on.

These are the contract between the engine (:func:`ampc.sim.simulate`), the metrics, the
experiments and the result files.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ampc._files import atomic_write_bytes
from ampc.models.base import Premises
from ampc.models.naming import Variables

__all__ = [
    "ASSUMPTIONS_HOLD",
    "PREMISE_KEYS",
    "UNCLEAN_KEYS",
    "Audit",
    "ConstraintSpec",
    "Premises",
    "SimulationResult",
    "SupportsContains",
    "audit_status",
    "premises_broken",
]

#: The audit counts of which any non-zero value breaks a guarantee (an unclean audit).
#: ``slack_steps`` are not among them: an active exact-penalty slack is designed behaviour.
UNCLEAN_KEYS: tuple[str, ...] = (
    "constraint_violations",
    "solver_failures",
    "estimator_excluded_truth",
    "set_growth_steps",
)

#: The audit counts of the guarantee's premises, checked in the run: a non-zero one means
#: the assumptions the guarantee rests on did not hold, so the run has no guarantee
#: ("without a guarantee"): its other counts prove nothing either way.
PREMISE_KEYS: tuple[str, ...] = (
    "parameter_outside_prior",
    "disturbance_outside_set",
    "parameter_rate_exceeded",
)

#: Audit key (1/0) a study sets where it computed, before the run, whether the theory's
#: assumptions hold for a controller (e.g. Ch.4 on the printed terminal ingredients).
ASSUMPTIONS_HOLD = "assumptions_hold"


def premises_broken(counts: Mapping[str, Any]) -> bool:
    """Whether an audit's counts say the guarantee's premises did not hold.

    True when the run counted a broken premise (:data:`PREMISE_KEYS` above zero) or the
    study computed that the assumptions fail (``ASSUMPTIONS_HOLD = 0``): such a run is
    "without a guarantee".
    """
    return counts.get(ASSUMPTIONS_HOLD) == 0 or any(counts.get(k) for k in PREMISE_KEYS)


def audit_status(counts: Mapping[str, Any]) -> str:
    """The verdict of one controller's audit counts (the one definition of "clean").

    ``"unguaranteed"`` when the premises did not hold (:func:`premises_broken`);
    otherwise ``"unclean"`` when a count of :data:`UNCLEAN_KEYS` is above zero,
    ``"unchecked"`` when none of them was checked (all ``None``), else ``"clean"``.
    """
    if premises_broken(counts):
        return "unguaranteed"
    if any(counts.get(key) for key in UNCLEAN_KEYS):
        return "unclean"
    return "unchecked" if all(counts.get(k) is None for k in UNCLEAN_KEYS) else "clean"

class SupportsContains(Protocol):
    """Anything with ``contains(point, tol)`` (all :mod:`ampc.sets` classes)."""

    def contains(self, x: np.ndarray, tol: float = ...) -> Any: ...


@dataclass(frozen=True)
class ConstraintSpec:
    """The constraints the audit checks the closed loop against.

    Attributes
    ----------
    state
        Set that every state ``x_k`` must lie in (``None``: no state constraint).
    input
        Set that every applied input ``u_k`` must lie in.
    mixed
        ``(F, G)`` for the mixed constraint ``F x + G u <= 1`` of (3.2).
    tol
        Absolute tolerance of every check; a point is a violation only when it is
        outside by more than ``tol`` (solver tolerances are ~1e-6).
    """

    state: SupportsContains | None = None
    input: SupportsContains | None = None
    mixed: tuple[np.ndarray, np.ndarray] | None = None
    tol: float = 1e-6


@dataclass(frozen=True)
class Audit:
    """Guarantee audit of one closed-loop run (counts of steps).

    Attributes
    ----------
    constraint_violations
        Steps ``k`` at which ``x_k``, ``u_k`` or ``(x_k, u_k)`` broke a constraint of the
        :class:`ConstraintSpec` by more than its tolerance; ``None`` when the run was not
        checked against constraints (:func:`ampc.sim.simulate` without ``constraints``),
        which is not the same as zero violations.
    solver_failures
        Decisions whose solve failed and a fallback was applied.
    estimator_excluded_truth
        Sampling instants at which the true parameter was outside the estimated set;
        ``None`` when nothing was checked (:func:`ampc.sim.simulate` without an
        estimator, or a plant that reports no true parameter), which is not the same as
        zero exclusions.
    slack_steps
        Decisions in which an exact-penalty slack was active (not failures).
    set_growth_steps
        Instants at which the estimated set grew although its estimator declares
        ``set_monotone`` (the thesis proves it never grows, e.g. Lemma 6.1).
    parameter_outside_prior
        Plant steps at which the true parameter was outside the declared prior set
        (:attr:`Premises.parameter_set`); ``None`` when not checked (no prior declared,
        or no true parameter).
    disturbance_outside_set
        Plant steps at which the disturbance the plant added was outside the declared
        set (:attr:`Premises.disturbance_set`); ``None`` when not checked (none
        declared, or a plant that does not report its disturbance).
    parameter_rate_exceeded
        Plant steps ``k`` at which ``||theta_{k+1} - theta_k||`` exceeded the declared
        rate bound (:attr:`Premises.parameter_rate`); ``None`` when not checked.
    tolerances
        The tolerances used, by name.
    """

    constraint_violations: int | None = 0
    solver_failures: int = 0
    estimator_excluded_truth: int | None = 0
    slack_steps: int = 0
    set_growth_steps: int = 0
    parameter_outside_prior: int | None = None
    disturbance_outside_set: int | None = None
    parameter_rate_exceeded: int | None = None
    tolerances: Mapping[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, int | None]:
        """Every count, as it goes into ``summary.json`` (``None``: not checked)."""

        def count(value: int | None) -> int | None:
            return None if value is None else int(value)

        return {
            "constraint_violations": count(self.constraint_violations),
            "solver_failures": int(self.solver_failures),
            "estimator_excluded_truth": count(self.estimator_excluded_truth),
            "slack_steps": int(self.slack_steps),
            "set_growth_steps": int(self.set_growth_steps),
            **{key: count(getattr(self, key)) for key in PREMISE_KEYS},
        }

    @property
    def assumption_violations(self) -> int | None:
        """Total of the premise counts (:data:`PREMISE_KEYS`); ``None``: none checked."""
        counts = [getattr(self, key) for key in PREMISE_KEYS]
        checked = [int(c) for c in counts if c is not None]
        return sum(checked) if checked else None

    @property
    def guaranteed(self) -> bool:
        """Whether the run has a guarantee: no premise was found broken."""
        return not premises_broken(self.as_dict())

    @property
    def status(self) -> str:
        """``"clean"``, ``"unclean"``, ``"unguaranteed"`` or ``"unchecked"``
        (:func:`audit_status`)."""
        return audit_status(self.as_dict())

    @property
    def clean(self) -> bool:
        """The premises held and there was no violation, failure, excluded truth or set
        growth (slack steps are allowed; a count that was not checked is no violation)."""
        return self.status in ("clean", "unchecked")


@dataclass(frozen=True)
class SimulationResult:
    """Per-step log of one closed-loop run.

    ``K`` is the number of plant steps, ``S`` the number of sampling instants (decisions;
    ``S == K`` for periodic controllers).

    Attributes
    ----------
    controller
        Controller name.
    dt
        Sampling period of the plant step (1.0 when the model is discrete by nature).
    time
        ``(K+1,)`` times ``k * dt``.
    state
        ``(K+1, n_x)`` states, ``state[0] = x0``.
    input
        ``(K, n_u)`` applied inputs.
    sampled
        ``(K,)`` bool, True at the steps where a measurement was taken and a decision made.
    solve_time
        ``(S,)`` seconds per decision.
    solver_status
        ``(S,)`` status strings (:class:`ampc.control.base.SolveStatus`).
    cost
        ``(S,)`` optimal cost of each decision.
    theta_hat
        ``(S+1, n_theta)`` point estimates (before the first decision and after each
        update), or ``None`` without estimator.
    set_size
        ``(S+1,)`` the estimator's set-size measure, or ``None``.
    true_parameter
        ``(S+1, n_theta)`` true parameter at the same instants, or ``None``.
    infos
        The controllers' :class:`~ampc.control.base.SolveInfo` records, one per decision.
    audit
        The guarantee audit.
    metrics
        Scalar metrics of the run (see :mod:`ampc.sim.metrics`).
    output
        ``(K, n_y)`` outputs ``y_k = h(x_k, u_k)`` of the plant's output map, or ``None``.
    variables
        Names and units of the signals (:class:`~ampc.models.naming.Variables`), or
        ``None`` (the columns are then ``x1.., u1.., y1..``).
    """

    controller: str
    dt: float
    time: np.ndarray
    state: np.ndarray
    input: np.ndarray
    sampled: np.ndarray
    solve_time: np.ndarray
    solver_status: np.ndarray
    cost: np.ndarray
    theta_hat: np.ndarray | None
    set_size: np.ndarray | None
    true_parameter: np.ndarray | None
    infos: tuple[Any, ...]
    audit: Audit
    metrics: Mapping[str, float] = field(default_factory=dict)
    output: np.ndarray | None = None
    variables: Variables | None = None

    @property
    def steps(self) -> int:
        """Number of plant steps ``K``."""
        return int(self.input.shape[0])

    @property
    def names(self) -> Variables:
        """The signal names (``x1.., u1.., y1..`` when the run had none)."""
        n_y = 0 if self.output is None else int(self.output.shape[1])
        if self.variables is not None and len(self.variables.outputs) == n_y:
            return self.variables
        if self.variables is not None:
            v = self.variables
            return Variables.build(len(v.states), len(v.inputs), len(v.parameters), n_y,
                                   state_names=v.states, input_names=v.inputs,
                                   parameter_names=v.parameters,
                                   units={k: u for k, u in v.units.items()
                                          if k not in v.outputs})
        return Variables.build(self.state.shape[1], self.input.shape[1], 0, n_y)

    def table(self) -> tuple[list[str], np.ndarray]:
        """The time series, one row per instant ``k = 0..K``: ``(columns, values)``.

        Columns ``k``, ``time``, the states, the inputs, the outputs (by name) and
        ``sampled`` (1 where a decision was made). ``u_k`` and ``y_k`` exist for
        ``k < K`` only; their last row is NaN.
        """
        names = self.names
        K = self.steps
        pad = np.full((1, self.input.shape[1]), np.nan)
        blocks = [np.arange(K + 1, dtype=float)[:, None], np.asarray(self.time)[:, None],
                  np.asarray(self.state, dtype=float),
                  np.vstack([np.asarray(self.input, dtype=float), pad])]
        columns = ["k", "time", *names.states, *names.inputs]
        if self.output is not None:
            blocks.append(np.vstack([self.output, np.full((1, self.output.shape[1]), np.nan)]))
            columns += list(names.outputs)
        blocks.append(np.append(np.asarray(self.sampled, dtype=float), np.nan)[:, None])
        columns.append("sampled")
        return columns, np.hstack(blocks)

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`table` as CSV (header ``name [unit]``), atomically; the path."""
        columns, values = self.table()
        names = self.names
        header = ",".join(names.label(c) if c != "time" else names.time_label
                          for c in columns)
        buffer = io.StringIO()
        np.savetxt(buffer, values, delimiter=",", header=header, comments="", fmt="%.17g")
        return atomic_write_bytes(Path(path), buffer.getvalue().encode())

    def to_dataframe(self) -> Any:
        """:meth:`table` as a pandas ``DataFrame`` indexed by ``k`` (units in ``attrs``).

        Raises
        ------
        ImportError
            When pandas is not installed (``pip install ampc[interop]``).
        """
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("to_dataframe needs pandas: pip install ampc[interop]") from exc
        columns, values = self.table()
        frame = pd.DataFrame(values[:, 1:], columns=columns[1:],
                             index=pd.Index(values[:, 0].astype(int), name="k"))
        frame["sampled"] = frame["sampled"].astype("boolean")
        frame.attrs["units"] = dict(self.names.units)
        frame.attrs["controller"] = self.controller
        return frame
