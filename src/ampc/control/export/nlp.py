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
from ampc.control.ocp import shift_stages

__all__ = ["NLPStep", "shift_index", "write_nlp_step"]


@dataclass(frozen=True)
class NLPStep:
    """What the generated step of an NLP controller needs.

    Attributes
    ----------
    problem
        CasADi ``{"x": w, "f": f, "g": g, "p": p}`` of the controller's NLP; ``p`` is
        ``[state, parameters]``: its first ``n_x`` entries the measured state.
    lbw, ubw, lbg, ubg
        Bounds.
    n_x, n_u, n_p
        State, input and runtime-parameter sizes.
    options
        ``sqpmethod`` options (``tol_pr``/``tol_du`` and ``max_iter`` are the step's
        convergence test and iteration limit).
    feas_tol
        Largest violation of a result reported optimal.
    terminal
        ``(x, p) -> u``, the terminal law of the fallback (``None``: the zero input).
    cost
        ``(w, p) -> J``, the reported cost (``None``: the objective ``f``).
    input_offset, n_plan, clip_plan
        The plan is ``w[input_offset + j n_u + i]``, ``j < n_plan`` (clipped to the input
        box when ``clip_plan``); its first row is applied.
    shift_w, shift_lam_w, shift_lam_g
        Gather indices of the warm start from the previous solution.
    state_in_w
        Offset in ``w`` overwritten by the measured state after the shift (``-1``: none).
    rollout
        ``(F(x, u, p_model), K, n_model)``: cold start by rolling ``F`` out under the
        terminal law around the reference (NonlinearMPC); ``None``: ``w0 = 0``.
    slack
        ``(offset, size, tol)`` of exact-penalty slacks in ``w`` (``slack_active``), or
        ``None``.
    u_lower, u_upper
        The input box.
    python_solver
        The Python controller's NLP solver.
    """

    problem: dict[str, Any]
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    n_x: int
    n_u: int
    n_p: int
    options: dict[str, Any]
    feas_tol: float
    terminal: ca.Function | None
    cost: ca.Function | None
    input_offset: int
    n_plan: int
    clip_plan: bool
    shift_w: np.ndarray
    shift_lam_w: np.ndarray
    shift_lam_g: np.ndarray
    state_in_w: int
    rollout: tuple[ca.Function, np.ndarray | None, int] | None
    slack: tuple[int, int, float] | None
    u_lower: np.ndarray
    u_upper: np.ndarray
    python_solver: str
    p_default: np.ndarray
    parameter_layout: tuple[tuple[str, int, str], ...]
    name: str
    notes: tuple[str, ...] = field(default_factory=tuple)


def shift_index(sizes: tuple[tuple[int, int], ...] | None, n: int) -> np.ndarray:
    """Gather index of :func:`~ampc.control.ocp.shift_stages` (``None``: no shift)."""
    if sizes is None:
        return np.arange(n)
    idx = shift_stages(np.arange(n, dtype=float), sizes)
    return np.rint(idx).astype(int)


def _patch_iterations(code: str) -> tuple[str, bool]:
    """Expose sqpmethod's iteration counter (the generated code keeps it local): every
    generated solver writes its count of the last call into ``ampc_sqp_iterations``."""
    pat = re.compile(r"\n(\s*)casadi_copy\(d_nlp\.z, (\d+), d_nlp\.x\);")
    hits = pat.findall(code)
    if not hits or "iter_count" not in code:
        return code, False
    code = pat.sub(lambda m: f"\n{m.group(1)}ampc_sqp_iterations = iter_count;"
                   f"\n{m.group(1)}casadi_copy(d_nlp.z, {m.group(2)}, d_nlp.x);", code)
    marker = "/* Add prefix to internal symbols */"
    decl = "casadi_int ampc_sqp_iterations = -1;\n"
    code = code.replace(marker, decl + marker, 1) if marker in code else decl + code
    return code, True


def _sx_function(name: str, fun: ca.Function, sizes: list[int]) -> ca.Function:
    args = [ca.SX.sym(f"a{i}", n) for i, n in enumerate(sizes)]
    return ca.Function(name, args, [fun(*args)])


def write_nlp_step(step: NLPStep, path: Path) -> dict[str, Any]:
    """Write the C sources of ``step`` into the (new, empty) folder ``path``."""
    opts = dict(step.options)
    prob = step.problem
    if isinstance(prob["x"], ca.MX):
        opts["expand"] = True
    solver = ca.nlpsol("ampc_solver", "sqpmethod", prob, opts)
    w, p, g, f = prob["x"], prob["p"], prob["g"], prob["f"]
    n_w, n_g, n_nlp_p = int(w.numel()), int(g.numel()), int(p.numel())
    lam_w = type(w).sym("lam_w", n_w)
    lam_g = type(w).sym("lam_g", n_g)
    grad = ca.gradient(f + ca.dot(lam_g, g), w) + lam_w
    funs = [solver, ca.Function("ampc_lagrangian_gradient", [w, p, lam_w, lam_g], [grad])]
    cost = step.cost if step.cost is not None else ca.Function("c", [w, p], [f])
    funs.append(ca.Function("ampc_cost", [w, p], [cost(w, p)]))
    if step.terminal is not None:
        funs.append(_sx_function("ampc_terminal", step.terminal, [step.n_x, n_nlp_p]))
    if step.rollout is not None:
        F, _, n_m = step.rollout
        xs, us, ps = (ca.SX.sym(k, n) for k, n in (("x", step.n_x), ("u", step.n_u),
                                                     ("p", n_m)))
        funs.append(ca.Function("ampc_model", [xs, us, ps],
                                [F(xs, us, ps) if n_m else F(xs, us)]))
    if isinstance(w, ca.MX):
        funs = [funs[0], *(fn.expand() for fn in funs[1:])]
    cg = ca.CodeGenerator("ampc_solver.c", {"with_header": True})
    for fun in funs:
        cg.add(fun)
    cg.generate(f"{path}{os.sep}")
    code, counted = _patch_iterations((path / "ampc_solver.c").read_text(encoding="utf-8"))
    write_text(path / "ampc_solver.c", code)

    tol = float(opts.get("tol_pr", 1e-8))
    max_iter = int(opts.get("max_iter", 1000))
    slack = step.slack or (0, 0, 0.0)
    gain = step.rollout[1] if step.rollout is not None else None
    defines = {
        "AMPC_N_X": step.n_x, "AMPC_N_U": step.n_u, "AMPC_N_P": step.n_p,
        "AMPC_N_W": n_w, "AMPC_N_G": n_g, "AMPC_N_NLP_P": n_nlp_p,
        "AMPC_N_PLAN": step.n_plan, "AMPC_U_OFFSET": step.input_offset,
        "AMPC_CLIP_PLAN": int(step.clip_plan), "AMPC_STATE_IN_W": step.state_in_w,
        "AMPC_HAS_TERMINAL_LAW": int(step.terminal is not None),
        "AMPC_COLD_ROLLOUT": int(step.rollout is not None),
        "AMPC_N_MODEL": step.rollout[2] if step.rollout is not None else 0,
        "AMPC_N_STAGES": step.n_plan, "AMPC_HAS_GAIN": int(gain is not None),
        "AMPC_SLACK_OFFSET": slack[0], "AMPC_N_SLACK": slack[1],
        "AMPC_MAX_ITER": max_iter, "AMPC_COUNTS_ITERATIONS": int(counted),
    }
    zeros_ux = np.zeros(step.n_u * step.n_x)
    data = [
        "/* Fixed problem data of the exported controller (generated by ampc). */\n",
        '#include "ampc_data.h"\n\n',
        c_array("ampc_p_default", step.p_default, "double"),
        c_array("ampc_lbw", step.lbw, "double"), c_array("ampc_ubw", step.ubw, "double"),
        c_array("ampc_lbg", step.lbg, "double"), c_array("ampc_ubg", step.ubg, "double"),
        c_array("ampc_terminal_gain", zeros_ux, "double"),
        c_array("ampc_rollout_gain", zeros_ux if gain is None else
                np.asarray(gain, dtype=float).ravel(), "double"),
        c_array("ampc_input_gain", zeros_ux, "double"),
        c_array("ampc_u_lower", np.maximum(step.u_lower, -1e30), "double"),
        c_array("ampc_u_upper", np.minimum(step.u_upper, 1e30), "double"),
        c_array("ampc_shift_w", step.shift_w, "int"),
        c_array("ampc_shift_lam_w", step.shift_lam_w, "int"),
        c_array("ampc_shift_lam_g", step.shift_lam_g, "int"),
    ]
    lines = ["/* Sizes and fixed data of the exported controller (generated by ampc). */",
             "#ifndef AMPC_DATA_H", "#define AMPC_DATA_H", ""]
    lines += [f"#define {k} {int(v)}" for k, v in defines.items()]
    lines += ["#define AMPC_TOL " + repr(tol),
              "#define AMPC_FEAS_TOL " + repr(float(step.feas_tol)),
              "#define AMPC_SLACK_TOL " + repr(float(slack[2])), ""]
    lines += [f"extern const double {n}[];" for n in (
        "ampc_p_default", "ampc_lbw", "ampc_ubw", "ampc_lbg", "ampc_ubg",
        "ampc_terminal_gain", "ampc_rollout_gain", "ampc_input_gain", "ampc_u_lower",
        "ampc_u_upper")]
    lines += [f"extern const int {n}[];" for n in ("ampc_shift_w", "ampc_shift_lam_w",
                                                    "ampc_shift_lam_g")]
    lines += ["", "#endif", ""]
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
            f"Lagrangian gradient below {tol:g}) and the largest bound/constraint "
            f"violation, recomputed from w and g, is at most {step.feas_tol:g}"),
        notes=notes))
    write_text(path / "Makefile", makefile(["ampc_step.c", "ampc_data.c", "ampc_solver.c"],
                                           "-I."))
    return {"solver": "casadi-sqpmethod-qrqp", "python_solver": step.python_solver,
            "tol": tol, "max_iter": max_iter, "feas_tol": step.feas_tol,
            "n_w": n_w, "n_g": n_g, "iterations_reported": counted}


#: What every generated NLP step file opens with: the headers, the SQP iteration counter
#: and ``AMPC_WORK(f)``, the static CasADi work vectors of a generated function ``f``.
C_STEP_PREAMBLE = r"""#include <math.h>
#include <string.h>

#include "ampc.h"
#include "ampc_data.h"
#include "ampc_solver.h"

#if AMPC_COUNTS_ITERATIONS
extern casadi_int ampc_sqp_iterations;
#endif

#define AMPC_WORK(f)                                         \
  static const casadi_real *f##_arg[f##_SZ_ARG];             \
  static casadi_real *f##_res[f##_SZ_RES];                   \
  static casadi_int f##_iw[f##_SZ_IW > 0 ? f##_SZ_IW : 1];   \
  static casadi_real f##_w[f##_SZ_W > 0 ? f##_SZ_W : 1];
"""


_STEP_C = r"""/* The online step of the exported controller (generated by ampc): warm start, the
 * generated SQP solve, the convergence and feasibility checks and the declared fallback.
 * No heap allocation: the CasADi work vectors below are static. */
""" + C_STEP_PREAMBLE + r"""
AMPC_WORK(ampc_solver)
AMPC_WORK(ampc_lagrangian_gradient)
AMPC_WORK(ampc_cost)
#if AMPC_HAS_TERMINAL_LAW
AMPC_WORK(ampc_terminal)
#endif
#if AMPC_COLD_ROLLOUT
AMPC_WORK(ampc_model)
#endif

#define NG1 (AMPC_N_G > 0 ? AMPC_N_G : 1)
static double nlp_p[AMPC_N_NLP_P];
static double w0[AMPC_N_W], lam_w0[AMPC_N_W], lam_g0[NG1];
static double w_out[AMPC_N_W], lam_w_out[AMPC_N_W], g_out[NG1], lam_g_out[NG1], f_out,
    grad[AMPC_N_W], cost_out;
static double prev_w[AMPC_N_W], prev_lam_w[AMPC_N_W], prev_lam_g[NG1];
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

#if AMPC_COLD_ROLLOUT
/* Cold start: the model rolled forward under the terminal law around the reference
 * (NonlinearMPC._initial_guess); p = [x0, p_model, x_ref, u_ref]. */
static void initial_guess(const double *x) {
  int k, i, j, stop = 0;
  const double *pm = nlp_p + AMPC_N_X;
  const double *xr = pm + AMPC_N_MODEL;
  const double *ur = xr + (AMPC_N_STAGES + 1) * AMPC_N_X;
  double *X = w0, *U = w0 + AMPC_U_OFFSET;
  memset(w0, 0, sizeof w0);
  for (i = 0; i < AMPC_N_X; ++i) X[i] = x[i];
  for (k = 0; k < AMPC_N_STAGES; ++k) {
    double big = 0.0;
    if (stop) break;
    for (i = 0; i < AMPC_N_U; ++i) {
      double s = ur[k * AMPC_N_U + i];
      for (j = 0; j < AMPC_N_X && AMPC_HAS_GAIN; ++j)
        s += ampc_rollout_gain[i * AMPC_N_X + j] *
             (X[k * AMPC_N_X + j] - xr[k * AMPC_N_X + j]);
      U[k * AMPC_N_U + i] = clip(s, i);
    }
    ampc_model_arg[0] = X + k * AMPC_N_X;
    ampc_model_arg[1] = U + k * AMPC_N_U;
    ampc_model_arg[2] = pm;
    ampc_model_res[0] = X + (k + 1) * AMPC_N_X;
    ampc_model(ampc_model_arg, ampc_model_res, ampc_model_iw, ampc_model_w, 0);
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
#endif

int ampc_step(const double *state, const double *parameters, double *input_out,
              ampc_info *info_out) {
  int i, j, iters, converged, stopped_early;
  double viol, du;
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
#if AMPC_HAS_TERMINAL_LAW
  ampc_terminal_arg[0] = state;
  ampc_terminal_arg[1] = nlp_p;
  ampc_terminal_res[0] = terminal_offset; /* the fallback's terminal law at this state */
  ampc_terminal(ampc_terminal_arg, ampc_terminal_res, ampc_terminal_iw, ampc_terminal_w, 0);
#endif
  if (!have_prev) {
#if AMPC_COLD_ROLLOUT
    initial_guess(state);
#else
    memset(w0, 0, sizeof w0);
#endif
    memset(lam_w0, 0, sizeof lam_w0);
    memset(lam_g0, 0, sizeof lam_g0);
  } else { /* the previous solution shifted by one stage */
    for (i = 0; i < AMPC_N_W; ++i) {
      w0[i] = prev_w[ampc_shift_w[i]];
      lam_w0[i] = prev_lam_w[ampc_shift_lam_w[i]];
    }
    for (i = 0; i < AMPC_N_G; ++i) lam_g0[i] = prev_lam_g[ampc_shift_lam_g[i]];
#if AMPC_STATE_IN_W >= 0
    for (i = 0; i < AMPC_N_X; ++i) w0[AMPC_STATE_IN_W + i] = state[i];
#endif
  }
  ampc_solver_arg[0] = w0; ampc_solver_arg[1] = nlp_p;
  ampc_solver_arg[2] = ampc_lbw; ampc_solver_arg[3] = ampc_ubw;
  ampc_solver_arg[4] = ampc_lbg; ampc_solver_arg[5] = ampc_ubg;
  ampc_solver_arg[6] = lam_w0; ampc_solver_arg[7] = lam_g0;
  ampc_solver_res[0] = w_out; ampc_solver_res[1] = &f_out; ampc_solver_res[2] = g_out;
  ampc_solver_res[3] = lam_w_out; ampc_solver_res[4] = lam_g_out; ampc_solver_res[5] = 0;
#if AMPC_COUNTS_ITERATIONS
  ampc_sqp_iterations = -1;
#endif
  memset(&info, 0, sizeof info);
  info.solver_status = ampc_solver(ampc_solver_arg, ampc_solver_res, ampc_solver_iw,
                                   ampc_solver_w, 0);
#if AMPC_COUNTS_ITERATIONS
  iters = (int)ampc_sqp_iterations;
#else
  iters = -1;
#endif
  viol = violation();
  ampc_lagrangian_gradient_arg[0] = w_out; ampc_lagrangian_gradient_arg[1] = nlp_p;
  ampc_lagrangian_gradient_arg[2] = lam_w_out; ampc_lagrangian_gradient_arg[3] = lam_g_out;
  ampc_lagrangian_gradient_res[0] = grad;
  ampc_lagrangian_gradient(ampc_lagrangian_gradient_arg, ampc_lagrangian_gradient_res,
                           ampc_lagrangian_gradient_iw, ampc_lagrangian_gradient_w, 0);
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
    for (j = 0; j < AMPC_N_PLAN; ++j)
      for (i = 0; i < AMPC_N_U; ++i) {
        double v = w_out[AMPC_U_OFFSET + j * AMPC_N_U + i];
        plan[j * AMPC_N_U + i] = AMPC_CLIP_PLAN ? clip(v, i) : v;
      }
    have_plan = 1;
    plan_age = 0;
    for (i = 0; i < AMPC_N_U; ++i) input_out[i] = plan[i];
    ampc_cost_arg[0] = w_out; ampc_cost_arg[1] = nlp_p;
    ampc_cost_res[0] = &cost_out;
    ampc_cost(ampc_cost_arg, ampc_cost_res, ampc_cost_iw, ampc_cost_w, 0);
    info.cost = cost_out;
    for (i = 0; i < AMPC_N_SLACK; ++i)
      if (w_out[AMPC_SLACK_OFFSET + i] > AMPC_SLACK_TOL) info.slack_active = 1;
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
