"""Fuzzing ``--set`` of ``ampc run`` and ``ampc campaign`` with random key/value text.

Whatever the text, the command ends in one of three ways: exit 0 (clean audit), exit 3
(the audit's code: finished, not clean), or exit 2 with one line ``ampc: error: ...``
and nothing written. Never a traceback, never exit 1 (a run that failed at run time
because a value slipped through), never a failed row stored in a campaign database.

The experiments fuzzed declare their parameters (an experiment in the older
``parameter_names`` form has its names checked only, so its values can still fail at run
time). The examples are few and the runs quick (toy experiments, ``nominal-linear --quick``),
derandomised under CI by the hypothesis profile of ``tests/conftest.py``. ``main`` runs
in-process here (the subprocess path is covered by ``test_command_honesty.py``).
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from ampc import cli
from ampc.experiments import registry
from ampc.experiments.campaign import DATABASE_FILE, read_runs

_TOYS = Path(__file__).resolve().parents[1] / "experiments"
if str(_TOYS) not in sys.path:
    sys.path.insert(0, str(_TOYS))
importlib.import_module("ampc_toy_experiments")

_KEYS = st.sampled_from(["a", "theta_1", "theta_2", "x0_1", "x0_2", "M", "r_star", "zz", ""])
_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**20), 10**20).map(str),
    st.floats(-2.0, 2.0).map(lambda x: f"{x:.3g}"),
    st.floats(-120.0, 120.0).map(lambda x: f"{x:.4g}"),
)
_TEXT = st.one_of(
    _NUMBERS,
    st.sampled_from(["nan", "inf", "-inf", "1e400", "0x10", "1_0", " 0.5 ", "true", "none",
                     "", "=", "1,5", "½", "0.5\n"]),
    st.text(max_size=8),
)
_SETTINGS = st.lists(
    st.tuples(st.one_of(_KEYS, st.text(max_size=5)), _TEXT).map(lambda kv: f"{kv[0]}={kv[1]}")
    | st.text(max_size=6),
    max_size=3,
)


def _call(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


def _check_outcome(code: int, err: str, out_dir: Path) -> None:
    assert "Traceback" not in err, err
    assert code in (0, 2, 3), (code, err)
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("ampc") and ": error: " in lines[0], lines
        assert not out_dir.exists() or not any(out_dir.iterdir()), "a refused command wrote"


def _set_args(settings_: list[str]) -> list[str]:
    return [arg for item in settings_ for arg in ("--set", item)]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(["toy-ok", "nominal-linear"]), items=_SETTINGS)
@example(name="nominal-linear", items=["x0_1=100"])  # accepted, unclean audit: exit 3
@example(name="nominal-linear", items=["theta_1=0.3", "x0_2=-5"])  # accepted, clean
@example(name="nominal-linear", items=["theta_1=0.9", "theta_2=0.9"])  # outside Theta_0
@example(name="toy-ok", items=["a=1.5", "a=1"])  # a key given twice
@example(name="toy-ok", items=["0\x1e0=0.0"])  # a control character that splits lines
def test_run_with_random_settings_is_clean_audited_or_one_line_refused(
    name: str, items: list[str]
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = Path(tmp) / "out"
        code, _, err = _call(["run", name, "--quick", *_set_args(items), "--out", str(out_dir)])
        _check_outcome(code, err, out_dir)
        if code in (0, 3):
            assert (out_dir / name / "summary.json").is_file()


@pytest.fixture(scope="module")
def scheduler():
    """One small LocalCluster for every campaign example (no cluster start per example)."""
    from distributed import LocalCluster

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(registry.EXTRA_MODULES_ENV, "ampc_toy_experiments")
        mp.setenv("PYTHONPATH", os.pathsep.join([str(_TOYS), os.environ.get("PYTHONPATH", "")]))
        cluster = LocalCluster(n_workers=1, processes=True, threads_per_worker=1,
                               dashboard_address=":0")
        try:
            yield cluster.scheduler_address
        finally:
            cluster.close()


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(items=_SETTINGS, seed=st.sampled_from(["0", "3", "-4", "x", "1.5"]))
@example(items=["a=0.7"], seed="0")  # accepted: two ok rows
@example(items=["a=1.6"], seed="0")  # out of range: refused, no database
def test_campaign_with_random_settings_never_stores_a_failed_row(
    scheduler: str, items: list[str], seed: str
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = Path(tmp) / "camp"
        code, _, err = _call([
            "campaign", "toy-ok", "--runs", "2", "--quick", "--scheduler", scheduler,
            "--seed", seed, *_set_args(items), "--out", str(out_dir),
        ])
        _check_outcome(code, err, out_dir)
        if (out_dir / DATABASE_FILE).exists():
            runs = read_runs(out_dir)
            assert code in (0, 3) and all(run["status"] == "ok" for run in runs), runs
