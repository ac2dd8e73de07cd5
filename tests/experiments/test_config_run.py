"""The example configuration files reproduce the example scripts' closed loops, through
the usual result files; the runs of a configured sweep belong to their points (the
campaign on a local Dask cluster is tested once, in tests/cli/test_config_cli.py)."""

from __future__ import annotations

import copy
import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ampc.experiments.config import ConfigError, load_config, validate_config
from ampc.experiments.registry import RunSpec
from ampc.experiments.results import SUMMARY_KEYS, audit_problems, load_summary
from ampc.experiments.user_config import (
    FIGURE,
    config_experiment,
    run_config,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

#: Per example: the metrics its script prints, each with the printed precision.
PRINTED = {
    "cstr": {"J_p": ("J_p", 5e-5, 0.0), "H_s": ("H_s", 5e-3, 0.0)},
    "mass_spring_damper": {"J": ("J", 5e-5, 0.0)},
    "pendulum_drift": {"J_p": ("J_p", 5e-5, 0.0), "H_s": ("H_s", 5e-3, 0.0)},
    "unicycle_waypoints": {"J_p": ("J_p", 5e-5, 0.0), "MSE_x": ("MSE_x", 0.0, 5e-3),
                           "MSE_u": ("MSE_u", 0.0, 5e-3)},
    "van_der_pol": {"J_p": ("J_p", 5e-5, 0.0), "H_s": ("H_s", 5e-3, 0.0)},
}


def _script_metrics(name: str, tmp_path: Path, capsys) -> dict[str, dict[str, float]]:
    """Run the example script's --quick form and read the metrics it prints per label."""
    spec = importlib.util.spec_from_file_location(f"ampc_cfg_example_{name}",
                                                  EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    assert module.main(["--quick", "--out", str(tmp_path / "script")]) == 0
    printed: dict[str, dict[str, float]] = {}
    for line in capsys.readouterr().out.splitlines():
        if "audit {" not in line:
            continue
        head = line.split("audit {", 1)[0]
        first = re.search(r"\s(J|J_p) = ", head)
        label = head[: first.start()].strip()
        printed[label] = {k: float(v) for k, v in
                          re.findall(r"(\w+) = +([-+0-9.e]+)", head[first.start():])}
    return printed


@pytest.mark.parametrize("name", sorted(PRINTED))
def test_example_config_reproduces_the_script(name, tmp_path, capsys):
    printed = _script_metrics(name, tmp_path, capsys)
    config = load_config(EXAMPLES / f"{name}.yaml")
    folder = run_config(config, tmp_path / "results", quick=True)
    summary = load_summary(folder)
    assert set(SUMMARY_KEYS) <= set(summary) and summary["quick"] is True
    assert audit_problems(summary["audit"]) == [], summary["audit"]
    assert set(summary["metrics"]) == set(printed)
    for label, values in printed.items():
        for metric, (key, atol, rtol) in PRINTED[name].items():
            ours = summary["metrics"][label][key]
            assert ours == pytest.approx(values[metric], abs=atol, rel=rtol), (label, metric)
    assert (folder / FIGURE).is_file() and (folder / "trajectories.npz").is_file()
    with np.load(folder / "trajectories.npz") as npz:
        label = next(iter(printed))
        steps = config.document["simulation"]["quick_steps"]
        assert npz[f"{label}/state"].shape[0] == steps + 1
    report = (tmp_path / "results" / "report.md").read_text(encoding="utf-8")
    assert config.name in report


def test_pendulum_config_records_its_terminal_check(tmp_path):
    config = load_config(EXAMPLES / "pendulum_drift.yaml")
    output = config_experiment(config).run(RunSpec(seed=0, quick=True))
    assert all(a["assumptions_hold"] == 1 for a in output.audit.values())
    assert all(v["terminal_ingredients_hold"] for v in output.details["assumptions"].values())


def _small(**campaign) -> dict:
    """The shared small configuration with a ``campaign`` key."""
    doc = yaml.safe_load((EXAMPLES.parent / "tests" / "data" / "config_toy.yaml")
                         .read_text(encoding="utf-8"))
    return {**doc, "name": "small-campaign", "campaign": campaign}


def test_sweep_runs_map_to_their_points_in_process():
    """Run i of a sweep campaign simulates point i // runs with seed base + i."""
    doc = _small(runs=2, seed=5, sweep={"uncertainty.true_parameter": [[0.5], [-0.5]]})
    config = validate_config(doc)
    experiment = config_experiment(config, campaign=True)
    out = experiment.run(RunSpec(seed=5 + 3, quick=True))     # run 3: point 1
    (label,) = out.metrics
    assert label == "MPC @ true_parameter=[-0.5]"
    truth = out.results[label].true_parameter
    assert np.allclose(truth, -0.5)
    with pytest.raises(ValueError, match="outside the campaign's sweep"):
        experiment.run(RunSpec(seed=5 + 4, quick=True))


def test_sampled_truth_lies_in_the_parameter_set():
    doc = _small(runs=3, sample_true_parameter=True)
    experiment = config_experiment(validate_config(doc), campaign=True)
    drawn = []
    for seed in range(3):
        out = experiment.run(RunSpec(seed=seed, quick=True))
        theta = np.asarray(out.details["true_parameter"])
        assert -1.0 <= theta[0] <= 1.0
        assert np.allclose(out.results["MPC"].true_parameter, theta)
        drawn.append(float(theta[0]))
    assert len(set(drawn)) == 3  # different seeds, different truths


def test_other_sets_estimators_and_constraints_build_and_run_clean():
    """Ellipsoidal Theta_0, zonotopic W, polytopic state set, mixed rows, the filtered RLS
    estimator, Remark 3.4 and the nominal MPC with its invariant terminal set."""
    doc = {
        "name": "other-sets",
        "system": {"kind": "linear_parametric", "dt": 0.2,
                   "A0": [[1.0, 0.2], [-0.2, 0.92]], "B0": [[0.0], [0.2]],
                   "A": [[[0.0, 0.0], [-0.2, 0.0]], [[0.0, 0.0], [0.0, -0.2]]],
                   "B": [[[0.0], [0.0]], [[0.0], [0.0]]]},
        "constraints": {
            "state": {"type": "polytope", "A": [[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1]],
                      "b": [2, 2, 2, 2, 3]},
            "input": {"type": "box", "lower": [-1.5], "upper": [1.5]},
            "mixed": {"F": [[0.2, 0.0]], "G": [[0.5]]}},
        "uncertainty": {
            "parameter_set": {"type": "ellipsoid", "center": [0.0, 0.0],
                              "shape": [[0.16, 0.0], [0.0, 0.04]]},
            "true_parameter": [0.3, -0.1],
            "disturbance": {"type": "zonotope", "center": [0.0, 0.0],
                            "generators": [[0.003, 0.001], [0.0, 0.003]]}},
        "initial_state": [0.5, 0.0],
        "cost": {"Q": [[1, 0], [0, 1]], "R": [[0.1]]},
        "controllers": [
            {"type": "adaptive_elastic_tube", "label": "Remark 3.4", "simplified": True,
             "estimator": {"type": "polytopic"}},
            {"type": "homothetic_tube", "label": "homothetic",
             "estimator": {"type": "polytopic", "directions": "exact"}},
            {"type": "nominal", "label": "nominal", "terminal_set": "maximal_invariant"}],
        "simulation": {"steps": 20, "quick_steps": 4},
    }
    # filtered RLS learns nothing under a disturbance (Lemma 3.1): refused with the reason
    rls = copy.deepcopy(doc)
    rls["controllers"][0]["estimator"] = {"type": "filtered_rls", "lam": 0.5}
    with pytest.raises(ConfigError, match="cannot learn under the declared disturbance"):
        validate_config(rls)
    without = copy.deepcopy(rls)
    del without["uncertainty"]["disturbance"]
    validate_config(without)
    config = validate_config(doc)
    assert config.n_theta == 2
    output = config_experiment(config).run(RunSpec(seed=3, quick=True))
    assert set(output.metrics) == {"Remark 3.4", "homothetic", "nominal"}
    assert audit_problems({k: dict(v) for k, v in output.audit.items()}) == []
    for label in ("Remark 3.4", "homothetic"):
        assert output.audit[label]["estimator_excluded_truth"] == 0
        assert output.metrics[label]["set_size"] is not None
    # the disturbance realisations lie in the zonotope W
    from ampc.sets import Zonotope

    W = Zonotope([0.0, 0.0], [[0.003, 0.001], [0.0, 0.003]])
    result = output.results["nominal"]
    A = np.array([[1.0, 0.2], [-0.2 - 0.2 * 0.3, 0.92 + 0.2 * 0.1]])
    B = np.array([[0.0], [0.2]])
    w = result.state[1:] - result.state[:-1] @ A.T - result.input @ B.T
    assert all(W.contains(wk, tol=1e-9) for wk in w)
