"""Closed-loop guarantees of the Ch.3 tube MPCs (Theorems 3.1, 3.2, Lemma 3.1).

Monte Carlo with fixed seeds on the thesis system (with and without an additive
disturbance) and hypothesis on random systems: zero constraint violations, no failed
solve after a feasible start, the true parameter in every set, sets never growing, and
(disturbance-free) the optimal cost decreasing by at least the stage cost.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from ampc.control import (
    AdaptiveElasticTubeMPC,
    ElasticTubeMPC,
    HomotheticTubeMPC,
    SolveStatus,
    TubeMPCProblem,
)
from ampc.errors import InfeasibleProblemError
from ampc.estimation import FilteredRLSEstimator, PolytopicSetMembership
from ampc.estimation.base import ParameterEstimate
from ampc.models import LinearParametricPlant, LinearParametricSystem, ch3_linear_example
from ampc.sets import Ellipsoid, Polytope
from ampc.sim import ConstraintSpec, simulate


def controllers(pb):
    return [AdaptiveElasticTubeMPC(pb), AdaptiveElasticTubeMPC(pb, simplified=True),
            ElasticTubeMPC(pb), HomotheticTubeMPC(pb)]


@functools.cache
def example(disturbance: float = 0.0):
    ex = ch3_linear_example()
    F, G = ex.mixed_constraints
    W = None if disturbance == 0 else Polytope.box(-disturbance * np.ones(2),
                                                   disturbance * np.ones(2))
    pb = TubeMPCProblem(ex.system, F=F, G=G, theta_set=Ellipsoid.ball(np.zeros(2), 1.0),
                        Q=ex.Q, R=ex.R, N=ex.N, K=ex.K, disturbance_set=W, terminal_steps=2,
                        contraction=0.9)
    return ex, pb, controllers(pb)


def estimator_for(ex, pb, W=None):
    if W is None:
        return FilteredRLSEstimator(ex.system, Ellipsoid.ball(np.zeros(2), 1.0), lam=ex.lam,
                                    Gamma0=ex.Gamma0, eps_x=ex.eps_x, eps_r=ex.eps_r)
    return PolytopicSetMembership(ex.system, pb.Theta0, W,
                                  directions=pb.Theta0.A)


def check_run(pb, ctrl, result, cost_decrease: bool):
    audit = result.audit.as_dict()
    assert audit["constraint_violations"] == 0, ctrl.name
    assert audit["solver_failures"] == 0, ctrl.name  # Theorem 3.1
    assert audit["estimator_excluded_truth"] == 0, ctrl.name  # Lemma 3.1
    statuses = [i.status for i in result.infos]
    assert all(s in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL) for s in statuses)
    assert all(i.extra["primal_residual"] <= 1e-7 for i in result.infos)
    # the sets the controller used never grew
    hist = ctrl.set_history
    for a, b in zip(hist[:-1], hist[1:], strict=True):
        assert np.all(a.contains(b.vertices, tol=1e-7))
    if cost_decrease:  # Theorem 3.2: J*_{k+1} <= J*_k - x'Qx - u'Ru
        J = np.array([i.cost for i in result.infos])
        X, U = result.state, result.input
        stage = np.einsum("ki,ij,kj->k", X[:-1], pb.Q, X[:-1]) + np.einsum(
            "ki,ij,kj->k", U, pb.R, U)
        slack = J[1:] - (J[:-1] - stage[:-1])
        assert np.all(slack <= 1e-6 * np.maximum(1.0, J[:-1])), (ctrl.name, slack.max())


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow),
                                  pytest.param(2, marks=pytest.mark.slow)])
def test_thesis_system_monte_carlo(seed):
    ex, pb, ctrls = example()
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform()) * 0.999
    a = rng.uniform(0, 2 * np.pi)
    theta = r * np.array([np.cos(a), np.sin(a)])
    region = ctrls[0].feasible_region(n_rays=16)
    for c in ctrls[1:]:  # the intersection of the four k = 0 regions
        region = region & c.feasible_region(n_rays=16)
    V = region.minimal().vertices
    x0 = 0.95 * V[rng.integers(len(V))] if seed else ex.x0
    F, G = ex.mixed_constraints
    for c in ctrls:
        est = estimator_for(ex, pb)
        plant = LinearParametricPlant(ex.system, theta_true=theta)
        res = simulate(plant, c, x0, 20, estimator=est,
                       constraints=ConstraintSpec(mixed=(F, G)), seed=seed)
        check_run(pb, c, res, cost_decrease=True)


def test_thesis_system_with_disturbance():
    ex, pb, ctrls = example(0.05)
    W = pb.disturbance_set
    F, G = ex.mixed_constraints

    class Boundary:  # worst-case disturbances on the vertices of W
        dim = 2

        def sample(self, k, rng):
            return 0.05 * rng.choice([-1.0, 1.0], size=2)

    for c in ctrls:
        est = estimator_for(ex, pb, W)
        plant = LinearParametricPlant(ex.system, theta_true=ex.theta_true,
                                      disturbance=Boundary())
        res = simulate(plant, c, ex.x0, 20, estimator=est,
                       constraints=ConstraintSpec(mixed=(F, G)), seed=3)
        check_run(pb, c, res, cost_decrease=False)


def test_feasible_region_is_an_inner_estimate():
    ex, pb, ctrls = example()
    c = ctrls[2]
    region = c.feasible_region(n_rays=12)
    for v in region.vertices:
        assert c.is_feasible(0.999 * v)
        assert not c.is_feasible(1.02 * v)


def test_missing_estimate_and_infeasible_start_raise():
    ex, pb, ctrls = example()
    alg = ctrls[0]
    alg.reset(ex.x0)
    with pytest.raises(ValueError, match="estimator"):
        alg.act(ex.x0, 0, None)
    with pytest.raises(InfeasibleProblemError, match="x0"):
        alg.reset(np.array([30.0, -30.0]))
    with pytest.raises(ValueError, match="x must"):
        alg.is_feasible([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="x0 must"):
        alg.reset(np.zeros(3))
    with pytest.raises(ValueError, match="x0 must"):
        alg.reset([np.nan, 0.0])


@st.composite
def random_problem(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    A0 = rng.normal(size=(2, 2))
    A0 *= rng.uniform(0.6, 1.1) / np.max(np.abs(np.linalg.eigvals(A0)))
    B0 = rng.normal(size=(2, 1))
    As = tuple(0.08 * rng.normal(size=(2, 2)) for _ in range(2))
    Bs = tuple(0.08 * rng.normal(size=(2, 1)) for _ in range(2))
    system = LinearParametricSystem(A0, As, B0, Bs)
    wbar = draw(st.sampled_from([0.0, 0.02]))
    return system, rng, wbar


def _random_tube_problem(system, wbar, N, terminal_set="rpi"):
    """The tube problem of the random-system tests: |x_i| <= 5, |u| <= 1, Theta0 the unit
    box, W the box of half-width wbar (none when 0), contraction 0.9 (the search has its
    own tests); a design that fails is discarded."""
    F = np.vstack([np.eye(2) / 5, -np.eye(2) / 5, np.zeros((2, 2))])
    G = np.vstack([np.zeros((4, 1)), [[1.0]], [[-1.0]]])
    Theta0 = Polytope.box([-1, -1], [1, 1])
    W = None if wbar == 0 else Polytope.box(-wbar * np.ones(2), wbar * np.ones(2))
    try:
        pb = TubeMPCProblem(system, F=F, G=G, theta_set=Theta0, Q=np.eye(2), R=np.eye(1),
                            N=N, disturbance_set=W, terminal_steps=1, contraction=0.9,
                            terminal_set=terminal_set)
    except (ValueError, InfeasibleProblemError):
        assume(False)
    return pb, F, G, Theta0, W


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_problem())
def test_random_systems(case):
    system, rng, wbar = case
    pb, F, G, Theta0, W = _random_tube_problem(system, wbar, N=5)
    theta = rng.uniform(-1, 1, size=2)
    ctrls = controllers(pb)
    d = rng.normal(size=2)
    d /= np.linalg.norm(d)
    t = 4.0
    while t > 1e-3 and not all(c.is_feasible(t * d) for c in ctrls):
        t *= 0.7
    assume(t > 1e-3)
    for c in ctrls:
        est = (FilteredRLSEstimator(system, Theta0, lam=0.7, Gamma0=0.5) if W is None
               else PolytopicSetMembership(system, Theta0, W, directions=pb.Theta0.A))
        dist = None
        if W is not None:
            dist = rng.uniform(-wbar, wbar, size=(12, 2))
        plant = LinearParametricPlant(system, theta_true=theta, disturbance=dist)
        res = simulate(plant, c, t * d, 12, estimator=est,
                       constraints=ConstraintSpec(mixed=(F, G)), seed=0)
        check_run(pb, c, res, cost_decrease=W is None)


def _random_subset(rng, Theta: Polytope, theta: np.ndarray) -> Polytope:
    """A random polytope inside ``Theta`` that still contains ``theta``."""
    lo = np.minimum(theta, theta - rng.uniform(0.05, 0.6, size=theta.size))
    hi = np.maximum(theta, theta + rng.uniform(0.05, 0.6, size=theta.size))
    return (Theta & Polytope.box(lo, hi)).minimal()


@pytest.mark.parametrize("terminal_set", ["rpi", "level"])
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_problem())
def test_shifted_candidate_is_feasible_after_estimate_update(terminal_set, case):
    """Theorem 3.1's candidate (shift, append the terminal tube) satisfies the new QP's
    constraints after the set shrinks and the point estimate moves anywhere in it -- for
    the elastic tubes (Alg. 3.1) and the homothetic tubes with free centres (RMPC2), with
    the RPI terminal tube (free sizes b) and with the single level gamma 1."""
    system, rng, wbar = case
    pb, _, _, _, W = _random_tube_problem(system, wbar, N=4, terminal_set=terminal_set)
    assert pb.design["terminal_set"] == terminal_set
    assume(pb.design["affine"] is not None)
    theta = rng.uniform(-0.95, 0.95, size=2)
    for ctrl in (AdaptiveElasticTubeMPC(pb), HomotheticTubeMPC(pb)):
        d = rng.normal(size=2)
        t = 4.0
        while t > 1e-3 and not ctrl.is_feasible(t * d):
            t *= 0.7
        assume(t > 1e-3)
        x = 0.98 * t * d
        ctrl.reset(x)
        S = ctrl.data["set"]
        checked = 0
        for k in range(4):
            est = ParameterEstimate(theta_hat=rng.uniform(-1, 1, size=2), set=S)
            act = ctrl.act(x, k, est)
            assert act.info.status is SolveStatus.OPTIMAL, ctrl.name
            z_prev = ctrl._z_prev
            w = np.zeros(2) if W is None else rng.uniform(-wbar, wbar, size=2)
            x = system.step(x, act.inputs[0], theta) + w
            # the estimator's update: a smaller set around theta*, theta_hat anywhere in it
            S = _random_subset(rng, S, theta)
            verts = S.vertices
            th_hat = verts[rng.integers(len(verts))]
            changed = ctrl._take_estimate(ParameterEstimate(theta_hat=th_hat, set=S), k + 1)
            ctrl._load(ctrl.qp, ctrl.data)
            ctrl.qp.set_state(x)
            cand = ctrl.qp.shifted_candidate(z_prev, x)
            viol = ctrl.qp.constraint_violation(cand)
            assert viol <= 1e-8 * max(1.0, float(np.max(np.abs(cand)))), (ctrl.name, k, viol)
            checked += changed
            S = ctrl.data["set"]
        assert checked > 0  # the candidate was checked against at least one new set


def test_terminal_update_modes_keep_theorems_3_1_and_3_2():
    """``terminal_update="on_shrink"``/``"never"`` (W_k kept while the set shrinks) keep
    recursive feasibility, the constraints and the cost decrease of Theorem 3.2; fewer
    LMI solves than ``"every_step"``."""
    ex, pb, _ = example()
    F, G = ex.mixed_constraints
    solves = {}
    for mode in ("every_step", "on_shrink", "never"):
        for seed in (0, 1):
            rng = np.random.default_rng(seed)
            theta = 0.9 * rng.uniform(-0.7, 0.7, size=2)
            c = AdaptiveElasticTubeMPC(pb, terminal_update=mode, shrink_threshold=0.3)
            plant = LinearParametricPlant(ex.system, theta_true=theta)
            res = simulate(plant, c, ex.x0, 15, estimator=estimator_for(ex, pb),
                           constraints=ConstraintSpec(mixed=(F, G)), seed=seed)
            check_run(pb, c, res, cost_decrease=True)
            solves[mode, seed] = c.n_terminal_solves
    for seed in (0, 1):
        assert solves["never", seed] == 0
        assert 0 < solves["on_shrink", seed] < solves["every_step", seed]
    with pytest.raises(ValueError, match="terminal_update"):
        AdaptiveElasticTubeMPC(pb, terminal_update="sometimes")
    with pytest.raises(ValueError, match="shrink_threshold"):
        AdaptiveElasticTubeMPC(pb, terminal_update="on_shrink", shrink_threshold=1.5)


def test_set_update_on_shrink_keeps_the_guarantees():
    """``set_update="on_shrink"`` takes up the estimator's set only after it shrank by the
    threshold: fewer set changes, and still no violation, no failed solve, theta* in every
    set used, sets never growing, the cost decrease of Theorem 3.2."""
    ex, pb, _ = example()
    F, G = ex.mixed_constraints
    for make in (lambda m: AdaptiveElasticTubeMPC(pb, set_update=m, shrink_threshold=0.3),
                 lambda m: HomotheticTubeMPC(pb, set_update=m, shrink_threshold=0.3)):
        n_sets = {}
        for mode in ("every_step", "on_shrink"):
            c = make(mode)
            plant = LinearParametricPlant(ex.system, theta_true=ex.theta_true)
            res = simulate(plant, c, ex.x0, 15, estimator=estimator_for(ex, pb),
                           constraints=ConstraintSpec(mixed=(F, G)), seed=0)
            check_run(pb, c, res, cost_decrease=True)
            for S in c.set_history:
                assert S.contains(ex.theta_true, tol=1e-9)
            n_sets[mode] = len(c.set_history)
        assert 1 < n_sets["on_shrink"] < n_sets["every_step"], n_sets
    with pytest.raises(ValueError, match="set_update"):
        HomotheticTubeMPC(pb, set_update="never")
