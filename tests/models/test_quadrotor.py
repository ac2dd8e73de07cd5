"""Quadrotor rigid body (5.1), desired attitude (Sec. 5.2.3), inner loop and the plant."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.models.camera import camera_to_virtual, rotation_matrix
from ampc.models.quadrotor import (
    AccelerationDisturbance,
    QuadrotorIBVSPlant,
    QuadrotorParameters,
    desired_attitude,
    ibvs_dynamics,
    ibvs_study,
    rigid_body_derivative,
    rigid_body_state,
    rk4_step,
)

PARAMS = QuadrotorParameters()
STUDY = ibvs_study()


def test_hover_is_an_equilibrium_and_free_fall_accelerates_at_g():
    x = rigid_body_state(np.array([0.0, 0.0, -1.0]), attitude=np.array([0, 0, 0.4]))
    d = rigid_body_derivative(x, PARAMS.mass * PARAMS.gravity, np.zeros(3), PARAMS)
    np.testing.assert_allclose(d, 0.0, atol=1e-14)
    d = rigid_body_derivative(x, 0.0, np.zeros(3), PARAMS)
    np.testing.assert_allclose(d[3:6], [0, 0, PARAMS.gravity])


def test_rk4_keeps_a_rotation_and_integrates_a_spin():
    x = rigid_body_state(np.zeros(3), rates=np.array([0.0, 0.0, 1.0]))
    for _ in range(1000):
        x = rk4_step(x, 1e-3, PARAMS.mass * PARAMS.gravity, np.zeros(3), PARAMS)
    R = x[6:15].reshape(3, 3)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R, rotation_matrix(0, 0, 1.0), atol=1e-9)


@pytest.mark.parametrize("phi, theta, t_over_m", [(0.1, -0.2, 9.0), (-0.3, 0.25, 11.0)])
def test_desired_attitude_inverts_h(phi, theta, t_over_m):
    g = PARAMS.gravity
    h = g * np.array([0, 0, 1.0]) - camera_to_virtual(phi, theta) @ np.array([0, 0, 1.0]) * t_over_m
    p, t, a = desired_attitude(h, g)
    assert (p, t, a) == pytest.approx((phi, theta, t_over_m), abs=1e-12)
    with pytest.raises(ValueError, match="h3"):
        desired_attitude(np.array([0, 0, g + 1]), g)


def test_disturbance_is_bounded_and_seeded():
    d = AccelerationDisturbance(0.015, hold=0.1)
    d.reset(3)
    a = np.array([d(0.05 * i) for i in range(200)])
    assert np.max(np.linalg.norm(a, axis=1)) <= 0.015 + 1e-15
    d.reset(3)
    np.testing.assert_array_equal(a, np.array([d(0.05 * i) for i in range(200)]))
    c = AccelerationDisturbance(0.015, kind="constant")
    c.reset(1)
    assert np.linalg.norm(c(3.0)) == pytest.approx(0.015)
    with pytest.raises(ValueError, match="kind"):
        AccelerationDisturbance(0.01, kind="gust")


def test_plant_starts_at_s0_and_hovers_under_zero_input():
    plant = QuadrotorIBVSPlant(STUDY)
    x = plant.initial_measurement
    np.testing.assert_allclose(np.round(x[:4], 3), [0.881, 0.764, 3.0, 0.174])
    for k in range(10):
        x = plant.step(x, np.zeros(4), k)
    np.testing.assert_allclose(x, plant.initial_measurement, atol=1e-6)


def test_plant_follows_the_ibvs_model_over_one_interval():
    # the inner loop makes the rigid body realise (5.6) closely: compare with a fine
    # integration of the IBVS model under the same input from the same measured state
    plant = QuadrotorIBVSPlant(STUDY)
    x = plant.initial_measurement
    u = np.array([0.2, -0.5, -1.0, 0.3])
    for k in range(5):  # settle attitudes
        x = plant.step(x, u, k)
    xm = x.copy()
    for _ in range(100):
        xm = xm + 1e-3 * ibvs_dynamics(xm, u, STUDY.desired_depth)
    x = plant.step(x, u, 5)
    assert np.max(np.abs(x - xm)) < 5e-3
    assert plant.log.interval_min_margin[-1] > 0


def test_plant_validates():
    with pytest.raises(TypeError, match="study"):
        QuadrotorIBVSPlant(object())
    plant = QuadrotorIBVSPlant(STUDY)
    with pytest.raises(ValueError, match="u"):
        plant.step(plant.initial_measurement, np.zeros(3), 0)


def test_camera_tilt_from_input_is_the_desired_attitude_of_sec_5_2_3():
    import casadi as ca

    from ampc.models.quadrotor import camera_tilt_from_input

    rng = np.random.default_rng(4)
    h_sym = ca.SX.sym("h", 3)
    fun = ca.Function("tilt", [h_sym], [camera_tilt_from_input(h_sym, PARAMS.gravity)])
    for _ in range(50):
        h = rng.uniform(-2.0, 2.0, 3)
        phi, theta, _ = desired_attitude(h, PARAMS.gravity)
        R = camera_tilt_from_input(h, PARAMS.gravity)
        np.testing.assert_allclose(R, camera_to_virtual(phi, theta), atol=1e-14)
        np.testing.assert_allclose(np.array(fun(h)), R, atol=1e-14)  # same formula in CasADi
        a = h - PARAMS.gravity * np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(R[:, 2], -a / np.linalg.norm(a), atol=1e-14)  # thrust axis


def _random_axis_rotation(rng: np.random.Generator, angle: float) -> np.ndarray:
    k = rng.normal(size=3)
    k /= np.linalg.norm(k)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def test_real_image_visibility_is_sound_and_close_to_the_true_field_of_view():
    """c(x, u) >= 0 implies every target point inside the real image, for every camera
    attitude within ``attitude_margin`` of the one the input commands; and it is not much
    more conservative than the exact field of view (sampled poses)."""
    from ampc.models.camera import camera_points, yaw_rotation
    from ampc.models.quadrotor import camera_tilt_from_input, real_image_visibility

    cam, T = STUDY.camera, STUDY.target_array
    rho = float(np.max(np.linalg.norm(T[:, :2] - T[:, :2].mean(axis=0), axis=1)))
    rng = np.random.default_rng(7)
    kept = exact = 0
    for beta in (0.0, 0.05):
        for _ in range(3000):
            pos = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), -rng.uniform(0.7, 4)])
            psi = rng.uniform(-1.0, 1.0)
            h = rng.uniform(-1.0, 1.0, 3) * np.array(STUDY.u_max[:3])
            s = STUDY.moments_at(pos, psi)
            c = real_image_visibility(
                np.r_[s, 0.0, 0.0, 0.0], np.r_[h, 0.0], camera=cam,
                gravity=PARAMS.gravity, desired_depth=STUDY.desired_depth,
                target_radius=rho, attitude_margin=beta,
            )
            R_cv = camera_tilt_from_input(h, PARAMS.gravity)
            if beta > 0:  # a real attitude up to beta away from the commanded one
                R_cv = R_cv @ _random_axis_rotation(rng, beta * rng.uniform())
            pc = camera_points(T, pos, yaw_rotation(psi) @ R_cv)
            inside = bool(np.all(pc[:, 2] > 0)) and cam.pixel_margin(
                cam.focal_length * pc[:, :2] / pc[:, 2:3]
            ) >= 0
            if c.min() >= 0:
                assert inside, (pos, psi, h, beta)
                kept += beta == 0.0
            exact += beta == 0.0 and inside
    assert kept >= 0.9 * exact  # the disc and the angle bound cost little
