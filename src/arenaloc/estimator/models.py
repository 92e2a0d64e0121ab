"""Process and measurement models of the 8-state filter, each with its Jacobian.

Every measurement function returns the predicted measurement ``h(x)`` and its Jacobian
``H = dh/dx`` (one row per measured quantity); the filter forms the innovation ``z - h(x)``.
The functions are pure: they read the state and the geometry they are given, nothing else.

The non-linear ones are written once, as compiled scalar functions returning ``h`` and the
non-zero entries of ``H`` (:func:`ray_cast_walls`, :func:`tof_range`, :func:`accel_axis`): the
compiled filter calls them with its sparse index lists (:data:`TOF_H_INDEX`,
:data:`ACCEL_H_INDEX`), the reference filter through the dense wrappers below.

The transition is written once too, as compiled primitives: the step's terms
(:func:`transition_step`), ``F`` on one axis and on the heading (:func:`axis_step`,
:func:`yaw_step`), and ``F`` on a block of columns or ``F^T`` on a vector
(:func:`transition_times`, :func:`transition_transposed_times`). The compiled filter's predict
(:mod:`arenaloc.estimator.kernels`), the smoother's backward pass
(:mod:`arenaloc.estimator.smoother`) and the dense ``F`` (:func:`transition_into`, hence
:func:`process_model` of the reference filter) all apply them; the process noise of the motion
states is :func:`motion_noise`, for both filters.
"""

from __future__ import annotations

import math

import numpy as np

from numba import njit

from .state import AX, AY, FRAME_YAW, GYRO_BIAS, N_FILTER, VX, VY, X, Y, YAW, YAW_RATE


# ---------------------------------------------------------------------------------- process model
# The transition is written once, here: the step's terms (:func:`transition_step`), what ``F``
# does to one axis and to the heading (:func:`axis_step`, :func:`yaw_step` and their transposes),
# and the block forms built on them (:func:`transition_times`, :func:`transition_transposed_times`,
# the dense :func:`transition_into`). The compiled filter's predict, the smoother and the dense
# :func:`process_model` of the reference filter all call these. All but the dense
# :func:`transition_into` are inlined into their callers (``inline="always"``), so each compiles
# with its caller's floating-point flags (the smoother's fused multiply-adds, the filter's plain
# arithmetic), as the forms they replace did.

#: Longest step one prediction makes [s]. A longer gap between readings is predicted as this
#: long: after a minute without readings the filter knows nothing of the motion anyway, and a
#: gap of 1e62 s would otherwise overflow the covariance (``dt^5``) to inf.
MAX_PREDICT_S = 60.0


@njit(cache=True, inline="always")
def transition_step(dt, tau_v, tau_a):  # noqa: ANN001, ANN201 - compiled
    """The terms of the transition over a step: ``(dt, dt^2 / 2, exp(-dt / tau_v), exp(-dt / tau_a))``.

    ``dt`` is capped to ``[0, MAX_PREDICT_S]`` as the filter's predict caps it (it predicts only
    forward, at most :data:`MAX_PREDICT_S`); ``tau_v``, ``tau_a`` are the velocity and acceleration
    decay times [s]. Every other function of the transition takes this tuple (a *step*).
    """
    dt = min(max(dt, 0.0), MAX_PREDICT_S)
    return dt, 0.5 * dt * dt, math.exp(-dt / tau_v), math.exp(-dt / tau_a)


@njit(cache=True, inline="always")
def axis_step(p, v, a, step):  # noqa: ANN001, ANN201 - compiled
    """One world axis ``[p, v, a]`` moved over ``step`` (:func:`transition_step`): ``F_axis [p, v, a]``.

    Each axis is a constant-acceleration model whose velocity and acceleration decay to zero with
    time constants ``tau_v`` and ``tau_a`` (a robot that is not driven stops). Between readings

        p(t + dt) = p + v dt + a dt^2 / 2
        v(t + dt) = exp(-dt / tau_v) v + a dt
        a(t + dt) = exp(-dt / tau_a) a

    that is ``F_axis = [[1, dt, dt^2/2], [0, e_v, dt], [0, 0, e_a]]``: the constant-acceleration
    block ``exp(A dt)`` of ``A = [[0, 1, 0], [0, 0, 1], [0, 0, 0]]`` with the decays on its
    diagonal (the decays' effect on the off-diagonal terms is ``O(dt^2 / tau)``, a 5 ms step
    against 0.5 s taus, and left out). Applied to a column (``F x``, ``F P``) or to a row
    (``P F^T``, whose row ``i`` is ``F`` times row ``i`` of ``P``) alike.
    """
    dt, h, ev, ea = step
    return p + dt * v + h * a, ev * v + dt * a, ea * a


@njit(cache=True, inline="always")
def axis_step_transposed(p, v, a, step):  # noqa: ANN001, ANN201 - compiled
    """``F_axis^T [p, v, a]`` (see :func:`axis_step`): what the smoother's backward pass carries back."""
    dt, h, ev, ea = step
    return p, dt * p + ev * v, h * p + dt * v + ea * a


@njit(cache=True, inline="always")
def yaw_step(yaw, yaw_rate, step):  # noqa: ANN001, ANN201 - compiled
    """The heading over ``step``: it integrates a constant yaw rate, ``yaw + dt yaw_rate`` (the rate is kept)."""
    return yaw + step[0] * yaw_rate


@njit(cache=True, inline="always")
def yaw_step_transposed(yaw, yaw_rate, step):  # noqa: ANN001, ANN201 - compiled
    """The yaw-rate row of ``F^T [yaw, yaw_rate]`` (see :func:`yaw_step`): ``dt yaw + yaw_rate`` (the yaw is kept)."""
    return step[0] * yaw + yaw_rate


@njit(cache=True, inline="always")
def transition_times(A, B, m, step):  # noqa: ANN001, ANN201 - compiled
    """``B[:, :m] = F A[:, :m]`` for the transition ``F`` over ``step`` (:func:`transition_step`).

    ``F`` is block diagonal: :func:`axis_step` on each world axis, :func:`yaw_step` on the heading,
    the identity on the yaw rate and on whatever rows ``A`` has past it (the frame yaw offset and
    the gyro bias, random walks). ``A`` may be ``B`` (in place), and may have 8 rows (the estimate's
    states) or 10 (the filter's).
    """
    for b in (X, Y):
        for j in range(m):
            B[b, j], B[b + 1, j], B[b + 2, j] = axis_step(A[b, j], A[b + 1, j], A[b + 2, j], step)
    for j in range(m):
        B[YAW, j] = yaw_step(A[YAW, j], A[YAW_RATE, j], step)
        for k in range(YAW_RATE, A.shape[0]):
            B[k, j] = A[k, j]


@njit(cache=True, inline="always")
def transition_transposed_times(lam, v, step):  # noqa: ANN001, ANN201 - compiled
    """``v = F^T lam`` (10 states) for the transition over ``step`` (see :func:`transition_times`)."""
    for b in (X, Y):
        v[b], v[b + 1], v[b + 2] = axis_step_transposed(lam[b], lam[b + 1], lam[b + 2], step)
    v[YAW] = lam[YAW]
    v[YAW_RATE] = yaw_step_transposed(lam[YAW], lam[YAW_RATE], step)
    v[FRAME_YAW] = lam[FRAME_YAW]
    v[GYRO_BIAS] = lam[GYRO_BIAS]


@njit(cache=True)
def transition_into(F, dt, tau_v, tau_a):  # noqa: ANN001, ANN201 - compiled
    """The dense transition ``F`` (10x10) over ``dt`` into ``F``: :func:`transition_times` applied to the
    identity, ``dt`` capped as :func:`transition_step` caps it; ``tau_v``, ``tau_a`` the decay times [s]."""
    F[:, :] = 0.0
    for k in range(N_FILTER):
        F[k, k] = 1.0
    transition_times(F, F, N_FILTER, transition_step(dt, tau_v, tau_a))


@njit(cache=True, inline="always")
def motion_noise(dt, jerk_psd, yaw_accel_psd, position_psd):  # noqa: ANN001, ANN201 - compiled
    """The process noise of the motion states over ``dt``: the entries of one world axis's ``Q``
    (``q00 q01 q02 q11 q12 q22``, the same for both) and of the heading's (``y00 y01 y11``).

    Each axis is driven by white jerk of PSD ``jerk_psd`` [m^2/s^5]. For the continuous model
    ``ds/dt = A s + G w``, ``s = [p, v, a]``, ``G = [0, 0, 1]^T``, the discrete covariance is
    ``Q = integral_0^dt exp(A t) G q G^T exp(A^T t) dt``; with the undamped ``A`` of
    :func:`axis_step` (the damping is slow against a step) ``exp(A t) G = [t^2/2, t, 1]``, and the
    integral is the classic white-jerk matrix (Bar-Shalom, Li and Kirubarajan, *Estimation with
    Applications to Tracking and Navigation*, 2001, ch. 6)::

        Q_axis = jerk_psd [[dt^5/20, dt^4/8, dt^3/6],
                           [dt^4/8,  dt^3/3, dt^2/2],
                           [dt^3/6,  dt^2/2, dt    ]]  +  position_psd dt  (on p only: slip)

    The heading ``[yaw, yaw_rate]`` is driven by white angular acceleration of PSD
    ``yaw_accel_psd`` [rad^2/s^3], the same integral one order lower:
    ``Q_yaw = yaw_accel_psd [[dt^3/3, dt^2/2], [dt^2/2, dt]]``.
    """
    q, r = jerk_psd, yaw_accel_psd
    d2, d3, d4, d5 = dt * dt, dt ** 3, dt ** 4, dt ** 5
    return (q * d5 / 20.0 + position_psd * dt, q * d4 / 8.0, q * d3 / 6.0, q * d3 / 3.0, q * d2 / 2.0, q * dt,
            r * d3 / 3.0, r * d2 / 2.0, r * dt)


def process_model(dt_s: float, tau_v_s: float, tau_a_s: float, jerk_psd: float,
                  yaw_accel_psd: float, position_psd: float,
                  frame_yaw_psd: float = 0.0, gyro_bias_psd: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Transition ``F`` and process noise ``Q`` (10x10) over a step of ``dt_s`` seconds.

    ``F`` is :func:`transition_into`'s (``dt_s`` capped to ``[0, MAX_PREDICT_S]``, as the filter
    caps it, for ``Q`` too): the two world axes follow :func:`axis_step`, yaw integrates a constant
    yaw rate (:func:`yaw_step`). ``Q`` of the motion states is :func:`motion_noise`'s (white jerk
    per axis, white angular acceleration of the heading); the frame yaw offset is a random walk of
    PSD ``frame_yaw_psd`` [rad^2/s], the gyro bias one of PSD ``gyro_bias_psd`` [rad^2/s^3].
    """
    F = np.empty((N_FILTER, N_FILTER))
    transition_into(F, dt_s, tau_v_s, tau_a_s)
    dt_s = transition_step(dt_s, tau_v_s, tau_a_s)[0]  # the step F was built over: capped once, by its rule
    q00, q01, q02, q11, q12, q22, y00, y01, y11 = motion_noise(dt_s, jerk_psd, yaw_accel_psd, position_psd)
    Q = np.zeros((N_FILTER, N_FILTER))
    for base in (X, Y):
        Q[base:base + 3, base:base + 3] = [[q00, q01, q02], [q01, q11, q12], [q02, q12, q22]]
    Q[YAW, YAW], Q[YAW, YAW_RATE], Q[YAW_RATE, YAW], Q[YAW_RATE, YAW_RATE] = y00, y01, y01, y11
    Q[FRAME_YAW, FRAME_YAW] = frame_yaw_psd * dt_s
    Q[GYRO_BIAS, GYRO_BIAS] = gyro_bias_psd * dt_s
    return F, Q


#: The states a ToF range depends on, in the order :func:`tof_range` returns their derivatives.
TOF_H_INDEX = (X, Y, YAW, FRAME_YAW, VX, VY, YAW_RATE)
#: The states an accelerometer axis depends on, in the order :func:`accel_axis` returns them.
ACCEL_H_INDEX = (AX, AY, YAW, FRAME_YAW, YAW_RATE)
#: The gyro measures ``yaw_rate + gyro_bias``; the magnetometer ``yaw + frame_yaw`` (unit weights).
GYRO_H_INDEX = (YAW_RATE, GYRO_BIAS)
MAG_H_INDEX = (YAW, FRAME_YAW)


@njit(cache=True, inline="always")
def wall_hit(walls, w, px, py, ux, uy):  # noqa: ANN001, ANN201 - compiled
    """Distance along the ray ``p + s u`` (``u`` a unit vector) to wall ``w`` of ``walls`` (segments
    ``x0, y0, x1, y1``), or ``inf`` when the ray misses it: with the wall through ``a`` with direction
    ``e`` and normal ``n = (-e_y, e_x)``, ``s = n.(a - p) / n.u``, a hit when ``s > 0`` and the point
    lies between the wall's ends. A ray along the wall (``|n.u| <= 1e-12``) misses it."""
    ax, ay = walls[w, 0], walls[w, 1]
    ex, ey = walls[w, 2] - ax, walls[w, 3] - ay
    nx, ny = -ey, ex
    nu = nx * ux + ny * uy
    if abs(nu) <= 1e-12:
        return math.inf
    rx, ry = ax - px, ay - py
    s = (nx * rx + ny * ry) / nu
    along = (rx * uy - ry * ux) / (ux * ey - uy * ex)
    return s if s > 0 and 0.0 <= along <= 1.0 else math.inf


@njit(cache=True)
def ray_cast_walls(walls, px, py, theta):  # noqa: ANN001, ANN201 - compiled
    """Range to the nearest wall along a ray; ``(range, dr/dx, dr/dy, dr/dtheta, cos_incidence)``.

    ``walls`` is (W, 4) of segments ``x0, y0, x1, y1``. With the ray ``p + s u``,
    ``u = (cos theta, sin theta)``, and a wall through ``a`` with direction ``e`` and normal
    ``n = (-e_y, e_x)``: ``s = n.(a - p) / n.u``, so ``ds/dp = -n / n.u`` and
    ``ds/dtheta = -s n.u' / n.u``. Returns ``range = inf`` when no wall is hit. Same geometry as
    :func:`arenaloc.arena.ray_cast`.
    """
    ux, uy = math.cos(theta), math.sin(theta)
    best = math.inf
    k = -1
    for w in range(walls.shape[0]):
        s = wall_hit(walls, w, px, py, ux, uy)
        if s < best:
            best = s
            k = w
    if k < 0:
        return math.inf, 0.0, 0.0, 0.0, 0.0
    ex, ey = walls[k, 2] - walls[k, 0], walls[k, 3] - walls[k, 1]
    nx, ny = -ey, ex
    nu = nx * ux + ny * uy
    dtheta = -best * (nx * -uy + ny * ux) / nu
    return best, -nx / nu, -ny / nu, dtheta, abs(nu) / math.hypot(nx, ny)


#: Slack added to every side of a box of :func:`wall_boxes` [m], so that a hit that rounding puts on
#: a box's edge (a wall along an axis makes a box of zero width) is never culled.
BOX_SLACK_M = 1e-6


def wall_boxes(walls: np.ndarray) -> tuple[np.ndarray, int]:
    """Bounding boxes of runs of consecutive walls, for :func:`nearest_wall_range`: ``(boxes, size)``.

    Walls ``c * size`` to ``(c + 1) * size - 1`` lie in box ``c`` (``x_min, x_max, y_min, y_max``,
    widened by :data:`BOX_SLACK_M`); ``size`` is about the square root of the wall count, so a ray
    tests as many boxes as walls in the few boxes it meets. An outline's sides come in order around
    it, so a run of them is a short stretch of wall with a small box.
    """
    walls = np.asarray(walls, dtype=float).reshape(-1, 4)
    size = max(8, math.ceil(math.sqrt(walls.shape[0])))
    boxes = np.empty((-(-walls.shape[0] // size), 4))
    for c in range(boxes.shape[0]):
        run = walls[c * size:(c + 1) * size]
        xs, ys = run[:, [0, 2]], run[:, [1, 3]]
        boxes[c] = (xs.min() - BOX_SLACK_M, xs.max() + BOX_SLACK_M, ys.min() - BOX_SLACK_M, ys.max() + BOX_SLACK_M)
    return boxes, size


@njit(cache=True)
def nearest_wall_range(walls, boxes, size, px, py, theta):  # noqa: ANN001, ANN201 - compiled
    """The range of :func:`ray_cast_walls` (the same number, bit for bit), testing only the walls of
    the boxes of :func:`wall_boxes` that the ray meets nearer than the nearest hit so far.

    The start search and relocalization cast millions of rays: against a 1000-sided outline every
    ray tested every wall (107 s for one 14 s log); a box the ray misses holds no hit, and one it
    enters beyond the nearest hit none nearer, so the minimum over the walls tested is the minimum
    over all of them.
    """
    ux, uy = math.cos(theta), math.sin(theta)
    best = math.inf
    n = walls.shape[0]
    for c in range(boxes.shape[0]):
        lo, hi = 0.0, best  # the ray's stretch inside the box, within (0, best)
        if ux != 0.0:
            t1, t2 = (boxes[c, 0] - px) / ux, (boxes[c, 1] - px) / ux
            lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
        elif px < boxes[c, 0] or px > boxes[c, 1]:
            continue
        if uy != 0.0:
            t1, t2 = (boxes[c, 2] - py) / uy, (boxes[c, 3] - py) / uy
            lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
        elif py < boxes[c, 2] or py > boxes[c, 3]:
            continue
        if lo > hi:
            continue
        for w in range(c * size, min((c + 1) * size, n)):
            best = min(best, wall_hit(walls, w, px, py, ux, uy))  # ray_cast_walls' test: the same range
    return best


@njit(cache=True)
def tof_range(x, walls, angle_rad, lever_x_m, lever_y_m, latency_s):  # noqa: ANN001, ANN201 - compiled
    """Range seen by a ToF sensor and the non-zero entries of its Jacobian (see :func:`tof_model`).

    Returns ``(range, cos_incidence, H)`` with ``H`` the derivatives with respect to the states of
    :data:`TOF_H_INDEX` (a tuple); ``range = inf`` (and ``H`` zero) when the beam meets no wall.
    """
    yaw = x[YAW] + x[FRAME_YAW] - latency_s * x[YAW_RATE]
    c, s = math.cos(yaw), math.sin(yaw)
    px = x[X] - latency_s * x[VX] + c * lever_x_m - s * lever_y_m
    py = x[Y] - latency_s * x[VY] + s * lever_x_m + c * lever_y_m
    r, dx, dy, dth, cos_inc = ray_cast_walls(walls, px, py, yaw + angle_rad)
    if not math.isfinite(r):
        return r, 0.0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # The mounting point moves on a circle as the robot turns: d(p)/d(yaw) = R'(yaw) lever.
    dyaw = dx * (-s * lever_x_m - c * lever_y_m) + dy * (c * lever_x_m - s * lever_y_m) + dth
    return r, cos_inc, (dx, dy, dyaw, dyaw, -latency_s * dx, -latency_s * dy, -latency_s * dyaw)


@njit(cache=True)
def accel_axis(x, axis, lever_x_m, lever_y_m, mount_yaw_rad):  # noqa: ANN001, ANN201 - compiled
    """One board-axis acceleration (``axis`` 0 forward, 1 left; see :func:`accel_model`).

    Returns ``(h, H)`` with ``H`` the derivatives with respect to the states of
    :data:`ACCEL_H_INDEX` (a tuple); ``(lever_x_m, lever_y_m)`` is the board's position in the
    robot's frame and ``mount_yaw_rad`` its heading in the sensors' frame: the centripetal
    ``-yaw_rate^2 lever``, a vector in the robot's frame, is read on the board's axes too.
    """
    psi = x[YAW] + x[FRAME_YAW] + mount_yaw_rad
    c, s = math.cos(psi), math.sin(psi)
    cm, sm = math.cos(mount_yaw_rad), math.sin(mount_yaw_rad)
    ax, ay, w = x[AX], x[AY], x[YAW_RATE]
    if axis == 0:
        lever = cm * lever_x_m + sm * lever_y_m
        d_psi = -s * ax + c * ay
        return c * ax + s * ay - w * w * lever, (c, s, d_psi, d_psi, -2.0 * w * lever)
    lever = -sm * lever_x_m + cm * lever_y_m
    d_psi = -c * ax - s * ay
    return -s * ax + c * ay - w * w * lever, (-s, c, d_psi, d_psi, -2.0 * w * lever)


def dense_row(index: tuple[int, ...], values: tuple[float, ...]) -> np.ndarray:
    """A Jacobian row (10,) from its non-zero entries."""
    H = np.zeros(N_FILTER)
    H[list(index)] = values
    return H


def gyro_model(x: np.ndarray) -> tuple[float, np.ndarray]:
    """Gyro (scale and axis already applied) measures the yaw rate plus its bias."""
    return float(x[YAW_RATE] + x[GYRO_BIAS]), dense_row(GYRO_H_INDEX, (1.0, 1.0))


def accel_model(x: np.ndarray, lever_x_m: float = 0.0, lever_y_m: float = 0.0,
                mount_yaw_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Sensor-frame acceleration (forward, left) from the world-frame acceleration.

    With the accelerometer's heading ``psi = yaw + frame_yaw + mount_yaw`` (the sensors' heading,
    turned by the board's mounting yaw in the rangefinders' frame), an accelerometer at the robot
    centre reads ``a_fwd = cos(psi) ax + sin(psi) ay``, ``a_left = -sin(psi) ax + cos(psi) ay``.
    One mounted at ``lever`` (robot frame) from the centre also feels the centripetal
    ``-yaw_rate^2 lever``, read on the board's axes (the tangential term needs the angular
    acceleration, which is not a state).
    """
    x = np.asarray(x, dtype=float)
    forward, H_forward = accel_axis(x, 0, lever_x_m, lever_y_m, mount_yaw_rad)
    left, H_left = accel_axis(x, 1, lever_x_m, lever_y_m, mount_yaw_rad)
    return np.array([forward, left]), np.vstack([dense_row(ACCEL_H_INDEX, H_forward), dense_row(ACCEL_H_INDEX, H_left)])


def mag_model(x: np.ndarray, heading_offset_rad: float) -> tuple[float, np.ndarray]:
    """Magnetometer heading (after iron correction) = sensors' heading + a fixed offset."""
    return float(x[YAW] + x[FRAME_YAW] + heading_offset_rad), dense_row(MAG_H_INDEX, (1.0, 1.0))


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
    r, cos_inc, H = tof_range(np.asarray(x, dtype=float), np.ascontiguousarray(walls, dtype=float), angle_rad,
                              lever_x_m, lever_y_m, latency_s)
    return r, dense_row(TOF_H_INDEX, H), cos_inc
