"""What a controller does with a solver result: warm-start shift, fallback, SolveInfo.

One warm-start shift (:func:`shift_stages`), one declared fallback
(:class:`FallbackPolicy`) and one mapping of solver results to
:class:`~ampc.control.base.SolveInfo` (:func:`solve_info`), shared by every MPC.

The declared fallback, applied when a solve fails (never silently): the shifted previous
optimal input sequence (``"shifted_previous"``: at the ``j``-th consecutive failure,
``u_{j|k-j}``) while it lasts, then the terminal law (``"terminal_law"``, e.g.
``u = K x`` of (2.12d), or (6.13) for the AGV), then the zero input (``"zero_input"``)
when no terminal law is given; always clipped to the input box. The decision is reported
with :attr:`SolveStatus.FALLBACK`.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ampc.control.base import ControlAction, SolveInfo, SolveStatus

__all__ = ["FallbackPolicy", "shift_stages", "solve_info"]

log = logging.getLogger(__name__)

#: statuses of a QPSolution / NLPResult whose point a controller may apply
USABLE = (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL)


def shift_stages(v: np.ndarray, sizes: Sequence[tuple[int, int]]) -> np.ndarray:
    """Shift each stage-structured block of ``v`` by one stage (last stage repeated).

    ``v`` is the concatenation of blocks of ``stages x width`` numbers (stage-major), in
    the order of ``sizes``, followed by any unstructured tail (kept as it is).
    """
    v = np.asarray(v, dtype=float).ravel()
    return v[_shift_index(tuple((int(s), int(w)) for s, w in sizes), v.size)]


@functools.lru_cache(maxsize=128)
def _shift_index(sizes: tuple[tuple[int, int], ...], n: int) -> np.ndarray:
    """Gather index of :func:`shift_stages` (built once per layout: it runs every step)."""
    need = sum(stages * width for stages, width in sizes)
    if need > n:
        raise ValueError(f"shift_stages: blocks {list(sizes)} need {need} entries, v has {n}")
    idx, p = [], 0
    for stages, width in sizes:
        blk = np.arange(p, p + stages * width).reshape(stages, width)
        if stages > 1:
            blk = np.vstack([blk[1:], blk[-1:]])
        idx.append(blk.ravel())
        p += stages * width
    idx.append(np.arange(p, n))
    out = np.concatenate(idx)
    # frozen because it is cached and shared; not ampc._validation.read_only, which makes
    # float64 arrays and an integer gather index must stay integer
    out.setflags(write=False)
    return out


def solve_info(
    result: Any, *, cost: float | None = None, solve_time: float | None = None,
    slack_active: bool = False, extra: Mapping[str, Any] | None = None,
    solver_status: str | None = None,
) -> SolveInfo:
    """The :class:`SolveInfo` of a :class:`QPSolution` or :class:`NLPResult`.

    ``status`` is the result's (``OPTIMAL``/``SUBOPTIMAL``; a failure stays ``FAILED``
    until :class:`FallbackPolicy` turns it into ``FALLBACK``); ``cost`` defaults to the
    objective (``nan`` on failure); ``iterations`` and ``max_violation`` go to ``extra``.
    """
    viol = getattr(result, "primal_residual", getattr(result, "max_violation", np.nan))
    obj = getattr(result, "objective", getattr(result, "f", np.nan))
    usable = result.status in USABLE
    data = {"iterations": int(result.iterations), "max_violation": float(viol)}
    data.update(extra or {})
    return SolveInfo(
        status=result.status,
        solver_status=result.solver_status if solver_status is None else solver_status,
        solve_time=float(result.solve_time if solve_time is None else solve_time),
        cost=float(obj if cost is None else cost) if usable else float("nan"),
        slack_active=bool(slack_active),
        extra=data,
    )


class FallbackPolicy:
    """The declared fallback of every MPC (see the module docstring).

    Parameters
    ----------
    u_lower, u_upper
        The input box every applied input is clipped to (``+-inf`` allowed).
    terminal_law
        ``x -> u``, the law applied once the shifted plan is used up (``None``: zero).
    """

    def __init__(
        self, u_lower: Any, u_upper: Any,
        terminal_law: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.u_lower = np.asarray(u_lower, dtype=float).ravel()
        self.u_upper = np.asarray(u_upper, dtype=float).ravel()
        if self.u_lower.shape != self.u_upper.shape or np.any(self.u_lower > self.u_upper):
            raise ValueError("FallbackPolicy: input box needs u_lower <= u_upper, same shape")
        self.terminal_law = terminal_law
        self.plan: np.ndarray | None = None
        self.age = 0

    @property
    def n_u(self) -> int:
        """Input dimension (the length of the input bounds)."""
        return int(self.u_lower.size)

    def reset(self) -> None:
        """Forget the stored plan (a new closed loop)."""
        self.plan, self.age = None, 0

    def store(self, U: np.ndarray) -> None:
        """Keep the optimal input sequence ``U`` ``(N, n_u)`` of a successful solve."""
        self.plan, self.age = np.array(U, dtype=float, copy=True), 0

    def clip(self, u: np.ndarray) -> np.ndarray:
        """``u`` flattened and clipped to the input box ``[u_lower, u_upper]``."""
        return np.clip(np.asarray(u, dtype=float).ravel(), self.u_lower, self.u_upper)

    def input(
        self, x: np.ndarray, terminal_law: Callable[[np.ndarray], np.ndarray] | None = None
    ) -> tuple[np.ndarray, str]:
        """The fallback input at ``x`` and its name (one more consecutive failure)."""
        self.age += 1
        if self.plan is not None and self.age < self.plan.shape[0]:
            return self.clip(self.plan[self.age]), "shifted_previous"
        law = terminal_law or self.terminal_law
        if law is not None:
            return self.clip(law(x)), "terminal_law"
        return self.clip(np.zeros(self.n_u)), "zero_input"

    def action(
        self, U: np.ndarray | None, info: SolveInfo, x: np.ndarray, k: int, name: str,
        terminal_law: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> ControlAction:
        """``u_{0|k}`` of a usable solve ``U`` (stored), else the declared fallback."""
        if U is not None and info.status in USABLE:
            self.store(U)
            return ControlAction(U[:1].copy(), info)
        u, which = self.input(x, terminal_law)
        log.warning("%s: solve failed at k=%d (%s); applying %s", name, k,
                    info.solver_status, which)
        info = SolveInfo(SolveStatus.FALLBACK, info.solver_status, info.solve_time,
                         float("nan"), fallback=which, extra=info.extra)
        return ControlAction(u[None, :], info)
