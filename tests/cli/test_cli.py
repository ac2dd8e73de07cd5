"""The ``ampc`` command: help, list, run, reproduce, campaign arguments and user errors."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ampc import cli
from ampc.experiments import registry

_TOYS = Path(__file__).resolve().parents[1] / "experiments"
if str(_TOYS) not in sys.path:
    sys.path.insert(0, str(_TOYS))
importlib.import_module("ampc_toy_experiments")

ENV = {
    **os.environ,
    registry.EXTRA_MODULES_ENV: "ampc_toy_experiments",
    "PYTHONPATH": os.pathsep.join([str(_TOYS), os.environ.get("PYTHONPATH", "")]),
}


def ampc(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """Run ``python -m ampc ARGS`` (the toy experiments registered)."""
    return subprocess.run(
        [sys.executable, "-m", "ampc", *args], env=ENV, capture_output=True, text=True,
        timeout=timeout,
    )


def assert_usage_error(out: subprocess.CompletedProcess[str], message: str) -> None:
    """Exit code 2, one line ``ampc: error: ...`` on stderr, no traceback."""
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr
    assert len(lines) == 1, lines  # one line, argparse's errors included
    assert lines[0].startswith("ampc") and ": error: " in lines[0], lines
    assert message in lines[0]


@pytest.mark.parametrize("command", ["list", "run", "reproduce", "campaign"])
def test_every_sub_command_has_help(command: str) -> None:
    out = ampc(command, "--help")
    assert out.returncode == 0, out.stderr
    assert f"usage: ampc {command}" in out.stdout


def test_top_level_help_lists_the_sub_commands() -> None:
    out = ampc("--help")
    assert out.returncode == 0
    for command in ("list", "run", "reproduce", "campaign"):
        assert command in out.stdout


def test_list_shows_names_and_titles() -> None:
    out = ampc("list")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert any(line.startswith("toy-ok") and "toy closed loop" in line for line in lines)
    assert any(line.startswith("nominal-linear") for line in lines)


def test_run_writes_the_result_folder(tmp_path: Path) -> None:
    out = ampc("run", "toy-ok", "--quick", "--seed", "2", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    folder = tmp_path / "toy-ok"
    assert f"wrote {folder}" in out.stdout
    summary = json.loads((folder / "summary.json").read_text())
    assert (summary["seed"], summary["quick"]) == (2, True)
    assert (folder / "trajectories.npz").is_file()
    assert (folder / "toy_state_input.png").is_file()


def test_run_nominal_linear_quick_produces_summary_trajectories_and_figure(
    tmp_path: Path,
) -> None:
    out = ampc("run", "nominal-linear", "--quick", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    folder = tmp_path / "nominal-linear"
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["experiment"] == "nominal-linear" and summary["quick"] is True
    assert summary["thesis"] == {}
    assert summary["figures"] and all((folder / f).is_file() for f in summary["figures"])
    with np.load(folder / "trajectories.npz", allow_pickle=False) as data:
        assert data["MPC/state"].shape == (11, 2)
        assert data["MPC/input"].shape == (10, 1)


def test_unknown_experiment_is_a_one_line_error() -> None:
    out = ampc("run", "foo")
    assert_usage_error(out, "ampc: error: unknown experiment 'foo' (known: ")
    assert "nominal-linear" in out.stderr and "toy-ok" in out.stderr


def test_runs_below_one_is_a_one_line_error(tmp_path: Path) -> None:
    out = ampc("campaign", "toy-ok", "--runs", "0", "--out", str(tmp_path / "c"))
    assert_usage_error(out, "argument --runs: expected an integer >= 1, got '0'")
    assert not (tmp_path / "c").exists()


def test_unwritable_out_folder_is_a_one_line_error() -> None:
    assert_usage_error(ampc("run", "toy-ok", "--out", "/proc/x"), "cannot write to /proc/x: ")


def test_malformed_options_exit_2_without_traceback() -> None:
    assert_usage_error(ampc("run", "toy-ok", "--seed", "abc"),
                       "argument --seed: expected a non-negative integer, got 'abc'")
    assert_usage_error(ampc("campaign", "toy-ok"), "--runs")
    assert_usage_error(ampc("frobnicate"), "invalid choice")
    assert_usage_error(ampc("run", "toy-ok", "extra\x1eline"),
                       "unrecognized arguments: extra\\x1eline")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["campaign", "foo", "--runs", "2"], "ampc: error: unknown experiment 'foo' (known: "),
        (["campaign", "toy-ok", "--runs", "2", "--workers", "0"],
         "argument --workers: expected an integer >= 1, got '0'"),
        (["campaign", "toy-ok", "--runs", "1", "--out", "/proc/x"], "cannot write to /proc/x"),
        (["campaign", "toy-ok", "--runs", "1", "--set", "a"], "--set expects KEY=VALUE"),
        (["campaign", "toy-ok", "--runs", "1", "--set", "=1"], "--set expects KEY=VALUE"),
        (["campaign", "toy-ok", "--runs", "1", "--set", "b=1"], "unknown parameter(s) b"),
        (["reproduce", "--out", "BLOCKED/sub"], "cannot write to"),
        (["run", "toy-ok", "--out", "BLOCKED"], "cannot write to"),
    ],
)
def test_user_errors_of_every_command_are_one_line_exit_2(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"  # a file where a folder is expected
    blocker.write_text("")
    argv = [a.replace("BLOCKED", str(blocker)) for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ampc") and ": error: " in err[0], err
    assert message in err[0]


def test_reproduce_runs_everything_reports_a_failure_and_exits_1(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # Only the toys (fast): toy-fail raises for the odd seed, toy-ok after it still runs.
    monkeypatch.setattr(registry, "names", lambda: ["toy-fail", "toy-ok"])
    code = cli.main(["reproduce", "--quick", "--seed", "1", "--out", str(tmp_path)])
    assert code == 1
    err = capsys.readouterr().err
    assert "experiment 'toy-fail' failed: ValueError: toy failure on seed 1" in err
    assert "Traceback" not in err
    assert (tmp_path / "toy-ok" / "summary.json").is_file()
    assert not (tmp_path / "toy-fail").exists()
    report = (tmp_path / "report.md").read_text()
    assert "## toy-ok" in report and "**toy-fail**: ValueError" in report

    monkeypatch.setattr(registry, "names", lambda: ["toy-ok"])
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path / "ok")]) == 0
    assert (tmp_path / "ok" / "report.md").is_file()


def test_reproduce_with_a_broken_premise_exits_4_and_reports_no_guarantee(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(registry, "names", lambda: ["toy-premise", "toy-ok"])
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path)]) == 4
    err = capsys.readouterr().err
    assert "ampc: without a guarantee in toy-premise: a premise did not hold" in err
    report = (tmp_path / "report.md").read_text()
    assert "Without a guarantee" in report and "P: 2 parameter outside prior" in report
    # with an unclean audit too, 3 (a broken guarantee) takes precedence
    monkeypatch.setattr(registry, "names", lambda: ["toy-premise", "toy-audit"])
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path / "both")]) == 3
    # ampc run says so too
    assert cli.main(["run", "toy-premise", "--quick", "--out", str(tmp_path / "run")]) == 4
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1] == (
        "ampc: without a guarantee (toy-premise): the premises did not hold: "
        "P: 2 parameter outside prior (exit code 4)")


def test_reproduce_with_an_unclean_audit_exits_3_after_writing_everything(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(registry, "names", lambda: ["toy-audit", "toy-ok"])
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path)]) == 3
    err = capsys.readouterr().err
    assert "ampc: audit not clean in toy-audit" in err and "Traceback" not in err
    report = (tmp_path / "report.md").read_text()
    assert "**Guarantee audit not clean:** P: 2 constraint violations; P: 1 solver failures." \
        in report
    assert (tmp_path / "toy-ok" / "summary.json").is_file()


def test_a_failing_run_exits_1_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["run", "toy-fail", "--seed", "3", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ampc: error: experiment 'toy-fail' failed: ValueError: toy failure on seed 3"]
    assert list(tmp_path.iterdir()) == []


def test_campaign_refuses_a_folder_of_another_campaign(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ampc.experiments import campaign

    conn = campaign._connect(tmp_path / campaign.DATABASE_FILE)
    campaign._check_config(
        conn,
        {"schema": "1", "experiment": "toy-ok", "quick": "false", "base_seed": "0"},
        tmp_path,
    )
    conn.close()
    code = cli.main(["campaign", "toy-ok", "--runs", "2", "--quick", "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ampc: error: ")
    assert "holds another campaign (quick=false)" in err[0]


def test_run_with_set_records_the_parameters_and_uses_them(tmp_path: Path) -> None:
    assert cli.main(["run", "toy-ok", "--quick", "--set", "a=0.6", "--out", str(tmp_path)]) == 0
    details = json.loads((tmp_path / "toy-ok" / "details.json").read_text())
    assert details == {"parameters": {"a": 0.6}}
    summary = json.loads((tmp_path / "toy-ok" / "summary.json").read_text())
    assert summary["metrics"]["P"]["a"] == 0.6
    assert cli.main(["run", "toy-ok", "--quick", "--set", "zz=1", "--out", str(tmp_path)]) == 2
