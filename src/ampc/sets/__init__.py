"""ampc.sets: convex sets and their operations.

Inside: :class:`Polytope` (exact H-representation polytopes with cached vertices) and
the shared tolerance :data:`TOL`; zonotopes and ellipsoids live beside it.
"""

from ampc.sets.ellipsoid import Ellipsoid
from ampc.sets.polytope import TOL, Polytope
from ampc.sets.zonotope import Zonotope

__all__ = [
    "TOL",
    "Ellipsoid",
    "Polytope",
    "Zonotope",
]
