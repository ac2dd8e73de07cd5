"""The estimator interface and the typed estimate it hands to a controller.

See ``docs/architecture.md`` ("Interfaces"). An :class:`Estimator` is updated with
measurements and exposes a :class:`ParameterEstimate`: the point estimate, the estimated
parameter set as an :mod:`ampc.sets` object and named fields. Controllers read these
fields by name; there is no free-form dictionary two modules must agree on.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ampc._validation import read_only
from ampc.models.base import Premises
from ampc.sets import Ellipsoid, Polytope, Zonotope

__all__ = ["Estimator", "ParameterEstimate"]

_SET_TYPES = (Polytope, Ellipsoid, Zonotope)


def _frozen_vector(name: str, a: Any) -> np.ndarray:
    v = np.array(a, dtype=float).reshape(-1)
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"ParameterEstimate.{name} must be a finite, non-empty vector")
    return read_only(v, copy=False)


@dataclass(frozen=True)
class ParameterEstimate:
    """Point estimate and set of an estimator at one instant.

    Attributes
    ----------
    theta_hat
        Point estimate, shape ``(n_theta,)`` (read-only).
    set
        The estimated parameter set: a :class:`~ampc.sets.Polytope` (an interval is a
        box polytope), :class:`~ampc.sets.Ellipsoid` or :class:`~ampc.sets.Zonotope`;
        ``None`` when the estimator gives no set (or it has collapsed to a point that no
        set object represents).
    size
        A scalar measure of the set, documented by each estimator (e.g. the largest
        half-width, a volume); ``nan`` when there is none. The audit counts the instants
        at which it grew for estimators whose set the thesis proves non-increasing.
    radius
        A bound on the estimation error when the estimator provides one, e.g.
        ``sigma(k)`` of Sec. 6.3.2 (``|r* - r_hat(k)| <= sigma(k)``) or the
        ellipsoid bound of (3.10); ``nan`` otherwise. Scalar, or per coordinate.
    bound
        A second named scalar of the estimator (e.g. ``V_k`` of (3.10)); ``nan`` when
        unused.
    """

    theta_hat: np.ndarray
    set: Polytope | Ellipsoid | Zonotope | None = None
    size: float = float("nan")
    radius: float | np.ndarray = float("nan")
    bound: float = float("nan")

    def __post_init__(self) -> None:
        object.__setattr__(self, "theta_hat", _frozen_vector("theta_hat", self.theta_hat))
        if self.set is not None and not isinstance(self.set, _SET_TYPES):
            raise TypeError(
                "ParameterEstimate.set must be an ampc.sets Polytope, Ellipsoid or Zonotope "
                f"(or None), got {type(self.set).__name__}"
            )
        object.__setattr__(self, "size", float(self.size))
        object.__setattr__(self, "bound", float(self.bound))
        r = np.asarray(self.radius, dtype=float)
        if r.ndim == 0:
            object.__setattr__(self, "radius", float(r))
        else:
            object.__setattr__(self, "radius", read_only(r.reshape(-1)))

    @property
    def n_theta(self) -> int:
        """Number of parameters."""
        return int(self.theta_hat.shape[0])

    @property
    def has_radius(self) -> bool:
        """True when :attr:`radius` is set (finite everywhere)."""
        return bool(np.all(np.isfinite(self.radius)))

    def scalar_radius(self) -> float:
        """:attr:`radius` as one number (the largest coordinate); ``nan`` when unset."""
        r = np.asarray(self.radius, dtype=float)
        return float(np.max(r)) if r.size else math.nan


class Estimator(abc.ABC):
    """Set-membership / RLS estimator of the unknown parameters."""

    #: True when the thesis proves that the estimated set never grows (its
    #: ``estimate.size`` is non-increasing); the closed-loop audit then counts every
    #: instant at which it grew. False for sets that may grow (drifting parameters).
    set_monotone: bool = False

    @property
    def premises(self) -> Premises | None:
        """The assumptions the estimator's guarantee (the true parameter in its set)
        rests on: its prior set, disturbance set and rate bound.

        :func:`ampc.sim.simulate` checks the true system against them (the audit's
        ``parameter_outside_prior``, ``disturbance_outside_set``,
        ``parameter_rate_exceeded``). ``None`` (the default): none declared.
        """
        return None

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
        ampc.errors.EmptySetError
            When the data are inconsistent with the estimator's assumptions
            (:attr:`premises`: prior set, disturbance bound, parameter drift bound), at
            the first update where that is detectable: the estimated set became empty
            (or, for estimators that can tell, the point estimate left its own set).
        """

    @property
    @abc.abstractmethod
    def estimate(self) -> ParameterEstimate:
        """The current point estimate and set."""

    @abc.abstractmethod
    def contains(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        """True when ``theta`` lies in the current estimated set (within ``tol``)."""
