"""Benchmark of the QP backends of :class:`ampc.control.ocp.ParametricQP` (choice of the default).

Two problem families, every backend of :data:`~ampc.control.ocp.QP_SOLVERS` on the same
problems in the same run:

* ``mpc_N{10,20,40}`` -- :class:`ampc.control.LinearMPC` on the Ch.3 example (Sec. 3.5,
  ``theta*``, ``|x|_inf <= 17``, ``|u| <= 4``, ``x0 = [8, 8]``): the QPs of a closed
  loop of ``STEPS`` steps (built once, the initial-state parameter updated in place,
  warm started as the controller does);
* ``random_N20`` -- the same structure on random systems: ``RANDOM_SYSTEMS`` random
  ``(A, B)`` with ``n_x = 4``, ``n_u = 2`` (spectral radius in ``[0.8, 1.2]``), box state
  and input constraints, ``N = 20``, each solved at ``RANDOM_STATES`` random initial
  states (a sequence of parameter updates on one built QP).

Per backend and family: median and p95 solve time (ms, update + solve, what the
controller pays), the largest primal residual ``max(l - Az, Az - u, 0)`` of the points the
backend returned as solved, the number of solves the layer did not accept as optimal, and
the largest ``|u_0 - u_0^ref|`` against the Clarabel solution (agreement). ``osqp_loose``
is OSQP at the library's default tolerances (``eps = 1e-3``, no polishing) for
comparison: fast, but its points violate the constraints by far more than the ``1e-7``
the Ch.3 tube MPCs need.

``DEFAULT_QP_SOLVER`` is chosen from this: the fastest backend (median over all
families) whose every solution met the residual ``1e-7`` and which failed no feasible
solve. The last line printed is one JSON object.

Run: ``.venv/bin/python benchmarks/qp.py [steps]``.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from ampc.control import LinearMPC
from ampc.control.ocp import DEFAULT_QP_SOLVER, QP_SOLVERS
from ampc.models import LinearParametricPlant, ch3_linear_example

STEPS = 60
RANDOM_SYSTEMS = 8
RANDOM_STATES = 25
RESIDUAL_TOL = 1e-7
LOOSE_OSQP = {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False, "max_iter": 4000}
VARIANTS = {**{s: (s, None) for s in QP_SOLVERS}, "osqp_loose": ("osqp", LOOSE_OSQP)}


def _loop_states(ex, A, B, N: int, steps: int) -> np.ndarray:
    """States of the Ch.3 closed loop (Clarabel) at which every backend is timed."""
    mpc = LinearMPC(A, B, ex.Q, ex.R, N, ex.state_constraints, ex.input_constraints,
                    solver="clarabel")
    plant = LinearParametricPlant(ex.system, ex.theta_true)
    x, X = ex.x0.copy(), [ex.x0.copy()]
    for k in range(steps - 1):
        x = plant.step(x, mpc.act(x, k).inputs[0], k)
        X.append(x)
    return np.array(X)


def _random_systems(rng: np.random.Generator):
    for _ in range(RANDOM_SYSTEMS):
        A = rng.standard_normal((4, 4))
        A *= rng.uniform(0.8, 1.2) / max(abs(np.linalg.eigvals(A)))
        B = rng.standard_normal((4, 2))
        X = (np.vstack([np.eye(4), -np.eye(4)]), np.full(8, 10.0))
        U = (np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 1.0))
        yield A, B, X, U, rng.uniform(-3, 3, size=(RANDOM_STATES, 4))


def _run(mpc: LinearMPC, states: np.ndarray, closed_loop: bool) -> dict[str, np.ndarray]:
    """Solve at each state (as a closed loop: warm start kept; else reset each time)."""
    t, res, ok, u0 = [], [], [], []
    for x in states:
        if not closed_loop:
            mpc.reset(x)
        U, info = mpc.solve(x)
        t.append(info.solve_time)
        res.append(info.extra["max_violation"])
        ok.append(U is not None)
        u0.append(U[0] if U is not None else np.full(mpc.n_u, np.nan))
    return {"t": np.array(t), "res": np.array(res), "ok": np.array(ok), "u0": np.array(u0)}


def _summary(runs: list[dict[str, np.ndarray]], ref: list[dict[str, np.ndarray]]) -> dict:
    t = np.concatenate([r["t"] for r in runs]) * 1e3
    res = np.concatenate([r["res"] for r in runs])
    ok = np.concatenate([r["ok"] for r in runs])
    ref_ok = np.concatenate([r["ok"] for r in ref])
    du = np.concatenate([np.abs(r["u0"] - q["u0"]).max(axis=1) for r, q in zip(runs, ref,
                                                                               strict=True)])
    finite = res[np.isfinite(res)]
    return {
        "median_ms": float(np.median(t)),
        "p95_ms": float(np.percentile(t, 95)),
        "max_residual": float(finite.max()) if finite.size else float("inf"),
        "not_optimal": int(np.sum(~ok & ref_ok)),  # failed where the reference solved
        "max_du0_vs_clarabel": float(np.nanmax(du[ok & ref_ok])) if np.any(ok & ref_ok)
        else float("nan"),
        "solves": int(t.size),
    }


def main(steps: int = STEPS) -> dict:
    ex = ch3_linear_example()
    A, B = ex.system.A(ex.theta_true), ex.system.B(ex.theta_true)
    raw: dict[str, dict[str, list[dict[str, np.ndarray]]]] = {}
    for N in (10, 20, 40):
        states = _loop_states(ex, A, B, N, steps)
        fam = f"mpc_N{N}"
        raw[fam] = {}
        for v, (solver, settings) in VARIANTS.items():
            mpc = LinearMPC(A, B, ex.Q, ex.R, N, ex.state_constraints, ex.input_constraints,
                            solver=solver, settings=settings, residual_tol=np.inf)
            raw[fam][v] = [_run(mpc, states, closed_loop=True)]
    raw["random_N20"] = {v: [] for v in VARIANTS}
    for Ar, Br, X, U, x0s in _random_systems(np.random.default_rng(0)):
        for v, (solver, settings) in VARIANTS.items():
            # residual_tol = inf: accept every point the backend calls solved, so the
            # residual it actually achieves is what gets measured
            mpc = LinearMPC(Ar, Br, np.eye(4), np.eye(2), 20, X, U, solver=solver,
                            settings=settings, residual_tol=np.inf)
            raw["random_N20"][v].append(_run(mpc, x0s, closed_loop=False))
    table = {fam: {v: _summary(runs, raw[fam]["clarabel"]) for v, runs in by.items()}
             for fam, by in raw.items()}
    print(f"QP backends, measured under load (2 cores shared); {steps} closed-loop steps, "
          f"{RANDOM_SYSTEMS}x{RANDOM_STATES} random QPs")
    for fam, by in table.items():
        print(f"{fam}:")
        for v, s in by.items():
            print(f"  {v:11s} median {s['median_ms']:7.3f} ms  p95 {s['p95_ms']:7.3f} ms  "
                  f"max residual {s['max_residual']:9.2e}  not optimal {s['not_optimal']:3d}"
                  f"  max|du0| {s['max_du0_vs_clarabel']:9.2e}")
    exact = [v for v in VARIANTS
             if all(table[f][v]["max_residual"] <= RESIDUAL_TOL and table[f][v]["not_optimal"]
                    == 0 for f in table)]
    overall = {v: float(np.median([table[f][v]["median_ms"] for f in table])) for v in VARIANTS}
    chosen = min(exact, key=overall.get) if exact else None
    print(f"exact backends (residual <= {RESIDUAL_TOL:g}, no failure): {exact}")
    print("median over families (ms): " + ", ".join(f"{v} {t:.3f}" for v, t in overall.items()))
    print(f"fastest exact backend: {chosen}; DEFAULT_QP_SOLVER = {DEFAULT_QP_SOLVER!r}")
    out = {"benchmark": "qp", "steps": steps, "random": [RANDOM_SYSTEMS, RANDOM_STATES],
           "residual_tol": RESIDUAL_TOL, "results": table, "exact": exact,
           "median_over_families_ms": overall, "fastest_exact": chosen,
           "default": DEFAULT_QP_SOLVER}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else STEPS)
