"""The filter's scalar rules, written once for the compiled and the reference filter.

Validity checks, gates, the Huber weight, the stillness test and the arena bound: plain scalar
functions, compiled with numba, that :mod:`arenaloc.estimator.kernels` calls from its loop and
:class:`arenaloc.estimator.reference.ReferenceEstimator` calls from Python. The two filters then
differ only in their linear algebra (structured and in place versus dense NumPy).
"""

from __future__ import annotations

import math

from numba import njit

from .state import (
    ACCEPTED,
    REJECT_CAP,
    REJECT_GATE,
    REJECT_INCIDENCE,
    REJECT_NO_WALL,
    REJECT_NONFINITE,
    REJECT_RANGE,
    REJECT_SIGNAL,
    REJECT_STATUS,
    REJECT_TURNING,
    X,
    Y,
)


@njit(cache=True)
def variance_ok(S):  # noqa: ANN001, ANN201 - compiled
    """Whether an innovation variance can be used: finite and positive."""
    return math.isfinite(S) and S > 0.0


@njit(cache=True)
def late_rate_yaw_gain(latency_s, rate_gain):  # noqa: ANN001, ANN201 - compiled
    """Extra gain of the heading on a gyro reading that is the yaw rate ``latency_s`` before its time.

    Between readings the filter turns its heading at its rate estimate, so by a reading's time
    ``t`` it has turned at the old rate ``w_old`` over ``[t - L, t]``, where the body already
    turned at the rate the reading reports. After the update has moved the rate to ``w_new``
    (by ``K_rate * innovation``) the heading at ``t`` is ``L (w_new - w_old)`` further:
    ``yaw(t) = yaw(t - L) + L w_new``, as if the reading had been applied at ``t - L``. So the
    heading's gain gains ``L K_rate`` (:func:`arenaloc.estimator.kernels.gain_update` keeps the
    Joseph covariance right for that gain). Every reading keeps its own time: batch, live and a
    recording's replay apply it identically. The rest of the lag (ToF and accelerometer readings
    within ``L`` before ``t`` saw the old rate) is second order: ``L`` times the rate change.
    """
    return latency_s * rate_gain


@njit(cache=True)
def tof_reading_reason(range_m, z_m, signal_kcps, status, status_ok, min_range_m, max_range_m,  # noqa: ANN001, ANN201
                       min_signal_kcps, yaw_rate_radps, max_yaw_rate_radps):
    """Why a ToF reading is not used before any model is evaluated (``ACCEPTED`` if it may be).

    In order: a non-finite range or status; a status not in ``status_ok`` (the sensor's own
    validity codes); a range outside the sensor's working limits; a weak return signal; the
    robot turning faster than the beams can be trusted (their latency smears the range).
    """
    if not (math.isfinite(z_m) and math.isfinite(status)):
        return REJECT_NONFINITE
    ok = False
    for code in status_ok:
        if status == code:
            ok = True
    if not ok:
        return REJECT_STATUS
    if not (min_range_m <= range_m <= max_range_m):
        return REJECT_RANGE
    if not (signal_kcps >= min_signal_kcps):
        return REJECT_SIGNAL
    if abs(yaw_rate_radps) > max_yaw_rate_radps:
        return REJECT_TURNING
    return ACCEPTED


@njit(cache=True)
def corrected_range(reading_m, bias_m, range_scale):  # noqa: ANN001, ANN201 - compiled
    """The range a ToF reading stands for, from the sensor's linear response
    ``reading = range_scale * range + bias_m`` (scalars or arrays)."""
    return (reading_m - bias_m) / range_scale


@njit(cache=True)
def tof_status_noise(status, status_ok, status_noise_m):  # noqa: ANN001, ANN201 - compiled
    """The noise of a reading with range-status ``status``: that of its code in ``status_ok``
    (``status_noise_m``, one per code), NaN for a code not listed."""
    for k in range(status_ok.shape[0]):
        if status == status_ok[k]:
            return status_noise_m[k]
    return math.nan


@njit(cache=True)
def tof_variance(noise_m, range_scale, incidence_noise_m, cos_incidence, range_rate_mps, latency_std_s):  # noqa: ANN001, ANN201
    """Variance of a ToF range corrected to the true range, ``(reading - bias) / range_scale``.

    A reading's noise ``noise_m`` is in the sensor's units, so the corrected range's is
    ``noise_m / range_scale``. A beam meeting a wall at incidence ``a`` spreads its footprint over
    ``1 / cos a`` of the wall, and the range it reports wanders over that footprint: the error
    grows about as ``tan a`` (VL53L1X datasheet, section on target reflectance and angle; the
    measured logs show about 7 mm square on and 90 mm at 20-30 degrees for one sensor), added
    in quadrature as ``incidence_noise_m tan a``.

    A latency known only to ``latency_std_s`` (it differs from run to run) is not estimated: a
    reading taken ``delta`` later than modelled is off by ``dr/dt delta``, to first order, so its
    variance grows by ``(range_rate_mps latency_std_s)^2``, with ``dr/dt`` the predicted range's
    rate of change (:func:`tof_range_rate`). Still or sliding along a wall, nothing is added. This
    treats the latency's error as new at every reading (white); a consider (Schmidt) filter would
    also carry its correlation with the state, since within a run the error is the same for every
    reading (Simon, *Optimal State Estimation*, 2006, section 7.5).
    """
    sd = noise_m / range_scale
    R = sd * sd
    if incidence_noise_m > 0.0:
        c2 = cos_incidence * cos_incidence
        R += incidence_noise_m * incidence_noise_m * (1.0 - c2) / c2 if c2 > 0.0 else math.inf
    if latency_std_s > 0.0:
        late = range_rate_mps * latency_std_s
        R += late * late
    return R


@njit(cache=True)
def tof_range_rate(d_range_dx, d_range_dy, d_range_dyaw, vx_mps, vy_mps, yaw_rate_radps):  # noqa: ANN001, ANN201
    """How fast the predicted range changes [m/s]: the model's Jacobian (the range's derivatives
    by position and by heading) times the velocity and the yaw rate."""
    return d_range_dx * vx_mps + d_range_dy * vy_mps + d_range_dyaw * yaw_rate_radps


@njit(cache=True)
def tof_fit_reason(h_m, S, cos_incidence, innovation_m, cos_max_incidence, chi2_gate, cap_m):  # noqa: ANN001, ANN201
    """Why a ToF range is not applied given its prediction (``ACCEPTED`` if it is).

    No wall on the beam; an unusable variance; a wall met too obliquely (the beam's footprint
    spreads along it); normalised innovation squared above the chi-square gate; an innovation
    above the absolute cap (a gate alone lets a large error through once ``S`` has grown).
    """
    if not math.isfinite(h_m):
        return REJECT_NO_WALL
    if not variance_ok(S):
        return REJECT_NONFINITE
    if cos_incidence < cos_max_incidence:
        return REJECT_INCIDENCE
    if innovation_m * innovation_m / S > chi2_gate:
        return REJECT_GATE
    if abs(innovation_m) > cap_m:
        return REJECT_CAP
    return ACCEPTED


@njit(cache=True)
def counts_as_lost(reason):  # noqa: ANN001, ANN201 - compiled
    """Whether a ToF reason counts towards re-acquisition (the reading disagreed with the state)."""
    return reason == REJECT_GATE or reason == REJECT_CAP or reason == REJECT_NO_WALL


@njit(cache=True)
def feeds_health(reason):  # noqa: ANN001, ANN201 - compiled
    """Whether a ToF reason feeds the divergence detector: its innovation was formed, or its beam
    met no wall from the estimate (:func:`health_nis`)."""
    return (reason == ACCEPTED or reason == REJECT_GATE or reason == REJECT_CAP or reason == REJECT_INCIDENCE
            or reason == REJECT_NO_WALL)


@njit(cache=True)
def health_nis(reason, innovation_m, S, chi2_gate):  # noqa: ANN001, ANN201 - compiled
    """The NIS a ToF reading gives the divergence detector: ``innovation^2 / S``, or for a beam
    that meets no wall from the estimate a gate's worth (``chi2_gate``, what a gated-out reading
    counts once clipped): a real reading the estimate cannot explain is as bad as one far off,
    and a filter lost outside every beam's reach would otherwise look healthy."""
    if reason == REJECT_NO_WALL:
        return chi2_gate
    return innovation_m * innovation_m / S


@njit(cache=True)
def huber_variance(R, S, nis, k):  # noqa: ANN001, ANN201 - compiled
    """Measurement variance of a Huber-weighted update: ``R`` within ``k`` sigma, inflated beyond.

    With ``nis > k^2`` the variance is raised by ``(nis / k^2 - 1) S`` so that the innovation,
    normalised by the new ``S``, is exactly ``k`` sigma: one outlier moves the state at most as
    much as a ``k``-sigma reading.
    """
    k2 = k * k
    return R if nis <= k2 else R + (nis / k2 - 1.0) * S


@njit(cache=True)
def turning_speed_variance(std_mps, tau_s, dt_s, yaw_rate_radps, min_rate_radps, v_mps, var_v, k):  # noqa: ANN001, ANN201 - compiled
    """Variance of the zero-velocity pseudo-measurement of one world-axis velocity ``v_mps``
    (filter variance ``var_v``) by one IMU reading ``dt_s`` after the last, or ``inf`` (no
    update) when the robot does not turn faster than ``min_rate_radps`` or the prior is off
    (``std_mps`` 0).

    The prior says the velocity while turning is a zero-mean process of spread ``std_mps`` and
    correlation time (integral time scale) ``tau_s``: its spectral density at zero frequency is
    ``2 std_mps^2 tau_s``, so over ``tau_s`` it is worth one measurement of variance
    ``R_tau = 2 std_mps^2``. Readings ``dt_s`` apart that share it out each carry
    ``R_tau tau_s / dt_s``, and the prior's weight per second does not depend on the IMU's rate:
    the discrete form ``R_k = R / dt`` of a continuous measurement's noise (Gelb, *Applied Optimal
    Estimation*, 1974, ch. 4).

    Robots also turn while they drive: the prior is heavy-tailed. Its one-``tau_s`` measurement
    is Huber-weighted (:func:`huber_variance`, threshold ``k`` sigma) by how far the filter's
    velocity is from zero, ``v^2 / (var_v + R_tau)``: a filter that sees the robot drive through
    a turn is held back no more than by a ``k``-sigma prior.
    """
    if std_mps <= 0.0 or not dt_s > 0.0 or not abs(yaw_rate_radps) > min_rate_radps:
        return math.inf
    r_tau = 2.0 * std_mps * std_mps
    s_tau = var_v + r_tau
    return huber_variance(r_tau, s_tau, v_mps * v_mps / s_tau, k) * tau_s / dt_s


@njit(cache=True)
def widen_along_beam(P, hx, hy, innovation):  # noqa: ANN001, ANN201 - compiled
    """Position variance added along what one ToF sensor measures, after its readings disagreed
    with the state several times in a row while the other sensors' were accepted.

    A range constrains the position only along ``h = (dr/dx, dr/dy)``. When one sensor keeps
    disagreeing while the others agree, either it sees something other than the map or the
    position is off along ``h``, in a direction the accepted readings do not measure (the robot
    drove or shook while every accepted beam was on walls of the other axis): the filter's
    variance there is then too small, and every further reading of that direction is gated out
    for good. A switching model that takes the second explanation after the run of rejections
    adds ``innovation^2 / |h|^2`` of variance along ``h / |h|``: the latest disagreement becomes
    a one-sigma position error, so the next reading is weighed (Huber-weighted: a sensor that
    does see something else moves the state no more than a k-sigma reading each time) instead
    of refused. The re-acquisition of :data:`~arenaloc.config.GatingConfig` ``reacquire_after``
    is the same rule for all sensors disagreeing at once.
    """
    n2 = hx * hx + hy * hy
    if not n2 > 0.0 or not math.isfinite(innovation):
        return
    var = innovation * innovation / n2
    ux, uy = hx / math.sqrt(n2), hy / math.sqrt(n2)
    P[X, X] += var * ux * ux
    P[X, Y] += var * ux * uy
    P[Y, X] += var * ux * uy
    P[Y, Y] += var * uy * uy


@njit(cache=True)
def is_still(enabled, window_s, t_s, t_motion_s):  # noqa: ANN001, ANN201 - compiled
    """Whether no gyro or accelerometer reading showed motion for ``window_s`` before ``t_s``."""
    return enabled > 0 and t_s - t_motion_s >= window_s


#: Columns of a beam's steadiness record (:func:`track_beam_steadiness`): the mean of its
#: readings since it last moved [m], how many, when it last moved and when it was last seen [s],
#: and the unit direction in which its range grows with the position (``-`` the wall's normal).
BEAM_MEAN, BEAM_COUNT, BEAM_T_MOVED, BEAM_T_SEEN, BEAM_GX, BEAM_GY = range(6)
BEAM_FIELDS = 6


@njit(cache=True)
def track_beam_steadiness(beam, t_s, z_m, noise_m, sigmas, dr_dx, dr_dy, t_imu_motion_s):  # noqa: ANN001, ANN201 - compiled
    """Fold one accepted ToF range into its beam's steadiness record ``beam`` (in place).

    The range has *moved* when it leaves the mean of the readings since the beam last moved by
    more than ``sigmas`` standard deviations of their difference (``noise_m sqrt(1 + 1/n)``); the
    mean then restarts at this reading. It restarts too when the IMU's moving means showed motion
    since (``t_imu_motion_s``, see :func:`is_still_vibrating`): the readings of a robot still
    braking would bias the mean, and the last centimetres of the stop would read as motion.
    ``dr_dx, dr_dy`` (the range's gradient in position, from the ray cast) give the one direction
    of motion this beam can see: a robot moving along the wall it meets leaves the range
    unchanged, so a steady range says nothing of that motion.
    """
    n = beam[BEAM_COUNT]
    if (n <= 0 or beam[BEAM_T_MOVED] < t_imu_motion_s
            or abs(z_m - beam[BEAM_MEAN]) > sigmas * noise_m * math.sqrt(1.0 + 1.0 / n)):
        beam[BEAM_MEAN] = z_m
        beam[BEAM_COUNT] = 1.0
        beam[BEAM_T_MOVED] = t_s
    else:
        beam[BEAM_COUNT] = n + 1.0
        beam[BEAM_MEAN] += (z_m - beam[BEAM_MEAN]) / (n + 1.0)
    beam[BEAM_T_SEEN] = t_s
    g = math.hypot(dr_dx, dr_dy)
    beam[BEAM_GX] = dr_dx / g if g > 0.0 else 0.0
    beam[BEAM_GY] = dr_dy / g if g > 0.0 else 0.0


@njit(cache=True)
def vibration_clock_after_motion(enabled, window_s, t_s, t_motion_s, t_imu_motion_s):  # noqa: ANN001, ANN201 - compiled
    """The clock of :func:`is_still_vibrating` (``t_imu_motion_s``) after an IMU reading above the
    per-reading thresholds at ``t_s``: ``inf`` (the test disarmed) if the robot stood quiet until
    then (:func:`is_still` with ``t_motion_s`` before this reading), else unchanged.

    A quiet IMU that starts to vibrate is the motors starting, and motion follows: within a
    fraction of a second on the real logs, and so slowly at first (3 cm/s after 0.5 s on the
    simulated circuit) that neither the ranges nor the IMU means tell it from standing. So a
    vibrating stop counts only once the IMU means have shown a move (braking into the stop, a
    turn) since: they re-arm the test by setting the clock to their time.
    """
    return math.inf if is_still(enabled, window_s, t_s, t_motion_s) else t_imu_motion_s


@njit(cache=True)
def is_still_vibrating(enabled, window_s, t_s, t_imu_motion_s, beams, vx_mps, vy_mps, pvv_xx, pvv_xy, pvv_yy,  # noqa: ANN001, ANN201 - compiled
                       zupt_variance, chi2_gate, min_spread, max_unseen_mps):
    """Whether the robot stands still with its motors vibrating the IMU (readings above the
    per-reading thresholds of :func:`is_still`).

    Vibration is zero-mean and fast; motion is not, or it shows in the ranges. Still when, for
    ``window_s`` before ``t_s``:

    * the IMU's moving means showed no acceleration or turn (``t_imu_motion_s``, the last time
      they did, is at least ``window_s`` old; ``inf`` while the test is disarmed, see
      :func:`vibration_clock_after_motion`): the robot is not speeding up, braking or turning;
    * the filter's velocity (``vx_mps, vy_mps``, covariance ``pvv_*``), integrated from the
      accelerometer, agrees with zero: the zero-velocity update's normalised innovation squared,
      with ``zupt_variance`` per axis, is within ``chi2_gate`` (two degrees of freedom). A robot
      starting off slowly shows it here before its ranges change by more than their noise;
    * no ToF beam accepted in the window moved (:func:`track_beam_steadiness`); and those beams
      see motion in every direction: the smallest eigenvalue of the sum of their directions'
      outer products is at least ``min_spread`` (``1 - cos`` of the angle between two beams);
    * failing that, a direction no beam sees is left (beams on walls of one axis): there the
      filter's own velocity (``vx_mps, vy_mps``) must be within ``max_unseen_mps`` of zero,
      with at least one beam seeing the other direction. A robot cruising along that direction
      would show its speed there; a stop leaves only the small velocity error that would
      otherwise integrate.
    """
    if enabled <= 0 or t_s - t_imu_motion_s < window_s:
        return False
    a, b, d = pvv_xx + zupt_variance, pvv_xy, pvv_yy + zupt_variance
    det = a * d - b * b
    if not (det > 0.0 and (d * vx_mps * vx_mps - 2.0 * b * vx_mps * vy_mps + a * vy_mps * vy_mps) <= chi2_gate * det):
        return False
    sxx = sxy = syy = 0.0
    for k in range(beams.shape[0]):
        if t_s - beams[k, BEAM_T_SEEN] <= window_s:
            if t_s - beams[k, BEAM_T_MOVED] < window_s:
                return False
            gx, gy = beams[k, BEAM_GX], beams[k, BEAM_GY]
            sxx += gx * gx
            sxy += gx * gy
            syy += gy * gy
    # Eigenvalues of [[sxx, sxy], [sxy, syy]] and the eigenvector (ex, ey) of the smaller one.
    half_trace, half_gap = 0.5 * (sxx + syy), math.hypot(0.5 * (sxx - syy), sxy)
    smallest, largest = half_trace - half_gap, half_trace + half_gap
    if smallest >= min_spread:
        return True
    if largest < min_spread:
        return False
    ex, ey = (sxy, smallest - sxx) if abs(sxy) > 0.0 else ((1.0, 0.0) if sxx <= syy else (0.0, 1.0))
    norm = math.hypot(ex, ey)
    return abs(vx_mps * ex + vy_mps * ey) <= max_unseen_mps * norm


@njit(cache=True)
def nearest_on_wall(px, py, wall):  # noqa: ANN001, ANN201 - compiled
    """The point of segment ``wall`` (``x0, y0, x1, y1``) nearest to ``(px, py)``."""
    ex, ey = wall[2] - wall[0], wall[3] - wall[1]
    length2 = ex * ex + ey * ey
    t = 0.0 if length2 <= 0.0 else min(max(((px - wall[0]) * ex + (py - wall[1]) * ey) / length2, 0.0), 1.0)
    return wall[0] + t * ex, wall[1] + t * ey


@njit(cache=True)
def in_free_space(px, py, walls, n_sides, margin_m):  # noqa: ANN001, ANN201 - compiled
    """Whether ``(px, py)`` is inside the arena polygons and ``margin_m`` from every wall.

    The first ``n_sides`` walls are the sides of the closed outline and obstacle polygons: a point
    is inside when a horizontal ray from it crosses them an odd number of times (even-odd rule;
    the half-open test ``(y0 > py) != (y1 > py)`` counts a ray through a vertex once). The
    distance test covers every wall, extra segments included; a nanometre of slack lets a point
    placed exactly ``margin_m`` from a wall count as inside.
    """
    inside = False
    for k in range(n_sides):
        x0, y0, x1, y1 = walls[k, 0], walls[k, 1], walls[k, 2], walls[k, 3]
        if (y0 > py) != (y1 > py) and px < x0 + (py - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    if not inside:
        return False
    for k in range(walls.shape[0]):
        qx, qy = nearest_on_wall(px, py, walls[k])
        if math.hypot(px - qx, py - qy) < margin_m - 1e-9:
            return False
    return True


@njit(cache=True)
def _wall_inward(px, py, walls, inward, k):  # noqa: ANN001, ANN201 - compiled
    """Unit normal of wall ``k`` into free space; for a wall with free space on both sides (zero
    in ``inward``), the normal on the side of ``(px, py)``."""
    ix, iy = inward[k, 0], inward[k, 1]
    if ix != 0.0 or iy != 0.0:
        return ix, iy
    ex, ey = walls[k, 2] - walls[k, 0], walls[k, 3] - walls[k, 1]
    length = math.hypot(ex, ey)
    if length <= 0.0:
        return 0.0, 0.0
    ix, iy = -ey / length, ex / length
    if (px - walls[k, 0]) * ix + (py - walls[k, 1]) * iy < 0.0:
        return -ix, -iy
    return ix, iy


@njit(cache=True)
def _project_to_free_space(px, py, walls, inward, n_sides, margin_m):  # noqa: ANN001, ANN201 - compiled
    """The nearest point of free space to ``(px, py)``, which lies outside it.

    Free space is bounded by each wall's offset, ``margin_m`` along its inward normal, and by arcs
    of radius ``margin_m`` around wall ends that stick into it (an obstacle's corners, the L's
    inner corner). So the nearest point of free space is one of: the point nearest on an offset
    wall; the point of an arc towards ``(px, py)``; or a corner where two offset walls cross (a
    convex corner of the arena). Every such candidate that is in free space is tried; the nearest
    wins. (Should none be, the point is left where it is: no arena config reaches that.)
    """
    best_m, bx, by = math.inf, px, py
    n = walls.shape[0]
    for k in range(n):
        ix, iy = _wall_inward(px, py, walls, inward, k)
        qx, qy = nearest_on_wall(px, py, walls[k])
        cands = [(qx + margin_m * ix, qy + margin_m * iy)]
        for e in (0, 2):  # an arc around each end of the wall
            vx, vy = walls[k, e], walls[k, e + 1]
            d = math.hypot(px - vx, py - vy)
            if d > 0.0:
                cands.append((vx + margin_m * (px - vx) / d, vy + margin_m * (py - vy) / d))
        ax, ay = walls[k, 0] + margin_m * ix, walls[k, 1] + margin_m * iy
        ex, ey = walls[k, 2] - walls[k, 0], walls[k, 3] - walls[k, 1]
        for j in range(k + 1, n):  # where this offset wall's line crosses another's
            jx, jy = _wall_inward(px, py, walls, inward, j)
            bx_, by_ = walls[j, 0] + margin_m * jx, walls[j, 1] + margin_m * jy
            fx, fy = walls[j, 2] - walls[j, 0], walls[j, 3] - walls[j, 1]
            den = ex * fy - ey * fx
            if abs(den) > 1e-12 * (ex * ex + ey * ey + fx * fx + fy * fy):
                t = ((bx_ - ax) * fy - (by_ - ay) * fx) / den
                cands.append((ax + t * ex, ay + t * ey))
        for cx, cy in cands:
            d = math.hypot(cx - px, cy - py)
            if d < best_m and in_free_space(cx, cy, walls, n_sides, margin_m):
                best_m, bx, by = d, cx, cy
    return bx, by


@njit(cache=True)
def keep_inside_arena(x, x_min_m, x_max_m, y_min_m, y_max_m, walls, inward, n_sides, margin_m):  # noqa: ANN001, ANN201 - compiled
    """Keep the position of state ``x`` in the arena's free space (in place); stop outward velocity
    and acceleration. Returns whether it was outside.

    A polygon arena (``n_sides > 0`` outline and obstacle sides leading ``walls``) keeps the robot
    inside the outline, outside each obstacle and ``margin_m`` from every wall
    (:func:`in_free_space`), moving a point outside to the nearest point of free space. A
    rectangle (``n_sides == 0``) clamps each axis to the bounds (margin included), which is the
    same projection for a box.
    """
    x_was, y_was = x[X], x[Y]
    if n_sides > 0:
        # A non-finite position is the covariance checks' business; no projection makes it sound.
        if not (math.isfinite(x_was) and math.isfinite(y_was)) or in_free_space(x_was, y_was, walls, n_sides,
                                                                                 margin_m):
            return False
        px, py = _project_to_free_space(x_was, y_was, walls, inward, n_sides, margin_m)
        # Along a wall the projection keeps the coordinate but for rounding: keep it exactly, so
        # that only the velocity into the wall is stopped.
        x[X] = x_was if abs(px - x_was) < 1e-12 else px
        x[Y] = y_was if abs(py - y_was) < 1e-12 else py
    else:
        outside = False
        for p, lo, hi in ((X, x_min_m, x_max_m), (Y, y_min_m, y_max_m)):
            if x[p] < lo or x[p] > hi:
                outside = True
                x[p] = min(max(x[p], lo), hi)
        if not outside:
            return False
    for p, moved_m in ((X, x[X] - x_was), (Y, x[Y] - y_was)):
        if moved_m != 0.0:
            for d in (p + 1, p + 2):
                if x[d] * moved_m < 0:  # moving out, against the push
                    x[d] = 0.0
    return True


@njit(cache=True)
def wrap_angle(a):  # noqa: ANN001, ANN201 - compiled
    """Angle wrapped to (-pi, pi], an angle in range as it is: :func:`arenaloc.angles.wrap_rad`'s rule,
    for one angle in compiled code."""
    if -math.pi < a <= math.pi:
        return a
    w = math.pi - ((math.pi - a) % (2.0 * math.pi))  # numba's float % takes the divisor's sign
    return math.pi if w == -math.pi else w  # just above pi, the % rounds up to 2 pi
