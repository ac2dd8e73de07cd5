"""Configuration files with named signals and expression dynamics.

* ``kind: nonlinear``: dynamics as expressions of the named states, inputs, parameters,
  refused with the key path and the column; a continuous-time Van der Pol runs from the
  file alone with named, unit-carrying columns and figure axes;
* ``linear_parametric`` with ``time: continuous`` is sampled by the exact ZOH (an
  uncertain ``A`` is refused with the reason); names are validated.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import scipy.signal as ss

from ampc.experiments.config import ConfigError, validate_config
from ampc.experiments.registry import RunSpec
from ampc.experiments.results import audit_problems, load_summary
from ampc.experiments.user_config import config_experiment, run_config

VDP = {
    "name": "vdp",
    "system": {
        "kind": "nonlinear", "states": ["x1", "x2"], "inputs": ["u"],
        "parameters": ["theta"], "constants": {"mu": 0.5},
        "units": {"x1": "m", "x2": "m/s", "u": "N", "time": "s"},
        "time": "continuous", "dt": 0.1, "discretisation": {"method": "euler"},
        "dynamics": ["x2", "-x1 + mu*(1 - x1**2)*x2 + u + theta*x1"],
        "outputs": {"position": "x1"},
    },
    "uncertainty": {"parameter_set": {"type": "box", "lower": [-0.2], "upper": [0.2]},
                    "true_parameter": [0.1]},
    "constraints": {"state": {"type": "box", "lower": [-2, -2], "upper": [2, 2]},
                    "input": {"type": "box", "lower": [-2], "upper": [2]}},
    "initial_state": [0.5, 0.0],
    "horizon": 4,
    # terminal ingredients of design_terminal_ingredients for this model (a minute to
    # design); the run checks them again (assumptions_hold)
    "controllers": [{"type": "self_triggered_minmax", "label": "ST-AMPC",
                     "terminal": {"P": [[6371.021994203944, 1788.95240544947],
                                        [1788.95240544947, 2473.7611693952263]],
                                  "K": [[-1.3316883507208315, -1.9560921668194038]],
                                  "S": [[2.4561721140406254, 0.6870851105762837],
                                        [0.6870851105762837, 0.957212976219022]],
                                  "level": 1.0}}],
    "simulation": {"steps": 6, "quick_steps": 3},
}


def _refused(doc) -> str:
    with pytest.raises(ConfigError) as info:
        validate_config(doc)
    message = str(info.value)
    assert "\n" not in message
    return message


def _with(path: str, value):
    doc = copy.deepcopy(VDP)
    node = doc
    *head, last = path.split(".")
    for key in head:
        node = node[int(key)] if key.isdigit() else node[key]
    node[int(last) if last.isdigit() else last] = value
    return doc


@pytest.mark.parametrize("expr, message", [
    ("__import__('os')", "system.dynamics[1]: column 1: '__import__' is not a function"),
    ("x1.real", "system.dynamics[1]: column 1: not allowed here: attribute access"),
    ("lambda: x1", "system.dynamics[1]: column 1: not allowed here: lambdas"),
    ("-x1 + mu2*x2", "system.dynamics[1]: column 7: unknown name 'mu2' (declared: x1, x2, u, "
                     "theta, mu)"),
    ("x1 +", "system.dynamics[1]: syntax error"),
    ("theta**2", "system.dynamics: the sampled model is not affine in the parameters theta"),
])
def test_refused_expressions_name_the_key_and_column(expr, message):
    assert _refused(_with("system.dynamics.1", expr)).startswith(message)


def test_schema_level_refusals_of_the_nonlinear_kind():
    assert _refused(_with("system.states", ["x1", "x 2"])).startswith("system.states[1]:")
    assert "expected 2 expressions" in _refused(_with("system.dynamics", ["x2"]))
    assert "declared twice" in _refused(_with("system.inputs", ["x1"]))
    assert "not a name of the model" in _refused(_with("system.units", {"q": "m"}))
    rk4 = _with("system.discretisation", {"method": "rk4", "substeps": 2})
    assert "method: euler with substeps: 1" in _refused(rk4)


def test_van_der_pol_runs_from_the_file_with_named_columns(tmp_path):
    folder = run_config(validate_config(VDP), tmp_path, quick=True)
    summary = load_summary(folder)
    audit = summary["audit"]["ST-AMPC"]
    assert not audit_problems(summary["audit"]) and audit["assumptions_hold"] == 1
    arrays = np.load(folder / "trajectories.npz")
    assert list(arrays["ST-AMPC/state_labels"]) == ["x1 [m]", "x2 [m/s]"]
    assert list(arrays["ST-AMPC/input_labels"]) == ["u [N]"]
    assert list(arrays["ST-AMPC/output_labels"]) == ["position"]
    np.testing.assert_allclose(arrays["ST-AMPC/output"][:, 0], arrays["ST-AMPC/state"][:-1, 0])
    details = json.loads((folder / "details.json").read_text())
    assert details["signals"] == {"states": ["x1 [m]", "x2 [m/s]"], "inputs": ["u [N]"],
                                  "outputs": ["position"]}
    # report.md escapes user text for Markdown: the brackets are literal, not a link
    assert r"x2 \[m/s\]" in (tmp_path / "report.md").read_text()


LINEAR = {
    "name": "di",
    "system": {"kind": "linear_parametric", "time": "continuous", "dt": 0.2,
               "states": ["p", "v"], "inputs": ["F"], "units": {"p": "m", "time": "s"},
               "A0": [[0.0, 1.0], [0.0, 0.0]], "B0": [[0.0], [1.0]],
               "B": [[[0.0], [0.3]]]},
    "uncertainty": {"parameter_set": {"type": "box", "lower": [-1], "upper": [1]},
                    "true_parameter": [0.5]},
    "constraints": {"state": {"type": "box", "lower": [-5, -5], "upper": [5, 5]},
                    "input": {"type": "box", "lower": [-1], "upper": [1]}},
    "initial_state": [1.0, 0.0],
    "controllers": [{"type": "nominal", "label": "MPC"}],
    "simulation": {"steps": 4},
}


def test_continuous_linear_system_is_sampled_by_zoh():
    output = config_experiment(validate_config(LINEAR)).run(
        RunSpec(seed=0, quick=False, parameters={}))
    res = output.results["MPC"]
    B = np.array([[0.0], [1.0 + 0.3 * 0.5]])
    Ad, Bd, *_ = ss.cont2discrete((np.array([[0.0, 1.0], [0.0, 0.0]]), B, np.eye(2),
                                   np.zeros((2, 1))), 0.2)
    np.testing.assert_allclose(res.state[1], Ad @ res.state[0] + Bd @ res.input[0],
                               atol=1e-12)
    assert res.names.states == ("p", "v") and res.dt == 0.2


def test_continuous_linear_system_refuses_an_uncertain_a():
    doc = copy.deepcopy(LINEAR)
    doc["system"]["A"] = [[[0.1, 0.0], [0.0, 0.0]]]
    assert "not affine in theta" in _refused(doc)


def test_linear_names_are_checked():
    doc = copy.deepcopy(LINEAR)
    doc["system"]["states"] = ["p"]
    assert _refused(doc).startswith("system.states: expected 2 names")


def test_nominal_nonlinear_mpc_runs_on_the_expression_model():
    doc = copy.deepcopy(VDP)
    doc["controllers"] = [{"type": "nonlinear_mpc", "label": "NMPC", "solver": "sqp"},
                          {"type": "nonlinear_mpc", "label": "NMPC-true", "theta": [0.1]}]
    output = config_experiment(validate_config(doc)).run(
        RunSpec(seed=0, quick=True, parameters={}))
    for label in ("NMPC", "NMPC-true"):
        res = output.results[label]
        assert res.audit.clean and res.audit.constraint_violations == 0
        assert res.names.states == ("x1", "x2")
    bad = copy.deepcopy(doc)
    bad["controllers"][1]["theta"] = [0.1, 0.2]
    assert "expected a vector of 1 finite numbers" in _refused(bad)


def _lipschitz_doc(**controller):
    doc = copy.deepcopy(VDP)
    doc["system"]["discretisation"] = {"method": "rk4", "substeps": 1}  # not affine: fine
    doc["uncertainty"] = {"parameter_set": {"type": "box", "lower": [-0.02], "upper": [0.02]},
                          "true_parameter": [0.01]}
    doc["horizon"] = 5
    doc["controllers"] = [{"type": "lipschitz_nmpc", "label": "RNMPC", **controller}]
    return doc


def test_lipschitz_nmpc_runs_from_the_file_with_its_conditions_recorded():
    config = validate_config(_lipschitz_doc())
    output = config_experiment(config).run(RunSpec(seed=0, quick=True, parameters={}))
    res = output.results["RNMPC"]
    assert res.audit.constraint_violations == 0 and res.audit.solver_failures == 0
    record = output.details["assumptions"]["RNMPC"]
    assert set(record["conditions"]) == {"5.12a", "5.12b", "5.12c"}
    holds = all(c["holds"] for c in record["conditions"].values())
    assert output.audit["RNMPC"]["assumptions_hold"] == int(holds)
    assert record["L_given"] is False and record["L"] == record["L_sampled"] > 0
    given = config_experiment(validate_config(_lipschitz_doc(L=5.0, omega_bar=0.1))).run(
        RunSpec(seed=0, quick=True, parameters={}))
    record = given.details["assumptions"]["RNMPC"]
    assert record["L"] == 5.0 and record["omega_bar"] == 0.1 and "L_sampled" not in record


def test_lipschitz_nmpc_refusals_name_the_reason():
    doc = _lipschitz_doc()
    doc["system"]["time"] = "discrete"
    assert "needs system.time: continuous" in _refused(doc)
    doc = _lipschitz_doc()
    doc["uncertainty"]["drift"] = {"rate": 0.01}
    assert "constant parameter" in _refused(doc)
    doc = _lipschitz_doc()
    doc["uncertainty"]["disturbance"] = {"type": "box", "lower": [-0.01, -0.01],
                                         "upper": [0.01, 0.01]}
    assert _refused(doc).startswith("controllers[0].omega_bar: required")
    doc = _lipschitz_doc()
    doc["system"]["dynamics"][1] = "-x1 + mu*(1 - x1**2)*x2 + u + 0.1"
    assert "not an equilibrium" in _refused(doc)
    wide = _lipschitz_doc()
    wide["uncertainty"]["parameter_set"] = {"type": "box", "lower": [-0.2], "upper": [0.2]}
    wide["horizon"] = 10
    with pytest.raises(ConfigError, match="tightened box is empty"):
        config_experiment(validate_config(wide)).run(RunSpec(seed=0, quick=True,
                                                             parameters={}))


def test_van_der_pol_lipschitz_example_runs_with_its_conditions_holding(tmp_path):
    from pathlib import Path

    from ampc.experiments.config import load_config

    path = Path(__file__).resolve().parents[2] / "examples" / "van_der_pol_lipschitz.yaml"
    folder = run_config(load_config(path), tmp_path, quick=True)
    summary = load_summary(folder)
    assert not audit_problems(summary["audit"])
    assert summary["audit"]["RNMPC"]["assumptions_hold"] == 1


def test_linear_controllers_track_a_setpoint_from_the_file():
    doc = copy.deepcopy(LINEAR)
    doc["system"]["B"] = [[[0.0], [0.3]]]
    doc["constraints"]["state"] = {"type": "box", "lower": [-2, -1], "upper": [2, 1]}
    doc["controllers"] = [
        {"type": "nominal", "label": "MPC", "setpoint": [0.5], "tracked": [[1.0, 0.0]]},
        {"type": "elastic_tube", "label": "tube", "contraction": 0.97, "setpoint": [0.5],
         "tracked": [[1.0, 0.0]]}]
    doc["initial_state"] = [0.0, 0.0]
    doc["cost"] = {"Q": [[10.0, 0.0], [0.0, 1.0]], "R": [[0.1]]}
    doc["simulation"] = {"steps": 40}
    output = config_experiment(validate_config(doc)).run(
        RunSpec(seed=0, quick=False, parameters={}))
    for label in ("MPC", "tube"):
        res = output.results[label]
        assert res.audit.clean, label
        assert abs(res.state[-1, 0] - 0.5) < 2e-2, label
        assert np.max(np.abs(res.input)) == pytest.approx(1.0, abs=1e-6)  # saturated
    bad = copy.deepcopy(doc)
    bad["controllers"] = [{"type": "nominal", "label": "MPC", "setpoint": [9.0],
                           "tracked": [[1.0, 0.0]]}]
    with pytest.raises(ConfigError, match="not admissible"):
        config_experiment(validate_config(bad)).run(RunSpec(seed=0, quick=True,
                                                            parameters={}))
    assert "expected a vector of 1 finite numbers" in _refused(_with_controller(
        doc, {"type": "nominal", "label": "MPC", "setpoint": [0.5, 0.0],
              "tracked": [[1.0, 0.0]]}))


def _with_controller(doc, controller):
    out = copy.deepcopy(doc)
    out["controllers"] = [controller]
    return out
