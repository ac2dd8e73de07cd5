"""The ``ampc`` command: list, run and reproduce the thesis studies, run campaigns.

Sub-commands
------------
``ampc list``
    Registered experiments with their titles and thesis references.
``ampc show NAME``
    An experiment's thesis reference, claims and parameters (types, defaults, ranges);
    ``ampc run NAME --help`` shows the parameters too.
``ampc run NAME [--quick] [--seed S] [--set KEY=VALUE ...] [--out DIR]``
    One run of experiment ``NAME``, written to ``DIR/NAME/`` (``summary.json``,
    ``trajectories.npz``, figures; see :mod:`ampc.experiments.results`), then its
    metrics and guarantee audit.
``ampc reproduce [--quick] [--seed S] [--out DIR]``
    Every registered experiment in turn, then ``DIR/report.md``. A failing experiment is
    reported and the others still run.
``ampc campaign NAME --runs N [--max-runs M] [--workers W] [--scheduler ADDR]
[--worker-timeout SECONDS] [--quick] [--seed S] [--set KEY=VALUE ...] [--no-sample]
[--retry-failed] [--out DIR]``
    A Monte Carlo campaign on dask.distributed, resumable
    (:mod:`ampc.experiments.campaign`).
``ampc run --config FILE [--quick] [--seed S] [--out DIR]``, ``ampc campaign --config
FILE [--quick] [--workers W] [--scheduler ADDR] [--retry-failed] [--out DIR]``
    The closed loop / the campaign and sweep of a configuration file (``docs/config.md``,
    :mod:`ampc.experiments.config`, :mod:`ampc.experiments.user_config`); ``NAME`` and
    ``--config`` are exclusive, and the file is validated before anything is written.
``ampc export --config FILE --controller LABEL --out DIR [--build] [--overwrite]``
    The online step of one controller of a configuration file as C sources (header
    ``ampc.h`` with ``ampc_step``, data, solver, Makefile; :mod:`ampc.control.export`),
    compiled with ``--build``. A controller that cannot be exported is refused in one
    line naming what cannot be, and nothing is written.
``ampc config-schema``
    The JSON Schema of configuration files.

Everything the command line says is checked before any work starts: options, the seed,
a configuration file, and every ``--set`` value against the experiment's declared parameters (type,
integer-ness, range). A refused command writes nothing (no folder, no database row).

Exit codes (:data:`EXIT_CODES`): 0 success with a clean audit; 1 an experiment or run
failed (or a campaign lost every worker for ``--worker-timeout`` seconds, or holds damaged
rows); 2 a usage error (unknown experiment, bad option or parameter value, unwritable
folder, a folder or database of something else, read-only or held by another campaign,
an unreachable scheduler, a limit exceeded: ``--max-runs``, sweep points, configuration
size, an optimisation problem above ``AMPC_MAX_PROBLEM_MEMORY``); 3 the runs finished and
their results are written, but the guarantee audit is not clean (constraint violations,
solver failures, the true parameter outside the estimated set, a set that grew); 4 the
runs finished and are written, but a run broke a premise of the guarantee (the true
parameter outside the prior set, a disturbance outside the declared set, a parameter
drifting faster than its rate bound), so its results are without a guarantee (3 wins
when both apply); 130 interrupted (Ctrl-C or SIGTERM). User errors are one line
``ampc: error: ...`` on stderr, never a traceback (``--debug`` shows tracebacks of
failures). ``ampc`` (console script) and
``python -m ampc`` both call :func:`main`.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import typing
from collections.abc import Sequence
from pathlib import Path

from ampc import __version__

__all__ = ["EXIT_AUDIT", "EXIT_CODES", "EXIT_NO_GUARANTEE", "build_parser", "main"]

_DEFAULT_OUT = "results"

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_AUDIT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_NO_GUARANTEE = 4
#: What each exit code of ``ampc`` means.
EXIT_CODES: dict[int, str] = {
    EXIT_OK: "success, guarantee audit clean",
    EXIT_FAILED: "an experiment or run failed",
    EXIT_USAGE: "usage error (bad option or parameter value, unknown experiment, a limit "
    "exceeded, unwritable, foreign or busy folder, unreachable scheduler); nothing written",
    EXIT_AUDIT: "finished and written, but the guarantee audit is not clean",
    EXIT_NO_GUARANTEE: "finished and written, but a run broke a premise of the guarantee "
    "(true parameter outside the prior set, disturbance outside its set, rate bound "
    "exceeded): without a guarantee",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C or SIGTERM); finished results are kept",
}

#: Largest seed accepted (run i of a campaign has seed S + i, stored as a 64-bit integer).
_MAX_SEED = 2**62
#: Largest --runs / --max-runs the parser reads (the campaign limit itself is --max-runs).
_MAX_RUNS = 2**62


class UsageError(Exception):
    """A mistake in the command line or its arguments (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``ampc run: error: ... (see 'ampc run --help')``."""

    def error(self, message: str) -> typing.NoReturn:
        # argparse quotes some arguments raw: escape what would break the one line.
        message = "".join(c if c.isprintable() else repr(c)[1:-1] for c in message)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _integer(name: str, low: int, high: int) -> typing.Callable[[str], int]:
    """An argparse type: an integer in ``[low, high]``, refused with a message naming it."""

    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            what = "a non-negative integer" if low == 0 else f"an integer >= {low}"
            if value is not None and value > high:
                what += f" of at most {high}"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    parse.__name__ = name  # argparse names the type in some messages
    return parse


def _seconds(text: str) -> float:
    """An argparse type: a positive finite number of seconds."""
    try:
        value = float(text.strip())
    except ValueError:
        value = float("nan")
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got "
                                         f"{text!r}")
    return value


def _add_set(parser: argparse.ArgumentParser, help_text: str) -> None:
    parser.add_argument(
        "--set", dest="fixed", action="append", default=[], metavar="KEY=VALUE", help=help_text
    )


def _add_common(parser: argparse.ArgumentParser, out_help: str) -> None:
    parser.add_argument("--quick", action="store_true", help="short horizon, for a fast check")
    parser.add_argument("--seed", type=_integer("seed", 0, _MAX_SEED), default=None,
                        metavar="S", help="random seed, a non-negative integer (default 0; "
                        "with --config: simulation.seed)")
    parser.add_argument("--out", metavar="DIR", default=None, help=out_help)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ampc`` with its sub-commands."""
    codes = "\n".join(f"  {code:<4} {meaning}" for code, meaning in EXIT_CODES.items())
    parser = _Parser(
        prog="ampc",
        description="Adaptive and robust MPC of uncertain systems: run the thesis studies.",
        epilog=f"exit codes:\n{codes}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"ampc {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help="show Python tracebacks of failures"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    sub.add_parser("list", help="list the experiments", description="List the experiments.")
    show = sub.add_parser(
        "show", help="an experiment's claims and parameters",
        description="Show an experiment's thesis reference, claims and parameters (types, "
        "defaults, ranges).",
    )
    show.add_argument("name", metavar="NAME", help="experiment name (see 'ampc list')")

    run = sub.add_parser(
        "run",
        help="run one experiment",
        description="Run one experiment and write DIR/NAME/ (summary.json, trajectories.npz, "
        "figures); print its metrics and guarantee audit. Exit code 3 when the audit is not "
        "clean, 4 when a run broke a premise of the guarantee (results are still written). "
        "'ampc run NAME --help' lists NAME's "
        "parameters.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run.add_argument("name", metavar="NAME", nargs="?", default=None,
                     help="experiment name (see 'ampc list')")
    run.add_argument("--config", metavar="FILE", default=None,
                     help="run the closed loop of a configuration file instead of NAME "
                     "(see docs/config.md, 'ampc config-schema'); writes DIR/<its name>/")
    _add_common(run, f"results folder (default {_DEFAULT_OUT}/)")
    _add_set(run, "set a parameter of the run, e.g. --set disturbance=boundary "
             "(repeatable; checked against the experiment's declared type and range, see "
             "'ampc show NAME'; recorded in details.json)")

    reproduce = sub.add_parser(
        "reproduce",
        help="run every experiment and write the report",
        description="Run every registered experiment, then write DIR/report.md. A failing "
        "experiment is reported and the others still run (exit code 1; 3 when all finished "
        "but an audit is not clean; 4 when a run broke a premise of the guarantee).",
    )
    _add_common(reproduce, f"results folder (default {_DEFAULT_OUT}/)")

    campaign = sub.add_parser(
        "campaign",
        help="Monte Carlo campaign on Dask",
        description="Run N seeded runs of an experiment on dask.distributed; each finished "
        "run is recorded in DIR/campaign.sqlite, statistics of runs 0..N-1 in "
        "DIR/campaign.json. Running again into the same folder resumes (recorded runs are "
        "skipped; --retry-failed runs the failed ones again). Exit code 1 when a run "
        "failed, 3 when the audit totals are not clean, 4 when a run broke a premise of the "
        "guarantee.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    campaign.add_argument("name", metavar="NAME", nargs="?", default=None,
                          help="experiment name (see 'ampc list')")
    campaign.add_argument("--config", metavar="FILE", default=None,
                          help="the campaign (runs, seeds, sweep) of a configuration file "
                          "instead of NAME; its 'campaign' key says what to run")
    campaign.add_argument("--runs", type=_integer("runs", 1, _MAX_RUNS), default=None,
                          metavar="N", help="number of runs: the run indices 0..N-1 "
                          "(required with NAME; at most --max-runs)")
    campaign.add_argument("--max-runs", type=_integer("max-runs", 1, _MAX_RUNS),
                          default=None, metavar="N",
                          help="raise the limit on --runs (default 100000; with --config: "
                          "campaign.max_runs)")
    campaign.add_argument(
        "--worker-timeout", type=_seconds, default=None, metavar="SECONDS",
        help="stop the campaign when the cluster has had no worker for this long (default "
        "60; with --config: campaign.worker_timeout); its recorded runs are kept")
    campaign.add_argument(
        "--workers", type=_integer("workers", 1, 1024), default=None, metavar="W",
        help="worker processes of the local cluster (default 2; with --config: "
        "campaign.workers)",
    )
    campaign.add_argument(
        "--scheduler", metavar="ADDRESS", default=None,
        help="address of an existing Dask scheduler (default: start a local cluster)",
    )
    campaign.add_argument("--quick", action="store_true", help="quick variant of the runs")
    campaign.add_argument(
        "--seed", type=_integer("seed", 0, _MAX_SEED), default=None, metavar="S",
        help="seed of run 0, a non-negative integer; run i has S+i",
    )
    _add_set(campaign, "fix a parameter in every run, e.g. --set r_star=0.47 (repeatable; "
             "checked like 'ampc run --set'); one campaign per value makes a parameter sweep")
    campaign.add_argument(
        "--no-sample", dest="sample", action="store_false",
        help="do not draw the experiment's random parameters: runs differ by seed only",
    )
    campaign.add_argument(
        "--retry-failed", action="store_true",
        help="run the recorded failed runs again (the new result replaces the failed row)",
    )
    campaign.add_argument(
        "--out", metavar="DIR", default=None,
        help=f"campaign folder (default {_DEFAULT_OUT}/campaigns/NAME/)",
    )
    export = sub.add_parser(
        "export", help="write a controller's online step as C sources",
        description="Write the online step of one controller of a configuration file as "
        "self-contained C sources into DIR: ampc.h (the entry point ampc_step), the step, "
        "its fixed data, the generated solver and a Makefile (libampc.a, libampc.so). "
        "See docs/guide/export.md.",
    )
    export.add_argument("--config", metavar="FILE", required=True,
                        help="configuration file (see docs/config.md)")
    export.add_argument("--controller", metavar="LABEL", required=True,
                        help="label of the controller in the file's 'controllers' list")
    export.add_argument("--out", metavar="DIR", required=True,
                        help="folder to write (must not exist or be empty)")
    export.add_argument("--build", action="store_true",
                        help="compile it with make and the system C compiler")
    export.add_argument("--overwrite", action="store_true",
                        help="replace DIR if it exists")
    sub.add_parser(
        "config-schema", help="print the JSON Schema of configuration files",
        description="Print the JSON Schema (draft 2020-12) of the configuration files of "
        "'ampc run --config' and 'ampc campaign --config' (structure; shapes, finiteness "
        "and set non-emptiness are checked beyond it).",
    )
    return parser


def _parse_set(items: Sequence[str]) -> dict[str, str]:
    """``["r_star=0.47", "disturbance=boundary"]`` -> ``{"r_star": "0.47", ...}`` (text)."""
    fixed: dict[str, str] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or not raw.strip():
            raise UsageError(f"--set expects KEY=VALUE, got {_shown(item)}")
        if key in fixed:
            raise UsageError(f"--set {_shown(key)} is given twice")
        fixed[key] = raw.strip()
    return fixed


def _shown(text: str, limit: int = 60) -> str:
    shown = repr(text)
    return shown if len(shown) <= limit else shown[: limit - 3] + "..."


def _checked_parameters(experiment, items: Sequence[str]) -> dict[str, typing.Any]:
    """The ``--set`` values converted and checked against the experiment's parameters."""
    raw = _parse_set(items)
    try:
        return experiment.check_parameters(raw)
    except ValueError as exc:
        raise UsageError(f"{exc} (see 'ampc show {experiment.name}')") from None


# ----------------------------------------------------------------------------- helpers


def _experiment(name: str):  # -> Experiment
    from ampc.experiments import registry

    try:
        return registry.get(name)
    except registry.UnknownExperimentError as exc:
        raise UsageError(str(exc)) from None


class _OutputFolder:
    """A results folder, created if needed; what this command created is removed again
    (when still empty) if the command ends without writing results."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.created: list[Path] = []
        missing = []
        probe_dir = self.path
        while not probe_dir.exists() and probe_dir != probe_dir.parent:
            missing.append(probe_dir)
            probe_dir = probe_dir.parent
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self.created = [m for m in missing if m.is_dir()]  # deepest first
            probe = self.path / f".ampc-write-test-{os.getpid()}"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            self.discard()
            reason = exc.strerror or str(exc)
            raise UsageError(f"cannot write to {self.path}: {reason}") from None

    def discard(self) -> None:
        """Remove the folders this command created, if they are (still) empty."""
        for folder in self.created:
            try:
                folder.rmdir()
            except OSError:
                break


def _cell(value: typing.Any) -> str:
    if value is None:
        return "not checked"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _print_table(rows: typing.Mapping[str, typing.Mapping[str, typing.Any]], indent: str) -> None:
    for controller, values in rows.items():
        cells = ", ".join(f"{k}={_cell(v)}" for k, v in values.items())
        print(f"{indent}{controller}: {cells}")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _audit_verdict(audit: typing.Mapping[str, typing.Mapping[str, typing.Any]], what: str) -> int:
    """Print whether ``audit`` is clean and its premises held; the exit code (0,
    :data:`EXIT_AUDIT`, or :data:`EXIT_NO_GUARANTEE`)."""
    from ampc.experiments.results import audit_problems, premise_problems

    problems = audit_problems(audit)
    broken = premise_problems(audit)
    code = EXIT_AUDIT if problems else EXIT_NO_GUARANTEE if broken else EXIT_OK
    if broken:
        print(f"ampc: without a guarantee ({what}): the premises did not hold: "
              f"{'; '.join(broken)}" + ("" if problems else f" (exit code {code})"),
              file=sys.stderr)
    if problems:
        print(f"ampc: audit not clean ({what}): {'; '.join(problems)} "
              f"(exit code {EXIT_AUDIT})", file=sys.stderr)
    return code


def _name_or_config(args: argparse.Namespace, command: str) -> None:
    """Exactly one of NAME and --config FILE."""
    if args.name is not None and args.config is not None:
        raise UsageError(f"{command}: give either NAME or --config FILE, not both (got NAME "
                         f"{_shown(args.name)} and --config {_shown(args.config)})")
    if args.name is None and args.config is None:
        raise UsageError(f"{command}: expected an experiment NAME (see 'ampc list') or "
                         "--config FILE")


def _load_config(path: str):  # -> UserConfig
    """The validated configuration file (a usage error naming the key path otherwise)."""
    from ampc.experiments.config import ConfigError, load_config

    try:
        return load_config(path)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None


#: Options of a NAME campaign/run that a configuration file sets itself, and where.
_SET_IN_FILE = {"fixed": ("--set", "edit the key itself, or list values in campaign.sweep"),
                "runs": ("--runs", "campaign.runs"), "seed": ("--seed", "campaign.seed"),
                "sample": ("--no-sample", "campaign.sample_true_parameter")}


def _refuse_with_config(args: argparse.Namespace, options: Sequence[str]) -> None:
    """Refuse the options in ``options`` that were given along with ``--config``."""
    for attr in options:
        value = getattr(args, attr)
        if (value is False) if attr == "sample" else value not in (None, []):
            flag, where = _SET_IN_FILE[attr]
            raise UsageError(f"{flag} cannot be combined with --config (in the configuration "
                             f"file: {where})")


# ---------------------------------------------------------------------------- commands


def _cmd_list(args: argparse.Namespace) -> int:
    from ampc.experiments import registry

    names = registry.names()
    if not names:
        print("no experiments registered")
        return 0
    width = max(len(n) for n in names)
    for name in names:
        experiment = registry.get(name)
        print(f"{name:<{width}}  {experiment.title}  [{experiment.thesis_reference}]")
    return 0


def _parameter_lines(experiment) -> list[str]:
    infos = experiment.describe_parameters()
    if not infos:
        return ["parameters: none"]
    rows = [("name", "type", "default", "range", "meaning")]
    rows += [(i.name, i.type, "none" if i.default is None else str(i.default), i.range, i.doc)
             for i in infos]
    widths = [max(len(r[c]) for r in rows) for c in range(4)]
    lines = ["parameters (--set NAME=VALUE):"]
    for row in rows:
        cells = "  ".join(cell.ljust(widths[c]) for c, cell in enumerate(row[:4]))
        lines.append(f"  {cells}  {row[4]}".rstrip())
    return lines


def _cmd_show(args: argparse.Namespace) -> int:
    experiment = _experiment(args.name)
    print(f"{experiment.name}: {experiment.title}")
    print(f"thesis: {experiment.thesis_reference}")
    for claim in experiment.claims:
        reduction = claim.reduction(experiment.thesis)
        print(f"claim ({claim.source or 'thesis'}): {claim.sentence(reduction)}")
    print(f"controllers: {', '.join(experiment.controllers)}")
    print(f"metrics: {', '.join(experiment.metrics)}")
    for line in _parameter_lines(experiment):
        print(line)
    return 0


def _run_one(
    experiment, seed: int, quick: bool, out: Path, progress: bool,
    parameters: dict[str, typing.Any] | None = None,
) -> Path:
    from ampc.experiments.registry import RunSpec
    from ampc.experiments.results import write_run

    spec = RunSpec(seed=seed, quick=quick, parameters=parameters or {}, progress=progress)
    output = experiment.run(spec)
    return write_run(experiment, spec, output, out)


def _cmd_run(args: argparse.Namespace) -> int:
    from ampc.experiments.results import load_summary

    _name_or_config(args, "run")
    if args.config is not None:
        _refuse_with_config(args, ("fixed",))
        config = _load_config(args.config)  # a bad file: usage error, nothing written
        label = config.name
    else:
        experiment = _experiment(args.name)  # unknown name: usage error before any work
        parameters = _checked_parameters(experiment, args.fixed)
        label = args.name
    import warnings

    from ampc.errors import ProblemTooLargeError
    from ampc.experiments.user_config import ReportFolderWarning

    out = _OutputFolder(args.out or _DEFAULT_OUT)
    skipped: list[warnings.WarningMessage] = []
    try:
        if args.config is not None:
            from ampc.experiments.user_config import run_config

            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ReportFolderWarning)
                folder = run_config(config, out.path, seed=args.seed, quick=args.quick,
                                    progress=sys.stderr.isatty())
            skipped = [w for w in caught if issubclass(w.category, ReportFolderWarning)]
        else:
            folder = _run_one(
                experiment, args.seed or 0, args.quick, out.path,
                progress=sys.stderr.isatty(), parameters=parameters,
            )
    except (UsageError, KeyboardInterrupt):
        out.discard()
        raise
    except ProblemTooLargeError as exc:  # refused from its dimensions, before any solve
        out.discard()
        raise UsageError(f"experiment {label!r}: {exc}") from None
    except Exception as exc:
        out.discard()
        if args.debug:
            traceback.print_exc()
        print(f"ampc: error: experiment {label!r} failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_FAILED
    for warning in skipped:
        print(f"ampc: warning: {warning.message}", file=sys.stderr)
    summary = load_summary(folder)
    print(f"{label}: wrote {folder}" + (" (quick run)" if args.quick else ""))
    print("  metrics:")
    _print_table(summary["metrics"], "    ")
    print("  audit (steps):")
    _print_table(summary["audit"], "    ")
    return _audit_verdict(summary["audit"], label)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from ampc.experiments import registry
    from ampc.experiments.report import write_report
    from ampc.experiments.results import audit_problems, load_summary, premise_problems

    out = _OutputFolder(args.out or _DEFAULT_OUT)
    names = registry.names()
    summaries, failures = [], {}
    bar = tqdm(names, desc="reproduce", unit="experiment", file=sys.stderr)
    for name in bar:
        bar.set_postfix_str(name)
        try:
            # the closed loops' own bars (leave=False) show progress inside a long study
            folder = _run_one(registry.get(name), args.seed or 0, args.quick, out.path,
                              progress=sys.stderr.isatty())
            summaries.append(load_summary(folder))
            tqdm.write(f"{name}: wrote {folder}", file=sys.stdout)
        except KeyboardInterrupt:
            raise
        except Exception as exc:
            if args.debug:
                traceback.print_exc()
            failures[name] = _one_line(exc)
            tqdm.write(f"ampc: error: experiment {name!r} failed: {failures[name]}",
                       file=sys.stderr)
    bar.close()
    report = write_report(out.path, summaries, failures)
    print(f"report: {report} (and {report.with_suffix('.html').name}, self-contained)")
    if failures:
        print(f"ampc: error: {len(failures)} of {len(names)} experiments failed: "
              f"{', '.join(failures)}", file=sys.stderr)
        return EXIT_FAILED
    unclean = [s["experiment"] for s in summaries if audit_problems(s["audit"])]
    if unclean:
        print(f"ampc: audit not clean in {', '.join(unclean)} (see {report}; exit code "
              f"{EXIT_AUDIT})", file=sys.stderr)
        return EXIT_AUDIT
    broken = [s["experiment"] for s in summaries if premise_problems(s["audit"])]
    if broken:
        print(f"ampc: without a guarantee in {', '.join(broken)}: a premise did not hold "
              f"(see {report}; exit code {EXIT_NO_GUARANTEE})", file=sys.stderr)
        return EXIT_NO_GUARANTEE
    return EXIT_OK


def _cmd_campaign(args: argparse.Namespace) -> int:
    _name_or_config(args, "campaign")
    if args.config is not None:
        _refuse_with_config(args, ("fixed", "runs", "seed", "sample"))
        config = _load_config(args.config)
        if "campaign" not in config.document:
            raise UsageError(f"{args.config}: campaign: missing (a 'campaign' key with "
                             "at least 'runs' is needed for 'ampc campaign --config')")
        name = config.name
    else:
        if args.runs is None:
            raise UsageError("campaign: the following arguments are required: --runs")
        experiment = _experiment(args.name)
        fixed = _checked_parameters(experiment, args.fixed)
        name = args.name

    from ampc.experiments.campaign import (
        CAMPAIGN_FILE,
        DEFAULT_MAX_RUNS,
        CampaignError,
        WorkersLostError,
        run_campaign,
    )

    if args.config is not None and args.max_runs is not None:
        raise UsageError("--max-runs cannot be combined with --config (in the configuration "
                         "file: campaign.max_runs)")
    max_runs = args.max_runs or DEFAULT_MAX_RUNS
    if args.runs is not None and args.runs > max_runs:
        raise UsageError(f"--runs {args.runs} is above the limit of {max_runs:,} runs per "
                         "campaign (raise it explicitly with --max-runs)")
    out = _OutputFolder(args.out or Path(_DEFAULT_OUT) / "campaigns" / name)
    try:
        if args.config is not None:
            from ampc.experiments.user_config import run_config_campaign

            summary = run_config_campaign(
                config, out.path, workers=args.workers, scheduler=args.scheduler,
                quick=args.quick, progress=True, retry_failed=args.retry_failed,
                worker_timeout=args.worker_timeout,
            )
        else:
            summary = run_campaign(
                args.name, args.runs, out.path, workers=args.workers or 2,
                scheduler=args.scheduler, quick=args.quick, base_seed=args.seed or 0,
                progress=True, fixed=fixed, sample=args.sample,
                retry_failed=args.retry_failed, max_runs=max_runs,
                worker_timeout=args.worker_timeout or 60.0,
            )
    except CampaignError as exc:
        out.discard()
        raise UsageError(str(exc)) from None
    except WorkersLostError as exc:
        written = out.path / CAMPAIGN_FILE
        print(f"ampc: error: campaign {name} stopped: {exc}; the finished runs are recorded "
              f"and {written} is written; run the same command again to resume",
              file=sys.stderr)
        return EXIT_FAILED
    except BaseException:
        out.discard()  # only if nothing was recorded (the folder is then empty)
        raise
    last = f"runs 0-{summary.runs - 1}" if summary.runs > 1 else "run 0"
    line = (f"{name}: {summary.runs} runs ({last}): {summary.executed} executed now, "
            f"{summary.skipped} already recorded; {summary.ok} ok, {summary.failed} failed")
    if summary.damaged:
        line += f", {summary.damaged} damaged"
    if summary.beyond:
        line += f"; the folder holds {summary.beyond} more runs, not in these statistics"
    print(f"{line}; wrote {summary.campaign_file}")
    for controller, metrics in summary.statistics.get("metrics", {}).items():
        cells = ", ".join(
            f"{m}={s['mean']:.4g} +/- {s['std']:.2g}" if s["std"] is not None
            else f"{m}={s['mean']}" for m, s in metrics.items()
        )
        print(f"  {controller}: {cells}")
    audit = summary.statistics.get("audit", {})
    if audit:
        print("  audit totals (steps):")
        _print_table(audit, "    ")
    if summary.damaged:
        bad = ", ".join(str(d["run"]) for d in summary.statistics.get("damaged", [])[:10])
        print(f"ampc: error: {summary.damaged} of {summary.runs} recorded runs are damaged "
              f"(their rows fail their checksum: runs {bad}; not counted; --retry-failed "
              "runs them again)", file=sys.stderr)
        return EXIT_FAILED
    if summary.failed:
        print(f"ampc: error: {summary.failed} of {summary.runs} runs failed (their errors are "
              f"in {summary.campaign_file}; --retry-failed runs them again)", file=sys.stderr)
        return EXIT_FAILED
    return _audit_verdict(audit, f"campaign {name}")


def _cmd_export(args: argparse.Namespace) -> int:
    from ampc.control.export import ExportError, build, export_controller
    from ampc.experiments.user_config import config_controller

    config = _load_config(args.config)  # a bad file: usage error, nothing written
    target = Path(args.out)
    if target.exists() and (not target.is_dir() or any(target.iterdir())) and not args.overwrite:
        raise UsageError(f"--out {_shown(args.out)} exists and is not an empty folder "
                         "(pass --overwrite to replace it)")
    try:
        controller = config_controller(config, args.controller)
    except KeyError as exc:
        raise UsageError(str(exc.args[0])) from None
    try:
        result = export_controller(controller, target, overwrite=args.overwrite)
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    m = result.manifest
    print(f"{args.controller}: wrote {result.path} ({len(result.files)} files, "
          f"{result.source_bytes / 1024:.0f} KiB of C; solver {m['solver']})")
    print(f"  entry point: ampc_step(state[{m['n_x']}], parameters[{m['n_p']}], "
          f"input_out[{m['n_u']}], info_out) in {result.path / 'ampc.h'}")
    if args.build:
        lib = build(result.path)
        print(f"  built {lib} and {lib.with_suffix('.a')}")
    else:
        print(f"  build: make -C {result.path}")
    return EXIT_OK


def _cmd_config_schema(args: argparse.Namespace) -> int:
    import json

    from ampc.experiments.config import config_schema

    print(json.dumps(config_schema(), indent=2))
    return EXIT_OK


def _add_parameters_epilog(parser: argparse.ArgumentParser, argv: Sequence[str]) -> None:
    """``ampc run NAME --help``: append NAME's parameters to the help of ``run``."""
    if len(argv) < 3 or argv[0] not in ("run", "campaign", "show"):
        return
    if not ({"-h", "--help"} & set(argv)) or argv[1].startswith("-"):
        return
    from ampc.experiments import registry

    try:
        experiment = registry.get(argv[1])
    except (registry.UnknownExperimentError, ImportError):
        return
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    sub.choices[argv[0]].epilog = "\n".join(
        [f"{experiment.name}: {experiment.title}", *_parameter_lines(experiment)]
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ampc`` command with ``argv`` (default ``sys.argv[1:]``); the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    debug = "--debug" in argv
    with _sigterm_as_interrupt():
        return _main(parser, argv, debug)


def _sigterm_as_interrupt():  # -> contextlib context manager
    """SIGTERM handled like Ctrl-C (the main thread only: signals cannot be set elsewhere)."""
    import contextlib
    import signal
    import threading

    @contextlib.contextmanager
    def handler():
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def interrupt(signum, frame):
            raise KeyboardInterrupt("SIGTERM")

        previous = signal.signal(signal.SIGTERM, interrupt)
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, previous)

    return handler()


def _main(parser: argparse.ArgumentParser, argv: list[str], debug: bool) -> int:
    try:
        _add_parameters_epilog(parser, argv)
        try:
            args = parser.parse_args(argv)  # one line and code 2 on malformed options
        except SystemExit as exc:  # --help, --version, malformed options
            return exc.code if isinstance(exc.code, int) else EXIT_USAGE
        if args.command is None:
            parser.print_help()
            return EXIT_OK
        commands = {"list": _cmd_list, "show": _cmd_show, "run": _cmd_run,
                    "reproduce": _cmd_reproduce, "campaign": _cmd_campaign,
                    "export": _cmd_export, "config-schema": _cmd_config_schema}
        return commands[args.command](args)
    except UsageError as exc:
        print(f"ampc: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("ampc: interrupted (finished results are kept)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except ImportError as exc:  # a module named in AMPC_EXPERIMENT_MODULES is missing
        if debug:
            traceback.print_exc()
        print(f"ampc: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        if debug:
            traceback.print_exc()
        print(f"ampc: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:
        if debug:
            traceback.print_exc()
        command = argv[0] if argv else "ampc"
        print(f"ampc: error: {command} failed: {_one_line(exc)}", file=sys.stderr)
        return EXIT_FAILED
