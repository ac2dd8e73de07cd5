"""Small dense linear programmes of the set layer (shared with ampc.invariance).

Inside: :func:`lp_max`, a thin wrapper over cddlib's dual simplex (``cdd.linprog_solve``,
float arithmetic) for the LPs the polytope operations need (support function, Chebyshev
ball, emptiness, boundedness), and :class:`LPResult`.

Why cddlib and not ``scipy.optimize.linprog(method="highs")``: the set operations solve
LPs with 2-20 variables and a few dozen rows, many times per estimator step; cddlib
solves them in ~50 microseconds, scipy's HiGHS wrapper needs ~1.3 ms of set-up for the
same LP. The tests check these LPs against scipy's HiGHS as an independent solver.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, cast

import cdd
import numpy as np
from numpy.typing import NDArray

__all__ = ["LPResult", "lp_max"]

LPStatus = Literal["optimal", "infeasible", "unbounded"]

_INFEASIBLE = {cdd.LPStatusType.INCONSISTENT, cdd.LPStatusType.STRUC_INCONSISTENT}
_UNBOUNDED = {
    cdd.LPStatusType.DUAL_INCONSISTENT,
    cdd.LPStatusType.STRUC_DUAL_INCONSISTENT,
    cdd.LPStatusType.UNBOUNDED,
}


@dataclass(frozen=True)
class LPResult:
    """Outcome of :func:`lp_max`.

    Attributes
    ----------
    status : {"optimal", "infeasible", "unbounded"}
    value : float
        Optimal value (``nan`` unless optimal; ``inf`` if unbounded).
    x : ndarray or None
        A maximiser when optimal, else ``None``.
    """

    status: LPStatus
    value: float
    x: NDArray[np.float64] | None


def lp_max(
    c: NDArray[np.float64],
    A: NDArray[np.float64],
    b: NDArray[np.float64],
    equalities: frozenset[int] | set[int] = frozenset(),
) -> LPResult:
    """Maximise ``c @ x`` subject to ``A x <= b`` (rows in ``equalities``: ``A x = b``).

    Parameters
    ----------
    c : (n,) array
    A : (m, n) array
    b : (m,) array
    equalities : set of row indices that hold with equality

    Returns
    -------
    LPResult
    """
    m, n = A.shape
    if m == 0:
        if np.any(c != 0.0):
            return LPResult("unbounded", float("inf"), None)
        return LPResult("optimal", 0.0, np.zeros(n))
    # cdd's row layout is [b_i, -A_i] meaning b_i - A_i x >= 0.  pycddlib's stubs ask
    # for (nested) Sequences; it iterates an ndarray the same way.
    mat = cdd.matrix_from_array(
        cast("list[list[float]]", np.hstack([b.reshape(-1, 1), -A])),
        lin_set=equalities,
        rep_type=cdd.RepType.INEQUALITY,
        obj_type=cdd.LPObjType.MAX,
        obj_func=cast("list[float]", np.concatenate([[0.0], c])),
    )
    lp = cdd.linprog_from_matrix(mat)
    try:
        cdd.linprog_solve(lp)
    except RuntimeError:
        # cddlib reports possible cycling of the dual simplex; criss-cross cannot cycle.
        lp = cdd.linprog_from_matrix(mat)
        cdd.linprog_solve(lp, cdd.LPSolverType.CRISS_CROSS)
    status = lp.status
    if status == cdd.LPStatusType.OPTIMAL:
        return LPResult("optimal", float(lp.obj_value), np.asarray(lp.primal_solution, float))
    if status in _INFEASIBLE:
        return LPResult("infeasible", float("nan"), None)
    if status in _UNBOUNDED:
        return LPResult("unbounded", float("inf"), None)
    raise RuntimeError(f"lp_max: cddlib returned LP status {status!r}")  # pragma: no cover
