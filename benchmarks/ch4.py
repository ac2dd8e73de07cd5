"""Benchmark of the Ch.4 min-max MPCs (Sec. 4.4, repaired ingredients).

Measures

* ``T_Δ`` (seconds in the controller per triggering decision, all solves of (4.7)
  included) per controller (ST-AMPC, ST-RMPC, P-AMPC, P-RMPC) over a closed loop of
  ``--steps`` steps: median and 95th percentile;
* the scaling of one P1 solve (``M = 1``) with the number of scenarios (``paired`` 5,
  ``corners`` 20, ``corners+centre`` 25) and with the horizon (``N = 4, 6, 10``; the
  repaired terminal set, states drawn from the run);
* the solve quality: on ``--problems`` P1 problems drawn from the ST-AMPC run (state,
  ``V_{t_k}``, ``β``, ``M``), the relative gap between our protocol's optimal value and
  the best of a 10-start reference (the protocol's starts plus 8 random input
  rollouts); ``quality_gap_median`` and the largest gap.

Same-run ratios: ``ratio_vs_P-RMPC[c] = median T_Δ(c) / median T_Δ(P-RMPC)``.  The last
line printed is one JSON object.  Times are wall-clock on whatever machine runs it.

Run: ``.venv/bin/python benchmarks/ch4.py [--steps 30] [--problems 30]``.
"""

from __future__ import annotations

import argparse
import json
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--problems", type=int, default=30)
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    data = variant_data("repaired")
    ex = data["example"]
    out: dict = {"median_ms": {}, "p95_ms": {}}
    problems = []
    for c in CONTROLLERS:
        ctrl = _controller(c, data)
        est = (ZonotopicSetMembership(ex.system, data["V"], data["D"], ex.delta_bar)
               if c.endswith("AMPC") else None)
        res = simulate(_plant(data), ctrl, ex.x0, args.steps, estimator=est, seed=0)
        t = res.solve_time * 1e3
        out["median_ms"][c] = float(np.median(t))
        out["p95_ms"][c] = float(np.percentile(t, 95))
        print(f"{c:8s} T_delta median {out['median_ms'][c]:8.1f} ms  p95 "
              f"{out['p95_ms'][c]:8.1f} ms  ({t.size} decisions)", flush=True)
        if c == "ST-AMPC":
            sets = [s.posterior for s in est.steps]
            for j, (k, info) in enumerate(zip(np.flatnonzero(res.sampled), res.infos,
                                              strict=True)):
                V_tk = ctrl.V_poly if j == 0 else sets[j - 1]
                problems.append((res.state[k], V_tk, info.extra.get("beta", 1.07),
                                 int(info.extra.get("H", 1))))
    base = out["median_ms"]["P-RMPC"]
    out["ratio_vs_P-RMPC"] = {c: v / base for c, v in out["median_ms"].items()}

    # scaling of one M = 1 solve with scenarios and horizon
    states = [p[0] for p in problems] or [ex.x0]
    scaling = {}
    for label, N, d_points in (("S5_N10", 10, "paired"), ("S20_N10", 10, "corners"),
                               ("S25_N10", 10, "corners+centre"), ("S5_N4", 4, "paired"),
                               ("S5_N6", 6, "paired")):
        cfg = MinMaxConfig(H_max=1, adaptive=False, d_points=d_points)
        ctrl = SelfTriggeredMinMaxMPC(ex.system, ex.Q, ex.R, N, data["terminal"],
                                      data["V"], data["D"], ex.delta_bar, ex.x_max,
                                      ex.u_max, cfg)
        v, d = scenario_values(ctrl.V_poly, ctrl.V_box, data["D"], ex.delta_bar, N,
                               d_points=d_points)
        times = []
        for x in states[: min(len(states), 8)]:
            ctrl.reset(np.clip(x, -ex.x_max, ex.x_max))
            sol = ctrl.solve_p1(x, 1, 1.0, v, d)
            if sol is not None:
                times.append(sol.solve_time * 1e3)
        scaling[label] = float(np.median(times)) if times else float("nan")
        print(f"scaling {label:8s} median one-solve {scaling[label]:8.1f} ms", flush=True)
    out["scaling_ms"] = scaling

    # solve quality against a 10-start reference
    ctrl = _controller("ST-AMPC", data)
    rng = np.random.default_rng(0)
    gaps = []
    for x, V_tk, beta, M in problems[: args.problems]:
        v, d = scenario_values(V_tk, ctrl.V_box, data["D"], ex.delta_bar, ctrl.N)
        ctrl.reset(x)
        ours = ctrl.solve_p1(x, M, beta, v, d)
        if ours is None:
            continue
        best = ours.value
        for _ in range(8):
            gain = ctrl.terminal.K * rng.uniform(0.0, 1.5)
            offset = rng.uniform(-ex.u_max, ex.u_max)
            w0 = ctrl.nlp.rollout(x, v, d, lambda z, g=gain, o=offset: g @ z + o)
            ref = ctrl.nlp.solve(x, M, beta, v, d, w0)
            if ref.status in ("optimal", "suboptimal") and ref.value < best:
                best = ref.value
        gaps.append((ours.value - best) / max(abs(best), 1e-9))
    out["quality_gap_median"] = float(np.median(gaps)) if gaps else float("nan")
    out["quality_gap_max"] = float(np.max(gaps)) if gaps else float("nan")
    out["quality_problems"] = len(gaps)
    print(f"quality: median gap {out['quality_gap_median']:.2e}, max "
          f"{out['quality_gap_max']:.2e} over {len(gaps)} problems", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
