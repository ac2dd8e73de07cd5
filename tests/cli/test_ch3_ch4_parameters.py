"""``ch3-linear`` and ``ch4-self-triggered`` refuse a bad ``--set`` before any work.

Each case runs ``python -m ampc run`` in a subprocess: exit 2, one line naming the key and
what was expected, and no output folder left behind.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


def refused(out: subprocess.CompletedProcess[str], message: str) -> None:
    """Exit 2 with exactly one line ``ampc...: error: ...`` containing ``message``."""
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr
    assert len(lines) == 1 and lines[0].startswith("ampc") and ": error: " in lines[0], lines
    assert message in lines[0], lines


@pytest.mark.parametrize(
    ("experiment", "setting", "message"),
    [
        ("ch3-linear", "disturbance=-1",
         "parameter disturbance: expected a finite number >= 0 and <= 0.1, got '-1'"),
        ("ch3-linear", "steps=2.5", "parameter steps: expected an integer >= 1"),
        ("ch3-linear", "theta_1=2", "parameters theta_1, theta_2: expected a point of the "
                                    "unit disc Theta_0"),
        ("ch4-self-triggered", "repeats=0",
         "parameter repeats: expected an integer >= 1 and <= 100000 (or none), got '0'"),
        ("ch4-self-triggered", "repeats=10000000",  # work bounded before it is spent
         "parameter repeats: expected an integer >= 1 and <= 100000 (or none), got "
         "'10000000'"),
        ("ch3-linear", "campaign_runs=10000000",
         "parameter campaign_runs: expected an integer >= 0 and <= 100000 (or none)"),
        ("ch4-self-triggered", "variants=foo",
         "parameter variants: expected one of both, repaired, as_printed, got 'foo'"),
    ],
)
def test_bad_parameter_is_refused_before_any_work(
    experiment: str, setting: str, message: str, tmp_path: Path
) -> None:
    out_dir = tmp_path / "out"
    out = subprocess.run(
        [sys.executable, "-m", "ampc", "run", experiment, "--quick", "--set", setting,
         "--out", str(out_dir)],
        capture_output=True, text=True, timeout=180,
    )
    refused(out, message)
    assert not out_dir.exists()
