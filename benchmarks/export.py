"""Benchmark of the exported controllers: the generated C step against the Python one.

For each exported controller, one closed loop of ``STEPS`` steps in which, at every
state, the Python controller's ``act`` and the compiled ``ampc_step`` (through ctypes,
from the same state and with the parameters the Python controller used) are timed in
the same run:

* ``LinearMPC`` -- the Ch.3 example (Sec. 3.5), ``N = 10``, Python on DAQP, C on OSQP;
* ``NonlinearMPC_ipopt`` / ``NonlinearMPC_sqp`` -- the Ch.4 example, ``N = 6``, Python on
  IPOPT / SQP, C on the generated SQP (one export serves both);
* ``RMPC2`` -- the homothetic tube MPC of Ch.3 with the set-membership estimator;
  Python ``act`` includes its estimator-side work (set intersection, vertices,
  projection), which the C step takes as parameters;
* ``ALMPC`` -- Alg. 6.1 on the lemniscate (Ch.6), Python on SQP, with dead-zone RLS;
* ``LipschitzRobustNMPC`` -- Alg. 5.1 on the Ch.5 IBVS model (``N = 4``) from a far
  start (softened steps with the hard re-solve first), Python on its SQP fast path.

Printed per controller: median and p95 per-step wall time (ms) of each side, the ratio
of the medians ``C / Python``, the same for the process CPU time (less sensitive to other
jobs on a shared machine), the largest input difference, and the generated code's size
(C sources and headers, and the built ``libampc.so``). The last line printed is one JSON
object with ``ratio_c_vs_python`` (wall medians) and ``ratio_c_vs_python_cpu`` per
controller.

Run: ``.venv/bin/python benchmarks/export.py [steps]`` (needs make and a C compiler).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ampc.control import LinearMPC, NonlinearMPC
from ampc.control.export import CompiledStep, build, export_controller
from ampc.control.export.steps import almpc_parameters, tube_parameters
from ampc.models import ch3_linear_example, ch4_nonlinear_example

STEPS = 40


def _stats(t: list[float]) -> dict[str, float]:
    a = np.asarray(t) * 1e3
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95))}


def _loop(ctrl: Any, c: CompiledStep, x0: np.ndarray, steps: int,
          advance: Callable[[np.ndarray, np.ndarray, int], np.ndarray],
          estimate: Callable[[int], Any] = lambda k: None,
          parameters: Callable[[int, Any], np.ndarray | None] = lambda k, e: None,
          ) -> dict[str, Any]:
    """Time Python ``act`` and C ``ampc_step`` at the states of the Python closed loop."""
    x = np.asarray(x0, dtype=float).copy()
    ctrl.reset(x)
    c.reset()
    t_py, t_c, cpu_py, cpu_c, diff = [], [], [], [], 0.0
    wall, cpu = time.perf_counter, time.process_time
    for k in range(steps):
        e = estimate(k)
        t0, c0 = wall(), cpu()
        a = ctrl.act(x, k, e)
        t1, c1 = wall(), cpu()
        p = parameters(k, e)
        t2, c2 = wall(), cpu()
        u, _ = c.step(x, p)
        t3, c3 = wall(), cpu()
        t_py.append(t1 - t0)
        t_c.append(t3 - t2)
        cpu_py.append(c1 - c0)
        cpu_c.append(c3 - c2)
        diff = max(diff, float(np.max(np.abs(u - a.inputs[0]))))
        x = advance(x, a.inputs, k)
    py, cc = _stats(t_py), _stats(t_c)
    py_cpu, c_cpu = _stats(cpu_py), _stats(cpu_c)
    return {"python": py, "c": cc, "ratio_c_vs_python": cc["median_ms"] / py["median_ms"],
            "python_cpu": py_cpu, "c_cpu": c_cpu,
            "ratio_c_vs_python_cpu": c_cpu["median_ms"] / max(py_cpu["median_ms"], 1e-9),
            "max_input_difference": diff}


def _export(ctrl: Any, root: Path, name: str) -> tuple[CompiledStep, dict[str, int]]:
    res = export_controller(ctrl, root / name)
    lib = build(res.path)
    return CompiledStep(res.path), {"source_bytes": res.source_bytes,
                                    "library_bytes": lib.stat().st_size}


def main(steps: int = STEPS) -> dict[str, Any]:
    out: dict[str, Any] = {}
    root = Path(tempfile.mkdtemp(prefix="ampc_export_bench_"))

    ex = ch3_linear_example()
    A, B = ex.system.A(ex.theta_true), ex.system.B(ex.theta_true)
    lin = LinearMPC(A, B, ex.Q, ex.R, ex.N, ex.state_constraints, ex.input_constraints)
    c, size = _export(lin, root, "linear")
    out["LinearMPC"] = {**_loop(lin, c, ex.x0, steps,
                                lambda x, u, k: A @ x + B @ u[0]), **size}

    nl_ex = ch4_nonlinear_example()
    u_box = (np.array([[1.0], [-1.0]]), np.array([1.5, 1.5]))
    x_box = (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 5.0))

    def nmpc(solver: str) -> NonlinearMPC:
        return NonlinearMPC(nl_ex.system, nl_ex.Q, nl_ex.R, nl_ex.N, nl_ex.P, x_box, u_box,
                            nl_ex.c_f, terminal_gain=nl_ex.K_f, solver=solver)

    c, size = _export(nmpc("ipopt"), root, "nonlinear")
    for solver in ("ipopt", "sqp"):
        out[f"NonlinearMPC_{solver}"] = {**_loop(
            nmpc(solver), c, np.array([0.5, -0.3]), steps,
            lambda x, u, k: nl_ex.system.step(x, u[0])), **size}

    from ampc.control import HomotheticTubeMPC, TubeMPCProblem
    from ampc.estimation import PolytopicSetMembership
    from ampc.sets import Ellipsoid, Polytope

    F, G = ex.mixed_constraints
    W = Polytope.box(-0.02 * np.ones(2), 0.02 * np.ones(2))
    pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=Ellipsoid.ball(np.zeros(2), 1.0),
                        Q=ex.Q, R=ex.R, N=ex.N, K=ex.K, disturbance_set=W, terminal_steps=2)
    tube = HomotheticTubeMPC(pb)
    c, size = _export(tube, root, "tube")
    est = PolytopicSetMembership(ex.system, pb.Theta0, W, directions=pb.Theta0.A)
    est.reset()
    rng = np.random.default_rng(1)

    def tube_advance(x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        x_next = A @ x + B @ u[0] + rng.uniform(-0.02, 0.02, 2)
        est.update(x, u, x_next)
        return x_next

    out["RMPC2"] = {**_loop(tube, c, ex.x0, steps, tube_advance,
                            estimate=lambda k: est.estimate,
                            parameters=lambda k, e: tube_parameters(tube)), **size}

    from ampc.control.almpc import ALMPC, ALMPCConfig
    from ampc.models.agv import euler_step, lemniscate_reference

    al = ALMPC(ALMPCConfig(solver="sqp"), lemniscate_reference())
    c, size = _export(al, root, "almpc")
    rls = al.default_estimator(0.004)
    rls.reset()
    rng2 = np.random.default_rng(2)

    def al_advance(x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        d = rng2.uniform(-0.002, 0.002, 3) * np.array([1.0, 1.0, 0.0])
        x_next = euler_step(x, u[0], 0.68, 0.1) + d
        rls.update(x, u, x_next)
        return x_next

    out["ALMPC"] = {**_loop(al, c, np.array([0.2, -0.2, np.pi / 2]), steps, al_advance,
                            estimate=lambda k: rls.estimate,
                            parameters=lambda k, e: almpc_parameters(al, k, e)), **size}
    import casadi as ca

    from ampc.control.lipschitz_nmpc import LipschitzRobustNMPC, linearise, terminal_ingredients
    from ampc.models.quadrotor import ibvs_dynamics, ibvs_study

    st = ibvs_study()
    xr, ur = np.array([*st.s_ref, 0.0, 0.0, 0.0]), np.zeros(4)
    xs, us = ca.SX.sym("x", 7), ca.SX.sym("u", 4)
    f = ca.Function("f", [xs, us], [ibvs_dynamics(xs, us, st.desired_depth)])
    Qi, Ri = np.diag(st.Q), np.diag(st.R)
    ti = terminal_ingredients(*linearise(f, xr, ur), Qi, Ri, kappa=0.1)
    xm, um = np.array(st.x_max), np.array(st.u_max)
    lip = LipschitzRobustNMPC(
        f, x_r=xr, u_r=ur, x_bounds=(-xm, xm), u_bounds=(-um, um), Q=Qi, R=Ri, P=ti.P,
        K=ti.K, epsilon=st.epsilon, L=st.lipschitz, omega_bar=st.omega_bar,
        delta=st.delta, horizon_steps=4)
    c, size = _export(lip, root, "lipschitz")
    rng3 = np.random.default_rng(3)
    out["LipschitzRobustNMPC"] = {**_loop(
        lip, c, np.array([0.881, 0.764, 3.0, 0.174, 0.0, 0.0, 0.0]), steps,
        lambda x, u, k: np.asarray(lip.F(x, u[0])[0]).ravel()
        + rng3.uniform(-1e-3, 1e-3, 7)), **size}
    return out


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else STEPS
    res = main(n)
    print(f"Exported controllers, C step (ctypes) against Python act, {n} closed-loop steps, "
          "same run; machine shared (2 cores), times are noisy:")
    for name, r in res.items():
        print(f"  {name:20s} python median {r['python']['median_ms']:8.3f} ms "
              f"p95 {r['python']['p95_ms']:8.3f} | C median {r['c']['median_ms']:8.3f} ms "
              f"p95 {r['c']['p95_ms']:8.3f} | ratio {r['ratio_c_vs_python']:.3f} | CPU median "
              f"{r['python_cpu']['median_ms']:.3f} / {r['c_cpu']['median_ms']:.3f} ms, ratio "
              f"{r['ratio_c_vs_python_cpu']:.3f} | "
              f"max |du| {r['max_input_difference']:.1e} | sources "
              f"{r['source_bytes'] / 1024:.0f} KiB, libampc.so {r['library_bytes'] / 1024:.0f} KiB")
    print(json.dumps({
        "ratio_c_vs_python": {k: r["ratio_c_vs_python"] for k, r in res.items()},
        "ratio_c_vs_python_cpu": {k: r["ratio_c_vs_python_cpu"] for k, r in res.items()},
        "controllers": res}))
