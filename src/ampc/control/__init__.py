"""ampc.control: the controller interface and the MPC controllers.

* :mod:`ampc.control.base` -- the :class:`Controller` interface and its records
  (:class:`ControlAction`, :class:`SolveInfo`, :class:`SolveStatus`);
* :mod:`ampc.control.nominal` -- nominal MPC (2.12): :class:`LinearMPC` and
  :class:`NonlinearMPC`;
* :mod:`ampc.control.almpc_design`, :mod:`ampc.control.almpc` -- Ch.6 robustness-constraint
  MPC: terminal ingredients (Lemma 6.2), feasibility conditions (6.20), ALMPC / RMPC.
* :mod:`ampc.control.tube` -- Ch.3 tube MPC: :class:`TubeMPCProblem`, RMPC1
  (:class:`ElasticTubeMPC`), RMPC2 (:class:`HomotheticTubeMPC`), Algorithm 3.1 and
  Remark 3.4 (:class:`AdaptiveElasticTubeMPC`).
* :mod:`ampc.control.minmax_design`, :mod:`ampc.control.minmax` -- Ch.4 min-max MPC:
  Assumption 2.1 checks and terminal design, P0/P1 (2.14), (4.6), Algorithm 4.2
  (:class:`SelfTriggeredMinMaxMPC`).
"""

from ampc.control.almpc import ALMPC, RMPC, ALMPCConfig
from ampc.control.base import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.control.minmax import MinMaxConfig, SelfTriggeredMinMaxMPC
from ampc.control.minmax_design import TerminalIngredients, check_terminal_ingredients
from ampc.control.nominal import LinearMPC, NonlinearMPC, dare_terminal, halfspaces
from ampc.control.tube import (
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    TubeMPCProblem,
)

__all__ = [
    "ALMPC",
    "AdaptiveElasticTubeMPC",
    "ElasticTubeMPC",
    "HomotheticTubeMPC",
    "TubeMPCProblem",
    "ALMPCConfig",
    "ControlAction",
    "Controller",
    "LinearMPC",
    "NonlinearMPC",
    "RMPC",
    "SolveInfo",
    "SolveStatus",
    "dare_terminal",
    "halfspaces",
    "MinMaxConfig",
    "SelfTriggeredMinMaxMPC",
    "TerminalIngredients",
    "check_terminal_ingredients",
]
