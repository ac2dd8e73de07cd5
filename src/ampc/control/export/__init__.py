"""Controllers exported to C: the online step as generated, self-contained C sources.

:func:`export_controller` (and :meth:`Controller.export
<ampc.control.base.Controller.export>`) writes, into a new folder:

* ``ampc.h`` -- the one entry point ``ampc_step(state, parameters, input_out,
  info_out)`` (and ``ampc_reset``), documented;
* ``ampc_step.c`` -- the step: the runtime data from ``(state, parameters)``, the solve,
  the Python controller's check of the solution, the declared fallback;
* ``ampc_data.c`` / ``ampc_data.h`` -- the fixed problem data;
* the solver's generated sources (``osqp/`` for a QP, ``ampc_solver.c`` for an NLP);
* ``Makefile`` -- ``libampc.a`` and ``libampc.so``; ``ampc_export.json`` -- the
  manifest (sizes, parameter layout, solver settings) :class:`CompiledStep` reads.

Two paths, both through the generators of libraries ampc already uses:

* QP (:class:`~ampc.control.LinearMPC`, the tube MPCs): OSQP's embedded code generation
  (:mod:`ampc.control.export.qp`);
* NLP (:class:`~ampc.control.NonlinearMPC`, :class:`~ampc.control.ALMPC` /
  :class:`~ampc.control.RMPC`, the SQP fast path of
  :class:`~ampc.control.LipschitzRobustNMPC`): CasADi's code generation of an SQP solver
  (``sqpmethod`` + ``qrqp``) of the same NLP (:mod:`ampc.control.export.nlp`,
  :mod:`ampc.control.export.lipschitz`).

What a controller computes outside its QP/NLP (an estimator's LP-based set update, the
LMI/SDP of a terminal cost, IPOPT itself) is not generated: the step takes its results
as parameters, and a controller whose online step is not one such problem is refused
with an :class:`ExportError` naming what cannot be exported.
"""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ampc.errors import AmpcError

__all__ = ["CompiledStep", "ExportError", "ExportResult", "build", "export_controller"]

MANIFEST = "ampc_export.json"


class ExportError(AmpcError, TypeError):
    """The controller (or a part of its online step) cannot be exported to C."""


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_controller` wrote.

    Attributes
    ----------
    path
        The folder.
    files
        Files written (relative to ``path``).
    manifest
        The content of ``ampc_export.json``.
    source_bytes
        Total size of the C sources and headers.
    """

    path: Path
    files: tuple[str, ...]
    manifest: dict[str, Any]
    source_bytes: int


@dataclass(frozen=True)
class _LipschitzStep:
    """The manifest fields of an exported LipschitzRobustNMPC (no runtime parameter)."""

    controller: Any
    n_x: int
    n_u: int
    name: str
    n_p: int = 0
    parameter_layout: tuple[tuple[str, int, str], ...] = ()
    p_default: tuple[float, ...] = ()


def _plan(controller: Any) -> tuple[str, Any]:
    """``("qp", QPStep)`` or ``("nlp", NLPStep)`` for ``controller``, or ExportError."""
    from ampc.control.almpc import ALMPC
    from ampc.control.lipschitz_nmpc import LipschitzRobustNMPC
    from ampc.control.minmax import SelfTriggeredMinMaxMPC
    from ampc.control.nominal import LinearMPC, NonlinearMPC
    from ampc.control.tube.controllers import TubeMPC

    if isinstance(controller, LinearMPC):
        from ampc.control.export.steps import linear_mpc_step

        return "qp", linear_mpc_step(controller)
    if isinstance(controller, TubeMPC):
        from ampc.control.export.steps import tube_mpc_step

        return "qp", tube_mpc_step(controller)
    if isinstance(controller, NonlinearMPC):
        from ampc.control.export.steps import nonlinear_mpc_step

        return "nlp", nonlinear_mpc_step(controller)
    if isinstance(controller, ALMPC):
        from ampc.control.export.steps import almpc_step

        return "nlp", almpc_step(controller)
    if isinstance(controller, LipschitzRobustNMPC):
        from ampc.control.export.lipschitz import check_exportable

        check_exportable(controller)
        return "lipschitz", _LipschitzStep(controller, controller.n_x, controller.n_u,
                                           controller.name)
    if isinstance(controller, SelfTriggeredMinMaxMPC):
        raise ExportError(
            f"cannot export {controller.name}: the self-triggering scheduler (4.7) chooses "
            "among several scenario min-max NLPs online, and that choice has no C generator")
    raise ExportError(
        f"cannot export {type(controller).__name__}: only controllers whose online step "
        "is one QP or NLP (LinearMPC, NonlinearMPC, the tube MPCs, ALMPC/RMPC, "
        "LipschitzRobustNMPC) can be exported")


def export_controller(controller: Any, path: str | Path, *, overwrite: bool = False,
                      settings: dict[str, Any] | None = None) -> ExportResult:
    """Write the C sources of ``controller``'s online step into the folder ``path``.

    Parameters
    ----------
    controller
        A :class:`~ampc.control.LinearMPC`, :class:`~ampc.control.NonlinearMPC`, tube MPC
        (:class:`~ampc.control.tube.TubeMPC`; not Algorithm 3.1 with its online LMI),
        :class:`~ampc.control.ALMPC` / :class:`~ampc.control.RMPC` or
        :class:`~ampc.control.LipschitzRobustNMPC` (without ``deadline``, ``presolve``
        or an infeasibility certificate).
    path
        A folder that does not exist yet (or is empty); with ``overwrite=True`` an
        existing folder is replaced.
    settings
        QP path only: OSQP settings of the generated solver over
        :data:`~ampc.control.export.qp.EXPORT_OSQP_SETTINGS` (e.g. ``max_iter``, the
        worst-case iteration count of a step).

    Raises
    ------
    ExportError
        The controller cannot be exported (the message names what).
    FileExistsError
        ``path`` exists, is not empty, and ``overwrite`` is false.

    Nothing is left behind on failure: the sources are written to a temporary folder
    next to ``path`` and moved into place at the end.
    """
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise FileExistsError(f"path {str(target)!r} exists and is not a folder")
    if target.is_dir() and any(target.iterdir()) and not overwrite:
        raise FileExistsError(f"path {str(target)!r} is not empty (pass overwrite=True "
                              "to replace it)")
    if settings is not None and not isinstance(settings, dict):
        raise TypeError("settings must be a dict of OSQP settings")
    kind, step = _plan(controller)  # refuses before anything is written
    if settings and kind != "qp":
        raise ValueError(f"settings apply to the QP path only; {type(controller).__name__} "
                         "is exported as an NLP")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        if kind == "qp":
            from ampc.control.export.qp import write_qp_step

            solver_info = write_qp_step(step, tmp, settings)
        elif kind == "lipschitz":
            from ampc.control.export.lipschitz import write_lipschitz_step

            solver_info = write_lipschitz_step(step.controller, tmp)
        else:
            from ampc.control.export.nlp import write_nlp_step

            solver_info = write_nlp_step(step, tmp)
        manifest = {
            "controller": type(controller).__name__, "name": step.name, "kind": kind,
            "n_x": step.n_x, "n_u": step.n_u, "n_p": step.n_p,
            "parameters": [{"name": n, "size": s, "description": d}
                           for n, s, d in step.parameter_layout],
            "p_default": [float(v) for v in step.p_default],
            **solver_info,
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
        if target.exists():
            shutil.rmtree(target)
        tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    files = tuple(sorted(str(p.relative_to(target)) for p in target.rglob("*") if p.is_file()))
    size = sum((target / f).stat().st_size for f in files if f.endswith((".c", ".h")))
    return ExportResult(target, files, manifest, size)


def build(path: str | Path, *, cflags: str = "-O2", timeout: float = 600.0) -> Path:
    """Run the generated Makefile in ``path``; the path of ``libampc.so``.

    Raises
    ------
    RuntimeError
        No ``make``/C compiler on the PATH, or the build failed (its output attached).
    """
    folder = Path(path)
    if shutil.which("make") is None or (shutil.which("cc") is None
                                        and shutil.which("gcc") is None):
        raise RuntimeError("building the exported controller needs make and a C compiler "
                           "(cc or gcc) on the PATH")
    cc = "cc" if shutil.which("cc") else "gcc"
    proc = subprocess.run(["make", "-s", "-j2", f"CC={cc}", f"CFLAGS={cflags}", "all"],
                          cwd=folder, capture_output=True, text=True, timeout=timeout,
                          check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"make failed in {folder}:\n{proc.stdout}\n{proc.stderr}")
    return folder / "libampc.so"


class _Info(ctypes.Structure):
    _fields_ = [("status", ctypes.c_int), ("fallback", ctypes.c_int),
                ("solver_status", ctypes.c_int), ("iterations", ctypes.c_int),
                ("primal_residual", ctypes.c_double), ("cost", ctypes.c_double),
                ("slack_active", ctypes.c_int)]


STATUS_NAMES = {0: "optimal", 1: "suboptimal", 2: "fallback", 3: "no_solve"}
FALLBACK_NAMES = {0: None, 1: "shifted_previous", 2: "terminal_law", 3: "zero_input"}


class CompiledStep:
    """The compiled step of an exported controller, called through ``ctypes``.

    Parameters
    ----------
    folder
        The export folder (with ``ampc_export.json``).
    library
        The shared library to load (default ``folder/libampc.so``).
    """

    def __init__(self, folder: str | Path, library: str | Path | None = None) -> None:
        self.folder = Path(folder)
        self.manifest = json.loads((self.folder / MANIFEST).read_text(encoding="utf-8"))
        self.n_x, self.n_u, self.n_p = (int(self.manifest[k]) for k in ("n_x", "n_u", "n_p"))
        lib = Path(library) if library is not None else self.folder / "libampc.so"
        # RTLD_LOCAL (the default) keeps two loaded exports from sharing symbols
        self.lib = ctypes.CDLL(str(lib.resolve()))
        dbl = ctypes.POINTER(ctypes.c_double)
        self.lib.ampc_step.argtypes = [dbl, dbl, dbl, ctypes.POINTER(_Info)]
        self.lib.ampc_step.restype = ctypes.c_int
        self.lib.ampc_reset.argtypes = []
        self.lib.ampc_reset.restype = None
        self._x = np.zeros(self.n_x)
        self._p = np.zeros(max(self.n_p, 1))
        self._u = np.zeros(self.n_u)
        self._info = _Info()

    def reset(self) -> None:
        """``ampc_reset()``: forget the warm start and the fallback plan."""
        self.lib.ampc_reset()

    def step(self, x: Any, p: Any = None) -> tuple[np.ndarray, dict[str, Any]]:
        """``ampc_step(x, p)``: the input and the info record (``p=None``: NULL).

        Raises
        ------
        ValueError
            ``ampc_step`` returned ``AMPC_ERROR_ARGUMENT``.
        """
        self._x[:] = np.asarray(x, dtype=float).ravel()
        dbl = ctypes.POINTER(ctypes.c_double)
        pp = None
        if p is not None:
            self._p[:self.n_p] = np.asarray(p, dtype=float).ravel()
            pp = self._p.ctypes.data_as(dbl)
        rc = self.lib.ampc_step(self._x.ctypes.data_as(dbl), pp,
                                self._u.ctypes.data_as(dbl), ctypes.byref(self._info))
        if rc != 0:
            raise ValueError(f"ampc_step returned {rc} (invalid state or parameters)")
        i = self._info
        return self._u.copy(), {
            "status": STATUS_NAMES.get(i.status, str(i.status)),
            "fallback": FALLBACK_NAMES.get(i.fallback, str(i.fallback)),
            "solver_status": int(i.solver_status), "iterations": int(i.iterations),
            "primal_residual": float(i.primal_residual), "cost": float(i.cost),
            "slack_active": bool(i.slack_active)}
