"""The ``ampc`` command (grows with the experiments)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from ampc import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ampc",
        description="Adaptive and robust MPC of uncertain systems: run the thesis studies.",
    )
    parser.add_argument("--version", action="version", version=f"ampc {__version__}")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    parser.parse_args(argv)
    parser.print_help()
    return 0
