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

__all__ = ["almpc_parameters", "almpc_step", "linear_mpc_step", "nonlinear_mpc_step",
           "tube_mpc_step", "tube_parameters"]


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
    if pb.terminal_set == "rpi":
        # OSQP's embedded ADMM (no polishing) does not reach the residual check on the
        # larger QP of the RPI terminal tube: on the Sec. 3.5 example the first solve was
        # still unconverged after 20000 iterations, so every step would fall back.
        raise ExportError(
            f"cannot export {mpc.name}: the RPI terminal tube (terminal_set='rpi') is not "
            "supported by the generated QP solver; build the TubeMPCProblem with "
            "terminal_set='level' for export")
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
    import casadi as ca

    from ampc.control.export.nlp import NLPStep, shift_index
    from ampc.control.ocp.nlp import default_options

    nlp = mpc.nlp
    n_x, n_u, N, n_m = mpc.n_x, mpc.n_u, mpc.N, mpc.n_p
    layout = []
    if n_m:
        layout.append(("p_model", n_m, "prediction-model parameter (estimate theta_hat)"))
    layout += [("x_ref", (N + 1) * n_x, f"reference states x_ref[0..{N}], row by row"),
               ("u_ref", N * n_u, f"reference inputs u_ref[0..{N - 1}], row by row")]
    n_p = n_m + (N + 1) * n_x + N * n_u
    p_default = np.concatenate([mpc.v_nominal, np.zeros((N + 1) * n_x + N * n_u)])
    # the terminal law of act: u = u_ref_0 + K (x - x_ref_0), p = [x0, p_model, x_ref, u_ref]
    xs, ps = ca.SX.sym("x", n_x), ca.SX.sym("p", n_x + n_p)
    xr0 = ps[n_x + n_m:n_x + n_m + n_x]
    ur0 = ps[n_x + n_m + (N + 1) * n_x:n_x + n_m + (N + 1) * n_x + n_u]
    law = ur0 + (ca.mtimes(ca.DM(mpc.K), xs - xr0) if mpc.K is not None else 0)
    n_w, n_g = nlp.n_w, nlp.n_g
    fb = mpc._fallback
    return NLPStep(
        problem=dict(nlp._problem), lbw=nlp.lbw.copy(), ubw=nlp.ubw.copy(),
        lbg=nlp.lbg.copy(), ubg=nlp.ubg.copy(), n_x=n_x, n_u=n_u, n_p=n_p,
        options=default_options("sqp", mpc.tol, mpc.max_iter), feas_tol=mpc.feas_tol,
        terminal=ca.Function("terminal", [xs, ps], [law]), cost=None,
        input_offset=n_x * (N + 1), n_plan=N, clip_plan=False,
        shift_w=shift_index(tuple(mpc._w_sizes), n_w),
        shift_lam_w=shift_index(tuple(mpc._w_sizes), n_w),
        shift_lam_g=shift_index(tuple(mpc._g_sizes), n_g), state_in_w=0,
        rollout=(mpc.F, None if mpc.K is None else np.asarray(mpc.K, dtype=float), n_m),
        slack=None, u_lower=fb.u_lower.copy(), u_upper=fb.u_upper.copy(),
        python_solver=nlp.solver, p_default=p_default, parameter_layout=tuple(layout),
        name=mpc.name,
        notes=("Problem (2.12), multiple shooting: w = [x_0..x_N, u_0..u_{N-1}].",),
    )


def almpc_parameters(mpc: Any, k: int, estimate: Any = None) -> np.ndarray:
    """The runtime parameters of an exported ALMPC/RMPC at instant ``k``.

    ``[eta_s (T+1, 3), u_s (T, 2), r_hat, b (T+1)]`` -- the reference window, the model
    parameter and the radii (6.15) with ``alpha(k)`` of (6.14), as ``act`` computes them
    from the estimate (for RMPC: ``r0_bar`` and ``alpha = 1/xi_alpha``).
    """
    c = mpc.config
    r_hat, _, alpha = mpc.model_parameters(estimate)
    bounds = alpha * c.epsilon * mpc._bound_shape / c.T
    eta_s, u_s = mpc.reference.window(int(k), c.T, c.dt)
    return mpc.nlp.stack(np.zeros(3), eta_s, u_s, r_hat, bounds)[3:]


def almpc_step(mpc: Any) -> NLPStep:
    """:class:`~ampc.control.ALMPC` / :class:`~ampc.control.RMPC`: the NLP (6.16).

    Parameters ``[eta_s, u_s, r_hat, b]`` (:func:`almpc_parameters`); the input is
    clipped onto ``U``; the fallback's terminal law is (6.13) around the reference. The
    Python controller's second solve with IPOPT after a failed SQP solve is not exported:
    the generated step applies the declared fallback at once.
    """
    import casadi as ca

    from ampc.control.export.nlp import NLPStep, shift_index
    from ampc.control.ocp.nlp import default_options
    from ampc.models.agv import position_error, terminal_control_law

    c = mpc.config
    T = c.T
    rc = mpc.nlp
    nlp = rc._solver
    n_w, n_g = rc.n_w, rc.n_g
    n_p = (T + 1) * 3 + 2 * T + 1 + (T + 1)
    es, ps = ca.SX.sym("eta", 3), ca.SX.sym("p", 3 + n_p)
    eta_s0 = ps[3:6]
    u_s0 = ps[3 + 3 * (T + 1):3 + 3 * (T + 1) + 2]
    r_hat = ps[3 + 3 * (T + 1) + 2 * T]
    law = terminal_control_law(position_error(es, eta_s0), eta_s0[2] - es[2], u_s0, r_hat,
                               c.K)
    wv, pv = nlp._problem["x"], nlp._problem["p"]
    J = rc._predict.f(wv, pv)[2 * T + T + 1]  # J_T at the clipped inputs (predict's layout)
    u_max = np.array([c.v_max, c.omega_max])
    layout = (("eta_s", 3 * (T + 1), f"reference poses eta_s[0..{T}], row by row"),
              ("u_s", 2 * T, f"reference inputs u_s[0..{T - 1}], row by row"),
              ("r_hat", 1, "model parameter (ALMPC: the estimate; RMPC: r0_bar)"),
              ("b", T + 1, "robustness radii b_0..b_T of (6.15)"))
    p_default = _almpc_default(mpc)
    return NLPStep(
        problem=dict(nlp._problem), lbw=rc._lbx.copy(), ubw=rc._ubx_soft.copy(),
        lbg=nlp.lbg.copy(), ubg=nlp.ubg.copy(), n_x=3, n_u=2, n_p=n_p,
        options=default_options("sqp", c.tol, max_iter=100), feas_tol=c.feas_tol,
        terminal=ca.Function("terminal", [es, ps], [law]),
        cost=ca.Function("cost", [wv, pv], [J]), input_offset=0, n_plan=T, clip_plan=True,
        shift_w=shift_index(((T, 2), (T + 1, 1)), n_w), shift_lam_w=np.arange(n_w),
        shift_lam_g=np.arange(n_g), state_in_w=-1, rollout=None,
        slack=(2 * T, T + 1, float(c.slack_tol)), u_lower=-u_max, u_upper=u_max,
        python_solver=rc.solver_name, p_default=p_default, parameter_layout=layout,
        name=mpc.name,
        notes=("Problem (6.16) with soft robustness constraints: w = [u_0..u_{T-1}, s_0..s_T].",
               "A failed SQP solve applies the fallback (the Python controller first retries",
               "with IPOPT, which has no C generator)."),
    )


def _almpc_default(mpc: Any) -> np.ndarray:
    """Parameters at ``k = 0`` on the prior (``r0_bar``, ``sigma_check``)."""
    c = mpc.config
    from ampc.control.almpc import _shrinkage

    alpha = (1.0 / c.xi_alpha if not mpc.adaptive
             else _shrinkage(c.sigma_max, c.xi_e, c.xi_alpha, c.sigma_max))
    bounds = alpha * c.epsilon * mpc._bound_shape / c.T
    eta_s, u_s = mpc.reference.window(0, c.T, c.dt)
    return mpc.nlp.stack(np.zeros(3), eta_s, u_s, c.r_nominal, bounds)[3:]
