"""Fast toy experiments for the machinery tests (results files, CLI, campaigns).

Not a test module itself (no ``test_`` prefix). It is imported by name
(``ampc_toy_experiments``) with its folder on ``sys.path``/``PYTHONPATH``, by the tests,
by ``python -m ampc`` subprocesses and by Dask workers, through the environment variable
``AMPC_EXPERIMENT_MODULES``; it must be imported under that one name only.

* ``toy-ok``: a scalar plant ``x+ = a x + u`` under ``u = -k x``, deterministic in the seed.
* ``toy-fail``: like ``toy-ok`` but raises for odd seeds.
* ``toy-slow``: like ``toy-ok`` but sleeps ``TOY_SLOW_SECONDS`` per run (for the kill test).
* ``toy-nan``: a metric that is NaN (strict JSON check).
* ``toy-audit``: like ``toy-ok`` but its audit reports constraint violations (exit 3).
* ``toy-flaky``: like ``toy-ok`` but fails while a file ``fail-SEED`` exists in the folder
  ``TOY_FLAKY_DIR`` (for the retry of failed campaign runs).

Every toy declares its parameter ``a`` (a float in [0, 1.5]) through
:class:`ToyParameters`, except ``toy-nan``, which keeps the older ``parameter_names``
form (names checked, values passed on).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ampc.control import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.experiments.registry import (
    Experiment,
    ExperimentOutput,
    ExperimentParameters,
    RunSpec,
    parameter,
    register,
)
from ampc.models import Plant
from ampc.plots import state_input_figure
from ampc.sim.result import Audit, SimulationResult


class ToyPlant(Plant):
    """``x+ = a x + u + w`` with a small seeded disturbance ``w``."""

    n_x = 1
    n_u = 1

    def __init__(self, a: float, seed: int) -> None:
        self.a = a
        self.rng = np.random.default_rng(seed)

    def step(self, x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        return self.a * x + u + 0.01 * self.rng.standard_normal(1)


class ToyController(Controller):
    """``u = -k x``, clipped to [-1, 1]."""

    n_x = 1
    n_u = 1
    name = "P"

    def __init__(self, gain: float) -> None:
        self.gain = gain

    def reset(self, x0: np.ndarray) -> None:
        pass

    def act(self, x, k, estimate=None) -> ControlAction:
        t0 = time.perf_counter()
        u = np.clip(-self.gain * x, -1.0, 1.0)
        info = SolveInfo(status=SolveStatus.NO_SOLVE, solve_time=time.perf_counter() - t0)
        return ControlAction(inputs=u[None, :], info=info)


def toy_result(seed: int, steps: int, a: float = 0.9, gain: float = 0.5) -> SimulationResult:
    """A hand-made closed loop of the toy plant and controller."""
    plant, controller = ToyPlant(a, seed), ToyController(gain)
    x = np.array([1.0 + 0.1 * (seed % 7)])
    controller.reset(x)
    states, inputs, times, costs, infos = [x], [], [], [], []
    for k in range(steps):
        action = controller.act(x, k)
        u = action.inputs[0]
        x = plant.step(x, u, k)
        states.append(x)
        inputs.append(u)
        times.append(action.info.solve_time)
        costs.append(float(x @ x))
        infos.append(action.info)
    return SimulationResult(
        controller="P",
        dt=1.0,
        time=np.arange(steps + 1, dtype=float),
        state=np.array(states),
        input=np.array(inputs),
        sampled=np.ones(steps, dtype=bool),
        solve_time=np.array(times),
        solver_status=np.array([i.status for i in infos], dtype=object),
        cost=np.array(costs),
        theta_hat=None,
        set_size=None,
        true_parameter=None,
        infos=tuple(infos),
        audit=Audit(),
    )


@dataclass(frozen=True)
class ToyParameters(ExperimentParameters):
    """The toy's pole ``a``."""

    a: float = parameter(0.9, ge=0.0, le=1.5, doc="pole of the toy plant")


def _output(spec: RunSpec) -> ExperimentOutput:
    steps = 5 if spec.quick else 12
    a = float(spec.parameters.get("a", 0.9))
    result = toy_result(spec.seed, steps, a=a)
    j = float(np.sum(result.state[:-1, 0] ** 2 + result.input[:, 0] ** 2))
    metrics = {"P": {"J": j, "seed": float(spec.seed), "a": a}}
    return ExperimentOutput(results={"P": result}, metrics=metrics, audit={})


def _run_ok(spec: RunSpec) -> ExperimentOutput:
    return _output(spec)


def _run_fail(spec: RunSpec) -> ExperimentOutput:
    if spec.seed % 2 == 1:
        raise ValueError(f"toy failure on seed {spec.seed}")
    return _output(spec)


def _run_slow(spec: RunSpec) -> ExperimentOutput:
    time.sleep(float(os.environ.get("TOY_SLOW_SECONDS", "0.5")))
    return _output(spec)


def _run_nan(spec: RunSpec) -> ExperimentOutput:
    out = _output(spec)
    metrics = {"P": {**out.metrics["P"], "undefined": float("nan"), "big": float("inf")}}
    return ExperimentOutput(results=out.results, metrics=metrics, audit={})


def _run_flaky(spec: RunSpec) -> ExperimentOutput:
    folder = os.environ.get("TOY_FLAKY_DIR")
    if folder and (Path(folder) / f"fail-{spec.seed}").exists():
        raise RuntimeError(f"toy failure while fail-{spec.seed} exists")
    return _output(spec)


def _run_audit(spec: RunSpec) -> ExperimentOutput:
    out = _output(spec)
    audit = {"P": {"constraint_violations": 2, "solver_failures": 1}}
    return ExperimentOutput(results=out.results, metrics=out.metrics, audit=audit)


def _run_premise(spec: RunSpec) -> ExperimentOutput:
    out = _output(spec)
    # the true parameter outside the prior at 2 steps; the counts of the guarantee clean
    audit = {"P": {"constraint_violations": 0, "solver_failures": 0,
                   "parameter_outside_prior": 2}}
    return ExperimentOutput(results=out.results, metrics=out.metrics, audit=audit)


def _figures(output: ExperimentOutput, out_dir: Path) -> list[str]:
    state_input_figure(
        output.results, out_dir / "toy_state_input.png", ["x"], ["u"], [(-1.0, 1.0)]
    )
    return ["toy_state_input.png"]


def _sample(rng: np.random.Generator) -> dict[str, float]:
    return {"a": float(rng.uniform(0.5, 0.95))}


def _register(name: str, run, title: str, declared: bool = True) -> Experiment:
    return register(
        Experiment(
            name=name,
            title=title,
            thesis_reference="none (test toy)",
            thesis={"P": {"J": 1.0}},
            controllers=("P",),
            metrics=("J",),
            run=run,
            figures=_figures,
            sample_parameters=_sample,
            parameters=ToyParameters if declared else None,
            parameter_names=() if declared else ("a",),
        )
    )


TOY_OK = _register("toy-ok", _run_ok, "toy closed loop")
TOY_FAIL = _register("toy-fail", _run_fail, "toy that fails on odd seeds")
TOY_SLOW = _register("toy-slow", _run_slow, "toy that sleeps")
TOY_NAN = _register("toy-nan", _run_nan, "toy with non-finite metrics", declared=False)
TOY_AUDIT = _register("toy-audit", _run_audit, "toy whose audit is not clean")
TOY_FLAKY = _register("toy-flaky", _run_flaky, "toy that fails while a marker file exists")
TOY_PREMISE = _register("toy-premise", _run_premise, "toy whose run broke a premise")
