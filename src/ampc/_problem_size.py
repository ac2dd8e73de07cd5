"""Size of an optimisation problem, estimated before it is built, and the memory limit.

A problem whose solver would need more memory than the machine has does not fail
politely: the solver's native code aborts the process (``memory allocation of N bytes
failed``, SIGABRT). So the problem constructors estimate the size of what they are about
to build from its dimensions (:class:`ProblemSize`) and refuse it with
:class:`~ampc.errors.ProblemTooLargeError` above :func:`max_problem_memory`.

The estimates are lower bounds of what the solver allocates:

* an SDP solved by CLARABEL (:func:`ampc.lmi.solve_lmi`): for every positive
  semidefinite cone of side ``s`` the KKT system holds a dense block of
  ``t x t`` doubles, ``t = s (s + 1) / 2`` (the vectorised triangle), so at least
  ``8 t^2`` bytes per cone (:func:`sdp_size`);
* a sparse QP: 8 bytes per value and 8 per index of its nonzeros, and the vectors
  (:func:`qp_size`).

The limit is ``AMPC_MAX_PROBLEM_MEMORY`` (bytes, or with a suffix ``K``, ``M``, ``G``,
``T``: ``AMPC_MAX_PROBLEM_MEMORY=16G``), default :data:`DEFAULT_MAX_PROBLEM_MEMORY`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from dataclasses import dataclass

from ampc.errors import ProblemTooLargeError

__all__ = [
    "DEFAULT_MAX_PROBLEM_MEMORY",
    "MAX_PROBLEM_MEMORY_ENV",
    "ProblemSize",
    "check_problem_size",
    "format_bytes",
    "max_problem_memory",
    "qp_size",
    "sdp_size",
]

#: Largest estimated memory of one optimisation problem (bytes) unless raised.
DEFAULT_MAX_PROBLEM_MEMORY = 2 * 1024**3
#: Environment variable that sets the limit (bytes, or ``16G`` etc.).
MAX_PROBLEM_MEMORY_ENV = "AMPC_MAX_PROBLEM_MEMORY"

_UNITS = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}


@dataclass(frozen=True)
class ProblemSize:
    """The estimated size of one optimisation problem.

    Attributes
    ----------
    what
        The problem, as the error names it (``"Lemma 3.2 LMI (N = 1000)"``).
    variables, constraints, nonzeros
        Scalar decision variables, scalar constraint rows, nonzeros of the solver's
        matrices.
    memory
        Bytes the solver needs at least.
    """

    what: str
    variables: int
    constraints: int
    nonzeros: int
    memory: int

    def describe(self) -> str:
        """``"1.2e+05 variables, ... , at least 1.8 TiB"`` (for messages)."""
        return (f"{self.variables:,} variables, {self.constraints:,} constraint rows, "
                f"{self.nonzeros:,} nonzeros, at least {format_bytes(self.memory)}")


def format_bytes(n: float) -> str:
    """``2147483648`` -> ``"2.0 GiB"``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")  # pragma: no cover


def max_problem_memory() -> int:
    """The limit in bytes: ``AMPC_MAX_PROBLEM_MEMORY`` or :data:`DEFAULT_MAX_PROBLEM_MEMORY`.

    Raises
    ------
    ValueError
        When the variable is set but is not a positive size (``8589934592``, ``8G``).
    """
    text = os.environ.get(MAX_PROBLEM_MEMORY_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_PROBLEM_MEMORY
    match = re.fullmatch(r"(\d+(?:\.\d*)?)\s*([KMGT]?)(?:i?B)?", text, flags=re.I)
    value = float(match.group(1)) * _UNITS[match.group(2).upper()] if match else 0.0
    if value < 1:
        raise ValueError(f"{MAX_PROBLEM_MEMORY_ENV}: expected a size in bytes such as "
                         f"8589934592 or 8G, got {text!r}")
    return int(value)


def check_problem_size(size: ProblemSize, limit: int | None = None) -> ProblemSize:
    """``size`` if its memory is within ``limit`` (default :func:`max_problem_memory`).

    Raises
    ------
    ProblemTooLargeError
        Naming the problem, its estimate, the limit and how to raise it.
    """
    limit = max_problem_memory() if limit is None else int(limit)
    if size.memory > limit:
        raise ProblemTooLargeError(
            f"{size.what} is too large: {size.describe()}, above the limit of "
            f"{format_bytes(limit)} (reduce the horizon or the dimensions, or raise the "
            f"limit with {MAX_PROBLEM_MEMORY_ENV}=SIZE, e.g. {MAX_PROBLEM_MEMORY_ENV}=64G)")
    return size


def sdp_size(what: str, cone_sides: Iterable[int], variables: int) -> ProblemSize:
    """Size of an SDP with PSD cones of the given sides and ``variables`` scalars.

    CLARABEL (the solver of :func:`ampc.lmi.solve_lmi`) keeps a dense ``t x t`` block
    per cone in its KKT system (``t = s (s + 1) / 2``): ``8 t^2`` bytes at least.
    """
    triangles = [s * (s + 1) // 2 for s in (int(s) for s in cone_sides)]
    block = sum(t * t for t in triangles)
    return ProblemSize(what=what, variables=int(variables), constraints=sum(triangles),
                       nonzeros=block, memory=8 * block)


def qp_size(what: str, variables: int, constraints: int, nonzeros: int) -> ProblemSize:
    """Size of a sparse QP: 16 bytes per nonzero (value, index), 8 per vector entry."""
    return ProblemSize(what=what, variables=int(variables), constraints=int(constraints),
                       nonzeros=int(nonzeros),
                       memory=16 * int(nonzeros) + 8 * 4 * (int(variables) + int(constraints)))
