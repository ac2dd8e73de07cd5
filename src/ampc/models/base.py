"""The plant interface: the true system the closed loop runs against.

See ``docs/architecture.md`` ("Interfaces"). A :class:`Plant` advances the true system;
it holds the true parameters and the seeded disturbance sequence. It lives with the models
because every plant is a model plus its true data; the engine (:mod:`ampc.sim`) is the
only caller of :meth:`Plant.step`. :class:`Premises` are the declared sets the true
system is assumed to respect (prior parameter set, disturbance set, rate bound), which the
engine checks the plant against.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import numpy as np

from ampc._validation import as_seed

__all__ = ["Plant", "Premises", "seed_rule"]


def seed_rule(seed: int | None, default: int | None) -> int | None:
    """The one seed rule of every plant's :meth:`Plant.reset`.

    ``reset(seed)`` with an integer re-seeds with that integer; ``reset(None)`` re-seeds
    with the seed the plant was constructed with (``default``), so that two runs of the
    same plant object give the same disturbance sequence unless a new seed is asked for.
    A plant constructed with ``seed=None`` draws fresh entropy at every ``reset(None)``.

    Raises
    ------
    ValueError
        When ``seed`` is neither ``None`` nor an integer ``>= 0``.
    """
    checked = as_seed("seed", seed)
    return default if checked is None else checked


@dataclass(frozen=True)
class Premises:
    """The assumptions a run's guarantee rests on, for the audit to check in the run.

    Declared by whoever knows them: an estimator (:attr:`ampc.estimation.base.Estimator.
    premises`: its prior set, disturbance set, rate bound) or the caller of
    :func:`ampc.sim.simulate` (``premises=``); the engine checks the true system against
    them at every plant step (:class:`ampc.sim.Audit`).

    Each is ``None`` when it is not declared (then it is not checked, and its count in
    the :class:`Audit` is ``None``).

    Attributes
    ----------
    parameter_set
        The prior set the true parameter lies in (``Theta_0`` of (3.1), ``V`` of (4.1),
        ``R_0`` of Sec. 6.3): anything with ``contains(point, tol)``.
    disturbance_set
        The set every additive disturbance sample lies in (``W`` of (3.1), ``D`` of
        (2.13)/(4.1)), in the coordinates the plant adds it
        (:meth:`ampc.models.base.Plant.applied_disturbance`).
    parameter_rate
        The rate bound ``||theta_{k+1} - theta_k|| <= rate`` of a drifting parameter
        (Sec. 2.3.3, Assumption 4.1).
    rate_norm
        The norm of the rate bound: ``2`` (Euclidean, as Assumption 4.1 prints it) or
        ``inf`` (the box ``delta B`` the set-membership updates (2.17), (4.5) inflate by).
    tol
        Absolute tolerance of every check.
    """

    parameter_set: Any = None
    disturbance_set: Any = None
    parameter_rate: float | None = None
    rate_norm: float = 2.0
    tol: float = 1e-9

    def __post_init__(self) -> None:
        if self.rate_norm not in (2.0, float("inf")):
            raise ValueError(f"rate_norm must be 2 or inf, got {self.rate_norm!r}")
        if self.parameter_rate is not None and not float(self.parameter_rate) >= 0.0:
            raise ValueError(f"parameter_rate must be >= 0 or None, got {self.parameter_rate!r}")
        if not float(self.tol) >= 0.0:
            raise ValueError(f"tol must be >= 0, got {self.tol!r}")
        for name in ("parameter_set", "disturbance_set"):
            value = getattr(self, name)
            if value is not None and not callable(getattr(value, "contains", None)):
                raise TypeError(f"Premises.{name} must have contains(point, tol), got "
                                f"{type(value).__name__}")

    @property
    def declared(self) -> bool:
        """Whether any premise is declared."""
        return (self.parameter_set is not None or self.disturbance_set is not None
                or self.parameter_rate is not None)

    def merged(self, other: Premises | None) -> Premises:
        """These premises, each undeclared one taken from ``other``."""
        if other is None:
            return self
        return Premises(
            parameter_set=(self.parameter_set if self.parameter_set is not None
                           else other.parameter_set),
            disturbance_set=(self.disturbance_set if self.disturbance_set is not None
                             else other.disturbance_set),
            parameter_rate=(self.parameter_rate if self.parameter_rate is not None
                            else other.parameter_rate),
            rate_norm=self.rate_norm if self.parameter_rate is not None else other.rate_norm,
            tol=self.tol,
        )


class Plant(abc.ABC):
    """The true system: ``x_{k+1} = step(x_k, u_k, k)``.

    Subclasses hold the true parameter(s) and a seeded disturbance sequence; calling
    :meth:`reset` with the same seed reproduces the same run, and ``reset(None)`` follows
    :func:`seed_rule` (the construction seed).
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

    def applied_disturbance(self, k: int) -> np.ndarray | None:
        """The additive disturbance :meth:`step` added at step ``k``.

        Asked right after ``step(x, u, k)``; the audit checks it against the declared
        disturbance set (:class:`ampc.sim.Premises`). ``None`` (the default): the plant
        does not report it, and it is not checked.
        """
        return None

    def output(self, x: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """Measured output ``y = h(x, u)`` recorded by the engine (``None``: none)."""
        return None
