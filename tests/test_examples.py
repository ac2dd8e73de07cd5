"""The user-system scripts of ``examples/`` run end to end (reduced ``--quick`` mode).

Each script's ``main(["--quick", "--out", tmp])`` is run in-process: it must return 0
(its guarantee audit clean: no constraint violation, no failed solve, the true parameter
in every set) and save its figure.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = {
    "cstr": "cstr.png",
    "mass_spring_damper": "mass_spring_damper.png",
    "pendulum_drift": "pendulum_drift.png",
    "unicycle_waypoints": "unicycle_waypoints.png",
    "van_der_pol": "van_der_pol.png",
}


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"ampc_example_{name}",
                                                  EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_example_quick(name, tmp_path, capsys):
    module = _load(name)
    rc = module.main(["--quick", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "audit" in out
    # every printed audit is clean
    for line in out.splitlines():
        if "audit {" in line:
            audit = ast.literal_eval(line.split("audit ", 1)[1])
            assert all(v in (0, None) for v in audit.values()), line
    fig = tmp_path / SCRIPTS[name]
    assert fig.is_file() and fig.stat().st_size > 0


def test_waypoint_path_passes_through_the_waypoints():
    """The trigonometric interpolant of unicycle_waypoints visits each waypoint in turn."""
    from ampc.models import PathReference

    module = _load("unicycle_waypoints")
    pts, period = module.WAYPOINTS, module.PERIOD
    ref = PathReference(module.trigonometric_path(pts, period))
    t = np.arange(pts.shape[0]) * period / pts.shape[0]
    assert np.allclose(ref.state(t)[:, :2], pts, atol=1e-12)
    odd = pts[:5]  # an odd number of points (no Nyquist term)
    ref5 = PathReference(module.trigonometric_path(odd, period))
    assert np.allclose(ref5.state(np.arange(5) * period / 5)[:, :2], odd, atol=1e-12)


def test_van_der_pol_keeps_its_table_and_its_controller(tmp_path, capsys):
    """The example writes the named time series and a controller that loads and acts."""
    import pickle

    module = _load("van_der_pol")
    assert module.main(["--quick", "--out", str(tmp_path)]) == 0
    header = (tmp_path / "van_der_pol.csv").read_text().splitlines()[0]
    assert header == "k,time [s],x1 [m],x2 [m/s],u [N],position,sampled"
    ctrl = pickle.loads((tmp_path / "van_der_pol_controller.pkl").read_bytes())
    ctrl.reset(module.X0)
    assert ctrl.act(module.X0, 0).inputs.shape[1] == 1
