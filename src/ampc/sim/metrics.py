"""Closed-loop performance metrics used in the thesis's tables (pure functions on arrays).

Inside:

* :func:`cumulative_quadratic_cost` -- ``sum x'Qx + sum u'Ru``;
* :func:`average_quadratic_cost` -- the index ``J_p`` (bar) of Sec. 3.5 (Table 3.1);
* :func:`mse` -- ``MSE_x`` / ``MSE_u`` of Sec. 6.5 (Table 6.1);
* :func:`average_sampling_interval`, :func:`number_of_solves` -- Ch.4 comparisons;
* :func:`average_triggering_interval` -- ``H_s`` of Table 4.1 from a
  :class:`~ampc.sim.result.SimulationResult` (plant steps per decision);
* :func:`solve_time_stats` -- median / 95th percentile / maximum solve time in ms.

Index conventions
-----------------
The thesis sums over ``k = 0..T`` (``T + 1`` terms) and divides by ``T``, the number of
simulation steps (Sec. 3.5: ``J_p = sum_{k=0}^{T_stp} (.) / T_stp``; Sec. 6.5:
``MSE = sum_{i=0}^{M} ||e_i||^2 / M``). We keep exactly that: a state log of ``T + 1``
rows (``x_0 .. x_T``) is summed over all rows and divided by ``T = rows - 1``. An input
log has ``T`` rows (``u_0 .. u_{T-1}``; no input is applied at the final instant), so
the ``u_T`` term of the thesis's sum is absent; an input log of ``T + 1`` rows is
accepted too and then summed completely.
"""

from __future__ import annotations

import numpy as np

from ampc._validation import as_array, as_matrix, as_scalar
from ampc.sim.result import SimulationResult

__all__ = [
    "average_quadratic_cost",
    "average_sampling_interval",
    "average_triggering_interval",
    "cumulative_quadratic_cost",
    "mse",
    "number_of_solves",
    "solve_time_stats",
]


def _as_2d(name: str, a: np.ndarray) -> np.ndarray:
    """A finite 2-D log (rows = time); a 1-D array is one column."""
    arr = as_array(name, a)
    return as_matrix(name, arr[:, None] if arr.ndim == 1 else arr)


def _weight(name: str, W: np.ndarray | float, n: int) -> np.ndarray:
    """A finite ``(n, n)`` weight; a scalar is ``(1, 1)``."""
    return as_matrix(name, np.atleast_2d(as_array(name, W)), (n, n))


def cumulative_quadratic_cost(
    x: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray | float
) -> float:
    """Sum of the quadratic stage costs, ``sum_k x_k'Q x_k + sum_k u_k'R u_k``.

    Parameters
    ----------
    x
        States, shape ``(T+1, n_x)`` (or any number of rows; every row is summed).
    u
        Inputs, shape ``(T, n_u)`` (every row is summed).
    Q, R
        Weights, ``(n_x, n_x)`` and ``(n_u, n_u)`` (a scalar ``R`` for ``n_u = 1``).
    """
    x = _as_2d("x", x)
    u = _as_2d("u", u)
    Qm = _weight("Q", Q, x.shape[1])
    Rm = _weight("R", R, u.shape[1])
    return float(np.einsum("ki,ij,kj->", x, Qm, x) + np.einsum("ki,ij,kj->", u, Rm, u))


def average_quadratic_cost(
    x: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray | float
) -> float:
    """Average cost ``J_p = sum_{k=0}^{T} (x_k'Q x_k + u_k'R u_k) / T`` of Sec. 3.5.

    ``T = x.shape[0] - 1`` is the number of simulation steps; the sum runs over all
    ``T + 1`` states and the given inputs (``T`` rows: ``u_T`` is not applied and is
    absent; ``T + 1`` rows are accepted). See the module docstring.
    """
    xa = _as_2d("x", x)
    ua = _as_2d("u", u)
    T = xa.shape[0] - 1
    if T < 1:
        raise ValueError("x must hold at least two states (T >= 1 simulation step)")
    if ua.shape[0] not in (T, T + 1):
        raise ValueError(f"u must have {T} or {T + 1} rows for {T + 1} states, got {ua.shape[0]}")
    return cumulative_quadratic_cost(xa, ua, Q, R) / T


def mse(e: np.ndarray) -> float:
    """Mean squared error ``sum_{i=0}^{M} ||e_i||^2 / M`` of Sec. 6.5.

    ``e`` has shape ``(M+1, n)`` (rows ``i = 0..M``, ``M`` = number of simulation
    steps); as in the thesis, ``M + 1`` terms are summed and divided by ``M``.
    """
    ea = _as_2d("e", e)
    M = ea.shape[0] - 1
    if M < 1:
        raise ValueError("e must have at least two rows (M >= 1)")
    return float(np.sum(ea * ea) / M)


def _sampled(sampled: np.ndarray) -> np.ndarray:
    s = np.asarray(sampled)
    if s.ndim != 1 or s.size == 0:
        raise ValueError(f"sampled must be a non-empty 1-D array, got shape {s.shape}")
    if s.dtype != bool:
        if not np.all(np.isin(s, (0, 1))):
            raise ValueError("sampled must be boolean (or 0/1)")
        s = s.astype(bool)
    return s


def number_of_solves(sampled: np.ndarray) -> int:
    """Number of sampling instants (decisions, hence optimisations) in a run."""
    return int(np.count_nonzero(_sampled(sampled)))


def average_sampling_interval(sampled: np.ndarray, dt: float = 1.0) -> float:
    """Average time between sampling instants: ``K * dt / (number of samples)``.

    ``sampled`` is the ``(K,)`` mask of :class:`ampc.sim.result.SimulationResult`; the
    last interval runs to the end of the simulation (it may be truncated).
    """
    s = _sampled(sampled)
    dt = as_scalar("dt", dt, positive=True)
    n = np.count_nonzero(s)
    if n == 0:
        raise ValueError("sampled has no sampling instant")
    return float(s.size * dt / n)


def average_triggering_interval(
    result: SimulationResult, *, complete_only: bool = False
) -> float:
    """Average triggering interval ``H_s`` of Sec. 4.4 (Table 4.1), in plant steps.

    The mean number of plant steps per decision (per applied action, i.e. per solve of
    the min-max problem): ``K / N_s`` with ``K`` the plant steps and ``N_s`` the
    sampling instants of the run, so ``H_s = 1`` for a periodic controller. The last
    action is counted with the steps it was applied for, which the end of the
    simulation may have cut short; ``complete_only=True`` averages only the intervals
    that ended at a next sampling instant (the differences of consecutive sampling
    instants; at least two decisions needed). Multiply by ``result.dt`` for a time.

    Parameters
    ----------
    result
        A closed-loop run (:func:`ampc.sim.simulate`).
    complete_only
        Leave out the last, possibly truncated, interval.

    Raises
    ------
    TypeError
        When ``result`` is not a :class:`~ampc.sim.result.SimulationResult`.
    ValueError
        When the run has no decision, or ``complete_only`` and fewer than two.
    """
    if not isinstance(result, SimulationResult):
        raise TypeError(
            f"result must be an ampc.sim.SimulationResult, got {type(result).__name__}"
        )
    s = _sampled(result.sampled)
    instants = np.flatnonzero(s)
    if instants.size == 0:
        raise ValueError("result has no sampling instant")
    if not complete_only:
        return float(s.size / instants.size)
    if instants.size < 2:
        raise ValueError(
            "complete_only needs at least two sampling instants (one complete interval), "
            f"the run has {instants.size}"
        )
    return float(np.mean(np.diff(instants)))


def solve_time_stats(solve_time: np.ndarray) -> dict[str, float]:
    """Median, 95th percentile and maximum of the per-decision solve times, in ms."""
    t = np.asarray(solve_time, dtype=float).ravel()
    if t.size == 0:
        raise ValueError("solve_time is empty")
    if not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError("solve_time must be finite and non-negative")
    ms = 1e3 * t
    return {
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(np.max(ms)),
    }
