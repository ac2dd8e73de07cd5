"""Registry of named experiments: each thesis study is one :class:`Experiment`.

An experiment module defines its run function and figures and registers itself::

    EXPERIMENT = register(Experiment(name="ch6-agv", ...))

:func:`load_all` imports the experiment modules listed in :data:`EXPERIMENT_MODULES` so
that the registry is complete; the command line, ``ampc reproduce`` and campaigns use
:func:`get` and :func:`names`.

Further modules (a user's own studies, the toy experiments of the test suite) are named,
comma-separated by their full import names, in the environment variable
:data:`EXTRA_MODULES_ENV` (``AMPC_EXPERIMENT_MODULES``); :func:`load_all` imports them
too, and campaigns pass them on to their Dask workers (:func:`extra_modules`).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ampc.sim.result import SimulationResult

__all__ = [
    "EXPERIMENT_MODULES",
    "EXTRA_MODULES_ENV",
    "Experiment",
    "ExperimentOutput",
    "RunSpec",
    "UnknownExperimentError",
    "extra_modules",
    "get",
    "load_all",
    "names",
    "register",
]

#: Modules (under ``ampc.experiments``) that register an experiment when imported.
EXPERIMENT_MODULES: tuple[str, ...] = (
    "nominal_linear", "ch6_agv", "ch3_linear", "ch4_self_triggered",
)

#: Environment variable listing extra experiment modules (full import names, comma-separated).
EXTRA_MODULES_ENV = "AMPC_EXPERIMENT_MODULES"


class UnknownExperimentError(KeyError):
    """No experiment of that name is registered."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it one clean line
        return str(self.args[0]) if self.args else "unknown experiment"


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
        ``{controller: {metric: value}}``, the metrics the thesis table reports (and ours).
    audit
        ``{controller: {constraint_violations, solver_failures, estimator_excluded_truth,
        ...}}``.
    extra
        Anything else the figures need (traces, offline data); not written to disk.
    details
        JSON-ready findings beyond the table that a reader must see (offline design
        margins, derived comparisons): written to ``details.json`` beside
        ``summary.json`` and shown in the report.
    """

    results: Mapping[str, SimulationResult]
    metrics: Mapping[str, Mapping[str, float]]
    audit: Mapping[str, Mapping[str, int]]
    extra: Mapping[str, Any] = field(default_factory=dict)
    details: Mapping[str, Any] = field(default_factory=dict)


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
    parameter_names
        The names :attr:`RunSpec.parameters` may use; anything else is refused by
        :meth:`check_parameters` (before a campaign starts, and by ``run``).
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

    def check_parameters(self, parameters: Mapping[str, Any]) -> None:
        """Raise ``ValueError`` naming every parameter this experiment does not know."""
        unknown = sorted(set(parameters) - set(self.parameter_names))
        if unknown:
            known = ", ".join(self.parameter_names) or "none"
            raise ValueError(
                f"unknown parameter(s) {', '.join(unknown)} for experiment {self.name!r} "
                f"(known: {known})"
            )


_REGISTRY: dict[str, Experiment] = {}


def register(experiment: Experiment) -> Experiment:
    """Add ``experiment`` to the registry (its name must be new) and return it."""
    if experiment.name in _REGISTRY and _REGISTRY[experiment.name] is not experiment:
        raise ValueError(f"an experiment named {experiment.name!r} is already registered")
    _REGISTRY[experiment.name] = experiment
    return experiment


def extra_modules() -> tuple[str, ...]:
    """The extra experiment modules named in :data:`EXTRA_MODULES_ENV` (may be empty)."""
    raw = os.environ.get(EXTRA_MODULES_ENV, "")
    return tuple(part.strip() for part in raw.split(",") if part.strip())


def load_all() -> None:
    """Import every experiment module so that the registry is complete.

    Raises
    ------
    ImportError
        When a module named in :data:`EXTRA_MODULES_ENV` cannot be imported (a user's
        explicit request, so it is not skipped silently).
    """
    for module in EXPERIMENT_MODULES:
        try:
            importlib.import_module(f"ampc.experiments.{module}")
        except ModuleNotFoundError as exc:
            # A module listed but not yet written is skipped; a broken import is not.
            if exc.name != f"ampc.experiments.{module}":
                raise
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
