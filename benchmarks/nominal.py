"""Benchmark of the nominal MPCs (2.12) on the Ch.3 example (Sec. 3.5) at ``theta*``.

Measures the per-decision solve time (median and 95th percentile over a closed loop of
``STEPS`` steps) of

* :class:`ampc.control.LinearMPC` (a :class:`~ampc.control.ocp.ParametricQP` with the
  default backend ``DEFAULT_QP_SOLVER``, built once, the initial-state parameter updated
  in place) for ``N = 10, 20, 40`` (every backend: ``benchmarks/qp.py``);
* :class:`ampc.control.NonlinearMPC` (a :class:`~ampc.control.ocp.ParametricNLP`,
  IPOPT, built once) on the same linear model for ``N = 10``;
* the same-run baseline: the same ``N = 10`` QP written in CVXPY with a ``Parameter``
  for ``x0`` and re-solved (OSQP through CVXPY, same tolerances) at the same states.

``ratio_vs_cvxpy[name] = median_ms[name] / median_ms["cvxpy_N10"]`` (below 1: faster than
the CVXPY baseline). It also measures the throughput of a Monte Carlo campaign
(``nominal-linear``, quick runs) on a local Dask cluster with 1 and 2 workers. The last
line printed is one JSON object.

Run: ``.venv/bin/python benchmarks/nominal.py``.
"""

from __future__ import annotations

import json
import time

import cvxpy as cp
import numpy as np

from ampc.control import LinearMPC, NonlinearMPC, dare_terminal
from ampc.experiments.campaign import campaign_throughput
from ampc.models import AffineNonlinearSystem, LinearParametricPlant, ch3_linear_example
from ampc.sim import metrics, simulate

STEPS = 100


def _linear_case(ex, A, B, N):
    mpc = LinearMPC(A, B, ex.Q, ex.R, N, ex.state_constraints, ex.input_constraints,
                    name=f"linear_N{N}")
    plant = LinearParametricPlant(ex.system, ex.theta_true)
    res = simulate(plant, mpc, ex.x0, STEPS)
    assert res.audit.solver_failures == 0, f"{mpc.name}: solver failures"
    return res


def _nmpc_case(ex, A, B, N):
    P, K = dare_terminal(A, B, ex.Q, ex.R)
    nmpc = NonlinearMPC(AffineNonlinearSystem.from_linear(A, B), ex.Q, ex.R, N, P,
                        ex.state_constraints, ex.input_constraints, terminal_gain=K,
                        name=f"nmpc_N{N}")
    plant = LinearParametricPlant(ex.system, ex.theta_true)
    res = simulate(plant, nmpc, ex.x0, STEPS)
    assert res.audit.solver_failures == 0, f"{nmpc.name}: solver failures"
    return res


def _cvxpy_times(ex, A, B, N, states):
    P, _ = dare_terminal(A, B, ex.Q, ex.R)
    Hx, hx = ex.state_constraints
    Hu, hu = ex.input_constraints
    x0 = cp.Parameter(2)
    X, U = cp.Variable((N + 1, 2)), cp.Variable((N, 1))
    cost = sum(cp.quad_form(X[k], ex.Q) + cp.quad_form(U[k], ex.R) for k in range(N))
    cons = [X[0] == x0]
    for k in range(N):
        cons += [X[k + 1] == A @ X[k] + B @ U[k], Hx @ X[k] <= hx, Hu @ U[k] <= hu]
    prob = cp.Problem(cp.Minimize(cost + cp.quad_form(X[N], P)), cons)
    times, u0 = [], []
    for x in states:
        x0.value = x
        t0 = time.perf_counter()
        prob.solve(solver=cp.OSQP, eps_abs=1e-7, eps_rel=1e-7, polishing=True, warm_start=True)
        times.append(time.perf_counter() - t0)
        u0.append(U.value[0].copy())
    return np.array(times), np.array(u0)


def campaign_throughput_by_workers() -> dict[str, float]:
    """Runs per second of fresh campaigns with 1 and 2 local Dask workers.

    Two kinds of run: ``nominal-linear`` quick (~ms per run: the campaign's own overhead
    per run dominates) and ``ch6-agv`` quick (~seconds per run: compute-bound, where the
    second worker should nearly double the throughput). Cluster start-up and the workers'
    imports are excluded (:func:`ampc.experiments.campaign.campaign_throughput`).
    """
    cases = {"nominal-linear": 16, "ch6-agv": 4}
    return {
        f"{name}@workers_{w}": campaign_throughput(name, runs=runs, workers=w, quick=True)
        for name, runs in cases.items()
        for w in (1, 2)
    }


def main() -> dict:
    ex = ch3_linear_example()
    A, B = ex.system.A(ex.theta_true), ex.system.B(ex.theta_true)
    median, p95 = {}, {}
    results = {}
    for N in (10, 20, 40):
        res = _linear_case(ex, A, B, N)
        results[f"linear_N{N}"] = res
    results["nmpc_N10"] = _nmpc_case(ex, A, B, 10)
    ref = results["linear_N10"]
    t_cvx, u_cvx = _cvxpy_times(ex, A, B, 10, ref.state[:-1])
    # the baseline solves the same problem: same first inputs
    err = float(np.max(np.abs(u_cvx - ref.input)))
    for name, res in results.items():
        st = metrics.solve_time_stats(res.solve_time)
        median[name], p95[name] = st["median_ms"], st["p95_ms"]
    st = metrics.solve_time_stats(t_cvx)
    median["cvxpy_N10"], p95["cvxpy_N10"] = st["median_ms"], st["p95_ms"]
    ratio = {k: median[k] / median["cvxpy_N10"] for k in results}
    for k in list(results) + ["cvxpy_N10"]:
        print(f"{k:12s} median {median[k]:8.3f} ms   p95 {p95[k]:8.3f} ms"
              + (f"   ratio vs cvxpy {ratio[k]:.3f}" if k in ratio else ""))
    print(f"max |u_ampc - u_cvxpy| over the N=10 loop: {err:.2e}")
    throughput = campaign_throughput_by_workers()
    speedup = {
        name: throughput[f"{name}@workers_2"] / throughput[f"{name}@workers_1"]
        for name in ("nominal-linear", "ch6-agv")
    }
    for k, v in throughput.items():
        print(f"campaign {k:28s} {v:8.2f} runs/s")
    for k, v in speedup.items():
        print(f"campaign {k}: speed-up 2 vs 1 workers {v:.2f}")
    out = {"benchmark": "nominal", "steps": STEPS,
           "median_ms": {k: round(v, 4) for k, v in median.items()},
           "p95_ms": {k: round(v, 4) for k, v in p95.items()},
           "ratio_vs_cvxpy": {k: round(v, 4) for k, v in ratio.items()},
           "max_input_difference_vs_cvxpy": err,
           "campaign_runs_per_s": {k: round(v, 3) for k, v in throughput.items()},
           "campaign_speedup_2_vs_1": {k: round(v, 3) for k, v in speedup.items()}}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
