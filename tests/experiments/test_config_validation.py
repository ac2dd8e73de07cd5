"""Configuration files are validated before any work: every kind of bad input is refused
with one line naming the offending key path and what was expected."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import jsonschema
import pytest
import yaml

from ampc.experiments.config import (
    ConfigError,
    apply_override,
    config_schema,
    load_config,
    validate_config,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
CONFIGS = sorted(EXAMPLES.glob("*.yaml"))

#: The shared small configuration (a nominal MPC on a double integrator).
BASE = yaml.safe_load((Path(__file__).resolve().parents[1] / "data" / "config_toy.yaml")
                      .read_text(encoding="utf-8"))


def _with(path: str, value):
    return apply_override(BASE, path, value)


def _refused(doc) -> str:
    with pytest.raises(ConfigError) as info:
        validate_config(doc)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_the_base_document_is_valid():
    config = validate_config(copy.deepcopy(BASE))
    assert (config.n_x, config.n_u, config.n_theta) == (2, 1, 1)
    assert config.points == (("", config.document),)


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_the_example_configs_are_valid_and_match_the_schema(path):
    config = load_config(path)
    jsonschema.Draft202012Validator(config_schema()).validate(config.document)
    assert config.name == path.stem.replace("_", "-")


def test_schema_is_a_valid_draft_2020_12_schema():
    schema = config_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    json.dumps(schema)  # plain JSON


def test_matrix_shape_names_the_key_and_both_shapes():
    message = _refused(_with("system.A0", [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0]]))
    assert message.startswith("system.A0: expected a 2x2 matrix of finite numbers, got 2x3")


def test_shape_against_n_x_and_n_u():
    assert _refused(_with("system.B0", [[0.0, 1.0], [0.1, 0.0], [0.0, 0.0]])).startswith(
        "system.B0: expected a 2xm matrix")
    assert _refused(_with("system.A", [[[0.0, 0.0], [0.1, 0.0], [0, 0]]])).startswith(
        "system.A[0]: expected a 2x2 matrix")
    assert _refused(_with("initial_state", [1.0, 0.0, 0.0])).startswith(
        "initial_state: expected a vector of 2 finite numbers")
    assert _refused(_with("constraints.input",
                          {"type": "box", "lower": [-2, -2], "upper": [2, 2]})).startswith(
        "constraints.input.lower: expected a vector of 1 finite numbers")


def test_ragged_rows_are_named():
    message = _refused(_with("system.A0", [[1.0, 0.1], [0.0]]))
    assert message.startswith("system.A0: expected a 2x2 matrix") and "rows of lengths" in message


@pytest.mark.parametrize("bad", [float("inf"), float("nan"), -float("inf")])
def test_non_finite_numbers_are_refused_with_their_path(bad):
    message = _refused(_with("system.A0", [[1.0, bad], [0.0, 1.0]]))
    assert message.startswith("system.A0[0][1]: expected a finite number")


def test_unknown_key_lists_the_allowed_keys():
    doc = copy.deepcopy(BASE)
    doc["system"]["A1"] = [[0.0]]
    message = _refused(doc)
    assert message.startswith("system: unknown key 'A1' (allowed: A, A0, B, B0, dt, inputs, kind, "
                              "parameters, states, time, units)")
    doc = copy.deepcopy(BASE)
    doc["horizn"] = 5
    assert "(top level): unknown key 'horizn'" in _refused(doc)
    doc = copy.deepcopy(BASE)
    doc["controllers"][0]["H_max"] = 2
    assert _refused(doc).startswith("controllers[0]: unknown key 'H_max' (allowed: label, ")


def test_wrong_types_and_ranges():
    assert _refused(_with("horizon", "ten")).startswith(
        "horizon: expected an integer, got \"ten\"")
    assert _refused(_with("horizon", 0)).startswith("horizon: expected a number >= 1, got 0")
    assert _refused(_with("simulation.steps", 2.5)).startswith(
        "simulation.steps: expected an integer")
    assert _refused(_with("system.A0", "eye")).startswith("system.A0: expected a list")
    assert _refused(_with("system.kind", "quadratic")).startswith(
        "system.kind: expected one of linear_parametric, affine_nonlinear, nonlinear, unicycle")
    assert _refused(_with("controllers", [{"type": "pid", "label": "x"}])).startswith(
        "controllers[0].type: expected one of nominal,")
    assert _refused(_with("name", "My System")).startswith(
        "name: expected lower-case letters, digits")
    assert _refused(_with("simulation.quick_steps", 20)).startswith(
        "simulation.quick_steps: expected at most simulation.steps = 10")


def test_missing_keys():
    doc = copy.deepcopy(BASE)
    del doc["controllers"]
    assert _refused(doc).startswith("(top level): missing key 'controllers'")
    doc = copy.deepcopy(BASE)
    del doc["uncertainty"]["true_parameter"]
    assert _refused(doc).startswith("uncertainty: missing key 'true_parameter'")


def test_empty_and_unbounded_sets():
    message = _refused(_with("uncertainty.parameter_set",
                             {"type": "box", "lower": [1.0], "upper": [-1.0]}))
    assert message.startswith("uncertainty.parameter_set: empty set, expected lower <= upper")
    message = _refused(_with("uncertainty.parameter_set",
                             {"type": "polytope", "A": [[1.0], [-1.0]], "b": [-1.0, -1.0]}))
    assert message.startswith("uncertainty.parameter_set: empty set")
    message = _refused(_with("uncertainty.parameter_set",
                             {"type": "polytope", "A": [[1.0]], "b": [1.0]}))
    assert message.startswith("uncertainty.parameter_set: expected a bounded polytope")
    message = _refused(_with("uncertainty.disturbance",
                             {"type": "box", "lower": [0.1, 0.1], "upper": [0.2, 0.2]}))
    assert message.startswith("uncertainty.disturbance: expected a set containing the origin")
    message = _refused(_with("uncertainty.parameter_set",
                             {"type": "ellipsoid", "center": [0.0], "shape": [[-1.0]]}))
    assert message.startswith("uncertainty.parameter_set.shape: expected a symmetric positive")


def test_points_outside_their_sets():
    assert _refused(_with("uncertainty.true_parameter", [1.5])).startswith(
        "uncertainty.true_parameter: expected a point of uncertainty.parameter_set")
    assert _refused(_with("initial_state", [9.0, 0.0])).startswith(
        "initial_state: expected a point of constraints.state")


def test_controller_compatibility_and_labels():
    assert _refused(_with("controllers", [{"type": "almpc", "label": "A"}])).startswith(
        "controllers[0].type: 'almpc' needs system.kind unicycle, got linear_parametric")
    twice = [{"type": "nominal", "label": "MPC"}, {"type": "nominal", "label": "MPC"}]
    assert _refused(_with("controllers", twice)).startswith(
        "controllers[1].label: 'MPC' is used twice")
    wrong = [{"type": "elastic_tube", "label": "E", "estimator": {"type": "polytopic"}}]
    assert _refused(_with("controllers", wrong)).startswith(
        "controllers[0]: unknown key 'estimator' (allowed: contraction, label, setpoint, "
        "solver,")
    feed = [{"type": "adaptive_elastic_tube", "label": "A",
             "estimator": {"type": "zonotopic"}}]
    assert _refused(_with("controllers", feed)).startswith(
        "controllers[0].estimator.type: 'zonotopic' cannot feed a adaptive_elastic_tube "
        "controller (expected polytopic or filtered_rls)")


def test_minmax_horizon_and_terminal_checks():
    doc = load_config(EXAMPLES / "pendulum_drift.yaml").document
    bad = apply_override(doc, "controllers.0.H_max", 5)
    assert _refused(bad).startswith(
        "controllers[0].H_max: expected an integer in [1, horizon - 1] = [1, 4], got 5")
    bad = apply_override(doc, "controllers.0.terminal.P", [[1.0, 0.0], [0.0, -1.0]])
    assert _refused(bad).startswith("controllers[0].terminal.P: expected a symmetric positive")
    bad = apply_override(doc, "system.g", [[[], []], [[{"coef": 1, "fn": "sin", "state": 2}],
                                                      []]])
    assert _refused(bad).startswith("system.g[1][0][0].state: expected a state index in 0..1")
    robust = apply_override(doc, "controllers.1.estimator", {"type": "zonotopic"})
    assert _refused(robust).startswith("controllers[1].estimator: a self_triggered_minmax "
                                       "controller with adaptive: false uses no estimate")
    bad = apply_override(doc, "system.g.1.0.0.fn", "exec")
    assert _refused(bad).startswith("system.g[1][0][0].fn: expected one of identity, sin")


def test_a_registered_experiment_name_is_refused():
    assert _refused(_with("name", "ch6-agv")).startswith(
        "name: 'ch6-agv' is the name of a registered experiment")


def test_sweep_points_are_each_validated():
    doc = copy.deepcopy(BASE)
    doc["campaign"] = {"runs": 2, "sweep": {"uncertainty.true_parameter": [[0.5], [3.0]]}}
    message = _refused(doc)
    assert message.startswith("campaign.sweep.uncertainty.true_parameter[1]: "
                              "uncertainty.true_parameter: expected a point")
    doc["campaign"]["sweep"] = {"system.nonexistent.x": [1]}
    assert _refused(doc).startswith("campaign.sweep.system.nonexistent.x: system.nonexistent "
                                    "is not in the configuration")
    doc["campaign"]["sweep"] = {"uncertainty.true_parameter": [[0.5], [-0.5]],
                                "horizon": [5, 8]}
    config = validate_config(doc)
    labels = [label for label, _ in config.points]
    assert labels == ["true_parameter=[0.5], horizon=5", "true_parameter=[0.5], horizon=8",
                      "true_parameter=[-0.5], horizon=5", "true_parameter=[-0.5], horizon=8"]
    assert config.points[3][1]["horizon"] == 8


# ------------------------------------------------------------------------ files and YAML


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(ConfigError, match=r"config file .*nope.yaml: no such file"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="is a folder"):
        load_config(tmp_path)


def test_python_object_tags_are_refused(tmp_path):
    marker = tmp_path / "ran"
    text = yaml.safe_dump(BASE) + (
        f"title: !!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(ConfigError, match="would construct a Python object is refused"):
        load_config(_write(tmp_path, text))
    assert not marker.exists()
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(_write(tmp_path, "name: !!python/name:os.system\n"))


def test_yaml_syntax_error_names_the_line(tmp_path):
    expected = r"\(line 3, column 1\): not valid YAML: expected ',' or ']'"
    with pytest.raises(ConfigError, match=expected):
        load_config(_write(tmp_path, "name: toy\nsystem: [1, 2\n"))


def test_duplicate_keys_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="key 'name' is given twice"):
        load_config(_write(tmp_path, "name: toy\nname: other\n"))


def test_exponent_numbers_are_numbers(tmp_path):
    doc = copy.deepcopy(BASE)
    text = yaml.safe_dump(doc).replace("- 0.5\n", "- 5e-1\n")
    assert "5e-1" in text
    config = load_config(_write(tmp_path, text))
    assert config.document["uncertainty"]["true_parameter"] == [0.5]


def test_empty_file_and_non_mapping(tmp_path):
    with pytest.raises(ConfigError, match=r"\(top level\): expected a mapping"):
        load_config(_write(tmp_path, ""))
    with pytest.raises(ConfigError, match=r"\(top level\): expected a mapping"):
        load_config(_write(tmp_path, "- 1\n- 2\n"))


def test_a_json_file_is_read_too(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(BASE), encoding="utf-8")
    assert load_config(path).name == "toy"


def test_digest_changes_with_the_document():
    a = validate_config(copy.deepcopy(BASE))
    b = validate_config(_with("initial_state", [0.5, 0.0]))
    assert a.digest != b.digest and a.digest == validate_config(copy.deepcopy(BASE)).digest


def test_schema_defaults_are_those_of_the_library():
    """The defaults ``ampc config-schema`` shows are the library's own."""
    import dataclasses

    from ampc.control import ALMPCConfig, MinMaxConfig, TubeMPCProblem

    def branch(union: dict, name: str) -> dict:
        return next(b["then"]["properties"] for b in union["allOf"]
                    if b["if"]["properties"]["type"]["const"] == name)

    controllers = config_schema()["properties"]["controllers"]["items"]
    almpc = branch(controllers, "almpc")
    defaults = {f.name: f.default for f in dataclasses.fields(ALMPCConfig)}
    for key in ("T", "dt", "v_max", "omega_max", "solver"):
        assert almpc[key]["default"] == defaults[key], key
    minmax = branch(controllers, "self_triggered_minmax")
    assert minmax["beta_bar"]["default"] == MinMaxConfig().beta_bar
    assert minmax["solver"]["default"] == MinMaxConfig().solver
    tube = branch(controllers, "elastic_tube")
    fields = {f.name: f.default for f in dataclasses.fields(TubeMPCProblem)}
    assert tube["contraction"]["default"] == fields["contraction"]
    assert tube["terminal_steps"]["default"] == fields["terminal_steps"]
    assert config_schema()["properties"]["horizon"]["default"] == 10
    from ampc.control.ocp import DEFAULT_QP_SOLVER

    assert tube["solver"]["default"] == DEFAULT_QP_SOLVER
    import inspect

    from ampc.estimation import FilteredRLSEstimator

    rls = next(b["then"]["properties"] for b in controllers["allOf"]
               if b["if"]["properties"]["type"]["const"] == "homothetic_tube")["estimator"]
    rls = branch(rls, "filtered_rls")
    signature = inspect.signature(FilteredRLSEstimator).parameters
    assert rls["lam"]["default"] == signature["lam"].default
    assert rls["Gamma0"]["default"] == signature["Gamma0"].default
