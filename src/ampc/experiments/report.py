"""The reproduction report ``report.md`` / ``report.html``: thesis tables against ours,
figures, audit, timing.

Inside
------
* :func:`write_report`: writes ``OUT/report.md`` and the self-contained ``OUT/report.html``
  from the run summaries (``summary.json`` of each experiment, see
  :mod:`ampc.experiments.results`).
* :func:`report_blocks`: the report's content as :mod:`ampc.experiments.document`
  blocks, from which both files are rendered (so they say the same thing).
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
   ``docs/reproduction.md`` (in ``report.html`` the section's text itself, appended by
   :func:`notes_inlined`, so the page works when moved or sent);
3. the figures, linked relatively (``NAME/figure.png``) in ``report.md`` so the folder
   can be moved, embedded as ``data:`` URIs in ``report.html`` so the page is one file;
4. the guarantee audit (constraint violations, solver failures, steps at which the true
   parameter was outside the estimated set, slack steps, set growth; "not checked" where
   the run was not checked), flagged when it is not clean (in the HTML: green rows for a
   clean audit, red for an unclean one, amber for a controller "without a guarantee");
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
from ampc.experiments.document import (
    Block,
    BulletList,
    Code,
    Figure,
    Heading,
    Inline,
    Link,
    ListItem,
    Paragraph,
    Strong,
    Table,
    render_html,
    render_markdown,
)
from ampc.experiments.results import (
    ASSUMPTIONS_HOLD,
    AUDIT_KEYS,
    DETAILS_FILE,
    SUMMARY_FILE,
    atomic_write_text,
    audit_problems,
)
from ampc.sim.result import PREMISE_KEYS, UNCLEAN_KEYS, audit_status

__all__ = [
    "FAILURES_FILE",
    "LARGE_DIFFERENCE",
    "REPORT_FILE",
    "REPORT_HTML_FILE",
    "REPORT_TITLE",
    "format_value",
    "relative_difference",
    "notes_inlined",
    "report_blocks",
    "reproduction_link",
    "write_report",
]

#: The report's file name in the output folder of ``ampc reproduce``.
REPORT_FILE = "report.md"
#: The same report as one self-contained page (no network access needed to view it).
REPORT_HTML_FILE = "report.html"
#: The failed experiments the report lists (``{name: error}``), kept beside it so that
#: a report rebuilt later (``ampc run --config`` into the same folder) still lists them.
FAILURES_FILE = "failures.json"
#: The title of both files.
REPORT_TITLE = "ampc reproduction report"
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


def _cells(*texts: str) -> tuple[Inline, ...]:
    return tuple((t,) for t in texts)


def _comparison_table(summary: Mapping[str, Any], note: Inline | None) -> Table | None:
    """Rows controller, metric, thesis, ours, rel. diff. and (when ``note``) the note of a
    difference above :data:`LARGE_DIFFERENCE`."""
    thesis: Mapping[str, Mapping[str, float]] = summary.get("thesis") or {}
    ours: Mapping[str, Mapping[str, float]] = summary.get("metrics") or {}
    controllers = list(dict.fromkeys([*ours, *thesis]))
    rows: list[tuple[Inline, ...]] = []
    status: list[tuple[str | None, ...]] = []
    for controller in controllers:
        ours_c = ours.get(controller, {})
        thesis_c = thesis.get(controller, {})
        for metric in dict.fromkeys([*ours_c, *thesis_c]):
            t_value = thesis_c.get(metric)
            o_value = ours_c.get(metric)
            diff = relative_difference(o_value, t_value)
            large = diff is not None and abs(diff) > LARGE_DIFFERENCE
            row = _cells(controller, metric, format_value(t_value), format_value(o_value),
                         _percent(diff))
            cell_status: tuple[str | None, ...] = (None,) * 5
            if note is not None:
                row += (note if large else ("",),)
                cell_status += ("note",)
            rows.append(row)
            status.append(cell_status)
    if not rows:
        return None
    header = _cells("Controller", "Metric", "Thesis", "Ours", "Rel. diff.")
    if note is not None:
        header += ((f"Why (> {100 * LARGE_DIFFERENCE:.0f} %)",),)
    return Table(header, tuple(rows), cell_status=tuple(status))


def _verdict_status(verdict: str) -> str:
    """The colour of a claim's verdict (see :meth:`ampc.experiments.registry.Claim.verdict`)."""
    if verdict.startswith("holds in direction only"):
        return "partial"
    if verdict.startswith("holds"):
        return "holds"
    if verdict.startswith("not reproduced"):
        return "fails"
    return "unchecked"


def _claim_blocks(experiment: Any, summary: Mapping[str, Any]) -> list[Block]:
    """The claims first: the thesis's, ours in the same words, the verdict."""
    blocks: list[Block] = []
    for claim in getattr(experiment, "claims", ()):
        printed = claim.reduction(summary.get("thesis") or {})
        ours = claim.reduction(summary.get("metrics") or {})
        source = f" ({claim.source})" if claim.source else ""
        verdict = claim.verdict(ours, printed, bool(summary.get("quick")))
        blocks.append(BulletList((
            ListItem((Strong(f"Thesis{source}:"), f" {claim.sentence(printed)}.")),
            ListItem((Strong("Ours:"), f" {claim.sentence(ours)}.")),
            ListItem((Strong("Verdict:"), f" {verdict}.")),
        ), status=_verdict_status(verdict)))
    return blocks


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


def _details_list(details: Mapping[str, Any]) -> BulletList:
    """Nested bullet list of a details mapping (lists of numbers stay on one line)."""
    items = []
    for key, value in details.items():
        if isinstance(value, Mapping):
            items.append(ListItem((f"{key}:",), _details_list(value)))
        elif isinstance(value, float):
            items.append(ListItem((f"{key}: {format_value(value)}",)))
        else:
            items.append(ListItem((f"{key}: {json.dumps(value)}",)))
    return BulletList(tuple(items))


def _audit_status(counts: Mapping[str, int | None]) -> str:
    """``unguaranteed`` (premises broken or computed to fail), ``unclean``, ``clean``, or
    ``unchecked`` (:func:`ampc.sim.result.audit_status`)."""
    return audit_status(counts)


def _audit_table(audit: Mapping[str, Mapping[str, int | None]]) -> Table:
    header = _cells("Controller", *(key.replace("_", " ") for key in AUDIT_KEYS))
    rows, row_status, cell_status = [], [], []
    for controller, counts in audit.items():
        rows.append(_cells(controller, *(
            "not checked" if counts.get(k) is None else format_value(counts.get(k))
            for k in AUDIT_KEYS)))
        row_status.append(_audit_status(counts))
        cell_status.append((None, *(
            "unchecked" if counts.get(k) is None
            else "unclean" if k in UNCLEAN_KEYS and counts.get(k)
            else "unguaranteed" if k in PREMISE_KEYS and counts.get(k) else None
            for k in AUDIT_KEYS)))
    return Table(header, tuple(rows), tuple(row_status), tuple(cell_status))


def _experiment_blocks(
    summary: Mapping[str, Any], run_folder: Path | None = None
) -> list[Block]:
    name = summary["experiment"]
    blocks: list[Block] = [Heading(2, (name,))]
    experiment = _registered(name)
    if experiment is not None:
        blocks.append(Paragraph((f"{experiment.title}. Thesis: {experiment.thesis_reference}.",)))
    quick = bool(summary.get("quick"))
    blocks.append(Paragraph((f"Seed {summary['seed']}, {'quick' if quick else 'full'} run.",)))
    if quick and summary.get("thesis"):
        blocks.append(Paragraph((
            Strong("Quick run: not comparable to the printed table."),
            " It is shorter than the thesis's study (for a check of the machinery); ",
            Code(f"ampc run {name}"), " without ", Code("--quick"),
            " gives the comparable numbers.",
        ), status="note"))
    audit: Mapping[str, Mapping[str, int | None]] = summary.get("audit") or {}
    problems = audit_problems(audit)
    if problems:
        blocks.append(Paragraph(
            (Strong("Guarantee audit not clean:"), f" {'; '.join(problems)}."),
            status="unclean"))
    elif any(_audit_status(c) == "clean" for c in audit.values()):
        blocks.append(Paragraph(
            (Strong("Guarantee audit clean"), " (every count that was checked is zero)."),
            status="clean"))
    unguaranteed = [c for c, counts in audit.items() if _audit_status(counts) == "unguaranteed"]
    if unguaranteed:
        counted = audit_problems(audit, without_guarantee=True)
        blocks.append(Paragraph((
            "Without a guarantee (the premises of the theory did not hold for these: "
            "broken in the run, counted under ", Code("parameter outside prior"), ", ",
            Code("disturbance outside set"), ", ", Code("parameter rate exceeded"),
            ", or computed to fail, ", Code(f"{ASSUMPTIONS_HOLD} = 0"),
            f"): {', '.join(unguaranteed)}",
            f"; their counts: {'; '.join(counted)}." if counted else ".",
        ), status="unguaranteed"))
    if experiment is not None:
        blocks += _claim_blocks(experiment, summary)
    out_dir = run_folder if run_folder is not None else Path(".")
    section = getattr(experiment, "reproduction_section", "") if experiment else ""
    link = Link("docs/reproduction.md", reproduction_link(out_dir, section))
    if summary.get("thesis"):
        blocks.append(Paragraph((
            "What we checked in the thesis, the consistent readings we implement and the "
            f"investigation of every difference above {100 * LARGE_DIFFERENCE:.0f} % are in ",
            link, ".",
        )))
    else:
        blocks.append(Paragraph(("The thesis reports no table for this study; our values only.",)))
    note: Inline | None = None
    if summary.get("thesis"):
        if quick:
            note = ("quick run: not comparable",)
        else:
            reason = getattr(experiment, "difference_note", "") if experiment else ""
            note = (f"{reason or 'not explained yet'} (",
                    Link("why", reproduction_link(out_dir, section)), ")")
    table = _comparison_table(summary, note)
    if table is not None:
        blocks.append(table)
    blocks += [Figure(f"{name}: {figure}", f"{name}/{figure}")
               for figure in summary.get("figures") or []]
    if audit:
        blocks += [Paragraph(("Guarantee audit (counts of steps):",)), _audit_table(audit)]
    details = _load_details(run_folder, name) if run_folder is not None else None
    if details:
        blocks += [Paragraph(("Details (", Code(f"{name}/{DETAILS_FILE}"), "):")),
                   _details_list(details)]
    timing: Mapping[str, Mapping[str, float | None]] = summary.get("timing") or {}
    if timing:
        keys = ("median_ms", "p95_ms", "max_ms")
        rows = tuple(_cells(c, *(format_value(t.get(k)) for k in keys))
                     for c, t in timing.items())
        blocks += [Paragraph(("Time per solve (ms):",)),
                   Table(_cells("Controller", "median", "95th pct.", "max"), rows)]
    return blocks


def report_blocks(
    out_dir: str | os.PathLike[str],
    summaries: Iterable[Mapping[str, Any]],
    failures: Mapping[str, str] | None = None,
) -> list[Block]:
    """The content of the report, as :mod:`ampc.experiments.document` blocks.

    Arguments as :func:`write_report`; both files are rendered from these blocks.
    """
    out_dir = Path(out_dir)
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    blocks: list[Block] = [
        Heading(1, (REPORT_TITLE,)),
        BulletList((
            ListItem((f"Date: {now}",)),
            ListItem((f"ampc {__version__}, Python {platform.python_version()}",)),
            ListItem((f"Machine: {platform.platform()}, {platform.machine()}, "
                      f"{os.cpu_count()} logical CPUs",)),
        )),
        Paragraph(("Relative difference = (ours - thesis) / |thesis|; "
                   f"{_DASH} where the thesis has no value.",)),
    ]
    summaries = list(summaries)
    if summaries:
        rows = tuple(_cells(s["experiment"], "quick" if s["quick"] else "full", str(s["seed"]))
                     for s in summaries)
        status = tuple(
            "unclean" if audit_problems(s.get("audit") or {}) else
            "unguaranteed" if any(_audit_status(c) == "unguaranteed"
                                  for c in (s.get("audit") or {}).values())
            else "clean" if s.get("audit") else None
            for s in summaries)
        blocks.append(Table(_cells("Experiment", "Run", "Seed"), rows, status))
    if failures:
        blocks.append(Heading(2, ("Failed experiments",), status="unclean"))
        blocks.append(BulletList(tuple(
            ListItem((Strong(name), f": {error}")) for name, error in failures.items()
        ), status=None))
    for summary in summaries:
        blocks += _experiment_blocks(summary, out_dir)
    return blocks


def write_report(
    out_dir: str | os.PathLike[str],
    summaries: Iterable[Mapping[str, Any]],
    failures: Mapping[str, str] | None = None,
) -> Path:
    """Write ``out_dir/report.md`` and ``out_dir/report.html`` (each atomically).

    The two are rendered from the same :func:`report_blocks`; the HTML page embeds every
    figure as a base64 ``data:`` URI and has its style sheet inline, so it can be viewed
    (or sent) alone, without network access. Returns the path of ``report.md``.

    Parameters
    ----------
    out_dir
        The results folder holding one sub-folder per experiment.
    summaries
        The run summaries (as :func:`ampc.experiments.results.load_summary` returns them),
        in the order they should appear.
    failures
        ``{experiment: error text}`` of experiments that did not finish; recorded in
        ``out_dir/failures.json``. ``None`` (a report rebuilt after one more run): the
        recorded failures, less those experiments whose ``summary.json`` was written
        after the record (they have run since).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    failures = _recorded_failures(out_dir) if failures is None else dict(failures)
    atomic_write_text(out_dir / FAILURES_FILE, json.dumps(failures, indent=2) + "\n")
    blocks = report_blocks(out_dir, summaries, failures)
    atomic_write_text(out_dir / REPORT_HTML_FILE,
                      render_html(notes_inlined(blocks), REPORT_TITLE, out_dir))
    return atomic_write_text(out_dir / REPORT_FILE, render_markdown(blocks))


def _note_sections() -> dict[str, tuple[str, list[str]]]:
    """``{slug: (heading, lines)}`` of every section of the checkout's reproduction notes."""
    path = Path(__file__).resolve().parents[3] / _REPRODUCTION
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return {}
    sections: dict[str, tuple[str, list[str]]] = {}
    starts = [(i, len(m.group(1)), m.group(2)) for i, line in enumerate(lines)
              if (m := re.match(r"^(#{2,3}) (.+)$", line))]
    for j, (i, level, title) in enumerate(starts):
        end = next((k for k, lv, _ in starts[j + 1:] if lv <= level), len(lines))
        sections[_slug(title)] = (title, lines[i + 1:end])
    return sections


def notes_inlined(blocks: list[Block]) -> list[Block]:
    """The blocks of ``report.html``: links to the reproduction notes become text, and the
    sections they name are appended, so the page read alone (sent, moved) says it all.

    A link ``docs/reproduction.md#section`` reads "docs/reproduction.md, section
    “Section” (at the end of this page)"; the section's text follows the report under a
    heading "Reproduction notes", paragraph by paragraph (Markdown as written). Without
    a source checkout (an installed package) the link names the section and the file.
    """
    sections = _note_sections()
    used: dict[str, tuple[str, list[str]]] = {}

    def inline(text: Inline) -> Inline:
        out: list[Any] = []
        for piece in text:
            path, _, slug = piece.href.partition("#") if isinstance(piece, Link) else ("", "", "")
            if not isinstance(piece, Link) or not path.endswith(_REPRODUCTION.name):
                out.append(piece)
                continue
            title = sections.get(slug, (slug, []))[0] if slug else ""
            where = f", section “{title}”" if title else ""
            if slug in sections:
                used[slug] = sections[slug]
                where += " (at the end of this page)"
            out.append(f"{piece.text} ({_REPRODUCTION.as_posix()}{where})")
        return tuple(out)

    def convert(block: Block) -> Block:
        if isinstance(block, Paragraph):
            return Paragraph(inline(block.text), block.status)
        if isinstance(block, Heading):
            return Heading(block.level, inline(block.text), block.status)
        if isinstance(block, Table):
            return Table(tuple(inline(c) for c in block.header),
                         tuple(tuple(inline(c) for c in row) for row in block.rows),
                         block.row_status, block.cell_status)
        if isinstance(block, BulletList):
            return convert_list(block)
        return block

    def convert_list(block: BulletList) -> BulletList:
        return BulletList(tuple(
            ListItem(inline(i.text), convert_list(i.children) if i.children else None,
                     i.status) for i in block.items), block.status)

    out = [convert(b) for b in blocks]
    if used:
        out.append(Heading(2, ("Reproduction notes",)))
        for title, lines in used.values():
            out.append(Heading(3, (title,)))
            text = "\n".join(lines)
            out += [Paragraph((" ".join(part.split()),))
                    for part in re.split(r"\n\s*\n", text) if part.strip()]
    return out


def _recorded_failures(out_dir: Path) -> dict[str, str]:
    """``out_dir/failures.json`` without the experiments that have run since."""
    record = out_dir / FAILURES_FILE
    try:
        recorded = json.loads(record.read_text(encoding="utf-8"))
        when = record.stat().st_mtime
    except (OSError, ValueError):
        return {}
    if not isinstance(recorded, dict):
        return {}
    out = {}
    for name, error in recorded.items():
        summary = out_dir / str(name) / SUMMARY_FILE
        if summary.is_file() and summary.stat().st_mtime > when:
            continue
        out[str(name)] = str(error)
    return out
