"""Every controller family and its problem objects pickle; a loaded controller gives the
same inputs on the same closed loop, in this process and in another one."""

from __future__ import annotations

import functools
import math
import pickle
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ampc.control import (
    ALMPC,
    RMPC,
    AdaptiveElasticTubeMPC,
    ALMPCConfig,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    LinearMPC,
    LipschitzNMPCConfig,
    LipschitzRobustNMPC,
    MinMaxConfig,
    NonlinearMPC,
    SelfTriggeredMinMaxMPC,
    TubeMPCProblem,
)
from ampc.control.lipschitz_nmpc import linearise, terminal_ingredients
from ampc.control.minmax_design import TerminalIngredients
from ampc.estimation import PolytopicSetMembership, ZonotopicSetMembership
from ampc.estimation.deadzone_rls import DeadZoneRLS
from ampc.models import (
    AffineNonlinearSystem,
    LinearParametricPlant,
    LinearPlant,
    NonlinearPlant,
    ch3_linear_example,
    ch4_nonlinear_example,
    discretise_rk4,
)
from ampc.models.agv import AGVPlant, agv_regression, lemniscate_reference
from ampc.sets import Ellipsoid, Polytope, Zonotope
from ampc.sim import DriftingParameter, simulate

A2 = np.array([[1.0, 0.1], [0.0, 1.0]])
B2 = np.array([[0.005], [0.1]])
BOX_U = Polytope.box([-1.0], [1.0])


def _pendulum() -> ca.Function:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return ca.Function("pend", [x, u], [ca.vertcat(x[1], -ca.sin(x[0]) - 0.1 * x[1] + u[0])])


def _pendulum_plant() -> NonlinearPlant:
    step = discretise_rk4(_pendulum(), 0.1, 10)
    return NonlinearPlant(AffineNonlinearSystem(step, None, 2, 1))


def linear_mpc():
    ctrl = LinearMPC(A2, B2, np.eye(2), np.eye(1), 10, input_constraints=BOX_U)
    return ctrl, (lambda: LinearPlant(A2, B2)), [1.0, 0.0], 8, lambda: None


def nonlinear_mpc():
    step = discretise_rk4(_pendulum(), 0.1, 2)
    ctrl = NonlinearMPC(step, np.eye(2), np.eye(1), 8, terminal_cost=np.eye(2),
                        input_constraints=(np.array([-1.5]), np.array([1.5])))
    return ctrl, _pendulum_plant, [0.5, 0.0], 5, lambda: None


@functools.cache
def _tube_problem():
    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    W = Polytope.box(-0.01 * np.ones(2), 0.01 * np.ones(2))
    pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=Ellipsoid.ball(np.zeros(2), 1.0),
                        Q=ex.Q, R=ex.R, N=ex.N, K=ex.K, disturbance_set=W, terminal_steps=2)
    return ex, pb, W


def _tube(cls, **kw):
    ex, pb, W = _tube_problem()
    ctrl = cls(pb, **kw)

    def plant():
        return LinearParametricPlant(ex.system, theta_true=ex.theta_true,
                                     disturbance=np.zeros((40, 2)))

    def estimator():
        return PolytopicSetMembership(ex.system, pb.Theta0, W, directions=pb.Theta0.A)

    learns = cls is not ElasticTubeMPC
    return ctrl, plant, ex.x0, 4, (estimator if learns else (lambda: None))


def minmax():
    from ampc.experiments.ch4_self_triggered import REPAIRED

    ex = ch4_nonlinear_example()
    lo, hi = ex.parameter_box()
    V = Zonotope.from_box(lo, hi)
    d = REPAIRED["d_max"]
    D = Zonotope.from_box([-d, -d], [d, d])
    term = TerminalIngredients(np.array(REPAIRED["P"]), 1.0, np.array(REPAIRED["K"]),
                               S=np.array(REPAIRED["S"]))
    # a short horizon keeps the test fast; pickling does not depend on it
    ctrl = SelfTriggeredMinMaxMPC(ex.system, ex.Q, ex.R, 3, term, V, D, ex.delta_bar,
                                  ex.x_max, ex.u_max, MinMaxConfig(H_max=1, solver="sqp"))

    def plant():
        return NonlinearPlant(ex.system, DriftingParameter(lo, hi, ex.delta_bar), None, seed=3)

    return (ctrl, plant, np.array([0.5, -0.3]), 3,
            lambda: ZonotopicSetMembership(ex.system, V, D, ex.delta_bar))


def lipschitz():
    f = _pendulum()
    xr, ur = np.zeros(2), np.zeros(1)
    Ap, Bp = linearise(f, xr, ur)
    ti = terminal_ingredients(Ap, Bp, np.eye(2), 0.5 * np.eye(1), kappa=0.1)
    ctrl = LipschitzRobustNMPC(
        f, x_r=xr, u_r=ur, x_bounds=(np.array([-1.0, -0.6]), np.array([1.0, 0.6])),
        u_bounds=(np.array([-1.5]), np.array([1.5])), Q=np.eye(2), R=0.5 * np.eye(1),
        P=ti.P, K=ti.K, epsilon=0.05, L=1.5, omega_bar=0.0, delta=0.1, horizon_steps=8,
        config=LipschitzNMPCConfig(solver="ipopt"))
    return ctrl, _pendulum_plant, [0.5, 0.0], 4, lambda: None


def _agv(cls):
    ref = lemniscate_reference()
    ctrl = cls(ALMPCConfig(solver="sqp"), ref)

    def estimator():
        return (DeadZoneRLS(0.7, 0.25, 0.004, functools.partial(agv_regression, dt=0.1))
                if cls is ALMPC else None)

    return (ctrl, lambda: AGVPlant(0.47, seed=2), np.array([0.2, -0.2, math.pi / 2]), 4,
            estimator)


FAMILIES = {
    "LinearMPC": linear_mpc,
    "NonlinearMPC": nonlinear_mpc,
    "ElasticTubeMPC": functools.partial(_tube, ElasticTubeMPC),
    "HomotheticTubeMPC": functools.partial(_tube, HomotheticTubeMPC),
    "AdaptiveElasticTubeMPC": functools.partial(_tube, AdaptiveElasticTubeMPC),
    "AdaptiveElasticTubeMPC-simplified": functools.partial(
        _tube, AdaptiveElasticTubeMPC, simplified=True),
    "SelfTriggeredMinMaxMPC": minmax,
    "LipschitzRobustNMPC": lipschitz,
    "ALMPC": functools.partial(_agv, ALMPC),
    "RMPC": functools.partial(_agv, RMPC),
}


def _inputs(ctrl, plant, x0, steps, estimator):
    return simulate(plant(), ctrl, x0, steps, estimator=estimator(), seed=1).input


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_pickled_controller_gives_identical_inputs(family):
    ctrl, plant, x0, steps, estimator = FAMILIES[family]()
    before = _inputs(ctrl, plant, x0, steps, estimator)
    loaded = pickle.loads(pickle.dumps(ctrl))
    assert type(loaded) is type(ctrl) and loaded.name == ctrl.name
    np.testing.assert_array_equal(_inputs(loaded, plant, x0, steps, estimator), before)


def test_problem_objects_pickle():
    ex, pb, _ = _tube_problem()
    loaded = pickle.loads(pickle.dumps(pb))
    np.testing.assert_array_equal(loaded.K, pb.K)
    np.testing.assert_array_equal(loaded.V, pb.V)
    system = pickle.loads(pickle.dumps(ch4_nonlinear_example().system))
    np.testing.assert_array_equal(system.step([0.1, 0.2], [0.3], [0.1, 0.1]),
                                  ch4_nonlinear_example().system.step([0.1, 0.2], [0.3],
                                                                      [0.1, 0.1]))
    lin = AffineNonlinearSystem.from_linear(A2, B2, np.eye(2))
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(lin)).eval_g([1, 2], [0]),
                                  np.eye(2))


_CHILD = """
import pickle, sys
import numpy as np
from ampc.models import LinearPlant
from ampc.sim import simulate
ctrl = pickle.load(open(sys.argv[1], "rb"))
A = np.array([[1.0, 0.1], [0.0, 1.0]]); B = np.array([[0.005], [0.1]])
np.save(sys.argv[2], simulate(LinearPlant(A, B), ctrl, [1.0, 0.0], 8, seed=1).input)
"""


def test_pickled_controller_loads_in_another_process(tmp_path: Path):
    ctrl, plant, x0, steps, estimator = linear_mpc()
    before = _inputs(ctrl, plant, x0, steps, estimator)
    path = tmp_path / "mpc.pkl"
    path.write_bytes(pickle.dumps(ctrl))
    src = Path(__file__).resolve().parents[2] / "src"
    subprocess.run([sys.executable, "-c", _CHILD, str(path), str(tmp_path / "u.npy")],
                   check=True, timeout=120, env={"PYTHONPATH": str(src), "PATH": ""})
    np.testing.assert_array_equal(np.load(tmp_path / "u.npy"), before)


_CHILD_FAMILIES = """
import pickle, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import test_pickle as t
from ampc.sim import simulate
for family in sys.argv[3:]:
    _, plant, x0, steps, estimator = t.FAMILIES[family]()
    ctrl = pickle.load(open(f"{sys.argv[2]}/{family}.pkl", "rb"))
    u = simulate(plant(), ctrl, x0, steps, estimator=estimator(), seed=1).input
    np.save(f"{sys.argv[2]}/{family}.npy", u)
"""


@pytest.mark.slow
def test_every_family_pickled_loads_in_another_process(tmp_path: Path):
    """Each family's controller, pickled here and loaded in a fresh interpreter, gives
    the inputs it gives here on the same loop."""
    before = {}
    for family, make in FAMILIES.items():
        ctrl, plant, x0, steps, estimator = make()
        before[family] = _inputs(ctrl, plant, x0, steps, estimator)
        (tmp_path / f"{family}.pkl").write_bytes(pickle.dumps(ctrl))
    here = Path(__file__).resolve()
    subprocess.run([sys.executable, "-c", _CHILD_FAMILIES, str(here.parent), str(tmp_path),
                    *FAMILIES], check=True, timeout=600,
                   env={"PYTHONPATH": str(here.parents[2] / "src"), "PATH": "",
                        "MPLBACKEND": "Agg"})
    for family, u in before.items():
        np.testing.assert_array_equal(np.load(tmp_path / f"{family}.npy"), u, err_msg=family)
