"""Experiment ``ch6-agv``: AGV trajectory tracking by ALMPC and RMPC (Sec. 6.5, Table 6.1).

Data of Sec. 6.5: ``|v| <= 0.6``, ``|omega| <= pi/8``, the lemniscate
``x_s = sin(0.05 t)``, ``y_s = sin(0.1 t)``, ``delta = 0.1``, ``||d|| <= 0.004`` with
``d_theta = 0``, ``R0 = {|r - 0.7| <= 0.25}``, ``r* = 0.47``, ``r_hat(0) = 0.7``,
``sigma_hat(0) = 0.25``, ``T = 5``, ``Q = 0.02 I``, ``R = 0.1 I``, ``P = 0.4656 I``,
``K = -0.4449 I``, ``xi_u = 1``, ``epsilon = 0.0996``, ``xi_x = 2.0823``,
``xi_e = 0.0346``, ``xi_alpha = 1.0457``, ``eta(0) = [0.2, -0.2, pi/2]``.

Choices where the thesis is silent (documented in ``docs/reproduction.md``):

* ``M = 1300`` steps (130 s, about one period of the lemniscate) for the main run: the
  table is self-consistent (``J_p = M (0.02 MSE_x + 0.1 MSE_u)``) only for ``M ~ 1300``;
  the quick run has ``M = 200``.
* The disturbance is uniform in the disc ``||d_p|| <= 0.004`` (parameter
  ``disturbance``: ``"uniform_disc"``, ``"boundary"`` = worst-case magnitude, ``"none"``).
* ``J_p``, ``MSE_u`` use the true input error ``u_e`` of (6.8) with ``r*`` (the error
  the vehicle really makes); ``V_bar`` is the sum of the optimal costs ``V_T(p_e(i))``
  (the printed ``V_T(V_T(.))`` is a typo).
* The RMPC reports ``r_hat_final = r0_bar`` and ``sigma_final = sigma_check`` (what it
  uses; it does not estimate).

Run parameters (``RunSpec.parameters``, declared and checked by :class:`AGVParameters`):
``r_star``, ``disturbance``, ``M``, ``solver``.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from ampc.control.almpc import ALMPC, RMPC, SOLVERS, ALMPCConfig, robustness_bounds
from ampc.control.almpc_design import (
    Lemma62Data,
    RobustnessTuning,
    Theorem61Data,
    check_terminal_ingredients,
    choose_robustness_parameters,
    feasibility_conditions,
    terminal_ingredients,
)
from ampc.estimation.deadzone_rls import DeadZoneRLS
from ampc.experiments.registry import (
    Claim,
    Experiment,
    ExperimentOutput,
    ExperimentParameters,
    RunSpec,
    parameter,
    register,
)
from ampc.models.agv import (
    DISTURBANCE_KINDS,
    AGVPlant,
    agv_regression,
    input_error,
    lemniscate_reference,
    position_error,
)
from ampc.sets.polytope import Polytope
from ampc.sim import ConstraintSpec, Premises, UniformBall, simulate
from ampc.sim.result import SimulationResult

__all__ = [
    "AGVParameters",
    "CONTROLLERS",
    "DEFAULTS",
    "EXPERIMENT",
    "METRICS",
    "THESIS",
    "closed_loop_metrics",
    "design_report",
    "run",
    "run_controller",
    "sample_parameters",
]

THESIS: dict[str, dict[str, float]] = {
    "ALMPC": {"J_p": 0.3066, "MSE_x": 0.0045, "MSE_u": 0.0015, "V_bar": 2.86},
    "RMPC": {"J_p": 0.4520, "MSE_x": 0.0068, "MSE_u": 0.0021, "V_bar": 4.29},
}
CONTROLLERS = ("ALMPC", "RMPC")
METRICS = ("J_p", "MSE_x", "MSE_u", "V_bar", "r_hat_final", "sigma_final", "slack_steps", "M")

#: The data of Sec. 6.5 and the run lengths.
DEFAULTS: dict[str, Any] = {
    "r_star": 0.47,
    "r_nominal": 0.7,
    "r_radius": 0.25,
    "sigma0": 0.25,
    "d_max": 0.004,
    "disturbance": "uniform_disc",
    "M": 1300,
    "M_quick": 200,
    "x0": (0.2, -0.2, math.pi / 2),
    "solver": "sqp",
}


def _config(solver: str = "sqp") -> ALMPCConfig:
    """The ALMPC/RMPC data of Sec. 6.5 (printed P, K, epsilon and tuning)."""
    return ALMPCConfig(solver=solver)


def sample_parameters(rng: np.random.Generator) -> dict[str, float]:
    """Campaign run parameters: ``r_star`` uniform in ``R0 = [0.45, 0.95]``."""
    lo = DEFAULTS["r_nominal"] - DEFAULTS["r_radius"]
    hi = DEFAULTS["r_nominal"] + DEFAULTS["r_radius"]
    return {"r_star": float(rng.uniform(lo, hi))}


def design_report() -> dict[str, Any]:
    """Offline design data: Lemma 6.2 by LMI, the printed values checked, (6.20) margins.

    Returns a JSON-ready dict with ``terminal_lmi`` (our ``P``, ``K``, ``epsilon``),
    ``terminal_printed_check`` (margins of (6.18) at the printed values),
    ``feasibility_printed`` (both sides and margins of (6.20a)-(6.20c) at the printed
    tuning), ``robustness_choice`` (:func:`choose_robustness_parameters`) and
    ``initial_robustness`` (``||p_e(0)||`` against the radius ``b_0`` of (6.15)).
    Computed once per process (the LMI is solved once); each call returns a copy.
    """
    return copy.deepcopy(_design_report())


@functools.lru_cache(maxsize=1)
def _design_report() -> dict[str, Any]:
    c = _config()
    ref = lemniscate_reference()
    r_min = DEFAULTS["r_nominal"] - DEFAULTS["r_radius"]
    r_max = DEFAULTS["r_nominal"] + DEFAULTS["r_radius"]
    v_s_max = ref.max_speed(DEFAULTS["M"] * c.dt)
    common = {"dt": c.dt, "v_max": c.v_max, "omega_max": c.omega_max, "r_min": r_min,
              "v_s_max": v_s_max, "xi_u": c.xi_u}
    lemma = Lemma62Data(c.Q, c.R, **common)
    ti = terminal_ingredients(lemma)
    chk = check_terminal_ingredients(lemma, c.P, c.K, c.epsilon)
    data = Theorem61Data(c.T, c.dt, c.v_max, c.omega_max, r_max, DEFAULTS["sigma0"],
                         DEFAULTS["d_max"], c.epsilon, c.P, c.Q, c.R, c.K)
    fc = feasibility_conditions(data, RobustnessTuning(c.xi_x, c.xi_e, c.xi_alpha))
    choice = choose_robustness_parameters(data)
    eta0 = np.asarray(DEFAULTS["x0"], dtype=float)
    pe0 = float(np.linalg.norm(position_error(eta0, ref.state(0.0))))
    b = robustness_bounds(c.T, 1.0 / c.xi_alpha, c.epsilon, c.xi_x)
    return {
        "v_s_max": v_s_max,
        "terminal_lmi": {
            "P": ti.P.tolist(), "K": ti.K.tolist(), "epsilon": ti.epsilon,
            "lmi_margin": ti.lmi_margin, "h_f": ti.h_f.tolist(),
        },
        "terminal_printed_check": {
            "decrease_margin_6_18b": chk.decrease_margin,
            "containment_margin_6_18a": chk.containment_margin,
            "epsilon_max": chk.epsilon_max,
        },
        "feasibility_printed": fc.as_dict(),
        "robustness_choice": {
            "xi_x": choice.xi_x, "xi_e": choice.xi_e, "xi_alpha": choice.xi_alpha,
            "unsatisfiable": list(choice.unsatisfiable),
            "delta_admissible": choice.delta_admissible,
            "explanation": choice.explanation,
            **{f"chosen_{k}": v for k, v in choice.conditions.as_dict().items()},
        },
        "initial_robustness": {"p_e0_norm": pe0, "b_0": float(b[0]), "b_T": float(b[-1])},
    }


def closed_loop_metrics(
    result: SimulationResult, reference: Any, r_star: float, Q: float = 0.02, R: float = 0.1
) -> dict[str, Any]:
    """Performance indexes of Sec. 6.5 and the error trajectories of one run.

    ``J_p = sum_{i=0}^{M} ||p_e(i)||_Q^2 + ||u_e(i)||_R^2``, ``MSE_x = sum ||p_e||^2 / M``,
    ``MSE_u = sum ||u_e||^2 / M`` (``u_e`` of (6.8) with ``r*``; ``M`` inputs exist, no
    ``u(M)``), ``V_bar = sum_i V_T(p_e(i))`` (optimal costs without the slack penalty).
    """
    X, U = result.state, result.input
    M = U.shape[0]
    t = np.arange(M + 1) * result.dt
    eta_s = reference.state(t)
    u_s = reference.input(t)
    pe = np.array([position_error(X[i], eta_s[i]) for i in range(M + 1)])
    ue = np.array([input_error(U[i], u_s[i], eta_s[i, 2] - X[i, 2], r_star) for i in range(M)])
    spe, sue = float(np.sum(pe**2)), float(np.sum(ue**2))
    return {
        "J_p": Q * spe + R * sue,
        "MSE_x": spe / M,
        "MSE_u": sue / M,
        "V_bar": float(np.nansum(result.cost)),
        "p_e": pe,
        "u_e": ue,
        "eta_s": eta_s,
    }


def run_controller(
    name: str,
    r_star: float,
    M: int,
    seed: int,
    disturbance: str = "uniform_disc",
    solver: str = "sqp",
    progress: bool = False,
) -> tuple[SimulationResult, dict[str, Any]]:
    """One closed loop of ``"ALMPC"`` or ``"RMPC"`` on the Sec. 6.5 data.

    Returns the :class:`SimulationResult` and :func:`closed_loop_metrics` plus
    ``r_hat``/``sigma`` histories (constant for RMPC) and ``slack_steps``.
    """
    if name not in CONTROLLERS:
        raise ValueError(f"name must be one of {CONTROLLERS}, got {name!r}")
    r = float(r_star)
    lo = DEFAULTS["r_nominal"] - DEFAULTS["r_radius"]
    hi = DEFAULTS["r_nominal"] + DEFAULTS["r_radius"]
    if not (lo <= r <= hi):
        raise ValueError(f"r_star must lie in R0 = [{lo}, {hi}], got {r_star}")
    if isinstance(M, bool) or not isinstance(M, int | np.integer) or M < 1:
        raise ValueError(f"M must be an integer >= 1, got {M!r}")
    cfg = _config(solver)
    ref = lemniscate_reference()
    plant = AGVPlant(r, dt=cfg.dt, disturbance_bound=DEFAULTS["d_max"], disturbance=disturbance)
    if name == "ALMPC":
        ctl: ALMPC = ALMPC(cfg, ref)
        est = DeadZoneRLS(
            DEFAULTS["r_nominal"], DEFAULTS["sigma0"], DEFAULTS["d_max"],
            functools.partial(agv_regression, dt=cfg.dt),
        )
    else:
        ctl, est = RMPC(cfg, ref), None
    box = Polytope.box([-cfg.v_max, -cfg.omega_max], [cfg.v_max, cfg.omega_max])
    # Assumption 6.1 for both controllers: r* in R0, ||d|| <= d_check with d = [d_x, d_y, 0]
    premises = Premises(parameter_set=Polytope.box([lo], [hi]),
                        disturbance_set=UniformBall(DEFAULTS["d_max"], 3))
    res = simulate(
        plant, ctl, np.asarray(DEFAULTS["x0"], dtype=float), int(M), estimator=est,
        constraints=ConstraintSpec(input=box), seed=seed, progress=progress,
        premises=premises,
    )
    m = closed_loop_metrics(res, ref, r)
    if est is not None:
        assert res.theta_hat is not None and res.set_size is not None  # simulate ran est
        m["r_hat"] = res.theta_hat[:, 0].copy()
        m["sigma"] = res.set_size.copy()
    else:
        m["r_hat"] = np.full(M + 1, cfg.r_nominal)
        m["sigma"] = np.full(M + 1, cfg.sigma_max)
    m["alpha"] = np.array([float(i.extra.get("alpha", np.nan)) for i in res.infos])
    m["slack_steps"] = int(res.audit.slack_steps)
    return res, m


@dataclass(frozen=True)
class AGVParameters(ExperimentParameters):
    """What ``RunSpec.parameters`` may set: the true offset, the disturbance, M, the solver."""

    r_star: float = parameter(
        DEFAULTS["r_star"],
        ge=DEFAULTS["r_nominal"] - DEFAULTS["r_radius"],
        le=DEFAULTS["r_nominal"] + DEFAULTS["r_radius"],
        doc="true wheel offset r* [m], in the known set R0 = [0.45, 0.95] of Sec. 6.5",
    )
    disturbance: str = parameter(
        DEFAULTS["disturbance"], choices=DISTURBANCE_KINDS,
        doc="disturbance d_p: uniform in the disc ||d|| <= 0.004, its boundary, or none",
    )
    M: int | None = parameter(
        None, ge=1, le=1_000_000,
        doc=f"closed-loop steps (default {DEFAULTS['M']}; quick {DEFAULTS['M_quick']})",
    )
    solver: str = parameter(
        DEFAULTS["solver"], choices=SOLVERS,
        doc="NLP solver of (6.16): sqp (CasADi SQP + qrqp) or ipopt",
    )


#: The parameter names (the fields of AGVParameters).
PARAMETER_NAMES = AGVParameters.names()


def run(spec: RunSpec) -> ExperimentOutput:
    """Both controllers on the same plant data (same seed, same ``r*``)."""
    p = cast(AGVParameters, EXPERIMENT.resolve_parameters(spec.parameters))
    r_star = p.r_star
    M = p.M if p.M is not None else (DEFAULTS["M_quick"] if spec.quick else DEFAULTS["M"])
    dist = p.disturbance
    solver = p.solver
    results: dict[str, SimulationResult] = {}
    metrics: dict[str, dict[str, float | int]] = {}
    audit: dict[str, dict[str, int | None]] = {}
    traces: dict[str, dict[str, Any]] = {}
    for name in CONTROLLERS:
        res, m = run_controller(name, r_star, M, spec.seed, dist, solver, spec.progress)
        results[name] = res
        traces[name] = m
        metrics[name] = {
            "J_p": m["J_p"], "MSE_x": m["MSE_x"], "MSE_u": m["MSE_u"], "V_bar": m["V_bar"],
            "r_hat_final": float(m["r_hat"][-1]), "sigma_final": float(m["sigma"][-1]),
            "slack_steps": int(m["slack_steps"]), "M": int(M),  # counts stay integers
        }
        audit[name] = res.audit.as_dict()
    a, r = metrics["ALMPC"], metrics["RMPC"]
    details = {
        "r_star": r_star,
        "disturbance": dist,
        "design": design_report(),
        "advantage": {
            "J_p_reduction": 1.0 - a["J_p"] / r["J_p"],
            "MSE_x_reduction": 1.0 - a["MSE_x"] / r["MSE_x"],
            "thesis_J_p_reduction": 1.0 - THESIS["ALMPC"]["J_p"] / THESIS["RMPC"]["J_p"],
            "thesis_MSE_x_reduction": 1.0 - THESIS["ALMPC"]["MSE_x"] / THESIS["RMPC"]["MSE_x"],
        },
    }
    extra = {"r_star": r_star, "disturbance": dist, "traces": traces}
    return ExperimentOutput(
        results=results, metrics=metrics, audit=audit, extra=extra, details=details
    )


# --------------------------------------------------------------------------- figures
_STYLE: dict[str, dict[str, Any]]
_STYLE = {"ALMPC": {"color": "tab:blue", "ls": "-"}, "RMPC": {"color": "tab:red", "ls": "-."}}


def _save(fig: Any, path: Path) -> str:
    from ampc.plots import save_figure  # plots is above experiments; import when drawing

    save_figure(fig, path)
    return path.name


def figures(output: ExperimentOutput, out_dir: Path) -> list[str]:
    """Figures 6.2-6.6 as PNG files in ``out_dir``; returns the file names."""
    from matplotlib.figure import Figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    traces: Mapping[str, Mapping[str, Any]] = output.extra["traces"]
    names: list[str] = []
    cfg = _config()
    first = next(iter(traces.values()))

    fig = Figure(figsize=(6, 5))
    ax = fig.add_subplot()
    ax.plot(first["eta_s"][:, 0], first["eta_s"][:, 1], "k--", lw=1, label="reference")
    for n, res in output.results.items():
        ax.plot(res.state[:, 0], res.state[:, 1], label=n, **_STYLE.get(n, {}))
    ax.set(xlabel="x [m]", ylabel="y [m]", title="Fig. 6.2: head-point paths")
    ax.axis("equal")
    ax.legend()
    names.append(_save(fig, out / "fig6_2_paths.png"))

    fig = Figure(figsize=(7, 5))
    axs = fig.subplots(2, 1, sharex=True)
    for n, res in output.results.items():
        t = res.time[:-1]
        axs[0].plot(t, res.input[:, 0], label=n, **_STYLE.get(n, {}))
        axs[1].plot(t, res.input[:, 1], label=n, **_STYLE.get(n, {}))
    for ax, b, lab in ((axs[0], cfg.v_max, "v [m/s]"), (axs[1], cfg.omega_max, "omega [rad/s]")):
        ax.axhline(b, color="k", lw=0.8, ls=":")
        ax.axhline(-b, color="k", lw=0.8, ls=":")
        ax.set_ylabel(lab)
    axs[0].legend()
    axs[0].set_title("Fig. 6.3: control inputs and bounds")
    axs[1].set_xlabel("t [s]")
    names.append(_save(fig, out / "fig6_3_inputs.png"))

    fig = Figure(figsize=(7, 5))
    axs = fig.subplots(2, 1, sharex=True)
    for n, tr in traces.items():
        res = output.results[n]
        axs[0].plot(res.time, np.linalg.norm(tr["p_e"], axis=1), label=n, **_STYLE.get(n, {}))
        axs[1].plot(res.time[:-1], np.linalg.norm(tr["u_e"], axis=1), label=n,
                    **_STYLE.get(n, {}))
    axs[0].set_ylabel("||p_e|| [m]")
    axs[1].set_ylabel("||u_e||")
    axs[1].set_xlabel("t [s]")
    axs[0].legend()
    axs[0].set_title("Fig. 6.4: tracking and input errors")
    names.append(_save(fig, out / "fig6_4_errors.png"))

    fig = Figure(figsize=(6, 5))
    ax = fig.add_subplot()
    for n, tr in traces.items():
        ax.plot(tr["p_e"][:, 0], tr["p_e"][:, 1], label=n, **_STYLE.get(n, {}))
    ax.set(xlabel="x_e [m]", ylabel="y_e [m]", title="Fig. 6.5: tracking-error trajectories")
    ax.legend()
    names.append(_save(fig, out / "fig6_5_error_plane.png"))

    if "ALMPC" in traces:
        tr = traces["ALMPC"]
        t = output.results["ALMPC"].time
        fig = Figure(figsize=(7, 5))
        axs = fig.subplots(2, 1, sharex=True)
        axs[0].plot(t, tr["r_hat"], color="tab:blue", label="r_hat(k)")
        axs[0].fill_between(t, tr["r_hat"] - tr["sigma"], tr["r_hat"] + tr["sigma"],
                            color="tab:blue", alpha=0.2, label="r_hat +- sigma")
        axs[0].axhline(output.extra["r_star"], color="k", ls="--", label="r*")
        axs[0].set_ylabel("r [m]")
        axs[0].legend()
        axs[0].set_title("Fig. 6.6: parameter estimate and sigma(k)")
        axs[1].plot(t, tr["sigma"], color="tab:green")
        axs[1].set_ylabel("sigma(k) [m]")
        axs[1].set_xlabel("t [s]")
        names.append(_save(fig, out / "fig6_6_estimation.png"))
    return names


EXPERIMENT = register(
    Experiment(
        name="ch6-agv",
        title="AGV trajectory tracking: adaptive learning MPC vs robust MPC",
        thesis_reference="Section 6.5, Table 6.1, Figs. 6.2-6.6",
        thesis=THESIS,
        controllers=CONTROLLERS,
        metrics=METRICS,
        run=run,
        figures=figures,
        sample_parameters=sample_parameters,
        parameters=AGVParameters,
        claims=(
            Claim("J_p", better="ALMPC", baseline="RMPC", source="Table 6.1"),
            Claim("MSE_x", better="ALMPC", baseline="RMPC", source="Table 6.1"),
        ),
        difference_note=(
            "absolute values 3-9x below the printed ones; seven candidate causes checked, "
            "none explains it; the ALMPC/RMPC ratios keep the claimed direction"
        ),
        reproduction_section="Chapter 6 (Section 6.5, experiment `ch6-agv`)",
    )
)
