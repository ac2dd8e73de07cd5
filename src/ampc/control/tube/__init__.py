"""Tube MPC for linear systems with parametric uncertainty (Chapter 3).

* :mod:`ampc.control.tube.design` -- :class:`TubeMPCProblem` and the offline components
  (tube shape ``V``, multipliers ``H``, ``H^j``, ``Z_k``, ``D_k``, Proposition 3.2, Lemma 3.2);
* :mod:`ampc.control.tube.qp` -- problem P as one parametric sparse QP;
* :mod:`ampc.control.tube.controllers` -- RMPC1, RMPC2, Algorithm 3.1 and Remark 3.4;
* :mod:`ampc.control.tube.tracking` -- setpoint tracking about robust steady-state targets
  (:class:`TrackingTubeMPC`).
"""

from ampc.control.tube.controllers import (
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    TubeMPC,
)
from ampc.control.tube.design import TubeDesignError, TubeMPCProblem
from ampc.control.tube.tracking import TrackingTubeMPC, robust_steady_state, shifted_problem

__all__ = [
    "AdaptiveElasticTubeMPC",
    "ElasticTubeMPC",
    "HomotheticTubeMPC",
    "TrackingTubeMPC",
    "TubeDesignError",
    "TubeMPC",
    "TubeMPCProblem",
    "robust_steady_state",
    "shifted_problem",
]
