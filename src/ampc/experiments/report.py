"""The reproduction report ``report.md``: thesis tables against ours, figures, audit, timing.

Inside
------
* :func:`write_report`: writes ``OUT/report.md`` from the run summaries (``summary.json``
  of each experiment, see :mod:`ampc.experiments.results`).
* :func:`relative_difference`, :func:`format_value`: the number formatting of the tables.

Per experiment the report has

1. the claims first (:class:`ampc.experiments.registry.Claim`): the thesis's claim
   ("ALMPC 32 % less J_p than RMPC"), ours in the same form, and the verdict; a quick
   run is marked as not comparable to the printed table;
2. a table *thesis vs ours*: one row per controller and metric with the thesis's value,
   ours and the relative difference ``(ours - thesis) / |thesis|`` in percent (``—``
   where the thesis reports no value, or the value is zero so the ratio is undefined);
   every difference above 10 % carries the experiment's one-line reason
   (``Experiment.difference_note``) and a link to its section of
   ``docs/reproduction.md``;
3. the figures, linked relatively (``NAME/figure.png``) so the folder can be moved;
4. the guarantee audit (constraint violations, solver failures, steps at which the true
   parameter was outside the estimated set, slack steps, set growth; "not checked" where
   the run was not checked), flagged when it is not clean;
5. per-solve timing (median, 95th percentile, maximum, in ms).

The header names the machine (``os.cpu_count()``, platform, Python) and the date, since
timings mean nothing without them. Experiments that failed are listed with their error.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ampc import __version__
from ampc.experiments.results import (
    AUDIT_KEYS,
    DETAILS_FILE,
    atomic_write_text,
    audit_problems,
)

__all__ = [
    "LARGE_DIFFERENCE",
    "REPORT_FILE",
    "format_value",
    "reproduction_link",
    "relative_difference",
    "write_report",
]

#: The report's file name in the output folder of ``ampc reproduce``.
REPORT_FILE = "report.md"
#: A relative difference above this carries its reason and a link in the report.
LARGE_DIFFERENCE = 0.10
_DASH = "—"
_REPRODUCTION = Path("docs") / "reproduction.md"


def _slug(heading: str) -> str:
    """The anchor GitHub and MkDocs give a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def reproduction_link(out_dir: Path, section: str = "") -> str:
    """Link from ``out_dir/report.md`` to ``docs/reproduction.md`` (and its ``section``).

    Relative to the source checkout the package runs from when it has the file (so the
    link works in a local ``results/``), else the repository path ``docs/reproduction.md``.
    """
    checkout = Path(__file__).resolve().parents[3] / _REPRODUCTION
    target = _REPRODUCTION.as_posix()
    if checkout.is_file():
        try:
            target = Path(os.path.relpath(checkout, Path(out_dir).resolve())).as_posix()
        except ValueError:  # another drive (Windows)
            target = checkout.as_posix()
    return f"{target}#{_slug(section)}" if section else target


def relative_difference(ours: float | None, thesis: float | None) -> float | None:
    """``(ours - thesis) / |thesis|``, or ``None`` when undefined (missing or zero thesis)."""
    if ours is None or thesis is None:
        return None
    if not (math.isfinite(ours) and math.isfinite(thesis)) or thesis == 0:
        return None
    return (ours - thesis) / abs(thesis)


def format_value(value: Any) -> str:
    """A table cell: 4 significant digits for floats, ``—`` for a missing value."""
    if value is None:
        return _DASH
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else _DASH
    return str(value)


def _percent(value: float | None) -> str:
    return _DASH if value is None else f"{100 * value:+.2f} %"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _comparison_rows(summary: Mapping[str, Any], note: str = "") -> list[list[str]]:
    """Rows controller, metric, thesis, ours, rel. diff. and (when ``note``) the note of a
    difference above :data:`LARGE_DIFFERENCE`."""
    thesis: Mapping[str, Mapping[str, float]] = summary.get("thesis") or {}
    ours: Mapping[str, Mapping[str, float]] = summary.get("metrics") or {}
    controllers = list(dict.fromkeys([*ours, *thesis]))
    rows = []
    for controller in controllers:
        ours_c = ours.get(controller, {})
        thesis_c = thesis.get(controller, {})
        for metric in dict.fromkeys([*ours_c, *thesis_c]):
            t_value = thesis_c.get(metric)
            o_value = ours_c.get(metric)
            diff = relative_difference(o_value, t_value)
            row = [controller, metric, format_value(t_value), format_value(o_value),
                   _percent(diff)]
            if note:
                row.append(note if diff is not None and abs(diff) > LARGE_DIFFERENCE else "")
            rows.append(row)
    return rows


def _claim_lines(experiment: Any, summary: Mapping[str, Any]) -> list[str]:
    """The claims first: the thesis's, ours in the same words, the verdict."""
    lines: list[str] = []
    for claim in getattr(experiment, "claims", ()):
        printed = claim.reduction(summary.get("thesis") or {})
        ours = claim.reduction(summary.get("metrics") or {})
        source = f" ({claim.source})" if claim.source else ""
        lines += [
            f"- **Thesis{source}:** {claim.sentence(printed)}.",
            f"- **Ours:** {claim.sentence(ours)}.",
            f"- **Verdict:** {claim.verdict(ours, printed, bool(summary.get('quick')))}.",
            "",
        ]
    return lines


def _registered(name: str) -> Any:
    """The registered experiment of that name, or None (a summary of an unknown one)."""
    from ampc.experiments import registry

    try:
        return registry.get(name)
    except registry.UnknownExperimentError:
        return None


def _load_details(out_dir: Path, name: str) -> Mapping[str, Any] | None:
    path = out_dir / name / DETAILS_FILE
    if not path.is_file():
        return None
    with open(path, encoding="utf-8") as handle:
        return json.load(handle)


def _details_lines(details: Mapping[str, Any], depth: int = 0) -> list[str]:
    """Nested bullet list of a details mapping (lists of numbers stay on one line)."""
    lines = []
    indent = "  " * depth
    for key, value in details.items():
        if isinstance(value, Mapping):
            lines.append(f"{indent}- {key}:")
            lines += _details_lines(value, depth + 1)
        elif isinstance(value, float):
            lines.append(f"{indent}- {key}: {format_value(value)}")
        else:
            lines.append(f"{indent}- {key}: {json.dumps(value)}")
    return lines


def _experiment_section(
    summary: Mapping[str, Any], run_folder: Path | None = None
) -> list[str]:
    name = summary["experiment"]
    lines = [f"## {name}", ""]
    experiment = _registered(name)
    if experiment is not None:
        lines += [f"{experiment.title}. Thesis: {experiment.thesis_reference}.", ""]
    quick = bool(summary.get("quick"))
    lines.append(f"Seed {summary['seed']}, {'quick' if quick else 'full'} run.")
    lines.append("")
    if quick and summary.get("thesis"):
        lines += [
            "**Quick run: not comparable to the printed table.** It is shorter than the "
            "thesis's study (for a check of the machinery); `ampc run "
            f"{name}` without `--quick` gives the comparable numbers.",
            "",
        ]
    problems = audit_problems(summary.get("audit") or {})
    if problems:
        lines += [f"**Guarantee audit not clean:** {'; '.join(problems)}.", ""]
    unguaranteed = audit_problems(summary.get("audit") or {}, without_guarantee=True)
    if unguaranteed:
        lines += [
            f"Without a guarantee (the assumptions of the theory were computed to fail for "
            f"these, `assumptions_hold = 0`): {'; '.join(unguaranteed)}.",
            "",
        ]
    if experiment is not None:
        lines += _claim_lines(experiment, summary)
    out_dir = run_folder if run_folder is not None else Path(".")
    section = getattr(experiment, "reproduction_section", "") if experiment else ""
    link = f"[docs/reproduction.md]({reproduction_link(out_dir, section)})"
    if summary.get("thesis"):
        lines += [
            f"What we checked in the thesis, the consistent readings we implement and the "
            f"investigation of every difference above {100 * LARGE_DIFFERENCE:.0f} % are in "
            f"{link}.",
            "",
        ]
    if not summary.get("thesis"):
        lines += ["The thesis reports no table for this study; our values only.", ""]
    if quick:
        note = "quick run: not comparable"
    else:
        reason = getattr(experiment, "difference_note", "") if experiment else ""
        note = f"{reason or 'not explained yet'} ([why]({reproduction_link(out_dir, section)}))"
    rows = _comparison_rows(summary, note if summary.get("thesis") else "")
    if rows:
        header = ["Controller", "Metric", "Thesis", "Ours", "Rel. diff."]
        if summary.get("thesis"):
            header.append(f"Why (> {100 * LARGE_DIFFERENCE:.0f} %)")
        lines += _table(header, rows)
        lines.append("")
    for figure in summary.get("figures") or []:
        lines += [f"![{name}: {figure}]({name}/{figure})", ""]
    audit: Mapping[str, Mapping[str, int]] = summary.get("audit") or {}
    if audit:
        lines += ["Guarantee audit (counts of steps):", ""]
        header = ["Controller", *(key.replace("_", " ") for key in AUDIT_KEYS)]
        rows = [[c, *("not checked" if counts.get(k) is None else format_value(counts.get(k))
                      for k in AUDIT_KEYS)] for c, counts in audit.items()]
        lines += _table(header, rows)
        lines.append("")
    details = _load_details(run_folder, name) if run_folder is not None else None
    if details:
        lines += [f"Details (`{name}/{DETAILS_FILE}`):", ""]
        lines += _details_lines(details)
        lines.append("")
    timing: Mapping[str, Mapping[str, float | None]] = summary.get("timing") or {}
    if timing:
        lines += ["Time per solve (ms):", ""]
        keys = ("median_ms", "p95_ms", "max_ms")
        rows = [[c, *(format_value(t.get(k)) for k in keys)] for c, t in timing.items()]
        lines += _table(["Controller", "median", "95th pct.", "max"], rows)
        lines.append("")
    return lines


def write_report(
    out_dir: str | os.PathLike[str],
    summaries: Iterable[Mapping[str, Any]],
    failures: Mapping[str, str] | None = None,
) -> Path:
    """Write ``out_dir/report.md`` (atomically) and return its path.

    Parameters
    ----------
    out_dir
        The results folder holding one sub-folder per experiment.
    summaries
        The run summaries (as :func:`ampc.experiments.results.load_summary` returns them),
        in the order they should appear.
    failures
        ``{experiment: error text}`` of experiments that did not finish.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# ampc reproduction report",
        "",
        f"- Date: {now}",
        f"- ampc {__version__}, Python {platform.python_version()}",
        f"- Machine: {platform.platform()}, {platform.machine()}, "
        f"{os.cpu_count()} logical CPUs",
        "",
        "Relative difference = (ours - thesis) / |thesis|; "
        f"{_DASH} where the thesis has no value.",
        "",
    ]
    summaries = list(summaries)
    if summaries:
        rows = [[s["experiment"], "quick" if s["quick"] else "full", str(s["seed"])]
                for s in summaries]
        lines += _table(["Experiment", "Run", "Seed"], rows)
        lines.append("")
    if failures:
        lines += ["## Failed experiments", ""]
        lines += [f"- **{name}**: {error}" for name, error in failures.items()]
        lines.append("")
    for summary in summaries:
        lines += _experiment_section(summary, out_dir)
    return atomic_write_text(out_dir / REPORT_FILE, "\n".join(lines).rstrip() + "\n")
