"""ampc.sets: convex sets and their operations.

Inside: :class:`Polytope` (exact H-representation polytopes with cached vertices), the
shared tolerance :data:`TOL`, the one half-space normalisation
:func:`normalise_halfspaces` and the small dense LP :func:`lp_max` (cddlib) that the
set operations and :mod:`ampc.invariance` share; zonotopes and ellipsoids live beside it.
"""

from ampc.sets.ellipsoid import Ellipsoid
from ampc.sets.lp import LPResult, lp_max
from ampc.sets.polytope import TOL, Polytope, UnitHalfspaces, normalise_halfspaces
from ampc.sets.zonotope import Zonotope

__all__ = [
    "TOL",
    "Ellipsoid",
    "LPResult",
    "Polytope",
    "UnitHalfspaces",
    "Zonotope",
    "lp_max",
    "normalise_halfspaces",
]
