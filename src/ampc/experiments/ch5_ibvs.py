"""Experiments ``ch5-ibvs`` and ``ch5-ibvs-vision``: robust NMPC IBVS of a quadrotor (Sec. 5.4.1).

The data of Sec. 5.4.1 (:class:`~ampc.models.quadrotor.IBVSStudy`): ``m = 1.2``,
``g = 9.8``, ``I = diag(0.013, 0.013, 0.023)``, ``lambda = 2.8e-3``, pixel 1.4e-6, the
four target points, ``s_r = [0, 0, 1, 0]``, ``delta = 0.1``, ``T = 0.4``, ``Q = 100 I7``,
``R = 50 I4``, ``x_max``, ``u_max``, ``epsilon = 1.4702``, ``L = 1.06``,
``omega_bar = 0.015``. The loop: the quadrotor rigid body (5.1) under a bounded
acceleration disturbance, integrated by RK4 at 2 ms, the inner attitude/thrust loop at
``0.1 delta``, the camera and IMU measuring ``x = [s, v^v]`` every ``delta``, and the
dual-mode robust NMPC of Algorithm 5.1 (:class:`~ampc.control.LipschitzRobustNMPC`).
``ch5-ibvs`` measures ``s`` by exact projection; ``ch5-ibvs-vision`` from rendered
images through OpenCV (:mod:`ampc.models.vision`).

Choices where the thesis is silent (``docs/reproduction.md``, Chapter 5):

* the initial pose is the one consistent with the printed ``s(0)`` (``[-1, -0.6, -3]``,
  yaw ``-0.174``) and ``a* = 3.2144e-6`` is ``a`` at the desired pose (the printed
  ``3.572e-7`` is ``a`` at the initial depth); ``printed_pose=true`` runs from the printed pose;
* ``K`` is the LQR gain of the linearisation for ``(Q, R)``, ``P`` solves Remark 5.1's
  Lyapunov equation in its consistent form with ``kappa = 0.1``;
* the terminal constraint is softened with an exact l1 penalty (``rho = 1`` on the scaled
  constraint) and re-solved hard whenever the slack is positive (softened steps are those
  where the hard problem had no solution);
* run length 20 s (quick: 8 s); disturbance uniform in the ball ``||d|| <= omega_bar``
  redrawn every ``delta``;
* our addition: a real-image field-of-view constraint (:func:`visibility_constraint`)
  besides the virtual-image box ``|s| <= s_max``, which does not keep the target in the
  real image of a tilted camera;
* deterministic solver limits (SQP and QP iteration caps), a wall-time guard at
  ``delta`` (an audited declared fallback), the first solve done before the loop.

Run parameters (declared and checked by :class:`IBVSParameters`,
:class:`IBVSVisionParameters`): ``duration``, ``disturbance`` (``random``/``constant``/
``none``), ``solver`` (``sqp``/``ipopt``), ``kappa``, ``terminal_penalty``, ``initial_x``,
``initial_y``, ``initial_z``, ``initial_yaw``, ``printed_pose``, ``real_image_constraint``;
for the vision experiment also ``noise_std``, ``occlusion_start``, ``occlusion_end``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import casadi as ca
import numpy as np

from ampc.control.lipschitz_nmpc import (
    LipschitzNMPCConfig,
    LipschitzRobustNMPC,
    PathConstraint,
    TerminalIngredients,
    feasibility_conditions,
    linearise,
    lipschitz_constant_p,
    printed_lyapunov_solution,
    stability_condition,
    sup_p_norm_on_box,
    terminal_ingredients,
    terminal_level_bounds,
    tightening_radius,
)
from ampc.experiments.registry import (
    Claim,
    Experiment,
    ExperimentOutput,
    ExperimentParameters,
    ParameterError,
    RunSpec,
    parameter,
    register,
)
from ampc.models.quadrotor import (
    AccelerationDisturbance,
    IBVSStudy,
    QuadrotorIBVSPlant,
    depth_moment_reach,
    ibvs_dynamics,
    ibvs_rhs_bound,
    ibvs_state_jacobian,
    ibvs_study,
    real_image_visibility,
)
from ampc.models.vision import RenderSettings, VisionFrontEnd, render_image
from ampc.sets.polytope import Polytope
from ampc.sim import ConstraintSpec, simulate
from ampc.sim.result import SimulationResult

__all__ = [
    "CLAIMS",
    "CONTROLLERS",
    "DEFAULTS",
    "EXPERIMENT",
    "METRICS",
    "THESIS",
    "VISION_CLAIMS",
    "VISION_EXPERIMENT",
    "BoundClaim",
    "IBVSParameters",
    "IBVSVisionParameters",
    "build_controller",
    "design_report",
    "run",
    "run_ibvs",
    "run_vision",
    "sample_parameters",
]

#: What the thesis prints that our run reports too (Sec. 5.4.1).
THESIS: dict[str, dict[str, float]] = {
    "RNMPC": {"a_star": 3.572e-7, "s0_1": 0.881, "s0_2": 0.764, "s0_3": 3.0, "s0_4": 0.174}
}
CONTROLLERS = ("RNMPC",)
METRICS = (
    "final_position_error",
    "final_yaw_error",
    "s0",
    "s0_1",
    "s0_2",
    "s0_3",
    "s0_4",
    "a_star",
    "min_pixel_margin",
    "steps_to_terminal_region",
    "terminal_region_exits",
    "softened_steps",
)
DEFAULTS: dict[str, Any] = {
    "duration": 20.0,
    "duration_quick": 8.0,
    "disturbance": "random",
    "solver": "sqp",
    "kappa": 0.1,
    "terminal_penalty": 1.0,
}


@dataclass(frozen=True)
class IBVSParameters(ExperimentParameters):
    """What ``RunSpec.parameters`` may set for ``ch5-ibvs`` (Sec. 5.4.1)."""

    duration: float | None = parameter(
        None, gt=0.0, le=600.0,
        doc=f"run length [s] (default {DEFAULTS['duration']:g}; quick "
        f"{DEFAULTS['duration_quick']:g})",
    )
    disturbance: str = parameter(
        DEFAULTS["disturbance"], choices=AccelerationDisturbance.KINDS,
        doc="acceleration disturbance ||d|| <= omega_bar: random (redrawn every delta), "
        "constant (one direction at full bound) or none",
    )
    solver: str = parameter(
        DEFAULTS["solver"], choices=("sqp", "ipopt"),
        doc="NLP solver of the NMPC problem: sqp (CasADi SQP + qrqp) or ipopt",
    )
    kappa: float = parameter(
        DEFAULTS["kappa"], gt=0.0, le=10.0,
        doc="kappa of the Lyapunov equation of Remark 5.1 (terminal weight P)",
    )
    terminal_penalty: float = parameter(
        DEFAULTS["terminal_penalty"], ge=0.0, le=1e6,
        doc="exact l1 penalty rho of the softened terminal constraint (0: hard constraint)",
    )
    initial_x: float | None = parameter(
        None, ge=-10.0, le=10.0, doc="initial position x [m] (default: consistent with s(0))"
    )
    initial_y: float | None = parameter(
        None, ge=-10.0, le=10.0, doc="initial position y [m] (default: consistent with s(0))"
    )
    initial_z: float | None = parameter(
        None, ge=-20.0, lt=0.0,
        doc="initial position z [m], < 0: above the target plane (default -3)",
    )
    initial_yaw: float | None = parameter(
        None, ge=-math.pi, le=math.pi, doc="initial yaw [rad] (default -0.174)"
    )
    printed_pose: bool = parameter(
        False, doc="start from the pose printed in Sec. 5.4.1 (overrides initial_*)"
    )
    real_image_constraint: bool = parameter(
        True,
        doc="add the real-image field-of-view constraint (our addition; false: only the "
        "virtual-image box |s| <= s_max of the thesis)",
    )


@dataclass(frozen=True)
class IBVSVisionParameters(IBVSParameters):
    """``ch5-ibvs-vision``: those of :class:`IBVSParameters` and the camera's."""

    noise_std: float = parameter(
        RenderSettings.noise_std, ge=0.0, le=255.0,
        doc="standard deviation of the image noise [grey levels]",
    )
    occlusion_start: float | None = parameter(
        None, ge=0.0, doc="start of a target occlusion [s] (with occlusion_end)"
    )
    occlusion_end: float | None = parameter(
        None, ge=0.0, doc="end of the target occlusion [s]"
    )

    def check(self) -> None:
        """An occlusion interval must not end before it starts."""
        start = self.occlusion_start or 0.0
        end = self.occlusion_end or 0.0
        if (self.occlusion_start is not None or self.occlusion_end is not None) and end < start:
            raise ParameterError(
                f"parameter occlusion_end: expected a number >= occlusion_start ({start:g}), "
                f"got {end:g}"
            )


PARAMETER_NAMES = IBVSParameters.names()
VISION_PARAMETER_NAMES = IBVSVisionParameters.names()


@dataclass(frozen=True)
class BoundClaim(Claim):
    """An absolute claim of the thesis: ``better``'s ``metric`` is at most ``bound``.

    ``baseline`` is unused (Ch.5 has a single controller). :meth:`reduction` returns the
    metric's value (``None`` if missing); the verdict compares our value with ``bound``
    (the thesis prints no number for it, only the figure).
    """

    bound: float = 0.0
    words: str = ""

    def reduction(self, table: Mapping[str, Mapping[str, Any]]) -> float | None:
        """The value of ``table[better][metric]`` (``None`` if missing or not finite)."""
        try:
            v = float(table[self.better][self.metric])
        except (KeyError, TypeError, ValueError):
            return None
        return v if math.isfinite(v) else None

    def sentence(self, reduction: float | None) -> str:
        """``"RNMPC final_position_error <= 0.05 (the final position ...): 0.012"``."""
        value = "not available" if reduction is None else f"{reduction:.4g}"
        words = f" ({self.words})" if self.words else ""
        return f"{self.better} {self.metric} <= {self.bound:g}{words}: {value}"

    def verdict(self, ours: float | None, thesis: float | None, quick: bool) -> str:
        """Whether our value is within the bound (a quick run is shorter than the study)."""
        if quick:
            return "not comparable (quick run: shorter than the thesis's study)"
        if ours is None:
            return "not checked (a value is missing)"
        return "holds" if ours <= self.bound else "not reproduced (bound exceeded)"


def _claims(position: float, yaw: float, source: str) -> tuple[Claim, ...]:
    return (
        BoundClaim(
            "terminal_region_exits", better="RNMPC", baseline="RNMPC", source=source,
            bound=0.0, words="the image-moment error enters the terminal region and stays",
        ),
        BoundClaim(
            "final_position_error", better="RNMPC", baseline="RNMPC", source=source,
            bound=position, words="final position [m] from [0, 0, -1]",
        ),
        BoundClaim(
            "final_yaw_error", better="RNMPC", baseline="RNMPC", source=source,
            bound=yaw, words="final yaw error [rad]",
        ),
    )


#: Sec. 5.4.1: exact image moments; the vision loop of Sec. 5.4.2 is allowed more.
CLAIMS = _claims(0.05, 0.02, "Sec. 5.4.1, Figs. 5.3-5.4")
VISION_CLAIMS = _claims(0.1, 0.05, "Secs. 5.4.1-5.4.2, Figs. 5.3-5.6")
#: The pose printed in Sec. 5.4.1 (inconsistent with the printed s(0); see the docs).
PRINTED_POSE = ((1.0, -0.6, -3.0), -0.17)


# ------------------------------------------------------------------- offline design


def nominal_model(study: IBVSStudy) -> ca.Function:
    """The IBVS model (5.6) as a CasADi Function ``f(x, u)``."""
    x, u = ca.SX.sym("x", 7), ca.SX.sym("u", 4)
    return ca.Function("ibvs", [x, u], [ibvs_dynamics(x, u, study.desired_depth)])


def _boxes(study: IBVSStudy) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    xm, um = np.array(study.x_max), np.array(study.u_max)
    return (-xm, xm), (-um, um)


def _reference(study: IBVSStudy) -> tuple[np.ndarray, np.ndarray]:
    return np.array([*study.s_ref, 0.0, 0.0, 0.0]), np.zeros(4)


def ingredients(study: IBVSStudy, kappa: float) -> TerminalIngredients:
    """Remark 5.1 on the linearisation of (5.6) at ``(x_r, 0)``, LQR ``K``."""
    xr, ur = _reference(study)
    A, B = linearise(nominal_model(study), xr, ur)
    return terminal_ingredients(A, B, np.diag(study.Q), np.diag(study.R), kappa=kappa)


#: Largest angle between the camera's attitude and the one its input commands that the
#: real-image constraint allows for (inner-loop lag and velocity feedback; the plant logs
#: the realised angle, ``interval_attitude_deviation``).
ATTITUDE_MARGIN = 0.05


def target_radius(study: IBVSStudy) -> float:
    """Largest distance of a target point from the target's centroid (m)."""
    T = study.target_array
    return float(np.max(np.linalg.norm(T[:, :2] - T[:, :2].mean(axis=0), axis=1)))


def visibility_constraint(
    study: IBVSStudy, P: np.ndarray, attitude_margin: float = ATTITUDE_MARGIN
) -> PathConstraint:
    """The real-image field of view as a path constraint ``c(x, u) >= 0`` (our addition).

    :func:`~ampc.models.quadrotor.real_image_visibility` with the camera, the target's
    radius and ``attitude_margin``; its ``P``-norm Lipschitz constant in ``x`` is
    ``(1 + sin beta) zbar sqrt(lambda_max((P^-1)_{s1..s3}))`` (``c`` is ``(1 + sin
    beta) zbar``-Lipschitz in ``(s1, s2, s3)`` and ``max_{||e||_P <= 1} ||e_{1:3}|| =
    sqrt(lambda_max`` of that block of ``P^-1``)).
    """
    x, u = ca.SX.sym("x", 7), ca.SX.sym("u", 4)
    c = real_image_visibility(
        x,
        u,
        camera=study.camera,
        gravity=study.quadrotor.gravity,
        desired_depth=study.desired_depth,
        target_radius=target_radius(study),
        attitude_margin=attitude_margin,
    )
    block = np.linalg.inv(P)[:3, :3]
    G = (1 + math.sin(attitude_margin)) * study.desired_depth * math.sqrt(
        float(np.linalg.eigvalsh(block).max())
    )
    return PathConstraint(ca.Function("real_image", [x, u], [c]), G, "real_image")


def build_controller(
    study: IBVSStudy,
    *,
    solver: str = "sqp",
    kappa: float = 0.1,
    terminal_penalty: float | None = 1.0,
    certificate: bool = True,
    real_image: bool = True,
    **config: Any,
) -> tuple[LipschitzRobustNMPC, TerminalIngredients]:
    """The robust NMPC of Sec. 5.3 on the Sec. 5.4.1 data (problem built once).

    ``real_image=True`` adds the real-image field-of-view constraint
    (:func:`visibility_constraint`) to the virtual-image box of (5.9d).
    """
    ti = ingredients(study, kappa)
    xr, ur = _reference(study)
    xb, ub = _boxes(study)
    N = int(round(study.horizon / study.delta))
    if solver == "sqp":
        # exact Hessian without convexification: eigen-clipping the (indefinite, bilinear)
        # Lagrangian Hessian turns SQP's local convergence linear here (50 iterations from
        # the start state instead of 5); the QPs stay solvable along every run we made
        # (no failed solve in the tests' loops and campaign)
        config = {**config, "options": {"convexify_strategy": "none",
                                        **dict(config.get("options", {}))}}
        # SQP has no time cap: bound every decision by iterations. The soft solve takes
        # 2-10 SQP iterations in the campaign (cap 20); a hard problem needing more than 10
        # iterations from the soft solution counts as softened (a conservative count; the
        # rescued ones took 4-12). An infeasible hard problem makes its QPs infeasible and
        # qrqp's default 1000 active-set iterations per QP made such a re-solve take up to
        # 0.35 s; capped QPs (soft 50, hard 10: the inputs are unchanged to 1e-10 at the
        # benchmark's states) bound it to ~5 ms of CPU.
        for key, cap in (("max_iter", 20), ("hard_max_iter", 10), ("qp_max_iter", 50),
                         ("hard_qp_max_iter", 10)):
            config.setdefault(key, cap)
    # the one cold solve of the loop, at the hover state, before the loop starts
    config.setdefault("presolve", True)
    # wall-time guard at the sampling interval: an audited fallback, never a silent wait
    config.setdefault("deadline", study.delta)
    # sound certificate that the hard P is infeasible: s3 cannot reach Omega(eps) in T
    # (||e||_P >= |e3| / sqrt((P^-1)_33)); skips the hard re-solve where it holds
    d3 = math.sqrt(np.linalg.inv(ti.P)[2, 2])
    v_hi = float(xb[1][6])  # nodes j >= 1 satisfy |v_z| <= tightened bound <= v_max

    def depth_certificate(x: np.ndarray) -> bool:
        reach = depth_moment_reach(x[6], v_hi, study.delta, N, study.desired_depth)
        return abs(x[2] - xr[2]) - reach > study.epsilon * d3 * (1 + 1e-9)

    ctl = LipschitzRobustNMPC(
        nominal_model(study),
        x_r=xr,
        u_r=ur,
        x_bounds=xb,
        u_bounds=ub,
        Q=np.diag(study.Q),
        R=np.diag(study.R),
        P=ti.P,
        K=ti.K,
        epsilon=study.epsilon,
        L=study.lipschitz,
        omega_bar=study.omega_bar,
        delta=study.delta,
        horizon_steps=N,
        config=LipschitzNMPCConfig(solver=solver, terminal_penalty=terminal_penalty, **config),
        infeasibility_certificate=depth_certificate if certificate else None,
        path_constraint=visibility_constraint(study, ti.P) if real_image else None,
        name="RNMPC",
    )
    return ctl, ti


def _assumption_5_2_margin(study: IBVSStudy, ti: TerminalIngredients, n: int = 4000) -> float:
    """``max (d/dt l_f + l)`` over sampled points of ``Omega(eps)`` (<= 0: Assumption 5.2(3))."""
    rng = np.random.default_rng(0)
    xr, _ = _reference(study)
    Lc = np.linalg.cholesky(np.linalg.inv(ti.P))
    Q, R = np.diag(study.Q), np.diag(study.R)
    worst = -np.inf
    for _ in range(n):
        d = rng.normal(size=7)
        e = Lc @ (d / np.linalg.norm(d)) * study.epsilon * rng.uniform() ** (1 / 7)
        u = ti.K @ e
        f = ibvs_dynamics(xr + e, u, study.desired_depth)
        worst = max(worst, float(2 * e @ ti.P @ f + e @ Q @ e + u @ R @ u))
    return worst


def design_report(study: IBVSStudy | None = None, kappa: float = 0.1) -> dict[str, Any]:
    """Offline data: s(0), a*, Remark 5.1, Assumption 5.2, L, xi, (5.12a-c), (5.15).

    JSON-ready. ``conditions`` holds each side and the margin of (5.12a)-(5.12c) and (5.15)
    at the printed ``L, omega_bar, epsilon`` (and, under ``conditions_with_computed_L``, at
    the ``P``-norm Lipschitz constant of (5.6) over ``X x U``). The pose-independent part
    is computed once per design (cached); ``s0`` and the reachability of ``Omega(eps)``
    within ``T`` are evaluated at the study's initial pose.
    """
    study = study or ibvs_study()
    default = IBVSStudy()
    core = _design_core(
        dataclasses.replace(
            study, initial_position=default.initial_position, initial_yaw=default.initial_yaw
        ),
        float(kappa),
    )
    out = copy.deepcopy(core)
    xr, _ = _reference(study)
    P = np.array(core["remark_5_1"]["P"])
    xm = np.array(study.x_max)
    zb = study.desired_depth
    s0 = study.moments_at(np.array(study.initial_position), study.initial_yaw)
    s0_printed_pose = study.moments_at(np.array(PRINTED_POSE[0]), PRINTED_POSE[1])
    # Omega(eps) reachable within T from s(0)? ||e||_P >= |e_i| / sqrt((P^-1)_ii) and
    # |s3(T) - s3(0)| <= T v_max / zbar: a certificate that it is not.
    d3 = math.sqrt(np.linalg.inv(P)[2, 2])
    e3_min = max(0.0, abs(s0[2] - study.s_ref[2]) - study.horizon * xm[6] / zb)
    e0 = np.r_[s0, 0.0, 0.0, 0.0] - xr
    out["a_star"]["a_at_initial_depth"] = study.a_star * zb**2 / s0[2] ** 2
    out["s0"] = {
        "ours": s0.tolist(),
        "thesis": [0.881, 0.764, 3.0, 0.174],
        "pose_used": [*study.initial_position, study.initial_yaw],
        "at_printed_pose": s0_printed_pose.tolist(),
        "printed_pose": [*PRINTED_POSE[0], PRINTED_POSE[1]],
    }
    out["terminal_region_reachable_within_T"] = {
        "lower_bound_on_level_at_T": e3_min / d3,
        "epsilon": study.epsilon,
        "reachable": bool(e3_min / d3 <= study.epsilon),
        "initial_level": float(math.sqrt(e0 @ P @ e0)),
    }
    return out


@functools.lru_cache(maxsize=8)
def _design_core(study: IBVSStudy, kappa: float) -> dict[str, Any]:
    ti = ingredients(study, kappa)
    xr, ur = _reference(study)
    xb, ub = _boxes(study)
    P, Q = ti.P, np.diag(study.Q)
    zb = study.desired_depth
    xm, um = np.array(study.x_max), np.array(study.u_max)
    printed_P = printed_lyapunov_solution(ti.A_K, ti.Q_bar, ti.kappa)
    printed_eig = np.linalg.eigvalsh(0.5 * (printed_P + printed_P.T))
    L_P = lipschitz_constant_p([ibvs_state_jacobian(r, zb) for r in (-um[3], um[3])], P)
    L_2 = max(np.linalg.norm(ibvs_state_jacobian(r, zb), 2) for r in (-um[3], um[3]))
    xi = sup_p_norm_on_box(ibvs_rhs_bound(xm, um, zb), P)
    common: dict[str, Any] = {
        "P": P,
        "L": study.lipschitz,
        "delta": study.delta,
        "horizon": study.horizon,
        "omega_bar": study.omega_bar,
        "epsilon": study.epsilon,
    }
    fc = feasibility_conditions(Q_bar=ti.Q_bar, x_r=xr, x_bounds=xb, **common)
    sc = stability_condition(Q=Q, xi=xi, **common)
    common_L = {**common, "L": L_P}
    fcL = feasibility_conditions(Q_bar=ti.Q_bar, x_r=xr, x_bounds=xb, **common_L)
    scL = stability_condition(Q=Q, xi=xi, **common_L)
    lP = np.linalg.eigvalsh(P)
    # Theorem 5.2's radius; its ||sqrt(P_bar)|| has no definition in the text: P_bar := P
    eps_bar = math.sqrt(
        2
        * lP.max()
        * math.sqrt(lP.max())
        / np.linalg.eigvalsh(Q).min()
        * study.epsilon
        * study.omega_bar
    )
    return {
        "a_star": {"ours_desired_pose": study.a_star, "thesis": 3.572e-7},
        "remark_5_1": {
            "kappa": ti.kappa,
            "kappa_limit": ti.kappa_limit,
            "printed_form_max_eigenvalue": float(printed_eig.max()),
            "printed_form_has_pd_solution": bool(printed_eig.min() > 0),
            "consistent_form_P_eigenvalues": [float(lP.min()), float(lP.max())],
            "K": ti.K.tolist(),
            "P": P.tolist(),
        },
        "assumption_5_2": {
            **terminal_level_bounds(P, ti.K, xr, ur, xb, ub),
            "epsilon_printed": study.epsilon,
            "max_lf_dot_plus_l_on_Omega": _assumption_5_2_margin(study, ti),
        },
        "lipschitz": {
            "printed": study.lipschitz,
            "P_norm_over_XxU": L_P,
            "euclidean_over_XxU": float(L_2),
        },
        "xi_sup_f_P": xi,
        "epsilon_bar_theorem_5_2": eps_bar,
        "tightening_radius_T_plus_delta": float(
            tightening_radius(study.horizon + study.delta, study.omega_bar, study.lipschitz, P)
        ),
        "conditions": {**{k: v.as_dict() for k, v in fc.items()}, "5.15": sc.as_dict()},
        "conditions_with_computed_L": {
            **{k: v.as_dict() for k, v in fcL.items()},
            "5.15": scL.as_dict(),
        },
    }


# ------------------------------------------------------------------- the closed loop


def _study_from(params: IBVSParameters | Mapping[str, Any]) -> IBVSStudy:
    """The Sec. 5.4.1 study from the initial pose the parameters set (unset: the default)."""
    p = params if isinstance(params, IBVSParameters) else IBVSParameters.from_mapping(params)
    base = ibvs_study()
    if p.printed_pose:
        return ibvs_study(initial_position=PRINTED_POSE[0], initial_yaw=PRINTED_POSE[1])
    given = (p.initial_x, p.initial_y, p.initial_z)
    pos = tuple(b if v is None else v for v, b in zip(given, base.initial_position, strict=True))
    yaw = base.initial_yaw if p.initial_yaw is None else p.initial_yaw
    return ibvs_study(initial_position=pos, initial_yaw=yaw)


def sample_parameters(rng: np.random.Generator) -> dict[str, float]:
    """Campaign: initial pose around the Sec. 5.4.1 one with ``s(0)`` inside ``0.95 x_max``."""
    base = ibvs_study()
    xm = np.array(base.x_max)
    while True:
        p = {
            "initial_x": base.initial_position[0] + float(rng.uniform(-0.15, 0.15)),
            "initial_y": base.initial_position[1] + float(rng.uniform(-0.2, 0.2)),
            "initial_z": base.initial_position[2] + float(rng.uniform(-0.4, 0.6)),
            "initial_yaw": base.initial_yaw + float(rng.uniform(-0.2, 0.2)),
        }
        s0 = base.moments_at(
            np.array([p["initial_x"], p["initial_y"], p["initial_z"]]), p["initial_yaw"]
        )
        if np.all(np.abs(s0) <= 0.95 * xm[:4]):
            return p


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def run_ibvs(
    study: IBVSStudy,
    *,
    duration: float,
    seed: int,
    disturbance: str = "random",
    solver: str = "sqp",
    kappa: float = 0.1,
    terminal_penalty: float | None = 1.0,
    feature_source: Any = None,
    progress: bool = False,
    real_image: bool = True,
    **controller_config: Any,
) -> tuple[SimulationResult, QuadrotorIBVSPlant, LipschitzRobustNMPC, dict[str, Any]]:
    """One closed loop of Sec. 5.4.1; returns the result, the plant (its log), the
    controller and the metrics (:data:`METRICS` and more). ``real_image``: impose the
    real-image field-of-view constraint (:func:`visibility_constraint`);
    ``controller_config``: :class:`LipschitzNMPCConfig` fields (e.g. ``deadline=None``)."""
    if not (isinstance(duration, int | float) and duration >= study.delta):
        raise ValueError(f"duration must be >= delta = {study.delta}, got {duration!r}")
    steps = int(round(duration / study.delta))
    ctl, _ = build_controller(
        study, solver=solver, kappa=kappa, terminal_penalty=terminal_penalty,
        real_image=real_image, **controller_config,
    )
    plant = QuadrotorIBVSPlant(
        study,
        disturbance=AccelerationDisturbance(study.omega_bar, study.delta, disturbance),
        feature_source=feature_source,
        seed=seed,
    )
    xb, ub = _boxes(study)
    X_set, U_set = Polytope.box(*xb), Polytope.box(*ub)
    res = simulate(
        plant,
        ctl,
        plant.initial_measurement,
        steps,
        constraints=ConstraintSpec(state=X_set, input=U_set, tol=1e-6),
        seed=seed,
        progress=progress,
    )
    log = plant.log
    true_x = np.array(log.true_x)
    tol = 1e-6
    true_viol = int(np.sum(np.any(np.abs(true_x) > np.array(study.x_max) + tol, axis=1)))
    pos_f = np.array(log.full_state[-1][0:3])
    att = plant.attitudes()
    infos = res.infos
    mode = [i.extra.get("mode", "") for i in infos]
    nmpc_times = np.array([i.solve_time for i, m in zip(infos, mode, strict=True) if m == "nmpc"])
    levels = np.array([ctl.terminal_level(x) for x in res.state])
    entered = ctl.entered_at
    after = levels[entered:] if entered is not None else np.array([])
    # one-step deviation of the measured state from the nominal prediction (P-norm),
    # against the tightening radius (5.10) at tau = delta the theory allows for it
    dev = [
        float(
            np.sqrt(
                (d := res.state[k + 1] - np.asarray(ctl.F(res.state[k], res.input[k])[0]).ravel())
                @ ctl.P
                @ d
            )
        )
        for k in range(steps)
    ]
    s0 = res.state[0, :4]
    m: dict[str, Any] = {
        "final_position_error": float(np.linalg.norm(pos_f - np.array(study.desired_position))),
        "final_yaw_error": abs(_wrap(att[-1, 2] - study.desired_yaw)),
        "s0": s0.tolist(),
        **{f"s0_{i + 1}": float(s0[i]) for i in range(4)},
        "a_star": study.a_star,
        "min_pixel_margin": float(np.min(log.interval_min_margin)),
        "steps_to_terminal_region": float("nan") if entered is None else float(entered),
        "softened_steps": int(res.audit.slack_steps),
        "nmpc_steps": int(sum(1 for x in mode if x == "nmpc")),
        "certified_infeasible_steps": int(
            sum(bool(i.extra.get("certified_infeasible", False)) for i in infos)
        ),
        "terminal_law_steps": int(sum(1 for x in mode if x == "terminal")),
        "terminal_law_clipped_steps": int(sum(bool(i.extra.get("clipped", False)) for i in infos)),
        # steps after the first entry with the terminal level above epsilon; never
        # entering counts as one exit (the claim "enters and stays" fails)
        "terminal_region_exits": (
            float(np.sum(after > ctl.epsilon)) if after.size else 1.0
        ),
        "fraction_in_terminal_region_after_entry": (
            float(np.mean(after <= ctl.epsilon)) if after.size else float("nan")
        ),
        "max_terminal_level_after_entry": float(after.max()) if after.size else float("nan"),
        "final_terminal_level": float(levels[-1]),
        "true_state_violations": true_viol,
        "fov_violations": int(np.sum(np.array(log.interval_min_margin) < 0)),
        # the real-image constraint allows the camera ATTITUDE_MARGIN away from the
        # attitude its input commands; how far it really was (inner-loop lag, feedback)
        "max_attitude_deviation": float(np.nanmax(log.interval_attitude_deviation[1:]))
        if steps
        else float("nan"),
        "attitude_margin": ATTITUDE_MARGIN if real_image else float("nan"),
        "lost_target_events": len(log.lost_target_events),
        "max_one_step_deviation_P": float(np.max(dev)),
        "tightening_radius_delta": float(ctl.radii[1]),
        "median_nmpc_ms": float(np.median(nmpc_times) * 1e3) if nmpc_times.size else float("nan"),
        "p95_nmpc_ms": (
            float(np.percentile(nmpc_times, 95) * 1e3) if nmpc_times.size else float("nan")
        ),
        "solve_overruns": int(sum(bool(i.extra.get("overrun", False)) for i in infos)),
        # wall-time guard events (declared fallback / late hard re-solve discarded)
        "deadline_missed_steps": int(
            sum(bool(i.extra.get("deadline_missed", False)) for i in infos)
        ),
        "hard_late_steps": int(sum(bool(i.extra.get("hard_late", False)) for i in infos)),
        "max_nmpc_ms": float(np.max(nmpc_times) * 1e3) if nmpc_times.size else float("nan"),
        "steps": steps,
    }
    return res, plant, ctl, m


def _common(spec: RunSpec, experiment: Experiment) -> dict[str, Any]:
    p = cast(IBVSParameters, experiment.resolve_parameters(spec.parameters))
    quick_default = DEFAULTS["duration_quick" if spec.quick else "duration"]
    duration = float(quick_default if p.duration is None else p.duration)
    tp = p.terminal_penalty
    return {
        "study": _study_from(p),
        "duration": duration,
        "disturbance": p.disturbance,
        "solver": p.solver,
        "kappa": p.kappa,
        "terminal_penalty": tp if tp > 0 else None,
        "real_image": p.real_image_constraint,
        "params": p,
    }


def _output(
    res: SimulationResult,
    plant: QuadrotorIBVSPlant,
    ctl: LipschitzRobustNMPC,
    m: dict[str, Any],
    c: dict[str, Any],
    extra_details: dict[str, Any] | None = None,
) -> ExperimentOutput:
    audit = {
        **res.audit.as_dict(),
        "true_state_violations": int(m["true_state_violations"]),
        "fov_violations": int(m["fov_violations"]),
        "lost_target_events": int(m["lost_target_events"]),
        "deadline_missed_steps": int(m["deadline_missed_steps"]),
        "hard_late_steps": int(m["hard_late_steps"]),
    }
    design = design_report(c["study"], c["kappa"])
    details = {
        "conditions": design["conditions"],
        "design": design,
        "closed_loop": {k: v for k, v in m.items() if k not in METRICS},
        "solver": c["solver"],
        "disturbance": c["disturbance"],
        **(extra_details or {}),
    }
    log = plant.log
    extra = {
        "study": c["study"],
        "time": np.array(log.time),
        "pixels": plant.pixel_trajectory(),
        "positions": plant.positions(),
        "attitudes": plant.attitudes(),
        "desired_attitude": np.array(log.desired_attitude),
        "full_state": np.array(log.full_state),
        "attitude_deviation": np.array(log.interval_attitude_deviation),
        "true_x": np.array(log.true_x),
        "epsilon": ctl.epsilon,
        "entered_at": ctl.entered_at,
    }
    metrics = {k: m[k] for k in METRICS}
    return ExperimentOutput(
        results={"RNMPC": res},
        metrics={"RNMPC": metrics},
        audit={"RNMPC": audit},
        extra=extra,
        details=details,
        summary_extra={"conditions": design["conditions"]},
    )


def _closed_loop(
    spec: RunSpec, c: dict[str, Any], feature_source: VisionFrontEnd | None = None
) -> tuple[SimulationResult, QuadrotorIBVSPlant, LipschitzRobustNMPC, dict[str, Any]]:
    """:func:`run_ibvs` with the resolved settings ``c`` of :func:`_common`."""
    return run_ibvs(
        c["study"],
        duration=c["duration"],
        seed=spec.seed,
        disturbance=c["disturbance"],
        solver=c["solver"],
        kappa=c["kappa"],
        terminal_penalty=c["terminal_penalty"],
        feature_source=feature_source,
        progress=spec.progress,
        real_image=c["real_image"],
    )


def run(spec: RunSpec) -> ExperimentOutput:
    """``ch5-ibvs``: the closed loop on exact image moments."""
    c = _common(spec, EXPERIMENT)
    return _output(*_closed_loop(spec, c), c)


def run_vision(spec: RunSpec) -> ExperimentOutput:
    """``ch5-ibvs-vision``: the same loop, ``s`` from rendered images through OpenCV."""
    c = _common(spec, VISION_EXPERIMENT)
    p = cast(IBVSVisionParameters, c["params"])
    st = c["study"]
    settings = RenderSettings(noise_std=p.noise_std)
    occ: tuple[tuple[float, float], ...] = ()
    if p.occlusion_start is not None or p.occlusion_end is not None:
        occ = ((p.occlusion_start or 0.0, p.occlusion_end or 0.0),)
    fe = VisionFrontEnd(st.camera, st.a_star, settings=settings, occlusions=occ, seed=spec.seed)
    res, plant, ctl, m = _closed_loop(spec, c, feature_source=fe)
    errs = np.concatenate(
        [i["pixel_errors"] for i in plant.log.feature_info if "pixel_errors" in i]
        or [np.array([np.nan])]
    )
    meas, true = np.array(plant.log.measured_x), np.array(plant.log.true_x)
    vision: dict[str, Any] = {
        "feature_error_median_px": float(np.nanmedian(errs)),
        "feature_error_max_px": float(np.nanmax(errs)),
        "moment_error_max": [float(v) for v in np.max(np.abs(meas - true), axis=0)[:4]],
        "lost_target_events": [[float(t), r] for t, r in plant.log.lost_target_events],
        "occlusions": [list(o) for o in occ],
        "binning": settings.binning,
        "noise_std": settings.noise_std,
    }
    out = _output(res, plant, ctl, m, c, {"vision": vision})
    metrics = {
        **out.metrics["RNMPC"],
        "feature_error_median_px": vision["feature_error_median_px"],
        "feature_error_max_px": vision["feature_error_max_px"],
        "lost_target_events": float(m["lost_target_events"]),
    }
    return ExperimentOutput(
        results=out.results,
        metrics={"RNMPC": metrics},
        audit=out.audit,
        extra={**out.extra, "vision": vision},
        details=out.details,
        summary_extra=out.summary_extra,
    )


# --------------------------------------------------------------------------- figures


def _save(fig: Any, path: Path) -> str:
    from ampc.plots import save_figure  # plots is above experiments; import when drawing

    save_figure(fig, path)
    return path.name


def _desired_pixels(study: IBVSStudy) -> np.ndarray:
    from ampc.models.camera import camera_points, rotation_matrix

    pc = camera_points(
        study.target_array,
        np.array(study.desired_position),
        rotation_matrix(0.0, 0.0, study.desired_yaw),
    )
    return study.camera.to_pixels(study.camera.focal_length * pc[:, :2] / pc[:, 2:3])


def figures(output: ExperimentOutput, out_dir: Path) -> list[str]:
    """Figs. 5.3, 5.4 and the camera image at four instants, as PNG files."""
    from matplotlib.figure import Figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ex = output.extra
    st: IBVSStudy = ex["study"]
    cam = st.camera
    res = output.results["RNMPC"]
    t = ex["time"]
    pix = ex["pixels"]
    names: list[str] = []

    fig = Figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax.add_patch(
        __import__("matplotlib.patches", fromlist=["Rectangle"]).Rectangle(
            (0, 0), cam.width, cam.height, fill=False, color="k", lw=1
        )
    )
    for i in range(pix.shape[1]):
        ax.plot(pix[:, i, 0], pix[:, i, 1], color="tab:gray", lw=0.8)
    ax.plot(pix[0, :, 0], pix[0, :, 1], "o", mfc="none", color="tab:red", label="initial")
    ax.plot(pix[-1, :, 0], pix[-1, :, 1], "s", mfc="none", color="tab:red", label="final")
    d = _desired_pixels(st)
    ax.plot(d[:, 0], d[:, 1], "*", color="tab:blue", label="desired")
    ax.set(
        xlim=(-100, cam.width + 100),
        ylim=(cam.height + 100, -100),
        xlabel="u [px]",
        ylabel="n [px]",
        title="Fig. 5.3(a): target points in the real image plane",
    )
    ax.set_aspect("equal")
    ax.legend(loc="lower right")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    P = ex["positions"]
    ax3.plot(P[:, 0], P[:, 1], -P[:, 2], color="tab:blue", label="quadrotor")
    ax3.scatter(
        *st.target_array[:, :2].T, 0 * st.target_array[:, 0], color="k", s=10, label="target"
    )
    ax3.scatter([P[0, 0]], [P[0, 1]], [-P[0, 2]], color="tab:red", label="start")
    ax3.set(
        xlabel="x [m]",
        ylabel="y [m]",
        zlabel="height -z [m]",
        title="Fig. 5.3(b): path in the inertial frame",
    )
    ax3.legend()
    names.append(_save(fig, out / "fig5_3_image_plane_and_path.png"))

    fig = Figure(figsize=(12, 8))
    axs = fig.subplots(2, 2, sharex=True)
    X, U = res.state, res.input
    tt = res.time
    xm, um = st.x_max, st.u_max
    for i, lab in enumerate(("s1", "s2", "s3", "s4")):
        axs[0, 0].plot(tt, X[:, i], label=lab)
    axs[0, 0].set(title="Fig. 5.4(a): image moments s", ylabel="s")
    for i, lab in enumerate(("vx", "vy", "vz")):
        axs[0, 1].plot(tt, X[:, 4 + i], label=lab)
    axs[0, 1].axhline(xm[4], color="k", ls=":", lw=0.8)
    axs[0, 1].axhline(-xm[4], color="k", ls=":", lw=0.8)
    axs[0, 1].set(title="Fig. 5.4(b): velocities in the virtual frame", ylabel="m/s")
    for i, lab in enumerate(("h1", "h2", "h3", "psi_dot")):
        axs[1, 0].step(tt[:-1], U[:, i], where="post", label=lab)
    for b in set(um):
        axs[1, 0].axhline(b, color="k", ls=":", lw=0.6)
        axs[1, 0].axhline(-b, color="k", ls=":", lw=0.6)
    axs[1, 0].set(title="Fig. 5.4(c): inputs u", xlabel="t [s]")
    eta_d = ex["desired_attitude"]
    for i, lab in enumerate(("phi_d", "theta_d", "psi_d")):
        axs[1, 1].plot(t, eta_d[:, i], label=lab)
    axs[1, 1].set(title="Fig. 5.4(d): desired attitudes", xlabel="t [s]", ylabel="rad")
    for a in axs.ravel():
        a.legend(fontsize=7)
        if ex["entered_at"] is not None:
            a.axvline(ex["entered_at"] * st.delta, color="tab:green", lw=0.6, ls="--")
    names.append(_save(fig, out / "fig5_4_moments_velocities_inputs_attitudes.png"))

    full = ex["full_state"]
    K = full.shape[0] - 1
    picks = sorted({0, K // 8, K // 3, K})
    fig = Figure(figsize=(12, 3.4))
    axs = fig.subplots(1, len(picks))
    settings = RenderSettings()
    rng = np.random.default_rng(0)
    for a, k in zip(np.atleast_1d(axs), picks, strict=True):
        img = render_image(
            cam, st.target_array, full[k, 0:3], full[k, 6:15].reshape(3, 3), settings, rng
        )
        a.imshow(img, cmap="gray", vmin=0, vmax=255)
        a.set(title=f"t = {t[k]:.1f} s", xticks=[], yticks=[])
    fig.suptitle("Camera image (binned 1024 x 768) at four instants")
    names.append(_save(fig, out / "fig5_camera_images.png"))
    return names


EXPERIMENT = register(
    Experiment(
        name="ch5-ibvs",
        title="Robust NMPC image-based visual servoing of a quadrotor (exact image moments)",
        thesis_reference="Section 5.4.1, Figs. 5.3-5.4",
        thesis=THESIS,
        controllers=CONTROLLERS,
        metrics=METRICS,
        run=run,
        figures=figures,
        sample_parameters=sample_parameters,
        parameters=IBVSParameters,
        claims=CLAIMS,
        difference_note=(
            "a* = 3.572e-7 is the value at the starting depth (3 m); at the desired pose "
            "the printed geometry gives 3.214e-6, which the controller uses"
        ),
        reproduction_section="Chapter 5 (Section 5.4.1, experiments `ch5-ibvs`, `ch5-ibvs-vision`)",
    )
)

VISION_EXPERIMENT = register(
    Experiment(
        name="ch5-ibvs-vision",
        title="Robust NMPC IBVS of a quadrotor on rendered camera images (OpenCV features)",
        thesis_reference="Sections 5.4.1-5.4.2 (simulation with the experiment's vision chain)",
        thesis=THESIS,
        controllers=CONTROLLERS,
        metrics=(*METRICS, "feature_error_median_px", "feature_error_max_px", "lost_target_events"),
        run=run_vision,
        figures=figures,
        sample_parameters=sample_parameters,
        parameters=IBVSVisionParameters,
        claims=VISION_CLAIMS,
        difference_note=(
            "a* = 3.572e-7 is the value at the starting depth (3 m); at the desired pose "
            "the printed geometry gives 3.214e-6, which the controller uses"
        ),
        reproduction_section="Chapter 5 (Section 5.4.1, experiments `ch5-ibvs`, `ch5-ibvs-vision`)",
    )
)
