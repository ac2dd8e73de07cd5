"""ampc.control: the controller interface and the MPC controllers.

* :mod:`ampc.control.base` -- the :class:`Controller` interface and its records
  (:class:`ControlAction`, :class:`SolveInfo`, :class:`SolveStatus`);
* :mod:`ampc.control.conditions` -- :class:`~ampc.control.conditions.Condition`, the record
  of a theorem's sufficient condition (both sides, margin, verdict) of Ch.5 and Ch.6;
* :mod:`ampc.control.ocp` -- the build-once optimisation layer the controllers share
  (:class:`~ampc.control.ocp.ParametricQP`, :class:`~ampc.control.ocp.ParametricNLP`,
  the fallback policy and the warm-start shift);
* :mod:`ampc.control.nominal` -- nominal MPC (2.12): :class:`LinearMPC` and
  :class:`NonlinearMPC`;
* :mod:`ampc.control.tube` -- Ch.3 tube MPC: :class:`TubeMPCProblem`, RMPC1
  (:class:`ElasticTubeMPC`), RMPC2 (:class:`HomotheticTubeMPC`), Algorithm 3.1 and
  Remark 3.4 (:class:`AdaptiveElasticTubeMPC`);
* :mod:`ampc.control.minmax_design`, :mod:`ampc.control.minmax` -- Ch.4 min-max MPC:
  Assumption 2.1 checks and terminal design, P0/P1 (2.14), (4.6), Algorithm 4.2
  (:class:`SelfTriggeredMinMaxMPC`);
* :mod:`ampc.control.lipschitz_nmpc` -- Ch.5 Lipschitz-tightened dual-mode robust NMPC
  (Alg. 5.1, problem (5.9)), terminal ingredients (Remark 5.1), conditions (5.12), (5.15);
* :mod:`ampc.control.almpc_design`, :mod:`ampc.control.almpc` -- Ch.6 robustness-constraint
  MPC: terminal ingredients (Lemma 6.2), feasibility conditions (6.20), ALMPC / RMPC.

The design functions of each chapter (terminal ingredients, assumption checks) share
names across chapters and are imported from their modules, not from here.
"""

from ampc.control.almpc import ALMPC, RMPC, ALMPCConfig
from ampc.control.base import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.control.lipschitz_nmpc import LipschitzNMPCConfig, LipschitzRobustNMPC
from ampc.control.minmax import MinMaxConfig, SelfTriggeredMinMaxMPC
from ampc.control.nominal import LinearMPC, NonlinearMPC, dare_terminal, halfspaces
from ampc.control.tube import (
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    TrackingTubeMPC,
    TubeMPCProblem,
)

__all__ = [
    "ALMPC",
    "RMPC",
    "ALMPCConfig",
    "AdaptiveElasticTubeMPC",
    "ControlAction",
    "Controller",
    "ElasticTubeMPC",
    "HomotheticTubeMPC",
    "LinearMPC",
    "LipschitzNMPCConfig",
    "LipschitzRobustNMPC",
    "MinMaxConfig",
    "NonlinearMPC",
    "SelfTriggeredMinMaxMPC",
    "SolveInfo",
    "SolveStatus",
    "TrackingTubeMPC",
    "TubeMPCProblem",
    "dare_terminal",
    "halfspaces",
]
