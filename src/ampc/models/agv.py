"""Differential-drive autonomous ground vehicle (AGV) of Chapter 6.

Contents
--------
* Kinematics: :func:`midpoint_kinematics` (6.1), :func:`head_point_kinematics` (6.2) and
  the nominal Euler model :func:`euler_step` (6.7).
* Tracking error in the local frame: :func:`rotation` (Psi of Sec. 6.2.2),
  :func:`tracking_error` (6.4), :func:`position_error` (f_p of Sec. 6.2.2),
  :func:`input_error` and :func:`error_dynamics` (6.8), :func:`error_state_matrix`
  (A(omega) of (6.8)) and the terminal control law :func:`terminal_control_law` (6.13).
* The reference trajectory (6.3): :class:`PathReference` and the lemniscate of Sec. 6.5,
  :func:`lemniscate_reference`.
* The perturbed plant (6.6): :class:`AGVPlant`, and the regression model of Sec. 6.3.1
  for the unknown head-point distance ``r``: :func:`agv_regression`.
* The error trajectories of a closed loop (for the indexes of Sec. 6.5):
  :func:`closed_loop_errors`.

Every kinematic function works on numpy input (returns an ``(n,)`` array, or a matrix for
:func:`rotation`) and on CasADi ``SX``/``MX``/``DM`` input (returns a column expression),
so that a controller can build its NLP from the very same functions.

Sign conventions (the thesis has typos here; the consistent versions are used)
------------------------------------------------------------------------------
* Sec. 6.2.2 prints ``p_e = Psi(theta) (p_h - p_s)``, but (6.4) defines
  ``eta_e = R(theta) (eta_s - eta)`` and the error dynamics (6.5)/(6.8) hold only for
  ``p_e = Psi(theta) (p_s - p_h)``: differentiating it along (6.2) and (6.3) gives
  ``d/dt Psi (p_s - p_h) = omega [y_e, -x_e] + v_s [cos th_e, sin th_e] - [v, r omega]``,
  which is (6.5). With the printed sign every term of (6.5) flips. We use (6.4).
* (6.13) prints ``tau_f = D_r (K p_e + D_v)``. Substituted into (6.8) that gives
  ``u_e = -K p_e`` and ``p_e+ = (A(omega) - delta K) p_e``, whereas the proof of Lemma 6.2
  (and condition (6.18b), and the Sec. 6.5 gain ``K = -0.4449 I``, which makes
  ``A + delta K`` contractive) needs ``p_e+ = (A(omega) + delta K) p_e``, i.e.
  ``u_e = K p_e``. The consistent law is ``tau_f = D_r (D_v - K p_e)``.
* Sec. 6.5 prints ``theta_s = atan2(xdot_s, ydot_s)``; (6.3) with (6.1) requires
  ``xdot_s = v_s cos theta_s``, ``ydot_s = v_s sin theta_s``, i.e.
  ``theta_s = atan2(ydot_s, xdot_s)``. We use the latter.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import minimize_scalar

from ampc._validation import as_array, as_int, as_matrix, as_scalar, as_seed, as_vector
from ampc.models.base import Plant, seed_rule

__all__ = [
    "AGVPlant",
    "PathReference",
    "trigonometric_path",
    "agv_regression",
    "closed_loop_errors",
    "error_dynamics",
    "error_state_matrix",
    "euler_step",
    "head_point_kinematics",
    "input_error",
    "lemniscate_reference",
    "midpoint_kinematics",
    "position_error",
    "rotation",
    "terminal_control_law",
    "tracking_error",
]

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)
DISTURBANCE_KINDS = ("uniform_disc", "boundary", "none")


# ----------------------------------------------------------------------------- helpers
def _is_symbolic(*args: Any) -> bool:
    """True when any argument is a CasADi matrix (then the casadi code path is used)."""
    return any(isinstance(a, _CASADI_TYPES) for a in args)


def _num_vec(x: Any, n: int, name: str) -> np.ndarray:
    """Argument ``x`` as a finite float array of shape ``(n,)`` (``(n, 1)`` accepted)."""
    a = as_array(name, x)
    if a.shape in ((n, 1), (1, n)):
        a = a.reshape(n)
    return as_vector(name, a, n)


def _sym_vec(x: Any, n: int, name: str) -> Any:
    """Argument ``x`` for the casadi path: a column casadi expression or a numeric array."""
    if isinstance(x, _CASADI_TYPES):
        if x.numel() != n or (x.size1() != n and x.size2() != n):
            raise ValueError(f"{name} must have {n} elements, got shape {x.shape}")
        return ca.reshape(x, n, 1)
    return _num_vec(x, n, name)


def _sym_scalar(x: Any, name: str) -> Any:
    if isinstance(x, _CASADI_TYPES):
        if x.numel() != 1:
            raise ValueError(f"{name} must be a scalar, got shape {x.shape}")
        return x
    return as_scalar(name, x)


def _prepare(symbolic: bool, specs: list[tuple[Any, int, str]]) -> list[Any]:
    """Validate the arguments; ``n == 0`` marks a scalar."""
    out = []
    for x, n, name in specs:
        if symbolic:
            out.append(_sym_scalar(x, name) if n == 0 else _sym_vec(x, n, name))
        else:
            out.append(as_scalar(name, x) if n == 0 else _num_vec(x, n, name))
    return out


def _pack(symbolic: bool, entries: list[Any]) -> Any:
    return ca.vertcat(*entries) if symbolic else np.array(entries, dtype=float)


# ----------------------------------------------------------------------------- kinematics
def midpoint_kinematics(eta_o: Any, u: Any) -> Any:
    """Kinematics of the wheel-axis midpoint, eq. (6.1).

    Parameters
    ----------
    eta_o
        Midpoint state ``[x_o, y_o, theta]``, shape ``(3,)``.
    u
        Input ``[v, omega]`` (linear and angular velocity), shape ``(2,)``.

    Returns
    -------
    ``f_o(eta_o, u) = [v cos theta, v sin theta, omega]``: an ``(3,)`` array, or a 3x1
    casadi expression for casadi input.
    """
    sym = _is_symbolic(eta_o, u)
    eta_o, u = _prepare(sym, [(eta_o, 3, "eta_o"), (u, 2, "u")])
    m = ca if sym else np
    th = eta_o[2]
    return _pack(sym, [u[0] * m.cos(th), u[0] * m.sin(th), u[1]])


def head_point_kinematics(eta: Any, u: Any, r: Any) -> Any:
    """Kinematics of the head point at distance ``r`` ahead of the midpoint, eq. (6.2).

    Parameters
    ----------
    eta
        Head-point state ``[x, y, theta]``, shape ``(3,)``.
    u
        Input ``[v, omega]``, shape ``(2,)``.
    r
        Distance between the wheel-axis midpoint and the head point.

    Returns
    -------
    ``f_h(eta, u, r) = [v cos th - r omega sin th, v sin th + r omega cos th, omega]``.
    """
    sym = _is_symbolic(eta, u, r)
    eta, u, r = _prepare(sym, [(eta, 3, "eta"), (u, 2, "u"), (r, 0, "r")])
    m = ca if sym else np
    c, s = m.cos(eta[2]), m.sin(eta[2])
    v, w = u[0], u[1]
    return _pack(sym, [v * c - r * w * s, v * s + r * w * c, w])


def euler_step(eta: Any, u: Any, r: Any, dt: Any) -> Any:
    """Nominal discrete-time model ``f(eta, u, r) = eta + delta f_h(eta, u, r)``, eq. (6.7).

    The perturbed plant (6.6) adds ``d(k)``; see :class:`AGVPlant`.
    """
    sym = _is_symbolic(eta, u, r, dt)
    eta_v, dt_v = _prepare(sym, [(eta, 3, "eta"), (dt, 0, "dt")])
    if not sym:
        as_scalar("dt", dt_v, positive=True)
    return eta_v + dt_v * head_point_kinematics(eta_v, u, r)


# ----------------------------------------------------------------------------- error state
def rotation(theta: Any) -> Any:
    """Rotation into the vehicle frame, ``Psi(theta) = [[c, s], [-s, c]]`` (Sec. 6.2.2).

    Returns a ``(2, 2)`` array, or a 2x2 casadi matrix for casadi input.
    """
    sym = _is_symbolic(theta)
    (theta,) = _prepare(sym, [(theta, 0, "theta")])
    if sym:
        c, s = ca.cos(theta), ca.sin(theta)
        return ca.vertcat(ca.horzcat(c, s), ca.horzcat(-s, c))
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, s], [-s, c]])


def tracking_error(eta: Any, eta_s: Any) -> Any:
    """Tracking error in the local frame ``eta_e = [x_e, y_e, theta_e]``, eq. (6.4).

    ``eta_e = diag(Psi(theta), 1) (eta_s - eta)``; ``theta_e = theta_s - theta`` is not
    wrapped (the reference heading of :class:`PathReference` is continuous).
    """
    sym = _is_symbolic(eta, eta_s)
    eta, eta_s = _prepare(sym, [(eta, 3, "eta"), (eta_s, 3, "eta_s")])
    m = ca if sym else np
    c, s = m.cos(eta[2]), m.sin(eta[2])
    dx, dy = eta_s[0] - eta[0], eta_s[1] - eta[1]
    return _pack(sym, [c * dx + s * dy, -s * dx + c * dy, eta_s[2] - eta[2]])


def position_error(eta: Any, eta_s: Any) -> Any:
    """Position error ``p_e = f_p(eta, eta_s) = Psi(theta) (p_s - p_h)`` (Sec. 6.2.2).

    The sign follows (6.4) (the one for which (6.5) and (6.8) hold), not the printed
    ``Psi(theta)(p_h - p_s)`` of Sec. 6.2.2; see the module docstring.
    """
    e = tracking_error(eta, eta_s)
    return e[0:2] if _is_symbolic(e) else e[:2]


def error_state_matrix(omega: Any, dt: Any) -> Any:
    """``A(omega) = [[1, delta omega], [-delta omega, 1]]`` of eq. (6.8)."""
    sym = _is_symbolic(omega, dt)
    omega, dt = _prepare(sym, [(omega, 0, "omega"), (dt, 0, "dt")])
    if sym:
        return ca.vertcat(ca.horzcat(1, dt * omega), ca.horzcat(-dt * omega, 1))
    as_scalar("dt", dt, positive=True)
    return np.array([[1.0, dt * omega], [-dt * omega, 1.0]])


def input_error(u: Any, u_s: Any, theta_e: Any, r: Any) -> Any:
    """Input error ``u_e = [v_s cos theta_e - v, v_s sin theta_e - r omega]`` of eq. (6.8)."""
    sym = _is_symbolic(u, u_s, theta_e, r)
    u, u_s, theta_e, r = _prepare(
        sym, [(u, 2, "u"), (u_s, 2, "u_s"), (theta_e, 0, "theta_e"), (r, 0, "r")]
    )
    m = ca if sym else np
    return _pack(
        sym, [u_s[0] * m.cos(theta_e) - u[0], u_s[0] * m.sin(theta_e) - r * u[1]]
    )


def error_dynamics(p_e: Any, u: Any, u_s: Any, theta_e: Any, r: Any, dt: Any) -> Any:
    """Discrete-time position-error dynamics ``A(omega) p_e + delta u_e``, eq. (6.8).

    Parameters
    ----------
    p_e
        Position error ``[x_e, y_e]``, shape ``(2,)``.
    u
        Applied input ``[v, omega]``.
    u_s
        Reference input ``[v_s, omega_s]``.
    theta_e
        Heading error ``theta_s - theta``.
    r
        Head-point distance used by the model (``r*`` or the estimate ``r_hat``).
    dt
        Sampling period ``delta > 0``.
    """
    sym = _is_symbolic(p_e, u, u_s, theta_e, r, dt)
    p_e, u, dt = _prepare(sym, [(p_e, 2, "p_e"), (u, 2, "u"), (dt, 0, "dt")])
    ue = input_error(u, u_s, theta_e, r)
    a = error_state_matrix(u[1], dt)
    return ca.mtimes(a, p_e) + dt * ue if sym else a @ p_e + dt * ue


def terminal_control_law(p_e: Any, theta_e: Any, u_s: Any, r_hat: Any, K: Any) -> Any:
    """Terminal control law ``tau_f = D_r (D_v - K p_e)``, eq. (6.13) (sign corrected).

    ``D_r = diag(1, 1/r_hat)`` and ``D_v = [v_s cos theta_e, v_s sin theta_e]``. With this
    law the input error of (6.8) is ``u_e = K p_e`` (for ``r = r_hat``), so that
    ``p_e+ = (A(omega) + delta K) p_e`` as used in the proof of Lemma 6.2; the printed
    ``D_r (K p_e + D_v)`` would give ``A(omega) - delta K`` (module docstring).

    Parameters
    ----------
    p_e
        Position error, shape ``(2,)``.
    theta_e
        Heading error.
    u_s
        Reference input ``[v_s, omega_s]`` (only ``v_s`` enters).
    r_hat
        Parameter estimate, ``> 0`` (``R_0`` lies in the positive reals, Sec. 6.3.1).
    K
        Feedback gain, shape ``(2, 2)``.

    Returns
    -------
    The input ``[v, omega]``.
    """
    sym = _is_symbolic(p_e, theta_e, u_s, r_hat, K)
    p_e, theta_e, u_s, r_hat = _prepare(
        sym, [(p_e, 2, "p_e"), (theta_e, 0, "theta_e"), (u_s, 2, "u_s"), (r_hat, 0, "r_hat")]
    )
    k_mat: ca.SX | ca.MX | ca.DM | np.ndarray
    if isinstance(K, _CASADI_TYPES):
        if K.shape != (2, 2):
            raise ValueError(f"K must have shape (2, 2), got {K.shape}")
        k_mat = K
    else:
        k_mat = as_matrix("K", K, (2, 2))
    if not sym:
        as_scalar("r_hat", r_hat, positive=True)
    m = ca if sym else np
    kp = ca.mtimes(k_mat, p_e) if sym else k_mat @ p_e
    dv0 = u_s[0] * m.cos(theta_e)
    dv1 = u_s[0] * m.sin(theta_e)
    return _pack(sym, [dv0 - kp[0], (dv1 - kp[1]) / r_hat])


# ----------------------------------------------------------------------------- reference
def _lemniscate_path(t: Any) -> tuple[Any, Any]:
    """The Sec. 6.5 path ``x_s = sin(0.05 t)``, ``y_s = sin(0.1 t)`` (casadi-compatible)."""
    return ca.sin(0.05 * t), ca.sin(0.1 * t)


#: Halvings of the heading table's step allowed where the heading turns fast, and the
#: table's size limit (a path that needs more is nearly singular: v_s close to 0).
_MAX_REFINEMENTS = 20
_MAX_TABLE_POINTS = 2_000_000
#: Sampling instants evaluated at once by :meth:`PathReference.window`.
_WINDOW_CHUNK = 512


@dataclass(frozen=True)
class PathReference:
    """Reference trajectory satisfying the midpoint kinematics, eq. (6.3).

    The path is given as a python function ``path(t) -> (x_s(t), y_s(t))`` written with
    CasADi operations (``ca.sin``, ``ca.cos``, ...): it is called once on an ``SX``
    symbol and the first and second time derivatives come from CasADi's algorithmic
    differentiation. From them

    * ``v_s = sqrt(xdot_s^2 + ydot_s^2)``,
    * ``omega_s = (xdot_s yddot_s - ydot_s xddot_s) / v_s^2``,
    * ``theta_s = atan2(ydot_s, xdot_s) + 2 pi n(t)``, with the integer ``n(t)`` chosen so
      that ``theta_s`` is continuous in ``t`` starting from the principal value at
      ``t = 0`` (the thesis prints ``atan2(xdot_s, ydot_s)``, inconsistent with (6.3)).

    The branch ``n(t)`` is read off a cached, lazily extended table of the unwrapped
    heading on a grid of step ``grid_step``, halved locally wherever the unwrapped step
    disagrees with the integral of ``omega_s`` (fast turns), so any ``t``
    can be queried in any order and always gets the same, continuous value. Times are
    ``t >= 0``.

    Attributes
    ----------
    path
        ``t -> (x_s, y_s)`` on a CasADi ``SX`` scalar.
    grid_step
        Initial step of the unwrapping table (seconds); refined locally (up to 2^20
        times finer) where the heading turns faster than the step resolves.
    name
        Label for logs.
    """

    path: Callable[[Any], tuple[Any, Any]]
    grid_step: float = 0.01
    name: str = "path"
    _fun: Any = field(init=False, repr=False, compare=False)
    _table: dict[str, np.ndarray] = field(init=False, repr=False, compare=False)
    _samples: dict[float, tuple[int, np.ndarray, np.ndarray]] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        if not callable(self.path):
            raise TypeError("path must be callable: t -> (x_s(t), y_s(t))")
        as_scalar("grid_step", self.grid_step, positive=True)
        t = ca.SX.sym("t")
        try:
            xs, ys = self.path(t)
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise TypeError(
                "path must accept a casadi SX scalar and return (x_s, y_s); "
                f"calling it failed with {exc!r}"
            ) from exc
        xs, ys = ca.SX(xs), ca.SX(ys)
        if xs.numel() != 1 or ys.numel() != 1:
            raise ValueError("path(t) must return two scalars (x_s, y_s)")
        xd, yd = ca.jacobian(xs, t), ca.jacobian(ys, t)
        xdd, ydd = ca.jacobian(xd, t), ca.jacobian(yd, t)
        fun = ca.Function("path_derivatives", [t], [ca.vertcat(xs, ys, xd, yd, xdd, ydd)])
        object.__setattr__(self, "_fun", fun)
        object.__setattr__(self, "_table", {"t": np.zeros(0), "theta": np.zeros(0)})
        object.__setattr__(self, "_samples", {})

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # The CasADi function is rebuilt from the path on unpickling (Dask workers).
        return (type(self), (self.path, self.grid_step, self.name))

    # -- evaluation ------------------------------------------------------------------
    def _times(self, t: Any) -> tuple[np.ndarray, bool]:
        a = np.asarray(t, dtype=float)
        scalar = a.ndim == 0
        a = a.reshape(-1)
        if a.size == 0:
            raise ValueError("t must not be empty")
        if not np.all(np.isfinite(a)):
            raise ValueError("t must be finite")
        if np.any(a < 0):
            raise ValueError(f"t must be >= 0 (the reference starts at t = 0), got {a.min()}")
        return a, scalar

    def _derivatives(self, t: np.ndarray) -> np.ndarray:
        """Rows x_s, y_s, xdot, ydot, xddot, yddot at the times ``t`` (shape (6, N))."""
        return np.asarray(self._fun(t[None, :]), dtype=float).reshape(6, t.size)

    def _speed_and_heading(self, der: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
        xd, yd, xdd, ydd = der[2], der[3], der[4], der[5]
        v2 = xd**2 + yd**2
        bad = ~(v2 > 0)
        if np.any(bad):
            raise ValueError(
                f"reference speed v_s = 0 at t = {t[bad][0]:.6g}: heading theta_s and "
                "omega_s are undefined there; choose a regular path"
            )
        v = np.sqrt(v2)
        w = (xd * ydd - yd * xdd) / v2
        return v, w, np.arctan2(yd, xd)

    def _extend_table(self, t_max: float) -> None:
        """Grow the table of the unwrapped heading to ``t_max`` (locally refined grid)."""
        tab = self._table
        if tab["t"].size and tab["t"][-1] >= t_max:
            return
        h = float(self.grid_step)
        n_old = tab["t"].size
        # grow geometrically so repeated window calls trigger few extensions
        t_new_end = max(t_max, 2.0 * tab["t"][-1] if n_old else t_max, 10.0)
        n_new = int(np.ceil(t_new_end / h)) + 1
        grid = np.arange(n_new) * h
        for _ in range(_MAX_REFINEMENTS + 1):
            der = self._derivatives(grid)
            _, w, a = self._speed_and_heading(der, grid)
            theta = np.unwrap(a)
            # np.unwrap assumes |heading change| < pi per grid step: check each step against
            # the integral of omega_s and halve the steps where they disagree (fast turns).
            dtheta = np.diff(theta)
            expected = 0.5 * np.diff(grid) * (w[1:] + w[:-1])
            bad = np.abs(dtheta - expected) > np.pi / 4
            if not np.any(bad):
                break
            if grid.size + np.count_nonzero(bad) > _MAX_TABLE_POINTS:
                break
            grid = np.union1d(grid, 0.5 * (grid[:-1][bad] + grid[1:][bad]))
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(
                f"the reference heading cannot be resolved near t = {grid[i]:.6g} within "
                f"{_MAX_REFINEMENTS} halvings of the {h} s step and {_MAX_TABLE_POINTS} table "
                "points (|omega_s| too large): the path is nearly singular there"
            )
        tab["t"], tab["theta"] = grid, theta

    def _heading(self, t: np.ndarray, principal: np.ndarray) -> np.ndarray:
        self._extend_table(float(t.max()))
        ref = np.interp(t, self._table["t"], self._table["theta"])
        return principal + 2.0 * np.pi * np.round((ref - principal) / (2.0 * np.pi))

    def _evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        der = self._derivatives(t)
        v, w, a = self._speed_and_heading(der, t)
        theta = self._heading(t, a)
        return np.column_stack([der[0], der[1], theta]), np.column_stack([v, w])

    def state(self, t: Any) -> np.ndarray:
        """Reference state ``eta_s(t) = [x_s, y_s, theta_s]`` of (6.3).

        Scalar ``t`` gives shape ``(3,)``, a 1-D array of times gives ``(N, 3)``.
        """
        ts, scalar = self._times(t)
        eta, _ = self._evaluate(ts)
        return eta[0] if scalar else eta

    def input(self, t: Any) -> np.ndarray:
        """Reference input ``u_s(t) = [v_s, omega_s]`` of (6.3); shape ``(2,)`` or ``(N, 2)``."""
        ts, scalar = self._times(t)
        _, u = self._evaluate(ts)
        return u[0] if scalar else u

    def window(self, k: int, T: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference over a prediction window: ``t = (k, ..., k + T) delta``.

        Returns
        -------
        eta_s
            Shape ``(T + 1, 3)``.
        u_s
            Shape ``(T + 1, 2)``.
        """
        k = as_int("k", k, minimum=0)
        T = as_int("T", T, minimum=0)
        dt = as_scalar("dt", dt, positive=True)
        # An MPC asks for k, k+1, ... in turn: evaluate the sampled reference in chunks of
        # _WINDOW_CHUNK instants (one CasADi call) and serve windows from the chunk.
        k, T = int(k), int(T)
        chunk = self._samples.get(dt)
        if chunk is None or not (chunk[0] <= k and k + T < chunk[0] + chunk[1].shape[0]):
            ts = (k + np.arange(max(T + 1, _WINDOW_CHUNK))) * dt
            chunk = (k, *self._evaluate(ts))
            self._samples[dt] = chunk
        i = k - chunk[0]
        return chunk[1][i : i + T + 1].copy(), chunk[2][i : i + T + 1].copy()

    def max_speed(self, t_end: float) -> float:
        """``max_{0 <= t <= t_end} v_s(t)`` (the bound on ``v_s`` used in Lemma 6.2).

        Sampled on the ``grid_step`` grid, then each of the largest local maxima is refined
        by a bounded scalar search, so the result is the maximum to solver precision
        unless a peak is narrower than ``grid_step``.
        """
        t_end = as_scalar("t_end", t_end, nonnegative=True)
        h = float(self.grid_step)
        grid = np.linspace(0.0, t_end, max(int(np.ceil(t_end / h)) + 1, 2))
        v, _, _ = self._speed_and_heading(self._derivatives(grid), grid)
        best = float(v.max())
        if grid.size < 3:
            return best
        # candidate peaks: interior local maxima and the end points, largest first
        interior = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:])) + 1
        cand = sorted(interior, key=lambda i: -v[i])[:8]

        def neg_speed(s: float) -> float:
            d = self._derivatives(np.array([s]))
            return -float(np.hypot(d[2, 0], d[3, 0]))

        for i in cand:
            res = minimize_scalar(
                neg_speed,
                bounds=(grid[i - 1], grid[i + 1]),
                method="bounded",
                options={"xatol": 1e-12},
            )
            best = max(best, -float(res.fun))
        return best


def lemniscate_reference(grid_step: float = 0.01) -> PathReference:
    """The lemniscate of Sec. 6.5: ``x_s = sin(0.05 t)``, ``y_s = sin(0.1 t)``."""
    return PathReference(_lemniscate_path, grid_step=grid_step, name="lemniscate")


# ----------------------------------------------------------------------------- plant
class AGVPlant(Plant):
    """Perturbed AGV kinematics ``eta+ = eta + delta f_h(eta, u, r*) + d``, eq. (6.6).

    Only the position is disturbed (Sec. 6.2.2): ``d = [d_x, d_y, 0]`` with
    ``||d|| <= d_check`` (Assumption 6.1).

    Parameters
    ----------
    r_star
        True head-point distance ``r* > 0``.
    dt
        Sampling period ``delta > 0``.
    disturbance_bound
        ``d_check >= 0``.
    disturbance
        ``"uniform_disc"`` (uniform in the disc of radius ``d_check``), ``"boundary"``
        (uniform angle on the circle of radius ``d_check``: the worst-case magnitude) or
        ``"none"``.
    seed
        Seed of the disturbance generator; the same seed gives the same sequence.

    Attributes
    ----------
    last_disturbance
        The ``d(k)`` added by the latest :meth:`step` (``None`` before the first).
    """

    n_x = 3
    n_u = 2

    def __init__(
        self,
        r_star: float,
        dt: float = 0.1,
        disturbance_bound: float = 0.004,
        disturbance: str = "uniform_disc",
        seed: int | None = None,
    ) -> None:
        self.r_star = as_scalar("r_star", r_star, positive=True)
        self.dt = as_scalar("dt", dt, positive=True)
        bound = as_scalar("disturbance_bound", disturbance_bound, nonnegative=True)
        self.disturbance_bound = bound
        if disturbance not in DISTURBANCE_KINDS:
            raise ValueError(
                f"disturbance must be one of {DISTURBANCE_KINDS}, got {disturbance!r}"
            )
        self.disturbance = disturbance
        self.seed = as_seed("seed", seed)
        self.last_disturbance: np.ndarray | None = None
        self._rng = np.random.default_rng(self.seed)

    def reset(self, seed: int | None = None) -> None:
        """Re-seed the disturbance generator (``None``: the construction seed, ``seed_rule``)."""
        self._rng = np.random.default_rng(seed_rule(seed, self.seed))
        self.last_disturbance = None

    def sample_disturbance(self) -> np.ndarray:
        """Draw the next ``d(k) = [d_x, d_y, 0]``."""
        if self.disturbance == "none" or self.disturbance_bound == 0.0:
            return np.zeros(3)
        phi = self._rng.uniform(0.0, 2.0 * np.pi)
        if self.disturbance == "uniform_disc":
            # sqrt makes the radius area-uniform in the disc
            rho = self.disturbance_bound * np.sqrt(self._rng.uniform())
        else:
            rho = self.disturbance_bound
        return np.array([rho * np.cos(phi), rho * np.sin(phi), 0.0])

    def step(self, x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        """``eta(k+1) = f(eta(k), u(k), r*) + d(k)``, eq. (6.6)."""
        eta = _num_vec(x, 3, "x")
        uu = _num_vec(u, 2, "u")
        d = self.sample_disturbance()
        self.last_disturbance = d
        return euler_step(eta, uu, self.r_star, self.dt) + d

    def true_parameter(self, k: int) -> np.ndarray:
        """``[r*]`` (constant)."""
        return np.array([self.r_star])

    def applied_disturbance(self, k: int) -> np.ndarray | None:
        """``d(k) = [d_x, d_y, 0]`` of the latest :meth:`step` (``None`` before it)."""
        return None if self.last_disturbance is None else self.last_disturbance.copy()


def agv_regression(
    eta_prev: np.ndarray, u_prev: np.ndarray, eta: np.ndarray, dt: float
) -> tuple[float, np.ndarray]:
    """Regression model of Sec. 6.3.1: ``h(k+1) = g(k) r* + d_y(k)``.

    From the ``y`` row of (6.6),
    ``y(k+1) = y(k) + delta (v(k) sin theta(k) + r omega(k) cos theta(k)) + d_y(k)``, so

    * ``h(k+1) = y(k+1) - y(k) - delta v(k) sin theta(k)``,
    * ``g(k) = delta omega(k) cos theta(k)``

    (the thesis writes ``h(k)`` with ``k - 1`` indices, the same relation shifted).

    Parameters
    ----------
    eta_prev
        ``eta(k)``.
    u_prev
        ``u(k)``, the input applied between the two measurements.
    eta
        ``eta(k+1)``.
    dt
        Sampling period ``delta``.

    Returns
    -------
    h
        Scalar measurement ``h(k+1)``.
    g
        Regressor, shape ``(1,)``.
    """
    e0 = _num_vec(eta_prev, 3, "eta_prev")
    u0 = _num_vec(u_prev, 2, "u_prev")
    e1 = _num_vec(eta, 3, "eta")
    dt = as_scalar("dt", dt, positive=True)
    h = e1[1] - e0[1] - dt * u0[0] * np.sin(e0[2])
    g = dt * u0[1] * np.cos(e0[2])
    return float(h), np.array([g])


def closed_loop_errors(
    reference: PathReference, states: Any, inputs: Any, dt: float, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """Position and input errors of a closed loop against ``reference`` (Sec. 6.5).

    ``p_e(i) = f_p(eta(i), eta_s(i delta))`` (:func:`position_error`) for the ``M + 1``
    states and ``u_e(i)`` of (6.8) (:func:`input_error`, with ``theta_e = theta_s -
    theta`` and the head-point distance ``r``) for the ``M`` applied inputs; the
    performance indexes ``J_p``, ``MSE_x``, ``MSE_u`` of Sec. 6.5 are sums of their
    squares.

    Parameters
    ----------
    reference
        The reference trajectory.
    states
        ``(M + 1, 3)`` states ``eta(0..M)`` (e.g. ``SimulationResult.state``).
    inputs
        ``(M, 2)`` applied inputs ``u(0..M-1)``.
    dt
        Sampling period ``delta``.
    r
        The head-point distance of ``u_e`` (the true ``r*`` for the indexes of Sec. 6.5).

    Returns
    -------
    p_e
        Shape ``(M + 1, 2)``.
    u_e
        Shape ``(M, 2)``.
    """
    if not isinstance(reference, PathReference):
        raise TypeError(f"reference must be a PathReference, got {type(reference).__name__}")
    X = as_matrix("states", as_array("states", states))
    U = as_matrix("inputs", as_array("inputs", inputs))
    if X.shape[1] != 3 or U.shape[1] != 2 or X.shape[0] != U.shape[0] + 1:
        raise ValueError(
            f"states must have shape (M + 1, 3) and inputs (M, 2), got {X.shape} and {U.shape}"
        )
    dt = as_scalar("dt", dt, positive=True)
    r = as_scalar("r", r, positive=True)
    t = np.arange(X.shape[0]) * dt
    eta_s, u_s = reference.state(t), reference.input(t)
    p_e = np.array([position_error(X[i], eta_s[i]) for i in range(X.shape[0])])
    u_e = np.array([input_error(U[i], u_s[i], eta_s[i, 2] - X[i, 2], r)
                    for i in range(U.shape[0])]).reshape(U.shape[0], 2)
    return p_e, u_e


def trigonometric_path(points: np.ndarray, period: float) -> Any:
    """A closed path through waypoints for :class:`PathReference`, eq. (6.3).

    The trigonometric interpolant through ``points`` (shape ``(n, 2)``) at the times
    ``t = i period / n``, as ``t -> (x_s(t), y_s(t))`` written with CasADi operations
    (smooth and periodic, so (6.3)'s derivatives exist everywhere).

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        Waypoints, visited in order, ``n >= 2``, finite.
    period : float
        Time of one lap, > 0.
    """
    pts = as_matrix("points", points, (None, 2))
    if pts.shape[0] < 2:
        raise ValueError(f"points: expected at least 2 waypoints, got {pts.shape[0]}")
    period = as_scalar("period", period, positive=True)
    n = pts.shape[0]
    c = np.fft.fft(pts, axis=0) / n           # pts[j] = sum_k c[k] e^{2 pi i k j / n}
    terms = [(0, 1.0)] + [(k, 2.0) for k in range(1, (n + 1) // 2)]
    if n % 2 == 0:
        terms.append((n // 2, 1.0))           # the Nyquist term, real on the grid

    def path(t: Any) -> tuple[Any, Any]:
        xy: list[Any] = [0.0, 0.0]
        for k, weight in terms:
            w = 2 * np.pi * k / period
            for d in range(2):
                xy[d] = xy[d] + weight * (c[k, d].real * ca.cos(w * t)
                                          - c[k, d].imag * ca.sin(w * t))
        return xy[0], xy[1]

    return path
