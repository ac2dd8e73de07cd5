"""Vision front end: rendered image -> OpenCV extraction -> moments; lost targets declared."""

from __future__ import annotations

import numpy as np
import pytest

from ampc.models.camera import rotation_matrix
from ampc.models.quadrotor import QuadrotorIBVSPlant, ibvs_study
from ampc.models.vision import RenderSettings, VisionFrontEnd, extract_points, render_image

STUDY = ibvs_study()
TARGETS = STUDY.target_array


@pytest.mark.parametrize(
    "pos, eta",
    [
        ((-1.0, -0.6, -3.0), (0.0, 0.0, -0.174)),
        ((0.0, 0.0, -1.0), (0.1, -0.1, 0.0)),
        ((0.3, 0.2, -1.5), (0.2, 0.05, 0.5)),
    ],
)
def test_extracted_moments_match_exact_ones(pos, eta):
    fe = VisionFrontEnd(STUDY.camera, STUDY.a_star, seed=1)
    s, info = fe(TARGETS, np.array(pos), rotation_matrix(*eta), 0.0)
    assert s is not None and info["n_found"] == 4
    assert np.max(info["pixel_errors"]) < 1.5  # full-sensor pixels
    np.testing.assert_allclose(s, STUDY.moments_at(np.array(pos), eta[2]), atol=5e-3)


def test_noise_free_render_is_centred_on_the_projection():
    st = RenderSettings(noise_std=0.0, blur_sigma=0.0)
    fe = VisionFrontEnd(STUDY.camera, STUDY.a_star, settings=st)
    _, info = fe(TARGETS, np.array([0.1, -0.2, -1.2]), rotation_matrix(0, 0, 0.3), 0.0)
    # rasterisation of the anti-aliased outline: within 0.15 image pixels (0.6 sensor px)
    assert np.max(info["pixel_errors"]) < 0.15 * st.binning


def test_occlusion_is_a_declared_loss():
    fe = VisionFrontEnd(STUDY.camera, STUDY.a_star, occlusions=((1.0, 2.0),))
    s, info = fe(TARGETS, np.array([0.0, 0.0, -1.0]), np.eye(3), 1.5)
    assert s is None and info["reason"].startswith("occluded")
    s, _ = fe(TARGETS, np.array([0.0, 0.0, -1.0]), np.eye(3), 2.5)
    assert s is not None


def test_target_leaving_the_image_is_a_declared_loss():
    fe = VisionFrontEnd(STUDY.camera, STUDY.a_star)
    s, info = fe(TARGETS, np.array([3.0, 0.0, -1.0]), np.eye(3), 0.0)
    assert s is None and "found" in info["reason"]
    # half out: a marker is cut by the border or missing
    st = RenderSettings()
    img = render_image(STUDY.camera, TARGETS, np.array([0.98, 0.0, -1.0]), np.eye(3), st)
    pts, reason = extract_points(img, st, 4)
    assert pts is None and reason


def test_plant_on_vision_records_lost_target_and_keeps_going():
    fe = VisionFrontEnd(STUDY.camera, STUDY.a_star, occlusions=((0.15, 0.35),))
    plant = QuadrotorIBVSPlant(STUDY, feature_source=fe)
    x = plant.initial_measurement
    for k in range(5):
        x = plant.step(x, np.zeros(4), k)
    assert [round(t, 2) for t, _ in plant.log.lost_target_events] == [0.2, 0.3]
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(
        x[:4], STUDY.moments_at(np.array(STUDY.initial_position), STUDY.initial_yaw), atol=5e-3
    )


def test_validation():
    with pytest.raises(ValueError, match="threshold"):
        RenderSettings(threshold=20)
    with pytest.raises(TypeError, match="camera"):
        VisionFrontEnd(object(), 1.0)
    with pytest.raises(ValueError, match="occlusions"):
        VisionFrontEnd(STUDY.camera, 1.0, occlusions=((2.0, 1.0),))
    with pytest.raises(ValueError, match="image"):
        extract_points(np.zeros((4, 4)), RenderSettings(), 4)
