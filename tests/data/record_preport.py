"""Record the closed-loop inputs of the landed controllers before the port onto ampc.control.ocp.

Run once on the pre-port code (commit recorded in the file); tests/test_port_unchanged.py
compares the ported controllers against these values. Not a test: a script.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from ampc.experiments import registry
from ampc.experiments.ch6_agv import run_controller
from ampc.experiments.registry import RunSpec

HERE = Path(__file__).resolve().parent


def main() -> None:
    registry.load_all()
    out: dict[str, np.ndarray] = {}
    nominal = registry.get("nominal-linear").run(RunSpec(seed=0))
    for name, res in nominal.results.items():
        out[f"nominal-linear/{name}/input"] = res.input
        out[f"nominal-linear/{name}/state"] = res.state
    for name in ("ALMPC", "RMPC"):
        res, m = run_controller(name, 0.47, 1300, 0)
        out[f"ch6-agv/{name}/input"] = res.input
        out[f"ch6-agv/{name}/state"] = res.state
        out[f"ch6-agv/{name}/J_p"] = np.array(m["J_p"])
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=HERE).stdout.strip()
    out["commit"] = np.array(commit)
    np.savez_compressed(HERE / "preport_inputs.npz", **out)
    print({k: v.shape for k, v in out.items()})


if __name__ == "__main__":
    main()
