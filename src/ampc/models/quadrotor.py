"""Quadrotor rigid body, inner attitude/thrust loop and the IBVS model of Ch.5.

Inside:

* :class:`QuadrotorParameters` and :class:`IBVSStudy` -- the data of Sec. 5.4.1;
* :func:`rigid_body_derivative` / :func:`rk4_step` -- the rigid-body dynamics (5.1) with
  thrust ``F``, torque ``tau`` and an external acceleration disturbance, state
  ``[zeta^n (3), v^n (3), vec(R_C^N) (9, row-major), Omega^c (3)]``;
* :func:`desired_attitude` -- the desired attitude, yaw and velocity of Sec. 5.2.3
  computed from the IBVS output ``u = [h_d, psi_dot_d]``;
* :class:`InnerLoopGains` / :func:`inner_loop_command` -- the inner attitude / thrust
  loop (run at ``0.1 delta``) that tracks them; Sec. 5.4.1 uses the output-tracking
  controller of its reference [233], not printed, so ampc uses a geometric attitude
  controller on SO(3) with a velocity-tracking outer term (docs/reproduction.md);
* :func:`ibvs_dynamics` -- the IBVS model (5.4)-(5.6), ``x = [s, v^v]``, ``u = [h, psi_dot]``,
  for numpy arrays and CasADi symbols alike;
* :func:`camera_tilt_from_input` / :func:`real_image_visibility` -- the camera attitude
  ``R_C^V`` that an input ``h`` commands (Sec. 5.2.3) and the real-image field-of-view
  margins of a target disc seen with that attitude (our addition to the visibility
  constraint of Sec. 5.2.2, which bounds ``s`` in the *virtual* image only);
* :class:`AccelerationDisturbance` -- a seeded bounded disturbance ``||d|| <= bound``;
* :class:`QuadrotorIBVSPlant` -- the plant of the closed loop: the outer sampling period
  ``delta``, the inner loop at ``0.1 delta``, RK4 at a fine step; its state as the
  controller sees it is the measured IBVS state ``[s, v^v]`` (camera + IMU), from exact
  projections or from a vision front end (:mod:`ampc.models.vision`); it logs the full
  rigid-body state, the image and the visibility of the target.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ampc._validation import as_int, as_rng, as_scalar, as_vector
from ampc.models.base import Plant, seed_rule
from ampc.models.camera import (
    PinholeCamera,
    camera_points,
    euler_from_rotation,
    image_moments,
    moment_area,
    rotation_matrix,
    virtual_points,
    yaw_rotation,
)

__all__ = [
    "AccelerationDisturbance",
    "IBVSStudy",
    "InnerLoopGains",
    "QuadrotorIBVSPlant",
    "QuadrotorParameters",
    "desired_attitude",
    "depth_moment_reach",
    "ibvs_dynamics",
    "ibvs_rhs_bound",
    "ibvs_state_jacobian",
    "ibvs_study",
    "camera_tilt_from_input",
    "inner_loop_command",
    "real_image_visibility",
    "rigid_body_derivative",
    "rigid_body_state",
    "rk4_step",
]

E3 = np.array([0.0, 0.0, 1.0])


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _rotation_angle(R: np.ndarray) -> float:
    """Angle of the rotation ``R`` (rad)."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _geodesic(Ra: np.ndarray, Rb: np.ndarray, points: int = 21) -> list[np.ndarray]:
    """Rotations on the shortest path from ``Ra`` to ``Rb`` (``points`` evenly spaced)."""
    from scipy.spatial.transform import Rotation

    w = Rotation.from_matrix(Ra.T @ Rb).as_rotvec()
    return [Ra @ Rotation.from_rotvec(t * w).as_matrix() for t in np.linspace(0, 1, points)]


def _vee(M: np.ndarray) -> np.ndarray:
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


@dataclass(frozen=True)
class QuadrotorParameters:
    """Mass ``m`` (kg), gravity ``g`` (m/s^2) and inertia ``I`` (kg m^2) of (5.1)."""

    mass: float = 1.2
    gravity: float = 9.8
    inertia: tuple[float, float, float] = (0.013, 0.013, 0.023)

    def __post_init__(self) -> None:
        as_scalar("mass", self.mass, positive=True)
        as_scalar("gravity", self.gravity, positive=True)
        inertia = as_vector("inertia", self.inertia, 3)
        if np.any(inertia <= 0):
            raise ValueError(f"inertia must be positive, got {self.inertia}")

    @property
    def I(self) -> np.ndarray:  # noqa: E743 - the thesis's symbol
        """Inertia matrix ``diag(inertia)``."""
        return np.diag(np.asarray(self.inertia, dtype=float))


@dataclass(frozen=True)
class IBVSStudy:
    """The data of Sec. 5.4.1 (simulation study), as printed unless noted.

    ``initial_position`` and ``initial_yaw`` default to the pose consistent with the
    printed ``s(0) = [0.881, 0.764, 3, 0.174]`` under the frame convention for which the
    kinematics (5.4) hold: ``[-1, -0.6, -3]`` and ``-0.174`` rad. The printed pose
    ``[1, -0.6, -3]``, ``-0.17`` gives ``s(0) = [-1.088, 0.418, 3, 0.170]``
    (docs/reproduction.md, Chapter 5; ``tests/models/test_camera.py``).
    """

    quadrotor: QuadrotorParameters = field(default_factory=QuadrotorParameters)
    camera: PinholeCamera = field(default_factory=PinholeCamera)
    targets: tuple[tuple[float, float, float], ...] = (
        (0.25, 0.2, 0.0),
        (-0.25, 0.2, 0.0),
        (0.25, -0.2, 0.0),
        (-0.25, -0.2, 0.0),
    )
    desired_position: tuple[float, float, float] = (0.0, 0.0, -1.0)
    desired_yaw: float = 0.0
    initial_position: tuple[float, float, float] = (-1.0, -0.6, -3.0)
    initial_yaw: float = -0.174
    s_ref: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 0.0)
    delta: float = 0.1
    horizon: float = 0.4
    Q: tuple[float, ...] = (100.0,) * 7
    R: tuple[float, ...] = (50.0,) * 4
    x_max: tuple[float, ...] = (1.0, 1.0, 4.0, 3.14, 0.5, 0.5, 0.5)
    u_max: tuple[float, ...] = (0.3, 2.0, 2.0, 2.0)
    epsilon: float = 1.4702
    lipschitz: float = 1.06
    omega_bar: float = 0.015

    @property
    def target_array(self) -> np.ndarray:
        """Target points ``(4, 3)`` in ``N``."""
        return np.array(self.targets, dtype=float)

    @property
    def desired_depth(self) -> float:
        """``z-bar^c`` of (5.4): depth of the target plane at the desired pose."""
        return float(np.mean(self.target_array[:, 2]) - self.desired_position[2])

    @property
    def a_star(self) -> float:
        """``a*`` of (5.3): ``a`` at the desired pose (virtual image plane)."""
        pv = virtual_points(self.target_array, np.array(self.desired_position), self.desired_yaw)
        return moment_area(self.camera.focal_length * pv[:, :2] / pv[:, 2:3])

    def moments_at(self, position: np.ndarray, yaw: float) -> np.ndarray:
        """Exact ``s`` (5.3) at a pose (roll and pitch do not matter: virtual frame)."""
        pv = virtual_points(self.target_array, position, yaw)
        lam = self.camera.focal_length
        return image_moments(lam * pv[:, :2] / pv[:, 2:3], self.a_star, lam)


def ibvs_study(**overrides: Any) -> IBVSStudy:
    """The Sec. 5.4.1 data with named fields replaced (validated by the dataclass)."""
    return IBVSStudy(**overrides)


# ------------------------------------------------------------------ rigid body (5.1)


def rigid_body_state(
    position: np.ndarray,
    velocity: np.ndarray | None = None,
    attitude: np.ndarray | None = None,
    rates: np.ndarray | None = None,
) -> np.ndarray:
    """The 18-vector ``[zeta^n, v^n, vec(R_C^N), Omega^c]`` from a pose (hover by default)."""
    p = as_vector("position", position, 3)
    v = np.zeros(3) if velocity is None else as_vector("velocity", velocity, 3)
    eta = np.zeros(3) if attitude is None else as_vector("attitude", attitude, 3)
    w = np.zeros(3) if rates is None else as_vector("rates", rates, 3)
    return np.concatenate([p, v, rotation_matrix(*eta).ravel(), w])


def rigid_body_derivative(
    state: np.ndarray,
    thrust: float,
    torque: np.ndarray,
    params: QuadrotorParameters,
    disturbance: np.ndarray | None = None,
) -> np.ndarray:
    """Right-hand side of (5.1a)-(5.1d) plus an acceleration disturbance ``d`` in ``N``."""
    v = state[3:6]
    R = state[6:15].reshape(3, 3)
    w = state[15:18]
    I = params.I
    acc = -R @ E3 * (thrust / params.mass) + params.gravity * E3
    if disturbance is not None:
        acc = acc + disturbance
    Rdot = R @ _skew(w)
    wdot = np.linalg.solve(I, -np.cross(w, I @ w) + torque)
    return np.concatenate([v, acc, Rdot.ravel(), wdot])


def rk4_step(
    state: np.ndarray,
    dt: float,
    thrust: float,
    torque: np.ndarray,
    params: QuadrotorParameters,
    disturbance: np.ndarray | None = None,
) -> np.ndarray:
    """One RK4 step of (5.1) with inputs held; ``R`` is re-projected onto SO(3).

    RK4 does not preserve orthogonality; the polar projection (nearest rotation) removes
    the drift so that the attitude stays a rotation over long runs.
    """

    def f(x: np.ndarray) -> np.ndarray:
        return rigid_body_derivative(x, thrust, torque, params, disturbance)

    k1 = f(state)
    k2 = f(state + 0.5 * dt * k1)
    k3 = f(state + 0.5 * dt * k2)
    k4 = f(state + dt * k3)
    out = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    U, _, Vt = np.linalg.svd(out[6:15].reshape(3, 3))
    out[6:15] = (U @ Vt).ravel()
    return out


# ----------------------------------------------------- desired attitude (Sec. 5.2.3)


def desired_attitude(h: np.ndarray, gravity: float) -> tuple[float, float, float]:
    """Roll, pitch (Sec. 5.2.3) and thrust-to-mass ``T/m = ||h - g E3||`` from ``h``.

    ``phi_d = arcsin(h2 / ||h - g E3||)``, ``theta_d = arctan(h1 / (h3 - g))``; they invert
    ``h = g E3 - R_C^V E3 T / m`` of (5.5) exactly (tested).
    """
    h = np.asarray(h, dtype=float)
    a = h - gravity * E3
    t_over_m = float(np.linalg.norm(a))
    if not h[2] < gravity:
        raise ValueError(f"h3 = {h[2]} must be < g = {gravity} (thrust must point up)")
    phi = float(np.arcsin(h[1] / t_over_m))
    theta = float(np.arctan(h[0] / (h[2] - gravity)))
    return phi, theta, t_over_m


@dataclass(frozen=True)
class InnerLoopGains:
    """Gains of the inner attitude / thrust loop (natural frequencies in rad/s).

    ``attitude_bandwidth`` and ``attitude_damping`` set the attitude error dynamics
    ``e'' + 2 zeta w e' + w^2 e = 0``; ``velocity_gain`` (1/s) feeds the error to the
    desired velocity ``v_d`` of Sec. 5.2.3 back into the commanded acceleration.
    """

    attitude_bandwidth: float = 50.0
    attitude_damping: float = 0.9
    velocity_gain: float = 10.0

    def __post_init__(self) -> None:
        as_scalar("attitude_bandwidth", self.attitude_bandwidth, positive=True)
        as_scalar("attitude_damping", self.attitude_damping, positive=True)
        as_scalar("velocity_gain", self.velocity_gain, nonnegative=True)


def inner_loop_command(
    state: np.ndarray,
    h_cmd: np.ndarray,
    psi_d: float,
    psi_dot_d: float,
    params: QuadrotorParameters,
    gains: InnerLoopGains,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Thrust and torque that track the acceleration ``h_cmd`` (in ``V``) and yaw ``psi_d``.

    The desired attitude comes from :func:`desired_attitude`; the torque is the geometric
    SO(3) law ``tau = I(-w^2 e_R - 2 zeta w e_Omega) + Omega x I Omega``; the thrust
    ``F = m (g E3 - R_z(psi) h_cmd) . R E3`` projects the commanded force on the current
    thrust axis. Returns ``(F, tau, eta_d)``.
    """
    R = state[6:15].reshape(3, 3)
    w = state[15:18]
    phi_d, theta_d, _ = desired_attitude(h_cmd, params.gravity)
    Rd = rotation_matrix(phi_d, theta_d, psi_d)
    acc_n = yaw_rotation(euler_from_rotation(R)[2]) @ h_cmd
    thrust = float(params.mass * (params.gravity * E3 - acc_n) @ (R @ E3))
    e_R = 0.5 * _vee(Rd.T @ R - R.T @ Rd)
    w_d = Rd.T @ (E3 * psi_dot_d)
    e_w = w - R.T @ Rd @ w_d
    wn, zeta = gains.attitude_bandwidth, gains.attitude_damping
    torque = params.I @ (-(wn**2) * e_R - 2 * zeta * wn * e_w) + np.cross(w, params.I @ w)
    return max(thrust, 0.0), torque, np.array([phi_d, theta_d, psi_d])


# ----------------------------------------------------------- IBVS model (5.4)-(5.6)


def ibvs_dynamics(x: Any, u: Any, desired_depth: float) -> Any:
    """``f(x, u)`` of (5.6): image kinematics (5.4) and velocity dynamics (5.5).

    ``x = [s1, s2, s3, s4, vx, vy, vz]`` (``v`` in the virtual frame), ``u = [h1, h2, h3,
    psi_dot]``. Works on numpy arrays and on CasADi symbols.
    """
    zb = float(desired_depth)
    s1, s2 = x[0], x[1]
    vx, vy, vz = x[4], x[5], x[6]
    h1, h2, h3, r = u[0], u[1], u[2], u[3]
    rows = [
        -vx / zb + s2 * r,
        -vy / zb - s1 * r,
        -vz / zb,
        -r,
        r * vy + h1,  # -[psi_dot E3]x v = [psi_dot vy, -psi_dot vx, 0]
        -r * vx + h2,
        h3,
    ]
    if isinstance(x, ca.SX | ca.MX | ca.DM) or isinstance(u, ca.SX | ca.MX | ca.DM):
        return ca.vertcat(*rows)
    return np.array([float(v) for v in rows])


def ibvs_rhs_bound(x_max: np.ndarray, u_max: np.ndarray, desired_depth: float) -> np.ndarray:
    """Componentwise ``max |f_i(x, u)|`` of (5.6) over the boxes ``|x| <= x_max``, ``|u| <= u_max``.

    Each component is a sum of terms linear or bilinear in independent box variables, so
    the bound (triangle inequality) is attained at a vertex: it is the exact maximum.
    """
    xm = as_vector("x_max", x_max, 7)
    um = as_vector("u_max", u_max, 4)
    zb = as_scalar("desired_depth", desired_depth, positive=True)
    r = um[3]
    return np.array(
        [
            xm[4] / zb + xm[1] * r,
            xm[5] / zb + xm[0] * r,
            xm[6] / zb,
            r,
            r * xm[5] + um[0],
            r * xm[4] + um[1],
            um[2],
        ]
    )


def depth_moment_reach(
    vz0: float, v_max: float, delta: float, steps: int, desired_depth: float
) -> float:
    """Largest ``|s3(N delta) - s3(0)|`` of (5.6) with ``|v_z| <= v_max`` at the nodes.

    ``s3' = -v_z / zbar`` and ``v_z' = h3`` do not couple to the rest of (5.6), so over
    an interval with constant ``h3`` the change is exactly the trapezoid
    ``-(v_z,j + v_z,j+1) delta / (2 zbar)`` (RK4 is exact on this double integrator): the
    first interval starts at the measured ``v_z0``, the others at nodes within the bound.
    """
    zb = as_scalar("desired_depth", desired_depth, positive=True)
    vm = as_scalar("v_max", v_max, nonnegative=True)
    d = as_scalar("delta", delta, positive=True)
    n = as_int("steps", steps)
    return (max(abs(float(vz0)), vm) + vm) * d / (2 * zb) + (n - 1) * d * vm / zb


def camera_tilt_from_input(h: Any, gravity: float) -> Any:
    """``R_C^V = R_y(theta_d) R_x(phi_d)`` for the attitude of Sec. 5.2.3 commanded by ``h``.

    With ``a = h - g E3``: ``sin theta = -h1 / d``, ``cos theta = (g - h3) / d``,
    ``d = sqrt(h1^2 + (g - h3)^2)``; ``sin phi = h2 / ||a||``, ``cos phi = d / ||a||``
    (the formulas of Sec. 5.2.3 written without inverse trigonometric functions, smooth
    for ``h3 < g``). Its third column is the thrust axis ``-a / ||a||``. Works on numpy
    arrays and CasADi symbols.
    """
    sym = isinstance(h, ca.SX | ca.MX | ca.DM)
    sqrt = ca.sqrt if sym else np.sqrt
    h1, h2, h3 = h[0], h[1], h[2]
    gz = gravity - h3
    d = sqrt(h1**2 + gz**2)
    na = sqrt(h1**2 + h2**2 + gz**2)
    st, ct = -h1 / d, gz / d
    sf, cf = h2 / na, d / na
    rows = [[ct, st * sf, st * cf], [0.0 * h1, cf, -sf], [-st, ct * sf, ct * cf]]
    if sym:
        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    return np.array([[float(v) for v in r] for r in rows])


def real_image_visibility(
    x: Any,
    u: Any,
    *,
    camera: PinholeCamera,
    gravity: float,
    desired_depth: float,
    target_radius: float,
    attitude_margin: float = 0.0,
) -> Any:
    """Field-of-view margins of the target in the *real* image (our addition to (5.9d)).

    The visibility constraint ``|s| <= s_max`` of Sec. 5.2.2 lives in the virtual image
    plane; the real camera is tilted by ``R_C^V``, which the inner loop makes follow the
    attitude commanded by ``h`` (:func:`camera_tilt_from_input`). With ``zbar = 1`` the
    moments are metric: the target centroid is at ``r_g = zbar [s1, s2, s3]`` in the
    virtual frame (``s1 = x_g / zbar``, ``s3 = depth / zbar``), and every target point lies
    in the horizontal disc of radius ``rho = target_radius`` around it. A point ``r`` is
    inside the real image when ``n_i' R' r >= 0`` for the four inward unit normals
    ``n_i = (-+1, 0, U) / sqrt(1 + U^2)``, ``(0, -+1, V) / sqrt(1 + V^2)`` of the sides of
    the image pyramid (``U``, ``V``: half width and height of the sensor over ``lambda``).
    Over the disc, ``n_i' R' r >= m_i' r_g - rho ||m_i,xy||`` with ``m_i = R n_i``, and
    ``||r|| <= ||r_g|| + rho``. If the real attitude differs from ``R`` by a rotation of
    angle at most ``beta`` (``attitude_margin``), every ray's angle to a side plane changes
    by at most ``beta``; so

    ``c_i = m_i' r_g - rho ||m_i,xy|| - sin(beta) (||r_g|| + rho) >= 0``  (i = 1..4)

    keeps every target point inside the real image. Returns ``c`` (4,), in units of
    ``zbar``; ``c`` is ``(1 + sin beta)``-Lipschitz in ``(s1, s2, s3)`` (Euclidean) and
    does not depend on ``s4`` or ``v``.
    """
    zb = float(desired_depth)
    sym = isinstance(x, ca.SX | ca.MX | ca.DM) or isinstance(u, ca.SX | ca.MX | ca.DM)
    sqrt = ca.sqrt if sym else np.sqrt
    R = camera_tilt_from_input(u, gravity)
    U = camera.width / 2.0 * camera.pixel_size / camera.focal_length
    V = camera.height / 2.0 * camera.pixel_size / camera.focal_length
    normals = [
        np.array([-1.0, 0.0, U]) / np.hypot(1.0, U),
        np.array([1.0, 0.0, U]) / np.hypot(1.0, U),
        np.array([0.0, -1.0, V]) / np.hypot(1.0, V),
        np.array([0.0, 1.0, V]) / np.hypot(1.0, V),
    ]
    rg = [x[0] * zb, x[1] * zb, x[2] * zb]
    norm_rg = sqrt(rg[0] ** 2 + rg[1] ** 2 + rg[2] ** 2)
    sb = float(np.sin(attitude_margin))
    rho = float(target_radius)
    out = []
    for n in normals:
        m = [sum(R[i, j] * n[j] for j in range(3)) for i in range(3)]
        out.append(
            m[0] * rg[0] + m[1] * rg[1] + m[2] * rg[2]
            - rho * sqrt(m[0] ** 2 + m[1] ** 2)
            - sb * (norm_rg + rho)
        )
    if sym:
        return ca.vertcat(*out)
    return np.array([float(v) for v in out])


def ibvs_state_jacobian(psi_dot: float, desired_depth: float) -> np.ndarray:
    """``df/dx`` of (5.6); it depends on the input ``psi_dot`` only (affinely)."""
    zb = as_scalar("desired_depth", desired_depth, positive=True)
    r = float(psi_dot)
    J = np.zeros((7, 7))
    J[0, 1], J[1, 0] = r, -r
    J[0, 4] = J[1, 5] = J[2, 6] = -1.0 / zb
    J[4, 5], J[5, 4] = r, -r
    return J


# ------------------------------------------------------------------- disturbance


class AccelerationDisturbance:
    """Seeded acceleration disturbance with ``||d(t)|| <= bound`` (m/s^2, in ``N``).

    ``kind="random"``: uniform in the ball, redrawn every ``hold`` seconds (piecewise
    constant); ``kind="constant"``: one random direction at full ``bound`` (a wind gust
    held over the run); ``kind="none"``: zero.
    """

    KINDS = ("random", "constant", "none")

    def __init__(self, bound: float, hold: float = 0.1, kind: str = "random") -> None:
        self.bound = as_scalar("bound", bound, nonnegative=True)
        self.hold = as_scalar("hold", hold, positive=True)
        if kind not in self.KINDS:
            raise ValueError(f"kind must be one of {self.KINDS}, got {kind!r}")
        self.kind = kind
        self.reset(0)

    def reset(self, seed: int | None) -> None:
        """Restart the sequence from ``seed``."""
        self._rng = as_rng(seed)
        self._cache: dict[int, np.ndarray] = {}
        direction = self._rng.normal(size=3)
        self._constant = self.bound * direction / np.linalg.norm(direction)

    def __call__(self, t: float) -> np.ndarray:
        """``d(t)``; draws are made in time order and cached per hold interval."""
        if self.kind == "none" or self.bound == 0.0:
            return np.zeros(3)
        if self.kind == "constant":
            return self._constant.copy()
        j = int(np.floor(t / self.hold + 1e-9))
        while j not in self._cache:
            n = len(self._cache)
            direction = self._rng.normal(size=3)
            radius = self.bound * self._rng.uniform() ** (1.0 / 3.0)
            self._cache[n] = radius * direction / np.linalg.norm(direction)
        return self._cache[j].copy()


# ------------------------------------------------------------------------ plant

#: A feature source maps the true pose to the measured image moments: ``source(targets,
#: position, R, t) -> (s or None, info dict)``; ``None`` declares a lost target.
FeatureSource = Callable[[np.ndarray, np.ndarray, np.ndarray, float], tuple[Any, dict]]


@dataclass
class PlantLog:
    """What the plant recorded at every outer sampling instant (lists, appended)."""

    time: list[float] = field(default_factory=list)
    full_state: list[np.ndarray] = field(default_factory=list)
    true_x: list[np.ndarray] = field(default_factory=list)
    measured_x: list[np.ndarray] = field(default_factory=list)
    pixels: list[np.ndarray] = field(default_factory=list)
    desired_attitude: list[np.ndarray] = field(default_factory=list)
    feature_info: list[dict] = field(default_factory=list)
    #: smallest pixel margin over the inner steps of each interval (``nan`` at k = 0)
    interval_min_margin: list[float] = field(default_factory=list)
    lost_target_events: list[tuple[float, str]] = field(default_factory=list)
    #: largest angle (rad) over the inner steps of each interval between the camera's
    #: ``R_C^V`` and the geodesic from the attitude commanded by the previous input to the
    #: one commanded by the current input (:func:`camera_tilt_from_input`); ``nan`` at k = 0
    interval_attitude_deviation: list[float] = field(default_factory=list)


class QuadrotorIBVSPlant(Plant):
    """The quadrotor + camera of Sec. 5.4.1 as the outer loop sees it (state ``[s, v^v]``).

    ``step(x, u, k)`` applies ``u = [h_d, psi_dot_d]`` for one sampling interval
    ``delta``: the desired attitude, yaw and velocity of Sec. 5.2.3 are formed from the
    measured state, the inner loop runs every ``0.1 delta``, the rigid body (5.1) is
    integrated by RK4 with ``substeps`` per inner step under the disturbance. It returns
    the *measured* IBVS state at ``t + delta``: ``s`` from ``feature_source`` (default:
    exact projection of the targets, through the virtual frame) and ``v^v = R_z(psi)'
    v^n`` from the IMU. The argument ``x`` must be the state this plant returned last.

    A lost target (``feature_source`` returns ``None``) is recorded in
    ``log.lost_target_events`` and the last measured ``s`` is propagated with the nominal
    kinematics (5.4) from the measured velocity -- a declared dead-reckoning hold, not a
    crash.
    """

    n_x = 7
    n_u = 4

    def __init__(
        self,
        study: IBVSStudy,
        *,
        disturbance: AccelerationDisturbance | None = None,
        feature_source: FeatureSource | None = None,
        inner_gains: InnerLoopGains | None = None,
        inner_ratio: int = 10,
        substeps: int = 5,
        seed: int | None = 0,
        initial_attitude: np.ndarray | None = None,
    ) -> None:
        if not isinstance(study, IBVSStudy):
            raise TypeError(f"study must be an IBVSStudy, got {type(study).__name__}")
        self.study = study
        self.params = study.quadrotor
        self.camera = study.camera
        self.dt = float(study.delta)
        self.inner_ratio = as_int("inner_ratio", inner_ratio)
        self.substeps = as_int("substeps", substeps)
        self.gains = inner_gains or InnerLoopGains()
        self.disturbance = disturbance or AccelerationDisturbance(0.0, kind="none")
        self.feature_source = feature_source
        self._seed = seed
        eta0 = (
            np.array([0.0, 0.0, study.initial_yaw])
            if initial_attitude is None
            else (as_vector("initial_attitude", initial_attitude, 3))
        )
        self._x0_full = rigid_body_state(np.array(study.initial_position), attitude=eta0)
        self._targets = study.target_array
        self.reset(seed)

    # -- measurement -------------------------------------------------------------
    def true_ibvs_state(self, full: np.ndarray) -> np.ndarray:
        """``[s, v^v]`` from the true full state (exact moments)."""
        R = full[6:15].reshape(3, 3)
        psi = euler_from_rotation(R)[2]
        s = self.study.moments_at(full[0:3], psi)
        return np.concatenate([s, yaw_rotation(psi).T @ full[3:6]])

    def image_points(self, full: np.ndarray) -> np.ndarray:
        """Target points in the real image plane (metres, ``(N, 2)``); ``nan`` if behind."""
        pc = camera_points(self._targets, full[0:3], full[6:15].reshape(3, 3))
        out = np.full((pc.shape[0], 2), np.nan)
        front = pc[:, 2] > 0
        out[front] = self.camera.focal_length * pc[front, :2] / pc[front, 2:3]
        return out

    def pixel_margin(self, full: np.ndarray) -> float:
        """Smallest distance of a target point to the image border (pixels)."""
        q = self.image_points(full)
        if np.any(~np.isfinite(q)):
            return -np.inf
        return self.camera.pixel_margin(q)

    def _measure(self, full: np.ndarray, t: float) -> np.ndarray:
        R = full[6:15].reshape(3, 3)
        psi = euler_from_rotation(R)[2]
        v_v = yaw_rotation(psi).T @ full[3:6]
        info: dict = {}
        if self.feature_source is None:
            s = self.study.moments_at(full[0:3], psi)
        else:
            s, info = self.feature_source(self._targets, full[0:3], R, t)
            if s is None:
                reason = str(info.get("reason", "target lost"))
                self.log.lost_target_events.append((t, reason))
                prev = self.log.measured_x[-1] if self.log.measured_x else None
                if prev is None:
                    raise RuntimeError(f"target not visible at t = {t}: {reason}")
                # dead reckoning with (5.4) over one interval from the last measurement
                zb = self.study.desired_depth
                s = prev[:4] + self.dt * ibvs_dynamics(prev, self._last_u, zb)[:4]
        self.log.feature_info.append(info)
        return np.concatenate([np.asarray(s, dtype=float), v_v])

    def _record(self, t: float, full: np.ndarray, meas: np.ndarray, eta_d: np.ndarray) -> None:
        self.log.time.append(t)
        self.log.full_state.append(full.copy())
        self.log.true_x.append(self.true_ibvs_state(full))
        self.log.measured_x.append(meas.copy())
        self.log.pixels.append(self.camera.to_pixels(np.nan_to_num(self.image_points(full))))
        self.log.desired_attitude.append(eta_d.copy())

    # -- Plant interface ----------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Back to the initial hover pose; re-seed the disturbance (and the front end)."""
        s = seed_rule(seed, self._seed)
        self.disturbance.reset(s)
        if self.feature_source is not None and hasattr(self.feature_source, "reset"):
            self.feature_source.reset(None if s is None else s + 1)
        self._full = self._x0_full.copy()
        self._t = 0.0
        self._last_u = np.array([0.0, 0.0, 0.0, 0.0])
        self.log = PlantLog()
        x0 = self._measure(self._full, 0.0)
        self._record(0.0, self._full, x0, euler_from_rotation(self._full[6:15].reshape(3, 3)))
        self.log.interval_min_margin.append(self.pixel_margin(self._full))
        self.log.interval_attitude_deviation.append(float("nan"))

    @property
    def initial_measurement(self) -> np.ndarray:
        """The measured ``[s, v^v]`` at ``t = 0`` (the ``x0`` of the closed loop)."""
        return self.log.measured_x[0].copy()

    @property
    def full_state(self) -> np.ndarray:
        """The current true rigid-body state (18,)."""
        return self._full.copy()

    def step(self, x: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
        """Apply ``u = [h_d, psi_dot_d]`` over one sampling interval; return measured ``x``."""
        x = as_vector("x", x, 7)
        u = as_vector("u", u, 4)
        g = self.params.gravity
        h_d, r_d = u[:3], float(u[3])
        psi0 = euler_from_rotation(self._full[6:15].reshape(3, 3))[2]
        # Sec. 5.2.3: psi_d(t+delta) and v_d(t+delta) from the measured state
        v_d = x[4:7] + self.dt * ibvs_dynamics(x, u, self.study.desired_depth)[4:7]
        dt_in = self.dt / self.inner_ratio
        h_sub = dt_in / self.substeps
        margin = np.inf
        deviation = 0.0
        tilt_path = _geodesic(*(camera_tilt_from_input(v, g) for v in (self._last_u, u)))
        eta_d = np.zeros(3)
        for j in range(self.inner_ratio):
            tau_rel = j * dt_in
            full = self._full
            R = full[6:15].reshape(3, 3)
            psi = euler_from_rotation(R)[2]
            v_v = yaw_rotation(psi).T @ full[3:6]
            v_ref = x[4:7] + (tau_rel / self.dt) * (v_d - x[4:7])
            h_cmd = h_d + self.gains.velocity_gain * (v_ref - v_v)
            if h_cmd[2] > g - 0.5:  # never command a downward thrust (free fall limit)
                h_cmd = np.array([h_cmd[0], h_cmd[1], g - 0.5])
            psi_d = psi0 + r_d * tau_rel
            F, tau, eta_d = inner_loop_command(full, h_cmd, psi_d, r_d, self.params, self.gains)
            for i in range(self.substeps):
                t = self._t + tau_rel + i * h_sub
                full = rk4_step(full, h_sub, F, tau, self.params, self.disturbance(t))
            self._full = full
            margin = min(margin, self.pixel_margin(full))
            R_cv = yaw_rotation(euler_from_rotation(full[6:15].reshape(3, 3))[2]).T @ (
                full[6:15].reshape(3, 3)
            )
            deviation = max(deviation, min(_rotation_angle(R_cv.T @ Rc) for Rc in tilt_path))
        self._t += self.dt
        self._last_u = u.copy()
        meas = self._measure(self._full, self._t)
        self._record(self._t, self._full, meas, eta_d)
        self.log.interval_min_margin.append(margin)
        self.log.interval_attitude_deviation.append(deviation)
        return meas

    # -- convenience ---------------------------------------------------------------
    def pixel_trajectory(self) -> np.ndarray:
        """Pixel coordinates of the targets at every sampling instant, ``(K+1, N, 2)``."""
        return np.array(self.log.pixels)

    def positions(self) -> np.ndarray:
        """Positions ``zeta^n`` at every sampling instant, ``(K+1, 3)``."""
        return np.array([f[0:3] for f in self.log.full_state])

    def attitudes(self) -> np.ndarray:
        """Euler angles at every sampling instant, ``(K+1, 3)``."""
        return np.array([euler_from_rotation(f[6:15].reshape(3, 3)) for f in self.log.full_state])
