"""Experiment ``ch4-self-triggered``: self-triggered adaptive min-max MPC (Sec. 4.4).

Controllers (Table 4.1): ``ST-AMPC`` (Algorithm 4.2: zonotopic set-membership estimator
Alg. 4.1, scheduler (4.7), adaptive β (4.8)), ``ST-RMPC`` (same scheduler, constant
``β̄``, ``V_{t_k} = V``), ``P-AMPC`` (periodic adaptive min-max MPC, Sec. 2.3.3, the
estimator updated every step, which is (2.16)-(2.17)) and ``P-RMPC`` (periodic robust).
Every controller is :class:`~ampc.control.minmax.SelfTriggeredMinMaxMPC` with the same
scenario programme and solve protocol.

Two variants (both in one run; the ``as_printed`` names carry the suffix
``/as_printed``):

* ``as_printed`` -- the printed ``X_f = {x'Px <= 2.171}``, ``l_f = x'Px``,
  ``κ_f = [-0.4707, -4.7538] x``, ``N = 6``, ``||d||_inf <= 0.01``.  These break
  Assumption 2.1 (1) and (5) (``details.json``: ``assumptions``), so the problems may
  be infeasible; they are solved with the exact penalty and the softened decisions are
  counted (``softened_steps``).
* ``repaired`` -- terminal ingredients from :func:`~ampc.control.minmax_design.
  design_terminal_ingredients` (verified by :func:`~ampc.control.minmax_design.
  check_terminal_ingredients`, stored below).  For ``||d||_inf <= 0.01`` no ellipsoidal
  ``X_f`` with a linear law is robustly invariant (the LMI over the quasi-LPV vertices
  is infeasible on every region and a local search over ``(K, S)`` reaches at best a
  worst next level of ``1.004 c``); the largest bound tried for which the design
  passes is ``||d||_inf <= 0.008``, used for this variant (plant and controllers), with
  ``N = 10`` (``x_0`` is in the scenario ``X_N`` for ``N = 10``, not for ``N = 6``).

Common data: ``S = 0.4``, ``|u| <= 1.5``, ``||x||_inf <= 5``, ``V = [0.1, 0.35]^2`` (our
reading of ``0.1 <= ||v||_inf <= 0.35``), ``δ̄ = 0.004``, ``Q = 10 I``, ``R = 5``,
``H_max = 5``, ``β̄ = 1.07``, ``N_a = 5`` scenarios, ``x_0 = [4, 4]``, 90 steps.  The
true ``v_t`` drifts (:class:`~ampc.sim.uncertainty.DriftingParameter`, rate ``δ̄``) and
``d_t`` is uniform in ``D``; every repeat uses its own seed, the same for every
controller.

Metrics (means over repeats): ``J_p`` (``Σ_{t=0}^{T} x'Qx + u'Ru``), ``H_s`` (steps per
solve of the triggering problem), ``N_s`` (triggers), ``T_delta = T_total / N_s``,
``T_total`` (seconds in the controller), ``H_s_ci95``, ``J_p_ci95`` (Student-t
half-widths), ``softened_steps``, plus the audit counts.

Run parameters (declared and checked by :class:`Ch4Parameters`): ``repeats`` (default
12, so that ``make reproduce`` stays within 30 min; the thesis's Table 4.1 has 20:
``--set repeats=20``), ``steps`` (90), ``variants``
(``"both"``/``"repaired"``/``"as_printed"``), ``workers`` (processes for the seeded
repeats, default 2; every repeat is self-contained and seeded, so the results do not
depend on it; ``T_delta`` does, through the load), ``screen_margin`` (default none: the
full solve protocol; a number runs every controller with the screened protocol of
:class:`~ampc.control.minmax.MinMaxConfig`).  Both variants' closed loops share
one process pool, the dearest first, and each worker builds each controller once and
reuses it for its repeats (``simulate`` resets it; tested bit-identical to a new one).
"""

from __future__ import annotations

import math
import time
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
    RunSpec,
    parameter,
    register,
)
from ampc.experiments.results import ASSUMPTIONS_HOLD

__all__ = [
    "CONTROLLERS",
    "EXPERIMENT",
    "REPAIRED",
    "THESIS_TABLE",
    "Ch4Parameters",
    "run",
    "variant_data",
]

CONTROLLERS = ("ST-AMPC", "ST-RMPC", "P-AMPC", "P-RMPC")

#: Table 4.1 (KNITRO, the thesis's hardware).
THESIS_TABLE: dict[str, dict[str, float]] = {
    "ST-AMPC": {"J_p": 751.70, "H_s": 4.6, "N_s": 20, "T_delta": 0.3568, "T_total": 7.1353},
    "ST-RMPC": {"J_p": 726.38, "H_s": 4.09, "N_s": 22, "T_delta": 0.3466, "T_total": 7.6262},
    "P-AMPC": {"J_p": 702.75, "H_s": 1.0, "N_s": 90, "T_delta": 0.1265, "T_total": 11.3825},
    "P-RMPC": {"J_p": 705.73, "H_s": 1.0, "N_s": 90, "T_delta": 0.13, "T_total": 11.6981},
}

#: The repaired terminal ingredients (design_terminal_ingredients for ||d||_inf <= 0.008,
#: rounded; tests/control/test_minmax_design.py verifies them): X_f = {x'Sx <= 1},
#: l_f = x'Px, kappa_f = K x.
REPAIRED: dict[str, Any] = {
    "S": [[12.9, -10.77], [-10.77, 87.79]],
    "P": [[211.4, -176.5], [-176.5, 1438.67]],
    "K": [[-0.55315331, -5.14845344]],
    "level": 1.0,
    "d_max": 0.008,
    "N": 10,
}

DEFAULTS = {"repeats": 12, "steps": 90, "variants": "both", "workers": 2}
QUICK = {"repeats": 1, "steps": 6, "variants": "both", "workers": 1}
#: The admissible values of the ``variants`` parameter.
VARIANTS = ("both", "repaired", "as_printed")


@dataclass(frozen=True)
class Ch4Parameters(ExperimentParameters):
    """What ``RunSpec.parameters`` may set; a ``None`` takes the full or quick default.

    Every value is converted and checked (type, integer-ness, range, choices) when the
    dataclass is built, so a bad ``--set`` is refused before any work.
    """

    repeats: int | None = parameter(
        None, ge=1, le=100_000,
        doc=f"seeded repeats per controller (default {DEFAULTS['repeats']}; quick "
            f"{QUICK['repeats']}; the thesis's Table 4.1 has 20)",
    )
    steps: int | None = parameter(
        None, ge=1, le=100_000,
        doc=f"closed-loop steps T (default {DEFAULTS['steps']}; quick {QUICK['steps']})",
    )
    variants: str = parameter(
        DEFAULTS["variants"], choices=VARIANTS,
        doc="terminal ingredients: repaired (our verified design), as_printed, or both",
    )
    workers: int | None = parameter(
        None, ge=1, le=1024,
        doc=f"processes running the seeded repeats in parallel (default "
            f"{DEFAULTS['workers']}; quick {QUICK['workers']}); results do not depend on it",
    )
    screen_margin: float | None = parameter(
        None, ge=0.0,
        doc="MinMaxConfig.screen_margin of every controller (default: none, the full "
            "solve protocol; a margin such as 0.05 runs the screened protocol)",
    )

    def resolved(self, quick: bool) -> dict[str, Any]:
        """``{repeats, steps, variants, workers}`` with the quick/full defaults filled in."""
        base = QUICK if quick else DEFAULTS
        return {k: base[k] if getattr(self, k) is None else getattr(self, k) for k in base}


def variant_data(variant: str) -> dict[str, Any]:
    """Example, sets and terminal ingredients of a variant (``as_printed``/``repaired``)."""
    from ampc.control.minmax_design import TerminalIngredients
    from ampc.models import ch4_nonlinear_example
    from ampc.sets import Zonotope

    ex = ch4_nonlinear_example()
    V = Zonotope.from_box(*ex.parameter_box("positive"))
    if variant == "as_printed":
        d_max, N = ex.d_max, ex.N
        term = TerminalIngredients(ex.P, ex.c_f, ex.K_f)
    elif variant == "repaired":
        d_max, N = REPAIRED["d_max"], REPAIRED["N"]
        term = TerminalIngredients(np.array(REPAIRED["P"]), REPAIRED["level"],
                                   np.array(REPAIRED["K"]), S=np.array(REPAIRED["S"]))
    else:
        raise ValueError(f"variant must be 'as_printed' or 'repaired', got {variant!r}")
    D = Zonotope.from_box([-d_max, -d_max], [d_max, d_max])
    return {"example": ex, "V": V, "D": D, "d_max": d_max, "N": N, "terminal": term,
            "soft": variant == "as_printed"}


def _controller(name: str, data: Mapping[str, Any], screen_margin: float | None = None) -> Any:
    from ampc.control.minmax import MinMaxConfig, SelfTriggeredMinMaxMPC

    ex = data["example"]
    cfg = MinMaxConfig(
        H_max=ex.H_max if name.startswith("ST") else 1,
        beta_bar=ex.beta0,
        adaptive=name.endswith("AMPC"),
        soft=data["soft"],
        name=name,
        screen_margin=screen_margin,
    )
    return SelfTriggeredMinMaxMPC(ex.system, ex.Q, ex.R, data["N"], data["terminal"],
                                  data["V"], data["D"], ex.delta_bar, ex.x_max, ex.u_max,
                                  cfg)


#: Controllers built in this process, one per (variant, name).  ``simulate`` resets a
#: controller before every loop (warm starts and log cleared; the NLPs hold no state
#: between solves), so a repeat gives the same result on a reused controller as on a new
#: one (tested), without building its NLPs and checking ``x0 ∈ X_N`` again.
_PROCESS_CONTROLLERS: dict[tuple[str, str, float | None], Any] = {}


def _process_controller(variant: str, name: str, data: Mapping[str, Any],
                        screen_margin: float | None = None) -> Any:
    """This process's controller ``name`` of ``variant`` (built from ``data``, the
    variant's :func:`variant_data`, on first use)."""
    key = (variant, name, screen_margin)
    if key not in _PROCESS_CONTROLLERS:
        _PROCESS_CONTROLLERS[key] = _controller(name, data, screen_margin)
    return _PROCESS_CONTROLLERS[key]


def _ci95(values: np.ndarray) -> float:
    from scipy import stats

    n = values.size
    if n < 2:
        return float("nan")
    return float(stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n))


def _assumptions(data: Mapping[str, Any]) -> dict[str, Any]:
    """Assumption 2.1 numbers and whether the scenario problem is feasible at x0."""
    from ampc.control.minmax import MinMaxConfig, SelfTriggeredMinMaxMPC, scenario_values
    from ampc.control.minmax_design import check_terminal_ingredients

    ex = data["example"]
    chk = check_terminal_ingredients(ex.system, data["terminal"], ex.Q, ex.R, data["V"],
                                     data["D"], ex.x_max, ex.u_max)
    probe = SelfTriggeredMinMaxMPC(ex.system, ex.Q, ex.R, data["N"], data["terminal"],
                                   data["V"], data["D"], ex.delta_bar, ex.x_max, ex.u_max,
                                   MinMaxConfig(H_max=1, soft=True))
    v, d = scenario_values(probe.V_poly, probe.V_box, data["D"], ex.delta_bar, data["N"])
    sol = probe.solve_p1(ex.x0, 1, 1.0, v, d)
    out = chk.as_dict()
    out["x0_in_XN"] = bool(sol is not None and sol.slack <= 1e-7)
    out["x0_slack"] = float(sol.slack) if sol is not None else float("nan")
    out["N"] = int(data["N"])
    out["d_max"] = float(data["d_max"])
    return out


def _one_run(variant: str, c: str, r: int, steps: int, seed: int,
             progress: bool, screen_margin: float | None = None) -> dict[str, Any]:
    """Controller ``c``, repeat ``r`` of ``variant``: metrics, audit and (``r = 0``) data.

    Self-contained (builds its controller, plant and estimator), so that repeats can run
    in separate processes; the result depends only on the arguments.
    """
    from ampc.estimation.polytopic import PolytopicSetMembership
    from ampc.estimation.zonotopic import ZonotopicSetMembership
    from ampc.models import NonlinearPlant
    from ampc.sets import Polytope
    from ampc.sim import ConstraintSpec, Premises, simulate
    from ampc.sim import metrics as m
    from ampc.sim.uncertainty import DriftingParameter, UniformBox

    data = variant_data(variant)
    ex = data["example"]
    lb, ub = ex.parameter_box("positive")
    cons = ConstraintSpec(state=Polytope.box(-ex.x_max, ex.x_max),
                          input=Polytope.box(-ex.u_max, ex.u_max))
    ctrl = _process_controller(variant, c, data, screen_margin)
    plant = NonlinearPlant(ex.system, DriftingParameter(lb, ub, ex.delta_bar),
                           UniformBox(np.full(2, -data["d_max"]), np.full(2, data["d_max"])),
                           dt=ex.S)
    est = None
    if c == "ST-AMPC":
        est = ZonotopicSetMembership(ex.system, data["V"], data["D"], ex.delta_bar)
    elif c == "P-AMPC":  # Sec. 2.3.3: (2.16)-(2.17) at every step
        est = _recording(PolytopicSetMembership)(
            ex.system, data["V"].to_polytope(), data["D"].to_polytope(),
            drift=ex.delta_bar)
    t0 = time.perf_counter()
    # Assumption 4.1, for every controller (the robust ones have no estimator to say it)
    premises = Premises(parameter_set=data["V"].to_polytope(),
                        disturbance_set=data["D"].to_polytope(), parameter_rate=ex.delta_bar)
    res = simulate(plant, ctrl, ex.x0, steps, estimator=est, constraints=cons,
                   seed=seed + r, progress=progress, premises=premises)
    wall = time.perf_counter() - t0
    n_s = float(m.number_of_solves(res.sampled))
    t_total = float(np.sum(res.solve_time))
    out: dict[str, Any] = {
        "values": {
            "J_p": m.cumulative_quadratic_cost(res.state, res.input, ex.Q, ex.R),
            "H_s": steps / n_s,
            "N_s": n_s,
            "T_total": t_total,
            "T_delta": t_total / n_s,
            "softened_steps": float(res.audit.slack_steps),
            "wall_s": wall,
        },
        "audit": {k: None if val is None else int(val)
                  for k, val in res.audit.as_dict().items()},
    }
    if r == 0:
        out["result"] = res
        out["v_true"] = np.array([plant.true_parameter(k) for k in range(steps + 1)])
        if est is not None:
            out["estimates"] = list(getattr(est, "history", None) or
                                    [s.posterior for s in getattr(est, "steps", [])])
    return out


def _run_all(jobs: list[tuple], workers: int, progress: bool = False,
             label: str = "") -> list[dict[str, Any]]:
    """``_one_run`` over ``jobs``, in order; ``workers > 1``: in that many processes.

    With ``progress`` and workers, one bar counts the finished closed loops (the loops'
    own per-step bars are off in worker processes)."""
    if workers <= 1 or len(jobs) <= 1:
        return [_one_run(*job) for job in jobs]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm.auto import tqdm

    # spawn: fresh interpreters (no forked CasADi/HiGHS state); results are identical
    # to the serial run because every job is self-contained and seeded.
    with ProcessPoolExecutor(max_workers=workers,
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(_one_run, *job) for job in jobs]
        with tqdm(total=len(futures), desc=f"{label} closed loops", unit="loop",
                  disable=not progress, leave=False) as bar:
            for _ in as_completed(futures):
                bar.update(1)
        return [f.result() for f in futures]


def _jobs(variant: str, repeats: int, steps: int, seed: int,
          progress: bool, screen_margin: float | None = None) -> list[tuple]:
    """The closed loops of ``variant``: every controller, every repeat."""
    return [(variant, c, r, steps, seed, progress, screen_margin)
            for c in CONTROLLERS for r in range(repeats)]


def _cost_rank(job: tuple) -> int:
    """Rough cost order of a job (0: dearest): self-triggered before periodic (five
    problems per decision against one), the repaired variant (N = 10) before
    ``as_printed`` (N = 6).  Dearest first, so that the pool ends on short loops."""
    variant, c = job[0], job[1]
    return 2 * (not c.startswith("ST")) + (variant != "repaired")


def _run_variants(variants: tuple[str, ...], repeats: int, steps: int, seed: int,
                  progress: bool, workers: int,
                  screen_margin: float | None = None) -> dict[str, list[dict[str, Any]]]:
    """Every variant's closed loops in one pool (no idle core between variants)."""
    jobs = [job for v in variants
            for job in _jobs(v, repeats, steps, seed, progress and workers <= 1,
                             screen_margin)]
    order = sorted(range(len(jobs)), key=lambda i: _cost_rank(jobs[i]))
    outs = _run_all([jobs[i] for i in order], workers, progress, label="ch4")
    by_job = dict(zip(order, outs, strict=True))
    n = len(CONTROLLERS) * repeats
    return {v: [by_job[k * n + i] for i in range(n)] for k, v in enumerate(variants)}


def _one_variant(variant: str, repeats: int, steps: int, seed: int,
                 outs: list[dict[str, Any]]) -> tuple[dict, dict, dict, dict]:
    """Aggregate ``variant``'s closed loops (``outs`` in the order of :func:`_jobs`)."""
    data = variant_data(variant)
    jobs = _jobs(variant, repeats, steps, seed, False)
    per: dict[str, dict[str, list[float]]] = {c: {} for c in CONTROLLERS}
    audits: dict[str, dict[str, int | None]] = {c: {} for c in CONTROLLERS}
    first: dict[str, Any] = {}
    estimates: dict[str, Any] = {}
    v_true = None
    for (_, c, r, *_rest), out in zip(jobs, outs, strict=True):
        for k, val in out["values"].items():
            per[c].setdefault(k, []).append(float(val))
        for k, val in out["audit"].items():
            audits[c][k] = None if val is None else (audits[c].get(k) or 0) + int(val)
        if r == 0:
            first[c] = out["result"]
            v_true = out["v_true"]
            if "estimates" in out:
                estimates[c] = out["estimates"]
    metrics = {}
    for c in CONTROLLERS:
        arr = {k: np.array(v) for k, v in per[c].items()}
        metrics[c] = {k: float(v.mean()) for k, v in arr.items()}
        metrics[c]["H_s_ci95"] = _ci95(arr["H_s"])
        metrics[c]["J_p_ci95"] = _ci95(arr["J_p"])
    assumptions = _assumptions(data)
    # The thesis's guarantees hold only where Assumption 2.1 holds and x0 is in X_N: the
    # audit says so for each variant (``as_printed`` fails the checks, by computation).
    holds = int(bool(assumptions["holds"]) and bool(assumptions["x0_in_XN"]))
    for c in CONTROLLERS:
        audits[c][ASSUMPTIONS_HOLD] = holds
    return metrics, audits, first, {"estimates": estimates, "data": data, "v_true": v_true,
                                     "assumptions": assumptions, "per_repeat": per}


def _recording(cls: type) -> type:
    """``cls`` that also keeps its set after every update (``history``, for Fig. 4.4)."""

    class Recording(cls):
        def reset(self) -> None:
            super().reset()
            self.history: list[Any] = []

        def update(self, x_prev: Any, inputs: Any, x: Any) -> None:
            super().update(x_prev, inputs, x)
            self.history.append(self.estimate.set)

    return Recording


def run(spec: RunSpec) -> ExperimentOutput:
    """Both variants, every controller, ``repeats`` seeded repeats (module docstring)."""
    declared = cast(Ch4Parameters, EXPERIMENT.resolve_parameters(spec.parameters))
    p = declared.resolved(spec.quick)
    repeats, steps = p["repeats"], p["steps"]
    variants = {"both": ("repaired", "as_printed")}.get(p["variants"], (p["variants"],))
    details: dict[str, Any]
    results, metrics, audit, details, extra = {}, {}, {}, {"assumptions": {}}, {}
    per_repeat: dict[str, dict[str, list[float]]] = {}
    loops = _run_variants(variants, repeats, steps, spec.seed, spec.progress, p["workers"],
                          declared.screen_margin)
    for variant in variants:
        suffix = "" if variant == "repaired" else "/as_printed"
        met, aud, first, ext = _one_variant(variant, repeats, steps, spec.seed,
                                            loops[variant])
        for c in CONTROLLERS:
            results[c + suffix] = first[c]
            metrics[c + suffix] = met[c]
            audit[c + suffix] = aud[c]
            per_repeat[c + suffix] = ext["per_repeat"][c]
        details["assumptions"][variant] = ext["assumptions"]
        extra[variant] = ext
    details["claim"] = _claim(metrics, per_repeat)
    details["repeats"] = repeats
    details["steps"] = steps
    if declared.screen_margin is not None:
        details["screen_margin"] = declared.screen_margin
    return ExperimentOutput(results=results, metrics=metrics, audit=audit, extra=extra,
                            details=details,
                            summary_extra={"assumptions": details["assumptions"]})


def _claim(metrics: Mapping[str, Mapping[str, float]],
           per_repeat: Mapping[str, Mapping[str, list[float]]]) -> dict[str, Any]:
    """The claim: ST-AMPC samples less often than ST-RMPC (higher H_s), J_p within 10 %.

    Besides the means: the repeats are paired (repeat ``r`` of every controller runs on
    the same seeded uncertainty sequences), so the per-repeat difference
    ``H_s(ST-AMPC) - H_s(ST-RMPC)`` has its own 95 % Student-t interval (narrower than
    the two intervals of the means when the seed-to-seed spread is shared, not
    otherwise); ``higher_H_s_paired`` is True when that interval lies above zero.
    """
    out = {}
    for suffix in ("", "/as_printed"):
        a, r = metrics.get("ST-AMPC" + suffix), metrics.get("ST-RMPC" + suffix)
        if a is None or r is None:
            continue
        diff = (np.asarray(per_repeat["ST-AMPC" + suffix]["H_s"])
                - np.asarray(per_repeat["ST-RMPC" + suffix]["H_s"]))
        half = _ci95(diff)
        out["repaired" if not suffix else "as_printed"] = {
            "H_s_ST-AMPC": a["H_s"], "H_s_ST-RMPC": r["H_s"],
            "J_p_ratio": a["J_p"] / r["J_p"],
            "higher_H_s": bool(a["H_s"] > r["H_s"]),
            "H_s_paired_difference": float(diff.mean()),
            "H_s_paired_difference_ci95": half,
            "higher_H_s_paired": bool(np.isfinite(half) and diff.mean() - half > 0),
            "J_p_within_10pct": bool(abs(a["J_p"] / r["J_p"] - 1.0) <= 0.10),
        }
    return out


def figures(output: ExperimentOutput, out_dir: Path) -> list[str]:
    """Figs. 4.1-4.4 for the first repeat of each variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    names = []
    for variant, ext in output.extra.items():
        suffix = "" if variant == "repaired" else "/as_printed"
        tag = variant
        res = {c: output.results[c + suffix] for c in CONTROLLERS}
        # Fig. 4.1: the uncertainty sequence (same for every controller)
        r0 = res["ST-AMPC"]
        fig, ax = plt.subplots(figsize=(7, 3))
        ax.plot(r0.time, ext["v_true"][:, 0], label="$v(1)$")
        ax.plot(r0.time, ext["v_true"][:, 1], label="$v(2)$")
        ax.set_xlabel("t [s]")
        ax.legend()
        ax.set_title(f"Fig. 4.1 ({tag}): parameter sequence")
        f1 = f"ch4_uncertainty_{tag}.png"
        fig.tight_layout()
        fig.savefig(out_dir / f1, dpi=120)
        plt.close(fig)
        # Fig. 4.2 / 4.3: states with triggers, input
        fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
        for c, rr in res.items():
            axes[0].plot(rr.time, rr.state[:, 0], label=c)
            axes[1].plot(rr.time, rr.state[:, 1], label=c)
            axes[2].step(rr.time[:-1], rr.input[:, 0], where="post", label=c)
        for c, y in (("ST-AMPC", -4.6), ("ST-RMPC", -4.9)):
            t_k = res[c].time[:-1][res[c].sampled]
            axes[0].plot(t_k, np.full(t_k.size, y), "|", label=f"{c} triggers")
        axes[0].set_ylabel("$x(1)$")
        axes[1].set_ylabel("$x(2)$")
        axes[2].set_ylabel("$u$")
        axes[2].set_xlabel("t [s]")
        axes[0].legend(fontsize=7)
        fig.suptitle(f"Figs. 4.2-4.3 ({tag}): states, triggering instants, input")
        f2 = f"ch4_states_input_{tag}.png"
        fig.tight_layout()
        fig.savefig(out_dir / f2, dpi=120)
        plt.close(fig)
        # Fig. 4.4: V_tk of ST-AMPC and P-AMPC at a few instants
        fig, ax = plt.subplots(figsize=(5, 5))
        V = ext["data"]["V"].to_polytope()
        _poly(ax, V, "0.7", "V")
        est = ext["estimates"]
        for c, col in (("ST-AMPC", "tab:blue"), ("P-AMPC", "tab:green")):
            sets = est.get(c, [])
            for j in np.linspace(0, len(sets) - 1, min(4, len(sets))).astype(int):
                _poly(ax, sets[j], col, c if j == 0 else None)
        ax.plot(*ext["v_true"].T, "k*", ms=2, label="true v")
        ax.legend(fontsize=7)
        ax.set_title(f"Fig. 4.4 ({tag}): estimated sets")
        f3 = f"ch4_sets_{tag}.png"
        fig.tight_layout()
        fig.savefig(out_dir / f3, dpi=120)
        plt.close(fig)
        names += [f1, f2, f3]
    return names


def _poly(ax: Any, P: Any, color: str, label: str | None) -> None:
    Vt = P.vertices
    c = Vt.mean(axis=0)
    order = np.argsort(np.arctan2(Vt[:, 1] - c[1], Vt[:, 0] - c[0]))
    Vt = np.vstack([Vt[order], Vt[order][:1]])
    ax.plot(Vt[:, 0], Vt[:, 1], color=color, label=label)


EXPERIMENT = register(
    Experiment(
        name="ch4-self-triggered",
        title="Self-triggered adaptive min-max MPC with a zonotopic set-membership estimator",
        thesis_reference="Section 4.4, Table 4.1, Figs. 4.1-4.4",
        thesis={**THESIS_TABLE, **{f"{c}/as_printed": v for c, v in THESIS_TABLE.items()}},
        controllers=CONTROLLERS + tuple(f"{c}/as_printed" for c in CONTROLLERS),
        metrics=("J_p", "H_s", "N_s", "T_delta", "T_total", "H_s_ci95", "J_p_ci95",
                 "softened_steps"),
        run=run,
        figures=figures,
        parameters=Ch4Parameters,
        # "Samples less often": a higher H_s, i.e. a negative reduction of H_s. The second
        # half of the claim (J_p within 10 %) is a tolerance, reported in details.claim.
        claims=(Claim("H_s", better="ST-AMPC", baseline="ST-RMPC", source="Table 4.1"),),
        difference_note=(
            "the printed terminal ingredients break Assumption 2.1 (invariance margin "
            "-22.7 %); the repaired variant needs |d| <= 0.008 and N = 10; near the origin "
            "both self-triggered controllers trigger almost every step; times: other "
            "hardware and solvers (KNITRO)"
        ),
        reproduction_section=(
            "Chapter 4 (Sections 2.3.3, 2.4, 4.3–4.4, experiment `ch4-self-triggered`)"
        ),
    )
)
