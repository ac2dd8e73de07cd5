"""ampc.control: the controller interfaces and the MPC controllers.

* :mod:`ampc.control.base` -- Plant / Estimator / Controller interfaces and records;
* :mod:`ampc.control.nominal` -- nominal MPC (2.12): :class:`LinearMPC` (OSQP, built
  once) and :class:`NonlinearMPC` (CasADi / IPOPT, built once);
* :mod:`ampc.control.almpc_design`, :mod:`ampc.control.almpc` -- Ch.6 robustness-constraint
  MPC: terminal ingredients (Lemma 6.2), feasibility conditions (6.20), ALMPC / RMPC.

Only the interfaces are imported eagerly: ``ampc.models`` and ``ampc.estimation`` import
``ampc.control.base`` (which imports nothing of ampc), and an eager import of the
controllers here would close an import cycle (controllers import models). The controllers
load on first attribute access.
"""

from importlib import import_module
from typing import Any

from ampc.control.base import (
    ControlAction,
    Controller,
    Estimator,
    ParameterEstimate,
    Plant,
    SolveInfo,
    SolveStatus,
)

_LAZY = {
    "LinearMPC": "ampc.control.nominal",
    "NonlinearMPC": "ampc.control.nominal",
    "dare_terminal": "ampc.control.nominal",
    "halfspaces": "ampc.control.nominal",
    "ALMPC": "ampc.control.almpc",
    "RMPC": "ampc.control.almpc",
    "ALMPCConfig": "ampc.control.almpc",
}

__all__ = [
    "ControlAction",
    "Controller",
    "Estimator",
    "ParameterEstimate",
    "Plant",
    "SolveInfo",
    "SolveStatus",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'ampc.control' has no attribute {name!r}")
