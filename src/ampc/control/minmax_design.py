"""Terminal ingredients of the min-max MPC (Assumption 2.1) and their checks with numbers.

For ``x+ = F(x, u, v, d) = f(x, u) + g(x, u) v + d`` (2.13) with zonotopes ``V``, ``D``
and the quadratic ingredients ``X_f = {x : x'Px <= c}``, ``l_f(x) = x'Px``,
``kappa_f(x) = K x``, ``l(x, u) = x'Qx + u'Ru``:

* :func:`check_terminal_ingredients` -- Assumption 2.1 (1) robust invariance of ``X_f``
  under ``kappa_f`` for all ``(v, d) ∈ V × D``, (2) ``kappa_f(X_f) ⊆ U`` (and
  ``X_f ⊆ X``), (5) the cost decrease ``l_f(F) - l_f(x) <= -l(x, kappa_f(x)) + α(d̄)``.
  The worst cases of (1) and (5) are found by optimisation (multistart IPOPT over
  ``x ∈ X_f``, ``v ∈ V``, ``d ∈ D`` from the best points of a dense sample), and the
  sampled maximum is reported beside it; (2) and ``X_f ⊆ X`` are closed form.
* :func:`design_terminal_ingredients` -- ``P`` and ``K`` from an LMI over the vertices
  of the linearisation's uncertainty ``{(A(v), B(v)) : v ∈ vert(V)}`` at the origin
  (Kothare-type guaranteed cost with ``Q`` inflated by ``1 + q_margin`` to leave room
  for the nonlinearity), then the largest level ``c`` on a grid at which every check
  passes.

Reading of (5).  Any bounded left-hand side satisfies (5) with *some* ``α(d̄)``; the
condition has content only when the decrease holds without the disturbance.  We report
``decrease_max = max_{X_f × V} [l_f(F(x, Kx, v, 0)) - l_f(x) + l(x, Kx)]`` (must be
``<= 0``) and ``alpha_dbar = max_{X_f × V × D} [l_f(F(x, Kx, v, d)) - l_f(F(x, Kx, v, 0))]``
(the ``α(d̄)`` the ingredients need).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import cvxpy as cp
import numpy as np

from ampc._validation import as_matrix, as_scalar, as_spd, as_vector
from ampc.control.ocp.nlp import ParametricNLP
from ampc.errors import InfeasibleProblemError
from ampc.lmi import solve_lmi
from ampc.sets import Zonotope

__all__ = [
    "TerminalCheck",
    "TerminalIngredients",
    "check_terminal_ingredients",
    "design_terminal_ingredients",
    "guaranteed_cost_terminal",
    "quasi_lpv_vertices",
]


@dataclass(frozen=True)
class TerminalIngredients:
    """``X_f = {x'Sx <= level}``, ``l_f(x) = x'Px``, ``kappa_f(x) = K x``.

    ``S`` defaults to ``P`` (the thesis's form ``X_f = {x'Px <= c}``); a designed ``X_f``
    may have its own shape.
    """

    P: np.ndarray
    level: float
    K: np.ndarray
    S: np.ndarray | None = None

    def __post_init__(self) -> None:
        P = as_spd("P", self.P)
        K = as_matrix("K", self.K, (None, P.shape[0]))
        S = P if self.S is None else as_spd("S", self.S)
        if S.shape != P.shape:
            raise ValueError(f"S must have the shape of P {P.shape}, got {S.shape}")
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "S", S)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "level", as_scalar("level", self.level, positive=True))

    def contains(self, x: Any, tol: float = 0.0) -> bool:
        """``x'Sx <= level (1 + tol)``."""
        xv = as_vector("x", x, self.P.shape[0])
        assert self.S is not None  # __post_init__ fills S (default P)
        return bool(xv @ self.S @ xv <= self.level * (1.0 + tol))


@dataclass(frozen=True)
class TerminalCheck:
    """Assumption 2.1 (1), (2), (5) for given ingredients, ``V`` and ``D``, in numbers.

    Attributes
    ----------
    level
        ``c`` of ``X_f = {x'Px <= c}``.
    max_next_level
        ``max F(x, Kx, v, d)' P F(x, Kx, v, d)`` over ``X_f × V × D`` (optimised).
    sampled_next_level
        The same maximum over the dense sample alone (``<= max_next_level``).
    invariance_margin
        ``(c - max_next_level) / c``; ``>= 0`` iff (1) holds.
    worst_invariance
        ``(x, v, d)`` attaining ``max_next_level``.
    input_margin
        ``min_j (u_max_j - max_{X_f} |K_j x|)``; ``>= 0`` iff (2) holds.
    state_margin
        ``min_i (x_max_i - max_{X_f} |x_i|)``; ``>= 0`` iff ``X_f ⊆ X``.
    decrease_max
        ``max [l_f(F(x, Kx, v, 0)) - l_f(x) + l(x, Kx)]`` over ``X_f × V``; ``<= 0``
        iff (5) holds at ``d = 0``.
    alpha_dbar
        ``max [l_f(F(x, Kx, v, d)) - l_f(F(x, Kx, v, 0))]``: the ``α(d̄)`` of (5).
    """

    level: float
    max_next_level: float
    sampled_next_level: float
    invariance_margin: float
    worst_invariance: tuple[np.ndarray, np.ndarray, np.ndarray]
    input_margin: float
    state_margin: float
    decrease_max: float
    alpha_dbar: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def holds(self) -> bool:
        """True when (1), (2), ``X_f ⊆ X`` and (5) at ``d = 0`` all hold."""
        return (
            self.invariance_margin >= 0.0
            and self.input_margin >= 0.0
            and self.state_margin >= 0.0
            and self.decrease_max <= 0.0
        )

    def as_dict(self) -> dict[str, Any]:
        """Numbers only (for ``summary.json``)."""
        return {
            "level": self.level,
            "max_next_level": self.max_next_level,
            "sampled_next_level": self.sampled_next_level,
            "terminal_invariance_margin": self.invariance_margin,
            "input_margin": self.input_margin,
            "state_margin": self.state_margin,
            "decrease_max": self.decrease_max,
            "alpha_dbar": self.alpha_dbar,
            "holds": self.holds,
        }


def _zono(name: str, Z: Any, dim: int) -> Zonotope:
    if not isinstance(Z, Zonotope):
        raise TypeError(f"{name} must be an ampc.sets.Zonotope, got {type(Z).__name__}")
    if Z.dim != dim:
        raise ValueError(f"{name} must have dimension {dim}, got {Z.dim}")
    return Z


class _WorstCase:
    """Multistart maximisation over ``x ∈ X_f`` (unit ball coordinates), ``v``, ``d``.

    One IPOPT NLP per objective, built once: ``x = L ζ`` with ``||ζ|| <= 1``,
    ``L = sqrt(c) P^{-1/2}`` passed as a parameter, ``v = c_V + G_V ξ_v``,
    ``d = c_D + G_D ξ_d``, ``ξ ∈ [-1, 1]``.
    """

    def __init__(
        self,
        system: Any,
        P: np.ndarray,
        S: np.ndarray,
        K: np.ndarray,
        Q: np.ndarray,
        R: np.ndarray,
        V: Zonotope,
        D: Zonotope,
    ) -> None:
        n, nv, nd = system.n_x, V.n_generators, D.n_generators
        self.n, self.nv, self.nd = n, nv, nd
        zeta = ca.SX.sym("zeta", n)
        xi_v = ca.SX.sym("xi_v", nv)
        xi_d = ca.SX.sym("xi_d", nd)
        L = ca.SX.sym("L", n, n)
        x = ca.mtimes(L, zeta)
        u = ca.mtimes(ca.DM(K), x)
        v = ca.DM(V.center) + ca.mtimes(ca.DM(V.generators), xi_v)
        d = ca.DM(D.center) + ca.mtimes(ca.DM(D.generators), xi_d)
        nom = system.f_fun(x, u) + ca.mtimes(system.g_fun(x, u), v)
        nxt = nom + d
        Pd = ca.DM(P)

        def quad(z: Any, M: Any) -> Any:
            return ca.mtimes([z.T, M, z])

        stage = quad(x, ca.DM(Q)) + quad(u, ca.DM(R))
        self.objectives = {
            "next_level": quad(nxt, ca.DM(S)),
            "decrease": quad(nom, Pd) - quad(x, Pd) + stage,
            "alpha": quad(nxt, Pd) - quad(nom, Pd),
        }
        w = ca.vertcat(zeta, xi_v, xi_d)
        self._w = w
        self._fun = {k: ca.Function(k, [w, L], [e]) for k, e in self.objectives.items()}
        lbw = np.r_[-np.ones(n), -np.ones(nv + nd)]
        self._nlp = {
            k: ParametricNLP(
                w,
                -e,
                ca.sumsqr(zeta),
                {"L": L},
                lbw=lbw,
                ubw=-lbw,
                lbg=[-np.inf],
                ubg=[1.0],
                options={"ipopt.max_iter": 200},
                name=f"worst_{k}",
            )
            for k, e in self.objectives.items()
        }

    def maximise(
        self,
        key: str,
        L: np.ndarray,
        rng: np.random.Generator,
        n_samples: int = 4000,
        n_starts: int = 12,
    ) -> tuple[float, float, np.ndarray]:
        """(optimised max, sampled max, argmax w)."""
        n, m = self.n, self.nv + self.nd
        dirs = rng.standard_normal((n_samples, n))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        radii = np.where(
            rng.uniform(size=(n_samples, 1)) < 0.6,
            1.0,
            rng.uniform(size=(n_samples, 1)) ** (1.0 / n),
        )
        xi = np.where(
            rng.uniform(size=(n_samples, m)) < 0.7,
            rng.choice([-1.0, 1.0], (n_samples, m)),
            rng.uniform(-1, 1, (n_samples, m)),
        )
        W = np.hstack([dirs * radii, xi])
        fun = self._fun[key].map(n_samples)
        vals = np.asarray(fun(W.T, ca.repmat(ca.DM(L), 1, n_samples))).ravel()
        order = np.argsort(vals)[::-1]
        best_val, best_w = float(vals[order[0]]), W[order[0]]
        sampled = best_val
        for i in order[:n_starts]:
            res = self._nlp[key].solve({"L": L}, w0=W[i])
            if res.max_violation <= 1e-7 and np.all(np.isfinite(res.w)):
                val = float(self._fun[key](res.w, L))
                if val > best_val:
                    best_val, best_w = val, res.w
        return best_val, sampled, best_w

    def split(self, w: np.ndarray, L: np.ndarray, V: Zonotope, D: Zonotope) -> tuple:
        n, nv = self.n, self.nv
        # back onto the feasible set (the solver may overshoot a bound by its tolerance)
        w = np.r_[w[:n] / max(1.0, float(np.linalg.norm(w[:n]))), np.clip(w[n:], -1.0, 1.0)]
        return (
            L @ w[:n],
            V.center + V.generators @ w[n : n + nv],
            D.center + D.generators @ w[n + nv :],
        )


def _sqrt_inv(P: np.ndarray) -> np.ndarray:
    lam, U = np.linalg.eigh(P)
    return U @ np.diag(1.0 / np.sqrt(lam)) @ U.T


def check_terminal_ingredients(
    system: Any,
    ingredients: TerminalIngredients,
    Q: Any,
    R: Any,
    V: Zonotope,
    D: Zonotope,
    x_max: Any,
    u_max: Any,
    *,
    seed: int = 0,
    n_samples: int = 4000,
    n_starts: int = 12,
    _worst: _WorstCase | None = None,
) -> TerminalCheck:
    """Assumption 2.1 (1), (2), (5) and ``X_f ⊆ X`` for the given ingredients (numbers).

    ``X = {|x_i| <= x_max_i}``, ``U = {|u_j| <= u_max_j}``.  See :class:`TerminalCheck`.
    """
    n = int(system.n_x)
    P, S, K, c = ingredients.P, ingredients.S, ingredients.K, ingredients.level
    assert S is not None  # TerminalIngredients.__post_init__ fills S (default P)
    if P.shape != (n, n):
        raise ValueError(f"P must be {n}x{n} for this system, got {P.shape}")
    Qm = as_spd("Q", Q, semidefinite=True)
    Rm = as_spd("R", R)
    V = _zono("V", V, int(system.n_v))
    D = _zono("D", D, n)
    xm = as_vector("x_max", x_max, n, allow_scalar=True)
    um = as_vector("u_max", u_max, K.shape[0], allow_scalar=True)
    Pinv = np.linalg.inv(S)
    input_margin = float(np.min(um - np.sqrt(c * np.einsum("ij,jk,ik->i", K, Pinv, K))))
    state_margin = float(np.min(xm - np.sqrt(c * np.diag(Pinv))))
    worst = _worst or _WorstCase(system, P, S, K, Qm, Rm, V, D)
    L = math.sqrt(c) * _sqrt_inv(S)
    rng = np.random.default_rng(seed)
    nxt, nxt_s, w_nxt = worst.maximise("next_level", L, rng, n_samples, n_starts)
    dec, _, _ = worst.maximise("decrease", L, rng, n_samples, n_starts)
    alpha, _, _ = worst.maximise("alpha", L, rng, n_samples, n_starts)
    return TerminalCheck(
        level=c,
        max_next_level=nxt,
        sampled_next_level=nxt_s,
        invariance_margin=(c - nxt) / c,
        worst_invariance=worst.split(w_nxt, L, V, D),
        input_margin=input_margin,
        state_margin=state_margin,
        decrease_max=dec,
        alpha_dbar=alpha,
    )


def quasi_lpv_vertices(
    system: Any, V: Zonotope, x_box: Any, u_max: Any
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Vertices ``(A_j, B_j)`` of an LDI containing ``F(x, u, v, 0) - F(0, 0, v, 0)``.

    For ``|x_i| <= x_box_i``, ``|u_j| <= u_max_j``, ``v ∈ V``::

        F(x, u, v, 0) - F(0, 0, v, 0) = Ã x + B̃ u,
        Ã = ∫_0^1 ∂F/∂x(s x, 0, v) ds,  B̃ = ∫_0^1 ∂F/∂u(x, s u, v) ds,

    and the integrands lie in the interval matrices ``[∂F/∂x](box, 0, ■V)`` and
    ``[∂F/∂u](box, U, ■V)`` (bounded by :func:`~ampc.sets.reachability.interval_evaluate`).
    The vertices are every combination of interval end points (entries with zero width
    count once).  At ``x_box -> 0`` this is the linearisation at the origin over the
    vertices of ``V``; the region makes the LDI, and with it the LMI design, valid for
    the nonlinear system on ``X_f ⊆ box``.
    """
    from itertools import product

    from ampc.sets.reachability import interval_evaluate

    n, m, nv = int(system.n_x), int(system.n_u), int(system.n_v)
    V = _zono("V", V, nv)
    xb = as_vector("x_box", x_box, n, allow_scalar=True)
    ub = as_vector("u_max", u_max, m, allow_scalar=True)
    x, u, v = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("v", nv)
    F = system.f_fun(x, u) + ca.mtimes(system.g_fun(x, u), v)
    jx = ca.Function("jac_x", [x, u, v], [ca.jacobian(F, x)])
    ju = ca.Function("jac_u", [x, u, v], [ca.jacobian(F, u)])
    vl, vu = V.bounds()
    ((ax_lo, ax_hi),) = interval_evaluate(jx, [-xb, np.zeros(m), vl], [xb, np.zeros(m), vu])
    ((bu_lo, bu_hi),) = interval_evaluate(ju, [-xb, -ub, vl], [xb, ub, vu])
    lo = np.concatenate([ax_lo.ravel(), bu_lo.ravel()])
    hi = np.concatenate([ax_hi.ravel(), bu_hi.ravel()])
    free = np.flatnonzero(hi - lo > 1e-12 * np.maximum(1.0, np.abs(hi)))
    if free.size > 12:
        raise ValueError(
            f"quasi_lpv_vertices: {free.size} uncertain entries (2^{free.size} "
            "vertices); too many for the vertex LMI"
        )
    out = []
    for corner in product(*[(lo[i], hi[i]) for i in free]):
        z = (lo + hi) / 2.0
        z[free] = corner
        out.append((z[: n * n].reshape(n, n), z[n * n :].reshape(n, m)))
    return out


def _invariant_ellipsoid_lmi(
    vertices: list[tuple[np.ndarray, np.ndarray]],
    d_half: np.ndarray,
    lam: float,
    x_box: np.ndarray,
    u_max: np.ndarray,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Largest ``{x'Sx <= 1}`` robustly invariant under ``u = Kx`` for the LDI and the box D.

    S-procedure with ``x'Sx <= 1`` (multiplier ``lam``) and ``d_i^2 <= d̄_i^2``
    (multipliers ``μ_i``, ``lam + Σ μ_i d̄_i^2 <= 1``); with ``W = S^{-1}``, ``Y = K W``:
    ``[[lam W, 0, (A W + B Y)'], [0, diag(μ), I], [A W + B Y, I, W]] ⪰ 0`` per vertex,
    ``W_ii <= x_box_i^2`` (the LDI's region), ``[[u_max_j^2, Y_j], [Y_j', W]] ⪰ 0``.
    Maximises ``log det W``; ``None`` when infeasible.
    """
    n, m = vertices[0][1].shape
    # Solve in the coordinates x = T x~, T = diag(x_box): the region is the unit box.
    T = np.diag(x_box)
    Ti = np.diag(1.0 / x_box)
    vertices = [(Ti @ A @ T, Ti @ B) for A, B in vertices]
    d_half = d_half / x_box
    x_box = np.ones(n)
    W = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    mu = cp.Variable(n, nonneg=True)
    cons = [W >> 1e-9 * np.eye(n), lam + mu @ (d_half**2) <= 1.0]
    for A, B in vertices:
        AWBY = A @ W + B @ Y
        M = cp.bmat(
            [
                [lam * W, np.zeros((n, n)), AWBY.T],
                [np.zeros((n, n)), cp.diag(mu), np.eye(n)],
                [AWBY, np.eye(n), W],
            ]
        )
        cons.append((M + M.T) / 2 >> 0)
    cons += [W[i, i] <= x_box[i] ** 2 for i in range(n)]
    for j in range(m):
        Mj = cp.bmat([[np.array([[u_max[j] ** 2]]), Y[j : j + 1, :]], [Y[j : j + 1, :].T, W]])
        cons.append((Mj + Mj.T) / 2 >> 0)
    prob = cp.Problem(cp.Maximize(cp.log_det(W)), cons)
    try:
        Wv = solve_lmi(prob, W, "invariant terminal ellipsoid")
    except InfeasibleProblemError:
        return None
    S = Ti @ np.linalg.inv(Wv) @ Ti
    return (S + S.T) / 2, np.asarray(Y.value, dtype=float) @ np.linalg.inv(Wv) @ Ti


def _terminal_cost_lmi(
    vertices: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> np.ndarray | None:
    """Smallest-trace ``P`` with ``A_cl' P A_cl - P + Q + K'RK ⪯ 0`` on every vertex."""
    n = Q.shape[0]
    P = cp.Variable((n, n), symmetric=True)
    QK = Q + K.T @ R @ K
    cons = [P >> 1e-9 * np.eye(n)]
    for A, B in vertices:
        Acl = A + B @ K
        M = Acl.T @ P @ Acl - P + QK
        cons.append((M + M.T) / 2 << 0)
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    try:
        Pv = solve_lmi(prob, P, "terminal cost (vertex Lyapunov LMI)")
    except InfeasibleProblemError:
        return None
    return (Pv + Pv.T) / 2


def _search_invariant_ellipsoid(
    system: Any,
    V: Zonotope,
    D: Zonotope,
    x_max: np.ndarray,
    u_max: np.ndarray,
    starts: list[tuple[np.ndarray, np.ndarray]],
    seed: int,
    n_samples: int = 3000,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Local search over ``(K, S)`` minimising the worst next level of ``{x'Sx <= 1}``.

    The worst case over ``V × D`` is exact at the vertices for each ``x`` (the level is
    convex in ``(v, d)``, ``F`` affine in them); ``x`` is sampled on and in the
    ellipsoid.  Input and state constraints enter as penalties.  Nelder-Mead over ``K``
    and the Cholesky factor of ``S`` from each start; returns the best ``(S, K, level)``.
    """
    from scipy.optimize import minimize

    n, m = int(system.n_x), int(system.n_u)
    rng = np.random.default_rng(seed)
    dirs = rng.standard_normal((n_samples, n))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radii = np.where(
        rng.uniform(size=n_samples) < 0.7, 1.0, rng.uniform(size=n_samples) ** (1.0 / n)
    )
    Z = dirs * radii[:, None]
    VD = [(v, d) for v in V.vertices for d in D.vertices]
    nk = len(VD) * n_samples
    Fm = system.F_fun.map(nk)
    tril = np.tril_indices(n)

    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K = p[: m * n].reshape(m, n)
        Lc = np.zeros((n, n))
        Lc[tril] = p[m * n :]
        Lc[np.diag_indices(n)] = np.exp(Lc[np.diag_indices(n)])
        return Lc @ Lc.T, K

    def pack(S: np.ndarray, K: np.ndarray) -> np.ndarray:
        Lc = np.linalg.cholesky(S)
        Lc[np.diag_indices(n)] = np.log(Lc[np.diag_indices(n)])
        return np.r_[K.ravel(), Lc[tril]]

    def worst(p: np.ndarray) -> float:
        S, K = unpack(p)
        X = Z @ _sqrt_inv(S).T
        U = X @ K.T
        Xr = np.tile(X, (len(VD), 1))
        Ur = np.tile(U, (len(VD), 1))
        Vr = np.repeat([v for v, _ in VD], n_samples, axis=0)
        Dr = np.repeat([d for _, d in VD], n_samples, axis=0)
        Y = np.asarray(Fm(Xr.T, Ur.T, Vr.T, Dr.T)).T
        level = float(np.max(np.einsum("ij,jk,ik->i", Y, S, Y)))
        pen = np.max(np.abs(U) - u_max, initial=0.0) + np.max(np.abs(X) - x_max, initial=0.0)
        return level + 10.0 * max(pen, 0.0)

    best: tuple[float, np.ndarray] | None = None
    for S0, K0 in starts:
        res = minimize(
            worst,
            pack(S0, K0),
            method="Nelder-Mead",
            options={"maxiter": 2000, "xatol": 1e-7, "fatol": 1e-9},
        )
        if best is None or res.fun < best[0]:
            best = (float(res.fun), res.x)
    assert best is not None
    S, K = unpack(best[1])
    return S, K, best[0]


def _cost_multiple_of_shape(
    system: Any,
    S: np.ndarray,
    K: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    V: Zonotope,
    seed: int,
    n_samples: int = 4000,
    safety: float = 1.2,
) -> np.ndarray | None:
    """``P = γ S`` with ``γ = safety · max l(x, Kx) / (x'Sx - F'SF)`` over ``X_f × V``.

    Then ``l_f(F) - l_f(x) + l(x, Kx) = l - γ (x'Sx - F'SF) <= 0`` at ``d = 0``
    (Assumption 2.1 (5)) wherever the sampled ratio bounds the true one; the verification
    by optimisation in :func:`check_terminal_ingredients` decides.  ``None`` when
    ``x'Sx`` does not decrease at some sampled point.
    """
    n = S.shape[0]
    rng = np.random.default_rng(seed)
    dirs = rng.standard_normal((n_samples, n))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    X = (dirs * rng.uniform(0.02, 1.0, (n_samples, 1)) ** (1.0 / n)) @ _sqrt_inv(S).T
    U = X @ K.T
    ratio = 0.0
    for v in V.vertices:
        Y = np.array([system.step(x, u, v) for x, u in zip(X, U, strict=True)])
        drop = np.einsum("ij,jk,ik->i", X, S, X) - np.einsum("ij,jk,ik->i", Y, S, Y)
        if np.any(drop <= 0.0):
            return None
        stage = np.einsum("ij,jk,ik->i", X, Q, X) + np.einsum("ij,jk,ik->i", U, R, U)
        ratio = max(ratio, float(np.max(stage / drop)))
    return safety * ratio * S


def design_terminal_ingredients(
    system: Any,
    Q: Any,
    R: Any,
    V: Zonotope,
    D: Zonotope,
    x_max: Any,
    u_max: Any,
    *,
    regions: Any = None,
    lambdas: Any = None,
    seed: int = 0,
    n_samples: int = 3000,
    n_starts: int = 8,
    search: bool = True,
) -> tuple[TerminalIngredients, TerminalCheck]:
    """Terminal ingredients satisfying Assumption 2.1 for the given ``V``, ``D``.

    For each region ``|x_i| <= r`` (``regions``) and S-procedure multiplier ``lam``
    (``lambdas``):

    1. the LDI of :func:`quasi_lpv_vertices` on the region;
    2. the largest robustly invariant ellipsoid ``X_f = {x'Sx <= 1}`` with its gain ``K``
       (:func:`_invariant_ellipsoid_lmi`: invariance for every vertex and every
       ``d ∈ ■D``, ``X_f`` inside the region, ``|Kx| <= u_max`` on ``X_f``);
    3. the terminal cost ``l_f = x'Px`` from the vertex Lyapunov LMI for that ``K``
       (Assumption 2.1 (5) at ``d = 0``).

    Among the feasible designs the one with the largest ``X_f`` (``log det S^{-1}``) whose
    :func:`check_terminal_ingredients` passes (the verification by optimisation on the
    nonlinear system) is returned with its check.

    Raises
    ------
    InfeasibleProblemError
        When no design passes.
    """
    n = int(system.n_x)
    Qm = as_spd("Q", Q, semidefinite=True)
    Rm = as_spd("R", R)
    V = _zono("V", V, int(system.n_v))
    D = _zono("D", D, n)
    xm = as_vector("x_max", x_max, n, allow_scalar=True)
    um = as_vector("u_max", u_max, int(system.n_u), allow_scalar=True)
    if not np.allclose(D.center, 0.0):
        raise ValueError("design_terminal_ingredients: D must be centred at the origin")
    for vert in V.vertices:
        if np.any(np.abs(system.step(np.zeros(n), np.zeros(int(system.n_u)), vert)) > 1e-12):
            raise ValueError(
                "design_terminal_ingredients: F(0, 0, v, 0) must vanish (f(0, 0) = 0 and "
                "g(0, 0) = 0, as (2.13) assumes)"
            )
    d_half = D.radius()
    grid_r = np.geomspace(2e-3, 1.0, 14) * xm.min() if regions is None else np.asarray(regions)
    grid_l = 1.0 - np.geomspace(0.5, 1e-3, 14) if lambdas is None else np.asarray(lambdas)
    candidates = []
    for r in grid_r:
        box = np.minimum(np.full(n, float(r)), xm)
        verts = quasi_lpv_vertices(system, V, box, um)
        for lam in grid_l:
            sol = _invariant_ellipsoid_lmi(verts, d_half, float(lam), box, um)
            if sol is None:
                continue
            S, K = sol
            P = _terminal_cost_lmi(verts, K, Qm, Rm)
            if P is not None:
                candidates.append((-float(np.linalg.slogdet(S)[1]), S, K, P))
    candidates.sort(key=lambda c: -c[0])
    for _, S, K, P in candidates:
        ing = TerminalIngredients(P, 1.0, K, S=S)
        chk = check_terminal_ingredients(
            system, ing, Qm, Rm, V, D, xm, um, seed=seed, n_samples=n_samples, n_starts=n_starts
        )
        if chk.holds:
            return ing, chk
    if not search:
        raise InfeasibleProblemError(
            f"design_terminal_ingredients: none of {len(candidates)} LMI designs passes "
            "Assumption 2.1 (1), (2), (5) on the nonlinear system for the given V and D"
        )
    # No LDI design: local search on the nonlinear system from the LMI shapes and the
    # guaranteed-cost ingredients, then the cost from the vertex LMI on X_f's box.
    P_gc, K_gc = guaranteed_cost_terminal(system, Qm, Rm, V)
    starts = [(P_gc / np.linalg.eigvalsh(P_gc).min() * 4.0, K_gc)]
    starts += [(S * 0.5, K) for _, S, K, _ in candidates[:3]]
    S, K, level = _search_invariant_ellipsoid(system, V, D, xm, um, starts, seed)
    if level >= 1.0:
        raise InfeasibleProblemError(
            "design_terminal_ingredients: no LMI design exists and the best ellipsoid found "
            f"by local search has worst next level {level:.4f} > 1 (not robustly "
            "invariant): Assumption 2.1 (1) cannot be met in this class for these V and D"
        )
    P = _cost_multiple_of_shape(system, S, K, Qm, Rm, V, seed)
    if P is None:
        raise InfeasibleProblemError(
            "design_terminal_ingredients: the searched X_f is invariant but x'Sx does not "
            "decrease without disturbance, so no l_f = γ x'Sx meets Assumption 2.1 (5)"
        )
    ing = TerminalIngredients(P, 1.0, K, S=S)
    chk = check_terminal_ingredients(
        system, ing, Qm, Rm, V, D, xm, um, seed=seed, n_samples=n_samples, n_starts=n_starts
    )
    if not chk.holds:
        raise InfeasibleProblemError(
            "design_terminal_ingredients: the searched design fails the verification: "
            f"{chk.as_dict()}"
        )
    return ing, chk


def guaranteed_cost_terminal(
    system: Any, Q: Any, R: Any, V: Zonotope
) -> tuple[np.ndarray, np.ndarray]:
    """``P, K`` of the linearisation at the origin over the vertices of ``V``.

    The guaranteed-cost LMI (Kothare, Balakrishnan, Morari 1996):
    ``(A_j + B_j K)' P (A_j + B_j K) - P + Q + K'RK ⪯ 0`` for every vertex, with
    ``W = P^{-1}``, ``Y = K W`` (Schur complement), minimising ``trace(Z)``,
    ``Z ⪰ W^{-1} = P``.  On the positive box ``V`` of Sec. 4.4 it reproduces the printed
    ``P`` and ``kappa_f`` closely, so this is what we take the thesis to have used; it
    says nothing about the nonlinearity or ``D`` (see :func:`check_terminal_ingredients`).
    """
    Qm = as_spd("Q", Q, semidefinite=True)
    Rm = as_spd("R", R)
    # The LMI is homogeneous in (Q, R) -> (s Q, s R), P -> s P: solve it at unit scale.
    scale = float(max(np.linalg.eigvalsh(Qm).max(), np.linalg.eigvalsh(Rm).max()))
    Qm, Rm = Qm / scale, Rm / scale
    n, m = int(system.n_x), int(system.n_u)
    vertices = quasi_lpv_vertices(system, V, np.zeros(n), np.zeros(m))
    W = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    Z = cp.Variable((n, n), symmetric=True)
    Qh = np.linalg.cholesky(Qm + 1e-12 * np.eye(n)).T
    Rh = np.linalg.cholesky(Rm).T
    cons = [W >> 1e-6 * np.eye(n), cp.bmat([[Z, np.eye(n)], [np.eye(n), W]]) >> 0]
    for A, B in vertices:
        AWBY = A @ W + B @ Y
        M = cp.bmat(
            [
                [W, AWBY.T, (Qh @ W).T, (Rh @ Y).T],
                [AWBY, W, np.zeros((n, n)), np.zeros((n, m))],
                [Qh @ W, np.zeros((n, n)), np.eye(n), np.zeros((n, m))],
                [Rh @ Y, np.zeros((m, n)), np.zeros((m, n)), np.eye(m)],
            ]
        )
        cons.append((M + M.T) / 2 >> 0)
    prob = cp.Problem(cp.Minimize(cp.trace(Z)), cons)
    Wv = solve_lmi(prob, W, "guaranteed-cost terminal LMI")
    P = scale * np.linalg.inv(Wv)
    return (P + P.T) / 2, np.asarray(Y.value, dtype=float) @ np.linalg.inv(Wv)
