"""Benchmark of the Ch.3 tube MPCs: per-step time of everything a step does.

A step is the estimator update (filtered RLS (3.4)-(3.11), or nothing for RMPC1) plus the
controller's decision (set intersection and vertices, multipliers ``H^j``, the LMI of
Lemma 3.2 when Alg. 3.1's set changed, the in-place QP update and the solve). Measured
over closed loops of ``STEPS`` steps; median and 95th percentile in ms.

Cases

* the Sec. 3.5 system, four controllers, ``N = 10, 20, 40`` (default QP solver);
* Alg. 3.1 at ``N = 10`` with every QP backend of :data:`ampc.control.ocp.QP_SOLVERS`
  (failures, i.e. solutions over the 1e-7 residual, are counted);
* random systems with ``n_x = 2, 4`` and ``n_theta = 2, 4`` (``N = 10``, Alg. 3.1 and
  RMPC1), skipped with the reason when the offline design fails or exceeds
  ``DESIGN_BUDGET_S``; ``n_x = 8`` is reported as skipped (see ``RANDOM_NX``);
* the same-run baseline: Alg. 3.1's QP at ``N = 10`` written in CVXPY with parameters
  (nominal model, vertex blocks, ``x_k``, the Cholesky factor of ``W``) re-parametrised
  and solved (Clarabel) at every step of the same loop.

``ratio_vs_cvxpy = median(Alg. 3.1, N = 10) / median(CVXPY)``. Last line: one JSON object.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/ch3.py``.
"""

from __future__ import annotations

import json
import time
import warnings

import cvxpy as cp
import numpy as np

from ampc.control import (
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    TubeMPCProblem,
)
from ampc.control.ocp import DEFAULT_QP_SOLVER, QP_SOLVERS
from ampc.estimation import FilteredRLSEstimator
from ampc.models import LinearParametricSystem, ch3_linear_example
from ampc.sets import Ellipsoid, Polytope

STEPS = 30
DESIGN_BUDGET_S = 60.0
SOLVER_BUDGET_S = 30.0  # per backend: a slow one is measured on fewer steps
#: Wall-time cap of a closed loop at N = 20, 40 (Alg. 3.1's LMI grows with N: the first
#: steps, where the set changes, may then be all that is measured -- "steps" says so).
CASE_BUDGET_S = 60.0
#: State dimensions of the random systems (n_x = 8 is listed as skipped: the maximal
#: lambda-contractive polytope in 8-D was not computed within the time budget).
RANDOM_NX = (2, 4)
#: Backends not timed, with the reason (a single solve cannot be interrupted).
SKIP_SOLVERS = {"highs": "one solve of this QP (~700 rows) ran for > 4 min in a trial run"}
warnings.filterwarnings("ignore")


def _stats(t: list[float]) -> dict[str, float]:
    a = 1e3 * np.asarray(t)
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95))}


def closed_loop(system, ctrl, theta, x0, est, steps=STEPS, record=None, budget_s=None):
    """Per-step times (estimator + decision); optional record of (x, estimate) per step.

    With ``budget_s`` the loop stops after that much wall time (slow backends)."""
    x = np.asarray(x0, dtype=float)
    ctrl.reset(x)
    est.reset()
    times, fails = [], 0
    x_prev = u_prev = None
    start = time.perf_counter()
    for k in range(steps):
        if budget_s is not None and time.perf_counter() - start > budget_s:
            break
        t0 = time.perf_counter()
        if k > 0:
            est.update(x_prev, u_prev[None, :], x)
        act = ctrl.act(x, k, est.estimate)
        times.append(time.perf_counter() - t0)
        fails += act.info.failed
        if record is not None:
            record.append((x.copy(), ctrl.data["theta_hat"].copy(),
                           ctrl.data["vertices"].copy(), ctrl.data["W"].copy(),
                           ctrl.data["Hj"]))
        u = act.inputs[0]
        x_prev, u_prev = x, u
        x = system.step(x, u, theta)
    return times, fails


def cvxpy_baseline(pb, record):
    """Alg. 3.1's QP in CVXPY, re-parametrised and solved at the recorded steps."""
    d = pb.design
    n, m, N = pb.n_x, pb.n_u, pb.N
    V, H, FK = d["V"], d["H"], d["FK"]
    nv = V.shape[0]
    slots = max(r[2].shape[0] for r in record)
    v = cp.Variable((N, m))
    z = cp.Variable((N + 1, n))
    al = cp.Variable((N + 1, nv))
    x0 = cp.Parameter(n)
    phi = cp.Parameter((n, n))
    Bh = cp.Parameter((n, m))
    Hj = [cp.Parameter((nv, nv)) for _ in range(slots)]
    dphi = [cp.Parameter((nv, n)) for _ in range(slots)]
    dB = [cp.Parameter((nv, m)) for _ in range(slots)]
    Lc = cp.Parameter((N * m, N * m))
    qv = cp.Parameter(N * m)
    cons = [z[0] == x0, al[0] >= 0, al[N] + V @ z[N] >= 0, al[N] + V @ z[N] <= d["gamma_box"]]
    for ell in range(N):
        cons.append(z[ell + 1] == phi @ z[ell] + Bh @ v[ell])
        cons.append(H @ al[ell] + FK @ z[ell] + pb.G @ v[ell] <= 1)
        for j in range(slots):
            cons.append(al[ell + 1] >= Hj[j] @ al[ell] + dphi[j] @ z[ell] + dB[j] @ v[ell]
                        + d["w_bar"])
    cons.append(H @ al[N] + FK @ z[N] <= 1)
    vv = cp.reshape(v, (N * m,), order="C")
    prob = cp.Problem(cp.Minimize(cp.sum_squares(Lc @ vv) + qv @ vv), cons)
    times = []
    s = pb.system
    for x, th, verts, W, Hjs in record:
        t0 = time.perf_counter()
        Ah, Bhv = s.A(th), s.B(th)
        ph = Ah + Bhv @ pb.K
        x0.value, phi.value, Bh.value = x, ph, Bhv
        idx = list(range(len(verts))) + [0] * (slots - len(verts))
        for j, i in enumerate(idx):
            Aj, Bj = s.A(verts[i]), s.B(verts[i])
            Hj[j].value = Hjs[i]
            dphi[j].value = V @ (Aj + Bj @ pb.K - ph)
            dB[j].value = V @ (Bj - Bhv)
        Wvv = W[n:, n:]
        Lc.value = np.linalg.cholesky(Wvv + 1e-12 * np.eye(N * m)).T
        qv.value = 2 * W[n:, :n] @ x
        prob.solve(solver="CLARABEL")
        times.append(time.perf_counter() - t0)
    return times


def thesis_cases(out):
    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    T0 = Ellipsoid.ball(np.zeros(2), 1.0)

    def est():
        return FilteredRLSEstimator(ex.system, T0, lam=ex.lam, Gamma0=ex.Gamma0,
                                    eps_x=ex.eps_x, eps_r=ex.eps_r)

    record = []
    for N in (10, 20, 40):
        pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=T0, Q=ex.Q, R=ex.R, N=N, K=ex.K,
                            terminal_steps=0)
        for ctrl in (AdaptiveElasticTubeMPC(pb), AdaptiveElasticTubeMPC(pb, simplified=True),
                     ElasticTubeMPC(pb), HomotheticTubeMPC(pb)):
            rec = record if (N == 10 and ctrl.name == "Alg3.1") else None
            t, f = closed_loop(ex.system, ctrl, ex.theta_true, ex.x0, est(), record=rec,
                               budget_s=None if N == 10 else CASE_BUDGET_S)
            key = f"thesis_{ctrl.name}_N{N}"
            out[key] = {**_stats(t), "failures": f, "steps": len(t)}
            print(f"{key:32s} median {out[key]['median_ms']:7.2f} ms  p95 "
                  f"{out[key]['p95_ms']:7.2f} ms  failures {f}", flush=True)
        if N == 10:
            for solver in QP_SOLVERS:
                if solver in SKIP_SOLVERS:
                    out[f"thesis_Alg3.1_N10_{solver}"] = {"skipped": SKIP_SOLVERS[solver]}
                    continue
                ctrl = AdaptiveElasticTubeMPC(pb, solver=solver)
                t, f = closed_loop(ex.system, ctrl, ex.theta_true, ex.x0, est(),
                                   budget_s=SOLVER_BUDGET_S)
                key = f"thesis_Alg3.1_N10_{solver}"
                out[key] = {**_stats(t), "failures": f, "steps": len(t)}
                print(f"{key:32s} median {out[key]['median_ms']:7.2f} ms  p95 "
                      f"{out[key]['p95_ms']:7.2f} ms  failures {f}", flush=True)
            tc = cvxpy_baseline(pb, record)
            out["cvxpy_Alg3.1_N10"] = _stats(tc)
            print(f"{'cvxpy_Alg3.1_N10':32s} median {out['cvxpy_Alg3.1_N10']['median_ms']:7.2f}"
                  f" ms", flush=True)


def random_cases(out, skipped):
    skipped.update({f"random_nx8_nth{p}": "not run: 8-D lambda-contractive tube shape "
                    "exceeds the time budget of this benchmark" for p in (2, 4)})
    for n_x in RANDOM_NX:
        for n_th in (2, 4):
            rng = np.random.default_rng(100 * n_x + n_th)
            A0 = rng.normal(size=(n_x, n_x))
            A0 *= 0.8 / np.max(np.abs(np.linalg.eigvals(A0)))
            B0 = rng.normal(size=(n_x, 1))
            As = tuple(0.03 * rng.normal(size=(n_x, n_x)) for _ in range(n_th))
            Bs = tuple(0.03 * rng.normal(size=(n_x, 1)) for _ in range(n_th))
            s = LinearParametricSystem(A0, As, B0, Bs)
            F = np.vstack([np.eye(n_x) / 5, -np.eye(n_x) / 5, np.zeros((2, n_x))])
            G = np.vstack([np.zeros((2 * n_x, 1)), [[1.0]], [[-1.0]]])
            T0 = Polytope.box(-np.ones(n_th), np.ones(n_th))
            key = f"random_nx{n_x}_nth{n_th}"
            t0 = time.perf_counter()
            try:
                pb = TubeMPCProblem(s, F=F, G=G, theta_set=T0, Q=np.eye(n_x), R=np.eye(1),
                                    N=10, terminal_steps=0)
            except Exception as exc:  # report, do not hide
                skipped[key] = f"design failed: {type(exc).__name__}: {exc}"[:200]
                print(key, skipped[key], flush=True)
                continue
            design_s = time.perf_counter() - t0
            if design_s > DESIGN_BUDGET_S:
                skipped[key] = f"design took {design_s:.0f} s"
            theta = rng.uniform(-1, 1, size=n_th)
            for ctrl in (AdaptiveElasticTubeMPC(pb), ElasticTubeMPC(pb)):
                x0 = 0.3 * rng.normal(size=n_x)
                while not ctrl.is_feasible(x0):
                    x0 *= 0.5
                est = FilteredRLSEstimator(s, T0, lam=0.7, Gamma0=0.5, eps_x=1e-3,
                                           eps_r=1e-3)
                t, f = closed_loop(s, ctrl, theta, x0, est, budget_s=CASE_BUDGET_S)
                k2 = f"{key}_{ctrl.name}_N10"
                out[k2] = {**_stats(t), "failures": f, "n_v": int(pb.V.shape[0]),
                           "design_s": design_s}
                print(f"{k2:32s} median {out[k2]['median_ms']:7.2f} ms  p95 "
                      f"{out[k2]['p95_ms']:7.2f} ms  n_v {pb.V.shape[0]}", flush=True)


def main() -> None:
    out: dict[str, dict[str, float]] = {}
    skipped: dict[str, str] = {}
    thesis_cases(out)
    random_cases(out, skipped)
    ratio = out["thesis_Alg3.1_N10"]["median_ms"] / out["cvxpy_Alg3.1_N10"]["median_ms"]
    print(json.dumps({"default_solver": DEFAULT_QP_SOLVER, "steps": STEPS, "cases": out,
                      "skipped": skipped, "ratio_vs_cvxpy": ratio}))


if __name__ == "__main__":
    main()
