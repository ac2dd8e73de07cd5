"""ampc.sim: closed-loop engine, uncertainty generators, metrics and result objects.

* :func:`simulate` -- the closed-loop engine (:mod:`ampc.sim.engine`);
* :mod:`ampc.sim.uncertainty` -- seeded bounded disturbance / parameter generators;
* :mod:`ampc.sim.metrics` -- the metrics of the thesis's tables;
* :mod:`ampc.sim.result` -- :class:`SimulationResult`, :class:`Audit`,
  :class:`ConstraintSpec`; :class:`Premises` (from :mod:`ampc.models.base`), the
  assumptions a run is audited against.
"""

from ampc.sim import metrics, uncertainty
from ampc.sim.engine import count_constraint_violations, simulate
from ampc.sim.result import Audit, ConstraintSpec, Premises, SimulationResult
from ampc.sim.uncertainty import (
    DriftingParameter,
    UniformBall,
    UniformBox,
    UserSequence,
    VertexSwitching,
    ZeroSequence,
)

__all__ = [
    "Audit",
    "ConstraintSpec",
    "DriftingParameter",
    "Premises",
    "SimulationResult",
    "UniformBall",
    "UniformBox",
    "UserSequence",
    "VertexSwitching",
    "ZeroSequence",
    "count_constraint_violations",
    "metrics",
    "simulate",
    "uncertainty",
]
