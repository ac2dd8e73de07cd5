"""ampc.estimation: set-membership parameter estimators.

Inside: the :class:`Estimator` interface and its typed :class:`ParameterEstimate`
(:mod:`ampc.estimation.base`); the dead-zone RLS estimator of Ch.6, eqs. (6.11a)-(6.11f)
(:class:`DeadZoneRLS`, its state and pure update step); the filtered RLS estimator of Ch.3,
eqs. (3.4)-(3.11) (:class:`FilteredRLSEstimator`); the polytopic set-membership update
(2.16)-(2.17), with optional drift (:class:`PolytopicSetMembership`); the zonotopic
estimator for aperiodic sampling, Algorithm 4.1 (:class:`ZonotopicSetMembership`).
"""

from ampc.estimation.base import Estimator, ParameterEstimate
from ampc.estimation.deadzone_rls import (
    DeadZoneRLS,
    DeadZoneRLSState,
    deadzone_rls_step,
    initial_state,
)
from ampc.estimation.filtered_rls import FilteredRLSEstimator
from ampc.estimation.polytopic import PolytopicSetMembership, set_membership_update
from ampc.estimation.zonotopic import ZonotopicSetMembership

__all__ = [
    "DeadZoneRLS",
    "DeadZoneRLSState",
    "Estimator",
    "FilteredRLSEstimator",
    "ParameterEstimate",
    "PolytopicSetMembership",
    "ZonotopicSetMembership",
    "deadzone_rls_step",
    "initial_state",
    "set_membership_update",
]
