"""The audit checks the premises of the guarantee in the run (prior set, disturbance set,
rate bound): a run that breaks one is without a guarantee, never clean."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.control import ControlAction, Controller, SolveInfo, SolveStatus
from ampc.estimation import PolytopicSetMembership
from ampc.models import LinearParametricPlant, ch3_linear_example
from ampc.sets import Ellipsoid, Polytope
from ampc.sim import Premises, UniformBox, simulate
from ampc.sim.result import PREMISE_KEYS, Audit, audit_status
from ampc.sim.uncertainty import UniformBall

EX = ch3_linear_example()
THETA0 = Ellipsoid.ball(EX.theta_center, EX.theta_radius)


class Feedback(Controller):
    """``u = K x``, repeated ``m`` times (``m > 1``: the steps in between are unsampled)."""

    name = "feedback"

    def __init__(self, m: int = 1) -> None:
        self.m = m

    def reset(self, x0: np.ndarray) -> None:
        pass

    def act(self, x: np.ndarray, k: int, estimate=None) -> ControlAction:
        u = np.clip(np.asarray(EX.K) @ x, -5, 5).reshape(1, -1)
        return ControlAction(np.repeat(u, self.m, axis=0), SolveInfo(SolveStatus.OPTIMAL))


def _premises(wbar: float) -> Premises:
    return Premises(parameter_set=THETA0, disturbance_set=UniformBox.symmetric(wbar, 2))


def test_true_parameter_outside_the_prior_makes_the_run_unguaranteed() -> None:
    steps = 8
    inside = LinearParametricPlant(EX.system, theta_true=np.array([-0.2, 0.5]))
    outside = LinearParametricPlant(EX.system, theta_true=np.array([1.2, 0.5]))  # norm 1.3
    good = simulate(inside, Feedback(), EX.x0, steps, premises=_premises(0.0))
    bad = simulate(outside, Feedback(), EX.x0, steps, premises=_premises(0.0))
    assert good.audit.parameter_outside_prior == 0 and good.audit.clean
    assert good.audit.status == "clean" and good.audit.guaranteed
    assert bad.audit.parameter_outside_prior == steps  # every plant step
    assert bad.audit.assumption_violations == steps
    assert not bad.audit.guaranteed and not bad.audit.clean
    assert bad.audit.status == "unguaranteed"
    # nothing else went wrong: the verdict is the broken premise alone
    assert bad.audit.solver_failures == 0


def test_a_disturbance_beyond_the_declared_set_is_counted_at_every_step_it_happens() -> None:
    wbar, steps = 0.01, 12
    plant = LinearParametricPlant(EX.system, theta_true=np.array([-0.2, 0.5]),
                                  disturbance=UniformBox.symmetric(100 * wbar, 2))
    res = simulate(plant, Feedback(), EX.x0, steps, seed=3, premises=_premises(wbar))
    plant.reset(3)
    expected = sum(not UniformBox.symmetric(wbar, 2).contains(plant.disturbance(k))
                   for k in range(steps))
    assert expected > 0
    assert res.audit.disturbance_outside_set == expected
    assert res.audit.status == "unguaranteed" and not res.audit.clean
    within = simulate(plant, Feedback(), EX.x0, steps, seed=3,
                      premises=_premises(100 * wbar))
    assert within.audit.disturbance_outside_set == 0 and within.audit.clean


def test_every_plant_step_is_checked_also_between_sampling_instants() -> None:
    """A self-triggered controller samples every m-th step; the premises are checked at
    all of them (a disturbance outside W between samples breaks the guarantee too)."""
    steps = 9
    plant = LinearParametricPlant(EX.system, theta_true=np.array([1.2, 0.5]))
    res = simulate(plant, Feedback(m=3), EX.x0, steps, premises=_premises(0.0))
    assert int(res.sampled.sum()) == 3
    assert res.audit.parameter_outside_prior == steps


def test_the_rate_bound_of_a_drifting_parameter_is_checked() -> None:
    steps, rate = 10, 0.01
    theta = np.zeros((steps + 1, 2))  # the audit also reads the parameter at k = steps
    theta[:, 0] = np.linspace(-0.2, 0.2, steps + 1)  # 0.04 per step, beyond the bound
    theta[6:, 1] = 0.3
    plant = LinearParametricPlant(EX.system, theta_true=theta)
    res = simulate(plant, Feedback(), EX.x0, steps,
                   premises=Premises(parameter_set=THETA0, parameter_rate=rate))
    jumps = np.linalg.norm(np.diff(theta[:steps], axis=0), axis=1)  # over the plant steps
    assert res.audit.parameter_rate_exceeded == int(np.sum(jumps > rate)) == steps - 1
    assert res.audit.parameter_outside_prior == 0
    slow = simulate(plant, Feedback(), EX.x0, steps,
                    premises=Premises(parameter_rate=float(jumps.max())))
    assert slow.audit.parameter_rate_exceeded == 0
    # the box norm of the set-membership updates: the jump at k = 6 is (0.04, 0.3), of
    # Euclidean norm 0.3027 > 0.3 but box norm 0.3
    box = simulate(plant, Feedback(), EX.x0, steps,
                   premises=Premises(parameter_rate=0.3, rate_norm=float("inf")))
    euclid = simulate(plant, Feedback(), EX.x0, steps, premises=Premises(parameter_rate=0.3))
    assert box.audit.parameter_rate_exceeded == 0
    assert euclid.audit.parameter_rate_exceeded == 1


def test_the_estimator_declares_its_premises_and_the_caller_may_add_or_override() -> None:
    W = Polytope.box(-0.01 * np.ones(2), 0.01 * np.ones(2))
    prior = Polytope.box(-np.ones(2), np.ones(2))
    plant = LinearParametricPlant(EX.system, theta_true=np.array([-0.2, 0.5]),
                                  disturbance=UniformBox.symmetric(0.01, 2))

    def estimator() -> PolytopicSetMembership:
        return PolytopicSetMembership(EX.system, prior, W)

    declared = estimator().premises
    assert declared.disturbance_set is not None and declared.parameter_rate is None
    res = simulate(plant, Feedback(), EX.x0, 6, estimator=estimator(), seed=1)
    # checked (0, not None) against the estimator's Theta_0 and W
    assert res.audit.parameter_outside_prior == 0
    assert res.audit.disturbance_outside_set == 0
    assert res.audit.parameter_rate_exceeded is None  # no drift declared
    narrow = Premises(disturbance_set=UniformBox.symmetric(0.001, 2))
    res = simulate(plant, Feedback(), EX.x0, 6, estimator=estimator(), seed=1,
                   premises=narrow)
    # the caller's disturbance set replaces the estimator's; the prior is the estimator's
    assert res.audit.disturbance_outside_set > 0
    assert res.audit.parameter_outside_prior == 0


def test_nothing_declared_is_not_checked_rather_than_zero() -> None:
    plant = LinearParametricPlant(EX.system, theta_true=np.array([3.0, 3.0]))
    res = simulate(plant, Feedback(), EX.x0, 4)
    assert all(res.audit.as_dict()[k] is None for k in PREMISE_KEYS)
    assert res.audit.assumption_violations is None and res.audit.guaranteed


def test_premises_and_the_audit_verdict_are_validated() -> None:
    with pytest.raises(ValueError, match="rate_norm"):
        Premises(parameter_rate=0.1, rate_norm=1.0)
    with pytest.raises(ValueError, match="parameter_rate"):
        Premises(parameter_rate=-0.1)
    with pytest.raises(TypeError, match="disturbance_set"):
        Premises(disturbance_set=3.0)
    plant = LinearParametricPlant(EX.system, theta_true=np.array([0.0, 0.0]))
    with pytest.raises(TypeError, match="premises"):
        simulate(plant, Feedback(), EX.x0, 2, premises={"parameter_set": THETA0})
    # one definition of the verdict: Audit.clean agrees with audit_status on the counts
    broken = Audit(parameter_outside_prior=1)
    assert audit_status(broken.as_dict()) == broken.status == "unguaranteed"
    assert audit_status({"constraint_violations": 1, "assumptions_hold": 0}) == "unguaranteed"
    assert audit_status({"constraint_violations": 1, "parameter_outside_prior": 0}) == "unclean"


@settings(max_examples=20, deadline=None)
@given(theta=st.tuples(st.floats(-2, 2), st.floats(-2, 2)), scale=st.floats(0.0, 3.0),
       seed=st.integers(0, 2**31 - 1), steps=st.integers(1, 15))
def test_premise_counts_match_the_plant_sequences(theta, scale, seed, steps) -> None:
    """Each count is the number of plant steps whose true parameter / disturbance lies
    outside the declared set, counted here from the plant's own sequences."""
    wbar = 0.02
    theta = np.array(theta)
    plant = LinearParametricPlant(EX.system, theta_true=theta,
                                  disturbance=UniformBall(scale * wbar, 2))
    premises = Premises(parameter_set=THETA0, disturbance_set=UniformBall(wbar, 2))
    res = simulate(plant, Feedback(), EX.x0, steps, seed=seed, premises=premises)
    plant.reset(seed)
    outside_w = sum(float(np.linalg.norm(plant.disturbance(k))) > wbar + 1e-9
                    for k in range(steps))
    outside_prior = steps * int(float(np.linalg.norm(theta)) > 1.0 + 1e-9)
    assert res.audit.disturbance_outside_set == outside_w
    assert res.audit.parameter_outside_prior == outside_prior
    assert res.audit.guaranteed == (outside_w == 0 and outside_prior == 0)
    assert res.audit.clean == res.audit.guaranteed  # nothing else is checked here
