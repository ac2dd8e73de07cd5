"""Benchmark of the Ch.6 ALMPC (Alg. 6.1) per-step time against do-mpc, same trajectory.

In one run:

* ``almpc_sqp`` -- ALMPC closed loop on the fastest exact path of
  :class:`ampc.control.ocp.ParametricNLP`: CasADi ``sqpmethod`` + ``qrqp`` (exact
  Hessian, eigen-clip convexification) on the single-shooting problem (10 inputs + 6
  slacks), its functions JIT-compiled to C (``-O2``; plain CasADi VM when no compiler),
  built once, warm started from the solver's own DM outputs (no numpy round trip);
* ``almpc_sqp_nojit`` -- the same without JIT (what JIT buys);
* ``almpc_ipopt`` -- the same closed loop with IPOPT (same NLP, same tolerance 1e-10);
* ``do_mpc`` -- do-mpc's NMPC (``do_mpc.model.Model("discrete")`` with the nominal model
  (6.7), the cost (6.12), ``T = 5``, input bounds (6.16e), the robustness constraint
  (6.15) as a soft ``nl_cons`` with the same L1 penalty, ``r_hat(k)`` and the radii as
  time-varying parameters; IPOPT, print_level 0), ``make_step`` called at the states of
  the ``almpc_ipopt`` closed loop (same trajectory, same ``r_hat(k)``, ``alpha(k)``).

The two ``almpc_sqp`` loops and the do-mpc replay advance in turn in blocks of ``BLOCK``
steps, so a change of the machine's load falls on all three alike.

The ALMPC per-step time includes the estimator update (6.11) and the parameter updates
(reference window, ``alpha(k)``, radii) -- everything Alg. 6.1 does in a step. do-mpc
imposes ``nl_cons`` only at ``l = 0..T-1`` (no terminal-stage constraint), so its
problem lacks the ``l = T`` robustness constraint; the inputs it computes are printed
against IPOPT's for information only.

Printed: median and p95 per-step time of each, ``max |u_sqp - u_ipopt|`` over the run
(must be <= 1e-5: the fast solver is exact), the ratios; the last line is one JSON
object with ``median_ms``, ``p95_ms`` per solver, ``max_du_vs_ipopt``, ``jit`` (whether
JIT was in effect), ``ratio_vs_do_mpc`` (ALMPC-sqp median / do-mpc median, target
<= 0.10) and the same from CPU time (``cpu_ratio_vs_do_mpc``: process time per step, which
preemption by other jobs inflates less than wall time). Timings are of a machine
possibly loaded by other work: compare same-run ratios.

Run: ``.venv/bin/python benchmarks/ch6.py [steps]`` (default 1300, the Table 6.1 run).
"""

from __future__ import annotations

import functools
import gc
import json
import math
import sys
import time
import warnings

import casadi as ca
import numpy as np

from ampc.control.almpc import ALMPC, ALMPCConfig
from ampc.estimation.deadzone_rls import DeadZoneRLS
from ampc.models.agv import (
    AGVPlant,
    agv_regression,
    euler_step,
    input_error,
    lemniscate_reference,
    position_error,
)

X0 = np.array([0.2, -0.2, math.pi / 2])
SEED = 0
BLOCK = 50


class AlmpcLoop:
    """Alg. 6.1 closed loop, one :meth:`step` at a time (time = estimator update + act)."""

    def __init__(self, solver: str, steps: int, jit: bool = False) -> None:
        self.solver = solver
        self.cfg = cfg = ALMPCConfig(solver=solver, jit=jit)
        ref = lemniscate_reference()
        self.ctl = ALMPC(cfg, ref)
        self.est = DeadZoneRLS(0.7, 0.25, 0.004, functools.partial(agv_regression, dt=cfg.dt))
        self.plant = AGVPlant(0.47, dt=cfg.dt)
        self.plant.reset(SEED)
        self.ctl.reset(X0)
        self.est.reset()
        ref.window(steps, cfg.T, cfg.dt)  # extend the reference's heading table before timing
        self.X = np.empty((steps + 1, 3))
        self.U = np.empty((steps, 2))
        self.X[0] = X0
        self.t = np.empty(steps)
        self.cpu = np.empty(steps)
        self.r_hat = np.empty(steps)
        self.bounds = np.empty((steps, cfg.T + 1))
        self.failures = 0

    def step(self, k: int) -> None:
        X, U = self.X, self.U
        t0, c0 = time.perf_counter(), time.process_time()
        if k > 0:
            self.est.update(X[k - 1], U[k - 1 : k], X[k])
        act = self.ctl.act(X[k], k, self.est.estimate)
        self.t[k], self.cpu[k] = time.perf_counter() - t0, time.process_time() - c0
        self.failures += int(act.info.failed)
        U[k] = act.inputs[0]
        self.r_hat[k] = act.info.extra["r_hat"]
        self.bounds[k] = act.info.extra["bounds"]
        X[k + 1] = self.plant.step(X[k], U[k], k)

    def result(self) -> dict[str, np.ndarray]:
        if self.failures:
            raise RuntimeError(f"{self.solver}: {self.failures} failed solves")
        return {"X": self.X, "U": self.U, "t": self.t, "cpu": self.cpu, "r_hat": self.r_hat,
                "bounds": self.bounds, "jit": self.ctl.nlp._solver.jit}


def almpc_loop(solver: str, steps: int, jit: bool = False) -> dict[str, np.ndarray]:
    """The whole closed loop of :class:`AlmpcLoop`."""
    loop = AlmpcLoop(solver, steps, jit)
    for k in range(steps):
        loop.step(k)
    return loop.result()


def do_mpc_replay(run: dict[str, np.ndarray], steps: int):
    """do-mpc NMPC ``make_step`` at the states of ``run`` (same r_hat(k), radii, reference).

    Returns ``(step, out)``: ``step(k)`` times one ``make_step``; ``out`` holds ``U``, ``t``.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc

    cfg = ALMPCConfig()
    ref = lemniscate_reference()
    model = do_mpc.model.Model("discrete", "SX")
    eta = model.set_variable("_x", "eta", (3, 1))
    u = model.set_variable("_u", "u", (2, 1))
    eta_s = model.set_variable("_tvp", "eta_s", (3, 1))
    u_s = model.set_variable("_tvp", "u_s", (2, 1))
    r = model.set_variable("_tvp", "r")
    b = model.set_variable("_tvp", "b")
    model.set_rhs("eta", euler_step(eta, u, r, cfg.dt))
    model.setup()

    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = cfg.T
    mpc.settings.t_step = cfg.dt
    mpc.settings.n_robust = 0
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
    Q, R, P = (ca.DM(m) for m in (cfg.Q, cfg.R, cfg.P))
    pe = position_error(eta, eta_s)
    ue = input_error(u, u_s, eta_s[2] - eta[2], r)
    mpc.set_objective(lterm=ca.bilin(Q, pe, pe) + ca.bilin(R, ue, ue), mterm=ca.bilin(P, pe, pe))
    mpc.set_rterm(u=np.zeros(2))
    mpc.bounds["lower", "_u", "u"] = np.array([-cfg.v_max, -cfg.omega_max])
    mpc.bounds["upper", "_u", "u"] = np.array([cfg.v_max, cfg.omega_max])
    mpc.set_nl_cons("robust", ca.sumsqr(pe) - b**2, ub=0.0, soft_constraint=True,
                    penalty_term_cons=cfg.penalty)
    template = mpc.get_tvp_template()
    state = {"k": 0}

    def tvp_fun(t_now: float):
        k = state["k"]
        es, us = ref.window(k, cfg.T, cfg.dt)
        for l in range(cfg.T + 1):
            template["_tvp", l, "eta_s"] = es[l]
            template["_tvp", l, "u_s"] = us[l]
            template["_tvp", l, "r"] = run["r_hat"][k]
            template["_tvp", l, "b"] = run["bounds"][k][l]
        return template

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    mpc.x0 = run["X"][0]
    mpc.set_initial_guess()
    out = {"U": np.empty((steps, 2)), "t": np.empty(steps), "cpu": np.empty(steps)}

    def step(k: int) -> None:
        state["k"] = k
        t0, c0 = time.perf_counter(), time.process_time()
        out["U"][k] = np.asarray(mpc.make_step(run["X"][k].reshape(3, 1))).reshape(-1)
        out["t"][k], out["cpu"][k] = time.perf_counter() - t0, time.process_time() - c0

    return step, out


def _stats(t: np.ndarray) -> tuple[float, float]:
    ms = 1e3 * np.asarray(t)
    return float(np.median(ms)), float(np.percentile(ms, 95))


def main(steps: int = 1300) -> dict[str, object]:
    ipopt = almpc_loop("ipopt", steps)
    # The fast loops and do-mpc advance in blocks of BLOCK steps in turn, so that a change
    # of the machine's load falls on all of them alike, while each runs as it would alone
    # within a block (stepping them one by one in lockstep would charge each with the
    # others' cache misses and garbage collections).
    fast, nojit = AlmpcLoop("sqp", steps, jit=True), AlmpcLoop("sqp", steps)
    dompc_step, dompc = do_mpc_replay(ipopt, steps)
    for start in range(0, steps, BLOCK):
        for step in (fast.step, nojit.step, dompc_step):
            gc.collect()
            for k in range(start, min(start + BLOCK, steps)):
                step(k)
    sqp, sqp_nojit = fast.result(), nojit.result()
    du = float(np.max(np.abs(sqp["U"] - ipopt["U"])))
    du_nojit = float(np.max(np.abs(sqp["U"] - sqp_nojit["U"])))
    du_dompc = float(np.max(np.abs(dompc["U"] - ipopt["U"])))
    med, p95, cpu = {}, {}, {}
    for name, run in (("almpc_sqp", sqp), ("almpc_sqp_nojit", sqp_nojit),
                      ("almpc_ipopt", ipopt), ("do_mpc", dompc)):
        med[name], p95[name] = _stats(run["t"])
        cpu[name] = _stats(run["cpu"])[0]
    out = {
        "steps": steps,
        "jit": bool(sqp["jit"]),
        "median_ms": med,
        "p95_ms": p95,
        "max_du_vs_ipopt": du,
        "max_du_jit_vs_nojit": du_nojit,
        "cpu_median_ms": cpu,
        "ratio_vs_do_mpc": med["almpc_sqp"] / med["do_mpc"],
        "cpu_ratio_vs_do_mpc": cpu["almpc_sqp"] / cpu["do_mpc"],
        "ratio_nojit_vs_do_mpc": med["almpc_sqp_nojit"] / med["do_mpc"],
        "ratio_ipopt_vs_do_mpc": med["almpc_ipopt"] / med["do_mpc"],
        "max_du_do_mpc_vs_ipopt": du_dompc,
    }
    print(f"Ch.6 ALMPC benchmark, {steps} steps, r* = 0.47, seed {SEED} "
          f"(JIT {'on' if out['jit'] else 'unavailable'}; machine possibly under load)")
    for name in med:
        print(f"  {name:16s} median {med[name]:8.3f} ms   p95 {p95[name]:8.3f} ms   "
              f"CPU-time median {cpu[name]:8.3f} ms")
    print(f"  max |u_sqp - u_ipopt| over the run = {du:.3e} (exactness target <= 1e-5)")
    print(f"  max |u_sqp(jit) - u_sqp(no jit)| = {du_nojit:.3e}")
    print(f"  max |u_do-mpc - u_ipopt| (no l = T constraint in do-mpc) = {du_dompc:.3e}")
    print(f"  ALMPC-sqp / do-mpc median = {out['ratio_vs_do_mpc']:.3f} (target <= 0.10)")
    print(f"  same, CPU time (less sensitive to load) = {out['cpu_ratio_vs_do_mpc']:.3f}")
    print(f"  ALMPC-sqp without JIT / do-mpc median = {out['ratio_nojit_vs_do_mpc']:.3f}")
    print(f"  ALMPC-ipopt / do-mpc median = {out['ratio_ipopt_vs_do_mpc']:.3f}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1300)
