"""Setpoint tracking with the tube MPCs of Ch.3: the problem shifted to a robust target.

Inside:

* :func:`robust_steady_state` -- the target ``(x_s, u_s)`` of a setpoint that is a steady
  state of ``x+ = A(theta) x + B(theta) u`` for *every* ``theta`` (refused, with the
  reason, when the steady state depends on the unknown parameter);
* :func:`shifted_problem` -- the :class:`~ampc.control.tube.design.TubeMPCProblem` of the
  error ``e = x - x_s``, ``v = u - u_s``: same dynamics, constraints (3.2) rescaled;
* :class:`TrackingTubeMPC` -- any tube MPC run on the shifted problem.

Why a robust target: with ``e = x - x_s`` and ``v = u - u_s``,
``e+ = A(theta) e + B(theta) v + [(A(theta) - I) x_s + B(theta) u_s] + w``; the bracket
vanishes for every ``theta`` exactly when ``(A_0 - I) x_s + B_0 u_s = 0`` and
``A_i x_s + B_i u_s = 0`` for each ``i``. Then the error obeys the model (3.1) itself and
every guarantee of Ch.3 carries over to the shifted problem, whose constraints
``F (x_s + e) + G (u_s + v) <= 1`` are ``F' e + G' v <= 1`` with each row divided by
``1 - F_j x_s - G_j u_s > 0``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ampc._validation import as_array, as_matrix
from ampc.control.base import ControlAction, Controller
from ampc.control.tube.design import TubeMPCProblem
from ampc.estimation.base import ParameterEstimate

__all__ = ["TrackingTubeMPC", "robust_steady_state", "shifted_problem"]


def robust_steady_state(
    system: Any, setpoint: Any, tracked: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(x_s, u_s)`` with ``x_s = A(theta) x_s + B(theta) u_s`` for every ``theta`` and
    ``C_r x_s = r`` (least-norm when several exist).

    Parameters
    ----------
    system
        The :class:`~ampc.models.LinearParametricSystem` (3.1).
    setpoint
        ``r``, shape ``(n_r,)``.
    tracked
        ``C_r`` (default the identity: ``r`` is a state).

    Raises
    ------
    ValueError
        When no steady state has ``C_r x_s = r`` even for the nominal model (unreachable),
        or when the steady states that do depend on ``theta`` (``A_i x_s + B_i u_s != 0``):
        no constant target then holds for every parameter of the set.
    """
    n_x, n_u = system.n_x, system.n_u
    Cr = np.eye(n_x) if tracked is None else as_matrix("tracked", tracked, (None, n_x))
    r = np.atleast_1d(as_array("setpoint", setpoint)).ravel()
    if r.size != Cr.shape[0]:
        raise ValueError(f"setpoint must have {Cr.shape[0]} entries (rows of tracked), "
                         f"got {r.size}")
    zeros = np.zeros((Cr.shape[0], n_u))
    nominal = np.block([[system.A0 - np.eye(n_x), system.B0], [Cr, zeros]])
    rows = [nominal[:n_x], *[np.hstack([A, B]) for A, B in
                             zip(system.A_list, system.B_list, strict=True)], nominal[n_x:]]
    M = np.vstack(rows)
    rhs = np.concatenate([np.zeros(M.shape[0] - r.size), r])
    z = np.linalg.lstsq(M, rhs, rcond=None)[0]
    tol = 1e-8 * (1.0 + np.linalg.norm(r))
    if np.linalg.norm(M @ z - rhs) <= tol:
        return z[:n_x], z[n_x:]
    rhs_n = np.concatenate([np.zeros(n_x), r])
    z_n = np.linalg.lstsq(nominal, rhs_n, rcond=None)[0]
    if np.linalg.norm(nominal @ z_n - rhs_n) > tol:
        raise ValueError(f"setpoint {r.tolist()} is unreachable: no steady state of the "
                         "nominal model has C_r x_s = r")
    x_s, u_s = z_n[:n_x], z_n[n_x:]
    i = int(np.argmax([np.linalg.norm(A @ x_s + B @ u_s) for A, B in
                       zip(system.A_list, system.B_list, strict=True)]))
    raise ValueError(
        f"setpoint {r.tolist()} has no steady state for every theta: the nominal one "
        f"(x_s = {x_s.round(6).tolist()}, u_s = {u_s.round(6).tolist()}) moves with "
        f"parameter {i} (A_{i} x_s + B_{i} u_s != 0), so no constant target holds it for "
        "every theta in the set; the tube MPCs track robust steady states only"
    )


def shifted_problem(problem: TubeMPCProblem, x_s: Any, u_s: Any) -> TubeMPCProblem:
    """The problem of ``e = x - x_s``, ``v = u - u_s`` (rows of (3.2) rescaled).

    The design (tube shape, multipliers, terminal data) is computed again for the new
    constraints; the gain ``K``, weights, horizon, disturbance and parameter set stay.

    Raises
    ------
    ValueError
        When the target is not strictly inside the constraints (``F x_s + G u_s < 1``).
    """
    x_s = np.asarray(x_s, dtype=float)
    u_s = np.asarray(u_s, dtype=float)
    room = 1.0 - problem.F @ x_s - problem.G @ u_s
    if np.any(room <= 1e-9):
        j = int(np.argmin(room))
        raise ValueError(f"the target x_s = {x_s.round(6).tolist()}, u_s = "
                         f"{u_s.round(6).tolist()} is not inside the constraints: row {j} of "
                         f"F x + G u <= 1 has {1.0 - room[j]:.4g}")
    return dataclasses.replace(problem, F=problem.F / room[:, None],
                               G=problem.G / room[:, None], design={})


class TrackingTubeMPC(Controller):
    """A tube MPC (RMPC1, RMPC2, Algorithm 3.1) regulating ``x`` to a robust setpoint target.

    Parameters
    ----------
    controller
        The tube MPC class: :class:`~ampc.control.ElasticTubeMPC`,
        :class:`~ampc.control.HomotheticTubeMPC` or
        :class:`~ampc.control.AdaptiveElasticTubeMPC`.
    problem
        The :class:`~ampc.control.tube.design.TubeMPCProblem` in the plant's coordinates.
    setpoint, tracked
        ``r`` of ``C_r x`` (see :func:`robust_steady_state`).
    **kwargs
        Passed to ``controller`` (``name``, ``solver``, ``simplified``...).

    Notes
    -----
    The inner controller acts on ``x - x_s`` and its input is shifted by ``u_s``; the
    estimator is fed the plant's own data (the parameter is the same). The guarantees of
    Ch.3 hold for the shifted problem, hence for the constraints (3.2) of the plant.
    """

    def __init__(self, controller: type, problem: TubeMPCProblem, setpoint: Any,
                 tracked: Any = None, **kwargs: Any) -> None:
        if not (isinstance(controller, type) and issubclass(controller, Controller)):
            raise TypeError("controller must be a tube MPC class, e.g. ElasticTubeMPC")
        self.x_s, self.u_s = robust_steady_state(problem.system, setpoint, tracked)
        self.problem = shifted_problem(problem, self.x_s, self.u_s)
        self.inner = controller(self.problem, **kwargs)
        self.n_x, self.n_u = problem.system.n_x, problem.system.n_u
        self.name = str(getattr(self.inner, "name", controller.__name__))
        self.requires_estimate = bool(getattr(self.inner, "requires_estimate", False))

    def reset(self, x0: np.ndarray) -> None:
        """Reset the inner controller at ``x0 - x_s``."""
        self.inner.reset(np.asarray(x0, dtype=float) - self.x_s)

    def act(self, x: np.ndarray, k: int,
            estimate: ParameterEstimate | None = None) -> ControlAction:
        """The inner tube MPC's action at ``x - x_s``, its inputs shifted by ``u_s``."""
        action = self.inner.act(np.asarray(x, dtype=float) - self.x_s, k, estimate)
        return ControlAction(action.inputs + self.u_s, action.info)
