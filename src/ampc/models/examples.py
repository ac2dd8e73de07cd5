"""The thesis's example systems as frozen data.

Inside:

* :func:`ch3_linear_example` -- the linear system with multiplicative uncertainty of
  Sec. 3.5 (data of Table 3.1);
* :func:`ch4_nonlinear_example` -- the discrete-time nonlinear system of Sec. 4.4
  (modified example of [40]) with its terminal ingredients.

Checks of the Ch.3 data against the text (tests/models/test_linear_models.py):
``theta* = [-0.2, 0.5]`` has norm 0.539 < 1, so it lies in ``Theta_0``; the spectral
radius of ``A(theta) + B(theta) K`` over the unit ball is at most about 0.69, and a
common quadratic Lyapunov matrix exists (``K`` is quadratically stabilising, as (3.3)
requires). Because ``A_2 = -A_1``, ``A(theta)`` depends on ``theta_1 - theta_2`` only and
``B(theta)`` on ``theta_1 - 1.5 theta_2``; the two combinations are independent, so
``theta`` is still identifiable from ``(x, u)`` data.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ampc.models.linear import LinearParametricSystem
from ampc.models.nonlinear import AffineNonlinearSystem

__all__ = ["Ch3LinearExample", "Ch4NonlinearExample", "ch3_linear_example", "ch4_nonlinear_example"]


def _box_h(bound: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = bound.size
    return np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([bound, bound])


@dataclass(frozen=True)
class Ch3LinearExample:
    """Data of the numerical example of Sec. 3.5.

    Attributes
    ----------
    system
        ``A(theta) = A0 + A1 theta_1 + A2 theta_2`` with ``A2 = -A1``; ``B2 = -1.5 B1``.
    theta_center, theta_radius
        ``Theta_0 = {theta : ||theta - center||_2 <= radius}`` (unit ball at 0).
    x_max, u_max
        Box bounds ``|x|_inf <= 17``, ``|u|_inf <= 4``.
    Q, R, K, N
        Weights, prestabilising gain of (3.3), horizon.
    x0, theta_true
        Initial state and the real parameter ``theta*``.
    M0, gamma0, eps_r, eps_x, lam, Gamma0
        The remaining Algorithm 3.1 data reported in the text.
    """

    system: LinearParametricSystem
    theta_center: np.ndarray
    theta_radius: float
    x_max: np.ndarray
    u_max: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    N: int
    x0: np.ndarray
    theta_true: np.ndarray
    M0: int
    gamma0: float
    eps_r: float
    eps_x: float
    lam: float
    Gamma0: np.ndarray

    @property
    def state_constraints(self) -> tuple[np.ndarray, np.ndarray]:
        """``(H, h)`` with ``{x : H x <= h}`` the state box."""
        return _box_h(self.x_max)

    @property
    def input_constraints(self) -> tuple[np.ndarray, np.ndarray]:
        """``(H, h)`` with ``{u : H u <= h}`` the input box."""
        return _box_h(self.u_max)

    @property
    def mixed_constraints(self) -> tuple[np.ndarray, np.ndarray]:
        """``(F, G)`` of the mixed form (3.2) ``F x + G u <= 1`` of both boxes."""
        n_x, n_u = self.x_max.size, self.u_max.size
        Hx, hx = self.state_constraints
        Hu, hu = self.input_constraints
        F = np.vstack([Hx / hx[:, None], np.zeros((2 * n_u, n_x))])
        G = np.vstack([np.zeros((2 * n_x, n_u)), Hu / hu[:, None]])
        return F, G


def ch3_linear_example() -> Ch3LinearExample:
    """The example of Sec. 3.5 (Figures 3.1--3.4, Table 3.1)."""
    A0 = np.array([[0.42, -0.28], [0.02, 0.6]])
    A1 = np.array([[-0.12, -0.08], [-0.12, -0.17]])
    B0 = np.array([[0.3], [-0.4]])
    B1 = np.array([[0.04], [-0.08]])
    system = LinearParametricSystem(A0, (A1, -A1), B0, (B1, -1.5 * B1))
    return Ch3LinearExample(
        system=system,
        theta_center=np.zeros(2),
        theta_radius=1.0,
        x_max=np.array([17.0, 17.0]),
        u_max=np.array([4.0]),
        Q=np.eye(2),
        R=np.eye(1),
        K=np.array([[-0.4187, 1.1562]]),
        N=10,
        x0=np.array([8.0, 8.0]),
        theta_true=np.array([-0.2, 0.5]),
        M0=3,
        gamma0=0.4266,
        eps_r=0.001,
        eps_x=0.001,
        lam=0.5,
        Gamma0=0.15 * np.eye(2),
    )


@dataclass(frozen=True)
class Ch4NonlinearExample:
    """Data of the numerical example of Sec. 4.4.

    ``x+(1) = x(1) + S/2 (1 + x(1)) u - x(2) v(1) + d(1)``,
    ``x+(2) = x(2) + S/2 (1 - 4 x(2)) u + x(1) v(2) + d(2)``, in the form (2.13).

    Attributes
    ----------
    system
        The :class:`AffineNonlinearSystem` (``n_x = 2``, ``n_u = 1``, ``n_v = 2``).
    S
        Sampling period 0.4.
    x_max, u_max
        ``|x|_inf <= 5``, ``|u| <= 1.5``.
    v_max, v_min_norm, d_max, delta_bar
        ``0.1 <= |v|_inf <= 0.35``, ``|d|_inf <= 0.01``, ``||v_{t+1} - v_t|| <= 0.004``.
        The uncertainty set used by the controllers is the box ``|v|_inf <= v_max``;
        the lower bound ``v_min_norm`` only describes the simulated sequence.
    Q, R, N, P, c_f, K_f
        Stage weights, horizon, terminal ``X_f = {x'Px <= c_f}``, ``l_f = x'Px`` and
        terminal law ``kappa_f(x) = K_f x``.
    H_max, beta0, N_a, x0
        Self-triggering data and initial state.
    """

    system: AffineNonlinearSystem
    S: float
    x_max: np.ndarray
    u_max: np.ndarray
    v_max: float
    v_min_norm: float
    d_max: float
    delta_bar: float
    Q: np.ndarray
    R: np.ndarray
    N: int
    P: np.ndarray
    c_f: float
    K_f: np.ndarray
    H_max: int
    beta0: float
    N_a: int
    x0: np.ndarray

    def parameter_box(self, reading: str = "positive") -> tuple[np.ndarray, np.ndarray]:
        """The parameter set ``V`` as a box ``(lb, ub)``.

        The printed ``0.1 <= ||v_t||_inf <= 0.35`` is not convex (a square annulus), so
        it cannot be the zonotope ``V`` of (4.1).  ``reading="positive"`` (default) takes
        the box ``0.1 <= v_i <= 0.35``; ``"symmetric"`` the convex hull ``|v_i| <= 0.35``.
        """
        n_v = self.system.n_v
        if reading == "positive":
            return np.full(n_v, self.v_min_norm), np.full(n_v, self.v_max)
        if reading == "symmetric":
            return np.full(n_v, -self.v_max), np.full(n_v, self.v_max)
        raise ValueError(f"reading must be 'positive' or 'symmetric', got {reading!r}")

    def disturbance_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``D = {d : ||d||_inf <= 0.01}`` as ``(lb, ub)``."""
        n_x = self.system.n_x
        return np.full(n_x, -self.d_max), np.full(n_x, self.d_max)


def ch4_nonlinear_example() -> Ch4NonlinearExample:
    """The example of Sec. 4.4 (Figures 4.1--4.4, Table 4.1)."""
    S = 0.4

    def f(x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.vertcat(
            x[0] + S / 2 * (1 + x[0]) * u[0], x[1] + S / 2 * (1 - 4 * x[1]) * u[0]
        )

    def g(x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.vertcat(ca.horzcat(-x[1], 0), ca.horzcat(0, x[0]))

    return Ch4NonlinearExample(
        system=AffineNonlinearSystem(f, g, 2, 1, 2),
        S=S,
        x_max=np.array([5.0, 5.0]),
        u_max=np.array([1.5]),
        v_max=0.35,
        v_min_norm=0.1,
        d_max=0.01,
        delta_bar=0.004,
        Q=np.diag([10.0, 10.0]),
        R=np.array([[5.0]]),
        N=6,
        P=np.array([[63.7335, -60.1802], [-60.1802, 275.2859]]),
        c_f=2.171,
        K_f=np.array([[-0.4707, -4.7538]]),
        H_max=5,
        beta0=1.07,
        N_a=5,
        x0=np.array([4.0, 4.0]),
    )
