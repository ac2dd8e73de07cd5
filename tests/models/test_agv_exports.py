"""The Ch.6 helpers users need are public (``ampc.models``), ``ALMPC`` builds its own
estimator, and :func:`closed_loop_errors` gives the errors of the Sec. 6.5 indexes."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import ampc.models as models
from ampc.models.agv import AGVPlant, input_error, lemniscate_reference, position_error


def test_the_ch6_error_and_regression_functions_are_exported() -> None:
    for name in ("agv_regression", "input_error", "position_error", "tracking_error",
                 "closed_loop_errors"):
        assert name in models.__all__
        assert getattr(models, name) is getattr(models.agv, name)


def test_closed_loop_errors_are_the_pointwise_errors() -> None:
    ref = lemniscate_reference()
    rng = np.random.default_rng(4)
    M, dt, r = 6, 0.1, 0.55
    X = ref.state(np.arange(M + 1) * dt) + 0.05 * rng.standard_normal((M + 1, 3))
    U = ref.input(np.arange(M) * dt) + 0.05 * rng.standard_normal((M, 2))
    p_e, u_e = models.closed_loop_errors(ref, X, U, dt, r)
    assert p_e.shape == (M + 1, 2) and u_e.shape == (M, 2)
    for i in range(M + 1):
        eta_s = ref.state(i * dt)
        np.testing.assert_array_equal(p_e[i], position_error(X[i], eta_s))
        if i < M:
            u_s = ref.input(i * dt)
            np.testing.assert_array_equal(u_e[i], input_error(U[i], u_s, eta_s[2] - X[i, 2], r))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((np.zeros((3, 3)), np.zeros((3, 2)), 0.1, 0.5), "states must have shape"),
        ((np.zeros((3, 2)), np.zeros((2, 2)), 0.1, 0.5), "states must have shape"),
        ((np.zeros((3, 3)), np.zeros((2, 2)), -0.1, 0.5), "dt"),
        ((np.zeros((3, 3)), np.zeros((2, 2)), 0.1, 0.0), "r"),
        ((np.full((3, 3), np.nan), np.zeros((2, 2)), 0.1, 0.5), "states"),
    ],
)
def test_closed_loop_errors_validates_its_arguments(args, message) -> None:
    with pytest.raises(ValueError, match=message):
        models.closed_loop_errors(lemniscate_reference(), *args)
    with pytest.raises(TypeError, match="PathReference"):
        models.closed_loop_errors("lemniscate", *args)


def test_almpc_default_estimator_is_the_hand_wired_dead_zone_rls_of_alg_6_1() -> None:
    from ampc.control import ALMPC, ALMPCConfig
    from ampc.estimation import DeadZoneRLS

    cfg = ALMPCConfig(solver="sqp", dt=0.1)
    est = ALMPC(cfg, lemniscate_reference()).default_estimator(0.004)
    by_hand = DeadZoneRLS(cfg.r_nominal, cfg.sigma_max, 0.004,
                          functools.partial(models.agv_regression, dt=cfg.dt))
    assert isinstance(est, DeadZoneRLS) and est.noise_bound == by_hand.noise_bound
    # The same estimates along a run of the plant with r* = 0.55.
    plant = AGVPlant(0.55, dt=cfg.dt, disturbance_bound=0.004, seed=2)
    plant.reset(None)
    rng = np.random.default_rng(0)
    x = np.array([0.1, -0.2, 0.3])
    for k in range(30):
        u = rng.uniform([-0.6, -0.39], [0.6, 0.39])
        x_next = plant.step(x, u, k)
        est.update(x, u[None, :], x_next)
        by_hand.update(x, u[None, :], x_next)
        x = x_next
        np.testing.assert_array_equal(est.estimate.theta_hat, by_hand.estimate.theta_hat)
        assert est.estimate.size == by_hand.estimate.size
        assert est.contains(np.array([0.55]))
    assert est.estimate.size < cfg.sigma_max  # it learned something
    with pytest.raises(ValueError, match="noise_bound"):
        ALMPC(cfg, lemniscate_reference()).default_estimator(-1.0)


def test_trigonometric_path_passes_through_its_waypoints_and_refuses_bad_input() -> None:
    """The interpolant of ``trigonometric_path`` meets every waypoint at t = i T / n."""
    import casadi as ca
    import numpy as np
    import pytest

    from ampc.models import trigonometric_path

    for n in (4, 5):  # even (Nyquist term) and odd
        pts = np.array([[np.cos(2 * np.pi * i / n) * (1 + 0.2 * i), np.sin(2 * np.pi * i / n)]
                        for i in range(n)])
        path = trigonometric_path(pts, 8.0)
        for i in range(n):
            xy = [float(ca.evalf(c)) for c in path(ca.DM(8.0 * i / n))]
            np.testing.assert_allclose(xy, pts[i], atol=1e-12)
    with pytest.raises(ValueError, match="points"):
        trigonometric_path(np.zeros((1, 2)), 8.0)
    with pytest.raises(ValueError, match="points"):
        trigonometric_path(np.zeros((4, 3)), 8.0)
    with pytest.raises(ValueError, match="period"):
        trigonometric_path(np.eye(2), 0.0)
