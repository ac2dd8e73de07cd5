"""Lipschitz-based robust NMPC with constraint tightening and dual mode (Ch.5, Alg. 5.1).

For any continuous-time model ``xdot = f(x, u) + w`` (5.7) with a Lipschitz constant
``L`` of ``f`` in ``x`` (in the ``P``-norm) and ``||w|| <= omega_bar``:

* :func:`tightening_radius` -- the deviation bound (5.10) between the real and the
  nominal predicted state, ``omega_P / L (e^{L tau} - 1)``, ``omega_P = omega_bar
  lambda_max(sqrt P)``;
* :func:`tightened_box` -- ``X_tau = X (-) E_tau`` of (5.11) for a box ``X`` and the
  ellipsoid ``E_tau = {||x||_P <= r(tau)}`` (exact: support function of the ellipsoid);
* :func:`linearise`, :func:`terminal_ingredients` -- ``A``, ``B`` at ``(x_r, u_r)``,
  ``K`` (LQR unless given) and ``P`` from the Lyapunov equation of Remark 5.1 in the
  consistent form ``(A_K + kappa I)' P + P (A_K + kappa I) = -Q_bar``;
  :func:`printed_lyapunov_solution` solves the printed form ``(A_K + kappa I)' P (A_K +
  kappa I) = -Q_bar`` to show it has no positive-definite solution;
* :func:`terminal_level_bounds` -- the largest ``epsilon`` with ``K x_hat`` in ``U`` and
  ``x_r + Omega(epsilon)`` in ``X`` (Assumption 5.2, part 1);
* :func:`feasibility_conditions` (5.12a-c) and :func:`stability_condition` (5.15) --
  each side and the margin (``rhs - lhs``, non-negative when the condition holds);
* :class:`LipschitzRobustNMPC` -- problem P (5.9) built once on
  :class:`~ampc.control.ocp.ParametricNLP` and Algorithm 5.1 (NMPC until the error enters
  ``Omega(epsilon)``, then ``u = u_r + K x_hat``).

Discretisation of P (5.9): multiple shooting on the sampling grid ``t + j delta``,
``j = 0..N`` (``T = N delta``), inputs piecewise constant over each interval (the
sampled-data loop applies ``u*(.|t)`` on ``[t, t + delta)``); the dynamics (5.9c) and the
integral of the stage cost are integrated together by RK4 with ``rk4_steps`` substeps per
interval (the cost as an extra quadrature state), so ``J_T`` is the RK4 value of the
continuous cost. The tightened constraint (5.9d) is imposed at the nodes ``j = 1..N``
with ``X_{j delta}``, the terminal constraint (5.9e) at ``j = N``, scaled:
``||x_hat_N||_P^2 / eps^2 - 1 <= sigma``, ``sigma >= 0``, with the l1 penalty
``rho * sigma`` in the cost (exact for ``rho`` above the hard multiplier). A moderate
``rho`` keeps the approach smooth while P is infeasible; exactness for any ``rho`` comes
from the hard re-solve: when the soft solve ends with ``sigma > 0``, the hard problem
(``sigma = 0``, its own solver, warm started from the soft solution) is solved unless an
optional sound certificate says it is infeasible, and used when solved. Only a decision
whose hard problem was not solved is reported as ``slack_active`` (softened).

Optional state-input path constraints ``c(x, u) >= 0`` (:class:`PathConstraint`, our
addition: e.g. the real-image field of view of Ch.5, which depends on the attitude the
input commands) are imposed at the pairs ``(x_0, u_0)``, ``(x_j, u_{j-1})``, ``(x_j,
u_j)`` (``j = 1..N-1``) and ``(x_N, u_{N-1})`` -- the state at each node under the input
held before and after it -- and tightened like (5.11): ``c(x_bar_j, u) >= G r(j delta)``
for a ``P``-norm Lipschitz constant ``G`` of ``c`` in ``x``, so that ``c(x, u) >= 0`` for
every real state with ``||x - x_bar_j||_P <= r(j delta)``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ampc._validation import as_int, as_matrix, as_scalar, as_spd, as_vector
from ampc.control.base import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.control.conditions import Condition
from ampc.control.ocp import FallbackPolicy, ParametricNLP, shift_stages, solve_info
from ampc.control.ocp.nlp import default_options
from ampc.estimation.base import ParameterEstimate

__all__ = [
    "ConditionCheck",
    "LipschitzNMPCConfig",
    "LipschitzRobustNMPC",
    "PathConstraint",
    "TerminalIngredients",
    "feasibility_conditions",
    "linearise",
    "lipschitz_constant_p",
    "printed_lyapunov_solution",
    "stability_condition",
    "sup_p_norm_on_box",
    "terminal_ingredients",
    "terminal_level_bounds",
    "tightened_box",
    "tightening_radius",
]


# ------------------------------------------------------------ offline ingredients


def _sqrtm_max(P: np.ndarray) -> float:
    """``lambda_max(sqrt P) = sqrt(lambda_max(P))``."""
    return float(np.sqrt(np.linalg.eigvalsh(P).max()))


def tightening_radius(tau: Any, omega_bar: float, L: float, P: np.ndarray) -> np.ndarray:
    """(5.10): ``omega_P / L (e^{L tau} - 1)`` with ``omega_P = omega_bar lambda_max(sqrt P)``."""
    omega_bar = as_scalar("omega_bar", omega_bar, nonnegative=True)
    L = as_scalar("L", L, positive=True)
    P = as_spd("P", P)
    tau = np.asarray(tau, dtype=float)
    if np.any(tau < 0) or not np.all(np.isfinite(tau)):
        raise ValueError("tau must be finite and >= 0")
    return omega_bar * _sqrtm_max(P) / L * np.expm1(L * tau)


def tightened_box(
    lower: np.ndarray, upper: np.ndarray, P: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """(5.11): ``{lower <= x <= upper} (-) {||x||_P <= radius}``, exactly.

    The support function of the ellipsoid in direction ``e_i`` is ``radius *
    sqrt((P^-1)_ii)``; each bound moves inward by it. Raises ``ValueError`` if the
    tightened box is empty.
    """
    P = as_spd("P", P)
    n = P.shape[0]
    lo, hi = (np.asarray(b, dtype=float).ravel() for b in (lower, upper))
    for nm, b in (("lower", lo), ("upper", hi)):
        if b.shape != (n,) or np.any(np.isnan(b)):
            raise ValueError(f"{nm} must be {n} numbers (inf allowed), got shape {b.shape}")
    radius = as_scalar("radius", radius, nonnegative=True)
    shrink = radius * np.sqrt(np.diag(np.linalg.inv(P)))
    lo_t, hi_t = lo + shrink, hi - shrink
    if np.any(lo_t > hi_t):
        bad = np.flatnonzero(lo_t > hi_t)
        raise ValueError(f"tightened box is empty in components {bad.tolist()} (radius {radius})")
    return lo_t, hi_t


def linearise(f: ca.Function, x_r: np.ndarray, u_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A = df/dx``, ``B = df/du`` at ``(x_r, u_r)`` (Assumption 5.1)."""
    n_x, n_u = f.size1_in(0), f.size1_in(1)
    x = ca.SX.sym("x", n_x)
    u = ca.SX.sym("u", n_u)
    y = f(x, u)
    jac = ca.Function("linearisation", [x, u], [ca.jacobian(y, x), ca.jacobian(y, u)])
    A, B = jac(x_r, u_r)
    return np.array(A, dtype=float), np.array(B, dtype=float)


@dataclass(frozen=True)
class TerminalIngredients:
    """``P``, ``K``, ``kappa`` of Remark 5.1 and the matrices they come from."""

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    P: np.ndarray
    kappa: float
    Q_bar: np.ndarray
    #: ``-max Re eig(A_K)``; Remark 5.1 needs ``kappa`` below it
    kappa_limit: float

    @property
    def A_K(self) -> np.ndarray:
        """``A + B K``."""
        return self.A + self.B @ self.K


def terminal_ingredients(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    *,
    kappa: float = 0.0,
    K: np.ndarray | None = None,
) -> TerminalIngredients:
    """Remark 5.1: ``P`` from ``(A_K + kappa I)' P + P (A_K + kappa I) = -Q_bar``.

    ``Q_bar = Q + K' R K``, ``A_K = A + B K``; ``K`` defaults to the continuous LQR gain
    (``u = K x``); ``0 <= kappa < -max Re eig(A_K)`` is checked (then ``A_K + kappa I`` is
    Hurwitz and the Lyapunov equation has a unique positive-definite solution).
    """
    A = as_matrix("A", A, square=True)
    n = A.shape[0]
    B = as_matrix("B", B)
    if B.shape[0] != n:
        raise ValueError(f"B must have {n} rows, got {B.shape}")
    Q = as_spd("Q", Q)
    R = as_spd("R", R)
    if K is None:
        X = sla.solve_continuous_are(A, B, Q, R)
        K = -np.linalg.solve(R, B.T @ X)
    K = as_matrix("K", K, (B.shape[1], n))
    A_K = A + B @ K
    limit = float(-np.max(np.linalg.eigvals(A_K).real))
    kappa = as_scalar("kappa", kappa, nonnegative=True)
    if not kappa < limit:
        raise ValueError(f"kappa = {kappa} must be < -max Re eig(A + B K) = {limit} (Remark 5.1)")
    Q_bar = Q + K.T @ R @ K
    M = A_K + kappa * np.eye(n)
    P = sla.solve_continuous_lyapunov(M.T, -Q_bar)
    P = 0.5 * (P + P.T)
    return TerminalIngredients(A, B, K, P, kappa, Q_bar, limit)


def printed_lyapunov_solution(A_K: np.ndarray, Q_bar: np.ndarray, kappa: float) -> np.ndarray:
    """The solution of the *printed* equation ``M' P M = -Q_bar``, ``M = A_K + kappa I``.

    For invertible ``M`` the unique solution is ``-M^-T Q_bar M^-1``, negative definite
    when ``Q_bar`` is positive definite: the printed form of Remark 5.1 never has the
    positive-definite solution it asks for (``M' P M`` is PSD for every PSD ``P``).
    """
    A_K = as_matrix("A_K", A_K, square=True)
    M = A_K + float(kappa) * np.eye(A_K.shape[0])
    Minv = np.linalg.inv(M)
    return -Minv.T @ np.asarray(Q_bar, dtype=float) @ Minv


def terminal_level_bounds(
    P: np.ndarray,
    K: np.ndarray,
    x_r: np.ndarray,
    u_r: np.ndarray,
    x_bounds: tuple[np.ndarray, np.ndarray],
    u_bounds: tuple[np.ndarray, np.ndarray],
) -> dict[str, float]:
    """Largest ``epsilon`` with ``u_r + K x_hat`` in ``U`` and ``x_r + Omega(eps)`` in ``X``.

    ``max_{||x||_P <= eps} k_i' x = eps sqrt(k_i' P^-1 k_i)``. Returns
    ``{"epsilon_input", "epsilon_state"}``.
    """
    P = as_spd("P", P)
    Pi = np.linalg.inv(P)
    K = np.asarray(K, dtype=float)
    ulo, uhi = (np.asarray(b, dtype=float) for b in u_bounds)
    xlo, xhi = (np.asarray(b, dtype=float) for b in x_bounds)
    gain = np.sqrt(np.einsum("ij,jk,ik->i", K, Pi, K))
    room_u = np.minimum(uhi - u_r, u_r - ulo)
    room_x = np.minimum(xhi - x_r, x_r - xlo)
    with np.errstate(divide="ignore"):
        eps_u = float(np.min(np.where(gain > 0, room_u / gain, np.inf)))
    eps_x = float(np.min(room_x / np.sqrt(np.diag(Pi))))
    return {"epsilon_input": eps_u, "epsilon_state": eps_x}


def lipschitz_constant_p(jacobians: list[np.ndarray], P: np.ndarray) -> float:
    """``max_j ||P^{1/2} J_j P^{-1/2}||_2``: the ``P``-norm Lipschitz constant of ``f``
    when ``df/dx`` ranges over the convex hull of the given Jacobians (the norm is convex
    in ``J``, so its maximum over the hull is at a listed vertex)."""
    P = as_spd("P", P)
    S = np.real(sla.sqrtm(P))
    Si = np.linalg.inv(S)
    return float(max(np.linalg.norm(S @ J @ Si, 2) for J in jacobians))


def sup_p_norm_on_box(abs_bound: np.ndarray, P: np.ndarray) -> float:
    """``max ||v||_P`` over the box ``|v_i| <= abs_bound_i`` (attained at a vertex)."""
    P = as_spd("P", P)
    b = as_vector("abs_bound", abs_bound, P.shape[0])
    n = b.size
    signs = ((np.arange(2**n)[:, None] >> np.arange(n)) & 1) * 2.0 - 1.0
    V = signs * b
    return float(np.sqrt(np.max(np.einsum("ij,jk,ik->i", V, P, V))))


#: Ch.5's name for the shared condition record (:class:`ampc.control.conditions.Condition`;
#: exact verdicts, ``tolerance = 0``).
ConditionCheck = Condition


def feasibility_conditions(
    *,
    P: np.ndarray,
    Q_bar: np.ndarray,
    L: float,
    delta: float,
    horizon: float,
    omega_bar: float,
    epsilon: float,
    x_r: np.ndarray,
    x_bounds: tuple[np.ndarray, np.ndarray],
) -> dict[str, Condition]:
    """Theorem 5.1's conditions (5.12a)-(5.12c), each side as printed.

    * (5.12a) ``L <= lambda_max(sqrt P) (e^{L delta} - 1)``;
    * (5.12b) ``x_r (+) Omega(eps) subset X_{T + delta}``: per component, the extent
      ``|x_r| + eps sqrt((P^-1)_ii)`` (lhs) against the tightened bound (rhs); the
      reported pair is the component with the smallest margin;
    * (5.12c) ``eps (e^{-delta lambda_min(Q_bar) / (2 lambda_max(P))} - 1) + omega_bar
      e^{L T} <= 0``.
    """
    P = as_spd("P", P)
    L = as_scalar("L", L, positive=True)
    delta = as_scalar("delta", delta, positive=True)
    T = as_scalar("horizon", horizon, positive=True)
    w = as_scalar("omega_bar", omega_bar, nonnegative=True)
    eps = as_scalar("epsilon", epsilon, positive=True)
    lP = np.linalg.eigvalsh(P)
    lQ = np.linalg.eigvalsh(np.asarray(Q_bar, dtype=float))
    a = Condition(
        "5.12a",
        L,
        float(np.sqrt(lP.max()) * np.expm1(L * delta)),
        equation="L <= lmax(sqrt P)(e^{L delta}-1)",
    )
    xlo, xhi = (np.asarray(b, dtype=float) for b in x_bounds)
    r = float(tightening_radius(T + delta, w, L, P))
    d = np.sqrt(np.diag(np.linalg.inv(P)))
    ext_hi, lim_hi = x_r + eps * d, xhi - r * d
    ext_lo, lim_lo = -(x_r - eps * d), -(xlo + r * d)
    lhs = np.concatenate([ext_hi, ext_lo])
    rhs = np.concatenate([lim_hi, lim_lo])
    i = int(np.argmin(rhs - lhs))
    b = Condition(
        "5.12b",
        float(lhs[i]),
        float(rhs[i]),
        equation="x_r + Omega(eps) in X_{T+delta} (worst component)",
    )
    c = Condition(
        "5.12c",
        float(eps * np.expm1(-delta * lQ.min() / (2 * lP.max())) + w * np.exp(L * T)),
        0.0,
        equation="eps(e^{-delta lmin(Qbar)/(2 lmax(P))}-1) + omega_bar e^{LT} <= 0",
    )
    return {"5.12a": a, "5.12b": b, "5.12c": c}


def stability_condition(
    *,
    P: np.ndarray,
    Q: np.ndarray,
    L: float,
    delta: float,
    horizon: float,
    omega_bar: float,
    epsilon: float,
    xi: float,
) -> Condition:
    """Theorem 5.2's condition (5.15), each side as printed.

    ``2 w lmax(Q)/(L^2 lmin(P)) ((L eps + xi) e^{LT} - L eps - L T xi - xi) + 2 eps w
    e^{LT} < lmax(Q)/lmin(P) delta eps^2`` with ``xi = sup ||f||_P`` over ``X x U``.
    """
    P = as_spd("P", P)
    Q = as_spd("Q", Q)
    L = as_scalar("L", L, positive=True)
    T = as_scalar("horizon", horizon, positive=True)
    w = as_scalar("omega_bar", omega_bar, nonnegative=True)
    eps = as_scalar("epsilon", epsilon, positive=True)
    xi = as_scalar("xi", xi, nonnegative=True)
    ratio = np.linalg.eigvalsh(Q).max() / np.linalg.eigvalsh(P).min()
    lhs = 2 * w * ratio / L**2 * ((L * eps + xi) * np.exp(L * T) - L * eps - L * T * xi - xi)
    lhs += 2 * eps * w * np.exp(L * T)
    rhs = ratio * delta * eps**2
    # (5.15) is strict in Theorem 5.2
    return Condition(
        "5.15", float(lhs), float(rhs), relation="<", equation="Theorem 5.2 decrease condition"
    )


# ------------------------------------------------------------------- controller


@dataclass(frozen=True)
class PathConstraint:
    """A state-input constraint ``c(x, u) >= 0`` of problem P, tightened like (5.11).

    Attributes
    ----------
    fun
        CasADi Function ``c(x, u)`` of the two column inputs of the model, returning a
        column (every entry must be ``>= 0``).
    lipschitz
        ``G`` with ``|c_i(x + e, u) - c_i(x, u)| <= G ||e||_P`` over ``X x U``: the
        constraint at node ``j`` is ``c(x_bar_j, u) >= G r(j delta)`` (``r`` of (5.10)).
    name
        Name in reports.
    """

    fun: ca.Function
    lipschitz: float
    name: str = "path"

    def __post_init__(self) -> None:
        if not isinstance(self.fun, ca.Function) or self.fun.n_in() != 2:
            raise TypeError("PathConstraint.fun must be a casadi.Function c(x, u)")
        as_scalar("PathConstraint.lipschitz", self.lipschitz, nonnegative=True)

    @property
    def size(self) -> int:
        """Number of entries of ``c``."""
        return int(self.fun.size1_out(0))


@dataclass(frozen=True)
class LipschitzNMPCConfig:
    """Numerical settings of :class:`LipschitzRobustNMPC`.

    Attributes
    ----------
    rk4_steps
        RK4 substeps per sampling interval (dynamics and cost quadrature).
    terminal_penalty
        ``rho`` of the l1 penalty ``rho * sigma`` on the slack of the scaled terminal
        constraint ``||x_hat_N||_P^2 / eps^2 - 1 <= sigma`` (``None``: hard constraint).
    exact_check
        When the soft solve ends with ``sigma > slack_tol``, re-solve the hard problem
        (``sigma = 0``) warm-started from it and use it if it succeeds: the softened
        solution is applied only when the hard problem was not solved, so the slack is
        zero whenever the hard problem is (found) feasible, for any ``rho``.
    solver
        ``"sqp"`` (CasADi SQP + qrqp, the fast path) or ``"ipopt"``.
    jit
        Compile the NLP functions to C (falls back cleanly without a compiler).
    max_iter
        Iteration cap of each solve.
    hard_max_iter
        Iteration cap of the hard re-solve (warm started from the soft solution); a hard
        problem not solved within it counts as softened (conservative count).
    time_limit
        CPU-time cap of one IPOPT solve in seconds (``None``: half the sampling interval,
        so that a soft solve plus the hard re-solve stay within ``delta``); the SQP path is
        bounded by ``max_iter`` (CasADi's ``sqpmethod`` has no time cap).
    qp_max_iter, hard_qp_max_iter
        Iteration cap of each QP (``qrqp``) of the SQP soft solve and of the hard re-solve
        (``None``: the QP solver's default, 1000). An infeasible hard problem makes its
        QPs infeasible, and an uncapped active-set QP then runs long: these caps bound
        the work of a decision deterministically (SQP only).
    deadline
        Wall-time guard in seconds (``None``: none). A soft solve that ends after it is
        not applied: the decision is the declared fallback (``FallbackPolicy``, status
        ``FALLBACK``, ``extra["deadline_missed"]``); a hard re-solve that ends after it is
        discarded and the soft solution applied (softened, ``extra["hard_late"]``). Both
        are audited events; the iteration caps are sized so that neither happens on an
        unloaded machine, and a loop without them is deterministic for a seed.
    presolve
        Solve the soft problem once in :meth:`reset` at the initial state, so that the
        first decision is warm started like every other (the initial solve is
        initialisation, done before the loop starts).
    latch
        Algorithm 5.1: once the error enters ``Omega(eps)`` the terminal law is applied
        for good (``True``); ``False`` re-enters NMPC whenever it leaves.
    slack_tol
        A slack above this counts as a softened step.
    options
        Extra ``nlpsol`` options.
    """

    rk4_steps: int = 2
    terminal_penalty: float | None = 1.0
    exact_check: bool = True
    solver: str = "sqp"
    jit: bool = False
    max_iter: int = 50
    hard_max_iter: int = 50
    time_limit: float | None = None
    qp_max_iter: int | None = None
    hard_qp_max_iter: int | None = None
    deadline: float | None = None
    presolve: bool = False
    latch: bool = True
    slack_tol: float = 1e-6
    options: dict[str, Any] = field(default_factory=dict)


class LipschitzRobustNMPC(Controller):
    """Dual-mode robust NMPC of Algorithm 5.1 with the tightened problem P (5.9).

    Parameters
    ----------
    f
        Continuous-time nominal model ``f(x, u)``: a CasADi Function of two column inputs.
    x_r, u_r
        Equilibrium to regulate to (``f(x_r, u_r) = 0``, checked).
    x_bounds, u_bounds
        Boxes ``X``, ``U`` as ``(lower, upper)``.
    Q, R
        Stage-cost weights of ``l(x_hat, u) = ||x_hat||_Q^2 + ||u - u_r||_R^2``.
    P, K, epsilon
        Terminal weight, terminal law ``u = u_r + K x_hat`` and level of ``Omega(eps)``.
    L, omega_bar
        Lipschitz constant and disturbance bound of the tightening (5.10)-(5.11).
    delta, horizon_steps
        Sampling interval and ``N = T / delta``.
    config
        :class:`LipschitzNMPCConfig`.
    name
        Name in tables and figures.
    infeasibility_certificate
        Optional ``x -> bool``: ``True`` only when the *hard* problem P at ``x`` is
        provably infeasible (a sound certificate, e.g. a reachability bound). The hard
        re-solve is skipped at such states; the step is softened either way.
    path_constraint
        Optional :class:`PathConstraint` ``c(x, u) >= 0`` (see the module docstring).
    """

    def __init__(
        self,
        f: ca.Function,
        *,
        x_r: np.ndarray,
        u_r: np.ndarray,
        x_bounds: tuple[np.ndarray, np.ndarray],
        u_bounds: tuple[np.ndarray, np.ndarray],
        Q: np.ndarray,
        R: np.ndarray,
        P: np.ndarray,
        K: np.ndarray,
        epsilon: float,
        L: float,
        omega_bar: float,
        delta: float,
        horizon_steps: int,
        config: LipschitzNMPCConfig | None = None,
        infeasibility_certificate: Callable[[np.ndarray], bool] | None = None,
        path_constraint: PathConstraint | None = None,
        name: str = "RNMPC",
    ) -> None:
        if not isinstance(f, ca.Function):
            raise TypeError(f"f must be a casadi.Function f(x, u), got {type(f).__name__}")
        if f.n_in() < 2:
            raise ValueError("f must take (x, u)")
        self.n_x, self.n_u = int(f.size1_in(0)), int(f.size1_in(1))
        n, m = self.n_x, self.n_u
        self.cfg = config or LipschitzNMPCConfig()
        if infeasibility_certificate is not None and not callable(infeasibility_certificate):
            raise TypeError("infeasibility_certificate must be callable or None")
        self.certificate = infeasibility_certificate
        if path_constraint is not None:
            if not isinstance(path_constraint, PathConstraint):
                raise TypeError("path_constraint must be a PathConstraint or None")
            if path_constraint.fun.size1_in(0) != n or path_constraint.fun.size1_in(1) != m:
                raise ValueError(f"path_constraint.fun must take x ({n}) and u ({m})")
        self.path_constraint = path_constraint
        self.name = name
        self.x_r = as_vector("x_r", x_r, n)
        self.u_r = as_vector("u_r", u_r, m)
        resid = np.asarray(f(self.x_r, self.u_r), dtype=float).ravel()
        if np.max(np.abs(resid)) > 1e-9:
            raise ValueError(f"(x_r, u_r) is not an equilibrium: |f| = {np.max(np.abs(resid))}")
        self.x_lo, self.x_hi = (as_vector(f"x_bounds[{i}]", b, n) for i, b in enumerate(x_bounds))
        self.u_lo, self.u_hi = (as_vector(f"u_bounds[{i}]", b, m) for i, b in enumerate(u_bounds))
        if np.any(self.x_lo > self.x_hi) or np.any(self.u_lo > self.u_hi):
            raise ValueError("x_bounds / u_bounds: lower > upper")
        self.Q = as_spd("Q", Q)
        self.R = as_spd("R", R)
        self.P = as_spd("P", P)
        if self.Q.shape != (n, n) or self.P.shape != (n, n) or self.R.shape != (m, m):
            raise ValueError(f"Q, P must be {n}x{n} and R {m}x{m}")
        self.K = as_matrix("K", K, (m, n))
        self.epsilon = as_scalar("epsilon", epsilon, positive=True)
        self.L = as_scalar("L", L, positive=True)
        self.omega_bar = as_scalar("omega_bar", omega_bar, nonnegative=True)
        self.delta = as_scalar("delta", delta, positive=True)
        self.N = as_int("horizon_steps", horizon_steps)
        as_int("config.rk4_steps", self.cfg.rk4_steps)
        # (5.10)-(5.11): tightened boxes at the nodes j = 1..N (tau = j delta)
        self.radii = tightening_radius(
            self.delta * np.arange(self.N + 1), self.omega_bar, self.L, self.P
        )
        self.tightened = [tightened_box(self.x_lo, self.x_hi, self.P, r) for r in self.radii]
        self._build(f)
        self.fallback = FallbackPolicy(self.u_lo, self.u_hi, terminal_law=self.terminal_law)
        self.reset(self.x_r)

    # -- construction -----------------------------------------------------------------
    def _build(self, f: ca.Function) -> None:
        n, m, N = self.n_x, self.n_u, self.N
        h = self.delta / self.cfg.rk4_steps
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u", m)
        xr, ur = ca.DM(self.x_r), ca.DM(self.u_r)

        def aug(xx: Any, uu: Any) -> Any:
            e, du = xx - xr, uu - ur
            ell = ca.mtimes([e.T, ca.DM(self.Q), e]) + ca.mtimes([du.T, ca.DM(self.R), du])
            return f(xx, uu), ell

        xk, q = x, 0
        for _ in range(self.cfg.rk4_steps):
            k1, l1 = aug(xk, u)
            k2, l2 = aug(xk + h / 2 * k1, u)
            k3, l3 = aug(xk + h / 2 * k2, u)
            k4, l4 = aug(xk + h * k3, u)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            q = q + h / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
        self.F = ca.Function("F", [x, u], [xk, q], ["x", "u"], ["x_next", "cost"])

        U = ca.SX.sym("U", m, N)
        X = ca.SX.sym("X", n, N)
        x0 = ca.SX.sym("x0", n)
        soft = self.cfg.terminal_penalty is not None
        sig = ca.SX.sym("sigma", 1)
        J: ca.SX | int = 0
        g = []
        prev = x0
        for j in range(N):
            xn, qj = self.F(prev, U[:, j])
            J = J + qj
            g.append(xn - X[:, j])
            prev = X[:, j]
        g_path, lb_path = [], []
        pc = self.path_constraint
        if pc is not None:
            nodes = [x0, *(X[:, j] for j in range(N))]
            # (x_0, u_0), (x_j, u_{j-1}), (x_j, u_j) for j = 1..N-1, (x_N, u_{N-1})
            pairs = [(0, 0)] + [(j, i) for j in range(1, N) for i in (j - 1, j)] + [(N, N - 1)]
            for j, i in pairs:
                g_path.append(pc.fun(nodes[j], U[:, i]))
                lb_path.append(np.full(pc.size, pc.lipschitz * self.radii[j]))
        eN = X[:, N - 1] - xr
        J = J + ca.mtimes([eN.T, ca.DM(self.P), eN])
        # (5.9e) scaled by eps^2: ||x_hat_N||_P^2 / eps^2 - 1 <= sigma
        term = ca.mtimes([eN.T, ca.DM(self.P), eN]) / self.epsilon**2 - 1.0
        penalty = self.cfg.terminal_penalty
        J = J + (float(penalty) if penalty is not None else 0.0) * sig
        term = term - sig
        g.append(term)
        g.extend(g_path)
        w = ca.vertcat(ca.vec(U), ca.vec(X), sig)
        lbw = np.concatenate(
            [np.tile(self.u_lo, N)] + [self.tightened[j + 1][0] for j in range(N)] + [np.zeros(1)]
        )
        ubw = np.concatenate(
            [np.tile(self.u_hi, N)]
            + [self.tightened[j + 1][1] for j in range(N)]
            + [np.full(1, np.inf if soft else 0.0)]
        )
        lbg = np.concatenate([np.zeros(n * N), [-np.inf], *lb_path])
        ubg = np.concatenate([np.zeros(n * N + 1), np.full(sum(b.size for b in lb_path), np.inf)])

        def options(max_iter: int, qp_max_iter: int | None) -> dict[str, Any]:
            opts = dict(self.cfg.options)
            if self.cfg.solver == "sqp" and qp_max_iter is not None:
                qp = dict(default_options("sqp")["qpsol_options"])
                qp.update(opts.get("qpsol_options", {}))
                qp["max_iter"] = as_int("qp_max_iter", qp_max_iter)
                opts["qpsol_options"] = qp
            if self.cfg.solver == "ipopt":
                limit = 0.5 * self.delta if self.cfg.time_limit is None else self.cfg.time_limit
                opts.setdefault("max_cpu_time", float(limit))
                opts.setdefault("max_wall_time", float(limit))
                opts.setdefault("tol", 1e-10)
                opts.setdefault("acceptable_tol", 1e-8)
            opts.setdefault("max_iter", int(max_iter))
            return opts

        problem = (w, J, ca.vertcat(*g), {"x0": x0})
        bounds: dict[str, Any] = {"lbw": lbw, "lbg": lbg, "ubg": ubg}
        common: dict[str, Any] = {"solver": self.cfg.solver, "jit": self.cfg.jit}
        # mypy assumes two ** unpackings may also fill w, f, g, parameters (given by
        # *problem); their keys are bounds and solver settings only.
        self.nlp = ParametricNLP(  # type: ignore[misc]
            *problem,
            ubw=ubw,
            **bounds,
            **common,
            options=options(self.cfg.max_iter, self.cfg.qp_max_iter),
            name=f"{self.name}_P",
        )
        # the hard problem (sigma = 0), its own solver: capped iterations for the re-solve
        self._ubw_hard = np.concatenate([ubw[:-1], [0.0]])
        self.nlp_hard = (
            ParametricNLP(  # type: ignore[misc]
                *problem,
                ubw=self._ubw_hard,
                **bounds,
                **common,
                options=options(self.cfg.hard_max_iter, self.cfg.hard_qp_max_iter),
                name=f"{self.name}_P_hard",
            )
            if soft and self.cfg.exact_check
            else self.nlp
        )
        self._n_uw = m * N
        self._soft = soft

    # -- Algorithm 5.1 -------------------------------------------------------------------
    def terminal_law(self, x: np.ndarray) -> np.ndarray:
        """``u = u_r + K (x - x_r)`` (Assumption 5.2)."""
        return self.u_r + self.K @ (np.asarray(x, dtype=float) - self.x_r)

    def terminal_level(self, x: np.ndarray) -> float:
        """``||x - x_r||_P``: the error is in ``Omega(eps)`` when this is ``<= eps``."""
        e = np.asarray(x, dtype=float) - self.x_r
        return float(np.sqrt(e @ self.P @ e))

    def initial_guess(self, x0: np.ndarray) -> np.ndarray:
        """A dynamically consistent start: the nominal model under the clipped terminal law."""
        x = as_vector("x0", x0, self.n_x)
        X: list[np.ndarray]
        U, X = [], []
        for _ in range(self.N):
            u = np.clip(self.terminal_law(x), self.u_lo, self.u_hi)
            x = np.asarray(self.F(x, u)[0], dtype=float).ravel()
            U.append(u)
            X.append(np.clip(x, *self.tightened[len(X) + 1]))
        e = X[-1] - self.x_r
        sigma = max(0.0, float(e @ self.P @ e) / self.epsilon**2 - 1.0)
        return np.concatenate([*U, *X, [sigma if self._soft else 0.0]])

    def reset(self, x0: np.ndarray) -> None:
        """Clear warm starts and the mode; the first guess is :meth:`initial_guess`.

        With ``config.presolve`` the soft problem is solved once at ``x0`` here (before
        the loop starts, e.g. while hovering at the initial pose) and its solution and
        multipliers are the warm start of the first decision, which otherwise is the one
        cold solve of the loop.
        """
        self._w = self.initial_guess(x0)
        self._lam_w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self.in_terminal_mode = False
        self.entered_at: int | None = None
        self.fallback.reset()
        if self.cfg.presolve and self.terminal_level(x0) > self.epsilon:
            res, _, _ = self.solve(as_vector("x0", x0, self.n_x), warm=False)
            if res.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL):
                self._w = res.w.copy()
                self._lam_w, self._lam_g = res.lam_w.copy(), res.lam_g.copy()

    def solve(
        self, x: np.ndarray, warm: bool = True, hard: bool = False, w0: np.ndarray | None = None
    ) -> tuple[Any, np.ndarray, float]:
        """Solve P (5.9) at ``x`` (soft, or ``hard`` with ``sigma = 0``).

        Returns ``(NLPResult, U (N, n_u), sigma)``.
        """
        nlp = self.nlp_hard if hard else self.nlp
        start = self._w if w0 is None else w0
        res = nlp.solve(
            {"x0": x},
            w0=start,
            lam_w0=self._lam_w if warm else None,
            lam_g0=self._lam_g if warm else None,
        )
        U = res.w[: self._n_uw].reshape(self.N, self.n_u)
        return res, U, float(res.w[-1])

    def act(
        self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
    ) -> ControlAction:
        """One decision of Algorithm 5.1 at the measured state ``x``."""
        x = as_vector("x", x, self.n_x)
        level = self.terminal_level(x)
        inside = level <= self.epsilon
        if inside and self.entered_at is None:
            self.entered_at = int(k)
        if inside or (self.cfg.latch and self.in_terminal_mode):
            self.in_terminal_mode = True
            t0 = time.perf_counter()
            u = self.terminal_law(x)
            clipped = bool(np.any(u < self.u_lo) or np.any(u > self.u_hi))
            u = np.clip(u, self.u_lo, self.u_hi)
            info = SolveInfo(
                SolveStatus.NO_SOLVE,
                "terminal_law",
                time.perf_counter() - t0,
                extra={
                    "mode": "terminal",
                    "terminal_level": level,
                    "clipped": clipped,
                    "sigma": 0.0,
                    "solves": 0,
                },
            )
            return ControlAction(u[None, :], info)
        t0 = time.perf_counter()
        res, U, sigma = self.solve(x)
        duals = res  # the next soft solve is warm started with soft-problem multipliers
        solves, hard_tried, certified, hard_late = 1, False, False, False
        deadline = self.cfg.deadline
        usable = res.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL)
        missed = deadline is not None and time.perf_counter() - t0 > deadline
        need_hard = (
            self._soft
            and self.cfg.exact_check
            and not missed
            and (sigma > self.cfg.slack_tol or not usable)
        )
        if need_hard and self.certificate is not None and usable:
            certified = bool(self.certificate(x))
        if need_hard and not certified:
            hard_tried = True
            w0 = res.w.copy() if usable else self._w.copy()
            w0[-1] = 0.0
            res_h, U_h, _ = self.solve(x, warm=False, hard=True, w0=w0)
            solves += 1
            hard_late = deadline is not None and time.perf_counter() - t0 > deadline
            if res_h.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL) and not hard_late:
                res, U, sigma, usable = res_h, U_h, 0.0, True
        softened = usable and sigma > self.cfg.slack_tol
        elapsed = time.perf_counter() - t0
        info = solve_info(
            res,
            solve_time=elapsed,
            slack_active=softened and not missed,
            extra={
                "mode": "nmpc",
                "terminal_level": level,
                "sigma": sigma,
                "solves": solves,
                "hard_tried": hard_tried,
                "certified_infeasible": certified,
                "overrun": bool(elapsed > self.delta),
                "deadline_missed": bool(missed),
                "hard_late": bool(hard_late),
            },
            solver_status=f"deadline {deadline:g} s exceeded" if missed else None,
        )
        if missed:  # a late solution is not applied: the declared fallback is
            usable = False
            info = dataclasses.replace(info, status=SolveStatus.FAILED)
        if usable:
            sizes = [(self.N, self.n_u), (self.N, self.n_x)]
            self._w = shift_stages(res.w, sizes)
            # after a hard re-solve its primal point, but the soft solve's multipliers: the
            # hard terminal multiplier (up to ~3.5e3 near the feasibility boundary) exceeds
            # any multiplier of the soft problem (<= rho) and made the next SQP take 12
            # iterations instead of 2-4
            if duals.status not in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL):
                duals = res
            self._lam_w = shift_stages(duals.lam_w, sizes)
            self._lam_g = duals.lam_g.copy()
        else:
            self._lam_w = self._lam_g = None
        # interior-point bounds are met to feas_tol; the applied input is in U exactly
        U = np.clip(U, self.u_lo, self.u_hi)
        return self.fallback.action(U if usable else None, info, x, k, self.name)

    def predict(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Nominal prediction ``x(j delta)``, ``j = 0..len(U)``, under inputs ``U``."""
        out = [np.asarray(x, dtype=float)]
        for u in np.atleast_2d(U):
            out.append(np.asarray(self.F(out[-1], u)[0], dtype=float).ravel())
        return np.array(out)
