"""Invariant sets of linear systems and polytopic linear difference inclusions.

Contents
--------
- :func:`maximal_positive_invariant` -- the maximal (robust) positively invariant set in a
  polytope ``X`` for ``x+ = A x`` (Gilbert and Tan 1991), for the inclusion
  ``x+ in Co{A_1, ..., A_m} x`` and, with ``W``, for ``x+ = A_j x + w``, ``w in W``
  (thesis Section 2.3.1; the sets ``Z_k`` of Section 3.4.2). :func:`invariant_recursion`
  returns the same set together with the number of iterations.
- :func:`minimal_rpi_outer` -- the epsilon-outer approximation ``(1 - alpha)^{-1} F_s`` of the
  minimal RPI set (Rakovic, Kerrigan, Kouramas, Mayne 2005; thesis Definition 2.12).
- :func:`contractive_polytope` -- the maximal lambda-contractive polytope in ``X`` for
  ``x+ in Co{A_j} x`` (Blanchini), used for the tube shape ``V`` of Section 3.4.1.
- :func:`tube_shape_matrix` -- ``V`` with ``S = {e : V e <= 1}``.
- :func:`nonnegative_multipliers` -- a non-negative ``H`` with ``H V = M`` (the matrices ``H``,
  ``H^j`` and ``D_k`` of Proposition 3.1 and eq. (3.20a)).
- :func:`is_invariant` -- LP test of ``A_j S (+) W subset lambda S``.

All recursions work on H-representations with row-normalised inequalities; the LPs are
solved by HiGHS (``scipy.optimize.linprog``) and the convex hulls by Qhull
(``scipy.spatial.ConvexHull``), both robust on the nearly degenerate data of long
Minkowski sums (cddlib's float arithmetic was not).
Only ``ampc.sets`` and ``ampc.errors`` are imported from ampc.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.spatial

from ampc._validation import as_int, as_matrix, as_scalar
from ampc.errors import ConvergenceError, EmptySetError, InfeasibleProblemError
from ampc.sets.polytope import Polytope

__all__ = [
    "InvariantSetResult",
    "MinimalRPIResult",
    "contractive_polytope",
    "invariant_recursion",
    "is_invariant",
    "maximal_positive_invariant",
    "minimal_rpi_outer",
    "nonnegative_multipliers",
    "tube_shape_matrix",
]

# Relative tolerance for "this inequality is implied": a candidate row whose maximum over
# the current set exceeds its bound by less than _TOL * scale is treated as redundant, so
# the recursion stops instead of chasing round-off; the returned set is then invariant up
# to that tolerance (the tests check invariance to 1e-7).
_TOL = 1e-9

# HiGHS's default feasibility tolerance (1e-7) is coarser than the redundancy test.
_LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}

# Product length up to which a vertex family is searched for an unstable product.
_MAX_PRODUCTS = 4096


# --------------------------------------------------------------------------- validation


def _finite_matrix(name: str, M: object) -> np.ndarray:
    arr = as_matrix(name, M)
    if arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 2-D matrix, got shape {arr.shape}")
    return arr


def _matrix_family(name: str, A: object) -> list[np.ndarray]:
    """One square matrix or a non-empty list of equally sized square matrices."""
    if isinstance(A, np.ndarray) and A.ndim == 2:
        mats = [A]
    elif isinstance(A, Sequence | np.ndarray) and len(A) > 0 and np.ndim(A[0]) == 2:
        mats = list(A)
    elif isinstance(A, Sequence | np.ndarray) and len(A) > 0:
        mats = [A]  # a nested list describing one matrix
    else:
        raise ValueError(f"{name} must be a square matrix or a non-empty list of them")
    out = []
    for i, M in enumerate(mats):
        label = name if len(mats) == 1 else f"{name}[{i}]"
        arr = _finite_matrix(label, M)
        if arr.shape[0] != arr.shape[1]:
            raise ValueError(f"{label} must be square, got shape {arr.shape}")
        if out and arr.shape != out[0].shape:
            raise ValueError(f"{label} has shape {arr.shape}, expected {out[0].shape}")
        out.append(arr)
    return out


def _hrep(name: str, P: object, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The row-normalised H-representation ``(H, h)`` of a polytope-like object."""
    if not (hasattr(P, "A") and hasattr(P, "b")):
        raise TypeError(f"{name} must be a Polytope (an object with H-representation A, b)")
    H = _finite_matrix(f"{name}.A", P.A)
    h = np.array(P.b, dtype=float).reshape(-1)
    if h.shape[0] != H.shape[0] or not np.all(np.isfinite(h)):
        raise ValueError(f"{name}.b must be a finite vector with one entry per row of {name}.A")
    if n is not None and H.shape[1] != n:
        raise ValueError(f"{name} has dimension {H.shape[1]}, expected {n}")
    norms = np.linalg.norm(H, axis=1)
    zero = norms <= 1e-14
    if np.any(h[zero] < 0):
        raise EmptySetError(f"{name} is empty (a row 0 x <= b with b < 0)")
    keep = ~zero
    return H[keep] / norms[keep, None], h[keep] / norms[keep]


def _require_origin_interior(name: str, h: np.ndarray) -> None:
    # Rows are normalised, so h_i is the distance of the origin to facet i.
    if h.size == 0 or np.min(h) <= 0.0:
        raise ValueError(
            f"{name} must contain the origin in its interior (min b_i/|a_i| = "
            f"{np.min(h) if h.size else float('nan'):.3g})"
        )


def _spectral_radius(M: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def _check_family_stable(name: str, mats: list[np.ndarray]) -> None:
    """Raise ``ValueError`` if a product of length <= L of the family is not Schur.

    A product ``A_{i_1} ... A_{i_k}`` with spectral radius >= 1 certifies a joint spectral
    radius >= 1: the inclusion is then not asymptotically stable and its maximal invariant
    set is not finitely determined in general.
    """
    m = len(mats)
    for k in range(1, 5):
        if m**k > _MAX_PRODUCTS:
            break
        for idx in itertools.product(range(m), repeat=k):
            P = mats[idx[0]]
            for i in idx[1:]:
                P = mats[i] @ P
            rho = _spectral_radius(P)
            if rho >= 1.0:
                which = name if m == 1 else f"the product {name}{list(idx)}"
                raise ValueError(
                    f"{which} is not Schur stable (spectral radius {rho ** (1 / k):.6g} per step"
                    f" >= 1)"
                )


# --------------------------------------------------------------------------- small LPs


def _lp_max(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> float:
    """``max c'x s.t. H x <= h`` (HiGHS); ``inf`` if unbounded; ``EmptySetError`` if infeasible."""
    if H.shape[0] == 0:
        return 0.0 if not np.any(c) else float("inf")
    res = scipy.optimize.linprog(
        -c, A_ub=H, b_ub=h, bounds=(None, None), method="highs", options=_LP_OPTIONS
    )
    if res.status == 0:
        return float(-res.fun)
    if res.status == 2:
        raise EmptySetError("the invariant-set recursion produced an empty set")
    if res.status == 3:
        return float("inf")
    raise RuntimeError(f"support LP failed: {res.message}")  # pragma: no cover


def _support(H: np.ndarray, h: np.ndarray, D: np.ndarray) -> np.ndarray:
    return np.array([_lp_max(d, H, h) for d in D])


def _vertices_or_none(H: np.ndarray, h: np.ndarray) -> np.ndarray | None:
    """Vertices of a bounded, full-dimensional ``{H x <= h}`` (n >= 2) by Qhull, else None.

    Used for support functions of polytopes with many facets, where one LP per direction
    is slow: a Chebyshev-centre LP gives Qhull its interior point.
    """
    n = H.shape[1]
    if n < 2 or H.shape[0] <= n:
        return None
    box = _support(H, h, np.vstack([np.eye(n), -np.eye(n)]))
    if not np.all(np.isfinite(box)):
        return None
    norms = np.linalg.norm(H, axis=1)
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = scipy.optimize.linprog(
        c,
        A_ub=np.hstack([H, norms[:, None]]),
        b_ub=h,
        bounds=[(None, None)] * n + [(0, None)],
        method="highs",
    )
    if res.status != 0 or res.x[-1] <= 1e-9 * max(1.0, float(np.max(np.abs(box)))):
        return None
    try:
        hs = scipy.spatial.HalfspaceIntersection(np.hstack([H, -h[:, None]]), res.x[:n])
    except scipy.spatial.QhullError:
        return None
    return hs.intersections


def _dedupe(H: np.ndarray, h: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge (numerically) parallel normalised rows, keeping the tightest bound."""
    keep_H: list[np.ndarray] = []
    keep_h: list[float] = []
    for a, c in zip(H, h, strict=True):
        for i, a2 in enumerate(keep_H):
            if np.max(np.abs(a - a2)) <= 1e-10:
                keep_h[i] = min(keep_h[i], c)
                break
        else:
            keep_H.append(a)
            keep_h.append(float(c))
    if not keep_H:
        return H[:0], h[:0]
    return np.array(keep_H), np.array(keep_h)


def _minimal(H: np.ndarray, h: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Remove redundant rows: row i goes if ``max a_i x`` over the others is <= ``h_i + tol``."""
    H, h = _dedupe(H, h, tol)
    keep = np.ones(len(h), dtype=bool)
    for i in range(len(h)):
        keep[i] = False
        # Relaxing row i (instead of dropping it) keeps the LP bounded.
        Hi = np.vstack([H[keep], H[i : i + 1]])
        hi = np.concatenate([h[keep], [h[i] + 1.0]])
        if _lp_max(H[i], Hi, hi) > h[i] + tol:
            keep[i] = True
    return H[keep], h[keep]


# --------------------------------------------------------------------------- MPI / RPI sets


@dataclass(frozen=True)
class InvariantSetResult:
    """Result of :func:`invariant_recursion`.

    Attributes
    ----------
    set : Polytope
        The invariant set, minimal H-representation with rows normalised to unit length.
    iterations : int
        Number ``k`` of the determinedness index: ``O_k = O_{k+1}``.
    """

    set: Polytope
    iterations: int


def invariant_recursion(
    A: object,
    X: object,
    *,
    W: object | None = None,
    max_iter: int = 200,
    name: str = "A",
) -> InvariantSetResult:
    """Maximal (robust) positively invariant set in ``X``, with its iteration count.

    The recursion ``O_0 = X``, ``O_{k+1} = X cap {x : A_j x + w in O_k for all j, w in W}``
    (Gilbert and Tan 1991 for one matrix and ``W = {0}``; Kolmanovsky and Gilbert 1998 with
    ``W``; Blanchini 1994 for the inclusion ``Co{A_j}``). ``O_{k+1} = O_k cap pre(O_k)``, so
    each step appends the rows ``H_k A_j x <= h_k - h_W(H_k)`` that are not implied by
    ``O_k``; the recursion stops when all are implied (then ``O_k subset pre(O_k)`` and
    ``O_k`` is the maximal invariant set). A set invariant for every ``A_j`` is invariant
    for their convex hull.

    See :func:`maximal_positive_invariant` for the parameters.
    """
    mats = _matrix_family(name, A)
    n = mats[0].shape[0]
    as_int("max_iter", max_iter)
    H0, h0 = _hrep("X", X, n)
    _require_origin_interior("X", h0)
    _check_family_stable(name, mats)
    if W is not None:
        HW, hW = _hrep("W", W, n)
        if np.any(hW < -1e-12):
            raise ValueError("W must contain the origin (the disturbance-free equilibrium)")

        def w_support(D: np.ndarray) -> np.ndarray:
            return _support(HW, hW, D)
    else:

        def w_support(D: np.ndarray) -> np.ndarray:
            return np.zeros(len(D))

    scale = max(1.0, float(np.max(np.abs(h0))))
    tol = _TOL * scale
    H, h = _minimal(H0, h0, tol)
    for k in range(max_iter + 1):
        # Pre-set rows of O_k under every vertex matrix (normalised).
        shift = w_support(H)
        if np.any(~np.isfinite(shift)):
            raise ValueError("W must be bounded")
        cand_H = np.vstack([H @ M for M in mats])
        cand_h = np.concatenate([h - shift] * len(mats))
        norms = np.linalg.norm(cand_H, axis=1)
        zero = norms <= 1e-14
        if np.any(cand_h[zero] < -tol):
            raise EmptySetError(
                f"no invariant set exists in X: the disturbance pushes every state out (k={k})"
            )
        cand_H, cand_h = cand_H[~zero] / norms[~zero, None], cand_h[~zero] / norms[~zero]
        new = np.array(
            [_lp_max(a, H, h) > c + tol for a, c in zip(cand_H, cand_h, strict=True)], dtype=bool
        )
        if not np.any(new):
            return InvariantSetResult(set=Polytope(H, h), iterations=k)
        if k == max_iter:
            break
        H, h = _minimal(np.vstack([H, cand_H[new]]), np.concatenate([h, cand_h[new]]), tol)
        if H.shape[0] == 0:
            break
    raise ConvergenceError(
        f"the invariant-set recursion did not converge within max_iter={max_iter} iterations"
    )


def maximal_positive_invariant(
    A: object, X: object, max_iter: int = 200, *, W: object | None = None
) -> Polytope:
    """Maximal positively invariant set of ``x+ = A x`` in the polytope ``X``.

    ``O_inf = {x : A^k x in X for all k >= 0}`` (thesis Section 2.3.1), computed by the
    Gilbert--Tan recursion of :func:`invariant_recursion`, which terminates in finitely many
    steps when ``A`` is Schur stable and ``X`` is bounded with the origin in its interior (an
    unbounded ``X`` also works when its rows observe every mode of ``A``, as for output
    constraints of an observable pair).

    Parameters
    ----------
    A : (n, n) array_like, or a sequence of them
        One Schur matrix, or the vertex matrices ``A_1, ..., A_m`` of a polytopic linear
        difference inclusion ``x+ in Co{A_j} x`` (then the maximal robust PI set: every
        product of vertex matrices keeps the state in ``X``).
    X : Polytope
        Constraint set, containing the origin in its interior. For ``|x| <= x_max`` and
        ``|u| <= u_max`` with ``u = K x`` pass ``X`` with the rows of both constraints.
    max_iter : int, default 200
    W : Polytope, optional
        Bounded disturbance set containing the origin, for ``x+ = A x + w``: the maximal
        RPI set (tightening by the support function of ``W``).

    Returns
    -------
    Polytope
        The invariant set, minimal H-representation, unit-norm rows.

    Raises
    ------
    ValueError
        ``A`` (or a product of vertex matrices) not Schur stable, ``X`` without the origin in
        its interior, dimension mismatch, NaN entries, bad ``max_iter``.
    ConvergenceError
        The recursion did not terminate within ``max_iter`` iterations (message names it).
    EmptySetError
        With ``W``: no RPI set exists inside ``X``.
    """
    return invariant_recursion(A, X, W=W, max_iter=max_iter).set


def contractive_polytope(
    vertex_matrices: object, lam: float, X: object, max_iter: int = 200
) -> Polytope:
    """Maximal lambda-contractive polytope in ``X`` for ``x+ in Co{A_j} x`` (Blanchini).

    ``S_0 = X``, ``S_{k+1} = S_k cap (cap_j {x : A_j x in lam S_k})`` until ``S_{k+1} = S_k``;
    since ``A_j x in lam S <=> (A_j / lam) x in S`` this is the recursion of
    :func:`invariant_recursion` for the family ``A_j / lam``, finitely determined when the
    joint spectral radius of ``{A_j}`` is below ``lam``. The result ``S`` satisfies
    ``A_j S subset lam S`` for every ``j``; :func:`tube_shape_matrix` turns it into the shape
    matrix ``V`` of the elastic tubes of Section 3.4.1 (then ``||H^j||_inf <= lam < 1`` is
    achievable, the condition for a non-empty ``A_k`` below Proposition 3.2).

    Parameters
    ----------
    vertex_matrices : (n, n) array_like or sequence of them
    lam : float in (0, 1]
    X : Polytope containing the origin in its interior
    max_iter : int

    Returns
    -------
    Polytope

    Raises
    ------
    ValueError
        ``lam`` outside (0, 1], a product of ``A_j / lam`` not Schur (no finitely determined
        lambda-contractive set), ``X`` without the origin inside, shapes, NaN.
    ConvergenceError
        No convergence within ``max_iter``.
    """
    if isinstance(lam, bool) or not isinstance(lam, int | float | np.floating | np.integer):
        raise TypeError(f"lam must be a number, got {type(lam).__name__}")
    if not (np.isfinite(lam) and 0.0 < lam <= 1.0):
        raise ValueError(f"lam must lie in (0, 1], got {lam!r}")
    mats = _matrix_family("vertex_matrices", vertex_matrices)
    scaled = [M / lam for M in mats]
    return invariant_recursion(
        scaled, X, max_iter=max_iter, name=f"vertex_matrices/lam (lam={lam})"
    ).set


def is_invariant(
    A: object, S: object, *, W: object | None = None, lam: float = 1.0, tol: float = 1e-7
) -> bool:
    """Whether ``A_j S (+) W subset lam S`` for every matrix ``A_j`` (LP per facet of ``S``).

    Checks ``max_{x in S} a_i' A_j x + h_W(a_i) <= lam b_i + tol`` for every normalised row
    ``a_i' x <= b_i`` of ``S``; the maxima are taken over the vertices of ``S`` (Qhull) when
    ``S`` is bounded and at least 2-D, else by one LP each.

    Parameters
    ----------
    A : (n, n) array_like or sequence of them
    S : Polytope
    W : Polytope, optional
    lam : float > 0
    tol : float >= 0

    Returns
    -------
    bool
    """
    mats = _matrix_family("A", A)
    n = mats[0].shape[0]
    H, h = _hrep("S", S, n)
    as_scalar("lam", lam, positive=True)
    as_scalar("tol", tol, nonnegative=True)
    shift = np.zeros(len(h))
    if W is not None:
        HW, hW = _hrep("W", W, n)
        VW = _vertices_or_none(HW, hW)
        shift = _support(HW, hW, H) if VW is None else np.max(VW @ H.T, axis=0)
    V = _vertices_or_none(H, h)
    for M in mats:
        D = H @ M
        lhs = (_support(H, h, D) if V is None else np.max(V @ D.T, axis=0)) + shift
        if np.any(lhs > lam * h + tol):
            return False
    return True


# --------------------------------------------------------------------------- mRPI


@dataclass(frozen=True)
class MinimalRPIResult:
    """Result of :func:`minimal_rpi_outer`; unpacks as ``(set, s, alpha)``.

    Attributes
    ----------
    set : Polytope
        ``F(alpha, s) = (1 - alpha)^{-1} F_s``, RPI and containing the minimal RPI set.
    s : int
        Number of Minkowski terms.
    alpha : float
        ``alpha^o(s)``, the least alpha with ``A^s W subset alpha W``.
    F_s : Polytope
        ``F_s = W (+) A W (+) ... (+) A^{s-1} W``.
    F_s_vertices : ndarray
        The vertices of ``F_s`` (from the exact vertex sums; the set's vertices are these
        divided by ``1 - alpha``).
    M_s : float
        ``M(s)``: ``F_s subset M(s) B_inf``.
    error_bound : float
        ``alpha (1 - alpha)^{-1} M(s) <= epsilon``, the certified distance bound.
    """

    set: Polytope
    s: int
    alpha: float
    F_s: Polytope
    F_s_vertices: np.ndarray
    M_s: float
    error_bound: float

    def __iter__(self) -> Iterator[object]:
        return iter((self.set, self.s, self.alpha))


def _hull_vertices(V: np.ndarray) -> np.ndarray:
    """Extreme points of a point cloud (full-dimensional in n >= 2)."""
    if V.shape[1] == 1:
        return np.array([[V.min()], [V.max()]])
    hull = scipy.spatial.ConvexHull(V)
    return V[hull.vertices]


def _hull_hrep(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """H-representation of the convex hull of ``V`` from Qhull's facet equations.

    Qhull triangulates facets, so coplanar triangles give (numerically) equal rows; those
    are merged, keeping the largest offset (an outer, never inner, representation).
    """
    if V.shape[1] == 1:
        return np.array([[1.0], [-1.0]]), np.array([V.max(), -V.min()])
    eq = scipy.spatial.ConvexHull(V).equations  # rows [a, c] with a x + c <= 0, |a| = 1
    H, h = eq[:, :-1], -eq[:, -1]
    order = np.lexsort(np.round(H, 9).T[::-1])
    H, h = H[order], h[order]
    keep_H, keep_h = [H[0]], [h[0]]
    for a, c in zip(H[1:], h[1:], strict=True):
        if np.max(np.abs(a - keep_H[-1])) <= 1e-9:
            keep_h[-1] = max(keep_h[-1], c)
        else:
            keep_H.append(a)
            keep_h.append(c)
    # The exact vertices must satisfy the rows; lift offsets by any round-off excess.
    Hk, hk = np.array(keep_H), np.array(keep_h)
    hk = np.maximum(hk, np.max(V @ Hk.T, axis=0))
    return Hk, hk


def _polytope_vertices(name: str, P: object, n: int) -> np.ndarray:
    _hrep(name, P, n)
    try:
        V = np.asarray(P.vertices, dtype=float)
    except Exception as exc:  # any failure (unbounded, empty) means no usable V-rep
        raise ValueError(f"{name} must be a bounded polytope with computable vertices") from exc
    if V.ndim != 2 or V.shape[1] != n or V.shape[0] == 0:
        raise ValueError(f"{name} has no vertices of dimension {n}")
    return V


def minimal_rpi_outer(
    A: object, W: object, epsilon: float, *, max_s: int = 1000
) -> MinimalRPIResult:
    """Epsilon-outer approximation of the minimal RPI set of ``x+ = A x + w``, ``w in W``.

    Rakovic, Kerrigan, Kouramas, Mayne (2005), Algorithm 1: with
    ``W = {w : f_i' w <= g_i}``, ``alpha^o(s) = max_i h_W((A^s)' f_i) / g_i`` is the least
    ``alpha`` with ``A^s W subset alpha W`` and
    ``M(s) = max_j max(sum_{i<s} h_W((A^i)' e_j), sum_{i<s} h_W(-(A^i)' e_j))`` bounds
    ``F_s subset M(s) B_inf``. The smallest ``s`` with ``alpha <= epsilon / (epsilon + M(s))``,
    i.e. ``alpha (1 - alpha)^{-1} M(s) <= epsilon`` (their eq. (11)), gives
    ``F(alpha, s) = (1 - alpha)^{-1} F_s``, which is RPI, contains the minimal RPI set
    ``F_inf`` and lies in ``F_inf (+) epsilon B_inf`` (their Theorem 2); in particular
    ``F_s subset F(alpha, s) subset F_s (+) epsilon B_inf``.

    Parameters
    ----------
    A : (n, n) array_like, Schur stable
    W : Polytope, bounded, with the origin in its interior
    epsilon : float > 0
    max_s : int, cap on ``s``

    Returns
    -------
    MinimalRPIResult
        Unpacks as ``(set, s, alpha)``.

    Raises
    ------
    ValueError
        ``A`` not Schur, ``W`` without the origin in its interior or unbounded, dimension
        mismatch, NaN, ``epsilon <= 0``.
    ConvergenceError
        The bound was not reached for ``s <= max_s``.
    """
    mats = _matrix_family("A", A)
    if len(mats) != 1:
        raise ValueError("A must be a single matrix for minimal_rpi_outer")
    Am = mats[0]
    n = Am.shape[0]
    rho = _spectral_radius(Am)
    if rho >= 1.0:
        raise ValueError(f"A must be Schur stable (spectral radius {rho:.6g} >= 1)")
    as_scalar("epsilon", epsilon, positive=True)
    as_int("max_s", max_s)
    F, g = _hrep("W", W, n)
    _require_origin_interior("W", g)
    VW = _polytope_vertices("W", W, n)

    def h_W(D: np.ndarray) -> np.ndarray:
        # Support of a bounded polytope = max over its vertices (exact, no LP needed).
        return np.max(D @ VW.T, axis=1)

    eye = np.eye(n)
    sum_pos = np.zeros(n)
    sum_neg = np.zeros(n)
    Ai = eye.copy()  # A^i
    s = 0
    while True:
        if s == max_s:
            raise ConvergenceError(
                f"minimal_rpi_outer: epsilon={epsilon} not reached within max_s={max_s} terms"
            )
        # Row j of A^i is the direction (A^i)' e_j.
        sum_pos += h_W(Ai)
        sum_neg += h_W(-Ai)
        Ai = Am @ Ai
        s += 1  # Ai is now A^s and sum_* hold the sums over i < s
        alpha = float(np.max(h_W(F @ Ai) / g))
        M_s = float(max(sum_pos.max(), sum_neg.max()))
        if alpha < 1.0 and alpha * M_s <= epsilon * (1.0 - alpha):
            break
    # F_s = sum_{i<s} A^i W by vertex sums, pruned to extreme points at each step.
    V = np.zeros((1, n))
    Ai = eye.copy()
    for _ in range(s):
        V = _hull_vertices((V[:, None, :] + (VW @ Ai.T)[None, :, :]).reshape(-1, n))
        Ai = Am @ Ai
    H, h = _hull_hrep(V)
    F_s = Polytope(H, h)
    outer = Polytope(H, h / (1.0 - alpha))
    return MinimalRPIResult(
        set=outer,
        s=s,
        alpha=alpha,
        F_s=F_s,
        F_s_vertices=V,
        M_s=M_s,
        error_bound=alpha * M_s / (1.0 - alpha),
    )


# --------------------------------------------------------------------------- tube shape


def tube_shape_matrix(S: object) -> np.ndarray:
    """Shape matrix ``V`` with ``S = {e : V e <= 1}`` (rows of ``S`` divided by their bound).

    This is the ``V`` of the elastic tube cross-sections ``{e : V e <= alpha}`` of
    Section 3.4.1 (``alpha = 1`` recovers ``S``).

    Parameters
    ----------
    S : Polytope containing the origin in its interior

    Returns
    -------
    V : (n_v, n) ndarray

    Raises
    ------
    ValueError
        ``S`` does not contain the origin in its interior (some ``b_i <= 0``), NaN.
    """
    H, h = _hrep("S", S)
    _require_origin_interior("S", h)
    return H / h[:, None]


def nonnegative_multipliers(V: object, M: object) -> np.ndarray:
    """A non-negative ``H`` with ``H V = M`` (``H``, ``H^j`` of Prop. 3.1, ``D_k`` of (3.20a)).

    Row ``i`` solves the LP ``min 1'h  s.t.  V' h = m_i,  h >= 0`` (HiGHS). By LP duality its
    optimal value is ``max {m_i' e : V e <= 1}``, the support function of
    ``S = {e : V e <= 1}`` in direction ``m_i``, so the returned ``H`` has the smallest
    possible row sums, hence the smallest ``||H||_inf``, among all non-negative solutions:
    for ``M = V phi`` that is ``max_i max_{e in S} V_i phi e`` (``<= lam`` iff
    ``phi S subset lam S``).

    Parameters
    ----------
    V : (n_v, n) array_like
    M : (p, n) array_like

    Returns
    -------
    H : (p, n_v) ndarray, ``H >= 0``, ``H V = M``

    Raises
    ------
    ValueError
        Column counts differ, NaN.
    InfeasibleProblemError
        No non-negative solution for some row (named), e.g. ``S`` unbounded in ``m_i``.
    """
    Vm = _finite_matrix("V", V)
    Mm = _finite_matrix("M", M)
    if Vm.shape[1] != Mm.shape[1]:
        raise ValueError(
            f"V has {Vm.shape[1]} columns and M has {Mm.shape[1]}: they must agree (H V = M)"
        )
    nv = Vm.shape[0]
    rows = []
    for i, m_i in enumerate(Mm):
        res = scipy.optimize.linprog(
            np.ones(nv), A_eq=Vm.T, b_eq=m_i, bounds=(0, None), method="highs"
        )
        if res.status != 0:
            raise InfeasibleProblemError(
                f"no non-negative multiplier row h with V' h = M[{i}]: {res.message}"
            )
        rows.append(np.maximum(res.x, 0.0))
    return np.array(rows)
