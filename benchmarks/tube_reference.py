"""A deliberately plain robust homothetic tube MPC, written directly in CVXPY.

An independent reference for the coverage benchmark ``benchmarks/tube_coverage.py``, in
the form of Lorenzen, Cannon & Allgöwer (2019): the predicted states lie in the tube
``X_l = {z_l} (+) alpha_l X_0`` (centres ``z_l`` and scalar sizes ``alpha_l >= 0`` free),
``u = K x + v_l`` on it, and every condition is written per vertex -- no multipliers:

* ``x_k in X_0|k``: ``V_0 (x_k - z_0) <= alpha_0 1``;
* tube inclusion, for every vertex ``theta^j`` of ``Theta_0`` and every vertex ``x^i`` of
  ``X_0``: ``V_0 (phi^j (z_l + alpha_l x^i) + B^j v_l - z_{l+1}) + h_W(V_0) <=
  alpha_{l+1} 1`` (``phi^j = A^j + B^j K``);
* constraints, per vertex ``x^i``: ``F (z_l + alpha_l x^i) + G (K (z_l + alpha_l x^i) +
  v_l) <= 1``, ``l = 0..N``;
* terminal: the last cross-section inside a robust positively invariant set ``Omega`` of
  the closed loop ``x+ in Co{phi^j} x (+) W`` in ``{(F + G K) x <= 1}`` (the maximal one,
  computed once offline): ``H_Omega (z_N + alpha_N x^i) <= h_Omega`` per vertex ``x^i``.

``X_0 = {x : V_0 x <= 1}`` is the maximal lambda-contractive polytope of ``Co{phi^j}`` in
the constraint set (Lorenzen et al.'s choice of a lambda-contractive ``X_0``), for the rate
of ``REFERENCE_CONTRACTIONS`` with the largest mean feasible extent of P along the state
axes (one LP per axis direction and rate). ``K`` is the robust LMI
gain of the problem. This module shares only the offline set recursions
(:mod:`ampc.invariance`) and the gain with ``ampc``; problem P itself is written here
from scratch, so that the two formulations check each other. The terminal condition is
the inclusion of the last cross-section in ``Omega``, the generous reading of an RPI
terminal set: the feasible region at ``k = 0`` it gives is a reference to compare
coverages with, not a claim of recursive feasibility of this reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from ampc.invariance import contractive_polytope, invariant_recursion, tube_shape_matrix
from ampc.sets import Polytope

REFERENCE_CONTRACTIONS = (0.95, 0.9, 0.8, 0.7, 0.6)


@dataclass
class ReferenceTubeMPC:
    """The reference's problem at ``k = 0`` for one system, built once (``x`` a parameter).

    Parameters
    ----------
    A_vertices, B_vertices
        ``A(theta^j)``, ``B(theta^j)`` at the vertices of ``Theta_0``.
    F, G
        Mixed constraints ``F x + G u <= 1``.
    K
        Prestabilising gain.
    W
        Additive disturbance polytope (or ``None``).
    N
        Horizon.
    """

    A_vertices: list[np.ndarray]
    B_vertices: list[np.ndarray]
    F: np.ndarray
    G: np.ndarray
    K: np.ndarray
    W: Polytope | None
    N: int = 10

    def __post_init__(self) -> None:
        n = self.F.shape[1]
        phis = [A + B @ self.K for A, B in zip(self.A_vertices, self.B_vertices, strict=True)]
        FK = self.F + self.G @ self.K
        X = Polytope(FK, np.ones(FK.shape[0]))
        if not X.is_bounded:  # one-sided constraints: the same 100x box cap as the sets
            r = 100.0 / float(np.min(np.linalg.norm(FK, axis=1)))
            X = X & Polytope.box(-r * np.ones(n), r * np.ones(n))
        best = None
        for lam in REFERENCE_CONTRACTIONS:
            try:
                S = contractive_polytope(phis, lam, X)
            except Exception:  # no lambda-contractive set at this rate
                continue
            score = self._ray_score(*self._build(S, phis, X, ray=True))
            if best is None or score > best[0]:
                best = (score, lam, S)
        if best is None:
            raise RuntimeError("reference: no lambda-contractive X_0 for any rate of "
                               f"{REFERENCE_CONTRACTIONS}")
        self.ray_score, self.contraction, S = best
        self.problem, self.x = self._build(S, phis, X, ray=False)

    def _build(self, S: Polytope, phis: list[np.ndarray], X: Polytope, ray: bool
               ) -> tuple[cp.Problem, cp.Parameter]:
        """Problem P of the reference for the tube shape ``S``; ``ray``: with ``x = t d``
        (``d`` the returned parameter) and ``max t``, else feasibility at the parameter
        ``x``."""
        n, m, N = self.F.shape[1], self.G.shape[1], self.N
        V0 = tube_shape_matrix(S)
        Xv = np.asarray(Polytope(V0, np.ones(V0.shape[0])).vertices)
        if not hasattr(self, "_omega"):
            Om = invariant_recursion(phis, X, W=self.W, max_iter=300, name="reference").set
            self._omega = Om.minimal()
        HO, hO = np.asarray(self._omega.A), np.asarray(self._omega.b)
        wbar = np.zeros(V0.shape[0]) if self.W is None else np.asarray(self.W.support(V0))
        self.n_vertices_X0, self.n_facets_Omega = Xv.shape[0], HO.shape[0]
        z = cp.Variable((N + 1, n))
        al = cp.Variable(N + 1, nonneg=True)
        v = cp.Variable((N, m))
        par = cp.Parameter(n)
        if ray:
            t = cp.Variable()
            x = t * par
            cons = [t >= 0, t <= 1e3]
        else:
            x = par
            cons = []
        cons.append(V0 @ (x - z[0]) <= al[0])
        # the q vertices x^i of X_0 at once: p = (1_q kron I_n) z_l + vec(X^v) alpha_l
        q = Xv.shape[0]
        ones_q = np.ones((q, 1))
        E = np.kron(ones_q, np.eye(n))
        xv = Xv.ravel()
        FK = np.kron(np.eye(q), self.F + self.G @ self.K)
        Gq = np.kron(ones_q, self.G)
        Vq = np.kron(ones_q, V0)
        for ell in range(N + 1):
            p = E @ z[ell] + xv * al[ell]
            if ell < N:
                cons.append(FK @ p + Gq @ v[ell] <= 1)
                for A, B in zip(self.A_vertices, self.B_vertices, strict=True):
                    Phi = np.kron(np.eye(q), V0 @ (A + B @ self.K))
                    cons.append(Phi @ p + np.kron(ones_q, V0 @ B) @ v[ell]
                                - Vq @ z[ell + 1] + np.tile(wbar, q) <= al[ell + 1])
            else:
                cons.append(FK @ p <= 1)
                cons.append(np.kron(np.eye(q), HO) @ p <= np.tile(hO, q))
        return cp.Problem(cp.Maximize(t) if ray else cp.Minimize(0), cons), par

    def _ray_score(self, problem: cp.Problem, d: cp.Parameter) -> float:
        """Mean of ``max t`` along the ``2 n`` axis directions (0 where infeasible): the
        reference's choice of its contraction rate."""
        n = d.shape[0]
        total = 0.0
        for dvec in np.vstack([np.eye(n), -np.eye(n)]):
            d.value = dvec
            try:
                problem.solve(solver="CLARABEL")
            except cp.SolverError:
                continue
            if problem.status == "optimal":
                total += float(problem.value)
        return total / (2 * n)

    def is_feasible(self, x: np.ndarray) -> bool:
        """Whether the reference's problem has a solution at ``x`` (Clarabel)."""
        self.x.value = np.asarray(x, dtype=float)
        try:
            self.problem.solve(solver="CLARABEL")
        except cp.SolverError:
            return False
        return self.problem.status == "optimal"
