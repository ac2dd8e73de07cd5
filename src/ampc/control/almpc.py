"""Robustness-constraint MPC for the AGV of Chapter 6: ALMPC (Alg. 6.1) and RMPC.

Inside
------
* :class:`ALMPCConfig` -- the data of Alg. 6.1 (``T``, ``delta``, ``Q``, ``R``, ``P``,
  ``K``, ``epsilon``, ``xi_x``, ``xi_e``, ``xi_alpha``, ``xi_u``, input bounds, prior).
* :func:`shrinkage_rate` -- the dynamic shrinkage rate ``alpha(k)`` of (6.14);
  :func:`robustness_bound` -- the radius of ``X(l|k)`` in (6.15).
* :class:`RobustnessConstraintNLP` -- the MPC problem (6.16), built once with CasADi
  and re-solved with new parameters (state, reference window, ``r_hat``, ``alpha``).
* :class:`ALMPC` -- Alg. 6.1: the NLP with ``r_hat(k)`` and ``alpha(k)`` from the
  dead-zone RLS estimate; :class:`RMPC` -- the same NLP with ``r_hat = r0_bar`` and the
  constant shrinkage ``1 / xi_alpha`` (the baseline of Sec. 6.5).

Formulation
-----------
Single shooting of the nominal model (6.7) with ``r_hat(k)``: the decision variables are
``u(l|k)``, ``l = 0..T-1`` (``2T`` numbers) and one slack ``s_l >= 0`` per robustness
constraint. The cost is (6.12), ``sum_{l<T} ||p_e(l|k)||_Q^2 + ||u_e(l|k)||_R^2 +
||p_e(T|k)||_P^2`` with ``p_e(l|k) = f_p(eta(l|k), eta_s(k+l))`` (6.16c) and ``u_e`` of
(6.8) with ``r_hat(k)``; the input bounds (6.16e) are simple bounds. The robustness
constraint (6.16d) is imposed on squared norms (smooth):
``||p_e(l|k)||^2 - b_l^2 <= s_l``, ``b_l = alpha(k) epsilon ((T-l) xi_x + l)/T``,
``l = 0..T``, and ``rho sum s_l`` is added to the cost (exact L1 penalty: ``s = 0``
whenever the hard problem is feasible and ``rho`` exceeds its multipliers). The
``l = 0`` constraint involves only the measured ``p_e(k)``; with the data of Sec. 6.5
it is violated at ``k = 0`` (``||p_e(0)|| = 0.283 > b_0 = 0.198``) and in the first
steps, so the hard problem (6.16) is infeasible there: the soft problem is solved and
:attr:`SolveInfo.slack_active` reports it.

Solvers: ``"ipopt"`` (reference) or ``"sqp"`` (CasADi ``sqpmethod`` with the ``qrqp``
active-set QP solver and exact Hessian, much faster on this 16-variable problem; the
same KKT point to solver tolerance, IPOPT retried if it fails). A failed solve applies
the declared fallback: the shifted previous solution, else the terminal law (6.13)
clipped to ``U``; ``SolveStatus.FALLBACK``, never an exception.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ampc._validation import as_array, as_int, as_matrix, as_scalar, as_spd, as_vector
from ampc.control.base import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.control.ocp import (
    BufferedFunction,
    FallbackPolicy,
    NLPResult,
    ParametricNLP,
    shift_stages,
    solve_info,
)
from ampc.control.ocp.nlp import default_options
from ampc.control.ocp.solve_policy import USABLE
from ampc.estimation.base import ParameterEstimate
from ampc.estimation.deadzone_rls import DeadZoneRLS
from ampc.models.agv import (
    PathReference,
    agv_regression,
    euler_step,
    input_error,
    position_error,
    terminal_control_law,
)

__all__ = [
    "ALMPC",
    "RMPC",
    "ALMPCConfig",
    "NLPSolution",
    "RobustnessConstraintNLP",
    "robustness_bound",
    "robustness_bounds",
    "shrinkage_rate",
]

SOLVERS = ("ipopt", "sqp")


def _eye(a: float) -> np.ndarray:
    return a * np.eye(2)


@dataclass(frozen=True)
class ALMPCConfig:
    """Data of Alg. 6.1 (defaults: Sec. 6.5).

    Attributes
    ----------
    T
        Prediction horizon.
    dt
        Sampling period ``delta``.
    Q, R, P
        Stage and terminal weights of (6.12).
    K
        Terminal gain of (6.13) (used by the fallback terminal law).
    epsilon
        Level of ``Omega`` (6.13), scale of the robustness constraint (6.15).
    xi_x, xi_e, xi_alpha
        Robustness-constraint parameters of (6.14)-(6.15).
    xi_u
        Input scaling of Lemma 6.2 (recorded; enters the design only).
    v_max, omega_max
        Input bounds ``|v| <= v_max``, ``|omega| <= omega_max`` (6.16e).
    r_nominal
        ``r0_bar``, centre of ``R0`` (the RMPC's fixed model, the ALMPC's ``r_hat(0)``).
    sigma_max
        ``sigma_check = sigma_hat(0)`` in (6.14).
    penalty
        ``rho`` of the exact L1 penalty on the robustness-constraint slacks.
    solver
        ``"ipopt"`` or ``"sqp"``.
    tol
        Solver tolerance (KKT), tight so that both solvers give the same optimum.
    slack_tol
        A slack above this (m^2) counts as active.
    jit
        Compile the NLP's functions to C (when a compiler is present; see
        :class:`~ampc.control.ocp.ParametricNLP`).
    feas_tol
        Largest bound/constraint violation of a solution counted optimal.
    """

    T: int = 5
    dt: float = 0.1
    Q: np.ndarray = field(default_factory=lambda: _eye(0.02))
    R: np.ndarray = field(default_factory=lambda: _eye(0.1))
    P: np.ndarray = field(default_factory=lambda: _eye(0.4656))
    K: np.ndarray = field(default_factory=lambda: _eye(-0.4449))
    epsilon: float = 0.0996
    xi_x: float = 2.0823
    xi_e: float = 0.0346
    xi_alpha: float = 1.0457
    xi_u: float = 1.0
    v_max: float = 0.6
    omega_max: float = math.pi / 8
    r_nominal: float = 0.7
    sigma_max: float = 0.25
    penalty: float = 1e3
    solver: str = "ipopt"
    tol: float = 1e-12
    slack_tol: float = 1e-8
    jit: bool = False
    feas_tol: float = 1e-6

    def __post_init__(self) -> None:
        as_int("T", self.T)
        for name in ("dt", "epsilon", "xi_alpha", "xi_u", "v_max", "omega_max", "r_nominal",
                     "penalty", "tol", "slack_tol", "feas_tol"):
            as_scalar(name, getattr(self, name), positive=True)
        as_scalar("xi_e", self.xi_e, nonnegative=True)
        as_scalar("sigma_max", self.sigma_max, nonnegative=True)
        if as_scalar("xi_x", self.xi_x, positive=True) <= 1:
            raise ValueError(f"xi_x must be > 1 (6.15), got {self.xi_x}")
        for name in ("Q", "R", "P"):
            object.__setattr__(self, name, as_spd(name, getattr(self, name), 2))
        object.__setattr__(self, "K", as_matrix("K", self.K, (2, 2)))
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")

    @property
    def terminal_cost(self) -> np.ndarray:
        """``P`` of (6.12), by the name the other controllers use."""
        return self.P

    @property
    def terminal_gain(self) -> np.ndarray:
        """``K`` of (6.13), by the name the other controllers use."""
        return self.K


def shrinkage_rate(sigma: float, xi_e: float, xi_alpha: float, sigma_max: float) -> float:
    """Dynamic shrinkage rate ``alpha(k) = exp(xi_e (sigma_check - sigma(k))) / xi_alpha``, (6.14).

    Parameters
    ----------
    sigma
        ``sigma(k) = sqrt(psi(k)) sigma_hat(k) >= 0``, the estimation-error bound.
    xi_e, xi_alpha
        Tuning factors (``xi_e >= 0``, ``xi_alpha > 0``).
    sigma_max
        ``sigma_check``.
    """
    s = as_scalar("sigma", sigma, nonnegative=True)
    xe = as_scalar("xi_e", xi_e, nonnegative=True)
    xa = as_scalar("xi_alpha", xi_alpha, positive=True)
    sm = as_scalar("sigma_max", sigma_max, nonnegative=True)
    return _shrinkage(s, xe, xa, sm)


def _shrinkage(sigma: float, xi_e: float, xi_alpha: float, sigma_max: float) -> float:
    """(6.14) on validated numbers (the controller's per-step path)."""
    return math.exp(xi_e * (sigma_max - sigma)) / xi_alpha


def robustness_bound(l: int, T: int, alpha: float, epsilon: float, xi_x: float) -> float:
    """Radius of the robustness constraint ``X(l|k)``: ``alpha eps ((T-l) xi_x + l)/T``, (6.15)."""
    as_int("T", T)
    if isinstance(l, bool) or not isinstance(l, int | np.integer) or not 0 <= l <= T:
        raise ValueError(f"l must be an integer in [0, T] = [0, {T}], got {l!r}")
    a = as_scalar("alpha", alpha, positive=True)
    e = as_scalar("epsilon", epsilon, positive=True)
    x = as_scalar("xi_x", xi_x, positive=True)
    return a * e * ((T - l) * x + l) / T


def robustness_bounds(T: int, alpha: float, epsilon: float, xi_x: float) -> np.ndarray:
    """``[b_0, ..., b_T]`` of (6.15) (see :func:`robustness_bound`)."""
    as_int("T", T)
    a = as_scalar("alpha", alpha, positive=True)
    e = as_scalar("epsilon", epsilon, positive=True)
    x = as_scalar("xi_x", xi_x, positive=True)
    l = np.arange(T + 1)
    return a * e * ((T - l) * x + l) / T


@dataclass(frozen=True)
class NLPSolution:
    """One solve of (6.16): the solver result and what it means for the AGV.

    Attributes
    ----------
    result
        The :class:`~ampc.control.ocp.NLPResult` (status checked against the bounds).
    inputs
        ``(T, 2)`` optimal ``u(l|k)``, clipped onto ``U``.
    slack
        ``(T+1,)`` slacks of the robustness constraints.
    cost
        ``J_T`` of (6.9a)/(6.12) (without the penalty).
    penalty
        ``rho sum s_l``.
    eta
        ``(T+1, 3)`` predicted nominal states.
    p_e
        ``(T+1, 2)`` predicted position errors.
    """

    result: NLPResult
    inputs: np.ndarray
    slack: np.ndarray
    cost: float
    penalty: float
    eta: np.ndarray
    p_e: np.ndarray

    @property
    def status(self) -> str:
        return self.result.status

    @property
    def solver_status(self) -> str:
        return self.result.solver_status

    @property
    def success(self) -> bool:
        """The solver converged to a point within the bounds (optimal)."""
        return self.result.ok

    @property
    def lam_g(self) -> np.ndarray:
        """Multipliers of the robustness constraints."""
        return self.result.lam_g

    @property
    def iterations(self) -> int:
        return self.result.iterations


class RobustnessConstraintNLP:
    """The MPC problem (6.16) with soft robustness constraints, built once.

    Parameters of each solve: the measured state ``eta(k)``, the reference window
    ``eta_s(k..k+T)``, ``u_s(k..k+T-1)``, the model parameter ``r_hat`` and the
    constraint radii ``b_0..b_T`` of (6.15).

    Parameters
    ----------
    config
        The controller data.
    solver
        ``"ipopt"`` or ``"sqp"`` (default: ``config.solver``).
    """

    def __init__(self, config: ALMPCConfig, solver: str | None = None) -> None:
        if not isinstance(config, ALMPCConfig):
            raise TypeError(f"config must be an ALMPCConfig, got {type(config).__name__}")
        solver = config.solver if solver is None else solver
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        self.config = config
        self.solver_name = solver
        T, dt = config.T, config.dt
        self.T = T
        u = ca.SX.sym("u", 2, T)
        s = ca.SX.sym("s", T + 1)
        eta0 = ca.SX.sym("eta0", 3)
        eta_s = ca.SX.sym("eta_s", 3, T + 1)
        u_s = ca.SX.sym("u_s", 2, T)
        r = ca.SX.sym("r")
        b = ca.SX.sym("b", T + 1)
        Q, R, P = (ca.DM(getattr(config, n)) for n in ("Q", "R", "P"))
        eta = eta0
        etas = [eta]
        pes = []
        J = 0
        g = []
        for l in range(T):
            pe = position_error(eta, eta_s[:, l])
            ue = input_error(u[:, l], u_s[:, l], eta_s[2, l] - eta[2], r)
            J += ca.bilin(Q, pe, pe) + ca.bilin(R, ue, ue)
            g.append(ca.sumsqr(pe) - b[l] ** 2 - s[l])
            pes.append(pe)
            eta = euler_step(eta, u[:, l], r, dt)
            etas.append(eta)
        peT = position_error(eta, eta_s[:, T])
        pes.append(peT)
        J += ca.bilin(P, peT, peT)
        g.append(ca.sumsqr(peT) - b[T] ** 2 - s[T])
        w = ca.vertcat(ca.vec(u), s)
        obj = J + config.penalty * ca.sum1(s)
        self.n_w = int(w.numel())
        self.n_g = T + 1
        ub_u = np.tile([config.v_max, config.omega_max], T)
        self._lbx = np.concatenate([-ub_u, np.zeros(T + 1)])
        self._ubx_soft = np.concatenate([ub_u, np.full(T + 1, np.inf)])
        self._ubx_hard = np.concatenate([ub_u, np.zeros(T + 1)])
        problem = (w, obj, ca.vertcat(*g),
                   {"eta0": eta0, "eta_s": eta_s, "u_s": u_s, "r_hat": r, "b": b})
        self._solver = self._make_solver(problem, solver)
        self._ipopt = self._solver if solver == "ipopt" else self._make_solver(problem, "ipopt")
        self._hard = {id(self._solver): False, id(self._ipopt): False}
        p = ca.vertcat(*(ca.vec(v) for v in problem[3].values()))
        # The prediction at the solver's point clipped onto U (IPOPT relaxes bounds by
        # ~1e-8, bound_relax_factor) and s >= 0, as one stacked output
        # [u_clipped; s; J; vec(eta'); vec(p_e')], evaluated on numpy buffers
        wc = ca.vertcat(ca.fmin(ca.fmax(ca.vec(u), ca.DM(self._lbx[:2 * T])),
                                ca.DM(self._ubx_hard[:2 * T])), ca.fmax(s, 0))
        pred = ca.Function("pred", [w, p], [ca.vertcat(
            J, ca.vec(ca.horzcat(*etas)), ca.vec(ca.horzcat(*pes)))])
        self._predict = BufferedFunction(
            ca.Function("predict", [w, p], [ca.vertcat(wc, pred(wc, p))], ["w", "p"], ["out"]))

    def _make_solver(self, problem: tuple[Any, ...], solver: str) -> ParametricNLP:
        c = self.config
        tol = c.tol
        if solver == "ipopt":
            opts = {"ipopt.tol": tol, "ipopt.acceptable_tol": 1e-8,
                    "ipopt.constr_viol_tol": tol, "ipopt.max_iter": 300,
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-9,
                    "ipopt.warm_start_mult_bound_push": 1e-9, "ipopt.mu_init": 1e-3}
        else:
            opts = default_options("sqp", tol, max_iter=100)
        w, f, g, params = problem
        return ParametricNLP(w, f, g, params, lbw=self._lbx, ubw=self._ubx_soft,
                             lbg=np.full(self.n_g, -np.inf), ubg=np.zeros(self.n_g),
                             solver=solver, jit=c.jit, options=opts, feas_tol=c.feas_tol,
                             name=f"almpc_{solver}")

    def parameters(
        self, eta0: np.ndarray, eta_s: np.ndarray, u_s: np.ndarray, r_hat: float,
        bounds: np.ndarray,
    ) -> np.ndarray:
        """Stack the solve parameters, validating shapes (see the class docstring)."""
        T = self.T
        e0 = np.asarray(eta0, dtype=float).reshape(-1)
        es = np.asarray(eta_s, dtype=float)
        us = np.asarray(u_s, dtype=float)
        b = np.asarray(bounds, dtype=float).reshape(-1)
        if e0.shape != (3,):
            raise ValueError(f"eta0 must have shape (3,), got {e0.shape}")
        if es.shape != (T + 1, 3):
            raise ValueError(f"eta_s must have shape ({T + 1}, 3), got {es.shape}")
        if us.shape[0] < T or us.ndim != 2 or us.shape[1] != 2:
            raise ValueError(f"u_s must have shape ({T}, 2) or ({T + 1}, 2), got {us.shape}")
        if b.shape != (T + 1,) or np.any(b <= 0):
            raise ValueError(f"bounds must be {T + 1} positive radii, got {b}")
        r = as_scalar("r_hat", r_hat, positive=True)
        arr = self.stack(e0, es, us, r, b)
        if not np.all(np.isfinite(arr)):
            raise ValueError("NLP parameters contain non-finite values")
        return arr

    def stack(self, eta0: np.ndarray, eta_s: np.ndarray, u_s: np.ndarray, r_hat: float,
              bounds: np.ndarray) -> np.ndarray:
        """The parameter vector from validated data (:meth:`parameters` validates)."""
        # the stacking order of the NLP's named parameters (eta0, eta_s, u_s, r_hat, b)
        return np.concatenate([eta0, eta_s.reshape(-1), u_s[: self.T].reshape(-1), [r_hat],
                               bounds])

    def predict(
        self, inputs: np.ndarray, params: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """``(J_T, eta(0..T|k), p_e(0..T|k))`` for an input sequence ``(T, 2)``."""
        w = np.concatenate([np.asarray(inputs, dtype=float).reshape(-1), np.zeros(self.T + 1)])
        _, _, J, eta, pe = self._prediction(w, params)
        return J, eta, pe

    def _prediction(
        self, w: Any, params: Any
    ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
        """``(u (T, 2) clipped onto U, s >= 0, J_T, eta (T+1, 3), p_e (T+1, 2))`` at ``w``."""
        out = self._predict(w=w, p=params)[1]["out"]
        T, n = self.T, self.T + 1
        o = 3 * T + 1
        return (out[: 2 * T].reshape(T, 2), out[2 * T: o], float(out[o]),
                out[o + 1: o + 1 + 3 * n].reshape(n, 3), out[o + 1 + 3 * n:].reshape(n, 2))

    def shift(self, w: np.ndarray) -> np.ndarray:
        """The warm start: ``u`` and ``s`` of ``w`` shifted by one stage (last repeated)."""
        return shift_stages(w, [(self.T, 2), (self.T + 1, 1)])

    def solve(
        self,
        params: np.ndarray,
        w0: np.ndarray | None = None,
        lam_x0: np.ndarray | None = None,
        lam_g0: np.ndarray | None = None,
        hard: bool = False,
        use_ipopt: bool = False,
    ) -> tuple[NLPSolution, dict[str, np.ndarray]]:
        """Solve once; ``hard=True`` fixes every slack at 0 (the hard problem (6.16)).

        Returns the solution and the raw primal/dual vectors for warm starting.
        """
        nlp = self._ipopt if use_ipopt else self._solver
        if self._hard[id(nlp)] != hard:
            nlp.set_bounds(ubw=self._ubx_hard if hard else self._ubx_soft)
            self._hard[id(nlp)] = hard
        res = nlp.solve(params, w0, lam_x0, lam_g0)
        # clip onto U so the applied input is admissible exactly; the prediction is made
        # with the clipped inputs
        u, s, J, eta, pe = self._prediction(res.w, params)
        out = NLPSolution(result=res, inputs=u, slack=s, cost=J,
                          penalty=float(self.config.penalty * s.sum()), eta=eta, p_e=pe)
        return out, {"x": res.w, "lam_x": res.lam_w, "lam_g": res.lam_g}


class ALMPC(Controller):
    """Adaptive learning MPC, Alg. 6.1.

    At each instant: read ``r_hat(k) = estimate.theta_hat[0]`` and
    ``sigma(k) = estimate.radius``, compute ``alpha(k)`` (6.14) and the radii (6.15),
    solve (6.16) warm-started from the shifted previous solution, apply ``u*(0|k)``.
    Without an estimate it runs on the prior (``r0_bar``, ``sigma_check``), i.e. as the
    robust baseline, and warns once that it does. :meth:`default_estimator` builds the
    dead-zone RLS estimator (6.11) of Alg. 6.1 that fits this controller (its prior and
    the AGV regression model of Sec. 6.3.1 with the controller's ``delta``).

    Parameters
    ----------
    config
        :class:`ALMPCConfig`.
    reference
        The reference trajectory (:class:`ampc.models.agv.PathReference`).
    name
        Name in tables and figures.
    """

    n_x = 3
    n_u = 2
    adaptive = True

    def __init__(
        self, config: ALMPCConfig, reference: PathReference, name: str = "ALMPC"
    ) -> None:
        if not isinstance(config, ALMPCConfig):
            raise TypeError(f"config must be an ALMPCConfig, got {type(config).__name__}")
        if not isinstance(reference, PathReference):
            raise TypeError(
                f"reference must be an ampc.models.agv.PathReference, got "
                f"{type(reference).__name__}"
            )
        if not isinstance(name, str) or not name:
            raise ValueError("name must be a non-empty string")
        self.config = config
        self.reference = reference
        self.name = name
        self.nlp = RobustnessConstraintNLP(config)
        u_max = np.array([config.v_max, config.omega_max])
        self._fallback = FallbackPolicy(-u_max, u_max)
        self._warm: dict[str, np.ndarray] | None = None
        self._warned_no_estimate = False
        l = np.arange(config.T + 1)
        self._bound_shape = (config.T - l) * config.xi_x + l  # of (6.15), see act

    def default_estimator(self, noise_bound: float, psi0: Any = 1.0) -> DeadZoneRLS:
        """The estimator of Alg. 6.1 for this controller: dead-zone RLS (6.11) of ``r*``.

        Prior ``r_hat(0) = config.r_nominal`` (``r0_bar``) and ``sigma_hat(0) =
        config.sigma_max`` (``sigma_check``), the regression model
        :func:`~ampc.models.agv.agv_regression` of Sec. 6.3.1 with ``delta =
        config.dt``.

        Parameters
        ----------
        noise_bound
            ``d_check > 0``, the bound on the disturbance of the ``y`` row of (6.6)
            (``|d_y| <= ||d_p||``; Sec. 6.5: 0.004).
        psi0
            ``psi(0)`` (the thesis takes 1).
        """
        c = self.config
        return DeadZoneRLS(c.r_nominal, c.sigma_max, noise_bound,
                           functools.partial(agv_regression, dt=c.dt), psi0=psi0)

    # -- Controller interface -------------------------------------------------------
    def reset(self, x0: np.ndarray) -> None:
        """Clear the warm start and the fallback memory."""
        as_vector("x0", as_array("x0", x0).reshape(-1), 3)
        self._warm = None
        self._fallback.reset()

    def model_parameters(self, estimate: ParameterEstimate | None) -> tuple[float, float, float]:
        """``(r_hat, sigma, alpha)`` used at this instant (6.14)."""
        c = self.config
        if estimate is None:
            if not self._warned_no_estimate:
                warnings.warn(
                    f"{self.name}: no parameter estimate given; using the prior r0_bar = "
                    f"{c.r_nominal}, sigma_check = {c.sigma_max} (the adaptive controller "
                    "then acts like the robust baseline)", RuntimeWarning, stacklevel=3)
                self._warned_no_estimate = True
            r_hat, sigma = c.r_nominal, c.sigma_max
        else:
            if not isinstance(estimate, ParameterEstimate):
                raise TypeError("estimate must be a ParameterEstimate or None")
            th = np.asarray(estimate.theta_hat, dtype=float).reshape(-1)
            if th.size < 1 or not np.isfinite(th[0]) or th[0] <= 0:
                raise ValueError(f"estimate.theta_hat[0] = r_hat must be > 0, got {th}")
            r_hat = float(th[0])
            if not estimate.has_radius:
                raise ValueError(
                    "estimate.radius must hold sigma(k) of Sec. 6.3.2 (the bound "
                    "|r* - r_hat| <= sigma(k)); this estimator gives none"
                )
            sigma = float(estimate.scalar_radius())
            if not (math.isfinite(sigma) and sigma >= 0):
                raise ValueError(f"estimate.radius = sigma(k) must be >= 0, got {sigma}")
        alpha = _shrinkage(sigma, c.xi_e, c.xi_alpha, c.sigma_max)  # config validated
        return r_hat, sigma, alpha

    def act(
        self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
    ) -> ControlAction:
        """Solve (6.16) at instant ``k`` from the measured ``eta(k) = x`` (Alg. 6.1, step 6)."""
        t0 = time.perf_counter()
        eta = as_vector("x", as_array("x", x).reshape(-1), 3)
        as_int("k", k, minimum=0)
        c = self.config
        r_hat, sigma, alpha = self.model_parameters(estimate)
        # (6.15) as robustness_bounds computes it, on the validated config
        bounds = alpha * c.epsilon * self._bound_shape / c.T
        eta_s, u_s = self.reference.window(int(k), c.T, c.dt)
        params = self.nlp.stack(eta, eta_s, u_s, r_hat, bounds)
        if not np.all(np.isfinite(params)):
            raise ValueError(f"{self.name}: non-finite NLP parameters at k={k}")
        w0, lx, lg = self._warm_start()
        sol: NLPSolution | None = None
        try:
            sol, raw = self.nlp.solve(params, w0, lx, lg)
            solver_status = sol.solver_status
            if not sol.success and self.nlp.solver_name != "ipopt":
                # A second exact solver before any fallback: same problem, same optimum.
                sol, raw = self.nlp.solve(params, w0, lx, lg, use_ipopt=True)
                solver_status = f"{solver_status}->ipopt:{sol.solver_status}"
        except RuntimeError as exc:  # CasADi evaluation error: treat as a failed solve
            solver_status = f"error: {exc}"
        extra: dict[str, Any] = {"alpha": alpha, "bounds": bounds, "r_hat": r_hat,
                                 "sigma": sigma}
        if sol is not None and sol.status in USABLE:
            self._warm = raw
            extra.update({"predicted_eta": sol.eta, "predicted_p_e": sol.p_e,
                          "inputs": sol.inputs, "slack": sol.slack, "penalty": sol.penalty})
            info = solve_info(sol.result, cost=sol.cost, solver_status=solver_status,
                              solve_time=time.perf_counter() - t0,
                              slack_active=bool(np.max(sol.slack) > c.slack_tol), extra=extra)
            return self._fallback.action(sol.inputs, info, eta, k, self.name)
        self._warm = None
        failed = SolveInfo(SolveStatus.FAILED, solver_status, time.perf_counter() - t0,
                           extra=extra)

        def terminal_law(e: np.ndarray) -> np.ndarray:
            """(6.13) around the reference at instant k with the model parameter r_hat."""
            pe = position_error(e, eta_s[0])
            return np.asarray(terminal_control_law(pe, eta_s[0, 2] - e[2], u_s[0], r_hat, c.K))

        return self._fallback.action(None, failed, eta, k, self.name, terminal_law)

    # -- internals ------------------------------------------------------------------
    def _warm_start(self) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """Shifted previous primal solution and previous duals (None at the first solve)."""
        if self._warm is None:
            return None, None, None
        return self.nlp.shift(self._warm["x"]), self._warm["lam_x"], self._warm["lam_g"]


class RMPC(ALMPC):
    """Robust MPC of Sec. 6.5: the ALMPC's NLP with ``r_hat = r0_bar`` and ``alpha = 1/xi_alpha``.

    No estimation (the estimate argument of :meth:`act` is ignored): the model parameter
    is the centre ``r0_bar`` of ``R0`` and the shrinkage rate the constant
    ``1 / xi_alpha`` of [41, 241] (Remark 6.2).
    """

    adaptive = False

    def __init__(
        self, config: ALMPCConfig, reference: PathReference, name: str = "RMPC"
    ) -> None:
        super().__init__(config, reference, name=name)

    def model_parameters(self, estimate: ParameterEstimate | None) -> tuple[float, float, float]:
        """``(r0_bar, sigma_check, 1/xi_alpha)`` at every instant."""
        c = self.config
        return c.r_nominal, c.sigma_max, 1.0 / c.xi_alpha
