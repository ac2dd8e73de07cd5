"""Seeded, bounded generators of disturbances and time-varying parameters.

Inside (all frozen dataclasses; randomness only through the ``numpy.random.Generator``
passed in, so the same seed gives the same sequence):

* :class:`ZeroSequence` -- no uncertainty (``d_k = 0``);
* :class:`UniformBox` -- i.i.d. uniform in a box ``lower <= d <= upper``;
* :class:`UniformBall` -- i.i.d. uniform in a Euclidean ball ``||d - c|| <= r``, any
  dimension (e.g. ``D = {d : ||d|| <= d_bar}`` of (2.13) and Sec. 6.5);
* :class:`VertexSwitching` -- a random vertex of a box / polytope at every step (the
  worst-case-like extreme realisations);
* :class:`DriftingParameter` -- a slowly varying parameter with a rate bound
  ``||v_{k+1} - v_k|| <= delta_bar`` staying in a box (the drift assumption of (2.13));
* :class:`UserSequence` -- a given sequence, validated against a bound.

Every generator has ``sequence(steps, rng) -> (steps, dim)`` and ``contains(v, tol)``
(its bound); the i.i.d. ones also ``sample(k, rng) -> (dim,)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ampc._validation import as_array, as_int, as_matrix, as_rng, as_scalar, as_vector

__all__ = [
    "DriftingParameter",
    "UniformBall",
    "UniformBox",
    "UserSequence",
    "VertexSwitching",
    "ZeroSequence",
    "as_rng",
]


def _vec(name: str, v: Any) -> np.ndarray:
    """A non-empty finite vector from any array (flattened)."""
    a = as_array(name, v).ravel()
    if a.size == 0:
        raise ValueError(f"{name} must not be empty")
    return as_vector(name, a)


def _point(v: Any, dim: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (dim,):
        raise ValueError(f"point must have last dimension {dim}, got shape {a.shape}")
    return a


class _IID:
    """Mixin: ``sequence`` from ``sample`` for i.i.d. generators."""

    if TYPE_CHECKING:  # a field or a property of each generator

        @property
        def dim(self) -> int: ...

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def sequence(self, steps: int, rng: np.random.Generator | int | None) -> np.ndarray:
        """``steps`` consecutive samples, shape ``(steps, dim)``."""
        n = as_int("steps", steps, minimum=0)
        g = as_rng(rng)
        out = np.empty((n, self.dim))
        for k in range(n):
            out[k] = self.sample(k, g)
        return out


@dataclass(frozen=True)
class ZeroSequence(_IID):
    """No uncertainty: ``d_k = 0`` of dimension ``dim``."""

    dim: int

    def __post_init__(self) -> None:
        as_int("dim", self.dim)

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:
        """The zero vector."""
        return np.zeros(self.dim)

    def contains(self, v: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """``|v| <= tol`` componentwise (row-wise for a 2-D array)."""
        return np.all(np.abs(_point(v, self.dim)) <= tol, axis=-1)


@dataclass(frozen=True)
class UniformBox(_IID):
    """I.i.d. uniform samples in the box ``lower <= d <= upper``."""

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        lo, hi = _vec("lower", self.lower), _vec("upper", self.upper)
        if lo.shape != hi.shape:
            raise ValueError(f"lower and upper must have equal shape, got {lo.shape}, {hi.shape}")
        if np.any(lo > hi):
            raise ValueError("lower must be <= upper componentwise")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @classmethod
    def symmetric(cls, bound: Any, dim: int | None = None) -> UniformBox:
        """The box ``|d_i| <= bound_i`` (a scalar bound needs ``dim``)."""
        b = np.asarray(bound, dtype=float)
        if b.ndim == 0:
            if dim is None:
                raise ValueError("dim is required with a scalar bound")
            b = np.full(int(dim), float(b))
        if np.any(b < 0):
            raise ValueError("bound must be non-negative")
        return cls(-b, b)

    @property
    def dim(self) -> int:
        """Dimension of the samples."""
        return int(self.lower.size)

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:
        """One sample (``k`` is unused: the samples are i.i.d.)."""
        return rng.uniform(self.lower, self.upper)

    def contains(self, v: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether ``v`` (or each row of it) lies in the box within ``tol``."""
        a = _point(v, self.dim)
        return np.all((a >= self.lower - tol) & (a <= self.upper + tol), axis=-1)


@dataclass(frozen=True)
class UniformBall(_IID):
    """I.i.d. samples uniform (by volume) in the ball ``||d - center|| <= radius``."""

    radius: float
    dim: int
    center: np.ndarray | None = None

    def __post_init__(self) -> None:
        r = as_scalar("radius", self.radius, nonnegative=True)
        as_int("dim", self.dim)
        c = np.zeros(int(self.dim)) if self.center is None else _vec("center", self.center)
        if c.size != self.dim:
            raise ValueError(f"center must have {self.dim} entries, got {c.size}")
        object.__setattr__(self, "radius", r)
        object.__setattr__(self, "dim", int(self.dim))
        object.__setattr__(self, "center", c)

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:
        """One sample: a Gaussian direction times ``radius * U^(1/dim)``."""
        z = rng.standard_normal(self.dim)
        nz = np.linalg.norm(z)
        direction = z / nz if nz > 0 else np.eye(self.dim)[0]
        rho = self.radius * rng.uniform() ** (1.0 / self.dim)
        return self.center + rho * direction

    def contains(self, v: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether ``v`` (or each row) lies in the ball within ``tol``."""
        a = _point(v, self.dim)
        return np.linalg.norm(a - self.center, axis=-1) <= self.radius + tol


@dataclass(frozen=True)
class VertexSwitching(_IID):
    """At every step one vertex of a polytope, drawn uniformly among its vertices.

    ``vertices`` is ``(n_v, dim)``; :meth:`from_box` builds the ``2^dim`` box vertices.
    """

    vertices: np.ndarray

    def __post_init__(self) -> None:
        V = as_matrix("vertices", self.vertices)
        if V.shape[0] < 1 or V.shape[1] < 1:
            raise ValueError(f"vertices must have shape (n_vertices, dim), got {V.shape}")
        object.__setattr__(self, "vertices", V)

    @classmethod
    def from_box(cls, lower: Any, upper: Any) -> VertexSwitching:
        """The vertices of the box ``lower <= d <= upper``."""
        box = UniformBox(lower, upper)
        n = box.dim
        idx = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1
        return cls(np.where(idx == 1, box.upper, box.lower))

    @property
    def dim(self) -> int:
        """Dimension of the samples."""
        return int(self.vertices.shape[1])

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:
        """One vertex, uniformly at random."""
        return self.vertices[rng.integers(self.vertices.shape[0])].copy()

    def contains(self, v: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether ``v`` (or each row) is one of the vertices (within ``tol``, inf-norm)."""
        a = _point(v, self.dim)
        d = np.max(np.abs(a[..., None, :] - self.vertices), axis=-1)
        return np.min(d, axis=-1) <= tol


@dataclass(frozen=True)
class DriftingParameter:
    """A parameter drifting slowly inside a box: ``||v_{k+1} - v_k|| <= rate``.

    Each step adds an increment uniform in the Euclidean ball of radius ``rate`` and
    projects back onto the box ``[lower, upper]``; the projection onto a convex set is
    non-expansive and ``v_k`` is already in the box, so the rate bound holds after it.
    The start is ``initial`` (default: uniform in the box).
    """

    lower: np.ndarray
    upper: np.ndarray
    rate: float
    initial: np.ndarray | None = None
    _box: UniformBox = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        box = UniformBox(self.lower, self.upper)
        r = as_scalar("rate", self.rate, nonnegative=True)
        init = None
        if self.initial is not None:
            init = _vec("initial", self.initial)
            if init.size != box.dim or not box.contains(init, 0.0):
                raise ValueError("initial must lie in the box [lower, upper]")
        object.__setattr__(self, "lower", box.lower)
        object.__setattr__(self, "upper", box.upper)
        object.__setattr__(self, "rate", r)
        object.__setattr__(self, "initial", init)
        object.__setattr__(self, "_box", box)

    @property
    def dim(self) -> int:
        """Dimension of the parameter."""
        return self._box.dim

    def sequence(self, steps: int, rng: np.random.Generator | int | None) -> np.ndarray:
        """The parameter at ``k = 0..steps-1``, shape ``(steps, dim)``."""
        n = as_int("steps", steps, minimum=0)
        g = as_rng(rng)
        out = np.empty((n, self.dim))
        if n == 0:
            return out
        out[0] = self.initial if self.initial is not None else self._box.sample(0, g)
        ball = UniformBall(self.rate, self.dim)
        for k in range(1, n):
            out[k] = np.clip(out[k - 1] + ball.sample(k, g), self.lower, self.upper)
        return out

    def contains(self, v: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether ``v`` (or each row) lies in the box."""
        return self._box.contains(v, tol)

    def rate_ok(self, seq: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether consecutive rows of ``seq`` differ by at most ``rate`` (2-norm)."""
        s = np.asarray(seq, dtype=float)
        if s.shape[0] < 2:
            return True
        return bool(np.all(np.linalg.norm(np.diff(s, axis=0), axis=1) <= self.rate + tol))


@dataclass(frozen=True)
class UserSequence:
    """A user-given sequence, shape ``(T, dim)``, checked against ``bound``.

    ``bound`` is anything with ``contains(v, tol)`` (a generator above, an
    :mod:`ampc.sets` object); every row must lie in it or :class:`ValueError` names the
    first offending row.
    """

    values: np.ndarray
    bound: Any = None
    tol: float = 1e-9

    def __post_init__(self) -> None:
        v = as_array("values", self.values)
        if v.ndim == 1:
            v = v[:, None]
        v = as_matrix("values", v)
        if v.shape[0] < 1:
            raise ValueError(f"values must have shape (T, dim), got {v.shape}")
        if self.bound is not None:
            for k, row in enumerate(v):
                if not bool(np.all(self.bound.contains(row, tol=self.tol))):
                    raise ValueError(f"values[{k}] = {row} lies outside the declared bound")
        object.__setattr__(self, "values", v)

    @property
    def dim(self) -> int:
        """Dimension of the values."""
        return int(self.values.shape[1])

    def sample(self, k: int, rng: np.random.Generator | None = None) -> np.ndarray:
        """The ``k``-th value (``rng`` is unused)."""
        if not 0 <= k < self.values.shape[0]:
            raise IndexError(f"UserSequence has {self.values.shape[0]} values, asked for {k}")
        return self.values[k].copy()

    def sequence(self, steps: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """The first ``steps`` values (raises when the sequence is shorter)."""
        n = as_int("steps", steps, minimum=0)
        if n > self.values.shape[0]:
            raise ValueError(f"UserSequence has {self.values.shape[0]} values, {n} requested")
        return self.values[:n].copy()

    def contains(self, v: np.ndarray, tol: float = 1e-9) -> Any:
        """The declared bound's membership (``True`` without a bound)."""
        if self.bound is None:
            return True
        return self.bound.contains(v, tol=tol)
