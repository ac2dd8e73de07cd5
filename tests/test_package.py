"""The package installs and its command answers."""

import subprocess
import sys

import ampc


def test_version_is_set() -> None:
    assert ampc.__version__ != "0.0.0"


def test_command_version_and_help() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "ampc", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"ampc {ampc.__version__}"
    out = subprocess.run(
        [sys.executable, "-m", "ampc", "--help"], capture_output=True, text=True, check=True
    )
    assert "usage: ampc" in out.stdout
