"""Experiment ``ch3-linear``: the tube MPCs of Chapter 3 on the system of Section 3.5.

Controllers (Table 3.1): ``Alg3.1`` (:class:`~ampc.control.AdaptiveElasticTubeMPC`),
``Remark3.4`` (the same with ``simplified=True``), ``RMPC1``
(:class:`~ampc.control.ElasticTubeMPC`, Fleming et al. 2015) and ``RMPC2``
(:class:`~ampc.control.HomotheticTubeMPC`, Lorenzen et al. 2019), on
:func:`ampc.models.ch3_linear_example` with ``x0 = [8, 8]``, ``theta* = [-0.2, 0.5]``,
``N = 10``, the printed ``K`` and the estimator data ``lambda = 0.5``,
``Gamma_0 = 0.15 I``, ``eps_x = eps_r = 0.001``
(:class:`~ampc.estimation.FilteredRLSEstimator`; with ``--set disturbance=0.05`` the
adaptive controllers take their set from :class:`~ampc.estimation.PolytopicSetMembership`
and the plant adds a seeded uniform ``w`` with ``||w||_inf <= 0.05``).

The run has three parts:

1. the closed loop of Sec. 3.5 (Figs. 3.1-3.4, Table 3.1: ``J_p`` is the index
   ``sum_{k=0}^{T_stp} (x'Qx + u'Ru) / T_stp`` with ``T_stp = steps``);
2. the feasible regions of the four controllers at ``k = 0`` and with what each has
   learned at the end of that run (inner estimates: hull of the exact boundary points on
   rays, :meth:`ampc.control.tube.TubeMPC.feasible_region`);
3. a campaign of ``campaign_runs`` seeded runs: ``theta*`` uniform in ``Theta_0``, ``x0`` at
   ``0.95`` of the boundary of the intersection of the four ``k = 0`` regions in a uniform
   random direction; total cost per controller (mean, spread) and the win rate of
   Alg. 3.1 against each other controller (ties count one half).

Data checks reported in ``details.json``: ``K x0`` against ``|u| <= 4``, ``M_0`` and
``gamma_0`` of Proposition 3.2 as printed with our ``V``, the lower bound of any
controller's ``J_p`` (finite-horizon unconstrained LQ with ``theta*`` known) and the
clairvoyant nominal MPC, and the ``T_stp`` that reconciles the printed ``J_p``.
Open choices are documented in ``docs/reproduction.md`` (Chapter 3).
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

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

__all__ = ["EXPERIMENT", "Ch3Parameters", "THESIS", "run", "warm_up"]

log = logging.getLogger(__name__)

CONTROLLERS = ("Alg3.1", "Remark3.4", "RMPC1", "RMPC2")
METRICS = ("J_p", "J_total", "T_stp", "M0", "gamma0", "roa_area_k0", "roa_area_final",
           "campaign_mean_cost", "campaign_cost_std", "campaign_win_rate")
#: Table 3.1 and the data of Sec. 3.5 (M_0, gamma_0 belong to Algorithm 3.1's design).
THESIS: dict[str, dict[str, float]] = {
    "Alg3.1": {"J_p": 9.2023, "M0": 3.0, "gamma0": 0.4266},
    "Remark3.4": {"J_p": 9.2524},
    "RMPC1": {"J_p": 9.2524},
    "RMPC2": {"J_p": 9.3747},
}

_HEAVY_MODULES = ("ampc.control", "ampc.estimation", "ampc.invariance", "ampc.lmi",
                  "ampc.models", "ampc.sets", "ampc.sim")


def warm_up() -> None:
    """Import the modules a run needs (campaign workers)."""
    for module in _HEAVY_MODULES:
        importlib.import_module(module)


#: Quick and full values of the parameters whose default depends on ``quick``.
_QUICK_FULL: dict[str, tuple[int, int]] = {
    "steps": (12, 30), "campaign_runs": (2, 50), "campaign_steps": (10, 30),
    "n_rays": (12, 64),
}


@dataclass(frozen=True)
class Ch3Parameters(ExperimentParameters):
    """What ``RunSpec.parameters`` may set (defaults: the data of Sec. 3.5).

    Every value is converted and checked (type, integer-ness, range) when the dataclass
    is built, so a bad ``--set`` is refused before any work; the ``None`` defaults are
    filled from ``quick`` by :meth:`resolved`.
    """

    disturbance: float = parameter(
        0.0, ge=0.0, le=0.1,
        doc="bound wbar of ||w||_inf of an additive uniform disturbance (0: none)",
    )
    steps: int | None = parameter(
        None, ge=1, le=100_000, doc="closed-loop steps, also T_stp of J_p (default 30; quick 12)",
    )
    campaign_runs: int | None = parameter(
        None, ge=0, le=100_000, doc="seeded runs of the campaign (default 50; quick 2; 0: none)",
    )
    campaign_steps: int | None = parameter(
        None, ge=1, le=100_000, doc="steps of each campaign run (default 30; quick 10)",
    )
    N: int = parameter(10, ge=1, doc="prediction horizon N")
    terminal_steps: int = parameter(
        0, ge=0, doc="M: tube steps with v = 0 before the terminal set",
    )
    contraction: float = parameter(
        0.9, gt=0.0, lt=1.0, doc="contraction rate of the tube shape V",
    )
    n_rays: int | None = parameter(
        None, ge=1, le=10_000, doc="rays of the feasible-region estimates (default 64; quick 12)",
    )
    theta_1: float = parameter(-0.2, doc="theta*(1) of part 1, with ||theta*|| <= 1")
    theta_2: float = parameter(0.5, doc="theta*(2) of part 1, with ||theta*|| <= 1")
    x0_1: float = parameter(8.0, doc="x0(1) of part 1")
    x0_2: float = parameter(8.0, doc="x0(2) of part 1")

    def check(self) -> None:
        """``theta*`` lies in ``Theta_0 = {||theta|| <= 1}`` (where it is known to be)."""
        norm = float(np.hypot(self.theta_1, self.theta_2))
        if norm > 1.0:
            raise ParameterError(
                f"parameters theta_1, theta_2: expected a point of the unit disc Theta_0, "
                f"got ({self.theta_1:g}, {self.theta_2:g}) of norm {norm:.4g}"
            )

    def resolved(self, quick: bool) -> Ch3Parameters:
        """The parameters with the quick/full defaults filled in."""
        fill = {k: qf[0] if quick else qf[1] for k, qf in _QUICK_FULL.items()
                if getattr(self, k) is None}
        return dataclasses.replace(self, **fill)


#: The parameter names (the fields of Ch3Parameters).
PARAMETER_NAMES = Ch3Parameters.names()


def _parameters(spec: RunSpec) -> Ch3Parameters:
    p = cast(Ch3Parameters, EXPERIMENT.resolve_parameters(spec.parameters))
    return p.resolved(spec.quick)


# --------------------------------------------------------------------------- design


def design(p: Ch3Parameters) -> dict[str, Any]:
    """Example data, the problem, the four controllers and the estimator factory."""
    from ampc.control import (
        AdaptiveElasticTubeMPC,
        ElasticTubeMPC,
        HomotheticTubeMPC,
        TubeMPCProblem,
    )
    from ampc.estimation import FilteredRLSEstimator, PolytopicSetMembership
    from ampc.models import ch3_linear_example
    from ampc.sets import Ellipsoid, Polytope

    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    Theta0 = Ellipsoid.ball(ex.theta_center, ex.theta_radius)
    W = None
    if p.disturbance > 0:
        W = Polytope.box(-p.disturbance * np.ones(2), p.disturbance * np.ones(2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # CVXPY "inaccurate": checked in lmi
        pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=Theta0, Q=ex.Q, R=ex.R, N=p.N,
                            K=ex.K, disturbance_set=W, terminal_steps=p.terminal_steps,
                            contraction=p.contraction, terminal_set="level")
    ctrls = {
        "Alg3.1": AdaptiveElasticTubeMPC(pb, name="Alg3.1"),
        "Remark3.4": AdaptiveElasticTubeMPC(pb, simplified=True, name="Remark3.4"),
        "RMPC1": ElasticTubeMPC(pb, name="RMPC1"),
        "RMPC2": HomotheticTubeMPC(pb, name="RMPC2"),
    }

    def estimator() -> Any:
        if W is None:
            return FilteredRLSEstimator(ex.system, Theta0, lam=ex.lam, Gamma0=ex.Gamma0,
                                        eps_x=ex.eps_x, eps_r=ex.eps_r)
        return PolytopicSetMembership(ex.system, pb.Theta0, W, directions=pb.Theta0.A)

    return {"example": ex, "F": F, "G": G, "problem": pb, "controllers": ctrls,
            "estimator": estimator, "W": W}


class _UniformBox:
    """``w`` uniform in ``[-wbar, wbar]^n``, seeded through the plant."""

    def __init__(self, wbar: float, dim: int) -> None:
        self.wbar, self.dim = wbar, dim

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-self.wbar, self.wbar, size=self.dim)


def _closed_loop(d: dict[str, Any], ctrl: Any, theta: np.ndarray, x0: np.ndarray,
                 steps: int, seed: int, progress: bool = False) -> Any:
    from ampc.models import LinearParametricPlant
    from ampc.sim import ConstraintSpec, simulate

    ex = d["example"]
    dist = None if d["W"] is None else _UniformBox(float(d["W"].b[0]), 2)
    plant = LinearParametricPlant(ex.system, theta_true=theta, disturbance=dist)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return simulate(plant, ctrl, x0, steps, estimator=d["estimator"](),
                        constraints=ConstraintSpec(mixed=(d["F"], d["G"])), seed=seed,
                        progress=progress, weights=(ex.Q, ex.R))


def _estimator_sets(d: dict[str, Any], result: Any) -> list[Any]:
    """The estimator's sets along a logged run (the estimator is deterministic)."""
    est = d["estimator"]()
    sets = [est.estimate.set]
    X, U = result.state, result.input
    for k in range(U.shape[0]):
        est.update(X[k], U[k:k + 1], X[k + 1])
        sets.append(est.estimate.set)
    return sets


def lq_lower_bound(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                   x0: np.ndarray, T: int) -> float:
    """``min sum_{k=0}^{T} x'Qx + sum_{k<T} u'Ru`` without constraints (Riccati, T steps).

    A lower bound of the cumulative cost of *any* controller of the true system over
    ``T`` steps, hence of ``T J_p``.
    """
    P = Q.copy()
    for _ in range(T):
        S = R + B.T @ P @ B
        P = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A)
    return float(x0 @ P @ x0)


def _data_checks(d: dict[str, Any], p: Ch3Parameters, results: Mapping[str, Any]
                 ) -> dict[str, Any]:
    from ampc.experiments.nominal_linear import design as nominal_design

    ex, pb = d["example"], d["problem"]
    theta = np.array([p.theta_1, p.theta_2])
    x0 = np.array([p.x0_1, p.x0_2])
    A, B = ex.system.A(theta), ex.system.B(theta)
    T = p.steps
    assert T is not None  # filled by Ch3Parameters.resolved
    lb = {t: lq_lower_bound(A, B, ex.Q, ex.R, x0, t) / t for t in range(1, 61)}
    t_min = min((t for t, v in lb.items() if v <= THESIS["Alg3.1"]["J_p"]), default=None)
    # the clairvoyant nominal MPC (knows theta*) as the practical reference
    from ampc.control.nominal import LinearMPC
    from ampc.models import LinearParametricPlant
    from ampc.sim import metrics as m
    from ampc.sim import simulate

    nd = nominal_design(theta)
    mpc = LinearMPC(nd["A"], nd["B"], ex.Q, ex.R, ex.N, state_constraints=nd["X"],
                    input_constraints=nd["U"], terminal_set=nd["terminal_set"],
                    terminal_cost=nd["P"], terminal_gain=nd["K"], name="MPC*")
    res = simulate(LinearParametricPlant(ex.system, theta_true=theta), mpc, x0, T)
    clair_total = m.cumulative_quadratic_cost(res.state, res.input, ex.Q, ex.R)
    prop = pb.design["prop32"]
    totals = {n: m.cumulative_quadratic_cost(r.state, r.input, ex.Q, ex.R)
              for n, r in results.items()}
    return {
        "K_x0": float((ex.K @ x0)[0]),
        "K_x0_exceeds_u_max": bool(abs((ex.K @ x0)[0]) > ex.u_max[0]),
        "prop32_printed_form": None if prop is None else {
            "M0": prop.M, "gamma0": prop.gamma, "gamma_lower": list(prop.gamma_lower),
            "gamma_upper": list(prop.gamma_upper), "max_Hj_norm": prop.Hj_norm,
            "H_norm": prop.H_norm},
        "tube_shape_rows": int(pb.V.shape[0]),
        "multiplier_rate": float(pb.design["rate"]),
        "terminal_gamma_beta_box": float(pb.design["gamma_box"]),
        "J_p_lower_bound_at_T_stp": lb[T] if T in lb else lq_lower_bound(
            A, B, ex.Q, ex.R, x0, T) / T,
        "T_stp_min_for_printed_J_p": t_min,
        "clairvoyant_mpc_J_p": clair_total / T,
        "clairvoyant_mpc_J_total": clair_total,
        "T_stp_reconciling_printed": {n: totals[n] / THESIS[n]["J_p"] for n in totals},
        "J_p_at_T_stp_min": None if t_min is None or t_min > T else {
            n: m.cumulative_quadratic_cost(r.state[:t_min + 1], r.input[:t_min], ex.Q, ex.R)
            / t_min for n, r in results.items()},
    }


# --------------------------------------------------------------------------- run


def _region_area(P: Any) -> float:
    try:
        return float(P.volume())
    except Exception:  # degenerate hull: zero area
        return 0.0


def _ray_exit(P: Any, d: np.ndarray) -> float:
    """``max {t >= 0 : t d in P}`` for a polytope containing the origin."""
    A, b = np.asarray(P.A), np.asarray(P.b)
    Ad = A @ d
    pos = Ad > 1e-12
    return float(np.min(b[pos] / Ad[pos])) if np.any(pos) else np.inf


def run(spec: RunSpec) -> ExperimentOutput:
    """The three parts of the study (see the module docstring)."""
    from ampc.sim import metrics as m

    p = _parameters(spec)
    # Ch3Parameters.resolved fills these None defaults
    assert p.steps is not None and p.campaign_runs is not None and p.campaign_steps is not None
    d = design(p)
    ex, pb, ctrls = d["example"], d["problem"], d["controllers"]
    theta = np.array([p.theta_1, p.theta_2])
    x0 = np.array([p.x0_1, p.x0_2])
    results, regions0, regions_f = {}, {}, {}
    for name, c in ctrls.items():
        regions0[name] = c.feasible_region("initial", n_rays=p.n_rays)
        results[name] = _closed_loop(d, c, theta, x0, p.steps, spec.seed, spec.progress)
        regions_f[name] = c.feasible_region("current", n_rays=p.n_rays)
    sets = _estimator_sets(d, results["Alg3.1"])
    # campaign
    inter = regions0["Alg3.1"]
    for name in CONTROLLERS[1:]:
        inter = inter & regions0[name]
    inter = inter.minimal()
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 3]))
    costs: dict[str, list[float]] = {n: [] for n in CONTROLLERS}
    runs = []
    campaign_audit = {n: {"constraint_violations": 0, "solver_failures": 0,
                          "estimator_excluded_truth": 0, "parameter_outside_prior": 0,
                          "disturbance_outside_set": 0} for n in CONTROLLERS}
    for i in range(p.campaign_runs):
        r = np.sqrt(rng.uniform())
        a1, a2 = rng.uniform(0, 2 * np.pi, size=2)
        th = r * np.array([np.cos(a1), np.sin(a1)])
        dvec = np.array([np.cos(a2), np.sin(a2)])
        xi0 = 0.95 * _ray_exit(inter, dvec) * dvec
        runs.append({"theta": th.tolist(), "x0": xi0.tolist()})
        for n in CONTROLLERS:
            res = _closed_loop(d, ctrls[n], th, xi0, p.campaign_steps, spec.seed * 1000 + i)
            costs[n].append(m.cumulative_quadratic_cost(res.state, res.input, ex.Q, ex.R))
            for key, val in res.audit.as_dict().items():
                if key in campaign_audit[n] and val is not None:
                    campaign_audit[n][key] += int(val)
    C = {n: np.array(v) for n, v in costs.items()}
    prop = pb.design["prop32"]
    metrics: dict[str, dict[str, float]] = {}
    audit: dict[str, dict[str, int | None]] = {}
    for n in CONTROLLERS:
        res = results[n]
        if p.campaign_runs:
            diff = C["Alg3.1"] - C[n]
            tol = 1e-9 * np.maximum(1.0, np.abs(C[n]))
            win = float(np.mean(np.where(diff < -tol, 1.0, np.where(diff > tol, 0.0, 0.5))))
        else:
            win = float("nan")
        metrics[n] = {
            "J_p": m.average_quadratic_cost(res.state, res.input, ex.Q, ex.R),
            "J_total": m.cumulative_quadratic_cost(res.state, res.input, ex.Q, ex.R),
            "T_stp": float(p.steps),
            "M0": float(prop.M) if prop is not None else float("nan"),
            "gamma0": float(prop.gamma) if prop is not None else float("nan"),
            "roa_area_k0": _region_area(regions0[n]),
            "roa_area_final": _region_area(regions_f[n]),
            "campaign_mean_cost": float(np.mean(C[n])) if p.campaign_runs else float("nan"),
            "campaign_cost_std": float(np.std(C[n])) if p.campaign_runs else float("nan"),
            "campaign_win_rate": win if n != "Alg3.1" else float("nan"),
        }
        a = res.audit.as_dict()
        audit[n] = {k: None if v is None else int(v) for k, v in a.items()}
        for k, v in campaign_audit[n].items():
            audit[n][f"campaign_{k}"] = v
    alg_f = regions_f["Alg3.1"]
    verdict = {
        "final_region_contains_RMPC1": bool(np.all(alg_f.contains(
            regions_f["RMPC1"].vertices, tol=1e-6 * (1 + np.abs(regions_f["RMPC1"].vertices))
            .max()))),
        "final_area_at_least_RMPC2": metrics["Alg3.1"]["roa_area_final"]
        >= metrics["RMPC2"]["roa_area_final"] * (1 - 1e-9),
        "campaign_mean_not_above_RMPC1": metrics["Alg3.1"]["campaign_mean_cost"]
        <= metrics["RMPC1"]["campaign_mean_cost"] * (1 + 1e-12),
        "campaign_mean_not_above_RMPC2": metrics["Alg3.1"]["campaign_mean_cost"]
        <= metrics["RMPC2"]["campaign_mean_cost"] * (1 + 1e-12),
    }
    details = {
        "parameters": dataclasses.asdict(p),
        "data_checks": _data_checks(d, p, results),
        "adaptation_pays": verdict,
        "campaign": {"runs": p.campaign_runs, "steps": p.campaign_steps,
                     "relative_mean_cost_vs_RMPC1": {
                         n: float(np.mean(C[n]) / np.mean(C["RMPC1"])) if p.campaign_runs
                         else float("nan") for n in CONTROLLERS},
                     "x0_boundary_region_area": _region_area(inter)},
    }
    extra = {"regions0": regions0, "regions_final": regions_f, "sets": sets,
             "theta": theta, "campaign_costs": C, "campaign_runs": runs,
             "intersection": inter}
    return ExperimentOutput(results=results, metrics=metrics, audit=audit, extra=extra,
                            details=details)


# --------------------------------------------------------------------------- figures

FIGURES = ("ch3_fig3_1_x1.png", "ch3_fig3_2_x2.png", "ch3_fig3_3_u.png",
           "ch3_fig3_4_sets.png", "ch3_feasible_regions.png")


def figures(output: ExperimentOutput, out_dir: Path) -> list[str]:
    """Figs. 3.1-3.3 (x1, x2, u), 3.4 (Theta_k at k = 0, 3, 7, 20) and the regions."""
    from ampc.plots import save_figure, time_series_figure

    out_dir = Path(out_dir)
    res = output.results
    time_series_figure({n: (r.time, r.state[:, 0]) for n, r in res.items()},
                       out_dir / FIGURES[0], "$x_1$", title="Fig. 3.1: state $x_1$")
    time_series_figure({n: (r.time, r.state[:, 1]) for n, r in res.items()},
                       out_dir / FIGURES[1], "$x_2$", title="Fig. 3.2: state $x_2$")
    time_series_figure({n: (r.time[:-1], r.input[:, 0]) for n, r in res.items()},
                       out_dir / FIGURES[2], "$u$", step=True,
                       hlines={"$|u| \\leq 4$": 4.0, "": -4.0},
                       title="Fig. 3.3: input $u$")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.5, 5.0), layout="constrained")
    ax = fig.subplots()
    sets = output.extra["sets"]
    for k in (0, 3, 7, 20):
        if k < len(sets):
            V = _ordered(sets[k].vertices)
            ax.fill(V[:, 0], V[:, 1], alpha=0.25, label=f"$\\Theta_{{{k}}}$")
    th = output.extra["theta"]
    ax.plot(th[0], th[1], "k*", markersize=10, label=r"$\theta^*$")
    ax.set_xlabel(r"$\theta_1$")
    ax.set_ylabel(r"$\theta_2$")
    ax.set_aspect("equal")
    ax.legend(fontsize="small")
    ax.set_title("Fig. 3.4: parameter sets of Alg. 3.1")
    save_figure(fig, out_dir / FIGURES[3])
    fig = Figure(figsize=(10.0, 4.8), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, key, title in zip(axes, ("regions0", "regions_final"), ("k = 0", "end of run"),
                              strict=True):
        for (n, P), ls in zip(output.extra[key].items(), ("-", "--", ":", "-."), strict=False):
            V = _ordered(P.vertices)
            ax.plot(np.append(V[:, 0], V[0, 0]), np.append(V[:, 1], V[0, 1]), ls=ls,
                    lw=2.2 if ls == "-" else 1.4, label=n)
        ax.set_title(f"feasible regions (inner estimates), {title}")
        ax.set_xlabel("$x_1$")
        ax.set_ylabel("$x_2$")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    save_figure(fig, out_dir / FIGURES[4])
    return list(FIGURES)


def _ordered(V: np.ndarray) -> np.ndarray:
    c = V.mean(axis=0)
    return V[np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))]


def sample_parameters(rng: np.random.Generator) -> dict[str, float]:
    """``theta*`` uniform in the unit disc (campaigns of part 1)."""
    r = float(np.sqrt(rng.uniform()))
    a = float(rng.uniform(0.0, 2.0 * np.pi))
    return {"theta_1": r * np.cos(a), "theta_2": r * np.sin(a)}


EXPERIMENT = register(
    Experiment(
        name="ch3-linear",
        title="Tube MPC with parametric uncertainty: Alg. 3.1, Remark 3.4, RMPC1, RMPC2",
        thesis_reference="Section 3.5, Table 3.1, Figs. 3.1-3.4",
        thesis=THESIS,
        controllers=CONTROLLERS,
        metrics=METRICS,
        run=run,
        figures=figures,
        sample_parameters=sample_parameters,
        parameters=Ch3Parameters,
        claims=(
            Claim("J_p", better="Alg3.1", baseline="RMPC1", source="Table 3.1"),
            Claim("J_p", better="Alg3.1", baseline="RMPC2", source="Table 3.1"),
        ),
        difference_note=(
            "J_p depends on the unstated T_stp: the printed values are attainable only for "
            "T_stp >= 23 (no controller beats the clairvoyant MPC); M0, gamma0 follow from "
            "Prop. 3.2 as printed as 12 and 0.962, not 3 and 0.4266"
        ),
        reproduction_section="Chapter 3 (Section 3.5, experiment `ch3-linear`)",
    )
)
