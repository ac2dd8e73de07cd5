"""Campaign faults: no worker left, an unreachable scheduler, a read-only store, two
writers, a damaged row, SIGTERM. Each asserts the exit code (or exception), the one-line
message and that the recorded results are intact and counted once."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ampc.experiments.campaign import (
    LOCK_FILE,
    CampaignError,
    WorkersLostError,
    read_runs,
    run_campaign,
)
from ampc.experiments.registry import EXTRA_MODULES_ENV

_HERE = Path(__file__).resolve().parent
ENV = {
    **os.environ,
    EXTRA_MODULES_ENV: "ampc_toy_experiments",
    "PYTHONPATH": os.pathsep.join([str(_HERE), os.environ.get("PYTHONPATH", "")]),
}
if str(_HERE) not in sys.path:
    sys.path.insert(0, str(_HERE))


def ampc(*args: str, timeout: float = 120, env: dict | None = None):
    return subprocess.run([sys.executable, "-m", "ampc", *args], capture_output=True,
                          text=True, timeout=timeout, env=env or ENV)


def one_error_line(out: subprocess.CompletedProcess[str], code: int, message: str) -> str:
    assert out.returncode == code, (out.returncode, out.stdout, out.stderr)
    assert "Traceback" not in out.stderr
    errors = [line for line in out.stderr.splitlines() if line.startswith("ampc")]
    assert len(errors) == 1 and ": error: " in errors[0], out.stderr
    assert message in errors[0], errors
    return errors[0]


@pytest.fixture(scope="module")
def scheduler():
    """A LocalCluster with 1 worker process for the module."""
    from distributed import LocalCluster

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(EXTRA_MODULES_ENV, "ampc_toy_experiments")
        mp.setenv("PYTHONPATH", ENV["PYTHONPATH"])
        cluster = LocalCluster(n_workers=1, processes=True, threads_per_worker=1,
                               dashboard_address=":0")
        try:
            yield cluster.scheduler_address
        finally:
            cluster.close()


@pytest.fixture()
def empty_scheduler():
    """A scheduler without any worker (every worker gone)."""
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=0, processes=True, dashboard_address=":0")
    try:
        yield cluster
    finally:
        cluster.close()


def _rows(db: Path) -> list[tuple]:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return conn.execute("SELECT * FROM runs ORDER BY run_index").fetchall()
    finally:
        conn.close()


# ------------------------------------------------------------------- no worker left


def test_a_campaign_without_workers_stops_with_one_line_and_writes_campaign_json(
    tmp_path: Path, empty_scheduler
) -> None:
    out_dir = tmp_path / "camp"
    t0 = time.perf_counter()
    out = ampc("campaign", "toy-ok", "--runs", "3", "--quick", "--scheduler",
               empty_scheduler.scheduler_address, "--worker-timeout", "1",
               "--out", str(out_dir))
    line = one_error_line(out, 1, "campaign toy-ok stopped: no Dask worker for 1 s")
    assert "run the same command again to resume" in line
    assert time.perf_counter() - t0 < 60
    stats = json.loads((out_dir / "campaign.json").read_text())
    assert stats["runs_recorded"] == 0 and stats["ok"] == 0
    assert not (out_dir / LOCK_FILE).exists()


@pytest.mark.slow
def test_workers_gone_midway_keep_what_finished_and_the_campaign_resumes(
    tmp_path: Path, monkeypatch
) -> None:
    from distributed import LocalCluster

    monkeypatch.setenv(EXTRA_MODULES_ENV, "ampc_toy_experiments")
    monkeypatch.setenv("PYTHONPATH", ENV["PYTHONPATH"])
    monkeypatch.setenv("TOY_SLOW_SECONDS", "0.3")
    out_dir = tmp_path / "camp"
    with LocalCluster(n_workers=1, processes=True, threads_per_worker=1,
                      dashboard_address=":0") as cluster:

        def remove_workers_after_two_rows() -> None:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                with contextlib.suppress(sqlite3.Error):
                    if len(_rows(out_dir / "campaign.sqlite")) >= 2:
                        break
                time.sleep(0.05)
            cluster.scale(0)  # every worker gone, none restarted

        killer = threading.Thread(target=remove_workers_after_two_rows, daemon=True)
        killer.start()
        with pytest.raises(WorkersLostError, match=r"no Dask worker for 2 s"):
            run_campaign("toy-slow", 20, out_dir, scheduler=cluster.scheduler_address,
                         quick=True, worker_timeout=2.0)
        killer.join(timeout=5)
    before = _rows(out_dir / "campaign.sqlite")
    assert 2 <= len(before) < 20
    stats = json.loads((out_dir / "campaign.json").read_text())
    assert stats["ok"] == len(before) and stats["runs_recorded"] == len(before)
    assert not (out_dir / LOCK_FILE).exists()

    monkeypatch.setenv("TOY_SLOW_SECONDS", "0")
    with LocalCluster(n_workers=1, processes=True, threads_per_worker=1,
                      dashboard_address=":0") as cluster:
        summary = run_campaign("toy-slow", 20, out_dir, scheduler=cluster.scheduler_address,
                               quick=True)
    assert summary.skipped == len(before) and summary.ok == 20
    after = {row[0]: row for row in _rows(out_dir / "campaign.sqlite")}
    assert sorted(after) == list(range(20))
    assert all(after[row[0]] == row for row in before)  # not re-run, not double-counted


# ---------------------------------------------------------- unreachable, read-only


def test_an_unreachable_scheduler_leaves_nothing_and_the_corrected_retry_runs(
    tmp_path: Path, scheduler: str
) -> None:
    out_dir = tmp_path / "camp"
    out = ampc("campaign", "toy-ok", "--runs", "2", "--quick", "--scheduler",
               "tcp://127.0.0.1:9", "--out", str(out_dir))
    one_error_line(out, 2, "cannot connect to scheduler tcp://127.0.0.1:9")
    assert not out_dir.exists()
    with pytest.raises(CampaignError, match="cannot connect to scheduler"):
        run_campaign("toy-ok", 2, out_dir, scheduler="tcp://127.0.0.1:9", quick=True)
    assert list(out_dir.iterdir()) == []  # no campaign.sqlite, no lock
    summary = run_campaign("toy-ok", 2, out_dir, scheduler=scheduler, quick=True)
    assert summary.executed == 2
    assert [r["status"] for r in read_runs(out_dir)] == ["ok", "ok"]


@contextlib.contextmanager
def _read_only(path: Path):
    """``path`` read-only, also for root (``chattr +i``)."""
    if os.geteuid() == 0:
        if shutil.which("chattr") is None:
            pytest.skip("root without chattr: cannot make a file read-only")
        done = subprocess.run(["chattr", "+i", str(path)], capture_output=True)
        if done.returncode:
            pytest.skip(f"chattr +i not supported here: {done.stderr!r}")
        try:
            yield
        finally:
            subprocess.run(["chattr", "-i", str(path)], check=True)
    else:
        mode = path.stat().st_mode
        path.chmod(0o444)
        try:
            yield
        finally:
            path.chmod(mode)


def test_a_read_only_store_is_refused_before_any_work(tmp_path: Path, scheduler: str) -> None:
    out_dir = tmp_path / "camp"
    run_campaign("toy-ok", 1, out_dir, scheduler=scheduler, quick=True)
    db = out_dir / "campaign.sqlite"
    content = db.read_bytes()
    with _read_only(db):
        t0 = time.perf_counter()
        # --workers 1 and no scheduler: a refusal after the cluster started would take
        # its start-up time; the check comes first.
        out = ampc("campaign", "toy-ok", "--runs", "3", "--quick", "--workers", "1",
                   "--out", str(out_dir))
        one_error_line(out, 2, f"cannot write the campaign database {db}")
        assert time.perf_counter() - t0 < 30
    assert db.read_bytes() == content
    assert sorted(p.name for p in out_dir.iterdir()) == ["campaign.json", "campaign.sqlite"]


# --------------------------------------------------------------------- two writers


def test_a_second_writer_is_refused_while_the_first_holds_the_folder(
    tmp_path: Path, scheduler: str
) -> None:
    out_dir = tmp_path / "camp"
    out_dir.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock = out_dir / LOCK_FILE
        lock.write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname(),
                                    "started": "2026-01-01T00:00:00+00:00"}))
        out = ampc("campaign", "toy-ok", "--runs", "2", "--quick", "--scheduler", scheduler,
                   "--out", str(out_dir))
        one_error_line(out, 2, f"{out_dir} is being written by another campaign (pid "
                               f"{holder.pid}")
        assert sorted(p.name for p in out_dir.iterdir()) == [LOCK_FILE]
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone: its lock is stale and taken over
    summary = run_campaign("toy-ok", 2, out_dir, scheduler=scheduler, quick=True)
    assert summary.executed == 2 and not (out_dir / LOCK_FILE).exists()


@pytest.mark.slow
def test_two_concurrent_campaigns_never_both_write(tmp_path: Path, scheduler: str) -> None:
    out_dir = tmp_path / "camp"
    env = {**ENV, "TOY_SLOW_SECONDS": "0.2"}
    cmd = [sys.executable, "-m", "ampc", "campaign", "toy-slow", "--runs", "6", "--quick",
           "--scheduler", scheduler, "--out", str(out_dir)]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    results = [(p.wait(timeout=120), *p.communicate()) for p in procs]
    codes = sorted(code for code, _, _ in results)
    assert codes in ([0, 0], [0, 2]), results
    executed = 0
    for code, stdout, stderr in results:
        if code == 2:
            assert "is being written by another campaign" in stderr
        else:
            executed += int(stdout.split(" executed now")[0].rsplit(" ", 1)[-1])
    runs = read_runs(out_dir)
    assert [r["run_index"] for r in runs] == list(range(6))
    assert executed == 6  # what each reports executing is what was kept


# --------------------------------------------------------------------- damaged rows


def test_a_damaged_row_is_reported_not_counted_and_re_run(tmp_path: Path, scheduler: str
                                                          ) -> None:
    out_dir = tmp_path / "camp"
    run_campaign("toy-ok", 3, out_dir, scheduler=scheduler, quick=True)
    db = out_dir / "campaign.sqlite"
    conn = sqlite3.connect(db)
    metrics = json.loads(conn.execute("SELECT metrics FROM runs WHERE run_index = 1")
                         .fetchone()[0])
    forged = {**metrics, "P": {**metrics["P"], "bogus": 1.0}}  # still valid JSON
    conn.execute("UPDATE runs SET metrics = ? WHERE run_index = 1", (json.dumps(forged),))
    conn.commit()
    conn.close()
    intact = {row[0]: row for row in _rows(db) if row[0] != 1}

    out = ampc("campaign", "toy-ok", "--runs", "3", "--quick", "--scheduler", scheduler,
               "--out", str(out_dir))
    one_error_line(out, 1, "1 of 3 recorded runs are damaged (their rows fail their "
                           "checksum: runs 1; not counted; --retry-failed runs them again)")
    stats = json.loads((out_dir / "campaign.json").read_text())
    assert stats["ok"] == 2 and stats["damaged"] == [
        {"run": 1, "problem": "its checksum does not match its content"}]
    assert all(s["n"] == 2 for s in stats["metrics"]["P"].values())
    assert "bogus" not in stats["metrics"]["P"]

    summary = run_campaign("toy-ok", 3, out_dir, scheduler=scheduler, quick=True,
                           retry_failed=True)
    assert (summary.executed, summary.skipped, summary.ok, summary.damaged) == (1, 2, 3, 0)
    rows = {row[0]: row for row in _rows(db)}
    assert all(rows[i] == intact[i] for i in intact)  # untouched
    stats = json.loads((out_dir / "campaign.json").read_text())
    assert stats["ok"] == 3 and stats["damaged"] == []
    assert "bogus" not in json.loads(rows[1][6])["P"]


def test_a_row_with_malformed_json_is_damaged_not_a_refused_folder(
    tmp_path: Path, scheduler: str
) -> None:
    out_dir = tmp_path / "camp"
    run_campaign("toy-ok", 2, out_dir, scheduler=scheduler, quick=True)
    conn = sqlite3.connect(out_dir / "campaign.sqlite")
    conn.execute("UPDATE runs SET audit = '{broken' WHERE run_index = 0")
    conn.commit()
    conn.close()
    runs = read_runs(out_dir)
    assert runs[0]["status"] == "damaged" and runs[1]["status"] == "ok"
    summary = run_campaign("toy-ok", 2, out_dir, scheduler=scheduler, quick=True,
                           retry_failed=True)
    assert summary.executed == 1 and summary.ok == 2 and summary.damaged == 0


# -------------------------------------------------------------------------- SIGTERM


@pytest.mark.slow
def test_sigterm_stops_like_ctrl_c_and_writes_campaign_json(tmp_path: Path, scheduler: str
                                                            ) -> None:
    out_dir = tmp_path / "camp"
    env = {**ENV, "TOY_SLOW_SECONDS": "0.3"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "ampc", "campaign", "toy-slow", "--runs", "40", "--quick",
         "--scheduler", scheduler, "--out", str(out_dir)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    db = out_dir / "campaign.sqlite"
    deadline = time.monotonic() + 60
    while True:
        with contextlib.suppress(sqlite3.Error):
            if db.exists() and len(_rows(db)) >= 1:
                break
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=60)
    _, stderr = proc.communicate()
    assert code == 130, stderr
    assert "ampc: interrupted (finished results are kept)" in stderr
    assert "Traceback" not in stderr
    recorded = _rows(db)
    stats = json.loads((out_dir / "campaign.json").read_text())
    assert 1 <= len(recorded) < 40 and stats["ok"] == len(recorded)
    assert not (out_dir / LOCK_FILE).exists()


def test_campaign_errors_before_work_leave_no_lock(tmp_path: Path) -> None:
    with pytest.raises(CampaignError, match="worker_timeout must be a positive number"):
        run_campaign("toy-ok", 1, tmp_path / "c", worker_timeout=0)
    assert not (tmp_path / "c").exists()


def test_a_folder_from_before_checksums_is_resumed_and_its_rows_kept(
    tmp_path: Path, scheduler: str
) -> None:
    out_dir = tmp_path / "camp"
    run_campaign("toy-ok", 2, out_dir, scheduler=scheduler, quick=True)
    db = out_dir / "campaign.sqlite"
    conn = sqlite3.connect(db)
    old = conn.execute("SELECT run_index, seed, parameters, status, error, traceback, "
                       "metrics, audit, duration, finished_at FROM runs").fetchall()
    conn.execute("ALTER TABLE runs DROP COLUMN checksum")  # the schema before checksums
    conn.commit()
    conn.close()
    assert [r["status"] for r in read_runs(out_dir)] == ["ok", "ok"]  # read unverified
    summary = run_campaign("toy-ok", 3, out_dir, scheduler=scheduler, quick=True)
    assert (summary.executed, summary.skipped, summary.ok, summary.damaged) == (1, 2, 3, 0)
    rows = _rows(db)
    assert [tuple(r[:10]) for r in rows[:2]] == old and all(r[10] for r in rows)


@pytest.mark.slow
def test_a_killed_last_worker_stops_the_campaign_with_its_runs_intact(
    tmp_path: Path, empty_scheduler
) -> None:
    """``kill -9`` of the only worker (no nanny restarts it): exit 1 and one line within
    the worker timeout, instead of waiting forever; every recorded row stays as it was."""
    address = empty_scheduler.scheduler_address
    env = {**ENV, "TOY_SLOW_SECONDS": "0.3"}
    dask = Path(sys.executable).with_name("dask")
    worker = subprocess.Popen([str(dask), "worker", address, "--no-nanny", "--nthreads", "1"],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out_dir = tmp_path / "camp"
    db = out_dir / "campaign.sqlite"
    try:
        campaign = subprocess.Popen(
            [sys.executable, "-m", "ampc", "campaign", "toy-slow", "--runs", "30", "--quick",
             "--scheduler", address, "--worker-timeout", "2", "--out", str(out_dir)],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 90
        while True:
            with contextlib.suppress(sqlite3.Error):
                if db.exists() and len(_rows(db)) >= 2:
                    break
            assert campaign.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        worker.kill()
        worker.wait(timeout=30)
        killed_at = time.monotonic()
        code = campaign.wait(timeout=60)
        stopped_after = time.monotonic() - killed_at
        _, stderr = campaign.communicate()
    finally:
        worker.kill()
    assert code == 1, stderr
    assert stopped_after < 30
    errors = [line for line in stderr.splitlines() if line.startswith("ampc")]
    assert len(errors) == 1 and errors[0].startswith(
        "ampc: error: campaign toy-slow stopped: no Dask worker for 2 s"), stderr
    assert "Traceback" not in stderr
    recorded = _rows(db)
    stats = json.loads((out_dir / "campaign.json").read_text())
    assert 2 <= len(recorded) < 30
    assert stats["runs_recorded"] == len(recorded)
    assert stats["ok"] + stats["failed"] == len(recorded)
    assert not (out_dir / LOCK_FILE).exists()
