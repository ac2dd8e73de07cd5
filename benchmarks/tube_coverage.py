"""Coverage of the Ch.3 tube MPCs against an independent homothetic tube MPC.

Seeded random systems (``random_case``) with ``n_x = 2`` and ``3``, two uncertain
parameters entering ``A`` and ``B`` with scale ``eps`` (``Theta_0`` the unit box), an
additive box disturbance ``|w|_inf <= WBAR``, box state constraints ``|x|_inf <= 5`` and
``|u| <= 1``. For every ``eps`` in ``EPSILONS`` and every system: the design of
``TubeMPCProblem`` with no ``contraction`` given (the design search, RPI terminal tube),
and the coverage -- the fraction of the points of a regular grid over the state box at
which the first problem (``k = 0``) is feasible -- at ``N = 10`` of ``ElasticTubeMPC``,
``HomotheticTubeMPC``, ``AdaptiveElasticTubeMPC`` and of the plain CVXPY reference of
``benchmarks/tube_reference.py`` (Lorenzen, Cannon & Allgöwer 2019, per-vertex robust
constraints, RPI terminal set). Per ``eps``: the mean coverage over the systems of each,
and of "best" (per system the largest of ours); ``ratio = best / reference``.

Target: ``ratio >= 0.95`` at every ``eps`` whose reference coverage is ``>= 0.2``, and no
refused design (a ``TubeDesignError``) on a system where the reference has a feasible
grid point. Systems without a robust LMI gain ``K`` are skipped (both formulations need
it) and counted.

Closed loops: from the grid point of largest norm feasible for every controller, each
controller with ``PolytopicSetMembership`` (adaptive ones), ``theta*`` drawn in
``Theta_0`` and ``w`` on the vertices of ``W``, ``STEPS`` steps: constraint violations,
failed solves, ``theta*`` outside a set, growing sets, and the number of logged
``W_{k+1} LMI failed`` warnings, summed.

Last line: one JSON object. ``--quick``: fewer ``eps``, one system per dimension, a
coarser grid, shorter loops.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/tube_coverage.py [--quick]``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.optimize

sys.path.insert(0, str(Path(__file__).resolve().parent))

from ampc.control import (  # noqa: E402
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    TubeMPCProblem,
)
from ampc.control.tube import TubeDesignError  # noqa: E402
from ampc.errors import InfeasibleProblemError  # noqa: E402
from ampc.estimation import PolytopicSetMembership  # noqa: E402
from ampc.lmi import robust_state_feedback  # noqa: E402
from ampc.models import LinearParametricPlant, LinearParametricSystem  # noqa: E402
from ampc.sets import Polytope  # noqa: E402
from ampc.sim import ConstraintSpec, simulate  # noqa: E402
from tube_reference import ReferenceTubeMPC  # noqa: E402

EPSILONS = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4)
QUICK_EPSILONS = (0.05, 0.2, 0.4)
WBAR = 0.1
X_MAX, U_MAX = 5.0, 1.0
N = 10
STEPS = 15


class _Count(logging.Handler):
    """Counts the log records whose message contains ``needle``."""

    def __init__(self, needle: str) -> None:
        super().__init__(logging.WARNING)
        self.needle, self.n = needle, 0

    def emit(self, record: logging.LogRecord) -> None:
        if self.needle in record.getMessage():
            self.n += 1


def _inside(P: Polytope, Q: Polytope, tol: float = 1e-7) -> bool:
    """``P subset Q`` by one LP per row of ``Q`` (no vertex enumeration: the learned sets
    can be slivers)."""
    A, b = np.asarray(P.A), np.asarray(P.b)
    for a, c in zip(np.asarray(Q.A), np.asarray(Q.b), strict=True):
        res = scipy.optimize.linprog(-a, A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1],
                                     method="highs")
        if res.status == 0 and -res.fun > c + tol * max(1.0, np.linalg.norm(a)):
            return False
    return True


def random_case(n_x: int, eps: float, seed: int) -> LinearParametricSystem:
    """``A0`` with spectral radius in (0.7, 1.1) (open loop possibly unstable), ``B0``
    Gaussian, ``A_i, B_i`` (two parameters) Gaussian scaled by ``eps``; the same draw for
    every ``eps`` at one seed (only the scale changes)."""
    rng = np.random.default_rng(1000 * n_x + seed)
    A0 = rng.normal(size=(n_x, n_x))
    A0 *= rng.uniform(0.7, 1.1) / np.max(np.abs(np.linalg.eigvals(A0)))
    B0 = rng.normal(size=(n_x, 1))
    As = tuple(eps * rng.normal(size=(n_x, n_x)) / np.sqrt(n_x) for _ in range(2))
    Bs = tuple(eps * rng.normal(size=(n_x, 1)) for _ in range(2))
    return LinearParametricSystem(A0, As, B0, Bs)


def constraints(n_x: int) -> tuple[np.ndarray, np.ndarray]:
    F = np.vstack([np.eye(n_x) / X_MAX, -np.eye(n_x) / X_MAX, np.zeros((2, n_x))])
    G = np.vstack([np.zeros((2 * n_x, 1)), [[1.0 / U_MAX]], [[-1.0 / U_MAX]]])
    return F, G


def grid(n_x: int, per_axis: int) -> np.ndarray:
    ax = np.linspace(-X_MAX, X_MAX, per_axis)
    return np.array(list(itertools.product(*([ax] * n_x))))


def one_case(n_x: int, eps: float, seed: int, per_axis: int, steps: int,
             lmi_log: _Count) -> dict:
    s = random_case(n_x, eps, seed)
    F, G = constraints(n_x)
    Theta0 = Polytope.box(-np.ones(2), np.ones(2))
    W = Polytope.box(-WBAR * np.ones(n_x), WBAR * np.ones(n_x))
    verts = np.asarray(Theta0.vertices)
    A_v, B_v = s.vertex_matrices(verts)
    Q, R = np.eye(n_x), np.eye(1)
    row: dict = {"n_x": n_x, "eps": eps, "seed": seed}
    try:
        K = robust_state_feedback(list(zip(A_v, B_v, strict=True)), Q, R).K
    except InfeasibleProblemError as exc:
        row["skipped"] = f"no robust LMI gain: {exc}"[:160]
        return row
    pts = grid(n_x, per_axis)
    t0 = time.perf_counter()
    try:
        ref = ReferenceTubeMPC(list(A_v), list(B_v), F, G, K, W, N=N)
        ref_ok = np.array([ref.is_feasible(x) for x in pts])
        row["reference_contraction"] = ref.contraction
    except Exception as exc:  # the reference has no design either: coverage 0
        row["reference_error"] = f"{type(exc).__name__}: {exc}"[:160]
        ref_ok = np.zeros(len(pts), dtype=bool)
    row["reference"] = float(ref_ok.mean())
    row["reference_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        pb = TubeMPCProblem(s, F=F, G=G, theta_set=Theta0, Q=Q, R=R, N=N, K=K,
                            disturbance_set=W)
    except TubeDesignError as exc:
        row["refused"] = str(exc)[:300]
        for name in ("RMPC1", "RMPC2", "Alg3.1", "best"):
            row[name] = 0.0
        return row
    row["design_s"] = time.perf_counter() - t0
    row["contraction"] = pb.design["contraction"]
    row["n_v"] = int(pb.V.shape[0])
    ctrls = [ElasticTubeMPC(pb), HomotheticTubeMPC(pb), AdaptiveElasticTubeMPC(pb)]
    ok = {c.name: np.array([c.is_feasible(x) for x in pts]) for c in ctrls}
    for name, o in ok.items():
        row[name] = float(o.mean())
    row["best"] = max(row[c.name] for c in ctrls)
    # closed loops from the largest grid point feasible for all of ours
    common = np.logical_and.reduce(list(ok.values()))
    loop = {"violations": 0, "failed_solves": 0, "truth_excluded": 0, "set_growth": 0,
            "runs": 0}
    if common.any() and steps > 0:
        x0 = pts[common][np.argmax(np.linalg.norm(pts[common], axis=1))]
        rng = np.random.default_rng(seed)
        theta = rng.uniform(-1, 1, size=2)
        for c in ctrls:
            est = (None if isinstance(c, ElasticTubeMPC) else
                   PolytopicSetMembership(s, pb.Theta0, W, directions=pb.Theta0.A))
            dist = WBAR * rng.choice([-1.0, 1.0], size=(steps, n_x))
            plant = LinearParametricPlant(s, theta_true=theta, disturbance=dist)
            res = simulate(plant, c, x0, steps, estimator=est,
                           constraints=ConstraintSpec(mixed=(F, G)), seed=seed)
            a = res.audit.as_dict()
            loop["runs"] += 1
            loop["violations"] += int(a["constraint_violations"] or 0)
            loop["failed_solves"] += int(a["solver_failures"] or 0)
            loop["truth_excluded"] += int(a["estimator_excluded_truth"] or 0)
            hist = c.set_history
            loop["set_growth"] += sum(not _inside(h1, h0)
                                      for h0, h1 in zip(hist[:-1], hist[1:], strict=True))
            loop["set_growth"] += int(a.get("set_growth_steps") or 0)
    row["loops"] = loop
    row["ours_s"] = time.perf_counter() - t0
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--quick", action="store_true", help="a reduced run")
    args = ap.parse_args(argv)
    eps_list = QUICK_EPSILONS if args.quick else EPSILONS
    seeds = (0,) if args.quick else (0, 1)
    per_axis = {2: 7, 3: 4} if args.quick else {2: 11, 3: 4}
    steps = 10 if args.quick else STEPS
    lmi_log = _Count("LMI failed")
    logging.getLogger("ampc").addHandler(lmi_log)
    warnings.simplefilter("ignore", UserWarning)  # CVXPY "inaccurate": ampc checks each LMI
    rows = []
    for eps in eps_list:
        for n_x in (2, 3):
            for seed in seeds:
                row = one_case(n_x, eps, seed, per_axis[n_x], steps, lmi_log)
                rows.append(row)
                print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                  for k, v in row.items() if k != "refused"}), flush=True)
                if "refused" in row:
                    print("  refused:", row["refused"], flush=True)
    per_eps = {}
    worst = float("inf")
    refusals_with_reference = 0
    target_met = True
    loops = {"violations": 0, "failed_solves": 0, "truth_excluded": 0, "set_growth": 0,
             "runs": 0}
    for eps in eps_list:
        rs = [r for r in rows if r["eps"] == eps and "skipped" not in r]
        if not rs:
            per_eps[str(eps)] = {"cases": 0}
            continue
        mean = {k: float(np.mean([r[k] for r in rs]))
                for k in ("reference", "RMPC1", "RMPC2", "Alg3.1", "best")}
        ratio = mean["best"] / mean["reference"] if mean["reference"] > 0 else None
        mean["ratio"] = ratio
        mean["cases"] = len(rs)
        mean["refused"] = sum("refused" in r for r in rs)
        per_eps[str(eps)] = mean
        if mean["reference"] >= 0.2 and ratio is not None:
            worst = min(worst, ratio)
            target_met &= ratio >= 0.95
        refusals_with_reference += sum("refused" in r and r["reference"] > 0 for r in rs)
        for r in rs:
            for k in loops:
                loops[k] += r.get("loops", {}).get(k, 0)
    target_met &= refusals_with_reference == 0
    print(json.dumps({
        "quick": args.quick, "N": N, "wbar": WBAR, "coverage": per_eps,
        "worst_ratio": None if worst == float("inf") else worst,
        "refusals_where_reference_feasible": refusals_with_reference,
        "skipped": sum("skipped" in r for r in rows), "cases": len(rows),
        "closed_loops": loops, "lmi_failed_warnings": lmi_log.n,
        "target_met": bool(target_met)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
