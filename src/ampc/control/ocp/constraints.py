"""Constraint arguments of the MPCs as half-spaces ``{z : H z <= h}``.

Every controller takes its state, input and terminal constraints in the same forms (a
pair ``(H, h)``, an H-polytope, a box); :func:`halfspaces` normalises them once, and
:func:`box_of` / :func:`is_box` find the rows that are simple variable bounds (which the
solvers take as bounds rather than as general rows).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["box_of", "halfspaces", "is_box"]

Halfspaces = tuple[np.ndarray, np.ndarray]


def halfspaces(name: str, obj: Any, n: int) -> Halfspaces | None:
    """``(H, h)`` with ``{z : H z <= h}`` from a constraint argument.

    Accepts ``None``, a pair ``(H, h)``, an object with ``.A``/``.b`` (an H-polytope),
    ``.H``/``.h``, or a box with ``.lower``/``.upper`` (or ``.lb``/``.ub``); infinite box
    bounds are dropped.
    """
    if obj is None:
        return None
    if isinstance(obj, tuple | list) and len(obj) == 2:
        H, h = obj
    elif hasattr(obj, "A") and hasattr(obj, "b"):
        H, h = obj.A, obj.b
    elif hasattr(obj, "H") and hasattr(obj, "h"):
        H, h = obj.H, obj.h
    else:
        lo = getattr(obj, "lower", getattr(obj, "lb", None))
        hi = getattr(obj, "upper", getattr(obj, "ub", None))
        if lo is None or hi is None:
            raise TypeError(
                f"{name} must be (H, h), a polytope with .A/.b or a box with .lower/.upper, "
                f"got {type(obj).__name__}"
            )
        lo, hi = np.asarray(lo, float).ravel(), np.asarray(hi, float).ravel()
        if lo.shape != (n,) or hi.shape != (n,):
            raise ValueError(f"{name} box bounds must have shape ({n},)")
        I = np.eye(n)
        rows = [(I[i], hi[i]) for i in range(n) if np.isfinite(hi[i])]
        rows += [(-I[i], -lo[i]) for i in range(n) if np.isfinite(lo[i])]
        if not rows:
            return None
        return np.array([r for r, _ in rows]), np.array([b for _, b in rows])
    Hm = np.atleast_2d(np.asarray(H, dtype=float))
    hv = np.asarray(h, dtype=float).ravel()
    if Hm.ndim != 2 or Hm.shape[1] != n:
        raise ValueError(f"{name}: H must have {n} columns, got shape {Hm.shape}")
    if hv.shape != (Hm.shape[0],):
        raise ValueError(f"{name}: h must have {Hm.shape[0]} entries, got {hv.shape}")
    if not (np.all(np.isfinite(Hm)) and np.all(np.isfinite(hv))):
        raise ValueError(f"{name} contains non-finite values")
    return Hm, hv


def box_of(hs: Halfspaces | None, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds implied by the rows of ``H`` that are ``+-`` unit vectors (others ignored)."""
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    if hs is None:
        return lo, hi
    H, h = hs
    for row, b in zip(H, h, strict=True):
        nz = np.flatnonzero(row)
        if nz.size == 1:
            i, c = nz[0], row[nz[0]]
            if c > 0:
                hi[i] = min(hi[i], b / c)
            else:
                lo[i] = max(lo[i], b / c)
    return lo, hi


def is_box(hs: Halfspaces | None) -> bool:
    """True when every row of ``H`` bounds a single variable (or there are none)."""
    return hs is None or all(np.count_nonzero(r) == 1 for r in hs[0])
