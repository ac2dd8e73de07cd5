"""Nominal MPC, the standard problem (2.12) of Sec. 2.3.2, for linear and nonlinear models.

Inside:

* :class:`LinearMPC` -- (2.12) for ``x+ = A x + B u`` with polytopic state, input,
  mixed and terminal constraints and a quadratic cost, as a sparse QP in the stacked
  ``(x, u)`` variables, built once and solved by OSQP; each step only the initial-state
  bounds are updated in place (warm-started); :meth:`LinearMPC.update_model` changes the
  values of ``A``, ``B`` in place (same sparsity) for the adaptive variants;
* :class:`NonlinearMPC` -- (2.12) for ``x+ = F(x, u)`` (an
  :class:`~ampc.models.AffineNonlinearSystem` with the nominal / estimated parameter,
  or a CasADi Function), multiple shooting, CasADi ``nlpsol`` with IPOPT built once,
  warm-started from the shifted previous primal and dual solution;
* helpers :func:`halfspaces` (constraint argument normalisation) and
  :func:`dare_terminal` (terminal cost and gain from the discrete algebraic Riccati
  equation).

Failed solves are never applied silently. Both controllers use the same declared
fallback: the shifted previous optimal input sequence (``"shifted_previous"``: at the
``j``-th consecutive failure, ``u_{j|k-j}``) while it lasts, then the terminal law
(``"terminal_law"``: ``u = K x``, saturated to the input box when the input constraints
are a box). The decision is reported with :attr:`SolveStatus.FALLBACK`.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import casadi as ca
import numpy as np
import osqp
import scipy.linalg as sla
import scipy.sparse as sp

from ampc._validation import as_array, as_int, as_matrix, as_scalar, as_vector
from ampc.control.base import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.estimation.base import ParameterEstimate

__all__ = ["LinearMPC", "NonlinearMPC", "dare_terminal", "halfspaces"]

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- helpers


def _mat(
    name: str, M: Any, shape: tuple[int, int] | None = None, *, square: bool = False
) -> np.ndarray:
    """``M`` as a finite matrix; a scalar or a 1-D array is read as one row (``atleast_2d``)."""
    return as_matrix(name, np.atleast_2d(as_array(name, M)), shape, square=square)


def halfspaces(name: str, obj: Any, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(H, h)`` with ``{z : H z <= h}`` from a constraint argument.

    Accepts ``None``, a pair ``(H, h)``, an object with ``.A``/``.b`` (an H-polytope),
    ``.H``/``.h``, or a box with ``.lower``/``.upper`` (or ``.lb``/``.ub``); infinite box
    bounds are dropped.
    """
    if obj is None:
        return None
    if isinstance(obj, tuple | list) and len(obj) == 2:
        H, h = obj
    elif hasattr(obj, "A") and hasattr(obj, "b"):
        H, h = obj.A, obj.b
    elif hasattr(obj, "H") and hasattr(obj, "h"):
        H, h = obj.H, obj.h
    else:
        lo = getattr(obj, "lower", getattr(obj, "lb", None))
        hi = getattr(obj, "upper", getattr(obj, "ub", None))
        if lo is None or hi is None:
            raise TypeError(
                f"{name} must be (H, h), a polytope with .A/.b or a box with .lower/.upper, "
                f"got {type(obj).__name__}"
            )
        lo, hi = np.asarray(lo, float).ravel(), np.asarray(hi, float).ravel()
        if lo.shape != (n,) or hi.shape != (n,):
            raise ValueError(f"{name} box bounds must have shape ({n},)")
        I = np.eye(n)
        rows = [(I[i], hi[i]) for i in range(n) if np.isfinite(hi[i])]
        rows += [(-I[i], -lo[i]) for i in range(n) if np.isfinite(lo[i])]
        if not rows:
            return None
        return np.array([r for r, _ in rows]), np.array([b for _, b in rows])
    Hm = np.atleast_2d(np.asarray(H, dtype=float))
    hv = np.asarray(h, dtype=float).ravel()
    if Hm.ndim != 2 or Hm.shape[1] != n:
        raise ValueError(f"{name}: H must have {n} columns, got shape {Hm.shape}")
    if hv.shape != (Hm.shape[0],):
        raise ValueError(f"{name}: h must have {Hm.shape[0]} entries, got {hv.shape}")
    if not (np.all(np.isfinite(Hm)) and np.all(np.isfinite(hv))):
        raise ValueError(f"{name} contains non-finite values")
    return Hm, hv


def _box_of(hs: tuple[np.ndarray, np.ndarray] | None, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds implied by the rows of ``H`` that are ``+-`` unit vectors (others ignored)."""
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    if hs is None:
        return lo, hi
    H, h = hs
    for row, b in zip(H, h, strict=True):
        nz = np.flatnonzero(row)
        if nz.size == 1:
            i, c = nz[0], row[nz[0]]
            if c > 0:
                hi[i] = min(hi[i], b / c)
            else:
                lo[i] = max(lo[i], b / c)
    return lo, hi


def _is_box(hs: tuple[np.ndarray, np.ndarray] | None) -> bool:
    return hs is None or all(np.count_nonzero(r) == 1 for r in hs[0])


def dare_terminal(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Terminal weight ``P`` (DARE solution) and LQR gain ``K`` (``u = K x``).

    ``P = A'PA - A'PB (R + B'PB)^{-1} B'PA + Q``; ``K = -(R + B'PB)^{-1} B'PA``.
    """
    P = sla.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return 0.5 * (P + P.T), K


class _Fallback:
    """The declared fallback: shifted previous plan, then the (saturated) terminal law."""

    def __init__(self, K: np.ndarray | None, u_box: tuple[np.ndarray, np.ndarray]) -> None:
        self.K, self.u_box = K, u_box
        self.plan: np.ndarray | None = None
        self.age = 0

    def reset(self) -> None:
        self.plan, self.age = None, 0

    def store(self, U: np.ndarray) -> None:
        self.plan, self.age = U.copy(), 0

    def action(
        self, U: np.ndarray | None, info: SolveInfo, x: np.ndarray, k: int, name: str, n_u: int
    ) -> ControlAction:
        """``u_{0|k}`` of a successful solve ``U`` (stored for later), else the fallback."""
        if U is not None:
            self.store(U)
            return ControlAction(U[:1], info)
        u, which = self.input(x, n_u)
        log.warning("%s: solve failed at k=%d (%s); applying %s", name, k,
                    info.solver_status, which)
        info = SolveInfo(SolveStatus.FALLBACK, info.solver_status, info.solve_time,
                         float("nan"), fallback=which, extra=info.extra)
        return ControlAction(u[None, :], info)

    def input(self, x: np.ndarray, n_u: int) -> tuple[np.ndarray, str]:
        self.age += 1
        if self.plan is not None and self.age < self.plan.shape[0]:
            return self.plan[self.age].copy(), "shifted_previous"
        if self.K is not None:
            return np.clip(self.K @ x, *self.u_box), "terminal_law"
        return np.clip(np.zeros(n_u), *self.u_box), "zero_input"


def _common_args(Q: Any, R: Any, N: Any) -> tuple[np.ndarray, np.ndarray, int]:
    Qm = _mat("Q", Q, square=True)
    Rm = _mat("R", R, square=True)
    N = as_int("N", N)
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
    mixed_constraints
        ``(F, G)`` of ``F x + G u <= 1`` (3.2), optional.
    terminal_cost
        ``P``; default: the DARE solution of :func:`dare_terminal`.
    terminal_gain
        ``K`` of the fallback terminal law ``u = K x``; default: the LQR gain.
    solver
        ``"osqp"`` (the only QP backend here).
    eps_abs, eps_rel, max_iter, polish
        OSQP settings (tight by default so that the constraints hold to ~1e-6).
    name
        Name in tables.

    Notes
    -----
    Variables ``z = [x_0, ..., x_N, u_0, ..., u_{N-1}]``; OSQP minimises
    ``0.5 z'Hz`` with ``H = 2 blkdiag(Q, ..., Q, P, R, ..., R)``, so its objective value
    is the MPC cost ``J_N`` itself.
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
        solver: str = "osqp",
        eps_abs: float = 1e-7,
        eps_rel: float = 1e-7,
        max_iter: int = 20000,
        polish: bool = True,
        feas_tol: float = 1e-6,
        name: str = "MPC",
    ) -> None:
        if solver != "osqp":
            raise ValueError(f"solver must be 'osqp', got {solver!r}")
        Am = _mat("A", A, square=True)
        n_x = Am.shape[0]
        Bm = as_array("B", B)
        if Bm.ndim == 1:
            Bm = Bm[:, None]
        Bm = _mat("B", Bm)
        if Bm.shape[0] != n_x:
            raise ValueError(f"B must have {n_x} rows (as A), got {Bm.shape}")
        n_u = Bm.shape[1]
        Qm, Rm, N = _common_args(Q, R, N)
        if Qm.shape != (n_x, n_x):
            raise ValueError(f"Q must have shape ({n_x}, {n_x}), got {Qm.shape}")
        if Rm.shape != (n_u, n_u):
            raise ValueError(f"R must have shape ({n_u}, {n_u}), got {Rm.shape}")
        self.n_x, self.n_u, self.N, self.name = n_x, n_u, N, name
        self.Q, self.R = Qm, Rm
        self.feas_tol = float(feas_tol)
        if terminal_cost is None or terminal_gain is None:
            P_dare, K_dare = dare_terminal(Am, Bm, Qm, Rm)
        self.P = (
            P_dare if terminal_cost is None
            else _mat("terminal_cost", terminal_cost, (n_x, n_x))
        )
        self.K = (
            K_dare if terminal_gain is None
            else _mat("terminal_gain", terminal_gain, (n_u, n_x))
        )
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
        u_box = _box_of(self.input_hs, n_u)
        self._fallback = _Fallback(self.K, u_box)
        self._build(Am, Bm, eps_abs, eps_rel, max_iter, polish)
        self._z: np.ndarray | None = None
        self._y: np.ndarray | None = None

    # -- construction --------------------------------------------------------------
    def _build(
        self, A: np.ndarray, B: np.ndarray, eps_abs: float, eps_rel: float, max_iter: int,
        polish: bool,
    ) -> None:
        n_x, n_u, N = self.n_x, self.n_u, self.N
        nX, nU = n_x * (N + 1), n_u * N
        self._nz = nX + nU

        H = sp.block_diag(
            [sp.kron(sp.eye(N), 2 * self.Q), 2 * self.P, sp.kron(sp.eye(N), 2 * self.R)],
            format="csc",
        )
        # Equality rows: x_{k+1} - A x_k - B u_k = 0 (k < N), then x_0 = x (bounds updated)
        rows, cols, vals, tags = [], [], [], []
        self._model_tags: list[tuple[str, int, int, int]] = []  # (kind, k, i, j) per tag

        def add(r: int, c: int, v: float, model: tuple[str, int, int, int] | None = None) -> None:
            rows.append(r)
            cols.append(c)
            vals.append(v)
            tags.append(model)

        r0 = 0
        for k in range(N):
            for i in range(n_x):
                add(r0 + k * n_x + i, (k + 1) * n_x + i, 1.0)
                for j in range(n_x):
                    add(r0 + k * n_x + i, k * n_x + j, -A[i, j], ("A", k, i, j))
                for j in range(n_u):
                    add(r0 + k * n_x + i, nX + k * n_u + j, -B[i, j], ("B", k, i, j))
        r0 += N * n_x
        self._row_x0 = slice(r0, r0 + n_x)
        for i in range(n_x):
            add(r0 + i, i, 1.0)
        r0 += n_x
        lower: list[np.ndarray] = [np.zeros(N * n_x), np.zeros(n_x)]
        upper: list[np.ndarray] = [np.zeros(N * n_x), np.zeros(n_x)]

        def add_block(Hm: np.ndarray, h: np.ndarray, col0: int) -> None:
            nonlocal r0
            for i in range(Hm.shape[0]):
                for j in np.flatnonzero(Hm[i]):
                    add(r0 + i, col0 + j, Hm[i, j])
            lower.append(np.full(Hm.shape[0], -np.inf))
            upper.append(np.asarray(h, dtype=float))
            r0 += Hm.shape[0]

        for k in range(N):
            if self.state_hs is not None:
                add_block(self.state_hs[0], self.state_hs[1], k * n_x)
            if self.input_hs is not None:
                add_block(self.input_hs[0], self.input_hs[1], nX + k * n_u)
            if self.mixed is not None:
                F, G = self.mixed
                m = F.shape[0]
                for i in range(m):
                    for j in np.flatnonzero(F[i]):
                        add(r0 + i, k * n_x + j, F[i, j])
                    for j in np.flatnonzero(G[i]):
                        add(r0 + i, nX + k * n_u + j, G[i, j])
                lower.append(np.full(m, -np.inf))
                upper.append(np.ones(m))
                r0 += m
        if self.terminal_hs is not None:
            add_block(self.terminal_hs[0], self.terminal_hs[1], N * n_x)
        self._m = r0
        # Map every COO entry to its CSC data position (ids survive the conversion since
        # there are no duplicates and the ids are non-zero), so the model entries can be
        # overwritten in place later even where A or B is currently zero.
        ids = np.arange(1, len(vals) + 1, dtype=float)
        Cid = sp.csc_matrix((ids, (rows, cols)), shape=(self._m, self._nz))
        Cid.sort_indices()  # OSQP sorts unsorted indices, which would permute .data
        perm = Cid.data.astype(int) - 1
        self._csc_data_order = perm
        self._vals = np.asarray(vals, dtype=float)
        self._tag_of = tags
        self._model_pos = np.array([p for p, t in enumerate(tags) if t is not None], dtype=int)
        Cmat = sp.csc_matrix((self._vals[perm], Cid.indices.copy(), Cid.indptr.copy()),
                             shape=(self._m, self._nz))
        self._l = np.concatenate(lower)
        self._u = np.concatenate(upper)
        self._Cmat = Cmat
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.triu(H, format="csc"), np.zeros(self._nz), Cmat, self._l, self._u,
            verbose=False, eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter,
            polishing=polish, warm_starting=True, eps_prim_inf=1e-6, eps_dual_inf=1e-6,
        )
        self.A_model, self.B_model = A.copy(), B.copy()

    # -- interface -----------------------------------------------------------------
    def update_model(self, A: Any, B: Any) -> None:
        """Replace the prediction model's ``A``, ``B`` in place (same QP sparsity)."""
        Am = _mat("A", A, (self.n_x, self.n_x))
        Bm = as_array("B", B)
        if Bm.ndim == 1:
            Bm = Bm[:, None]
        Bm = _mat("B", Bm, (self.n_x, self.n_u))
        for p in self._model_pos:
            kind, _, i, j = self._tag_of[p]
            self._vals[p] = -(Am[i, j] if kind == "A" else Bm[i, j])
        data = self._vals[self._csc_data_order]
        self._Cmat.data[:] = data
        self._solver.update(Ax=data)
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
        uN = self.K @ X[-1]
        xN1 = self.A_model @ X[-1] + self.B_model @ uN
        return np.concatenate([X[1:].ravel(), xN1, U[1:].ravel(), uN])

    def solve(self, x: Any) -> tuple[np.ndarray | None, SolveInfo]:
        """Solve (2.12) at ``x``: ``(U*, info)`` with ``U*`` ``(N, n_u)`` or ``None`` if failed."""
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        t0 = time.perf_counter()
        self._l[self._row_x0] = xv
        self._u[self._row_x0] = xv
        self._solver.update(l=self._l, u=self._u)
        if self._z is not None:
            self._solver.warm_start(x=self._shift(self._z), y=self._y)
        res = self._solver.solve(raise_error=False)
        elapsed = time.perf_counter() - t0
        st = str(res.info.status)
        z = None if res.x is None else np.asarray(res.x, dtype=float)
        ok = z is not None and np.all(np.isfinite(z))
        viol = np.inf
        if ok:
            Cz = self._Cmat @ z
            viol = float(max(np.max(Cz - self._u), np.max(self._l - Cz), 0.0))
        if ok and st == "solved" and viol <= self.feas_tol:
            status = SolveStatus.OPTIMAL
        elif ok and st in ("solved", "solved inaccurate", "maximum iterations reached") and (
            viol <= self.feas_tol
        ):
            status = SolveStatus.SUBOPTIMAL
        else:
            status = SolveStatus.FALLBACK
        extra = {"iterations": int(res.info.iter), "max_violation": viol,
                 "polish": int(res.info.status_polish)}
        if status == SolveStatus.FALLBACK:
            return None, SolveInfo(status, st, elapsed, float("nan"), extra=extra)
        assert z is not None
        self._z, self._y = z, np.asarray(res.y, dtype=float)
        X = z[: self.n_x * (self.N + 1)].reshape(self.N + 1, self.n_x)
        U = z[self.n_x * (self.N + 1):].reshape(self.N, self.n_u)
        extra.update({"x_pred": X, "u_pred": U})
        return U, SolveInfo(status, st, elapsed, float(res.info.obj_val), extra=extra)

    def act(
        self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
    ) -> ControlAction:
        """Solve (2.12) at ``x`` and return ``u_{0|k}`` (or the declared fallback)."""
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        U, info = self.solve(xv)
        return self._fallback.action(U, info, xv, k, self.name, self.n_u)


# ---------------------------------------------------------------------- nonlinear MPC


def _shift_blocks(v: np.ndarray, sizes: list[tuple[int, int]]) -> np.ndarray:
    """Shift each stage-structured block ``(stages, width)`` of ``v`` by one stage."""
    out, p = [], 0
    for stages, width in sizes:
        blk = v[p: p + stages * width].reshape(stages, width) if width else np.zeros((stages, 0))
        if stages > 1:
            blk = np.vstack([blk[1:], blk[-1:]])
        out.append(blk.ravel())
        p += stages * width
    out.append(v[p:])
    return np.concatenate(out)


class NonlinearMPC(Controller):
    """Nominal nonlinear MPC, problem (2.12), multiple shooting with CasADi / IPOPT.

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
    P
        Terminal weight ``l_f(x) = x'Px``.
    state_bounds, input_bounds
        Constraints on ``x_l`` (``l = 0..N-1``) and ``u_l``: ``(H, h)``, polytope or box
        (see :func:`halfspaces`); box rows become variable bounds, the rest linear rows.
    terminal_level
        ``c`` of the ellipsoidal terminal set ``X_f = {x : x' P_f x <= c}`` (2.12d)
        (``None``: no terminal constraint).
    terminal_matrix
        ``P_f`` (default ``P``).
    terminal_polytope
        Polyhedral terminal set, alternatively.
    path_constraint
        ``casadi.Function`` ``h(x, u) <= 0`` imposed at ``l = 0..N-1``.
    terminal_gain
        ``K`` of the fallback terminal law ``u = K x`` (default: zero input).
    v_nominal
        Nominal parameter (default zero).
    ipopt_options
        Extra IPOPT options (``"ipopt."`` prefix added).
    """

    def __init__(
        self,
        model: Any,
        Q: Any,
        R: Any,
        N: int,
        P: Any,
        state_bounds: Any = None,
        input_bounds: Any = None,
        terminal_level: float | None = None,
        *,
        terminal_matrix: Any = None,
        terminal_polytope: Any = None,
        path_constraint: ca.Function | None = None,
        terminal_gain: Any = None,
        v_nominal: Any = None,
        tol: float = 1e-8,
        max_iter: int = 500,
        feas_tol: float = 1e-6,
        ipopt_options: dict[str, Any] | None = None,
        name: str = "NMPC",
    ) -> None:
        F_fun, n_x, n_u, n_p = self._model_function(model)
        Qm, Rm, N = _common_args(Q, R, N)
        if Qm.shape != (n_x, n_x):
            raise ValueError(f"Q must have shape ({n_x}, {n_x}), got {Qm.shape}")
        if Rm.shape != (n_u, n_u):
            raise ValueError(f"R must have shape ({n_u}, {n_u}), got {Rm.shape}")
        Pm = _mat("P", P, (n_x, n_x))
        self.n_x, self.n_u, self.n_p, self.N, self.name = n_x, n_u, n_p, N, name
        self.Q, self.R, self.P = Qm, Rm, Pm
        self.F = F_fun
        self.feas_tol = float(feas_tol)
        self.v_nominal = (
            np.zeros(n_p)
            if v_nominal is None
            else as_vector("v_nominal", v_nominal, n_p, allow_scalar=True)
        )
        x_hs = halfspaces("state_bounds", state_bounds, n_x)
        u_hs = halfspaces("input_bounds", input_bounds, n_u)
        f_hs = halfspaces("terminal_polytope", terminal_polytope, n_x)
        if terminal_level is not None:
            as_scalar("terminal_level", terminal_level, positive=True)
        Pf = Pm if terminal_matrix is None else _mat("terminal_matrix", terminal_matrix, (n_x, n_x))
        K = None if terminal_gain is None else _mat("terminal_gain", terminal_gain, (n_u, n_x))
        if path_constraint is not None:
            if not isinstance(path_constraint, ca.Function) or path_constraint.n_in() != 2:
                raise TypeError("path_constraint must be a casadi.Function h(x, u)")
        self.K = K
        self._fallback = _Fallback(K, _box_of(u_hs, n_u))

        X = ca.MX.sym("X", n_x, N + 1)
        U = ca.MX.sym("U", n_u, N)
        x0 = ca.MX.sym("x0", n_x)
        pv = ca.MX.sym("p", n_p)
        Qd, Rd, Pd = ca.DM(Qm), ca.DM(Rm), ca.DM(Pm)
        J = 0
        g_dyn, g_path = [X[:, 0] - x0], []
        for k in range(N):
            xk, uk = X[:, k], U[:, k]
            J = J + ca.bilin(Qd, xk, xk) + ca.bilin(Rd, uk, uk)
            xn = F_fun(xk, uk, pv) if n_p else F_fun(xk, uk)
            g_dyn.append(X[:, k + 1] - xn)
            row = []
            if x_hs is not None and not _is_box(x_hs):
                row.append(ca.mtimes(ca.DM(x_hs[0]), xk) - ca.DM(x_hs[1]))
            if u_hs is not None and not _is_box(u_hs):
                row.append(ca.mtimes(ca.DM(u_hs[0]), uk) - ca.DM(u_hs[1]))
            if path_constraint is not None:
                row.append(ca.vec(path_constraint(xk, uk)))
            g_path.append(ca.vertcat(*row) if row else ca.MX(0, 1))
        xN = X[:, N]
        J = J + ca.bilin(Pd, xN, xN)
        g_term = []
        if terminal_level is not None:
            g_term.append(ca.bilin(ca.DM(Pf), xN, xN) - float(terminal_level))
        if f_hs is not None:
            g_term.append(ca.mtimes(ca.DM(f_hs[0]), xN) - ca.DM(f_hs[1]))
        self._n_path = int(g_path[0].numel()) if g_path else 0
        g = ca.vertcat(*g_dyn, *g_path, *g_term)
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        n_eq = n_x * (N + 1)
        n_in = g.numel() - n_eq
        self._lbg = np.concatenate([np.zeros(n_eq), np.full(n_in, -np.inf)])
        self._ubg = np.zeros(n_eq + n_in)
        xlo, xhi = _box_of(x_hs if _is_box(x_hs) else None, n_x)
        ulo, uhi = _box_of(u_hs if _is_box(u_hs) else None, n_u)
        # x_N is bounded only by the terminal set, as in (2.12c)-(2.12d)
        lbX = np.hstack([np.tile(xlo[:, None], (1, N)), np.full((n_x, 1), -np.inf)])
        ubX = np.hstack([np.tile(xhi[:, None], (1, N)), np.full((n_x, 1), np.inf)])
        self._lbw = np.concatenate([lbX.ravel(order="F"), np.tile(ulo, N)])
        self._ubw = np.concatenate([ubX.ravel(order="F"), np.tile(uhi, N)])
        self._x_hs, self._u_hs, self._f_hs = x_hs, u_hs, f_hs
        self._terminal = (Pf, terminal_level)
        self._path = path_constraint
        nlp = {"x": w, "f": J, "g": g, "p": ca.vertcat(x0, pv)}
        base = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                "ipopt.tol": tol, "ipopt.max_iter": max_iter,
                "ipopt.constr_viol_tol": min(1e-8, feas_tol)}
        for key, val in (ipopt_options or {}).items():
            base[key if key.startswith(("ipopt.", "print_time")) else f"ipopt.{key}"] = val
        warm = dict(base)
        warm.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4,
                     "ipopt.warm_start_bound_push": 1e-6,
                     "ipopt.warm_start_mult_bound_push": 1e-6})
        # Two solvers over one NLP, both built once: IPOPT's warm-start options are fixed
        # at creation, and a cold first solve needs the default barrier start.
        self._cold = ca.nlpsol(f"{name}_cold", "ipopt", nlp, base)
        self._warm = ca.nlpsol(f"{name}_warm", "ipopt", nlp, warm)
        self._n_w = int(w.numel())
        self._g_sizes = [(1, n_x), (N, n_x), (N, self._n_path)]
        self._w_sizes = [(N + 1, n_x), (N, n_u)]
        self._prev: dict[str, np.ndarray] | None = None
        self._x_init: np.ndarray | None = None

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

    def _initial_guess(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        # Cold start: roll the model forward under the terminal law (or zero input)
        X = np.zeros((self.N + 1, self.n_x))
        U = np.zeros((self.N, self.n_u))
        X[0] = x
        ulo, uhi = self._fallback.u_box
        for k in range(self.N):
            U[k] = np.clip(self.K @ X[k], ulo, uhi) if self.K is not None else 0.0
            nxt = self.F(X[k], U[k], p) if self.n_p else self.F(X[k], U[k])
            X[k + 1] = np.asarray(nxt).ravel()
            if not np.all(np.isfinite(X[k + 1])) or np.max(np.abs(X[k + 1])) > 1e6:
                X[k + 1:] = X[k]
                break
        return np.concatenate([X.ravel(), U.ravel()])

    def _violation(self, wv: np.ndarray, gv: np.ndarray) -> float:
        v = max(np.max(self._lbw - wv, initial=0.0), np.max(wv - self._ubw, initial=0.0),
                np.max(self._lbg - gv, initial=0.0), np.max(gv - self._ubg, initial=0.0))
        return float(v)

    def solve(
        self, x: Any, p: Any = None
    ) -> tuple[np.ndarray | None, SolveInfo]:
        """Solve (2.12) at ``x`` (with model parameter ``p``): ``(U*, info)``."""
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        pv = self.v_nominal if p is None else as_vector("p", p, self.n_p, allow_scalar=True)
        t0 = time.perf_counter()
        args: dict[str, Any] = {"p": np.concatenate([xv, pv]), "lbx": self._lbw,
                                "ubx": self._ubw, "lbg": self._lbg, "ubg": self._ubg}
        if self._prev is None:
            solver = self._cold
            args["x0"] = self._initial_guess(xv, pv)
        else:
            solver = self._warm
            args["x0"] = _shift_blocks(self._prev["x"], self._w_sizes)
            args["lam_x0"] = _shift_blocks(self._prev["lam_x"], self._w_sizes)
            args["lam_g0"] = _shift_blocks(self._prev["lam_g"], self._g_sizes)
            # the shifted guess starts from the predicted state, replace it by the measured one
            args["x0"][: self.n_x] = xv
        try:
            sol = solver(**args)
            stats = solver.stats()
            st = str(stats.get("return_status", ""))
            wv = np.asarray(sol["x"]).ravel()
            gv = np.asarray(sol["g"]).ravel()
            viol = self._violation(wv, gv) if np.all(np.isfinite(wv)) else np.inf
            iters = int(stats.get("iter_count", -1))
        except RuntimeError as err:  # IPOPT can throw on evaluation errors
            st, viol, iters, sol, wv = f"exception: {err}", np.inf, -1, None, None
        elapsed = time.perf_counter() - t0
        if st == "Solve_Succeeded" and viol <= self.feas_tol:
            status = SolveStatus.OPTIMAL
        elif st in ("Solved_To_Acceptable_Level", "Solve_Succeeded",
                    "Maximum_Iterations_Exceeded") and viol <= self.feas_tol:
            status = SolveStatus.SUBOPTIMAL
        else:
            status = SolveStatus.FALLBACK
        extra: dict[str, Any] = {"iterations": iters, "max_violation": viol}
        if status == SolveStatus.FALLBACK or sol is None or wv is None:
            self._prev = None  # the duals of a failed solve are no warm start
            return None, SolveInfo(SolveStatus.FALLBACK, st, elapsed, float("nan"), extra=extra)
        self._prev = {"x": wv, "lam_x": np.asarray(sol["lam_x"]).ravel(),
                      "lam_g": np.asarray(sol["lam_g"]).ravel()}
        nX = self.n_x * (self.N + 1)
        Xp = wv[:nX].reshape(self.N + 1, self.n_x)
        Up = wv[nX:].reshape(self.N, self.n_u)
        extra.update({"x_pred": Xp, "u_pred": Up})
        return Up, SolveInfo(status, st, elapsed, float(sol["f"]), extra=extra)

    def act(
        self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
    ) -> ControlAction:
        """Solve (2.12) at ``x`` and return ``u_{0|k}`` (or the declared fallback).

        With an estimate and a parametric model (``n_p > 0``), ``estimate.theta_hat`` is
        the prediction model's parameter.
        """
        xv = as_vector("x", x, self.n_x, allow_scalar=True)
        p = None
        if estimate is not None and self.n_p:
            p = as_vector("estimate.theta_hat", estimate.theta_hat, self.n_p, allow_scalar=True)
        U, info = self.solve(xv, p)
        return self._fallback.action(U, info, xv, k, self.name, self.n_u)


