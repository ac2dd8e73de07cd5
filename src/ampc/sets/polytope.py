"""Exact convex polytopes in H-representation: the class :class:`Polytope`.

Inside: :class:`Polytope` (an immutable value ``{x : A x <= b}`` with lazily cached
vertices), its constructors (:meth:`Polytope.from_vertices`, :meth:`Polytope.box`,
:meth:`Polytope.full_space`, :meth:`Polytope.empty`) and the set operations of the
thesis's Section 2.1 (Notations): Minkowski sum ``X ⊕ Y``, Pontryagin difference
``X ⊖ Y = {z : z + y ∈ X ∀ y ∈ Y}``, linear image ``H X``, intersection, convex hull,
support function, containment, redundancy removal, bounding box, Chebyshev ball, volume
and uniform sampling.

Numerics
--------
- Vertex enumeration (H -> V) and facet enumeration (V -> H) use qhull through scipy
  (``HalfspaceIntersection`` around the Chebyshev centre, ``ConvexHull``). Sets of
  lower dimension (a segment in R^2, ``P ⊖ P``, a polytope cut by an equality) are
  first reduced to their affine hull, so qhull only ever sees full-dimensional input.
  (cddlib's float double-description method is not used for this: it can silently
  lose vertices on Minkowski sums in R^3, depending on its row order.)
- Redundancy removal (:meth:`Polytope.minimal`) is cddlib's LP-based canonicalisation
  (``cdd.matrix_canonicalize``, which also finds implicit equalities).
- The small LPs (support function, Chebyshev ball, emptiness, boundedness, implicit
  equalities) use cddlib's dual simplex via :mod:`ampc.sets.lp` (~20-70 µs each in
  dimensions 2-6, against ~1.2 ms for ``scipy.optimize.linprog``'s set-up).

Every LP, qhull and cdd call is fed rows normalised to unit Euclidean norm, so the
tolerances are Euclidean distances:

- :data:`TOL` (``1e-9``): a polytope is *empty* when no point lies within ``TOL`` of
  every half-space (the Chebyshev LP value is ``< -TOL``); ``contains`` and
  ``is_subset`` accept violations up to ``tol`` (default ``TOL``) per normalised row.
- A set whose inscribed ball has radius ``<= 1e-9`` is treated as lower-dimensional:
  rows whose slack cannot exceed ``TOL`` on it are its implicit equalities.
- Vertices closer than ``1e-9`` (relative to the coordinates' magnitude) are merged.

Minkowski sums and hulls go through vertices, so their cost grows with the vertex
counts: fine in dimensions 2-4; in dimension 6 a sum of a polytope with hundreds of
vertices and a box is beyond a float convex hull (qhull precision errors, raised as
``RuntimeError``).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, cast

import cdd
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull, Delaunay, HalfspaceIntersection, QhullError, cKDTree

from ampc._validation import (
    as_int,
    as_matrix,
    as_points,
    as_scalar,
    as_vector,
    read_only,
)
from ampc.errors import EmptySetError, UnboundedSetError
from ampc.sets.lp import lp_max

__all__ = ["TOL", "Polytope", "UnitHalfspaces", "normalise_halfspaces"]

TOL: float = 1e-9
"""Default distance tolerance for emptiness, containment and inclusion tests."""

_VERTEX_DIM_MAX = 6  # up to this dimension, many support queries go through the vertices
_INV_COND_MAX = 1e10  # square maps with a larger condition number go through the vertices
_THIN = 1e-9  # Chebyshev radius below which a set is treated as lower-dimensional
_NORM_SAFE_MIN, _NORM_SAFE_MAX = 1e-150, 1e150  # squares of entries stay normal floats
_JOGGLE_MAX_POINTS = 2000  # beyond this, a failed exact hull is not retried with joggling
_GORDAN_ROWS_PER_DIM = 6  # is_bounded: one Gordan LP up to 6 n rows, else 2 n small LPs

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------- validation


def _vector(x: Any, name: str, who: str, n: int | None = None) -> FloatArray:
    arr = as_vector(f"{who}: {name}", x)
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{who}: {name} has length {arr.shape[0]} but the dimension is {n}")
    return arr


class UnitHalfspaces(NamedTuple):
    """Half-spaces ``a_i x <= b_i`` scaled to ``||a_i|| = 1`` (see :func:`normalise_halfspaces`).

    Attributes
    ----------
    A, b
        The kept rows, each divided by its Euclidean norm.
    norms
        The norms of *all* input rows (a row was dropped when its norm is ``<= zero_tol``).
    dropped_min_b
        ``min b_i`` over the dropped (zero) rows, ``+inf`` when none was dropped: a value
        below zero means a row ``0 x <= b_i < 0``, i.e. an empty set.
    """

    A: FloatArray
    b: FloatArray
    norms: FloatArray
    dropped_min_b: float


def normalise_halfspaces(A: FloatArray, b: FloatArray, zero_tol: float = 0.0) -> UnitHalfspaces:
    """Scale each half-space ``a_i x <= b_i`` to unit Euclidean norm; drop zero rows.

    The one normalisation of the set layer: every LP, qhull and cdd call of
    :class:`Polytope` and the recursions of :mod:`ampc.invariance` see rows of unit
    norm, so their tolerances are Euclidean distances (``b_i`` is the signed distance of
    the origin to the hyperplane of row ``i``).

    Parameters
    ----------
    A : (m, n) float array, finite
    b : (m,) float array, finite
    zero_tol : float >= 0
        Rows with ``||a_i|| <= zero_tol`` are dropped (``0`` drops exact zeros only).

    Returns
    -------
    UnitHalfspaces
    """
    with np.errstate(over="ignore", under="ignore"):
        norms = np.linalg.norm(A, axis=1)
        if A.size:
            # sqrt(sum a^2) loses digits when a^2 underflows to a subnormal (|a| < ~1e-154)
            # or overflows: such rows are scaled by their largest entry first.
            amax = np.max(np.abs(A), axis=1)
            extreme = (amax > 0.0) & ((amax < _NORM_SAFE_MIN) | (amax > _NORM_SAFE_MAX))
            if np.any(extreme):
                scale = amax[extreme, None]
                norms[extreme] = amax[extreme] * np.linalg.norm(A[extreme] / scale, axis=1)
        keep = norms > zero_tol
        # A row whose distance b_i / ||a_i|| overflows (subnormal a_i) is a zero row to
        # float precision: dropped like one, its b_i kept for the emptiness test.
        keep[keep] = np.isfinite(b[keep] / norms[keep])
    dropped = b[~keep]
    return UnitHalfspaces(
        A[keep] / norms[keep, None],
        b[keep] / norms[keep],
        norms,
        float(dropped.min()) if dropped.size else float("inf"),
    )


def _same_dim(who: str, p: int, q: int) -> None:
    if p != q:
        raise ValueError(f"{who}: dimensions differ (self has dim {p}, other has dim {q})")


# --------------------------------------------------------------------------- cdd helpers


def _h_matrix(A: FloatArray, b: FloatArray) -> cdd.Matrix:
    # pycddlib's stubs ask for nested Sequences; it iterates an ndarray the same way.
    rows = cast("list[list[float]]", np.hstack([b.reshape(-1, 1), -A]))
    return cdd.matrix_from_array(rows, rep_type=cdd.RepType.INEQUALITY)


def _rows_from_cdd(mat: cdd.Matrix, n: int) -> tuple[FloatArray, FloatArray]:
    """Turn a cdd H-matrix (``b - A x >= 0``, equalities in lin_set) into ``A x <= b``.

    Each equality row becomes two opposite inequalities; rows are normalised and the
    trivial row ``0 <= 1`` that cdd may emit is dropped.
    """
    arr = np.array(mat.array, dtype=float).reshape(-1, n + 1)
    b, A = arr[:, 0], -arr[:, 1:]
    lin = sorted(mat.lin_set)
    if lin:
        A = np.vstack([A, -A[lin]])
        b = np.concatenate([b, -b[lin]])
    unit = normalise_halfspaces(A, b)
    return unit.A, unit.b


def _unique_rows(V: FloatArray, tol: float, return_index: bool = False) -> Any:
    """Rows of V without near-duplicates (max-norm distance <= tol * scale), in order."""
    if V.shape[0] <= 1:
        return np.arange(V.shape[0]) if return_index else V
    scale = max(1.0, float(np.abs(V).max()))
    pairs = cKDTree(V).query_pairs(tol * scale, p=np.inf, output_type="ndarray")
    keep = np.ones(V.shape[0], dtype=bool)
    keep[pairs.max(axis=1)] = False
    return np.flatnonzero(keep) if return_index else V[keep]


def _affine_rank(V: FloatArray) -> int:
    if V.shape[0] <= 1:
        return 0
    centred = V - V.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    scale = max(1.0, float(np.abs(V).max()))
    return int(np.sum(s > 1e-9 * scale))


def _facets_of_points(V: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """H-representation (unit rows) and vertices of the convex hull of the rows of V.

    Works for any affine rank. The vertices returned are input points (the hull's
    extreme points), so they are exact.

    The affine hull is found by an SVD of the centred points; it contributes pairs of
    opposite equality rows. Inside it, a 1-D hull is an interval and a hull of
    dimension >= 2 comes from qhull (``scipy.spatial.ConvexHull``), whose triangulated
    facets are merged when coplanar.
    """
    k, n = V.shape
    centre = V.mean(axis=0)
    r = _affine_rank(V)
    Wt = _right_singular_vectors(V - centre)
    W, N = Wt[:r], Wt[r:]
    rows = [N, -N]
    rhs = [N @ centre, -(N @ centre)]
    if r == 0:
        extreme = np.array([0])
    elif r == 1:
        y = (V - centre) @ W[0]
        extreme = np.array([int(np.argmin(y)), int(np.argmax(y))])
        rows += [W, -W]
        rhs += [np.array([y.max() + W[0] @ centre]), np.array([-y.min() - W[0] @ centre])]
    else:
        Y = (V - centre) @ W.T
        try:
            hull = ConvexHull(Y)
        except QhullError as exc:
            if k > _JOGGLE_MAX_POINTS:
                raise RuntimeError(
                    f"Polytope.from_vertices: qhull failed on {k} points in {r} dimensions "
                    "(too many nearly degenerate points for a float convex hull)"
                ) from exc
            # Nearly flat inside the affine hull: joggled input (perturbation ~1e-11).
            hull = ConvexHull(Y, qhull_options="QJ")
        extreme = np.asarray(hull.vertices)
        eq = hull.equations
        a, d = eq[:, :-1], eq[:, -1]
        rows.append(a @ W)
        rhs.append(-d + a @ (W @ centre))
    A = np.vstack(rows)
    b = np.concatenate(rhs)
    A, b, _, _ = normalise_halfspaces(A, b)
    # Triangulated pieces of one facet carry (numerically) the same hyperplane.
    _, keep = np.unique(np.round(np.hstack([A, b[:, None]]), 10), axis=0, return_index=True)
    keep = np.sort(keep)
    return A[keep], b[keep], _unique_rows(V[extreme], 1e-12)


def _vertices_of_rows(A: FloatArray, b: FloatArray) -> FloatArray:
    """Vertices of the bounded, non-empty polytope ``{x : A x <= b}`` (unit rows).

    Full-dimensional sets (Chebyshev radius > :data:`_THIN`) go through qhull's
    half-space intersection around the Chebyshev centre. Thinner sets are reduced to
    their affine hull: rows whose slack cannot exceed :data:`TOL` on the set (found by
    LPs) are implicit equalities; the set is parametrised on their solution space and
    enumerated there (a point, an interval, or qhull again).
    """
    m, n = A.shape
    res = _chebyshev_lp(A, b, r_max=1.0)
    if res.x is None:  # pragma: no cover - callers check emptiness first
        raise EmptySetError("Polytope.vertices: the polytope is empty")
    centre, radius = res.x[:-1], float(res.x[-1])
    if n == 1:
        a = A[:, 0]
        lo, hi = float(np.max(b[a < 0] / a[a < 0])), float(np.min(b[a > 0] / a[a > 0]))
        if hi - lo <= TOL:  # a point (possibly non-empty only within TOL)
            return np.array([[0.5 * (lo + hi)]])
        return np.array([[lo], [hi]])
    if radius > _THIN:
        try:
            hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), centre)
        except QhullError:
            # Near-duplicate redundant rows can break qhull's merging: drop them, retry.
            A, b = _irredundant_rows(A, b)
            try:
                hs = HalfspaceIntersection(np.hstack([A, -b[:, None]]), centre)
            except QhullError as exc:
                raise RuntimeError(
                    f"Polytope.vertices: qhull failed on {A.shape[0]} irredundant rows in "
                    f"{n} dimensions (too degenerate for float vertex enumeration)"
                ) from exc
        return _unique_rows(hs.intersections, 1e-9)
    # Thin: a set that is non-empty only within TOL is first relaxed onto its nearest
    # feasible version (each unit row moved out by the violation).
    b = b + max(0.0, -radius)
    slack = b - A @ centre
    eq = []
    for i in np.flatnonzero(slack <= _THIN + max(0.0, -radius)):
        c = -A[i]  # maximise the slack b_i - a_i·x
        r_i = lp_max(c, A, b)
        if r_i.status == "optimal" and b[i] + r_i.value <= TOL:
            eq.append(i)
    if not eq:  # pragma: no cover - radius ~ 0 implies an implicit equality
        raise RuntimeError("Polytope.vertices: thin set without implicit equalities")
    A_e, b_e = A[eq], b[eq]
    # numpy's stubs type lstsq's solution as floating[Any]; the inputs are float64.
    x0 = cast(FloatArray, np.linalg.lstsq(A_e, b_e, rcond=None)[0])
    _, s, Vt = np.linalg.svd(A_e)
    rank = int(np.sum(s > 1e-9 * max(1.0, float(s[0]))))
    Z = Vt[rank:].T  # (n, n - rank) basis of the affine hull's directions
    if Z.shape[1] == 0:
        return x0[None, :]
    others = np.setdiff1d(np.arange(m), eq)
    A_r = A[others] @ Z
    b_r = b[others] - A[others] @ x0
    A_r, b_r, _, _ = normalise_halfspaces(A_r, b_r, zero_tol=1e-12)
    Y = _vertices_of_rows(A_r, b_r)
    return x0 + Y @ Z.T


def _irredundant_rows(A: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Drop redundant unit rows of a non-empty polytope, one LP per row.

    Row i is redundant when ``max a_i·x`` over the other kept rows (with row i relaxed
    by 1 to keep the LP bounded) does not exceed ``b_i + TOL``. Duplicates go first.
    """
    keep_idx = _unique_rows(np.hstack([A, b[:, None]]), 1e-12, return_index=True)
    A, b = A[keep_idx], b[keep_idx]
    keep = np.ones(A.shape[0], dtype=bool)
    for i in range(A.shape[0]):
        keep[i] = False
        others = np.flatnonzero(keep)
        G = np.vstack([A[others], A[i]])
        h = np.concatenate([b[others], [b[i] + 1.0]])
        res = lp_max(A[i], G, h)
        keep[i] = not (res.status == "optimal" and res.value <= b[i] + TOL)
    return A[keep], b[keep]


def _facet_rows(A: FloatArray, b: FloatArray, V: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rows of a full-dimensional polytope that are facets, from its vertices V.

    A row is a facet when the vertices on it (within 1e-9) span an (n-1)-flat;
    duplicates of a facet are dropped.
    """
    n = A.shape[1]
    keep_idx = _unique_rows(np.hstack([A, b[:, None]]), 1e-10, return_index=True)
    A, b = A[keep_idx], b[keep_idx]
    scale = max(1.0, float(np.abs(V).max()))
    on = np.abs(V @ A.T - b) <= 1e-9 * scale
    keep = np.array(
        [on[:, i].sum() >= n and _affine_rank(V[on[:, i]]) == n - 1 for i in range(A.shape[0])]
    )
    return A[keep], b[keep]


def _right_singular_vectors(X: FloatArray) -> FloatArray:
    """All n right singular vectors (rows, by decreasing singular value) of X (k, n)."""
    k, n = X.shape
    if k < n:
        X = np.vstack([X, np.zeros((n - k, n))])
    return np.linalg.svd(X, full_matrices=False)[2]


def _rebuild(A: FloatArray, b: FloatArray) -> Polytope:
    return Polytope._raw(A, b)


# --------------------------------------------------------------------------- the class


class Polytope:
    """A convex polyhedron ``{x ∈ R^n : A x <= b}`` (immutable value).

    The H-representation is the primary form; vertices, emptiness, boundedness and the
    normalised rows are computed on first use and cached. ``A`` and ``b`` are
    read-only arrays. Two polytopes compare equal (``==``) when they are the same set
    (mutual inclusion up to :data:`TOL`); since equal sets may have different
    representations, polytopes are unhashable (``__hash__ = None``).

    Parameters
    ----------
    A : (m, n) array_like, m >= 1, n >= 1, finite
    b : (m,) array_like, finite

    Raises
    ------
    ValueError
        On wrong shapes, non-finite entries or mismatching row counts.

    Notes
    -----
    Operators: ``P + Q`` / ``P + v`` / ``v + P`` (Minkowski sum / translation),
    ``P - Q`` / ``P - v`` (Pontryagin difference / translation), ``P & Q``
    (intersection), ``M @ P`` (linear image), ``a * P`` (scaling), ``-P``, ``P <= Q``
    (inclusion), ``P == Q`` (same set).
    """

    __slots__ = ("_A", "_b", "_cache")
    __hash__ = None  # type: ignore[assignment]
    # Make numpy defer to our reflected operators (v + P, M @ P) instead of broadcasting.
    __array_ufunc__ = None

    _A: FloatArray
    _b: FloatArray
    _cache: dict[str, Any]

    def __init__(self, A: ArrayLike, b: ArrayLike) -> None:
        who = "Polytope"
        A_ = as_matrix(f"{who}: A", A)
        b_ = _vector(b, "b", who)
        m, n = A_.shape
        if m == 0:
            raise ValueError(f"{who}: A has no rows; use Polytope.full_space(n) for R^n")
        if n == 0:
            raise ValueError(f"{who}: A has no columns (dimension must be >= 1)")
        if b_.shape[0] != m:
            raise ValueError(f"{who}: A has {m} rows but b has {b_.shape[0]} entries")
        self._init(A_, b_)

    def _init(self, A: FloatArray, b: FloatArray) -> None:
        object.__setattr__(self, "_A", read_only(A))
        object.__setattr__(self, "_b", read_only(b))
        object.__setattr__(self, "_cache", {})

    @classmethod
    def _raw(cls, A: FloatArray, b: FloatArray, **cache: Any) -> Polytope:
        """Build without validation (internal: inputs already checked)."""
        obj = object.__new__(cls)
        obj._init(A, b)
        obj._cache.update(cache)
        return obj

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Polytope is immutable")

    def __reduce__(self) -> tuple[Any, tuple[FloatArray, FloatArray]]:
        return _rebuild, (np.array(self._A), np.array(self._b))

    def __copy__(self) -> Polytope:
        return self

    def __deepcopy__(self, memo: dict[int, Any]) -> Polytope:
        return self

    # ----------------------------------------------------------------- constructors

    @classmethod
    def full_space(cls, n: int) -> Polytope:
        """The whole space ``R^n`` (the only polytope with no rows)."""
        n = as_int("Polytope.full_space: n", n)
        return cls._raw(np.zeros((0, n)), np.zeros(0), empty=False, bounded=False)

    @classmethod
    def empty(cls, n: int) -> Polytope:
        """A canonical empty polytope in ``R^n`` (``x_1 <= -1`` and ``-x_1 <= -1``)."""
        n = as_int("Polytope.empty: n", n)
        A = np.zeros((2, n))
        A[0, 0], A[1, 0] = 1.0, -1.0
        return cls._raw(A, np.array([-1.0, -1.0]), empty=True, bounded=True, is_minimal=True)

    @classmethod
    def box(cls, lb: ArrayLike, ub: ArrayLike) -> Polytope:
        """The box ``{x : lb <= x <= ub}``.

        Parameters
        ----------
        lb, ub : (n,) array_like, finite, ``lb <= ub`` elementwise
        """
        who = "Polytope.box"
        lo = _vector(lb, "lb", who)
        hi = _vector(ub, "ub", who)
        if lo.shape != hi.shape:
            raise ValueError(f"{who}: lb has length {lo.shape[0]} but ub has {hi.shape[0]}")
        if lo.shape[0] == 0:
            raise ValueError(f"{who}: lb and ub must have length >= 1")
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"{who}: lb[{i}] = {lo[i]} exceeds ub[{i}] = {hi[i]}")
        n = lo.shape[0]
        eye = np.eye(n)
        return cls._raw(
            np.vstack([eye, -eye]),
            np.concatenate([hi, -lo]),
            empty=False,
            bounded=True,
            is_minimal=bool(np.all(lo < hi)),
        )

    @classmethod
    def from_vertices(cls, V: ArrayLike) -> Polytope:
        """Convex hull of the rows of ``V`` (facet enumeration with qhull).

        Lower-dimensional hulls are allowed (a point, a segment in R^2, ...); their
        affine hull appears as pairs of opposite inequalities.

        Parameters
        ----------
        V : (k, n) array_like, k >= 1, n >= 1, finite

        Raises
        ------
        ValueError
            On a bad array.
        RuntimeError
            If qhull fails on more than 2000 nearly degenerate points (smaller sets are
            retried with joggled input).
        """
        who = "Polytope.from_vertices"
        V_ = as_matrix(f"{who}: V", V)
        k, n = V_.shape
        if k == 0 or n == 0:
            raise ValueError(f"{who}: V must have at least one row and one column, got {V_.shape}")
        A, b, vertices = _facets_of_points(V_)
        return cls._raw(A, b, empty=False, bounded=True, vertices=read_only(vertices, copy=False))

    # ----------------------------------------------------------------- basic data

    @property
    def A(self) -> FloatArray:
        """Constraint matrix (m, n), read-only."""
        return self._A

    @property
    def b(self) -> FloatArray:
        """Constraint vector (m,), read-only."""
        return self._b

    @property
    def dim(self) -> int:
        """Ambient dimension n."""
        return int(self._A.shape[1])

    @property
    def n_constraints(self) -> int:
        """Number of rows m of the H-representation."""
        return int(self._A.shape[0])

    def __repr__(self) -> str:
        if self.is_empty:
            return f"Polytope(dim={self.dim}, n_constraints={self.n_constraints}, empty)"
        return (
            f"Polytope(dim={self.dim}, n_constraints={self.n_constraints}, "
            f"bounded={self.is_bounded})"
        )

    def _normalised(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Rows scaled to unit norm, zero rows dropped; also the original row norms.

        A zero row with ``b_i < -TOL`` makes the set empty; it is kept as ``0 <= -1`` so
        that the LPs see the infeasibility.
        """
        cached = self._cache.get("normalised")
        if cached is None:
            A, b, norms, dropped_min_b = normalise_halfspaces(self._A, self._b)
            if dropped_min_b < -TOL:
                A = np.vstack([A, np.zeros((1, self.dim))])
                b = np.concatenate([b, [-1.0]])
            cached = (A, b, norms)
            self._cache["normalised"] = cached
        return cached

    # ----------------------------------------------------------------- predicates

    @property
    def is_empty(self) -> bool:
        """True if no point lies within :data:`TOL` of every half-space.

        Solves the Chebyshev LP ``max r s.t. a_i·x + r <= b_i`` (unit rows, ``r <= 1``)
        and declares the set empty when the optimum is below ``-TOL``.
        """
        empty = self._cache.get("empty")
        if empty is None:
            A, b, _ = self._normalised()
            if A.shape[0] == 0:
                empty = False
            else:
                res = _chebyshev_lp(A, b, r_max=1.0)
                empty = res.status == "infeasible" or res.value < -TOL
            self._cache["empty"] = empty
        return bool(empty)

    @property
    def is_bounded(self) -> bool:
        """True if the set is bounded (the empty set counts as bounded).

        A non-empty ``{A x <= b}`` is bounded iff its recession cone ``{d : A d <= 0}``
        is ``{0}``, which does not depend on ``b``. With few rows (``m <= 6 n``) this is
        Gordan's alternative, one LP ``A^T y = 0, y >= 1`` with ``m`` variables; with
        more rows (long Minkowski sums have thousands) it is ``2 n`` LPs with ``n``
        variables, ``max ±x_j`` over ``{A x <= 1}`` (unit rows; it contains the origin,
        so every LP is feasible), all finite. Measured with cddlib: the first is ~2x
        faster for ``m`` up to ~``5 n``, the second 5-60x faster for ``m >= 20 n``.
        """
        bounded = self._cache.get("bounded")
        if bounded is None:
            if self.is_empty:
                bounded = True
            else:
                A, _, _ = self._normalised()
                m, n = A.shape
                if m <= n or np.linalg.matrix_rank(A) < n:
                    bounded = False
                else:
                    bounded = False
                    if m <= _GORDAN_ROWS_PER_DIM * n:
                        # variables y (m): -y <= -1 and A^T y = 0
                        G = np.vstack([-np.eye(m), A.T])
                        h = np.concatenate([-np.ones(m), np.zeros(n)])
                        eq = frozenset(range(m, m + n))
                        bounded = lp_max(np.zeros(m), G, h, eq).status == "optimal"
                    if not bounded:
                        # A feasible y certifies boundedness; its absence does not:
                        # cddlib's float simplex called this LP infeasible for a bounded
                        # random 3-D MPI set (HiGHS: feasible), so the direct test decides.
                        ones = np.ones(m)
                        bounded = all(
                            lp_max(d, A, ones).status == "optimal"
                            for d in np.vstack([np.eye(n), -np.eye(n)])
                        )
            self._cache["bounded"] = bounded
        return bool(bounded)

    def contains(self, x: ArrayLike, tol: float = TOL) -> bool | NDArray[np.bool_]:
        """Membership ``A x <= b`` with each normalised row allowed a slack ``tol``.

        Parameters
        ----------
        x : (n,) or (k, n) array_like
        tol : float >= 0

        Returns
        -------
        bool for one point, (k,) bool array for many.
        """
        who = "Polytope.contains"
        X, single = as_points(f"{who}: x", x, self.dim)
        tol = as_scalar(f"{who}: tol", tol, nonnegative=True)
        norms = self._normalised()[2]
        ok = np.all(X @ self._A.T - self._b <= tol * norms, axis=1)
        return bool(ok[0]) if single else ok

    def is_subset(self, other: Polytope, tol: float = TOL) -> bool:
        """``self ⊆ other``: ``h_self(a_i) <= b_i + tol ||a_i||`` for every row of other."""
        who = "Polytope.is_subset"
        _require_polytope(other, "other", who)
        _same_dim(who, self.dim, other.dim)
        tol = as_scalar(f"{who}: tol", tol, nonnegative=True)
        if self.is_empty:
            return True
        if other.n_constraints == 0:
            return True
        h = self._support_many(other.A)
        norms = other._normalised()[2]
        return bool(np.all(h <= other.b + tol * norms))

    def __le__(self, other: object) -> bool:
        if not isinstance(other, Polytope):
            return NotImplemented
        return self.is_subset(other)

    def __ge__(self, other: object) -> bool:
        if not isinstance(other, Polytope):
            return NotImplemented
        return other.is_subset(self)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Polytope):
            return NotImplemented
        if self.dim != other.dim:
            return False
        return self.is_subset(other) and other.is_subset(self)

    # ----------------------------------------------------------------- V-representation

    @property
    def vertices(self) -> FloatArray:
        """Vertices (k, n), read-only (qhull half-space intersection; see module notes).

        Raises
        ------
        EmptySetError
            If the polytope is empty.
        UnboundedSetError
            If it is unbounded.
        RuntimeError
            If qhull cannot enumerate a very degenerate set even after redundancy
            removal (seen only for thousands of near-parallel rows in dimension 6).
        """
        V = self._cache.get("vertices")
        if V is None:
            if self.is_empty:
                raise EmptySetError("Polytope.vertices: the polytope is empty")
            A, b, _ = self._normalised()
            if A.shape[0] == 0:
                raise UnboundedSetError("Polytope.vertices: the polytope is all of R^n")
            if not self.is_bounded:
                raise UnboundedSetError("Polytope.vertices: the polytope is unbounded")
            V = read_only(_vertices_of_rows(A, b), copy=False)
            self._cache["vertices"] = V
            self._cache["bounded"] = True
        return V

    # ----------------------------------------------------------------- LP quantities

    def _support_many(self, D: FloatArray) -> FloatArray:
        """Support values for rows of D; ``inf`` where unbounded. Raises if empty."""
        if self.is_empty:
            raise EmptySetError("Polytope.support: the polytope is empty")
        V = self._cache.get("vertices")
        if (
            V is None
            and D.shape[0] > 1
            and self.dim <= _VERTEX_DIM_MAX
            and self.n_constraints > 0
            and self.is_bounded
        ):
            V = self.vertices
        if V is not None:
            return (D @ V.T).max(axis=1)
        A, b, _ = self._normalised()
        out = np.empty(D.shape[0])
        for i, d in enumerate(D):
            if not np.any(d):
                out[i] = 0.0
                continue
            res = lp_max(d, A, b)
            if res.status == "infeasible":  # pragma: no cover - excluded by is_empty
                raise EmptySetError("Polytope.support: the polytope is empty")
            out[i] = res.value
        return out

    def support(
        self, direction: ArrayLike, *, allow_unbounded: bool = False
    ) -> float | FloatArray:
        """Support function ``h_P(d) = max_{x ∈ P} d·x`` (thesis Sec. 2.1 set notation).

        Many directions of a bounded polytope in dimension <= 6 are answered from its
        (cached) vertices, otherwise by one LP each.

        Parameters
        ----------
        direction : (n,) or (k, n) array_like
        allow_unbounded : bool
            Return ``inf`` in the directions the polytope is unbounded in instead of
            raising (the invariant-set recursions start from unbounded constraint sets).

        Returns
        -------
        float for one direction, (k,) array for many.

        Raises
        ------
        EmptySetError
            If the polytope is empty.
        UnboundedSetError
            If it is unbounded in a queried direction (unless ``allow_unbounded``).
        """
        D, single = as_points("Polytope.support: direction", direction, self.dim)
        h = self._support_many(D)
        bad = np.flatnonzero(~np.isfinite(h))
        if bad.size and not allow_unbounded:
            raise UnboundedSetError(
                f"Polytope.support: the polytope is unbounded in direction {D[bad[0]]}"
            )
        return float(h[0]) if single else h

    def chebyshev_center(self) -> tuple[FloatArray, float]:
        """Centre and radius of the largest Euclidean ball inside (one LP).

        Returns
        -------
        (center (n,), radius >= 0); radius 0 for lower-dimensional sets.

        Raises
        ------
        EmptySetError, UnboundedSetError (when the inscribed radius is unbounded)
        """
        if self.is_empty:
            raise EmptySetError("Polytope.chebyshev_center: the polytope is empty")
        A, b, _ = self._normalised()
        res = _chebyshev_lp(A, b, r_max=None)
        if res.status == "unbounded" or A.shape[0] == 0:
            raise UnboundedSetError(
                "Polytope.chebyshev_center: the polytope contains arbitrarily large balls"
            )
        if res.status != "optimal" or res.x is None:  # pragma: no cover
            raise EmptySetError("Polytope.chebyshev_center: the polytope is empty")
        return res.x[:-1].copy(), max(float(res.x[-1]), 0.0)

    def bounding_box(self) -> tuple[FloatArray, FloatArray]:
        """Smallest axis-aligned box ``(lb, ub)`` containing the polytope."""
        n = self.dim
        eye = np.eye(n)
        h = self._support_many(np.vstack([eye, -eye]))
        if not np.all(np.isfinite(h)):
            raise UnboundedSetError("Polytope.bounding_box: the polytope is unbounded")
        return -h[n:], h[:n]

    def volume(self) -> float:
        """n-dimensional volume (length in 1-D; 0.0 if empty or lower-dimensional).

        Computed with qhull (``scipy.spatial.ConvexHull``) from the vertices; meant for
        small dimensions (the vertex count grows quickly with n).
        """
        if self.is_empty:
            return 0.0
        V = self.vertices
        if self.dim == 1:
            return float(V.max() - V.min())
        if _affine_rank(V) < self.dim:
            return 0.0
        return float(ConvexHull(V).volume)

    # ----------------------------------------------------------------- operations

    def minimal(self) -> Polytope:
        """The same set with redundant rows removed and rows normalised to unit norm.

        If the vertices are cached and the set is full-dimensional, the facets are read
        off the vertices (a row is kept when the vertices on it span a hyperplane).
        Otherwise cddlib's LP-based canonicalisation (``matrix_canonicalize``) is used,
        which also detects implicit equalities; each equality becomes two opposite rows.
        An empty polytope maps to :meth:`Polytope.empty`, a row-free one to itself.
        """
        if self._cache.get("is_minimal"):
            return self
        n = self.dim
        if self.is_empty:
            return Polytope.empty(n)
        A, b, _ = self._normalised()
        if A.shape[0] == 0:
            return Polytope.full_space(n)
        V = self._cache.get("vertices")
        if V is not None and _affine_rank(V) == n:
            # Vertices known: facets are read off them (no LPs; fast for many rows).
            A_min, b_min = _facet_rows(A, b, V)
        else:
            mat = _h_matrix(A, b)
            try:
                cdd.matrix_canonicalize(mat)
                if mat.lin_set and _inscribed_radius(A, b) > _THIN:
                    # cddlib's float zero tolerance is coarser than TOL: it can declare a
                    # tiny but full-dimensional set (Chebyshev radius ~1e-8) flat, and its
                    # equalities (one side of each thin slab) then describe a different,
                    # even empty, set. Full-dimensional at TOL: no implicit equality.
                    A_min, b_min = _irredundant_rows(A, b)
                else:
                    A_min, b_min = _rows_from_cdd(mat, n)
            except RuntimeError:
                # cddlib gives up on some large degenerate inputs (LP cycling).
                A_min, b_min = _irredundant_rows(A, b)
        if A_min.shape[0] == 0:
            return Polytope.full_space(n)
        cache: dict[str, Any] = {"empty": False, "is_minimal": True}
        for key in ("bounded", "vertices"):
            if key in self._cache:
                cache[key] = self._cache[key]
        return Polytope._raw(A_min, b_min, **cache)

    def translate(self, v: ArrayLike) -> Polytope:
        """``P + v = {x + v : x ∈ P} = {y : A y <= b + A v}`` (exact)."""
        v_ = _vector(v, "v", "Polytope.translate", self.dim)
        cache: dict[str, Any]
        cache = {k: self._cache[k] for k in ("empty", "bounded", "is_minimal") if k in self._cache}
        if "vertices" in self._cache:
            cache["vertices"] = read_only(self._cache["vertices"] + v_, copy=False)
        return Polytope._raw(self._A, self._b + self._A @ v_, **cache)

    def linear_map(self, M: ArrayLike) -> Polytope:
        """Image ``M P = {M x : x ∈ P}`` (thesis Sec. 2.1 notation ``H𝓗``).

        An invertible square ``M`` maps the H-representation exactly
        (``{y : A M^{-1} y <= b}``); a singular or non-square ``M`` (projection,
        lifting) maps the vertices and takes their hull, which needs a bounded ``P``.

        Parameters
        ----------
        M : (p, n) array_like, finite
        """
        who = "Polytope.linear_map"
        M_ = as_matrix(f"{who}: M", M)
        p, n = M_.shape
        if n != self.dim:
            raise ValueError(f"{who}: M has {n} columns but the polytope has dim {self.dim}")
        if p == 0:
            raise ValueError(f"{who}: M must have at least one row")
        if self.is_empty:
            return Polytope.empty(p)
        if p == n and np.linalg.cond(M_) < _INV_COND_MAX:
            # numpy's stubs type solve's result as floating[Any]; the inputs are float64.
            A_new = cast(FloatArray, np.linalg.solve(M_.T, self._A.T).T)
            cache: dict[str, Any]
            cache = {k: self._cache[k] for k in ("empty", "bounded") if k in self._cache}
            if "vertices" in self._cache:
                cache["vertices"] = read_only(self._cache["vertices"] @ M_.T, copy=False)
            return Polytope._raw(A_new, self._b, **cache)
        if not self.is_bounded:
            raise UnboundedSetError(f"{who}: a singular or non-square M needs a bounded polytope")
        return Polytope.from_vertices(self.vertices @ M_.T)

    def minkowski_sum(self, other: Polytope | ArrayLike) -> Polytope:
        """``P ⊕ Q = {x + y : x ∈ P, y ∈ Q}`` (thesis Sec. 2.1), or a translation.

        With a polytope: hull of all pairwise vertex sums (exact; both operands must be
        bounded). With a vector ``v``: :meth:`translate`.
        """
        who = "Polytope.minkowski_sum"
        if not isinstance(other, Polytope):
            return self.translate(_vector(other, "other", who, self.dim))
        _same_dim(who, self.dim, other.dim)
        if self.is_empty or other.is_empty:
            return Polytope.empty(self.dim)
        for name, P in (("self", self), ("other", other)):
            if not P.is_bounded:
                raise UnboundedSetError(f"{who}: {name} is unbounded (bounded operands needed)")
        V1, V2 = self.vertices, other.vertices
        sums = (V1[:, None, :] + V2[None, :, :]).reshape(-1, self.dim)
        return Polytope.from_vertices(sums)

    def pontryagin_difference(self, other: Any) -> Polytope:
        """``P ⊖ Q = {z : z + y ∈ P ∀ y ∈ Q} = {z : A z <= b - h_Q(A_i)}`` (exact).

        ``other`` may be a :class:`Polytope`, any bounded set with ``dim`` and a
        ``support((k, n) directions)`` method (zonotope, ellipsoid), or a vector
        ``v`` (then ``P - v`` is a translation). The result may be empty (then
        ``is_empty`` is True); it is not reduced (call :meth:`minimal`).

        Raises
        ------
        EmptySetError
            If ``other`` is empty (``P ⊖ ∅`` would be all of R^n).
        """
        who = "Polytope.pontryagin_difference"
        if not hasattr(other, "support"):
            return self.translate(-_vector(other, "other", who, self.dim))
        _same_dim(who, self.dim, int(other.dim))
        if bool(getattr(other, "is_empty", False)):
            raise EmptySetError(f"{who}: the subtracted set (other) is empty")
        if self.is_empty:
            return Polytope.empty(self.dim)
        if self.n_constraints == 0:
            return Polytope.full_space(self.dim)
        if isinstance(other, Polytope):
            h = other._support_many(self._A)
        else:
            h = np.asarray(other.support(self._A), dtype=float).reshape(-1)
        if not np.all(np.isfinite(h)):
            return Polytope.empty(self.dim)
        return Polytope._raw(self._A, self._b - h)

    def intersect(self, other: Polytope) -> Polytope:
        """``P ∩ Q``: the rows of both stacked (not reduced; call :meth:`minimal`)."""
        who = "Polytope.intersect"
        _require_polytope(other, "other", who)
        _same_dim(who, self.dim, other.dim)
        return Polytope._raw(np.vstack([self._A, other.A]), np.concatenate([self._b, other.b]))

    def hull(self, other: Polytope) -> Polytope:
        """Convex hull of ``P ∪ Q`` (from the vertices of both; bounded operands)."""
        who = "Polytope.hull"
        _require_polytope(other, "other", who)
        _same_dim(who, self.dim, other.dim)
        if self.is_empty:
            return other
        if other.is_empty:
            return self
        return Polytope.from_vertices(np.vstack([self.vertices, other.vertices]))

    def scale(self, a: float) -> Polytope:
        """``a P = {a x : x ∈ P} = {y : A y <= a b}`` for a scalar ``a > 0``."""
        a_ = as_scalar("Polytope.scale: a", a, positive=True)
        cache: dict[str, Any]
        cache = {k: self._cache[k] for k in ("empty", "bounded", "is_minimal") if k in self._cache}
        if "vertices" in self._cache:
            cache["vertices"] = read_only(self._cache["vertices"] * a_, copy=False)
        return Polytope._raw(self._A, a_ * self._b, **cache)

    def sample(self, n_samples: int, rng: np.random.Generator | int | None = None) -> FloatArray:
        """Points drawn uniformly from the polytope, shape (n_samples, n).

        Method (both exactly uniform): a full-dimensional set is sampled by rejection
        from its bounding box (points kept when ``A x <= b`` holds exactly); if fewer
        than 1 in 1000 box points are accepted, or the set is lower-dimensional, the
        vertices are triangulated inside their affine hull (Delaunay, qhull), simplices
        are picked with probability proportional to their volume and flat Dirichlet
        weights are drawn inside each (for a lower-dimensional set: uniform on its
        affine hull; the points are convex combinations of vertices, hence inside).

        Parameters
        ----------
        n_samples : int >= 0
        rng : numpy Generator, seed or None
        """
        who = "Polytope.sample"
        if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer):
            raise ValueError(f"{who}: n_samples must be an int, got {n_samples!r}")
        if n_samples < 0:
            raise ValueError(f"{who}: n_samples must be >= 0, got {n_samples}")
        gen = np.random.default_rng(rng)
        V = self.vertices
        r = _affine_rank(V)
        if r == self.dim and n_samples > 0:
            X = self._sample_rejection(int(n_samples), V, gen)
            if X is not None:
                return X
        return _sample_triangulation(V, r, int(n_samples), gen)

    def _sample_rejection(
        self, k: int, V: FloatArray, gen: np.random.Generator
    ) -> FloatArray | None:
        """Uniform points by rejection from the bounding box; None if acceptance < 1e-3."""
        lb, ub = V.min(axis=0), V.max(axis=0)
        kept: list[FloatArray] = []
        got = drawn = 0
        while got < k:
            rate = max(got / drawn, 1e-3) if drawn else 0.5
            if drawn >= 4000 and got / drawn < 1e-3:
                return None
            batch = int(min(max(64, 1.2 * (k - got) / rate), 1_000_000))
            X = gen.uniform(lb, ub, size=(batch, self.dim))
            inside = np.all(X @ self._A.T <= self._b, axis=1)
            kept.append(X[inside])
            got += int(inside.sum())
            drawn += batch
        return np.vstack(kept)[:k]

    # ----------------------------------------------------------------- operators

    def __add__(self, other: Polytope | ArrayLike) -> Polytope:
        return self.minkowski_sum(other)

    __radd__ = __add__

    def __sub__(self, other: object) -> Polytope:
        return self.pontryagin_difference(other)

    def __and__(self, other: object) -> Polytope:
        if not isinstance(other, Polytope):
            return NotImplemented
        return self.intersect(other)

    def __rmatmul__(self, M: ArrayLike) -> Polytope:
        return self.linear_map(M)

    def __mul__(self, a: object) -> Polytope:
        if not np.isscalar(a):
            return NotImplemented
        return self.scale(a)  # type: ignore[arg-type]

    __rmul__ = __mul__

    def __neg__(self) -> Polytope:
        return self.linear_map(-np.eye(self.dim))


# --------------------------------------------------------------------------- helpers


def _sample_triangulation(V: FloatArray, r: int, k: int, gen: np.random.Generator) -> FloatArray:
    """Uniform points on conv(V) (affine rank r) via a volume-weighted triangulation."""
    n = V.shape[1]
    centre = V.mean(axis=0)
    if r == 0:
        return np.tile(centre, (k, 1))
    Wt = _right_singular_vectors(V - centre)
    Y = (V - centre) @ Wt[:r].T
    if r == 1:
        lo, hi = int(np.argmin(Y[:, 0])), int(np.argmax(Y[:, 0]))
        t = gen.uniform(size=(k, 1))
        return (1.0 - t) * V[lo] + t * V[hi]
    simplices = Delaunay(Y).simplices
    edges = Y[simplices[:, 1:]] - Y[simplices[:, :1]]
    vols = np.abs(np.linalg.det(edges))
    idx = gen.choice(simplices.shape[0], size=k, p=vols / vols.sum())
    w = gen.dirichlet(np.ones(r + 1), size=k)
    return np.einsum("kj,kjd->kd", w, V[simplices[idx]]).reshape(k, n)


def _chebyshev_lp(A: FloatArray, b: FloatArray, r_max: float | None) -> Any:
    """``max r s.t. a_i·x + r <= b_i`` over (x, r) for unit rows (optionally ``r <= r_max``)."""
    m, n = A.shape
    G = np.hstack([A, np.ones((m, 1))])
    h = b
    if r_max is not None:
        G = np.vstack([G, np.eye(1, n + 1, n)])
        h = np.concatenate([b, [r_max]])
    c = np.zeros(n + 1)
    c[-1] = 1.0
    return lp_max(c, G, h)


def _inscribed_radius(A: FloatArray, b: FloatArray) -> float:
    """Radius of the largest ball (``<= 1``) in ``{A x <= b}`` (unit rows) at the centre
    the Chebyshev LP returns, recomputed from that centre (``-inf`` when empty)."""
    res = _chebyshev_lp(A, b, r_max=1.0)
    if res.status != "optimal" or res.x is None:
        return -math.inf
    return min(1.0, float(np.min(b - A @ res.x[:-1])))


def _require_polytope(other: object, name: str, who: str) -> None:
    if not isinstance(other, Polytope):
        raise TypeError(f"{who}: {name} must be a Polytope, got {type(other).__name__}")
