"""Offline cost matrices and feedback gains: Riccati, Lyapunov and LMI computations.

Contents
--------
- :func:`lqr` -- discrete-time LQR gain and Riccati matrix (``scipy.linalg.solve_discrete_are``)
  with the sign convention ``u = K x``.
- :func:`lyapunov_cost` -- the matrix ``W`` of the infinite-horizon cost of an autonomous
  system, ``A' W A - W + Qbar = 0`` (thesis eq. (3.21)).
- :func:`shift_matrices`, :func:`augmented_dynamics`, :func:`augmented_stage_cost` -- the
  matrices ``E``, ``T``, ``Psi`` and ``Qbar`` of the thesis Section 3.4.3 (eqs. (3.21)-(3.22)).
- :func:`robust_cost_matrix` -- Lemma 3.2: a ``W`` with ``W >= Psi_j' W Psi_j + Qbar`` for every
  vertex matrix ``Psi_j`` (optionally ``W <= W_prev``, Assumption 3.3 / Remark 3.2), by CVXPY
  and CLARABEL.
- :func:`terminal_cost_matrix` -- the same from the vertex systems ``(A_j, B_j)``, ``K``, ``Q``,
  ``R`` and ``N``.
- :func:`common_lyapunov_matrix` -- a common quadratic Lyapunov function for a family of
  matrices (the quadratic stability required of the prestabilising gain below eq. (3.3)).
- :func:`robust_state_feedback` -- a gain ``K`` making every ``A_j + B_j K`` quadratically
  stable with a guaranteed-cost bound, via ``Y = P^{-1}``, ``K = L Y^{-1}`` (the LMI design of
  Kothare, Balakrishnan and Morari, 1996, the thesis's reference [9] for ``K``).

Only ``ampc.errors`` is imported from ampc (``lmi`` sits just above ``sets`` in the layering).
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.linalg

from ampc._problem_size import check_problem_size, sdp_size
from ampc._validation import as_array, as_int, as_matrix, as_scalar, as_spd, as_vector
from ampc.errors import InfeasibleProblemError

__all__ = [
    "CommonLyapunovResult",
    "RobustCostResult",
    "LMI_SOLVERS",
    "RobustFeedbackResult",
    "augmented_dynamics",
    "augmented_stage_cost",
    "common_lyapunov_matrix",
    "lmi_solver",
    "lqr",
    "lyapunov_cost",
    "robust_cost_matrix",
    "robust_state_feedback",
    "set_lmi_solver",
    "shift_matrices",
    "solve_lmi",
    "spectral_radius",
    "terminal_cost_matrix",
    "using_lmi_solver",
]

#: SDP solvers the LMIs can use (through CVXPY); Clarabel is the default and always
#: installed, SCS and MOSEK when present.
LMI_SOLVERS = ("CLARABEL", "SCS", "MOSEK")
_SOLVER = "CLARABEL"
log = logging.getLogger(__name__)


def lmi_solver() -> str:
    """The SDP solver the LMIs of :mod:`ampc.lmi` use now."""
    return _SOLVER


def set_lmi_solver(name: str) -> str:
    """Choose the SDP solver of every LMI of :mod:`ampc.lmi`; returns the previous one.

    Raises
    ------
    ValueError
        ``name`` not one of :data:`LMI_SOLVERS` or not installed (the installed ones are
        named).
    """
    global _SOLVER
    key = str(name).upper()
    installed = [s for s in LMI_SOLVERS if s in cp.installed_solvers()]
    if key not in installed:
        raise ValueError(f"lmi_solver must be one of the installed SDP solvers {installed}, "
                         f"got {name!r}")
    previous, _SOLVER = _SOLVER, key
    return previous


@contextlib.contextmanager
def using_lmi_solver(name: str | None) -> Iterator[None]:
    """Context in which the LMIs use ``name`` (``None``: keep the current one)."""
    if name is None:
        yield
        return
    previous = set_lmi_solver(name)
    try:
        yield
    finally:
        set_lmi_solver(previous)


def solve_lmi(problem: cp.Problem, variable: cp.Variable, what: str) -> np.ndarray:
    """Solve an offline LMI/SDP with the chosen solver (:func:`set_lmi_solver`, Clarabel by
    default); return the symmetrised value of ``variable``.

    A solver warning (CVXPY's "Solution may be inaccurate") is not passed on as a
    ``UserWarning``: it becomes one logged line (``ampc.lmi``, level INFO) naming the LMI
    and the solver -- every caller checks the returned matrix against its inequality.

    The memory CLARABEL needs is estimated from the sides of the PSD constraints first
    (:func:`ampc._problem_size.sdp_size`): a problem above the limit is refused instead
    of aborting the process.

    Raises
    ------
    ProblemTooLargeError
        When the estimate exceeds :func:`ampc._problem_size.max_problem_memory`.
    InfeasibleProblemError
        Naming ``what``, the solver and its status when the solver fails or the problem
        is not solved (infeasible, unbounded, ...), and how to choose another solver.
    """
    sides = [int(c.args[0].shape[0]) for c in problem.constraints
             if isinstance(c, cp.constraints.PSD)]
    check_problem_size(sdp_size(what, sides, sum(int(v.size) for v in problem.variables())))
    hint = (f"the SDP solver is {_SOLVER}; another one can be chosen with "
            "ampc.lmi.set_lmi_solver (or TubeMPCProblem(lmi_solver=...))")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            problem.solve(solver=_SOLVER)
        except cp.error.SolverError as exc:
            raise InfeasibleProblemError(f"{what}: solver {_SOLVER} failed ({hint})") from exc
    for w in caught:
        log.info("%s: %s reported: %s", what, _SOLVER, str(w.message).split(".")[0])
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or variable.value is None:
        raise InfeasibleProblemError(f"{what} not solved: status {problem.status!r} ({hint})")
    value = np.asarray(variable.value, dtype=float)
    return 0.5 * (value + value.T)


# --------------------------------------------------------------------------- validation


def _matrix(
    name: str,
    M: object,
    shape: tuple[int | None, int | None] | None = None,
    *,
    square: bool = False,
) -> np.ndarray:
    """``M`` as a finite non-empty 2-D float array (a scalar is ``1x1``); raise naming ``name``."""
    arr = as_array(name, M)
    arr = as_matrix(name, arr.reshape(1, 1) if arr.ndim == 0 else arr, shape, square=square)
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty")
    return arr


def _square(name: str, M: object, n: int | None = None) -> np.ndarray:
    return _matrix(name, M, None if n is None else (n, n), square=True)


def _symmetric(name: str, M: object, n: int | None = None, *, definite: str = "pd") -> np.ndarray:
    """Check ``M`` symmetric and positive (semi)definite (``definite`` in {'pd', 'psd'})."""
    return as_spd(name, _square(name, M, n), semidefinite=definite == "psd")


def spectral_radius(A: object) -> float:
    """Largest eigenvalue modulus of a square matrix ``A``."""
    arr = _square("A", A)
    return float(np.max(np.abs(np.linalg.eigvals(arr))))


def _schur(name: str, A: np.ndarray) -> None:
    rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    if not rho < 1.0:
        raise ValueError(f"{name} must be Schur stable (spectral radius {rho:.6g} >= 1)")


def _matrix_list(name: str, mats: object) -> list[np.ndarray]:
    if isinstance(mats, np.ndarray) and mats.ndim == 2:
        mats = [mats]
    if not isinstance(mats, Sequence | np.ndarray) or len(mats) == 0:
        raise ValueError(f"{name} must be a non-empty sequence of square matrices")
    out = [_square(f"{name}[{i}]", M) for i, M in enumerate(mats)]
    n = out[0].shape[0]
    for i, M in enumerate(out):
        if M.shape != (n, n):
            raise ValueError(f"{name}[{i}] has shape {M.shape}, expected {(n, n)} like {name}[0]")
    return out


def _sym(expr: cp.Expression) -> cp.Expression:
    """Symmetrise an affine expression so CVXPY accepts it as a PSD-constrained matrix."""
    return 0.5 * (expr + expr.T)


def _psd_violation(M: np.ndarray) -> float:
    """Smallest eigenvalue of the symmetric part of ``M``."""
    return float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])


# --------------------------------------------------------------------------- Riccati/Lyapunov


def lqr(A: object, B: object, Q: object, R: object) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete-time LQR: Riccati matrix ``P`` and gain ``K`` (``u = K x``).

    ``P`` solves ``P = A'PA - A'PB (R + B'PB)^{-1} B'PA + Q`` and
    ``K = -(R + B'PB)^{-1} B'PA``, so ``A + B K`` is Schur stable.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Q : (n, n) array_like, symmetric positive semidefinite
    R : (m, m) array_like, symmetric positive definite

    Returns
    -------
    P : (n, n) ndarray
        The stabilising solution of the discrete algebraic Riccati equation.
    K : (m, n) ndarray
        The optimal gain for ``u = K x``.

    Raises
    ------
    ValueError
        Shapes disagree, entries are not finite, ``Q`` is not PSD or ``R`` not PD, or no
        stabilising solution exists (``(A, B)`` not stabilisable).
    """
    A = _square("A", A)
    n = A.shape[0]
    B = _matrix("B", B, (n, None))
    m = B.shape[1]
    Q = _symmetric("Q", Q, n, definite="psd")
    R = _symmetric("R", R, m, definite="pd")
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"no stabilising Riccati solution for (A, B, Q, R): {exc}") from exc
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    if not np.max(np.abs(np.linalg.eigvals(A + B @ K))) < 1.0:
        raise ValueError("the Riccati solution does not stabilise A + B K; is (A, B) stabilisable?")
    return P, K


def lyapunov_cost(A_cl: object, Qbar: object) -> np.ndarray:
    """Cost matrix ``W`` with ``A_cl' W A_cl - W + Qbar = 0`` (thesis eq. (3.21)).

    ``x' W x = sum_{i>=0} x_i' Qbar x_i`` along ``x_{i+1} = A_cl x_i``, ``x_0 = x``.

    Parameters
    ----------
    A_cl : (n, n) array_like, Schur stable
    Qbar : (n, n) array_like, symmetric positive semidefinite

    Returns
    -------
    W : (n, n) ndarray, symmetric positive semidefinite

    Raises
    ------
    ValueError
        ``A_cl`` not Schur stable, ``Qbar`` not symmetric PSD, shapes disagree, NaN entries.
    """
    A_cl = _square("A_cl", A_cl)
    _schur("A_cl", A_cl)
    Qbar = _symmetric("Qbar", Qbar, A_cl.shape[0], definite="psd")
    # scipy solves a X a^H - X + q = 0, so pass a = A_cl' for the cost (not the Gramian).
    W = scipy.linalg.solve_discrete_lyapunov(A_cl.T, Qbar)
    return 0.5 * (W + W.T)


# --------------------------------------------------------------------------- Section 3.4.3


def shift_matrices(N: int, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """Shift matrices ``E`` and ``T`` of Section 3.4.3 for ``v = col(v_0, ..., v_{N-1})``.

    ``E v = v_0`` (``E = [I, 0, ..., 0]``, shape ``(nu, N nu)``) and ``T v = col(v_1, ...,
    v_{N-1}, 0)`` (block upper shift, shape ``(N nu, N nu)``, nilpotent), matching the
    candidate sequence ``{v_1, ..., v_{N-1}, 0}`` of Theorem 3.1.

    Raises
    ------
    ValueError
        ``N`` or ``nu`` not a positive integer.
    """
    for name, val in (("N", N), ("nu", nu)):
        as_int(name, val)
    E = np.zeros((nu, N * nu))
    E[:, :nu] = np.eye(nu)
    T = np.eye(N * nu, k=nu)
    return E, T


def augmented_dynamics(A: object, B: object, K: object, N: int) -> np.ndarray:
    """``Psi = [[A + B K, B E], [0, T]]`` of Section 3.4.3 / eq. (3.22).

    The state ``xi = col(z, v)`` evolves as ``xi+ = Psi xi`` under ``u = K z + E v``.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    K : (m, n) array_like
    N : int, the prediction horizon (length of ``v``)

    Returns
    -------
    Psi : (n + N m, n + N m) ndarray
    """
    A = _square("A", A)
    n = A.shape[0]
    B = _matrix("B", B, (n, None))
    m = B.shape[1]
    K = _matrix("K", K, (m, n))
    E, T = shift_matrices(N, m)
    top = np.hstack([A + B @ K, B @ E])
    bottom = np.hstack([np.zeros((N * m, n)), T])
    return np.vstack([top, bottom])


def augmented_stage_cost(Q: object, R: object, K: object, N: int) -> np.ndarray:
    """``Qbar = [[Q + K'RK, K'RE], [E'RK, E'RE]]`` of eq. (3.21).

    ``xi' Qbar xi = z'Qz + u'Ru`` for ``xi = col(z, v)`` and ``u = K z + E v``, so ``Qbar`` is
    PSD (not definite: it does not see ``v_1, ..., v_{N-1}``).

    Parameters
    ----------
    Q : (n, n) array_like, symmetric PSD
    R : (m, m) array_like, symmetric PD
    K : (m, n) array_like
    N : int

    Returns
    -------
    Qbar : (n + N m, n + N m) ndarray
    """
    Q = _symmetric("Q", Q, definite="psd")
    n = Q.shape[0]
    R = _symmetric("R", R, definite="pd")
    m = R.shape[0]
    K = _matrix("K", K, (m, n))
    E, _ = shift_matrices(N, m)
    KE = np.hstack([K, E])
    Qbar = scipy.linalg.block_diag(Q, np.zeros((N * m, N * m))) + KE.T @ R @ KE
    return 0.5 * (Qbar + Qbar.T)


@dataclass(frozen=True)
class RobustCostResult:
    """Result of :func:`robust_cost_matrix`.

    Attributes
    ----------
    W : ndarray
        The cost matrix of Lemma 3.2.
    objective : float
        ``trace(W)`` at the solution.
    status : str
        Solver status (``'optimal'`` or ``'optimal_inaccurate'``).
    min_slack : float
        ``min_j lambda_min(W - Psi_j' W Psi_j - Qbar)``, computed from the returned ``W``.
    min_slack_prev : float | None
        ``lambda_min(W_prev - W)`` when ``W_prev`` was given.
    """

    W: np.ndarray
    objective: float
    status: str
    min_slack: float
    min_slack_prev: float | None


def robust_cost_matrix(
    Psi: Sequence[np.ndarray] | np.ndarray,
    Qbar: object,
    W_prev: object | None = None,
    *,
    margin: float = 1e-6,
) -> RobustCostResult:
    """Lemma 3.2: a ``W`` with ``W >= Psi_j' W Psi_j + Qbar`` for every vertex ``Psi_j``.

    The thesis (eq. (3.22)) asks for a positive definite ``W_{k+1}`` with

        W_{k+1} >= Psi(theta)' W_{k+1} Psi(theta) + Qbar   for all theta in Theta_{k+1},

    ``Psi(theta) = [[phi(theta), B(theta) E], [0, T]]``, ``phi(theta) = A(theta) + B(theta) K``
    and ``Qbar = [[Q + K'RK, K'RE], [E'RK, E'RE]]`` (eq. (3.21)); build them with
    :func:`augmented_dynamics` and :func:`augmented_stage_cost`. ``Psi`` is affine in
    ``theta`` and ``Psi -> Psi' W Psi`` is matrix-convex for ``W >= 0``, so imposing the
    inequality at the vertex matrices ``Psi_j = Psi(theta^j)`` of a polytope containing
    ``Theta_{k+1}`` imposes it on the whole set. Each inequality is linear in ``W``.

    With ``W_prev`` (Assumption 3.3, Remark 3.2) the constraint ``W <= W_prev`` is added; it
    is feasible whenever ``W_prev`` solved the problem for a parameter polytope containing
    the current one (same convexity argument).

    Objective: minimise ``trace(W)``, i.e. the least conservative cost bound on average over
    initial conditions ``xi`` with unit covariance. For a single vertex the minimum-trace
    solution is the Lyapunov solution :func:`lyapunov_cost` (every feasible ``W`` dominates it).

    Parameters
    ----------
    Psi : sequence of (p, p) arrays, or one (p, p) array
        Vertex matrices; each must be Schur stable (otherwise no ``W`` exists).
    Qbar : (p, p) array_like, symmetric PSD
    W_prev : (p, p) array_like, symmetric PD, optional
    margin : float, default 1e-6
        Constraints are imposed as ``W - Psi_j' W Psi_j - Qbar >= margin I`` and
        ``W >= margin I`` so that the returned ``W`` satisfies the exact inequalities despite
        solver tolerances.

    Returns
    -------
    RobustCostResult

    Raises
    ------
    ValueError
        Bad shapes, NaN, a non-Schur vertex matrix, ``Qbar`` not PSD, negative margin.
    InfeasibleProblemError
        The LMI is infeasible (status reported), e.g. no common ``W`` for the vertices or
        ``W <= W_prev`` cannot hold, or the returned ``W`` violates the constraints.
    """
    mats = _matrix_list("Psi", Psi)
    p = mats[0].shape[0]
    for j, M in enumerate(mats):
        _schur(f"Psi[{j}]", M)
    Qbar = _symmetric("Qbar", Qbar, p, definite="psd")
    as_scalar("margin", margin, nonnegative=True)
    Wp = None if W_prev is None else _symmetric("W_prev", W_prev, p, definite="pd")

    W = cp.Variable((p, p), symmetric=True)
    eye = np.eye(p)
    cons = [W >> margin * eye]
    cons += [_sym(W - M.T @ W @ M - Qbar) >> margin * eye for M in mats]
    if Wp is not None:
        cons.append(_sym(Wp - W) >> 0)
    prob = cp.Problem(cp.Minimize(cp.trace(W)), cons)
    Wv = solve_lmi(prob, W, "Lemma 3.2 LMI")
    slack = min(_psd_violation(Wv - M.T @ Wv @ M - Qbar) for M in mats)
    slack_prev = None if Wp is None else _psd_violation(Wp - Wv)
    tol = 1e-7 * max(1.0, float(np.max(np.abs(Wv))))
    if slack < -tol or (slack_prev is not None and slack_prev < -tol):
        raise InfeasibleProblemError(
            f"Lemma 3.2 LMI: solution violates the constraints (slack {slack:.3g}, "
            f"W_prev slack {slack_prev}); status {prob.status!r}"
        )
    return RobustCostResult(
        W=Wv,
        objective=float(np.trace(Wv)),
        status=str(prob.status),
        min_slack=slack,
        min_slack_prev=slack_prev,
    )


def terminal_cost_matrix(
    vertex_pairs: Sequence[tuple[object, object]],
    K: object,
    Q: object,
    R: object,
    N: int,
    W_prev: object | None = None,
    *,
    margin: float = 1e-6,
) -> RobustCostResult:
    """Lemma 3.2 from the vertex systems: ``Psi_j`` and ``Qbar`` built, then solved.

    ``Psi_j = [[A_j + B_j K, B_j E], [0, T]]`` (:func:`augmented_dynamics`) for every
    ``(A_j, B_j)`` = ``(A(theta^j), B(theta^j))`` at the vertices ``theta^j`` of a polytope
    containing ``Theta_{k+1}``, ``Qbar`` of eq. (3.21) (:func:`augmented_stage_cost`), and
    :func:`robust_cost_matrix` (minimum trace, optional ``W <= W_prev``).

    Parameters
    ----------
    vertex_pairs : sequence of ((n, n), (n, m)) arrays
    K : (m, n) array_like, prestabilising gain (``u = K z + v``)
    Q : (n, n) symmetric PSD
    R : (m, m) symmetric PD
    N : int, prediction horizon
    W_prev : (n + N m, n + N m) array_like, optional
    margin : float

    Returns
    -------
    RobustCostResult
    """
    if not isinstance(vertex_pairs, Sequence) or len(vertex_pairs) == 0:
        raise ValueError("vertex_pairs must be a non-empty sequence of (A_j, B_j) pairs")
    Qbar = augmented_stage_cost(Q, R, K, N)
    Psi = []
    for j, pair in enumerate(vertex_pairs):
        if not isinstance(pair, Sequence) or len(pair) != 2:
            raise ValueError(f"vertex_pairs[{j}] must be a pair (A_j, B_j)")
        Psi.append(augmented_dynamics(pair[0], pair[1], K, N))
    return robust_cost_matrix(Psi, Qbar, W_prev, margin=margin)


# --------------------------------------------------------------------------- quadratic stability


@dataclass(frozen=True)
class CommonLyapunovResult:
    """Result of :func:`common_lyapunov_matrix`.

    Attributes
    ----------
    P : ndarray
        ``P >= I`` with ``A_j' P A_j <= rate**2 P`` for every ``j``.
    rate : float
        The contraction rate that was certified.
    status : str
        Solver status.
    """

    P: np.ndarray
    rate: float
    status: str


def common_lyapunov_matrix(
    matrices: Sequence[np.ndarray] | np.ndarray, rate: float = 1.0, *, margin: float = 1e-7
) -> CommonLyapunovResult:
    """A common quadratic Lyapunov matrix: ``P >= I``, ``A_j' P A_j <= rate^2 P - margin I``.

    With ``rate = 1`` this certifies quadratic stability of the convex hull ``Co{A_j}``
    (the requirement on ``phi(theta)`` below thesis eq. (3.3)); ``rate < 1`` certifies a
    contraction rate. The normalisation ``P >= I`` removes the scale invariance; the
    objective minimises ``trace(P)``.

    Parameters
    ----------
    matrices : sequence of (n, n) arrays
    rate : float in (0, 1]
    margin : float >= 0

    Returns
    -------
    CommonLyapunovResult

    Raises
    ------
    ValueError
        Bad shapes, NaN, rate outside (0, 1].
    InfeasibleProblemError
        No common quadratic Lyapunov function exists (status reported).
    """
    mats = _matrix_list("matrices", matrices)
    n = mats[0].shape[0]
    if not (0.0 < as_scalar("rate", rate) <= 1.0):
        raise ValueError(f"rate must lie in (0, 1], got {rate!r}")
    as_scalar("margin", margin, nonnegative=True)
    P = cp.Variable((n, n), symmetric=True)
    eye = np.eye(n)
    cons = [P >> eye] + [_sym(rate**2 * P - M.T @ P @ M) >> margin * eye for M in mats]
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    Pv = solve_lmi(prob, P, f"common quadratic Lyapunov LMI at rate {rate}")
    worst = min(_psd_violation(rate**2 * Pv - M.T @ Pv @ M) for M in mats)
    if worst < -1e-7 * max(1.0, float(np.max(np.abs(Pv)))):
        raise InfeasibleProblemError(
            f"common Lyapunov LMI: solution violates the constraints ({worst:.3g}); "
            f"status {prob.status!r}"
        )
    return CommonLyapunovResult(P=Pv, rate=float(rate), status=str(prob.status))


@dataclass(frozen=True)
class RobustFeedbackResult:
    """Result of :func:`robust_state_feedback`.

    Attributes
    ----------
    K : ndarray
        The gain, ``u = K x``.
    P : ndarray
        ``P = gamma Y^{-1}``: ``P >= (A_j + B_j K)' P (A_j + B_j K) + Q + K'RK`` for every ``j``,
        so ``x' P x`` bounds the infinite-horizon cost for every system in the hull.
    gamma : float
        The cost bound ``x0' P x0 <= gamma`` when ``x0`` was given, otherwise 1.
    status : str
        Solver status.
    decrease_margin : float
        ``min_j λ_min(P - Φ_j' P Φ_j)`` of the returned ``K`` and ``P``, ``Φ_j = A_j + B_j K``
        (recomputed from them, not taken from the solver): positive, or the function
        raises, so ``x' P x`` is a common Lyapunov function of every vertex.
    cost_margin : float
        ``min_j λ_min(P - Φ_j' P Φ_j - Q - K'RK)``: ``>= 0`` up to the solver's accuracy
        (``-1e-6 max|P|`` at worst in the tests); the cost bound holds with this margin.
    """

    K: np.ndarray
    P: np.ndarray
    gamma: float
    status: str
    decrease_margin: float = float("nan")
    cost_margin: float = float("nan")


def robust_state_feedback(
    vertex_pairs: Sequence[tuple[object, object]],
    Q: object,
    R: object,
    *,
    x0: object | None = None,
    u_max: float | None = None,
) -> RobustFeedbackResult:
    """Quadratically stabilising guaranteed-cost gain for ``x+ = A x + B u``, ``(A, B) in Co``.

    The LMI (Kothare, Balakrishnan, Morari 1996) in ``Y = gamma P^{-1} > 0`` and ``L = K Y``:

        [[Y,            (A_j Y + B_j L)', Y Q^{1/2}, L' R^{1/2}],
         [A_j Y + B_j L, Y,                0,         0        ],
         [Q^{1/2} Y,    0,                gamma I,   0        ],
         [R^{1/2} L,    0,                0,         gamma I  ]] >= 0   for every j,

    which is the Schur complement of ``P >= Phi_j' P Phi_j + Q + K'RK`` with
    ``Phi_j = A_j + B_j K``; then ``K = L Y^{-1}``.

    Objective: with ``x0``, minimise ``gamma`` subject to ``[[1, x0'], [x0, Y]] >= 0``
    (worst-case cost bound from ``x0``; with ``u_max`` also ``[[u_max^2 I, L], [L', Y]] >= 0``,
    the input bound on the invariant ellipsoid). Without ``x0``, ``gamma = 1`` and
    ``trace(X)`` is minimised with ``[[X, I], [I, Y]] >= 0``, i.e. ``X >= P``: the smallest
    average cost bound.

    Parameters
    ----------
    vertex_pairs : sequence of ((n, n), (n, m)) array pairs ``(A_j, B_j)``
    Q : (n, n) symmetric PD
    R : (m, m) symmetric PD
    x0 : (n,) array_like, optional
    u_max : float, optional (only with ``x0``)

    Returns
    -------
    RobustFeedbackResult

    Raises
    ------
    ValueError
        Bad shapes, NaN, ``Q``/``R`` not PD, ``u_max`` without ``x0`` or not positive.
    InfeasibleProblemError
        The LMI is infeasible (status reported).
    """
    if not isinstance(vertex_pairs, Sequence) or len(vertex_pairs) == 0:
        raise ValueError("vertex_pairs must be a non-empty sequence of (A_j, B_j) pairs")
    pairs = []
    for j, pair in enumerate(vertex_pairs):
        if not isinstance(pair, Sequence) or len(pair) != 2:
            raise ValueError(f"vertex_pairs[{j}] must be a pair (A_j, B_j)")
        Aj = _square(f"vertex_pairs[{j}][0]", pair[0])
        Bj = _matrix(f"vertex_pairs[{j}][1]", pair[1], (Aj.shape[0], None))
        pairs.append((Aj, Bj))
    n, m = pairs[0][1].shape
    for j, (Aj, Bj) in enumerate(pairs):
        if Aj.shape != (n, n) or Bj.shape != (n, m):
            raise ValueError(
                f"vertex_pairs[{j}] has shapes {Aj.shape}, {Bj.shape}; expected {(n, n)}, {(n, m)}"
            )
    Q = _symmetric("Q", Q, n, definite="pd")
    R = _symmetric("R", R, m, definite="pd")
    x0v = None
    if x0 is not None:
        x0v = as_vector("x0", as_array("x0", x0).reshape(-1), n)
    if u_max is not None:
        if x0v is None:
            raise ValueError("u_max needs x0 (the input bound holds on the ellipsoid through x0)")
        as_scalar("u_max", u_max, positive=True)

    Qh = np.real(scipy.linalg.sqrtm(Q))
    Rh = np.real(scipy.linalg.sqrtm(R))
    Y = cp.Variable((n, n), symmetric=True)
    L = cp.Variable((m, n))
    gamma = cp.Variable() if x0v is not None else 1.0
    zn, znm, zmn = np.zeros((n, n)), np.zeros((n, m)), np.zeros((m, n))
    cons = [Y >> 1e-8 * np.eye(n)]
    for Aj, Bj in pairs:
        C = Aj @ Y + Bj @ L
        M = cp.bmat(
            [
                [Y, C.T, Y @ Qh, L.T @ Rh],
                [C, Y, zn, znm],
                [Qh @ Y, zn, gamma * np.eye(n), znm],
                [Rh @ L, zmn, zmn, gamma * np.eye(m)],
            ]
        )
        cons.append(_sym(M) >> 0)
    if x0v is not None:
        cons.append(_sym(cp.bmat([[np.ones((1, 1)), x0v[None, :]], [x0v[:, None], Y]])) >> 0)
        if u_max is not None:
            cons.append(_sym(cp.bmat([[u_max**2 * np.eye(m), L], [L.T, Y]])) >> 0)
        objective = cp.Minimize(gamma)
    else:
        X = cp.Variable((n, n), symmetric=True)
        cons.append(_sym(cp.bmat([[X, np.eye(n)], [np.eye(n), Y]])) >> 0)
        objective = cp.Minimize(cp.trace(X))
    prob = cp.Problem(objective, cons)
    Yv = solve_lmi(prob, Y, "robust state feedback LMI")
    # solve_lmi returned, so the problem was solved and every variable has a value
    assert L.value is not None
    g = 1.0
    if isinstance(gamma, cp.Variable):
        assert gamma.value is not None
        g = float(gamma.value)
    K = np.linalg.solve(Yv.T, L.value.T).T
    P = g * np.linalg.inv(Yv)
    P = 0.5 * (P + P.T)
    # The solver may return "optimal_inaccurate": the certificate is checked on the
    # returned K and P themselves before the gain is handed out as stabilising.
    decrease = cost = -np.inf
    if np.all(np.isfinite(P)) and np.all(np.isfinite(K)):
        QK = Q + K.T @ R @ K
        gaps = [P - F.T @ P @ F for F in (Aj + Bj @ K for Aj, Bj in pairs)]
        decrease = min(_psd_violation(G) for G in gaps)
        cost = min(_psd_violation(G - QK) for G in gaps)
    if not (decrease > 0 and _psd_violation(P) > 0):
        raise InfeasibleProblemError(
            f"robust state feedback LMI: the returned gain is not certified stabilising "
            f"(min eig of P - Φ_j'PΦ_j over the vertices: {decrease:.3g}); status "
            f"{prob.status!r}"
        )
    return RobustFeedbackResult(K=K, P=P, gamma=g, status=str(prob.status),
                                decrease_margin=decrease, cost_margin=cost)
