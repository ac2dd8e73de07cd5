"""Argument validation shared by every layer (bottom layer: numpy and the standard library).

Each function converts one argument to the form the library computes with -- a finite
float scalar, vector, matrix, point set, symmetric positive definite matrix, a bounded
integer, or a random generator -- and raises an exception whose message starts with the
argument's name and says what is wrong. The ``name`` argument is used verbatim, so a
caller may qualify it (``"Polytope.support: direction"``, ``"A_list[2]"``).

Array results are always fresh ``float64`` arrays (never views of the caller's data),
so callers may modify or freeze them; :func:`read_only` is the one way the library
freezes an array it stores (immutable sets, states and estimates).

Exceptions
----------
* :class:`NonNumericError` -- the value cannot be read as a number / numeric array. It
  derives from both :class:`TypeError` and :class:`ValueError` (like numpy's
  ``AxisError``), so callers that catch either keep working.
* :class:`ValueError` -- numeric, but of the wrong shape, not finite, out of range, not
  symmetric or not positive definite; an integer argument that is not an ``int``.
* :class:`TypeError` -- :func:`as_rng` given something other than a generator, a seed
  or ``None``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "NonNumericError",
    "as_array",
    "as_int",
    "as_matrix",
    "as_points",
    "as_rng",
    "as_scalar",
    "as_seed",
    "as_spd",
    "as_state_space",
    "as_vector",
    "read_only",
]

FloatArray = NDArray[np.float64]

#: Relative asymmetry ``max|M - M'| / max|M|`` accepted (and symmetrised away) by
#: :func:`as_spd`.
SYM_RTOL = 1e-8

#: Smallest eigenvalue, relative to ``max|M|``, at or below which :func:`as_spd` calls a
#: matrix singular (not positive definite).
PD_RTOL = 1e-14

#: Negative smallest eigenvalue, relative to ``max|M|``, accepted as rounding by
#: :func:`as_spd` with ``semidefinite=True``.
PSD_RTOL = 1e-9


class NonNumericError(TypeError, ValueError):
    """An argument that cannot be converted to a float (array)."""


def _finite(name: str, arr: FloatArray) -> FloatArray:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf (non-finite values)")
    return arr


def _shape_str(shape: tuple[int | None, ...]) -> str:
    inner = ", ".join("*" if s is None else str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


def as_array(name: str, value: Any) -> FloatArray:
    """``value`` as a new float array of any shape (no finiteness check).

    Parameters
    ----------
    name
        Argument name used in the error message.
    value
        Anything ``numpy.array(value, dtype=float)`` accepts.

    Returns
    -------
    numpy.ndarray
        A float64 copy of ``value``.

    Raises
    ------
    NonNumericError
        If ``value`` is not numeric (strings, ragged nesting, objects).
    """
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise NonNumericError(
            f"{name} must be a numeric array, got {type(value).__name__} ({exc})"
        ) from exc


def as_vector(
    name: str, value: Any, size: int | None = None, *, allow_scalar: bool = False
) -> FloatArray:
    """``value`` as a finite 1-D float vector, of length ``size`` when given.

    Parameters
    ----------
    name
        Argument name used in the error messages.
    value
        Array-like of shape ``(size,)``.
    size
        Required length; ``None`` accepts any length (including 0).
    allow_scalar
        Accept a 0-d value as the vector of length 1 (when ``size`` is ``None`` or 1).

    Returns
    -------
    numpy.ndarray
        A new float64 array of shape ``(size,)``.

    Raises
    ------
    NonNumericError
        If ``value`` is not numeric.
    ValueError
        If it is not 1-D, has the wrong length, or has NaN/inf entries.
    """
    arr = as_array(name, value)
    if allow_scalar and arr.ndim == 0 and size in (None, 1):
        arr = arr.reshape(1)
    if size is None:
        if arr.ndim != 1:
            raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    elif arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    return _finite(name, arr)


def as_matrix(
    name: str,
    value: Any,
    shape: tuple[int | None, int | None] | None = None,
    *,
    square: bool = False,
) -> FloatArray:
    """``value`` as a finite 2-D float matrix.

    Parameters
    ----------
    name
        Argument name used in the error messages.
    value
        Array-like with two dimensions.
    shape
        Required ``(rows, cols)``; either entry may be ``None`` (any size).
    square
        Require as many rows as columns.

    Returns
    -------
    numpy.ndarray
        A new float64 array of two dimensions.

    Raises
    ------
    NonNumericError
        If ``value`` is not numeric.
    ValueError
        If it is not 2-D, not square (``square=True``), does not match ``shape``, or has
        NaN/inf entries.
    """
    arr = as_array(name, value)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be 2-D, got shape {arr.shape}")
    if square and arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{name} must be square, got shape {arr.shape}")
    if shape is not None and any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        raise ValueError(f"{name} must have shape {_shape_str(shape)}, got {arr.shape}")
    return _finite(name, arr)


def as_points(name: str, value: Any, dim: int) -> tuple[FloatArray, bool]:
    """One point ``(dim,)`` or a stack of points ``(k, dim)``, as a finite ``(k, dim)`` array.

    Parameters
    ----------
    name
        Argument name used in the error messages.
    value
        Array-like of shape ``(dim,)`` or ``(k, dim)``.
    dim
        Dimension of the points.

    Returns
    -------
    points : numpy.ndarray
        A new float64 array of shape ``(k, dim)`` (``k = 1`` for a single point).
    single : bool
        Whether ``value`` was a single point (1-D).

    Raises
    ------
    NonNumericError
        If ``value`` is not numeric.
    ValueError
        If the shape is neither ``(dim,)`` nor ``(k, dim)``, or entries are NaN/inf.
    """
    arr = as_array(name, value)
    if arr.ndim not in (1, 2) or arr.shape[-1] != dim:
        raise ValueError(f"{name} must have shape ({dim},) or (k, {dim}), got {arr.shape}")
    return _finite(name, np.atleast_2d(arr)), arr.ndim == 1


def as_scalar(
    name: str, value: Any, *, positive: bool = False, nonnegative: bool = False
) -> float:
    """``value`` as a finite float, optionally ``> 0`` or ``>= 0``.

    Parameters
    ----------
    name
        Argument name used in the error messages.
    value
        A real number or an array-like holding exactly one number. Booleans and ``None``
        are refused.
    positive
        Require ``value > 0``.
    nonnegative
        Require ``value >= 0``.

    Returns
    -------
    float

    Raises
    ------
    NonNumericError
        If ``value`` is a bool, ``None`` or not numeric.
    ValueError
        If it holds more than one number, is NaN/inf, or violates the sign requirement.
    """
    if value is None or isinstance(value, bool | np.bool_):
        raise NonNumericError(f"{name} must be a real number, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise NonNumericError(f"{name} must be a real number, got {value!r}") from exc
    if arr.size != 1:
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}")
    v = float(arr.reshape(()))
    if positive and not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    if nonnegative and not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def as_int(name: str, value: Any, *, minimum: int = 1) -> int:
    """``value`` as a Python ``int >= minimum`` (an ``int`` or numpy integer; no bools).

    Parameters
    ----------
    name
        Argument name used in the error message.
    value
        An ``int`` or ``numpy.integer``; floats (even integral ones) and bools are refused.
    minimum
        Smallest accepted value.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        If ``value`` is not an integer or is smaller than ``minimum``.
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def as_seed(name: str, value: Any) -> int | None:
    """``value`` as a seed: ``None`` or a Python ``int >= 0`` (numpy integers accepted).

    Raises
    ------
    ValueError
        For a negative integer, a bool, a float or anything else.
    """
    if value is None:
        return None
    return as_int(name, value, minimum=0)


def as_state_space(
    A: Any, B: Any, names: tuple[str, str] = ("A", "B")
) -> tuple[FloatArray, FloatArray]:
    """The pair ``(A, B)`` of ``x+ = A x + B u``: ``A`` finite square ``(n, n)``, ``B`` ``(n, m)``.

    A 1-D ``B`` of length ``n`` is read as the single input column.

    Parameters
    ----------
    A, B
        Array-likes.
    names
        Argument names used in the error messages (e.g. ``("A0", "B0")``).

    Raises
    ------
    NonNumericError
        If either is not numeric.
    ValueError
        If ``A`` is not a finite square matrix, or ``B`` is not a finite matrix with as
        many rows as ``A``.
    """
    a_name, b_name = names
    Am = as_matrix(a_name, A, square=True)
    n = Am.shape[0]
    Bm = as_array(b_name, B)
    if Bm.ndim == 1 and Bm.size == n:
        Bm = Bm[:, None]
    Bm = as_matrix(b_name, Bm)
    if Bm.shape[0] != n:
        raise ValueError(f"{b_name} must have {n} rows (as {a_name}), got shape {Bm.shape}")
    return Am, Bm


def as_spd(
    name: str, value: Any, size: int | None = None, *, semidefinite: bool = False
) -> FloatArray:
    """``value`` as a symmetric positive (semi)definite matrix (symmetrised).

    An asymmetry ``max|M - M'| <= SYM_RTOL max|M|`` is accepted and removed
    (``(M + M') / 2`` is returned); the smallest eigenvalue must exceed
    ``PD_RTOL max|M|`` (or, with ``semidefinite``, be at least ``-PSD_RTOL max|M|``).

    Parameters
    ----------
    name
        Argument name used in the error messages.
    value
        Square array-like.
    size
        Required number of rows (and columns); ``None`` accepts any.
    semidefinite
        Accept positive semidefinite matrices.

    Returns
    -------
    numpy.ndarray
        A new symmetric float64 array of shape ``(size, size)``.

    Raises
    ------
    NonNumericError
        If ``value`` is not numeric.
    ValueError
        If it is not a finite square matrix of the right size, not symmetric, or not
        positive (semi)definite.
    """
    arr = as_matrix(name, value, None if size is None else (size, size), square=True)
    scale = float(np.abs(arr).max()) if arr.size else 0.0
    asym = float(np.abs(arr - arr.T).max()) if arr.size else 0.0
    if asym > SYM_RTOL * scale:
        raise ValueError(f"{name} must be symmetric (max |M - M'| = {asym:.3g})")
    arr = 0.5 * (arr + arr.T)
    lam = float(np.linalg.eigvalsh(arr)[0]) if arr.size else 0.0
    if semidefinite:
        if lam < -PSD_RTOL * scale:
            raise ValueError(
                f"{name} must be positive semidefinite (smallest eigenvalue {lam:.3g})"
            )
    elif lam <= PD_RTOL * scale:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {lam:.3g})")
    return arr


def as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    """A ``numpy.random.Generator`` from a generator (returned as is), an int seed or ``None``.

    Raises
    ------
    TypeError
        For anything else (including bools).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, int | np.integer) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise TypeError(f"rng must be a numpy Generator, an int seed or None, got {type(rng).__name__}")


def read_only(value: Any, *, copy: bool = True) -> FloatArray:
    """``value`` as a ``float64`` array with the write flag cleared.

    Immutable values of the library (polytopes, ellipsoids, zonotopes, estimator states,
    estimates) store their arrays through this function, so that a caller can read but
    not modify them in place.

    Parameters
    ----------
    value
        Array-like; no shape or finiteness check (validate it first).
    copy
        Freeze a copy (default). ``copy=False`` freezes ``value`` itself when it already
        is a ``float64`` ndarray (for an array the caller has just built and owns), and
        still copies anything else.

    Returns
    -------
    numpy.ndarray
        A read-only ``float64`` array.
    """
    if copy or not (isinstance(value, np.ndarray) and value.dtype == np.float64):
        arr = np.array(value, dtype=float)
    else:
        arr = value
    arr.setflags(write=False)
    return arr
