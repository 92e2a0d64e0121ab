"""Process and measurement models of the 8-state filter, each with its Jacobian.

Every measurement function returns the predicted measurement ``h(x)`` and its Jacobian
``H = dh/dx`` (one row per measured quantity); the filter forms the innovation ``z - h(x)``.
The functions are pure: they read the state and the geometry they are given, nothing else.
"""

from __future__ import annotations

import math

import numpy as np

from ..arena import ray_cast
from .state import AX, AY, FRAME_YAW, GYRO_BIAS, N_FILTER, VX, VY, X, Y, YAW, YAW_RATE


def axis_transition(dt_s: float, tau_v_s: float, tau_a_s: float) -> np.ndarray:
    """3x3 transition of one world axis ``[p, v, a]`` over ``dt_s``.

    Constant acceleration with first-order decay of velocity and acceleration:
    ``p += v dt + a dt^2/2``, ``v = v exp(-dt/tau_v) + a dt``, ``a = a exp(-dt/tau_a)``.
    """
    return np.array([
        [1.0, dt_s, 0.5 * dt_s * dt_s],
        [0.0, math.exp(-dt_s / tau_v_s), dt_s],
        [0.0, 0.0, math.exp(-dt_s / tau_a_s)],
    ])


def axis_noise(dt_s: float, jerk_psd: float, position_psd: float) -> np.ndarray:
    """3x3 process noise of one axis: white jerk of PSD ``jerk_psd`` integrated over ``dt_s``."""
    d2, d3, d4, d5 = dt_s**2, dt_s**3, dt_s**4, dt_s**5
    q = jerk_psd * np.array([
        [d5 / 20.0, d4 / 8.0, d3 / 6.0],
        [d4 / 8.0, d3 / 3.0, d2 / 2.0],
        [d3 / 6.0, d2 / 2.0, dt_s],
    ])
    q[0, 0] += position_psd * dt_s
    return q


def process_model(dt_s: float, tau_v_s: float, tau_a_s: float, jerk_psd: float,
                  yaw_accel_psd: float, position_psd: float,
                  frame_yaw_psd: float = 0.0, gyro_bias_psd: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F`` and process noise ``Q`` (10x10) over a step of ``dt_s`` seconds.

    The two world axes follow :func:`axis_transition`; yaw integrates a constant yaw rate driven
    by white angular acceleration of PSD ``yaw_accel_psd`` [rad^2/s^3]; the frame yaw offset is a
    random walk of PSD ``frame_yaw_psd`` [rad^2/s], the gyro bias one of PSD ``gyro_bias_psd``
    [rad^2/s^3].
    """
    F = np.zeros((N_FILTER, N_FILTER))
    Q = np.zeros((N_FILTER, N_FILTER))
    fa = axis_transition(dt_s, tau_v_s, tau_a_s)
    qa = axis_noise(dt_s, jerk_psd, position_psd)
    for base in (X, Y):
        F[base:base + 3, base:base + 3] = fa
        Q[base:base + 3, base:base + 3] = qa
    F[YAW, YAW] = 1.0
    F[YAW, YAW_RATE] = dt_s
    F[YAW_RATE, YAW_RATE] = 1.0
    Q[YAW, YAW] = yaw_accel_psd * dt_s**3 / 3.0
    Q[YAW, YAW_RATE] = Q[YAW_RATE, YAW] = yaw_accel_psd * dt_s**2 / 2.0
    Q[YAW_RATE, YAW_RATE] = yaw_accel_psd * dt_s
    F[FRAME_YAW, FRAME_YAW] = 1.0
    Q[FRAME_YAW, FRAME_YAW] = frame_yaw_psd * dt_s
    F[GYRO_BIAS, GYRO_BIAS] = 1.0
    Q[GYRO_BIAS, GYRO_BIAS] = gyro_bias_psd * dt_s
    return F, Q


def gyro_model(x: np.ndarray) -> tuple[float, np.ndarray]:
    """Gyro (scale and axis already applied) measures the yaw rate plus its bias."""
    H = np.zeros(N_FILTER)
    H[YAW_RATE] = H[GYRO_BIAS] = 1.0
    return float(x[YAW_RATE] + x[GYRO_BIAS]), H


def accel_model(x: np.ndarray, lever_x_m: float = 0.0, lever_y_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Sensor-frame acceleration (forward, left) from the world-frame acceleration.

    With the sensors' heading ``psi = yaw + frame_yaw``, an accelerometer at the robot centre
    reads ``a_fwd = cos(psi) ax + sin(psi) ay``, ``a_left = -sin(psi) ax + cos(psi) ay``. One
    mounted at ``lever`` from the centre also feels the centripetal ``-yaw_rate^2 lever``
    (the tangential term needs the angular acceleration, which is not a state).
    """
    psi = x[YAW] + x[FRAME_YAW]
    c, s = math.cos(psi), math.sin(psi)
    ax, ay, w = x[AX], x[AY], x[YAW_RATE]
    h = np.array([c * ax + s * ay - w * w * lever_x_m, -s * ax + c * ay - w * w * lever_y_m])
    H = np.zeros((2, N_FILTER))
    H[0, AX], H[0, AY], H[0, YAW_RATE] = c, s, -2.0 * w * lever_x_m
    H[0, YAW] = H[0, FRAME_YAW] = -s * ax + c * ay
    H[1, AX], H[1, AY], H[1, YAW_RATE] = -s, c, -2.0 * w * lever_y_m
    H[1, YAW] = H[1, FRAME_YAW] = -c * ax - s * ay
    return h, H


def mag_model(x: np.ndarray, heading_offset_rad: float) -> tuple[float, np.ndarray]:
    """Magnetometer heading (after iron correction) = sensors' heading + a fixed offset."""
    H = np.zeros(N_FILTER)
    H[YAW] = H[FRAME_YAW] = 1.0
    return float(x[YAW] + x[FRAME_YAW] + heading_offset_rad), H


def tof_model(x: np.ndarray, walls: np.ndarray, angle_rad: float, lever_x_m: float,
              lever_y_m: float, latency_s: float) -> tuple[float, np.ndarray, float]:
    """Range seen by a ToF sensor: a ray cast from its mounting point to the nearest wall.

    The sensors' heading is ``yaw + frame_yaw``. The reading was taken ``latency_s`` before it
    reached the filter, so the ray is cast from the pose extrapolated back by that much,
    ``p - latency v`` and ``yaw - latency yaw_rate``; the Jacobian therefore also has velocity
    and yaw-rate terms.

    Returns
    -------
    range_m : float
        Predicted range (inf if the beam meets no wall).
    H : ndarray, shape (10,)
        Derivative of the range with respect to the state.
    cos_incidence : float
        Cosine of the angle between the beam and the wall normal.
    """
    yaw = x[YAW] + x[FRAME_YAW] - latency_s * x[YAW_RATE]
    c, s = math.cos(yaw), math.sin(yaw)
    px = x[X] - latency_s * x[VX] + c * lever_x_m - s * lever_y_m
    py = x[Y] - latency_s * x[VY] + s * lever_x_m + c * lever_y_m
    hit = ray_cast(walls, px, py, yaw + angle_rad)
    H = np.zeros(N_FILTER)
    if hit.wall < 0:
        return math.inf, H, 0.0
    dx, dy = hit.d_range_d_xy
    # The mounting point moves on a circle as the robot turns: d(p)/d(yaw) = R'(yaw) lever.
    dpx_dyaw = -s * lever_x_m - c * lever_y_m
    dpy_dyaw = c * lever_x_m - s * lever_y_m
    dyaw = dx * dpx_dyaw + dy * dpy_dyaw + hit.d_range_d_theta
    H[X], H[Y], H[YAW], H[FRAME_YAW] = dx, dy, dyaw, dyaw
    H[VX], H[VY], H[YAW_RATE] = -latency_s * dx, -latency_s * dy, -latency_s * dyaw
    return hit.range_m, H, hit.cos_incidence
