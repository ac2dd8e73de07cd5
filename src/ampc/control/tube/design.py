"""Offline components of the tube MPCs of Chapter 3 (Sec. 3.4).

* :class:`TubeMPCProblem` -- the data of problem P: system (3.1), mixed constraints (3.2)
  ``F x + G u <= 1``, parameter set ``Theta_0``, weights, horizon, prestabilising gain
  ``K`` of (3.3) (designed by an LMI when not given, checked when given), optional additive
  disturbance set ``W``; and the offline design computed from them:
* the tube shape ``V`` (``{e : V e <= 1}`` lambda-contractive for ``Co{phi(theta^j)}``,
  :func:`tube_shape`);
* ``H`` with ``H V = F + G K`` and the multipliers ``H^j`` with ``H^j V = V phi^j``
  (Proposition 3.1), here from one *affine* multiplier ``H(theta) = H_c + sum_i theta_i H_i``
  (:func:`affine_multiplier`, one LP per row) so that the vertex multipliers of a smaller
  parameter set are convex combinations of those of a larger one;
* the RPI set ``Z_k``, ``D_k`` with ``D_k V = V_k``, and ``M_k``, ``gamma_k`` of
  Proposition 3.2 / (3.17)-(3.18) (:func:`proposition_3_2`);
* the cost matrix ``W_{k+1}`` of Lemma 3.2 with (3.23) (:func:`cost_matrix`);
* the terminal tube: the largest disturbance scale its RPI set of tube sizes admits
  (:func:`disturbance_margin`, :func:`homothetic_disturbance_margin`);
* the design search over the contraction rate (:data:`CONTRACTION_GRID`,
  :data:`SEARCH_CRITERION`) and :class:`TubeDesignError`, which names a way out.

See ``docs/reproduction.md`` (Chapter 3) for the choices and why the QP's terminal
condition is written as it is.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
import scipy.spatial

from ampc._problem_size import ProblemSize, check_problem_size, sdp_size
from ampc._validation import as_int, as_matrix, as_scalar, as_spd
from ampc.errors import ConvergenceError, EmptySetError, InfeasibleProblemError
from ampc.invariance import (
    contractive_polytope,
    invariant_recursion,
    nonnegative_multipliers,
    tube_shape_matrix,
)
from ampc.lmi import (
    augmented_dynamics,
    augmented_stage_cost,
    common_lyapunov_matrix,
    robust_cost_matrix,
    robust_state_feedback,
    using_lmi_solver,
)
from ampc.sets import Ellipsoid, Polytope
from ampc.sets.ellipsoid import default_directions

__all__ = [
    "CONTRACTION_GRID",
    "AffineMultiplier",
    "Proposition32",
    "TubeDesignError",
    "TubeMPCProblem",
    "affine_multiplier",
    "check_tube_shape",
    "low_complexity_tube_shape",
    "mixed_constraint_rows",
    "cost_matrix",
    "disturbance_margin",
    "homothetic_disturbance_margin",
    "parameter_polytope",
    "proposition_3_2",
    "rpi_set",
    "tube_problem_size",
    "tube_shape",
]

log = logging.getLogger(__name__)


def _scaled_rows(name: str, H: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Rows ``H z <= h`` as ``(H / h) z <= 1`` (3.2); needs ``h > 0`` (origin inside)."""
    bad = np.flatnonzero(h <= 0)
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name}: row {i} has h = {h[i]:.4g} <= 0; the constraints (3.2) F x + G u <= 1 "
            "need the origin strictly inside every constraint (shift the coordinates so "
            "that the equilibrium is the origin)")
    return H / h[:, None]


def mixed_constraint_rows(n: int, m: int, *, F: Any = None, G: Any = None,
                          state_constraints: Any = None, input_constraints: Any = None,
                          mixed: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """``F, G`` of (3.2) ``F x + G u <= 1`` from the constraint arguments of the MPCs.

    ``state_constraints`` and ``input_constraints`` take every form of
    :func:`ampc.control.ocp.constraints.halfspaces` (a :class:`~ampc.sets.Polytope`, a
    pair ``(H, h)``, a box with ``.lower``/``.upper``); their rows ``H z <= h`` are scaled
    to ``(H / h) z <= 1``. ``mixed=(F, G)`` and the arguments ``F, G`` are taken as
    written (already in the form (3.2)). All given rows are stacked.

    Raises
    ------
    ValueError
        Wrong shapes, a row whose bound ``h <= 0`` (the origin not strictly inside), no
        row at all.
    """
    from ampc.control.ocp.constraints import halfspaces

    Fs: list[np.ndarray] = []
    Gs: list[np.ndarray] = []
    for label, (Fa, Ga) in (("F, G", (F, G)), ("mixed", tuple(mixed) if mixed is not None
                                               else (None, None))):
        if Fa is None and Ga is None:
            continue
        if Fa is None or Ga is None:
            raise ValueError(f"{label}: give both matrices (F with n_x = {n} columns, G with "
                             f"n_u = {m})")
        Fm = as_matrix(f"{label}: F", Fa, (None, n))
        G_arr = np.asarray(Ga, dtype=float)
        if G_arr.ndim == 1 and G_arr.size == Fm.shape[0] * m:
            G_arr = G_arr.reshape(Fm.shape[0], m)
        Gm = as_matrix(f"{label}: G", G_arr, (Fm.shape[0], m))
        Fs.append(Fm)
        Gs.append(Gm)
    hx = halfspaces("state_constraints", state_constraints, n)
    if hx is not None:
        Fx = _scaled_rows("state_constraints", *hx)
        Fs.append(Fx)
        Gs.append(np.zeros((Fx.shape[0], m)))
    hu = halfspaces("input_constraints", input_constraints, m)
    if hu is not None:
        Gu = _scaled_rows("input_constraints", *hu)
        Fs.append(np.zeros((Gu.shape[0], n)))
        Gs.append(Gu)
    if not Fs or sum(f.shape[0] for f in Fs) == 0:
        # (3.2) always contains the origin (0 <= 1); an empty set can only be written
        # as no constraint at all, which leaves nothing for the tube to guarantee.
        raise ValueError("F, G: the constraint set (3.2) has no rows (give F, G, mixed, "
                         "state_constraints or input_constraints)")
    return np.vstack(Fs), np.vstack(Gs)


def parameter_polytope(theta_set: Polytope | Ellipsoid, n_directions: int | None = None
                       ) -> Polytope:
    """``Pol(Theta)``: a polytope itself, or the tangent polytope of an ellipsoid (Sec. 3.4.1)."""
    if isinstance(theta_set, Polytope):
        return theta_set
    if isinstance(theta_set, Ellipsoid):
        n = theta_set.dim
        k = n_directions or (2 if n == 1 else (8 if n == 2 else 2 * n + 2 * n * n))
        return theta_set.outer_polytope(directions=default_directions(n, k))
    raise TypeError(f"theta_set must be a Polytope or an Ellipsoid, got {type(theta_set).__name__}")


def tube_shape(phi_vertices: list[np.ndarray], FK: np.ndarray, lam: float) -> np.ndarray:
    """Tube shape ``V`` of Sec. 3.4.1: ``{e : V e <= 1}`` lambda-contractive for ``Co{phi^j}``.

    The maximal lambda-contractive polytope (:func:`ampc.invariance.contractive_polytope`)
    inside ``X_V = {x : (F + G K) x <= 1}``; when ``X_V`` is unbounded (constraints that do
    not bound every state) it is intersected with the box ``|x_i| <= 1 / min_i ||F_i + G_i K||``
    (the scale of the constraints; the scale of ``V`` is immaterial, the tube parameters
    ``alpha`` scale it).
    """
    n = FK.shape[1]
    X = Polytope(FK, np.ones(FK.shape[0]))
    if not X.is_bounded:
        r = 1.0 / float(np.min(np.linalg.norm(FK, axis=1)))
        X = Polytope(np.vstack([FK, np.eye(n), -np.eye(n)]),
                     np.concatenate([np.ones(FK.shape[0]), r * np.ones(2 * n)]))
    S = contractive_polytope(phi_vertices, lam, X)
    return tube_shape_matrix(S)


def low_complexity_tube_shape(phi: Any, n_sides: int = 8) -> np.ndarray:
    """A low-complexity tube shape from the real eigen-decomposition of ``phi``.

    In the coordinates ``y = T x`` of a real eigenbasis of ``phi`` (real eigenvalues: one
    coordinate, a complex pair ``r e^{+-i a}``: a rotation-scaling block on two), ``S`` is
    the product of intervals ``|y_i| <= 1`` and regular ``n_sides``-gons, one per complex
    pair. For ``phi`` itself, ``S`` is contracted by ``max(|lambda_real|,
    r / cos(pi / n_sides))``; for a parameter family around ``phi`` the margin must absorb
    the perturbations in these coordinates -- :func:`check_tube_shape` (run by
    :class:`TubeMPCProblem`) decides. ``n_v = 2 n_real + n_sides n_pairs``.
    """
    M = as_matrix("phi", phi)
    if M.shape[0] != M.shape[1]:
        raise ValueError(f"phi must be square, got shape {M.shape}")
    n_sides = as_int("n_sides", n_sides, minimum=3)
    w, S = np.linalg.eig(M)
    n = M.shape[0]
    done = np.zeros(n, dtype=bool)
    cols: list[np.ndarray] = []
    blocks: list[int] = []
    for i in range(n):
        if done[i]:
            continue
        done[i] = True
        if abs(w[i].imag) <= 1e-10 * max(1.0, abs(w[i])):
            cols.append(S[:, i].real)
            blocks.append(1)
        else:
            j = int(np.argmin(np.where(done, np.inf, np.abs(w - np.conj(w[i])))))
            done[j] = True
            cols += [S[:, i].real, S[:, i].imag]
            blocks.append(2)
    T = np.linalg.inv(np.column_stack(cols))
    rows: list[np.ndarray] = []
    r = 0
    ang = 2.0 * np.pi * np.arange(n_sides) / n_sides
    for b in blocks:
        if b == 1:
            rows += [T[r], -T[r]]
        else:
            rows += [np.cos(a) * T[r] + np.sin(a) * T[r + 1] for a in ang]
        r += b
    return np.array(rows)


def check_tube_shape(V: Any, phi_vertices: list[np.ndarray], lam: float) -> np.ndarray:
    """A user-given tube shape ``V``, checked: ``S = {e : V e <= 1}`` bounded and
    lambda-contractive, ``phi^j S subset lam S`` for every vertex ``phi^j`` (Sec. 3.4.1).

    For high state dimensions the maximal lambda-contractive polytope of :func:`tube_shape`
    may have hundreds of facets (846 for a random 8-D system): a low-complexity shape,
    e.g. ``V = [T; -T]`` with an invertible ``T`` (a box in the coordinates ``T x``), keeps
    problem P small. The contraction is checked by LP duality: the smallest row sums of
    the non-negative ``H^j`` with ``H^j V = V phi^j`` are the supports
    ``max_{e in S} V_i phi^j e`` (:func:`ampc.invariance.nonnegative_multipliers`).

    Raises
    ------
    ValueError
        ``V`` has the wrong number of columns, non-finite entries, ``S`` unbounded (or not
        containing the origin in its interior), or ``S`` not lambda-contractive (the rate
        reached and the vertex are named).
    """
    n = phi_vertices[0].shape[0]
    Vm = as_matrix("tube_shape", V, (None, n))
    if Vm.shape[0] <= n or np.any(np.linalg.norm(Vm, axis=1) == 0.0):
        raise ValueError(f"tube_shape: {{e : V e <= 1}} must be bounded; V has "
                         f"{Vm.shape[0]} rows for n_x = {n} (zero rows are not allowed)")
    if not Polytope(Vm, np.ones(Vm.shape[0])).is_bounded:
        raise ValueError("tube_shape: {e : V e <= 1} is unbounded")
    rate, worst = shape_rate(Vm, phi_vertices)
    if rate > lam + 1e-9:
        if rate < 1.0 - 1e-9:
            fix = (f"contraction={_round_up(rate)} works with this V (or omit contraction: "
                   "the design then takes the rate V reaches)")
            sugg: dict[str, Any] = {"contraction": _round_up(rate)}
        else:
            fix = ("no contraction < 1 works with this V: choose another V, or "
                   "tube_shape=None (the maximal lambda-contractive polytope)")
            sugg = {"tube_shape": None}
        raise TubeDesignError(
            f"tube_shape is not lambda-contractive: max_(e in S) V phi^j e reaches "
            f"{rate:.4g} > contraction = {lam:.4g} at parameter vertex {worst}; {fix}",
            quantity="tube_shape contraction rate", shortfall=rate, suggestions=sugg)
    return Vm


def _round_up(x: float, digits: int = 3) -> float:
    """``x`` rounded up to ``digits`` decimals (a suggested value that still works)."""
    f = 10.0 ** digits
    return float(np.ceil(x * f - 1e-9) / f)


def shape_rate(V: np.ndarray, phi_vertices: list[np.ndarray]) -> tuple[float, int]:
    """``max_j max_(e in S) V phi^j e`` of ``S = {e : V e <= 1}`` (the contraction rate
    ``V`` reaches) and the vertex ``j`` where it is reached (LP duality, see
    :func:`check_tube_shape`)."""
    rates = []
    for j, P in enumerate(phi_vertices):
        try:
            rates.append(float(np.max(np.sum(nonnegative_multipliers(V, V @ P), axis=1))))
        except InfeasibleProblemError as exc:
            raise ValueError(f"tube_shape: no multiplier for vertex {j} ({exc})") from exc
    worst = int(np.argmax(rates))
    return rates[worst], worst


@dataclass(frozen=True)
class AffineMultiplier:
    """``H(theta) = H_c + sum_i theta_i H_i`` with ``H(theta) V = V phi(theta)``, eq. (3.15b).

    ``H(theta) >= 0`` on the vertices of the parameter polytope it was computed for (hence
    on the polytope); ``rate`` is the largest row sum there (``max_j ||H^j||_inf``).
    """

    Hc: np.ndarray
    Hi: tuple[np.ndarray, ...]
    rate: float

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        H = self.Hc.copy()
        for t, Hi in zip(np.asarray(theta, dtype=float).ravel(), self.Hi, strict=True):
            H += t * Hi
        return H


def affine_multiplier(V: np.ndarray, phi0: np.ndarray, phis: list[np.ndarray],
                      vertices: np.ndarray) -> AffineMultiplier:
    """The affine multiplier of :class:`AffineMultiplier` with the smallest vertex row sums.

    Row ``r`` solves one LP in ``(h_c, h_1, ..., h_p, t)``: ``V' h_c = (V phi_0)_r'``,
    ``V' h_i = (V Phi_i)_r'`` (``Phi_i = A_i + B_i K``), ``h_c + sum_i theta^j_i h_i >= 0``
    and ``1'(h_c + sum_i theta^j_i h_i) <= t`` for every vertex ``theta^j``; minimise ``t``.
    Why affine: for a vertex ``theta' = sum_j mu_j theta^j`` of a smaller set,
    ``H(theta') = sum_j mu_j H(theta^j)``, so the tube constraints (3.15b) of the smaller
    set are implied by those of the larger one -- the recursive feasibility argument of
    Theorem 3.1 survives the change of vertices. (Vertex-wise LPs, as the thesis writes
    them, give smaller row sums but no such implication.)

    Raises
    ------
    InfeasibleProblemError
        No affine non-negative multiplier exists (named row).
    """
    nv, n = V.shape
    p = len(phis)
    Tv = np.asarray(vertices, dtype=float).reshape(-1, p)
    nj = Tv.shape[0]
    nvar = (p + 1) * nv + 1
    # equality blocks: V' h_c = m_c, V' h_i = m_i
    A_eq = np.zeros(((p + 1) * n, nvar))
    for blk in range(p + 1):
        A_eq[blk * n:(blk + 1) * n, blk * nv:(blk + 1) * nv] = V.T
    ub_rows, ub_rhs = [], []
    for j in range(nj):
        coef = np.concatenate([[1.0], Tv[j]])
        # -(h_c + sum theta_i h_i) <= 0 (non-negativity, nv rows)
        M = np.zeros((nv, nvar))
        for blk in range(p + 1):
            M[:, blk * nv:(blk + 1) * nv] = -coef[blk] * np.eye(nv)
        ub_rows.append(M)
        ub_rhs.append(np.zeros(nv))
        # row sum <= t
        s = np.zeros((1, nvar))
        for blk in range(p + 1):
            s[0, blk * nv:(blk + 1) * nv] = coef[blk]
        s[0, -1] = -1.0
        ub_rows.append(s)
        ub_rhs.append(np.zeros(1))
    A_ub = np.vstack(ub_rows)
    b_ub = np.concatenate(ub_rhs)
    c = np.zeros(nvar)
    c[-1] = 1.0
    Hc = np.zeros((nv, nv))
    His = [np.zeros((nv, nv)) for _ in range(p)]
    rate = 0.0
    targets = [V @ phi0] + [V @ P for P in phis]
    for r in range(nv):
        b_eq = np.concatenate([t[r] for t in targets])
        res = scipy.optimize.linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
                                     bounds=[(None, None)] * nvar, method="highs")
        if res.status != 0:
            raise InfeasibleProblemError(
                f"affine tube multiplier: LP for row {r} failed ({res.message})")
        x = res.x
        Hc[r] = x[:nv]
        for i in range(p):
            His[i][r] = x[(i + 1) * nv:(i + 2) * nv]
        rate = max(rate, float(x[-1]))
    return AffineMultiplier(Hc=Hc, Hi=tuple(His), rate=rate)


def rpi_set(phi_vertices: list[np.ndarray], FK: np.ndarray, *, W: Polytope | None = None,
            box: float | None = None) -> Polytope:
    """``Z_k``: maximal RPI set of ``x+ in Co{phi^j} x (+ W)`` in ``{(F + G K) x <= 1}``.

    With unbounded constraints the recursion may not terminate; then (and whenever ``box``
    is given) the set is computed inside the box ``|x|_inf <= box`` as well.
    """
    n = FK.shape[1]
    X = Polytope(FK, np.ones(FK.shape[0]))
    if box is not None:
        X = Polytope(np.vstack([FK, np.eye(n), -np.eye(n)]),
                     np.concatenate([np.ones(FK.shape[0]), box * np.ones(2 * n)]))
    try:
        return invariant_recursion(phi_vertices, X, W=W, max_iter=200, name="phi").set
    except ConvergenceError:
        if box is not None:
            raise
        r = 100.0 / float(np.min(np.linalg.norm(FK, axis=1)))
        return rpi_set(phi_vertices, FK, W=W, box=r)


class TubeDesignError(ValueError):
    """No tube design exists for the given data.

    The message names the failing quantity, by how much it fails and the setting that
    would fix it; the same as data: ``quantity`` (what fails), ``shortfall`` (the factor
    by which the disturbance set is too large, or the contraction rate reached), and
    ``suggestions``, a dict from the argument of :class:`TubeMPCProblem` (``contraction``,
    ``disturbance_scale``, ``tube_shape``) to a value that works (the configuration layer
    turns these names into key paths).
    """

    def __init__(self, message: str, *, quantity: str, shortfall: float,
                 suggestions: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.quantity = quantity
        self.shortfall = float(shortfall)
        self.suggestions = dict(suggestions or {})


#: The contraction rates the design search tries when ``contraction`` is not given.
CONTRACTION_GRID = (0.95, 0.9, 0.8, 0.7, 0.6, 0.5)


def disturbance_margin(H: np.ndarray, Hj: list[np.ndarray], w_bar: np.ndarray
                       ) -> tuple[float, np.ndarray]:
    """Largest scale ``s`` of the disturbance for which the terminal tube sizes exist.

    One LP: ``max s`` over ``(b, s)`` subject to ``H b <= 1`` and ``b >= H^j b + s w_bar``
    for every ``j`` -- the set ``B`` of the ``"rpi"`` terminal set (see
    :mod:`ampc.control.tube.qp`) is non-empty for the disturbance set ``s W`` iff
    ``s <= s*``. The design needs ``s* >= 1``. Without a disturbance (``w_bar = 0``)
    ``b = 0`` is in ``B``: ``s* = inf``.

    Returns
    -------
    (s*, b)
        ``b`` the terminal sizes at ``min(s*, 1)`` (at ``s*`` when ``s* < 1``).
    """
    nv = H.shape[1]
    if not np.any(w_bar > 0):
        return float("inf"), np.zeros(nv)
    eye = np.eye(nv)
    A_ub = np.vstack([np.hstack([H, np.zeros((H.shape[0], 1))])]
                     + [np.hstack([Hj_ - eye, w_bar[:, None]]) for Hj_ in Hj])
    b_ub = np.concatenate([np.ones(H.shape[0]), np.zeros(nv * len(Hj))])
    c = np.zeros(nv + 1)
    c[-1] = -1.0
    res = scipy.optimize.linprog(c, A_ub=A_ub, b_ub=b_ub,
                                 bounds=[(None, None)] * nv + [(0.0, 1e6)], method="highs")
    if res.status != 0:
        return 0.0, np.zeros(nv)
    return float(res.x[-1]), np.asarray(res.x[:nv], dtype=float)


def homothetic_disturbance_margin(H: np.ndarray, Hj: list[np.ndarray], V: np.ndarray,
                                  phis: list[np.ndarray], FK: np.ndarray,
                                  w_bar: np.ndarray) -> float:
    """:func:`disturbance_margin` for the homothetic tubes' terminal tube
    ``b = sigma_b 1 + V z_b`` (``H^j V = V phi^j``): ``max s`` subject to ``sigma H 1 + FK z
    <= 1`` and ``sigma (1 - H^j 1) + V (I - phi^j) z >= s w_bar`` for every ``j``."""
    nv, n = V.shape
    if not np.any(w_bar > 0):
        return float("inf")
    one = np.ones(nv)
    A_ub = [np.hstack([(H @ one)[:, None], FK, np.zeros((FK.shape[0], 1))])]
    for Hj_, P in zip(Hj, phis, strict=True):
        A_ub.append(np.hstack([-(one - Hj_ @ one)[:, None], -V @ (np.eye(n) - P),
                               w_bar[:, None]]))
    b_ub = np.concatenate([np.ones(FK.shape[0]), np.zeros(nv * len(Hj))])
    c = np.zeros(n + 2)
    c[-1] = -1.0
    res = scipy.optimize.linprog(c, A_ub=np.vstack(A_ub), b_ub=b_ub,
                                 bounds=[(None, None)] * (n + 1) + [(0.0, 1e6)],
                                 method="highs")
    return float(res.x[-1]) if res.status == 0 else 0.0


def _level_margin(rate: float, gamma_box: float, w_bar: np.ndarray) -> float:
    """``s*`` of the ``"level"`` terminal set ``{V x <= gamma 1}``: ``(1 - rate) gamma /
    max_i w_bar_i`` (invariant iff ``rate gamma + s max w_bar <= gamma``)."""
    wmax = float(np.max(w_bar)) if w_bar.size else 0.0
    return float("inf") if wmax <= 0 else max(0.0, (1.0 - rate) * gamma_box / wmax)


@dataclass(frozen=True)
class Proposition32:
    """``M_k``, ``gamma_k`` of Proposition 3.2 / (3.18) and the terms of (3.17) per ``l``.

    ``gamma_lower[l]``, ``gamma_upper[l]`` are the two sides of (3.18) at ``l``; ``M`` is
    the smallest ``l`` with ``gamma_lower[l] <= gamma_upper[l]`` and
    ``gamma = gamma_upper[M]`` (the choice in the text below Assumption 3.2).
    """

    M: int
    gamma: float
    gamma_lower: tuple[float, ...]
    gamma_upper: tuple[float, ...]
    H_norm: float
    Hj_norm: float


def proposition_3_2(Z: Polytope, V: np.ndarray, H: np.ndarray, Hj: list[np.ndarray],
                    phis: list[np.ndarray], phi_hat: np.ndarray, FK: np.ndarray,
                    max_l: int = 60) -> Proposition32:
    """(3.17)-(3.18) as printed: ``Z^j_{l|k} = (phi^j)^l Z_k`` and its three support terms.

    ``f^j_l = max_{z in Z^j_l} (F + G K) z``, ``c^j_l = max_{z in Z^j_l} V (phi^j - phi_hat) z``,
    ``g^j_l = max_{z_1, z_2 in Z^j_l} V phi^j (z_1 - z_2)``;
    ``gamma_lower = max_j (||c^j||_inf + ||g^j||_inf) / (1 - max_j ||H^j||_inf)``,
    ``gamma_upper = (1 - max_j ||f^j||_inf) / ||H||_inf``. The supports are maxima over the
    mapped vertices of ``Z_k`` (exact for a bounded ``Z_k``).

    Raises
    ------
    InfeasibleProblemError
        ``max_j ||H^j||_inf >= 1`` (no ``A_k``) or no ``l <= max_l`` satisfies (3.18).
    """
    Hj_norm = max(float(np.max(np.sum(np.abs(M), axis=1))) for M in Hj)
    H_norm = float(np.max(np.sum(np.abs(H), axis=1)))
    if Hj_norm >= 1.0:
        raise InfeasibleProblemError(
            f"Proposition 3.2: max_j ||H^j||_inf = {Hj_norm:.4g} >= 1, the set A_k is empty")
    Zv = Z.vertices
    lows, ups = [], []
    pts = [Zv.copy() for _ in phis]
    for ell in range(max_l + 1):
        f = c = 0.0
        for P, Y in zip(phis, pts, strict=True):
            f = max(f, float(np.max(np.abs(np.max(Y @ FK.T, axis=0)))))
            c_vec = np.max(Y @ (V @ (P - phi_hat)).T, axis=0)
            proj = Y @ (V @ P).T
            g_vec = np.max(proj, axis=0) - np.min(proj, axis=0)
            c = max(c, float(np.max(np.abs(c_vec))) + float(np.max(np.abs(g_vec))))
        low = c / (1.0 - Hj_norm)
        up = (1.0 - f) / H_norm
        lows.append(low)
        ups.append(up)
        if low <= up:
            return Proposition32(M=ell, gamma=up, gamma_lower=tuple(lows),
                                 gamma_upper=tuple(ups), H_norm=H_norm, Hj_norm=Hj_norm)
        pts = [Y @ P.T for P, Y in zip(phis, pts, strict=True)]
    raise InfeasibleProblemError(f"Proposition 3.2: no l <= {max_l} satisfies (3.18)")


def cost_matrix(problem: TubeMPCProblem, vertices: np.ndarray,
                W_prev: np.ndarray | None = None) -> np.ndarray:
    """``W_{k+1}`` of Lemma 3.2 on the vertices of ``Theta_{k+1}``, with ``W <= W_prev`` (3.23).

    Minimum-trace solution of (3.22) at every vertex (:func:`ampc.lmi.robust_cost_matrix`).
    """
    s = problem.system
    Psi = [augmented_dynamics(s.A(t), s.B(t), problem.K, problem.N) for t in vertices]
    with using_lmi_solver(getattr(problem, "lmi_solver", None)):
        try:
            return robust_cost_matrix(Psi, problem.Qbar, W_prev).W
        except InfeasibleProblemError:
            # an inaccurate SDP solution that misses (3.22) by ~1e-6: ask for a margin that
            # absorbs the solver's tolerance (the returned W is checked again)
            return robust_cost_matrix(Psi, problem.Qbar, W_prev, margin=1e-4).W


def tube_problem_size(n_x: int, n_u: int, N: int, n_vertices: int,
                      design_gain: bool = True) -> ProblemSize:
    """Size of the largest problem a :class:`TubeMPCProblem` builds, from the dimensions
    only, before anything is built (:func:`ampc._problem_size.sdp_size`).

    The Lemma 3.2 SDP: ``W`` is ``p x p`` with ``p = n_x + N n_u`` (the augmented state
    ``xi = col(z, v)`` of (3.21)); its LMI (3.22) has one cone of side ``p`` per vertex of
    ``Pol(Theta)``, one for ``W >= margin I`` and one for ``W <= W_prev`` (3.23) in the
    updates. With ``design_gain`` (``K=None``) also the LMI of
    :func:`ampc.lmi.robust_state_feedback`: a cone of side ``3 n_x + n_u`` per vertex,
    one of ``n_x`` and one of ``2 n_x``. The larger of the two is returned.
    """
    n, m, N, v = int(n_x), int(n_u), int(N), int(n_vertices)
    p = n + N * m
    cost = sdp_size(f"the Lemma 3.2 LMI of the tube MPC (W of size {p}x{p}: n_x = {n}, "
                    f"N = {N}, n_u = {m}; {v} parameter vertices)",
                    [p] * (v + 2), p * (p + 1) // 2)
    if not design_gain:
        return cost
    gain = sdp_size(f"the gain design LMI of the tube MPC (n_x = {n}, n_u = {m}; {v} "
                    "parameter vertices: blocks of size "
                    f"{3 * n + m}x{3 * n + m})",
                    [3 * n + m] * v + [n, 2 * n], n * (n + 1) + n * m)
    return gain if gain.memory > cost.memory else cost


class _Design(dict):
    """The design dict of :class:`TubeMPCProblem`; ``Z0``, ``D0``, ``prop32`` are filled
    in on first access (:meth:`TubeMPCProblem.printed_terminal_data`)."""

    _LAZY = ("Z0", "D0", "prop32")

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self.problem: TubeMPCProblem | None = None

    def __missing__(self, key: str) -> Any:
        if key in self._LAZY and self.problem is not None:
            self.update(self.problem.printed_terminal_data())
            return self[key]
        raise KeyError(key)


def _largest_stabilised_scale(system: Any, verts: np.ndarray, centre: np.ndarray,
                              Q: np.ndarray, R: np.ndarray, K: np.ndarray | None,
                              steps: int = 7) -> float:
    """Largest ``s`` (bisection, ``steps`` LMIs) for which the parameter set scaled by
    ``s`` about ``centre`` has a quadratically stabilising gain (``K is None``: the LMI of
    :func:`ampc.lmi.robust_state_feedback`) or is quadratically stabilised by ``K``."""

    def ok(scale: float) -> bool:
        A_v, B_v = system.vertex_matrices(centre + scale * (verts - centre))
        if K is None:
            try:
                robust_state_feedback(list(zip(A_v, B_v, strict=True)), Q, R)
            except InfeasibleProblemError:
                return False
            return True
        return _quadratically_stable([A + B @ K for A, B in zip(A_v, B_v, strict=True)])

    lo, hi = 0.0, 1.0
    if not ok(1e-6):
        return 0.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _scale_advice(scale: float) -> str:
    if scale <= 0.0:
        return ("not even a small parameter set around its centre is stabilised: the "
                "nominal system needs a stabilising input (check A0, B0)")
    return (f"a theta_set scaled about its centre by at most {_round_down(scale):.3g} "
            "has one")


def _quadratically_stable(mats: list[np.ndarray]) -> bool:
    try:
        common_lyapunov_matrix(mats)
    except InfeasibleProblemError:
        return False
    return True


#: Terminal sets of problem P (see :mod:`ampc.control.tube.qp`).
TERMINAL_SETS = ("rpi", "level")

#: The documented criterion of the design search (``problem.design["criterion"]``).
SEARCH_CRITERION = (
    "largest area/volume of the inner estimate of the k = 0 feasible region of problem P "
    "with elastic tubes (RMPC1's QP; 16 rays in 2-D, 2 n_x + 16 otherwise) among the "
    "contraction rates of CONTRACTION_GRID whose terminal tube admits the disturbance "
    "(disturbance_margin >= 1), preferring those where the homothetic tubes' terminal "
    "tube admits it too (homothetic_margin >= 1); the rates are tried from the largest, "
    "and a later one replaces the best so far only with a region more than 1 % larger, or "
    "within 1 % and with fewer tube facets")


def _hull_volume(points: np.ndarray) -> float:
    """Volume (area in 2-D) of the convex hull of ``points``; 0 when it is flat."""
    try:
        return float(scipy.spatial.ConvexHull(points).volume)
    except (scipy.spatial.QhullError, ValueError):
        return 0.0


@dataclass(frozen=True)
class _DesignContext:
    """What the tube-shape design of one contraction rate needs (K fixed)."""

    system: Any
    K: np.ndarray
    G: np.ndarray
    FK: np.ndarray
    phis: list[np.ndarray]
    verts: np.ndarray
    W: Polytope | None
    terminal_set: str
    N: int
    M: int
    theta_hat0: np.ndarray

    def design(self, lam: float, V_user: Any) -> dict[str, Any]:
        """``V``, ``H``, the multipliers, ``w_bar`` and the disturbance margin at ``lam``."""
        s, K, FK, phis = self.system, self.K, self.FK, self.phis
        V = (tube_shape(phis, FK, lam) if V_user is None
             else check_tube_shape(V_user, phis, lam))
        H = nonnegative_multipliers(V, FK)
        phi0 = s.A0 + s.B0 @ K
        Phis = [Ai + Bi @ K for Ai, Bi in zip(s.A_list, s.B_list, strict=True)]
        try:
            aff: AffineMultiplier | None = affine_multiplier(V, phi0, Phis, self.verts)
        except InfeasibleProblemError:
            aff = None
        if aff is not None and aff.rate >= 1.0:
            aff = None
        if aff is None:
            log.warning("no affine tube multiplier with row sums < 1; using vertex LPs")
        Hj0 = [aff(t) if aff is not None else nonnegative_multipliers(V, V @ P)
               for t, P in zip(self.verts, phis, strict=True)]
        w_bar = (np.zeros(V.shape[0]) if self.W is None
                 else np.asarray(self.W.support(V), dtype=float))
        gamma_box = 1.0 / float(np.max(np.sum(H, axis=1)))
        rate = aff.rate if aff is not None else max(
            float(np.max(np.sum(Hj, axis=1))) for Hj in Hj0)
        if self.terminal_set == "rpi":
            margin, _ = disturbance_margin(H, Hj0, w_bar)
            margin_h = homothetic_disturbance_margin(H, Hj0, V, phis, FK, w_bar)
        else:
            margin = margin_h = _level_margin(rate, gamma_box, w_bar)
        return {"V": V, "H": H, "affine": aff, "Hj0": Hj0, "w_bar": w_bar,
                "gamma_box": gamma_box, "rate": rate, "margin": margin,
                "margin_homothetic": margin_h, "contraction": lam}

    def region_score(self, cand: dict[str, Any]) -> float:
        """Area/volume of the inner estimate of P's k = 0 feasible region (elastic tubes)."""
        from types import SimpleNamespace

        from ampc.control.tube.qp import TubeQP, ray_directions

        n, m = self.FK.shape[1], self.G.shape[1]
        d = {**cand, "FK": self.FK, "phis0": self.phis, "theta_hat0": self.theta_hat0,
             "terminal_set": self.terminal_set,
             "W0": np.ones((n + self.N * m,) * 2) + np.eye(n + self.N * m)}  # cost: any
        view = SimpleNamespace(design=d, n_x=n, n_u=m, N=self.N, M=self.M,
                               system=self.system, G=self.G, K=self.K, V=cand["V"])
        qp = TubeQP(view, self.verts.shape[0])
        qp.set_model(self.theta_hat0, self.verts, cand["Hj0"])
        D = ray_directions(n, 16)
        cap = 100.0 / float(np.min(np.linalg.norm(self.FK, axis=1)))
        t = qp.ray_lengths(D, cap)
        return _hull_volume(t[:, None] * D)

    def search(self) -> tuple[dict[str, Any], tuple[dict[str, Any], ...]]:
        """The design of :data:`SEARCH_CRITERION` and the figures of every rate tried.

        Raises
        ------
        TubeDesignError
            No rate of :data:`CONTRACTION_GRID` admits the disturbance (the largest
            disturbance scale reached and its rate are named).
        """
        tried: list[dict[str, Any]] = []
        best: dict[str, Any] | None = None
        best_key: tuple[int, float, int] | None = None
        fallback: dict[str, Any] | None = None
        for lam in CONTRACTION_GRID:
            try:
                cand = self.design(lam, None)
            except (ValueError, InfeasibleProblemError, ConvergenceError) as exc:
                tried.append({"contraction": lam, "n_v": None, "disturbance_margin": None,
                              "region": None, "reason": str(exc)})
                continue
            row: dict[str, Any] = {
                "contraction": lam, "n_v": int(cand["V"].shape[0]),
                "disturbance_margin": float(cand["margin"]),
                "homothetic_margin": float(cand["margin_homothetic"]),
                "region": None, "reason": None}
            tried.append(row)
            if fallback is None or cand["margin"] > fallback["margin"]:
                fallback = cand
            if cand["margin"] < 1.0:
                row["reason"] = "terminal tube does not admit the disturbance"
                continue
            score = self.region_score(cand)
            row["region"] = score
            nv = cand["V"].shape[0]
            both = int(cand["margin_homothetic"] >= 1.0)  # RMPC2 has a terminal tube too
            if best_key is None or both > best_key[0] or (both == best_key[0] and (
                    score > 1.01 * best_key[1] or (score >= best_key[1] / 1.01
                                                   and nv < best_key[2]))):
                best, best_key = cand, (both, score, nv)
        if best is None:
            if fallback is None:
                reasons = "; ".join(f"{r['contraction']}: {r['reason']}" for r in tried)
                raise TubeDesignError(
                    f"no tube shape for any contraction in {CONTRACTION_GRID} ({reasons}); "
                    "give a tube_shape of your own or another K",
                    quantity="tube shape", shortfall=float("nan"),
                    suggestions={"tube_shape": "a user V"})
            raise self.disturbance_error(fallback, None, searched=True)
        return best, tuple(tried)

    def shape_error(self, lam: float, exc: Exception) -> TubeDesignError:
        """The error of a rate without a lambda-contractive tube shape, naming a rate of
        :data:`CONTRACTION_GRID` with a design that admits the disturbance, if any."""
        works = []
        for lam2 in CONTRACTION_GRID:
            try:
                c2 = self.design(lam2, None)
            except (ValueError, InfeasibleProblemError, ConvergenceError):
                continue
            if c2["margin"] >= 1.0:
                works.append(c2)
        if works:
            pick = max(works, key=lambda c: c["margin"])
            fix = (f"contraction={pick['contraction']:g} works (or omit contraction to let "
                   "the design choose)")
            sugg: dict[str, Any] = {"contraction": pick["contraction"]}
        else:
            fix = (f"no rate of {CONTRACTION_GRID} gives a design either: a smaller "
                   "theta_set or another K")
            sugg = {}
        return TubeDesignError(
            f"no {lam:g}-contractive tube shape for phi(theta^j) = A(theta^j) + B(theta^j) K "
            f"({str(exc).splitlines()[0]}); {fix}",
            quantity="contraction rate reachable by phi(theta)", shortfall=lam,
            suggestions=sugg)

    def disturbance_error(self, cand: dict[str, Any], V_user: Any,
                          searched: bool = False) -> TubeDesignError:
        """The error of a terminal tube that does not admit the disturbance, with the
        settings that would fix it (a contraction of the grid, a smaller disturbance set,
        the computed tube shape)."""
        lam, margin = float(cand["contraction"]), float(cand["margin"])
        cond = ("H b <= 1 and b >= H^j b + h_W(V) for every vertex j" if
                self.terminal_set == "rpi" else
                "max_j ||H^j||_inf gamma + h_W(V_i) <= gamma, gamma = 1 / ||H||_inf")
        too = (f"{1.0 / margin:.3g} times too large" if margin > 0 else
               "no disturbance at all is admitted")
        sugg: dict[str, Any] = {"disturbance_scale": _round_down(margin)}
        ways = [f"a disturbance_set at most {_round_down(margin):.3g} times as large"]
        if not searched:
            others = []
            for lam2 in CONTRACTION_GRID:
                if abs(lam2 - lam) < 1e-12:
                    continue
                try:
                    c2 = self.design(lam2, V_user)
                except (ValueError, InfeasibleProblemError, ConvergenceError):
                    continue
                others.append(c2)
            ok = [c for c in others if c["margin"] >= 1.0]
            if ok:
                pick = max(ok, key=lambda c: c["margin"])
                sugg["contraction"] = pick["contraction"]
                ways.insert(0, f"contraction={pick['contraction']:g} (admits the "
                               f"disturbance scaled by up to {pick['margin']:.3g}; omit "
                               "contraction to let the design choose)")
            if V_user is not None:
                try:
                    c3 = self.design(lam, None)
                except (ValueError, InfeasibleProblemError, ConvergenceError):
                    c3 = None
                if c3 is not None and c3["margin"] >= 1.0:
                    sugg["tube_shape"] = None
                    ways.append("tube_shape=None (the maximal lambda-contractive polytope)")
        what = (f"no contraction in {CONTRACTION_GRID} admits it; the largest disturbance "
                f"scale reached is {_round_down(margin):.3g}, at contraction={lam:g}"
                if searched else
                f"at contraction={lam:g} the terminal tube admits the disturbance set "
                f"scaled by at most {_round_down(margin):.3g}")
        return TubeDesignError(
            f"disturbance_set too large ({too}): the terminal tube sizes b need {cond}; "
            f"{what}. Ways out: " + "; or ".join(ways),
            quantity="disturbance scale admitted by the terminal tube", shortfall=margin,
            suggestions=sugg)


def _round_down(x: float, digits: int = 3) -> float:
    """``x`` rounded down to ``digits`` significant decimals (a scale that still works)."""
    if not np.isfinite(x) or x <= 0:
        return 0.0
    f = 10.0 ** (digits - 1 - int(np.floor(np.log10(x))))
    return float(np.floor(x * f + 1e-9) / f)


@dataclass(frozen=True)
class TubeMPCProblem:
    """Problem data of the tube MPCs of Ch.3 and the offline design (Sec. 3.4).

    Parameters
    ----------
    system
        :class:`~ampc.models.LinearParametricSystem` (3.1).
    F, G
        Mixed constraints (3.2) ``F x + G u <= 1``, shapes ``(n_c, n_x)``, ``(n_c, n_u)``.
        The set need not be bounded in ``x``. Optional when the constraints are given
        as ``state_constraints`` / ``input_constraints`` / ``mixed`` (all given rows are
        stacked; ``design["FK"]`` and the attributes ``F``, ``G`` hold the result).
    theta_set
        ``Theta_0``: a :class:`~ampc.sets.Polytope` or an :class:`~ampc.sets.Ellipsoid`
        (its tangent polytope ``Pol(Theta_0)`` is used).
    Q, R
        Weights (``Q > 0``, ``R > 0``).
    N
        Horizon.
    K
        Prestabilising gain of (3.3); ``None``: designed by the LMI of
        :func:`ampc.lmi.robust_state_feedback` on the vertices of ``Pol(Theta_0)``. A given
        ``K`` must make ``phi(theta)`` quadratically stable on ``Pol(Theta_0)``.
    lmi_solver
        SDP solver of the LMIs (``K``, ``W_0`` and the online ``W_{k+1}`` of Lemma 3.2):
        one of :data:`ampc.lmi.LMI_SOLVERS` that is installed; ``None``: the current
        choice of :func:`ampc.lmi.set_lmi_solver` (Clarabel by default).
    disturbance_set
        Optional polytope ``W`` of ``x+ = A(theta) x + B(theta) u + w`` (an extension: its
        support ``h_W(V_i)`` is added to the tube recursion (3.15b)).
    contraction
        Contraction rate ``lambda`` of the tube shape, honoured when given. ``None``
        (default): chosen by the design search -- every rate of :data:`CONTRACTION_GRID`
        whose terminal tube admits the disturbance is scored by
        :data:`SEARCH_CRITERION` (the area/volume of the inner estimate of problem P's
        feasible region at ``k = 0``) and the best kept; with a user ``tube_shape`` the
        rate that ``V`` reaches is taken. ``design["contraction"]`` holds the rate used,
        ``design["search"]`` one row per rate tried (``contraction``, ``n_v``,
        ``disturbance_margin``, ``region``, ``reason``) and ``design["criterion"]`` the
        criterion.
    terminal_steps
        ``M``, tube steps with ``v = 0`` before the terminal tube set (default 0; ``None``:
        ``M_0`` of Proposition 3.2 as printed). Any ``M >= 0`` keeps the guarantees.
    n_directions
        Directions of ``Pol(.)`` for an ellipsoidal ``Theta_0``.
    tube_shape
        ``None`` (default): ``V`` of the maximal lambda-contractive polytope
        (:func:`tube_shape`). Otherwise a user-given ``V`` (``n_v x n_x``), e.g. a box or a
        low-complexity ``[T; -T]`` for high state dimensions, checked by
        :func:`check_tube_shape` (refused unless ``{e : V e <= 1}`` is bounded and
        ``contraction``-contractive for every ``phi(theta^j)``).
    state_constraints, input_constraints
        As the other controllers take them (:class:`~ampc.sets.Polytope`, a pair
        ``(H, h)``, or a box with ``.lower``/``.upper``): the rows ``H z <= h`` become
        rows of (3.2), scaled to ``(H / h) z <= 1`` (:func:`mixed_constraint_rows`).
    mixed
        Optional pair ``(F, G)`` of extra rows already in the form (3.2).
    terminal_set
        ``"rpi"`` (default): the last tube cross-section lies in a terminal tube
        ``{x : V x <= b}`` with sizes ``b`` free in the robust positively invariant set
        ``B = {b : H b <= 1, b >= H^j b + h_W(V)}`` of the tube dynamics under ``K``
        (:mod:`ampc.control.tube.qp`); ``"level"``: the single homothetic level
        ``{V x <= gamma 1}``, ``gamma = 1 / ||H||_inf`` (``B``'s member ``gamma 1``; the
        study ``ch3-linear`` uses it). ``design["disturbance_margin"]`` is the largest
        scale of ``W`` the terminal tube admits (:func:`disturbance_margin`; ``inf``
        without a disturbance).

    Raises
    ------
    ValueError
        Shapes, non-finite data, an empty constraint set, ``K`` not stabilising.
    ProblemTooLargeError
        When the Lemma 3.2 SDP (:func:`tube_problem_size`) would need more memory than
        :func:`ampc._problem_size.max_problem_memory`; checked before any design step.
    TubeDesignError
        (a ``ValueError``) no design for the data: the terminal tube does not admit the
        disturbance, or a user ``tube_shape`` is not ``contraction``-contractive. The
        message and ``suggestions`` name a ``contraction`` that works (one of
        :data:`CONTRACTION_GRID`, when one does), the largest disturbance scale that
        works, and ``tube_shape=None`` when the computed shape would work.
    """

    system: Any
    F: Any = None
    G: Any = None
    theta_set: Any = None
    Q: Any = None
    R: Any = None
    N: int = 10
    K: Any = None
    disturbance_set: Any = None
    contraction: float | None = None
    terminal_steps: int | None = 0
    n_directions: int | None = None
    tube_shape: Any = None
    terminal_set: str = "rpi"
    state_constraints: Any = None
    input_constraints: Any = None
    mixed: Any = None
    lmi_solver: str | None = None
    design: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        s = self.system
        if not (hasattr(s, "A0") and hasattr(s, "vertex_matrices")):
            raise TypeError(
                f"system must be a LinearParametricSystem, got {type(s).__name__}; a "
                "python-control model or (A, B) matrices with their uncertain parts become one "
                "with ampc.models.linear_system(model, dt, B_list=[...])")
        n, m, p = s.n_x, s.n_u, s.n_theta
        if p == 0:
            raise ValueError("system has no uncertain parameters (n_theta = 0); a tube MPC "
                             "needs A_list/B_list (ampc.models.linear_system(model, dt, "
                             "B_list=[...]))")
        for name in ("theta_set", "Q", "R"):
            if getattr(self, name) is None:
                raise TypeError(f"TubeMPCProblem needs {name}")
        F, G = mixed_constraint_rows(n, m, F=self.F, G=self.G,
                                     state_constraints=self.state_constraints,
                                     input_constraints=self.input_constraints,
                                     mixed=self.mixed)
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "G", G)
        Q = as_spd("Q", self.Q, n)
        R = as_spd("R", self.R, m)
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "N", as_int("N", self.N))
        lam = (None if self.contraction is None
               else as_scalar("contraction", self.contraction, positive=True))
        if lam is not None and lam >= 1.0:
            raise ValueError(f"contraction must lie in (0, 1), got {lam}")
        if not isinstance(self.theta_set, Polytope | Ellipsoid):
            raise TypeError("theta_set must be a Polytope or an Ellipsoid")
        if self.theta_set.dim != p:
            raise ValueError(f"theta_set has dimension {self.theta_set.dim}, expected {p}")
        T0 = parameter_polytope(self.theta_set, self.n_directions)
        if T0.is_empty:
            raise EmptySetError("theta_set is empty")
        if not T0.is_bounded:
            raise ValueError("theta_set must be bounded")
        verts = np.asarray(T0.vertices)
        check_problem_size(tube_problem_size(n, m, self.N, verts.shape[0],
                                             design_gain=self.K is None))
        A_v, B_v = s.vertex_matrices(verts)
        centre = T0.chebyshev_center()[0]
        with using_lmi_solver(self.lmi_solver):  # (validates the name)
            if self.K is None:
                try:
                    K = robust_state_feedback(list(zip(A_v, B_v, strict=True)), Q, R).K
                except InfeasibleProblemError as exc:
                    scale = _largest_stabilised_scale(s, verts, centre, Q, R, None)
                    raise TubeDesignError(
                        "no quadratically stabilising gain K on Pol(Theta_0) (the robust "
                        f"LMI of (3.3) failed: {str(exc).splitlines()[0]}); "
                        + _scale_advice(scale), quantity="parameter set scale with a gain K",
                        shortfall=scale, suggestions={"theta_set_scale": scale}) from exc
            else:
                K = as_matrix("K", np.asarray(self.K, dtype=float).reshape(m, n)
                              if np.size(self.K) == m * n else self.K, (m, n))
            phis = [A + B @ K for A, B in zip(A_v, B_v, strict=True)]
            stable = _quadratically_stable(phis)
            if not stable:
                scale = _largest_stabilised_scale(s, verts, centre, Q, R, K)
        if not stable:
            raise TubeDesignError(
                "K does not make A(theta) + B(theta) K quadratically stable on Pol(Theta_0) "
                "(required below eq. (3.3)); give K=None (designed by the LMI), or "
                + _scale_advice(scale), quantity="parameter set scale with this K",
                shortfall=scale, suggestions={"K": None, "theta_set_scale": scale})
        object.__setattr__(self, "K", K)
        W = self.disturbance_set
        if W is not None:
            if not isinstance(W, Polytope):
                raise TypeError("disturbance_set must be a Polytope or None")
            if W.dim != n:
                raise ValueError(f"disturbance_set has dimension {W.dim}, expected {n}")
            if W.is_empty or not W.is_bounded or not W.contains(np.zeros(n)):
                raise ValueError("disturbance_set must be bounded and contain the origin")
        FK = F + G @ K
        if self.terminal_set not in TERMINAL_SETS:
            raise ValueError(f"terminal_set must be one of {TERMINAL_SETS}, "
                             f"got {self.terminal_set!r}")
        theta_hat0 = np.asarray(
            self.theta_set.center if isinstance(self.theta_set, Ellipsoid)
            else T0.chebyshev_center()[0], dtype=float)
        if self.terminal_steps is not None:
            as_int("terminal_steps", self.terminal_steps, minimum=0)
        ctx = _DesignContext(system=s, K=K, G=G, FK=FK, phis=phis, verts=verts, W=W,
                             terminal_set=self.terminal_set, N=self.N,
                             M=int(self.terminal_steps or 0), theta_hat0=theta_hat0)
        V_user = self.tube_shape
        if lam is not None:
            try:
                cand = ctx.design(lam, V_user)
            except TubeDesignError:
                raise
            except (ValueError, ConvergenceError) as exc:
                raise ctx.shape_error(lam, exc) from exc
            if cand["margin"] < 1.0:
                raise ctx.disturbance_error(cand, V_user)
            search: tuple[dict[str, Any], ...] = ()
        elif V_user is not None:
            Vm = check_tube_shape(V_user, phis, 1.0 - 1e-9)
            rate, _ = shape_rate(Vm, phis)
            cand = ctx.design(max(rate, 1e-6), Vm)
            if cand["margin"] < 1.0:
                raise ctx.disturbance_error(cand, V_user)
            search = ()
        else:
            cand, search = ctx.search()
        V = cand["V"]
        object.__setattr__(self, "tube_shape", None if self.tube_shape is None else V)
        H, aff, Hj0, w_bar = cand["H"], cand["affine"], cand["Hj0"], cand["w_bar"]
        gamma_box, rate = cand["gamma_box"], cand["rate"]
        Qbar = augmented_stage_cost(Q, R, K, self.N)
        design = _Design(self.design)
        design.update(
            Theta0=T0, vertices0=verts, phis0=phis, FK=FK, V=V, H=H, affine=aff, Hj0=Hj0,
            w_bar=w_bar, theta_hat0=theta_hat0, gamma_box=gamma_box,
            rate=rate, Qbar=Qbar, terminal_set=self.terminal_set,
            contraction=float(cand["contraction"]),
            disturbance_margin=float(cand["margin"]),
            homothetic_margin=float(cand["margin_homothetic"]), search=search,
            criterion=SEARCH_CRITERION if search else None, design_context=ctx,
        )
        design.problem = self
        object.__setattr__(self, "design", design)
        if self.terminal_steps is None:
            prop = design["prop32"]
            design["M"] = prop.M if prop is not None else 0
        else:
            design["M"] = int(self.terminal_steps)
        design["W0"] = cost_matrix(self, verts)

    def printed_terminal_data(self) -> dict[str, Any]:
        """``Z_0``, ``D_0`` (3.20a) and Proposition 3.2 as printed (``prop32``, ``None`` when
        (3.18) has no solution) -- computed on first access of ``design["Z0"]``,
        ``design["D0"]`` or ``design["prop32"]``: the QP does not use them (unless
        ``terminal_steps=None``), and the maximal RPI set is expensive in high dimensions."""
        d = self.design
        s = self.system
        phi_hat0 = s.A(d["theta_hat0"]) + s.B(d["theta_hat0"]) @ self.K
        Z0 = rpi_set(d["phis0"], d["FK"], W=self.disturbance_set)
        D0 = nonnegative_multipliers(d["V"], tube_shape_matrix(Z0))
        try:
            prop = proposition_3_2(Z0, d["V"], d["H"], d["Hj0"], d["phis0"], phi_hat0,
                                   d["FK"])
        except InfeasibleProblemError as exc:
            log.warning("Proposition 3.2: %s", exc)
            prop = None
        return {"Z0": Z0, "D0": D0, "prop32": prop}

    # convenient read-only views of the design
    @property
    def n_x(self) -> int:
        """State dimension n_x of the system (3.1)."""
        return int(self.system.n_x)

    @property
    def n_u(self) -> int:
        """Input dimension n_u of the system (3.1)."""
        return int(self.system.n_u)

    @property
    def n_theta(self) -> int:
        """Number of uncertain parameters (the length of theta) of the system (3.1)."""
        return int(self.system.n_theta)

    @property
    def V(self) -> np.ndarray:
        """Tube shape matrix ``V`` (``n_v x n_x``)."""
        return self.design["V"]

    @property
    def Qbar(self) -> np.ndarray:
        """``Qbar`` of (3.21)."""
        return self.design["Qbar"]

    @property
    def Theta0(self) -> Polytope:
        """``Pol(Theta_0)``."""
        return self.design["Theta0"]

    @property
    def M(self) -> int:
        """Number of terminal tube steps ``M``."""
        return int(self.design["M"])

    def multipliers(self, vertices: np.ndarray) -> list[np.ndarray]:
        """``H^j`` at the given parameter vertices (affine multiplier, or vertex LPs)."""
        aff = self.design["affine"]
        s = self.system
        if aff is not None:
            return [aff(t) for t in vertices]
        return [nonnegative_multipliers(self.V, self.V @ (s.A(t) + s.B(t) @ self.K))
                for t in vertices]
