"""ampc.control.ocp: the build-once parametric optimisation layer every controller uses.

* :mod:`ampc.control.ocp.qp` -- :class:`ParametricQP`, a sparse QP with named
  parameters updated in place and one interface over OSQP, DAQP, Clarabel, PIQP and
  HiGHS; every solution checked against its constraints (:class:`QPSolution`);
* :mod:`ampc.control.ocp.nlp` -- :class:`ParametricNLP`, a CasADi NLP with named
  parameters, IPOPT or SQP + ``qrqp``, optional JIT (:class:`NLPResult`);
* :mod:`ampc.control.ocp.solve_policy` -- one warm-start shift (:func:`shift_stages`),
  one declared fallback (:class:`FallbackPolicy`), one mapping of results to
  :class:`~ampc.control.base.SolveInfo` (:func:`solve_info`);
* :mod:`ampc.control.ocp.constraints` -- constraint arguments as half-spaces
  (:func:`halfspaces`, :func:`box_of`, :func:`is_box`).
"""

from ampc.control.ocp.constraints import box_of, halfspaces, is_box
from ampc.control.ocp.nlp import NLP_SOLVERS, NLPResult, ParametricNLP, jit_available
from ampc.control.ocp.qp import (
    DEFAULT_QP_SOLVER,
    QP_SOLVERS,
    ParametricQP,
    QPSolution,
    primal_residual,
)
from ampc.control.ocp.solve_policy import FallbackPolicy, shift_stages, solve_info

__all__ = [
    "DEFAULT_QP_SOLVER",
    "NLP_SOLVERS",
    "QP_SOLVERS",
    "FallbackPolicy",
    "NLPResult",
    "ParametricNLP",
    "ParametricQP",
    "QPSolution",
    "box_of",
    "halfspaces",
    "is_box",
    "jit_available",
    "primal_residual",
    "shift_stages",
    "solve_info",
]
