"""Ellipsoids: the RLS parameter set of Section 3.3.2 and its polytopic outer bound Pol(·).

Inside:

- :class:`Ellipsoid` -- the immutable set ``E(c, Q) = {x : (x - c)' Q^{-1} (x - c) <= 1}``
  with ``Q`` symmetric positive definite, with containment, support function, bounding
  box, sampling, volume, affine maps, and the tangent outer polytope ``Pol(E)`` of
  Section 3.4.1 (:meth:`Ellipsoid.outer_polytope`) and ``Pol(E) ∩ P``
  (:meth:`Ellipsoid.intersect`).
- :func:`default_directions` -- the direction sets used by ``Pol(·)``.

The ellipsoidal set (3.10), ``Θ̂_k = {θ : (θ - θ̂_k)' Γ_k (θ - θ̂_k) <= V_k}``, is
``Ellipsoid.from_quadratic(theta_hat, Gamma, V)``; the update ``Θ̄_k = Pol(Θ̂_k) ∩ Θ̄_{k-1}``
of Section 3.4.1 is ``theta_set.intersect(theta_bar_prev)``.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog
from scipy.special import gammaln

from ampc._validation import (
    as_int,
    as_matrix,
    as_points,
    as_rng,
    as_scalar,
    as_spd,
    as_vector,
    read_only,
)
from ampc.errors import UnboundedSetError
from ampc.sets.polytope import Polytope

__all__ = ["Ellipsoid", "default_directions"]

FloatArray = NDArray[np.float64]

# ----------------------------------------------------------------------------- validation


def _spd_cholesky(value: ArrayLike, name: str, dim: int) -> tuple[FloatArray, FloatArray]:
    """Return ``(symmetrised Q, lower Cholesky factor L)``; ``Q = L L'``."""
    q = as_spd(name, value, dim)
    try:
        # numpy's stubs type cholesky's factor as floating[Any]; q is float64.
        chol = cast(FloatArray, np.linalg.cholesky(q))
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite") from None
    diag = np.diag(chol)
    if np.any(diag <= 0.0) or float(diag.min()) ** 2 <= 1e-14 * float(diag.max()) ** 2:
        raise ValueError(f"{name} must be positive definite (numerically singular)")
    return q, chol


def _unit_directions(gen: np.random.Generator, n: int, dim: int) -> FloatArray:
    """``n`` directions uniform on the unit sphere of R^dim (normalised Gaussians)."""
    g = gen.standard_normal((n, dim))
    norms = np.linalg.norm(g, axis=1, keepdims=True)
    norms[norms == 0.0] = 1.0
    return g / norms


# ------------------------------------------------------------------------- directions


def _fibonacci_sphere(k: int) -> FloatArray:
    """``k`` nearly evenly spread unit vectors on the 2-sphere (golden-angle spiral)."""
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def default_directions(dim: int, n_directions: int, seed: int = 0) -> FloatArray:
    """Unit directions for the tangent polytope ``Pol(·)``, shape (n_directions, dim).

    - ``dim == 1``: ``±1`` (``n_directions`` must be 2).
    - ``dim == 2``: the evenly spread angles ``2 π i / n_directions``.
    - ``dim >= 3``: the ``2 dim`` signed axes, then (``dim == 3``) a Fibonacci spiral or
      (``dim > 3``) seeded Gaussian directions for the rest.

    The signed axes (``dim != 2``) and the even angles (``dim == 2``, at least 3 of them)
    positively span ``R^dim``, so every polytope built on them is bounded.
    """
    dim = as_int("dim", dim, minimum=1)
    if dim == 1:
        if n_directions != 2:
            raise ValueError("in dimension 1, n_directions must be 2 (the directions ±1)")
        return np.array([[1.0], [-1.0]])
    if dim == 2:
        k = as_int("n_directions", n_directions, minimum=3)
        angles = 2.0 * math.pi * np.arange(k) / k
        return np.column_stack([np.cos(angles), np.sin(angles)])
    k = as_int("n_directions", n_directions, minimum=2 * dim)
    axes = np.vstack([np.eye(dim), -np.eye(dim)])
    extra = k - 2 * dim
    if extra == 0:
        return axes
    if dim == 3:
        more = _fibonacci_sphere(extra)
    else:
        more = np.random.default_rng(seed).standard_normal((extra, dim))
    more /= np.linalg.norm(more, axis=1, keepdims=True)
    return np.vstack([axes, more])


def _positively_spanning(directions: FloatArray) -> bool:
    """Whether the rows positively span ``R^n`` (then ``{x : D x <= h}`` is bounded).

    Rows positively span iff they span ``R^n`` and some strictly positive combination of
    them vanishes; the latter is the LP feasibility ``D' λ = 0``, ``λ >= 1``.
    """
    k, n = directions.shape
    if np.linalg.matrix_rank(directions) < n:
        return False
    res = linprog(
        np.zeros(k),
        A_eq=directions.T,
        b_eq=np.zeros(n),
        bounds=[(1.0, None)] * k,
        method="highs",
    )
    return bool(res.status == 0)


# ------------------------------------------------------------------------------ the class


class Ellipsoid:
    """Ellipsoid ``E(c, Q) = {x : (x - c)' Q^{-1} (x - c) <= 1}`` (Section 3.3.2).

    Parameters
    ----------
    center : array_like, shape (n,)
        The centre ``c``.
    shape : array_like, shape (n, n)
        The symmetric positive definite shape matrix ``Q``; ``E = c ⊕ L B_2^n`` with
        ``Q = L L'`` (``L`` lower Cholesky factor, :attr:`chol`).

    Notes
    -----
    With this convention the support function is ``c'd + sqrt(d' Q d)``, the image under
    ``M`` is ``E(M c, M Q M')`` and the set (3.10) with ``Γ_k``, ``V_k`` is
    :meth:`from_quadratic` ``(θ̂_k, Γ_k, V_k)``, i.e. ``Q = V_k Γ_k^{-1}``.
    Instances are immutable.
    """

    __slots__ = ("_center", "_shape", "_chol")
    _center: FloatArray
    _shape: FloatArray
    _chol: FloatArray
    __array_ufunc__ = None

    def __init__(self, center: ArrayLike, shape: ArrayLike) -> None:
        c = as_vector("center", center)
        if c.shape[0] == 0:
            raise ValueError("center must have at least one entry")
        q, chol = _spd_cholesky(shape, "shape", c.shape[0])
        object.__setattr__(self, "_center", read_only(c))
        object.__setattr__(self, "_shape", read_only(q))
        object.__setattr__(self, "_chol", read_only(chol))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("Ellipsoid is immutable")

    def __reduce__(self) -> tuple[type, tuple[np.ndarray, np.ndarray]]:
        # immutable slots: pickle as the constructor call
        return type(self), (np.array(self._center), np.array(self._shape))

    # ---------------------------------------------------------------- constructors

    @classmethod
    def from_quadratic(cls, center: ArrayLike, P: ArrayLike, level: float = 1.0) -> Ellipsoid:
        """``{x : (x - c)' P (x - c) <= level}`` with ``P`` SPD and ``level > 0``.

        This is the set (3.10): ``Θ̂_k = from_quadratic(θ̂_k, Γ_k, V_k)``, where (as in the
        proof of Lemma 3.1) ``||θ - θ̂_k||_Γ`` denotes the quadratic form
        ``(θ - θ̂_k)' Γ_k (θ - θ̂_k)``.
        """
        c = as_vector("center", center)
        p, _ = _spd_cholesky(P, "P", c.shape[0])
        lev = as_scalar("level", level, positive=True)
        return cls(c, lev * np.linalg.inv(p))

    @classmethod
    def ball(cls, center: ArrayLike, radius: float) -> Ellipsoid:
        """Euclidean ball ``{x : ||x - c||_2 <= radius}``, ``radius > 0``."""
        c = as_vector("center", center)
        r = as_scalar("radius", radius, positive=True)
        return cls(c, r * r * np.eye(c.shape[0]))

    # ------------------------------------------------------------------ attributes

    @property
    def center(self) -> FloatArray:
        """The centre ``c``, shape (n,)."""
        return self._center

    @property
    def shape(self) -> FloatArray:
        """The shape matrix ``Q`` (SPD), shape (n, n)."""
        return self._shape

    @property
    def chol(self) -> FloatArray:
        """Lower Cholesky factor ``L`` of ``Q``: ``E = {c + L u : ||u||_2 <= 1}``."""
        return self._chol

    @property
    def dim(self) -> int:
        """The dimension ``n``."""
        return int(self._center.shape[0])

    def volume(self) -> float:
        """Lebesgue volume ``π^{n/2} / Γ(n/2 + 1) · sqrt(det Q)`` (a method, as in Polytope)."""
        n = self.dim
        log_ball = 0.5 * n * math.log(math.pi) - float(gammaln(0.5 * n + 1.0))
        return math.exp(log_ball + float(np.log(np.diag(self._chol)).sum()))

    def __repr__(self) -> str:
        return f"Ellipsoid(dim={self.dim})"

    # ------------------------------------------------------------------ operations

    def __add__(self, other: object) -> Ellipsoid:
        """Translation ``E + v`` by a vector ``v`` of shape (n,)."""
        if isinstance(other, (np.ndarray, list, tuple, int, float, np.number)):
            v = as_vector("vector", other, self.dim, allow_scalar=True)
            return Ellipsoid(self._center + v, self._shape)
        return NotImplemented

    __radd__ = __add__

    def __sub__(self, other: object) -> Ellipsoid:
        """Translation ``E - v``."""
        if isinstance(other, (np.ndarray, list, tuple, int, float, np.number)):
            v = as_vector("vector", other, self.dim, allow_scalar=True)
            return Ellipsoid(self._center - v, self._shape)
        return NotImplemented

    def linear_map(self, M: ArrayLike) -> Ellipsoid:
        """Image ``M E = E(M c, M Q M')`` for ``M`` of shape (k, n) with full row rank ``k``.

        Raises
        ------
        ValueError
            If ``M`` has the wrong number of columns or is not of full row rank (the image
            would be a degenerate ellipsoid).
        """
        mat = as_matrix("M", M, (None, self.dim))
        if mat.shape[0] == 0 or mat.shape[0] > self.dim:
            raise ValueError(f"M must have between 1 and {self.dim} rows, got {mat.shape[0]}")
        if np.linalg.matrix_rank(mat) < mat.shape[0]:
            raise ValueError("M must have full row rank (the image would be degenerate)")
        return Ellipsoid(mat @ self._center, mat @ self._shape @ mat.T)

    def __rmatmul__(self, M: ArrayLike) -> Ellipsoid:
        return self.linear_map(M)

    # ------------------------------------------------------------ set queries

    def contains(self, x: ArrayLike, tol: float = 1e-9) -> bool | NDArray[np.bool_]:
        """Whether ``||L^{-1}(x - c)||_2 <= 1 + tol``, i.e. ``x ∈ c + (1 + tol)(E - c)``.

        Parameters
        ----------
        x : array_like, shape (n,) or (k, n)
        tol : float
            Non-negative relative enlargement of the ellipsoid.
        """
        pts, single = as_points("x", x, self.dim)
        t = as_scalar("tol", tol, nonnegative=True)
        from scipy.linalg import solve_triangular

        u = solve_triangular(self._chol, (pts - self._center).T, lower=True)
        inside = np.linalg.norm(u, axis=0) <= 1.0 + t
        return bool(inside[0]) if single else inside

    def support(self, d: ArrayLike) -> float | FloatArray:
        """Support function ``h_E(d) = c'd + sqrt(d' Q d)``; ``d`` of shape (n,) or (k, n)."""
        dirs, single = as_points("d", d, self.dim)
        values = dirs @ self._center + np.linalg.norm(dirs @ self._chol, axis=1)
        return float(values[0]) if single else values

    def bounding_box(self) -> tuple[FloatArray, FloatArray]:
        """Tight bounds ``(lb, ub) = c ∓ sqrt(diag Q)``."""
        r = np.sqrt(np.diag(self._shape))
        return self._center - r, self._center + r

    def sample(
        self, n_samples: int, rng: np.random.Generator | int | None = None
    ) -> FloatArray:
        """``n_samples`` points uniformly distributed in ``E``, shape (n_samples, n)."""
        n = as_int("n_samples", n_samples, minimum=0)
        gen = as_rng(rng)
        u = _unit_directions(gen, n, self.dim)
        radii = gen.uniform(0.0, 1.0, size=(n, 1)) ** (1.0 / self.dim)
        return self._center + (radii * u) @ self._chol.T

    def boundary_points(
        self, n_samples: int, rng: np.random.Generator | int | None = None
    ) -> FloatArray:
        """``n_samples`` points ``c + L u / ||u||`` (``u`` Gaussian) on the boundary of ``E``."""
        n = as_int("n_samples", n_samples, minimum=0)
        return self._center + _unit_directions(as_rng(rng), n, self.dim) @ self._chol.T

    # ------------------------------------------------------ polytopic outer bounds

    def _directions(
        self, n_directions: int | None, directions: ArrayLike | None
    ) -> FloatArray:
        if directions is not None and n_directions is not None:
            raise ValueError("give either n_directions or directions, not both")
        if directions is None:
            k = n_directions if n_directions is not None else _default_count(self.dim)
            return default_directions(self.dim, k)
        dirs = as_matrix("directions", directions, (None, self.dim))
        norms = np.linalg.norm(dirs, axis=1)
        if dirs.shape[0] == 0 or np.any(norms == 0.0):
            raise ValueError("directions must be non-empty and have no zero rows")
        dirs = dirs / norms[:, None]
        if not _positively_spanning(dirs):
            raise UnboundedSetError(
                "directions do not positively span R^n: the tangent polytope is unbounded"
            )
        return dirs

    def outer_polytope(
        self, n_directions: int | None = None, directions: ArrayLike | None = None
    ) -> Polytope:
        """The tangent polytope ``Pol(E) = {x : d_i' x <= h_E(d_i)}`` of Section 3.4.1.

        Each row is tangent to ``E`` (it touches ``E`` at ``c + Q d_i / sqrt(d_i' Q d_i)``),
        so ``Pol(E) ⊇ E``; more directions give a tighter bound.

        Parameters
        ----------
        n_directions : int, optional
            Number of :func:`default_directions` (default ``8`` in 2-D, ``2 n + 2 n^2``
            otherwise; ``2`` in 1-D).
        directions : array_like, shape (k, n), optional
            Explicit directions (normalised here); they must positively span ``R^n``.

        Raises
        ------
        UnboundedSetError
            If explicit directions do not positively span ``R^n``.
        """
        dirs = self._directions(n_directions, directions)
        return Polytope(dirs, self.support(dirs))

    def intersect(
        self,
        polytope: Polytope,
        n_directions: int | None = None,
        directions: ArrayLike | None = None,
    ) -> Polytope:
        """Outer polytope ``Pol(E) ∩ P ⊇ E ∩ P``, the update ``Θ̄_k = Pol(Θ̂_k) ∩ Θ̄_{k-1}``.

        Parameters
        ----------
        polytope : Polytope
            The polytope ``P`` (of dimension ``n``).
        n_directions, directions
            As in :meth:`outer_polytope`.
        """
        if not isinstance(polytope, Polytope):
            raise TypeError(f"polytope must be a Polytope, got {type(polytope).__name__}")
        if polytope.dim != self.dim:
            raise ValueError(
                f"dimension mismatch: ellipsoid has dim {self.dim}, polytope {polytope.dim}"
            )
        return self.outer_polytope(n_directions, directions) & polytope


def _default_count(dim: int) -> int:
    if dim == 1:
        return 2
    if dim == 2:
        return 8
    return 2 * dim + 2 * dim * dim
