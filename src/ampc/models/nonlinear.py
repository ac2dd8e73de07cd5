"""Nonlinear systems affine in the uncertainty, eq. (2.13), and their plants.

Inside:

* :class:`AffineNonlinearSystem` -- ``x+ = f(x, u) + g(x, u) v + d`` (eq. (2.13)), with
  ``f`` and ``g`` given as CasADi Functions or Python callables of CasADi symbols;
  numeric evaluation and the CasADi Functions ``f_fun``, ``g_fun``, ``F_fun``;
* :class:`NonlinearPlant` -- a :class:`~ampc.models.base.Plant` with the true
  parameter sequence ``v_k`` and a seeded disturbance ``d_k``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ampc._validation import as_int, as_matrix, as_state_space, as_vector
from ampc.models.discretisation import as_casadi_function
from ampc.models.linear import SequencePlant
from ampc.models.naming import Variables

__all__ = ["AffineNonlinearSystem", "NonlinearPlant"]


def _check_fun(F: ca.Function, name: str, n_x: int, n_u: int, out: tuple[int, int]) -> None:
    if F.n_in() != 2:
        raise ValueError(f"{name} must take (x, u), got {F.n_in()} inputs")
    if F.size_in(0) != (n_x, 1) or F.size_in(1) != (n_u, 1):
        raise ValueError(
            f"{name} inputs must be x ({n_x}x1) and u ({n_u}x1), "
            f"got {F.size_in(0)} and {F.size_in(1)}"
        )
    if F.size_out(0) != out and not (out[1] == 0 and F.numel_out(0) == 0):
        raise ValueError(f"{name} output must have shape {out}, got {F.size_out(0)}")


@dataclass(frozen=True)
class AffineNonlinearSystem:
    """``x+ = f(x, u) + g(x, u) v + d``, eq. (2.13).

    Parameters
    ----------
    f
        ``f(x, u) -> (n_x,)``: a ``casadi.Function`` of ``(x, u)`` or a Python callable
        of CasADi symbols.
    g
        ``g(x, u) -> (n_x, n_v)`` likewise, or ``None`` when ``n_v == 0``.
    n_x, n_u, n_v
        Dimensions of state, input and parametric uncertainty.
    state_names, input_names, parameter_names
        Names of ``x``, ``u`` and ``v`` (identifiers, unique; default ``x1.., u1..,
        theta1..``); they label errors, plots and result columns.
    units
        ``{name: unit}`` for any declared name (and ``"time"``).
    h
        Output map ``y = h(x, u)`` recorded by the closed loop: a ``casadi.Function`` of
        ``(x, u)`` or a Python callable of CasADi symbols (``None``: no output).
    output_names
        Names of the outputs (default ``y1..``).

    Attributes
    ----------
    f_fun, g_fun
        The CasADi Functions of ``f`` and ``g`` (``g_fun`` returns ``n_x x n_v``).
    F_fun
        ``F(x, u, v, d) = f(x, u) + g(x, u) v + d`` as a CasADi Function.
    h_fun
        The CasADi Function of ``h`` (``None`` without an output map).
    variables
        The validated :class:`~ampc.models.naming.Variables`.
    """

    f: Callable[..., Any] | ca.Function
    g: Callable[..., Any] | ca.Function | None
    n_x: int
    n_u: int
    n_v: int = 0
    state_names: Sequence[str] | None = field(default=None, compare=False)
    input_names: Sequence[str] | None = field(default=None, compare=False)
    parameter_names: Sequence[str] | None = field(default=None, compare=False)
    units: Mapping[str, str] | None = field(default=None, compare=False)
    h: Callable[..., Any] | ca.Function | None = field(default=None, compare=False, repr=False)
    output_names: Sequence[str] | None = field(default=None, compare=False)
    f_fun: ca.Function = field(init=False, repr=False, compare=False)
    g_fun: ca.Function = field(init=False, repr=False, compare=False)
    F_fun: ca.Function = field(init=False, repr=False, compare=False)
    h_fun: ca.Function | None = field(init=False, repr=False, compare=False)
    variables: Variables = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for nm in ("n_x", "n_u", "n_v"):
            as_int(nm, getattr(self, nm), minimum=0)
        n_x, n_u, n_v = int(self.n_x), int(self.n_u), int(self.n_v)
        if n_x < 1 or n_u < 1:
            raise ValueError(f"n_x and n_u must be >= 1, got {n_x}, {n_u}")
        f_fun = as_casadi_function(self.f, (n_x, n_u), "f", ("x", "u"))
        _check_fun(f_fun, "f", n_x, n_u, (n_x, 1))
        x, u = ca.SX.sym("x", n_x), ca.SX.sym("u", n_u)
        if self.g is None:
            if n_v != 0:
                raise ValueError(f"g is required when n_v = {n_v} > 0")
            g_fun = ca.Function("g", [x, u], [ca.SX(n_x, 0)], ["x", "u"], ["out"])
        else:
            g_fun = as_casadi_function(self.g, (n_x, n_u), "g", ("x", "u"))
            _check_fun(g_fun, "g", n_x, n_u, (n_x, n_v))
        xm, um = ca.MX.sym("x", n_x), ca.MX.sym("u", n_u)
        vm, dm = ca.MX.sym("v", n_v), ca.MX.sym("d", n_x)
        nxt = f_fun(xm, um) + dm
        if n_v:
            nxt = nxt + ca.mtimes(g_fun(xm, um), vm)
        F_fun = ca.Function("F", [xm, um, vm, dm], [nxt], ["x", "u", "v", "d"], ["x_next"])
        object.__setattr__(self, "n_x", n_x)
        object.__setattr__(self, "n_u", n_u)
        object.__setattr__(self, "n_v", n_v)
        object.__setattr__(self, "f_fun", f_fun)
        object.__setattr__(self, "g_fun", g_fun)
        object.__setattr__(self, "F_fun", F_fun)
        h_fun = None
        if self.h is not None:
            h_fun = as_casadi_function(self.h, (n_x, n_u), "h", ("x", "u"))
            _check_fun(h_fun, "h", n_x, n_u, (h_fun.size1_out(0), 1))
        object.__setattr__(self, "h_fun", h_fun)
        object.__setattr__(self, "variables", Variables.build(
            n_x, n_u, n_v, 0 if h_fun is None else int(h_fun.size1_out(0)),
            state_names=self.state_names, input_names=self.input_names,
            parameter_names=self.parameter_names, output_names=self.output_names,
            units=self.units))

    def __getstate__(self) -> dict[str, Any]:
        # Python callables of f, g, h may be lambdas; their CasADi Functions carry
        # everything the system needs and pickle by serialisation.
        state = dict(self.__dict__)
        for key, fun in (("f", "f_fun"), ("g", "g_fun"), ("h", "h_fun")):
            if state[key] is not None:
                state[key] = state[fun]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    @property
    def n_y(self) -> int:
        """Output dimension (0 without an output map)."""
        return 0 if self.h_fun is None else int(self.h_fun.size1_out(0))

    def output(self, x: Any, u: Any) -> np.ndarray | None:
        """Numeric ``y = h(x, u)`` (``None`` without an output map)."""
        if self.h_fun is None:
            return None
        return np.asarray(self.h_fun(
            as_vector("x", x, self.n_x, allow_scalar=True),
            as_vector("u", u, self.n_u, allow_scalar=True),
        ), dtype=float).reshape(-1)

    @classmethod
    def from_linear(
        cls, A: Any, B: Any, G: Any = None
    ) -> AffineNonlinearSystem:
        """The linear system ``x+ = A x + B u + G v + d`` in the form (2.13)."""
        Am, Bm = as_state_space(A, B)
        n_x = Am.shape[0]
        Gm = None if G is None else as_matrix("G", G)
        if Gm is not None and Gm.shape[0] != n_x:
            raise ValueError(f"G must have {n_x} rows, got {Gm.shape}")
        n_v = 0 if Gm is None else Gm.shape[1]
        Ad, Bd = ca.DM(Am), ca.DM(Bm)
        x, u = ca.SX.sym("x", n_x), ca.SX.sym("u", Bm.shape[1])
        f = ca.Function("f", [x, u], [ca.mtimes(Ad, x) + ca.mtimes(Bd, u)], ["x", "u"], ["out"])
        g = None if Gm is None else ca.Function(
            "g", [x, u], [ca.DM(Gm) + 0 * x[0]], ["x", "u"], ["out"])
        return cls(f, g, n_x, Bm.shape[1], n_v)

    def eval_f(self, x: Any, u: Any) -> np.ndarray:
        """Numeric ``f(x, u)``, shape ``(n_x,)``."""
        return np.asarray(
            self.f_fun(
                as_vector("x", x, self.n_x, allow_scalar=True),
                as_vector("u", u, self.n_u, allow_scalar=True),
            )
        ).reshape(self.n_x)

    def eval_g(self, x: Any, u: Any) -> np.ndarray:
        """Numeric ``g(x, u)``, shape ``(n_x, n_v)``."""
        if self.n_v == 0:
            return np.zeros((self.n_x, 0))
        return np.asarray(
            self.g_fun(
                as_vector("x", x, self.n_x, allow_scalar=True),
                as_vector("u", u, self.n_u, allow_scalar=True),
            )
        ).reshape(self.n_x, self.n_v)

    def step(self, x: Any, u: Any, v: Any = None, d: Any = None) -> np.ndarray:
        """Numeric ``f(x, u) + g(x, u) v + d`` (``v``, ``d`` default to zero)."""
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        uv = as_vector("u", u, self.n_u, allow_scalar=True)
        out = self.eval_f(xv, uv)
        if self.n_v:
            vv = np.zeros(self.n_v) if v is None else as_vector("v", v, self.n_v, allow_scalar=True)
            out = out + self.eval_g(xv, uv) @ vv
        elif v is not None and np.size(v) != 0:
            raise ValueError("v must be empty for a system with n_v = 0")
        if d is not None:
            out = out + as_vector("d", d, self.n_x, allow_scalar=True)
        return out


class NonlinearPlant(SequencePlant):
    """True plant ``x_{k+1} = f(x_k, u_k) + g(x_k, u_k) v_k + d_k`` (eq. (2.13)).

    Parameters
    ----------
    system
        The :class:`AffineNonlinearSystem`.
    v_true
        Constant ``v*``, a ``(T, n_v)`` sequence or a seeded generator
        (``sample(k, rng)`` / ``sequence(steps, rng)``, e.g. a drifting parameter with
        rate bound ``delta_bar``). Required when ``n_v > 0``.
    disturbance
        ``None``, a ``(T, n_x)`` array or a generator of ``d_k``.
    dt
        Sampling period reported to the engine.
    seed
        Construction seed: ``reset(None)`` re-seeds with it
        (:func:`~ampc.models.base.seed_rule`); ``None`` draws fresh entropy.
    """

    def __init__(
        self,
        system: AffineNonlinearSystem,
        v_true: Any = None,
        disturbance: Any = None,
        dt: float = 1.0,
        seed: int | None = None,
    ) -> None:
        if not isinstance(system, AffineNonlinearSystem):
            raise TypeError("system must be an AffineNonlinearSystem")
        self.system = system
        self._init_sequences(
            "v_true", v_true, system.n_v, disturbance, system.n_x, system.n_u, dt, seed
        )

    def step(self, x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        """``f(x, u) + g(x, u) v_k + d_k``."""
        return self.system.step(x, u, self._parameter(k), self.disturbance(k))
