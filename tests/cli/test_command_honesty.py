"""The command never misleads: each case through ``python -m ampc`` in a subprocess.

Every case checks the exit code, the message and that nothing partial was left behind
(no result folder, no campaign row) when the command was refused.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

_TOYS = Path(__file__).resolve().parents[1] / "experiments"
ENV = {
    **os.environ,
    "AMPC_EXPERIMENT_MODULES": "ampc_toy_experiments",
    "PYTHONPATH": os.pathsep.join([str(_TOYS), os.environ.get("PYTHONPATH", "")]),
}


def ampc(*args: str, env: dict[str, str] | None = None, timeout: float = 180):
    return subprocess.run(
        [sys.executable, "-m", "ampc", *args], env=env or ENV, capture_output=True,
        text=True, timeout=timeout,
    )


def refused(out: subprocess.CompletedProcess[str], message: str) -> None:
    """Exit 2 with exactly one line ``ampc...: error: ...`` containing ``message``."""
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr
    assert len(lines) == 1 and lines[0].startswith("ampc") and ": error: " in lines[0], lines
    assert message in lines[0], lines


def rows(db: Path) -> list[tuple]:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return conn.execute("SELECT run_index, status, finished_at FROM runs ORDER BY 1").fetchall()
    finally:
        conn.close()


# ------------------------------------------------------- every parameter checked first


@pytest.mark.parametrize(
    ("setting", "message"),
    # one case per kind of check in the fast tier; the value checks themselves are tested
    # in process (tests/experiments/test_registry.py, tests/cli/test_ch3_ch4_parameters.py)
    [
        ("M=2.5", "parameter M: expected an integer >= 1"),  # no silent truncation to 2
        ("r_star=abc", "parameter r_star: expected a finite number >= 0.45 and <= 0.95, "
                       "got 'abc'"),
        pytest.param("M=0", "parameter M: expected an integer >= 1", marks=pytest.mark.slow),
        pytest.param("r_star=5", "parameter r_star: expected a finite number >= 0.45 and "
                     "<= 0.95, got '5'", marks=pytest.mark.slow),
        ("disturbance=foo", "parameter disturbance: expected one of uniform_disc, boundary, "
                            "none, got 'foo'"),
    ],
)
def test_run_refuses_a_bad_parameter_before_any_work(
    setting: str, message: str, tmp_path: Path
) -> None:
    out_dir = tmp_path / "out"
    refused(ampc("run", "ch6-agv", "--set", setting, "--out", str(out_dir)), message)
    assert not out_dir.exists()


def test_run_refuses_a_negative_seed_naming_the_option(tmp_path: Path) -> None:
    out_dir = tmp_path / "out"
    refused(ampc("run", "ch6-agv", "--seed", "-5", "--out", str(out_dir)),
            "argument --seed: expected a non-negative integer, got '-5'")
    assert not out_dir.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seed", "-4"], "argument --seed: expected a non-negative integer, got '-4'"),
        (["--set", "r_star=abc"], "parameter r_star: expected a finite number"),
        pytest.param(["--set", "M=1.5"], "parameter M: expected an integer",
                     marks=pytest.mark.slow),
    ],
)
def test_campaign_refuses_bad_arguments_before_the_cluster_starts(
    args: list[str], message: str, tmp_path: Path
) -> None:
    out_dir = tmp_path / "camp"
    refused(ampc("campaign", "ch6-agv", "--runs", "2", "--out", str(out_dir), *args), message)
    assert not out_dir.exists()  # no folder, so no database and no failed row


def test_a_failed_run_leaves_no_folder_it_created(tmp_path: Path) -> None:
    out_dir = tmp_path / "new" / "out"
    out = ampc("run", "toy-fail", "--seed", "1", "--out", str(out_dir))
    assert out.returncode == 1
    assert out.stderr.strip().splitlines() == [
        "ampc: error: experiment 'toy-fail' failed: ValueError: toy failure on seed 1"
    ]
    assert not (tmp_path / "new").exists()


def test_show_and_run_help_list_parameters_with_types_defaults_and_ranges() -> None:
    for args in (["show", "ch6-agv"], ["run", "ch6-agv", "--help"]):
        out = ampc(*args)
        assert out.returncode == 0, out.stderr
        lines = {line.split()[0]: line for line in out.stdout.splitlines()
                 if line.startswith("  ") and line.split()}
        assert "float" in lines["r_star"] and "0.47" in lines["r_star"]
        assert ">= 0.45 and <= 0.95" in lines["r_star"]
        assert "int | None" in lines["M"] and ">= 1" in lines["M"]
        assert "one of uniform_disc, boundary, none" in lines["disturbance"]
        assert "one of ipopt, sqp" in lines["solver"]
    show = ampc("show", "ch6-agv").stdout
    assert "claim (Table 6.1): ALMPC 32 % less J_p than RMPC" in show


def test_top_level_help_documents_the_exit_codes() -> None:
    out = ampc("--help")
    assert out.returncode == 0
    assert "exit codes:" in out.stdout
    assert "3    finished and written, but the guarantee audit is not clean" in out.stdout
    assert "4    finished and written, but a run broke a premise of the guarantee" in out.stdout


# ----------------------------------------------------------------- audit and exit codes


def test_an_unclean_audit_exits_3_says_so_and_keeps_the_results(tmp_path: Path) -> None:
    # x0 outside X = {|x|_inf <= 17}: infeasible first solves, violated state constraint.
    out = ampc("run", "nominal-linear", "--quick", "--set", "x0_1=100", "--out", str(tmp_path))
    assert out.returncode == 3, (out.stdout, out.stderr)
    assert "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("ampc: audit not clean (nominal-linear): MPC: ")
    assert "constraint violations" in last and "solver failures" in last
    summary = json.loads((tmp_path / "nominal-linear" / "summary.json").read_text())
    audit = summary["audit"]["MPC"]
    assert audit["constraint_violations"] > 0 and audit["solver_failures"] > 0
    assert "constraint_violations=" in out.stdout  # the audit is printed
    # The same experiment from the default start: clean audit, exit 0.
    clean = ampc("run", "nominal-linear", "--quick", "--out", str(tmp_path / "clean"))
    assert clean.returncode == 0, clean.stderr


def test_summary_keeps_every_audit_count_as_an_integer(tmp_path: Path) -> None:
    out = ampc("run", "ch6-agv", "--quick", "--set", "M=12", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    text = (tmp_path / "ch6-agv" / "summary.json").read_text()
    for controller in ("ALMPC", "RMPC"):
        audit = json.loads(text)["audit"][controller]
        assert set(audit) >= {"constraint_violations", "solver_failures",
                              "estimator_excluded_truth", "slack_steps", "set_growth_steps"}
        # integers, except what was not checked: RMPC has no estimator (null, not 0), and
        # r* is constant (no rate bound declared)
        unchecked = {"parameter_rate_exceeded"}
        if controller == "RMPC":
            unchecked.add("estimator_excluded_truth")
        assert audit["parameter_outside_prior"] == audit["disturbance_outside_set"] == 0
        assert all(type(v) is int for k, v in audit.items() if k not in unchecked), audit
        assert all(audit[k] is None for k in unchecked), audit
        metrics = json.loads(text)["metrics"][controller]
        assert type(metrics["slack_steps"]) is int and metrics["M"] == 12  # counts, not floats
        assert type(metrics["M"]) is int


# ------------------------------------------------------------------- campaign accounting


@pytest.fixture(scope="module")
def flags(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The marker folder of toy-flaky (fail-SEED files make that run fail)."""
    return tmp_path_factory.mktemp("flags")


@pytest.fixture(scope="module")
def scheduler(flags: Path):
    """One cluster for the accounting tests: each command connects to it (--scheduler)
    instead of starting its own, which keeps these subprocess tests fast."""
    from distributed import LocalCluster

    with pytest.MonkeyPatch.context() as mp:
        for key in ("AMPC_EXPERIMENT_MODULES", "PYTHONPATH"):
            mp.setenv(key, ENV[key])
        mp.setenv("TOY_FLAKY_DIR", str(flags))
        mp.syspath_prepend(str(_TOYS))  # spawned workers start with this process's sys.path
        cluster = LocalCluster(n_workers=1, processes=True, threads_per_worker=1,
                               dashboard_address=":0")
        try:
            yield cluster.scheduler_address
        finally:
            cluster.close()


@pytest.mark.xdist_group("honesty-cluster")  # one cluster for these
def test_runs_n_means_the_first_n_runs_and_the_line_says_so(
    tmp_path: Path, scheduler: str
) -> None:
    out_dir = tmp_path / "camp"
    first = ampc("campaign", "toy-ok", "--runs", "4", "--quick", "--scheduler", scheduler,
                 "--out", str(out_dir))
    assert first.returncode == 0, first.stderr
    again = ampc("campaign", "toy-ok", "--runs", "2", "--quick", "--scheduler", scheduler,
                 "--out", str(out_dir))
    assert again.returncode == 0, again.stderr
    line = again.stdout.splitlines()[0]
    assert line.startswith("toy-ok: 2 runs (runs 0-1): 0 executed now, 2 already recorded; "
                           "2 ok, 0 failed; the folder holds 2 more runs")
    stats = json.loads((out_dir / "campaign.json").read_text())
    assert stats["runs"] == 2 and stats["ok"] == 2 and stats["runs_recorded"] == 4
    assert stats["metrics"]["P"]["J"]["n"] == 2
    assert len(rows(out_dir / "campaign.sqlite")) == 4  # nothing recorded is dropped


@pytest.mark.xdist_group("honesty-cluster")  # one cluster for these
def test_failed_runs_are_retried_only_when_asked_and_recorded_once(
    tmp_path: Path, scheduler: str, flags: Path
) -> None:
    out_dir = tmp_path / "camp"
    (flags / "fail-1").touch()  # the cluster's worker sees it: run 1 (seed 1) fails
    env = {**ENV, "TOY_FLAKY_DIR": str(flags)}
    cmd = ["campaign", "toy-flaky", "--runs", "3", "--quick", "--scheduler", scheduler,
           "--out", str(out_dir)]
    first = ampc(*cmd, env=env)
    assert first.returncode == 1
    assert "ampc: error: 1 of 3 runs failed" in first.stderr and "Traceback" not in first.stderr
    before = rows(out_dir / "campaign.sqlite")
    assert [r[1] for r in before] == ["ok", "error", "ok"]
    (flags / "fail-1").unlink()
    resumed = ampc(*cmd, env=env)  # without --retry-failed the failure stays recorded
    assert resumed.returncode == 1 and "0 executed now" in resumed.stdout
    retried = ampc(*cmd, "--retry-failed", env=env)
    assert retried.returncode == 0, retried.stderr
    assert "1 executed now, 2 already recorded; 3 ok, 0 failed" in retried.stdout
    after = rows(out_dir / "campaign.sqlite")
    assert [r[:2] for r in after] == [(0, "ok"), (1, "ok"), (2, "ok")]  # once each
    assert after[0] == before[0] and after[2] == before[2]  # ok rows untouched


def test_ctrl_c_stops_a_campaign_with_one_line_and_keeps_what_was_recorded(
    tmp_path: Path,
) -> None:
    out_dir = tmp_path / "camp"
    db = out_dir / "campaign.sqlite"
    env = {**ENV, "TOY_SLOW_SECONDS": "0.6"}
    # Own process group, like a terminal: Ctrl-C sends SIGINT to the client and workers.
    proc = subprocess.Popen(
        [sys.executable, "-m", "ampc", "campaign", "toy-slow", "--runs", "12", "--quick",
         "--workers", "2", "--out", str(out_dir)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                if len(rows(db)) >= 2:
                    break
            except sqlite3.Error:
                pass
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no runs recorded in time"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    messages = [line for line in err.splitlines() if line.startswith("ampc")]
    assert messages == ["ampc: interrupted (finished results are kept)"]
    recorded = rows(db)
    assert 2 <= len(recorded) < 12 and all(r[1] == "ok" for r in recorded)
    stats = json.loads((out_dir / "campaign.json").read_text())
    assert stats["runs_recorded"] == len(recorded)


def _garbage(db: Path) -> None:
    db.write_bytes(b"this is not a database\n" * 50)


def _truncated(db: Path) -> None:
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE t (x)")
    conn.executemany("INSERT INTO t VALUES (?)", [("x" * 500,)] * 200)
    conn.commit()
    conn.close()
    db.write_bytes(db.read_bytes()[:5000])


def _foreign(db: Path) -> None:
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE measurements (t REAL, value REAL)")
    conn.commit()
    conn.close()


def _runs_without_config(db: Path) -> None:
    from ampc.experiments import campaign

    conn = campaign._connect(db)
    conn.execute("INSERT INTO runs (run_index, seed, parameters, status, error, traceback,"
                 " metrics, audit, duration, finished_at) VALUES (0, 0, '{}', 'ok', NULL, NULL,"
                 " '{}', '{}', 0.1, '2026-01-01')")
    conn.commit()
    conn.close()


@pytest.mark.parametrize(
    ("damage", "what"),
    [
        (_garbage, "file is not a database"),
        (_truncated, "malformed"),
        (_foreign, "it holds the tables measurements(t, value)"),
        (_runs_without_config, "it holds runs but no configuration"),
    ],
    ids=["garbage", "truncated", "foreign", "no-config"],
)
def test_a_corrupt_or_foreign_database_is_one_message_with_one_exit_code(
    damage, what: str, tmp_path: Path
) -> None:
    db = tmp_path / "campaign.sqlite"
    damage(db)
    content = db.read_bytes()
    out = ampc("campaign", "toy-ok", "--runs", "2", "--quick", "--workers", "1",
               "--out", str(tmp_path))
    refused(out, f"{db} is not an ampc campaign database: ")
    assert what in out.stderr
    assert db.read_bytes() == content  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["campaign.sqlite"]


@pytest.mark.xdist_group("honesty-cluster")  # one cluster for these
def test_a_campaign_whose_runs_broke_a_premise_exits_4(tmp_path: Path, scheduler: str) -> None:
    out = ampc("campaign", "toy-premise", "--runs", "2", "--quick", "--scheduler", scheduler,
               "--out", str(tmp_path / "camp"))
    assert out.returncode == 4, (out.stdout, out.stderr)
    assert out.stderr.strip().splitlines()[-1] == (
        "ampc: without a guarantee (campaign toy-premise): the premises did not hold: "
        "P: 4 parameter outside prior (exit code 4)"
    )
    stats = json.loads((tmp_path / "camp" / "campaign.json").read_text())
    assert stats["audit"]["P"]["parameter_outside_prior"] == 4 and stats["ok"] == 2


@pytest.mark.xdist_group("honesty-cluster")  # one cluster for these
def test_a_campaign_with_an_unclean_audit_exits_3(tmp_path: Path, scheduler: str) -> None:
    out = ampc("campaign", "toy-audit", "--runs", "2", "--quick", "--scheduler", scheduler,
               "--out", str(tmp_path / "camp"))
    assert out.returncode == 3, (out.stdout, out.stderr)
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        "ampc: audit not clean (campaign toy-audit): P: 4 constraint violations; "
        "P: 2 solver failures (exit code 3)"
    )
    stats = json.loads((tmp_path / "camp" / "campaign.json").read_text())
    assert stats["audit"]["P"]["constraint_violations"] == 4 and stats["ok"] == 2
