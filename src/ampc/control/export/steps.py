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

__all__ = ["linear_mpc_step", "nonlinear_mpc_step", "tube_mpc_step", "tube_parameters"]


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


def _tube_layout(mpc: Any) -> tuple[bool, bool, int, int, int]:
    """``(uses_estimate, multipliers_are_parameters, n_slots, n_theta, n_v)``."""
    pb = mpc.problem
    n_theta = int(np.asarray(pb.design["theta_hat0"]).size)
    nv = int(pb.design["V"].shape[0])
    return (bool(mpc.uses_estimate), pb.design["affine"] is None, int(mpc._n_slots),
            n_theta, nv)


def tube_parameters(mpc: Any) -> np.ndarray:
    """The runtime parameters of an exported tube MPC from the data ``mpc`` now uses.

    ``[theta_hat, vertices (n_slots x n_theta, the first vertex repeated into unused
    slots), H^j (n_slots x n_v x n_v, only when the multipliers are vertex LPs)]`` --
    what ``act`` computes from the estimate (set intersection, vertex enumeration,
    projection of ``theta_hat``, the multipliers' LPs) before its QP.
    """
    uses, lp_mult, n_slots, _, _ = _tube_layout(mpc)
    if not uses:
        return np.zeros(0)
    d = mpc.data
    V = np.asarray(d["vertices"], dtype=float)
    idx = list(range(V.shape[0])) + [0] * (n_slots - V.shape[0])
    parts = [np.asarray(d["theta_hat"], dtype=float).ravel(), V[idx].ravel()]
    if lp_mult:
        parts.append(np.concatenate([np.asarray(d["Hj"][j], dtype=float).ravel()
                                     for j in idx]))
    return np.concatenate(parts)


def tube_mpc_step(mpc: Any) -> QPStep:
    """The tube MPCs of Ch.3: problem P, with ``theta_hat`` and the vertices as parameters.

    The set update of the estimator, the vertex enumeration and the projection of
    ``theta_hat`` stay outside (see :func:`tube_parameters`); so do the multipliers
    ``H^j`` when they are vertex LPs (then parameters too; the affine multiplier of the
    design is evaluated in the generated map). The cost weight is the one in use at the
    export: Algorithm 3.1's online LMI for ``W_{k+1}`` (Lemma 3.2) has no generator and
    is refused. The fallback is the candidate of Theorem 3.1, ``u = K x + v_{j|k-j}``,
    padded with ``v = 0``, unclipped -- as in ``act``.
    """
    from ampc.control.export import ExportError
    from ampc.control.tube.qp import TubeQP

    if mpc.adaptive_cost and getattr(mpc, "terminal_update", "every_step") != "never":
        raise ExportError(
            f"cannot export {mpc.name}: the online cost update W_(k+1) of Lemma 3.2 is an "
            "LMI (SDP) solve; export simplified=True (Remark 3.4) or terminal_update='never'")
    pb = mpc.problem
    uses, lp_mult, n_slots, n_theta, nv = _tube_layout(mpc)
    qp = TubeQP(pb, n_slots, solver=mpc.solver, homothetic=mpc.homothetic)
    qp.set_cost(np.asarray(mpc.data["W"], dtype=float))
    fixed = {k: mpc._initial_data()[k] for k in ("theta_hat", "vertices", "Hj")}

    def load(x: np.ndarray, p: np.ndarray) -> None:
        if uses:
            th = p[:n_theta]
            verts = p[n_theta:n_theta + n_slots * n_theta].reshape(n_slots, n_theta)
            if lp_mult:
                H = p[n_theta + n_slots * n_theta:].reshape(n_slots, nv, nv)
                Hj = [H[j] for j in range(n_slots)]
            else:
                Hj = pb.multipliers(verts)
        else:
            th, verts, Hj = fixed["theta_hat"], fixed["vertices"], fixed["Hj"]
        qp.set_model(th, verts, Hj)
        qp.set_state(x)

    layout: list[tuple[str, int, str]] = []
    if uses:
        layout = [("theta_hat", n_theta, "point estimate, inside the set"),
                  ("vertices", n_slots * n_theta,
                   f"{n_slots} vertex slots of the parameter set, row by row (repeat the "
                   "first vertex into unused slots)")]
        if lp_mult:
            layout.append(("multipliers", n_slots * nv * nv,
                           "H^j of each slot (problem.multipliers), row-major"))
    p_default = tube_parameters(mpc) if uses else np.zeros(0)
    m, n, N = pb.n_u, pb.n_x, pb.N
    K = np.asarray(pb.K, dtype=float)
    W = np.asarray(mpc.data["W"], dtype=float)
    return QPStep(
        qp=qp.qp, load=load, n_x=n, n_u=m, n_p=int(p_default.size), p_default=p_default,
        parameter_layout=tuple(layout), input_index=qp.iv + np.arange(m), input_gain=K,
        plan_index=(qp.iv + np.arange(N * m)).reshape(N, m), terminal_gain=K,
        u_lower=np.full(m, -np.inf), u_upper=np.full(m, np.inf), cost_state=W[:n, :n],
        residual_tol=float(qp.qp.residual_tol), name=mpc.name, plan_pads_zero=True,
        notes=("Problem P of Sec. 3.4.4; u = K x + v_0. The set update, vertex enumeration",
               "and projection of theta_hat are the caller's (Python: TubeMPC._take_estimate)."),
    )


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
