"""Benchmark of the Ch.3 tube MPCs: per-step time of everything a step does.

A step is the estimator update (filtered RLS (3.4)-(3.11), or nothing for RMPC1) plus the
controller's decision (set intersection and vertices, multipliers ``H^j``, the LMI of
Lemma 3.2 when Alg. 3.1's set changed, the in-place QP update and the solve). Measured
over closed loops of ``STEPS`` steps; median and 95th percentile in ms.

Cases

* the Sec. 3.5 system, ``N = 10, 20, 40`` (default QP solver): Alg. 3.1 (Lemma 3.2's LMI
  whenever the set changed), Alg. 3.1 with ``terminal_update = set_update = "on_shrink"``
  ("Alg3.1_on_shrink": the set, and with it the QP data and the LMI, taken up only when
  the set's size fell by 10 %); at ``N = 20, 40`` each loop stops after ``CASE_BUDGET_S``
  of wall time (one LMI at ``N = 40`` takes about a minute, so there only the first steps,
  where the set changes and the LMI is solved, are measured: ``steps`` says how many),
  Remark 3.4, RMPC1, RMPC2; the offline design time per ``N`` (dominated by ``W_0``);
* Alg. 3.1 at ``N = 10`` with every QP backend of :data:`ampc.control.ocp.QP_SOLVERS`
  (failures, i.e. solutions over the 1e-7 residual, are counted);
* random systems (:func:`random_system`) with ``n_x = 2, 4, 8`` and ``n_theta = 2, 4``
  (``N = 10``, ``K = 0``), with the maximal lambda-contractive tube shape (``n_x <= 4``;
  see ``MAXIMAL_SHAPE_SKIP``) and with the user-given low-complexity shape of
  :func:`ampc.control.tube.design.low_complexity_tube_shape`; every controller
  (Alg. 3.1 every step only for ``n_x <= 4``); a failed design is reported with its reason;
* the largest random case (``SOLVER_SWEEP_CASE``) with every QP backend and against its own
  CVXPY baseline (``ratio_vs_cvxpy_<case>`` per backend): at ``n_x = 8`` the dense DAQP
  update (re-factorisation whenever the set changes) dominates a step;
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
from ampc.control.tube.design import low_complexity_tube_shape
from ampc.estimation import FilteredRLSEstimator
from ampc.models import LinearParametricSystem, ch3_linear_example
from ampc.sets import Ellipsoid, Polytope

STEPS = 30
DESIGN_BUDGET_S = 60.0
SOLVER_BUDGET_S = 30.0  # per backend: a slow one is measured on fewer steps
#: Wall-time cap of a closed loop at N = 20, 40 (Alg. 3.1's LMI grows with N: the first
#: steps, where the set changes, may then be all that is measured -- "steps" says so).
CASE_BUDGET_S = 60.0
#: State dimensions of the random systems.
RANDOM_NX = (2, 4, 8)
#: Scale of the random A_i, B_i (the low-complexity shape must absorb them in 8-D).
PERTURBATION = 0.01
#: The maximal lambda-contractive shape is computed up to this n_x (in 8-D it had 846
#: facets after 73 s on one random system: problem P would have ~10^5 rows).
MAXIMAL_SHAPE_MAX_NX = 4
MAXIMAL_SHAPE_SKIP = ("maximal lambda-contractive polytope in 8-D: 846 facets, 73 s in a "
                      "trial run (problem P would have ~10^5 tube rows); the "
                      "low-complexity shape is timed instead")
#: The random case timed with every QP backend and against CVXPY.
SOLVER_SWEEP_CASE = (8, 2, "low_complexity")
#: Backends not timed, with the reason (a single solve cannot be interrupted).
SKIP_SOLVERS = {"highs": "one solve of this QP (~700 rows) ran for > 4 min in a trial run"}
warnings.filterwarnings("ignore")


def alg31_on_shrink(pb, *, solver=DEFAULT_QP_SOLVER, name="Alg3.1_on_shrink"):
    """Alg. 3.1 taking up the set (and re-solving Lemma 3.2) only when its width fell by
    ``shrink_threshold`` (default 0.1)."""
    return AdaptiveElasticTubeMPC(pb, terminal_update="on_shrink", set_update="on_shrink",
                                  solver=solver, name=name)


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
        t_design = time.perf_counter()
        pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=T0, Q=ex.Q, R=ex.R, N=N, K=ex.K,
                            terminal_steps=0, contraction=0.9, terminal_set="level")
        design_s = time.perf_counter() - t_design
        print(f"thesis N = {N}: design {design_s:.1f} s (W_0: Lemma 3.2 LMI)", flush=True)
        out[f"thesis_design_N{N}"] = {"design_s": design_s}
        for ctrl in (AdaptiveElasticTubeMPC(pb),
                     alg31_on_shrink(pb),
                     AdaptiveElasticTubeMPC(pb, simplified=True),
                     ElasticTubeMPC(pb), HomotheticTubeMPC(pb)):
            rec = record if (N == 10 and ctrl.name == "Alg3.1") else None
            t, f = closed_loop(ex.system, ctrl, ex.theta_true, ex.x0, est(), record=rec,
                               budget_s=None if N == 10 else CASE_BUDGET_S)
            key = f"thesis_{ctrl.name}_N{N}"
            out[key] = {**_stats(t), "failures": f, "steps": len(t),
                        "lmi_solves": int(getattr(ctrl, "n_terminal_solves", 0)),
                        "set_updates": len(ctrl.set_history) - 1}
            print(f"{key:32s} median {out[key]['median_ms']:7.2f} ms  p95 "
                  f"{out[key]['p95_ms']:7.2f} ms  failures {f}  LMI {out[key]['lmi_solves']}  sets "
                  f"{out[key]['set_updates']}", flush=True)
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


def random_system(n_x: int, n_th: int, rng: np.random.Generator) -> LinearParametricSystem:
    """A random stable system with a well-conditioned eigenbasis: ``A0 = Q D Q'`` (``Q``
    orthogonal, ``D`` block-diagonal with real eigenvalues in (-0.7, 0.7) and rotation
    blocks of modulus 0.3-0.7), ``B0`` Gaussian, ``A_i, B_i`` of scale ``PERTURBATION``."""
    Qo = np.linalg.qr(rng.normal(size=(n_x, n_x)))[0]
    D = np.zeros((n_x, n_x))
    i = 0
    while i < n_x:
        if i + 1 < n_x and rng.uniform() < 0.5:
            r, a = rng.uniform(0.3, 0.7), rng.uniform(0, np.pi)
            D[i:i + 2, i:i + 2] = r * np.array([[np.cos(a), -np.sin(a)],
                                                 [np.sin(a), np.cos(a)]])
            i += 2
        else:
            D[i, i] = rng.uniform(-0.7, 0.7)
            i += 1
    A0 = Qo @ D @ Qo.T
    B0 = rng.normal(size=(n_x, 1))
    As = tuple(PERTURBATION * rng.normal(size=(n_x, n_x)) for _ in range(n_th))
    Bs = tuple(PERTURBATION * rng.normal(size=(n_x, 1)) for _ in range(n_th))
    return LinearParametricSystem(A0, As, B0, Bs)


def random_cases(out, skipped):
    for n_x in RANDOM_NX:
        for n_th in (2, 4):
            rng = np.random.default_rng(100 * n_x + n_th)
            s = random_system(n_x, n_th, rng)
            F = np.vstack([np.eye(n_x) / 5, -np.eye(n_x) / 5, np.zeros((2, n_x))])
            G = np.vstack([np.zeros((2 * n_x, 1)), [[1.0]], [[-1.0]]])
            T0 = Polytope.box(-np.ones(n_th), np.ones(n_th))
            theta = rng.uniform(-1, 1, size=n_th)
            x_dir = rng.normal(size=n_x)
            for shape in ("maximal", "low_complexity"):
                key = f"random_nx{n_x}_nth{n_th}_{shape}"
                if shape == "maximal" and n_x > MAXIMAL_SHAPE_MAX_NX:
                    skipped[key] = MAXIMAL_SHAPE_SKIP
                    print(key, "skipped:", skipped[key], flush=True)
                    continue
                V = None if shape == "maximal" else low_complexity_tube_shape(s.A0)
                t0 = time.perf_counter()
                try:
                    pb = TubeMPCProblem(s, F=F, G=G, theta_set=T0, Q=np.eye(n_x), R=np.eye(1),
                                        N=10, K=np.zeros((1, n_x)), terminal_steps=0,
                                        tube_shape=V, contraction=0.9, terminal_set="level")
                except Exception as exc:  # report, do not hide
                    skipped[key] = f"design failed: {type(exc).__name__}: {exc}"[:200]
                    print(key, skipped[key], flush=True)
                    continue
                design_s = time.perf_counter() - t0
                ctrls = [alg31_on_shrink(pb),
                         AdaptiveElasticTubeMPC(pb, simplified=True), ElasticTubeMPC(pb),
                         HomotheticTubeMPC(pb)]
                if n_x <= 4:
                    ctrls.insert(0, AdaptiveElasticTubeMPC(pb))
                sweep = (n_x, n_th, shape) == SOLVER_SWEEP_CASE
                if sweep:  # every QP backend on the largest case (Alg. 3.1, on_shrink)
                    ctrls += [alg31_on_shrink(pb, solver=b,
                                              name=f"Alg3.1_on_shrink_{b}")
                              for b in QP_SOLVERS if b not in SKIP_SOLVERS]
                record = []
                for ctrl in ctrls:
                    x0 = 2.0 * x_dir
                    while not ctrl.is_feasible(x0):
                        x0 *= 0.7
                    est = FilteredRLSEstimator(s, T0, lam=0.7, Gamma0=0.5, eps_x=1e-3,
                                               eps_r=1e-3)
                    rec = record if sweep and ctrl.name == "Alg3.1_on_shrink" else None
                    t, f = closed_loop(s, ctrl, theta, x0, est, record=rec,
                                       budget_s=CASE_BUDGET_S if not sweep else
                                       SOLVER_BUDGET_S)
                    k2 = f"{key}_{ctrl.name}_N10"
                    out[k2] = {**_stats(t), "failures": f, "steps": len(t),
                               "n_v": int(pb.V.shape[0]), "design_s": design_s,
                               "lmi_solves": int(getattr(ctrl, "n_terminal_solves", 0)),
                        "set_updates": len(ctrl.set_history) - 1}
                    print(f"{k2:48s} median {out[k2]['median_ms']:8.2f} ms  p95 "
                          f"{out[k2]['p95_ms']:8.2f} ms  n_v {pb.V.shape[0]:3d}  LMI "
                          f"{out[k2]['lmi_solves']}  sets {out[k2]['set_updates']}  design "
                          f"{design_s:.1f} s", flush=True)
                if sweep:
                    tc = cvxpy_baseline(pb, record)
                    out[f"cvxpy_{key}_N10"] = _stats(tc)
                    print(f"cvxpy_{key}_N10 median {out[f'cvxpy_{key}_N10']['median_ms']:8.2f}"
                          " ms", flush=True)


def main() -> None:
    out: dict[str, dict[str, float]] = {}
    skipped: dict[str, str] = {}
    thesis_cases(out)
    random_cases(out, skipped)
    ratio = out["thesis_Alg3.1_N10"]["median_ms"] / out["cvxpy_Alg3.1_N10"]["median_ms"]
    big = "random_nx{}_nth{}_{}".format(*SOLVER_SWEEP_CASE)
    ratios_big = {b: out[f"{big}_Alg3.1_on_shrink_{b}_N10"]["median_ms"]
                  / out[f"cvxpy_{big}_N10"]["median_ms"]
                  for b in QP_SOLVERS if f"{big}_Alg3.1_on_shrink_{b}_N10" in out
                  and f"cvxpy_{big}_N10" in out}
    print(json.dumps({"default_solver": DEFAULT_QP_SOLVER, "steps": STEPS, "cases": out,
                      "skipped": skipped, "ratio_vs_cvxpy": ratio,
                      f"ratio_vs_cvxpy_{big}": ratios_big}))


if __name__ == "__main__":
    main()
