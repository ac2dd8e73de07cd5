"""Exceptions of ampc (bottom layer: imports nothing of ampc).

Each names what is wrong; every public function validates its input and raises one of
these (or ``ValueError``/``TypeError`` for plain bad arguments).
"""

from __future__ import annotations

__all__ = [
    "AmpcError",
    "ConvergenceError",
    "EmptySetError",
    "InfeasibleProblemError",
    "ProblemTooLargeError",
    "UnboundedSetError",
]


class AmpcError(Exception):
    """Base class of ampc's own errors."""


class EmptySetError(AmpcError, ValueError):
    """A set is empty where a non-empty one is needed (an estimator's set, an operand)."""


class UnboundedSetError(AmpcError, ValueError):
    """A set is unbounded where a bounded one is needed (vertices, volume, sampling)."""


class InfeasibleProblemError(AmpcError, RuntimeError):
    """An optimisation problem that must be feasible is not (an LMI, an LP)."""


class ConvergenceError(AmpcError, RuntimeError):
    """An iteration (invariant set recursion) did not converge within its cap."""


class ProblemTooLargeError(AmpcError, ValueError):
    """An optimisation problem whose estimated size exceeds the memory limit; refused
    before it is built (:mod:`ampc._problem_size`)."""
