"""Dead-zone RLS set-membership estimator of Chapter 6, eqs. (6.11a)-(6.11f).

Contents
--------
* :class:`DeadZoneRLSState` -- the estimator state ``(theta_hat, psi, sigma_hat^2)``
  (frozen).
* :func:`deadzone_rls_step` -- one update (6.11a)-(6.11f), a pure function.
* :func:`initial_state` -- the prior ``theta_hat(0)``, ``psi(0) = psi0 I``,
  ``sigma_hat(0)``.
* :class:`DeadZoneRLS` -- the :class:`~ampc.estimation.base.Estimator` wrapping them.

The thesis writes the estimator for the scalar head-point distance ``r`` of the AGV; it
is written here for a parameter ``theta in R^n`` with a scalar measurement
``h = g' theta + d``, ``|d| <= d_check``, which is (6.11) with ``g^2 -> g g'`` and
``g^2 psi -> g' psi g``; ``n = 1`` is the thesis's case. The estimated set is

    ``R(k) = {theta : (theta - theta_hat)' psi^{-1} (theta - theta_hat) <= sigma_hat^2}``,

an ellipsoid; for ``n = 1`` it is the interval ``|theta - theta_hat| <= sigma`` with
``sigma = sqrt(psi) sigma_hat`` (Sec. 6.3.2), and in general ``sqrt(psi_ii) sigma_hat``
is the half-width along coordinate ``i``.

Facts used below (derived from (6.11), checked by the tests)
------------------------------------------------------------
With ``theta_tilde = theta - theta_hat`` for any ``theta`` and ``d = h - g' theta``:

* ``V+ = V + lambda_f d^2 - lambda_f h_tilde^2 / (1 + lambda_f G)`` for
  ``V = theta_tilde' psi^{-1} theta_tilde`` (Sherman-Morrison), so
  ``V+ - sigma_hat^2+ = V - sigma_hat^2 + lambda_f (d^2 - d_check^2)``: any ``theta``
  consistent with ``R(k)`` and the measurement stays in ``R(k+1)`` (Lemma 6.1, 1)).
* With ``lambda_f`` of (6.11e), ``1 + lambda_f G = |h_tilde| / d_check``, hence
  ``sigma_hat^2+ = sigma_hat^2 - (|h_tilde| - d_check)^2 / G`` (non-increasing) and the
  new residual ``h - g' theta_hat+`` equals ``d_check sign(h_tilde)``: the update moves
  the estimate just onto the edge of the dead zone.
* ``sigma_hat^2+ < 0`` means ``R(k+1)`` is empty, hence no parameter in ``R(k)`` explains
  the measurement with ``|d| <= d_check``; ``G = 0`` with ``|h_tilde| > d_check`` means
  ``|h| > d_check`` with a zero regressor. Both contradict Assumption 6.1 and raise
  :class:`~ampc.errors.EmptySetError`.

Floating point
--------------
The set actually carried is the computed ``(theta_hat, psi^{-1}, sigma_hat^2)``, which
drifts from the exact recursion by rounding accumulated over all updates. The state
therefore carries a forward error bound ``rounding`` (``epsilon(k)``, in units of
``sigma_hat^2``) with the invariant

    ``V_k(theta) <= sigma_hat^2(k) + epsilon(k)`` for every ``theta`` consistent with
    ``R(0)`` and all measurements so far,

i.e. the computed ``R(k)`` enlarged by ``epsilon(k)`` contains everything the exact
``R(k)`` does. ``epsilon(0)`` covers the rounding of the prior, and each update outside
the dead zone adds the first-order bound :func:`update_rounding` of that update's
rounding, relative to the magnitudes of the terms it combines (``sigma_hat^2``,
``lambda_f d_check^2``, ``lambda_f h_tilde^2 / (1 + lambda_f G)``, the rounding of
``h_tilde``, of ``theta_hat+`` and of ``psi^{-1}+``, the last two amplified by the
condition number of ``psi^{-1}+``). ``sigma_hat^2+ < 0`` is an empty set only when
``sigma_hat^2+ + epsilon(k+1) < 0`` (no consistent parameter can exist); otherwise
``R(k+1)`` has collapsed onto a point and ``sigma_hat^2+ = 0``. This matters only in
worst-case data (``theta*`` on the edge of ``R(k)`` and ``|d| = d_check``). Separately,
an excess ``|h_tilde| - d_check`` below the rounding of ``h - g' theta_hat``
(:func:`residual_rounding`) is treated as inside the dead zone (always safe: no update
keeps ``R(k)``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ampc._validation import as_matrix, as_scalar, as_spd, as_vector, read_only
from ampc.errors import InconsistentDataError
from ampc.estimation.base import Estimator, ParameterEstimate
from ampc.models.base import Premises
from ampc.sets import Ellipsoid, Polytope

__all__ = [
    "DeadZoneRLS",
    "DeadZoneRLSState",
    "deadzone_rls_step",
    "initial_state",
    "residual_rounding",
    "update_rounding",
]

#: Rounding allowance, in units of the machine epsilon times the magnitudes that enter
#: ``h_tilde = h - g' theta_hat`` (see :func:`residual_rounding`).
ROUNDING_ULPS = 64.0
_EPS = float(np.finfo(float).eps)


def _parameter_vector(x: Any, name: str) -> np.ndarray:
    """A non-empty finite parameter vector (a scalar is the vector of length 1)."""
    a = as_vector(name, x, allow_scalar=True)
    if a.size == 0:
        raise ValueError(f"{name} must not be empty")
    return a


def _noise_bound(x: Any) -> float:
    v = as_scalar("noise_bound", x)
    if not v > 0:
        # (6.11e) divides by d_check; Assumption 6.1 takes it positive
        raise ValueError(f"noise_bound must be > 0 (Assumption 6.1), got {v}")
    return v


@dataclass(frozen=True)
class DeadZoneRLSState:
    """State of the dead-zone RLS estimator at instant ``k``.

    Attributes
    ----------
    theta_hat
        Estimate ``theta_hat(k)``, shape ``(n,)``.
    psi_inv
        Information matrix ``psi^{-1}(k)``, shape ``(n, n)``, updated additively by (6.11a).
    psi
        ``psi(k)`` (its inverse), shape ``(n, n)``.
    sigma_hat_sq
        ``sigma_hat^2(k) >= 0``.
    lambda_f
        Gain ``lambda_f(k)`` of the update that produced this state (0 for the prior and
        inside the dead zone).
    rounding
        Forward error bound ``epsilon(k) >= 0`` of the whole recursion so far, in units of
        ``sigma_hat^2``: every parameter consistent with ``R(0)`` and the measurements
        satisfies ``V(theta) <= sigma_hat^2 + epsilon`` (module docstring).
    """

    theta_hat: np.ndarray
    psi_inv: np.ndarray
    psi: np.ndarray
    sigma_hat_sq: float
    lambda_f: float = 0.0
    rounding: float = 0.0

    def __post_init__(self) -> None:
        th = _parameter_vector(self.theta_hat, "theta_hat")
        n = th.size
        mats = {name: as_matrix(name, getattr(self, name), (n, n)) for name in ("psi_inv", "psi")}
        s2 = as_scalar("sigma_hat_sq", self.sigma_hat_sq, nonnegative=True)
        lam = as_scalar("lambda_f", self.lambda_f, nonnegative=True)
        eps_k = as_scalar("rounding", self.rounding, nonnegative=True)
        object.__setattr__(self, "theta_hat", read_only(th))
        object.__setattr__(self, "psi_inv", read_only(mats["psi_inv"]))
        object.__setattr__(self, "psi", read_only(mats["psi"]))
        object.__setattr__(self, "sigma_hat_sq", s2)
        object.__setattr__(self, "lambda_f", lam)
        object.__setattr__(self, "rounding", eps_k)

    @property
    def n(self) -> int:
        """Number of parameters."""
        return int(self.theta_hat.size)

    @property
    def sigma_hat(self) -> float:
        """``sigma_hat(k)``."""
        return float(np.sqrt(self.sigma_hat_sq))

    @property
    def half_widths(self) -> np.ndarray:
        """``sqrt(psi_ii) sigma_hat``: half-width of ``R(k)`` along each coordinate.

        For ``n = 1`` this is ``sigma(k) = sqrt(psi(k)) sigma_hat(k)`` of Sec. 6.3.2.
        """
        return np.sqrt(np.clip(np.diag(self.psi), 0.0, None)) * self.sigma_hat

    def lyapunov(self, theta: Any) -> float:
        """``V = (theta - theta_hat)' psi^{-1} (theta - theta_hat)`` (proof of Lemma 6.1)."""
        e = as_vector("theta", theta, self.n, allow_scalar=True) - self.theta_hat
        return float(e @ self.psi_inv @ e)


def initial_state(theta0: Any, sigma0: float, psi0: Any = 1.0) -> DeadZoneRLSState:
    """Prior of (6.11): ``theta_hat(0) = theta0``, ``psi(0) = psi0 I``, ``sigma_hat(0) = sigma0``.

    ``psi0`` is a positive scalar (``psi(0) = psi0 I``; the thesis takes 1) or an
    ``(n, n)`` symmetric positive definite matrix.
    """
    th = _parameter_vector(theta0, "theta0")
    n = th.size
    s0 = as_scalar("sigma0", sigma0, positive=True)
    if np.size(psi0) == 1:
        psi = as_scalar("psi0", psi0, positive=True) * np.eye(n)
    else:
        psi = as_spd("psi0", psi0, n)
    psi_inv = np.linalg.inv(psi)
    s2 = s0 * s0
    # rounding of s0^2 and of psi^{-1} (relative, amplified by the condition number)
    eps0 = ROUNDING_ULPS * _EPS * s2 * _spectrum(psi_inv)[0]
    return DeadZoneRLSState(th, psi_inv, psi, s2, 0.0, eps0)


def _spectrum(psi_inv: np.ndarray) -> tuple[float, float]:
    """Condition number (``inf`` if numerically singular) and largest eigenvalue of
    the SPD ``psi^{-1}``."""
    ev = np.linalg.eigvalsh(psi_inv)
    kappa = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    return kappa, max(float(ev[-1]), 0.0)


def deadzone_rls_step(
    state: DeadZoneRLSState, h: float, g: Any, noise_bound: float
) -> DeadZoneRLSState:
    """One dead-zone RLS update, eqs. (6.11a)-(6.11f).

    Parameters
    ----------
    state
        State at instant ``k``.
    h
        Measurement ``h(k+1)``.
    g
        Regressor ``g(k)``, shape ``(n,)`` (a scalar for ``n = 1``), with
        ``h(k+1) = g(k)' theta* + d(k)``.
    noise_bound
        ``d_check > 0`` with ``|d(k)| <= d_check``.

    Returns
    -------
    DeadZoneRLSState
        The state at ``k + 1``, computed as in the notes.

    Raises
    ------
    EmptySetError
        When the measurement is inconsistent with ``R(k)`` and the noise bound
        (``G = 0`` with ``|h_tilde| > d_check``, or ``sigma_hat^2+ < 0``): Assumption 6.1
        is violated.

    Notes
    -----
    * ``h_tilde = h - g' theta_hat`` (6.11c), ``G = g' psi g`` (6.11d),
    * ``lambda_f = 0`` if ``h_tilde^2 <= d_check^2``, else
      ``(|h_tilde| - d_check) / (d_check G)`` (6.11e),
    * ``psi^{-1}+ = psi^{-1} + lambda_f g g'`` (6.11a),
    * ``theta_hat+ = theta_hat + lambda_f psi+ g h_tilde`` (6.11b),
    * ``sigma_hat^2+ = sigma_hat^2 + lambda_f d_check^2
      - lambda_f h_tilde^2 / (1 + lambda_f G)`` (6.11f).
    """
    if not isinstance(state, DeadZoneRLSState):
        raise TypeError(f"state must be a DeadZoneRLSState, got {type(state).__name__}")
    h = as_scalar("h", h)
    g = as_vector("g", g, state.n, allow_scalar=True)
    dbar = _noise_bound(noise_bound)

    h_tilde = h - float(g @ state.theta_hat)
    # |h_tilde| is only known to within the rounding of its evaluation: excesses over the
    # dead zone below that carry no information and are treated as inside it
    excess = abs(h_tilde) - dbar
    rounding = residual_rounding(h, g, state.theta_hat, dbar)
    if h_tilde * h_tilde <= dbar * dbar or excess <= rounding:
        # dead zone: the measurement carries no information beyond R(k)
        return DeadZoneRLSState(
            state.theta_hat, state.psi_inv, state.psi, state.sigma_hat_sq, 0.0, state.rounding
        )
    G = float(g @ state.psi @ g)
    if not G > 0:
        raise InconsistentDataError(
            "dead-zone RLS: Assumption 6.1 violated (noise bound): the regressor is zero "
            f"(G = g' psi g = {G:.3g}) but |h_tilde| = {abs(h_tilde):.6g} exceeds "
            f"d_check = {dbar:.6g}, so |d| = |h - g' theta| > d_check for every theta"
        )
    lam = (abs(h_tilde) - dbar) / (dbar * G)
    psi_inv = state.psi_inv + lam * np.outer(g, g)
    psi_inv = 0.5 * (psi_inv + psi_inv.T)
    psi = np.linalg.inv(psi_inv)
    psi = 0.5 * (psi + psi.T)
    step = lam * (psi @ g) * h_tilde
    theta_hat = state.theta_hat + step
    gain_term = lam * h_tilde**2 / (1.0 + lam * G)
    s2 = state.sigma_hat_sq + lam * dbar**2 - gain_term
    eps_next = state.rounding + update_rounding(
        state, lam, dbar, gain_term, rounding, theta_hat, step, psi_inv
    )
    if s2 < 0:
        # every consistent parameter has V+ <= sigma_hat^2+ + epsilon(k+1) (module
        # docstring) and V+ >= 0: the set is empty only if that bound is negative;
        # otherwise R(k+1) has collapsed onto a point, sigma_hat^2+ = 0
        if s2 + eps_next >= 0:
            s2 = 0.0
        else:
            raise InconsistentDataError(
                "dead-zone RLS: Assumption 6.1 violated: the estimated set R(k+1) is empty "
                f"(sigma_hat^2 = {s2:.6g} < 0 after the update from "
                f"sigma_hat^2 = {state.sigma_hat_sq:.6g}, beyond the rounding bound "
                f"{eps_next:.3g}); no parameter in R(k) explains "
                f"the measurement h = {h:.6g} with |d| <= d_check = {dbar:.6g} "
                f"(|h_tilde| = {abs(h_tilde):.6g}, G = {G:.6g}): either the disturbance "
                "bound or r* in R_0 does not hold"
            )
    return DeadZoneRLSState(theta_hat, psi_inv, psi, s2, lam, eps_next)


def residual_rounding(h: float, g: np.ndarray, theta_hat: np.ndarray, noise_bound: float) -> float:
    """Bound on the floating-point error of ``|h - g' theta_hat| - d_check``.

    ``ROUNDING_ULPS * eps * (|h| + sum_i |g_i theta_hat_i| + d_check)``: the usual error
    bound of a dot product and two subtractions, with a safety factor for the rounding
    already carried by ``theta_hat``.
    """
    scale = abs(h) + float(np.abs(g) @ np.abs(theta_hat)) + noise_bound
    return ROUNDING_ULPS * float(np.finfo(float).eps) * scale


def update_rounding(
    state: DeadZoneRLSState,
    lam: float,
    noise_bound: float,
    gain_term: float,
    residual_error: float,
    theta_hat_next: np.ndarray,
    step: np.ndarray,
    psi_inv_next: np.ndarray,
) -> float:
    """First-order bound on the rounding one update (6.11) adds to ``V(theta) - sigma_hat^2``.

    For a consistent ``theta`` the exact update gives
    ``V+ - sigma_hat^2+ = V - sigma_hat^2 + lambda_f (d^2 - d_check^2) <= V - sigma_hat^2``;
    the computed update deviates by at most the sum of

    * ``u (sigma_hat^2 + lambda_f d_check^2 + kappa gain_term)``: rounding of (6.11f), whose
      ``G`` carries the relative error ``kappa u`` of the computed ``psi``;
    * ``lambda_f (2 r d_check + r^2)``: an error ``r`` (``residual_error``) of ``h_tilde``
      acts as a measurement error, ``(d + r)^2 - d_check^2 <= 2 r d_check + r^2``;
    * ``2 s q + q^2`` with ``q = u (|theta_hat+| + kappa |step|) sqrt(lambda_max(psi^{-1}+))``:
      the error of ``theta_hat+`` measured in the ``psi^{-1}+`` norm, ``s`` bounding
      ``sqrt(V)`` over the consistent parameters;
    * ``u kappa s^2``: the relative error of ``psi^{-1}+`` in the quadratic form,

    with ``u = ROUNDING_ULPS eps`` and ``kappa`` the condition number of ``psi^{-1}+``.
    """
    u = ROUNDING_ULPS * _EPS
    kappa, lam_max = _spectrum(psi_inv_next)
    s_sq = state.sigma_hat_sq + state.rounding
    s = float(np.sqrt(s_sq))
    q = u * (float(np.linalg.norm(theta_hat_next)) + kappa * float(np.linalg.norm(step)))
    q *= float(np.sqrt(lam_max))
    r = residual_error
    return (
        u * (state.sigma_hat_sq + lam * noise_bound**2 + kappa * gain_term)
        + lam * (2.0 * r * noise_bound + r * r)
        + 2.0 * s * q
        + q * q
        + u * kappa * s_sq
    )


class DeadZoneRLS(Estimator):
    """Dead-zone RLS set-membership estimator (6.11a)-(6.11f) as an ``Estimator``.

    ``set_monotone`` is True: by Lemma 6.1 ``sigma(k)`` never increases, and the
    closed-loop audit counts any instant at which it did.

    Parameters
    ----------
    theta0
        Prior estimate ``theta_hat(0)`` (``r_bar_0`` in Ch.6), scalar or shape ``(n,)``.
    sigma0
        ``sigma_hat(0) > 0`` (``sigma_check`` in Ch.6).
    noise_bound
        ``d_check > 0``, the bound on ``|d|`` in ``h = g' theta + d``.
    regressor
        ``regressor(x_prev, u_prev, x) -> (h, g)``; for the AGV
        ``functools.partial(agv_regression, dt=delta)``.
    psi0
        ``psi(0) = psi0 I`` (scalar) or an SPD ``(n, n)`` matrix; the thesis takes 1.

    Notes
    -----
    The estimator is periodic (Algorithm 6.1 updates at every sampling instant): an
    :meth:`update` takes exactly one input. ``estimate.size`` is the largest half-width
    ``max_i sqrt(psi_ii) sigma_hat``, which is ``sigma(k)`` of Sec. 6.3.2 for ``n = 1``.
    """

    set_monotone = True

    def __init__(
        self,
        theta0: Any,
        sigma0: float,
        noise_bound: float,
        regressor: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[Any, Any]],
        psi0: Any = 1.0,
    ) -> None:
        if not callable(regressor):
            raise TypeError("regressor must be callable: (x_prev, u_prev, x) -> (h, g)")
        self.noise_bound = _noise_bound(noise_bound)
        self.regressor = regressor
        self._prior = initial_state(theta0, sigma0, psi0)
        self.state = self._prior
        self.n_updates = 0
        self._estimate_of: DeadZoneRLSState | None = None
        self._estimate: ParameterEstimate | None = None

    def reset(self) -> None:
        """Return to the prior ``R(0)``."""
        self.state = self._prior
        self.n_updates = 0

    def update(self, x_prev: np.ndarray, inputs: np.ndarray, x: np.ndarray) -> None:
        """Incorporate the measurement ``(x_prev, u, x)`` via (6.11a)-(6.11f).

        ``inputs`` has shape ``(1, n_u)`` (a 1-D input is taken as one input).

        Raises
        ------
        ValueError
            For more than one input (this estimator is periodic).
        EmptySetError
            When the set becomes empty (Assumption 6.1 violated).
        """
        u = np.asarray(inputs, dtype=float)
        if u.ndim == 1:
            u = u[None, :]
        if u.ndim != 2 or u.shape[0] < 1:
            raise ValueError(f"inputs must have shape (m, n_u), got {u.shape}")
        if u.shape[0] > 1:
            raise ValueError(
                f"DeadZoneRLS is a periodic estimator (Algorithm 6.1): inputs must hold one "
                f"input per update, got m = {u.shape[0]}"
            )
        if not np.all(np.isfinite(u)):
            raise ValueError("inputs must be finite")
        h, g = self.regressor(x_prev, u[-1], x)
        self.state = deadzone_rls_step(self.state, h, g, self.noise_bound)
        self.n_updates += 1

    @property
    def premises(self) -> Premises | None:
        """``theta* in R(0)``, the prior set (the noise bound is on the regression's
        residual, whose coordinates only the regressor knows: declare the plant's
        disturbance set to :func:`ampc.sim.simulate` instead)."""
        prior = self._prior_set()
        return None if prior is None else Premises(parameter_set=prior)

    def _prior_set(self) -> Any:
        st = self._prior
        hw = st.half_widths
        if st.n == 1:
            return Polytope.box(st.theta_hat - hw, st.theta_hat + hw)
        return _ellipsoid(st)

    @property
    def theta_hat(self) -> np.ndarray:
        """Current estimate ``theta_hat(k)``."""
        return self.state.theta_hat.copy()

    @property
    def sigma(self) -> np.ndarray:
        """Half-widths ``sqrt(psi_ii) sigma_hat`` (``sigma(k)`` of Sec. 6.3.2 for n = 1)."""
        return self.state.half_widths

    @property
    def estimate(self) -> ParameterEstimate:
        """Point estimate ``theta_hat(k)``, the set ``R(k)`` and its radius ``sigma(k)``.

        ``set`` is ``R(k)``: for one parameter the interval
        ``[theta_hat - sigma, theta_hat + sigma]`` as a box :class:`~ampc.sets.Polytope`;
        for several the :class:`~ampc.sets.Ellipsoid` with shape ``sigma_hat^2 psi``
        (``None`` once it has collapsed numerically). ``radius`` is ``sigma(k)`` of
        Sec. 6.3.2 (a scalar for one parameter, else the per-coordinate half-widths
        ``sqrt(psi_ii) sigma_hat``), ``bound`` is ``sigma_hat(k)`` and ``size`` the largest
        half-width. ``psi`` and ``lambda_f`` are on :attr:`state`.
        """
        st = self.state
        # Built once per state (the controller and the engine both ask every step).
        if self._estimate_of is st:
            assert self._estimate is not None  # set together with _estimate_of
            return self._estimate
        hw = st.half_widths
        if st.n == 1:
            set_: Any = Polytope.box(st.theta_hat - hw, st.theta_hat + hw)
            radius: float | np.ndarray = float(hw[0])
        else:
            set_, radius = _ellipsoid(st), hw
        self._estimate = ParameterEstimate(
            theta_hat=st.theta_hat,
            set=set_,
            size=float(hw.max()),
            radius=radius,
            bound=st.sigma_hat,
        )
        self._estimate_of = st
        return self._estimate

    def contains(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        """True when ``theta`` lies in ``R(k)`` enlarged by ``tol``.

        The test is ``||theta - theta_hat||_{psi^{-1}} <= sigma_hat + tol sqrt(lambda_max(
        psi^{-1}))``, which holds for every point within Euclidean distance ``tol`` of
        ``R(k)``; for ``n = 1`` it is exactly ``|theta - theta_hat| <= sigma + tol``.
        """
        tol = as_scalar("tol", tol, nonnegative=True)
        st = self.state
        v = st.lyapunov(theta)
        slack = tol * np.sqrt(max(float(np.linalg.eigvalsh(st.psi_inv).max()), 0.0))
        return bool(np.sqrt(max(v, 0.0)) <= st.sigma_hat + slack)


def _ellipsoid(state: DeadZoneRLSState) -> Any:
    """``R(k)`` as an Ellipsoid when it is full-dimensional (``None`` once it collapsed)."""
    if not state.sigma_hat_sq > 0:
        return None
    try:
        return Ellipsoid(state.theta_hat, state.sigma_hat_sq * state.psi)
    except ValueError:
        # numerically degenerate shape (the set has collapsed along some direction)
        return None
