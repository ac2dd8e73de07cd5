"""Zonotope-based set-membership parameter estimation for aperiodic sampling, Alg. 4.1.

For ``x_{t+1} = f(x_t, u_t) + g(x_t, u_t) v_t + d_t`` (4.1) with ``v_t ∈ V``,
``d_t ∈ D`` (zonotopes) and ``||v_{t+1} - v_t|| <= δ̄`` (Assumption 4.1), the state is
measured only at the triggering instants ``t_k``.  Given ``x_{t_k}``, the inputs
``u_{t_k}, ..., u_{t_{k+1}-1}`` and ``x_{t_{k+1}}``, :class:`ZonotopicSetMembership`
computes the polytope ``V_{t_{k+1}} ∋ v_{t_{k+1}}``:

1. Remark 4.1: ``V_{t_k} = ∩_i V̂_{t_k,i}`` with one zonotope per facet
   (:func:`~ampc.sets.reachability.polytope_as_zonotope_intersection`).
2. (4.4): for each ``i``, ``X̂_{l+1,i} = G_F(X̂_{l,i}, u_l, V_{l,i}, D)`` from
   ``X̂_{t_k,i} = {x_{t_k}}`` and ``V_{l+1,i} = V_{l,i} ⊕ δ̄B`` when that lies in ``V``,
   ``V`` otherwise (4.4b), for ``l = t_k, ..., t_{k+1} - 2``; each ``X̂_{·,i}`` contains
   ``x_{t_{k+1}-1}``.
3. (4.3): the parameter set of the last step, over-approximated per zonotope by the
   linearisation of Section 2.4.2 about the centre ``p_i`` of ``X̂_i``::

       L̂_i = {v : x_{t_{k+1}} - f(p_i, u) - g(p_i, u) v ∈ D ⊕ E_i},
       E_i = ◇(∇_x F(■X̂_i, u, ■V') (X̂_i - p_i)),   u = u_{t_{k+1}-1},

   a polytope (preimage of a zonotope under ``g(p_i, u)``); ``L̂ = ∩_i L̂_i`` contains
   ``v_{t_{k+1}-1}`` because ``X̂ = ∩_i X̂_i ⊆ X̂_i``.
4. (4.5) in the sound order (see below).

With ``t_{k+1} - t_k = 1`` every ``X̂_i`` is the point ``{x_{t_k}}``, ``E_i = {0}`` and
``L̂`` is exactly ``L_{t_{k+1}}`` of (2.16): steps 3-4 are (2.16)-(2.17), line 2 of
Algorithm 4.1.

Order of intersection and inflation in (4.5)
---------------------------------------------
(4.5) prints ``V_{t_{k+1}} = ((V_{t_k} ∩ L̂) ⊕ H δ̄ B) ∩ V`` with ``H = t_{k+1} - t_k``.
``V_{t_k}`` bounds ``v_{t_k}``, but ``L̂`` (the last measurement step) informs
``v_{t_{k+1}-1}``; for ``H > 1`` the two are up to ``(H - 1) δ̄`` apart, so the printed
intersection can remove the true parameter (a test shows it: the printed order empties
the set on data that satisfy Assumption 4.1).  The sound order propagates ``V_{t_k}`` to
the instant the measurement informs, intersects there, and inflates by the remaining
step::

    V' = (V_{t_k} ⊕ (H - 1) δ̄ B) ∩ V        ∋ v_{t_{k+1}-1}
    V_{t_{k+1}} = ((V' ∩ L̂) ⊕ δ̄ B) ∩ V      ∋ v_{t_{k+1}}

(the total inflation is still ``H δ̄``).  ``order="as_printed"`` keeps the printed one
for that comparison only.  ``B`` is the unit box (Sec. 2.1), so ``δ̄ B`` contains the
Euclidean ball of the rate bound.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linprog

from ampc._validation import as_int, as_matrix, as_scalar, as_vector
from ampc.errors import EmptySetError, InconsistentDataError
from ampc.estimation.base import Estimator, ParameterEstimate
from ampc.models.base import Premises
from ampc.sets import Polytope, Zonotope
from ampc.sets.reachability import ZonotopicReachability, polytope_as_zonotope_intersection

__all__ = ["ZonotopicSetMembership", "ZonotopicStep", "polytope_diameter"]

#: Rows of ``L̂_i`` whose normal ``c' g(p, u)`` is below this (relative to ``|c|``) carry
#: no information on ``v`` (e.g. ``g(0, 0) = 0``); they are dropped, or declare the data
#: inconsistent when their offset is negative.
_ZERO_ROW_TOL = 1e-12

#: Slack added to each offset of ``L̂`` (relative to its magnitude): the measurement
#: residual is known to rounding only, and a set on the edge of emptiness must not be
#: declared empty by it.
_RESIDUAL_RTOL = 1e-9


def polytope_diameter(P: Polytope) -> float:
    """``ξ = sup_{v1, v2 ∈ P} ||v1 - v2||`` (Euclidean), the size used in (4.8)."""
    V = P.vertices
    if V.shape[0] < 2:
        return 0.0
    diff = V[:, None, :] - V[None, :, :]
    return float(np.sqrt((diff**2).sum(axis=-1)).max())


def _inflate(P: Polytope, r: float) -> Polytope:
    """``P ⊕ r B`` (unit box ``B``) from support functions, without vertex enumeration.

    Every facet normal ``a`` of ``P`` and of ``B`` is kept with offset
    ``h_P(a) + r ||a||_1``; this contains ``P ⊕ r B`` and equals it in two dimensions
    (a Minkowski sum of polygons has only the summands' facet normals), and it works for
    the very thin sets an informative measurement leaves (where enumerating vertices
    in floating point fails).
    """
    if r <= 0.0:
        return P
    n = P.dim
    A = np.vstack([P.A, np.eye(n), -np.eye(n)])
    h = np.array([_lp_support(P, a) for a in A])
    return Polytope(A, h + r * np.abs(A).sum(axis=1))


def _lp_support(P: Polytope, a: np.ndarray) -> float:
    """``h_P(a)`` by one LP (HiGHS), robust for thin polytopes."""
    res = linprog(-a, A_ub=P.A, b_ub=P.b, bounds=[(None, None)] * P.dim, method="highs")
    if res.status != 0:
        raise EmptySetError(f"ZonotopicSetMembership: support LP failed ({res.message})")
    return float(-res.fun)


@dataclass(frozen=True)
class ZonotopicStep:
    """Record of one update of :class:`ZonotopicSetMembership` (for figures and checks).

    Attributes
    ----------
    interval
        ``H = t_{k+1} - t_k``.
    prior
        ``V_{t_k}``.
    state_sets
        ``X̂_{t_{k+1}-1, i}`` per zonotope of Remark 4.1 (``(x_{t_k},)`` when ``H = 1``).
    propagated
        ``V' ∋ v_{t_{k+1}-1}`` (equal to ``prior`` when ``H = 1``).
    measurement_set
        ``L̂ = ∩_i L̂_i`` (4.3).
    posterior
        ``V_{t_{k+1}}``.
    """

    interval: int
    prior: Polytope
    state_sets: tuple[Zonotope, ...]
    propagated: Polytope
    measurement_set: Polytope
    posterior: Polytope


class ZonotopicSetMembership(Estimator):
    """Zonotope-based set-membership estimator for aperiodic sampling, Algorithm 4.1.

    Parameters
    ----------
    system
        The :class:`~ampc.models.nonlinear.AffineNonlinearSystem` of (4.1).
    V
        Known parameter set, a :class:`~ampc.sets.Zonotope` (e.g. ``Zonotope.from_box``).
    D
        Known disturbance set, a :class:`~ampc.sets.Zonotope` containing the origin (as
        the polytopic estimator's ``W``; a known offset belongs in ``f``).
    delta_bar
        Rate bound ``δ̄ >= 0`` of Assumption 4.1.
    order
        ``"sound"`` (default; see the module notes) or ``"as_printed"`` (4.5 as printed,
        unsound for ``H > 1``; kept to demonstrate it).
    max_order
        Order above which the state zonotopes ``X̂_{l,i}`` are outer-reduced.

    Notes
    -----
    The estimate's ``set`` is the polytope ``V_{t_k}``, ``theta_hat`` its Chebyshev
    centre, ``size`` its Euclidean diameter ``ξ_{t_k}`` of (4.8), ``radius`` the
    half-widths of its bounding box.  :attr:`steps` keeps one :class:`ZonotopicStep` per
    update since the last :meth:`reset`.
    """

    set_monotone = False  # the set may grow (drift inflation)

    def __init__(
        self,
        system: Any,
        V: Zonotope,
        D: Zonotope,
        delta_bar: float,
        *,
        order: str = "sound",
        max_order: float | None = 20.0,
    ) -> None:
        for name, Z, dim in (
            ("V", V, getattr(system, "n_v", None)),
            ("D", D, getattr(system, "n_x", None)),
        ):
            if not isinstance(Z, Zonotope):
                raise TypeError(
                    f"{name} must be an ampc.sets.Zonotope (use Zonotope.from_box for a box), "
                    f"got {type(Z).__name__}"
                )
            if Z.dim != dim:
                raise ValueError(f"{name} must have dimension {dim}, got {Z.dim}")
        if int(system.n_v) < 1:
            raise ValueError("ZonotopicSetMembership needs a system with n_v >= 1")
        if not bool(np.all(D.contains(np.zeros(D.dim), tol=1e-12))):
            raise ValueError(
                "D must contain the origin (Assumption 4.1 bounds ||d_t|| <= d_bar around "
                f"the disturbance-free model f(0, 0) = 0), got the centre {D.center.tolist()}; "
                "put a known offset of the disturbance into f instead"
            )
        self.delta_bar = as_scalar("delta_bar", delta_bar, nonnegative=True)
        if order not in ("sound", "as_printed"):
            raise ValueError(f"order must be 'sound' or 'as_printed', got {order!r}")
        self.system = system
        self.V = V
        self.D = D
        self.order = order
        self.n_x, self.n_u, self.n_v = int(system.n_x), int(system.n_u), int(system.n_v)
        self.reach = ZonotopicReachability(system, max_order=max_order)
        self.V_poly = V.to_polytope().minimal()
        self._D_poly: Polytope | None = None
        self._V_box = V.bounds()
        self.reset()

    # ----------------------------------------------------------------- interface

    def reset(self) -> None:
        """Back to ``V_0 = V``."""
        self._set = self.V_poly
        self.steps: list[ZonotopicStep] = []
        self._estimate = self._make_estimate(self._set)

    @property
    def current_set(self) -> Polytope:
        """``V_{t_k}``."""
        return self._set

    @property
    def premises(self) -> Premises:
        """Assumption 4.1 as the update uses it: ``v_t ∈ V``, ``d_t ∈ D`` and
        ``||v_{t+1} - v_t||_inf <= δ̄`` (the box ``δ̄ B`` of (4.4b), (4.5))."""
        # as polytopes: a half-space test per plant step, not an LP (Zonotope.contains)
        if self._D_poly is None:
            self._D_poly = self.D.to_polytope()
        return Premises(parameter_set=self.V_poly, disturbance_set=self._D_poly,
                        parameter_rate=self.delta_bar, rate_norm=float("inf"))

    @property
    def estimate(self) -> ParameterEstimate:
        """Chebyshev centre, the set ``V_{t_k}``, its diameter ``ξ_{t_k}`` and half-widths."""
        return self._estimate

    def contains(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether ``theta`` lies in ``V_{t_k}`` (within ``tol``)."""
        return bool(self._set.contains(as_vector("theta", theta, self.n_v), tol=tol))

    def update(self, x_prev: np.ndarray, inputs: np.ndarray, x: np.ndarray) -> None:
        """Algorithm 4.1 from ``x_{t_k}``, ``u_{t_k..t_{k+1}-1}`` (rows) and ``x_{t_{k+1}}``.

        Raises
        ------
        EmptySetError
            When no parameter is consistent with the data: Assumption 4.1 (rate bound,
            ``v ∈ V``) or ``d ∈ D`` was violated.
        """
        xp = as_vector("x_prev", x_prev, self.n_x)
        xn = as_vector("x", x, self.n_x)
        U = np.asarray(inputs, dtype=float)
        if U.ndim == 1:
            U = U.reshape(-1, self.n_u)
        U = as_matrix("inputs", U, (None, self.n_u))
        as_int("number of inputs (t_{k+1} - t_k)", U.shape[0], minimum=1)
        step = self.propagate(self._set, xp, U, xn)
        self.steps.append(step)
        self._set = step.posterior
        self._estimate = self._make_estimate(self._set)

    # ----------------------------------------------------------------- the maths

    def state_sets(
        self, prior: Polytope, x0: np.ndarray, inputs: np.ndarray
    ) -> tuple[tuple[Zonotope, ...], tuple[Zonotope, ...]]:
        """Recursion (4.4): ``X̂_{t_{k+1}-1, i}`` and ``V_{t_{k+1}-1, i}`` per zonotope.

        ``inputs`` holds ``u_{t_k}, ..., u_{t_{k+1}-1}``; the last one is not used here.
        """
        H = inputs.shape[0]
        point = Zonotope(x0)
        if H == 1:
            return (point,), ()
        zonos = polytope_as_zonotope_intersection(prior)
        growth = Zonotope(np.zeros(self.n_v), self.delta_bar * np.eye(self.n_v))
        X_out, V_out = [], []
        for Vi in zonos:
            Xi = point
            for j in range(H - 1):
                Xi = self.reach(Xi, inputs[j], Vi, self.D)
                grown = Vi + growth
                # (4.4b): the inflated zonotope if it stays in V, else V itself.
                inside = np.all(grown.support(self.V_poly.A) <= self.V_poly.b + 1e-12)
                Vi = grown if inside else self.V
            X_out.append(Xi)
            V_out.append(Vi)
        return tuple(X_out), tuple(V_out)

    def measurement_set(
        self, X: Zonotope, u: np.ndarray, x_next: np.ndarray, v_lb: np.ndarray, v_ub: np.ndarray
    ) -> Polytope:
        """``L̂_i`` of (4.3) for ``x_{t_{k+1}-1} ∈ X``, ``v_{t_{k+1}-1} ∈ [v_lb, v_ub]``."""
        p = X.center
        E = self.reach.linearisation_error(X, u, Zonotope.from_box(v_lb, v_ub))
        y = x_next - self.system.eval_f(p, u)
        G = self.system.eval_g(p, u)
        # y - G v ∈ D ⊕ E  <=>  G v ∈ y - (D ⊕ E) =: Z (a zonotope; -Z is Z reflected).
        W = self.D + E
        Z = Zonotope(y - W.center, W.generators)
        Zp = Z.to_polytope()
        C, d = Zp.A, Zp.b
        rows = C @ G
        scale = np.linalg.norm(C, axis=1)
        d = d + _RESIDUAL_RTOL * (np.abs(d) + np.abs(C) @ np.abs(y) + scale)
        informative = np.linalg.norm(rows, axis=1) > _ZERO_ROW_TOL * scale
        if np.any(d[~informative] < 0.0):
            raise InconsistentDataError(
                "ZonotopicSetMembership: the measured state is not reachable for any "
                "parameter: the data violate d_t ∈ D (Assumption 4.1)"
            )
        if not np.any(informative):
            return Polytope.full_space(self.n_v)
        return Polytope(rows[informative], d[informative])

    def propagate(
        self, prior: Polytope, x0: np.ndarray, inputs: np.ndarray, x_next: np.ndarray
    ) -> ZonotopicStep:
        """One update of Algorithm 4.1 (pure: ``prior`` in, the step record out)."""
        H = inputs.shape[0]
        X_sets, V_sets = self.state_sets(prior, x0, inputs)
        propagated = (
            prior if H == 1 else (_inflate(prior, (H - 1) * self.delta_bar) & self.V_poly).minimal()
        )
        lb, ub = propagated.bounding_box()
        L = Polytope.full_space(self.n_v)
        for i, Xi in enumerate(X_sets):
            lo, hi = lb, ub
            if V_sets:
                zl, zu = V_sets[i].bounds()
                lo, hi = np.maximum(lo, zl), np.minimum(hi, zu)
            L = L & self.measurement_set(Xi, inputs[-1], x_next, lo, np.maximum(hi, lo))
        if self.order == "sound":
            inter = propagated & L
            final_inflation = self.delta_bar
        else:
            inter = prior & L
            final_inflation = H * self.delta_bar
        if inter.is_empty:
            raise InconsistentDataError(
                "ZonotopicSetMembership: the parameter set became empty: no parameter "
                "sequence with ||v_{t+1} - v_t|| <= delta_bar "
                f"(= {self.delta_bar:g}), v_t ∈ V and d_t ∈ D explains the data; "
                "Assumption 4.1 (rate bound) is violated"
            )
        posterior = (_inflate(inter.minimal(), final_inflation) & self.V_poly).minimal()
        if posterior.is_empty:  # pragma: no cover - inter ⊆ V' ⊆ V
            raise EmptySetError("ZonotopicSetMembership: the parameter set left V")
        return ZonotopicStep(
            interval=H,
            prior=prior,
            state_sets=X_sets,
            propagated=propagated,
            measurement_set=L,
            posterior=posterior,
        )

    def _make_estimate(self, P: Polytope) -> ParameterEstimate:
        c, _ = P.chebyshev_center()
        lb, ub = P.bounding_box()
        return ParameterEstimate(
            theta_hat=c, set=P, size=polytope_diameter(P), radius=(ub - lb) / 2.0
        )
