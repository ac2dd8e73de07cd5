"""Discretisation of continuous-time models ``xdot = f_c(x, u, ...)`` into CasADi Functions.

Inside:

* :func:`discretise_rk4` -- explicit 4th-order Runge--Kutta with ``n_substeps`` equal
  substeps over the sampling period ``dt`` (for the Ch.5 quadrotor / camera model);
* :func:`discretise_euler` -- forward Euler, ``x+ = x + dt f_c(x, u)`` (the discrete
  AGV model of Sec. 6.2 is the Euler forward approximation of (6.2));
* :func:`zero_order_hold` -- the exact discretisation ``(e^{A dt}, int_0^dt e^{A s} ds B)``
  of a continuous-time linear model;
* :func:`as_casadi_function` -- wrap a Python callable of CasADi symbols as a Function.

The discrete Function has the same inputs as the continuous one (state first; inputs
and parameters after it, held constant over the period) and one output, ``x+``. It is
symbolic, so it can be embedded in an NLP, and callable with numbers.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg as sla

__all__ = ["as_casadi_function", "discretise_euler", "discretise_rk4", "zero_order_hold"]


def _to_sx_column(out: Any, name: str) -> Any:
    if isinstance(out, list | tuple):
        out = ca.vertcat(*out)
    return out


def as_casadi_function(
    fun: Callable[..., Any] | ca.Function,
    sizes: Sequence[int] | None = None,
    name: str = "f",
    input_names: Sequence[str] | None = None,
) -> ca.Function:
    """A :class:`casadi.Function` from ``fun``.

    Parameters
    ----------
    fun
        A ``casadi.Function`` (returned unchanged after checking it has one output) or a
        Python callable of CasADi symbols (``fun(x, u, ...)`` returning an expression or
        a list of scalar expressions).
    sizes
        Lengths of the callable's arguments (required for a callable), e.g.
        ``(n_x, n_u)``.
    name, input_names
        Names of the Function and of its inputs.
    """
    if isinstance(fun, ca.Function):
        if fun.n_out() < 1:
            raise ValueError(f"casadi Function {fun.name()} has no output")
        return fun
    if not callable(fun):
        raise TypeError(f"fun must be callable or a casadi.Function, got {type(fun).__name__}")
    if sizes is None or len(sizes) < 1:
        raise ValueError("sizes (the argument lengths) are required for a Python callable")
    sizes = [int(s) for s in sizes]
    if any(s < 0 for s in sizes):
        raise ValueError(f"sizes must be non-negative, got {sizes}")
    names = list(input_names) if input_names is not None else [f"i{j}" for j in range(len(sizes))]
    if len(names) != len(sizes):
        raise ValueError("input_names and sizes must have equal lengths")
    last_err: Exception | None = None
    for Sym in (ca.SX, ca.MX):
        args: list[Any] = [Sym.sym(nm, s) for nm, s in zip(names, sizes, strict=True)]
        try:
            out = _to_sx_column(fun(*args), name)
            return ca.Function(name, args, [out], names, ["out"])
        except Exception as err:  # noqa: BLE001 - SX can fail where MX works
            last_err = err
    raise TypeError(f"could not build a casadi Function from {name}: {last_err}")


def _prepare(
    f_cont: Callable[..., Any] | ca.Function, dt: float, n_substeps: int, sizes: Any
) -> tuple[ca.Function, list[Any], float]:
    if not (isinstance(dt, int | float) and dt > 0 and dt < float("inf")):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    if isinstance(n_substeps, bool) or not isinstance(n_substeps, int) or n_substeps < 1:
        raise ValueError(f"n_substeps must be an integer >= 1, got {n_substeps!r}")
    F = as_casadi_function(f_cont, sizes, name="f_cont")
    if F.n_out() != 1:
        raise ValueError(f"f_cont must have one output (xdot), got {F.n_out()}")
    n_x = F.size1_in(0)
    if F.size2_in(0) != 1 or F.size_out(0) != (n_x, 1):
        raise ValueError(
            f"f_cont must map a column state of length {n_x} to xdot of the same length, "
            f"got output shape {F.size_out(0)}"
        )
    args = [ca.MX.sym(F.name_in(j), F.sparsity_in(j)) for j in range(F.n_in())]
    return F, args, float(dt) / n_substeps


def discretise_rk4(
    f_cont: Callable[..., Any] | ca.Function,
    dt: float,
    n_substeps: int = 1,
    sizes: Sequence[int] | None = None,
    name: str = "F_rk4",
) -> ca.Function:
    """Explicit RK4 discretisation ``x+ = Phi_dt(x, u, ...)`` of ``xdot = f_c(x, u, ...)``.

    Each of the ``n_substeps`` substeps of length ``h = dt / n_substeps`` is
    ``x + h/6 (k1 + 2 k2 + 2 k3 + k4)`` with the classical stages; inputs after the
    state are held constant (zero-order hold).
    """
    F, args, h = _prepare(f_cont, dt, n_substeps, sizes)
    x, rest = args[0], args[1:]
    for _ in range(n_substeps):
        k1 = F(x, *rest)
        k2 = F(x + h / 2 * k1, *rest)
        k3 = F(x + h / 2 * k2, *rest)
        k4 = F(x + h * k3, *rest)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    names = [F.name_in(j) for j in range(F.n_in())]
    return ca.Function(name, args, [x], names, ["x_next"])


def discretise_euler(
    f_cont: Callable[..., Any] | ca.Function,
    dt: float,
    n_substeps: int = 1,
    sizes: Sequence[int] | None = None,
    name: str = "F_euler",
) -> ca.Function:
    """Forward-Euler discretisation ``x+ = x + h f_c(x, u, ...)`` (``n_substeps`` times)."""
    F, args, h = _prepare(f_cont, dt, n_substeps, sizes)
    x, rest = args[0], args[1:]
    for _ in range(n_substeps):
        x = x + h * F(x, *rest)
    names = [F.name_in(j) for j in range(F.n_in())]
    return ca.Function(name, args, [x], names, ["x_next"])


def zero_order_hold(A: Any, B: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``xdot = A x + B u``.

    ``A_d = e^{A dt}`` and ``B_d = int_0^dt e^{A s} ds B``, both read off the matrix
    exponential of ``[[A, B], [0, 0]] dt`` (the same construction as
    :func:`scipy.signal.cont2discrete` with ``method="zoh"``).

    Raises
    ------
    ValueError
        For a non-positive or non-finite ``dt`` or matrices of the wrong shapes.
    """
    from ampc._validation import as_scalar, as_state_space

    Am, Bm = as_state_space(A, B)
    h = as_scalar("dt", dt, positive=True)
    n, m = Bm.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = Am * h, Bm * h
    E = sla.expm(M)
    return E[:n, :n], E[:n, n:]
