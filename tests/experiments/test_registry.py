"""Declared experiment parameters (ExperimentParameters), the older names-only form, claims."""

from __future__ import annotations

import dataclasses
import importlib
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ampc.experiments import registry
from ampc.experiments.registry import (
    Claim,
    Experiment,
    ExperimentParameters,
    ParameterError,
    parameter,
)

_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:
    sys.path.insert(0, str(_HERE))
toy = importlib.import_module("ampc_toy_experiments")


@dataclasses.dataclass(frozen=True)
class Study(ExperimentParameters):
    disturbance: float = parameter(0.0, ge=0.0, le=0.1, doc="bound of |w|")
    steps: int | None = parameter(None, ge=1, doc="closed-loop steps")
    law: str = parameter("tube", choices=("tube", "nominal"))
    adaptive: bool = parameter(True)
    gain: float = parameter(1.0, gt=0.0, lt=2.0)


def test_defaults_and_command_line_text_become_typed_values() -> None:
    assert Study() == Study(0.0, None, "tube", True, 1.0)
    p = Study.from_mapping({"disturbance": " 0.05", "steps": "1e3", "law": "nominal",
                            "adaptive": "no", "gain": 1})
    assert (p.disturbance, p.steps, p.law, p.adaptive, p.gain) == (0.05, 1000, "nominal",
                                                                    False, 1.0)
    assert type(p.steps) is int and type(p.gain) is float
    assert Study.from_mapping({"steps": "none"}).steps is None
    assert Study(steps=np.int64(7)).steps == 7 and Study(steps=30.0).steps == 30


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"steps": "2.5"}, "parameter steps: expected an integer >= 1 (or none), got '2.5'"),
        ({"steps": 2.5}, "parameter steps: expected an integer >= 1"),
        ({"steps": True}, "parameter steps: expected an integer"),
        ({"steps": "0"}, "parameter steps: expected an integer >= 1"),
        ({"disturbance": "abc"}, "parameter disturbance: expected a finite number >= 0 and "
                                 "<= 0.1, got 'abc'"),
        ({"disturbance": "nan"}, "parameter disturbance: expected a finite number"),
        ({"disturbance": "1e400"}, "parameter disturbance: expected a finite number"),
        ({"disturbance": 0.2}, "<= 0.1, got 0.2"),
        ({"gain": "2"}, "parameter gain: expected a finite number > 0 and < 2, got '2'"),
        ({"gain": 0}, "> 0 and < 2, got 0"),
        ({"law": "robust"}, "parameter law: expected one of tube, nominal, got 'robust'"),
        ({"law": 3}, "parameter law: expected one of tube, nominal, got 3"),
        ({"adaptive": "maybe"}, "parameter adaptive: expected true or false"),
        ({"speed": 1}, "unknown parameter(s) speed (known: disturbance, steps, law, adaptive, "
                       "gain)"),
    ],
)
def test_a_bad_value_is_one_error_naming_the_key_and_what_was_expected(
    values: dict, message: str
) -> None:
    with pytest.raises(ParameterError) as info:
        Study.from_mapping(values)
    assert message in str(info.value) and "\n" not in str(info.value)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_a_float_parameter_takes_exactly_the_finite_values_in_range(x: float) -> None:
    inside = np.isfinite(x) and 0.0 <= x <= 0.1
    for value in (x, repr(x)):
        if inside:
            assert Study(disturbance=value).disturbance == x
        else:
            with pytest.raises(ParameterError, match="parameter disturbance"):
                Study(disturbance=value)


@given(st.integers(-5, 5) | st.floats(-5, 5))
def test_an_int_parameter_never_truncates(x: int | float) -> None:
    if float(x).is_integer() and x >= 1:
        assert Study(steps=x).steps == int(x) and Study(steps=str(x)).steps == int(x)
    else:
        with pytest.raises(ParameterError, match="parameter steps: expected an integer"):
            Study(steps=str(x))


def test_describe_lists_type_default_range_and_meaning() -> None:
    rows = {i.name: i for i in Study.describe()}
    assert (rows["steps"].type, rows["steps"].default, rows["steps"].range) == (
        "int | None", None, ">= 1")
    assert rows["disturbance"].range == ">= 0 and <= 0.1"
    assert rows["disturbance"].doc == "bound of |w|"
    assert rows["law"].range == "one of tube, nominal"
    assert rows["adaptive"].range == "any"


def _experiment(**kwargs) -> Experiment:
    base = dict(name="x", title="t", thesis_reference="r", thesis={}, controllers=("P",),
                metrics=("J",), run=lambda spec: None, figures=lambda output, out: [])
    return Experiment(**{**base, **kwargs})


def test_an_experiment_derives_its_names_and_refuses_a_bad_declaration() -> None:
    assert _experiment(parameters=Study).parameter_names == Study.names()
    with pytest.raises(ValueError, match="differ from the fields of Study"):
        _experiment(parameters=Study, parameter_names=("steps",))

    @dataclasses.dataclass(frozen=True)
    class Listy(ExperimentParameters):
        values: list = parameter((1, 2))

    with pytest.raises(TypeError, match="a parameter is bool, int, float or str"):
        _experiment(parameters=Listy)
    with pytest.raises(TypeError, match="parameters must be a dataclass"):
        _experiment(parameters=dict)


def test_check_parameters_returns_the_converted_overrides_only() -> None:
    experiment = _experiment(parameters=Study)
    assert experiment.check_parameters({"steps": "12"}) == {"steps": 12}
    with pytest.raises(ParameterError, match="unknown parameter.* for experiment 'x'"):
        experiment.check_parameters({"zz": "1"})
    full = experiment.resolve_parameters({"law": "nominal"})
    assert isinstance(full, Study) and full.law == "nominal" and full.steps is None


@dataclasses.dataclass(frozen=True)
class PlainCh3Parameters:
    """A plain frozen dataclass (no base class), metadata written by hand."""

    disturbance: float = dataclasses.field(
        default=0.0, metadata={"min": 0.0, "max": 0.5, "help": "bound of |w|"})
    horizon: int = 10

    def __post_init__(self) -> None:
        if self.horizon > 50:
            raise ValueError("horizon: at most 50")


def test_a_plain_frozen_dataclass_is_checked_the_same_way() -> None:
    experiment = _experiment(parameters=PlainCh3Parameters)
    assert experiment.parameter_names == ("disturbance", "horizon")
    assert experiment.check_parameters({"disturbance": "0.25", "horizon": "12"}) == {
        "disturbance": 0.25, "horizon": 12}
    with pytest.raises(ParameterError, match=r"parameter disturbance: expected a finite "
                                             r"number >= 0 and <= 0.5, got '0.75'"):
        experiment.check_parameters({"disturbance": "0.75"})
    with pytest.raises(ParameterError, match="parameter horizon: expected an integer"):
        experiment.check_parameters({"horizon": "2.5"})
    with pytest.raises(ParameterError, match="horizon: at most 50"):  # its own check
        experiment.check_parameters({"horizon": "60"})
    rows = {i.name: i for i in experiment.describe_parameters()}
    assert rows["disturbance"].doc == "bound of |w|" and rows["horizon"].range == "any"
    assert isinstance(experiment.resolve_parameters({}), PlainCh3Parameters)


def test_the_older_names_only_form_still_checks_names_and_passes_values_on() -> None:
    assert toy.TOY_NAN.parameters is None
    assert toy.TOY_NAN.check_parameters({"a": "0.5"}) == {"a": 0.5}
    assert toy.TOY_NAN.check_parameters({"a": "text"}) == {"a": "text"}
    with pytest.raises(ParameterError, match=r"unknown parameter\(s\) b .*known: a"):
        toy.TOY_NAN.check_parameters({"b": 1})
    with pytest.raises(TypeError, match="declares no parameters dataclass"):
        toy.TOY_NAN.resolve_parameters({})


def test_the_landed_experiments_declare_their_parameters_consistently() -> None:
    from ampc.experiments import ch6_agv, nominal_linear
    from ampc.models import ch3_linear_example

    agv = ch6_agv.AGVParameters()
    assert (agv.r_star, agv.disturbance, agv.solver) == (
        ch6_agv.DEFAULTS["r_star"], ch6_agv.DEFAULTS["disturbance"], ch6_agv.DEFAULTS["solver"])
    assert ch6_agv.EXPERIMENT.parameter_names == ("r_star", "disturbance", "M", "solver")
    ex = ch3_linear_example()
    lin = nominal_linear.NominalLinearParameters()
    np.testing.assert_array_equal([lin.theta_1, lin.theta_2], ex.theta_true)
    np.testing.assert_array_equal([lin.x0_1, lin.x0_2], ex.x0)
    np.testing.assert_array_equal(nominal_linear.X_MAX, ex.x_max)
    assert ex.theta_radius == 1.0 and not np.any(ex.theta_center)  # Theta_0: the unit disc
    with pytest.raises(ParameterError, match="unit disc Theta_0"):
        nominal_linear.NominalLinearParameters(theta_1=0.9, theta_2=0.9)
    # Every draw of the campaigns' sampler passes the declared checks.
    rng = np.random.default_rng(0)
    for _ in range(200):
        nominal_linear.EXPERIMENT.check_parameters(nominal_linear.sample_parameters(rng))
        ch6_agv.EXPERIMENT.check_parameters(ch6_agv.sample_parameters(rng))


def test_a_claim_is_a_reduction_in_words_with_a_verdict() -> None:
    claim = Claim("J", better="A", baseline="B", source="Table 1")
    table = {"A": {"J": 0.68}, "B": {"J": 1.0}}
    assert claim.reduction(table) == pytest.approx(0.32)
    assert claim.sentence(0.32) == "A 32 % less J than B"
    assert claim.sentence(-0.1) == "A 10 % more J than B"
    assert claim.reduction({"A": {"J": 1.0}, "B": {"J": 0.0}}) is None
    assert claim.verdict(0.4, 0.32, quick=False).startswith("holds (")
    assert claim.verdict(0.1, 0.32, quick=False).startswith("holds in direction only")
    assert claim.verdict(-0.1, 0.32, quick=False).startswith("not reproduced")
    assert claim.verdict(0.0, 0.32, quick=False).startswith("not reproduced")
    assert claim.verdict(0.4, 0.32, quick=True).startswith("not comparable")
    assert claim.verdict(None, 0.32, quick=False).startswith("not checked")


def test_a_listed_experiment_module_that_cannot_be_imported_is_an_error(monkeypatch) -> None:
    """A study missing from the registry is an error naming its module, never a silent skip."""
    monkeypatch.setattr(registry, "EXPERIMENT_MODULES",
                        (*registry.EXPERIMENT_MODULES, "no_such_study"))
    with pytest.raises(ImportError, match=r"ampc\.experiments\.no_such_study"):
        registry.load_all()
