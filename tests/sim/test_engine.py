"""Tests of the closed-loop engine :func:`ampc.sim.simulate` and its audit."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.control import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.estimation import Estimator, ParameterEstimate
from ampc.models import Plant
from ampc.sim import ConstraintSpec, simulate
from ampc.sim.engine import count_constraint_violations
from ampc.sim.result import PREMISE_KEYS


class Box:
    """Minimal set with ``contains`` (the engine only needs that)."""

    def __init__(self, lo, hi):
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)

    def contains(self, x, tol=1e-9):
        x = np.asarray(x, float)
        return bool(np.all(x >= self.lo - tol) and np.all(x <= self.hi + tol))


class ScalarPlant(Plant):
    """x+ = a x + u + w_k, w uniform in [-wbar, wbar], seeded; theta* = a."""

    n_x = 1
    n_u = 1

    def __init__(self, a=0.9, wbar=0.0, dt=1.0):
        self.a, self.wbar, self.dt = a, wbar, dt
        self.rng = np.random.default_rng(0)
        self.calls: list[int] = []

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)
        self.calls = []

    def step(self, x, u, k):
        self.calls.append(k)
        w = self.rng.uniform(-self.wbar, self.wbar) if self.wbar > 0 else 0.0
        return self.a * x + u + w

    def true_parameter(self, k):
        return np.array([self.a])


class Gain(Controller):
    """u = -g x, repeated ``m`` times (``m > 1`` mimics a self-triggered controller)."""

    n_x = 1
    n_u = 1
    name = "gain"

    def __init__(self, g=0.5, m=1, width=1, status=SolveStatus.OPTIMAL, slack=False):
        self.g, self.m, self.width, self.status, self.slack = g, m, width, status, slack
        self.seen: list[tuple[int, object]] = []

    def reset(self, x0):
        self.seen = []

    def act(self, x, k, estimate=None):
        self.seen.append((k, estimate))
        u = np.full((self.m, self.width), -self.g * x[0])
        return ControlAction(
            u, SolveInfo(self.status, solve_time=1e-3, cost=float(x @ x), slack_active=self.slack)
        )


class IntervalEstimator(Estimator):
    """Estimate that stays a fixed interval; records its update calls."""

    def __init__(self, lo, hi):
        self.lo, self.hi = lo, hi
        self.updates: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def reset(self):
        self.updates = []

    def update(self, x_prev, inputs, x):
        self.updates.append((x_prev.copy(), inputs.copy(), x.copy()))

    @property
    def estimate(self):
        return ParameterEstimate(np.array([(self.lo + self.hi) / 2]), size=self.hi - self.lo)

    def contains(self, theta, tol=1e-9):
        return bool(self.lo - tol <= float(theta[0]) <= self.hi + tol)


def test_periodic_trajectory_matches_hand_recursion():
    plant, ctrl = ScalarPlant(a=0.9), Gain(g=0.5)
    res = simulate(plant, ctrl, [2.0], 5)
    x = [2.0]
    for _ in range(5):
        x.append(0.9 * x[-1] - 0.5 * x[-1])
    np.testing.assert_allclose(res.state[:, 0], x)
    np.testing.assert_allclose(res.input[:, 0], -0.5 * np.array(x[:-1]))
    assert res.sampled.all() and res.steps == 5
    assert res.time.shape == (6,) and res.solve_time.shape == (5,)
    assert list(res.solver_status) == [SolveStatus.OPTIMAL] * 5
    np.testing.assert_allclose(res.cost, np.array(x[:-1]) ** 2)
    assert res.theta_hat is None and res.set_size is None
    assert res.true_parameter.shape == (6, 1)
    assert res.metrics["number_of_solves"] == 5
    assert res.metrics["average_sampling_interval"] == 1.0
    assert res.controller == "gain" and len(res.infos) == 5


def test_self_triggered_rows_are_applied_open_loop_and_truncated():
    plant, ctrl = ScalarPlant(a=1.0, dt=0.1), Gain(g=0.25, m=3)
    est = IntervalEstimator(0.5, 1.5)
    res = simulate(plant, ctrl, [1.0], 7, estimator=est)
    # samples at 0, 3, 6; the last action is truncated to one step
    assert list(np.flatnonzero(res.sampled)) == [0, 3, 6]
    assert [k for k, _ in ctrl.seen] == [0, 3, 6]
    assert plant.calls == list(range(7))
    # inputs are held between samples (open loop), computed from the sampled state
    np.testing.assert_allclose(res.input[:3, 0], -0.25 * res.state[0, 0])
    np.testing.assert_allclose(res.input[3:6, 0], -0.25 * res.state[3, 0])
    # estimator updates at 3, 6 and at the end (7), with the inputs applied since
    assert [u.shape[0] for _, u, _ in est.updates] == [3, 3, 1]
    np.testing.assert_allclose(est.updates[0][0], res.state[0])
    np.testing.assert_allclose(est.updates[0][2], res.state[3])
    np.testing.assert_allclose(est.updates[2][2], res.state[7])
    assert res.theta_hat.shape == (4, 1) and res.set_size.shape == (4,)
    assert res.solve_time.shape == (3,)
    assert res.metrics["average_sampling_interval"] == pytest.approx(0.7 / 3)
    np.testing.assert_allclose(res.time, 0.1 * np.arange(8))
    assert isinstance(ctrl.seen[1][1], ParameterEstimate)


def test_estimator_containment_is_counted():
    plant = ScalarPlant(a=0.9)
    ok = simulate(plant, Gain(), [1.0], 4, estimator=IntervalEstimator(0.8, 1.0))
    assert ok.audit.estimator_excluded_truth == 0
    bad = simulate(plant, Gain(), [1.0], 4, estimator=IntervalEstimator(0.0, 0.5))
    # S + 1 = 5 instants (before the first decision and after each update)
    assert bad.audit.estimator_excluded_truth == 5
    assert bad.audit.as_dict()["estimator_excluded_truth"] == 5


class NoTruthPlant(ScalarPlant):
    """A plant that reports no true parameter (nothing for the audit to check)."""

    def true_parameter(self, k):
        return None


def test_without_an_estimator_or_a_truth_the_containment_audit_is_not_checked():
    res = simulate(ScalarPlant(a=0.9), Gain(), [1.0], 4)
    assert res.audit.estimator_excluded_truth is None
    assert res.audit.as_dict()["estimator_excluded_truth"] is None
    assert res.audit.clean  # not checked is not a failure
    blind = simulate(NoTruthPlant(a=0.9), Gain(), [1.0], 4,
                     estimator=IntervalEstimator(0.0, 0.5))  # would exclude 0.9
    assert blind.audit.estimator_excluded_truth is None
    # With both it is a count, zero included.
    ok = simulate(ScalarPlant(a=0.9), Gain(), [1.0], 4, estimator=IntervalEstimator(0.8, 1.0))
    assert ok.audit.as_dict()["estimator_excluded_truth"] == 0


class NeedsEstimate(Gain):
    """A controller that declares it cannot act without an estimate."""

    requires_estimate = True
    name = "needs-estimate"


def test_a_controller_requiring_an_estimate_is_refused_without_an_estimator():
    from ampc.control import Controller

    assert Controller.requires_estimate is False and Gain.requires_estimate is False
    plant, ctrl = ScalarPlant(a=0.9), NeedsEstimate()
    plant.calls, ctrl.seen = ["untouched"], ["untouched"]  # reset() would clear them
    with pytest.raises(ValueError, match=r"^estimator is required: controller "
                                         r"'needs-estimate' \(NeedsEstimate\)"):
        simulate(plant, ctrl, [1.0], 4)
    assert plant.calls == ["untouched"] and ctrl.seen == ["untouched"]  # before any work
    res = simulate(plant, ctrl, [1.0], 4, estimator=IntervalEstimator(0.8, 1.0))
    assert res.steps == 4 and all(isinstance(e, ParameterEstimate) for _, e in ctrl.seen)


def test_input_violation_is_counted():
    # u = -2 x from x0 = 1 with a = 1: x = 1, -1, 1, ... u = -2, 2, ... |u| <= 1.5 broken
    cons = ConstraintSpec(input=Box([-1.5], [1.5]))
    res = simulate(ScalarPlant(a=1.0), Gain(g=2.0), [1.0], 4, constraints=cons)
    assert res.audit.constraint_violations == 4
    fine = simulate(ScalarPlant(a=1.0), Gain(g=1.0), [1.0], 4, constraints=cons)
    assert fine.audit.constraint_violations == 0
    assert res.audit.tolerances["constraint"] == cons.tol


def test_without_constraints_the_constraint_audit_is_not_checked_rather_than_zero():
    # u = -2 x breaks |u| <= 1.5 at every step: unchecked, that must not read as "0 violations".
    res = simulate(ScalarPlant(a=1.0), Gain(g=2.0), [1.0], 4)
    assert res.audit.constraint_violations is None
    assert res.audit.as_dict()["constraint_violations"] is None
    assert count_constraint_violations(res.state, res.input, None) is None
    assert res.audit.clean  # nothing checked failed; "not checked" is reported as such
    counts = res.audit.as_dict()
    # no estimator and no premises either: those checks are "not checked" too, the rest
    # counted
    assert counts["estimator_excluded_truth"] is None
    assert all(counts[k] is None for k in PREMISE_KEYS)
    assert all(isinstance(counts[k], int) for k in counts
               if k not in ("constraint_violations", "estimator_excluded_truth", *PREMISE_KEYS))
    checked = simulate(ScalarPlant(a=1.0), Gain(g=2.0), [1.0], 4,
                       constraints=ConstraintSpec(input=Box([-1.5], [1.5])))
    assert checked.audit.constraint_violations == 4 and not checked.audit.clean


def test_final_state_and_mixed_constraints_are_checked():
    x = np.array([[0.0], [0.0], [5.0]])
    u = np.array([[0.0], [0.0]])
    assert count_constraint_violations(x, u, ConstraintSpec(state=Box([-1], [1]))) == 1
    mixed = ConstraintSpec(mixed=(np.array([[1.0]]), np.array([[1.0]])))
    assert count_constraint_violations(np.array([[0.5], [0.0]]), np.array([[0.6]]), mixed) == 1
    tol = ConstraintSpec(mixed=(np.array([[1.0]]), np.array([[1.0]])), tol=1e-3)
    assert count_constraint_violations(np.array([[0.5], [0.0]]), np.array([[0.5005]]), tol) == 0


def test_fallbacks_and_slack_are_counted():
    res = simulate(ScalarPlant(), Gain(status=SolveStatus.FALLBACK, slack=True), [1.0], 3)
    assert res.audit.solver_failures == 3 and res.audit.slack_steps == 3
    assert res.metrics["solver_failures"] == 3


def test_same_seed_same_run_and_progress_bar():
    a = simulate(ScalarPlant(wbar=0.1), Gain(), [1.0], 20, seed=3, progress=True)
    b = simulate(ScalarPlant(wbar=0.1), Gain(), [1.0], 20, seed=3)
    c = simulate(ScalarPlant(wbar=0.1), Gain(), [1.0], 20, seed=4)
    np.testing.assert_array_equal(a.state, b.state)
    assert not np.allclose(a.state, c.state)


def test_weights_give_cost_metrics():
    res = simulate(ScalarPlant(), Gain(), [1.0], 5, weights=(np.eye(1), np.eye(1)))
    c = float(np.sum(res.state**2) + np.sum(res.input**2))
    assert res.metrics["cumulative_cost"] == pytest.approx(c)
    assert res.metrics["average_cost"] == pytest.approx(c / 5)


def test_wrong_input_width_names_the_controller():
    with pytest.raises(ValueError, match="controller 'gain'"):
        simulate(ScalarPlant(), Gain(width=2), [1.0], 3)


@pytest.mark.parametrize(
    ("x0", "steps", "match"),
    [
        ([1.0, 2.0], 3, "x0"),
        ([np.nan], 3, "x0"),
        ([1.0], 0, "steps"),
        ([1.0], 2.5, "steps"),
    ],
)
def test_input_validation(x0, steps, match):
    with pytest.raises(ValueError, match=match):
        simulate(ScalarPlant(), Gain(), x0, steps)


def test_controller_must_return_a_control_action():
    class Bad(Gain):
        def act(self, x, k, estimate=None):
            return np.zeros((1, 1))

    with pytest.raises(TypeError, match="controller 'gain' returned ndarray"):
        simulate(ScalarPlant(), Bad(), [1.0], 3)


def test_type_validation():
    with pytest.raises(TypeError, match="plant"):
        simulate(object(), Gain(), [1.0], 3)
    with pytest.raises(TypeError, match="controller"):
        simulate(ScalarPlant(), object(), [1.0], 3)
    with pytest.raises(TypeError, match="estimator"):
        simulate(ScalarPlant(), Gain(), [1.0], 3, estimator=object())


class GrowingInterval(IntervalEstimator):
    """An interval that widens at every update (upper end +0.1)."""

    def update(self, x_prev, inputs, x):
        super().update(x_prev, inputs, x)
        self.hi += 0.1


def test_set_growth_is_counted_only_for_estimators_that_promise_monotone_sets():
    plant = ScalarPlant(a=0.9)
    drifting = simulate(plant, Gain(), [1.0], 4, estimator=GrowingInterval(0.8, 1.0))
    assert drifting.audit.set_growth_steps == 0  # growth allowed (set_monotone False)

    class Monotone(GrowingInterval):
        set_monotone = True

    promised = simulate(plant, Gain(), [1.0], 4, estimator=Monotone(0.8, 1.0))
    assert promised.audit.set_growth_steps == 4  # every one of the 4 updates grew it
    steady = IntervalEstimator(0.8, 1.0)
    steady.set_monotone = True
    assert simulate(plant, Gain(), [1.0], 4, estimator=steady).audit.set_growth_steps == 0
