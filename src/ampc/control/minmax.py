"""Closed-loop min-max MPC as a scenario programme: P0 (2.14)-(2.15) and P1 (4.6).

One CasADi NLP (on :class:`~ampc.control.ocp.nlp.ParametricNLP`) per open-loop length
``M ∈ {1, ..., H_max}`` is built once per controller (on first use) and serves every
problem of Chapter 4 with that ``M``: P1 with weight ``β`` (4.6), and P0 (= P1 with
``M = 1``, ``β = 1``).  Each solve takes new parameter values: the measured state, the
stage weights and the scenario values of ``v`` and ``d``.  In the NLP of ``M`` the first
``M`` inputs are one variable shared by all scenarios.  (A single NLP for every ``M``
with the coupling rows ``mask_l (u_l^s - u_l^1) = 0`` has rows that vanish for
``l >= M``; IPOPT then regularises a rank-deficient Jacobian at every iteration, and on
231 problems recorded from a closed loop it took 50 % more CPU.)

Formulation (epigraph form)
---------------------------
Scenarios ``s = 1..S`` are sequences ``(v_l^s, d_l^s)``, ``l = 0..N-1``, with
``v_l^s ∈ V_{l|t_k} = (V_{t_k} ⊕ l δ̄ B) ∩ V`` and ``d_l^s ∈ D``.  Decision variables:
the inputs ``u_l^s`` and states ``x_{l+1}^s`` of every scenario (multiple shooting), the
epigraph variable ``γ`` and, for the exact-penalty softening, slacks ``σ``::

    min γ + ρ Σ σ
    s.t. x_{l+1}^s = F(x_l^s, u_l^s, v_l^s, d_l^s),  x_0^s = x_{t_k},
         u_l^s = u_l                    for l < M        (open loop: one input for all)
         Σ_{l<M} ℓ/β + Σ_{l>=M} ℓ + ℓ_f(x_N^s) <= γ    for every s
         |u_l^s| <= u_max,  |x_l^s| <= x_max + σ,  x_N^s' S x_N^s <= c + σ.

Why per-scenario inputs after ``M`` keep the min-max structure: in the closed-loop part
the input may depend on the realised state (a policy ``μ_l(x_l)``, (2.14)).  Scenario
states differ after the first step (distinct ``(v, d)``), so per-scenario inputs
``u_l^s`` are the values ``μ_l(x_l^s)`` of a state-feedback policy on the scenario set:
the programme is the closed-loop min-max problem over that set (exact DP (2.15) on it),
and the open-loop part is shared, as (4.6) requires.  It is optimistic against the
continuum ``V × D`` only through the finite set (the thesis samples ``N_a`` points for
the same reason); the closed-loop audit checks the constraints for the true sequences at
every plant step.  The printed policy ``μ(x) = κ_f(x) + xᵀx + c`` (one free ``c``) is
not used: its ``xᵀx`` term alone is 32 at ``x_0 = [4, 4]`` against ``|u| <= 1.5``.

The first stage cost is included (``Σ_{l=0}``): the printed ``J̄_N`` starts at ``l = 1``,
which leaves ``u_0``'s cost out of P0 and disagrees with the recursion (2.15).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ampc._validation import as_int, as_scalar, as_spd, as_vector
from ampc.control.base import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.control.minmax_design import TerminalIngredients
from ampc.control.ocp.nlp import ParametricNLP
from ampc.errors import InfeasibleProblemError
from ampc.estimation.base import ParameterEstimate
from ampc.sets import Polytope, Zonotope

#: A slack above this marks a softened step (state/terminal constraint relaxed).
_SLACK_TOL = 1e-7

#: The initial guesses the solve protocol knows (MinMaxConfig.starts).
_START_NAMES = ("chain", "warm", "terminal_law", "zero", "upper", "lower", "upper_first",
                "lower_first")

__all__ = [
    "MinMaxConfig",
    "MinMaxSolution",
    "ScenarioMinMaxNLP",
    "SelfTriggeredMinMaxMPC",
    "adaptive_beta",
    "scenario_values",
]


# ----------------------------------------------------------------------------- scenarios


def _diag_directions(n: int) -> np.ndarray:
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T
    return signs


def scenario_values(
    V_tk: Polytope,
    V_box: tuple[np.ndarray, np.ndarray],
    D: Zonotope,
    delta_bar: float,
    N: int,
    *,
    d_points: str = "paired",
) -> tuple[np.ndarray, np.ndarray]:
    """Scenario sequences ``v`` ``(S, N, n_v)`` and ``d`` ``(S, N, n_x)``.

    ``v``-points: the centre of ``V_{t_k}`` (mean of its vertices) and its support points
    in the ``2^{n_v}`` diagonal directions ``σ``; at stage ``l`` each is moved by
    ``l δ̄ sign(σ)`` and clipped to the box ``V``, which keeps it in
    ``V_{l|t_k} = (V_{t_k} ⊕ l δ̄ B) ∩ V`` (each coordinate moves at most ``l δ̄`` and
    stays in ``V``).  ``d_points="paired"`` (default, ``N_a = 1 + 2^{n_v}`` scenarios
    as the thesis's ``N_a = 5``): the centre with the centre of ``D`` and each support
    point with one vertex of ``D``; ``"corners"`` / ``"corners+centre"``: every
    ``v``-point with every vertex of ``D`` (and its centre).  ``d`` is constant over
    the horizon.
    """
    lb, ub = V_box
    verts = V_tk.vertices
    dirs = _diag_directions(V_tk.dim)
    base = [verts.mean(axis=0)] + [verts[int(np.argmax(verts @ s))] for s in dirs]
    moves = [np.zeros(V_tk.dim)] + [np.sign(s) for s in dirs]
    steps = delta_bar * np.arange(N)[:, None]
    v_pts = [
        np.clip(b[None, :] + steps * m[None, :], lb, ub) for b, m in zip(base, moves, strict=True)
    ]
    d_list = list(D.vertices)
    v_out, d_out = [], []
    if d_points == "paired":
        # N_a = 1 + 2^{n_v} scenarios: the centre with d = centre of D, and each
        # diagonal support point with one vertex of D (cycled).
        pairs = [(v_pts[0], D.center)] + [
            (vp, d_list[i % len(d_list)]) for i, vp in enumerate(v_pts[1:])
        ]
    elif d_points in ("corners", "corners+centre"):
        if d_points == "corners+centre":
            d_list.append(D.center)
        pairs = [(vp, dp) for vp in v_pts for dp in d_list]
    else:
        raise ValueError(
            f"d_points must be 'paired', 'corners' or 'corners+centre', got {d_points!r}"
        )
    for vp, dp in pairs:
        v_out.append(vp)
        d_out.append(np.repeat(np.asarray(dp)[None, :], N, axis=0))
    return np.array(v_out), np.array(d_out)


def adaptive_beta(beta_bar: float, xi_bar: float, xi: float) -> float:
    """``β_{t_k} = β̄ exp(ξ̄ - ξ_{t_k})``, eq. (4.8)."""
    return float(beta_bar * np.exp(xi_bar - xi))


# ------------------------------------------------------------------------------ the NLP


@dataclass(frozen=True)
class MinMaxSolution:
    """One solve of :class:`ScenarioMinMaxNLP`.

    ``value`` is the optimal objective ``γ + ρ Σ σ`` (the ``V_N^M`` compared by (4.7))
    with the slacks clipped at zero (see :meth:`ScenarioMinMaxNLP.solve`),
    ``inputs`` the first scenario's inputs ``(N, n_u)`` (the shared open-loop part is the
    first ``M`` rows), ``states`` ``(S, N + 1, n_x)``, ``slack`` the largest slack.
    """

    value: float
    gamma: float
    inputs: np.ndarray
    states: np.ndarray
    slack: float
    status: str
    solver_status: str
    solve_time: float
    iterations: int
    w: np.ndarray


class ScenarioMinMaxNLP:
    """The scenario programme of P1 (4.6) / P0 (2.14), built once (module docstring)."""

    def __init__(
        self,
        system: Any,
        Q: Any,
        R: Any,
        N: int,
        terminal: TerminalIngredients,
        x_max: Any,
        u_max: Any,
        n_scenarios: int,
        *,
        penalty: float = 1e4,
        solver: str = "ipopt",
        options: dict[str, Any] | None = None,
        jit: bool = False,
    ) -> None:
        n, m, nv = int(system.n_x), int(system.n_u), int(system.n_v)
        self.n_x, self.n_u, self.n_v = n, m, nv
        self.N = as_int("N", N, minimum=1)
        self.S = as_int("n_scenarios", n_scenarios, minimum=1)
        Qm = as_spd("Q", Q, semidefinite=True)
        Rm = as_spd("R", R)
        self.x_max = as_vector("x_max", x_max, n, allow_scalar=True)
        self.u_max = as_vector("u_max", u_max, m, allow_scalar=True)
        self.terminal = terminal
        self.penalty = as_scalar("penalty", penalty, positive=True)
        opts: dict[str, Any] = (
            # Adaptive barrier update (Mehrotra's probing): on problems drawn from the closed
            # loop it ends at the best local minimum of a 10-start reference more often
            # than the monotone default (benchmarks/ch4.py; docs/reproduction.md, Ch.4).
            {"ipopt.max_iter": 400, "ipopt.tol": 1e-8, "ipopt.acceptable_tol": 1e-6,
             "ipopt.mu_strategy": "adaptive"}
            if solver == "ipopt"
            else {"max_iter": 200}
        )
        opts.update(options or {})
        #: The solver options (iteration caps only: no CPU- or wall-time limit, so that no
        #: result, and hence no triggering decision (4.7), depends on the machine's load).
        self.solver_options = dict(opts)
        self._solver, self._jit = solver, bool(jit)
        self._nU, self._nX = m * self.N * self.S, n * self.N * self.S
        self._F = system
        self._f_map, self._g_map = system.f_fun.map(self.S), system.g_fun.map(self.S)
        self._Q, self._R = Qm, Rm
        self.soft = False
        #: One NLP per open-loop length ``M``, each built once, on first use.
        self._nlps: dict[int, ParametricNLP] = {}

    def _build(self, M: int) -> ParametricNLP:
        """P1 (4.6) with open-loop length ``M``: the first ``M`` inputs are one variable
        shared by every scenario (no coupling rows that vanish for other ``M``)."""
        n, m, nv = self.n_x, self.n_u, self.n_v
        N_, S, T = self.N, self.S, self.terminal
        x0 = ca.SX.sym("x0", n)
        weight = ca.SX.sym("weight", N_)  # 1/β for l < M, else 1
        vpar = ca.SX.sym("v", nv, N_ * S)
        dpar = ca.SX.sym("d", n, N_ * S)
        U_ol = ca.SX.sym("U_open_loop", m, M)
        U_cl = ca.SX.sym("U_closed_loop", m, (N_ - M) * S)
        X = ca.SX.sym("X", n, N_ * S)
        gamma = ca.SX.sym("gamma")
        slack = ca.SX.sym("slack", S)
        f, g = self._F.f_fun, self._F.g_fun
        Qd, Rd = ca.DM(self._Q), ca.DM(self._R)
        assert T.S is not None  # TerminalIngredients.__post_init__ fills S (default P)
        Pd, Sd = ca.DM(T.P), ca.DM(T.S)
        cons, lbg, ubg = [], [], []
        for s in range(S):
            xk = x0
            cost: ca.SX | int = 0
            for l in range(N_):
                j = s * N_ + l
                uk = U_ol[:, l] if l < M else U_cl[:, s * (N_ - M) + l - M]
                nxt = f(xk, uk) + ca.mtimes(g(xk, uk), vpar[:, j]) + dpar[:, j]
                cons.append(X[:, j] - nxt)
                lbg += [0.0] * n
                ubg += [0.0] * n
                cost = cost + weight[l] * (ca.bilin(Qd, xk, xk) + ca.bilin(Rd, uk, uk))
                xk = X[:, j]
                # state box with slack: |x| <= x_max + slack_s
                cons.append(ca.vertcat(xk - slack[s], -xk - slack[s]))
                lbg += [-np.inf] * (2 * n)
                ubg += list(self.x_max) * 2
            cost = cost + ca.bilin(Pd, xk, xk)
            cons.append(ca.bilin(Sd, xk, xk) - slack[s])
            lbg.append(-np.inf)
            ubg.append(T.level)
            cons.append(cost - gamma)
            lbg.append(-np.inf)
            ubg.append(0.0)
        w = ca.vertcat(ca.vec(U_ol), ca.vec(U_cl), ca.vec(X), gamma, slack)
        n_inputs = M + (N_ - M) * S  # input vectors: the shared ones, then per scenario
        lbw = np.r_[np.tile(-self.u_max, n_inputs), np.full(self._nX, -np.inf), 0.0,
                    np.zeros(S)]
        ubw = np.r_[np.tile(self.u_max, n_inputs), np.full(self._nX, np.inf), np.inf,
                    np.full(S, np.inf if self.soft else 0.0)]
        return ParametricNLP(
            w,
            gamma + self.penalty * ca.sum1(slack),
            ca.vertcat(*cons),
            {"x0": x0, "weight": weight, "v": vpar, "d": dpar},
            lbw=lbw,
            ubw=ubw,
            lbg=np.array(lbg),
            ubg=np.array(ubg),
            solver=self._solver,
            options=self.solver_options,
            jit=self._jit,
            feas_tol=1e-6,
            name=f"minmax_scenarios_M{M}",
        )

    def problem(self, M: int) -> ParametricNLP:
        """The NLP of open-loop length ``M`` (built on first use, then reused)."""
        M = as_int("M", M, minimum=1)
        if M > self.N:
            raise ValueError(f"M must be in [1, N] = [1, {self.N}], got {M}")
        if M not in self._nlps:
            self._nlps[M] = self._build(M)
        return self._nlps[M]

    def _to_problem(self, w: np.ndarray, M: int) -> np.ndarray:
        """Full layout (every scenario's inputs) -> the layout of ``problem(M)``: the
        shared open-loop inputs are taken from scenario 1."""
        U = w[: self._nU].reshape(self.S, self.N, self.n_u)
        return np.r_[U[0, :M].reshape(-1), U[:, M:].reshape(-1), w[self._nU :]]

    def _from_problem(self, z: np.ndarray, M: int) -> np.ndarray:
        """The layout of ``problem(M)`` -> the full layout."""
        S, N_, m = self.S, self.N, self.n_u
        k = M * m
        U = np.empty((S, N_, m))
        U[:, :M] = z[:k].reshape(1, M, m)
        U[:, M:] = z[k : k + (N_ - M) * S * m].reshape(S, N_ - M, m)
        return np.r_[U.reshape(-1), z[k + (N_ - M) * S * m :]]

    def set_soft(self, soft: bool) -> None:
        """Exact-penalty softening of state and terminal constraints on (True) or off."""
        self.soft = bool(soft)
        S = self.S
        for nlp in self._nlps.values():
            ubw = nlp.ubw.copy()
            ubw[-S:] = np.inf if self.soft else 0.0
            nlp.set_bounds(ubw=ubw)

    # -------------------------------------------------------------- initial guesses

    def rollout(self, x0: np.ndarray, v: np.ndarray, d: np.ndarray, law: Any,
                first_input: Any = None) -> np.ndarray:
        """A primal start: ``law(x)`` (clipped to the input box) simulated in every
        scenario, with the epigraph variable and the slacks that make it feasible for
        the inequality constraints; ``first_input``, when given, is applied at
        ``l = 0`` instead of ``law``."""
        N_, S, n, m, nv = self.N, self.S, self.n_x, self.n_u, self.n_v
        Qm, Rm, T = self._Q, self._R, self.terminal
        Us = np.empty((S, N_, m))
        Xs = np.empty((S, N_, n))
        cost = np.zeros(S)
        slack = np.zeros(S)
        x = np.repeat(np.asarray(x0, float)[None, :], S, axis=0)
        for l in range(N_):
            for s in range(S):
                Us[s, l] = np.clip(law(x[s]) if l or first_input is None else first_input,
                                   -self.u_max, self.u_max)
                cost[s] += x[s] @ Qm @ x[s] + Us[s, l] @ Rm @ Us[s, l]
            # f and g of every scenario in one call each (the same arithmetic per
            # scenario as AffineNonlinearSystem.step, a fifth of its cost here)
            fx = np.asarray(self._f_map(x.T, Us[:, l].T))
            gx = np.asarray(self._g_map(x.T, Us[:, l].T)).reshape(n, S, nv)
            for s in range(S):
                nxt = fx[:, s] + gx[:, s, :] @ v[s, l] if nv else fx[:, s]
                x[s] = np.clip(nxt + d[s, l], -1e3, 1e3)
                Xs[s, l] = x[s]
                slack[s] = max(slack[s], float(np.max(np.abs(x[s]) - self.x_max)))
        for s in range(S):
            cost[s] += x[s] @ T.P @ x[s]
            slack[s] = max(slack[s], float(x[s] @ T.S @ x[s] - T.level))
        return np.r_[
            Us.reshape(-1), Xs.reshape(-1), cost.max() * 1.01 + 1e-6, np.maximum(slack, 0.0) + 1e-6
        ]

    def shifted(self, w: np.ndarray, H: int) -> np.ndarray:
        """The start for the next trigger: ``w`` shifted by ``H`` stages (last repeated)."""
        N_, S = self.N, self.S
        U = w[: self._nU].reshape(S, N_, self.n_u)
        X = w[self._nU : self._nU + self._nX].reshape(S, N_, self.n_x)
        idx = np.minimum(np.arange(N_) + H, N_ - 1)
        return np.r_[U[:, idx].reshape(-1), X[:, idx].reshape(-1), w[-S - 1 :]]

    # --------------------------------------------------------------------- solve

    def solve(
        self, x0: np.ndarray, M: int, beta: float, v: np.ndarray, d: np.ndarray, w0: np.ndarray
    ) -> MinMaxSolution:
        """P1 with open-loop length ``M`` and weight ``β`` from the start ``w0``."""
        N_, S = self.N, self.S
        nlp = self.problem(M)
        weight = np.where(np.arange(N_) < M, 1.0 / beta, 1.0)
        # ParametricNLP stacks matrices column-major: column j = s * N + l.
        params = {
            "x0": x0,
            "weight": weight,
            "v": v.reshape(S * N_, self.n_v).T,
            "d": d.reshape(S * N_, self.n_x).T,
        }
        res = nlp.solve(params, w0=self._to_problem(np.asarray(w0, float), M))
        w = self._from_problem(res.w, M)
        U = w[: self._nU].reshape(S, N_, self.n_u) if np.all(np.isfinite(w)) else None
        Xs = w[self._nU : self._nU + self._nX].reshape(S, N_, self.n_x) if U is not None else None
        states = (
            np.concatenate([np.repeat(np.asarray(x0, float)[None, None, :], S, 0), Xs], axis=1)
            if Xs is not None
            else np.full((S, N_ + 1, self.n_x), np.nan)
        )
        # IPOPT relaxes the bounds σ >= 0 by ~1e-8 (its bound_relax_factor), and each
        # σ_s ~ -1e-8 lowers γ + ρ Σ σ by ρ 1e-8: about 5e-4 here, more than the (4.7)
        # comparison's tolerance.  The value is that of the feasible point with the slacks
        # clipped at 0 (a negative σ_s only tightened scenario s's rows).
        sig = np.maximum(w[-S:], 0.0) if U is not None else np.full(S, np.nan)
        slack = float(np.max(sig))
        gamma = float(w[-S - 1]) if U is not None else float("nan")
        return MinMaxSolution(
            value=gamma + self.penalty * float(np.sum(sig)) if U is not None else float(res.f),
            gamma=gamma,
            inputs=U[0] if U is not None else np.full((N_, self.n_u), np.nan),
            states=states,
            slack=slack,
            status=res.status,
            solver_status=res.solver_status,
            solve_time=res.solve_time,
            iterations=res.iterations,
            w=w,
        )


# ----------------------------------------------------------------------- the controller


@dataclass(frozen=True)
class MinMaxConfig:
    """Configuration of :class:`SelfTriggeredMinMaxMPC`.

    Attributes
    ----------
    H_max
        Largest triggering interval (``1``: periodic P0).
    beta_bar
        ``β̄ > 1`` of (4.8) (ST-RMPC uses it constant; periodic controllers use ``β = 1``).
    adaptive
        Read ``V_{t_k}`` from the estimator and adapt ``β`` by (4.8) (ST-AMPC, P-AMPC);
        otherwise ``V_{t_k} = V`` always (ST-RMPC, P-RMPC).
    soft
        Exact-penalty softening of state/terminal constraints (``as_printed`` variant).
    d_points
        Scenario ``d``-points (see :func:`scenario_values`).
    value_rtol
        Relative tolerance of the comparison ``V_N^H <= V_N^1`` in (4.7) (solver
        tolerance; documented, the same for every controller).
    starts
        The solve protocol's initial guesses, in the order tried (see
        :meth:`SelfTriggeredMinMaxMPC.solve_p1`): ``"chain"`` (this instant's
        solution for ``M + 1``, feasible for ``M``), ``"warm"`` (the previous trigger's
        solution of the same ``M`` shifted by its ``H``), ``"terminal_law"`` (rollout of
        ``κ_f``), ``"zero"``, ``"upper"``/``"lower"`` (rollouts of the saturated inputs
        ``±u_max``), ``"upper_first"``/``"lower_first"`` (``±u_max`` at ``l = 0``, then
        ``κ_f``; not in the default list: as a fourth start without a chain, after the
        warm start, ``u = 0`` and ``κ_f``, ``"upper_first"`` brings all of 130 recorded
        problems within 10⁻⁴ of the reference (4 stay above without it), for about 55 %
        more CPU on them; ``docs/reproduction.md``, Ch.4, the solve protocol).
    min_starts
        How many of ``starts`` are always solved (2: the chain and the warm start); a
        further one is tried only while no usable result without slack has been found.
        A fixed count, never a time budget, so that the result does not depend on the
        machine's load.
    min_starts_without_chain
        The same count for a problem that has no ``"chain"`` start (``M = H_max``, and
        every problem of a periodic controller): 3, the warm start and the rollouts of
        ``u = 0`` and ``κ_f``.  The saturated rollouts ``±u_max`` (the dearest starts)
        are left out because, on problems recorded from closed loops, they improve the
        best value on 1 of 168 problems without a chain (by 7 %) and on none of 130
        others; ``u = 0`` is left out where there is a chain because it improves it on
        3 of 320 (up to 19 %) and on none of 228 others (``docs/reproduction.md``,
        Ch.4, the solve protocol).
    screen_margin
        ``None`` (default): the full protocol on every ``M``.  A number ``μ >= 0``: the
        screened protocol of :meth:`SelfTriggeredMinMaxMPC.act` -- every ``M >= 2``
        first from its first available start only (the chain for ``M < H_max``),
        ``M = 1`` with the full protocol, and the further starts only for the ``M >= 2``
        whose first value is at most ``V_N^1 (1 + μ)`` (or failed), from ``H_max`` down
        until one meets (4.7).  An ``M`` left out has ``V_N^M > V_N^1 (1 + μ)``, so
        (4.7) could pick it only if its further starts lowered it by more than the
        margin.  Decided by values and counts only (deterministic); fewer solves, not
        the same ones as the full protocol.
    """

    H_max: int = 5
    beta_bar: float = 1.07
    adaptive: bool = True
    soft: bool = False
    d_points: str = "paired"
    value_rtol: float = 1e-6
    starts: tuple[str, ...] = ("chain", "warm", "zero", "terminal_law", "upper", "lower")
    min_starts: int = 2
    min_starts_without_chain: int = 3
    penalty: float = 1e4
    solver: str = "ipopt"
    name: str = "ST-AMPC"
    screen_margin: float | None = None


class SelfTriggeredMinMaxMPC(Controller):
    """Self-triggered (adaptive) min-max MPC, Algorithm 4.2, and its periodic form P0.

    At a triggering instant: read ``V_{t_k}`` (estimator's set when ``adaptive``),
    compute ``β_{t_k}`` (4.8), solve P1 with ``M = 1`` for ``V_N^1``, then with
    ``M = H_max, H_max - 1, ..., 2`` until ``V_N^M <= V_N^1`` (4.7); apply the first
    ``H`` inputs open loop.  ``H_max = 1`` is the periodic P0 (``β = 1``).

    Solve protocol (the same for every controller, :meth:`solve_p1`): the starts of
    ``config.starts`` in order -- this instant's solution for ``M + 1`` (``"chain"``),
    the previous trigger's solution of the same ``M`` shifted by its ``H``, then
    rollouts of ``u = 0``, ``κ_f`` and ``u = ±u_max`` -- the first
    ``config.min_starts`` always (``config.min_starts_without_chain`` for a problem
    without a chain start), a further one while no usable result without slack has
    been found; the lowest usable objective is kept.  IPOPT with the adaptive
    barrier update and an iteration cap only: no decision depends on time.
    """

    def __init__(
        self,
        system: Any,
        Q: Any,
        R: Any,
        N: int,
        terminal: TerminalIngredients,
        V: Zonotope,
        D: Zonotope,
        delta_bar: float,
        x_max: Any,
        u_max: Any,
        config: MinMaxConfig | None = None,
    ) -> None:
        self.config = cfg = config or MinMaxConfig()
        if not isinstance(V, Zonotope) or not isinstance(D, Zonotope):
            raise TypeError("V and D must be ampc.sets.Zonotope (boxes: Zonotope.from_box)")
        H_max = as_int("H_max", cfg.H_max, minimum=1)
        self.N = as_int("N", N, minimum=1)
        if H_max > max(self.N - 1, 1):
            raise ValueError(f"H_max must be in [1, N - 1] = [1, {self.N - 1}], got {H_max}")
        unknown = [st for st in cfg.starts if st not in _START_NAMES]
        if unknown or not cfg.starts:
            raise ValueError(f"starts must be a non-empty tuple of {_START_NAMES}, "
                             f"got {cfg.starts!r}")
        as_int("min_starts", cfg.min_starts, minimum=1)
        as_int("min_starts_without_chain", cfg.min_starts_without_chain, minimum=1)
        if cfg.screen_margin is not None:
            as_scalar("screen_margin", cfg.screen_margin, nonnegative=True)
        if H_max > 1 and not cfg.beta_bar > 1.0:
            raise ValueError(f"beta_bar must be > 1, got {cfg.beta_bar}")
        self.delta_bar = as_scalar("delta_bar", delta_bar, nonnegative=True)
        self.system, self.V, self.D, self.terminal = system, V, D, terminal
        self.n_x, self.n_u = int(system.n_x), int(system.n_u)
        self.name = cfg.name
        self.H_max = H_max
        self.V_poly = V.to_polytope().minimal()
        lb, ub = V.bounds()
        if not np.allclose(V.to_polytope().volume(), np.prod(ub - lb), rtol=1e-9):
            raise ValueError("V must be a box (scenario points are clipped to it)")
        self.V_box = (lb, ub)
        self.xi_bar = _diameter(self.V_poly)
        v, d = scenario_values(
            self.V_poly, self.V_box, D, self.delta_bar, self.N, d_points=cfg.d_points
        )
        self.nlp = ScenarioMinMaxNLP(
            system,
            Q,
            R,
            self.N,
            terminal,
            x_max,
            u_max,
            v.shape[0],
            penalty=cfg.penalty,
            solver=cfg.solver,
        )
        # Always solved with the exact penalty (robust convergence from infeasible starts);
        # with ``soft=False`` a result with slack is a softened step (counted, reported).
        self.nlp.set_soft(True)
        self.x_max = self.nlp.x_max
        self.u_max = self.nlp.u_max
        #: The last x0 verified to lie in X_N by :meth:`reset` (``soft=False``).
        self._x0_in_XN: np.ndarray | None = None
        self.reset(np.zeros(self.n_x))

    def reset(self, x0: np.ndarray) -> None:
        """Clear warm starts and the log; ``x0`` must satisfy the state constraints.

        With ``soft=False`` the theorems (4.1, 4.2) need ``x0 ∈ X_N``: P0 (``M = 1``,
        ``β = 1``, ``V_{t_0} = V``) is solved once by the protocol (once per ``x0``: a
        reset to the last verified ``x0`` does not solve it again), and a result that
        needs slack raises :class:`~ampc.errors.InfeasibleProblemError` naming ``x0``
        (the same behaviour as the Ch.3 tube MPCs).  ``soft=True`` runs softened.

        Raises
        ------
        ValueError
            ``x0`` has the wrong shape, is not finite or violates ``|x| <= x_max``.
        InfeasibleProblemError
            ``soft=False`` and ``x0`` is not in the (scenario) ``X_N``.
        """
        xv = as_vector("x0", x0, self.n_x)
        if np.any(np.abs(xv) > self.x_max):
            raise ValueError(f"x0 = {xv} lies outside the state constraints |x| <= {self.x_max}")
        self._prev: dict[int, np.ndarray] = {}
        self.log: list[dict[str, Any]] = []
        # Everything the check depends on but x0 is fixed at construction, so a repeat
        # from the same x0 (a seeded campaign) need not solve P0 again.
        known = self._x0_in_XN
        if not self.config.soft and (known is None or not np.array_equal(xv, known)):
            v, d = scenario_values(self.V_poly, self.V_box, self.D, self.delta_bar, self.N,
                                   d_points=self.config.d_points)
            sol = self.solve_p1(xv, 1, 1.0, v, d)
            self._prev = {}
            if sol is None or sol.slack > _SLACK_TOL:
                slack = float("nan") if sol is None else sol.slack
                raise InfeasibleProblemError(
                    f"{self.name}: x0 = {xv} is not in X_N (N = {self.N}): the min-max "
                    f"problem P0 has no solution without slack (largest slack {slack:.3g}); "
                    "Theorem 4.1 needs x0 ∈ X_N. Use soft=True to run softened, a longer "
                    "horizon, or another x0"
                )
            self._x0_in_XN = xv.copy()

    def _law(self, x: np.ndarray) -> np.ndarray:
        return np.clip(self.terminal.K @ x, -self.u_max, self.u_max)

    def _start(self, name: str, x: np.ndarray, M: int, v: np.ndarray,
               d: np.ndarray, chain: np.ndarray | None) -> np.ndarray | None:
        """The initial guess ``name`` of the protocol (``None``: not available)."""
        if name == "chain":
            return chain
        if name == "warm":
            return self._prev.get(M)
        if name in ("upper_first", "lower_first"):
            sign = 1.0 if name == "upper_first" else -1.0
            return self.nlp.rollout(x, v, d, self._law, first_input=sign * self.u_max)
        laws = {
            "terminal_law": self._law,
            "zero": lambda z: np.zeros(self.n_u),
            "upper": lambda z: self.u_max,
            "lower": lambda z: -self.u_max,
        }
        return self.nlp.rollout(x, v, d, laws[name])

    def solve_p1(
        self, x: np.ndarray, M: int, beta: float, v: np.ndarray, d: np.ndarray,
        chain: np.ndarray | None = None, *, max_starts: int | None = None, skip: int = 0,
        best: MinMaxSolution | None = None, record: bool = True,
    ) -> MinMaxSolution | None:
        """The solve protocol, the same for every controller and problem.

        The starts of ``config.starts`` are tried in order (an unavailable warm start is
        skipped); the first ``config.min_starts`` (``config.min_starts_without_chain``
        when there is no ``chain``) are always solved, a further one only
        while no usable result without slack has been found.  The usable result with the
        lowest objective is kept (ties: the earlier start).  Every decision is by count
        and by value, none by time.

        The keywords serve the screened protocol (``config.screen_margin``):
        ``max_starts`` solves at most that many starts; ``skip`` continues a protocol
        whose first ``skip`` available starts were solved already, ``best`` being their
        result; ``record=False`` leaves the warm start of ``M`` for the next trigger
        unset.
        """
        cfg = self.config
        tried = 0
        need = cfg.min_starts if chain is not None else cfg.min_starts_without_chain
        for name in cfg.starts:
            if tried >= need and best is not None and best.slack <= _SLACK_TOL:
                break
            if max_starts is not None and tried >= max_starts:
                break
            if tried < skip:
                if name != "chain" or chain is not None:
                    tried += int(name != "warm" or M in self._prev)
                continue
            w0 = self._start(name, x, M, v, d, chain)
            if w0 is None:
                continue
            tried += 1
            sol = self.nlp.solve(x, M, beta, v, d, w0)
            if sol.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL) and (
                best is None or sol.value < best.value
            ):
                best = sol
        if best is not None and record:
            self._prev[M] = best.w
        return best

    def _screened_solves(
        self, x: np.ndarray, beta: float, v: np.ndarray, d: np.ndarray, margin: float
    ) -> tuple[dict[int, MinMaxSolution | None], tuple[int, ...]]:
        """The screened protocol (``MinMaxConfig.screen_margin``): the solution of every
        ``M`` and the ``M`` that kept their first start's result.

        (4.7) picks the largest ``M`` with ``V_N^M <= V_N^1 (1 + rtol)``.  A value from
        one start is an upper bound of what the full protocol finds, so an ``M`` whose
        first value exceeds ``V_N^1 (1 + margin)`` keeps it: further starts could change
        the decision only by lowering it by more than the margin.
        """
        rtol = self.config.value_rtol
        first: dict[int, MinMaxSolution | None] = {}
        chains: dict[int, np.ndarray | None] = {}
        link = None
        for M in range(self.H_max, 1, -1):
            chains[M] = link
            first[M] = sol_M = self.solve_p1(x, M, beta, v, d, chain=link, max_starts=1,
                                             record=False)
            if sol_M is not None:
                link = sol_M.w
        sols: dict[int, MinMaxSolution | None] = dict(first)
        sols[1] = base = self.solve_p1(x, 1, beta, v, d, chain=link)
        full = set()
        if base is not None:
            for M in range(self.H_max, 1, -1):
                f = first[M]
                if f is not None and f.value > base.value * (1 + margin) + 1e-12:
                    continue
                full.add(M)
                sols[M] = self.solve_p1(x, M, beta, v, d, chain=chains[M], skip=1, best=f)
                got = sols[M]
                if got is not None and got.value <= base.value * (1 + rtol) + 1e-12:
                    break  # (4.7) stops here: the smaller M cannot change H
        for M, f in first.items():
            if M not in full and f is not None:
                self._prev[M] = f.w
        return sols, tuple(M for M in range(self.H_max, 1, -1) if M not in full)

    def act(
        self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
    ) -> ControlAction:
        """Algorithm 4.2, lines 5-9 (the estimator update is the engine's)."""
        t0 = time.perf_counter()
        xv = as_vector("x", x, self.n_x)
        cfg = self.config
        if cfg.adaptive and estimate is not None and isinstance(estimate.set, Polytope):
            V_tk = estimate.set
            xi = float(estimate.size) if np.isfinite(estimate.size) else _diameter(V_tk)
        else:
            V_tk, xi = self.V_poly, self.xi_bar
        if self.H_max == 1:
            beta = 1.0
        elif cfg.adaptive:
            beta = adaptive_beta(cfg.beta_bar, self.xi_bar, xi)
        else:
            beta = cfg.beta_bar
        v, d = scenario_values(
            V_tk, self.V_box, self.D, self.delta_bar, self.N, d_points=cfg.d_points
        )
        # (4.7) on every M, longest open loop first: the solution for M + 1 is feasible
        # for M (one open-loop equality fewer), so it starts the next problem ("chain")
        # and V_N^M is found at least as low as that point gives.  H is the largest M
        # with V_N^M <= V_N^1, the M the thesis's search from H_max down stops at.
        sols: dict[int, MinMaxSolution | None] = {}
        screened_out: tuple[int, ...] = ()
        if cfg.screen_margin is None:
            link = None
            for M in range(self.H_max, 0, -1):
                sols[M] = sol_M = self.solve_p1(xv, M, beta, v, d, chain=link)
                if sol_M is not None:
                    link = sol_M.w
        else:
            sols, screened_out = self._screened_solves(xv, beta, v, d, cfg.screen_margin)
        n_solves = len(sols)
        base = sols[1]
        values = {M: (s.value if s is not None else np.nan) for M, s in sols.items()}
        chosen, H = base, 1
        if base is not None:
            for M in range(self.H_max, 1, -1):
                sol = sols[M]
                if sol is not None and sol.value <= base.value * (1 + cfg.value_rtol) + 1e-12:
                    chosen, H = sol, M
                    break
        elapsed = time.perf_counter() - t0
        # warm starts of the next trigger: this instant's solutions shifted by H
        self._prev = (
            {}
            if chosen is None
            else {
                M: self.nlp.shifted(self._prev.get(M, chosen.w), H)
                for M in range(1, self.H_max + 1)
            }
        )
        if chosen is None:
            u = self._law(xv)[None, :]
            info = SolveInfo(
                status=SolveStatus.FALLBACK,
                solver_status="all starts failed",
                solve_time=elapsed,
                fallback="terminal_law",
                extra={"n_solves": n_solves, "values": values, "beta": beta},
            )
            self.log.append({"k": k, "H": 1, "beta": beta, "failed": True})
            return ControlAction(u, info)
        # The solvers meet the input bounds only to their tolerance (IPOPT relaxes bounds
        # by ~1e-8): project onto the box so the applied inputs are admissible exactly.
        inputs = np.clip(chosen.inputs[:H], -self.u_max, self.u_max)
        slack_on = bool(chosen.slack > _SLACK_TOL)
        info = SolveInfo(
            status=chosen.status,
            solver_status=chosen.solver_status,
            solve_time=elapsed,
            cost=chosen.value,
            slack_active=slack_on,
            extra={
                "H": H,
                "beta": beta,
                "xi": xi,
                "n_solves": n_solves,
                "values": values,
                "screened_out": screened_out,
                "slack": chosen.slack,
                "predicted_states": chosen.states,
            },
        )
        self.log.append({"k": k, "H": H, "beta": beta, "xi": xi, "value": chosen.value})
        return ControlAction(inputs, info)


def _diameter(P: Polytope) -> float:
    Vt = P.vertices
    if Vt.shape[0] < 2:
        return 0.0
    diff = Vt[:, None, :] - Vt[None, :, :]
    return float(np.sqrt((diff**2).sum(-1)).max())
