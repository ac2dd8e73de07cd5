"""Parametric NLP on CasADi, built once, solved with named parameters.

``min_w f(w, p)  s.t.  lbw <= w <= ubw,  lbg <= g(w, p) <= ubg``: the form of every
nonlinear MPC of the thesis (the nominal problem (2.12), the Ch.4/Ch.5 tube problems, the
robustness-constraint problem (6.16)). The solver object is created once; each solve
takes the parameter values by name. Two exact methods:

* ``"ipopt"`` -- interior point (the reference);
* ``"sqp"`` -- CasADi ``sqpmethod`` with exact Hessian (eigen-clipped when indefinite) and
  the structure-exploiting active-set QP solver ``qrqp``: converges to the same KKT point
  in a few warm-started iterations on small MPC problems (the Ch.6 benchmark path).

``jit=True`` compiles the NLP's functions to C (CasADi ``jit`` through the system
compiler, ``-O2``) when a compiler is found; otherwise, or if compilation fails, the
problem is built without it and this is logged once. A result counts as optimal only
when the method converged *and* the largest bound/constraint violation, recomputed here
from ``w`` and ``g``, is at most ``feas_tol``.
"""

from __future__ import annotations

import logging
import re
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ampc.control.base import SolveStatus

__all__ = ["NLP_SOLVERS", "BufferedFunction", "NLPResult", "ParametricNLP", "jit_available"]

log = logging.getLogger(__name__)

NLP_SOLVERS = ("ipopt", "sqp")
"""The NLP solvers of :class:`ParametricNLP`: IPOPT, or CasADi SQP with ``qrqp``."""

_STOPPED_EARLY = {"Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded",
                  "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded"}
_JIT_WARNED: list[bool] = []


def jit_available() -> bool:
    """True when a C compiler CasADi's ``shell`` JIT can call is on the PATH."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


def default_options(solver: str, tol: float = 1e-8, max_iter: int = 500) -> dict[str, Any]:
    """Quiet, tight defaults for ``ipopt`` or ``sqp`` (``qrqp`` QPs, exact Hessian)."""
    # calc_lam_p: the parameters' multipliers are never used, and cost a Jacobian per solve
    if solver == "ipopt":
        return {"print_time": False, "calc_lam_p": False, "ipopt.print_level": 0,
                "ipopt.sb": "yes", "ipopt.tol": tol, "ipopt.max_iter": max_iter}
    return {
        "print_time": False, "calc_lam_p": False, "print_header": False,
        "print_iteration": False,
        "print_status": False, "qpsol": "qrqp",
        "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                          "error_on_fail": False},
        "convexify_strategy": "eigen-clip", "max_iter": max_iter, "tol_pr": tol,
        "tol_du": tol, "min_step_size": 1e-14, "error_on_fail": False,
    }


@dataclass(frozen=True)
class NLPResult:
    """One solve of a :class:`ParametricNLP`.

    Attributes
    ----------
    w, lam_w, lam_g
        Primal solution and multipliers of the bounds and of ``g``.
    f
        Objective at ``w``.
    g
        Constraint values at ``w``.
    status
        :class:`~ampc.control.base.SolveStatus`: ``OPTIMAL`` (converged and
        ``max_violation <= feas_tol``), ``SUBOPTIMAL`` (stopped early at a point within
        ``feas_tol``) or ``FAILED``.
    solver_status
        The method's own return status (or the exception text).
    iterations
        Iterations of the method.
    max_violation
        ``max(lbw - w, w - ubw, lbg - g, g - ubg, 0)``.
    solve_time
        Seconds in the solve call.
    """

    w: np.ndarray
    lam_w: np.ndarray
    lam_g: np.ndarray
    f: float
    g: np.ndarray
    status: str
    solver_status: str
    iterations: int
    max_violation: float
    solve_time: float

    @property
    def ok(self) -> bool:
        """True when the result is optimal (and feasible to tolerance)."""
        return self.status == SolveStatus.OPTIMAL


def _casadi_name(name: str) -> str:
    """``name`` as a CasADi Function name (a letter first, letters, digits, single ``_``):
    controller labels are free text (``"ST-AMPC (adaptive)"``)."""
    text = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9]", "_", str(name))).strip("_")
    return text if text[:1].isalpha() else f"nlp_{text}".rstrip("_")


def _bounds(name: str, v: Any, n: int, fill: float) -> np.ndarray:
    a = np.full(n, fill) if v is None else np.asarray(v, dtype=float).ravel()
    if a.size == 1 and n != 1:
        a = np.full(n, float(a[0]))
    if a.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got {a.shape}")
    if np.any(np.isnan(a)):
        raise ValueError(f"{name} contains NaN")
    return a


class ParametricNLP:
    """A CasADi NLP with named parameters, built once (see the module docstring).

    Parameters
    ----------
    w
        Decision variables: a CasADi SX/MX column.
    f
        Scalar objective.
    g
        Constraint column (may be empty).
    parameters
        ``name -> symbol`` (columns, or matrices read column-major); stacked in this order.
    lbw, ubw, lbg, ubg
        Bounds (``+-inf`` allowed; default unbounded / ``g == 0``... see below): ``lbw``,
        ``ubw`` default ``-inf``/``+inf``; ``lbg``, ``ubg`` default ``0`` (equalities).
    solver
        ``"ipopt"`` or ``"sqp"``.
    jit
        Compile the NLP's functions to C when a compiler is present.
    expand
        Expand an MX graph to SX before building (faster evaluation); an MX graph that
        cannot be expanded is built as it is.
    options
        ``nlpsol`` options merged over :func:`default_options` (``"ipopt."``-prefixed for
        IPOPT; a key without the prefix that IPOPT knows is prefixed).
    warm_options
        Options for a second solver over the same problem, used when the solve is warm
        started (``lam_w0``/``lam_g0`` given): IPOPT's warm-start settings are fixed at
        creation, and a cold first solve needs the default barrier start.
    feas_tol
        Largest bound/constraint violation of a result reported optimal.
    name
        Name of the CasADi solver.
    """

    # Set by set_bounds (from __init__ on), always full float vectors.
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray

    def __init__(
        self, w: Any, f: Any, g: Any, parameters: Mapping[str, Any], *, lbw: Any = None,
        ubw: Any = None, lbg: Any = None, ubg: Any = None, solver: str = "ipopt",
        jit: bool = False, expand: bool = True, options: dict[str, Any] | None = None,
        warm_options: dict[str, Any] | None = None, feas_tol: float = 1e-6,
        name: str = "nlp",
    ) -> None:
        if solver not in NLP_SOLVERS:
            raise ValueError(f"solver must be one of {NLP_SOLVERS}, got {solver!r}")
        if not (np.isfinite(feas_tol) and feas_tol > 0):
            raise ValueError(f"feas_tol must be positive, got {feas_tol!r}")
        if not isinstance(parameters, Mapping):
            raise TypeError("parameters must be a dict name -> casadi symbol")
        self.name, self.solver, self.feas_tol = name, solver, float(feas_tol)
        g = ca.vertcat(g) if g is not None else ca.SX(0, 1)
        self.n_w, self.n_g = int(w.numel()), int(g.numel())
        self._p_slices: dict[str, tuple[slice, tuple[int, int]]] = {}
        off, syms = 0, []
        for pname, sym in parameters.items():
            if not isinstance(pname, str) or not pname.isidentifier():
                raise ValueError(f"parameter name must be an identifier, got {pname!r}")
            k = int(sym.numel())
            self._p_slices[pname] = (slice(off, off + k), (int(sym.size1()), int(sym.size2())))
            syms.append(ca.vec(sym))
            off += k
        self.n_p = off
        p = ca.vertcat(*syms) if syms else ca.SX(0, 1)
        self.set_bounds(lbw=_bounds("lbw", lbw, self.n_w, -np.inf),
                        ubw=_bounds("ubw", ubw, self.n_w, np.inf),
                        lbg=_bounds("lbg", lbg, self.n_g, 0.0),
                        ubg=_bounds("ubg", ubg, self.n_g, 0.0))
        self._problem = {"x": w, "f": f, "g": g, "p": p}
        opts = self._merge(default_options(solver), options)
        self.jit = bool(jit) and self._jit_usable()
        fname = _casadi_name(name)
        self._solver = BufferedFunction(self._build(f"{fname}_{solver}", opts, expand))
        self._warm = (BufferedFunction(self._build(f"{fname}_{solver}_warm",
                                                   self._merge(opts, warm_options), expand))
                      if warm_options else self._solver)
        self.last: NLPResult | None = None

    # -- construction -------------------------------------------------------------------
    def _merge(self, base: dict[str, Any], extra: dict[str, Any] | None) -> dict[str, Any]:
        out = dict(base)
        for key, val in (extra or {}).items():
            if self.solver == "ipopt" and "." not in key and key not in (
                    "print_time", "expand", "jit", "compiler", "jit_options", "record_time",
                    "error_on_fail", "calc_lam_p", "calc_lam_x", "bound_consistency"):
                key = f"ipopt.{key}"
            out[key] = val
        return out

    @staticmethod
    def _jit_usable() -> bool:
        if jit_available():
            return True
        if not _JIT_WARNED:
            log.warning("jit=True but no C compiler on PATH: building without JIT")
            _JIT_WARNED.append(True)
        return False

    def _build(self, name: str, opts: dict[str, Any], expand: bool) -> ca.Function:
        plugin = "ipopt" if self.solver == "ipopt" else "sqpmethod"
        opts = dict(opts)
        if self.jit:
            opts.update({"jit": True, "compiler": "shell",
                         "jit_options": {"flags": ["-O2"], "verbose": False}})
        is_mx = isinstance(self._problem["x"], ca.MX)
        if expand and is_mx:
            opts["expand"] = True
        try:
            return ca.nlpsol(name, plugin, self._problem, opts)
        except RuntimeError as err:
            if self.jit:
                if not _JIT_WARNED:
                    log.warning("JIT compilation failed (%s): building without JIT", err)
                    _JIT_WARNED.append(True)
                self.jit = False
                return self._build(name, {k: v for k, v in opts.items()
                                          if k not in ("jit", "compiler", "jit_options")},
                                   expand)
            if opts.get("expand"):
                log.info("%s: MX graph not expandable (%s); building it as MX", name, err)
                return ca.nlpsol(name, plugin, self._problem,
                                 {k: v for k, v in opts.items() if k != "expand"})
            raise

    # -- data ---------------------------------------------------------------------------
    @property
    def parameters(self) -> tuple[str, ...]:
        """Names of the parameters, in stacking order."""
        return tuple(self._p_slices)

    def set_bounds(self, *, lbw: Any = None, ubw: Any = None, lbg: Any = None,
                   ubg: Any = None) -> None:
        """Replace any of the bounds (full vectors); ``lb <= ub`` is checked."""
        cur = {k: getattr(self, k, None) for k in ("lbw", "ubw", "lbg", "ubg")}
        new: dict[str, Any] = dict(cur)
        for key, v, n in (("lbw", lbw, self.n_w), ("ubw", ubw, self.n_w),
                          ("lbg", lbg, self.n_g), ("ubg", ubg, self.n_g)):
            if v is not None:
                new[key] = _bounds(key, v, n, 0.0)
        for lo, hi in (("lbw", "ubw"), ("lbg", "ubg")):
            if new[lo] is not None and new[hi] is not None and np.any(new[lo] > new[hi]):
                bad = np.flatnonzero(new[lo] > new[hi])[:5]
                raise ValueError(f"{self.name}: {lo} > {hi} at {bad}")
        for key, v in new.items():
            setattr(self, key, v)

    def stack_parameters(self, params: Mapping[str, Any]) -> np.ndarray:
        """The parameter vector from ``name -> value`` (every declared name, finite)."""
        missing = [k for k in self._p_slices if k not in params]
        unknown = [k for k in params if k not in self._p_slices]
        if unknown:
            raise KeyError(f"{self.name}: unknown parameter(s) {unknown} "
                           f"(declared: {list(self._p_slices)})")
        if missing:
            raise KeyError(f"{self.name}: missing parameter(s) {missing}")
        out = np.empty(self.n_p)
        for k, (sl, shape) in self._p_slices.items():
            v = np.asarray(params[k], dtype=float)
            if v.size != sl.stop - sl.start:
                raise ValueError(f"parameter {k!r} must have shape {shape}, got {v.shape}")
            if not np.all(np.isfinite(v)):
                raise ValueError(f"parameter {k!r} contains non-finite values")
            # matrices are stacked column-major, as casadi's vec does
            out[sl] = v.reshape(-1, order="F") if v.ndim == 2 and v.shape == shape else v.ravel()
        return out

    def violation(self, w: np.ndarray, g: np.ndarray) -> float:
        """``max(lbw - w, w - ubw, lbg - g, g - ubg, 0)`` (``inf`` if not finite)."""
        with np.errstate(invalid="ignore"):  # inf - inf: nan, reported as inf below
            v = float(np.concatenate((self.lbw - w, w - self.ubw, self.lbg - g,
                                      g - self.ubg)).max(initial=0.0))
        return v if np.isfinite(v) and np.all(np.isfinite(w)) else float("inf")

    # -- solve --------------------------------------------------------------------------
    def solve(self, params: Mapping[str, Any] | np.ndarray, w0: Any = None,
              lam_w0: Any = None, lam_g0: Any = None) -> NLPResult:
        """Solve with the given parameters (a dict by name, or the stacked vector).

        ``w0`` is the primal start (default: zeros); with ``lam_w0``/``lam_g0`` the solve
        is warm started (and uses the ``warm_options`` solver when there is one).
        """
        if isinstance(params, Mapping):
            p = self.stack_parameters(params)
        else:
            p = np.asarray(params, dtype=float).ravel()
            if p.shape != (self.n_p,):
                raise ValueError(f"parameter vector must have {self.n_p} entries")
        warm = lam_w0 is not None or lam_g0 is not None
        fun = self._warm if warm else self._solver
        t0 = time.perf_counter()
        try:
            ret, out_d = fun(p=p, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg,
                             x0=0.0 if w0 is None else w0,
                             lam_x0=0.0 if lam_w0 is None else lam_w0,
                             lam_g0=0.0 if lam_g0 is None else lam_g0)
            stats = fun.stats()
            raw = str(stats.get("return_status", ""))
            converged = bool(stats.get("success", False)) and ret == 0
            iters = int(stats.get("iter_count", -1))
            out = (out_d["x"], out_d["lam_x"], out_d["lam_g"], float(out_d["f"][0]),
                   out_d["g"])
        except RuntimeError as err:  # evaluation errors (NaN in a function, ...)
            raw, converged, iters = f"exception: {err}", False, -1
            nan_w, nan_g = np.full(self.n_w, np.nan), np.full(self.n_g, np.nan)
            out = (nan_w, nan_w.copy(), nan_g, float("nan"), nan_g.copy())
        elapsed = time.perf_counter() - t0
        viol = self.violation(out[0], out[4])
        if converged and raw not in _STOPPED_EARLY and viol <= self.feas_tol:
            status = SolveStatus.OPTIMAL
        elif (converged or raw in _STOPPED_EARLY) and viol <= self.feas_tol:
            status = SolveStatus.SUBOPTIMAL
        else:
            status = SolveStatus.FAILED
        self.last = NLPResult(*out, status=status, solver_status=raw, iterations=iters,
                              max_violation=viol, solve_time=elapsed)
        return self.last


class BufferedFunction:
    """A ``casadi.Function`` evaluated in place on numpy buffers.

    Calling a CasADi function from Python converts every numpy argument to a ``DM`` and
    every result back, which on a small MPC problem costs more than the solve itself;
    :meth:`casadi.Function.buffer` evaluates on preallocated memory instead. Inputs are
    given by name (every input must be given: the buffers keep old values), results are
    returned as fresh arrays (the buffers are reused by the next call).
    """

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self._buf, self._eval = f.buffer()
        self._in = {f.name_in(i): np.zeros(f.nnz_in(i)) for i in range(f.n_in())}
        self._out = {f.name_out(i): np.zeros(f.nnz_out(i)) for i in range(f.n_out())}
        # casadi's stub wants a separate byte size, which the binding takes from the buffer
        # itself (a third argument raises); ndarray is a Buffer to mypy only from 3.12 on.
        for i, a in enumerate(self._in.values()):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, r in enumerate(self._out.values()):
            self._buf.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]

    def __call__(self, **inputs: Any) -> tuple[int, dict[str, np.ndarray]]:
        """``(return code, results by name)``; ``inputs``: arrays (ravelled) or scalars."""
        if inputs.keys() != self._in.keys():
            raise KeyError(f"{self.f.name()}: inputs {sorted(self._in)} needed, "
                           f"got {sorted(inputs)}")
        for name, v in inputs.items():
            self._in[name][:] = np.ravel(v) if np.ndim(v) else v
        self._eval()
        return int(self._buf.ret()), {k: r.copy() for k, r in self._out.items()}

    def stats(self) -> dict[str, Any]:
        """The solver statistics of the last evaluation."""
        return self._buf.stats()
