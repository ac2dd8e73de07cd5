"""Monte Carlo campaigns on a local Dask cluster: recording, failures, resume, kill."""

from __future__ import annotations

import importlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ampc.experiments.campaign import (
    CampaignError,
    campaign_throughput,
    read_runs,
    run_campaign,
)
from ampc.experiments.registry import EXTRA_MODULES_ENV, UnknownExperimentError

_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:
    sys.path.insert(0, str(_HERE))
toy = importlib.import_module("ampc_toy_experiments")


@pytest.fixture(scope="module")
def scheduler():
    """One LocalCluster (2 worker processes, 1 thread each) for the whole module."""
    from distributed import LocalCluster

    with pytest.MonkeyPatch.context() as mp:
        # Workers are new processes: they find the toy module through these.
        mp.setenv(EXTRA_MODULES_ENV, "ampc_toy_experiments")
        mp.setenv("PYTHONPATH", os.pathsep.join([str(_HERE), os.environ.get("PYTHONPATH", "")]))
        cluster = LocalCluster(
            n_workers=2, processes=True, threads_per_worker=1, dashboard_address=":0"
        )
        try:
            yield cluster.scheduler_address
        finally:
            cluster.close()


def _j(seed: int, a: float) -> float:
    result = toy.toy_result(seed, 5, a=a)
    return float(np.sum(result.state[:-1, 0] ** 2 + result.input[:, 0] ** 2))


def test_six_runs_are_recorded_once_each_with_seed_and_parameters(
    tmp_path: Path, scheduler: str
) -> None:
    summary = run_campaign(
        "toy-ok", 6, tmp_path, scheduler=scheduler, quick=True, base_seed=10
    )
    assert (summary.executed, summary.skipped, summary.ok, summary.failed) == (6, 0, 6, 0)
    runs = read_runs(tmp_path)
    assert [r["run_index"] for r in runs] == list(range(6))
    for run in runs:
        seed = 10 + run["run_index"]
        expected = toy._sample(np.random.default_rng(seed))
        assert run["seed"] == seed
        assert run["parameters"] == expected
        assert run["status"] == "ok" and run["error"] is None
        # The worker ran with exactly the recorded seed and parameters.
        assert run["metrics"]["P"]["seed"] == seed
        assert run["metrics"]["P"]["J"] == pytest.approx(_j(seed, expected["a"]))
        assert run["audit"] == {
            "P": {"constraint_violations": 0, "solver_failures": 0,
                  "estimator_excluded_truth": 0,
        "slack_steps": 0, "set_growth_steps": 0, "parameter_outside_prior": None,
        "disturbance_outside_set": None, "parameter_rate_exceeded": None}
        }
        assert run["duration"] >= 0
    stats = json.loads((tmp_path / "campaign.json").read_text())
    j = np.array([r["metrics"]["P"]["J"] for r in runs])
    assert stats["runs_recorded"] == 6 and stats["ok"] == 6 and stats["failures"] == []
    assert stats["metrics"]["P"]["J"] == pytest.approx(
        {"mean": j.mean(), "std": j.std(ddof=1), "min": j.min(), "max": j.max(), "n": 6}
    )
    assert stats["audit"]["P"]["constraint_violations"] == 0
    assert summary.statistics["metrics"]["P"]["J"]["n"] == 6


def test_a_failing_run_is_recorded_and_the_campaign_continues(
    tmp_path: Path, scheduler: str
) -> None:
    summary = run_campaign("toy-fail", 6, tmp_path, scheduler=scheduler, quick=True)
    assert (summary.ok, summary.failed) == (3, 3)
    runs = read_runs(tmp_path)
    assert len(runs) == 6
    for run in runs:
        if run["seed"] % 2:
            assert run["status"] == "error"
            assert run["error"] == f"ValueError: toy failure on seed {run['seed']}"
            assert "Traceback" in run["traceback"]
            assert run["metrics"] == {}
        else:
            assert run["status"] == "ok"
    stats = json.loads((tmp_path / "campaign.json").read_text())
    assert [f["run"] for f in stats["failures"]] == [1, 3, 5]
    assert stats["metrics"]["P"]["J"]["n"] == 3


def test_resume_runs_only_the_missing_runs(tmp_path: Path, scheduler: str) -> None:
    first = run_campaign("toy-ok", 3, tmp_path, scheduler=scheduler, quick=True)
    assert first.executed == 3
    before = read_runs(tmp_path)
    again = run_campaign("toy-ok", 3, tmp_path, scheduler=scheduler, quick=True)
    assert (again.executed, again.skipped) == (0, 3)
    more = run_campaign("toy-ok", 6, tmp_path, scheduler=scheduler, quick=True)
    assert (more.executed, more.skipped, more.ok) == (3, 3, 6)
    after = read_runs(tmp_path)
    assert [r["run_index"] for r in after] == list(range(6))
    assert after[:3] == before  # the finished rows were not touched


def test_a_folder_refuses_another_campaign(tmp_path: Path, scheduler: str) -> None:
    run_campaign("toy-ok", 1, tmp_path, scheduler=scheduler, quick=True)
    with pytest.raises(CampaignError, match="quick=true"):
        run_campaign("toy-ok", 2, tmp_path, scheduler=scheduler, quick=False)
    with pytest.raises(CampaignError, match="experiment=toy-ok"):
        run_campaign("toy-fail", 2, tmp_path, scheduler=scheduler, quick=True)
    with pytest.raises(CampaignError, match="base_seed=0"):
        run_campaign("toy-ok", 2, tmp_path, scheduler=scheduler, quick=True, base_seed=5)
    assert len(read_runs(tmp_path)) == 1


def test_fixed_parameters_override_sampling_and_are_part_of_the_campaign(
    tmp_path: Path, scheduler: str
) -> None:
    fixed_dir, seeds_dir = tmp_path / "fixed", tmp_path / "seeds"
    summary = run_campaign(
        "toy-ok", 3, fixed_dir, scheduler=scheduler, quick=True, fixed={"a": 0.6}
    )
    assert summary.ok == 3
    for run in read_runs(fixed_dir):
        assert run["parameters"] == {"a": 0.6}
        assert run["metrics"]["P"]["J"] == pytest.approx(_j(run["seed"], 0.6))
    with pytest.raises(CampaignError, match="fixed="):
        run_campaign("toy-ok", 3, fixed_dir, scheduler=scheduler, quick=True, fixed={"a": 0.7})
    run_campaign("toy-ok", 2, seeds_dir, scheduler=scheduler, quick=True, sample=False)
    assert [r["parameters"] for r in read_runs(seeds_dir)] == [{}, {}]
    stats = json.loads((fixed_dir / "campaign.json").read_text())
    assert stats["fixed"] == {"a": 0.6} and stats["sample"] is True


def test_bad_arguments_are_refused_before_any_work(tmp_path: Path) -> None:
    with pytest.raises(CampaignError, match="runs must be an integer >= 1"):
        run_campaign("toy-ok", 0, tmp_path / "a")
    with pytest.raises(CampaignError, match="workers must be an integer >= 1"):
        run_campaign("toy-ok", 1, tmp_path / "b", workers=0)
    with pytest.raises(CampaignError, match="base_seed must be a non-negative integer"):
        run_campaign("toy-ok", 1, tmp_path / "b", base_seed=-4)
    with pytest.raises(CampaignError, match="parameter a: expected a finite number"):
        run_campaign("toy-ok", 1, tmp_path / "b", fixed={"a": "abc"})
    with pytest.raises(UnknownExperimentError, match="unknown experiment 'nope'"):
        run_campaign("nope", 1, tmp_path / "c")
    with pytest.raises(CampaignError, match=r"unknown parameter\(s\) bogus .*known: a"):
        run_campaign("toy-ok", 1, tmp_path / "d", fixed={"bogus": 1.0})
    assert list(tmp_path.iterdir()) == []


def test_throughput_is_runs_per_second(scheduler: str) -> None:
    rate = campaign_throughput("toy-ok", runs=4, workers=2, scheduler=scheduler)
    assert np.isfinite(rate) and rate > 0


def _rows(db: Path, readonly: bool = True) -> list[tuple]:
    """Rows of the runs table; read-only while the campaign writes (never creates the file).

    After a kill, open read-write: a transaction cut short leaves a hot journal that only
    a writer may roll back.
    """
    if not db.exists():
        return []
    try:
        target = f"file:{db}?mode=ro" if readonly else f"file:{db}"
        conn = sqlite3.connect(target, uri=True, timeout=5)
        try:
            return conn.execute("SELECT * FROM runs ORDER BY run_index").fetchall()
        finally:
            conn.close()
    except sqlite3.OperationalError:  # the schema is not created yet
        return []


def test_a_killed_campaign_resumes_without_loss_or_double_counting(tmp_path: Path) -> None:
    out = tmp_path / "camp"
    env = {
        **os.environ,
        EXTRA_MODULES_ENV: "ampc_toy_experiments",
        "PYTHONPATH": os.pathsep.join([str(_HERE), os.environ.get("PYTHONPATH", "")]),
        "TOY_SLOW_SECONDS": "0.7",
    }
    cmd = [sys.executable, "-m", "ampc", "campaign", "toy-slow", "--runs", "6",
           "--workers", "2", "--quick", "--out", str(out)]
    # Own session: the kill reaches the client and its cluster's worker processes.
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    db = out / "campaign.sqlite"
    try:
        deadline = time.monotonic() + 90
        while len(_rows(db)) < 2:
            assert proc.poll() is None, "campaign ended before it could be killed"
            assert time.monotonic() < deadline, "no runs recorded in time"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    before = _rows(db, readonly=False)
    assert 2 <= len(before) < 6, "the kill must interrupt the campaign midway"

    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "already recorded" in done.stdout
    after = _rows(db, readonly=False)
    assert [row[0] for row in after] == list(range(6))  # each run exactly once
    by_index = {row[0]: row for row in after}
    for row in before:
        assert by_index[row[0]] == row  # same seed, metrics, finish time: not re-run
    stats = json.loads((out / "campaign.json").read_text())
    assert stats["runs_recorded"] == 6 and stats["ok"] == 6
