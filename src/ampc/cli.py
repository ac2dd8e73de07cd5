"""The ``ampc`` command: list, run and reproduce the thesis studies, run campaigns.

Sub-commands
------------
``ampc list``
    Registered experiments with their titles and thesis references.
``ampc run NAME [--quick] [--seed S] [--set KEY=VALUE ...] [--out DIR]``
    One run of experiment ``NAME``, written to ``DIR/NAME/`` (``summary.json``,
    ``trajectories.npz``, figures; see :mod:`ampc.experiments.results`).
``ampc reproduce [--quick] [--seed S] [--out DIR]``
    Every registered experiment in turn, then ``DIR/report.md``. A failing experiment is
    reported and the others still run; the exit code is then 1.
``ampc campaign NAME --runs N [--workers W] [--scheduler ADDR] [--quick] [--seed S]
[--set KEY=VALUE ...] [--no-sample] [--out DIR]``
    A Monte Carlo campaign on dask.distributed, resumable
    (:mod:`ampc.experiments.campaign`).

Exit codes: 0 success, 1 an experiment or run failed, 2 a usage error (unknown experiment,
bad option, unwritable folder), 130 interrupted. User errors are one line
``ampc: error: ...`` on stderr, never a traceback (``--debug`` shows tracebacks of
failures). ``ampc`` (console script) and ``python -m ampc`` both call :func:`main`.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from ampc import __version__

__all__ = ["build_parser", "main"]

_DEFAULT_OUT = "results"


class UsageError(Exception):
    """A mistake in the command line or its arguments (exit code 2)."""


def _add_set(parser: argparse.ArgumentParser, help_text: str) -> None:
    parser.add_argument(
        "--set", dest="fixed", action="append", default=[], metavar="KEY=VALUE", help=help_text
    )


def _add_common(parser: argparse.ArgumentParser, out_help: str) -> None:
    parser.add_argument("--quick", action="store_true", help="short horizon, for a fast check")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    parser.add_argument("--out", metavar="DIR", default=None, help=out_help)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ampc`` with its sub-commands."""
    parser = argparse.ArgumentParser(
        prog="ampc",
        description="Adaptive and robust MPC of uncertain systems: run the thesis studies.",
    )
    parser.add_argument("--version", action="version", version=f"ampc {__version__}")
    parser.add_argument(
        "--debug", action="store_true", help="show Python tracebacks of failures"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    sub.add_parser("list", help="list the experiments", description="List the experiments.")

    run = sub.add_parser(
        "run",
        help="run one experiment",
        description="Run one experiment and write DIR/NAME/ (summary.json, trajectories.npz, "
        "figures).",
    )
    run.add_argument("name", metavar="NAME", help="experiment name (see 'ampc list')")
    _add_common(run, f"results folder (default {_DEFAULT_OUT}/)")
    _add_set(run, "set a parameter of the run, e.g. --set disturbance=boundary "
             "(repeatable; numbers are read as numbers; recorded in details.json)")

    reproduce = sub.add_parser(
        "reproduce",
        help="run every experiment and write the report",
        description="Run every registered experiment, then write DIR/report.md. A failing "
        "experiment is reported and the others still run (exit code 1).",
    )
    _add_common(reproduce, f"results folder (default {_DEFAULT_OUT}/)")

    campaign = sub.add_parser(
        "campaign",
        help="Monte Carlo campaign on Dask",
        description="Run N seeded runs of an experiment on dask.distributed; each finished "
        "run is recorded in DIR/campaign.sqlite, statistics in DIR/campaign.json. Running "
        "again into the same folder resumes (finished runs are skipped).",
    )
    campaign.add_argument("name", metavar="NAME", help="experiment name (see 'ampc list')")
    campaign.add_argument("--runs", type=int, required=True, metavar="N", help="number of runs")
    campaign.add_argument(
        "--workers", type=int, default=2, metavar="W",
        help="worker processes of the local cluster (default 2)",
    )
    campaign.add_argument(
        "--scheduler", metavar="ADDRESS", default=None,
        help="address of an existing Dask scheduler (default: start a local cluster)",
    )
    campaign.add_argument("--quick", action="store_true", help="quick variant of the runs")
    campaign.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of run 0; run i has S+i"
    )
    _add_set(campaign, "fix a parameter in every run, e.g. --set r_star=0.47 (repeatable; "
             "numbers are read as numbers); one campaign per value makes a parameter sweep")
    campaign.add_argument(
        "--no-sample", dest="sample", action="store_false",
        help="do not draw the experiment's random parameters: runs differ by seed only",
    )
    campaign.add_argument(
        "--out", metavar="DIR", default=None,
        help=f"campaign folder (default {_DEFAULT_OUT}/campaigns/NAME/)",
    )
    return parser


def _parse_fixed(items: Sequence[str]) -> dict[str, float | str]:
    """``["r_star=0.47", "disturbance=boundary"]`` -> ``{"r_star": 0.47, ...}``."""
    fixed: dict[str, float | str] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip() or not raw.strip():
            raise UsageError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            value: float | str = float(raw)
        except ValueError:
            value = raw.strip()
        fixed[key.strip()] = value
    return fixed


# ----------------------------------------------------------------------------- helpers


def _experiment(name: str):  # -> Experiment
    from ampc.experiments import registry

    try:
        return registry.get(name)
    except registry.UnknownExperimentError as exc:
        raise UsageError(str(exc)) from None


def _writable_dir(path: str | os.PathLike[str]) -> Path:
    """Create ``path`` if needed and check that files can be written in it."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".ampc-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise UsageError(f"cannot write to {path}: {reason}") from None
    return path


def _print_metrics(metrics: dict) -> None:
    for controller, values in metrics.items():
        cells = ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items()
        )
        print(f"  {controller}: {cells}")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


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


def _run_one(
    name: str, seed: int, quick: bool, out: Path, progress: bool,
    parameters: dict[str, float | str] | None = None,
) -> Path:
    from ampc.experiments.registry import RunSpec
    from ampc.experiments.results import write_run

    experiment = _experiment(name)
    spec = RunSpec(seed=seed, quick=quick, parameters=parameters or {}, progress=progress)
    output = experiment.run(spec)
    return write_run(experiment, spec, output, out)


def _cmd_run(args: argparse.Namespace) -> int:
    from ampc.experiments.results import load_summary

    fixed = _parse_fixed(args.fixed)
    experiment = _experiment(args.name)  # unknown name: usage error before any work
    try:
        experiment.check_parameters(fixed)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out = _writable_dir(args.out or _DEFAULT_OUT)
    try:
        folder = _run_one(
            args.name, args.seed, args.quick, out, progress=sys.stderr.isatty(),
            parameters=fixed,
        )
    except (UsageError, KeyboardInterrupt):
        raise
    except Exception as exc:
        if args.debug:
            traceback.print_exc()
        print(f"ampc: error: experiment {args.name!r} failed: {_one_line(exc)}", file=sys.stderr)
        return 1
    print(f"{args.name}: wrote {folder}")
    _print_metrics(load_summary(folder)["metrics"])
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from ampc.experiments import registry
    from ampc.experiments.report import write_report
    from ampc.experiments.results import load_summary

    out = _writable_dir(args.out or _DEFAULT_OUT)
    names = registry.names()
    summaries, failures = [], {}
    bar = tqdm(names, desc="reproduce", unit="experiment", file=sys.stderr)
    for name in bar:
        bar.set_postfix_str(name)
        try:
            folder = _run_one(name, args.seed, args.quick, out, progress=False)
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
    report = write_report(out, summaries, failures)
    print(f"report: {report}")
    if failures:
        print(f"ampc: error: {len(failures)} of {len(names)} experiments failed: "
              f"{', '.join(failures)}", file=sys.stderr)
        return 1
    return 0


def _cmd_campaign(args: argparse.Namespace) -> int:
    if args.runs < 1:
        raise UsageError("--runs must be >= 1")
    if args.workers < 1:
        raise UsageError("--workers must be >= 1")
    fixed = _parse_fixed(args.fixed)
    _experiment(args.name)
    out = _writable_dir(args.out or Path(_DEFAULT_OUT) / "campaigns" / args.name)

    from ampc.experiments.campaign import CampaignError, run_campaign

    try:
        summary = run_campaign(
            args.name, args.runs, out, workers=args.workers, scheduler=args.scheduler,
            quick=args.quick, base_seed=args.seed, progress=True, fixed=fixed,
            sample=args.sample,
        )
    except CampaignError as exc:
        raise UsageError(str(exc)) from None
    print(
        f"{args.name}: {summary.runs} runs ({summary.executed} executed, {summary.skipped} "
        f"already recorded), {summary.ok} ok, {summary.failed} failed; wrote "
        f"{summary.campaign_file}"
    )
    for controller, metrics in summary.statistics.get("metrics", {}).items():
        cells = ", ".join(
            f"{m}={s['mean']:.4g} +/- {s['std']:.2g}" if s["std"] is not None
            else f"{m}={s['mean']}" for m, s in metrics.items()
        )
        print(f"  {controller}: {cells}")
    return 1 if summary.failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ampc`` command with ``argv`` (default ``sys.argv[1:]``); the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)  # argparse itself exits 2 on malformed options
    if args.command is None:
        parser.print_help()
        return 0
    try:
        if args.command == "list":
            return _cmd_list(args)
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "reproduce":
            return _cmd_reproduce(args)
        return _cmd_campaign(args)
    except UsageError as exc:
        print(f"ampc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ampc: interrupted (finished results are kept)", file=sys.stderr)
        return 130
    except ImportError as exc:  # a module named in AMPC_EXPERIMENT_MODULES is missing
        if args.debug:
            traceback.print_exc()
        print(f"ampc: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"ampc: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:
        if args.debug:
            traceback.print_exc()
        print(f"ampc: error: {args.command} failed: {_one_line(exc)}", file=sys.stderr)
        return 1
