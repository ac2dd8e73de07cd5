"""The closed loops of the landed controllers are unchanged by the port onto the shared layers.

``tests/data/preport_inputs.npz`` holds the inputs recorded from the code before the port
(``tests/data/record_preport.py``, commit stored in the file): ``nominal-linear`` (seed 0)
and ``ch6-agv`` (r* = 0.47, M = 1300, seed 0, both controllers).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ampc.experiments import registry
from ampc.experiments.ch6_agv import run_controller
from ampc.experiments.registry import RunSpec

REF = np.load(Path(__file__).resolve().parent / "data" / "preport_inputs.npz")


def test_nominal_linear_inputs_unchanged() -> None:
    registry.load_all()
    out = registry.get("nominal-linear").run(RunSpec(seed=0))
    for name, res in out.results.items():
        assert np.max(np.abs(res.input - REF[f"nominal-linear/{name}/input"])) <= 1e-8
        assert res.audit.solver_failures == 0


@pytest.mark.parametrize("name", ["ALMPC", "RMPC"])
def test_ch6_agv_inputs_unchanged(name: str) -> None:
    res, m = run_controller(name, 0.47, 1300, 0)
    assert np.max(np.abs(res.input - REF[f"ch6-agv/{name}/input"])) <= 1e-8
    assert m["J_p"] == pytest.approx(float(REF[f"ch6-agv/{name}/J_p"]), rel=1e-9)
    assert res.audit.constraint_violations == 0 and res.audit.solver_failures == 0
