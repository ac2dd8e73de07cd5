"""Benchmark of the Ch.6 ALMPC (Alg. 6.1) per-step time against do-mpc, same trajectory.

In one run:

* ``almpc_sqp`` -- ALMPC closed loop with our fastest exact solver: CasADi
  ``sqpmethod`` + ``qrqp`` (exact Hessian, eigen-clip convexification) on the
  single-shooting problem (10 inputs + 6 slacks), built once, warm started;
* ``almpc_ipopt`` -- the same closed loop with IPOPT (same NLP, same tolerance 1e-10);
* ``do_mpc`` -- do-mpc's NMPC (``do_mpc.model.Model("discrete")`` with the nominal model
  (6.7), the cost (6.12), ``T = 5``, input bounds (6.16e), the robustness constraint
  (6.15) as a soft ``nl_cons`` with the same L1 penalty, ``r_hat(k)`` and the radii as
  time-varying parameters; IPOPT, print_level 0), ``make_step`` called at the states of
  the ``almpc_ipopt`` closed loop (same trajectory, same ``r_hat(k)``, ``alpha(k)``).

The ALMPC per-step time includes the estimator update (6.11) and the parameter updates
(reference window, ``alpha(k)``, radii) -- everything Alg. 6.1 does in a step. do-mpc
imposes ``nl_cons`` only at ``l = 0..T-1`` (no terminal-stage constraint), so its
problem lacks the ``l = T`` robustness constraint; the inputs it computes are printed
against IPOPT's for information only.

Printed: median and p95 per-step time of each, ``max |u_sqp - u_ipopt|`` over the run
(must be <= 1e-5: the fast solver is exact), the ratios; the last line is one JSON
object with ``median_ms``, ``p95_ms`` per solver, ``max_du_vs_ipopt`` and
``ratio_vs_do_mpc`` (ALMPC-sqp median / do-mpc median).

Run: ``.venv/bin/python benchmarks/ch6.py [steps]`` (default 1300, the Table 6.1 run).
"""

from __future__ import annotations

import functools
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


def almpc_loop(solver: str, steps: int) -> dict[str, np.ndarray]:
    """Alg. 6.1 closed loop; per-step time = estimator update + controller.act."""
    cfg = ALMPCConfig(solver=solver)
    ref = lemniscate_reference()
    ctl = ALMPC(cfg, ref)
    est = DeadZoneRLS(0.7, 0.25, 0.004, functools.partial(agv_regression, dt=cfg.dt))
    plant = AGVPlant(0.47, dt=cfg.dt)
    plant.reset(SEED)
    ctl.reset(X0)
    est.reset()
    ref.window(steps, cfg.T, cfg.dt)  # extend the reference's heading table before timing
    X = np.empty((steps + 1, 3))
    U = np.empty((steps, 2))
    X[0] = X0
    t_step = np.empty(steps)
    r_hat = np.empty(steps)
    bounds = np.empty((steps, cfg.T + 1))
    failures = 0
    for k in range(steps):
        t0 = time.perf_counter()
        if k > 0:
            est.update(X[k - 1], U[k - 1 : k], X[k])
        act = ctl.act(X[k], k, est.estimate)
        t_step[k] = time.perf_counter() - t0
        failures += int(act.info.failed)
        U[k] = act.inputs[0]
        r_hat[k] = act.info.extra["r_hat"]
        bounds[k] = act.info.extra["bounds"]
        X[k + 1] = plant.step(X[k], U[k], k)
    if failures:
        raise RuntimeError(f"{solver}: {failures} failed solves")
    return {"X": X, "U": U, "t": t_step, "r_hat": r_hat, "bounds": bounds}


def do_mpc_replay(run: dict[str, np.ndarray], steps: int) -> dict[str, np.ndarray]:
    """do-mpc NMPC make_step at the states of ``run`` (same r_hat(k), radii, reference)."""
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
    t_step = np.empty(steps)
    U = np.empty((steps, 2))
    for k in range(steps):
        state["k"] = k
        t0 = time.perf_counter()
        U[k] = np.asarray(mpc.make_step(run["X"][k].reshape(3, 1))).reshape(-1)
        t_step[k] = time.perf_counter() - t0
    return {"U": U, "t": t_step}


def _stats(t: np.ndarray) -> tuple[float, float]:
    ms = 1e3 * np.asarray(t)
    return float(np.median(ms)), float(np.percentile(ms, 95))


def main(steps: int = 1300) -> dict[str, object]:
    sqp = almpc_loop("sqp", steps)
    ipopt = almpc_loop("ipopt", steps)
    dompc = do_mpc_replay(ipopt, steps)
    du = float(np.max(np.abs(sqp["U"] - ipopt["U"])))
    du_dompc = float(np.max(np.abs(dompc["U"] - ipopt["U"])))
    med, p95 = {}, {}
    for name, run in (("almpc_sqp", sqp), ("almpc_ipopt", ipopt), ("do_mpc", dompc)):
        med[name], p95[name] = _stats(run["t"])
    out = {
        "steps": steps,
        "median_ms": med,
        "p95_ms": p95,
        "max_du_vs_ipopt": du,
        "ratio_vs_do_mpc": med["almpc_sqp"] / med["do_mpc"],
        "ratio_ipopt_vs_do_mpc": med["almpc_ipopt"] / med["do_mpc"],
        "max_du_do_mpc_vs_ipopt": du_dompc,
    }
    print(f"Ch.6 ALMPC benchmark, {steps} steps, r* = 0.47, seed {SEED}")
    for name in med:
        print(f"  {name:12s} median {med[name]:8.3f} ms   p95 {p95[name]:8.3f} ms")
    print(f"  max |u_sqp - u_ipopt| over the run = {du:.3e} (exactness target <= 1e-5)")
    print(f"  max |u_do-mpc - u_ipopt| (no l = T constraint in do-mpc) = {du_dompc:.3e}")
    print(f"  ALMPC-sqp / do-mpc median = {out['ratio_vs_do_mpc']:.3f} (target <= 0.15)")
    print(f"  ALMPC-ipopt / do-mpc median = {out['ratio_ipopt_vs_do_mpc']:.3f}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1300)
