"""Result files of one experiment run, written so that an interrupted run leaves nothing half-done.

Inside
------
* :func:`write_run` writes the folder ``OUT/NAME/`` of one run: ``summary.json``,
  ``trajectories.npz`` and the experiment's PNG figures.
* :func:`load_summary` reads a ``summary.json`` back (and checks its keys).
* :func:`build_summary`, :func:`timing_stats`: the pieces of ``summary.json``.
* :func:`to_jsonable`, :func:`dumps_strict`: strict JSON (``NaN``/``inf`` become ``null``).
* :func:`atomic_write_json`, and :func:`atomic_write_bytes`, :func:`atomic_write_text`
  re-exported from :mod:`ampc._files`: every file is written through the one helper
  :func:`ampc._files.atomic_write` (temporary name in its own folder, ``fsync``,
  :func:`os.replace`), so readers see either the old or the new file, never a partial one.

Atomicity of a run folder
-------------------------
The whole folder is assembled in a hidden sibling ``OUT/.NAME.tmp-XXXXXXXX/`` and renamed
into place only once every file is written (``summary.json`` last). If anything raises (a
figure function, a full disk, Ctrl-C) the temporary folder is removed and an earlier
complete ``OUT/NAME/`` is left untouched. Replacing an earlier result takes two renames
(old folder aside, new folder in); only a hard kill exactly between them can leave the
old result under a hidden ``.NAME.old-*`` name instead of ``NAME`` - never a mixture.
Hidden leftovers of a killed writer are removed by the next :func:`write_run` of the same
experiment (two concurrent writers of the same experiment into one folder are not
supported).

Strict JSON
-----------
JSON has no ``NaN`` or infinity. Every non-finite float (a metric that could not be
computed, an empty timing record) is written as ``null``; numpy scalars and arrays become
plain numbers and lists. :func:`dumps_strict` passes ``allow_nan=False`` so that nothing
non-standard can slip through.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ampc._files import atomic_write, atomic_write_bytes, atomic_write_text
from ampc.experiments.registry import Experiment, ExperimentOutput, RunSpec
from ampc.sim.result import ASSUMPTIONS_HOLD as _ASSUMPTIONS_HOLD
from ampc.sim.result import (
    PREMISE_KEYS,
    UNCLEAN_KEYS,
    SimulationResult,
    premises_broken,
)

__all__ = [
    "ASSUMPTIONS_HOLD",
    "AUDIT_KEYS",
    "DETAILS_FILE",
    "SUMMARY_FILE",
    "SUMMARY_KEYS",
    "TRAJECTORIES_FILE",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "audit_counts",
    "audit_problems",
    "build_summary",
    "dumps_strict",
    "load_summary",
    "premise_problems",
    "timing_stats",
    "to_jsonable",
    "trajectory_arrays",
    "write_run",
]

SUMMARY_FILE = "summary.json"
"""Metrics, audit, timing and the thesis's values of one run (strict JSON)."""
TRAJECTORIES_FILE = "trajectories.npz"
"""The per-step logs of one run, ``CONTROLLER/field`` arrays."""
DETAILS_FILE = "details.json"
"""Optional findings of a run beyond its table (``ExperimentOutput.details``)."""
SUMMARY_KEYS: tuple[str, ...] = (
    "experiment",
    "quick",
    "seed",
    "thesis",
    "metrics",
    "audit",
    "timing",
    "figures",
)
"""The keys of ``summary.json``, in the order they are written."""
AUDIT_KEYS: tuple[str, ...] = (
    "constraint_violations",
    "solver_failures",
    "estimator_excluded_truth",
    "slack_steps",
    "set_growth_steps",
    *PREMISE_KEYS,
)
"""The audit counts reported per controller (integers; ``null``: not checked): the
guarantee's counts, then the premises checked in the run (:data:`ampc.sim.result.
PREMISE_KEYS`)."""
ASSUMPTIONS_HOLD = _ASSUMPTIONS_HOLD
"""Audit key (1/0) a study sets where it computed whether the theory's assumptions hold
for a controller (:data:`ampc.sim.result.ASSUMPTIONS_HOLD`)."""
#: The array fields of :class:`~ampc.sim.result.SimulationResult` saved per controller.
_ARRAY_FIELDS: tuple[str, ...] = (
    "time",
    "state",
    "input",
    "sampled",
    "solve_time",
    "solver_status",
    "cost",
    "theta_hat",
    "set_size",
    "true_parameter",
    "output",
)


# --------------------------------------------------------------------------- strict JSON


def to_jsonable(obj: Any) -> Any:
    """Convert ``obj`` to plain JSON types; non-finite floats become ``None``.

    Mappings become dicts with string keys, sequences and numpy arrays become lists, numpy
    scalars become Python numbers, :class:`~pathlib.Path` becomes its string.

    Raises
    ------
    TypeError
        For an object with no JSON meaning.
    """
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, Mapping):
        return {str(key): to_jsonable(value) for key, value in obj.items()}
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, list | tuple):
        return [to_jsonable(value) for value in obj]
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write an object of type {type(obj).__name__} to JSON")


def dumps_strict(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` (see :func:`to_jsonable`; ``NaN``/``inf`` -> ``null``)."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False)


# ------------------------------------------------------------------------- atomic files


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as strict, indented JSON to ``path`` atomically."""
    return atomic_write_text(path, dumps_strict(obj) + "\n")


# ----------------------------------------------------------------------------- summary


def timing_stats(solve_time: np.ndarray) -> dict[str, float | None]:
    """Median, 95th percentile and maximum of per-solve times, in milliseconds.

    ``None`` for every entry when there was no solve.
    """
    t = np.asarray(solve_time, dtype=float).ravel()
    t = t[np.isfinite(t)]
    if t.size == 0:
        return {"median_ms": None, "p95_ms": None, "max_ms": None}
    ms = 1e3 * t
    return {
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(np.max(ms)),
    }


def _controllers(output: ExperimentOutput) -> list[str]:
    """Controller names of an output, in the order they first appear."""
    seen: dict[str, None] = {}
    for name in (*output.results, *output.metrics, *output.audit):
        seen.setdefault(str(name), None)
    return list(seen)


def audit_counts(output: ExperimentOutput) -> dict[str, dict[str, int | None]]:
    """``{controller: {AUDIT_KEYS..., further counts}}`` of an output, as integers.

    The experiment's own ``output.audit`` counts come first; a count it does not report is
    taken from the controller's :class:`~ampc.sim.result.SimulationResult` audit. A count
    that neither reports is ``None`` (not checked), as is ``constraint_violations`` of a
    run simulated without constraints. Further counts an experiment reports are kept.
    """
    audit: dict[str, dict[str, int | None]] = {}
    for name in _controllers(output):
        counts: dict[str, Any] = dict(output.audit.get(name, {}))
        result = output.results.get(name)
        if result is not None:
            for key, value in result.audit.as_dict().items():
                counts.setdefault(key, value)
        ordered = {key: counts.get(key) for key in AUDIT_KEYS}
        ordered.update({k: v for k, v in counts.items() if k not in ordered})
        audit[name] = {k: None if v is None else int(v) for k, v in ordered.items()}
    return audit


def audit_problems(
    audit: Mapping[str, Mapping[str, int | None]], *, without_guarantee: bool = False
) -> list[str]:
    """What breaks a guarantee in an audit: ``["MPC: 3 solver failures", ...]`` (empty: clean).

    A count in :data:`ampc.sim.result.UNCLEAN_KEYS` above zero is a problem; ``None``
    (not checked) and slack steps are not. A controller without a guarantee
    (:func:`ampc.sim.result.premises_broken`: the run broke a premise, or the study
    computed ``ASSUMPTIONS_HOLD = 0``, e.g. Ch.4 on the printed terminal ingredients)
    has no guarantee to break: its counts (the broken premises first) are listed with
    ``without_guarantee=True`` instead.
    """
    problems = []
    keys = (*PREMISE_KEYS, *UNCLEAN_KEYS) if without_guarantee else UNCLEAN_KEYS
    for controller, counts in audit.items():
        if premises_broken(counts) != without_guarantee:
            continue
        for key in keys:
            value = counts.get(key)
            if value:
                problems.append(f"{controller}: {int(value)} {key.replace('_', ' ')}")
    return problems


def premise_problems(audit: Mapping[str, Mapping[str, int | None]]) -> list[str]:
    """The premises the runs broke: ``["MPC: 8 parameter outside prior", ...]``.

    Only the counts checked in the run (:data:`ampc.sim.result.PREMISE_KEYS`), not a
    study's computed ``ASSUMPTIONS_HOLD = 0`` (a known property of the design it runs on
    purpose). Empty when every checked premise held.
    """
    return [f"{controller}: {int(count)} {key.replace('_', ' ')}"
            for controller, counts in audit.items()
            for key in PREMISE_KEYS if (count := counts.get(key))]


def build_summary(
    experiment: Experiment, spec: RunSpec, output: ExperimentOutput, figures: Iterable[str]
) -> dict[str, Any]:
    """The content of ``summary.json``: :data:`SUMMARY_KEYS`, then the study's own keys.

    The study's own top-level keys come from ``output.summary_extra``; strict-JSON ready.
    """
    audit = audit_counts(output)
    timing = {
        name: timing_stats(result.solve_time) for name, result in output.results.items()
    }
    summary = {
        "experiment": experiment.name,
        "quick": bool(spec.quick),
        "seed": int(spec.seed),
        "thesis": {c: dict(m) for c, m in experiment.thesis.items()},
        "metrics": {c: dict(m) for c, m in output.metrics.items()},
        "audit": audit,
        "timing": timing,
        "figures": [str(f) for f in figures],
    }
    clash = sorted(set(output.summary_extra) & set(SUMMARY_KEYS))
    if clash:
        raise ValueError(
            f"ExperimentOutput.summary_extra must not redefine the standard keys {clash}"
        )
    summary.update(output.summary_extra)
    return to_jsonable(summary)


def trajectory_arrays(results: Mapping[str, SimulationResult]) -> dict[str, np.ndarray]:
    """Every array of every result, keyed ``"CONTROLLER/field"`` (plus ``CONTROLLER/dt``
    and the column labels ``CONTROLLER/state_labels``, ``input_labels``, ``output_labels``,
    ``name [unit]`` of the model's signals).

    Absent optional arrays (``theta_hat`` without an estimator) are left out; status
    strings are stored as a fixed-width unicode array so the file loads without pickle.
    """
    arrays: dict[str, np.ndarray] = {}
    for name, result in results.items():
        arrays[f"{name}/dt"] = np.asarray(float(result.dt))
        names = result.names
        for group in ("states", "inputs", "outputs"):
            labels = getattr(names, group)
            if labels:  # the column names, "name [unit]"
                arrays[f"{name}/{group[:-1]}_labels"] = np.array(
                    [names.label(n) for n in labels], dtype=str)
        for field_name in _ARRAY_FIELDS:
            value = getattr(result, field_name)
            if value is None:
                continue
            array = np.asarray(value)
            if array.dtype == object:
                array = array.astype(str)
            arrays[f"{name}/{field_name}"] = array
    return arrays


def _save_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    # mypy cannot rule out a key "allow_pickle" in **arrays; the keys are "name/field".
    atomic_write(path, lambda handle: np.savez_compressed(handle, **arrays))  # type: ignore[arg-type]


def _remove_leftovers(out_dir: Path, name: str) -> None:
    """Remove hidden temporary folders a killed writer of ``name`` left in ``out_dir``."""
    for pattern in (f".{name}.tmp-*", f".{name}.old-*"):
        for leftover in out_dir.glob(pattern):
            if leftover.is_dir():
                shutil.rmtree(leftover, ignore_errors=True)


def _move_into_place(tmp: Path, final: Path) -> None:
    """Rename the finished folder ``tmp`` to ``final``, replacing an earlier result."""
    if not final.exists():
        os.rename(tmp, final)
        return
    if not final.is_dir():
        raise FileExistsError(f"{final} exists and is not a result folder")
    old = final.with_name(f".{final.name}.old-{uuid.uuid4().hex[:8]}")
    os.rename(final, old)
    try:
        os.rename(tmp, final)
    except BaseException:
        os.rename(old, final)  # put the earlier complete result back
        raise
    shutil.rmtree(old, ignore_errors=True)


def write_run(
    experiment: Experiment,
    spec: RunSpec,
    output: ExperimentOutput,
    out_dir: str | os.PathLike[str],
) -> Path:
    """Write the result folder ``out_dir/experiment.name/`` of one run, atomically.

    Parameters
    ----------
    experiment
        The experiment that was run (name, thesis table, figure function).
    spec
        The run's specification (seed, quick).
    output
        What ``experiment.run(spec)`` returned.
    out_dir
        Parent folder; created if missing.

    Returns
    -------
    pathlib.Path
        The run folder, holding ``summary.json``, ``trajectories.npz`` and the figures.

    Raises
    ------
    OSError
        When ``out_dir`` cannot be created or written.
    Exception
        Whatever the figure function raises; nothing is left behind in that case and an
        earlier result of the same experiment is untouched.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_leftovers(out_dir, experiment.name)
    final = out_dir / experiment.name
    tmp = out_dir / f".{experiment.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        _save_npz(tmp / TRAJECTORIES_FILE, trajectory_arrays(output.results))
        figures = [str(f) for f in experiment.figures(output, tmp)]
        missing = [f for f in figures if not (tmp / f).is_file()]
        if missing:
            raise RuntimeError(
                f"experiment {experiment.name!r} listed figures it did not write: {missing}"
            )
        details = {**({"parameters": dict(spec.parameters)} if spec.parameters else {}),
                   **output.details}
        if details:
            atomic_write_json(tmp / DETAILS_FILE, to_jsonable(details))
        # summary.json last: a folder with a summary is a complete one.
        atomic_write_json(tmp / SUMMARY_FILE, build_summary(experiment, spec, output, figures))
        _move_into_place(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def load_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read ``summary.json`` from a run folder (or the file itself).

    Raises
    ------
    FileNotFoundError
        When there is no summary.
    ValueError
        When the file is not a summary (wrong or missing keys).
    """
    path = Path(path)
    if path.is_dir():
        path = path / SUMMARY_FILE
    with open(path, encoding="utf-8") as handle:
        summary = json.load(handle)
    if not isinstance(summary, dict) or not set(SUMMARY_KEYS) <= set(summary):
        keys = sorted(summary) if isinstance(summary, dict) else type(summary).__name__
        raise ValueError(f"{path} is not an ampc run summary (keys: {keys})")
    problem = _summary_problem(summary)
    if problem is not None:
        raise ValueError(f"{path} is not an ampc run summary ({problem})")
    return summary


def _summary_problem(summary: Mapping[str, Any]) -> str | None:
    """What in a summary's structure is not what :func:`write_run` writes (or ``None``)."""
    number = (int, float, type(None))
    if not isinstance(summary["experiment"], str):
        return "experiment: expected text"
    if not isinstance(summary["seed"], int) or isinstance(summary["seed"], bool):
        return "seed: expected an integer"
    for key, allowed in (("thesis", number), ("metrics", number), ("audit", number),
                         ("timing", number)):
        table = summary[key]
        if table is None:
            continue
        if not isinstance(table, dict):
            return f"{key}: expected a mapping of controllers"
        for controller, row in table.items():
            if not isinstance(row, dict):
                return f"{key}.{controller}: expected a mapping"
            for name, value in row.items():
                if not isinstance(value, allowed) and not (key == "metrics"
                                                           and isinstance(value, str)):
                    return f"{key}.{controller}.{name}: expected a number or null"
    figures = summary["figures"]
    if figures is not None and (not isinstance(figures, list)
                                or not all(isinstance(f, str) for f in figures)):
        return "figures: expected a list of file names"
    return None
