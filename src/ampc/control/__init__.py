"""ampc.control: the controller interface and the MPC controllers.

* :mod:`ampc.control.base` -- the :class:`Controller` interface and its records
  (:class:`ControlAction`, :class:`SolveInfo`, :class:`SolveStatus`);
* :mod:`ampc.control.ocp` -- the build-once optimisation layer the controllers share
  (:class:`~ampc.control.ocp.ParametricQP`, :class:`~ampc.control.ocp.ParametricNLP`,
  the fallback policy and the warm-start shift);
* :mod:`ampc.control.nominal` -- nominal MPC (2.12): :class:`LinearMPC` and
  :class:`NonlinearMPC`;
* :mod:`ampc.control.almpc_design`, :mod:`ampc.control.almpc` -- Ch.6 robustness-constraint
  MPC: terminal ingredients (Lemma 6.2), feasibility conditions (6.20), ALMPC / RMPC.
"""

from ampc.control.almpc import ALMPC, RMPC, ALMPCConfig
from ampc.control.base import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.control.nominal import LinearMPC, NonlinearMPC, dare_terminal, halfspaces

__all__ = [
    "ALMPC",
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
]
