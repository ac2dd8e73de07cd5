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

All recursions work on :class:`~ampc.sets.Polytope` objects and use the set layer's
kernel: its support function (from the cached vertices, qhull, for bounded sets in up
to 6 dimensions; otherwise one cddlib LP per direction), its redundancy removal
(:meth:`Polytope.minimal`), its vertex and facet enumeration (Minkowski sums by exact
vertex sums) and its one half-space normalisation
(:func:`ampc.sets.normalise_halfspaces`): every row is scaled to unit norm, so the
tolerances below are Euclidean distances. The multiplier LPs use
:func:`ampc.sets.lp_max`. Only ``ampc.sets``, ``ampc._validation`` and ``ampc.errors``
are imported from ampc.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from ampc._validation import as_int, as_matrix, as_scalar
from ampc.errors import ConvergenceError, EmptySetError, InfeasibleProblemError
from ampc.sets import Polytope, lp_max, normalise_halfspaces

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

# Rows with a smaller norm are zero rows (``0 x <= b``): dropped, or an empty set if b < 0.
_ZERO_ROW = 1e-14

# Accepted residual of ``V' h = m`` (relative to the data) for a multiplier row.
_MULTIPLIER_RTOL = 1e-9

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
    mats: list[object]
    if isinstance(A, np.ndarray) and A.ndim == 2:
        mats = [A]
    elif isinstance(A, Sequence | np.ndarray) and len(A) > 0 and np.ndim(A[0]) == 2:
        mats = list(A)
    elif isinstance(A, Sequence | np.ndarray) and len(A) > 0:
        mats = [A]  # a nested list describing one matrix
    else:
        raise ValueError(f"{name} must be a square matrix or a non-empty list of them")
    out: list[np.ndarray] = []
    for i, M in enumerate(mats):
        label = name if len(mats) == 1 else f"{name}[{i}]"
        arr = _finite_matrix(label, M)
        if arr.shape[0] != arr.shape[1]:
            raise ValueError(f"{label} must be square, got shape {arr.shape}")
        if out and arr.shape != out[0].shape:
            raise ValueError(f"{label} has shape {arr.shape}, expected {out[0].shape}")
        out.append(arr)
    return out


def _unit_polytope(name: str, P: object, n: int | None = None) -> Polytope:
    """``P`` (a :class:`Polytope` of dimension ``n``) with unit rows and no zero rows."""
    if not isinstance(P, Polytope):
        raise TypeError(f"{name} must be a Polytope, got {type(P).__name__}")
    if n is not None and P.dim != n:
        raise ValueError(f"{name} has dimension {P.dim}, expected {n}")
    if P.n_constraints == 0:
        raise ValueError(f"{name} must have at least one inequality (it is all of R^n)")
    unit = normalise_halfspaces(P.A, P.b, zero_tol=_ZERO_ROW)
    if unit.dropped_min_b < 0:
        raise EmptySetError(f"{name} is empty (a row 0 x <= b with b < 0)")
    if unit.A.shape[0] == 0:
        raise ValueError(f"{name} must have at least one non-zero row (it is all of R^n)")
    if unit.A.shape[0] == P.n_constraints and np.all(np.abs(unit.norms - 1.0) <= 1e-12):
        return P  # already unit rows: keep its cached vertices and flags
    return Polytope(unit.A, unit.b)


def _require_origin_interior(name: str, P: Polytope) -> None:
    # Rows are normalised, so b_i is the distance of the origin to facet i.
    h = P.b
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
    X_unit = _unit_polytope("X", X, n)
    _require_origin_interior("X", X_unit)
    _check_family_stable(name, mats)
    W_unit = None
    if W is not None:
        W_unit = _unit_polytope("W", W, n)
        if np.any(W_unit.b < -1e-12):
            raise ValueError("W must contain the origin (the disturbance-free equilibrium)")
        if not W_unit.is_bounded:
            raise ValueError("W must be bounded")
    tol = _TOL * max(1.0, float(np.max(np.abs(X_unit.b))))
    O = X_unit.minimal()
    for k in range(max_iter + 1):
        # Pre-set rows of O_k under every vertex matrix, tightened by h_W (unit rows).
        shift = np.zeros(O.n_constraints) if W_unit is None else W_unit.support(O.A)
        cand = normalise_halfspaces(
            np.vstack([O.A @ M for M in mats]),
            np.concatenate([O.b - shift] * len(mats)),
            zero_tol=_ZERO_ROW,
        )
        if cand.dropped_min_b < -tol:
            raise EmptySetError(
                f"no invariant set exists in X: the disturbance pushes every state out (k={k})"
            )
        new = O.support(cand.A, allow_unbounded=True) > cand.b + tol
        if not np.any(new):
            return InvariantSetResult(set=O, iterations=k)
        if k == max_iter:
            break
        O = (O & Polytope(cand.A[new], cand.b[new])).minimal()
        if O.is_empty:
            raise EmptySetError(
                f"no invariant set exists in X: the recursion produced an empty set (k={k + 1})"
            )
        if O.n_constraints == 0:  # pragma: no cover - X has rows, so O_k has rows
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
    ``a_i' x <= b_i`` of ``S``, with the support function of :class:`~ampc.sets.Polytope`
    (over the vertices of ``S`` when it is bounded, else by one LP each).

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
    S_unit = _unit_polytope("S", S, n)
    as_scalar("lam", lam, positive=True)
    as_scalar("tol", tol, nonnegative=True)
    H, h = S_unit.A, S_unit.b
    shift: float | np.ndarray = np.zeros(len(h))
    if W is not None:
        shift = _unit_polytope("W", W, n).support(H, allow_unbounded=True)
    for M in mats:
        lhs = S_unit.support(H @ M, allow_unbounded=True) + shift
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


def _polytope_vertices(name: str, P: Polytope) -> np.ndarray:
    try:
        V = P.vertices
    except Exception as exc:  # any failure (unbounded, empty) means no usable V-rep
        raise ValueError(f"{name} must be a bounded polytope with computable vertices") from exc
    if V.shape[0] == 0:  # pragma: no cover - a non-empty polytope has a vertex
        raise ValueError(f"{name} has no vertices")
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
    W_unit = _unit_polytope("W", W, n)
    _require_origin_interior("W", W_unit)
    F, g = W_unit.A, W_unit.b
    VW = _polytope_vertices("W", W_unit)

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
    # F_s = W (+) A W (+) ... (+) A^{s-1} W: Minkowski sums of the set layer (exact vertex
    # sums, pruned to extreme points by qhull at each step).
    term = W_unit  # A^i W; an invertible A maps the H-representation and the vertices
    F_s = W_unit
    for _ in range(1, s):
        term = Am @ term
        F_s = F_s + term
    return MinimalRPIResult(
        set=F_s.scale(1.0 / (1.0 - alpha)),
        s=s,
        alpha=alpha,
        F_s=F_s,
        F_s_vertices=F_s.vertices,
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
    S_unit = _unit_polytope("S", S)
    _require_origin_interior("S", S_unit)
    return S_unit.A / S_unit.b[:, None]


def nonnegative_multipliers(V: object, M: object) -> np.ndarray:
    """A non-negative ``H`` with ``H V = M`` (``H``, ``H^j`` of Prop. 3.1, ``D_k`` of (3.20a)).

    Row ``i`` solves the LP ``min 1'h  s.t.  V' h = m_i,  h >= 0`` (cddlib, via
    :func:`ampc.sets.lp_max`; the returned row is checked against ``V' h = m_i``). By LP duality its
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
    nv, n = Vm.shape
    # max -1'h  s.t.  V' h = m_i (equality rows),  -h <= 0
    G = np.vstack([Vm.T, -np.eye(nv)])
    equalities = frozenset(range(n))
    rows = []
    for i, m_i in enumerate(Mm):
        res = lp_max(-np.ones(nv), G, np.concatenate([m_i, np.zeros(nv)]), equalities)
        if res.status != "optimal" or res.x is None:
            raise InfeasibleProblemError(
                f"no non-negative multiplier row h with V' h = M[{i}] (LP {res.status})"
            )
        h = np.maximum(res.x, 0.0)
        # The multipliers certify phi S subset lam S only if V' h = m_i really holds.
        residual = float(np.max(np.abs(Vm.T @ h - m_i)))
        scale = max(1.0, float(np.max(np.abs(m_i))), float(np.max(np.abs(Vm))) * float(h.sum()))
        if residual > _MULTIPLIER_RTOL * scale:
            raise InfeasibleProblemError(
                f"multiplier row for M[{i}]: residual |V' h - m| = {residual:.3g} exceeds "
                f"{_MULTIPLIER_RTOL:g} x {scale:.3g}"
            )
        rows.append(h)
    return np.array(rows)
