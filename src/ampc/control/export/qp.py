"""The QP path of :mod:`ampc.control.export`: OSQP's embedded C plus the generated step.

A controller whose online work is one :class:`~ampc.control.ocp.ParametricQP` is
described by a :class:`QPStep`: the QP, a loader writing the data of the step at
``(x, p)`` into it (``x`` the measured state, ``p`` the runtime parameters), and how the
applied input and the fallback are read off a solution. The map ``(x, p) -> (q, l, u,
A, P)`` is affine for every exported controller; :func:`affine_map` recovers it by
evaluating the loader at the origin and the unit vectors and *checks* it at random
points (a loader that is not affine is refused). The generated C evaluates that map
(sparse matrices in ``ampc_data.c``), updates OSQP's embedded workspace in place (no
allocation: OSQP's embedded modes have no ``malloc``), solves, recomputes the primal
residual ``max(l - Az, Az - u, 0)`` from the unscaled data exactly as
:class:`~ampc.control.ocp.ParametricQP` does, and applies the controller's declared
fallback when the solve is not usable.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from ampc.control.export._c import c_array, fallback_c, header_c, makefile, write_text
from ampc.control.ocp import ParametricQP

__all__ = ["QPStep", "affine_map", "write_qp_step"]

#: OSQP's infinity (``OSQP_INFTY`` of the double-precision build)
OSQP_INFTY = 1e30

#: ADMM settings of the generated solver (no polishing in OSQP's embedded modes, so the
#: tolerances are tighter than the Python backends' to meet the same residual check).
#: ``max_iter`` bounds the worst case of a step: a warm-started solve of the exported
#: problems takes tens to hundreds of iterations, a cold one up to thousands (RMPC2's
#: first solve: ~7400), and an infeasible one may run to the limit (OSQP's infeasibility
#: test does not fire on every problem); lower it through ``settings`` for a hard
#: real-time bound -- an unconverged solve then fails the check and the fallback is applied.
EXPORT_OSQP_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-9, "eps_rel": 1e-9, "eps_prim_inf": 1e-7, "eps_dual_inf": 1e-7,
    "max_iter": 20000, "polishing": False, "adaptive_rho": True,
    "adaptive_rho_interval": 25, "check_termination": 5, "warm_starting": True,
    "scaling": 10,
}


@dataclass(frozen=True)
class QPStep:
    """What the generated step of a QP controller needs to know.

    Attributes
    ----------
    qp
        The controller's QP (its sparsity pattern is the generated solver's).
    load
        ``(x, p) -> None``: writes the step's data at state ``x`` and parameters ``p``.
    n_x, n_u, n_p
        State, input and runtime-parameter sizes.
    p_default
        Parameters used when the C caller passes ``NULL``.
    parameter_layout
        ``(name, size, description)`` of the blocks of ``p``, in order.
    input_index, input_gain
        Applied input ``u = input_gain x + z[input_index]``.
    plan_index
        ``(N, n_u)`` positions of the stored plan in ``z``; the fallback at the ``j``-th
        consecutive failure applies ``input_gain x + plan[j]`` while ``j < N``.
    terminal_gain
        ``K`` of the terminal law ``u = K x`` once the plan is used up (``None``: zero).
    u_lower, u_upper
        Box every fallback input is clipped to (``+-inf``: no clipping).
    cost_state
        ``C`` of the reported cost ``objective + x'Cx``.
    residual_tol
        Largest primal residual of a solution reported optimal.
    name
        The controller's name (in the header).
    notes
        Lines added to the header's documentation.
    plan_pads_zero
        Keep applying the shifted plan, padded with zeros, once it is used up (the tube
        MPCs' candidate of Theorem 3.1) instead of switching to the terminal law.
    """

    qp: ParametricQP
    load: Callable[[np.ndarray, np.ndarray], None]
    n_x: int
    n_u: int
    n_p: int
    p_default: np.ndarray
    parameter_layout: tuple[tuple[str, int, str], ...]
    input_index: np.ndarray
    input_gain: np.ndarray
    plan_index: np.ndarray
    terminal_gain: np.ndarray | None
    u_lower: np.ndarray
    u_upper: np.ndarray
    cost_state: np.ndarray
    residual_tol: float
    name: str
    notes: tuple[str, ...] = field(default_factory=tuple)
    plan_pads_zero: bool = False


@dataclass(frozen=True)
class AffineMap:
    """``data(theta) = base + M theta`` for each data block of the QP."""

    base: dict[str, np.ndarray]
    maps: dict[str, sp.csr_matrix]


_BLOCKS = ("q", "l", "u", "Ax", "Px")


def _data(qp: ParametricQP) -> dict[str, np.ndarray]:
    return {"q": qp.q.copy(), "l": qp.l.copy(), "u": qp.u.copy(), "Ax": qp.A.data.copy(),
            "Px": qp.P.data.copy()}


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` with equal infinities giving 0 (a bound that stays infinite)."""
    with np.errstate(invalid="ignore"):
        d = a - b
    same_inf = np.isinf(a) & np.isinf(b) & (np.sign(a) == np.sign(b))
    d[same_inf] = 0.0
    return d


def affine_map(step: QPStep, *, seed: int = 0) -> AffineMap:
    """The affine map ``(x, p) -> QP data`` of ``step.load``, checked at random points.

    Raises
    ------
    ValueError
        The loader is not affine in ``(x, p)`` (a bound switching between finite and
        infinite, or data depending non-linearly on the parameters).
    """
    n_th = step.n_x + step.n_p

    def at(theta: np.ndarray) -> dict[str, np.ndarray]:
        step.load(theta[:step.n_x], theta[step.n_x:])
        return _data(step.qp)

    zero = np.zeros(n_th)
    base = at(zero)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in _BLOCKS}
    for i in range(n_th):
        e = np.zeros(n_th)
        e[i] = 1.0
        d = at(e)
        for k in _BLOCKS:
            col = _diff(d[k], base[k])
            if not np.all(np.isfinite(col)):
                raise ValueError(f"{step.name}: QP data block {k} switches between finite "
                                 "and infinite with the parameters (not an affine map)")
            cols[k].append(col)
    maps = {k: sp.csr_matrix(np.column_stack(cols[k]) if n_th else
                             np.zeros((base[k].size, 0))) for k in _BLOCKS}
    for M in maps.values():
        M.eliminate_zeros()
    rng = np.random.default_rng(seed)
    for _ in range(3):
        theta = rng.uniform(-1.0, 1.0, n_th) * 0.5
        theta[step.n_x:] += step.p_default
        d = at(theta)
        for k in _BLOCKS:
            pred = base[k] + maps[k] @ theta
            err = _diff(d[k], pred)
            scale = 1.0 + np.abs(np.where(np.isfinite(pred), pred, 0.0))
            if not np.all(np.abs(err) <= 1e-9 * scale):
                raise ValueError(f"{step.name}: QP data block {k} is not affine in "
                                 "(state, parameters); it cannot be generated as a map")
    step.load(zero[:step.n_x], np.asarray(step.p_default, dtype=float))
    return AffineMap(base, maps)


def _csr_c(name: str, M: sp.csr_matrix) -> str:
    M = sp.csr_matrix(M)
    return "".join([
        c_array(f"{name}_ptr", M.indptr, "int"),
        c_array(f"{name}_idx", M.indices, "int"),
        c_array(f"{name}_val", M.data, "double"),
    ])


def _clip_inf(v: np.ndarray) -> np.ndarray:
    return np.clip(v, -OSQP_INFTY, OSQP_INFTY)


def write_qp_step(step: QPStep, path: Path, settings: dict[str, Any] | None = None
                  ) -> dict[str, Any]:
    """Write the C sources of ``step`` into the (new, empty) folder ``path``.

    ``settings`` override :data:`EXPORT_OSQP_SETTINGS` (OSQP setting names).
    """
    import osqp

    osqp_settings = {**EXPORT_OSQP_SETTINGS, **(settings or {})}

    amap = affine_map(step)
    qp = step.qp
    p0 = np.asarray(step.p_default, dtype=float)
    step.load(np.zeros(step.n_x), p0)
    matrices = bool(amap.maps["Ax"].nnz or amap.maps["Px"].nnz)
    # matrices that depend on the parameters only are refactored only when they change
    mat_cols = np.concatenate([amap.maps["Ax"].indices, amap.maps["Px"].indices])
    matrices_on_state = bool(np.any(mat_cols < step.n_x))
    solver = osqp.OSQP()
    solver.setup(qp.P, qp.q, qp.A, _clip_inf(qp.l), _clip_inf(qp.u), verbose=False,
                 **osqp_settings)
    osqp_dir = path / "osqp"
    solver.codegen(str(osqp_dir), parameters="matrices" if matrices else "vectors",
                   prefix="ampc_", extension_name=None, force_rewrite=True)
    for leftover in ("emosqp.c", "Makefile"):  # OSQP's demo program and its own build
        (osqp_dir / leftover).unlink(missing_ok=True)

    N = int(step.plan_index.shape[0])
    data = [
        "/* Fixed problem data of the exported controller (generated by ampc). */\n",
        '#include "ampc_data.h"\n\n',
        c_array("ampc_p_default", p0, "double"),
        c_array("ampc_input_index", step.input_index, "int"),
        c_array("ampc_input_gain", step.input_gain.ravel(), "double"),
        c_array("ampc_plan_index", step.plan_index.ravel(), "int"),
        c_array("ampc_terminal_gain", (np.zeros((step.n_u, step.n_x))
                                       if step.terminal_gain is None
                                       else step.terminal_gain).ravel(), "double"),
        c_array("ampc_u_lower", np.maximum(step.u_lower, -OSQP_INFTY), "double"),
        c_array("ampc_u_upper", np.minimum(step.u_upper, OSQP_INFTY), "double"),
        c_array("ampc_cost_state", step.cost_state.ravel(), "double"),
        c_array("ampc_A_colptr", qp.A.indptr, "int"),
        c_array("ampc_A_rowidx", qp.A.indices, "int"),
        c_array("ampc_P_colptr", qp.P.indptr, "int"),
        c_array("ampc_P_rowidx", qp.P.indices, "int"),
    ]
    for k in _BLOCKS:
        base = _clip_inf(amap.base[k]) if k in ("l", "u") else amap.base[k]
        data.append(c_array(f"ampc_{k}_base", base, "double"))
        data.append(_csr_c(f"ampc_{k}_map", amap.maps[k]))
    defines = {
        "AMPC_N_X": step.n_x, "AMPC_N_U": step.n_u, "AMPC_N_P": step.n_p,
        "AMPC_N_THETA": step.n_x + step.n_p, "AMPC_N_Z": qp.n, "AMPC_N_CON": qp.m,
        "AMPC_NNZ_A": qp.A.nnz, "AMPC_NNZ_P": qp.P.nnz, "AMPC_N_PLAN": N,
        "AMPC_MATRIX_UPDATES": int(matrices),
        "AMPC_MATRIX_ON_STATE": int(matrices_on_state),
        "AMPC_HAS_TERMINAL_LAW": int(step.terminal_gain is not None),
        "AMPC_PLAN_PADS_ZERO": int(step.plan_pads_zero),
    }
    write_text(path / "ampc_data.h", _data_header(defines))
    write_text(path / "ampc_data.c", "".join(data))
    write_text(path / "ampc_step.c", _STEP_C.replace("@RESIDUAL_TOL@",
                                                     repr(float(step.residual_tol)))
               .replace("@FALLBACK@", fallback_c()))
    write_text(path / "ampc.h", header_c(
        step.name, "OSQP (ADMM, embedded)", step.n_x, step.n_u, step.n_p,
        step.parameter_layout, residual=(
            f"a solution counts as optimal when OSQP reports solved and the primal "
            f"residual max(l - Az, Az - u, 0), recomputed from z, is at most "
            f"{step.residual_tol:g}"), notes=step.notes))
    srcs = ["ampc_step.c", "ampc_data.c", "osqp/ampc_workspace.c", "$(wildcard osqp/src/*.c)"]
    write_text(path / "Makefile", makefile(
        srcs, "-I. -Iosqp -Iosqp/inc/public -Iosqp/inc/private"))
    return {"solver": "osqp", "matrix_updates": matrices, "n_z": qp.n, "n_con": qp.m,
            "osqp_settings": osqp_settings}


def _data_header(defines: dict[str, int]) -> str:
    lines = ["/* Sizes and fixed data of the exported controller (generated by ampc). */",
             "#ifndef AMPC_DATA_H", "#define AMPC_DATA_H", ""]
    lines += [f"#define {k} {int(v)}" for k, v in defines.items()]
    lines.append("")
    doubles = ["ampc_p_default", "ampc_input_gain", "ampc_terminal_gain", "ampc_u_lower",
               "ampc_u_upper", "ampc_cost_state"]
    ints = ["ampc_input_index", "ampc_plan_index", "ampc_A_colptr", "ampc_A_rowidx",
            "ampc_P_colptr", "ampc_P_rowidx"]
    for k in _BLOCKS:
        doubles += [f"ampc_{k}_base", f"ampc_{k}_map_val"]
        ints += [f"ampc_{k}_map_ptr", f"ampc_{k}_map_idx"]
    lines += [f"extern const double {n}[];" for n in doubles]
    lines += [f"extern const int {n}[];" for n in ints]
    lines += ["", "#endif", ""]
    return "\n".join(lines)


_STEP_C = r"""/* The online step of the exported controller (generated by ampc): the affine map
 * (state, parameters) -> QP data, OSQP's embedded solve, the residual check and the
 * declared fallback. No heap allocation: every buffer below is static. */
#include <math.h>
#include <string.h>

#include "ampc.h"
#include "ampc_data.h"
#include "osqp.h"
#include "ampc_workspace.h"

#define AMPC_RESIDUAL_TOL @RESIDUAL_TOL@
#define AMPC_INF 1e30

static double theta[AMPC_N_THETA > 0 ? AMPC_N_THETA : 1];
static OSQPFloat q_buf[AMPC_N_Z], l_buf[AMPC_N_CON > 0 ? AMPC_N_CON : 1],
    u_buf[AMPC_N_CON > 0 ? AMPC_N_CON : 1];
static OSQPFloat ax_buf[AMPC_NNZ_A > 0 ? AMPC_NNZ_A : 1], px_buf[AMPC_NNZ_P > 0 ? AMPC_NNZ_P : 1];
static double az_buf[AMPC_N_CON > 0 ? AMPC_N_CON : 1];
static double plan[AMPC_N_PLAN * AMPC_N_U > 0 ? AMPC_N_PLAN * AMPC_N_U : 1];
static int have_plan = 0;
static int plan_age = 0;
static int need_cold_start = 0;
static double last_p[AMPC_N_P > 0 ? AMPC_N_P : 1];
static int have_matrices = 0;

/* out = base + M theta, M in CSR */
static void affine(int rows, const double *base, const int *ptr, const int *idx,
                   const double *val, OSQPFloat *out) {
  int r, k;
  for (r = 0; r < rows; ++r) {
    double s = base[r];
    for (k = ptr[r]; k < ptr[r + 1]; ++k) s += val[k] * theta[idx[k]];
    out[r] = (OSQPFloat)s;
  }
}

void ampc_reset(void) {
  have_plan = 0;
  plan_age = 0;
  have_matrices = 0;
  osqp_cold_start(&ampc_solver);
}

static double primal_residual(const OSQPFloat *z) {
  int j, k, i;
  double res = 0.0;
  for (i = 0; i < AMPC_N_CON; ++i) az_buf[i] = 0.0;
  for (j = 0; j < AMPC_N_Z; ++j) {
    if (!isfinite(z[j])) return INFINITY;
    for (k = ampc_A_colptr[j]; k < ampc_A_colptr[j + 1]; ++k)
      az_buf[ampc_A_rowidx[k]] += ax_buf[k] * z[j];
  }
  for (i = 0; i < AMPC_N_CON; ++i) {
    if (l_buf[i] > -AMPC_INF && l_buf[i] - az_buf[i] > res) res = l_buf[i] - az_buf[i];
    if (u_buf[i] < AMPC_INF && az_buf[i] - u_buf[i] > res) res = az_buf[i] - u_buf[i];
  }
  return res;
}

static double objective(const OSQPFloat *z) {
  int j, k;
  double f = 0.0;
  for (j = 0; j < AMPC_N_Z; ++j) {
    f += q_buf[j] * z[j];
    for (k = ampc_P_colptr[j]; k < ampc_P_colptr[j + 1]; ++k) {
      int i = ampc_P_rowidx[k];
      f += (i == j ? 0.5 : 1.0) * px_buf[k] * z[i] * z[j];
    }
  }
  return f;
}

@FALLBACK@

int ampc_step(const double *state, const double *parameters, double *input_out,
              ampc_info *info_out) {
  int i, j, status, matrices_changed;
  double res;
  const OSQPFloat *z;
  ampc_info info;
  if (state == 0 || input_out == 0) return AMPC_ERROR_ARGUMENT;
  for (i = 0; i < AMPC_N_X; ++i) {
    if (!isfinite(state[i])) return AMPC_ERROR_ARGUMENT;
    theta[i] = state[i];
  }
  for (i = 0; i < AMPC_N_P; ++i) {
    double v = parameters ? parameters[i] : ampc_p_default[i];
    if (!isfinite(v)) return AMPC_ERROR_ARGUMENT;
    theta[AMPC_N_X + i] = v;
  }
  affine(AMPC_N_Z, ampc_q_base, ampc_q_map_ptr, ampc_q_map_idx, ampc_q_map_val, q_buf);
  affine(AMPC_N_CON, ampc_l_base, ampc_l_map_ptr, ampc_l_map_idx, ampc_l_map_val, l_buf);
  affine(AMPC_N_CON, ampc_u_base, ampc_u_map_ptr, ampc_u_map_idx, ampc_u_map_val, u_buf);
  for (i = 0; i < AMPC_N_CON; ++i)
    if (l_buf[i] > u_buf[i]) return AMPC_ERROR_ARGUMENT; /* as ParametricQP: l <= u */
  matrices_changed = !have_matrices || AMPC_MATRIX_ON_STATE;
  for (i = 0; i < AMPC_N_P && !matrices_changed; ++i)
    if (theta[AMPC_N_X + i] != last_p[i]) matrices_changed = 1;
  if (matrices_changed) {
    affine(AMPC_NNZ_A, ampc_Ax_base, ampc_Ax_map_ptr, ampc_Ax_map_idx, ampc_Ax_map_val, ax_buf);
    affine(AMPC_NNZ_P, ampc_Px_base, ampc_Px_map_ptr, ampc_Px_map_idx, ampc_Px_map_val, px_buf);
  }

  memset(&info, 0, sizeof info);
  osqp_update_data_vec(&ampc_solver, q_buf, l_buf, u_buf);
#if AMPC_MATRIX_UPDATES
  if (matrices_changed) /* a new factorisation only when the matrices changed */
    osqp_update_data_mat(&ampc_solver, px_buf, OSQP_NULL, AMPC_NNZ_P, ax_buf, OSQP_NULL,
                         AMPC_NNZ_A);
#endif
  for (i = 0; i < AMPC_N_P; ++i) last_p[i] = theta[AMPC_N_X + i];
  have_matrices = 1;
  if (need_cold_start) { /* the iterates of a failed solve are no warm start */
    osqp_cold_start(&ampc_solver);
    need_cold_start = 0;
  }
  osqp_solve(&ampc_solver);
  status = (int)ampc_solver.info->status_val;
  z = ampc_solver.solution->x;
  res = primal_residual(z);
  info.solver_status = status;
  info.iterations = (int)ampc_solver.info->iter;
  info.primal_residual = res;
  if (status == OSQP_SOLVED && res <= AMPC_RESIDUAL_TOL)
    info.status = AMPC_OPTIMAL;
  else if ((status == OSQP_SOLVED_INACCURATE || status == OSQP_MAX_ITER_REACHED) &&
           res <= AMPC_RESIDUAL_TOL)
    info.status = AMPC_SUBOPTIMAL;
  else
    info.status = AMPC_FALLBACK;

  if (info.status != AMPC_FALLBACK) {
    for (j = 0; j < AMPC_N_PLAN * AMPC_N_U; ++j) plan[j] = z[ampc_plan_index[j]];
    have_plan = 1;
    plan_age = 0;
    for (i = 0; i < AMPC_N_U; ++i) {
      double s = z[ampc_input_index[i]];
      for (j = 0; j < AMPC_N_X; ++j) s += ampc_input_gain[i * AMPC_N_X + j] * state[j];
      input_out[i] = s;
    }
    info.cost = objective(z);
    for (i = 0; i < AMPC_N_X; ++i)
      for (j = 0; j < AMPC_N_X; ++j)
        info.cost += state[i] * ampc_cost_state[i * AMPC_N_X + j] * state[j];
    info.fallback = AMPC_FALLBACK_NONE;
  } else {
    need_cold_start = 1;
    info.cost = NAN;
    info.fallback = ampc_fallback_input(state, input_out);
  }
  if (info_out) *info_out = info;
  return 0;
}
"""
