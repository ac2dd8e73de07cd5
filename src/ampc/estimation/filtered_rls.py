"""Filtered RLS estimator with an ellipsoidal set bound, eqs. (3.4)-(3.11) (Sec. 3.3).

For ``x_{k+1} = A0 x_k + B0 u_k + g(x_k, u_k) theta*`` with
``g(x, u) = [A_1 x + B_1 u, ..., A_p x + B_p u]`` the estimator runs

* the regressor filter (3.4) ``w_{k+1} = g(x_k, u_k) - K_e w_k``, ``w_0 = 0``;
* the auxiliary error (3.8) ``eta_{k+1} = -K_e eta_k``; with ``x_hat_0 = x_0`` and
  ``w_0 = 0`` it starts at ``eta_0 = x_tilde_0 - w_0 theta_tilde_0 = 0``;
* RLS with forgetting (3.9) ``Gamma_{k+1} = lam Gamma_k + w_k' w_k``,
  ``theta_hat_{k+1} = theta_hat_k + Gamma_{k+1}^{-1} w_k' (x_tilde_k - eta_k)``;
* the state estimator (3.5)
  ``x_hat_{k+1} = A0 x_k + B0 u_k + g theta_hat_{k+1} + K_e x_tilde_k
  + K_e w_k (theta_hat_k - theta_hat_{k+1})``;
* the ellipsoid (3.10) ``Theta_hat_k = {theta : (theta - theta_hat_k)' Gamma_k
  (theta - theta_hat_k) <= V_k}``, ``V_{k+1} = lam V_k``;
* and the polytope ``Theta_bar_k = Pol(Theta_hat_k) cap Theta_bar_{k-1}`` of Sec. 3.4.1,
  kept with a fixed set of directions ``D`` so that it is ``{theta : D theta <= b_k}``
  with ``b_k = min(b_{k-1}, h_{Theta_hat_k}(D))``.

Checks of the formulas against each other (``tests/estimation/test_filtered_rls.py``):
subtracting (3.1) from (3.5) gives (3.6) with ``theta_tilde = theta* - theta_hat``, and
(3.4)-(3.7) give (3.8). Then ``x_tilde_k - eta_k = w_k theta_tilde_k``, and (3.9) gives
``Gamma_{k+1} theta_tilde_{k+1} = lam Gamma_k theta_tilde_k``, hence
``theta_tilde_{k+1}' Gamma_{k+1} theta_tilde_{k+1} <= lam theta_tilde_k' Gamma_k
theta_tilde_k`` (because ``Gamma_{k+1} >= lam Gamma_k``): the proof of Lemma 3.1.
``V_0 = lambda_max(Gamma_0) r_0^2`` makes ``theta* in Theta_hat_0`` for a ball ``Theta_0``
of radius ``r_0`` around ``theta_hat_0``; for a polytopic ``Theta_0`` we take
``V_0 = max_vertices (theta - theta_hat_0)' Gamma_0 (theta - theta_hat_0)`` (exact).

Termination (Algorithm 3.1, step 2): the parameter update runs while
``||x_tilde_k|| >= eps_x`` or ``V_k >= eps_r``; otherwise ``theta_hat``, ``Gamma``, ``V``
and the set are frozen (the filter and the state estimator keep running; (3.8) holds for
any sequence of estimates the state estimator uses).

Lemma 3.1 assumes no disturbance. With ``disturbance_set`` given the estimator still
computes ``theta_hat`` but does **not** claim the bound: its set stays ``Pol(Theta_0)``,
``bound`` and ``radius`` are ``nan`` (use :class:`~ampc.estimation.PolytopicSetMembership`
for a set under a disturbance).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ampc._validation import as_matrix, as_scalar, as_spd, as_vector
from ampc.errors import InconsistentDataError
from ampc.estimation.base import Estimator, ParameterEstimate
from ampc.estimation.polytopic import support_lp
from ampc.models.base import Premises
from ampc.sets import Ellipsoid, Polytope
from ampc.sets.ellipsoid import default_directions

__all__ = ["FilteredRLSEstimator", "pol_directions"]

#: Relative tolerance of the consistency check of ``theta_hat`` (rounding of the RLS step;
#: on consistent data the estimate stays inside by 5e-11 or more in a random search).
_CONSISTENCY_RTOL = 1e-8


def pol_directions(theta_set: Polytope | Ellipsoid, n_directions: int | None = None) -> np.ndarray:
    """The fixed directions of ``Pol(.)``: default tangent directions, plus ``Theta_0``'s rows.

    ``n_directions`` defaults to 8 in 2-D and ``2 n + 2 n^2`` otherwise (as
    :meth:`ampc.sets.Ellipsoid.outer_polytope`).
    """
    n = theta_set.dim
    if n_directions is None:
        n_directions = 2 if n == 1 else (8 if n == 2 else 2 * n + 2 * n * n)
    D = default_directions(n, n_directions)
    if isinstance(theta_set, Polytope):
        A = np.asarray(theta_set.A, dtype=float)
        A = A / np.linalg.norm(A, axis=1, keepdims=True)
        extra = [a for a in A if np.min(np.max(np.abs(D - a), axis=1)) > 1e-9]
        if extra:
            D = np.vstack([D, np.array(extra)])
    return D


class FilteredRLSEstimator(Estimator):
    """RLS estimator of Sec. 3.3 with the set ``Theta_k = Theta_{k-1} cap Theta_hat_k``.

    Parameters
    ----------
    system
        A :class:`~ampc.models.LinearParametricSystem`.
    theta_set
        ``Theta_0``: an :class:`~ampc.sets.Ellipsoid` (a ball ``||theta - c|| <= r_0`` as in
        Sec. 3.2) or a bounded :class:`~ampc.sets.Polytope`.
    K_e
        Schur stable ``(n_x, n_x)`` filter gain of (3.4) (default ``0``).
    lam
        Forgetting factor ``lambda in (0, 1)`` of (3.9b).
    Gamma0
        ``Gamma_0``, a positive scalar ``beta`` (``beta I``) or an SPD matrix.
    theta_hat0
        ``theta_hat_0`` (default: the centre of the ellipsoid, or the Chebyshev centre of
        the polytope); must lie in ``Theta_0``.
    eps_x, eps_r
        Termination tolerances of Algorithm 3.1 (``0`` disables termination).
    n_directions
        Number of directions of ``Pol(.)`` (see :func:`pol_directions`).
    disturbance_set
        Optional polytope ``W``: then the set bound of Lemma 3.1 is not claimed, the set
        stays ``Pol(Theta_0)`` and a ``UserWarning`` says so at construction.
    """

    set_monotone = True

    def __init__(
        self,
        system: Any,
        theta_set: Polytope | Ellipsoid,
        *,
        K_e: Any = None,
        lam: float = 0.5,
        Gamma0: Any = 1.0,
        theta_hat0: Any = None,
        eps_x: float = 0.0,
        eps_r: float = 0.0,
        n_directions: int | None = None,
        disturbance_set: Polytope | None = None,
    ) -> None:
        if not (hasattr(system, "A0") and hasattr(system, "regressor")):
            raise TypeError(
                f"system must be a LinearParametricSystem, got {type(system).__name__}"
            )
        self.system = system
        n_x, n_th = system.n_x, system.n_theta
        if n_th == 0:
            raise ValueError("system has no uncertain parameters (n_theta = 0)")
        self.n_x, self.n_u, self.n_theta = n_x, system.n_u, n_th
        if not isinstance(theta_set, Polytope | Ellipsoid):
            raise TypeError(
                f"theta_set must be a Polytope or an Ellipsoid, got {type(theta_set).__name__}"
            )
        if theta_set.dim != n_th:
            raise ValueError(f"theta_set has dimension {theta_set.dim}, expected n_theta={n_th}")
        if isinstance(theta_set, Polytope) and (theta_set.is_empty or not theta_set.is_bounded):
            raise ValueError("theta_set must be a non-empty bounded polytope")
        self.theta_set = theta_set
        self.K_e = np.zeros((n_x, n_x)) if K_e is None else as_matrix("K_e", K_e, (n_x, n_x))
        if np.max(np.abs(np.linalg.eigvals(self.K_e))) >= 1.0:
            raise ValueError("K_e must be Schur stable (spectral radius < 1), eq. (3.4)")
        lam_v = as_scalar("lam", lam, positive=True)
        if lam_v >= 1.0:
            raise ValueError(f"lam must lie in (0, 1), got {lam}")
        self.lam = lam_v
        if np.ndim(Gamma0) == 0:
            self.Gamma0 = as_scalar("Gamma0", Gamma0, positive=True) * np.eye(n_th)
        else:
            self.Gamma0 = as_spd("Gamma0", Gamma0, n_th)
        if theta_hat0 is None:
            c = theta_set.center if isinstance(theta_set, Ellipsoid) else (
                theta_set.chebyshev_center()[0])
        else:
            c = as_vector("theta_hat0", theta_hat0, n_th, allow_scalar=True)
        if not theta_set.contains(c, tol=1e-9):
            raise ValueError("theta_hat0 must lie in theta_set")
        self.theta_hat0 = np.array(c, dtype=float)
        self.eps_x = as_scalar("eps_x", eps_x, nonnegative=True)
        self.eps_r = as_scalar("eps_r", eps_r, nonnegative=True)
        if disturbance_set is not None and not isinstance(disturbance_set, Polytope):
            raise TypeError("disturbance_set must be a Polytope or None")
        self.disturbance_set = disturbance_set
        self.claims_bound = disturbance_set is None
        if disturbance_set is not None:
            warnings.warn(
                "FilteredRLSEstimator with a disturbance_set learns no set: Lemma 3.1 assumes "
                "no disturbance, so the set stays Pol(Theta_0) and an adaptive tube MPC fed "
                "by it is the robust one; use PolytopicSetMembership (2.16)-(2.17), whose set "
                "is guaranteed under a bounded disturbance",
                UserWarning, stacklevel=2)
        self.directions = pol_directions(theta_set, n_directions)
        self.V0 = self._initial_bound()
        # Theta_bar_0 = Pol(Theta_0) on the fixed directions.
        self.b0 = np.asarray(theta_set.support(self.directions), dtype=float)
        self.reset()

    def _initial_bound(self) -> float:
        """``V_0`` with ``theta* in Theta_hat_0`` for every ``theta* in Theta_0``."""
        G0, c = self.Gamma0, self.theta_hat0
        if isinstance(self.theta_set, Ellipsoid):
            # max ||theta - c|| over the ellipsoid: centre offset + largest semi-axis (r_0)
            semi = float(np.sqrt(np.max(np.linalg.eigvalsh(self.theta_set.shape))))
            r0 = float(np.linalg.norm(self.theta_set.center - c)) + semi
            return float(np.max(np.linalg.eigvalsh(G0))) * r0**2
        Vt = self.theta_set.vertices - c
        return float(np.max(np.einsum("ij,jk,ik->i", Vt, G0, Vt)))

    # ------------------------------------------------------------------ interface

    def reset(self) -> None:
        """Back to the prior; the time-0 step of (3.9) (``w_0 = 0``) is applied here.

        With ``w_0 = 0`` and ``x_tilde_0 = 0`` that step gives ``theta_hat_1 = theta_hat_0``,
        ``Gamma_1 = lam Gamma_0`` and ``V_1 = lam V_0``: the same ellipsoid, so the estimate
        the controller sees at ``k = 0`` is ``(theta_hat_0, Pol(Theta_0))``.
        """
        self.theta_prev = self.theta_hat0.copy()
        self.theta_hat = self.theta_hat0.copy()
        self.w = np.zeros((self.n_x, self.n_theta))
        self.eta = np.zeros(self.n_x)
        self.x_tilde = np.zeros(self.n_x)
        self.b = self.b0.copy()
        # the intersection of the Pol(Theta_hat_j) alone (without Pol(Theta_0)): the set
        # that consistent data keep theta_hat in (_check_consistent)
        self.b_hat = np.full(self.b0.shape, np.inf)
        self.updates = 0
        # Gamma_bar = Gamma / V is kept instead of Gamma: Gamma_k -> 0 along unexcited
        # directions (forgetting), V_k -> 0 too, their ratio -- the ellipsoid -- does not;
        # Gamma_bar_{k+1} = Gamma_bar_k + w'w / V_{k+1} never loses definiteness.
        self.Gamma_bar, self.V = self.Gamma0 / self.V0, self.V0
        self._rls_step()
        self._estimate = self._make_estimate()

    def _polytope(self) -> Polytope:
        return Polytope(self.directions, self.b)

    def _make_estimate(self) -> ParameterEstimate:
        P = self._polytope()
        n = self.n_theta
        h = support_lp(P, np.vstack([np.eye(n), -np.eye(n)]))  # LPs: robust on slivers
        size = float(np.max(h[:n] + h[n:]) / 2)
        if not self.claims_bound:
            return ParameterEstimate(theta_hat=self.theta_hat, set=P, size=size)
        radius = float(np.sqrt(1.0 / np.min(np.linalg.eigvalsh(self.Gamma_bar))))
        return ParameterEstimate(theta_hat=self.theta_hat, set=P, size=size,
                                 radius=radius, bound=self.V)

    @property
    def ellipsoid(self) -> Ellipsoid:
        """``Theta_hat`` of (3.10) at the latest estimate."""
        return Ellipsoid.from_quadratic(self.theta_hat, self.Gamma_bar, 1.0)

    @property
    def Gamma(self) -> np.ndarray:
        """``Gamma_k`` of (3.9b) (``= V_k Gamma_bar_k``)."""
        return self.V * self.Gamma_bar

    def _ellipsoid_support(self, D: np.ndarray) -> np.ndarray:
        """``h(d) = d' theta_hat + sqrt(d' Gamma_bar^{-1} d)`` for the rows of ``D``."""
        L = np.linalg.cholesky(self.Gamma_bar)
        Y = np.linalg.solve(L, D.T)  # ||L^{-1} d||^2 = d' Gamma_bar^{-1} d
        return D @ self.theta_hat + np.linalg.norm(Y, axis=0)

    def _rls_step(self) -> bool:
        """(3.9) and (3.11) at time ``k`` (``w = w_k``, ``x_tilde = x_tilde_k``).

        Returns False when the termination criterion of Algorithm 3.1 froze the update.
        """
        th_k = self.theta_hat
        self.theta_prev = th_k
        active = (np.linalg.norm(self.x_tilde) >= self.eps_x) or (self.V >= self.eps_r)
        if not active:
            return False  # Algorithm 3.1, step 6: everything frozen
        w = self.w
        V_new = self.lam * self.V
        # Gamma_{k+1} = lam Gamma_k + w'w, divided by V_{k+1} = lam V_k
        Gb = self.Gamma_bar + (w.T @ w) / V_new
        Gb = 0.5 * (Gb + Gb.T)
        theta_new = th_k + np.linalg.solve(Gb, w.T @ (self.x_tilde - self.eta)) / V_new
        if self.claims_bound:
            self._check_consistent(theta_new)
        self.theta_hat = theta_new
        self.Gamma_bar, self.V = Gb, V_new
        self.updates += 1
        if self.claims_bound:
            h = self._ellipsoid_support(self.directions)
            b = np.minimum(self.b, h)
            if Polytope(self.directions, b).is_empty:
                raise InconsistentDataError(
                    "FilteredRLSEstimator: Theta_bar_k is empty -- theta* is not in Theta_0 "
                    "or the plant is not x+ = A(theta*) x + B(theta*) u (Lemma 3.1 assumes "
                    "no disturbance)"
                )
            self.b = b
            self.b_hat = np.minimum(self.b_hat, h)
        return True

    def _check_consistent(self, theta_new: np.ndarray) -> None:
        """Refuse ``theta_hat_{k+1}`` outside a set that consistent data keep it in.

        With ``theta* in Theta_hat_0`` and the plant ``x+ = A(theta*) x + B(theta*) u``,
        the RLS cost of (3.9) is ``Q_k(theta) = lam^k Q_0(theta) + sum_i lam^(k-1-i)
        ||w_i (theta - theta*)||^2 - C_k`` with ``C_k >= 0``; from ``Q_{k+1}(theta_hat_{k+1})
        = 0 <= Q_{k+1}(theta*)`` follows ``Q_j(theta_hat_{k+1}) <= lam^j V_0 = V_j`` for every
        ``j <= k``: the new estimate lies in every earlier ellipsoid ``Theta_hat_j`` of
        (3.10), hence in the intersection of their ``Pol(.)``. An estimate outside the
        latest ellipsoid or that intersection proves the data inconsistent, one update
        or more before the intersection empties.
        """
        d = theta_new - self.theta_hat
        level = float(d @ self.Gamma_bar @ d)  # Q_k(theta_hat_{k+1}) / V_k
        excess = self.directions @ theta_new - self.b_hat
        slack = _CONSISTENCY_RTOL * (1.0 + np.abs(self.b_hat))
        if level > 1.0 + _CONSISTENCY_RTOL or np.any(excess > slack):
            raise InconsistentDataError(
                f"FilteredRLSEstimator: at update {self.updates + 1} the estimate "
                f"theta_hat = {np.round(theta_new, 6).tolist()} left the set that Lemma 3.1 "
                "keeps it in (the earlier ellipsoids Theta_hat_j of (3.10): level "
                f"{level:.6g} > 1 or {float(np.max(excess)):.3g} outside their Pol(.)) -- "
                "theta* is not in Theta_0 or the plant is not x+ = A(theta*) x + B(theta*) u "
                "(Lemma 3.1 assumes no disturbance)"
            )

    def update(self, x_prev: np.ndarray, inputs: np.ndarray, x: np.ndarray) -> None:
        """One step with ``(x_{k-1}, u_{k-1}, x_k)``.

        First the part of the step ``k - 1`` that needs ``u_{k-1}``: the state estimate
        ``x_hat_k`` (3.5), the filter ``w_k`` (3.4) and ``eta_k`` (3.8); then
        ``x_tilde_k = x_k - x_hat_k`` and the RLS step (3.9) with the set update (3.11),
        which give ``theta_hat_{k+1}`` and ``Theta_{k+1}`` for the controller at time ``k``.

        Raises
        ------
        EmptySetError
            ``Theta_bar`` became empty (only possible when ``theta* notin Theta_0`` or the
            plant is not the model: Lemma 3.1).
        """
        xk1 = as_vector("x_prev", x_prev, self.n_x)
        xk = as_vector("x", x, self.n_x)
        U = np.asarray(inputs, dtype=float).reshape(-1, self.n_u)
        if U.shape[0] != 1:
            raise ValueError(f"FilteredRLSEstimator needs one input per step, got {U.shape[0]}")
        u = as_vector("inputs", U[0], self.n_u)
        g = self.system.regressor(xk1, u)
        Ke = self.K_e
        x_hat = (self.system.A0 @ xk1 + self.system.B0 @ u + g @ self.theta_hat
                 + Ke @ self.x_tilde + Ke @ self.w @ (self.theta_prev - self.theta_hat))
        self.w = g - Ke @ self.w
        self.eta = -Ke @ self.eta
        self.x_tilde = xk - x_hat
        if self._rls_step():  # a frozen step keeps the same estimate object
            self._estimate = self._make_estimate()

    @property
    def premises(self) -> Premises:
        """``theta* in Theta_0`` and the disturbance in ``disturbance_set``; without one,
        no disturbance at all (Lemma 3.1 assumes ``x+ = A(theta*) x + B(theta*) u``)."""
        W = self.disturbance_set
        if W is None:
            W = Polytope.box(np.zeros(self.n_x), np.zeros(self.n_x))
        return Premises(parameter_set=self.theta_set, disturbance_set=W)

    @property
    def estimate(self) -> ParameterEstimate:
        """``theta_hat``, ``Theta_bar`` (Polytope), size, ``radius``, ``bound = V_k``."""
        return self._estimate

    def contains(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether ``theta in Theta_bar_k`` (within ``tol``)."""
        t = as_vector("theta", theta, self.n_theta, allow_scalar=True)
        return bool(self._polytope().contains(t, tol=tol))
