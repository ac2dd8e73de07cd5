"""The tube MPCs of Chapter 3: RMPC1, RMPC2, Algorithm 3.1 and Remark 3.4.

* :class:`ElasticTubeMPC` -- RMPC1 (Fleming, Kouvaritakis, Cannon 2015): elastic tubes on
  the fixed set ``Pol(Theta_0)``, nominal model at ``theta_hat_0``, cost ``W_0``.
* :class:`HomotheticTubeMPC` -- RMPC2 (Lorenzen, Cannon, Allgöwer 2019): homothetic tubes
  ``{z_l} (+) sigma_l {e : V e <= 1}`` with free centres ``z_l`` and the set of the
  estimator passed to :func:`ampc.sim.simulate`, robust over its vertices; cost ``W_0``
  (as in Lorenzen et al. the point estimate could enter only the cost; ``xi' W_0 xi``
  does not involve it, so ``theta_hat`` has no effect here). Recursively feasible
  after any set update ``Theta_{k+1} subset Theta_k``
  (:meth:`~ampc.control.tube.qp.TubeQP.shifted_candidate`).
* :class:`AdaptiveElasticTubeMPC` -- Algorithm 3.1: elastic tubes on ``Theta_{k+1}`` and
  the nominal model ``theta_hat_{k+1}`` of the estimator, and the cost ``W_{k+1}`` of
  Lemma 3.2 recomputed (with ``W_{k+1} <= W_k``, (3.23)) whenever the set changed;
  ``simplified=True`` is Remark 3.4 (``W_k = W_0``).

The set a controller uses is ``Theta_{k+1} = Pol(estimate.set) cap Theta_k`` (so it never
grows, whatever the estimator), and the nominal parameter is ``estimate.theta_hat``
projected onto it (the terminal argument needs ``theta_hat_{k+1} in Theta_{k+1}``).

A failed solve applies the candidate of the proof of Theorem 3.1, ``u = K x + v_{1|k-1}``
(the previous plan shifted), reported as :attr:`SolveStatus.FALLBACK`.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
import scipy.optimize
import scipy.spatial

from ampc._validation import as_scalar
from ampc.control.base import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.control.ocp import DEFAULT_QP_SOLVER, QP_SOLVERS
from ampc.control.tube.design import (
    CONTRACTION_GRID,
    TubeDesignError,
    TubeMPCProblem,
    cost_matrix,
    parameter_polytope,
)
from ampc.control.tube.qp import TubeQP, ray_directions
from ampc.errors import InfeasibleProblemError
from ampc.estimation.base import ParameterEstimate
from ampc.sets import Ellipsoid, Polytope

__all__ = ["AdaptiveElasticTubeMPC", "ElasticTubeMPC", "HomotheticTubeMPC", "TubeMPC"]

log = logging.getLogger(__name__)

_USABLE = (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL)


def _vertices(P: Polytope) -> np.ndarray | None:
    """Vertices of ``P``, or ``None`` when float enumeration fails (degenerate sliver)."""
    try:
        V = np.asarray(P.minimal().vertices, dtype=float)
    except (RuntimeError, ValueError):
        return None
    return V if V.ndim == 2 and V.shape[0] > 0 else None


#: Modes of ``set_update`` (:class:`TubeMPC`) and ``terminal_update``
#: (:class:`AdaptiveElasticTubeMPC`).
SET_UPDATES = ("every_step", "on_shrink")
TERMINAL_UPDATES = ("every_step", "on_shrink", "never")


def _width(vertices: np.ndarray) -> float:
    """Size of a parameter polytope for the ``"on_shrink"`` modes: ``vol^(1/n_theta)`` of
    its vertex hull (a length; 0 for a flat set), the width for ``n_theta = 1``."""
    v = np.asarray(vertices, dtype=float)
    p = v.shape[1]
    if p == 1:
        return float(np.ptp(v[:, 0]))
    if v.shape[0] <= p:
        return 0.0
    try:
        return float(scipy.spatial.ConvexHull(v).volume) ** (1.0 / p)
    except scipy.spatial.QhullError:
        return 0.0


def project_onto(theta: np.ndarray, P: Polytope) -> np.ndarray:
    """Euclidean projection of ``theta`` onto the polytope ``P`` (itself when inside)."""
    if P.contains(theta, tol=1e-10):
        return np.asarray(theta, dtype=float)
    A, b = np.asarray(P.A), np.asarray(P.b)
    c0 = P.chebyshev_center()[0]
    res = scipy.optimize.minimize(
        lambda t: 0.5 * float((t - theta) @ (t - theta)), c0, jac=lambda t: t - theta,
        constraints=[{"type": "ineq", "fun": lambda t: b - A @ t, "jac": lambda t: -A}],
        method="SLSQP", options={"ftol": 1e-12, "maxiter": 200})
    t = np.asarray(res.x, dtype=float)
    return t if P.contains(t, tol=1e-9) else c0


class TubeMPC(Controller):
    """Common machinery of the tube MPCs (problem P built once, updated in place).

    Parameters
    ----------
    problem
        :class:`~ampc.control.tube.design.TubeMPCProblem`.
    uses_estimate
        Read ``theta_hat`` and the set from the estimate at every step.
    adaptive_cost
        Recompute ``W_{k+1}`` (Lemma 3.2, (3.23)) when the set changes.
    homothetic
        Scalar tube sizes ``alpha_l = sigma_l 1``.
    extra_slots
        Vertex slots beyond those of ``Pol(Theta_0)`` (a set with more vertices than slots
        is not taken up; the previous, larger set is kept).
    solver
        QP backend (one of :data:`ampc.control.ocp.QP_SOLVERS`).
    set_update
        When the estimator's set is taken up: ``"every_step"`` (default, Algorithm 3.1
        as printed) or ``"on_shrink"``: only when its size (``vol^(1/n_theta)`` of the
        vertex hull) fell to ``1 - shrink_threshold`` of the size of the set in use, and
        ``theta_hat`` with it. Every taken-up set contains ``theta*`` and the sets in use
        never grow, so Theorems 3.1 and 3.2 hold as in their case (2) (the estimate
        frozen between take-ups). The QP data, and a dense solver's factorisation,
        change only at a take-up. The price is slower adaptation.
    shrink_threshold
        Relative shrink of ``"on_shrink"`` (also ``terminal_update``), in ``(0, 1)``.
    name
        Name in tables.
    """

    def __init__(self, problem: TubeMPCProblem, *, uses_estimate: bool, adaptive_cost: bool,
                 homothetic: bool, extra_slots: int = 4, solver: str = DEFAULT_QP_SOLVER,
                 set_update: str = "every_step", shrink_threshold: float = 0.1,
                 name: str = "tube MPC") -> None:
        if not isinstance(problem, TubeMPCProblem):
            raise TypeError(f"problem must be a TubeMPCProblem, got {type(problem).__name__}")
        if solver not in QP_SOLVERS:
            raise ValueError(f"solver must be one of {QP_SOLVERS}, got {solver!r}")
        if set_update not in SET_UPDATES:
            raise ValueError(f"set_update must be one of {SET_UPDATES}, got {set_update!r}")
        thr = as_scalar("shrink_threshold", shrink_threshold, positive=True)
        if thr >= 1.0:
            raise ValueError(f"shrink_threshold must lie in (0, 1), got {thr}")
        self.set_update = set_update
        self.shrink_threshold = thr
        self.problem = problem
        self.n_x, self.n_u = problem.n_x, problem.n_u
        self.name = name
        self.uses_estimate = uses_estimate
        self.adaptive_cost = adaptive_cost
        self.homothetic = homothetic
        self.solver = solver
        d = problem.design
        self._n_slots = d["vertices0"].shape[0] + (int(extra_slots) if uses_estimate else 0)
        self.qp = TubeQP(problem, self._n_slots, solver=solver, homothetic=homothetic)
        self._probe: TubeQP | None = None
        self.data = self._initial_data()
        self.reset(np.zeros(self.n_x))

    # ------------------------------------------------------------------ data

    def _initial_data(self) -> dict[str, Any]:
        d = self.problem.design
        return {"set": d["Theta0"], "vertices": d["vertices0"], "Hj": d["Hj0"],
                "theta_hat": d["theta_hat0"], "W": d["W0"]}

    def _load(self, qp: TubeQP, data: dict[str, Any]) -> None:
        """Write the data into ``qp`` -- only the parts that changed since the last load
        (an unchanged QP keeps its factorisation and warm start)."""
        key_model = (data["theta_hat"].tobytes(), data["vertices"].tobytes())
        key_cost = data["W"].tobytes()
        seen = getattr(qp, "_ampc_loaded", (None, None))
        if seen[0] != key_model:
            qp.set_model(data["theta_hat"], data["vertices"], data["Hj"])
        if seen[1] != key_cost:
            qp.set_cost(data["W"])
        qp._ampc_loaded = (key_model, key_cost)

    def reset(self, x0: np.ndarray) -> None:
        """New run: back to ``Pol(Theta_0)``, ``theta_hat_0``, ``W_0``.

        Raises
        ------
        InfeasibleProblemError
            Problem P has no solution at ``x0`` with the data at ``k = 0`` (Theorem 3.1
            needs a feasible start).
        """
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.shape != (self.n_x,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"{self.name}: x0 must be a finite vector of length {self.n_x}, "
                             f"got shape {np.shape(x0)}")
        if np.any(x0) and not self.is_feasible(x0):
            raise InfeasibleProblemError(
                f"{self.name}: x0 = {np.array2string(x0, precision=4)} is infeasible for "
                "problem P at k = 0 (outside the controller's feasible region)")
        self.data = self._initial_data()
        self._load(self.qp, self.data)
        self._seen_estimate: tuple[bytes, bytes, bytes] | None = None
        self._v_prev: np.ndarray | None = None
        #: the last applied solution vector of problem P (for the Theorem 3.1 candidate)
        self._z_prev: np.ndarray | None = None
        self.set_history: list[Polytope] = [self.data["set"]]
        #: LMI solves of Lemma 3.2 since the last reset (and how many failed, W_k kept)
        self.n_terminal_solves = 0
        self.n_terminal_failures = 0
        self._terminal_failed = False
        self._terminal_size = _width(self.data["vertices"])
        self._set_size = self._terminal_size

    def _terminal_due(self, vertices: np.ndarray) -> bool:
        """Whether Lemma 3.2's LMI is re-solved for the new set (see ``terminal_update``)."""
        mode = getattr(self, "terminal_update", "every_step")
        if mode == "never":
            return False
        if mode == "on_shrink":
            return _width(vertices) <= (1.0 - self.shrink_threshold) * self._terminal_size
        return True

    def _take_estimate(self, estimate: ParameterEstimate | None, k: int) -> bool:
        """Update the data from ``estimate``; True when the set changed."""
        if not self.uses_estimate:
            return False
        if estimate is None:
            raise ValueError(
                f"{self.name} needs the estimator's estimate (theta_hat and set): pass an "
                "estimator to simulate(); it would otherwise run as the robust baseline")
        S_new = estimate.set
        if S_new is None:
            raise ValueError(f"{self.name}: the estimate has no set")
        if isinstance(S_new, Ellipsoid):
            S_new = parameter_polytope(S_new, self.problem.n_directions)
        if not isinstance(S_new, Polytope):
            raise TypeError(f"{self.name}: estimate.set must be a Polytope or an Ellipsoid")
        key = (np.asarray(S_new.A).tobytes(), np.asarray(S_new.b).tobytes(),
               np.asarray(estimate.theta_hat).tobytes())
        if key == self._seen_estimate:
            return False  # the same estimate as at the previous step
        self._seen_estimate = key
        S_old = self.data["set"]
        changed = False
        V = _vertices(S_new)
        if V is not None and not np.all(S_old.contains(V, tol=1e-10)):
            V = _vertices(S_new & S_old)
            S_new = S_new & S_old
        if (V is not None and self.set_update == "on_shrink"
                and _width(V) > (1.0 - self.shrink_threshold) * self._set_size):
            return False  # keep the (larger) set in use and its theta_hat
        if V is not None and V.shape[0] <= self._n_slots and not (
            V.shape == self.data["vertices"].shape
            and np.allclose(V, self.data["vertices"], atol=1e-12)
        ):
            self.data["set"], self.data["vertices"] = S_new, V
            self._set_size = _width(V)
            self.data["Hj"] = self.problem.multipliers(V)
            changed = True
            if self.adaptive_cost and self._terminal_due(V):
                self.n_terminal_solves += 1
                self._terminal_size = _width(V)
                try:
                    self.data["W"] = cost_matrix(self.problem, V, self.data["W"])
                except Exception as exc:  # keep W_k: (3.22) still holds on the smaller set
                    self.n_terminal_failures += 1
                    self._terminal_failed = True
                    log.warning("%s: W_{k+1} LMI failed at k=%d (%s); keeping W_k, which "
                                "satisfies (3.22) on the smaller set (the guarantees hold)",
                                self.name, k, str(exc).splitlines()[0])
        self.data["theta_hat"] = project_onto(np.asarray(estimate.theta_hat, dtype=float),
                                              self.data["set"])
        return changed

    # ------------------------------------------------------------------ control

    def act(self, x: np.ndarray, k: int, estimate: ParameterEstimate | None = None
            ) -> ControlAction:
        """Solve problem P at ``x`` and apply ``u = K x + v_{0|k}``."""
        t0 = time.perf_counter()
        x = np.asarray(x, dtype=float).ravel()
        self._terminal_failed = False
        changed = self._take_estimate(estimate, k)
        if changed:
            self.set_history.append(self.data["set"])
        self._load(self.qp, self.data)
        self.qp.set_state(x)
        sol = self.qp.solve()
        K = self.problem.K
        extra: dict[str, Any] = {"n_vertices": int(self.data["vertices"].shape[0]),
                                 "primal_residual": float(sol.primal_residual),
                                 "theta_hat": self.data["theta_hat"].copy(),
                                 "terminal_lmi_failed": self._terminal_failed}
        if sol.status in _USABLE:
            parts = self.qp.split(sol.z)
            v = parts["v"]
            self._v_prev = v.copy()
            self._z_prev = np.asarray(sol.z, dtype=float).copy()
            u = K @ x + v[0]
            extra["alpha"] = parts["alpha"]
            info = SolveInfo(SolveStatus.OPTIMAL if sol.ok else SolveStatus.SUBOPTIMAL,
                             sol.solver_status, time.perf_counter() - t0,
                             cost=self.qp.cost(sol.z), extra=extra)
            return ControlAction(u[None, :], info)
        # the candidate of Theorem 3.1: the previous plan shifted, then v = 0
        if self._v_prev is not None and self._v_prev.shape[0] > 1:
            v0 = self._v_prev[1]
            self._v_prev = np.vstack([self._v_prev[1:], np.zeros((1, self.n_u))])
            which = "shifted_previous"
        else:
            v0 = np.zeros(self.n_u)
            which = "terminal_law"
        log.warning("%s: QP failed at k=%d (%s, residual %.2e); applying %s", self.name, k,
                    sol.solver_status, sol.primal_residual, which)
        info = SolveInfo(SolveStatus.FALLBACK, sol.solver_status, time.perf_counter() - t0,
                         fallback=which, extra=extra)
        return ControlAction((K @ x + v0)[None, :], info)

    # ------------------------------------------------------------------ feasibility

    def _probe_qp(self, data: str) -> TubeQP:
        if self._probe is None:
            self._probe = TubeQP(self.problem, self._n_slots, solver=self.solver,
                                 homothetic=self.homothetic)
        self._load(self._probe, self._initial_data() if data == "initial" else self.data)
        return self._probe

    def is_feasible(self, x: Any, data: str = "initial") -> bool:
        """Whether problem P has a solution at ``x`` (``data``: ``"initial"`` -- the data at
        ``k = 0`` -- or ``"current"`` -- what the controller has learned so far)."""
        if data not in ("initial", "current"):
            raise ValueError(f"data must be 'initial' or 'current', got {data!r}")
        xv = np.asarray(x, dtype=float).ravel()
        if xv.shape != (self.n_x,) or not np.all(np.isfinite(xv)):
            raise ValueError(f"x must be a finite vector of length {self.n_x}")
        qp = self._probe_qp(data)
        qp.set_state(xv)
        return qp.solve().status in _USABLE

    def feasible_region(self, data: str = "initial", n_rays: int = 64,
                        radius_cap: float = 1e4) -> Polytope:
        """Inner estimate of the feasible region of P: hull of its exact boundary on rays.

        Along each of ``n_rays`` directions ``d`` (even angles in 2-D, seeded Gaussian
        directions otherwise) one LP gives ``t* = max {t : P feasible at x = t d}`` (the
        feasible region is the projection of a polyhedron: convex, containing the origin);
        the convex hull of the points ``t* d`` lies inside the region (an inner estimate,
        exact at those points; capped at ``radius_cap`` when the region is unbounded).
        """
        if data not in ("initial", "current"):
            raise ValueError(f"data must be 'initial' or 'current', got {data!r}")
        qp = self._probe_qp(data)
        D = ray_directions(self.n_x, n_rays)
        t = qp.ray_lengths(D, radius_cap)
        return Polytope.from_vertices(t[:, None] * D)


class ElasticTubeMPC(TubeMPC):
    """RMPC1: elastic tube MPC on the fixed ``Pol(Theta_0)`` (Fleming et al. 2015)."""

    def __init__(self, problem: TubeMPCProblem, *, solver: str = DEFAULT_QP_SOLVER,
                 name: str = "RMPC1") -> None:
        super().__init__(problem, uses_estimate=False, adaptive_cost=False, homothetic=False,
                         solver=solver, name=name)


def _check_homothetic_terminal(problem: TubeMPCProblem, name: str) -> None:
    """Refuse a design whose terminal tube of the homothetic form ``sigma 1 + V z`` does
    not admit the disturbance (problem P would be infeasible everywhere), naming the
    rates of the design search where it does and the disturbance scale that works."""
    d = problem.design
    margin = float(d.get("homothetic_margin", float("inf")))
    if margin >= 1.0:
        return
    rows = d.get("search", ())
    if not rows and problem.tube_shape is None and d.get("design_context") is not None:
        rows = []
        for lam in CONTRACTION_GRID:
            try:
                c = d["design_context"].design(lam, None)
            except (ValueError, InfeasibleProblemError):
                continue
            rows.append({"contraction": lam, "disturbance_margin": c["margin"],
                         "homothetic_margin": c["margin_homothetic"]})
    ok = [r["contraction"] for r in rows
          if (r.get("homothetic_margin") or 0.0) >= 1.0
          and (r.get("disturbance_margin") or 0.0) >= 1.0]
    sugg: dict[str, Any] = {"disturbance_scale": float(np.floor(margin * 1e3) / 1e3)}
    ways = [f"a disturbance_set at most {sugg['disturbance_scale']:.3g} times as large"]
    if ok:
        sugg["contraction"] = ok[0]
        ways.insert(0, f"contraction={ok[0]:g} in the TubeMPCProblem")
    raise TubeDesignError(
        f"{name}: no homothetic terminal tube sigma 1 + V z admits the disturbance at "
        f"contraction={d['contraction']:g} (the largest admitted scale is {margin:.3g}); "
        "ways out: " + "; or ".join(ways),
        quantity="disturbance scale admitted by the homothetic terminal tube",
        shortfall=margin, suggestions=sugg)


class HomotheticTubeMPC(TubeMPC):
    """RMPC2: homothetic tubes with the estimator's point estimate and set (Lorenzen 2019)."""

    requires_estimate = True

    def __init__(self, problem: TubeMPCProblem, *, solver: str = DEFAULT_QP_SOLVER,
                 extra_slots: int = 4, set_update: str = "every_step",
                 shrink_threshold: float = 0.1, name: str = "RMPC2") -> None:
        if isinstance(problem, TubeMPCProblem):
            _check_homothetic_terminal(problem, name)
        super().__init__(problem, uses_estimate=True, adaptive_cost=False, homothetic=True,
                         extra_slots=extra_slots, solver=solver, set_update=set_update,
                         shrink_threshold=shrink_threshold, name=name)




class AdaptiveElasticTubeMPC(TubeMPC):
    """Algorithm 3.1 (``simplified=False``) or Remark 3.4 (``simplified=True``).

    Parameters
    ----------
    problem
        :class:`~ampc.control.tube.design.TubeMPCProblem`.
    simplified
        Remark 3.4: keep ``W_k = W_0``.
    terminal_update
        When Lemma 3.2's LMI for ``W_{k+1}`` is re-solved (Algorithm 3.1, line 4):
        ``"every_step"`` (default, as printed) whenever the set ``Theta_{k+1}`` changed;
        ``"on_shrink"`` only when the set's size (``vol^(1/n_theta)``) fell to
        ``1 - shrink_threshold`` of its size at the last solve (default 0.1); ``"never"``
        keeps ``W_0`` (the cost of Remark 3.4 with Algorithm 3.1's name).

        Why the guarantees survive skipping a solve: (3.22) is, for a fixed ``W``, the
        condition ``W - Psi(theta)' W Psi(theta) - Qbar >= 0`` with ``Psi`` affine in
        ``theta``, a matrix-concave function of ``theta`` (``Psi -> Psi' W Psi`` is
        matrix-convex for ``W >= 0``). A ``W_k`` that satisfies it on the vertices of
        ``Theta_k`` satisfies it on ``Co(vertices) = Theta_k``, hence on every
        ``Theta_{k+1} subset Theta_k`` (the controller's sets never grow). So
        ``W_{k+1} = W_k`` is a valid Lemma 3.2 weight and satisfies (3.23) with equality;
        Theorem 3.1 (the QP's constraints do not involve ``W``) and the cost decrease of
        Theorem 3.2 (which needs (3.22) at ``theta*`` and (3.23)) hold unchanged. A re-solve
        only lowers the bound (``W_{k+1} <= W_k``).
    set_update, shrink_threshold
        See :class:`TubeMPC` (``shrink_threshold`` serves both ``"on_shrink"`` modes).
    """

    requires_estimate = True

    def __init__(self, problem: TubeMPCProblem, simplified: bool = False, *,
                 solver: str = DEFAULT_QP_SOLVER, extra_slots: int = 4,
                 terminal_update: str = "every_step", set_update: str = "every_step",
                 shrink_threshold: float = 0.1, name: str | None = None) -> None:
        if terminal_update not in TERMINAL_UPDATES:
            raise ValueError(
                f"terminal_update must be one of {TERMINAL_UPDATES}, got {terminal_update!r}")
        self.terminal_update = terminal_update
        super().__init__(problem, uses_estimate=True, adaptive_cost=not simplified,
                         homothetic=False, extra_slots=extra_slots, solver=solver,
                         set_update=set_update, shrink_threshold=shrink_threshold,
                         name=name or ("Remark3.4" if simplified else "Alg3.1"))
        self.simplified = bool(simplified)
