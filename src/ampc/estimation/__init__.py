"""ampc.estimation: set-membership parameter estimators.

Inside: the :class:`Estimator` interface and its typed :class:`ParameterEstimate`
(:mod:`ampc.estimation.base`); the dead-zone RLS estimator of Ch.6, eqs. (6.11a)-(6.11f)
(:class:`DeadZoneRLS`, its state and pure update step).
"""

from ampc.estimation.base import Estimator, ParameterEstimate
from ampc.estimation.deadzone_rls import (
    DeadZoneRLS,
    DeadZoneRLSState,
    deadzone_rls_step,
    initial_state,
)

__all__ = [
    "DeadZoneRLS",
    "DeadZoneRLSState",
    "Estimator",
    "ParameterEstimate",
    "deadzone_rls_step",
    "initial_state",
]
