"""ZonotopicSetMembership, Algorithm 4.1 with (4.3)-(4.5) and (2.16)-(2.17)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.errors import EmptySetError, InconsistentDataError
from ampc.estimation.zonotopic import ZonotopicSetMembership, polytope_diameter
from ampc.models import AffineNonlinearSystem, ch4_nonlinear_example
from ampc.sets import Polytope, Zonotope
from ampc.sim.uncertainty import DriftingParameter


def _ch4() -> tuple[object, Zonotope, Zonotope]:
    ex = ch4_nonlinear_example()
    return ex, Zonotope.from_box(*ex.parameter_box()), Zonotope.from_box(*ex.disturbance_box())


def _run(est, system, x0, v_seq, d_seq, intervals, inputs, check) -> int:
    """Simulate with triggering intervals; call check(t, est) after each update."""
    x, t, n_updates = np.asarray(x0, float), 0, 0
    for H in intervals:
        if t + H > len(v_seq) - 1:
            break
        x_prev = x
        for j in range(H):
            x = system.step(x, inputs[t + j], v_seq[t + j], d_seq[t + j])
        t += H
        if np.max(np.abs(x)) > 20:  # left any region of interest; stop this run
            break
        est.update(x_prev, inputs[t - H : t], x)
        n_updates += 1
        check(t, est)
    return n_updates


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    intervals=st.lists(st.integers(1, 5), min_size=3, max_size=8),
    reading=st.sampled_from(["positive", "symmetric"]),
)
def test_true_parameter_stays_in_every_set(seed: int, intervals: list[int], reading: str) -> None:
    """v_t ∈ V_t at every triggering instant for drifting v respecting the rate bound."""
    ex = ch4_nonlinear_example()
    V = Zonotope.from_box(*ex.parameter_box(reading))
    D = Zonotope.from_box(*ex.disturbance_box())
    rng = np.random.default_rng(seed)
    T = sum(intervals) + 1
    lb, ub = ex.parameter_box(reading)
    v_seq = DriftingParameter(lb, ub, ex.delta_bar).sequence(T, rng)
    d_seq = rng.uniform(-ex.d_max, ex.d_max, (T, 2))
    d_seq[rng.uniform(size=T) < 0.3] = ex.d_max * rng.choice([-1.0, 1.0], (1, 2))  # corners
    inputs = rng.uniform(-1.0, 1.0, (T, 1))
    est = ZonotopicSetMembership(ex.system, V, D, ex.delta_bar)

    def check(t: int, e: ZonotopicSetMembership) -> None:
        assert e.contains(v_seq[t], tol=1e-9), f"v_{t} left V_{t}"
        step = e.steps[-1]
        assert step.propagated.contains(v_seq[t - 1], tol=1e-9)
        assert step.measurement_set.contains(v_seq[t - 1], tol=1e-9)

    n = _run(est, ex.system, rng.uniform(-2, 2, 2), v_seq, d_seq, intervals, inputs, check)
    assert n >= 1


def test_state_sets_contain_the_intermediate_state() -> None:
    """(4.4): every X̂_{t_{k+1}-1, i} contains x_{t_{k+1}-1}."""
    ex, V, D = _ch4()
    rng = np.random.default_rng(3)
    est = ZonotopicSetMembership(ex.system, V, D, ex.delta_bar)
    # a refined, polytopic V_{t_k} from a few periodic updates
    x = np.array([1.0, -1.5])
    v = np.array([0.2, 0.3])
    for _ in range(4):
        u = rng.uniform(-1, 1, 1)
        xn = ex.system.step(x, u, v, rng.uniform(-0.01, 0.01, 2))
        est.update(x, u[None, :], xn)
        x = xn
    U = rng.uniform(-1, 1, (5, 1))
    xs = [x]
    for j in range(5):
        xs.append(ex.system.step(xs[-1], U[j], v, rng.uniform(-0.01, 0.01, 2)))
    X_sets, _ = est.state_sets(est.current_set, x, U)
    assert len(X_sets) == est.current_set.minimal().n_constraints
    for Xi in X_sets:
        assert Xi.contains(xs[4], tol=1e-9)


def test_periodic_update_is_2_16_2_17_exactly() -> None:
    """With t_{k+1} - t_k = 1, Algorithm 4.1 is (2.16)-(2.17) (line 2)."""
    ex, V, D = _ch4()
    est = ZonotopicSetMembership(ex.system, V, D, ex.delta_bar)
    x, u, v = np.array([1.2, -0.7]), np.array([0.4]), np.array([0.2, 0.25])
    xn = ex.system.step(x, u, v, [0.004, -0.009])
    est.update(x, u[None, :], xn)
    # (2.16): L = {v : y - g v ∈ D} with y = x+ - f(x, u); D is the box |d| <= 0.01.
    y, G = xn - ex.system.eval_f(x, u), ex.system.eval_g(x, u)
    L = Polytope(np.vstack([-G, G]), np.r_[0.01 - y, 0.01 + y])
    r = ex.delta_bar
    V0 = V.to_polytope()
    V1 = (V0 & L).minimal().minkowski_sum(Polytope.box([-r, -r], [r, r])) & V0
    assert est.current_set.is_subset(V1, tol=1e-8) and V1.is_subset(est.current_set, tol=1e-6)
    assert est.contains(v)


def _uv_system() -> AffineNonlinearSystem:
    """x+ = x + u v + d (scalar): the input switches the information about v on and off."""
    return AffineNonlinearSystem(lambda x, u: x, lambda x, u: u, 1, 1, 1)


def test_printed_order_of_4_5_loses_the_parameter_the_sound_order_keeps_it() -> None:
    """(4.5) intersects V_{t_k} with information on v_{t_{k+1}-1}: unsound for H > 1."""
    sys = _uv_system()
    V, D, delta = Zonotope.from_box([0.0], [1.0]), Zonotope.from_box([-1e-4], [1e-4]), 0.01
    v = 0.5 + delta * np.arange(8)  # drifts at exactly the rate bound
    x0 = np.array([0.0])
    x1 = sys.step(x0, [1.0], [v[0]], [0.0])
    U = np.array([[0.0], [0.0], [0.0], [0.0], [1.0]])  # only the last step informs v
    x = x1
    for j in range(5):
        x = sys.step(x, U[j], [v[1 + j]], [0.0])
    sound = ZonotopicSetMembership(sys, V, D, delta)
    printed = ZonotopicSetMembership(sys, V, D, delta, order="as_printed")
    for est in (sound, printed):
        est.update(x0, [[1.0]], x1)
        assert est.contains([v[1]])
    sound.update(x1, U, x)
    assert sound.contains([v[6]])
    with pytest.raises(EmptySetError, match="Assumption 4.1"):
        printed.update(x1, U, x)


@pytest.mark.parametrize("interval", [1, 3])
def test_data_breaking_the_rate_bound_raise_naming_the_assumption(interval: int) -> None:
    ex, V, D = _ch4()
    est = ZonotopicSetMembership(ex.system, V, D, ex.delta_bar)
    x = np.array([2.0, -2.0])
    u = np.zeros((interval, 1))
    v_a, v_b = np.array([0.12, 0.12]), np.array([0.33, 0.33])  # jump of 0.21 >> 0.004
    xs = x
    for _ in range(interval):
        xs = ex.system.step(xs, [0.0], v_a, [0.0, 0.0])
    est.update(x, u, xs)
    xn = xs
    for _ in range(interval):
        xn = ex.system.step(xn, [0.0], v_b, [0.0, 0.0])
    with pytest.raises(InconsistentDataError, match="rate bound"):
        est.update(xs, u, xn)


def test_disturbance_outside_D_raises() -> None:
    sys = _uv_system()
    est = ZonotopicSetMembership(
        sys, Zonotope.from_box([0.0], [1.0]), Zonotope.from_box([-0.01], [0.01]), 0.01
    )
    with pytest.raises(InconsistentDataError, match="d_t ∈ D"):
        est.update([0.0], [[0.0]], [0.5])  # u = 0: x+ - x = d = 0.5


def test_disturbance_set_must_contain_the_origin_as_for_the_polytopic_estimator() -> None:
    """As PolytopicSetMembership refuses a W without the origin, D must contain it."""
    from ampc.estimation import PolytopicSetMembership

    sys = _uv_system()
    V = Zonotope.from_box([0.0], [1.0])
    with pytest.raises(ValueError, match="D must contain the origin"):
        ZonotopicSetMembership(sys, V, Zonotope.from_box([0.01], [0.02]), 0.01)
    with pytest.raises(ValueError, match="contain the origin"):
        PolytopicSetMembership(sys, Polytope.box([0.0], [1.0]), Polytope.box([0.01], [0.02]))
    ZonotopicSetMembership(sys, V, Zonotope.from_box([0.0], [0.02]), 0.01)  # on its edge


def test_premises_are_assumption_4_1() -> None:
    ex, V, D = _ch4()
    est = ZonotopicSetMembership(ex.system, V, D, ex.delta_bar)
    p = est.premises
    assert p.parameter_set is est.V_poly  # V as a polytope: the same set, cheaper to test
    lo, hi = ex.disturbance_box()
    corners = np.array([[lo[0], hi[1]], hi, lo, [hi[0], lo[1]]])
    assert np.all(p.disturbance_set.contains(corners))
    assert not np.any(p.disturbance_set.contains(1.01 * corners))
    assert p.parameter_rate == ex.delta_bar and p.rate_norm == float("inf")


def test_estimate_fields_and_reset() -> None:
    ex, V, D = _ch4()
    est = ZonotopicSetMembership(ex.system, V, D, ex.delta_bar)
    e0 = est.estimate
    np.testing.assert_allclose(e0.theta_hat, [0.225, 0.225])
    assert e0.size == pytest.approx(0.25 * np.sqrt(2))
    np.testing.assert_allclose(e0.radius, [0.125, 0.125])
    x = np.array([1.0, 1.0])
    est.update(x, [[0.3]], ex.system.step(x, [0.3], [0.2, 0.2], [0, 0]))
    assert est.estimate.size < e0.size and len(est.steps) == 1
    est.reset()
    assert est.estimate.size == pytest.approx(e0.size) and est.steps == []
    assert polytope_diameter(Polytope.box([0, 0], [3, 4])) == pytest.approx(5.0)


def test_bad_input_is_refused() -> None:
    ex, V, D = _ch4()
    with pytest.raises(TypeError, match="V must be an ampc.sets.Zonotope"):
        ZonotopicSetMembership(ex.system, Polytope.box([0, 0], [1, 1]), D, 0.004)
    with pytest.raises(TypeError, match="D must be an ampc.sets.Zonotope"):
        ZonotopicSetMembership(ex.system, V, Polytope.box([0, 0], [1, 1]), 0.004)
    with pytest.raises(ValueError, match="delta_bar"):
        ZonotopicSetMembership(ex.system, V, D, -0.1)
    with pytest.raises(ValueError, match="V must have dimension 2"):
        ZonotopicSetMembership(ex.system, Zonotope.from_box([0], [1]), D, 0.004)
    with pytest.raises(ValueError, match="order"):
        ZonotopicSetMembership(ex.system, V, D, 0.004, order="other")
    est = ZonotopicSetMembership(ex.system, V, D, 0.004)
    with pytest.raises(ValueError, match="inputs"):
        est.update([0, 0], np.zeros((2, 3)), [0, 0])
    with pytest.raises(ValueError, match="x_prev"):
        est.update([0, np.nan], [[0.0]], [0, 0])


def test_periodic_update_agrees_with_the_polytopic_estimator() -> None:
    """H = 1: the same sets as PolytopicSetMembership ((2.16)-(2.17), Sec. 2.4.1)."""
    from ampc.estimation.polytopic import PolytopicSetMembership

    ex, V, D = _ch4()
    ours = ZonotopicSetMembership(ex.system, V, D, ex.delta_bar)
    theirs = PolytopicSetMembership(ex.system, V.to_polytope(), D.to_polytope(),
                                    drift=ex.delta_bar)
    rng = np.random.default_rng(5)
    x, v = np.array([1.5, -1.0]), np.array([0.2, 0.3])
    for _ in range(6):
        u = rng.uniform(-1, 1, 1)
        xn = ex.system.step(x, u, v, rng.uniform(-0.01, 0.01, 2))
        ours.update(x, u[None, :], xn)
        theirs.update(x, u[None, :], xn)
        a, b = ours.current_set, theirs.estimate.set
        assert a.is_subset(b, tol=1e-7) and b.is_subset(a, tol=1e-7)
        x = xn
