"""Running a configuration file: the objects it describes, its closed loops, its campaign.

Inside
------
* :func:`config_experiment`: an :class:`~ampc.experiments.registry.Experiment` (not
  registered) whose ``run`` simulates the configured controllers on the configured plant
  with :func:`ampc.sim.simulate`; its output goes through the usual result code
  (:func:`ampc.experiments.results.write_run`: ``summary.json`` with the common audit,
  ``trajectories.npz``, ``closed_loop.png``).
* :func:`run_config`: one run into ``OUT/NAME/``, and ``OUT/report.md`` rebuilt from every
  run folder in ``OUT``.
* :func:`run_config_campaign`: the Monte Carlo campaign / sweep of a configuration on the
  Dask machinery of :mod:`ampc.experiments.campaign`.

What is built from each system kind
-----------------------------------
``linear_parametric``
    :class:`~ampc.models.LinearParametricSystem` (3.1), :class:`~ampc.models.
    LinearParametricPlant` with the constant true parameter and an i.i.d. disturbance
    uniform in the box ``W`` (or the zonotope's generator cube). The constraints become
    ``F x + G u <= 1`` (3.2). Controllers: ``nominal`` (:class:`~ampc.control.LinearMPC`,
    problem (2.12), on ``A(theta), B(theta)`` with ``theta`` the centre of ``Theta_0``
    unless given; terminal set optional), ``elastic_tube`` (RMPC1), ``homothetic_tube``
    (RMPC2), ``adaptive_elastic_tube`` (Algorithm 3.1; Remark 3.4 with ``simplified``),
    the learning ones fed by :class:`~ampc.estimation.PolytopicSetMembership` (2.16)-(2.17)
    or :class:`~ampc.estimation.FilteredRLSEstimator` (3.4)-(3.11). Metrics: ``J`` (the
    cumulative cost ``sum x'Qx + u'Ru``), ``solves``, and ``set_size`` at the end.
``affine_nonlinear``
    :class:`~ampc.models.AffineNonlinearSystem` (2.13) from the structured terms (CasADi
    expressions built by ampc, nothing evaluated), :class:`~ampc.models.NonlinearPlant`
    with :class:`~ampc.sim.DriftingParameter` in the box ``V``. Controller
    ``self_triggered_minmax`` (Algorithm 4.2; ``adaptive: false`` the robust ST-RMPC,
    ``H_max: 1`` the periodic P0) with :class:`~ampc.estimation.ZonotopicSetMembership`
    (Algorithm 4.1); its terminal ingredients (Assumption 2.1) are checked by
    :func:`~ampc.control.minmax_design.check_terminal_ingredients` (or designed), recorded
    in the audit as ``assumptions_hold``. Metrics: ``J_p`` (cumulative cost), ``H_s``
    (steps per solve), ``solves``.
``nonlinear``
    As ``affine_nonlinear``, the system built from one expression per state by
    :func:`~ampc.models.expressions.expression_system` (a whitelist parser into CasADi;
    continuous-time dynamics discretised by RK4 or Euler), with an output map of
    expressions recorded in the run.
``unicycle``
    :class:`~ampc.models.AGVPlant` (6.6) with the true ``r*``, :class:`~ampc.models.
    PathReference` (6.3) of :func:`ampc.models.trigonometric_path`; controllers
    ``almpc`` (Algorithm 6.1 with :class:`~ampc.estimation.DeadZoneRLS` (6.11)) and
    ``rmpc``. ``R_0`` (the parameter box) sets ``r_nominal`` (its centre) and
    ``sigma_max`` (its half-width).
    Metrics: ``J_p``, ``MSE_x``, ``MSE_u`` as in Sec. 6.5, and ``r_hat`` at the end.

Campaigns
---------
A campaign of ``R`` runs per sweep point over ``P`` points is one campaign of ``P R``
runs of :func:`ampc.experiments.campaign.run_campaign` (one cluster, one
``campaign.sqlite``, resumable): run ``i`` has seed ``seed + i`` and belongs to point
``i // R``; its controllers are named ``LABEL @ key=value, ...`` so that
``campaign.json`` has the statistics per point and controller. With
``sample_true_parameter`` each run draws its true parameter uniformly in the parameter
set (from its seed). The configuration's digest is stored with the campaign, so a
changed file is not resumed into the folder of another.
"""

from __future__ import annotations

import functools
import json
import os
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ampc.experiments.config import (
    DEFAULT_HORIZON,
    NONLINEAR_KINDS,
    ConfigError,
    UserConfig,
    build_set,
    expression_model,
    expression_rhs_of,
    system_names,
)
from ampc.experiments.registry import Experiment, ExperimentOutput, RunSpec

__all__ = [
    "FIGURE",
    "ConfigStudy",
    "ReportFolderWarning",
    "config_controller",
    "config_experiment",
    "run_config",
    "run_config_campaign",
    "run_document",
]

#: File name of the closed-loop figure a configured run writes into its result folder.
FIGURE = "closed_loop.png"
#: Half-width of the box standing in for "no disturbance" where an estimator needs a set
#: (the set-membership update needs a bounded polytope ``W`` containing the origin).
_NO_DISTURBANCE = 1e-9

#: ``(label, controller) -> run its closed loop?`` (see :func:`run_document`)
OnController = Callable[[str, Any], bool] | None


class _ZonotopeSamples:
    """I.i.d. points ``c + S xi``, ``xi`` uniform in ``[-1, 1]^m``, of a zonotope ``W``."""

    def __init__(self, Z: Any) -> None:
        self.Z, self.dim = Z, Z.dim

    def sample(self, k: int, rng: np.random.Generator) -> np.ndarray:
        return self.Z.sample(1, rng)[0]

    def sequence(self, steps: int, rng: Any) -> np.ndarray:
        return self.Z.sample(steps, rng)

    def contains(self, v: np.ndarray, tol: float = 1e-9) -> Any:
        return self.Z.contains(v, tol=tol)


# ----------------------------------------------------------------------------- building


def _mat(value: Any) -> np.ndarray:
    return np.asarray(value, dtype=float)


def _sample_in(S: Any, rng: np.random.Generator) -> np.ndarray:
    """A point uniform in the bounded set ``S`` (box, polytope by rejection, ellipsoid)."""
    from ampc.sets import Ellipsoid

    if isinstance(S, Ellipsoid):
        z = rng.normal(size=S.dim)
        z *= rng.uniform() ** (1.0 / S.dim) / np.linalg.norm(z)
        return np.asarray(S.center) + np.asarray(S.chol) @ z
    V = np.asarray(S.vertices)
    lo, hi = V.min(axis=0), V.max(axis=0)
    for _ in range(10000):
        x = rng.uniform(lo, hi)
        if bool(S.contains(x, tol=0.0)):
            return x
    raise RuntimeError("could not draw a point in the parameter set (too thin)")


def _mixed_rows(S: Any) -> np.ndarray:
    """``S = {z : A z <= b}`` with ``b > 0`` as rows ``(A / b) z <= 1``."""
    A, b = np.asarray(S.A, dtype=float), np.asarray(S.b, dtype=float)
    return A / b[:, None]


def _linear_constraints(doc: Mapping[str, Any], n: int, m: int
                        ) -> tuple[Any, Any, np.ndarray, np.ndarray]:
    """``(X, U, F, G)``: the state and input sets (or ``None``) and (3.2)."""
    cons = doc.get("constraints", {})
    X = build_set("constraints.state", cons["state"], n) if "state" in cons else None
    U = build_set("constraints.input", cons["input"], m) if "input" in cons else None
    F_rows, G_rows = [], []
    if X is not None:
        Fx = _mixed_rows(X)
        F_rows.append(Fx)
        G_rows.append(np.zeros((Fx.shape[0], m)))
    if U is not None:
        Gu = _mixed_rows(U)
        F_rows.append(np.zeros((Gu.shape[0], n)))
        G_rows.append(Gu)
    if "mixed" in cons:
        F_rows.append(_mat(cons["mixed"]["F"]))
        G_rows.append(_mat(cons["mixed"]["G"]))
    return X, U, np.vstack(F_rows), np.vstack(G_rows)


def _disturbance(doc: Mapping[str, Any], n: int, *, plant: bool = False) -> tuple[Any, Any]:
    """``(set, generator)`` of the declared additive disturbance (``(None, None)``: none);
    with ``plant``, of the plant's own (``plant.disturbance``, default the declared one)."""
    from ampc.sim import UniformBox

    path = "uncertainty.disturbance"
    spec = doc["uncertainty"].get("disturbance", {"type": "none"})
    if plant and "disturbance" in doc.get("plant", {}):
        path, spec = "plant.disturbance", doc["plant"]["disturbance"]
    if spec["type"] == "none":
        return None, None
    S = build_set(path, spec, n)
    if spec["type"] == "box":
        return S, UniformBox(spec["lower"], spec["upper"])
    return S, _ZonotopeSamples(S)


def _zero_set(n: int) -> Any:
    """``{0}``: the declared disturbance set of a configuration without one."""
    from ampc.sets import Polytope

    return Polytope.box(np.zeros(n), np.zeros(n))


def _weights(doc: Mapping[str, Any], n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    cost = doc.get("cost", {})
    return (_mat(cost["Q"]) if "Q" in cost else np.eye(n),
            _mat(cost["R"]) if "R" in cost else np.eye(m))


def _tube_design_message(exc: Any, index: int) -> str:
    """A :class:`~ampc.control.tube.design.TubeDesignError` in the configuration's terms:
    the keys to change and values that work."""
    fixes = []
    sugg = exc.suggestions
    if "contraction" in sugg:
        fixes.append(f"controllers[{index}].contraction: {sugg['contraction']:g}")
    if sugg.get("disturbance_scale"):
        fixes.append(f"uncertainty.disturbance scaled by at most "
                     f"{sugg['disturbance_scale']:.3g}")
    if sugg.get("theta_set_scale"):
        fixes.append(f"uncertainty.parameter_set scaled about its centre by at most "
                     f"{sugg['theta_set_scale']:.3g}")
    way = "; ".join(fixes) if fixes else "another system, constraints or parameter_set"
    return f"controllers[{index}]: no tube design ({exc}). In this file: {way}"


def _run_linear(doc: Mapping[str, Any], label_suffix: str, spec: RunSpec, steps: int,
                theta_true: np.ndarray, on_controller: OnController = None
                ) -> ExperimentOutput:
    from ampc.control import (
        AdaptiveElasticTubeMPC,
        ElasticTubeMPC,
        HomotheticTubeMPC,
        LinearMPC,
        TrackingTubeMPC,
        TubeMPCProblem,
    )
    from ampc.control.tube import TubeDesignError
    from ampc.estimation import FilteredRLSEstimator, PolytopicSetMembership
    from ampc.models import LinearParametricPlant, LinearParametricSystem
    from ampc.sets import Ellipsoid, Polytope
    from ampc.sim import ConstraintSpec, Premises, simulate
    from ampc.sim import metrics as mt

    s = doc["system"]
    A0, B0 = _mat(s["A0"]), _mat(s["B0"])
    n, m = B0.shape
    p = max(len(s.get("A", [])), len(s.get("B", [])))
    A_list = tuple(_mat(a) for a in s["A"]) if "A" in s else (np.zeros((n, n)),) * p
    B_list = tuple(_mat(b) for b in s["B"]) if "B" in s else (np.zeros((n, m)),) * p
    names = system_names(s, n, m, p)
    if s.get("time") == "continuous":  # exact ZOH; an uncertain A is refused by validation
        system = LinearParametricSystem.from_continuous(
            A0, B0, float(s.get("dt", 1.0)), B_list=B_list, **names)
    else:
        system = LinearParametricSystem(A0, A_list, B0, B_list, **names)
    Theta0 = build_set("uncertainty.parameter_set", doc["uncertainty"]["parameter_set"], p)
    W, _ = _disturbance(doc, n)
    _, w_gen = _disturbance(doc, n, plant=True)
    W_poly = None if W is None else (W if isinstance(W, Polytope) else W.to_polytope())
    premises = Premises(parameter_set=Theta0,
                        disturbance_set=W if W is not None else _zero_set(n))
    X, U, F, G = _linear_constraints(doc, n, m)
    Q, R = _weights(doc, n, m)
    N = int(doc.get("horizon", DEFAULT_HORIZON))
    x0 = _mat(doc["initial_state"])
    dt = float(s.get("dt", 1.0))
    problems: dict[str, Any] = {}

    def problem(c: Mapping[str, Any], index: int) -> Any:
        # only the settings given: the library's defaults are the schema's
        given = {k: c[k] for k in ("contraction", "terminal_steps", "terminal_set") if k in c}
        key = json.dumps(given, sort_keys=True)
        if key not in problems:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # CVXPY "inaccurate": checked
                try:
                    problems[key] = TubeMPCProblem(
                        system, F=F, G=G, theta_set=Theta0, Q=Q, R=R, N=N,
                        disturbance_set=W_poly, **given)
                except TubeDesignError as exc:
                    raise ConfigError(_tube_design_message(exc, index)) from exc
        return problems[key]

    results, metrics, audit = {}, {}, {}
    for index, c in enumerate(doc["controllers"]):
        label, kind = c["label"] + label_suffix, c["type"]
        estimator: PolytopicSetMembership | FilteredRLSEstimator | None = None
        solver = {"solver": c["solver"]} if "solver" in c else {}
        if kind == "nominal":
            theta = (_mat(c["theta"]) if "theta" in c else
                     (np.asarray(Theta0.center) if isinstance(Theta0, Ellipsoid)
                      else Theta0.chebyshev_center()[0]))
            A, B = system.A(theta), system.B(theta)
            terminal_set = None
            if c.get("terminal_set", "none") == "maximal_invariant":
                from ampc.invariance import maximal_positive_invariant
                from ampc.lmi import lqr

                if X is None or U is None:
                    raise ValueError(f"controller {c['label']!r}: terminal_set "
                                     "maximal_invariant needs state and input constraints")
                _, K = lqr(A, B, Q, R)
                terminal_set = maximal_positive_invariant(
                    A + B @ K, X & Polytope(np.asarray(U.A) @ K, U.b))
            cons = doc.get("constraints", {})
            mixed = ((_mat(cons["mixed"]["F"]), _mat(cons["mixed"]["G"]))
                     if "mixed" in cons else None)
            tracking = {k: c[k] for k in ("setpoint", "tracked") if k in c}
            try:
                ctrl: Any = LinearMPC(A, B, Q, R, N, state_constraints=X, input_constraints=U,
                                      terminal_set=terminal_set, mixed_constraints=mixed,
                                      name=label, **solver, **tracking)
            except ValueError as exc:
                if not tracking:
                    raise
                raise ConfigError(f"controller {c['label']!r}: {exc}") from None
        else:
            pb = problem(c, index)
            cls, extra = {"elastic_tube": (ElasticTubeMPC, {}),
                          "homothetic_tube": (HomotheticTubeMPC, {}),
                          "adaptive_elastic_tube": (
                              AdaptiveElasticTubeMPC,
                              {"simplified": bool(c.get("simplified", False))})}[kind]
            if "setpoint" in c:
                try:
                    ctrl = TrackingTubeMPC(cls, pb, c["setpoint"], c.get("tracked"),
                                           name=label, **solver, **extra)
                except TubeDesignError as exc:
                    raise ConfigError(_tube_design_message(exc, index)) from exc
                except ValueError as exc:
                    raise ConfigError(f"controller {c['label']!r}: {exc}") from None
            else:
                try:
                    ctrl = cls(pb, name=label, **solver, **extra)
                except TubeDesignError as exc:
                    raise ConfigError(_tube_design_message(exc, index)) from exc
            if kind != "elastic_tube":
                est = c.get("estimator", {"type": "polytopic"})
                W_est = W_poly if W_poly is not None else Polytope.box(
                    -_NO_DISTURBANCE * np.ones(n), _NO_DISTURBANCE * np.ones(n))
                if est["type"] == "polytopic":
                    directions = (pb.Theta0.A if est.get("directions", "parameter_set")
                                  == "parameter_set" else None)
                    estimator = PolytopicSetMembership(system, pb.Theta0, W_est,
                                                       directions=directions)
                else:
                    given: dict[str, Any]
                    given = {k: float(est[k]) for k in ("lam", "Gamma0") if k in est}
                    estimator = FilteredRLSEstimator(system, Theta0, disturbance_set=W_poly,
                                                     **given)
        if on_controller is not None and not on_controller(label, ctrl):
            continue
        plant = LinearParametricPlant(system, theta_true=theta_true, disturbance=w_gen, dt=dt)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            res = simulate(plant, ctrl, x0, steps, estimator=estimator,
                           constraints=ConstraintSpec(mixed=(F, G)), seed=spec.seed,
                           progress=spec.progress, weights=(Q, R), premises=premises)
        results[label] = res
        metrics[label] = {
            "J": mt.cumulative_quadratic_cost(res.state, res.input, Q, R),
            "solves": int(mt.number_of_solves(res.sampled)),
        }
        if res.set_size is not None:  # the size of the learned set at the end
            metrics[label]["set_size"] = float(res.set_size[-1])
        audit[label] = res.audit.as_dict()
    return ExperimentOutput(results=results, metrics=metrics, audit=audit,
                            extra={"input_sets": (U,)})


def _term_expr(term: Mapping[str, Any], x: Any) -> Any:
    import casadi as ca

    v = x[int(term["state"])]
    fn = term["fn"]
    value = {"identity": lambda: v, "sin": lambda: ca.sin(v), "cos": lambda: ca.cos(v),
             "tanh": lambda: ca.tanh(v), "square": lambda: v**2}[fn]()
    coef = float(term["coef"])
    return value if coef == 1.0 else coef * value


def _affine_system(s: Mapping[str, Any]) -> Any:
    """The system (2.13) of the structured description (no code evaluated)."""
    import casadi as ca

    from ampc.models import AffineNonlinearSystem

    A, B = _mat(s["A"]), _mat(s["B"])
    n, m = B.shape
    g_cells = s["g"]
    p = len(g_cells[0])
    f_terms = s.get("f_terms", [[] for _ in range(n)])

    def linear_row(i: int, x: Any, u: Any) -> Any:
        expr = None
        for coefs, var in ((A[i], x), (B[i], u)):
            for j, a in enumerate(coefs):
                if a == 0.0:
                    continue
                term = var[j] if a == 1.0 else float(a) * var[j]
                expr = term if expr is None else expr + term
        for t in f_terms[i]:
            term = _term_expr(t, x)
            expr = term if expr is None else expr + term
        return 0 if expr is None else expr

    def f(x: Any, u: Any) -> Any:
        return ca.vertcat(*[linear_row(i, x, u) for i in range(n)])

    def g(x: Any, u: Any) -> Any:
        rows = []
        for i in range(n):
            cells = []
            for j in range(p):
                expr = None
                for t in g_cells[i][j]:
                    term = _term_expr(t, x)
                    expr = term if expr is None else expr + term
                cells.append(0 if expr is None else expr)
            rows.append(ca.horzcat(*cells))
        return ca.vertcat(*rows)

    return AffineNonlinearSystem(f, g, n, m, p, **system_names(s, n, m, p))


def _run_affine(doc: Mapping[str, Any], label_suffix: str, spec: RunSpec, steps: int,
                v_initial: np.ndarray | None, on_controller: OnController = None
                ) -> ExperimentOutput:
    from ampc.control import MinMaxConfig, SelfTriggeredMinMaxMPC
    from ampc.control.minmax_design import (
        TerminalIngredients,
        check_terminal_ingredients,
        design_terminal_ingredients,
    )
    from ampc.estimation import ZonotopicSetMembership
    from ampc.models import NonlinearPlant
    from ampc.sets import Polytope, Zonotope
    from ampc.sim import ConstraintSpec, DriftingParameter, Premises, simulate
    from ampc.sim import metrics as mt

    s, unc, cons = doc["system"], doc["uncertainty"], doc["constraints"]
    affine = any(c["type"] != "lipschitz_nmpc" for c in doc["controllers"])
    system = (None if not affine else
              expression_model(s) if s["kind"] == "nonlinear" else _affine_system(s))
    n, m = len(doc["initial_state"]), int(np.asarray(cons["input"]["upper"]).size)
    lo, hi = _mat(unc["parameter_set"]["lower"]), _mat(unc["parameter_set"]["upper"])
    V = Zonotope.from_box(lo, hi)
    D_set, _ = _disturbance(doc, n)
    _, d_gen = _disturbance(doc, n, plant=True)
    if D_set is None:
        D = Zonotope(np.zeros(n))
    elif isinstance(D_set, Polytope):
        spec_d = unc["disturbance"]
        D = Zonotope.from_box(spec_d["lower"], spec_d["upper"])
    else:
        D = D_set
    delta = float(unc.get("drift", {}).get("rate", 0.0))
    x_max, u_max = _mat(cons["state"]["upper"]), _mat(cons["input"]["upper"])
    Q, R = _weights(doc, n, m)
    N = int(doc.get("horizon", DEFAULT_HORIZON))
    x0 = _mat(doc["initial_state"])
    dt = float(s.get("dt", 1.0))
    checked: dict[str, tuple[Any, Any]] = {}
    results: dict[str, Any] = {}
    metrics: dict[str, dict[str, float | None]] = {}
    audit: dict[str, Any] = {}
    assumptions: dict[str, Any] = {}
    box = ConstraintSpec(state=Polytope.box(-x_max, x_max), input=Polytope.box(-u_max, u_max))
    # Assumption 4.1 for every controller (as polytopes: a cheap test at every step)
    premises = Premises(parameter_set=V.to_polytope(), disturbance_set=D.to_polytope(),
                        parameter_rate=delta)
    for c in doc["controllers"]:
        label = c["label"] + label_suffix
        if c["type"] == "lipschitz_nmpc":
            theta = v_initial if v_initial is not None else 0.5 * (lo + hi)
            res, conditions = _lipschitz_run(c, label, s, Q, R, N, lo, hi, x_max, u_max, box,
                                             x0, steps, spec, theta, d_gen)
            results[label] = res
            holds = all(cond.holds for cond in conditions["conditions"].values())
            metrics[label] = {"J_p": mt.cumulative_quadratic_cost(res.state, res.input, Q, R),
                              "H_s": 1.0, "solves": int(mt.number_of_solves(res.sampled))}
            audit[label] = {**res.audit.as_dict(), "assumptions_hold": int(holds)}
            assumptions[label] = {
                "conditions_5_12_hold": holds,
                "conditions": {k: v.as_dict() for k, v in conditions["conditions"].items()},
                **{k: v for k, v in conditions.items() if k != "conditions"}}
            continue
        # every controller but the Lipschitz NMPC builds on the affine model (2.13)
        assert system is not None
        if c["type"] == "nonlinear_mpc":
            res = _nonlinear_mpc_run(c, label, system, Q, R, N, lo, hi, x_max, u_max, box,
                                     x0, steps, spec, plant=NonlinearPlant(
                                         system, DriftingParameter(lo, hi, delta,
                                                                   initial=v_initial),
                                         d_gen, dt=dt))
            results[label] = res
            solves = int(mt.number_of_solves(res.sampled))
            metrics[label] = {"J_p": mt.cumulative_quadratic_cost(res.state, res.input, Q, R),
                              "H_s": steps / solves if solves else None, "solves": solves}
            audit[label] = res.audit.as_dict()
            continue
        key = json.dumps(c["terminal"], sort_keys=True)
        if key not in checked:
            t = c["terminal"]
            if t.get("design"):
                checked[key] = design_terminal_ingredients(system, Q, R, V, D, x_max, u_max)
            else:
                term = TerminalIngredients(_mat(t["P"]), float(t["level"]), _mat(t["K"]),
                                           S=_mat(t["S"]) if "S" in t else None)
                checked[key] = (term, check_terminal_ingredients(system, term, Q, R, V, D,
                                                                 x_max, u_max))
        term, chk = checked[key]
        adaptive = bool(c.get("adaptive", True))
        cfg_kw: dict[str, Any] = {"H_max": int(c.get("H_max", max(N - 1, 1))),
                                  "adaptive": adaptive, "name": label}
        for opt in ("beta_bar", "solver"):
            if opt in c:
                cfg_kw[opt] = c[opt]
        ctrl = SelfTriggeredMinMaxMPC(system, Q, R, N, term, V, D, delta, x_max, u_max,
                                      MinMaxConfig(**cfg_kw))
        if on_controller is not None and not on_controller(label, ctrl):
            continue
        plant = NonlinearPlant(system, DriftingParameter(lo, hi, delta, initial=v_initial),
                               d_gen, dt=dt)
        est = ZonotopicSetMembership(system, V, D, delta) if adaptive else None
        res = simulate(plant, ctrl, x0, steps, estimator=est, constraints=box,
                       seed=spec.seed, progress=spec.progress, weights=(Q, R),
                       premises=premises)
        results[label] = res
        solves = int(mt.number_of_solves(res.sampled))
        metrics[label] = {"J_p": mt.cumulative_quadratic_cost(res.state, res.input, Q, R),
                          "H_s": steps / solves if solves else None, "solves": solves}
        audit[label] = {**res.audit.as_dict(), "assumptions_hold": int(bool(chk.holds))}
        assumptions[label] = {"terminal_ingredients_hold": bool(chk.holds),
                              "check": chk.as_dict()}
    return ExperimentOutput(results=results, metrics=metrics, audit=audit,
                            details={"assumptions": assumptions},
                            extra={"input_bounds": [(-u, u) for u in u_max]})


def _sampled_constants(F: Any, f: Any, P: np.ndarray, x_max: np.ndarray,
                       u_max: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                       samples: int) -> tuple[float, float]:
    """``(L, omega_bar)`` estimated on ``samples`` points of ``X x U x V`` (seeded).

    ``L = max ||P^{1/2} df/dx P^{-1/2}||`` over the sampled Jacobians
    (:func:`~ampc.control.lipschitz_nmpc.lipschitz_constant_p`) and ``omega_bar = max
    ||F(x, u, v) - f(x, u)||_P`` with ``v`` at the vertices of ``V`` and sampled: the
    largest values seen, estimates of the suprema (not bounds).
    """
    import casadi as ca

    from ampc.control.lipschitz_nmpc import lipschitz_constant_p

    n, m, p = x_max.size, u_max.size, lo.size
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    jac = ca.Function("jacobian_x", [x, u], [ca.jacobian(f(x, u), x)])
    rng = np.random.default_rng(0)
    X = rng.uniform(-x_max, x_max, size=(samples, n))
    U = rng.uniform(-u_max, u_max, size=(samples, m))
    corners = ((np.arange(2**p)[:, None] >> np.arange(p)) & 1).astype(float)
    Vs = np.vstack([lo + corners * (hi - lo), rng.uniform(lo, hi, size=(samples, p))])
    J = [np.asarray(jac(X[i], U[i]), dtype=float) for i in range(samples)]
    S = np.linalg.cholesky(P).T  # ||z||_P = ||S z||
    omega = 0.0
    for i in range(samples):
        f_i = np.asarray(f(X[i], U[i]), dtype=float).ravel()
        for v in (Vs[i % Vs.shape[0]], Vs[(i * 7 + 3) % Vs.shape[0]]):
            e = np.asarray(F(X[i], U[i], v), dtype=float).ravel() - f_i
            omega = max(omega, float(np.linalg.norm(S @ e)))
    return lipschitz_constant_p(J, P), omega


def _lipschitz_run(c: Mapping[str, Any], label: str, s: Mapping[str, Any], Q: np.ndarray,
                   R: np.ndarray, N: int, lo: np.ndarray, hi: np.ndarray, x_max: np.ndarray,
                   u_max: np.ndarray, box: Any, x0: np.ndarray, steps: int, spec: RunSpec,
                   theta: np.ndarray, disturbance: Any) -> tuple[Any, dict[str, Any]]:
    """Algorithm 5.1 on ``xdot = F(x, u, v_c)``: terminal ingredients (Remark 5.1), ``L``
    and ``omega_bar`` given or sampled, the conditions (5.12); the plant integrates
    ``F(x, u, theta*)`` by RK4 (20 substeps per period)."""
    import casadi as ca

    from ampc.control import LipschitzNMPCConfig, LipschitzRobustNMPC
    from ampc.control.lipschitz_nmpc import (
        feasibility_conditions,
        linearise,
        terminal_ingredients,
        terminal_level_bounds,
    )
    from ampc.models import AffineNonlinearSystem, NonlinearPlant, discretise_rk4
    from ampc.sim import simulate

    F = expression_rhs_of(s)
    n, m = x_max.size, u_max.size
    dt = float(s.get("dt", 1.0))
    v_c = 0.5 * (lo + hi)
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    f = ca.Function("f", [x, u], [F(x, u, v_c)])
    zx, zu = np.zeros(n), np.zeros(m)
    A, B = linearise(f, zx, zu)
    ti = terminal_ingredients(A, B, Q, R, kappa=float(c.get("kappa", 0.1)))
    xb, ub = (-x_max, x_max), (-u_max, u_max)
    eps = (float(c["epsilon"]) if "epsilon" in c else
           0.5 * min(terminal_level_bounds(ti.P, ti.K, zx, zu, xb, ub).values()))
    sampled: dict[str, Any] = {}
    if "L" not in c or "omega_bar" not in c:
        L_s, w_s = _sampled_constants(F, f, ti.P, x_max, u_max, lo, hi,
                                      int(c.get("samples", 2000)))
        sampled = {"L_sampled": L_s, "omega_bar_sampled": w_s}
    L = float(c["L"]) if "L" in c else sampled["L_sampled"]
    omega = float(c["omega_bar"]) if "omega_bar" in c else sampled["omega_bar_sampled"]
    conditions = feasibility_conditions(P=ti.P, Q_bar=ti.Q_bar, L=L, delta=dt, horizon=N * dt,
                                        omega_bar=omega, epsilon=eps, x_r=zx, x_bounds=xb)
    try:
        ctrl = LipschitzRobustNMPC(
            f, x_r=zx, u_r=zu, x_bounds=xb, u_bounds=ub, Q=Q, R=R, P=ti.P, K=ti.K,
            epsilon=eps, L=L, omega_bar=omega, delta=dt, horizon_steps=N,
            config=LipschitzNMPCConfig(solver=c.get("solver", "ipopt")), name=label)
    except ValueError as exc:  # e.g. the tightened constraints (5.11) are empty
        from ampc.experiments.config import ConfigError

        raise ConfigError(f"controller {c['label']!r} (lipschitz_nmpc): {exc}; with L = "
                          f"{L:.4g}, omega_bar = {omega:.4g} the horizon {N} x dt {dt} is "
                          "too long for the constraints (shorten it, or narrow the "
                          "parameter set)") from None
    true_rhs = ca.Function("f_true", [x, u], [F(x, u, theta)])
    true_step = discretise_rk4(true_rhs, dt, 20)
    names = system_names(s, n, m, lo.size)
    names.pop("parameter_names", None)
    plant_system = AffineNonlinearSystem(true_step, None, n, m, **names)
    plant = NonlinearPlant(plant_system, disturbance=disturbance, dt=dt)
    res = simulate(plant, ctrl, x0, steps, constraints=box,
                   seed=spec.seed, progress=spec.progress, weights=(Q, R))
    return res, {"conditions": conditions, "L": L, "omega_bar": omega, "epsilon": eps,
                 "L_given": "L" in c, "omega_bar_given": "omega_bar" in c, **sampled}


def _nonlinear_mpc_run(c: Mapping[str, Any], label: str, system: Any, Q: np.ndarray,
                       R: np.ndarray, N: int, lo: np.ndarray, hi: np.ndarray,
                       x_max: np.ndarray, u_max: np.ndarray, box: Any, x0: np.ndarray,
                       steps: int, spec: RunSpec, plant: Any) -> Any:
    """A nominal :class:`~ampc.control.NonlinearMPC` on ``f + g theta`` (2.12), its terminal
    weight the DARE solution of the model linearised at the origin."""
    import casadi as ca

    from ampc.control import NonlinearMPC, dare_terminal
    from ampc.sets import Polytope
    from ampc.sim import simulate

    theta = _mat(c["theta"]) if "theta" in c else 0.5 * (lo + hi)
    x, u = ca.SX.sym("x", system.n_x), ca.SX.sym("u", system.n_u)
    nxt = system.F_fun(x, u, theta, ca.DM.zeros(system.n_x))
    jac = ca.Function("linearisation", [x, u], [ca.jacobian(nxt, x), ca.jacobian(nxt, u)])
    A, B = (np.asarray(M, dtype=float) for M in jac(np.zeros(system.n_x),
                                                   np.zeros(system.n_u)))
    P, _ = dare_terminal(A, B, Q, R)
    ctrl = NonlinearMPC(system, Q, R, N, terminal_cost=P,
                        state_constraints=Polytope.box(-x_max, x_max),
                        input_constraints=Polytope.box(-u_max, u_max), v_nominal=theta,
                        solver=c.get("solver", "ipopt"), name=label)
    return simulate(plant, ctrl, x0, steps, constraints=box, seed=spec.seed,
                    progress=spec.progress, weights=(Q, R))


def _run_unicycle(doc: Mapping[str, Any], label_suffix: str, spec: RunSpec, steps: int,
                  r_star: float, on_controller: OnController = None) -> ExperimentOutput:
    from ampc.control import ALMPC, RMPC, ALMPCConfig
    from ampc.estimation import DeadZoneRLS
    from ampc.models import AGVPlant, PathReference, trigonometric_path
    from ampc.models.agv import agv_regression, input_error, position_error
    from ampc.sets import Polytope
    from ampc.sim import ConstraintSpec, Premises, UniformBall, simulate

    s, unc = doc["system"], doc["uncertainty"]
    lo = float(unc["parameter_set"]["lower"][0])
    hi = float(unc["parameter_set"]["upper"][0])
    dist = unc.get("disturbance", {"type": "none"})
    d_max = float(dist.get("radius", 0.0)) if dist["type"] == "disc" else 0.0
    true_dist = doc.get("plant", {}).get("disturbance", dist)
    d_true = float(true_dist.get("radius", 0.0)) if true_dist["type"] == "disc" else 0.0
    kind = (true_dist.get("distribution", "uniform_disc") if true_dist["type"] == "disc"
            else "none")
    # Assumption 6.1: r* in R_0 and ||d|| <= d_check, d = [d_x, d_y, 0]
    premises = Premises(parameter_set=Polytope.box([lo], [hi]),
                        disturbance_set=UniformBall(d_max, 3))
    ref = PathReference(trigonometric_path(_mat(s["waypoints"]), float(s["period"])),
                        name=str(doc["name"]))
    offset = _mat(s.get("start_offset", [0.0, 0.0, 0.0]))
    eta0 = ref.state(np.array([0.0]))[0] + offset
    results, metrics, audit = {}, {}, {}
    input_bounds: list[tuple[float, float]] = []
    for c in doc["controllers"]:
        label = c["label"] + label_suffix
        settings = {k: v for k, v in c.items() if k not in ("type", "label", "estimator")}
        cfg = ALMPCConfig(**settings, r_nominal=0.5 * (lo + hi), sigma_max=0.5 * (hi - lo))
        plant = AGVPlant(r_star, dt=cfg.dt, disturbance_bound=d_true, disturbance=kind)
        if c["type"] == "almpc":
            ctrl: Any = ALMPC(cfg, ref, name=label)
            est = DeadZoneRLS(cfg.r_nominal, cfg.sigma_max, d_max,
                              functools.partial(agv_regression, dt=cfg.dt))
        else:
            ctrl, est = RMPC(cfg, ref, name=label), None
        if on_controller is not None and not on_controller(label, ctrl):
            continue
        box = Polytope.box([-cfg.v_max, -cfg.omega_max], [cfg.v_max, cfg.omega_max])
        input_bounds = [(-cfg.v_max, cfg.v_max), (-cfg.omega_max, cfg.omega_max)]
        res = simulate(plant, ctrl, eta0, steps, estimator=est,
                       constraints=ConstraintSpec(input=box), seed=spec.seed,
                       progress=spec.progress, premises=premises)
        results[label] = res
        eta_s = ref.state(np.arange(steps + 1) * res.dt)
        u_s = ref.input(np.arange(steps + 1) * res.dt)
        pe = np.array([position_error(res.state[i], eta_s[i]) for i in range(steps + 1)])
        du = np.array([input_error(res.input[i], u_s[i], eta_s[i, 2] - res.state[i, 2], r_star)
                       for i in range(steps)])  # u_e of (6.8)
        metrics[label] = {
            "J_p": 0.02 * float(np.sum(pe**2)) + 0.1 * float(np.sum(du**2)),
            "MSE_x": float(np.sum(pe**2) / steps),
            "MSE_u": float(np.sum(du**2) / steps),
        }
        if res.theta_hat is not None:  # the learned head-point distance at the end
            metrics[label]["r_hat"] = float(res.theta_hat[-1, 0])
        audit[label] = res.audit.as_dict()
    return ExperimentOutput(results=results, metrics=metrics, audit=audit,
                            extra={"input_bounds": input_bounds})


def run_document(doc: Mapping[str, Any], spec: RunSpec, *, label_suffix: str = "",
                 sample_truth: bool = False, on_controller: OnController = None
                 ) -> ExperimentOutput:
    """The closed loops of one validated configuration document.

    Parameters
    ----------
    doc
        A document of :attr:`ampc.experiments.config.UserConfig.points` (validated).
    spec
        Seed (the plant's disturbances and drift, and a sampled truth), ``quick``
        (``simulation.quick_steps``), progress bars.
    label_suffix
        Appended to every controller label (`` @ key=value`` of a sweep point).
    sample_truth
        Draw the true parameter uniformly in the parameter set from the seed.
    on_controller
        Called with ``(label, controller)`` once each controller is built, before its
        closed loop; the loop runs only when it returns true (``ampc export`` builds a
        controller this way without running any loop).
    """
    sim = doc["simulation"]
    steps = int(sim.get("quick_steps", min(sim["steps"], 5))) if spec.quick else int(
        sim["steps"])
    kind = doc["system"]["kind"]
    unc = doc["uncertainty"]
    truth = _mat(unc["true_parameter"]) if "true_parameter" in unc else None
    if "true_parameter" in doc.get("plant", {}):
        truth = _mat(doc["plant"]["true_parameter"])
    if sample_truth:
        p = len(unc["parameter_set"].get("lower", unc["parameter_set"].get("center", [])))
        if unc["parameter_set"]["type"] == "polytope":
            p = len(unc["parameter_set"]["A"][0])
        S = build_set("uncertainty.parameter_set", unc["parameter_set"], p)
        truth = _sample_in(S, np.random.default_rng([int(spec.seed), 7]))
    if kind == "linear_parametric":
        assert truth is not None  # validated
        output = _run_linear(doc, label_suffix, spec, steps, truth, on_controller)
    elif kind in NONLINEAR_KINDS:
        output = _run_affine(doc, label_suffix, spec, steps, truth, on_controller)
    else:
        assert truth is not None
        output = _run_unicycle(doc, label_suffix, spec, steps, float(truth[0]),
                               on_controller)
    details = dict(output.details)
    if sample_truth:
        details["true_parameter"] = truth
    first = next(iter(output.results.values()), None)
    if first is not None and first.variables is not None:
        # the signal names and units of the columns (details.json and the report)
        names = first.names
        details["signals"] = {"states": list(names.state_labels),
                              "inputs": list(names.input_labels),
                              **({"outputs": list(names.output_labels)}
                                 if names.outputs else {})}
    if details != output.details:
        output = ExperimentOutput(output.results, output.metrics, output.audit,
                                  output.extra, details, output.summary_extra)
    return output


@dataclass(frozen=True)
class ConfigStudy:
    """The run and figure functions of a configuration (picklable: plain data only).

    Attributes
    ----------
    points
        ``(label, document)`` of each sweep point (one point without a sweep).
    runs_per_point
        Runs per point of a campaign (run ``i`` belongs to point ``i // runs_per_point``).
    base_seed
        Seed of run 0 of a campaign.
    sample_truth
        Draw each run's true parameter in the parameter set.
    """

    points: tuple[tuple[str, Mapping[str, Any]], ...]
    runs_per_point: int = 1
    base_seed: int = 0
    sample_truth: bool = False
    title: str = field(default="")

    def run(self, spec: RunSpec) -> ExperimentOutput:
        """The closed loops of the run ``spec`` (its point from its seed in a sweep)."""
        if len(self.points) == 1:
            label, doc = self.points[0]
        else:
            point = (int(spec.seed) - self.base_seed) // self.runs_per_point
            if not 0 <= point < len(self.points):
                raise ValueError(f"seed {spec.seed} is outside the campaign's sweep")
            label, doc = self.points[point]
        return run_document(doc, spec, label_suffix=f" @ {label}" if label else "",
                            sample_truth=self.sample_truth)

    def figures(self, output: ExperimentOutput, out_dir: Path) -> list[str]:
        """States and inputs of every controller (``closed_loop.png``)."""
        from ampc.plots import state_input_figure

        bounds = output.extra.get("input_bounds")
        sets = output.extra.get("input_sets")
        if bounds is None and sets and sets[0] is not None:
            V = np.asarray(sets[0].vertices)
            bounds = list(zip(V.min(axis=0), V.max(axis=0), strict=True))
        state_input_figure(output.results, Path(out_dir) / FIGURE, input_bounds=bounds,
                           title=self.title or None)
        return [FIGURE]


def _metric_names(kind: str) -> tuple[str, ...]:
    return {"linear_parametric": ("J", "solves", "set_size"),
            "affine_nonlinear": ("J_p", "H_s", "solves"),
            "nonlinear": ("J_p", "H_s", "solves"),
            "unicycle": ("J_p", "MSE_x", "MSE_u", "r_hat")}[kind]


def config_experiment(config: UserConfig, *, campaign: bool = False) -> Experiment:
    """The (unregistered) experiment of a configuration: ``ampc run --config`` runs its
    base document; with ``campaign=True`` its sweep points and campaign settings."""
    doc = config.document
    camp = doc.get("campaign", {}) if campaign else {}
    points = config.points if campaign else (("", config.document),)
    title = str(doc.get("title", f"configuration {doc['name']}"))
    study = ConfigStudy(points=tuple(points), runs_per_point=int(camp.get("runs", 1)),
                        base_seed=int(camp.get("seed", 0)),
                        sample_truth=bool(camp.get("sample_true_parameter", False)),
                        title=title)
    labels = tuple(c["label"] + (f" @ {label}" if label else "")
                   for label, d in points for c in d["controllers"])
    source = f"configuration file {config.source}" if config.source else "configuration"
    return Experiment(
        name=config.name, title=title, thesis_reference=f"user system ({source})",
        thesis={}, controllers=labels, metrics=_metric_names(doc["system"]["kind"]),
        run=study.run, figures=study.figures,
    )


class ReportFolderWarning(UserWarning):
    """A folder next to the run holds a ``summary.json`` that is not an ampc summary: it is
    left out of ``report.md`` (the run itself is not affected)."""


def _report_summaries(out_dir: Path) -> list[dict[str, Any]]:
    from ampc.experiments.results import SUMMARY_FILE, load_summary

    summaries = []
    for folder in sorted(p for p in out_dir.iterdir() if p.is_dir()):
        if folder.name.startswith(".") or not (folder / SUMMARY_FILE).is_file():
            continue
        try:
            summaries.append(load_summary(folder))
        except (OSError, ValueError) as exc:  # not a run folder of ampc's
            reason = " ".join(str(exc).split())
            warnings.warn(f"{reason}: left out of {out_dir / 'report.md'}",
                          ReportFolderWarning, stacklevel=3)
    return summaries


def run_config(config: UserConfig, out_dir: str | os.PathLike[str], *, seed: int | None = None,
               quick: bool = False, progress: bool = False) -> Path:
    """Run a configuration once: ``OUT/NAME/`` and ``OUT/report.md``; the run folder.

    ``seed`` defaults to ``simulation.seed`` (0). The report is rebuilt from every run
    folder in ``out_dir`` (this one included); a folder whose ``summary.json`` is not an
    ampc summary is left out with a :class:`ReportFolderWarning` naming it.
    """
    from ampc.experiments.report import write_report
    from ampc.experiments.results import write_run

    experiment = config_experiment(config)
    seed = int(config.document["simulation"].get("seed", 0)) if seed is None else int(seed)
    spec = RunSpec(seed=seed, quick=quick, parameters={}, progress=progress)
    output = experiment.run(spec)
    folder = write_run(experiment, spec, output, out_dir)
    write_report(out_dir, _report_summaries(Path(out_dir)))
    return folder


def run_config_campaign(
    config: UserConfig, out_dir: str | os.PathLike[str], *, workers: int | None = None,
    scheduler: str | None = None, quick: bool = False, progress: bool = False,
    retry_failed: bool = False, worker_timeout: float | None = None,
) -> Any:
    """The campaign of a configuration (its ``campaign`` key) into ``out_dir``.

    Returns the :class:`~ampc.experiments.campaign.CampaignSummary`; ``workers`` and
    ``scheduler`` default to the file's ``campaign.workers`` (2) and
    ``campaign.scheduler``, ``worker_timeout`` to ``campaign.worker_timeout`` (60 s); the
    runs are limited by ``campaign.max_runs``.

    Raises
    ------
    ValueError
        When the configuration has no ``campaign`` key.
    """
    from ampc.experiments.campaign import run_campaign

    camp = config.document.get("campaign")
    if camp is None:
        raise ValueError("the configuration has no 'campaign' key (campaign.runs is needed)")
    experiment = config_experiment(config, campaign=True)
    total = int(camp["runs"]) * len(config.points)
    return run_campaign(
        experiment, total, out_dir,
        workers=int(workers if workers is not None else camp.get("workers", 2)),
        scheduler=scheduler if scheduler is not None else camp.get("scheduler"),
        quick=quick, base_seed=int(camp.get("seed", 0)), progress=progress,
        sample=False, retry_failed=retry_failed, definition=config.digest,
        max_runs=int(camp.get("max_runs", 100_000)),
        worker_timeout=float(worker_timeout if worker_timeout is not None
                             else camp.get("worker_timeout", 60.0)),
    )


class _Built(Exception):
    def __init__(self, controller: Any) -> None:
        super().__init__("built")
        self.controller = controller


def config_controller(config: UserConfig, label: str) -> Any:
    """The controller labelled ``label`` of a configuration file, built, no loop run.

    The controller of the base document (the first sweep point), built as
    ``ampc run --config`` builds it.

    Raises
    ------
    KeyError
        No controller has that label (the message lists the labels).
    """
    doc = config.points[0][1]
    labels = [str(c["label"]) for c in doc["controllers"]]
    if label not in labels:
        raise KeyError(f"no controller labelled {label!r} in {config.name!r} "
                       f"(labels: {', '.join(repr(x) for x in labels)})")

    def take(name: str, controller: Any) -> bool:
        if name == label:
            raise _Built(controller)
        return False

    try:
        run_document(doc, RunSpec(seed=0, quick=True), on_controller=take)
    except _Built as built:
        return built.controller
    raise KeyError(f"controller {label!r} was not built")  # pragma: no cover
