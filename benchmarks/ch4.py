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

* the screened protocol (``MinMaxConfig.screen_margin``, ``--screen-margin``): ST-AMPC
  and ST-RMPC loops with it (``median_ms``, ``p95_ms`` under ``"<name>/screened"``), and
  on every decision recorded from the full-protocol loops, replayed with the same state,
  estimate and warm starts, the CPU time and the NLP solves of both protocols and whether
  they pick the same ``H`` (``screened``); its quality on ``--problems`` problems drawn
  from the screened loops that can decide ``H`` (``M = 1`` and the ``M`` given every
  start), against the same 10-start reference, and on the ``M`` it left at one start the
  share whose reference value would have passed (4.7) (``screen_miss_share``);
* the peer (needs the ``bench`` extra): do-mpc's robust multi-stage MPC with
  ``n_robust = 1`` -- one root input, then one input and one state sequence per scenario,
  each scenario's parameters on its own branch -- is our ``M = 1`` programme: the
  scenario values enter as the uncertain parameters of the branches (a scenario's whole
  ``v`` sequence is one parameter vector, picked at stage ``l`` by a time-varying one-hot
  parameter), and the min-max epigraph and the slacks are added through its NLP
  interface (``prepare_nlp``, ``nlp_obj``, ``nlp_cons``, ``create_nlp``).  It has no
  variable for them, so ``γ`` is an extra input of the root and ``σ_s`` an extra input
  of scenario ``s`` at stage 1, every other copy of them fixed at 0 (IPOPT removes fixed
  variables).  Differences from our NLP, both without effect on the optimum: do-mpc
  keeps ``x_0`` as a variable with an equality row, and carries ``x_0`` and ``u_0``
  copies for the other branches, which are fixed at 0 here (left free they would make
  the KKT matrix singular).  ``M >= 2`` is not a multi-stage form (the tree branches at
  stage 0): the first ``M`` inputs are tied by the equality rows
  ``u_l^s = u_l^1`` (``l < M``).  Timed in the same run, on the same recorded problems
  and from the same starts with the same IPOPT options (CasADi's ``nlpsol`` options are
  do-mpc's own: it also computes the parameters' multipliers, ``calc_lam_p``): (a) one
  ``M = 1`` solve from the ``κ_f`` rollout (``ratio_vs_do_mpc_solve``, ours / do-mpc,
  medians of CPU time, and the share of problems where both values agree within 1e-4
  relative: the problems are multimodal, and the two NLPs, equal but ordered
  differently, may end in different local minima from one start), (b) a whole decision,
  the same protocol (our controller with its NLP solves done by do-mpc) on the recorded
  decisions (``ratio_vs_do_mpc_decision``; ``_screened``: both with the screened
  protocol).

Same-run ratios: ``ratio_vs_P-RMPC[c] = median T_Δ(c) / median T_Δ(P-RMPC)``.  The last
line printed is one JSON object.  Times are wall-clock (and CPU) on whatever machine runs
it; say how loaded it was.

Run: ``.venv/bin/python benchmarks/ch4.py [--steps 40] [--problems 100]
[--screen-margin 0.05] [--decisions 40] [--no-scaling] [--quick]``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import time
import warnings

import casadi as ca
import numpy as np

from ampc.control.base import SolveStatus
from ampc.control.minmax import (
    MinMaxConfig,
    MinMaxSolution,
    SelfTriggeredMinMaxMPC,
    scenario_values,
)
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

    def __call__(self, x, M, beta, v, d, chain=None, **kw):
        sol = self.inner(x, M, beta, v, d, chain=chain, **kw)
        if sol is not None:
            self.sink.append((np.array(x), int(M), float(beta), v.copy(), d.copy(), sol.value))
        return sol


class _DecisionLog:
    """Wraps ``act``: the arguments and warm starts of every decision, and, per decision,
    the last recorded problem of each ``M`` with whether it kept one start and ``V^1``."""

    def __init__(self, ctrl, problems, decisions, screened):
        self.ctrl, self.inner, self.problems = ctrl, ctrl.act, problems
        self.decisions, self.screened = decisions, screened

    def __call__(self, x, k, estimate=None):
        self.decisions.append((np.array(x), k, estimate, copy.deepcopy(self.ctrl._prev)))
        start = len(self.problems)
        act = self.inner(x, k, estimate)
        if self.screened is None:
            return act
        last = {p[1]: p for p in self.problems[start:]}
        del self.problems[start:]
        out = act.info.extra.get("screened_out", ())
        v1 = act.info.extra.get("values", {}).get(1, np.nan)
        for M, p in last.items():
            self.screened.append((p, M in out, v1))
        return act


class _SolveLog:
    """Wraps ``nlp.solve``: iterations and seconds of every single NLP solve."""

    def __init__(self, nlp, sink):
        self.inner, self.sink = nlp.solve, sink

    def __call__(self, *args):
        sol = self.inner(*args)
        self.sink.append((sol.iterations, sol.solve_time))
        return sol


class DoMpcScenarioNLP:
    """Our scenario programme of ``M`` in do-mpc (module docstring), with the ``solve``
    of :class:`~ampc.control.minmax.ScenarioMinMaxNLP` (same layout of ``w``)."""

    def __init__(self, ours):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import do_mpc
        self.do_mpc, self.ours = do_mpc, ours
        self._mpcs: dict = {}

    def _build(self, M):
        do_mpc, o = self.do_mpc, self.ours
        n, m, nv, N, S = o.n_x, o.n_u, o.n_v, o.N, o.S
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", (n, 1))
        u = model.set_variable("_u", "u", (m, 1))
        model.set_variable("_u", "gamma")
        model.set_variable("_u", "sigma")
        vs = model.set_variable("_p", "v", (nv * N, 1))
        ds = model.set_variable("_p", "d", (n, 1))
        stage = model.set_variable("_tvp", "stage", (N, 1))
        model.set_variable("_tvp", "weight")
        vl = ca.mtimes(ca.reshape(vs, nv, N), stage)
        model.set_rhs("x", o._F.f_fun(x, u) + ca.mtimes(o._F.g_fun(x, u), vl) + ds)
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = 1.0
        mpc.settings.n_robust = 1
        mpc.settings.store_full_solution = False
        opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}
        opts.update({k: v for k, v in o.solver_options.items() if k.startswith("ipopt.")})
        mpc.settings.nlpsol_opts = opts
        zero = ca.SX(0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mpc.set_objective(lterm=zero, mterm=zero)
            mpc.set_rterm(u=0.0, gamma=0.0, sigma=0.0)
        mpc.bounds["lower", "_u", "u"] = -o.u_max
        mpc.bounds["upper", "_u", "u"] = o.u_max
        mpc.bounds["lower", "_u", "gamma"] = 0.0
        mpc.bounds["lower", "_u", "sigma"] = 0.0
        tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda t: tvp)
        ptemp = mpc.get_p_template(S)
        mpc.set_p_fun(lambda t: ptemp)
        mpc.prepare_nlp()
        X, P = mpc.opt_x, mpc.opt_p
        Qd, Rd, T = ca.DM(o._Q), ca.DM(o._R), o.terminal
        gamma = X["_u", 0, 0, "gamma"]
        sigma = [X["_u", 1, s, "sigma"] for s in range(S)]
        rows, lb, ub = [], [], []
        for s in range(S):
            cost = 0
            for l in range(N):
                xl = X["_x", l, 0 if l == 0 else s, -1]
                ul = X["_u", l, 0 if l == 0 else s, "u"]
                cost = cost + P["_tvp", l, "weight"] * (ca.bilin(Qd, xl, xl)
                                                       + ca.bilin(Rd, ul, ul))
                xn = X["_x", l + 1, s, -1]
                rows.append(ca.vertcat(xn - sigma[s], -xn - sigma[s]))
                lb += [-np.inf] * (2 * n)
                ub += list(o.x_max) * 2
            cost = cost + ca.bilin(ca.DM(T.P), xn, xn)
            rows.append(ca.bilin(ca.DM(T.S), xn, xn) - sigma[s])
            lb.append(-np.inf)
            ub.append(T.level)
            rows.append(cost - gamma)
            lb.append(-np.inf)
            ub.append(0.0)
            for l in range(1, M):  # the open loop of (4.6): one input for all scenarios
                if s > 0:
                    rows.append(X["_u", l, s, "u"] - X["_u", l, 0, "u"])
                    lb += [0.0] * m
                    ub += [0.0] * m
        mpc.nlp_obj = gamma + o.penalty * ca.sum1(ca.vertcat(*sigma))
        mpc.nlp_cons.append(ca.vertcat(*rows))
        mpc.nlp_cons_lb.append(np.array(lb))
        mpc.nlp_cons_ub.append(np.array(ub))
        for l in range(N):
            for s in range(S):
                if not (l == 0 and s == 0):
                    mpc.lb_opt_x["_u", l, s, "gamma"] = 0.0
                    mpc.ub_opt_x["_u", l, s, "gamma"] = 0.0
                if not (l == 1):
                    mpc.lb_opt_x["_u", l, s, "sigma"] = 0.0
                    mpc.ub_opt_x["_u", l, s, "sigma"] = 0.0
        for s in range(1, S):  # copies of the root that no row uses
            mpc.lb_opt_x["_x", 0, s, -1] = np.zeros(n)
            mpc.ub_opt_x["_x", 0, s, -1] = np.zeros(n)
            mpc.lb_opt_x["_u", 0, s, "u"] = np.zeros(m)
            mpc.ub_opt_x["_u", 0, s, "u"] = np.zeros(m)
        mpc.create_nlp()
        return mpc

    def solve(self, x0, M, beta, v, d, w0):
        o = self.ours
        if M not in self._mpcs:
            self._mpcs[M] = self._build(M)
        mpc = self._mpcs[M]
        n, m, N, S = o.n_x, o.n_u, o.N, o.S
        p = mpc.opt_p_num
        p["_x0"] = x0
        for l in range(N + 1):
            p["_tvp", l, "stage"] = np.eye(N)[min(l, N - 1)]
            p["_tvp", l, "weight"] = 1.0 / beta if l < M else 1.0
        for s in range(S):
            p["_p", s, "v"] = v[s].reshape(-1)
            p["_p", s, "d"] = d[s, 0]
        w0 = np.asarray(w0, float)
        U = w0[: o._nU].reshape(S, N, m)
        Xs = w0[o._nU : o._nU + o._nX].reshape(S, N, n)
        z = mpc.opt_x_num
        z.master = ca.DM.zeros(z.master.shape)
        z["_x", 0, 0, -1] = x0
        z["_u", 0, 0, "u"] = U[0, 0]
        z["_u", 0, 0, "gamma"] = w0[-S - 1]
        for s in range(S):
            z["_u", 1, s, "sigma"] = w0[-S + s]
            for l in range(N):
                z["_x", l + 1, s, -1] = Xs[s, l]
                if l > 0:
                    z["_u", l, s, "u"] = U[s, l]
        mpc.flags["initial_run"] = False  # a primal start only, as ours
        t0 = time.perf_counter()
        mpc.solve()
        elapsed = time.perf_counter() - t0
        st = mpc.solver_stats
        z = mpc.opt_x_num
        Uo = np.empty((S, N, m))
        Xo = np.empty((S, N, n))
        sig = np.empty(S)
        for s in range(S):
            Uo[s, 0] = np.asarray(z["_u", 0, 0, "u"]).ravel()
            sig[s] = float(z["_u", 1, s, "sigma"])
            for l in range(N):
                Xo[s, l] = np.asarray(z["_x", l + 1, s, -1]).ravel()
                if l > 0:
                    Uo[s, l] = np.asarray(z["_u", l, s, "u"]).ravel()
        gamma = float(z["_u", 0, 0, "gamma"])
        w = np.r_[Uo.reshape(-1), Xo.reshape(-1), gamma, sig]
        g = np.asarray(mpc.opt_g_num).ravel()
        glb = np.asarray(ca.vertcat(mpc.nlp_cons_lb)).ravel()
        gub = np.asarray(ca.vertcat(mpc.nlp_cons_ub)).ravel()
        viol = float(np.max(np.r_[glb - g, g - gub, 0.0]))
        raw = str(st.get("return_status", ""))
        ok = bool(st.get("success", False))
        if ok and raw != "Solved_To_Acceptable_Level" and viol <= 1e-6:
            status = SolveStatus.OPTIMAL
        elif (ok or raw in ("Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded")) \
                and viol <= 1e-6:
            status = SolveStatus.SUBOPTIMAL
        else:
            status = SolveStatus.FAILED
        sg = np.maximum(sig, 0.0)
        states = np.concatenate([np.repeat(np.asarray(x0, float)[None, None, :], S, 0), Xo], 1)
        return MinMaxSolution(value=gamma + o.penalty * float(sg.sum()), gamma=gamma,
                              inputs=Uo[0], states=states, slack=float(sg.max()),
                              status=status, solver_status=raw, solve_time=elapsed,
                              iterations=int(st.get("iter_count", -1)), w=w)


def _replay(ctrl, decisions):
    """CPU seconds, NLP solves, H and the chosen value of every recorded decision."""
    solves = [0]
    inner = ctrl.nlp.solve

    def counted(*a):
        solves[0] += 1
        return inner(*a)

    ctrl.nlp.solve = counted
    out = []
    try:
        for x, k, est, prev in decisions:
            ctrl._prev = copy.deepcopy(prev)
            solves[0] = 0
            c0 = time.process_time()
            act = ctrl.act(x, k, est)
            out.append((time.process_time() - c0, solves[0], act.info.extra.get("H", 1),
                        act.info.cost))
    finally:
        ctrl.nlp.solve = inner
    return out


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
    ap.add_argument("--screen-margin", type=float, default=0.05)
    ap.add_argument("--decisions", type=int, default=40,
                    help="recorded decisions replayed per self-triggered controller")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--no-peer", action="store_true", help="skip do-mpc")
    ap.add_argument("--quick", action="store_true",
                    help="12 steps, 20 problems, 6 decisions, no scaling")
    args = ap.parse_args()
    if args.quick:
        args.steps, args.problems, args.decisions, args.no_scaling = 12, 20, 6, True
    warnings.filterwarnings("ignore")
    data = variant_data("repaired")
    ex = data["example"]
    out: dict = {"median_ms": {}, "p95_ms": {}, "cpu_ms": {}, "estimator_ms": {},
                 "problems_per_decision": {}, "load_average_1min": os.getloadavg()[0]}
    problems: list = []
    solves: list = []
    decisions: dict = {}
    states = []
    recorded: dict = {}
    screened_problems: list = []
    margin = args.screen_margin
    runs = [(c, None) for c in CONTROLLERS] + [(c, margin) for c in CONTROLLERS[:2]]
    for c0, mode in runs:
        c = c0 if mode is None else f"{c0}/screened"
        ctrl = _controller(c0, data)
        if mode is not None:
            ctrl.config = dataclasses.replace(ctrl.config, screen_margin=mode)
            own: list = []
            ctrl.solve_p1 = _Recorder(ctrl, own)
            ctrl.act = _DecisionLog(ctrl, own, [], screened_problems)
        elif c.startswith("ST"):
            ctrl.solve_p1 = _Recorder(ctrl, problems)
            recorded[c] = []
            ctrl.act = _DecisionLog(ctrl, problems, recorded[c], None)
        if c == "ST-AMPC":
            ctrl.nlp.solve = _SolveLog(ctrl.nlp, solves)
        est = (ZonotopicSetMembership(ex.system, data["V"], data["D"], ex.delta_bar)
               if c0 == "ST-AMPC" else None)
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
        if mode is None:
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
    cases = (("S5_N10", 10, "paired"), ("S20_N10", 10, "corners"),
             ("S25_N10", 10, "corners+centre"), ("S5_N4", 4, "paired"), ("S5_N6", 6, "paired"))
    for label, N, d_points in () if args.no_scaling else cases:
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

    # the screened protocol: quality where a value can decide H, misses where it cannot
    rtol = ref_ctrl.config.value_rtol
    full = [p for p, out_, _ in screened_problems if not out_]
    left = [(p, v1) for p, out_, v1 in screened_problems if out_]
    sc: dict = {"screen_margin": margin, "problems_full": len(full),
                "problems_one_start": len(left)}
    rng = np.random.default_rng(1)
    gaps = []
    for i in np.sort(rng.choice(len(full), size=min(args.problems, len(full)),
                                replace=False)):
        best = _reference(ref_ctrl, full[i], np.random.default_rng(int(i)))
        gaps.append((full[i][-1] - best) / max(abs(best), 1e-9))
    g = np.array(gaps)
    sc["quality_gap_median"] = float(np.median(g)) if g.size else float("nan")
    sc["quality_gap_share_above_1pct"] = float(np.mean(g > 0.01)) if g.size else float("nan")
    sc["quality_gap_max"] = float(np.max(g)) if g.size else float("nan")
    sc["quality_problems"] = int(g.size)
    misses = []
    for i in np.sort(rng.choice(len(left), size=min(args.problems, len(left)),
                                replace=False)):
        p, v1 = left[i]
        best = _reference(ref_ctrl, p, np.random.default_rng(int(i)))
        misses.append(best <= v1 * (1 + rtol) + 1e-12)
    sc["screen_miss_share"] = float(np.mean(misses)) if misses else float("nan")
    sc["screen_miss_problems"] = len(misses)
    print(f"screened: median gap {sc['quality_gap_median']:.2e}, share > 1 % "
          f"{sc['quality_gap_share_above_1pct']:.3f}, max {sc['quality_gap_max']:.2e} "
          f"over {g.size} problems; one-start M whose reference passes (4.7): "
          f"{sc['screen_miss_share']:.3f} of {len(misses)}", flush=True)

    # replays of recorded decisions: full vs screened protocol, ours vs do-mpc
    peer = None
    if not args.no_peer:
        try:
            peer = DoMpcScenarioNLP(_controller("ST-AMPC", data).nlp)
        except ImportError:
            print("do-mpc not installed (the bench extra): no peer", flush=True)
    rep: dict = {}
    for c, decs in recorded.items():
        pick = np.linspace(0, len(decs) - 1, min(args.decisions, len(decs))).astype(int)
        decs = [decs[i] for i in np.unique(pick)]
        backends = [("ours", None), ("ours_screened", margin)]
        if peer is not None:
            backends += [("do_mpc", None), ("do_mpc_screened", margin)]
        res_c = {}
        for label, mode in backends:
            ctrl = _controller(c, data)
            ctrl.config = dataclasses.replace(ctrl.config, screen_margin=mode)
            if label.startswith("do_mpc"):
                ctrl.nlp.solve = peer.solve
            res_c[label] = _replay(ctrl, decs)
        rep[c] = res_c

    def med(c, label, j=0):
        return float(np.median([r[j] for r in rep[c][label]]))

    scr = {}
    for c in rep:
        a, b = rep[c]["ours"], rep[c]["ours_screened"]
        same_h = float(np.mean([x[2] == y[2] for x, y in zip(a, b, strict=True)]))
        vgap = np.array([(y[3] - x[3]) / max(abs(x[3]), 1e-9)
                         for x, y in zip(a, b, strict=True)
                         if x[3] is not None and y[3] is not None])
        scr[c] = {"decisions": len(a),
                  "cpu_ms_full": 1e3 * med(c, "ours"),
                  "cpu_ms_screened": 1e3 * med(c, "ours_screened"),
                  "cpu_ratio_screened_vs_full": float(
                      np.sum([y[0] for y in b]) / np.sum([x[0] for x in a])),
                  "solves_full": float(np.mean([x[1] for x in a])),
                  "solves_screened": float(np.mean([y[1] for y in b])),
                  "same_H_share": same_h,
                  "chosen_value_gap_median": float(np.median(vgap)) if vgap.size else 0.0,
                  "chosen_value_gap_max": float(np.max(vgap)) if vgap.size else 0.0}
        print(f"{c} replay of {len(a)} decisions: CPU median full {scr[c]['cpu_ms_full']:.0f} "
              f"ms, screened {scr[c]['cpu_ms_screened']:.0f} ms (total ratio "
              f"{scr[c]['cpu_ratio_screened_vs_full']:.3f}), solves "
              f"{scr[c]['solves_full']:.1f} -> {scr[c]['solves_screened']:.1f}, same H "
              f"{same_h:.3f}, chosen value gap median {scr[c]['chosen_value_gap_median']:.1e} "
              f"max {scr[c]['chosen_value_gap_max']:.1e}", flush=True)
    sc["replay"] = scr
    out["screened"] = sc
    if peer is not None:
        out["ratio_vs_do_mpc_decision"] = {c: med(c, "ours") / med(c, "do_mpc") for c in rep}
        out["ratio_vs_do_mpc_decision_screened"] = {
            c: med(c, "ours_screened") / med(c, "do_mpc_screened") for c in rep}
        out["ratio_screened_vs_do_mpc_full_decision"] = {
            c: med(c, "ours_screened") / med(c, "do_mpc") for c in rep}
        # (a) one M = 1 solve from the same start on recorded M = 1 problems
        ours_nlp = ref_ctrl.nlp
        ones = [p for p in problems if p[1] == 1]
        pick = np.sort(np.random.default_rng(2).choice(
            len(ones), size=min(args.problems, len(ones)), replace=False))
        t_o, t_d, agree = [], [], []
        for i in pick:
            x, M, beta, v, d, _ = ones[i]
            w0 = ours_nlp.rollout(x, v, d, ref_ctrl._law)
            c0 = time.process_time()
            a = ours_nlp.solve(x, M, beta, v, d, w0)
            t_o.append(time.process_time() - c0)
            c0 = time.process_time()
            b = peer.solve(x, M, beta, v, d, w0)
            t_d.append(time.process_time() - c0)
            agree.append(abs(a.value - b.value) <= 1e-4 * max(abs(a.value), 1e-9))
        out["ratio_vs_do_mpc_solve"] = float(np.median(t_o) / np.median(t_d))
        out["do_mpc_solve_cpu_ms_median"] = float(1e3 * np.median(t_d))
        out["ours_solve_cpu_ms_median"] = float(1e3 * np.median(t_o))
        out["do_mpc_value_agreement"] = float(np.mean(agree))
        out["do_mpc_solve_problems"] = len(pick)
        print(f"M = 1 solve from the kappa_f rollout on {len(pick)} problems: CPU median ours "
              f"{out['ours_solve_cpu_ms_median']:.1f} ms, do-mpc "
              f"{out['do_mpc_solve_cpu_ms_median']:.1f} ms, ratio "
              f"{out['ratio_vs_do_mpc_solve']:.3f}; values agree (1e-4) on "
              f"{out['do_mpc_value_agreement']:.3f}", flush=True)
        print(f"decision (same protocol, CPU median, ours/do-mpc): "
              f"{out['ratio_vs_do_mpc_decision']}; screened on both: "
              f"{out['ratio_vs_do_mpc_decision_screened']}; ours screened / do-mpc full: "
              f"{out['ratio_screened_vs_do_mpc_full_decision']}", flush=True)
    out["load_average_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
