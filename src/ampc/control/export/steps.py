"""The online step of each exportable controller, described for the generators.

Each function reads a built controller and returns the :class:`~.qp.QPStep` or
:class:`~.nlp.NLPStep` of its online work: which data depend on the measured state and on
the runtime parameters, how the input is read off the solution, and its declared
fallback -- the same as the controller's ``act``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ampc.control.export.qp import QPStep

if TYPE_CHECKING:
    from ampc.control.export.nlp import NLPStep

__all__ = ["linear_mpc_step", "nonlinear_mpc_step", "tube_mpc_step"]


def linear_mpc_step(mpc: Any) -> QPStep:
    """:class:`~ampc.control.LinearMPC`: the QP of (2.12), ``x0`` its only parameter.

    The model entries are exported as built (or as last set by ``update_model``); the
    fallback is :class:`~ampc.control.ocp.FallbackPolicy` with ``u = K x``.
    """
    n_x, n_u, N = mpc.n_x, mpc.n_u, mpc.N
    nX = n_x * (N + 1)
    qp = mpc.qp

    def load(x: np.ndarray, p: np.ndarray) -> None:
        qp.set_parameters(x0=x)

    fb = mpc._fallback
    return QPStep(
        qp=qp, load=load, n_x=n_x, n_u=n_u, n_p=0, p_default=np.zeros(0),
        parameter_layout=(), input_index=nX + np.arange(n_u), input_gain=np.zeros((n_u, n_x)),
        plan_index=(nX + np.arange(N * n_u)).reshape(N, n_u),
        terminal_gain=np.asarray(mpc.K, dtype=float), u_lower=fb.u_lower.copy(),
        u_upper=fb.u_upper.copy(), cost_state=np.zeros((n_x, n_x)),
        residual_tol=float(qp.residual_tol), name=mpc.name,
        notes=("Problem (2.12): min sum x'Qx + u'Ru + x_N'P x_N over the horizon, the model",
               "as exported (LinearMPC.update_model before the export to change it)."),
    )


def tube_mpc_step(mpc: Any) -> QPStep:  # pragma: no cover - filled in below
    raise NotImplementedError


def nonlinear_mpc_step(mpc: Any) -> NLPStep:
    """:class:`~ampc.control.NonlinearMPC`: its NLP (2.12), solved by generated SQP.

    Runtime parameters: the model parameter (``v_hat``, default ``v_nominal``) and the
    reference window ``x_ref`` ``(N+1, n_x)``, ``u_ref`` ``(N, n_u)`` row by row (default
    zero: regulation) -- what ``act`` computes from the estimate and ``k``.
    """
    from ampc.control.export.nlp import NLPStep

    nlp = mpc.nlp
    n_x, n_u, N, n_m = mpc.n_x, mpc.n_u, mpc.N, mpc.n_p
    layout = []
    if n_m:
        layout.append(("p_model", n_m, "prediction-model parameter (estimate theta_hat)"))
    layout += [("x_ref", (N + 1) * n_x, f"reference states x_ref[0..{N}], row by row"),
               ("u_ref", N * n_u, f"reference inputs u_ref[0..{N - 1}], row by row")]
    n_p = n_m + (N + 1) * n_x + N * n_u
    p_default = np.concatenate([mpc.v_nominal, np.zeros((N + 1) * n_x + N * n_u)])
    fb = mpc._fallback
    return NLPStep(
        problem=dict(nlp._problem), lbw=nlp.lbw.copy(), ubw=nlp.ubw.copy(),
        lbg=nlp.lbg.copy(), ubg=nlp.ubg.copy(), model=mpc.F, n_x=n_x, n_u=n_u, n_p=n_p,
        N=N, n_model=n_m, w_sizes=tuple(mpc._w_sizes), g_sizes=tuple(mpc._g_sizes),
        terminal_gain=None if mpc.K is None else np.asarray(mpc.K, dtype=float),
        u_lower=fb.u_lower.copy(), u_upper=fb.u_upper.copy(), tol=mpc.tol,
        max_iter=mpc.max_iter, feas_tol=mpc.feas_tol, python_solver=nlp.solver,
        p_default=p_default, parameter_layout=tuple(layout), name=mpc.name,
        notes=("Problem (2.12), multiple shooting: w = [x_0..x_N, u_0..u_{N-1}].",),
    )
