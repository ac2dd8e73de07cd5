"""Benchmark of the Ch.5 robust NMPC (Alg. 5.1, problem (5.9)) per-step solve time.

In one run, on the ``ch5-ibvs`` closed loop (Sec. 5.4.1 data, seed 0, exact moments):

* ``ipopt`` -- the closed loop with IPOPT on problem P (5.9) (multiple shooting, RK4,
  tightened bounds per stage, soft terminal constraint + hard re-solve); its states at
  the NMPC steps are "the states" every solver is timed at;
* ``sqp`` -- our fast path: the same problem with CasADi ``sqpmethod`` + ``qrqp``
  (exact Hessian), warm started, replayed at the same states;
* ``sqp_jit`` -- the same, the NLP functions compiled to C (when a compiler exists);
* ``do_mpc`` -- do-mpc's NMPC on the same discrete model (our RK4 step of (5.6)), the
  same horizon ``N = 4``, weights and terminal cost, at the same states. do-mpc's state
  bounds are the same at every stage, so it solves the *untightened* problem, and it has
  no ellipsoidal terminal constraint (the terminal cost only); its stage cost is
  ``delta * l(x_j, u_j)`` at the nodes (ours integrates ``l`` by RK4). Its inputs are
  compared for information only.

Per-step time = everything ``act`` does in an NMPC step: soft solve and, when the slack is
positive, the hard re-solve (softened steps included). Printed: median and p95 of each,
``max |u_sqp - u_ipopt|`` at the same states (exactness target <= 1e-5), the ratio to
do-mpc; the last line is one JSON object with ``median_ms``, ``p95_ms`` per solver,
``ratio_vs_do_mpc`` (sqp median / do-mpc median) and ``max_du_vs_ipopt``.

Run: ``.venv/bin/python benchmarks/ch5.py [duration_s]`` (default 20, the full run).
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings

import casadi as ca
import numpy as np

from ampc.experiments.ch5_ibvs import build_controller, run_ibvs
from ampc.models.quadrotor import ibvs_study

SEED = 0


def reference_loop(duration: float) -> dict[str, np.ndarray]:
    """The IPOPT closed loop; returns the NMPC-step states, inputs and times."""
    st = ibvs_study()
    # no wall-time guard and no IPOPT time cap in the reference: its inputs must not
    # depend on the machine's load (under load, the delta/2 cap made IPOPT give up)
    res, _, _, _ = run_ibvs(
        st, duration=duration, seed=SEED, solver="ipopt", deadline=None, time_limit=10.0
    )
    idx = [k for k, i in enumerate(res.infos) if i.extra.get("mode") == "nmpc"]
    return {
        "X": res.state[idx],
        "U": res.input[idx],
        "t": np.array([res.infos[k].solve_time for k in idx]),
        "softened": np.array([res.infos[k].slack_active for k in idx]),
    }


def replay(solver: str, states: np.ndarray, jit: bool = False) -> dict[str, np.ndarray]:
    """Our controller with ``solver`` at the given states in order (warm started).

    Per step: wall time ``t``, CPU time of this thread ``cpu`` (the two differ by the
    time the process was preempted: on a loaded machine the wall-time tail is mostly
    that), SQP iterations and whether the hard re-solve ran.
    """
    ctl, _ = build_controller(ibvs_study(), solver=solver, jit=jit, deadline=None)
    ctl.reset(states[0])
    U = np.empty((len(states), 4))
    t = np.empty(len(states))
    cpu = np.empty(len(states))
    iters = np.zeros(len(states), dtype=int)
    hard = np.zeros(len(states), dtype=bool)
    failed = 0
    for k, x in enumerate(states):
        c0, t0 = time.thread_time(), time.perf_counter()
        a = ctl.act(x, k)
        t[k] = time.perf_counter() - t0
        cpu[k] = time.thread_time() - c0
        U[k] = a.inputs[0]
        iters[k] = int(a.info.extra.get("iterations", -1))
        hard[k] = bool(a.info.extra.get("hard_tried", False))
        failed += int(a.info.failed)
        ctl.in_terminal_mode = False  # replay: stay in NMPC mode at every given state
    return {"U": U, "t": t, "cpu": cpu, "iterations": iters, "hard": hard,
            "failed": np.array(failed)}


def do_mpc_replay(states: np.ndarray) -> dict[str, np.ndarray]:
    """do-mpc NMPC make_step at the given states (same model, cost weights, horizon)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import do_mpc

    st = ibvs_study()
    ctl, ti = build_controller(st, solver="ipopt")
    model = do_mpc.model.Model("discrete", "SX")
    x = model.set_variable("_x", "x", (7, 1))
    u = model.set_variable("_u", "u", (4, 1))
    model.set_rhs("x", ctl.F(x, u)[0])
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = ctl.N
    mpc.settings.t_step = st.delta
    mpc.settings.n_robust = 0
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
    e = x - ca.DM(ctl.x_r)
    Q, R, P = (ca.DM(m) for m in (ctl.Q, ctl.R, ti.P))
    lterm = st.delta * (ca.bilin(Q, e, e) + ca.bilin(R, u, u))
    mpc.set_objective(lterm=lterm, mterm=ca.bilin(P, e, e))
    mpc.set_rterm(u=np.zeros(4))
    mpc.bounds["lower", "_u", "u"] = ctl.u_lo
    mpc.bounds["upper", "_u", "u"] = ctl.u_hi
    mpc.bounds["lower", "_x", "x"] = ctl.x_lo
    mpc.bounds["upper", "_x", "x"] = ctl.x_hi
    mpc.setup()
    mpc.x0 = states[0]
    mpc.set_initial_guess()
    U = np.empty((len(states), 4))
    t = np.empty(len(states))
    for k, xs in enumerate(states):
        t0 = time.perf_counter()
        U[k] = np.asarray(mpc.make_step(xs.reshape(7, 1))).reshape(-1)
        t[k] = time.perf_counter() - t0
    return {"U": U, "t": t}


def _stats(t: np.ndarray) -> tuple[float, float]:
    ms = 1e3 * np.asarray(t)
    return float(np.median(ms)), float(np.percentile(ms, 95))


def _tail(run: dict[str, np.ndarray]) -> dict[str, object]:
    """What the slowest 5 % of the steps (wall time) were: CPU time, iterations, re-solves."""
    t = np.asarray(run["t"])
    idx = np.flatnonzero(t >= np.percentile(t, 95))
    return {
        "steps": idx.tolist(),
        "wall_ms": [round(1e3 * float(t[i]), 3) for i in idx],
        "cpu_ms": [round(1e3 * float(run["cpu"][i]), 3) for i in idx],
        "iterations": [int(run["iterations"][i]) for i in idx],
        "hard_resolve": [bool(run["hard"][i]) for i in idx],
    }


def main(duration: float = 20.0) -> dict[str, object]:
    ref = reference_loop(duration)
    X = ref["X"]
    runs = {"ipopt": {"U": ref["U"], "t": ref["t"]}}
    runs["sqp"] = replay("sqp", X)
    runs["sqp_jit"] = replay("sqp", X, jit=True)
    runs["ipopt_replay"] = replay("ipopt", X)
    runs["do_mpc"] = do_mpc_replay(X)
    med, p95 = {}, {}
    for name, run in runs.items():
        med[name], p95[name] = _stats(run["t"])
    cpu_med, cpu_p95 = {}, {}
    for name in ("sqp", "sqp_jit", "ipopt_replay"):
        cpu_med[name], cpu_p95[name] = _stats(runs[name]["cpu"])
    du = float(np.max(np.abs(runs["sqp"]["U"] - ref["U"])))
    du_jit = float(np.max(np.abs(runs["sqp_jit"]["U"] - ref["U"])))
    du_dompc = float(np.max(np.abs(runs["do_mpc"]["U"] - ref["U"])))
    fast = "sqp_jit" if med["sqp_jit"] < med["sqp"] else "sqp"
    out = {
        "nmpc_steps": int(len(X)),
        "softened_steps": int(np.sum(ref["softened"])),
        "median_ms": med,
        "p95_ms": p95,
        "fast_path": fast,
        "max_du_vs_ipopt": max(du, du_jit),
        "ratio_vs_do_mpc": med[fast] / med["do_mpc"],
        "ratio_ipopt_vs_do_mpc": med["ipopt"] / med["do_mpc"],
        "max_du_do_mpc_vs_ipopt": du_dompc,
        "sqp_failed_steps": int(runs["sqp"]["failed"]),
        # CPU time of the solving thread: the wall time minus preemption by other load
        "cpu_median_ms": cpu_med,
        "cpu_p95_ms": cpu_p95,
        "load_average_1min": os.getloadavg()[0],
        "tail": _tail(runs[fast]),
    }
    print(f"Ch.5 robust NMPC benchmark: {len(X)} NMPC steps of the {duration:g} s loop "
          f"({out['softened_steps']} softened), seed {SEED}")
    print(f"  load average (1 min) {out['load_average_1min']:.2f} on {os.cpu_count()} cores")
    for name in med:
        cpu = (f"   cpu median {cpu_med[name]:7.3f} p95 {cpu_p95[name]:7.3f} ms"
               if name in cpu_med else "")
        print(f"  {name:13s} median {med[name]:8.3f} ms   p95 {p95[name]:8.3f} ms{cpu}")
    print(f"  slowest 5 % of {fast}: {out['tail']}")
    print(f"  max |u_sqp - u_ipopt| at the same states = {du:.3e}, jit {du_jit:.3e} "
          "(target <= 1e-5)")
    print(f"  max |u_do-mpc - u_ipopt| (untightened, no terminal constraint) = {du_dompc:.3e}")
    print(f"  {fast} / do-mpc median = {out['ratio_vs_do_mpc']:.3f} (target <= 0.2)")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0)
