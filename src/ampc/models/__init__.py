"""ampc.models: system classes, discretisation and the thesis's example plants.

* :mod:`ampc.models.base` -- the :class:`Plant` interface and the seed rule;
* :mod:`ampc.models.linear` -- :class:`LinearParametricSystem` (eq. (3.1)) and
  :class:`LinearParametricPlant`,
  :class:`LinearPlant` (no uncertain parameters);
* :mod:`ampc.models.nonlinear` -- :class:`AffineNonlinearSystem` (eq. (2.13)) and
  :class:`NonlinearPlant`;
* :mod:`ampc.models.discretisation` -- RK4 / Euler discretisation to CasADi Functions;
* :mod:`ampc.models.examples` -- the examples of Sec. 3.5 and Sec. 4.4;
* :mod:`ampc.models.agv` -- the differential-drive vehicle of Ch.6 (head-point kinematics
  (6.2), error frame (6.4)-(6.8), path references (6.3), the plant (6.6)).
"""

from ampc.models.agv import AGVPlant, PathReference, lemniscate_reference
from ampc.models.base import Plant, seed_rule
from ampc.models.discretisation import as_casadi_function, discretise_euler, discretise_rk4
from ampc.models.examples import (
    Ch3LinearExample,
    Ch4NonlinearExample,
    ch3_linear_example,
    ch4_nonlinear_example,
)
from ampc.models.linear import (
    LazySequence,
    LinearParametricPlant,
    LinearParametricSystem,
    LinearPlant,
)
from ampc.models.nonlinear import AffineNonlinearSystem, NonlinearPlant

__all__ = [
    "AGVPlant",
    "AffineNonlinearSystem",
    "Ch3LinearExample",
    "Ch4NonlinearExample",
    "LazySequence",
    "LinearParametricPlant",
    "LinearParametricSystem",
    "LinearPlant",
    "NonlinearPlant",
    "Plant",
    "PathReference",
    "as_casadi_function",
    "ch3_linear_example",
    "ch4_nonlinear_example",
    "discretise_euler",
    "discretise_rk4",
    "lemniscate_reference",
    "seed_rule",
]
