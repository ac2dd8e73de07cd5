"""One sufficient condition of a theorem, ``lhs <= rhs`` (or ``lhs < rhs``), with its margin.

The record both theory chapters report their conditions with: Ch.5's (5.12a)-(5.12c) and
(5.15) (:mod:`ampc.control.lipschitz_nmpc`) and Ch.6's (6.20a)-(6.20c)
(:mod:`ampc.control.almpc_design`). ``margin = rhs - lhs`` (non-negative when the
condition holds); whether it holds is decided with an explicit relative rounding
``tolerance``: ``margin >= -tolerance max(1, |rhs|)`` for ``<=``, ``margin > -tolerance
max(1, |rhs|)`` for ``<`` (``tolerance = 0``: the exact comparison).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["RELATIONS", "Condition"]

#: The relations a :class:`Condition` states between its two sides.
RELATIONS = ("<=", "<")


@dataclass(frozen=True)
class Condition:
    """A sufficient condition ``lhs <= rhs`` (or ``<``) evaluated at given data.

    Attributes
    ----------
    name
        Equation number, e.g. ``"5.12a"``.
    lhs, rhs
        Both sides, as evaluated.
    relation
        ``"<="`` or ``"<"`` (as the theorem states it).
    tolerance
        Relative rounding tolerance of the verdict (``>= 0``; 0: exact).
    equation
        The inequality in words or symbols, for reports.
    """

    name: str
    lhs: float
    rhs: float
    relation: str = "<="
    tolerance: float = 0.0
    equation: str = ""

    def __post_init__(self) -> None:
        if self.relation not in RELATIONS:
            raise ValueError(f"relation must be one of {RELATIONS}, got {self.relation!r}")
        tol = float(self.tolerance)
        if not (math.isfinite(tol) and tol >= 0.0):
            raise ValueError(f"tolerance must be a finite number >= 0, got {self.tolerance!r}")
        for side in ("lhs", "rhs"):
            v = getattr(self, side)
            try:
                object.__setattr__(self, side, float(v))
            except (TypeError, ValueError):
                raise TypeError(f"{side} must be a number, got {v!r}") from None
        object.__setattr__(self, "tolerance", tol)

    @property
    def margin(self) -> float:
        """``rhs - lhs``: non-negative (positive for ``<``) when the condition holds."""
        return float(self.rhs - self.lhs)

    @property
    def holds(self) -> bool:
        """The verdict, up to the relative ``tolerance`` (``nan`` sides never hold)."""
        slack = self.tolerance * max(1.0, abs(self.rhs))
        if self.relation == "<":
            return bool(self.margin > -slack) if slack else bool(self.lhs < self.rhs)
        return bool(self.margin >= -slack)

    def as_dict(self) -> dict[str, Any]:
        """``{"equation", "lhs", "rhs", "margin", "holds"}`` (JSON-ready)."""
        return {
            "equation": self.equation,
            "lhs": self.lhs,
            "rhs": self.rhs,
            "margin": self.margin,
            "holds": self.holds,
        }
