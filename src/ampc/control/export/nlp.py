"""The NLP path of :mod:`ampc.control.export`: CasADi's generated SQP plus the step.

The controller's :class:`~ampc.control.ocp.ParametricNLP` problem (the same symbolic
``w, f, g, p`` and bounds) is given to CasADi's ``sqpmethod`` with the ``qrqp`` QP solver
-- the one ``nlpsol`` plugin pair whose C code generation is complete (IPOPT has none: a
controller solved with IPOPT is exported as the same NLP solved by SQP) -- and
generated with :class:`casadi.CodeGenerator`, together with the model ``F`` (for the
cold-start roll-out) and the gradient of the Lagrangian (for the convergence check).
The generated code reports no success flag, so the step decides as
:class:`~ampc.control.ocp.ParametricNLP` does, from recomputed quantities: converged
when the largest bound/constraint violation is below ``tol`` and the infinity norm of
the Lagrangian's gradient below ``tol`` (``sqpmethod``'s own test), optimal when
converged and the violation is at most ``feas_tol``, suboptimal when the iteration
limit was reached at a point within ``feas_tol``; else the declared fallback.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ampc.control.export._c import c_array, fallback_c, header_c, makefile, write_text
from ampc.control.ocp.nlp import default_options

__all__ = ["NLPStep", "write_nlp_step"]


@dataclass(frozen=True)
class NLPStep:
    """What the generated step of a :class:`~ampc.control.NonlinearMPC` needs.

    Attributes
    ----------
    problem
        CasADi ``{"x": w, "f": f, "g": g, "p": p}`` of the controller's NLP; ``p`` is
        ``[x0, p_model, x_ref, u_ref]``, the first ``n_x`` the measured state.
    lbw, ubw, lbg, ubg
        Bounds.
    model
        ``F(x, u, p_model) -> x+`` (the prediction model, for the cold-start roll-out).
    n_x, n_u, n_p, N, n_model
        Sizes (``n_p`` the runtime parameters: model parameter and reference window).
    w_sizes, g_sizes
        Stage blocks of ``w`` and ``g`` for the warm-start shift (:func:`shift_stages`).
    terminal_gain
        ``K`` of the terminal law ``u = u_ref_0 + K (x - x_ref_0)`` (``None``: ``u_ref_0``).
    u_lower, u_upper
        The input box of the fallback.
    tol, max_iter, feas_tol
        SQP tolerance (``tol_pr = tol_du``), iteration limit, accepted violation.
    python_solver
        The Python controller's NLP solver (``"ipopt"`` or ``"sqp"``).
    """

    problem: dict[str, Any]
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    model: ca.Function
    n_x: int
    n_u: int
    n_p: int
    N: int
    n_model: int
    w_sizes: tuple[tuple[int, int], ...]
    g_sizes: tuple[tuple[int, int], ...]
    terminal_gain: np.ndarray | None
    u_lower: np.ndarray
    u_upper: np.ndarray
    tol: float
    max_iter: int
    feas_tol: float
    python_solver: str
    p_default: np.ndarray
    parameter_layout: tuple[tuple[str, int, str], ...]
    name: str
    notes: tuple[str, ...] = field(default_factory=tuple)


def _shift_index(sizes: tuple[tuple[int, int], ...], n: int) -> np.ndarray:
    from ampc.control.ocp.solve_policy import _shift_index as idx

    return np.asarray(idx(sizes, n))


def _patch_iterations(code: str) -> tuple[str, bool]:
    """Expose sqpmethod's iteration counter (the generated code keeps it local)."""
    pat = re.compile(r"\n(\s*)casadi_copy\(d_nlp\.z, (\d+), d_nlp\.x\);")
    hits = pat.findall(code)
    if len(hits) != 1 or "iter_count" not in code:
        return code, False
    code = pat.sub(lambda m: f"\n{m.group(1)}ampc_sqp_iterations = iter_count;"
                   f"\n{m.group(1)}casadi_copy(d_nlp.z, {m.group(2)}, d_nlp.x);", code)
    marker = "/* Add prefix to internal symbols */"
    decl = "casadi_int ampc_sqp_iterations = -1;\n"
    code = code.replace(marker, decl + marker, 1) if marker in code else decl + code
    return code, True


def write_nlp_step(step: NLPStep, path: Path) -> dict[str, Any]:
    """Write the C sources of ``step`` into the (new, empty) folder ``path``."""
    opts = default_options("sqp", step.tol, step.max_iter)
    opts["qpsol_options"] = dict(opts["qpsol_options"])
    prob = step.problem
    if isinstance(prob["x"], ca.MX):
        opts["expand"] = True
    solver = ca.nlpsol("ampc_solver", "sqpmethod", prob, opts)
    w, p, g, f = prob["x"], prob["p"], prob["g"], prob["f"]
    lam_w = type(w).sym("lam_w", w.numel())
    lam_g = type(w).sym("lam_g", g.numel())
    grad = ca.gradient(f + ca.dot(lam_g, g), w) + lam_w
    kkt = ca.Function("ampc_lagrangian_gradient", [w, p, lam_w, lam_g], [grad])
    if isinstance(w, ca.MX):
        kkt = kkt.expand()
    xs, us = ca.SX.sym("x", step.n_x), ca.SX.sym("u", step.n_u)
    ps = ca.SX.sym("p", step.n_model)
    out = step.model(xs, us, ps) if step.n_model else step.model(xs, us)
    model = ca.Function("ampc_model", [xs, us, ps], [out])
    cg = ca.CodeGenerator("ampc_solver.c", {"with_header": True})
    for fun in (solver, kkt, model):
        cg.add(fun)
    cg.generate(f"{path}{os.sep}")
    code, counted = _patch_iterations((path / "ampc_solver.c").read_text(encoding="utf-8"))
    write_text(path / "ampc_solver.c", code)

    n_w, n_g = int(w.numel()), int(g.numel())
    nX = step.n_x * (step.N + 1)
    defines = {
        "AMPC_N_X": step.n_x, "AMPC_N_U": step.n_u, "AMPC_N_P": step.n_p,
        "AMPC_N_MODEL": step.n_model, "AMPC_N_W": n_w, "AMPC_N_G": n_g,
        "AMPC_N_NLP_P": step.n_x + step.n_p, "AMPC_N_PLAN": step.N, "AMPC_N_STAGES": step.N,
        "AMPC_U_OFFSET": nX, "AMPC_HAS_TERMINAL_LAW": 1,
        "AMPC_HAS_GAIN": int(step.terminal_gain is not None),
        "AMPC_MAX_ITER": step.max_iter, "AMPC_COUNTS_ITERATIONS": int(counted),
    }
    K = (np.zeros((step.n_u, step.n_x)) if step.terminal_gain is None
         else np.asarray(step.terminal_gain, dtype=float))
    data = [
        "/* Fixed problem data of the exported controller (generated by ampc). */\n",
        '#include "ampc_data.h"\n\n',
        c_array("ampc_p_default", step.p_default, "double"),
        c_array("ampc_lbw", step.lbw, "double"), c_array("ampc_ubw", step.ubw, "double"),
        c_array("ampc_lbg", step.lbg, "double"), c_array("ampc_ubg", step.ubg, "double"),
        c_array("ampc_terminal_gain", K.ravel(), "double"),
        c_array("ampc_input_gain", np.zeros(step.n_u * step.n_x), "double"),
        c_array("ampc_u_lower", np.maximum(step.u_lower, -1e30), "double"),
        c_array("ampc_u_upper", np.minimum(step.u_upper, 1e30), "double"),
        c_array("ampc_shift_w", _shift_index(step.w_sizes, n_w), "int"),
        c_array("ampc_shift_g", _shift_index(step.g_sizes, n_g), "int"),
    ]
    lines = ["/* Sizes and fixed data of the exported controller (generated by ampc). */",
             "#ifndef AMPC_DATA_H", "#define AMPC_DATA_H", ""]
    lines += [f"#define {k} {int(v)}" for k, v in defines.items()]
    lines += ["#define AMPC_TOL " + repr(float(step.tol)),
              "#define AMPC_FEAS_TOL " + repr(float(step.feas_tol)), ""]
    lines += [f"extern const double {n}[];" for n in (
        "ampc_p_default", "ampc_lbw", "ampc_ubw", "ampc_lbg", "ampc_ubg",
        "ampc_terminal_gain", "ampc_input_gain", "ampc_u_lower", "ampc_u_upper")]
    lines += ["extern const int ampc_shift_w[];", "extern const int ampc_shift_g[];",
              "", "#endif", ""]
    write_text(path / "ampc_data.h", "\n".join(lines))
    write_text(path / "ampc_data.c", "".join(data))
    write_text(path / "ampc_step.c", _STEP_C.replace("@FALLBACK@", fallback_c()))
    notes = list(step.notes)
    if step.python_solver != "sqp":
        notes.append(f"The Python controller solves with {step.python_solver}; this step "
                     "solves the same NLP with SQP (sqpmethod + qrqp).")
    if not counted:
        notes.append("info_out->iterations is -1: this CasADi version's generated SQP "
                     "does not expose its iteration count.")
    write_text(path / "ampc.h", header_c(
        step.name, "CasADi sqpmethod + qrqp (generated)", step.n_x, step.n_u, step.n_p,
        step.parameter_layout, residual=(
            f"a solution counts as optimal when the SQP converged (violation and "
            f"Lagrangian gradient below {step.tol:g}) and the largest bound/constraint "
            f"violation, recomputed from w and g, is at most {step.feas_tol:g}"),
        notes=notes))
    write_text(path / "Makefile", makefile(["ampc_step.c", "ampc_data.c", "ampc_solver.c"],
                                           "-I."))
    return {"solver": "casadi-sqpmethod-qrqp", "python_solver": step.python_solver,
            "tol": step.tol, "max_iter": step.max_iter, "feas_tol": step.feas_tol,
            "n_w": n_w, "n_g": n_g, "iterations_reported": counted}


_STEP_C = r"""/* The online step of the exported controller (generated by ampc): warm start, the
 * generated SQP solve, the convergence and feasibility checks and the declared fallback.
 * No heap allocation: the CasADi work vectors below are static. */
#include <math.h>
#include <string.h>

#include "ampc.h"
#include "ampc_data.h"
#include "ampc_solver.h"

#if AMPC_COUNTS_ITERATIONS
extern casadi_int ampc_sqp_iterations;
#endif

static const casadi_real *s_arg[ampc_solver_SZ_ARG];
static casadi_real *s_res[ampc_solver_SZ_RES];
static casadi_int s_iw[ampc_solver_SZ_IW > 0 ? ampc_solver_SZ_IW : 1];
static casadi_real s_w[ampc_solver_SZ_W > 0 ? ampc_solver_SZ_W : 1];
static const casadi_real *k_arg[ampc_lagrangian_gradient_SZ_ARG];
static casadi_real *k_res[ampc_lagrangian_gradient_SZ_RES];
static casadi_int k_iw[ampc_lagrangian_gradient_SZ_IW > 0 ? ampc_lagrangian_gradient_SZ_IW : 1];
static casadi_real k_w[ampc_lagrangian_gradient_SZ_W > 0 ? ampc_lagrangian_gradient_SZ_W : 1];
static const casadi_real *m_arg[ampc_model_SZ_ARG];
static casadi_real *m_res[ampc_model_SZ_RES];
static casadi_int m_iw[ampc_model_SZ_IW > 0 ? ampc_model_SZ_IW : 1];
static casadi_real m_w[ampc_model_SZ_W > 0 ? ampc_model_SZ_W : 1];

static double nlp_p[AMPC_N_NLP_P];
static double w0[AMPC_N_W], lam_w0[AMPC_N_W], lam_g0[AMPC_N_G > 0 ? AMPC_N_G : 1];
static double w_out[AMPC_N_W], lam_w_out[AMPC_N_W], g_out[AMPC_N_G > 0 ? AMPC_N_G : 1],
    lam_g_out[AMPC_N_G > 0 ? AMPC_N_G : 1], f_out, grad[AMPC_N_W];
static double prev_w[AMPC_N_W], prev_lam_w[AMPC_N_W], prev_lam_g[AMPC_N_G > 0 ? AMPC_N_G : 1];
static int have_prev = 0;
static double plan[AMPC_N_PLAN * AMPC_N_U];
static int have_plan = 0;
static int plan_age = 0;

@FALLBACK@

void ampc_reset(void) {
  have_prev = 0;
  have_plan = 0;
  plan_age = 0;
}

static double violation(void) {
  int i;
  double v = 0.0;
  for (i = 0; i < AMPC_N_W; ++i) {
    if (!isfinite(w_out[i])) return INFINITY;
    if (ampc_lbw[i] > -1e30 && ampc_lbw[i] - w_out[i] > v) v = ampc_lbw[i] - w_out[i];
    if (ampc_ubw[i] < 1e30 && w_out[i] - ampc_ubw[i] > v) v = w_out[i] - ampc_ubw[i];
  }
  for (i = 0; i < AMPC_N_G; ++i) {
    if (!isfinite(g_out[i])) return INFINITY;
    if (ampc_lbg[i] > -1e30 && ampc_lbg[i] - g_out[i] > v) v = ampc_lbg[i] - g_out[i];
    if (ampc_ubg[i] < 1e30 && g_out[i] - ampc_ubg[i] > v) v = g_out[i] - ampc_ubg[i];
  }
  return v;
}

/* Cold start: the model rolled forward under the terminal law around the reference
 * (NonlinearMPC._initial_guess). */
static void initial_guess(const double *x, const double *pm, const double *xr,
                          const double *ur) {
  int k, i, j, stop = 0;
  double *X = w0, *U = w0 + AMPC_U_OFFSET;
  for (i = 0; i < AMPC_N_X; ++i) X[i] = x[i];
  for (k = 0; k < AMPC_N_STAGES; ++k) {
    double big = 0.0;
    if (stop) {
      for (i = 0; i < AMPC_N_X; ++i) X[(k + 1) * AMPC_N_X + i] = X[k * AMPC_N_X + i];
      for (i = 0; i < AMPC_N_U; ++i) U[k * AMPC_N_U + i] = 0.0;
      continue;
    }
    for (i = 0; i < AMPC_N_U; ++i) {
      double s = ur[k * AMPC_N_U + i];
      for (j = 0; j < AMPC_N_X && AMPC_HAS_GAIN; ++j)
        s += ampc_terminal_gain[i * AMPC_N_X + j] *
             (X[k * AMPC_N_X + j] - xr[k * AMPC_N_X + j]);
      U[k * AMPC_N_U + i] = clip(s, i);
    }
    m_arg[0] = X + k * AMPC_N_X;
    m_arg[1] = U + k * AMPC_N_U;
    m_arg[2] = pm;
    m_res[0] = X + (k + 1) * AMPC_N_X;
    ampc_model(m_arg, m_res, m_iw, m_w, 0);
    for (i = 0; i < AMPC_N_X; ++i) {
      double v = X[(k + 1) * AMPC_N_X + i];
      if (!isfinite(v)) big = INFINITY;
      else if (fabs(v) > big) big = fabs(v);
    }
    if (big > 1e6) { /* diverging roll-out: hold the last finite state */
      int l;
      for (l = k + 1; l <= AMPC_N_STAGES; ++l)
        for (i = 0; i < AMPC_N_X; ++i) X[l * AMPC_N_X + i] = X[k * AMPC_N_X + i];
      stop = 1;
    }
  }
}

int ampc_step(const double *state, const double *parameters, double *input_out,
              ampc_info *info_out) {
  int i, j, iters, converged, stopped_early;
  double viol, du;
  const double *pm, *xr, *ur;
  ampc_info info;
  if (state == 0 || input_out == 0) return AMPC_ERROR_ARGUMENT;
  for (i = 0; i < AMPC_N_X; ++i) {
    if (!isfinite(state[i])) return AMPC_ERROR_ARGUMENT;
    nlp_p[i] = state[i];
  }
  for (i = 0; i < AMPC_N_P; ++i) {
    double v = parameters ? parameters[i] : ampc_p_default[i];
    if (!isfinite(v)) return AMPC_ERROR_ARGUMENT;
    nlp_p[AMPC_N_X + i] = v;
  }
  pm = nlp_p + AMPC_N_X;
  xr = pm + AMPC_N_MODEL;
  ur = xr + (AMPC_N_STAGES + 1) * AMPC_N_X;
  for (i = 0; i < AMPC_N_U; ++i) { /* the terminal law u = u_ref_0 + K (x - x_ref_0) */
    double s = ur[i];
    for (j = 0; j < AMPC_N_X && AMPC_HAS_GAIN; ++j)
      s -= ampc_terminal_gain[i * AMPC_N_X + j] * xr[j];
    terminal_offset[i] = s;
  }
  if (!have_prev) {
    initial_guess(state, pm, xr, ur);
    memset(lam_w0, 0, sizeof lam_w0);
    memset(lam_g0, 0, sizeof lam_g0);
  } else { /* the previous solution shifted by one stage, from the measured state */
    for (i = 0; i < AMPC_N_W; ++i) {
      w0[i] = prev_w[ampc_shift_w[i]];
      lam_w0[i] = prev_lam_w[ampc_shift_w[i]];
    }
    for (i = 0; i < AMPC_N_G; ++i) lam_g0[i] = prev_lam_g[ampc_shift_g[i]];
    for (i = 0; i < AMPC_N_X; ++i) w0[i] = state[i];
  }
  s_arg[0] = w0; s_arg[1] = nlp_p; s_arg[2] = ampc_lbw; s_arg[3] = ampc_ubw;
  s_arg[4] = ampc_lbg; s_arg[5] = ampc_ubg; s_arg[6] = lam_w0; s_arg[7] = lam_g0;
  s_res[0] = w_out; s_res[1] = &f_out; s_res[2] = g_out; s_res[3] = lam_w_out;
  s_res[4] = lam_g_out; s_res[5] = 0;
#if AMPC_COUNTS_ITERATIONS
  ampc_sqp_iterations = -1;
#endif
  memset(&info, 0, sizeof info);
  info.solver_status = ampc_solver(s_arg, s_res, s_iw, s_w, 0);
#if AMPC_COUNTS_ITERATIONS
  iters = (int)ampc_sqp_iterations;
#else
  iters = -1;
#endif
  viol = violation();
  k_arg[0] = w_out; k_arg[1] = nlp_p; k_arg[2] = lam_w_out; k_arg[3] = lam_g_out;
  k_res[0] = grad;
  ampc_lagrangian_gradient(k_arg, k_res, k_iw, k_w, 0);
  du = 0.0;
  for (i = 0; i < AMPC_N_W; ++i) {
    if (!isfinite(grad[i])) du = INFINITY;
    else if (fabs(grad[i]) > du) du = fabs(grad[i]);
  }
  converged = info.solver_status == 0 && viol < AMPC_TOL && du < AMPC_TOL;
  stopped_early = info.solver_status == 0 && !converged && iters >= AMPC_MAX_ITER;
  info.iterations = iters;
  info.primal_residual = viol;
  if (converged && viol <= AMPC_FEAS_TOL) info.status = AMPC_OPTIMAL;
  else if (stopped_early && viol <= AMPC_FEAS_TOL) info.status = AMPC_SUBOPTIMAL;
  else info.status = AMPC_FALLBACK;

  if (info.status != AMPC_FALLBACK) {
    memcpy(prev_w, w_out, sizeof prev_w);
    memcpy(prev_lam_w, lam_w_out, sizeof prev_lam_w);
    memcpy(prev_lam_g, lam_g_out, sizeof prev_lam_g);
    have_prev = 1;
    for (j = 0; j < AMPC_N_PLAN * AMPC_N_U; ++j) plan[j] = w_out[AMPC_U_OFFSET + j];
    have_plan = 1;
    plan_age = 0;
    for (i = 0; i < AMPC_N_U; ++i) input_out[i] = w_out[AMPC_U_OFFSET + i];
    info.cost = f_out;
    info.fallback = AMPC_FALLBACK_NONE;
  } else {
    have_prev = 0; /* the duals of a failed solve are no warm start */
    info.cost = NAN;
    info.fallback = ampc_fallback_input(state, input_out);
  }
  if (info_out) *info_out = info;
  return 0;
}
"""
