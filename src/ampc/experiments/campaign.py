"""Monte Carlo campaigns of an experiment on dask.distributed, recorded in SQLite.

Inside
------
* :func:`run_campaign`: run ``runs`` seeded runs of a registered experiment on a local
  Dask cluster (or an existing one), record each run as it finishes, derive
  ``campaign.json``.
* :func:`execute_run`: the function a Dask worker executes for one run; :func:`warm_up`
  imports the experiment's module on every worker before the clock starts.
* :func:`campaign_throughput`: runs per second of a fresh campaign on ``W`` workers (for
  ``benchmarks/``).
* :func:`read_runs`, :func:`aggregate`: read the database back / compute the statistics.
* :class:`CampaignSummary`, :class:`CampaignError`, :class:`WorkersLostError`.

How a campaign runs
-------------------
Run ``i`` has seed ``base_seed + i`` and the parameters
``experiment.sample_parameters(numpy.random.default_rng(seed))`` (``{}`` when the
experiment samples none); the parameters are drawn on the client just before the run is
submitted (a bounded number of runs is in flight), so they are recorded even for a run
that fails. A campaign asks for at most ``max_runs`` runs (:data:`DEFAULT_MAX_RUNS`
unless raised); when the cluster has had no worker at all for ``worker_timeout`` seconds
(:data:`DEFAULT_WORKER_TIMEOUT`) it stops with :class:`WorkersLostError`, after keeping
what is recorded and writing ``campaign.json``. Each run is a task executing
:func:`execute_run`, which calls
``experiment.run(RunSpec(seed, quick, parameters))`` and sends back only small data
(metrics, audit counts, status, error text, duration) - never trajectories. A run that
raises is returned as ``status="error"`` with its error and does not stop the campaign.

The folder ``OUT/`` of a campaign holds

``campaign.sqlite``
    The record. Table ``runs`` has one row per finished run (``run_index`` is the primary
    key, so a run can never be counted twice): seed, sampled parameters (JSON), status
    (``ok``/``error``), error text and traceback, metrics (JSON), audit (JSON), duration
    (s), the time it finished and the SHA-256 ``checksum`` of these columns. Only the
    client writes, one transaction per row, as the runs complete. Table ``config`` holds
    the campaign's configuration (experiment, quick, base seed). Every read verifies each
    row's checksum: a row that fails it (or whose JSON does not parse) is read with
    ``status="damaged"``, counted in no statistic and re-run by ``retry_failed``.
``campaign.lock``
    Present while a campaign writes the folder (its pid, host, start time): a second
    campaign on the folder is refused while that process lives; a lock whose process is
    gone is stale and taken over.
``campaign.json``
    Derived from the database after the runs (atomically written): per controller and
    metric mean, sample standard deviation (``null`` for fewer than two values), min, max
    and n; audit totals over the successful runs; the failed runs with their errors.

Resuming: running the same campaign into the same folder skips the runs already in the
database (finished successfully *or* with an error: a run is deterministic in its seed,
so an error would repeat) and runs only the missing ones; asking for more runs extends the
campaign. ``retry_failed=True`` (``--retry-failed``) runs the recorded failures among the
asked runs again; the new result replaces the failed row (a run is recorded once, never
twice; a successful row is never replaced). ``runs=N`` means the run indices
``0 .. N-1``: a folder holding more runs reports the statistics of those ``N`` only and
says how many more it holds.

A folder refuses a campaign with another experiment, ``quick`` setting or base
seed (:class:`CampaignError`), since the rows would not belong to one study. SQLite's
journal makes each row's transaction all-or-nothing, so a killed campaign loses at most
the runs that were still executing; an interrupted one (Ctrl-C or SIGTERM) also writes
``campaign.json`` from what is recorded. A ``campaign.sqlite`` that is not an SQLite
database, fails SQLite's integrity check, holds other tables or cannot be written is
refused with one :class:`CampaignError` naming the file and what is wrong, before any
work; a new one is created only once the scheduler (or local cluster) is reachable.

Workers import experiments by name: besides the built-in experiments, the modules named
in ``AMPC_EXPERIMENT_MODULES`` (:func:`ampc.experiments.registry.extra_modules`) are
passed to every task and imported on the worker, so they must be importable there.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import importlib
import json
import logging
import math
import os
import signal
import socket
import sqlite3
import tempfile
import threading
import time
import traceback
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ampc.errors import AmpcError
from ampc.experiments import registry
from ampc.experiments.registry import RunSpec
from ampc.experiments.results import atomic_write_json, audit_counts, to_jsonable

__all__ = [
    "CAMPAIGN_FILE",
    "DATABASE_FILE",
    "DEFAULT_MAX_RUNS",
    "DEFAULT_WORKER_TIMEOUT",
    "LOCK_FILE",
    "CampaignError",
    "CampaignSummary",
    "WorkersLostError",
    "aggregate",
    "campaign_throughput",
    "execute_run",
    "read_runs",
    "run_campaign",
    "warm_up",
]

DATABASE_FILE = "campaign.sqlite"
"""The record of a campaign: one row per finished run (resumable)."""
CAMPAIGN_FILE = "campaign.json"
"""The statistics derived from the record (mean, std, min, max, n; audit totals)."""
_SCHEMA_VERSION = "1"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS config (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_index   INTEGER PRIMARY KEY,
    seed        INTEGER NOT NULL,
    parameters  TEXT NOT NULL,
    status      TEXT NOT NULL CHECK (status IN ('ok', 'error')),
    error       TEXT,
    traceback   TEXT,
    metrics     TEXT NOT NULL,
    audit       TEXT NOT NULL,
    duration    REAL,
    finished_at TEXT NOT NULL,
    checksum    TEXT
);
"""
LOCK_FILE = "campaign.lock"
"""Held (with the writer's pid) while a campaign writes the folder: one writer at a time."""
DEFAULT_MAX_RUNS = 100_000
"""Most runs a campaign may ask for unless ``max_runs`` (``--max-runs``) raises it."""
DEFAULT_WORKER_TIMEOUT = 60.0
"""Seconds without any Dask worker after which a campaign stops (``--worker-timeout``)."""


class CampaignError(AmpcError, ValueError):
    """A campaign cannot run as asked (folder of another campaign, bad arguments)."""


class WorkersLostError(AmpcError, RuntimeError):
    """The cluster had no worker for ``worker_timeout`` seconds: the campaign stopped.

    Raised after the recorded runs are kept and ``campaign.json`` is written; running the
    same campaign again resumes it.
    """


@dataclass(frozen=True)
class CampaignSummary:
    """What :func:`run_campaign` did and found.

    Attributes
    ----------
    experiment, quick, base_seed
        The campaign's configuration.
    runs
        Runs requested (indices ``0 .. runs-1``): the statistics are over these.
    executed
        Runs executed by this call (the others were already recorded).
    skipped
        Runs found already recorded and not re-run.
    ok, failed
        Recorded runs among the requested ones that succeeded / raised.
    beyond
        Further runs the folder holds (indices ``>= runs``), not in the statistics.
    damaged
        Recorded rows among the requested ones whose checksum (or JSON) does not verify:
        counted nowhere, re-run by ``retry_failed``.
    elapsed
        Wall-clock seconds from the first submission to the last completion of this call
        (cluster start-up excluded; 0 when nothing was executed).
    startup
        Seconds spent starting or connecting to the cluster.
    out_dir
        The campaign folder.
    statistics
        The content of ``campaign.json``.
    """

    experiment: str
    quick: bool
    base_seed: int
    runs: int
    executed: int
    skipped: int
    ok: int
    failed: int
    elapsed: float
    startup: float
    out_dir: Path
    statistics: Mapping[str, Any] = field(default_factory=dict)
    beyond: int = 0
    damaged: int = 0

    @property
    def runs_per_second(self) -> float:
        """Throughput of this call's runs (``nan`` when none was executed)."""
        if self.executed == 0 or self.elapsed <= 0:
            return float("nan")
        return self.executed / self.elapsed

    @property
    def database(self) -> Path:
        """Path of ``campaign.sqlite``."""
        return self.out_dir / DATABASE_FILE

    @property
    def campaign_file(self) -> Path:
        """Path of ``campaign.json``."""
        return self.out_dir / CAMPAIGN_FILE


# ------------------------------------------------------------------ executed on workers


def execute_run(
    name: str | registry.Experiment,
    index: int,
    seed: int,
    quick: bool,
    parameters: Mapping[str, Any],
    modules: Sequence[str] = (),
) -> dict[str, Any]:
    """Run one campaign run (on a Dask worker) and return only small, JSON-ready data.

    Parameters
    ----------
    name
        Registered experiment name, or an (unregistered, picklable) experiment itself,
        e.g. one of a configuration file (:mod:`ampc.experiments.user_config`).
    index, seed
        Run index and its seed.
    quick
        Quick variant of the experiment.
    parameters
        The run's sampled parameters (``RunSpec.parameters``).
    modules
        Extra experiment modules to import first (so the worker knows ``name``).

    Returns
    -------
    dict
        ``index``, ``seed``, ``status`` (``"ok"``/``"error"``), ``error``, ``traceback``,
        ``metrics``, ``audit`` and ``duration`` (seconds). Never raises for a failing run.
    """
    start = time.perf_counter()
    try:
        for module in modules:
            importlib.import_module(module)
        experiment = name if isinstance(name, registry.Experiment) else registry.get(name)
        output = experiment.run(RunSpec(seed=seed, quick=quick, parameters=dict(parameters)))
        return {
            "index": index,
            "seed": seed,
            "status": "ok",
            "error": None,
            "traceback": None,
            "metrics": to_jsonable(output.metrics),
            "audit": audit_counts(output),
            "duration": time.perf_counter() - start,
        }
    except Exception as exc:  # a failing run is data, not the end of the campaign
        return _error_record(index, seed, exc, time.perf_counter() - start)


def warm_up(run_module: str, modules: Sequence[str] = ()) -> None:
    """Import an experiment's module (and the extra modules) on a worker.

    Run on every worker before the campaign's clock starts, so that import time counts
    as cluster start-up and not as run time. An experiment module that imports its
    solver stack lazily may define ``warm_up()`` to import it here.
    """
    for module in modules:
        importlib.import_module(module)
    registry.load_all()  # what execute_run's registry.get would import on the first run
    imported = importlib.import_module(run_module)
    hook = getattr(imported, "warm_up", None)
    if callable(hook):
        hook()


def _error_record(index: int, seed: int, exc: BaseException, duration: float | None) -> dict:
    return {
        "index": index,
        "seed": seed,
        "status": "error",
        "error": _one_line(exc),
        "traceback": "".join(traceback.format_exception(exc)),
        "metrics": {},
        "audit": {},
        "duration": duration,
    }


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


# -------------------------------------------------------------------------- database


_RUN_COLUMNS = ("run_index", "seed", "parameters", "status", "error", "traceback",
                "metrics", "audit", "duration", "finished_at")
_TABLES = {"config": ("key", "value"), "runs": (*_RUN_COLUMNS, "checksum")}
#: Folders written before rows carried a checksum (the column is added on the next write).
_TABLES_UNCHECKED = {"config": ("key", "value"), "runs": _RUN_COLUMNS}


def _row_checksum(row: Mapping[str, Any]) -> str:
    """SHA-256 of a stored row's columns (as stored: the JSON texts, not their values)."""
    text = json.dumps([row[c] for c in _RUN_COLUMNS], allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _not_a_campaign(path: Path, what: str) -> CampaignError:
    return CampaignError(f"{path} is not an ampc campaign database: {what}")


def _check_database(path: Path) -> None:
    """Refuse an existing ``campaign.sqlite`` that is corrupt or belongs to something else.

    Raises
    ------
    CampaignError
        Naming the file and what is wrong (not SQLite, damaged, other tables or columns).
    """
    if not path.exists():
        return
    if not path.is_file():
        raise _not_a_campaign(path, "it is not a file")
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
        try:
            check = conn.execute("PRAGMA quick_check").fetchall()
            tables = {
                name: tuple(row[1] for row in conn.execute(f"PRAGMA table_info('{name}')"))
                for (name,) in conn.execute(
                    "SELECT name FROM sqlite_master WHERE type = 'table'"
                ).fetchall()
            }
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise _not_a_campaign(path, " ".join(str(exc).split()) or type(exc).__name__) from None
    if check != [("ok",)]:
        raise _not_a_campaign(path, f"SQLite integrity check failed ({check[0][0]})")
    if tables and tables not in (_TABLES, _TABLES_UNCHECKED):
        found = ", ".join(f"{t}({', '.join(c)})" for t, c in sorted(tables.items()))
        raise _not_a_campaign(path, f"it holds the tables {found}")


def _connect(path: Path) -> sqlite3.Connection:
    """Open (or create) the database for writing; raise if it cannot be written."""
    _check_database(path)
    try:
        conn = sqlite3.connect(path, timeout=30.0)
        conn.executescript(_SCHEMA)
        # A write now, rolled back (the file stays as it was), so that a read-only
        # database is refused before any run starts.
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("CREATE TABLE _ampc_write_probe (x)")
        conn.rollback()
    except sqlite3.Error as exc:
        raise CampaignError(f"cannot write the campaign database {path}: {exc}") from None
    return conn


def _add_checksums(conn: sqlite3.Connection) -> None:
    """Give the rows of a folder from before checksums theirs, computed as found (their
    JSON is still verified on every read); after :func:`_check_config` accepted it."""
    if "checksum" in [row[1] for row in conn.execute("PRAGMA table_info('runs')")]:
        return
    with conn:
        conn.execute("ALTER TABLE runs ADD COLUMN checksum TEXT")
        conn.row_factory = sqlite3.Row
        rows = conn.execute("SELECT * FROM runs").fetchall()
        conn.row_factory = None
        conn.executemany("UPDATE runs SET checksum = ? WHERE run_index = ?",
                         [(_row_checksum(r), r["run_index"]) for r in rows])


#: Values of configuration keys added after the first schema, for older folders.
_CONFIG_DEFAULTS = {"fixed": "{}", "sample": "true"}


def _check_config(conn: sqlite3.Connection, config: Mapping[str, str], out_dir: Path) -> None:
    """Store the configuration in a new folder, or refuse one of another campaign."""
    stored = dict(conn.execute("SELECT key, value FROM config").fetchall())
    if not stored:
        if conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0]:
            raise _not_a_campaign(out_dir / DATABASE_FILE, "it holds runs but no configuration")
        with conn:
            conn.executemany("INSERT INTO config (key, value) VALUES (?, ?)", config.items())
        return
    # Folders written before a key existed hold its default.
    if "experiment" not in stored:
        raise _not_a_campaign(out_dir / DATABASE_FILE, "its configuration names no experiment")
    stored = {**_CONFIG_DEFAULTS, **stored}
    different = [k for k in config if k != "schema" and stored.get(k) != config[k]]
    if different:
        held = ", ".join(f"{k}={stored.get(k)}" for k in different)
        asked = ", ".join(f"{k}={config[k]}" for k in different)
        raise CampaignError(
            f"{out_dir} holds another campaign ({held}); asked for {asked} "
            "- use another --out folder"
        )


def _insert(conn: sqlite3.Connection, record: Mapping[str, Any], parameters: str,
            replace_damaged: bool = False) -> None:
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")
    duration = record.get("duration")
    row = {
        "run_index": int(record["index"]),
        "seed": int(record["seed"]),
        "parameters": parameters,
        "status": record["status"],
        "error": record.get("error"),
        "traceback": record.get("traceback"),
        "metrics": json.dumps(to_jsonable(record.get("metrics") or {}), allow_nan=False),
        "audit": json.dumps(to_jsonable(record.get("audit") or {}), allow_nan=False),
        "duration": None if duration is None else float(duration),
        "finished_at": now,
    }
    with conn:  # one transaction per row
        # A run is recorded once: a new row, or the retry of a failed (or damaged) one
        # replaces it; a successful row is never replaced.
        conn.execute(
            "INSERT INTO runs (run_index, seed, parameters, status, error, traceback,"
            " metrics, audit, duration, finished_at, checksum)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
            " ON CONFLICT(run_index) DO UPDATE SET seed = excluded.seed,"
            " parameters = excluded.parameters, status = excluded.status,"
            " error = excluded.error, traceback = excluded.traceback,"
            " metrics = excluded.metrics, audit = excluded.audit,"
            " duration = excluded.duration, finished_at = excluded.finished_at,"
            " checksum = excluded.checksum"
            " WHERE runs.status = 'error' OR ?",
            (*(row[c] for c in _RUN_COLUMNS), _row_checksum(row), bool(replace_damaged)),
        )


def read_runs(out_dir: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every recorded run of the campaign in ``out_dir``, by run index (JSON decoded)."""
    path = Path(out_dir) / DATABASE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no campaign database at {path}")
    _check_database(path)
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30.0)
        try:
            conn.row_factory = sqlite3.Row
            rows = conn.execute("SELECT * FROM runs ORDER BY run_index").fetchall()
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise _not_a_campaign(path, " ".join(str(exc).split())) from None
    return [_decoded(dict(row)) for row in rows]


def _decoded(run: dict[str, Any]) -> dict[str, Any]:
    """A stored row with its JSON decoded; ``status = "damaged"`` (and ``damage`` saying
    why) when its checksum does not verify or its JSON does not parse."""
    has_checksum = "checksum" in run  # a folder from before checksums has no column
    stored = run.pop("checksum", None)
    try:
        expected = _row_checksum(run)
    except (TypeError, ValueError):
        expected = None
    problem = None
    if stored is None and has_checksum:
        problem = "no checksum"
    elif stored is not None and stored != expected:
        problem = "its checksum does not match its content"
    decoded = dict(run)
    for key in ("parameters", "metrics", "audit"):
        try:
            decoded[key] = json.loads(run[key])
            if not isinstance(decoded[key], dict):
                raise ValueError(key)
        except (TypeError, ValueError):
            problem = problem or f"malformed {key}"
            decoded[key] = {}
    if problem is not None:
        decoded["status"] = "damaged"
        decoded["damage"] = problem
    return decoded


def aggregate(runs: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Statistics of recorded runs: metrics per controller, audit totals, failures.

    ``metrics[controller][metric]`` has ``mean``, ``std`` (sample, ``ddof=1``; ``None``
    for fewer than two values), ``min``, ``max`` and ``n`` over the successful runs in
    which the metric had a finite value.
    """
    values: dict[str, dict[str, list[float]]] = {}
    audit: dict[str, dict[str, int | None]] = {}
    failures = []
    ok = failed = 0
    damaged = []
    for run in runs:
        if run["status"] == "damaged":  # counted nowhere: its content cannot be trusted
            damaged.append({"run": run["run_index"], "problem": run.get("damage")})
            continue
        if run["status"] != "ok":
            failed += 1
            failures.append({"run": run["run_index"], "seed": run["seed"], "error": run["error"]})
            continue
        ok += 1
        for controller, run_metrics in run["metrics"].items():
            per = values.setdefault(controller, {})
            for metric, value in run_metrics.items():
                column = per.setdefault(metric, [])
                if isinstance(value, int | float) and math.isfinite(value):
                    column.append(float(value))
        for controller, counts in run["audit"].items():
            totals = audit.setdefault(controller, {})
            for key, count in counts.items():
                # None (not checked) adds nothing; a total stays None only if no run checked.
                if count is None:
                    totals.setdefault(key, None)
                else:
                    totals[key] = (totals.get(key) or 0) + int(count)
    metrics: dict[str, dict[str, dict[str, float | int | None]]] = {}
    for controller, per in values.items():
        metrics[controller] = {}
        for metric, column in per.items():
            x = np.asarray(column)
            metrics[controller][metric] = {
                "mean": float(x.mean()) if x.size else None,
                "std": float(x.std(ddof=1)) if x.size > 1 else None,
                "min": float(x.min()) if x.size else None,
                "max": float(x.max()) if x.size else None,
                "n": int(x.size),
            }
    return {"ok": ok, "failed": failed, "metrics": metrics, "audit": audit,
            "failures": failures, "damaged": damaged}


# ---------------------------------------------------------------------------- driver


def _progress_bar(total: int, initial: int, name: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(
        total=total, initial=initial, desc=f"campaign {name}", unit="run", disable=not enabled
    )


@contextlib.contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """Start worker processes with SIGINT ignored (restored in this process afterwards).

    Ctrl-C in a terminal sends SIGINT to the whole process group; the worker processes
    would each die with a traceback. Ignored dispositions survive ``exec``, so workers
    started here ignore it and the client alone handles Ctrl-C: it stops submitting,
    closes the cluster (which ends the workers) and keeps every recorded run.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises :class:`KeyboardInterrupt` (restored afterwards): a terminated
    campaign stops like an interrupted one, keeping its runs and writing
    ``campaign.json``."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    except OSError:
        return False
    return True


@contextlib.contextmanager
def _writer_lock(out_dir: Path) -> Iterator[None]:
    """Hold ``OUT/campaign.lock`` (``{"pid", "host", "started"}``) while writing the folder.

    The lock file is made complete in a temporary file and then hard-linked into place
    (atomic: it exists with its content or not at all). A lock whose process is gone
    (same host, pid not running) is stale and taken over; a live one refuses the second
    campaign.

    Raises
    ------
    CampaignError
        When another live campaign holds the folder, or the folder cannot be written.
    """
    lock = out_dir / LOCK_FILE
    host_name = socket.gethostname()
    holder = {"pid": os.getpid(), "host": host_name,
              "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}
    try:
        fd, tmp = tempfile.mkstemp(prefix=".campaign-lock-", dir=out_dir)
    except OSError as exc:
        raise CampaignError(f"cannot write to {out_dir}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(holder, handle)
        for _ in range(2):
            try:
                os.link(tmp, lock)
                break
            except FileExistsError:
                try:
                    other = json.loads(lock.read_text())
                    pid, host = int(other["pid"]), str(other["host"])
                except (OSError, ValueError, KeyError, TypeError):
                    other, pid, host = {}, -1, host_name
                if host != host_name or _pid_alive(pid):
                    where = f"pid {pid}" + ("" if host == host_name else f" on {host}")
                    raise CampaignError(
                        f"{out_dir} is being written by another campaign ({where}, since "
                        f"{other.get('started', '?')}); wait for it to end, or use another "
                        f"--out folder (remove {lock} only if no campaign runs)") from None
                with contextlib.suppress(FileNotFoundError):
                    lock.unlink()  # stale: its process is gone
        else:  # pragma: no cover - a third writer raced us twice
            raise CampaignError(f"{out_dir}: could not take {lock}")
    except OSError as exc:
        raise CampaignError(f"cannot write to {out_dir}: {exc.strerror or exc}") from None
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
    try:
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            if json.loads(lock.read_text()).get("pid") == holder["pid"]:
                lock.unlink()


def _probe_scheduler(address: str) -> None:
    """Refuse a ``tcp://host:port`` nobody listens on at once (the client would retry it
    for its whole timeout)."""
    from urllib.parse import urlsplit

    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != "tcp" or not parts.hostname or port is None:
        return  # another protocol: the client reports it
    try:
        socket.create_connection((parts.hostname, port), timeout=5.0).close()
    except OSError as exc:
        reason = exc.strerror or " ".join(str(exc).split()) or type(exc).__name__
        raise CampaignError(f"cannot connect to scheduler {address}: {reason}") from None


def _start_client(workers: int, scheduler: str | None) -> tuple[Any, Any]:
    """A dask.distributed client: to ``scheduler`` or to a new LocalCluster."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        _probe_scheduler(scheduler)
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            text = " ".join(str(exc).split()) or type(exc).__name__
            raise CampaignError(f"cannot connect to scheduler {scheduler}: {text}") from None
    with _workers_ignore_sigint():
        cluster = LocalCluster(
            n_workers=workers,
            processes=True,
            threads_per_worker=1,
            dashboard_address=":0",  # any free port: never clash with another cluster
            # Worker logs are not the record (each run's error is); keep shutdown quiet.
            silence_logs=logging.CRITICAL,
        )
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


def run_campaign(
    name: str | registry.Experiment,
    runs: int,
    out_dir: str | os.PathLike[str],
    workers: int = 2,
    scheduler: str | None = None,
    quick: bool = False,
    base_seed: int = 0,
    progress: bool = False,
    fixed: Mapping[str, Any] | None = None,
    sample: bool = True,
    retry_failed: bool = False,
    definition: str | None = None,
    max_runs: int = DEFAULT_MAX_RUNS,
    worker_timeout: float = DEFAULT_WORKER_TIMEOUT,
) -> CampaignSummary:
    """Run (or resume) a Monte Carlo campaign of experiment ``name`` into ``out_dir``.

    Parameters
    ----------
    name
        Registered experiment name, or an unregistered experiment (picklable: it is sent
        to the workers), e.g. that of a configuration file.
    runs
        Number of runs (run ``i`` has seed ``base_seed + i``); ``1 <= runs <= max_runs``.
    out_dir
        Campaign folder (created); holds ``campaign.sqlite`` and ``campaign.json``, and
        ``campaign.lock`` while the campaign runs.
    workers
        Worker processes of the local cluster (ignored with ``scheduler``); ``>= 1``.
    scheduler
        Address of an existing Dask scheduler (``"tcp://host:8786"``); ``None`` starts a
        ``LocalCluster(n_workers=workers, processes=True, threads_per_worker=1)``.
    quick
        Run the quick variant of the experiment.
    base_seed
        Seed of run 0.
    progress
        Show a progress bar of finished runs.
    fixed
        Parameters set to the same value in every run (e.g. ``{"r_star": 0.47}``); they
        override sampled ones. One campaign per value of ``fixed`` is a parameter sweep.
    sample
        Draw each run's parameters with ``experiment.sample_parameters`` (when it has
        one); ``False``: the runs differ by their seed (and ``fixed``) only.
    retry_failed
        Run the recorded failed runs among ``0 .. runs-1`` again, and the damaged ones
        (whose row fails its checksum); the new result replaces the row.
    definition
        Identity of what the runs do beyond the name (e.g. the digest of a configuration
        file), stored with the campaign: a folder of another definition is refused.
    max_runs
        Largest ``runs`` accepted (default :data:`DEFAULT_MAX_RUNS`): raise it explicitly
        for a bigger campaign.
    worker_timeout
        Seconds the cluster may have no worker at all before the campaign stops with
        :class:`WorkersLostError` (default :data:`DEFAULT_WORKER_TIMEOUT`).

    Returns
    -------
    CampaignSummary

    Raises
    ------
    ampc.experiments.registry.UnknownExperimentError
        For an unknown experiment name.
    CampaignError
        Before any run and before ``campaign.sqlite`` is created: bad arguments or
        parameters, a folder holding another campaign or written by another live
        campaign (``campaign.lock``), a corrupt, foreign or read-only ``campaign.sqlite``,
        a folder that cannot be written, an unreachable scheduler.
    WorkersLostError
        When no worker was left for ``worker_timeout`` seconds, after the recorded runs
        are kept and ``campaign.json`` is written.
    KeyboardInterrupt
        On Ctrl-C or SIGTERM, after the cluster is closed and ``campaign.json`` is written
        from the runs recorded so far.
    OSError
        When ``out_dir`` cannot be created.
    """
    if isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 1:
        raise CampaignError(f"max_runs must be an integer >= 1, got {max_runs!r}")
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise CampaignError(f"runs must be an integer >= 1, got {runs!r}")
    if runs > max_runs:
        raise CampaignError(f"runs = {runs:,} is above the limit of {max_runs:,} runs per "
                            "campaign (raise it explicitly with --max-runs, max_runs or "
                            "campaign.max_runs)")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise CampaignError(f"workers must be an integer >= 1, got {workers!r}")
    if isinstance(base_seed, bool) or not isinstance(base_seed, int) or base_seed < 0:
        raise CampaignError(f"base_seed must be a non-negative integer, got {base_seed!r}")
    if (isinstance(worker_timeout, bool) or not isinstance(worker_timeout, int | float)
            or not math.isfinite(worker_timeout) or worker_timeout <= 0):
        raise CampaignError(f"worker_timeout must be a positive number of seconds, got "
                            f"{worker_timeout!r}")
    experiment = name if isinstance(name, registry.Experiment) else registry.get(name)
    try:
        fixed_params = to_jsonable(experiment.check_parameters(dict(fixed or {})))
    except (TypeError, ValueError) as exc:
        raise CampaignError(f"fixed parameters: {exc}") from None
    modules = registry.extra_modules()
    out_dir = Path(out_dir)
    database = out_dir / DATABASE_FILE
    _check_database(database)  # before the folder is touched
    out_dir.mkdir(parents=True, exist_ok=True)
    config = {
        "schema": _SCHEMA_VERSION,
        "experiment": experiment.name,
        "quick": json.dumps(bool(quick)),
        "base_seed": str(int(base_seed)),
        "fixed": json.dumps(fixed_params, sort_keys=True),
        "sample": json.dumps(bool(sample)),
    }
    if definition is not None:
        config["definition"] = str(definition)
    statistics = (out_dir, experiment.name, quick, base_seed, fixed_params, sample, runs)
    executed, elapsed, startup, pending = 0, 0.0, 0.0, []
    with _sigterm_as_interrupt(), _writer_lock(out_dir):
        # An existing database is checked (its campaign, writable) before any work; a new
        # one is created only once the cluster is reachable.
        conn = _connect(database) if database.exists() else None
        client = cluster = None
        try:
            if conn is not None:
                _check_config(conn, config, out_dir)
                _add_checksums(conn)
            recorded = {run["run_index"]: run["status"] for run in read_runs(out_dir)} \
                if conn is not None else {}
            pending = [
                i for i in range(runs)
                if i not in recorded
                or (retry_failed and recorded[i] in ("error", "damaged"))
            ]
            damaged = {i for i in pending if recorded.get(i) == "damaged"}
            if pending:
                t0 = time.perf_counter()
                client, cluster = _start_client(workers, scheduler)
                if conn is None:
                    conn = _connect(database)
                    _check_config(conn, config, out_dir)
                with contextlib.suppress(Exception):  # a worker that cannot import it
                    client.run(warm_up, experiment.run.__module__, tuple(modules))
                startup = time.perf_counter() - t0
                executed, elapsed = _execute(
                    conn, client, experiment, pending, runs, quick, base_seed, modules,
                    progress, fixed_params, sample, damaged, worker_timeout,
                )
        except (KeyboardInterrupt, WorkersLostError):
            _close(client, cluster, conn)
            client = cluster = conn = None
            if database.exists():
                _write_statistics(*statistics)
            raise
        finally:
            _close(client, cluster, conn)
        document = _write_statistics(*statistics) if database.exists() else None
    if document is None:  # nothing to run and nothing recorded: cannot happen for runs >= 1
        raise CampaignError(f"{out_dir}: no campaign database was written")
    return CampaignSummary(
        experiment=experiment.name,
        quick=bool(quick),
        base_seed=int(base_seed),
        runs=runs,
        executed=executed,
        skipped=runs - len(pending),
        ok=document["ok"],
        failed=document["failed"],
        elapsed=elapsed,
        startup=startup,
        out_dir=out_dir,
        statistics=to_jsonable(document),
        beyond=document["runs_recorded"] - document["ok"] - document["failed"]
        - len(document["damaged"]),
        damaged=len(document["damaged"]),
    )


def _close(client: Any, cluster: Any, conn: sqlite3.Connection | None) -> None:
    if client is not None:
        with contextlib.suppress(Exception):
            client.close()
    if cluster is not None:
        with contextlib.suppress(Exception):
            cluster.close()
    if conn is not None:
        conn.close()


def _write_statistics(
    out_dir: Path, name: str, quick: bool, base_seed: int, fixed: Mapping[str, Any],
    sample: bool, runs: int,
) -> dict[str, Any]:
    """Write ``campaign.json``: the statistics of the recorded runs ``0 .. runs-1``."""
    recorded = read_runs(out_dir)
    asked = [run for run in recorded if run["run_index"] < runs]
    document = {
        "experiment": name,
        "quick": bool(quick),
        "base_seed": int(base_seed),
        "fixed": dict(fixed),
        "sample": bool(sample),
        "runs": int(runs),
        "runs_recorded": len(recorded),
        **aggregate(asked),
    }
    atomic_write_json(out_dir / CAMPAIGN_FILE, document)
    return document


def _execute(
    conn: sqlite3.Connection,
    client: Any,
    experiment: registry.Experiment,
    pending: list[int],
    runs: int,
    quick: bool,
    base_seed: int,
    modules: Sequence[str],
    progress: bool,
    fixed: Mapping[str, Any],
    sample: bool,
    damaged: set[int],
    worker_timeout: float,
) -> tuple[int, float]:
    """Submit the pending runs, record each as it finishes; ``(executed, elapsed)``.

    Parameters are drawn just before a run is submitted, and at most ``window`` runs are
    in flight: a campaign of many runs holds only those in memory. When the cluster has
    had no worker for ``worker_timeout`` seconds the campaign stops
    (:class:`WorkersLostError`): the runs recorded so far are kept.
    """
    from distributed import wait

    # a registered experiment travels by name, another one as the object itself
    task = experiment.name if registry.is_registered(experiment) else experiment
    window = max(16, 4 * max(1, len(client.scheduler_info().get("workers", {}))))
    poll = min(1.0, worker_timeout / 4)
    queue = iter(pending)
    in_flight: dict[Any, tuple[int, int, str]] = {}
    executed = 0
    bar = _progress_bar(runs, runs - len(pending), experiment.name, progress)
    t1 = time.perf_counter()
    last_worker = time.monotonic()
    try:
        exhausted = False
        while True:
            while not exhausted and len(in_flight) < window:
                index = next(queue, None)
                if index is None:
                    exhausted = True
                    break
                seed = int(base_seed) + index
                # Parameters are drawn on the client so a failing run still has them.
                try:
                    params = (
                        dict(experiment.sample_parameters(np.random.default_rng(seed)))
                        if sample and experiment.sample_parameters is not None
                        else {}
                    )
                    # The sampled values pass the declared checks too (or the run is
                    # recorded as failed with the experiment's error, without starting it).
                    params = to_jsonable(experiment.check_parameters({**params, **fixed}))
                except Exception as exc:
                    _insert(conn, _error_record(index, seed, exc, None), "{}",
                            index in damaged)
                    bar.update(1)
                    continue
                future = client.submit(execute_run, task, index, seed, bool(quick), params,
                                       tuple(modules), pure=False)
                in_flight[future] = (index, seed,
                                     json.dumps(params, allow_nan=False, sort_keys=True))
            if not in_flight:
                break
            try:
                done, _ = wait(list(in_flight), timeout=poll, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for future in done:
                index, seed, params_json = in_flight.pop(future)
                try:
                    record = future.result()
                except Exception as exc:  # the worker died or the task could not run
                    record = _error_record(index, seed, exc, None)
                _insert(conn, record, params_json, index in damaged)
                executed += 1
                bar.update(1)
            now = time.monotonic()
            if done or client.scheduler_info().get("workers"):
                last_worker = now
            elif now - last_worker > worker_timeout:
                for future in in_flight:
                    future.cancel()
                raise WorkersLostError(
                    f"no Dask worker for {worker_timeout:g} s (all workers died or left); "
                    f"{len(in_flight)} runs were in flight")
    finally:
        bar.close()
    return executed, time.perf_counter() - t1


def campaign_throughput(
    name: str = "nominal-linear",
    runs: int = 8,
    workers: int = 2,
    quick: bool = True,
    scheduler: str | None = None,
) -> float:
    """Runs per second of a fresh campaign of ``runs`` runs on ``workers`` workers.

    The campaign is written to a temporary folder (removed afterwards); the time counted
    is from the first submission to the last recorded run, cluster start-up excluded.
    """
    with tempfile.TemporaryDirectory(prefix="ampc-throughput-") as tmp:
        summary = run_campaign(
            name, runs, tmp, workers=workers, scheduler=scheduler, quick=quick
        )
    return summary.runs_per_second
