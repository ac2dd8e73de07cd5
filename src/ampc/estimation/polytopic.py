"""Polytopic set-membership parameter estimation, eqs. (2.16)-(2.17) (Sec. 2.4.1).

For a system that is affine in the unknown parameter,
``x_{k+1} = f(x_k, u_k) + g(x_k, u_k) theta_k + w_k`` with ``w_k in W`` (a polytope), the
measurement ``x_k`` tells that ``theta_{k-1}`` lies in the *parameter set* (2.16)

    ``L_k = {theta : y_k - g(x_{k-1}, u_{k-1}) theta in W}``,  ``y_k = x_k - f(x_{k-1}, u_{k-1})``,

i.e. ``{theta : -H_W g theta <= h_W - H_W y_k}`` for ``W = {w : H_W w <= h_W}``. The
membership set is updated by (2.17)

    ``Theta_k = ((Theta_{k-1} cap L_k) (+) delta B) cap Theta_0``

where ``delta`` bounds the parameter's rate of change ``||theta_{k+1} - theta_k|| <= delta``.
Without drift (``delta = 0``) this is the update of Lorenzen, Cannon and Allgöwer (2019),
``Theta_k = Theta_{k-1} cap L_k``, and ``Theta_k subset Theta_{k-1}``.

Choices (the thesis leaves them open; see ``docs/reproduction.md``):

* ``B`` is the unit box (infinity-norm ball). It contains the unit ball of every p-norm,
  so the inflation is valid whichever norm the rate bound is stated in.
* ``directions=None`` keeps the exact polytope (redundant rows removed by LPs [205]); its
  number of facets may grow. With ``directions`` (a fixed matrix ``D``) the set is kept as
  ``{theta : D theta <= b_k}`` with ``b_k`` the support function of the exact update in
  the directions ``D``: an outer bound of fixed complexity, still non-increasing without
  drift (the support of a subset is smaller) and still containing ``theta*``.
* The point estimate is the Chebyshev centre of ``Theta_k`` (it lies in the set, which the
  tube controllers of Ch.3 need for their nominal model).
* ``size`` is the largest half-width of the bounding box of ``Theta_k`` (monotone under
  inclusion).

An empty ``Theta_k`` means the data contradict an assumption (``theta* in Theta_0``, the
disturbance bound ``W``, the drift bound ``delta``): :class:`~ampc.errors.EmptySetError`
names them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ampc._validation import as_matrix, as_scalar, as_vector
from ampc.errors import EmptySetError, InconsistentDataError
from ampc.estimation.base import Estimator, ParameterEstimate
from ampc.models.base import Premises
from ampc.sets import Ellipsoid, Polytope
from ampc.sets.lp import lp_max

__all__ = [
    "PolytopicSetMembership",
    "parameter_set_rows",
    "set_membership_update",
    "support_lp",
]

# Slack on the consistency rows of L_k: absorbs the rounding of y - g theta so that a
# disturbance exactly on the boundary of W never excludes the true parameter.
_ROUND = 1e-10


def support_lp(P: Polytope, D: np.ndarray) -> np.ndarray:
    """Support values ``max_{theta in P} d' theta`` for the rows of ``D``, by one LP each.

    LPs rather than vertex enumeration: set-membership sets may become (nearly)
    lower-dimensional slivers when the disturbance hits the boundary of ``W``, on which
    float vertex enumeration fails.
    """
    A, b = np.asarray(P.A, dtype=float), np.asarray(P.b, dtype=float)
    out = np.empty(D.shape[0])
    for i, d in enumerate(D):
        res = lp_max(np.asarray(d, dtype=float), A, b)
        if res.status == "infeasible":
            raise EmptySetError("support_lp: the set is empty")
        out[i] = res.value
    return out


def _model_functions(system: Any) -> tuple[Any, Any, int, int, int]:
    """``(f, g, n_x, n_u, n_theta)`` of a linear parametric or affine nonlinear system."""
    if hasattr(system, "A0") and hasattr(system, "regressor"):
        A0, B0 = np.asarray(system.A0), np.asarray(system.B0)

        def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
            return A0 @ x + B0 @ u

        return f, system.regressor, system.n_x, system.n_u, system.n_theta
    if hasattr(system, "eval_f") and hasattr(system, "eval_g"):
        return system.eval_f, system.eval_g, system.n_x, system.n_u, system.n_v
    raise TypeError(
        "system must be a LinearParametricSystem or an AffineNonlinearSystem "
        f"(x+ = f(x,u) + g(x,u) theta), got {type(system).__name__}"
    )


def _as_polytope(name: str, S: Any, dim: int) -> Polytope:
    if isinstance(S, Ellipsoid):
        S = S.outer_polytope()
    if not isinstance(S, Polytope):
        raise TypeError(f"{name} must be a Polytope or an Ellipsoid, got {type(S).__name__}")
    if S.dim != dim:
        raise ValueError(f"{name} has dimension {S.dim}, expected {dim}")
    if S.is_empty:
        raise EmptySetError(f"{name} is empty")
    if not S.is_bounded:
        raise ValueError(f"{name} must be bounded")
    return S


def parameter_set_rows(
    y: np.ndarray, g: np.ndarray, W: Polytope
) -> tuple[np.ndarray, np.ndarray]:
    """H-representation of the parameter set ``L_k`` of eq. (2.16).

    ``y - g theta in W = {H_W w <= h_W}``  <=>  ``-H_W g theta <= h_W - H_W y``.
    Rows with a (numerically) zero regressor carry no information and are dropped
    (their consistency is checked by :func:`set_membership_update`).
    """
    HW, hW = np.asarray(W.A), np.asarray(W.b)
    A = -HW @ g
    b = hW - HW @ y
    return A, b


def set_membership_update(
    previous: Polytope,
    y: np.ndarray,
    g: np.ndarray,
    W: Polytope,
    *,
    drift: float = 0.0,
    prior: Polytope | None = None,
    directions: np.ndarray | None = None,
) -> Polytope:
    """One update (2.17): ``((previous cap L) (+) drift B_inf) cap prior`` (pure function).

    Parameters
    ----------
    previous
        ``Theta_{k-1}``.
    y, g
        ``y_k = x_k - f(x_{k-1}, u_{k-1})`` and ``g(x_{k-1}, u_{k-1})`` (``(n_x, n_theta)``).
    W
        Disturbance polytope.
    drift
        Rate bound ``delta >= 0``; with ``drift > 0`` ``prior`` (``Theta_0``) is required.
    directions
        Optional fixed outer-bounding directions (see the module docstring).

    Raises
    ------
    EmptySetError
        ``previous cap L_k`` is empty: the measurement is inconsistent with every
        parameter of ``previous`` under the disturbance bound.
    """
    A_L, b_L = parameter_set_rows(y, g, W)
    norms = np.linalg.norm(A_L, axis=1)
    scale = 1.0 + np.abs(b_L) + norms
    zero = norms <= 1e-12 * scale
    if np.any(b_L[zero] < -_ROUND * scale[zero]):
        raise InconsistentDataError(
            "set-membership update: the measurement is outside f(x,u) (+) W with a zero "
            "regressor -- the disturbance bound W (or the model) is violated"
        )
    A_L, b_L = A_L[~zero], b_L[~zero] + _ROUND * scale[~zero]
    cap = Polytope(np.vstack([previous.A, A_L]), np.concatenate([previous.b, b_L]))
    if cap.is_empty:
        raise InconsistentDataError(
            "set-membership update: Theta_{k-1} cap L_k is empty -- an assumption is "
            "violated (theta* in Theta_0, the disturbance bound W"
            + (", the drift bound" if drift > 0 else "")
            + ")"
        )
    if directions is not None:
        D = directions
        b = support_lp(cap, D)
        prev_A = np.asarray(previous.A)
        if prev_A.shape == D.shape and np.array_equal(prev_A, D):
            # cap ⊆ previous, so its support in a row of previous is at most that row's
            # bound; the LP returns it only to its tolerance (1.6e-7 above it seen in a
            # random-mode case), and Theta_k would stick out of Theta_{k-1}
            b = np.minimum(b, np.asarray(previous.b))
        if drift > 0:
            b = b + drift * np.sum(np.abs(D), axis=1)  # support of drift * B_inf
        out = Polytope(D, b)
    elif drift > 0:
        n = previous.dim
        out = cap.minimal().minkowski_sum(Polytope.box(-drift * np.ones(n), drift * np.ones(n)))
    else:
        out = _inside(cap.minimal(), previous)
    if drift > 0:
        if prior is None:
            raise ValueError("set_membership_update: drift > 0 needs the prior Theta_0")
        out = out & prior
        if directions is None:
            out = out.minimal()
    return out


def _inside(out: Polytope, previous: Polytope) -> Polytope:
    """``out`` (= ``previous cap L_k``, rows pruned) with any row of ``previous`` that its
    vertices exceed put back: cddlib's floating-point redundancy removal can drop a
    nearly redundant old row, and the set would then stick out of ``Theta_{k-1}`` by the
    LP tolerance (1.8e-7 seen), against ``Theta_k subset Theta_{k-1}``. Re-adding a row of
    ``previous`` does not change the set ``previous cap L_k``."""
    V = np.asarray(out.vertices, dtype=float)
    if V.ndim != 2 or V.shape[0] == 0:
        return out
    A, b = np.asarray(previous.A), np.asarray(previous.b)
    over = np.any(V @ A.T > b, axis=0)
    if not np.any(over):
        return out
    return Polytope(np.vstack([out.A, A[over]]), np.concatenate([out.b, b[over]]))


class PolytopicSetMembership(Estimator):
    """Set-membership estimator of eqs. (2.16)-(2.17) with optional drift.

    Parameters
    ----------
    system
        A :class:`~ampc.models.LinearParametricSystem` (``f = A0 x + B0 u``,
        ``g = [A_i x + B_i u]_i``) or an :class:`~ampc.models.AffineNonlinearSystem`.
    theta_set
        ``Theta_0`` (``V`` of Sec. 2.3.3): a bounded :class:`~ampc.sets.Polytope`, or an
        :class:`~ampc.sets.Ellipsoid` (replaced by its tangent polytope ``Pol(.)``).
    disturbance_set
        ``W`` (``D`` of (2.13)): a bounded polytope containing the origin.
    drift
        Rate bound ``delta >= 0`` of ``||theta_{k+1} - theta_k||`` (Sec. 2.3.3).
    directions
        ``None`` (exact polytope, redundancy removed) or a ``(p, n_theta)`` matrix of fixed
        outer-bounding directions (the rows of ``Theta_0`` are appended so that the set
        stays bounded).
    """

    def __init__(
        self,
        system: Any,
        theta_set: Any,
        disturbance_set: Any,
        drift: float = 0.0,
        *,
        directions: Any = None,
    ) -> None:
        self._f, self._g, self.n_x, self.n_u, self.n_theta = _model_functions(system)
        self.system = system
        self.theta_set = _as_polytope("theta_set", theta_set, self.n_theta).minimal()
        if not isinstance(disturbance_set, Polytope):
            raise TypeError(
                "disturbance_set must be a Polytope (use a tiny box for a disturbance-free "
                f"system), got {type(disturbance_set).__name__}"
            )
        W = _as_polytope("disturbance_set", disturbance_set, self.n_x)
        if not W.contains(np.zeros(self.n_x)):
            raise ValueError("disturbance_set must contain the origin")
        self.disturbance_set = W
        self.drift = as_scalar("drift", drift, nonnegative=True)
        self.set_monotone = self.drift == 0.0
        if directions is None:
            self._directions = None
        else:
            D = as_matrix("directions", directions, (None, self.n_theta))
            norms = np.linalg.norm(D, axis=1)
            if D.shape[0] == 0 or np.any(norms == 0):
                raise ValueError("directions must be non-empty with no zero rows")
            A0 = np.asarray(self.theta_set.A)
            D = np.vstack([D / norms[:, None], A0 / np.linalg.norm(A0, axis=1)[:, None]])
            self._directions = D
        self.reset()

    # ------------------------------------------------------------------ interface

    def reset(self) -> None:
        """Back to ``Theta_0``."""
        if self._directions is None:
            self._set = self.theta_set
        else:
            self._set = Polytope(self._directions, support_lp(self.theta_set, self._directions))
        self._estimate = self._make_estimate()

    def _make_estimate(self) -> ParameterEstimate:
        c, _ = self._set.chebyshev_center()
        n = self.n_theta
        h = support_lp(self._set, np.vstack([np.eye(n), -np.eye(n)]))
        return ParameterEstimate(theta_hat=c, set=self._set, size=float(np.max(h[:n] + h[n:]) / 2))

    def update(self, x_prev: np.ndarray, inputs: np.ndarray, x: np.ndarray) -> None:
        """``Theta_k`` from ``(x_{k-1}, u_{k-1}, x_k)`` by (2.16)-(2.17).

        Raises
        ------
        ValueError
            More than one input row (the update is for periodic sampling; Alg. 4.1 treats
            aperiodic sampling).
        EmptySetError
            The set became empty (an assumption is violated).
        """
        xp = as_vector("x_prev", x_prev, self.n_x)
        xv = as_vector("x", x, self.n_x)
        U = np.asarray(inputs, dtype=float).reshape(-1, self.n_u)
        if U.shape[0] != 1:
            raise ValueError(
                f"PolytopicSetMembership updates with one input per step, got {U.shape[0]}"
            )
        u = as_vector("inputs", U[0], self.n_u)
        y = xv - np.asarray(self._f(xp, u), dtype=float).reshape(-1)
        g = np.asarray(self._g(xp, u), dtype=float).reshape(self.n_x, self.n_theta)
        self._set = set_membership_update(
            self._set, y, g, self.disturbance_set, drift=self.drift,
            prior=self.theta_set, directions=self._directions,
        )
        self._estimate = self._make_estimate()

    @property
    def premises(self) -> Premises:
        """``theta_k in Theta_0``, every disturbance in ``W`` and, with a drift,
        ``||theta_{k+1} - theta_k||_inf <= drift`` (the box of (2.17))."""
        return Premises(parameter_set=self.theta_set, disturbance_set=self.disturbance_set,
                        parameter_rate=self.drift if self.drift > 0 else None,
                        rate_norm=float("inf"))

    @property
    def estimate(self) -> ParameterEstimate:
        """Chebyshev centre, ``Theta_k`` (a Polytope) and its size."""
        return self._estimate

    def contains(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether ``theta in Theta_k`` (within ``tol``)."""
        t = as_vector("theta", theta, self.n_theta, allow_scalar=True)
        return bool(self._set.contains(t, tol=tol))
