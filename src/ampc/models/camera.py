"""Pinhole camera, virtual camera frame and image moments of Ch.5 (Sec. 5.2.2).

Inside:

* rotation helpers: :func:`rotation_matrix` (``R_C^N`` of Sec. 5.2.1, Z-Y-X Euler angles
  ``eta = [phi, theta, psi]``), :func:`yaw_rotation` (``R_V^N``),
  :func:`camera_to_virtual` (``R_C^V``), :func:`euler_from_rotation`;
* :class:`PinholeCamera` -- the perspective projection (5.2) onto the real image plane
  ``C_p`` with square pixels on a finite sensor, pixel coordinates and the field-of-view
  check (distance of every point to the image border, in pixels);
* :func:`camera_points` / :func:`virtual_points` -- target points expressed in the camera
  frame ``C`` and in the virtual camera frame ``V`` (same origin and yaw, zero roll and
  pitch);
* :func:`image_moments` -- the image moments ``s`` of (5.3) from points in a virtual
  image plane; :func:`virtual_plane_from_image` maps measured real-image points to the
  virtual image plane with the measured roll and pitch (what makes ``s`` independent of
  roll and pitch);
* :func:`moment_area` -- ``a = mu20 + mu02`` of (5.3), e.g. ``a*`` at the desired pose.

Frames (Sec. 5.2.1): the inertial frame ``N`` has ``n3`` pointing down (gravity is
``+g E3`` in (5.1b)); the camera looks along ``c3`` and is aligned with the body frame.
A point ``p`` (in ``N``) seen from a camera at ``zeta`` with attitude ``R = R_C^N`` is
``zeta^c = R' (p - zeta)``; in the virtual frame ``zeta^v = R_z(psi)' (p - zeta)``.
This convention is the one for which the image kinematics (5.4) hold (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ampc._validation import as_matrix, as_points, as_scalar, as_vector

__all__ = [
    "PinholeCamera",
    "camera_points",
    "camera_to_virtual",
    "euler_from_rotation",
    "image_moments",
    "moment_area",
    "rotation_matrix",
    "virtual_plane_from_image",
    "virtual_points",
    "yaw_rotation",
]


def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """``R_C^N`` of Sec. 5.2.1 for roll ``phi``, pitch ``theta``, yaw ``psi`` (Z-Y-X)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [ct * cp, st * sf * cp - sp * cf, st * cf * cp + sp * sf],
            [ct * sp, st * sf * sp + cp * cf, st * cf * sp - sf * cp],
            [-st, ct * sf, ct * cf],
        ]
    )


def yaw_rotation(psi: float) -> np.ndarray:
    """``R_V^N``: the virtual frame has the camera's yaw and zero roll and pitch."""
    return rotation_matrix(0.0, 0.0, psi)


def camera_to_virtual(phi: float, theta: float) -> np.ndarray:
    """``R_C^V = R_V^N' R_C^N = R_y(theta) R_x(phi)`` (independent of the yaw)."""
    return rotation_matrix(phi, theta, 0.0)


def euler_from_rotation(R: np.ndarray) -> np.ndarray:
    """``[phi, theta, psi]`` with ``rotation_matrix(*eta) == R`` (``|theta| < pi/2``)."""
    R = np.asarray(R, dtype=float)
    theta = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    phi = np.arctan2(R[2, 1], R[2, 2])
    psi = np.arctan2(R[1, 0], R[0, 0])
    return np.array([phi, theta, psi])


def camera_points(targets: np.ndarray, position: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Target points in the camera frame: ``zeta^c = R' (p - zeta)``, shape ``(N, 3)``."""
    p, _ = as_points("targets", targets, 3)
    zeta = as_vector("position", position, 3)
    R = as_matrix("R", R, (3, 3))
    return (p - zeta) @ R


def virtual_points(targets: np.ndarray, position: np.ndarray, psi: float) -> np.ndarray:
    """Target points in the virtual camera frame ``V``: ``zeta^v = R_z(psi)' (p - zeta)``."""
    return camera_points(targets, position, yaw_rotation(float(psi)))


def moment_area(points_plane: np.ndarray) -> float:
    """``a = mu20 + mu02`` of (5.3) for points ``(N, 2)`` in an image plane."""
    q, _ = as_points("points_plane", points_plane, 2)
    d = q - q.mean(axis=0)
    return float(np.sum(d**2))


def image_moments(points_plane: np.ndarray, a_star: float, focal_length: float) -> np.ndarray:
    """Image moments ``s = [s1, s2, s3, s4]`` of (5.3) from virtual-image-plane points.

    ``s3 = sqrt(a*/a)``, ``s1 = s3 u_g / lambda``, ``s2 = s3 n_g / lambda`` and
    ``s4 = atan2(2 mu11, mu20 - mu02) / 2``. The two-argument arctangent equals the printed
    ``arctan(2 mu11 / (mu20 - mu02)) / 2`` whenever ``mu20 > mu02`` (the target's long side
    along ``u``, as in Sec. 5.4.1) and stays continuous through ``mu20 = mu02``, so ``s4``
    is the target's orientation in the image for ``|s4| < pi/2``.
    """
    q, _ = as_points("points_plane", points_plane, 2)
    if q.shape[0] < 2:
        raise ValueError(f"points_plane: need at least 2 points, got {q.shape[0]}")
    a_star = as_scalar("a_star", a_star, positive=True)
    lam = as_scalar("focal_length", focal_length, positive=True)
    g = q.mean(axis=0)
    d = q - g
    mu20 = float(np.sum(d[:, 0] ** 2))
    mu02 = float(np.sum(d[:, 1] ** 2))
    mu11 = float(np.sum(d[:, 0] * d[:, 1]))
    a = mu20 + mu02
    if not a > 0.0:
        raise ValueError("points_plane: all points coincide (a = 0)")
    s3 = np.sqrt(a_star / a)
    return np.array([s3 * g[0] / lam, s3 * g[1] / lam, s3, 0.5 * np.arctan2(2 * mu11, mu20 - mu02)])


def virtual_plane_from_image(
    points_image: np.ndarray, phi: float, theta: float, focal_length: float
) -> np.ndarray:
    """Real-image-plane points ``(N, 2)`` mapped to the virtual image plane ``V_p``.

    Each point's ray ``[u, n, lambda]`` in ``C`` is rotated by ``R_C^V`` (roll and pitch
    from the IMU) and projected again with (5.2).
    """
    q, _ = as_points("points_image", points_image, 2)
    lam = as_scalar("focal_length", focal_length, positive=True)
    rays = np.column_stack([q, np.full(q.shape[0], lam)]) @ camera_to_virtual(phi, theta).T
    if np.any(rays[:, 2] <= 0.0):
        raise ValueError("points_image: a ray points above the virtual image plane")
    return lam * rays[:, :2] / rays[:, 2:3]


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole camera (5.2) on a pixel sensor.

    Attributes
    ----------
    focal_length
        ``lambda`` in metres (Sec. 5.4.1: 2.8e-3).
    pixel_size
        Side of the square pixel in metres (Sec. 5.4.1: 1.4e-6).
    width, height
        Sensor size in pixels. Not printed in the thesis; the default 4096 x 3072 is a
        14-megapixel sensor with 1.4 um pixels (5.7 x 4.3 mm), the class of camera of the
        thesis's Bebop 2 platform (docs/reproduction.md, Chapter 5).
    """

    focal_length: float = 2.8e-3
    pixel_size: float = 1.4e-6
    width: int = 4096
    height: int = 3072

    def __post_init__(self) -> None:
        as_scalar("focal_length", self.focal_length, positive=True)
        as_scalar("pixel_size", self.pixel_size, positive=True)
        if int(self.width) < 2 or int(self.height) < 2:
            raise ValueError(f"width, height must be >= 2 pixels, got {self.width}x{self.height}")

    def project(self, points_c: np.ndarray) -> np.ndarray:
        """(5.2): ``[u, n] = lambda / z^c [x^c, y^c]`` (metres in the image plane)."""
        p, _ = as_points("points_c", points_c, 3)
        if np.any(p[:, 2] <= 0.0):
            raise ValueError("points_c: a point is behind the camera (z^c <= 0)")
        return self.focal_length * p[:, :2] / p[:, 2:3]

    def to_pixels(self, points_plane: np.ndarray) -> np.ndarray:
        """Image-plane metres to pixel coordinates (column, row), origin at the corner.

        The principal point is the sensor centre; ``u`` runs along the columns and ``n``
        along the rows. Pixel ``(i, j)`` covers ``[i, i+1) x [j, j+1)``.
        """
        q, _ = as_points("points_plane", points_plane, 2)
        return q / self.pixel_size + np.array([self.width / 2.0, self.height / 2.0])

    def from_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_pixels`."""
        q, _ = as_points("pixels", pixels, 2)
        return (q - np.array([self.width / 2.0, self.height / 2.0])) * self.pixel_size

    def pixel_margin(self, points_plane: np.ndarray) -> float:
        """Smallest distance (pixels) of a point to the image border; negative = outside."""
        px = self.to_pixels(points_plane)
        m = np.minimum(
            np.minimum(px[:, 0], self.width - px[:, 0]),
            np.minimum(px[:, 1], self.height - px[:, 1]),
        )
        return float(np.min(m))

    def in_view(self, points_c: np.ndarray) -> bool:
        """True when every point is in front of the camera and inside the sensor."""
        p, _ = as_points("points_c", points_c, 3)
        if np.any(p[:, 2] <= 0.0):
            return False
        return self.pixel_margin(self.project(p)) >= 0.0
