"""The interfaces every part of the closed loop speaks (DESIGN.md, "Interfaces").

* A :class:`Plant` advances the true system; it holds the true parameters and the
  seeded disturbance sequence.
* An :class:`Estimator` is updated with measurements and exposes a
  :class:`ParameterEstimate` (point estimate and set).
* A :class:`Controller` is reset with the initial state and then asked for a
  :class:`ControlAction` at each sampling instant: an input sequence to apply open loop
  until the next sampling instant (length 1 for periodic controllers) and a
  :class:`SolveInfo` record.

The closed-loop engine (:mod:`ampc.sim`) wires the three together and is the only place
that knows about time. These classes live in ``ampc.control`` because the controller is
the consumer of the other two; ``ampc.models`` and ``ampc.estimation`` import them from
here, which keeps the dependency direction one-way (``control.base`` imports nothing of
``ampc``).
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "ControlAction",
    "Controller",
    "Estimator",
    "ParameterEstimate",
    "Plant",
    "SolveInfo",
    "SolveStatus",
]


class SolveStatus:
    """String constants for :attr:`SolveInfo.status`."""

    OPTIMAL = "optimal"  #: solved to the solver's tolerance
    SUBOPTIMAL = "suboptimal"  #: solver stopped early with a usable, feasible point
    FALLBACK = "fallback"  #: solve failed; a declared fallback input was applied
    NO_SOLVE = "no_solve"  #: no optimisation at this instant (e.g. an explicit law)


@dataclass(frozen=True)
class SolveInfo:
    """What a controller reports about one decision.

    Attributes
    ----------
    status
        One of :class:`SolveStatus`. A failed solve is never reported as optimal.
    solver_status
        The solver's own status string (``"Solve_Succeeded"``, ``"solved"``, ...).
    solve_time
        Wall-clock seconds spent in the decision (solver plus parameter update).
    cost
        Optimal cost of the MPC problem (``nan`` when unavailable).
    fallback
        Name of the fallback applied when the solve failed (``None`` otherwise), e.g.
        ``"shifted_previous"`` or ``"terminal_law"``.
    slack_active
        True when an exact-penalty slack was non-zero (the hard problem was infeasible
        and the soft one was solved instead). Counted in the audit, not a failure.
    extra
        Controller-specific data (tube parameters, predicted trajectory, ...).
    """

    status: str
    solver_status: str = ""
    solve_time: float = 0.0
    cost: float = float("nan")
    fallback: str | None = None
    slack_active: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        """True when the optimisation did not deliver a usable solution."""
        return self.status == SolveStatus.FALLBACK


@dataclass(frozen=True)
class ControlAction:
    """Inputs to apply open loop until the next sampling instant, with the solve record.

    ``inputs`` has shape ``(m, n_u)`` with ``m >= 1``; a periodic controller returns
    ``m == 1``, a self-triggered one ``m`` equal to its triggering interval.
    """

    inputs: np.ndarray
    info: SolveInfo

    def __post_init__(self) -> None:
        u = np.asarray(self.inputs, dtype=float)
        if u.ndim == 1:
            u = u[None, :]
        if u.ndim != 2 or u.shape[0] < 1:
            raise ValueError(f"ControlAction.inputs must have shape (m, n_u), got {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError("ControlAction.inputs contains non-finite values")
        object.__setattr__(self, "inputs", u)


@dataclass(frozen=True)
class ParameterEstimate:
    """Point estimate and set of an estimator at one instant.

    Attributes
    ----------
    theta_hat
        Point estimate, shape ``(n_theta,)``.
    set
        The estimated parameter set (a :mod:`ampc.sets` object, or ``None``).
    size
        A scalar measure of the set, documented by each estimator (e.g. radius
        ``sigma(k)`` for the dead-zone RLS of Ch.6, volume for a polytope).
    extra
        Estimator-specific data (``sigma``, ``psi``, ...).
    """

    theta_hat: np.ndarray
    set: Any = None
    size: float = float("nan")
    extra: Mapping[str, Any] = field(default_factory=dict)


class Plant(abc.ABC):
    """The true system: ``x_{k+1} = step(x_k, u_k, k)``.

    Subclasses hold the true parameter(s) and a seeded disturbance sequence; calling
    :meth:`reset` with the same seed reproduces the same run.
    """

    n_x: int
    n_u: int

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 - optional hook
        """Re-seed the disturbance generator (default: nothing to reset)."""

    @abc.abstractmethod
    def step(self, x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        """Advance the true system one step from state ``x`` under input ``u`` at step ``k``."""

    def true_parameter(self, k: int) -> np.ndarray | None:
        """True parameter at step ``k`` (``None`` when there is none to audit)."""
        return None


class Estimator(abc.ABC):
    """Set-membership / RLS estimator of the unknown parameters."""

    #: True when the thesis proves that the estimated set never grows (its
    #: ``estimate.size`` is non-increasing); the closed-loop audit then counts every
    #: instant at which it grew. False for sets that may grow (drifting parameters).
    set_monotone: bool = False

    @abc.abstractmethod
    def reset(self) -> None:
        """Return to the prior (initial estimate and initial set)."""

    @abc.abstractmethod
    def update(self, x_prev: np.ndarray, inputs: np.ndarray, x: np.ndarray) -> None:
        """Incorporate a new measurement.

        Parameters
        ----------
        x_prev
            State measured at the previous sampling instant.
        inputs
            Inputs applied since then, shape ``(m, n_u)`` (``m == 1`` when periodic).
        x
            State measured now.

        Raises
        ------
        ampc.estimation.EmptySetError
            When the estimated set becomes empty, which means an assumption of the
            estimator (disturbance bound, parameter drift bound) was violated.
        """

    @property
    @abc.abstractmethod
    def estimate(self) -> ParameterEstimate:
        """The current point estimate and set."""

    @abc.abstractmethod
    def contains(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        """True when ``theta`` lies in the current estimated set (within ``tol``)."""


class Controller(abc.ABC):
    """An MPC (or any feedback law) queried at each sampling instant."""

    n_x: int
    n_u: int
    #: Name shown in tables and figures.
    name: str = "controller"

    @abc.abstractmethod
    def reset(self, x0: np.ndarray) -> None:
        """Prepare for a new closed-loop run from ``x0`` (clear warm starts)."""

    @abc.abstractmethod
    def act(
        self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
    ) -> ControlAction:
        """Decide the inputs at sampling instant ``k`` from the measured state ``x``.

        ``estimate`` is the estimator's current output when the loop has an estimator.
        Must not raise on a failed solve: report it in ``info`` and apply a fallback.
        """
