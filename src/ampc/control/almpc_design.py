"""Offline design of the adaptive learning MPC of Chapter 6 (Sec. 6.4).

Inside
------
* :class:`Lemma62Data` -- the validated data of Lemma 6.2 (weights, sampling period,
  input bounds, reference speed, ``xi_u``) and ``h_f``.
* :func:`terminal_ingredients` -- ``P``, ``K``, ``epsilon`` of Lemma 6.2 from the LMIs
  (6.18) (cvxpy + CLARABEL), and :func:`check_terminal_ingredients`, the margins of
  (6.18a)-(6.18b) for given (e.g. printed) ``P``, ``K``, ``epsilon``.
* :class:`Theorem61Data` and :class:`RobustnessTuning` -- the validated data of
  Theorem 6.1 (horizon, bounds, terminal ingredients) and the tuning ``xi_x``, ``xi_e``,
  ``xi_alpha`` of the robustness constraint (6.14)-(6.15).
* :func:`feasibility_conditions` -- both sides and the margin of each recursive
  feasibility condition (6.20a)-(6.20c) of Theorem 6.1, with the constants
  ``L_check`` and ``Delta_check`` of (6.19).
* :func:`choose_robustness_parameters` -- ``xi_x``, ``xi_e``, ``xi_alpha`` satisfying
  (6.20a)-(6.20c) when the data allow it, and a statement of which condition cannot be
  met otherwise.

Design choices (the thesis leaves them open)
--------------------------------------------
(6.18b) must hold for all ``|omega| <= xi_u * omega_max``; it is affine in ``omega``
once written as a Schur complement in ``X = P^{-1}``, ``L = K X``, so it is imposed at
the two vertices ``omega = +-xi_u * omega_max``. Among the solutions we take the one of
smallest ``trace(P)`` (the least conservative terminal cost). For the data of Sec. 6.5
this gives ``P = 0.46565 I``, ``K = -0.44493 I``, i.e. the printed values: the printed
design is the *boundary* of (6.18b) (the inequality holds with equality, rounded).
``epsilon`` is then the largest value with ``Omega`` inside ``X_U`` of (6.18a):
``epsilon = min_i h_f,i / sqrt(K_i P^{-1} K_i^T)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ampc._validation import as_array, as_int, as_matrix, as_scalar, as_spd, read_only
from ampc.control.conditions import Condition
from ampc.errors import InfeasibleProblemError
from ampc.lmi import solve_lmi

__all__ = [
    "FeasibilityConditions",
    "Inequality",
    "Lemma62Data",
    "RobustnessParameters",
    "RobustnessTuning",
    "TerminalCheck",
    "TerminalIngredients",
    "Theorem61Data",
    "check_terminal_ingredients",
    "choose_robustness_parameters",
    "constraint_bound_hf",
    "feasibility_conditions",
    "lipschitz_and_deviation",
    "terminal_ingredients",
]


# --------------------------------------------------------------------------- validation
def _matrix2(name: str, M: object, *, spd: bool = False) -> np.ndarray:
    """A finite 2x2 matrix (a scalar ``a`` is ``a I``); symmetric positive definite if ``spd``."""
    a = as_array(name, M)
    if a.ndim == 0:
        a = float(a) * np.eye(2)
    return as_spd(name, a, 2) if spd else as_matrix(name, a, (2, 2))


def _require(name: str, value: object, cls: type) -> None:
    if not isinstance(value, cls):
        raise TypeError(f"{name} must be a {cls.__name__}, got {type(value).__name__}")


def _A(omega: float, dt: float) -> np.ndarray:
    """``A(omega)`` of the error dynamics (6.8)."""
    return np.array([[1.0, dt * omega], [-dt * omega, 1.0]])


def constraint_bound_hf(
    v_max: float, omega_max: float, r_min: float, v_s_max: float, xi_u: float = 1.0
) -> np.ndarray:
    """``h_f`` of Lemma 6.2: ``[xi_u v - v_s, xi_u r_min w - v_s]`` (twice, for ``H = [I, -I]^T``).

    Parameters
    ----------
    v_max, omega_max
        Input bounds ``v_check``, ``omega_check``.
    r_min
        ``r_underbar = min_{r in R0} |r|``.
    v_s_max
        ``v_s_check = max_k |v_s(k)|`` of the reference.
    xi_u
        Input scaling in ``(0, 1]``.

    Raises
    ------
    InfeasibleProblemError
        When an entry of ``h_f`` is not positive: then ``X_U`` has no interior and no
        terminal set exists (the reference is too fast for the input bounds).
    """
    v = as_scalar("v_max", v_max, positive=True)
    w = as_scalar("omega_max", omega_max, positive=True)
    r = as_scalar("r_min", r_min, positive=True)
    vs = as_scalar("v_s_max", v_s_max, nonnegative=True)
    xu = as_scalar("xi_u", xi_u, positive=True)
    if xu > 1:
        raise ValueError(f"xi_u must lie in (0, 1], got {xi_u}")
    hf2 = np.array([xu * v - vs, xu * r * w - vs])
    if np.any(hf2 <= 0):
        raise InfeasibleProblemError(
            f"h_f = {hf2} has a non-positive entry: the reference speed v_s_max = {vs} "
            f"exceeds xi_u*v_max = {xu * v} or xi_u*r_min*omega_max = {xu * r * w}"
        )
    return np.concatenate([hf2, hf2])


# --------------------------------------------------------------------------- Lemma 6.2
@dataclass(frozen=True)
class Lemma62Data:
    """The data of Lemma 6.2 (terminal ingredients (6.12), (6.13), (6.18)).

    Validated in ``__post_init__`` (each error names the field).

    Parameters
    ----------
    Q, R
        Stage weights (2x2, SPD; a scalar ``a`` means ``a I``).
    dt
        Sampling period ``delta``.
    v_max, omega_max
        Input bounds ``v_check``, ``omega_check``.
    r_min
        ``r_underbar = min_{r in R0} |r|``.
    v_s_max
        ``v_s_check = max_k |v_s(k)|`` of the reference.
    xi_u
        Input scaling in ``(0, 1]``.

    Attributes
    ----------
    h_f
        Right-hand side of ``X_U`` in (6.18a), :func:`constraint_bound_hf`.
    omega_vertex
        ``xi_u omega_max``: (6.18b) is imposed at ``omega = +-omega_vertex``.
    """

    Q: np.ndarray
    R: np.ndarray
    dt: float
    v_max: float
    omega_max: float
    r_min: float
    v_s_max: float
    xi_u: float = 1.0
    h_f: np.ndarray = field(init=False, repr=False)
    omega_vertex: float = field(init=False)

    def __post_init__(self) -> None:
        values: dict[str, object] = {
            "Q": read_only(_matrix2("Q", self.Q, spd=True), copy=False),
            "R": read_only(_matrix2("R", self.R, spd=True), copy=False),
            "dt": as_scalar("dt", self.dt, positive=True),
        }
        h_f = constraint_bound_hf(self.v_max, self.omega_max, self.r_min, self.v_s_max, self.xi_u)
        values.update(
            v_max=float(self.v_max), omega_max=float(self.omega_max), r_min=float(self.r_min),
            v_s_max=float(self.v_s_max), xi_u=float(self.xi_u), h_f=read_only(h_f, copy=False),
            omega_vertex=float(self.xi_u) * float(self.omega_max),
        )
        for key, value in values.items():
            object.__setattr__(self, key, value)


@dataclass(frozen=True)
class TerminalIngredients:
    """Terminal cost, gain and set of Lemma 6.2 (eqs. (6.12), (6.13), (6.18)).

    Attributes
    ----------
    P, K
        Terminal cost ``||p_e||_P^2`` and terminal gain (``u_e = K p_e`` in the
        terminal law, so ``p_e+ = (A(omega) + dt K) p_e``).
    epsilon
        Level of ``Omega = {||p_e||_P <= epsilon}``.
    xi_u
        Input scaling used.
    h_f
        Right-hand side of ``X_U`` in (6.18a).
    Q_bar
        ``Q + K^T R K``.
    lmi_margin
        ``-max eig[(A+dt K)^T P (A+dt K) - P + Q_bar]`` over the vertices (>= 0 means
        (6.18b) holds; ~0 because the design is the minimal ``P``).
    solver_status
        CVXPY status of the LMI.
    """

    P: np.ndarray
    K: np.ndarray
    epsilon: float
    xi_u: float
    h_f: np.ndarray
    Q_bar: np.ndarray
    lmi_margin: float
    solver_status: str


@dataclass(frozen=True)
class TerminalCheck:
    """Margins of (6.18) for a given ``P``, ``K``, ``epsilon`` (positive = holds).

    Attributes
    ----------
    decrease_margin
        ``-max_{omega vertex} max eig[(A+dt K)^T P (A+dt K) - P + Q_bar]``: (6.18b).
    containment_margin
        ``min_i (h_f,i - epsilon sqrt(K_i P^{-1} K_i^T))``: (6.18a).
    epsilon_max
        Largest ``epsilon`` with (6.18a): ``min_i h_f,i / sqrt(K_i P^{-1} K_i^T)``.
    h_f
        Right-hand side of ``X_U``.
    """

    decrease_margin: float
    containment_margin: float
    epsilon_max: float
    h_f: np.ndarray


def _decrease_margin(P: np.ndarray, K: np.ndarray, Qbar: np.ndarray, dt: float, w: float) -> float:
    worst = -np.inf
    for omega in (-w, w):
        Acl = _A(omega, dt) + dt * K
        M = Acl.T @ P @ Acl - P + Qbar
        worst = max(worst, float(np.linalg.eigvalsh(0.5 * (M + M.T)).max()))
    return -worst


def _epsilon_max(P: np.ndarray, K: np.ndarray, h_f: np.ndarray) -> float:
    HK = np.vstack([K, -K])
    Pinv = np.linalg.inv(P)
    support = np.sqrt(np.einsum("ij,jk,ik->i", HK, Pinv, HK))
    return float(np.min(h_f / support))


def check_terminal_ingredients(
    data: Lemma62Data, P: object, K: object, epsilon: float
) -> TerminalCheck:
    """Margins of the conditions (6.18a)-(6.18b) of Lemma 6.2 for given ingredients.

    Parameters
    ----------
    data
        The data of Lemma 6.2 (:class:`Lemma62Data`).
    P, K, epsilon
        The ingredients to check (e.g. the printed ``0.4656 I``, ``-0.4449 I``,
        ``0.0996``).
    """
    _require("data", data, Lemma62Data)
    Pm = _matrix2("P", P, spd=True)
    Km = _matrix2("K", K)
    eps = as_scalar("epsilon", epsilon, positive=True)
    Qbar = data.Q + Km.T @ data.R @ Km
    HK = np.vstack([Km, -Km])
    support = np.sqrt(np.einsum("ij,jk,ik->i", HK, np.linalg.inv(Pm), HK))
    return TerminalCheck(
        decrease_margin=_decrease_margin(Pm, Km, Qbar, data.dt, data.omega_vertex),
        containment_margin=float(np.min(data.h_f - eps * support)),
        epsilon_max=_epsilon_max(Pm, Km, data.h_f),
        h_f=data.h_f,
    )


def terminal_ingredients(data: Lemma62Data) -> TerminalIngredients:
    """``P``, ``K``, ``epsilon`` of Lemma 6.2 by the LMIs (6.18).

    (6.18b), ``(A(w) + dt K)^T P (A(w) + dt K) - P + Q + K^T R K <= 0`` for all
    ``|w| <= xi_u omega_max``, is written with ``X = P^{-1}``, ``L = K X`` as the Schur
    complement::

        [ X          (A X + dt L)^T   X Q^{1/2}   L^T R^{1/2} ]
        [ A X + dt L  X               0           0           ]  >= 0
        [ Q^{1/2} X   0               I           0           ]
        [ R^{1/2} L   0               0           I           ]

    which is affine in ``w`` and imposed at ``w = +-xi_u omega_max``. The objective is
    ``min trace(P)`` via ``[[Z, I], [I, X]] >= 0``. ``epsilon`` is then the largest
    level with ``Omega`` inside ``X_U`` (6.18a).

    Parameters
    ----------
    data
        Stage weights, sampling period, input bounds, ``r_min``, ``v_s_max`` and
        ``xi_u`` (:class:`Lemma62Data`; ``h_f`` is validated positive there).

    Raises
    ------
    InfeasibleProblemError
        When the LMI has no solution.
    """
    import cvxpy as cp

    _require("data", data, Lemma62Data)
    Qm, Rm, d, h_f, w = data.Q, data.R, data.dt, data.h_f, data.omega_vertex
    Qh = np.real(_sqrtm_spd(Qm))
    Rh = np.real(_sqrtm_spd(Rm))

    X = cp.Variable((2, 2), symmetric=True)
    L = cp.Variable((2, 2))
    Z = cp.Variable((2, 2), symmetric=True)
    I2 = np.eye(2)
    O = np.zeros((2, 2))
    cons = [cp.bmat([[Z, I2], [I2, X]]) >> 0, X >> 1e-8 * I2]
    for omega in (-w, w):
        AXL = _A(omega, d) @ X + d * L
        big = cp.bmat(
            [
                [X, AXL.T, X @ Qh, L.T @ Rh],
                [AXL, X, O, O],
                [Qh @ X, O, I2, O],
                [Rh @ L, O, O, I2],
            ]
        )
        cons.append(0.5 * (big + big.T) >> 0)
    prob = cp.Problem(cp.Minimize(cp.trace(Z)), cons)
    Xv = solve_lmi(prob, X, "LMI (6.18b)")
    P = np.linalg.inv(Xv)
    P = 0.5 * (P + P.T)
    K = L.value @ P
    Qbar = Qm + K.T @ Rm @ K
    eps = _epsilon_max(P, K, h_f)
    return TerminalIngredients(
        P=P,
        K=K,
        epsilon=eps,
        xi_u=data.xi_u,
        h_f=h_f,
        Q_bar=Qbar,
        lmi_margin=_decrease_margin(P, K, Qbar, d, w),
        solver_status=str(prob.status),
    )


def _sqrtm_spd(M: np.ndarray) -> np.ndarray:
    lam, V = np.linalg.eigh(M)
    return (V * np.sqrt(lam)) @ V.T


# --------------------------------------------------------------------------- Theorem 6.1
#: Ch.6's name for the shared condition record (:class:`ampc.control.conditions.Condition`);
#: its verdicts use the relative rounding tolerance :data:`ROUNDING`.
Inequality = Condition
#: Relative rounding tolerance of the (6.20) verdicts.
ROUNDING = 1e-9


@dataclass(frozen=True)
class FeasibilityConditions:
    """The recursive-feasibility conditions (6.20a)-(6.20c) of Theorem 6.1.

    Attributes
    ----------
    a, b, c
        (6.20a) ``xi_alpha T Delta e^{L(T-1)} <= epsilon (xi_x - 1)``;
        (6.20b) ``sqrt(lmax P) e^{xi_e sigma} (T + xi_x - 1) <= T xi_alpha``;
        (6.20c) ``xi_alpha sqrt(lmax(P - Q_bar)) <= sqrt(lmin P)``.
    L_check
        ``delta sqrt(2 (v^2 + w^2 r^2))`` of (6.19).
    Delta_check
        ``T w sigma + delta w sigma + d`` of (6.19).
    """

    a: Inequality
    b: Inequality
    c: Inequality
    L_check: float
    Delta_check: float

    @property
    def all_satisfied(self) -> bool:
        """True when (6.20a), (6.20b) and (6.20c) all hold."""
        return self.a.holds and self.b.holds and self.c.holds

    def as_dict(self) -> dict[str, float]:
        """Flat ``{name_lhs, name_rhs, name_margin, L_check, Delta_check}``."""
        out: dict[str, float] = {"L_check": self.L_check, "Delta_check": self.Delta_check}
        for ineq in (self.a, self.b, self.c):
            out[f"{ineq.name}_lhs"] = ineq.lhs
            out[f"{ineq.name}_rhs"] = ineq.rhs
            out[f"{ineq.name}_margin"] = ineq.margin
        return out


def lipschitz_and_deviation(
    T: int,
    dt: float,
    v_max: float,
    omega_max: float,
    r_max: float,
    sigma_max: float,
    d_max: float,
) -> tuple[float, float]:
    """``(L_check, Delta_check)`` of (6.19).

    ``L_check = delta sqrt(2 (v^2 + w^2 r^2))`` and
    ``Delta_check = T w sigma + delta w sigma + d``.
    """
    n = as_int("T", T)
    d = as_scalar("dt", dt, positive=True)
    v = as_scalar("v_max", v_max, positive=True)
    w = as_scalar("omega_max", omega_max, positive=True)
    r = as_scalar("r_max", r_max, positive=True)
    s = as_scalar("sigma_max", sigma_max, nonnegative=True)
    dd = as_scalar("d_max", d_max, nonnegative=True)
    L_check = d * math.sqrt(2.0 * (v * v + w * w * r * r))
    Delta_check = n * w * s + d * w * s + dd
    return L_check, Delta_check


def _eig_terms(P: np.ndarray, Qbar: np.ndarray) -> tuple[float, float, float]:
    lam = np.linalg.eigvalsh(P)
    lmax_pq = float(np.linalg.eigvalsh(P - Qbar).max())
    if lmax_pq <= 0:
        raise ValueError("P - Q_bar must have a positive eigenvalue (P too small for Q_bar)")
    return float(lam.min()), float(lam.max()), lmax_pq


@dataclass(frozen=True)
class Theorem61Data:
    """The data of Theorem 6.1 that the conditions (6.20a)-(6.20c) are built of.

    Validated in ``__post_init__`` (each error names the field); the derived constants
    of (6.19) and the eigenvalues the conditions need are computed there once.

    Parameters
    ----------
    T, dt
        Prediction horizon ``T`` and sampling period ``delta``.
    v_max, omega_max
        Input bounds ``v_check``, ``omega_check``.
    r_max
        ``r_check >= |r|`` on ``R0`` (Assumption 6.1).
    sigma_max
        ``sigma_check = sigma_hat(0)``, the initial estimation-error bound (Lemma 6.1).
    d_max
        ``d_check >= ||d||`` (Assumption 6.1).
    epsilon, P, Q, R, K
        Terminal level, cost and gain of Lemma 6.2 and the stage weights
        (``Q_bar = Q + K^T R K``); a scalar ``a`` for a matrix means ``a I``.

    Attributes
    ----------
    L_check, Delta_check
        The constants of (6.19), :func:`lipschitz_and_deviation`.
    Q_bar
        ``Q + K^T R K``.
    lambda_min_P, lambda_max_P, lambda_max_P_minus_Q_bar
        ``lmin(P)``, ``lmax(P)``, ``lmax(P - Q_bar)`` (the last must be positive).
    """

    T: int
    dt: float
    v_max: float
    omega_max: float
    r_max: float
    sigma_max: float
    d_max: float
    epsilon: float
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    L_check: float = field(init=False)
    Delta_check: float = field(init=False)
    Q_bar: np.ndarray = field(init=False, repr=False)
    lambda_min_P: float = field(init=False)
    lambda_max_P: float = field(init=False)
    lambda_max_P_minus_Q_bar: float = field(init=False)

    def __post_init__(self) -> None:
        values: dict[str, Any] = {
            "T": as_int("T", self.T),
            "dt": as_scalar("dt", self.dt, positive=True),
            "v_max": as_scalar("v_max", self.v_max, positive=True),
            "omega_max": as_scalar("omega_max", self.omega_max, positive=True),
            "r_max": as_scalar("r_max", self.r_max, positive=True),
            "sigma_max": as_scalar("sigma_max", self.sigma_max, nonnegative=True),
            "d_max": as_scalar("d_max", self.d_max, nonnegative=True),
            "epsilon": as_scalar("epsilon", self.epsilon, positive=True),
            "P": _matrix2("P", self.P, spd=True),
            "Q": _matrix2("Q", self.Q, spd=True),
            "R": _matrix2("R", self.R, spd=True),
            "K": _matrix2("K", self.K),
        }
        L_check, Delta_check = lipschitz_and_deviation(
            *(values[k] for k in ("T", "dt", "v_max", "omega_max", "r_max", "sigma_max", "d_max"))
        )
        P, Q, R, K = (values[k] for k in ("P", "Q", "R", "K"))
        Q_bar = Q + K.T @ R @ K
        lmin, lmax, lmax_pq = _eig_terms(P, Q_bar)
        values.update(
            L_check=L_check, Delta_check=Delta_check, Q_bar=read_only(Q_bar),
            lambda_min_P=lmin, lambda_max_P=lmax, lambda_max_P_minus_Q_bar=lmax_pq,
        )
        for key in ("P", "Q", "R", "K"):
            values[key] = read_only(values[key], copy=False)
        for key, value in values.items():
            object.__setattr__(self, key, value)


@dataclass(frozen=True)
class RobustnessTuning:
    """The tuning parameters ``xi_x``, ``xi_e``, ``xi_alpha`` of the robustness constraint.

    ``alpha(k) = exp(xi_e (sigma_check - sigma(k))) / xi_alpha`` (6.14) and the sets
    ``X(l|k)`` of (6.15), which need ``xi_x > 1``; ``xi_e >= 0`` and ``xi_alpha > 0``.
    Validated in ``__post_init__``.
    """

    xi_x: float
    xi_e: float
    xi_alpha: float

    def __post_init__(self) -> None:
        xi_x = as_scalar("xi_x", self.xi_x)
        if not xi_x > 1.0:
            raise ValueError(f"xi_x must be > 1 (the constant of (6.15)), got {self.xi_x!r}")
        object.__setattr__(self, "xi_x", xi_x)
        object.__setattr__(self, "xi_e", as_scalar("xi_e", self.xi_e, nonnegative=True))
        object.__setattr__(self, "xi_alpha", as_scalar("xi_alpha", self.xi_alpha, positive=True))


def feasibility_conditions(data: Theorem61Data, tuning: RobustnessTuning) -> FeasibilityConditions:
    """Both sides and the margin of each condition (6.20a)-(6.20c) of Theorem 6.1.

    Parameters
    ----------
    data
        Horizon, bounds and terminal ingredients (:class:`Theorem61Data`).
    tuning
        ``xi_x``, ``xi_e``, ``xi_alpha`` of (6.14)-(6.15) (:class:`RobustnessTuning`).
    """
    _require("data", data, Theorem61Data)
    _require("tuning", tuning, RobustnessTuning)
    n, eps, s = data.T, data.epsilon, data.sigma_max
    xx, xe, xa = tuning.xi_x, tuning.xi_e, tuning.xi_alpha
    a = Condition(
        "6.20a", xa * n * data.Delta_check * math.exp(data.L_check * (n - 1)), eps * (xx - 1.0),
        tolerance=ROUNDING,
    )
    b = Condition(
        "6.20b", math.sqrt(data.lambda_max_P) * math.exp(xe * s) * (n + xx - 1.0), n * xa,
        tolerance=ROUNDING,
    )
    c = Condition(
        "6.20c", xa * math.sqrt(data.lambda_max_P_minus_Q_bar), math.sqrt(data.lambda_min_P),
        tolerance=ROUNDING,
    )
    return FeasibilityConditions(
        a=a, b=b, c=c, L_check=data.L_check, Delta_check=data.Delta_check
    )


@dataclass(frozen=True)
class RobustnessParameters:
    """Outcome of :func:`choose_robustness_parameters`.

    Attributes
    ----------
    xi_x, xi_e, xi_alpha
        Chosen values (best effort when ``unsatisfiable`` is not empty).
    conditions
        The conditions (6.20a)-(6.20c) evaluated at the chosen values.
    unsatisfiable
        Names of the conditions no choice can satisfy for the data (empty if none).
    delta_admissible
        Largest ``Delta_check`` for which (6.20a)-(6.20c) can all hold with these
        ``P``, ``epsilon``, ``T`` (compare with ``conditions.Delta_check``).
    explanation
        One sentence per unsatisfiable condition.
    """

    xi_x: float
    xi_e: float
    xi_alpha: float
    conditions: FeasibilityConditions
    unsatisfiable: tuple[str, ...]
    delta_admissible: float
    explanation: str

    @property
    def tuning(self) -> RobustnessTuning:
        """The chosen values as a :class:`RobustnessTuning`."""
        return RobustnessTuning(self.xi_x, self.xi_e, self.xi_alpha)


def choose_robustness_parameters(
    data: Theorem61Data, xi_e_fraction: float = 0.5
) -> RobustnessParameters:
    """Pick ``xi_x``, ``xi_e``, ``xi_alpha`` satisfying (6.20a)-(6.20c) when possible.

    Rule: ``xi_alpha`` is the largest value (6.20c) admits,
    ``sqrt(lmin P / lmax(P - Q_bar))`` (it gives (6.20b) the most room);
    ``xi_x`` is the smallest value (6.20a) admits, ``1 + xi_alpha T Delta e^{L(T-1)} /
    epsilon``; ``xi_e`` is ``xi_e_fraction`` times the largest value (6.20b) then
    admits (``xi_e > 0`` is required by (6.14)). If (6.20a) and (6.20b) cannot hold
    together even for ``xi_e -> 0``, ``xi_x`` is set to the middle of the range (6.20b)
    admits, ``xi_e`` by the same rule, and ``"6.20a"`` is reported unsatisfiable.

    Parameters
    ----------
    data
        The data of Theorem 6.1 (:class:`Theorem61Data`).
    xi_e_fraction
        In (0, 1).
    """
    frac = as_scalar("xi_e_fraction", xi_e_fraction, positive=True)
    if frac >= 1:
        raise ValueError(f"xi_e_fraction must lie in (0, 1), got {xi_e_fraction}")
    _require("data", data, Theorem61Data)
    n, L_check, Delta_check, eps, s = (
        data.T, data.L_check, data.Delta_check, data.epsilon, data.sigma_max
    )
    lmin, lmax, lmax_pq = data.lambda_min_P, data.lambda_max_P, data.lambda_max_P_minus_Q_bar
    xi_alpha = math.sqrt(lmin / lmax_pq)
    growth = math.exp(L_check * (n - 1))
    xi_x_min = 1.0 + xi_alpha * n * Delta_check * growth / eps  # (6.20a)
    xi_x_max = n * xi_alpha / math.sqrt(lmax) - n + 1.0  # (6.20b) with xi_e = 0
    # Largest Delta for which some xi_x satisfies (6.20a) and (6.20b) (xi_e -> 0).
    delta_adm = max(0.0, eps * (xi_x_max - 1.0) / (xi_alpha * n * growth))
    unsat: list[str] = []
    notes: list[str] = []
    if xi_x_max <= 1.0:
        unsat.append("6.20b")
        notes.append(
            f"(6.20b) needs xi_x <= {xi_x_max:.4g} but (6.15) needs xi_x > 1: "
            "sqrt(lmax P) is too large for xi_alpha admitted by (6.20c)"
        )
        xi_x = 1.0 + 1e-6
    elif xi_x_min <= xi_x_max:
        xi_x = xi_x_min
    else:
        unsat.append("6.20a")
        notes.append(
            f"(6.20a) needs xi_x >= {xi_x_min:.4g} but (6.20b) allows at most "
            f"xi_x = {xi_x_max:.4g}; (6.20a) holds only for Delta_check <= "
            f"{delta_adm:.4g}, the data give Delta_check = {Delta_check:.4g}"
        )
        # Best effort: the middle of the range (6.20b) admits, so that xi_e > 0 fits.
        xi_x = 1.0 + 0.5 * (xi_x_max - 1.0)
    # Largest xi_e with (6.20b) at this xi_x, then a fraction of it (strictly inside).
    ratio = n * xi_alpha / (math.sqrt(lmax) * (n + xi_x - 1.0))
    xi_e_max = math.log(ratio) / s if (s > 0 and ratio > 1.0) else 0.0
    xi_e = frac * xi_e_max if xi_e_max > 0 else 0.0
    tuning = RobustnessTuning(xi_x=xi_x, xi_e=xi_e, xi_alpha=xi_alpha)
    return RobustnessParameters(
        xi_x=tuning.xi_x,
        xi_e=tuning.xi_e,
        xi_alpha=tuning.xi_alpha,
        conditions=feasibility_conditions(data, tuning),
        unsatisfiable=tuple(unsat),
        delta_admissible=float(delta_adm),
        explanation="; ".join(notes) if notes else "all of (6.20a)-(6.20c) hold",
    )
