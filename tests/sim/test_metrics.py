"""Tests of :mod:`ampc.sim.metrics` (index conventions of Sec. 3.5 and 6.5)."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.sim import metrics as m


def test_cumulative_cost_by_hand():
    x = np.array([[1.0, 2.0], [0.0, 1.0], [0.0, 0.0]])
    u = np.array([[3.0], [1.0]])
    Q = np.diag([1.0, 2.0])
    # x: 1 + 8 + 2 = 11; u: 2*(9 + 1) = 20
    assert m.cumulative_quadratic_cost(x, u, Q, 2.0) == pytest.approx(31.0)


def test_average_cost_divides_by_number_of_steps():
    # T = 2 steps: states x_0..x_2 (3 terms), inputs u_0, u_1; divide by T = 2
    x = np.array([[1.0], [1.0], [1.0]])
    u = np.array([[1.0], [1.0]])
    assert m.average_quadratic_cost(x, u, np.eye(1), 1.0) == pytest.approx(5 / 2)
    # an input log with T+1 rows is summed completely
    assert m.average_quadratic_cost(x, np.ones((3, 1)), np.eye(1), 1.0) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="rows"):
        m.average_quadratic_cost(x, np.ones((5, 1)), np.eye(1), 1.0)
    with pytest.raises(ValueError, match="two states"):
        m.average_quadratic_cost(np.ones((1, 1)), np.ones((0, 1)), np.eye(1), 1.0)


def test_mse_sums_m_plus_one_terms_over_m():
    e = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])  # M = 2
    assert m.mse(e) == pytest.approx((1 + 4 + 2) / 2)
    assert m.mse(np.array([1.0, 3.0])) == pytest.approx(10.0)  # 1-D: scalar errors
    with pytest.raises(ValueError, match="two rows"):
        m.mse(np.ones((1, 2)))


def test_sampling_metrics():
    s = np.array([True, False, False, True, False, True])
    assert m.number_of_solves(s) == 3
    assert m.average_sampling_interval(s, 0.1) == pytest.approx(0.2)
    assert m.number_of_solves([1, 0, 1]) == 2
    with pytest.raises(ValueError, match="dt"):
        m.average_sampling_interval(s, 0.0)
    with pytest.raises(ValueError, match="no sampling"):
        m.average_sampling_interval(np.zeros(3, bool))
    with pytest.raises(ValueError, match="boolean"):
        m.number_of_solves(np.array([0.5, 1.0]))


def test_solve_time_stats():
    t = np.arange(1, 101) * 1e-3
    s = m.solve_time_stats(t)
    assert s["median_ms"] == pytest.approx(50.5)
    assert s["p95_ms"] == pytest.approx(np.percentile(np.arange(1, 101), 95))
    assert s["max_ms"] == pytest.approx(100.0)
    with pytest.raises(ValueError, match="empty"):
        m.solve_time_stats([])
    with pytest.raises(ValueError, match="non-negative"):
        m.solve_time_stats([-1.0])


def test_argument_validation():
    with pytest.raises(ValueError, match="Q"):
        m.cumulative_quadratic_cost(np.ones((2, 2)), np.ones((1, 1)), np.eye(3), 1.0)
    with pytest.raises(ValueError, match="R"):
        m.cumulative_quadratic_cost(np.ones((2, 2)), np.ones((1, 1)), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="x"):
        m.cumulative_quadratic_cost(np.full((2, 2), np.nan), np.ones((1, 1)), np.eye(2), 1.0)
    with pytest.raises(ValueError, match="e"):
        m.mse(np.ones((2, 2, 2)))


def _loop(schedule, steps):
    """A closed loop whose controller holds its input for ``schedule[j]`` steps at its
    ``j``-th decision (cycling), like a self-triggered MPC."""
    from ampc.control import ControlAction, Controller, SolveInfo, SolveStatus
    from ampc.models import Plant
    from ampc.sim import simulate

    class Integrator(Plant):
        n_x = n_u = 1

        def reset(self, seed=None):
            pass

        def step(self, x, u, k):
            return x + u

        def true_parameter(self, k):
            return None

    class Scheduled(Controller):
        n_x = n_u = 1

        def reset(self, x0):
            self.j = 0

        def act(self, x, k, estimate=None):
            m_j = schedule[self.j % len(schedule)]
            self.j += 1
            return ControlAction(np.full((m_j, 1), -0.1 * x[0]),
                                 SolveInfo(SolveStatus.OPTIMAL, solve_time=1e-4))

    return simulate(Integrator(), Scheduled(), [1.0], steps)


def test_average_triggering_interval_is_plant_steps_per_decision():
    # decisions at k = 0, 1, 5, 7, 8; the last one (4 steps asked) is cut to 1 step
    res = _loop([1, 4, 2], 9)
    np.testing.assert_array_equal(np.flatnonzero(res.sampled), [0, 1, 5, 7, 8])
    assert len(res.solve_time) == 5 == m.number_of_solves(res.sampled)
    assert m.average_triggering_interval(res) == pytest.approx(9 / 5)
    # only the intervals that ended at a next decision: 1, 4, 2, 1
    assert m.average_triggering_interval(res, complete_only=True) == pytest.approx(2.0)
    # the same number as the engine's average sampling interval with dt = 1
    assert m.average_triggering_interval(res) == res.metrics["average_sampling_interval"]
    periodic = _loop([1], 6)
    assert m.average_triggering_interval(periodic) == 1.0
    assert m.average_triggering_interval(periodic, complete_only=True) == 1.0


def test_average_triggering_interval_validates_its_input():
    with pytest.raises(TypeError, match="SimulationResult"):
        m.average_triggering_interval(np.ones(4, dtype=bool))
    one = _loop([5], 3)  # a single decision covers the whole run
    assert m.average_triggering_interval(one) == 3.0
    with pytest.raises(ValueError, match="at least two sampling instants"):
        m.average_triggering_interval(one, complete_only=True)
