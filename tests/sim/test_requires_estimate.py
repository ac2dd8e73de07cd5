"""Controllers that act on the estimator's estimate are refused by ``simulate`` without an
estimator, before any work (the Ch.3 adaptive tube MPCs)."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.control import (
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    LinearMPC,
    TubeMPCProblem,
)
from ampc.control.base import Controller
from ampc.models import LinearParametricPlant, ch3_linear_example
from ampc.sets import Ellipsoid
from ampc.sim import simulate


def test_the_estimate_reading_tube_mpcs_declare_it() -> None:
    assert Controller.requires_estimate is False
    assert HomotheticTubeMPC.requires_estimate is True  # RMPC2 reads theta_hat and the set
    assert AdaptiveElasticTubeMPC.requires_estimate is True  # Alg. 3.1 / Remark 3.4
    assert ElasticTubeMPC.requires_estimate is False  # RMPC1: the fixed Pol(Theta_0)
    assert LinearMPC.requires_estimate is False


def test_simulate_refuses_an_adaptive_tube_mpc_without_an_estimator() -> None:
    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=Ellipsoid.ball(np.zeros(2), 1.0),
                        Q=ex.Q, R=ex.R, N=ex.N, K=ex.K, terminal_steps=2, contraction=0.9)

    class CountingPlant(LinearParametricPlant):
        resets = 0

        def reset(self, seed=None):
            CountingPlant.resets += 1
            super().reset(seed)

    plant = CountingPlant(ex.system, theta_true=ex.theta_true)
    CountingPlant.resets = 0  # (the constructor resets it)
    for ctrl in (AdaptiveElasticTubeMPC(pb), AdaptiveElasticTubeMPC(pb, simplified=True),
                 HomotheticTubeMPC(pb)):
        with pytest.raises(ValueError, match=rf"estimator is required: controller "
                                             rf"'{ctrl.name}'"):
            simulate(plant, ctrl, ex.x0, 3)
    assert CountingPlant.resets == 0  # refused before the loop touched the plant
    # The robust RMPC1 runs without one, its containment audit "not checked".
    res = simulate(plant, ElasticTubeMPC(pb), ex.x0, 3)
    assert res.audit.estimator_excluded_truth is None and res.audit.solver_failures == 0
