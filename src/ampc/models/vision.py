"""A camera front end for Ch.5: render the image, extract the target points, compute ``s``.

This is the measurement chain of the thesis's experiment (Sec. 5.4.2: OpenCV extracts the
target points from the captured image, the image moments (5.3) are computed from them),
run on a simulated camera:

* :func:`render_image` -- the pinhole model (5.2) on a pixel grid: each target point is a
  flat disc marker on the ground whose projected outline is filled with anti-aliasing,
  then Gaussian optical blur and additive Gaussian sensor noise, 8-bit;
* :func:`extract_points` -- OpenCV: fixed threshold, connected components, intensity-
  weighted (sub-pixel) centroids of the blobs; a wrong number of blobs or a blob cut by the
  image border is a *lost target* (returned as ``None`` with the reason);
* :class:`VisionFrontEnd` -- the feature source of
  :class:`~ampc.models.quadrotor.QuadrotorIBVSPlant`: render, extract, back to metres,
  into the virtual image plane with the IMU roll and pitch, moments (5.3); it records
  the extraction error (pixels of the full sensor) against the exact projections, and
  declared occlusion intervals (a test of the lost-target path).

The front end processes a binned frame (``binning`` x ``binning`` sensor pixels per image
pixel; default 4, i.e. 1024 x 768 for the 4096 x 3072 sensor of
:class:`~ampc.models.camera.PinholeCamera`), the usual video mode of such a camera; the
field of view is the full sensor's.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ampc._validation import as_int, as_rng, as_scalar
from ampc.models.camera import (
    PinholeCamera,
    camera_points,
    euler_from_rotation,
    image_moments,
    virtual_plane_from_image,
)

__all__ = ["RenderSettings", "VisionFrontEnd", "extract_points", "render_image"]


@dataclass(frozen=True)
class RenderSettings:
    """Rendering and extraction settings (image-pixel units are binned pixels).

    Attributes
    ----------
    binning
        Sensor pixels per image pixel along each axis.
    marker_radius
        Radius (m) of the disc marker at each target point.
    blur_sigma
        Standard deviation (image pixels) of the Gaussian optical blur.
    noise_std
        Standard deviation (gray levels) of the additive sensor noise.
    background, foreground
        Gray levels of the ground and of the markers.
    threshold
        Binarisation threshold (gray level).
    min_area
        Smallest blob (image pixels) counted as a marker.
    outline_points
        Points of the projected marker outline.
    """

    binning: int = 4
    marker_radius: float = 0.03
    blur_sigma: float = 1.0
    noise_std: float = 4.0
    background: int = 40
    foreground: int = 210
    threshold: int = 125
    min_area: int = 4
    outline_points: int = 24

    def __post_init__(self) -> None:
        as_int("binning", self.binning)
        as_scalar("marker_radius", self.marker_radius, positive=True)
        as_scalar("blur_sigma", self.blur_sigma, nonnegative=True)
        as_scalar("noise_std", self.noise_std, nonnegative=True)
        if not 0 <= self.background < self.threshold < self.foreground <= 255:
            raise ValueError(
                "need 0 <= background < threshold < foreground <= 255, got "
                f"{self.background}, {self.threshold}, {self.foreground}"
            )
        as_int("min_area", self.min_area)
        as_int("outline_points", self.outline_points, minimum=8)


def _image_shape(camera: PinholeCamera, settings: RenderSettings) -> tuple[int, int]:
    return camera.height // settings.binning, camera.width // settings.binning


def render_image(
    camera: PinholeCamera,
    targets: np.ndarray,
    position: np.ndarray,
    R: np.ndarray,
    settings: RenderSettings,
    rng: np.random.Generator | None = None,
    occluded: bool = False,
) -> np.ndarray:
    """The 8-bit image the camera takes at pose ``(position, R)`` (shape ``(H, W)``).

    Each marker outline (a circle of ``marker_radius`` around the target point, in the
    target plane) is projected with (5.2) and filled (anti-aliased, 1/16-pixel precision);
    parts behind the camera are skipped. ``occluded=True`` renders the ground only.
    """
    H, W = _image_shape(camera, settings)
    img = np.full((H, W), settings.background, dtype=np.uint8)
    if not occluded:
        phi = np.linspace(0.0, 2 * np.pi, settings.outline_points, endpoint=False)
        ring = settings.marker_radius * np.column_stack([np.cos(phi), np.sin(phi), 0 * phi])
        scale = 1.0 / (camera.pixel_size * settings.binning)
        polys = []
        for p in np.asarray(targets, dtype=float):
            pc = camera_points(p + ring, position, R)
            if np.any(pc[:, 2] <= 1e-6):
                continue
            q = camera.focal_length * pc[:, :2] / pc[:, 2:3] * scale + np.array([W / 2, H / 2])
            # continuous coordinate c (pixel i covers [i, i+1)) is OpenCV's c - 0.5
            polys.append(np.round((q - 0.5) * 16).astype(np.int32))
        if polys:
            cv2.fillPoly(img, polys, int(settings.foreground), lineType=cv2.LINE_AA, shift=4)
    out: np.ndarray = img.astype(np.float32)
    if settings.blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), settings.blur_sigma)
    if settings.noise_std > 0:
        gen = rng if rng is not None else np.random.default_rng(0)
        noise = np.empty((H, W), np.float32)
        cv2.setRNGSeed(int(gen.integers(0, 2**31 - 1)))
        # OpenCV takes scalars for mean/stddev; its stubs ask for arrays.
        cv2.randn(noise, 0.0, float(settings.noise_std))  # type: ignore[call-overload]
        out = out + noise
    return np.clip(out, 0, 255).astype(np.uint8)


def extract_points(
    image: np.ndarray, settings: RenderSettings, expected: int
) -> tuple[np.ndarray | None, str]:
    """Marker centroids (image pixels, ``(expected, 2)``, column/row) or ``None`` + reason.

    Threshold at ``settings.threshold``, 8-connected components of at least ``min_area``
    pixels, centroid of ``(gray - background)`` over each component's pixels (sub-pixel).
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"image must be a 2-D uint8 array, got {img.dtype} {img.shape}")
    _, bw = cv2.threshold(img, settings.threshold, 255, cv2.THRESH_BINARY)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(bw, connectivity=8)
    H, W = img.shape
    keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= settings.min_area]
    if len(keep) != expected:
        return None, f"found {len(keep)} markers, expected {expected}"
    pts = []
    for i in keep:
        x, y, w, h = (int(stats[i, j]) for j in (0, 1, 2, 3))
        if x == 0 or y == 0 or x + w >= W or y + h >= H:
            return None, "a marker is cut by the image border"
        roi = (labels[y : y + h, x : x + w] == i) * (
            img[y : y + h, x : x + w].astype(float) - settings.background
        )
        m = cv2.moments(roi.astype(np.float32))
        if m["m00"] <= 0:
            return None, "empty marker"
        # pixel (i, j) covers [i, i+1): its centre is at i + 0.5
        pts.append([x + m["m10"] / m["m00"] + 0.5, y + m["m01"] / m["m00"] + 0.5])
    return np.array(pts), ""


class VisionFrontEnd:
    """Feature source of the IBVS plant: image -> target points -> ``s`` (5.3).

    Call signature ``front_end(targets, position, R, t) -> (s or None, info)``; ``info``
    holds ``n_found``, ``pixel_errors`` (full-sensor pixels, each extracted point against
    the nearest exact projection of a target point), ``reason`` when lost, and the image
    when ``keep_images`` is set.

    Parameters
    ----------
    camera, a_star
        The camera and ``a*`` of (5.3).
    settings
        :class:`RenderSettings`.
    occlusions
        Time intervals ``[(t0, t1), ...]`` in which the target is hidden (declared loss).
    imu_noise
        Standard deviation (rad) of the roll/pitch used to build the virtual plane.
    keep_images
        Keep each rendered image in ``info["image"]`` (memory: ~0.8 MB per frame).
    seed
        Seed of the sensor noise (re-seeded by :meth:`reset`).
    """

    def __init__(
        self,
        camera: PinholeCamera,
        a_star: float,
        settings: RenderSettings | None = None,
        occlusions: tuple[tuple[float, float], ...] = (),
        imu_noise: float = 0.0,
        keep_images: bool = False,
        seed: int | None = 0,
    ) -> None:
        if not isinstance(camera, PinholeCamera):
            raise TypeError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        self.camera = camera
        self.a_star = as_scalar("a_star", a_star, positive=True)
        self.settings = settings or RenderSettings()
        self.occlusions = tuple((float(a), float(b)) for a, b in occlusions)
        for a, b in self.occlusions:
            if not a <= b:
                raise ValueError(f"occlusions: interval ({a}, {b}) has t0 > t1")
        self.imu_noise = as_scalar("imu_noise", imu_noise, nonnegative=True)
        self.keep_images = bool(keep_images)
        self._seed = seed
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Restart the noise sequence."""
        self._rng = as_rng(self._seed if seed is None else seed)

    def _occluded(self, t: float) -> bool:
        return any(a <= t <= b for a, b in self.occlusions)

    def __call__(
        self, targets: np.ndarray, position: np.ndarray, R: np.ndarray, t: float
    ) -> tuple[np.ndarray | None, dict]:
        cam, st = self.camera, self.settings
        occluded = self._occluded(t)
        img = render_image(cam, targets, position, R, st, self._rng, occluded=occluded)
        pts, reason = extract_points(img, st, expected=len(targets))
        info: dict = {"image": img} if self.keep_images else {}
        if pts is None:
            info.update({"n_found": 0, "reason": ("occluded: " if occluded else "") + reason})
            return None, info
        # binned image pixels -> sensor pixels -> image-plane metres
        sensor_px = pts * st.binning
        plane = cam.from_pixels(sensor_px)
        pc = camera_points(targets, position, R)
        true_px = cam.to_pixels(cam.focal_length * pc[:, :2] / pc[:, 2:3])
        d = np.linalg.norm(sensor_px[:, None, :] - true_px[None, :, :], axis=2)
        eta = euler_from_rotation(R)
        roll, pitch = eta[0], eta[1]
        if self.imu_noise > 0:
            roll, pitch = (
                roll + self.imu_noise * self._rng.normal(),
                pitch + (self.imu_noise * self._rng.normal()),
            )
        s = image_moments(
            virtual_plane_from_image(plane, roll, pitch, cam.focal_length),
            self.a_star,
            cam.focal_length,
        )
        info.update({"n_found": int(pts.shape[0]), "pixel_errors": d.min(axis=1)})
        return s, info
