"""The controller interface and the records a controller returns.

See ``docs/architecture.md`` ("Interfaces"). A :class:`Controller` is reset with the
initial state and then asked for a :class:`ControlAction` at each sampling instant: an
input sequence to apply open loop until the next sampling instant (length 1 for periodic
controllers) and a :class:`SolveInfo` record. The other two interfaces live with the
layer that owns them: :class:`~ampc.models.base.Plant` in ``ampc.models`` and
:class:`~ampc.estimation.base.Estimator` / :class:`~ampc.estimation.base.ParameterEstimate`
in ``ampc.estimation``; the closed-loop engine (:mod:`ampc.sim`) wires the three together
and is the only place that knows about time.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ampc._rebuild import RebuiltOnLoad
from ampc.estimation.base import ParameterEstimate

__all__ = [
    "ControlAction",
    "Controller",
    "SolveInfo",
    "SolveStatus",
]


class SolveStatus:
    """String constants for :attr:`SolveInfo.status`."""

    OPTIMAL = "optimal"  #: solved to the solver's tolerance
    SUBOPTIMAL = "suboptimal"  #: solver stopped early with a usable, feasible point
    FALLBACK = "fallback"  #: solve failed; a declared fallback input was applied
    NO_SOLVE = "no_solve"  #: no optimisation at this instant (e.g. an explicit law)
    #: a solver result that is no usable solution (``QPSolution`` / ``NLPResult`` only:
    #: a controller turns it into ``FALLBACK``)
    FAILED = "failed"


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
        return self.status in (SolveStatus.FALLBACK, SolveStatus.FAILED)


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


class Controller(RebuiltOnLoad, abc.ABC):
    """An MPC (or any feedback law) queried at each sampling instant.

    Every controller pickles (:class:`~ampc._rebuild.RebuiltOnLoad`): it is stored as its
    constructor call and rebuilt on loading (solvers compiled again, designs passed in
    kept), so it can be saved or sent to a worker process; a loaded controller is as
    constructed, and gives the same inputs on the same loop.
    """

    n_x: int
    n_u: int
    #: Name shown in tables and figures.
    name: str = "controller"
    #: True for a controller that cannot act without the estimator's estimate (e.g. the
    #: adaptive tube MPCs of Ch.3, which read ``theta_hat`` and the set at every step):
    #: :func:`ampc.sim.simulate` then refuses to start without an ``estimator``.
    requires_estimate: bool = False

    def export(self, path: Any, *, overwrite: bool = False) -> Any:
        """Write this controller's online step as C sources into the folder ``path``.

        See :func:`ampc.control.export.export_controller` (which this calls) for what is
        written and which controllers can be exported; returns its
        :class:`~ampc.control.export.ExportResult`.
        """
        from ampc.control.export import export_controller

        return export_controller(self, path, overwrite=overwrite)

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
