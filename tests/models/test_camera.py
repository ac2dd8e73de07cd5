"""Pinhole camera, virtual frame and image moments (5.2)-(5.4) against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ampc.models.camera import (
    PinholeCamera,
    camera_points,
    euler_from_rotation,
    image_moments,
    moment_area,
    rotation_matrix,
    virtual_plane_from_image,
    virtual_points,
)
from ampc.models.quadrotor import ibvs_dynamics, ibvs_study

STUDY = ibvs_study()
LAM = STUDY.camera.focal_length
TARGETS = STUDY.target_array


def test_rotation_matrix_is_the_printed_zyx_and_inverts():
    eta = np.array([0.1, -0.2, 0.7])
    R = rotation_matrix(*eta)
    Rz = np.array([[np.cos(0.7), -np.sin(0.7), 0], [np.sin(0.7), np.cos(0.7), 0], [0, 0, 1]])
    Ry = np.array([[np.cos(-0.2), 0, np.sin(-0.2)], [0, 1, 0], [-np.sin(-0.2), 0, np.cos(-0.2)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]])
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-15)
    np.testing.assert_allclose(euler_from_rotation(R), eta, atol=1e-14)


def test_a_star_hand_computed_and_printed_value_is_the_initial_depth():
    # a = lambda^2 sum(x^2 + y^2) / Z^2 with sum = 4 (0.25^2 + 0.2^2) = 0.41
    assert STUDY.a_star == pytest.approx(LAM**2 * 0.41 / 1.0**2, rel=1e-12)
    assert STUDY.a_star == pytest.approx(3.2144e-6, rel=1e-12)
    # the printed a* = 3.572e-7 is a at depth 3, i.e. at the initial pose, not the desired
    a0 = LAM**2 * 0.41 / 3.0**2
    assert round(a0, 10) == pytest.approx(3.572e-7, abs=1e-10)
    s_at_desired_with_printed = np.sqrt(3.572e-7 / STUDY.a_star)
    assert s_at_desired_with_printed == pytest.approx(1 / 3, abs=1e-3)  # != s_r3 = 1


def test_s0_printed_is_reproduced_from_the_consistent_pose_not_the_printed_one():
    printed = np.array([0.881, 0.764, 3.0, 0.174])
    s0 = STUDY.moments_at(np.array(STUDY.initial_position), STUDY.initial_yaw)
    np.testing.assert_allclose(np.round(s0, 3), printed, atol=1e-12)
    s_printed_pose = STUDY.moments_at(np.array([1.0, -0.6, -3.0]), -0.17)
    assert np.max(np.abs(s_printed_pose - printed)) > 1.0
    np.testing.assert_allclose(s_printed_pose, [-1.087, 0.422, 3.0, 0.170], atol=1e-3)


def test_desired_pose_gives_s_ref():
    s = STUDY.moments_at(np.array(STUDY.desired_position), 0.0)
    np.testing.assert_allclose(s, STUDY.s_ref, atol=1e-12)


@pytest.mark.parametrize("x, y, Z", [(0.3, -0.2, 1.0), (-1.0, 0.5, 2.0), (0.0, 0.0, 4.0)])
def test_pure_translation(x, y, Z):
    # camera at [x, y, -Z], yaw 0: s = [-x / zbar, -y / zbar, Z / zbar, 0] (zbar = 1)
    s = STUDY.moments_at(np.array([x, y, -Z]), 0.0)
    np.testing.assert_allclose(s, [-x, -y, Z, 0.0], atol=1e-12)


@pytest.mark.parametrize("psi", [-0.5, -0.174, 0.3, 1.2])
def test_yaw_rotation(psi):
    # above the target centre, yaw psi: the target turns by -psi in the image
    s = STUDY.moments_at(np.array([0.0, 0.0, -2.0]), psi)
    np.testing.assert_allclose(s, [0.0, 0.0, 2.0, -psi], atol=1e-12)
    # off-centre: (s1, s2) = R_z(psi)' (-x, -y)
    c, sn = np.cos(psi), np.sin(psi)
    s = STUDY.moments_at(np.array([0.4, -0.3, -1.0]), psi)
    np.testing.assert_allclose(s[:2], [c * -0.4 + sn * 0.3, -sn * -0.4 + c * 0.3], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-1, 1),
    y=st.floats(-1, 1),
    Z=st.floats(0.8, 4),
    phi=st.floats(-0.4, 0.4),
    theta=st.floats(-0.4, 0.4),
    psi=st.floats(-1.0, 1.0),
)
def test_moments_invariant_to_roll_and_pitch(x, y, Z, phi, theta, psi):
    pos = np.array([x, y, -Z])
    pc = camera_points(TARGETS, pos, rotation_matrix(phi, theta, psi))
    real = LAM * pc[:, :2] / pc[:, 2:3]
    s_meas = image_moments(virtual_plane_from_image(real, phi, theta, LAM), STUDY.a_star, LAM)
    np.testing.assert_allclose(s_meas, STUDY.moments_at(pos, psi), atol=1e-9)
    # ... and the real-image moments do depend on roll/pitch (the virtual frame matters)
    if abs(phi) + abs(theta) > 0.1:
        assert np.max(np.abs(image_moments(real, STUDY.a_star, LAM) - s_meas)) > 1e-3


@settings(max_examples=30, deadline=None)
@given(
    x=st.floats(-1, 1),
    y=st.floats(-1, 1),
    Z=st.floats(0.8, 4),
    psi=st.floats(-1.0, 1.0),
    v=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    r=st.floats(-1, 1),
)
def test_kinematics_5_4_match_finite_differences(x, y, Z, psi, v, r):
    pos = np.array([x, y, -Z])
    v_v = np.array(v)
    h = 1e-6

    def s_at(t):
        psi_t = psi + r * t
        v_n = rotation_matrix(0, 0, psi) @ v_v  # constant v^n over the tiny step
        return STUDY.moments_at(pos + t * v_n, psi_t)

    sdot = (s_at(h) - s_at(-h)) / (2 * h)
    f = ibvs_dynamics(np.concatenate([s_at(0.0), v_v]), np.array([0, 0, 0, r]), 1.0)
    np.testing.assert_allclose(sdot, f[:4], atol=1e-6)


def test_pixel_margin_and_view():
    cam = PinholeCamera()
    assert cam.pixel_margin(np.zeros((1, 2))) == pytest.approx(1536.0)
    edge = np.array([[2048 * cam.pixel_size, 0.0]])
    assert cam.pixel_margin(edge) == pytest.approx(0.0, abs=1e-9)
    assert cam.pixel_margin(1.01 * edge) < 0
    np.testing.assert_allclose(cam.from_pixels(cam.to_pixels(edge)), edge)
    assert cam.in_view(np.array([[0.0, 0.0, 1.0]]))
    assert not cam.in_view(np.array([[0.0, 0.0, -1.0]]))
    assert not cam.in_view(np.array([[10.0, 0.0, 1.0]]))


def test_input_validation():
    with pytest.raises(ValueError, match="points_plane"):
        image_moments(np.zeros((1, 2)), 1.0, LAM)
    with pytest.raises(ValueError, match="coincide"):
        image_moments(np.zeros((3, 2)), 1.0, LAM)
    with pytest.raises(ValueError, match="a_star"):
        image_moments(np.eye(2), -1.0, LAM)
    with pytest.raises(ValueError, match="behind"):
        PinholeCamera().project(np.array([[0.0, 0.0, -1.0]]))
    with pytest.raises(ValueError, match="width"):
        PinholeCamera(width=1)
    with pytest.raises(ValueError, match="targets"):
        virtual_points(np.zeros((2, 2)), np.zeros(3), 0.0)
    assert moment_area(np.array([[1.0, 0.0], [-1.0, 0.0]])) == 2.0
