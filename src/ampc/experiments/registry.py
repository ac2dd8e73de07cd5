"""Registry of named experiments: each thesis study is one :class:`Experiment`.

An experiment module declares its parameters, defines its run function and figures and
registers itself::

    @dataclass(frozen=True)
    class Ch3Parameters(ExperimentParameters):
        disturbance: float = parameter(0.0, ge=0.0, le=0.1, doc="bound of |w|")
        steps: int | None = parameter(None, ge=1, doc="closed-loop steps (default 30)")

    def run(spec: RunSpec) -> ExperimentOutput:
        p = EXPERIMENT.resolve_parameters(spec.parameters)   # a validated Ch3Parameters
        ...

    EXPERIMENT = register(Experiment(name="ch3-...", parameters=Ch3Parameters, ...))

Declared parameters
-------------------
The fields of an :class:`ExperimentParameters` dataclass are the experiment's parameter
names; their type hints (``int``, ``float``, ``str``, ``bool``, each optionally
``| None``) and the bounds and choices given to :func:`parameter` are checked when the
dataclass is built, so every entry point (``ampc run --set``, campaigns, a library call
of ``run``) validates every value before any work, with a one-line
:class:`ParameterError` naming the key and what was expected. Command-line text is
converted by the declared type (``"2.5"`` is not an integer; ``"abc"`` is not a number;
non-finite numbers are refused). ``ampc show NAME`` lists the declared parameters with
types, defaults and ranges (:meth:`ExperimentParameters.describe`).

An experiment may declare only ``parameter_names`` (names without types): its keys are
checked, its values are passed on as given (number-like text as floats).

:func:`load_all` imports the experiment modules listed in :data:`EXPERIMENT_MODULES` so
that the registry is complete; the command line, ``ampc reproduce`` and campaigns use
:func:`get` and :func:`names`.

Further modules (a user's own studies, the toy experiments of the test suite) are named,
comma-separated by their full import names, in the environment variable
:data:`EXTRA_MODULES_ENV` (``AMPC_EXPERIMENT_MODULES``); :func:`load_all` imports them
too, and campaigns pass them on to their Dask workers (:func:`extra_modules`).
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from ampc.errors import AmpcError
from ampc.sim.result import SimulationResult

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = [
    "EXPERIMENT_MODULES",
    "EXTRA_MODULES_ENV",
    "Claim",
    "Experiment",
    "ExperimentOutput",
    "ExperimentParameters",
    "ParameterError",
    "ParameterInfo",
    "RunSpec",
    "UnknownExperimentError",
    "extra_modules",
    "get",
    "is_registered",
    "load_all",
    "names",
    "describe_parameters",
    "parameter",
    "parameter_names",
    "parameters_from_mapping",
    "register",
]

EXPERIMENT_MODULES: tuple[str, ...] = (
    "nominal_linear", "ch3_linear", "ch4_self_triggered", "ch5_ibvs", "ch6_agv",
)
"""Modules (under ``ampc.experiments``) that register an experiment when imported."""

EXTRA_MODULES_ENV = "AMPC_EXPERIMENT_MODULES"
"""Environment variable listing extra experiment modules (full import names, comma-separated)."""


class UnknownExperimentError(KeyError):
    """No experiment of that name is registered."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it one clean line
        return str(self.args[0]) if self.args else "unknown experiment"


class ParameterError(AmpcError, ValueError):
    """A run parameter has an unknown name, a wrong type or a value out of its range."""


#: The value types a declared parameter may have (optionally ``| None``).
_KINDS = (bool, int, float, str)
_KIND_WORDS = {bool: "true or false", int: "an integer", float: "a finite number", str: "text"}
_TRUE, _FALSE = ("true", "yes", "1"), ("false", "no", "0")


def parameter(
    default: Any,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
    doc: str = "",
) -> Any:
    """A field of an :class:`ExperimentParameters` dataclass with its range and meaning.

    Parameters
    ----------
    default
        The value when the parameter is not set (``None`` for an ``X | None`` field whose
        default the run derives, e.g. from ``quick``).
    ge, gt, le, lt
        Bounds of a number: ``>=``, ``>``, ``<=``, ``<``.
    choices
        The admissible values (typically of a ``str`` field).
    doc
        One line: what the parameter is, with its unit (shown by ``ampc show``).
    """
    metadata = {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "doc": doc}
    return field(default=default, metadata=metadata)


@dataclass(frozen=True)
class ParameterInfo:
    """One declared parameter, as ``ampc show`` lists it."""

    name: str
    type: str
    default: Any
    range: str
    doc: str


def _field_kind(cls: type, f: dataclasses.Field) -> tuple[type, bool]:
    """``(kind, optional)`` of a field from its type hint (``int | None`` -> ``(int, True)``)."""
    hint = typing.get_type_hints(cls)[f.name]
    args = typing.get_args(hint)
    optional = False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        kinds = [a for a in args if a is not type(None)]
        optional = len(kinds) < len(args)
        hint = kinds[0] if len(kinds) == 1 else hint
    if hint not in _KINDS:
        raise TypeError(
            f"{cls.__name__}.{f.name}: a parameter is bool, int, float or str (optionally "
            f"| None), got {hint!r}"
        )
    return hint, optional


def _name_text(name: Any) -> str:
    """A parameter name for a one-line message: as is when printable, else its repr."""
    text = str(name)
    return text if text and text.isprintable() and text.strip() == text else repr(text)


def _number_text(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _range_text(kind: type, meta: Mapping[str, Any]) -> str:
    parts = [f"{op} {_number_text(meta[key])}" for key, op in
             (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")) if meta.get(key) is not None]
    if meta.get("choices"):
        parts.append("one of " + ", ".join(str(c) for c in meta["choices"]))
    return " and ".join(parts)


def _convert(name: str, kind: type, optional: bool, meta: Mapping[str, Any], value: Any) -> Any:
    """``value`` (a Python value or command-line text) as ``kind``, checked; or raise."""
    if meta.get("choices"):
        what = "one of " + ", ".join(str(c) for c in meta["choices"])
    else:
        bounds = _range_text(kind, meta)
        what = _KIND_WORDS[kind] + (f" {bounds}" if bounds else "")
    if optional:
        what += " (or none)"

    def refuse() -> ParameterError:
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        return ParameterError(f"parameter {name}: expected {what}, got {shown}")

    text = value.strip() if isinstance(value, str) else None
    if optional and (value is None or (text is not None and text.lower() in ("none", "null"))):
        return None
    if kind is bool:
        if isinstance(value, bool | np.bool_):
            return bool(value)
        if text is not None and text.lower() in (*_TRUE, *_FALSE):
            return text.lower() in _TRUE
        raise refuse()
    if kind is str:
        if text is None:
            raise refuse()
        converted: Any = text
    elif isinstance(value, bool | np.bool_) or not (
        text is not None or isinstance(value, int | float | np.integer | np.floating)
    ):
        raise refuse()
    else:
        try:
            number = float(text) if text is not None else float(value)
        except (ValueError, OverflowError):
            raise refuse() from None
        if not math.isfinite(number):
            raise refuse()
        if kind is int:
            if text is not None:
                try:
                    converted = int(text)
                except ValueError:
                    if not number.is_integer():
                        raise refuse() from None
                    converted = int(number)
            elif isinstance(value, int | np.integer):
                converted = int(value)
            elif number.is_integer():
                converted = int(number)
            else:
                raise refuse()
        else:
            converted = number
        checks = (("ge", lambda v, b: v >= b), ("gt", lambda v, b: v > b),
                  ("le", lambda v, b: v <= b), ("lt", lambda v, b: v < b))
        for key, holds in checks:
            if meta.get(key) is not None and not holds(converted, meta[key]):
                raise refuse()
    if meta.get("choices") and converted not in meta["choices"]:
        raise refuse()
    return converted


_P = TypeVar("_P", bound="DataclassInstance")

#: Metadata names accepted besides those :func:`parameter` writes (for dataclasses
#: written with ``field(metadata=...)`` directly).
_META_ALIASES = {"min": "ge", "max": "le", "low": "ge", "high": "le", "help": "doc",
                 "description": "doc"}
_KIND_CACHE: dict[type, dict[str, tuple[type, bool]]] = {}


def _meta(f: dataclasses.Field) -> dict[str, Any]:
    meta = {_META_ALIASES.get(k, k): v for k, v in f.metadata.items()}
    if meta.get("choices") is not None:
        meta["choices"] = tuple(meta["choices"])
    return meta


def _kinds(cls: type) -> dict[str, tuple[type, bool]]:
    """``{field: (kind, optional)}`` of a parameters dataclass (checked once per class)."""
    if cls not in _KIND_CACHE:
        _KIND_CACHE[cls] = {f.name: _field_kind(cls, f) for f in dataclasses.fields(cls)}
    return _KIND_CACHE[cls]


def _convert_field(cls: type, f: dataclasses.Field, value: Any) -> Any:
    kind, optional = _kinds(cls)[f.name]
    return _convert(f.name, kind, optional, _meta(f), value)


def parameter_names(cls: type) -> tuple[str, ...]:
    """The parameter names of a parameters dataclass (its fields), in declaration order."""
    return tuple(f.name for f in dataclasses.fields(cls))


def parameters_from_mapping(cls: type[_P], values: Mapping[str, Any]) -> _P:
    """An instance of the parameters dataclass ``cls`` with ``values`` set, checked.

    ``cls`` is an :class:`ExperimentParameters` subclass or any dataclass whose fields
    have the types :func:`parameter` supports; values may be Python values or
    command-line text, converted by each field's type and checked against its bounds.

    Raises
    ------
    ParameterError
        For an unknown name (listing the known ones) or an invalid value.
    """
    known = parameter_names(cls)
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ParameterError(
            f"unknown parameter(s) {', '.join(map(_name_text, unknown))} "
            f"(known: {', '.join(known)})"
        )
    fields = {f.name: f for f in dataclasses.fields(cls)}
    converted = {key: _convert_field(cls, fields[key], value) for key, value in values.items()}
    try:
        return cls(**converted)
    except ParameterError:
        raise
    except (TypeError, ValueError) as exc:  # a plain dataclass's own __post_init__ check
        raise ParameterError(" ".join(str(exc).split())) from None


def describe_parameters(cls: type) -> list[ParameterInfo]:
    """Name, type, default, range and meaning of every field of a parameters dataclass."""
    infos = []
    for f in dataclasses.fields(cls):
        kind, optional = _kinds(cls)[f.name]
        meta = _meta(f)
        infos.append(ParameterInfo(
            name=f.name,
            type=kind.__name__ + (" | None" if optional else ""),
            default=f.default,
            range=_range_text(kind, meta) or "any",
            doc=str(meta.get("doc", "")),
        ))
    return infos


@dataclass(frozen=True)
class ExperimentParameters:
    """Base of an experiment's declared parameters: a frozen dataclass, checked when built.

    Subclass it as a ``@dataclass(frozen=True)`` whose fields (made with
    :func:`parameter`) are the parameter names. Building an instance converts and checks
    every field (type, integer-ness, bounds, choices) and then calls :meth:`check` for
    conditions between fields; any failure is a :class:`ParameterError` naming the key.
    (A plain frozen dataclass works too as ``Experiment.parameters``: its values are
    converted and checked by :func:`parameters_from_mapping`, its defaults are trusted.)
    """

    def __post_init__(self) -> None:
        cls = type(self)
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _convert_field(cls, f, getattr(self, f.name)))
        self.check()

    def check(self) -> None:
        """Conditions between parameters; raise :class:`ParameterError` (override)."""

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The parameter names (the fields), in declaration order."""
        return parameter_names(cls)

    @classmethod
    def from_mapping(cls: type[_P], values: Mapping[str, Any]) -> _P:
        """The parameters with ``values`` (Python values or command-line text) set.

        Raises
        ------
        ParameterError
            For an unknown name (listing the known ones) or an invalid value.
        """
        return parameters_from_mapping(cls, values)

    @classmethod
    def describe(cls) -> list[ParameterInfo]:
        """Name, type, default, range and meaning of every parameter."""
        return describe_parameters(cls)


@dataclass(frozen=True)
class Claim:
    """A comparative claim of the thesis: ``better`` has less ``metric`` than ``baseline``.

    The size of the claim is the reduction ``1 - better / baseline`` of the metric, from
    the thesis's table and from ours. The report shows the two in the same words and a
    verdict (:meth:`verdict`).

    Attributes
    ----------
    metric
        Metric name (a column of the experiment's table).
    better, baseline
        Controller names.
    source
        Where the thesis states it (``"Table 6.1"``).
    """

    metric: str
    better: str
    baseline: str
    source: str = ""

    def reduction(self, table: Mapping[str, Mapping[str, Any]]) -> float | None:
        """``1 - table[better][metric] / table[baseline][metric]`` (``None`` if undefined)."""
        try:
            a = float(table[self.better][self.metric])
            b = float(table[self.baseline][self.metric])
        except (KeyError, TypeError, ValueError):
            return None
        if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
            return None
        return 1.0 - a / b

    def sentence(self, reduction: float | None) -> str:
        """``"ALMPC 32 % less J_p than RMPC"`` (``"more"`` for a negative reduction)."""
        if reduction is None:
            return f"{self.better} vs {self.baseline} on {self.metric}: not available"
        word = "less" if reduction >= 0 else "more"
        size = f"{100 * abs(reduction):.0f} %"
        return f"{self.better} {size} {word} {self.metric} than {self.baseline}"

    def verdict(self, ours: float | None, thesis: float | None, quick: bool) -> str:
        """Whether our run shows the claim: same direction, and at least the printed size."""
        if quick:
            return "not comparable (quick run: shorter than the thesis's study)"
        if ours is None or thesis is None:
            return "not checked (a value is missing)"
        if thesis > 0 and ours <= 0 or thesis < 0 and ours >= 0:
            return "not reproduced (the advantage is absent or reversed in our run)"
        if abs(ours) >= abs(thesis):
            return "holds (our advantage is at least the printed one)"
        return "holds in direction only (our advantage is smaller than the printed one)"


@dataclass(frozen=True)
class RunSpec:
    """What one run of an experiment is asked to do.

    Attributes
    ----------
    seed
        Seed of every random generator of the run (disturbances, sampled parameters).
    quick
        Shorter horizon and fewer repeats, for tests.
    parameters
        Overrides of the experiment's defaults (e.g. ``{"r_star": 0.52}`` in a campaign,
        or ``{"disturbance": "boundary"}``).
    progress
        Show progress bars.
    """

    seed: int = 0
    quick: bool = False
    parameters: Mapping[str, Any] = field(default_factory=dict)
    progress: bool = False


@dataclass(frozen=True)
class ExperimentOutput:
    """What a run returns.

    Attributes
    ----------
    results
        Closed-loop log per controller name.
    metrics
        ``{controller: {metric: value}}``, the metrics the thesis table reports (and ours);
        ``None`` where a metric is undefined for the run.
    audit
        ``{controller: {constraint_violations, solver_failures, estimator_excluded_truth,
        slack_steps, set_growth_steps, ...}}`` (integers; ``None``: not checked), usually
        ``result.audit.as_dict()``.
    extra
        Anything else the figures need (traces, offline data); not written to disk.
    details
        JSON-ready findings beyond the table that a reader must see (offline design
        margins, derived comparisons): written to ``details.json`` beside
        ``summary.json`` and shown in the report.
    summary_extra
        Further top-level keys of ``summary.json`` that a study's acceptance names (e.g.
        ``"conditions"`` of Ch.5, ``"assumptions"`` of Ch.4); JSON-ready, and none of them
        may be one of the standard keys (:data:`ampc.experiments.results.SUMMARY_KEYS`).
    """

    results: Mapping[str, SimulationResult]
    metrics: Mapping[str, Mapping[str, float | None]]
    audit: Mapping[str, Mapping[str, int | None]]
    extra: Mapping[str, Any] = field(default_factory=dict)
    details: Mapping[str, Any] = field(default_factory=dict)
    summary_extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Experiment:
    """A named, reproducible numerical study.

    Attributes
    ----------
    name
        Command-line name, e.g. ``"ch6-agv"``.
    title
        One-line description.
    thesis_reference
        Where the study is in the thesis (``"Section 6.5, Table 6.1, Figs. 6.2-6.6"``).
    thesis
        The thesis's own table, ``{controller: {metric: value}}`` (empty if none).
    controllers
        Controller names in table order.
    metrics
        Metric names in table order.
    run
        ``run(spec) -> ExperimentOutput``.
    figures
        ``figures(output, out_dir) -> [file names]``: writes the PNG figures.
    sample_parameters
        For campaigns: ``sample_parameters(rng) -> parameters`` of one Monte Carlo run
        (``None``: campaigns vary the seed only).
    parameters
        The declared parameters: an :class:`ExperimentParameters` dataclass whose fields
        are the names :attr:`RunSpec.parameters` may use, with types and ranges checked
        before any work (:meth:`check_parameters`, :meth:`resolve_parameters`).
    parameter_names
        The names :attr:`RunSpec.parameters` may use; derived from ``parameters`` when it
        is given. Without ``parameters`` only the names are checked.
    claims
        The thesis's comparative claims (:class:`Claim`), which the report leads with.
    difference_note
        One line: why our values differ from the printed table by more than 10 % (shown
        beside every such difference in the report, with a link to
        ``docs/reproduction.md``); empty when there is no explanation yet.
    reproduction_section
        The heading of this study's section in ``docs/reproduction.md``.
    """

    name: str
    title: str
    thesis_reference: str
    thesis: Mapping[str, Mapping[str, float]]
    controllers: tuple[str, ...]
    metrics: tuple[str, ...]
    run: Callable[[RunSpec], ExperimentOutput]
    figures: Callable[[ExperimentOutput, Path], list[str]]
    sample_parameters: Callable[[np.random.Generator], dict[str, float]] | None = None
    parameter_names: tuple[str, ...] = ()
    parameters: type[DataclassInstance] | None = None
    claims: tuple[Claim, ...] = ()
    difference_note: str = ""
    reproduction_section: str = ""

    def __post_init__(self) -> None:
        if self.parameters is None:
            return
        if not (isinstance(self.parameters, type) and dataclasses.is_dataclass(self.parameters)):
            raise TypeError(
                f"experiment {self.name!r}: parameters must be a dataclass (an "
                "ExperimentParameters subclass), got {self.parameters!r}"
            )
        declared = parameter_names(self.parameters)
        _kinds(self.parameters)  # a field of an unsupported type fails at import
        if self.parameter_names and tuple(self.parameter_names) != declared:
            raise ValueError(
                f"experiment {self.name!r}: parameter_names {self.parameter_names} differ "
                f"from the fields of {self.parameters.__name__} {declared}"
            )
        object.__setattr__(self, "parameter_names", declared)

    def check_parameters(self, parameters: Mapping[str, Any]) -> dict[str, Any]:
        """Check ``parameters`` (values or command-line text); the converted values.

        With declared :attr:`parameters` every value is converted to its type and checked
        against its range (the result holds only the keys given); otherwise only the
        names are checked and number-like text becomes a float.

        Raises
        ------
        ParameterError
            (a ``ValueError``) naming the unknown parameter or the invalid value.
        """
        unknown = sorted(set(parameters) - set(self.parameter_names))
        if unknown:
            known = ", ".join(self.parameter_names) or "none"
            raise ParameterError(
                f"unknown parameter(s) {', '.join(map(_name_text, unknown))} for experiment "
                f"{self.name!r} (known: {known})"
            )
        if self.parameters is None:
            return {key: _undeclared_value(value) for key, value in parameters.items()}
        declared = parameters_from_mapping(self.parameters, parameters)
        return {key: getattr(declared, key) for key in parameters}

    def resolve_parameters(self, parameters: Mapping[str, Any]) -> Any:
        """The full, checked parameters of a run: the defaults with ``parameters`` set
        (an instance of :attr:`parameters`)."""
        if self.parameters is None:
            raise TypeError(f"experiment {self.name!r} declares no parameters dataclass")
        self.check_parameters(parameters)  # the unknown-name message names the experiment
        return parameters_from_mapping(self.parameters, parameters)

    def describe_parameters(self) -> list[ParameterInfo]:
        """The parameters ``ampc show`` lists (names only without ``parameters``)."""
        if self.parameters is not None:
            return describe_parameters(self.parameters)
        return [ParameterInfo(n, "float | str", None, "any", "") for n in self.parameter_names]


def _undeclared_value(value: Any) -> Any:
    """Command-line text of an undeclared parameter: a float when it reads as one."""
    if not isinstance(value, str):
        return value
    try:
        return float(value)
    except ValueError:
        return value.strip()


_REGISTRY: dict[str, Experiment] = {}


def register(experiment: Experiment) -> Experiment:
    """Add ``experiment`` to the registry (its name must be new) and return it."""
    if experiment.name in _REGISTRY and _REGISTRY[experiment.name] is not experiment:
        raise ValueError(f"an experiment named {experiment.name!r} is already registered")
    _REGISTRY[experiment.name] = experiment
    return experiment


def is_registered(experiment: Experiment) -> bool:
    """Whether ``experiment`` itself is in the registry (under its name)."""
    return _REGISTRY.get(experiment.name) is experiment


def extra_modules() -> tuple[str, ...]:
    """The extra experiment modules named in :data:`EXTRA_MODULES_ENV` (may be empty)."""
    raw = os.environ.get(EXTRA_MODULES_ENV, "")
    return tuple(part.strip() for part in raw.split(",") if part.strip())


def load_all() -> None:
    """Import every experiment module so that the registry is complete.

    Raises
    ------
    ImportError
        When a module of :data:`EXPERIMENT_MODULES` or one named in
        :data:`EXTRA_MODULES_ENV` cannot be imported; the message names the module (a
        registry with a study missing is never returned silently).
    """
    for module in EXPERIMENT_MODULES:
        try:
            importlib.import_module(f"ampc.experiments.{module}")
        except ImportError as exc:
            raise ImportError(
                f"cannot import the experiment module 'ampc.experiments.{module}': {exc}"
            ) from exc
    for module in extra_modules():
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ImportError(
                f"cannot import experiment module {module!r} named in {EXTRA_MODULES_ENV}: "
                f"{exc}"
            ) from exc


def names() -> list[str]:
    """Registered experiment names, sorted."""
    load_all()
    return sorted(_REGISTRY)


def get(name: str) -> Experiment:
    """The experiment called ``name``; :class:`UnknownExperimentError` lists the known ones."""
    load_all()
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(sorted(_REGISTRY)) or "none"
        raise UnknownExperimentError(
            f"unknown experiment {name!r} (known: {known})"
        ) from None
