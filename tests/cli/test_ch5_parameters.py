"""Ch.5 declared parameters through the command: a bad value is refused before any work."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


def _ampc(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ampc", *args], capture_output=True, text=True, timeout=180
    )


@pytest.mark.parametrize(
    ("name", "setting", "message"),
    [
        ("ch5-ibvs-vision", "noise_std=-1", "parameter noise_std: expected a finite number >= 0"),
        ("ch5-ibvs", "disturbance=gusty", "parameter disturbance: expected one of random, "),
    ],
)
def test_bad_ch5_parameter_exits_2_naming_the_key_and_leaves_no_folder(
    name: str, setting: str, message: str, tmp_path: Path
) -> None:
    out_dir = tmp_path / "out"
    out = _ampc("run", name, "--set", setting, "--out", str(out_dir))
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr
    assert len(lines) == 1 and ": error: " in lines[0] and message in lines[0], lines
    assert not out_dir.exists()
