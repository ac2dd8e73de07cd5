"""Zonotopic reachable sets of ``x+ = f(x, u) + g(x, u) v + d``, Section 2.4.2.

Inside:

- :func:`interval_evaluate` -- a sound interval extension of a CasADi ``SX`` Function
  (natural interval arithmetic over its instruction list, with outward rounding of one
  ulp per operation), used to bound Jacobians over boxes.
- :func:`box_overbound` -- the box over-bound ``■`` of a zonotope (Section 2.1).
- :class:`ZonotopicReachability` -- the inclusion function ``G_F`` of Section 2.4.2
  (Alamo, Bravo, Camacho 2005, Theorems 3 and 4)::

      G_F(X, u, V, D) = ◇(∇_x F(■X, u, ■V) (X - p)) ⊕ ◆F(p, u, V, D),

  where ``X = p ⊕ S B^m`` and ``◇`` is
  :func:`~ampc.sets.zonotope.interval_matrix_zonotope_product`.  Because ``F`` is affine
  in ``(v, d)``, ``F(p, u, V, D) = f(p, u) + g(p, u) V ⊕ D`` is a zonotope and ``◆`` is
  exact.  ``F(X, u, V, D) ⊆ G_F(X, u, V, D)`` follows from the mean-value theorem applied
  row by row at fixed ``(v, d)``: ``F(x, v, d) - F(p, v, d) = J (x - p)`` with every row
  of ``J`` a row of ``∇_x F`` at a point of the segment ``[p, x] ⊆ ■X`` and ``v ∈ ■V``.

The system is passed duck-typed (any object with ``f_fun``, ``g_fun``, ``n_x``, ``n_u``,
``n_v``, e.g. :class:`ampc.models.nonlinear.AffineNonlinearSystem`), so this module stays
in the sets layer.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, cast

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ampc._validation import as_vector
from ampc.errors import EmptySetError, UnboundedSetError
from ampc.sets.polytope import Polytope
from ampc.sets.zonotope import Zonotope, interval_matrix_zonotope_product

__all__ = [
    "ZonotopicReachability",
    "box_overbound",
    "interval_evaluate",
    "polytope_as_zonotope_intersection",
]

FloatArray = NDArray[np.float64]
Interval = tuple[FloatArray, FloatArray]

_INF = math.inf


# ------------------------------------------------------------------ interval arithmetic


def _out(lo: Any, hi: Any) -> Interval:
    """Round outward by one ulp (sound for correctly rounded +, -, *, /, sqrt)."""
    return np.nextafter(np.asarray(lo, float), -_INF), np.nextafter(np.asarray(hi, float), _INF)


def _mul(a: Interval, b: Interval) -> Interval:
    p = np.stack([a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]])
    p = np.where(np.isnan(p), 0.0, p)  # 0 * inf inside an unbounded interval
    return _out(p.min(axis=0), p.max(axis=0))


def _inv(a: Interval) -> Interval:
    lo, hi = a
    straddles = (lo <= 0.0) & (hi >= 0.0)
    with np.errstate(divide="ignore"):
        rlo, rhi = 1.0 / hi, 1.0 / lo
    return _out(np.where(straddles, -_INF, rlo), np.where(straddles, _INF, rhi))


def _even_power(a: Interval, fun: Callable[[FloatArray], FloatArray]) -> Interval:
    """Image of an even function increasing in ``|x|`` (``x^2``, ``|x|``, ``cosh``)."""
    lo, hi = a
    flo, fhi = fun(lo), fun(hi)
    zero_in = (lo <= 0.0) & (hi >= 0.0)
    low = np.where(zero_in, fun(np.zeros_like(lo)), np.minimum(flo, fhi))
    return _out(low, np.maximum(flo, fhi))


def _monotone(a: Interval, fun: Callable[[FloatArray], FloatArray]) -> Interval:
    with np.errstate(invalid="ignore", divide="ignore"):
        lo, hi = fun(a[0]), fun(a[1])
    # Two ulps for library transcendental functions (not correctly rounded).
    lo, hi = _out(*_out(lo, hi))
    return lo, hi


def _cos(a: Interval) -> Interval:
    lo, hi = a
    width = hi - lo
    clo, chi = np.cos(lo), np.cos(hi)
    out_lo = np.minimum(clo, chi)
    out_hi = np.maximum(clo, chi)
    # cos reaches +1 at 2kπ and -1 at (2k+1)π.
    k_max = np.ceil(lo / (2 * np.pi))
    has_max = k_max * 2 * np.pi <= hi
    k_min = np.ceil((lo - np.pi) / (2 * np.pi))
    has_min = k_min * 2 * np.pi + np.pi <= hi
    out_hi = np.where(has_max | (width >= 2 * np.pi), 1.0, out_hi)
    out_lo = np.where(has_min | (width >= 2 * np.pi), -1.0, out_lo)
    lo2, hi2 = _out(*_out(out_lo, out_hi))
    return np.maximum(lo2, -1.0), np.minimum(hi2, 1.0)


def _constpow(a: Interval, b: Interval) -> Interval:
    e = float(np.asarray(b[0]).reshape(-1)[0])
    if not np.all(b[0] == b[1]):
        raise NotImplementedError("interval_evaluate: constpow with a non-constant exponent")
    if float(e).is_integer():
        n = int(e)
        if n == 0:
            return np.ones_like(a[0]), np.ones_like(a[0])
        if n < 0:
            return _constpow(_inv(a), (np.full_like(a[0], -n), np.full_like(a[0], -n)))
        if n % 2 == 0:
            return _even_power(a, lambda x: x**n)
        return _monotone(a, lambda x: x**n)
    if np.any(a[0] < 0.0):
        raise ValueError("interval_evaluate: fractional power of an interval reaching below 0")
    return _monotone(a, lambda x: x**e) if e > 0 else _monotone((a[1], a[0]), lambda x: x**e)


def _binary(op: int, a: Interval, b: Interval) -> Interval:
    if op == ca.OP_ADD:
        return _out(a[0] + b[0], a[1] + b[1])
    if op == ca.OP_SUB:
        return _out(a[0] - b[1], a[1] - b[0])
    if op == ca.OP_MUL:
        return _mul(a, b)
    if op == ca.OP_DIV:
        return _mul(a, _inv(b))
    if op == ca.OP_CONSTPOW:
        return _constpow(a, b)
    if op == ca.OP_POW:
        if np.any(a[0] <= 0.0):
            raise ValueError("interval_evaluate: pow needs a positive base interval")
        return _exp(_mul(b, _monotone(a, np.log)))
    if op == ca.OP_FMIN:
        return np.minimum(a[0], b[0]), np.minimum(a[1], b[1])
    if op == ca.OP_FMAX:
        return np.maximum(a[0], b[0]), np.maximum(a[1], b[1])
    raise NotImplementedError(f"interval_evaluate: CasADi operation {op} is not supported")


def _exp(a: Interval) -> Interval:
    return _monotone(a, np.exp)


_BINARY = frozenset(
    {ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_CONSTPOW, ca.OP_POW, ca.OP_FMIN, ca.OP_FMAX}
)

_UNARY: dict[int, Callable[[Interval], Interval]] = {
    ca.OP_NEG: lambda a: (-a[1], -a[0]),
    ca.OP_ASSIGN: lambda a: a,
    ca.OP_TWICE: lambda a: _out(2 * a[0], 2 * a[1]),
    ca.OP_SQ: lambda a: _even_power(a, np.square),
    ca.OP_FABS: lambda a: _even_power(a, np.abs),
    ca.OP_COSH: lambda a: _even_power(a, np.cosh),
    ca.OP_INV: _inv,
    ca.OP_SQRT: lambda a: _monotone((np.maximum(a[0], 0.0), a[1]), np.sqrt),
    ca.OP_EXP: _exp,
    ca.OP_LOG: lambda a: _monotone(a, np.log),
    ca.OP_TANH: lambda a: _monotone(a, np.tanh),
    ca.OP_SINH: lambda a: _monotone(a, np.sinh),
    ca.OP_ATAN: lambda a: _monotone(a, np.arctan),
    ca.OP_COS: _cos,
    ca.OP_SIN: lambda a: _cos((a[0] - np.pi / 2, a[1] - np.pi / 2)),
}


def interval_evaluate(
    fun: ca.Function, lower: Sequence[ArrayLike], upper: Sequence[ArrayLike]
) -> list[Interval]:
    """Sound interval bounds of every output of the ``SX`` Function ``fun`` over a box.

    Natural interval extension: each instruction of ``fun`` is evaluated in interval
    arithmetic, rounded outward.  The result contains ``fun(z)`` for every input ``z``
    with ``lower[i] <= z_i <= upper[i]`` (it may be wider: the dependency effect).

    Parameters
    ----------
    fun
        A ``casadi.Function`` built from ``SX`` expressions.
    lower, upper
        One array per input of ``fun`` (flattened column-major, as CasADi stores it).

    Returns
    -------
    list of (lo, hi)
        Per output, dense arrays of the output's shape (structural zeros are exactly 0).

    Raises
    ------
    NotImplementedError
        When ``fun`` uses an operation without an interval rule here (the message names
        the CasADi operation code).
    ValueError
        On bad bounds (wrong sizes, ``lower > upper``, non-finite).
    """
    if not isinstance(fun, ca.Function):
        raise TypeError(f"fun must be a casadi.Function, got {type(fun).__name__}")
    if not fun.is_a("SXFunction"):
        fun = fun.expand()
    if len(lower) != fun.n_in() or len(upper) != fun.n_in():
        raise ValueError(f"interval_evaluate: {fun.n_in()} inputs, got {len(lower)} bounds")
    los, his = [], []
    for i in range(fun.n_in()):
        lo = as_vector(
            f"lower[{i}]",
            np.ravel(np.asarray(lower[i], float), order="F"),
            fun.nnz_in(i),
            allow_scalar=True,
        )
        hi = as_vector(
            f"upper[{i}]",
            np.ravel(np.asarray(upper[i], float), order="F"),
            fun.nnz_in(i),
            allow_scalar=True,
        )
        if np.any(lo > hi):
            raise ValueError(f"interval_evaluate: lower[{i}] exceeds upper[{i}]")
        los.append(lo)
        his.append(hi)
    work: dict[int, Interval] = {}
    out_lo = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
    out_hi = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        ins = fun.instruction_input(k)
        outs = fun.instruction_output(k)
        if op == ca.OP_CONST:
            # A numpy scalar stands in for a 0-d array: the interval rules are elementwise.
            c = cast(FloatArray, np.float64(fun.instruction_constant(k)))
            work[outs[0]] = (c, c)
        elif op == ca.OP_INPUT:
            work[outs[0]] = (los[ins[0]][ins[1]], his[ins[0]][ins[1]])
        elif op == ca.OP_OUTPUT:
            lo, hi = work[ins[0]]
            out_lo[outs[0]][outs[1]] = lo
            out_hi[outs[0]][outs[1]] = hi
        elif op in _UNARY:
            work[outs[0]] = _UNARY[op](work[ins[0]])
        elif len(ins) < 2 or op not in _BINARY:
            raise NotImplementedError(
                f"interval_evaluate: CasADi operation {op} has no interval rule here"
            )
        else:
            work[outs[0]] = _binary(op, work[ins[0]], work[ins[1]])
    result: list[Interval] = []
    for i in range(fun.n_out()):
        sp = fun.sparsity_out(i)
        shape = (sp.size1(), sp.size2())
        dense_lo, dense_hi = np.zeros(shape), np.zeros(shape)
        rows, cols = sp.get_triplet()
        dense_lo[rows, cols] = out_lo[i]
        dense_hi[rows, cols] = out_hi[i]
        result.append((dense_lo, dense_hi))
    return result


# ----------------------------------------------------------------------- the inclusion


def box_overbound(Z: Zonotope) -> tuple[FloatArray, FloatArray]:
    """``■(Z)``: the tight interval hull ``(lb, ub)`` of a zonotope (Section 2.1)."""
    if not isinstance(Z, Zonotope):
        raise TypeError(f"Z must be a Zonotope, got {type(Z).__name__}")
    return Z.bounds()


def polytope_as_zonotope_intersection(P: Polytope) -> list[Zonotope]:
    """Zonotopes ``Z_1, ..., Z_m`` with ``P = Z_1 ∩ ... ∩ Z_m``, Remark 4.1.

    One zonotope per facet ``a_i' v <= b_i`` of the minimal H-representation: the
    parallelotope ``{v : l_j <= m_j' v <= h_j}`` over the orthonormal basis
    ``M = [a_i, a_i^⊥]`` with ``l_j = -h_P(-m_j)``, ``h_j = h_P(m_j)`` (support
    function).  It contains ``P`` and lies in the half-space of facet ``i``
    (``h_P(a_i) <= b_i``), so the intersection over all facets is exactly ``P``.

    Raises
    ------
    EmptySetError, UnboundedSetError
        For an empty or unbounded ``P``.
    """
    if not isinstance(P, Polytope):
        raise TypeError(f"P must be a Polytope, got {type(P).__name__}")
    if P.is_empty:
        raise EmptySetError("polytope_as_zonotope_intersection: P is empty")
    if not P.is_bounded:
        raise UnboundedSetError("polytope_as_zonotope_intersection: P is unbounded")
    Pm = P.minimal()
    n = Pm.dim
    A = Pm.A / np.linalg.norm(Pm.A, axis=1, keepdims=True)
    out: list[Zonotope] = []
    for a in A:
        # Orthonormal basis with a as its first row (QR of [a, I]).
        q, _ = np.linalg.qr(np.column_stack([a, np.eye(n)]))
        M = q[:, :n].T
        M[0] = a
        h = np.asarray(Pm.support(np.vstack([M, -M])), dtype=float)
        hi, lo = h[:n], -h[n:]
        out.append(Zonotope(M.T @ ((hi + lo) / 2.0), M.T @ np.diag((hi - lo) / 2.0)))
    return out


class ZonotopicReachability:
    """The inclusion function ``G_F`` of Section 2.4.2 for ``x+ = f + g v + d``.

    Parameters
    ----------
    system
        Anything with CasADi Functions ``f_fun(x, u)``, ``g_fun(x, u)`` and dimensions
        ``n_x``, ``n_u``, ``n_v`` (an ``AffineNonlinearSystem``).
    max_order
        Zonotope order (generators / ``n_x``) above which the image is outer-reduced
        (Girard); ``None`` keeps every generator.

    Notes
    -----
    The Jacobian ``∇_x (f(x, u) + g(x, u) v)`` is built once as an ``SX`` Function of
    ``(x, u, v)`` and bounded over ``■X × {u} × ■V`` by :func:`interval_evaluate`.
    """

    def __init__(self, system: Any, max_order: float | None = 20.0) -> None:
        for attr in ("f_fun", "g_fun", "n_x", "n_u", "n_v"):
            if not hasattr(system, attr):
                raise TypeError(f"system must provide {attr!r} (an AffineNonlinearSystem)")
        if max_order is not None and not (math.isfinite(max_order) and max_order >= 1.0):
            raise ValueError(f"max_order must be None or a finite number >= 1, got {max_order}")
        self.n_x, self.n_u, self.n_v = int(system.n_x), int(system.n_u), int(system.n_v)
        self.max_order = max_order
        x = ca.SX.sym("x", self.n_x)
        u = ca.SX.sym("u", self.n_u)
        v = ca.SX.sym("v", self.n_v)
        f = system.f_fun(x, u)
        if self.n_v:
            f = f + ca.mtimes(system.g_fun(x, u), v)
        self._jac = ca.Function("jac_x_F", [x, u, v], [ca.jacobian(f, x)])
        self._f = system.f_fun
        self._g = system.g_fun

    # ------------------------------------------------------------------ pieces

    def _check(self, X: Zonotope, u: ArrayLike, V: Zonotope | None, D: Zonotope) -> FloatArray:
        if not isinstance(X, Zonotope) or X.dim != self.n_x:
            raise TypeError(f"X must be a Zonotope of dimension {self.n_x}")
        if not isinstance(D, Zonotope) or D.dim != self.n_x:
            raise TypeError(f"D must be a Zonotope of dimension {self.n_x}")
        if self.n_v and (not isinstance(V, Zonotope) or V.dim != self.n_v):
            raise TypeError(f"V must be a Zonotope of dimension {self.n_v}")
        return as_vector("u", u, self.n_u, allow_scalar=True)

    def jacobian_bounds(
        self, x_lb: ArrayLike, x_ub: ArrayLike, u: ArrayLike, v_lb: ArrayLike, v_ub: ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Interval matrix ``(J_center, J_radius)`` enclosing ``∇_x F`` over the boxes."""
        uu = as_vector("u", u, self.n_u, allow_scalar=True)
        vl = np.asarray(v_lb, float) if self.n_v else np.zeros(0)
        vu = np.asarray(v_ub, float) if self.n_v else np.zeros(0)
        ((lo, hi),) = interval_evaluate(self._jac, [x_lb, uu, vl], [x_ub, uu, vu])
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("G_F: the Jacobian of F is unbounded on the box of X (division by 0?)")
        return (lo + hi) / 2.0, (hi - lo) / 2.0

    def linearisation_error(self, X: Zonotope, u: ArrayLike, V: Zonotope | None) -> Zonotope:
        """``◇(∇_x F(■X, u, ■V)(X - p))``: the term of ``G_F`` that is not ``F(p, ·)``."""
        uu = self._check(X, u, V, Zonotope(np.zeros(self.n_x)))
        centred = Zonotope(np.zeros(self.n_x), X.generators)
        if X.n_generators == 0:
            return centred
        x_lb, x_ub = X.bounds()
        v_lb, v_ub = V.bounds() if (self.n_v and V is not None) else (np.zeros(0), np.zeros(0))
        jc, jr = self.jacobian_bounds(x_lb, x_ub, uu, v_lb, v_ub)
        return interval_matrix_zonotope_product(jc, jr, centred)

    def point_image(self, p: ArrayLike, u: ArrayLike, V: Zonotope | None, D: Zonotope) -> Zonotope:
        """``F(p, u, V, D) = f(p, u) + g(p, u) V ⊕ D`` (exact: F is affine in v and d)."""
        pp = as_vector("p", p, self.n_x)
        uu = as_vector("u", u, self.n_u, allow_scalar=True)
        fp = np.asarray(self._f(pp, uu), dtype=float).reshape(self.n_x)
        img = Zonotope(fp) + D
        if self.n_v:
            if V is None:
                raise TypeError(f"V must be a Zonotope of dimension {self.n_v}")
            G = np.asarray(self._g(pp, uu), dtype=float).reshape(self.n_x, self.n_v)
            img = img + V.linear_map(G)
        return img

    def __call__(self, X: Zonotope, u: ArrayLike, V: Zonotope | None, D: Zonotope) -> Zonotope:
        """``G_F(X, u, V, D) ⊇ F(X, u, V, D)`` (Section 2.4.2)."""
        uu = self._check(X, u, V, D)
        out = self.point_image(X.center, uu, V, D) + self.linearisation_error(X, uu, V)
        if self.max_order is not None:
            out = out.reduce(self.max_order)
        return out
