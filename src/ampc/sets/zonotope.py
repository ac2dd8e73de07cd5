"""Zonotopes (Definition 2.15) and the zonotopic set computation of Section 2.4.2.

Inside:

- :class:`Zonotope` -- the immutable set ``Z = p ⊕ S B^m`` with Minkowski sum, translation,
  linear map, scaling, the box over-bound ``■(Z)`` (:meth:`Zonotope.interval_hull`), outer
  order reduction (Girard 2005 / Combastel 2003), exact conversion to an H-polytope
  (facet formula), containment by linear programming, support function, vertices and
  sampling.
- :func:`interval_matrix_zonotope_product` -- the zonotope inclusion ``◇(J Z)`` of an
  interval matrix times a zonotope (Alamo, Bravo, Camacho 2005, Theorem 3), used by the
  inclusion function ``G_F`` of Section 2.4.2 and by the zonotope estimator (Alg. 4.1).

``B^m`` is the unit box ``[-1, 1]^m`` throughout.
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from ampc._validation import (
    as_array,
    as_int,
    as_matrix,
    as_points,
    as_rng,
    as_scalar,
    as_vector,
    read_only,
)
from ampc.errors import InfeasibleProblemError
from ampc.sets.polytope import Polytope

__all__ = ["MAX_VERTEX_GENERATORS", "Zonotope", "interval_matrix_zonotope_product"]

FloatArray = NDArray[np.float64]

#: Relative tolerance below which a generator, a singular value or a facet normal counts
#: as zero (parallel/degenerate generators are merged or dropped, never mis-handled).
_ZERO_TOL = 1e-10

#: Largest number of (merged) generators for which :attr:`Zonotope.vertices` enumerates
#: the ``2^m`` sign combinations.
MAX_VERTEX_GENERATORS = 16


# ----------------------------------------------------------------------------- validation


# ------------------------------------------------------------------------ generator tools


def _merge_generators(generators: FloatArray) -> FloatArray:
    """Drop zero generators and merge parallel ones; the zonotope is unchanged.

    Parallel generators ``g`` and ``a g`` span the segment ``(1 + |a|) g B^1``, so merging
    them is exact.  It keeps the facet formula and vertex enumeration free of degenerate
    combinations.
    """
    n, m = generators.shape
    if m == 0:
        return generators
    norms = np.linalg.norm(generators, axis=0)
    scale = max(float(norms.max()), 1.0)
    keep = norms > _ZERO_TOL * scale
    gens, norms = generators[:, keep], norms[keep]
    if gens.shape[1] == 0:
        return np.zeros((n, 0))
    dirs = gens / norms
    # Canonical sign: the first clearly non-zero entry of each direction is positive.
    first = np.argmax(np.abs(dirs) > 1e-8, axis=0)
    signs = np.sign(dirs[first, np.arange(dirs.shape[1])])
    dirs = dirs * signs
    keys = np.round(dirs, 9).T
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = np.ravel(group)
    merged = np.zeros((n, int(group.max()) + 1))
    for j in range(merged.shape[1]):
        members = group == j
        merged[:, j] = dirs[:, members][:, 0] * norms[members].sum()
    return merged


def _facets_full_dim(generators: FloatArray, max_facets: int) -> tuple[FloatArray, FloatArray]:
    """H-rep ``C y <= d`` of the centred full-dimensional zonotope ``S B^m`` (facet formula).

    Every hyperplane spanned by ``n - 1`` linearly independent generators holds a facet;
    its normal ``c`` is the generalised cross product (cofactor vector) and the offset is
    the support value ``||S' c||_1`` (Althoff, Stursberg, Buss 2010, Theorem 7).
    """
    n, m = generators.shape
    if n == 1:
        r = float(np.abs(generators).sum())
        return np.array([[1.0], [-1.0]]), np.array([r, r])
    n_comb = math.comb(m, n - 1)
    if 2 * n_comb > max_facets:
        raise ValueError(
            f"to_polytope: {m} generators in dimension {n} give up to {2 * n_comb} facets, "
            f"more than max_facets={max_facets}; reduce() the zonotope first or raise "
            "max_facets"
        )
    unit = generators / np.linalg.norm(generators, axis=0)
    combos = np.array(list(combinations(range(m), n - 1)), dtype=int)
    stack = unit[:, combos].transpose(1, 0, 2)  # (C, n, n-1)
    normals = np.empty((combos.shape[0], n))
    for i in range(n):
        minors = np.delete(stack, i, axis=1)  # (C, n-1, n-1)
        normals[:, i] = (-1.0) ** i * np.linalg.det(minors)
    lengths = np.linalg.norm(normals, axis=1)
    normals = normals[lengths > _ZERO_TOL] / lengths[lengths > _ZERO_TOL, None]
    normals = np.unique(np.round(np.vstack([normals, -normals]), 12), axis=0)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.abs(normals @ generators).sum(axis=1)
    return normals, offsets


# ------------------------------------------------------------------------------ the class


class Zonotope:
    """Zonotope ``Z = p ⊕ S B^m``, Definition 2.15.

    Parameters
    ----------
    center : array_like, shape (n,)
        The centre ``p``.
    generators : array_like, shape (n, m), optional
        The generator matrix ``S``; ``m = 0`` (the default) is the single point ``{p}``.

    Notes
    -----
    Instances are immutable: the arrays are read-only copies.  ``Z + W`` (zonotopes) is
    the Minkowski sum, ``Z + v`` (vector) a translation, ``M @ Z`` the linear map.
    """

    __slots__ = ("_center", "_generators")
    _center: FloatArray
    _generators: FloatArray
    # Make ``ndarray @ Zonotope`` and ``ndarray + Zonotope`` defer to this class.
    __array_ufunc__ = None

    def __init__(self, center: ArrayLike, generators: ArrayLike | None = None) -> None:
        c = as_vector("center", center)
        if c.shape[0] == 0:
            raise ValueError("center must have at least one entry")
        if generators is None:
            g = np.zeros((c.shape[0], 0))
        else:
            g = as_array("generators", generators)
            if g.ndim == 2 and g.shape[1] == 0 and g.shape[0] == c.shape[0]:
                g = np.zeros((c.shape[0], 0))
            g = as_matrix("generators", g, (c.shape[0], None))
        object.__setattr__(self, "_center", read_only(c))
        object.__setattr__(self, "_generators", read_only(g))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("Zonotope is immutable")

    def __reduce__(self) -> tuple[type, tuple[np.ndarray, np.ndarray]]:
        # immutable slots: pickle as the constructor call
        return type(self), (np.array(self._center), np.array(self._generators))

    # ---------------------------------------------------------------- constructors

    @classmethod
    def from_box(cls, lb: ArrayLike, ub: ArrayLike) -> Zonotope:
        """Box ``[lb, ub]`` as the zonotope ``(lb+ub)/2 ⊕ diag((ub-lb)/2) B^n``.

        Raises
        ------
        ValueError
            If ``lb``/``ub`` are not finite vectors of equal length or ``lb > ub``.
        """
        lo = as_vector("lb", lb)
        hi = as_vector("ub", ub, lo.shape[0])
        if np.any(lo > hi):
            raise ValueError("lb must be <= ub elementwise")
        return cls((lo + hi) / 2.0, np.diag((hi - lo) / 2.0))

    # ------------------------------------------------------------------ attributes

    @property
    def center(self) -> FloatArray:
        """The centre ``p``, shape (n,)."""
        return self._center

    @property
    def generators(self) -> FloatArray:
        """The generator matrix ``S``, shape (n, m)."""
        return self._generators

    @property
    def dim(self) -> int:
        """The dimension ``n``."""
        return int(self._center.shape[0])

    @property
    def n_generators(self) -> int:
        """The number of generators ``m``."""
        return int(self._generators.shape[1])

    @property
    def order(self) -> float:
        """The order ``m / n`` (Girard's convention; Definition 2.15 calls ``m`` the order)."""
        return self.n_generators / self.dim

    def __repr__(self) -> str:
        return f"Zonotope(dim={self.dim}, n_generators={self.n_generators})"

    # ------------------------------------------------------------------ operations

    def __add__(self, other: object) -> Zonotope:
        """Minkowski sum with a zonotope (generators concatenated) or translation."""
        if isinstance(other, Zonotope):
            if other.dim != self.dim:
                raise ValueError(
                    f"dimension mismatch in Zonotope sum: {self.dim} and {other.dim}"
                )
            return Zonotope(
                self._center + other._center,
                np.hstack([self._generators, other._generators]),
            )
        if isinstance(other, (np.ndarray, list, tuple, int, float, np.number)):
            v = as_vector("vector", other, self.dim, allow_scalar=True)
            return Zonotope(self._center + v, self._generators)
        return NotImplemented

    __radd__ = __add__

    def __sub__(self, other: object) -> Zonotope:
        """Translation by ``-v`` (a vector only; the Pontryagin difference is not closed)."""
        if isinstance(other, (np.ndarray, list, tuple, int, float, np.number)):
            v = as_vector("vector", other, self.dim, allow_scalar=True)
            return self + (-v)
        return NotImplemented

    def translate(self, v: ArrayLike) -> Zonotope:
        """``Z + v`` for a vector ``v`` of shape (n,)."""
        return Zonotope(self._center + as_vector("v", v, self.dim), self._generators)

    def linear_map(self, M: ArrayLike) -> Zonotope:
        """Image ``M Z = M p ⊕ M S B^m`` for ``M`` of shape (k, n)."""
        mat = as_matrix("M", M, (None, self.dim))
        if mat.shape[0] == 0:
            raise ValueError("M must have at least one row")
        return Zonotope(mat @ self._center, mat @ self._generators)

    def __rmatmul__(self, M: ArrayLike) -> Zonotope:
        return self.linear_map(M)

    def scale(self, alpha: float) -> Zonotope:
        """Image ``alpha Z = alpha p ⊕ alpha S B^m`` (scaling about the origin)."""
        a = as_scalar("alpha", alpha)
        return Zonotope(a * self._center, a * self._generators)

    def __mul__(self, alpha: float) -> Zonotope:
        if isinstance(alpha, (int, float, np.number)):
            return self.scale(float(alpha))
        return NotImplemented

    __rmul__ = __mul__

    # --------------------------------------------------------------- over-bounds

    def radius(self) -> FloatArray:
        """Half-widths ``Σ_k |S[i, k]|`` of the interval hull, shape (n,)."""
        return np.abs(self._generators).sum(axis=1)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """Tight bounds ``(lb, ub)`` of the zonotope: ``p ∓ Σ_k |S[:, k]|``."""
        r = self.radius()
        return self._center - r, self._center + r

    def bounding_box(self) -> tuple[FloatArray, FloatArray]:
        """Alias of :meth:`bounds` (the name used by Polytope and Ellipsoid)."""
        return self.bounds()

    def interval_hull(self) -> Zonotope:
        """The box over-bound ``■(Z) = p ⊕ diag(Σ_k |S[:, k]|) B^n`` of Section 2.4.2."""
        return Zonotope(self._center, np.diag(self.radius()))

    def reduce(self, order: float, method: str = "girard") -> Zonotope:
        """Outer order reduction to at most ``floor(order * n)`` generators.

        The ``floor(order * n) - n`` most important generators are kept and the others are
        replaced by their interval hull (``n`` axis-aligned generators), so the result
        contains ``Z``.  Importance is ``||g||_1 - ||g||_inf`` for ``method="girard"``
        (Girard 2005) and ``||g||_2`` for ``method="combastel"`` (Combastel 2003).

        Parameters
        ----------
        order : float
            Target order ``m / n``, at least 1.
        method : {"girard", "combastel"}
            Ranking of the generators.

        Returns
        -------
        Zonotope
            ``self`` if it already has at most ``floor(order * n)`` generators.
        """
        o = float(order)
        if not math.isfinite(o) or o < 1.0:
            raise ValueError(f"order must be a finite number >= 1, got {order}")
        if method not in ("girard", "combastel"):
            raise ValueError(f"method must be 'girard' or 'combastel', got {method!r}")
        n, m = self._generators.shape
        target = int(math.floor(o * n + 1e-12))
        if m <= target:
            return self
        g = self._generators
        if method == "girard":
            score = np.abs(g).sum(axis=0) - np.abs(g).max(axis=0)
        else:
            score = np.linalg.norm(g, axis=0)
        n_keep = target - n
        ranked = np.argsort(score, kind="stable")
        boxed, kept = ranked[: m - n_keep], ranked[m - n_keep :]
        box = np.diag(np.abs(g[:, boxed]).sum(axis=1))
        return Zonotope(self._center, np.hstack([g[:, np.sort(kept)], box]))

    # ------------------------------------------------------------ set queries

    def support(self, d: ArrayLike) -> float | FloatArray:
        """Support function ``h_Z(d) = d' p + ||S' d||_1``.

        Parameters
        ----------
        d : array_like, shape (n,) or (k, n)
            One direction or ``k`` directions (rows).

        Returns
        -------
        float or ndarray of shape (k,)
        """
        dirs, single = as_points("d", d, self.dim)
        values = dirs @ self._center + np.abs(dirs @ self._generators).sum(axis=1)
        return float(values[0]) if single else values

    def contains(self, x: ArrayLike, tol: float = 1e-9) -> bool | NDArray[np.bool_]:
        """Whether ``x`` lies within infinity-norm distance ``tol`` of ``Z``.

        Solves the LP ``min s`` over ``ξ ∈ [-1, 1]^m``, ``s >= 0`` with
        ``|x - p - S ξ|_∞ <= s`` (HiGHS) and compares its value, the infinity-norm
        distance from ``x`` to ``Z``, with ``tol``.  The distance LP is always feasible,
        which keeps boundary points robust (a feasibility LP with tight bounds is not:
        HiGHS's presolve may declare a vertex infeasible). A point also counts as inside
        when the distance achieved by the LP's returned ``ξ``, recomputed exactly, is at
        most ``tol`` (HiGHS's reported optimum can exceed the true one by ~1e-9).

        Parameters
        ----------
        x : array_like, shape (n,) or (k, n)
        tol : float
            Non-negative slack in the units of ``x``.

        Returns
        -------
        bool or ndarray of bool, shape (k,)
        """
        pts, single = as_points("x", x, self.dim)
        tol = as_scalar("tol", tol, nonnegative=True)
        lb, ub = self.bounds()
        inside_box = np.all((pts >= lb - tol) & (pts <= ub + tol), axis=1)
        n, m = self._generators.shape
        if m == 0:
            result = np.all(np.abs(pts - self._center) <= tol, axis=1)
        else:
            result = np.zeros(pts.shape[0], dtype=bool)
            ones = np.ones((n, 1))
            a_ub = np.block([[self._generators, -ones], [-self._generators, -ones]])
            bounds = [(-1.0, 1.0)] * m + [(0.0, None)]
            cost = np.r_[np.zeros(m), 1.0]
            for i in np.flatnonzero(inside_box):
                r = pts[i] - self._center
                res = linprog(cost, A_ub=a_ub, b_ub=np.r_[r, -r], bounds=bounds, method="highs")
                if res.status != 0:
                    raise InfeasibleProblemError(
                        f"Zonotope.contains: HiGHS failed on a feasible LP "
                        f"(status {res.status}: {res.message})"
                    )
                # HiGHS's optimal value is exact only to its feasibility tolerances (~1e-9
                # off for nearly degenerate generators); the residual of its returned
                # point, recomputed here, is an achieved distance: a certificate of its own.
                xi = np.clip(res.x[:m], -1.0, 1.0)
                achieved = float(np.max(np.abs(r - self._generators @ xi)))
                result[i] = res.fun <= tol or achieved <= tol
        return bool(result[0]) if single else result

    def sample(
        self, n_samples: int, rng: np.random.Generator | int | None = None
    ) -> FloatArray:
        """``n_samples`` points ``p + S ξ``, ``ξ`` uniform in ``[-1, 1]^m``; (n_samples, n).

        The points lie in ``Z`` but are not uniformly distributed over it.
        """
        k = as_int("n_samples", n_samples, minimum=0)
        gen = as_rng(rng)
        xi = gen.uniform(-1.0, 1.0, size=(int(k), self.n_generators))
        return self._center + xi @ self._generators.T

    # ---------------------------------------------------------- conversions

    def _affine_frame(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(U, N, G)``: orthonormal bases of range(S) and its complement, ``G = U' S``."""
        n = self.dim
        gens = _merge_generators(self._generators)
        if gens.shape[1] == 0:
            return np.zeros((n, 0)), np.eye(n), np.zeros((0, 0))
        u, s, _ = np.linalg.svd(gens, full_matrices=True)
        rank = int(np.sum(s > _ZERO_TOL * s[0]))
        if rank == n:
            # Full-dimensional: stay in the original coordinates (no rotation round-off).
            return np.eye(n), np.zeros((n, 0)), gens
        basis, comp = u[:, :rank], u[:, rank:]
        return basis, comp, _merge_generators(basis.T @ gens)

    def to_polytope(self, max_facets: int = 20000) -> Polytope:
        """Exact H-representation of ``Z`` as a :class:`~ampc.sets.polytope.Polytope`.

        Zero and parallel generators are merged first.  A full-dimensional zonotope with
        ``m`` generators in ``R^n`` has at most ``2 C(m, n-1)`` facets, one pair per
        hyperplane spanned by ``n - 1`` generators; a degenerate one (``rank S = r < n``)
        is described in its affine hull by equality pairs plus the facets of its
        ``r``-dimensional image.

        Parameters
        ----------
        max_facets : int
            Refuse (``ValueError``) when the facet count bound ``2 C(m, n-1)`` exceeds it.
        """
        if int(max_facets) < 2:
            raise ValueError(f"max_facets must be >= 2, got {max_facets}")
        basis, comp, reduced = self._affine_frame()
        rows: list[FloatArray] = []
        offs: list[FloatArray] = []
        if basis.shape[1] > 0:
            normals, d = _facets_full_dim(reduced, int(max_facets))
            rows.append(normals @ basis.T)
            offs.append(d + normals @ basis.T @ self._center)
        if comp.shape[1] > 0:
            rows.extend([comp.T, -comp.T])
            offs.extend([comp.T @ self._center, -comp.T @ self._center])
        return Polytope(np.vstack(rows), np.concatenate(offs))

    @property
    def vertices(self) -> FloatArray:
        """Vertices of ``Z``, shape (k, n), by hull of the ``2^m`` generator sign sums.

        A property, as ``Polytope.vertices``.  Zero and parallel generators are merged
        first; the hull is taken (scipy/Qhull) in the affine hull of ``Z``.  Refuses
        (``ValueError``) more than :data:`MAX_VERTEX_GENERATORS` merged generators.
        """
        from scipy.spatial import ConvexHull

        basis, _, reduced = self._affine_frame()
        rank, m = reduced.shape
        if rank == 0:
            return self._center[None, :].copy()
        if m > MAX_VERTEX_GENERATORS:
            raise ValueError(
                f"vertices: {m} generators exceed MAX_VERTEX_GENERATORS={MAX_VERTEX_GENERATORS} "
                "(2^m candidate points); reduce() the zonotope or use to_polytope()"
            )
        signs = np.array(np.meshgrid(*([[-1.0, 1.0]] * m), indexing="ij")).reshape(m, -1).T
        local = signs @ reduced.T  # (2^m, rank)
        if rank == 1:
            idx = [int(np.argmin(local[:, 0])), int(np.argmax(local[:, 0]))]
        else:
            idx = list(ConvexHull(local).vertices)
        return self._center + local[idx] @ basis.T

    # ------------------------------------------------------- interval matrices

    def interval_matrix_map(self, J_center: ArrayLike, J_radius: ArrayLike) -> Zonotope:
        """Zonotope inclusion ``◇(J Z)`` of ``J = [J_c - J_r, J_c + J_r]`` times ``Z``.

        See :func:`interval_matrix_zonotope_product`.
        """
        return interval_matrix_zonotope_product(J_center, J_radius, self)


def interval_matrix_zonotope_product(
    J_center: ArrayLike, J_radius: ArrayLike, Z: Zonotope
) -> Zonotope:
    """Zonotope inclusion ``◇`` of Section 2.4.2 (Alamo, Bravo, Camacho 2005, Theorem 3).

    For the interval matrix ``J = [J_c - J_r, J_c + J_r]`` (shape (k, n)) and
    ``Z = p ⊕ S B^m``::

        J Z ⊆ J_c p ⊕ [J_c S, Q] B^{m+k},
        Q = diag_i( Σ_j J_r[i, j] (|p_j| + Σ_l |S[j, l]|) ).

    It holds because ``J x = J_c x + Δ x`` with ``|Δ| <= J_r`` and
    ``|(Δ x)_i| <= Σ_j J_r[i, j] |x_j|``, ``|x_j| <= |p_j| + Σ_l |S[j, l]|`` on ``Z``.

    Parameters
    ----------
    J_center, J_radius : array_like, shape (k, n)
        Midpoint and (non-negative) radius of the interval matrix.
    Z : Zonotope
        Zonotope of dimension ``n``.

    Returns
    -------
    Zonotope
        Dimension ``k``, ``m + k`` generators.
    """
    if not isinstance(Z, Zonotope):
        raise TypeError(f"Z must be a Zonotope, got {type(Z).__name__}")
    jc = as_matrix("J_center", J_center, (None, Z.dim))
    jr = as_matrix("J_radius", J_radius, (jc.shape[0], Z.dim))
    if jc.shape[0] == 0:
        raise ValueError("J_center must have at least one row")
    if np.any(jr < 0.0):
        raise ValueError("J_radius must be non-negative elementwise")
    magnitude = np.abs(Z.center) + Z.radius()
    q = np.diag(jr @ magnitude)
    return Zonotope(jc @ Z.center, np.hstack([jc @ Z.generators, q]))
