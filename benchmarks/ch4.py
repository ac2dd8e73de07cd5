"""Benchmark of the Ch.4 min-max MPCs (Sec. 4.4, repaired ingredients).

Measures

* ``T_Δ`` (seconds in the controller per triggering decision: every solve of the
  scheduler (4.7) from ``M = 1`` and ``H_max`` down, with the protocol's starts; the
  estimator update is the engine's and is reported apart as ``estimator_ms``) per
  controller (ST-AMPC, ST-RMPC, P-AMPC, P-RMPC) over a closed loop of ``--steps`` steps:
  median and 95th percentile of the wall time, and the CPU time per decision
  (``cpu_ms``, less sensitive to other jobs on the machine);
* where ST-AMPC's time goes: single IPOPT solves per decision, their iterations
  (median) and the milliseconds per iteration (median);
* the scaling of one P1 solve (``M = 1``, protocol) with the number of scenarios
  (``paired`` 5, ``corners`` 20, ``corners+centre`` 25) and with the horizon
  (``N = 4, 6, 10``), on states drawn from the run;
* the solve quality: ``--problems`` problems drawn (seeded) from every solve the
  protocol made in the ST-AMPC and ST-RMPC runs (state, scenario values, ``β``, ``M``),
  and the relative gap between the protocol's optimal value there (with the warm starts
  it had in the loop) and the best of a 10-start reference (rollouts of ``κ_f``, of
  ``u = 0``, of ``u = ±u_max`` and of 6 random affine laws; the protocol's own value
  counts too): ``quality_gap_median``, the share of problems above 1 % and the largest.

Same-run ratios: ``ratio_vs_P-RMPC[c] = median T_Δ(c) / median T_Δ(P-RMPC)``.  The last
line printed is one JSON object.  Times are wall-clock (and CPU) on whatever machine runs
it; say how loaded it was.

Run: ``.venv/bin/python benchmarks/ch4.py [--steps 40] [--problems 100]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import numpy as np

from ampc.control.minmax import MinMaxConfig, SelfTriggeredMinMaxMPC, scenario_values
from ampc.estimation.zonotopic import ZonotopicSetMembership
from ampc.experiments.ch4_self_triggered import CONTROLLERS, _controller, variant_data
from ampc.models import NonlinearPlant
from ampc.sim import simulate
from ampc.sim.uncertainty import DriftingParameter, UniformBox


def _plant(data):
    ex = data["example"]
    lb, ub = ex.parameter_box("positive")
    d = data["d_max"]
    return NonlinearPlant(ex.system, DriftingParameter(lb, ub, ex.delta_bar),
                          UniformBox([-d, -d], [d, d]), dt=ex.S)


class _Recorder:
    """Wraps ``solve_p1`` of a controller: every problem the protocol solved, and its value."""

    def __init__(self, ctrl, sink):
        self.inner, self.sink = ctrl.solve_p1, sink

    def __call__(self, x, M, beta, v, d, chain=None):
        sol = self.inner(x, M, beta, v, d, chain=chain)
        if sol is not None:
            self.sink.append((np.array(x), int(M), float(beta), v.copy(), d.copy(), sol.value))
        return sol


class _SolveLog:
    """Wraps ``nlp.solve``: iterations and seconds of every single NLP solve."""

    def __init__(self, nlp, sink):
        self.inner, self.sink = nlp.solve, sink

    def __call__(self, *args):
        sol = self.inner(*args)
        self.sink.append((sol.iterations, sol.solve_time))
        return sol


def _reference(ctrl, problem, rng) -> float:
    """Best value of 10 starts (module docstring), the protocol's own value included."""
    x, M, beta, v, d, value = problem
    K, u_max = ctrl.terminal.K, ctrl.u_max
    laws = [lambda z: K @ z, lambda z: np.zeros(1), lambda z: u_max, lambda z: -u_max]
    for _ in range(6):
        gain, offset = K * rng.uniform(0.0, 1.5), rng.uniform(-u_max, u_max)
        laws.append(lambda z, g=gain, o=offset: g @ z + o)
    best = value
    for law in laws:
        ref = ctrl.nlp.solve(x, M, beta, v, d, ctrl.nlp.rollout(x, v, d, law))
        if ref.status in ("optimal", "suboptimal"):
            best = min(best, ref.value)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--problems", type=int, default=100)
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    data = variant_data("repaired")
    ex = data["example"]
    out: dict = {"median_ms": {}, "p95_ms": {}, "cpu_ms": {}, "estimator_ms": {},
                 "problems_per_decision": {}, "load_average_1min": os.getloadavg()[0]}
    problems: list = []
    solves: list = []
    decisions: dict = {}
    states = []
    for c in CONTROLLERS:
        ctrl = _controller(c, data)
        if c.startswith("ST"):
            ctrl.solve_p1 = _Recorder(ctrl, problems)
        if c == "ST-AMPC":
            ctrl.nlp.solve = _SolveLog(ctrl.nlp, solves)
        est = (ZonotopicSetMembership(ex.system, data["V"], data["D"], ex.delta_bar)
               if c == "ST-AMPC" else None)
        est_time = [0.0]
        if est is not None:
            upd = est.update

            def timed(*a, upd=upd, acc=est_time):
                t0 = time.perf_counter()
                upd(*a)
                acc[0] += time.perf_counter() - t0

            est.update = timed
        cpu0 = time.process_time()
        res = simulate(_plant(data), ctrl, ex.x0, args.steps, estimator=est, seed=0)
        cpu = time.process_time() - cpu0
        t = res.solve_time * 1e3
        n_dec = t.size
        decisions[c] = n_dec
        out["median_ms"][c] = float(np.median(t))
        out["p95_ms"][c] = float(np.percentile(t, 95))
        out["cpu_ms"][c] = float(cpu / n_dec * 1e3)
        out["estimator_ms"][c] = float(est_time[0] / max(n_dec - 1, 1) * 1e3)
        out["problems_per_decision"][c] = float(np.mean([i.extra.get("n_solves", 1)
                                                       for i in res.infos]))
        states += [res.state[k] for k in np.flatnonzero(res.sampled)]
        print(f"{c:8s} T_delta median {out['median_ms'][c]:8.1f} ms  p95 "
              f"{out['p95_ms'][c]:8.1f} ms  cpu/decision {out['cpu_ms'][c]:7.1f} ms  "
              f"problems (M values)/decision {out['problems_per_decision'][c]:.2f}  estimator "
              f"{out['estimator_ms'][c]:.1f} ms  ({n_dec} decisions)", flush=True)
    # where a decision's time goes: single IPOPT solves (ST-AMPC)
    its = np.array([i for i, _ in solves], float)
    secs = np.array([t for _, t in solves])
    ok = its > 0
    out["ST-AMPC_solves_per_decision"] = len(solves) / decisions["ST-AMPC"]
    out["ST-AMPC_iterations_per_solve_median"] = float(np.median(its[ok])) if ok.any() else \
        float("nan")
    out["ST-AMPC_ms_per_iteration_median"] = float(np.median(secs[ok] / its[ok]) * 1e3) \
        if ok.any() else float("nan")
    print(f"ST-AMPC single solves: {len(solves)}, iterations median "
          f"{out['ST-AMPC_iterations_per_solve_median']:.0f} (p90 "
          f"{np.percentile(its[ok], 90):.0f}), "
          f"{out['ST-AMPC_ms_per_iteration_median']:.2f} ms per iteration", flush=True)
    base = out["median_ms"]["P-RMPC"]
    out["ratio_vs_P-RMPC"] = {c: v / base for c, v in out["median_ms"].items()}

    # scaling of one M = 1 protocol solve with scenarios and horizon
    scaling = {}
    for label, N, d_points in (("S5_N10", 10, "paired"), ("S20_N10", 10, "corners"),
                               ("S25_N10", 10, "corners+centre"), ("S5_N4", 4, "paired"),
                               ("S5_N6", 6, "paired")):
        cfg = MinMaxConfig(H_max=1, adaptive=False, d_points=d_points, soft=True)
        ctrl = SelfTriggeredMinMaxMPC(ex.system, ex.Q, ex.R, N, data["terminal"],
                                      data["V"], data["D"], ex.delta_bar, ex.x_max,
                                      ex.u_max, cfg)
        v, d = scenario_values(ctrl.V_poly, ctrl.V_box, data["D"], ex.delta_bar, N,
                               d_points=d_points)
        times = []
        for x in states[:8]:
            ctrl.reset(x)
            t0 = time.perf_counter()
            sol = ctrl.solve_p1(x, 1, 1.0, v, d)
            if sol is not None:
                times.append((time.perf_counter() - t0) * 1e3)
        scaling[label] = float(np.median(times)) if times else float("nan")
        print(f"scaling {label:8s} median one protocol solve {scaling[label]:8.1f} ms",
              flush=True)
    out["scaling_ms"] = scaling

    # solve quality against a 10-start reference
    ref_ctrl = _controller("ST-AMPC", data)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(problems), size=min(args.problems, len(problems)), replace=False)
    gaps = []
    for i in np.sort(pick):
        best = _reference(ref_ctrl, problems[i], np.random.default_rng(int(i)))
        gaps.append((problems[i][-1] - best) / max(abs(best), 1e-9))
    g = np.array(gaps)
    out["quality_gap_median"] = float(np.median(g)) if g.size else float("nan")
    out["quality_gap_share_above_1pct"] = float(np.mean(g > 0.01)) if g.size else float("nan")
    out["quality_gap_max"] = float(np.max(g)) if g.size else float("nan")
    out["quality_problems"] = int(g.size)
    print(f"quality: median gap {out['quality_gap_median']:.2e}, share > 1 % "
          f"{out['quality_gap_share_above_1pct']:.3f}, max {out['quality_gap_max']:.2e} "
          f"over {g.size} problems", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
