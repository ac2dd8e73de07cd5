"""Nominal MPC, the standard problem (2.12) of Sec. 2.3.2, for linear and nonlinear models.

Inside:

* :class:`LinearMPC` -- (2.12) for ``x+ = A x + B u`` with polytopic state, input,
  mixed and terminal constraints and a quadratic cost, as a sparse
  :class:`~ampc.control.ocp.ParametricQP` in the stacked ``(x, u)`` variables, built
  once; each step only the initial-state bounds (parameter ``"x0"``) are updated in
  place; :meth:`LinearMPC.update_model` overwrites the model entries (parameter
  ``"model"``, same sparsity) for the adaptive variants;
* :class:`NonlinearMPC` -- (2.12) for ``x+ = F(x, u)`` (an
  :class:`~ampc.models.AffineNonlinearSystem` with the nominal / estimated parameter,
  or a CasADi Function), multiple shooting, a :class:`~ampc.control.ocp.ParametricNLP`
  built once (IPOPT, or the fast SQP path with optional JIT), regulation or tracking of
  a time-varying reference, warm-started from the shifted previous primal-dual solution;
* :func:`dare_terminal` (terminal cost and gain from the discrete algebraic Riccati
  equation); :func:`halfspaces` (re-exported from :mod:`ampc.control.ocp.constraints`).

Both controllers name their arguments alike: ``state_constraints``,
``input_constraints``, ``terminal_set`` (a polytope), ``terminal_cost`` (the weight of
``l_f``), ``terminal_gain`` (``K`` of the fallback terminal law). Failed solves are never
applied silently: the declared fallback of :class:`~ampc.control.ocp.FallbackPolicy`
(shifted previous plan, then the terminal law, clipped to the input box), reported with
:attr:`SolveStatus.FALLBACK`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ampc._validation import as_array, as_int, as_matrix, as_scalar, as_state_space, as_vector
from ampc.control.base import ControlAction, Controller, SolveInfo
from ampc.control.ocp import (
    DEFAULT_QP_SOLVER,
    QP_SOLVERS,
    FallbackPolicy,
    ParametricNLP,
    ParametricQP,
    box_of,
    halfspaces,
    is_box,
    shift_stages,
    solve_info,
)
from ampc.control.ocp.nlp import default_options
from ampc.control.ocp.solve_policy import USABLE
from ampc.estimation.base import ParameterEstimate

__all__ = ["LinearMPC", "NonlinearMPC", "Reference", "dare_terminal", "halfspaces",
           "steady_state_targets"]


# ---------------------------------------------------------------------------- helpers


def _mat(
    name: str, M: Any, shape: tuple[int, int] | None = None, *, square: bool = False
) -> np.ndarray:
    """``M`` as a finite matrix; a scalar or a 1-D array is read as one row (``atleast_2d``)."""
    return as_matrix(name, np.atleast_2d(as_array(name, M)), shape, square=square)


def _state_space(A: Any, B: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` checked by :func:`~ampc._validation.as_state_space`; a scalar ``A`` is the
    ``1 x 1`` matrix and a scalar or 1-D ``B`` the single input column."""
    return as_state_space(np.atleast_2d(as_array("A", A)), np.atleast_1d(as_array("B", B)))


def _rows_violated(H: np.ndarray, h: np.ndarray, v: np.ndarray, tol: float) -> np.ndarray:
    return np.flatnonzero(H @ v > h + tol)


def steady_state_targets(
    A: np.ndarray, B: np.ndarray, setpoint: Any, tracked: Any = None, mpc: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state targets ``(X_s, U_s)`` of the setpoint rows ``r_k``.

    ``x_s = A x_s + B u_s`` and ``C_r x_s = r`` (``C_r = tracked``, default the identity),
    solved by the pseudo-inverse of ``[[A - I, B], [C_r, 0]]`` (the least-norm
    ``(x_s, u_s)`` when several exist). With ``mpc`` (a :class:`LinearMPC` under
    construction) each target is checked against its constraints, and the terminal set
    shifted to it against the state and input constraints under ``u_s + K (x - x_s)``.

    Raises
    ------
    ValueError
        A row ``r`` with no steady state (unreachable), a target outside the
        constraints, or a shifted terminal set that leaves them; the message names the
        row and the reason.
    """
    n_x, n_u = B.shape
    Cr = (np.eye(n_x) if tracked is None else
          as_matrix("tracked", np.atleast_2d(as_array("tracked", tracked)), (None, n_x)))
    R = np.atleast_2d(as_array("setpoint", setpoint))
    if R.shape[1] != Cr.shape[0]:
        raise ValueError(f"setpoint must have {Cr.shape[0]} entries per row (rows of tracked), "
                         f"got shape {np.shape(setpoint)}")
    M = np.block([[A - np.eye(n_x), B], [Cr, np.zeros((Cr.shape[0], n_u))]])
    rhs = np.hstack([np.zeros((R.shape[0], n_x)), R])
    Z = rhs @ np.linalg.pinv(M).T
    residual = np.linalg.norm(Z @ M.T - rhs, axis=1)
    tol = 1e-8 * (1.0 + np.linalg.norm(R, axis=1))
    for bad_row in np.flatnonzero(residual > tol):
        raise ValueError(
            f"setpoint row {bad_row} ({R[bad_row].tolist()}) is unreachable: no steady state "
            f"x_s = A x_s + B u_s has C_r x_s = r (least-squares residual "
            f"{residual[bad_row]:.3g}); track fewer or other quantities"
        )
    X_s, U_s = Z[:, :n_x], Z[:, n_x:]
    if mpc is None:
        return X_s, U_s
    checks = [("state constraint", mpc.state_hs, X_s), ("input constraint", mpc.input_hs, U_s)]
    for k in range(R.shape[0]):
        for what, hs, V in checks:
            if hs is not None and (bad := _rows_violated(hs[0], hs[1], V[k], 1e-9)).size:
                raise ValueError(
                    f"setpoint row {k} ({R[k].tolist()}) is not admissible: its steady state "
                    f"x_s = {X_s[k].round(6).tolist()}, u_s = {U_s[k].round(6).tolist()} "
                    f"violates the {what} row {int(bad[0])}"
                )
        if mpc.mixed is not None:
            F, G = mpc.mixed
            if np.any(F @ X_s[k] + G @ U_s[k] > 1.0 + 1e-9):
                raise ValueError(f"setpoint row {k} ({R[k].tolist()}) is not admissible: its "
                                 "steady state violates the mixed constraints F x + G u <= 1")
    if mpc.terminal_hs is not None:
        _check_shifted_terminal_set(mpc, X_s, U_s)
    return X_s, U_s


def _check_shifted_terminal_set(mpc: Any, X_s: np.ndarray, U_s: np.ndarray) -> None:
    """``x_s + X_f`` inside ``X`` and ``u_s + K X_f`` inside ``U`` for every target."""
    from scipy.optimize import linprog

    Hf, hf = mpc.terminal_hs
    checks = []  # (what, rows on the target, rows on e in X_f, bound, targets)
    if mpc.state_hs is not None:
        H, h = mpc.state_hs
        checks.append(("state", H, H, h, X_s))
    if mpc.input_hs is not None:
        G, g = mpc.input_hs
        checks.append(("input", G, G @ mpc.K, g, U_s))
    for what, H_target, H_e, h, V in checks:
        worst = np.empty(H_e.shape[0])  # max over e in X_f of each row of H_e e
        for i, c in enumerate(H_e):
            res = linprog(-c, A_ub=Hf, b_ub=hf, bounds=[(None, None)] * Hf.shape[1],
                          method="highs")
            worst[i] = -res.fun if res.status == 0 else np.inf
        margin = V @ H_target.T + worst - h
        bad = np.argwhere(margin > 1e-9)
        if bad.size:
            k, i = (int(v) for v in bad[0])
            raise ValueError(
                f"terminal_set shifted to the target of setpoint row {k} leaves the {what} "
                f"constraints (row {i}, by {margin[k, i]:.3g}): give a smaller terminal set "
                "or none"
            )


def dare_terminal(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Terminal weight ``P`` (DARE solution) and LQR gain ``K`` (``u = K x``).

    ``P = A'PA - A'PB (R + B'PB)^{-1} B'PA + Q``; ``K = -(R + B'PB)^{-1} B'PA``.
    """
    P = sla.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return 0.5 * (P + P.T), K


def _common_args(Q: Any, R: Any, N: Any, n_x: int, n_u: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Validated stage weights (``Q`` PSD, ``R`` PD, symmetrised) and horizon."""
    Qm = _mat("Q", Q, square=True)
    Rm = _mat("R", R, square=True)
    N = as_int("N", N)
    if Qm.shape != (n_x, n_x):
        raise ValueError(f"Q must have shape ({n_x}, {n_x}), got {Qm.shape}")
    if Rm.shape != (n_u, n_u):
        raise ValueError(f"R must have shape ({n_u}, {n_u}), got {Rm.shape}")
    if np.min(np.linalg.eigvalsh(0.5 * (Qm + Qm.T))) < -1e-12:
        raise ValueError("Q must be positive semidefinite")
    if np.min(np.linalg.eigvalsh(0.5 * (Rm + Rm.T))) <= 0:
        raise ValueError("R must be positive definite")
    return 0.5 * (Qm + Qm.T), 0.5 * (Rm + Rm.T), int(N)


# ------------------------------------------------------------------------- linear MPC


class LinearMPC(Controller):
    """Nominal linear MPC, problem (2.12) with ``f(x, u) = A x + B u``.

    ``min sum_{l<N} (x_l'Q x_l + u_l'R u_l) + x_N'P x_N`` subject to the dynamics (2.12b),
    ``x_l in X``, ``u_l in U``, ``F x_l + G u_l <= 1`` for ``l = 0..N-1`` (2.12c),
    ``x_N in X_f`` (2.12d) and ``x_0 = x_k`` (2.12e).

    Parameters
    ----------
    A, B
        Prediction model.
    Q, R
        Stage weights (``Q`` PSD, ``R`` PD).
    N
        Horizon.
    state_constraints, input_constraints, terminal_set
        ``(H, h)`` pairs or objects with ``.A``/``.b`` (or boxes), see :func:`halfspaces`.
    terminal_cost
        ``P``; default: the DARE solution of :func:`dare_terminal`.
    mixed_constraints
        ``(F, G)`` of ``F x + G u <= 1`` (3.2), optional.
    terminal_gain
        ``K`` of the fallback terminal law ``u = K x``; default: the LQR gain.
    solver
        QP backend, one of :data:`~ampc.control.ocp.QP_SOLVERS`.
    residual_tol
        Largest primal residual of a solution reported optimal.
    settings
        Backend settings (over the layer's tight defaults).
    name
        Name in tables.
    setpoint
        Tracking: the value ``r`` of ``C_r x`` to reach, a constant ``(n_r,)`` or a
        reference trajectory ``(T, n_r)`` (row ``k`` at step ``k``, the last row held
        beyond ``T``). Each ``r`` gives the steady-state target ``(x_s, u_s)`` with
        ``x_s = A x_s + B u_s``, ``C_r x_s = r`` (the least-norm one when it is not unique),
        and the MPC penalises ``x_l - x_s``, ``u_l - u_s`` at stage ``l`` (target of
        ``r_{k+l}``), the terminal set shifted to ``x_s`` and the terminal law
        ``u = u_s + K (x - x_s)``. ``None``: regulation to the origin, (2.12) itself.
    tracked
        ``C_r`` of the tracked quantity (default the identity: ``setpoint`` is a state).

    Raises
    ------
    ValueError
        Besides wrong shapes: a ``setpoint`` with no steady state (``r`` unreachable:
        ``C_r x_s = r`` has no solution with ``x_s = A x_s + B u_s``), one whose target
        violates a constraint, or a terminal set that, shifted to a target, leaves the
        constraints (each refused naming the reason and the reference row).

    Notes
    -----
    Variables ``z = [x_0, ..., x_N, u_0, ..., u_{N-1}]``; the QP minimises
    ``0.5 z'Hz + q'z`` with ``H = 2 blkdiag(Q, ..., Q, P, R, ..., R)`` and ``q`` the
    target's linear term (zero in regulation), so its objective value plus the target's
    constant is the MPC cost ``J_N`` itself.
    """

    def __init__(
        self,
        A: Any,
        B: Any,
        Q: Any,
        R: Any,
        N: int,
        state_constraints: Any = None,
        input_constraints: Any = None,
        terminal_set: Any = None,
        terminal_cost: Any = None,
        *,
        mixed_constraints: tuple[Any, Any] | None = None,
        terminal_gain: Any = None,
        solver: str = DEFAULT_QP_SOLVER,
        residual_tol: float = 1e-7,
        settings: dict[str, Any] | None = None,
        name: str = "MPC",
        setpoint: Any = None,
        tracked: Any = None,
    ) -> None:
        if solver not in QP_SOLVERS:
            raise ValueError(f"solver must be one of {QP_SOLVERS}, got {solver!r}")
        Am, Bm = _state_space(A, B)
        n_x, n_u = Bm.shape
        self.n_x, self.n_u, self.name = n_x, n_u, name
        self.Q, self.R, self.N = _common_args(Q, R, N, n_x, n_u)
        if terminal_cost is None or terminal_gain is None:
            P_dare, K_dare = dare_terminal(Am, Bm, self.Q, self.R)
        self.P = P_dare if terminal_cost is None else _mat("terminal_cost", terminal_cost,
                                                           (n_x, n_x))
        self.K = K_dare if terminal_gain is None else _mat("terminal_gain", terminal_gain,
                                                           (n_u, n_x))
        self.state_hs = halfspaces("state_constraints", state_constraints, n_x)
        self.input_hs = halfspaces("input_constraints", input_constraints, n_u)
        self.terminal_hs = halfspaces("terminal_set", terminal_set, n_x)
        self.mixed = None
        if mixed_constraints is not None:
            F, G = mixed_constraints
            Fm, Gm = _mat("mixed F", F), _mat("mixed G", G)
            if Fm.shape[1] != n_x or Gm.shape != (Fm.shape[0], n_u):
                raise ValueError(
                    f"mixed_constraints (F, G) must be (m, {n_x}) and (m, {n_u}), "
                    f"got {Fm.shape}, {Gm.shape}"
                )
            self.mixed = (Fm, Gm)
        self.targets = (None if setpoint is None else
                        steady_state_targets(Am, Bm, setpoint, tracked, self))
        self._target = (np.zeros(n_x), np.zeros(n_u))  # (x_s, u_s) of the terminal law
        self._fallback = FallbackPolicy(*box_of(self.input_hs, n_u), self._terminal_law)
        self.qp = self._build(Am, Bm, solver, residual_tol, settings)
        self.A_model, self.B_model = Am.copy(), Bm.copy()
        self._z: np.ndarray | None = None
        self._y: np.ndarray | None = None

    @classmethod
    def from_model(
        cls, model: Any, Q: Any, R: Any, N: int, *args: Any, dt: float | None = None,
        theta: Any = None, **kwargs: Any,
    ) -> LinearMPC:
        """A :class:`LinearMPC` on any linear model :func:`ampc.models.linear_system` reads.

        ``model`` is a :class:`~ampc.models.LinearParametricSystem`, a python-control
        ``StateSpace``/``TransferFunction`` or ``(A, B[, C, D])``; a continuous-time one is
        sampled with period ``dt`` by zero-order hold. A system with uncertain parameters
        predicts with ``A(theta), B(theta)`` (``theta`` required). The remaining arguments
        are those of the class.
        """
        from ampc.models import linear_system

        system = linear_system(model, dt)
        if system.n_theta and theta is None:
            raise ValueError(f"theta is required: the model has {system.n_theta} uncertain "
                             f"parameter(s) {', '.join(system.variables.parameters)}")
        t = None if not system.n_theta else theta
        return cls(system.A(t), system.B(t), Q, R, N, *args, **kwargs)

    # -- construction --------------------------------------------------------------
    def _build(
        self, A: np.ndarray, B: np.ndarray, solver: str, residual_tol: float,
        settings: dict[str, Any] | None,
    ) -> ParametricQP:
        n_x, n_u, N = self.n_x, self.n_u, self.N
        nX, nU = n_x * (N + 1), n_u * N
        H = sp.block_diag(
            [sp.kron(sp.eye(N), 2 * self.Q), 2 * self.P, sp.kron(sp.eye(N), 2 * self.R)],
            format="csc",
        )
        # Equality rows: x_{k+1} - A x_k - B u_k = 0 (k < N), then x_0 = x (bounds updated)
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        self._model_tags: list[tuple[str, int, int]] = []  # (kind, i, j) per model entry
        model_rc: list[tuple[int, int]] = []

        def add(r: int, c: int, v: float) -> None:
            rows.append(r)
            cols.append(c)
            vals.append(v)

        def add_model(r: int, c: int, kind: str, i: int, j: int, v: float) -> None:
            add(r, c, -v)  # structural even where the entry is zero now
            model_rc.append((r, c))
            self._model_tags.append((kind, i, j))

        for k in range(N):
            for i in range(n_x):
                r = k * n_x + i
                add(r, (k + 1) * n_x + i, 1.0)
                for j in range(n_x):
                    add_model(r, k * n_x + j, "A", i, j, A[i, j])
                for j in range(n_u):
                    add_model(r, nX + k * n_u + j, "B", i, j, B[i, j])
        r0 = N * n_x
        row_x0 = np.arange(r0, r0 + n_x)
        for i in range(n_x):
            add(r0 + i, i, 1.0)
        r0 += n_x
        lower: list[np.ndarray] = [np.zeros(N * n_x), np.zeros(n_x)]
        upper: list[np.ndarray] = [np.zeros(N * n_x), np.zeros(n_x)]

        def add_rows(blocks: list[tuple[np.ndarray, int]], h: np.ndarray) -> None:
            nonlocal r0
            for M, col0 in blocks:
                for i in range(M.shape[0]):
                    for j in np.flatnonzero(M[i]):
                        add(r0 + i, col0 + int(j), M[i, j])
            lower.append(np.full(h.size, -np.inf))
            upper.append(np.asarray(h, dtype=float))
            r0 += h.size

        for k in range(N):
            if self.state_hs is not None:
                add_rows([(self.state_hs[0], k * n_x)], self.state_hs[1])
            if self.input_hs is not None:
                add_rows([(self.input_hs[0], nX + k * n_u)], self.input_hs[1])
            if self.mixed is not None:
                F, G = self.mixed
                add_rows([(F, k * n_x), (G, nX + k * n_u)], np.ones(F.shape[0]))
        terminal_rows = np.arange(0)
        if self.terminal_hs is not None:
            terminal_rows = np.arange(r0, r0 + self.terminal_hs[1].size)
            add_rows([(self.terminal_hs[0], N * n_x)], self.terminal_hs[1])
        C = sp.csc_matrix((vals, (rows, cols)), shape=(r0, nX + nU))
        qp = ParametricQP(H, np.zeros(nX + nU), C, np.concatenate(lower),
                          np.concatenate(upper), solver=solver, residual_tol=residual_tol,
                          settings=settings, name=self.name)
        qp.add_parameter("x0", "bounds", row_x0)
        r_m, c_m = (np.array(a, dtype=int) for a in zip(*model_rc, strict=True))
        qp.add_parameter("model", "A", (r_m, c_m))
        if self.targets is not None:
            qp.add_parameter("target_cost", "q", np.arange(nX + nU))
            if terminal_rows.size:
                qp.add_parameter("terminal_shift", "u", terminal_rows)
        return qp

    # -- tracking ------------------------------------------------------------------
    def _terminal_law(self, x: np.ndarray) -> np.ndarray:
        """``u = u_s + K (x - x_s)`` (``u = K x`` in regulation)."""
        x_s, u_s = self._target
        return np.asarray(u_s + self.K @ (np.asarray(x, dtype=float) - x_s))

    def _set_target(self, k: int) -> float:
        """Put the targets of stages ``k..k+N`` into the QP; the cost's constant term."""
        assert self.targets is not None
        X_s, U_s = self.targets
        idx = np.minimum(np.arange(k, k + self.N + 1), X_s.shape[0] - 1)
        xs, us = X_s[idx], U_s[idx[:-1]]
        Qx = xs[:-1] @ self.Q
        Px = self.P @ xs[-1]
        Ru = us @ self.R
        self.qp.set_parameters(target_cost=np.concatenate(
            [-2.0 * Qx.ravel(), -2.0 * Px, -2.0 * Ru.ravel()]))
        if self.terminal_hs is not None:
            self.qp.set_parameters(terminal_shift=self.terminal_hs[1]
                                   + self.terminal_hs[0] @ xs[-1])
        self._target = (xs[0], us[0])
        return float(np.sum(Qx * xs[:-1]) + xs[-1] @ Px + np.sum(Ru * us))

    # -- interface -----------------------------------------------------------------
    def update_model(self, A: Any, B: Any) -> None:
        """Replace the prediction model's ``A``, ``B`` in place (same QP sparsity)."""
        Am, Bm = _state_space(A, B)
        if Bm.shape != (self.n_x, self.n_u):
            raise ValueError(
                f"A, B must have shapes ({self.n_x}, {self.n_x}), ({self.n_x}, {self.n_u}) "
                f"(as built), got {Am.shape}, {Bm.shape}"
            )
        values = [-(Am[i, j] if kind == "A" else Bm[i, j]) for kind, i, j in self._model_tags]
        self.qp.set_parameters(model=np.array(values))
        self.A_model, self.B_model = Am.copy(), Bm.copy()

    def reset(self, x0: np.ndarray) -> None:
        """Clear the warm start and the fallback plan."""
        as_vector("x0", x0, self.n_x, allow_scalar=True)
        self._z, self._y = None, None
        self._fallback.reset()

    def _shift(self, z: np.ndarray) -> np.ndarray:
        """Previous solution shifted by one step, closed by the terminal law."""
        n_x, n_u, N = self.n_x, self.n_u, self.N
        X = z[: n_x * (N + 1)].reshape(N + 1, n_x)
        U = z[n_x * (N + 1):].reshape(N, n_u)
        uN = self._terminal_law(X[-1])
        xN1 = self.A_model @ X[-1] + self.B_model @ uN
        return np.concatenate([X[1:].ravel(), xN1, U[1:].ravel(), uN])

    def solve(self, x: Any, k: int = 0) -> tuple[np.ndarray | None, SolveInfo]:
        """Solve (2.12) at ``x``: ``(U*, info)`` with ``U*`` ``(N, n_u)`` or ``None`` if failed.

        ``k`` is the step (it selects the reference rows when tracking a trajectory).
        """
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        t0 = time.perf_counter()
        constant = 0.0 if self.targets is None else self._set_target(int(k))
        self.qp.set_parameters(x0=xv)
        if self._z is not None:
            self.qp.warm_start(z=self._shift(self._z), y=self._y)
        sol = self.qp.solve()
        elapsed = time.perf_counter() - t0
        if sol.status not in USABLE:
            return None, solve_info(sol, solve_time=elapsed)
        self._z, self._y = sol.z, sol.y
        X = sol.z[: self.n_x * (self.N + 1)].reshape(self.N + 1, self.n_x)
        U = sol.z[self.n_x * (self.N + 1):].reshape(self.N, self.n_u)
        cost = None if self.targets is None else float(sol.objective) + constant
        return U, solve_info(sol, cost=cost, solve_time=elapsed,
                             extra={"x_pred": X, "u_pred": U})

    def act(
        self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
    ) -> ControlAction:
        """Solve (2.12) at ``x`` and return ``u_{0|k}`` (or the declared fallback)."""
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        U, info = self.solve(xv, k)
        return self._fallback.action(U, info, xv, k, self.name)


# ---------------------------------------------------------------------- nonlinear MPC

#: A reference: ``k -> (x_ref (N+1, n_x), u_ref (N, n_u))``, or an array of reference
#: states ``(T, n_x)`` (held at its last row beyond ``T``; ``u_ref = 0``).
Reference = Callable[[int], tuple[np.ndarray, np.ndarray]] | np.ndarray | None


class NonlinearMPC(Controller):
    """Nominal nonlinear MPC, problem (2.12), multiple shooting with CasADi.

    ``min sum_{l<N} ||x_l - r_l||_Q^2 + ||u_l - v_l||_R^2 + ||x_N - r_N||_P^2`` with the
    reference ``(r, v)`` (zero: regulation, (2.12) itself) subject to the model, the
    constraints (2.12c) at ``l = 0..N-1`` and the terminal set (2.12d) on ``x_N - r_N``.

    Parameters
    ----------
    model
        An :class:`~ampc.models.AffineNonlinearSystem` (predicting with
        ``f(x, u) + g(x, u) v_hat``, ``v_hat`` a run-time parameter: the estimator's
        ``theta_hat`` when an estimate is passed to :meth:`act`, else ``v_nominal``), or
        a ``casadi.Function`` ``F(x, u) -> x+`` (or ``F(x, u, p)`` with ``n_p = p``'s
        length and ``v_nominal`` its value).
    Q, R, N
        Stage weights and horizon.
    terminal_cost
        Terminal weight ``P`` of ``l_f(x) = x'Px``.
    state_constraints, input_constraints
        Constraints on ``x_l`` (``l = 0..N-1``) and ``u_l``: ``(H, h)``, polytope or box
        (see :func:`halfspaces`); box rows become variable bounds, the rest linear rows.
    terminal_level
        ``c`` of the ellipsoidal terminal set ``X_f = {x : x' P_f x <= c}`` (2.12d)
        (``None``: no terminal constraint).
    terminal_matrix
        ``P_f`` (default ``terminal_cost``).
    terminal_set
        Polyhedral terminal set, alternatively (or in addition).
    path_constraint
        ``casadi.Function`` ``h(x, u) <= 0`` imposed at ``l = 0..N-1``.
    terminal_gain
        ``K`` of the fallback terminal law ``u = v_0 + K (x - r_0)`` (default: ``v_0``).
    reference
        Time-varying reference (see :data:`Reference`); ``None``: regulation to 0.
    v_nominal
        Nominal parameter (default zero).
    solver
        ``"ipopt"`` (reference) or ``"sqp"`` (SQP + ``qrqp``, the fast path).
    jit
        Compile the NLP's functions to C when a compiler is present.
    tol, max_iter, feas_tol, options
        Solver tolerance and iteration limit, the violation accepted for an optimal
        result, extra ``nlpsol`` options.
    """

    def __init__(
        self,
        model: Any,
        Q: Any,
        R: Any,
        N: int,
        terminal_cost: Any = None,
        state_constraints: Any = None,
        input_constraints: Any = None,
        terminal_level: float | None = None,
        *,
        terminal_matrix: Any = None,
        terminal_set: Any = None,
        path_constraint: ca.Function | None = None,
        terminal_gain: Any = None,
        reference: Reference = None,
        v_nominal: Any = None,
        solver: str = "ipopt",
        jit: bool = False,
        tol: float = 1e-8,
        max_iter: int = 500,
        feas_tol: float = 1e-6,
        options: dict[str, Any] | None = None,
        name: str = "NMPC",
    ) -> None:
        if terminal_cost is None:
            raise TypeError("NonlinearMPC needs terminal_cost (the weight P of l_f)")
        F_fun, n_x, n_u, n_p = self._model_function(model)
        Qm, Rm, N = _common_args(Q, R, N, n_x, n_u)
        Pm = _mat("terminal_cost", terminal_cost, (n_x, n_x))
        self.n_x, self.n_u, self.n_p, self.N, self.name = n_x, n_u, n_p, N, name
        self.Q, self.R, self.P = Qm, Rm, Pm
        self.F = F_fun
        self.v_nominal = (
            np.zeros(n_p)
            if v_nominal is None
            else as_vector("v_nominal", v_nominal, n_p, allow_scalar=True)
        )
        x_hs = halfspaces("state_constraints", state_constraints, n_x)
        u_hs = halfspaces("input_constraints", input_constraints, n_u)
        f_hs = halfspaces("terminal_set", terminal_set, n_x)
        if terminal_level is not None:
            as_scalar("terminal_level", terminal_level, positive=True)
        Pf = Pm if terminal_matrix is None else _mat("terminal_matrix", terminal_matrix, (n_x, n_x))
        K = None if terminal_gain is None else _mat("terminal_gain", terminal_gain, (n_u, n_x))
        if path_constraint is not None:
            if not isinstance(path_constraint, ca.Function) or path_constraint.n_in() != 2:
                raise TypeError("path_constraint must be a casadi.Function h(x, u)")
        self.K = K
        #: solver tolerance, iteration limit and accepted violation (the exported SQP's)
        self.tol, self.max_iter, self.feas_tol = float(tol), int(max_iter), float(feas_tol)
        self.reference = self._check_reference(reference)
        self._fallback = FallbackPolicy(*box_of(u_hs, n_u))
        self._w_sizes = [(N + 1, n_x), (N, n_u)]
        self.nlp = self._build(F_fun, x_hs, u_hs, f_hs, Pf, terminal_level, path_constraint,
                               solver, jit, tol, max_iter, feas_tol, options)
        self._prev: dict[str, np.ndarray] | None = None

    def _check_reference(self, reference: Reference) -> Reference:
        if reference is None or callable(reference):
            return reference
        R = as_array("reference", reference)
        if R.ndim != 2 or R.shape[1] != self.n_x or R.shape[0] < 1:
            raise ValueError(f"reference must be (T, {self.n_x}) states or a callable, "
                             f"got shape {R.shape}")
        return R

    def _build(
        self, F_fun: ca.Function, x_hs: Any, u_hs: Any, f_hs: Any, Pf: np.ndarray,
        terminal_level: float | None, path_constraint: ca.Function | None, solver: str,
        jit: bool, tol: float, max_iter: int, feas_tol: float,
        options: dict[str, Any] | None,
    ) -> ParametricNLP:
        n_x, n_u, n_p, N = self.n_x, self.n_u, self.n_p, self.N
        X = ca.MX.sym("X", n_x, N + 1)
        U = ca.MX.sym("U", n_u, N)
        x0 = ca.MX.sym("x0", n_x)
        pv = ca.MX.sym("p", n_p)
        Xr = ca.MX.sym("x_ref", n_x, N + 1)
        Ur = ca.MX.sym("u_ref", n_u, N)
        Qd, Rd, Pd = ca.DM(self.Q), ca.DM(self.R), ca.DM(self.P)
        J: ca.MX | int = 0
        g_dyn, g_path = [X[:, 0] - x0], []
        for k in range(N):
            xk, uk = X[:, k], U[:, k]
            ex, eu = xk - Xr[:, k], uk - Ur[:, k]
            J = J + ca.bilin(Qd, ex, ex) + ca.bilin(Rd, eu, eu)
            xn = F_fun(xk, uk, pv) if n_p else F_fun(xk, uk)
            g_dyn.append(X[:, k + 1] - xn)
            row = []
            if x_hs is not None and not is_box(x_hs):
                row.append(ca.mtimes(ca.DM(x_hs[0]), xk) - ca.DM(x_hs[1]))
            if u_hs is not None and not is_box(u_hs):
                row.append(ca.mtimes(ca.DM(u_hs[0]), uk) - ca.DM(u_hs[1]))
            if path_constraint is not None:
                row.append(ca.vec(path_constraint(xk, uk)))
            g_path.append(ca.vertcat(*row) if row else ca.MX(0, 1))
        eN = X[:, N] - Xr[:, N]
        J = J + ca.bilin(Pd, eN, eN)
        g_term = []
        if terminal_level is not None:
            g_term.append(ca.bilin(ca.DM(Pf), eN, eN) - float(terminal_level))
        if f_hs is not None:
            g_term.append(ca.mtimes(ca.DM(f_hs[0]), eN) - ca.DM(f_hs[1]))
        n_path = int(g_path[0].numel()) if g_path else 0
        self._g_sizes = [(1, n_x), (N, n_x), (N, n_path)]
        g = ca.vertcat(*g_dyn, *g_path, *g_term)
        n_eq = n_x * (N + 1)
        n_in = int(g.numel()) - n_eq
        xlo, xhi = box_of(x_hs if is_box(x_hs) else None, n_x)
        ulo, uhi = box_of(u_hs if is_box(u_hs) else None, n_u)
        # x_N is bounded only by the terminal set, as in (2.12c)-(2.12d)
        lbX = np.hstack([np.tile(xlo[:, None], (1, N)), np.full((n_x, 1), -np.inf)])
        ubX = np.hstack([np.tile(xhi[:, None], (1, N)), np.full((n_x, 1), np.inf)])
        opts = default_options(solver, tol, max_iter)
        warm = None
        if solver == "ipopt":
            opts["ipopt.constr_viol_tol"] = min(1e-8, feas_tol)
            # IPOPT's warm-start settings are fixed at creation: a second solver
            warm = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4,
                    "ipopt.warm_start_bound_push": 1e-6,
                    "ipopt.warm_start_mult_bound_push": 1e-6}
        opts.update(options or {})
        return ParametricNLP(
            ca.vertcat(ca.vec(X), ca.vec(U)), J, g,
            {"x0": x0, "p": pv, "x_ref": Xr, "u_ref": Ur},
            lbw=np.concatenate([lbX.ravel(order="F"), np.tile(ulo, N)]),
            ubw=np.concatenate([ubX.ravel(order="F"), np.tile(uhi, N)]),
            lbg=np.concatenate([np.zeros(n_eq), np.full(n_in, -np.inf)]),
            ubg=np.zeros(n_eq + n_in), solver=solver, jit=jit, options=opts,
            warm_options=warm, feas_tol=feas_tol, name=self.name,
        )

    @staticmethod
    def _model_function(model: Any) -> tuple[ca.Function, int, int, int]:
        if isinstance(model, ca.Function):
            if model.n_in() not in (2, 3) or model.n_out() < 1:
                raise ValueError("a casadi model must be F(x, u) or F(x, u, p) -> x+")
            n_x, n_u = model.size1_in(0), model.size1_in(1)
            n_p = model.size1_in(2) if model.n_in() == 3 else 0
            if model.size_out(0) != (n_x, 1):
                raise ValueError(f"model output must be ({n_x}, 1), got {model.size_out(0)}")
            return model, n_x, n_u, n_p
        F_fun = getattr(model, "F_fun", None)
        if F_fun is None:
            raise TypeError("model must be an AffineNonlinearSystem or a casadi.Function")
        n_x, n_u, n_v = int(model.n_x), int(model.n_u), int(model.n_v)
        x, u, v = ca.MX.sym("x", n_x), ca.MX.sym("u", n_u), ca.MX.sym("v", n_v)
        out = F_fun(x, u, v, ca.DM.zeros(n_x))
        if n_v:
            return ca.Function("F_pred", [x, u, v], [out]), n_x, n_u, n_v
        return ca.Function("F_pred", [x, u], [out]), n_x, n_u, 0

    def reset(self, x0: np.ndarray) -> None:
        """Clear the warm start and the fallback plan."""
        as_vector("x0", x0, self.n_x, allow_scalar=True)
        self._prev = None
        self._fallback.reset()

    def reference_window(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(x_ref (N+1, n_x), u_ref (N, n_u))`` for the prediction made at instant ``k``."""
        N = self.N
        if self.reference is None:
            return np.zeros((N + 1, self.n_x)), np.zeros((N, self.n_u))
        if callable(self.reference):
            xr, ur = self.reference(k)
            xr = as_matrix("reference x_ref", np.atleast_2d(xr), (N + 1, self.n_x))
            ur = as_matrix("reference u_ref", np.atleast_2d(ur), (N, self.n_u))
            return xr, ur
        R = self.reference
        idx = np.minimum(np.arange(k, k + N + 1), R.shape[0] - 1)
        return R[idx], np.zeros((N, self.n_u))

    def _terminal_law(self, xr: np.ndarray, ur: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        K = self.K
        return lambda x: ur[0] + (K @ (x - xr[0]) if K is not None else 0.0)

    def _initial_guess(self, x: np.ndarray, p: np.ndarray, xr: np.ndarray,
                       ur: np.ndarray) -> np.ndarray:
        # Cold start: roll the model forward under the terminal law around the reference
        X = np.zeros((self.N + 1, self.n_x))
        U = np.zeros((self.N, self.n_u))
        X[0] = x
        for k in range(self.N):
            U[k] = self._fallback.clip(self._terminal_law(xr[k:], ur[k:])(X[k]))
            nxt = self.F(X[k], U[k], p) if self.n_p else self.F(X[k], U[k])
            X[k + 1] = np.asarray(nxt).ravel()
            if not np.all(np.isfinite(X[k + 1])) or np.max(np.abs(X[k + 1])) > 1e6:
                X[k + 1:] = X[k]
                break
        return np.concatenate([X.ravel(), U.ravel()])

    def solve(
        self, x: Any, p: Any = None, x_ref: Any = None, u_ref: Any = None
    ) -> tuple[np.ndarray | None, SolveInfo]:
        """Solve (2.12) at ``x`` (model parameter ``p``, reference window): ``(U*, info)``.

        ``x_ref`` ``(N+1, n_x)`` and ``u_ref`` ``(N, n_u)`` default to zero (regulation).
        """
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        pv = self.v_nominal if p is None else as_vector("p", p, self.n_p, allow_scalar=True)
        N = self.N
        xr = (np.zeros((N + 1, self.n_x)) if x_ref is None
              else as_matrix("x_ref", np.atleast_2d(x_ref), (N + 1, self.n_x)))
        ur = (np.zeros((N, self.n_u)) if u_ref is None
              else as_matrix("u_ref", np.atleast_2d(u_ref), (N, self.n_u)))
        t0 = time.perf_counter()
        params = {"x0": xv, "p": pv, "x_ref": xr.T, "u_ref": ur.T}
        if self._prev is None:
            res = self.nlp.solve(params, w0=self._initial_guess(xv, pv, xr, ur))
        else:
            w0 = shift_stages(self._prev["w"], self._w_sizes)
            # the shifted guess starts from the predicted state, replace it by the measured one
            w0[: self.n_x] = xv
            res = self.nlp.solve(params, w0=w0,
                                 lam_w0=shift_stages(self._prev["lam_w"], self._w_sizes),
                                 lam_g0=shift_stages(self._prev["lam_g"], self._g_sizes))
        elapsed = time.perf_counter() - t0
        if res.status not in USABLE:
            self._prev = None  # the duals of a failed solve are no warm start
            return None, solve_info(res, solve_time=elapsed)
        self._prev = {"w": res.w, "lam_w": res.lam_w, "lam_g": res.lam_g}
        nX = self.n_x * (N + 1)
        Xp = res.w[:nX].reshape(N + 1, self.n_x)
        Up = res.w[nX:].reshape(N, self.n_u)
        return Up, solve_info(res, solve_time=elapsed, extra={"x_pred": Xp, "u_pred": Up})

    def act(
        self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
    ) -> ControlAction:
        """Solve (2.12) at ``x`` and return ``u_{0|k}`` (or the declared fallback).

        With an estimate and a parametric model (``n_p > 0``), ``estimate.theta_hat`` is
        the prediction model's parameter; the reference window is the one of instant ``k``.
        """
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        p = None
        if estimate is not None and self.n_p:
            p = as_vector("estimate.theta_hat", estimate.theta_hat, self.n_p, allow_scalar=True)
        xr, ur = self.reference_window(as_int("k", k, minimum=0))
        U, info = self.solve(xv, p, xr, ur)
        return self._fallback.action(U, info, xv, k, self.name, self._terminal_law(xr, ur))

