"""ampc.models: system classes, discretisation and the thesis's example plants.

* :mod:`ampc.models.base` -- the :class:`Plant` interface, the seed rule and the
  :class:`Premises` a run is audited against;
* :mod:`ampc.models.linear` -- :class:`LinearParametricSystem` (eq. (3.1)) and
  :class:`LinearParametricPlant`,
  :class:`LinearPlant` (no uncertain parameters);
* :mod:`ampc.models.nonlinear` -- :class:`AffineNonlinearSystem` (eq. (2.13)) and
  :class:`NonlinearPlant`;
* :mod:`ampc.models.naming` -- :class:`Variables`, the names and units of the signals;
* :mod:`ampc.models.interop` -- :func:`linear_system` from python-control models or
  continuous-time matrices (zero-order hold);
* :mod:`ampc.models.discretisation` -- RK4 / Euler discretisation to CasADi Functions and
  the exact zero-order hold of linear models;
* :mod:`ampc.models.examples` -- the examples of Sec. 3.5 and Sec. 4.4;
* :mod:`ampc.models.agv` -- the differential-drive vehicle of Ch.6 (head-point kinematics
  (6.2), error frame (6.4)-(6.8), path references (6.3), the plant (6.6), the regression
  model of Sec. 6.3.1, the closed-loop errors of Sec. 6.5);
* :mod:`ampc.models.camera` -- pinhole camera (5.2), virtual camera frame, image moments
  (5.3) and the field-of-view check of Ch.5;
* :mod:`ampc.models.quadrotor` -- quadrotor rigid body (5.1), inner attitude/thrust loop,
  IBVS model (5.4)-(5.6) and the IBVS plant of Sec. 5.4.1;
* :mod:`ampc.models.vision` -- the camera front end of Ch.5: rendered image, OpenCV
  extraction of the target points, moments from the extracted points.
"""

from ampc.models.agv import (
    AGVPlant,
    PathReference,
    agv_regression,
    closed_loop_errors,
    input_error,
    lemniscate_reference,
    position_error,
    tracking_error,
    trigonometric_path,
)
from ampc.models.base import Plant, Premises, seed_rule
from ampc.models.camera import PinholeCamera, image_moments
from ampc.models.discretisation import (
    as_casadi_function,
    discretise_euler,
    discretise_rk4,
    zero_order_hold,
)
from ampc.models.examples import (
    Ch3LinearExample,
    Ch4NonlinearExample,
    ch3_linear_example,
    ch4_nonlinear_example,
)
from ampc.models.interop import linear_system
from ampc.models.linear import (
    LazySequence,
    LinearParametricPlant,
    LinearParametricSystem,
    LinearPlant,
)
from ampc.models.naming import Variables
from ampc.models.nonlinear import AffineNonlinearSystem, NonlinearPlant
from ampc.models.quadrotor import (
    IBVSStudy,
    QuadrotorIBVSPlant,
    QuadrotorParameters,
    ibvs_dynamics,
    ibvs_study,
)

__all__ = [
    "AGVPlant",
    "AffineNonlinearSystem",
    "IBVSStudy",
    "PinholeCamera",
    "QuadrotorIBVSPlant",
    "QuadrotorParameters",
    "Ch3LinearExample",
    "Ch4NonlinearExample",
    "LazySequence",
    "LinearParametricPlant",
    "LinearParametricSystem",
    "LinearPlant",
    "NonlinearPlant",
    "Plant",
    "Premises",
    "PathReference",
    "Variables",
    "agv_regression",
    "as_casadi_function",
    "ch3_linear_example",
    "ch4_nonlinear_example",
    "closed_loop_errors",
    "discretise_euler",
    "discretise_rk4",
    "ibvs_dynamics",
    "ibvs_study",
    "image_moments",
    "input_error",
    "lemniscate_reference",
    "linear_system",
    "position_error",
    "seed_rule",
    "tracking_error",
    "trigonometric_path",
    "zero_order_hold",
]
