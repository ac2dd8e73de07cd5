"""Parametric sparse QP, built once, named parameters updated in place.

``min 0.5 z'Pz + q'z  s.t.  l <= A z <= u`` (equalities ``l == u``, ``+-inf`` allowed):
the form every linear MPC of the thesis reduces to (the nominal problem (2.12) of
Sec. 2.3.2, the tube problems of Ch.3). The problem is set up once with a fixed sparsity
pattern; the entries that change between solves (initial state, model, tube
parameters) are declared as *named parameters* and overwritten in place. One interface,
five backends (:data:`QP_SOLVERS`): OSQP (ADMM), DAQP (dual active set), Clarabel and
PIQP (interior point), HiGHS (primal active set).

A returned point counts as optimal only when the backend says so *and* the primal
residual ``max(l - Az, Az - u, 0)``, recomputed here from ``z`` (never taken from the
backend), is at most ``residual_tol``: the tube MPCs' guarantees rest on the constraints
holding at the returned point, not on the backend's scaled termination test.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ampc._problem_size import ProblemSize, check_problem_size, qp_size
from ampc.control.base import SolveStatus

__all__ = ["DEFAULT_QP_SOLVER", "QP_SOLVERS", "ParametricQP", "QPSolution", "primal_residual",
           "qp_memory"]

QP_SOLVERS = ("osqp", "daqp", "clarabel", "piqp", "highs")
"""The QP backends behind :class:`ParametricQP` (its ``solver`` argument)."""

#: Chosen by ``benchmarks/qp.py``: the fastest backend whose solutions met the 1e-7
#: residual of the tube MPCs on every measured problem. Measured (2 cores under load):
#: median ms over the LinearMPC N = 10/20/40 loops and random N = 20 QPs -- daqp 0.10,
#: osqp (tight, polished) 0.21, piqp 0.47, clarabel 1.0, highs 1.5 (and highs fails the
#: residual check near the origin); osqp at library tolerances 0.16 with residual 4e-3.
DEFAULT_QP_SOLVER = "daqp"
"""The default QP backend (see the measurement above and ``benchmarks/qp.py``)."""

_BIG = 1e30  # what "infinite" bound becomes for backends that take no inf


# ------------------------------------------------------------------------------ result


@dataclass(frozen=True)
class QPSolution:
    """One solve of a :class:`ParametricQP`.

    Attributes
    ----------
    z
        Primal solution ``(n,)`` (``nan`` when the backend returned none).
    y
        Duals ``(m,)`` of ``l <= Az <= u`` in the OSQP convention (``y_i > 0``: upper
        bound active, ``< 0``: lower), ``nan`` when the backend gives none.
    status
        :class:`~ampc.control.base.SolveStatus`: ``OPTIMAL`` (backend solved and residual
        within tolerance), ``SUBOPTIMAL`` (backend stopped early at a point within the
        residual tolerance) or ``FAILED``.
    solver_status
        The backend's own status.
    objective
        ``0.5 z'Pz + q'z`` at ``z``.
    primal_residual
        ``max_i max(l_i - (Az)_i, (Az)_i - u_i, 0)``, recomputed from ``z``.
    iterations
        Backend iterations.
    solve_time
        Seconds in the backend (plus the data update).
    """

    z: np.ndarray
    y: np.ndarray
    status: str
    solver_status: str
    objective: float
    primal_residual: float
    iterations: int
    solve_time: float

    @property
    def ok(self) -> bool:
        """True when the solution is optimal (and therefore feasible to tolerance)."""
        return self.status == SolveStatus.OPTIMAL


def primal_residual(A: sp.spmatrix, z: np.ndarray, l: np.ndarray, u: np.ndarray) -> float:
    """Largest violation of ``l <= A z <= u`` (``inf`` for a non-finite ``z``)."""
    if not np.all(np.isfinite(z)):
        return float("inf")
    Az = A @ z
    with np.errstate(invalid="ignore"):
        viol = np.maximum(l - Az, Az - u)
    return float(max(np.max(viol, initial=0.0), 0.0))


# ---------------------------------------------------------------------------- backends


class _Backend:
    """What a solver needs to provide: setup once, update data, solve.

    ``status`` of :meth:`solve` is ``"solved"``, ``"inexact"`` (stopped early, a point may
    be usable) or ``"failed"``; the raw string goes to ``QPSolution.solver_status``.
    """

    def __init__(self, qp: ParametricQP, settings: dict[str, Any]) -> None:
        self.qp = qp
        self.settings = settings

    def update(self, *, q: bool, bounds: bool, P: bool, A: bool) -> None:
        raise NotImplementedError

    def warm_start(self, z: np.ndarray | None, y: np.ndarray | None) -> None:
        """Use ``z``/``y`` as the next starting point if the method can (default: no)."""

    def cold_start(self) -> None:
        """Forget the previous solution (default: nothing is kept)."""

    def solve(self) -> tuple[np.ndarray | None, np.ndarray | None, str, str, int]:
        raise NotImplementedError


class _OSQP(_Backend):
    defaults: dict[str, Any] = {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 20000,
                                "polishing": True, "eps_prim_inf": 1e-6,
                                "eps_dual_inf": 1e-6}

    def __init__(self, qp: ParametricQP, settings: dict[str, Any]) -> None:
        import osqp

        super().__init__(qp, settings)
        self.s = osqp.OSQP()
        self.s.setup(qp.P, qp.q, qp.A, qp.l, qp.u, verbose=False, warm_starting=True,
                     **{**self.defaults, **settings})

    def update(self, *, q: bool, bounds: bool, P: bool, A: bool) -> None:
        qp = self.qp
        kw: dict[str, Any] = {}
        if q:
            kw["q"] = qp.q
        if bounds:
            kw["l"], kw["u"] = qp.l, qp.u
        if P:
            kw["Px"] = qp.P.data
        if A:
            kw["Ax"] = qp.A.data
        if kw:
            self.s.update(**kw)

    def warm_start(self, z: np.ndarray | None, y: np.ndarray | None) -> None:
        kw = {k: v for k, v in (("x", z), ("y", y)) if v is not None}
        if kw:
            self.s.warm_start(**kw)

    def cold_start(self) -> None:
        self.s.warm_start(x=np.zeros(self.qp.n), y=np.zeros(self.qp.m))

    def solve(self) -> tuple[np.ndarray | None, np.ndarray | None, str, str, int]:
        res = self.s.solve(raise_error=False)
        raw = str(res.info.status)
        if raw == "solved":
            st = "solved"
        elif raw in ("solved inaccurate", "maximum iterations reached"):
            st = "inexact"
        else:
            st = "failed"
        return res.x, res.y, st, raw, int(res.info.iter)


class _DAQP(_Backend):
    """Dense dual active set; the working set of the previous solve is the warm start."""

    defaults: dict[str, Any] = {"primal_tol": 1e-9, "iter_limit": 10000}
    _EXIT = {1: "optimal", 2: "soft_optimal", -1: "infeasible", -2: "cycling",
             -3: "unbounded", -4: "iterations_limit", -5: "nonconvex",
             -6: "overdetermined_initial_active_set", -7: "time_limit"}

    def __init__(self, qp: ParametricQP, settings: dict[str, Any]) -> None:
        import daqp

        super().__init__(qp, settings)
        self.s = daqp.Model()
        self.s_eq = self._sense()  # equality rows (sense 5) of the current data
        self.s.setup(self._H(), qp.q.copy(), qp.A.toarray(), *self._b(), self.s_eq)
        self.s.settings = {**self.defaults, **settings}

    def _H(self) -> np.ndarray:
        return np.ascontiguousarray(self.qp.P_full.toarray())

    def _sense(self) -> np.ndarray:
        return np.where(self.qp.l == self.qp.u, 5, 0).astype(np.int32)

    def _b(self) -> tuple[np.ndarray, np.ndarray]:
        return np.minimum(self.qp.u, _BIG), np.maximum(self.qp.l, -_BIG)

    def update(self, *, q: bool, bounds: bool, P: bool, A: bool) -> None:
        kw: dict[str, Any] = {}
        if q:
            kw["f"] = self.qp.q.copy()
        if bounds:
            kw["bupper"], kw["blower"] = self._b()
            sense = self._sense()
            if not np.array_equal(sense, self.s_eq):  # equality rows changed: new sense
                kw["sense"], self.s_eq = sense, sense
        if P:
            kw["H"] = self._H()
        if A:
            kw["A"] = self.qp.A.toarray()
        if kw:
            self.s.update(**kw)

    def cold_start(self) -> None:
        self.s.update(sense=self.s_eq)

    def solve(self) -> tuple[np.ndarray | None, np.ndarray | None, str, str, int]:
        x, _, flag, info = self.s.solve()
        raw = self._EXIT.get(int(flag), f"exitflag {int(flag)}")
        st = "solved" if flag > 0 else ("inexact" if flag == -4 else "failed")
        return np.asarray(x), np.asarray(info["lam"]), st, raw, int(info["iterations"])


class _RowSplit:
    """Rows of ``l <= Az <= u`` as equalities and one-sided inequalities (fixed pattern).

    Interior-point backends take ``A_eq z = b`` and ``G z <= h``: which rows are
    equalities and which sides are finite is read at setup; an update that changes this
    classification re-runs the backend's setup (a structure change, not a data update).
    """

    def __init__(self, l: np.ndarray, u: np.ndarray) -> None:
        self.key = self.classify(l, u)
        self.eq = np.flatnonzero(l == u)
        self.ineq = np.flatnonzero(l != u)
        self.up = np.flatnonzero((l != u) & np.isfinite(u))
        self.lo = np.flatnonzero((l != u) & np.isfinite(l))

    @staticmethod
    def classify(l: np.ndarray, u: np.ndarray) -> bytes:
        return (np.where(l == u, 1, 0) + 2 * np.isfinite(u) + 4 * np.isfinite(l)).astype(
            np.int8).tobytes()

    def duals(self, m: int, y_eq: np.ndarray, z_up: np.ndarray, z_lo: np.ndarray) -> np.ndarray:
        y = np.zeros(m)
        y[self.eq] = y_eq
        y[self.up] += z_up
        y[self.lo] -= z_lo
        return y


class _SplitRowsBackend(_Backend):
    """A backend fed ``A_eq z = b`` and one-sided rows (:class:`_RowSplit`): the interior
    point methods. Subclasses give ``_setup`` (which sets ``self.rows`` and ``self.s``),
    ``_P`` and ``_rows`` (vector and matrix data by the backend's keyword names)."""

    q_name = "q"
    rows: _RowSplit
    s: Any  # the solver object (clarabel.DefaultSolver, piqp.SparseSolver)

    def __init__(self, qp: ParametricQP, settings: dict[str, Any]) -> None:
        super().__init__(qp, settings)
        self._setup()

    def _setup(self) -> None:
        raise NotImplementedError

    def _P(self) -> sp.csc_matrix:
        raise NotImplementedError

    def _rows(self) -> tuple[dict[str, np.ndarray], dict[str, sp.csc_matrix]]:
        raise NotImplementedError

    def update(self, *, q: bool, bounds: bool, P: bool, A: bool) -> None:
        qp = self.qp
        if bounds and _RowSplit.classify(qp.l, qp.u) != self.rows.key:
            self._setup()  # a row changed kind (equality / one-sided / free): new structure
            return
        kw: dict[str, Any] = {}
        if q:
            kw[self.q_name] = qp.q
        if P:
            kw["P"] = self._P()
        if A or bounds:
            vectors, matrices = self._rows()
            kw.update(vectors)
            if A:
                kw.update(matrices)
        if kw:
            self.s.update(**kw)


class _Clarabel(_SplitRowsBackend):
    defaults: dict[str, Any] = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10,
                                "tol_feas": 1e-10, "tol_ktratio": 1e-8, "max_iter": 200,
                                "presolve_enable": False}

    def _P(self) -> sp.csc_matrix:
        return self.qp.P

    def _rows(self) -> tuple[dict[str, np.ndarray], dict[str, sp.csc_matrix]]:
        qp, r = self.qp, self.rows
        A = qp.A.tocsr()
        M = sp.vstack([A[r.eq], A[r.up], -A[r.lo]], format="csc")
        b = np.concatenate([qp.u[r.eq], qp.u[r.up], -qp.l[r.lo]])
        return {"b": b}, {"A": M}

    def _setup(self) -> None:
        import clarabel

        qp = self.qp
        self.rows = _RowSplit(qp.l, qp.u)
        st = clarabel.DefaultSettings()
        st.verbose = False
        for k, v in {**self.defaults, **self.settings}.items():
            setattr(st, k, v)
        vectors, matrices = self._rows()
        cones = []
        if self.rows.eq.size:
            cones.append(clarabel.ZeroConeT(self.rows.eq.size))
        n_in = self.rows.up.size + self.rows.lo.size
        if n_in:
            cones.append(clarabel.NonnegativeConeT(n_in))
        self.s = clarabel.DefaultSolver(qp.P, qp.q, matrices["A"], vectors["b"], cones, st)

    def solve(self) -> tuple[np.ndarray | None, np.ndarray | None, str, str, int]:
        sol = self.s.solve()
        raw = str(sol.status)
        st = {"Solved": "solved", "AlmostSolved": "inexact", "MaxIterations": "inexact",
              "MaxTime": "inexact", "InsufficientProgress": "inexact"}.get(raw, "failed")
        r = self.rows
        zc = np.asarray(sol.z)
        ne, nu = r.eq.size, r.up.size
        y = r.duals(self.qp.m, zc[:ne], zc[ne:ne + nu], zc[ne + nu:])
        return np.asarray(sol.x), y, st, raw, int(sol.iterations)


class _PIQP(_SplitRowsBackend):
    # the duality-gap test (default 1e-8) stops PIQP with objective errors ~1e-9, i.e.
    # |dz| ~ 1e-4 along weakly curved directions: as tight as Clarabel's gap
    defaults: dict[str, Any] = {"eps_abs": 1e-10, "eps_rel": 1e-10,
                                "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 1e-10,
                                "max_iter": 250}
    q_name = "c"

    def _P(self) -> sp.csc_matrix:
        return self.qp.P_full

    def _rows(self) -> tuple[dict[str, np.ndarray], dict[str, sp.csc_matrix]]:
        qp, r = self.qp, self.rows
        A = qp.A.tocsr()
        vectors = {"b": qp.u[r.eq].copy(), "h_l": qp.l[r.ineq].copy(),
                   "h_u": qp.u[r.ineq].copy()}
        return vectors, {"A": sp.csc_matrix(A[r.eq]), "G": sp.csc_matrix(A[r.ineq])}

    def _setup(self) -> None:
        import piqp

        qp = self.qp
        self.rows = _RowSplit(qp.l, qp.u)
        self.s = piqp.SparseSolver()
        self.s.settings.verbose = False
        for k, v in {**self.defaults, **self.settings}.items():
            setattr(self.s.settings, k, v)
        vectors, matrices = self._rows()
        self.s.setup(qp.P_full, qp.q, **vectors, **matrices)

    def solve(self) -> tuple[np.ndarray | None, np.ndarray | None, str, str, int]:
        import piqp

        status = self.s.solve()
        raw = str(status).split(".")[-1]
        st = ("solved" if status == piqp.PIQP_SOLVED
              else "inexact" if status == piqp.PIQP_MAX_ITER_REACHED else "failed")
        res = self.s.result
        y = np.zeros(self.qp.m)
        y[self.rows.eq] = np.asarray(res.y)
        y[self.rows.ineq] = np.asarray(res.z_u) - np.asarray(res.z_l)
        return np.asarray(res.x), y, st, raw, int(res.info.iter)


class _HiGHS(_Backend):
    defaults: dict[str, Any] = {"primal_feasibility_tolerance": 1e-9,
                                "dual_feasibility_tolerance": 1e-9}

    def __init__(self, qp: ParametricQP, settings: dict[str, Any]) -> None:
        import highspy

        super().__init__(qp, settings)
        self.hp = highspy
        self.h = highspy.Highs()
        self.h.setOptionValue("output_flag", False)
        for k, v in {**self.defaults, **settings}.items():
            self.h.setOptionValue(k, v)
        self._pass()

    def _pass(self) -> None:
        hp, qp = self.hp, self.qp
        inf = hp.kHighsInf
        model = hp.HighsModel()
        lp = model.lp_
        lp.num_col_, lp.num_row_ = qp.n, qp.m
        lp.col_cost_ = qp.q.copy()
        lp.col_lower_ = np.full(qp.n, -inf)
        lp.col_upper_ = np.full(qp.n, inf)
        lp.row_lower_ = np.maximum(qp.l, -inf)
        lp.row_upper_ = np.minimum(qp.u, inf)
        lp.a_matrix_.format_ = hp.MatrixFormat.kColwise
        lp.a_matrix_.start_ = qp.A.indptr
        lp.a_matrix_.index_ = qp.A.indices
        lp.a_matrix_.value_ = qp.A.data
        # HiGHS reads the lower triangle column-wise: the transpose of our upper CSC
        L = sp.csc_matrix(qp.P.T)
        L.sort_indices()
        hess = model.hessian_
        hess.dim_ = qp.n
        hess.format_ = hp.HessianFormat.kTriangular
        hess.start_ = L.indptr
        hess.index_ = L.indices
        hess.value_ = L.data
        self.h.passModel(model)

    def update(self, *, q: bool, bounds: bool, P: bool, A: bool) -> None:
        qp = self.qp
        if P:
            self._pass()
            return
        if q:
            self.h.changeColsCost(qp.n, np.arange(qp.n, dtype=np.int32), qp.q)
        if bounds:
            inf = self.hp.kHighsInf
            # The vectorised setter exists in highspy but not in its stubs.
            self.h.changeRowsBounds(qp.m, np.arange(qp.m, dtype=np.int32),  # type: ignore[attr-defined]
                                    np.maximum(qp.l, -inf), np.minimum(qp.u, inf))
        if A:
            C = qp.A.tocoo()
            for i, j, v in zip(C.row, C.col, C.data, strict=True):
                self.h.changeCoeff(int(i), int(j), float(v))

    def cold_start(self) -> None:
        self.h.clearSolver()

    def solve(self) -> tuple[np.ndarray | None, np.ndarray | None, str, str, int]:
        self.h.run()
        ms = self.h.getModelStatus()
        raw = self.h.modelStatusToString(ms)
        hp = self.hp
        st = ("solved" if ms == hp.HighsModelStatus.kOptimal
              else "inexact" if ms in (hp.HighsModelStatus.kIterationLimit,
                                       hp.HighsModelStatus.kTimeLimit)
              else "failed")
        sol = self.h.getSolution()
        info = self.h.getInfo()
        if not sol.value_valid:
            return None, None, "failed", raw, int(info.qp_iteration_count)
        # HiGHS row duals are the gradient of the optimal value w.r.t. the bound: minus
        # the OSQP-convention multiplier
        y = -np.asarray(sol.row_dual) if sol.dual_valid else np.full(self.qp.m, np.nan)
        return np.asarray(sol.col_value), y, st, raw, int(info.qp_iteration_count)


_BACKENDS: dict[str, type[_Backend]] = {"osqp": _OSQP, "daqp": _DAQP, "clarabel": _Clarabel,
                                        "piqp": _PIQP, "highs": _HiGHS}


# ------------------------------------------------------------------------------ the QP


def _csc(name: str, M: Any, shape: tuple[int, int]) -> sp.csc_matrix:
    """``M`` as a CSC matrix with sorted indices, no duplicates, explicit zeros kept."""
    if sp.issparse(M):
        C = sp.csc_matrix(M, dtype=float, copy=True)
    else:
        D = np.asarray(M, dtype=float)
        if D.ndim != 2:
            raise ValueError(f"{name} must be a 2-D matrix, got shape {D.shape}")
        C = sp.csc_matrix(D)
    if C.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {C.shape}")
    C.sum_duplicates()
    C.sort_indices()
    if not np.all(np.isfinite(C.data)):
        raise ValueError(f"{name} contains non-finite values")
    return C


def _vec(name: str, v: Any, n: int, *, allow: str = "") -> np.ndarray:
    """1-D float array of length ``n``; ``allow`` "+"/"-" admits ``+inf``/``-inf``."""
    a = np.asarray(v, dtype=float)
    if a.ndim == 0 and n == 1:
        a = a.reshape(1)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    bad = np.isnan(a) | (a == -np.inf if "-" not in allow else False) | (
        a == np.inf if "+" not in allow else False)
    if np.any(bad):
        raise ValueError(f"{name} contains non-finite values at {np.flatnonzero(bad)[:5]}")
    return a.copy()


def _positions(name: str, M: sp.csc_matrix, rows: Any, cols: Any) -> np.ndarray:
    """Positions in ``M.data`` of the structural entries ``(rows[i], cols[i])``."""
    r = np.asarray(rows, dtype=int).ravel()
    c = np.asarray(cols, dtype=int).ravel()
    if r.shape != c.shape:
        raise ValueError(f"parameter {name!r}: rows and cols must have the same length")
    out = np.empty(r.size, dtype=int)
    for k, (i, j) in enumerate(zip(r, c, strict=True)):
        if not (0 <= i < M.shape[0] and 0 <= j < M.shape[1]):
            raise ValueError(f"parameter {name!r}: entry ({i}, {j}) outside {M.shape}")
        lo, hi = M.indptr[j], M.indptr[j + 1]
        hit = lo + np.searchsorted(M.indices[lo:hi], i)
        if hit >= hi or M.indices[hit] != i:
            raise ValueError(
                f"parameter {name!r}: entry ({i}, {j}) is not in the fixed sparsity pattern "
                "(declare it as a structural, possibly explicit-zero, entry)"
            )
        out[k] = hit
    return out


@dataclass(frozen=True)
class _Parameter:
    target: str
    index: np.ndarray  # vector positions, or data positions for "A"/"P"


#: Backends that take ``P`` and ``A`` as dense arrays.
_DENSE_BACKENDS = ("daqp",)


def qp_memory(name: str, n: int, m: int, nonzeros: int, solver: str) -> ProblemSize:
    """Size of a QP with ``n`` variables, ``m`` rows and ``nonzeros`` in ``P`` and ``A`` on
    ``solver``: a dense backend (DAQP) holds ``P`` and ``A`` as ``8 (n^2 + m n)`` bytes, a
    sparse one 16 bytes per nonzero (:func:`ampc._problem_size.qp_size`)."""
    if solver in _DENSE_BACKENDS:
        entries = n * n + m * n
        return ProblemSize(what=f"the QP {name!r} on {solver} (dense: {n} variables, {m} "
                           "rows)", variables=n, constraints=m, nonzeros=entries,
                           memory=8 * entries)
    return qp_size(f"the QP {name!r} on {solver}", n, m, nonzeros)


class ParametricQP:
    """``min 0.5 z'Pz + q'z  s.t.  l <= A z <= u``, built once, parameters updated in place.

    Parameters
    ----------
    P
        ``(n, n)`` PSD cost matrix (full symmetric or upper triangle; stored upper).
    q
        ``(n,)`` linear cost.
    A
        ``(m, n)`` constraint matrix; its sparsity pattern (explicit zeros included) is
        fixed for the life of the problem.
    l, u
        ``(m,)`` bounds, ``l <= u``, ``-inf``/``+inf`` allowed, ``l == u`` for equalities.
    solver
        One of :data:`QP_SOLVERS`.
    residual_tol
        Largest primal residual of a solution reported optimal.
    settings
        Backend settings overriding this module's (tight) defaults.
    name
        Name in messages.

    Raises
    ------
    ProblemTooLargeError
        When the backend would hold more than
        :func:`ampc._problem_size.max_problem_memory` (:func:`qp_memory`), before it is
        set up.
    """

    def __init__(
        self, P: Any, q: Any, A: Any, l: Any, u: Any, *, solver: str = DEFAULT_QP_SOLVER,
        residual_tol: float = 1e-7, settings: dict[str, Any] | None = None, name: str = "qp",
    ) -> None:
        if solver not in QP_SOLVERS:
            raise ValueError(f"solver must be one of {QP_SOLVERS}, got {solver!r}")
        if not residual_tol > 0:  # inf accepted: every point the backend calls solved
            raise ValueError(f"residual_tol must be positive, got {residual_tol!r}")
        if settings is not None and not isinstance(settings, dict):
            raise TypeError("settings must be a dict of backend options")
        self.name, self.solver, self.residual_tol = name, solver, float(residual_tol)
        qv = np.asarray(q, dtype=float).ravel()
        n = qv.size
        a_shape = A.shape if sp.issparse(A) else np.shape(A)
        if len(a_shape) != 2:
            raise ValueError(f"A must be a 2-D matrix, got shape {a_shape}")
        Af = _csc("A", A, (a_shape[0], n))
        m = Af.shape[0]
        Pf = _csc("P", P, (n, n))
        asym = abs(Pf - Pf.T).max() if Pf.nnz else 0.0
        if asym > 1e-12 * max(1.0, abs(Pf).max()) and sp.tril(Pf, -1).count_nonzero():
            raise ValueError("P must be symmetric or upper triangular")
        self.n, self.m = n, m
        self.q = _vec("q", qv, n)
        self.l = _vec("l", l, m, allow="-")
        self.u = _vec("u", u, m, allow="+")
        self._check_order(np.arange(m))
        self.A = Af
        self.P = sp.triu(Pf, format="csc")
        self.P.sort_indices()
        self._refresh_P_full()
        ev = np.linalg.eigvalsh(self.P_full.toarray()) if n <= 400 else None
        if ev is not None and ev[0] < -1e-9 * max(1.0, abs(ev[-1])):
            raise ValueError(f"P must be positive semidefinite (smallest eigenvalue {ev[0]:.3g})")
        self._params: dict[str, _Parameter] = {}
        self._dirty = {"q": False, "bounds": False, "P": False, "A": False}
        check_problem_size(qp_memory(name, n, m, Pf.nnz + Af.nnz, solver))
        self._backend = _BACKENDS[solver](self, dict(settings or {}))
        self._guess: tuple[np.ndarray | None, np.ndarray | None] | None = None

    # -- data -------------------------------------------------------------------------
    def _refresh_P_full(self) -> None:
        U = self.P
        self.P_full = (U + sp.triu(U, 1, format="csc").T).tocsc()

    def _check_order(self, rows: np.ndarray) -> None:
        bad = rows[self.l[rows] > self.u[rows]]
        if bad.size:
            raise ValueError(f"{self.name}: l > u at rows {bad[:5]}")

    def add_parameter(self, name: str, target: str, index: Any) -> None:
        """Declare the named parameter ``name`` (see the module docstring for targets)."""
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"parameter name must be an identifier, got {name!r}")
        if name in self._params:
            raise ValueError(f"parameter {name!r} is already declared")
        if target in ("q", "l", "u", "bounds"):
            size = self.n if target == "q" else self.m
            idx = np.asarray(index, dtype=int).ravel()
            if np.any((idx < 0) | (idx >= size)):
                raise ValueError(f"parameter {name!r}: positions outside 0..{size - 1}")
            pos = idx
        elif target in ("A", "P"):
            if not (isinstance(index, tuple | list) and len(index) == 2):
                raise ValueError(f"parameter {name!r}: index of {target} must be (rows, cols)")
            rows, cols = (np.asarray(a, dtype=int).ravel() for a in index)
            if target == "P":  # the upper triangle holds each symmetric pair
                rows, cols = np.minimum(rows, cols), np.maximum(rows, cols)
            pos = _positions(name, self.A if target == "A" else self.P, rows, cols)
        else:
            raise ValueError(
                f"parameter {name!r}: target must be one of q, l, u, bounds, A, P; "
                f"got {target!r}"
            )
        if np.unique(pos).size != pos.size:
            raise ValueError(f"parameter {name!r}: repeated positions")
        self._params[name] = _Parameter(target, pos)

    @property
    def parameters(self) -> tuple[str, ...]:
        """Names of the declared parameters."""
        return tuple(self._params)

    def set_parameters(self, **values: Any) -> None:
        """Overwrite named parameters in place (1-D arrays in the order of their index)."""
        staged = []
        for name, v in values.items():
            if name not in self._params:
                raise KeyError(f"{self.name}: unknown parameter {name!r} "
                               f"(declared: {', '.join(self._params) or 'none'})")
            p = self._params[name]
            allow = {"l": "-", "u": "+"}.get(p.target, "")
            staged.append((p, _vec(f"parameter {name!r}", v, p.index.size, allow=allow)))
        l_new, u_new = self.l.copy(), self.u.copy()
        for p, v in staged:  # check l <= u before anything is written
            if p.target in ("l", "bounds"):
                l_new[p.index] = v
            if p.target in ("u", "bounds"):
                u_new[p.index] = v
        if np.any(l_new > u_new):
            raise ValueError(f"{self.name}: l > u at rows {np.flatnonzero(l_new > u_new)[:5]}")
        for p, v in staged:
            if p.target == "A":
                self.A.data[p.index] = v
            elif p.target == "P":
                self.P.data[p.index] = v
            elif p.target == "q":
                self.q[p.index] = v
            else:
                if p.target in ("l", "bounds"):
                    self.l[p.index] = v
                if p.target in ("u", "bounds"):
                    self.u[p.index] = v
            self._dirty[{"l": "bounds", "u": "bounds"}.get(p.target, p.target)] = True
        if self._dirty["P"]:
            self._refresh_P_full()

    def update(self, q: Any = None, l: Any = None, u: Any = None, A: Any = None,
               P: Any = None) -> None:
        """Replace whole data vectors, or matrices with the same sparsity pattern."""
        new_q = None if q is None else _vec("q", q, self.n)
        new_l = self.l if l is None else _vec("l", l, self.m, allow="-")
        new_u = self.u if u is None else _vec("u", u, self.m, allow="+")
        if np.any(new_l > new_u):
            raise ValueError(f"{self.name}: l > u at rows {np.flatnonzero(new_l > new_u)[:5]}")
        new_A = None if A is None else self._same_pattern("A", A, self.A)
        new_P = None if P is None else self._same_pattern(
            "P", sp.triu(_csc("P", P, (self.n, self.n)), format="csc"), self.P)
        if new_q is not None:
            self.q[:], self._dirty["q"] = new_q, True
        if l is not None or u is not None:
            self.l[:], self.u[:], self._dirty["bounds"] = new_l, new_u, True
        if new_A is not None:
            self.A.data[:], self._dirty["A"] = new_A, True
        if new_P is not None:
            self.P.data[:], self._dirty["P"] = new_P, True
            self._refresh_P_full()

    @staticmethod
    def _same_pattern(name: str, M: Any, ref: sp.csc_matrix) -> np.ndarray:
        C = _csc(name, M, ref.shape)
        if not (np.array_equal(C.indptr, ref.indptr) and np.array_equal(C.indices, ref.indices)):
            raise ValueError(f"{name} must keep the sparsity pattern given at construction")
        return C.data

    # -- solve ------------------------------------------------------------------------
    def warm_start(self, z: Any = None, y: Any = None) -> None:
        """Starting point for the next solve (used by OSQP; the active-set and
        interior-point backends start from their own previous state, or cold)."""
        zv = None if z is None else _vec("z", z, self.n)
        yv = None if y is None else _vec("y", y, self.m)
        self._guess = (zv, yv)

    def solve(self, warm_start: bool = True) -> QPSolution:
        """Solve with the current data; the status is checked against the residual."""
        t0 = time.perf_counter()
        if any(self._dirty.values()):
            self._backend.update(**self._dirty)
            self._dirty = dict.fromkeys(self._dirty, False)
        if not warm_start:
            self._backend.cold_start()
        elif self._guess is not None:
            self._backend.warm_start(*self._guess)
        self._guess = None
        try:
            z, y, st, raw, iters = self._backend.solve()
        except (ValueError, RuntimeError, ArithmeticError) as err:
            z, y, st, raw, iters = None, None, "failed", f"exception: {err}", -1
        elapsed = time.perf_counter() - t0
        # copies: some backends return views of their workspace, which the next solve
        # overwrites
        zv = np.full(self.n, np.nan) if z is None else np.array(z, dtype=float).ravel()
        yv = np.full(self.m, np.nan) if y is None else np.array(y, dtype=float).ravel()
        res = primal_residual(self.A, zv, self.l, self.u)
        if st == "solved" and res <= self.residual_tol:
            status = SolveStatus.OPTIMAL
        elif st == "inexact" and res <= self.residual_tol:
            status = SolveStatus.SUBOPTIMAL
        else:
            status = SolveStatus.FAILED
        obj = (float(0.5 * zv @ (self.P_full @ zv) + self.q @ zv) if np.all(np.isfinite(zv))
               else float("nan"))
        return QPSolution(zv, yv, status, raw, obj, res, iters, elapsed)
