"""Exceptions of ampc (bottom layer: imports nothing of ampc).

Each names what is wrong; every public function validates its input and raises one of
these (or ``ValueError``/``TypeError`` for plain bad arguments).
"""

from __future__ import annotations

__all__ = [
    "AmpcError",
    "ConvergenceError",
    "EmptySetError",
    "InconsistentDataError",
    "InfeasibleProblemError",
    "ProblemTooLargeError",
    "UnboundedSetError",
]


class AmpcError(Exception):
    """Base class of ampc's own errors."""


class EmptySetError(AmpcError, ValueError):
    """A set is empty where a non-empty one is needed (an estimator's set, an operand)."""


class InconsistentDataError(EmptySetError):
    """An estimator's data contradict its assumptions (the true parameter in the prior
    set, the disturbance bound, the drift bound): no parameter explains them.

    Raised at the first update at which the estimator can tell (its set became empty, or
    its point estimate left the set the theory proves it stays in). A subclass of
    :class:`EmptySetError`, which callers may catch instead.
    """


class UnboundedSetError(AmpcError, ValueError):
    """A set is unbounded where a bounded one is needed (vertices, volume, sampling)."""


class InfeasibleProblemError(AmpcError, RuntimeError):
    """An optimisation problem that must be feasible is not (an LMI, an LP)."""


class ConvergenceError(AmpcError, RuntimeError):
    """An iteration (invariant set recursion) did not converge within its cap."""


class ProblemTooLargeError(AmpcError, ValueError):
    """An optimisation problem whose estimated size exceeds the memory limit; refused
    before it is built (:mod:`ampc._problem_size`)."""
