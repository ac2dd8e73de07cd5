"""ampc.control.ocp: the build-once parametric optimisation layer every controller uses.

* :mod:`ampc.control.ocp.qp` -- :class:`ParametricQP`, a sparse QP with named
  parameters updated in place and one interface over OSQP, DAQP, Clarabel, PIQP and
  HiGHS; every solution checked against its constraints (:class:`QPSolution`);
"""

from ampc.control.ocp.qp import (
    DEFAULT_QP_SOLVER,
    QP_SOLVERS,
    ParametricQP,
    QPSolution,
    primal_residual,
)

__all__ = [
    "DEFAULT_QP_SOLVER",
    "QP_SOLVERS",
    "ParametricQP",
    "QPSolution",
    "primal_residual",
]
