"""The compiled filter: the same maths as :mod:`arenaloc.estimator.reference`, for speed.

Everything a step needs lives in preallocated float arrays, so the loop allocates nothing:

* ``x`` (10,) and ``P`` (10, 10): state and covariance, updated in place;
* ``aux`` (:data:`AUX_SIZE` + 2 S,): the filter's other memory (current time, biases, the
  stillness detector's clocks, the divergence detector, the latest range of each ToF sensor),
  indexed by the ``A_*`` constants;
* ``params`` (:data:`PARAM_SIZE`,): the configuration packed by :func:`pack_config`, indexed by
  the ``C_*`` constants; ``tofs`` (S, 6) the ToF sensors (angle, lever x, lever y, range bias,
  noise, latency); ``walls`` (W, 4) the arena; ``status_ok`` the accepted range-status codes;
* ``work`` (:data:`WORK_SIZE`, 10): scratch rows.

The structure is exploited: the transition is block-diagonal with at most three non-zeros per
row, so ``F P F^T`` is formed row by row instead of by two dense 10x10 products, and every update is
scalar, so the Joseph form reduces to rank-one corrections. Tests hold this path to the reference
to 1e-9 on every real log.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import EstimatorConfig
from .state import (
    ACCEL,
    ACCEPTED,
    AX,
    CONVERGED,
    COVARIANCE_REPAIRED,
    DIVERGING,
    AY,
    FRAME_YAW,
    GYRO,
    GYRO_BIAS,
    HEALTH,
    MAG,
    N_FILTER,
    N_STATES,
    REJECT_CAP,
    REJECT_DISABLED,
    REJECT_GATE,
    REJECT_INCIDENCE,
    REJECT_NO_WALL,
    REJECT_NONFINITE,
    REJECT_RANGE,
    REJECT_SIGNAL,
    REJECT_STATUS,
    REJECT_TURNING,
    STILL,
    TOF,
    VX,
    VY,
    X,
    Y,
    YAW,
    YAW_RATE,
)

# Packed configuration.
(C_TAU_V, C_TAU_A, C_JERK, C_YAW_ACC, C_POS_PSD, C_FRAME_PSD,
 C_G_AXIS, C_G_SIGN, C_G_SCALE, C_G_NOISE,
 C_A_ENABLED, C_A_FAXIS, C_A_FSIGN, C_A_LAXIS, C_A_LSIGN, C_A_NOISE, C_A_LEVX, C_A_LEVY,
 C_M_ENABLED, C_M_XAXIS, C_M_YAXIS, C_M_HX, C_M_HY, C_M_S00, C_M_S01, C_M_S10, C_M_S11, C_M_OFFSET, C_M_NOISE,
 C_T_ENABLED, C_T_MIN, C_T_MAX, C_T_SIGNAL, C_T_MAXRATE, C_T_COSINC,
 C_CHI2, C_CAP, C_A_CHI2, C_A_HUBER, C_G_MAX, C_REACQ_N, C_REACQ_P, C_REACQ_V,
 C_S_ENABLED, C_S_WINDOW, C_S_GYRO, C_S_ACC, C_S_ZV, C_S_ZA, C_S_ZR, C_G_BIAS_PSD, C_S_TAU_A,
 C_X_MIN, C_X_MAX, C_Y_MIN, C_Y_MAX,
 C_H_WINDOW, C_H_THRESH, C_H_SUSTAIN, C_H_REINIT) = range(60)
PARAM_SIZE = 60

# Filter memory besides x and P; from A_LAST_TOF on, the latest valid range of each ToF sensor and
# its time (two entries per sensor), which a re-initialisation fits a pose to.
(A_T, A_ACC_BIAS_F, A_ACC_BIAS_L, A_T_MOTION, A_T_ACC, A_GYRO_MEAN, A_TOF_REJECTS,
 A_NIS_MEAN, A_T_NIS_HIGH, A_DIVERGING, A_REINIT, A_REINIT_NEXT, A_LAST_TOF) = range(13)
AUX_SIZE = 12

#: While still, the zero-yaw-rate update is made only with a *steady* gyro reading: within this
#: many gyro sigmas of the moving mean of the last readings (weight :data:`GYRO_MEAN_WEIGHT`, about
#: 0.1 s). The stillness detector needs one reading above its threshold to notice a turn starting;
#: zeroing the rate against the readings of the ramp before that would teach the bias state the
#: turn (+0.0036 rad/s at every turn's start on the simulated circuit). A changed bias reads
#: steady, so it is still learnt while standing.
ZUPT_RATE_SIGMAS = 3.5
GYRO_MEAN_WEIGHT = 0.1

#: Longest step one prediction makes [s]. A longer gap between readings is predicted as this
#: long: after a minute without readings the filter knows nothing of the motion anyway, and a
#: gap of 1e62 s would otherwise overflow the covariance (``dt^5``) to inf.
MAX_PREDICT_S = 60.0

# Scratch rows in ``work``.
W_H, W_PH, W_K, W_X, W_FP = 0, 1, 2, 3, 4
WORK_SIZE = 4 + N_FILTER


def pack_config(cfg: EstimatorConfig, walls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``params``, ``tofs`` and ``status_ok`` arrays for the kernels, from a config."""
    p = np.zeros(PARAM_SIZE)
    pr, g, a, m, t, gt, st = cfg.process, cfg.gyro, cfg.accel, cfg.mag, cfg.tof, cfg.gating, cfg.stillness
    p[C_TAU_V], p[C_TAU_A], p[C_JERK] = pr.velocity_damping_tau_s, pr.accel_damping_tau_s, pr.jerk_psd_m2ps5
    p[C_YAW_ACC], p[C_POS_PSD], p[C_FRAME_PSD] = pr.yaw_accel_psd_rad2ps3, pr.position_psd_m2ps, pr.frame_yaw_psd_rad2ps
    p[C_G_AXIS], p[C_G_SIGN], p[C_G_SCALE], p[C_G_NOISE] = g.axis, g.sign, g.scale, g.noise_radps
    p[C_A_ENABLED], p[C_A_FAXIS], p[C_A_FSIGN] = a.enabled, a.forward_axis, a.forward_sign
    p[C_A_LAXIS], p[C_A_LSIGN], p[C_A_NOISE] = a.left_axis, a.left_sign, a.noise_mps2
    p[C_A_LEVX], p[C_A_LEVY] = a.lever_x_m, a.lever_y_m
    p[C_M_ENABLED], p[C_M_XAXIS], p[C_M_YAXIS] = m.enabled, m.x_axis, m.y_axis
    p[C_M_HX], p[C_M_HY] = m.hard_iron_T
    p[C_M_S00], p[C_M_S01], p[C_M_S10], p[C_M_S11] = m.soft_iron
    p[C_M_OFFSET], p[C_M_NOISE] = m.heading_offset_rad, m.noise_rad
    p[C_T_ENABLED], p[C_T_MIN], p[C_T_MAX], p[C_T_SIGNAL] = t.enabled, t.min_range_m, t.max_range_m, t.min_signal_kcps
    p[C_T_MAXRATE], p[C_T_COSINC] = t.max_yaw_rate_radps, math.cos(math.radians(t.max_incidence_deg))
    p[C_CHI2], p[C_CAP], p[C_A_CHI2], p[C_A_HUBER] = gt.chi2_gate, gt.tof_abs_cap_m, gt.accel_chi2_gate, gt.accel_huber_k
    p[C_G_MAX] = g.max_rate_radps
    p[C_REACQ_N], p[C_REACQ_P], p[C_REACQ_V] = gt.reacquire_after, gt.reacquire_position_std_m, gt.reacquire_velocity_std_mps
    p[C_S_ENABLED], p[C_S_WINDOW], p[C_S_GYRO], p[C_S_ACC] = st.enabled, st.window_s, st.max_gyro_radps, st.max_accel_mps2
    p[C_S_ZV], p[C_S_ZA], p[C_S_ZR] = st.zupt_velocity_noise_mps, st.zupt_accel_noise_mps2, st.zupt_yaw_rate_noise_radps
    p[C_G_BIAS_PSD], p[C_S_TAU_A] = pr.gyro_bias_psd_rad2ps3, st.accel_bias_adapt_tau_s
    h = cfg.health
    p[C_H_WINDOW], p[C_H_THRESH], p[C_H_SUSTAIN], p[C_H_REINIT] = (h.nis_window, h.diverging_mean_nis, h.sustain_s,
                                                                    h.reinit_when_still)
    xs, ys, m = walls[:, [0, 2]], walls[:, [1, 3]], cfg.arena.margin_m
    p[C_X_MIN], p[C_X_MAX], p[C_Y_MIN], p[C_Y_MAX] = xs.min() + m, xs.max() - m, ys.min() + m, ys.max() - m
    tofs = np.array([[math.radians(s.angle_deg), s.lever_x_m, s.lever_y_m, s.range_bias_m, s.noise_m, s.latency_s]
                     for s in t.sensors]).reshape(-1, 6)
    status_ok = np.array(t.valid_status, dtype=np.float64)
    return p, tofs, status_ok


def initial_aux(cfg: EstimatorConfig, t0_s: float) -> np.ndarray:
    """Filter memory at the start (matches the reference Estimator's initial attributes)."""
    aux = np.zeros(AUX_SIZE + 2 * len(cfg.tof.sensors))
    aux[A_T] = t0_s
    aux[A_NIS_MEAN] = 1.0
    aux[A_T_NIS_HIGH] = math.nan
    aux[A_REINIT_NEXT] = -math.inf
    aux[A_LAST_TOF:] = math.nan
    aux[A_ACC_BIAS_F], aux[A_ACC_BIAS_L] = cfg.accel.bias_forward_mps2, cfg.accel.bias_left_mps2
    aux[A_T_MOTION] = t0_s
    aux[A_T_ACC] = aux[A_GYRO_MEAN] = math.nan
    return aux


@njit(cache=True)
def _transition_rows(P, out, dt, ev, ea):
    """out = F P, with F's non-zeros written out per row (block-diagonal, <= 3 per row)."""
    h = 0.5 * dt * dt
    for j in range(N_FILTER):
        for b in (X, Y):
            p0, p1, p2 = P[b, j], P[b + 1, j], P[b + 2, j]
            out[b, j] = p0 + dt * p1 + h * p2
            out[b + 1, j] = ev * p1 + dt * p2
            out[b + 2, j] = ea * p2
        out[YAW, j] = P[YAW, j] + dt * P[YAW_RATE, j]
        out[YAW_RATE, j] = P[YAW_RATE, j]
        out[FRAME_YAW, j] = P[FRAME_YAW, j]
        out[GYRO_BIAS, j] = P[GYRO_BIAS, j]


@njit(cache=True)
def predict(x, P, work, dt, params):
    """Propagate state and covariance over ``dt`` seconds, at most :data:`MAX_PREDICT_S` (in place)."""
    dt = min(dt, MAX_PREDICT_S)
    ev = math.exp(-dt / params[C_TAU_V])
    ea = math.exp(-dt / params[C_TAU_A])
    h = 0.5 * dt * dt
    for b in (X, Y):
        p, v, a = x[b], x[b + 1], x[b + 2]
        x[b] = p + dt * v + h * a
        x[b + 1] = ev * v + dt * a
        x[b + 2] = ea * a
    x[YAW] = x[YAW] + dt * x[YAW_RATE]
    keep_inside_arena(x, params)
    FP = work[W_FP:W_FP + N_FILTER]
    _transition_rows(P, FP, dt, ev, ea)
    # (F P) F^T = F (F P)^T transposed: apply the same row operation to the columns.
    for i in range(N_FILTER):
        for b in (X, Y):
            p0, p1, p2 = FP[i, b], FP[i, b + 1], FP[i, b + 2]
            P[i, b] = p0 + dt * p1 + h * p2
            P[i, b + 1] = ev * p1 + dt * p2
            P[i, b + 2] = ea * p2
        P[i, YAW] = FP[i, YAW] + dt * FP[i, YAW_RATE]
        P[i, YAW_RATE] = FP[i, YAW_RATE]
        P[i, FRAME_YAW] = FP[i, FRAME_YAW]
        P[i, GYRO_BIAS] = FP[i, GYRO_BIAS]
    q = params[C_JERK]
    d2, d3, d4, d5 = dt * dt, dt ** 3, dt ** 4, dt ** 5
    for b in (X, Y):
        P[b, b] += q * d5 / 20.0 + params[C_POS_PSD] * dt
        P[b, b + 1] += q * d4 / 8.0
        P[b + 1, b] += q * d4 / 8.0
        P[b, b + 2] += q * d3 / 6.0
        P[b + 2, b] += q * d3 / 6.0
        P[b + 1, b + 1] += q * d3 / 3.0
        P[b + 1, b + 2] += q * d2 / 2.0
        P[b + 2, b + 1] += q * d2 / 2.0
        P[b + 2, b + 2] += q * dt
    r = params[C_YAW_ACC]
    P[YAW, YAW] += r * d3 / 3.0
    P[YAW, YAW_RATE] += r * d2 / 2.0
    P[YAW_RATE, YAW] += r * d2 / 2.0
    P[YAW_RATE, YAW_RATE] += r * dt
    if P[FRAME_YAW, FRAME_YAW] > 0:
        P[FRAME_YAW, FRAME_YAW] += params[C_FRAME_PSD] * dt
    P[GYRO_BIAS, GYRO_BIAS] += params[C_G_BIAS_PSD] * dt
    _symmetrize(P)


@njit(cache=True)
def keep_inside_arena(x, params):
    """Clamp the position inside the arena (margin included); stop outward velocity and acceleration."""
    for p, lo, hi in ((X, params[C_X_MIN], params[C_X_MAX]), (Y, params[C_Y_MIN], params[C_Y_MAX])):
        if x[p] < lo or x[p] > hi:
            outward = 1.0 if x[p] > hi else -1.0
            x[p] = min(max(x[p], lo), hi)
            for d in (p + 1, p + 2):
                if x[d] * outward > 0:
                    x[d] = 0.0


@njit(cache=True)
def _symmetrize(P):
    for i in range(N_FILTER):
        for j in range(i + 1, N_FILTER):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m


@njit(cache=True)
def innovation_variance(P, H, work, R):
    """``H P H^T + R``; leaves ``P H^T`` in ``work[W_PH]``."""
    PH = work[W_PH]
    s = R
    for i in range(N_FILTER):
        acc = 0.0
        for j in range(N_FILTER):
            acc += P[i, j] * H[j]
        PH[i] = acc
        s += H[i] * acc
    return s


@njit(cache=True)
def scalar_update(x, P, H, work, innovation, R):
    """Kalman update with one scalar measurement, Joseph form (in place).

    With ``u = P H^T``, ``S = H u + R`` and ``K = u / S``: ``B = (I - K H) P = P - K u^T``, then
    ``P = B (I - K H)^T + R K K^T = B - (B H^T) K^T + R K K^T``, with ``B H^T`` formed from ``B``
    so that the result stays positive semi-definite even where ``P - u u^T / S`` cancels badly.
    Returns False (and changes nothing) when ``S`` is not finite and positive, or the innovation
    is not finite (a NaN innovation would pass any gate, since ``nan > gate`` is False).
    """
    S = innovation_variance(P, H, work, R)
    if not (math.isfinite(S) and S > 0.0 and math.isfinite(innovation)):
        return False
    PH = work[W_PH]
    K = work[W_K]
    for i in range(N_FILTER):
        K[i] = PH[i] / S
        x[i] += K[i] * innovation
    # B = P - K u^T, in place (u = P H^T is already in PH).
    for i in range(N_FILTER):
        for j in range(N_FILTER):
            P[i, j] -= K[i] * PH[j]
    BH = work[W_X]
    for i in range(N_FILTER):
        acc = 0.0
        for j in range(N_FILTER):
            acc += P[i, j] * H[j]
        BH[i] = acc
    for i in range(N_FILTER):
        for j in range(N_FILTER):
            P[i, j] += -BH[i] * K[j] + R * K[i] * K[j]
    _symmetrize(P)
    return True


@njit(cache=True)
def ray_cast(walls, px, py, theta):
    """Range to the nearest wall along a ray; ``(range, dr/dx, dr/dy, dr/dtheta, cos_incidence)``.

    Returns ``range = inf`` when no wall is hit. Same geometry as :func:`arenaloc.arena.ray_cast`.
    """
    ux, uy = math.cos(theta), math.sin(theta)
    best = math.inf
    k = -1
    for w in range(walls.shape[0]):
        ax, ay = walls[w, 0], walls[w, 1]
        ex, ey = walls[w, 2] - ax, walls[w, 3] - ay
        nx, ny = -ey, ex
        nu = nx * ux + ny * uy
        if abs(nu) <= 1e-12:
            continue
        rx, ry = ax - px, ay - py
        s = (nx * rx + ny * ry) / nu
        along = (rx * uy - ry * ux) / (ux * ey - uy * ex)
        if s > 0 and 0.0 <= along <= 1.0 and s < best:
            best = s
            k = w
    if k < 0:
        return math.inf, 0.0, 0.0, 0.0, 0.0
    ex, ey = walls[k, 2] - walls[k, 0], walls[k, 3] - walls[k, 1]
    nx, ny = -ey, ex
    nu = nx * ux + ny * uy
    dtheta = -best * (nx * -uy + ny * ux) / nu
    return best, -nx / nu, -ny / nu, dtheta, abs(nu) / math.hypot(nx, ny)


@njit(cache=True)
def tof_model(x, H, walls, angle, lever_x, lever_y, latency):
    """Predicted range of a ToF sensor and its Jacobian (into ``H``); returns ``(range, cos_inc)``."""
    yaw = x[YAW] + x[FRAME_YAW] - latency * x[YAW_RATE]
    c, s = math.cos(yaw), math.sin(yaw)
    px = x[X] - latency * x[VX] + c * lever_x - s * lever_y
    py = x[Y] - latency * x[VY] + s * lever_x + c * lever_y
    r, dx, dy, dth, cos_inc = ray_cast(walls, px, py, yaw + angle)
    for i in range(N_FILTER):
        H[i] = 0.0
    if not math.isfinite(r):
        return r, 0.0
    dyaw = dx * (-s * lever_x - c * lever_y) + dy * (c * lever_x - s * lever_y) + dth
    H[X], H[Y], H[YAW], H[FRAME_YAW] = dx, dy, dyaw, dyaw
    H[VX], H[VY], H[YAW_RATE] = -latency * dx, -latency * dy, -latency * dyaw
    return r, cos_inc


@njit(cache=True)
def _unit_update(x, P, work, index, value, std):
    H = work[W_H]
    for i in range(N_FILTER):
        H[i] = 0.0
    H[index] = 1.0
    scalar_update(x, P, H, work, value - x[index], std * std)


@njit(cache=True)
def _is_still(aux, t, params):
    return params[C_S_ENABLED] > 0 and t - aux[A_T_MOTION] >= params[C_S_WINDOW]


@njit("int64(float64[:, :], int64, float64, int64, int64, float64, float64, float64, int64)", cache=True)
def _record(diag, n, t, kind, sensor, z, h, S, reason):
    if n < diag.shape[0]:
        diag[n, 0], diag[n, 1], diag[n, 2] = t, kind, sensor
        diag[n, 3], diag[n, 4], diag[n, 5], diag[n, 6] = z, h, S, reason
    return n + 1


@njit(cache=True)
def covariance_is_sound(P):
    """Cheap necessary conditions for a covariance: finite non-negative diagonal and every 2x2
    principal minor non-negative (``P_ij^2 <= P_ii P_jj``, with rounding slack). ``P`` is
    symmetric by construction (every predict and update ends by symmetrising it).

    Branch-free, so that it costs a few per cent of a step: NaN fails every comparison, and an
    infinite entry fails the diagonal test (``inf - inf`` is NaN) or its minor.
    """
    ok = True
    for i in range(N_FILTER):
        d = P[i, i]
        ok = ok & (d >= 0.0) & (d - d == 0.0)
    for i in range(N_FILTER):
        for j in range(i + 1, N_FILTER):
            ok = ok & (P[i, j] * P[i, j] <= P[i, i] * P[j, j] * (1.0 + 1e-9) + 1e-300)
    return ok


#: Diagnostic rows one reading can write at most (its own, a still or health row, a covariance
#: repair, and a re-initialisation written by the caller), with a margin: ``run`` stops for a
#: bigger ``diag`` when fewer rows than this are left.
DIAG_HEADROOM = 8

#: Variance given to a diagonal entry that was not finite when the covariance is repaired.
REPAIR_VARIANCE = 1e6
#: A repaired covariance's eigenvalues are at least this fraction of its largest one (not zero,
#: so that it is not left singular).
REPAIR_EIGEN_FLOOR = 1e-12


@njit(cache=True)
def repair_covariance(P):
    """Make ``P`` a covariance again (in place); returns its smallest eigenvalue before (NaN if
    some entry was not finite).

    Non-finite entries are replaced (off-diagonal by 0, diagonal by :data:`REPAIR_VARIANCE`), the
    matrix symmetrised and its eigenvalues raised to at least :data:`REPAIR_EIGEN_FLOOR` of the
    largest. Rows that were exactly zero (a state held fixed, such as a known frame offset) are
    kept exactly zero.
    """
    smallest = math.nan
    finite = True
    fixed = np.zeros(N_FILTER, dtype=np.bool_)
    for i in range(N_FILTER):
        for j in range(N_FILTER):
            if not math.isfinite(P[i, j]):
                finite = False
                P[i, j] = REPAIR_VARIANCE if i == j else 0.0
    for i in range(N_FILTER):
        zero = True
        for j in range(N_FILTER):
            if P[i, j] != 0.0 or P[j, i] != 0.0:
                zero = False
        fixed[i] = zero
    _symmetrize(P)
    w, V = np.linalg.eigh(P)
    if finite:
        smallest = w[0]
    floor = REPAIR_EIGEN_FLOOR * max(w[N_FILTER - 1], 0.0)
    for k in range(N_FILTER):
        w[k] = max(w[k], floor)
    for i in range(N_FILTER):
        for j in range(N_FILTER):
            acc = 0.0
            if not (fixed[i] or fixed[j]):
                for k in range(N_FILTER):
                    acc += V[i, k] * w[k] * V[j, k]
            P[i, j] = acc
    _symmetrize(P)
    return smallest


@njit(cache=True)
def watch_health(aux, t, nis, still, params, diag, n):
    """Feed one ToF NIS to the divergence detector; returns the new diagnostics count.

    Keeps the moving mean (about ``nis_window`` readings) of NIS, clipped at the gate; flags
    divergence once the mean has stayed above ``diverging_mean_nis`` for ``sustain_s``, and
    convergence once it is below half of that. Asks for a re-initialisation (``aux[A_REINIT]``)
    when diverging while still, if enabled, at most once per ``sustain_s``.
    """
    if not math.isfinite(nis):  # one NaN would stick in the moving mean for good
        return n
    aux[A_NIS_MEAN] += (min(nis, params[C_CHI2]) - aux[A_NIS_MEAN]) / params[C_H_WINDOW]
    mean = aux[A_NIS_MEAN]
    if mean > params[C_H_THRESH]:
        if not math.isfinite(aux[A_T_NIS_HIGH]):
            aux[A_T_NIS_HIGH] = t
        if aux[A_DIVERGING] <= 0 and t - aux[A_T_NIS_HIGH] >= params[C_H_SUSTAIN]:
            aux[A_DIVERGING] = 1.0
            n = _record(diag, n, t, HEALTH, 0, mean, math.nan, math.nan, DIVERGING)
    else:
        aux[A_T_NIS_HIGH] = math.nan
        if aux[A_DIVERGING] > 0 and mean < 0.5 * params[C_H_THRESH]:
            aux[A_DIVERGING] = 0.0
            n = _record(diag, n, t, HEALTH, 0, mean, math.nan, math.nan, CONVERGED)
    if aux[A_DIVERGING] > 0 and params[C_H_REINIT] > 0 and still and t >= aux[A_REINIT_NEXT]:
        aux[A_REINIT] = 1.0
        aux[A_REINIT_NEXT] = t + params[C_H_SUSTAIN]
    return n


@njit(cache=True)
def step(kind, sensor, t, v, x, P, aux, work, params, tofs, walls, status_ok, diag, n):
    """Apply one reading: predict to ``t``, then update. Returns the new diagnostics count.

    ``v`` holds the reading's columns (raw board axes for IMU streams; range, ambient, signal,
    status for ToF). Each diagnostic row is ``t, kind, sensor, z, h, S, reason``. The covariance
    is checked after every reading (:func:`covariance_is_sound`) and, should it ever fail,
    repaired and a ``COVARIANCE_REPAIRED`` health row recorded.
    """
    n = _apply(kind, sensor, t, v, x, P, aux, work, params, tofs, walls, status_ok, diag, n)
    if not covariance_is_sound(P):
        smallest = repair_covariance(P)
        n = _record(diag, n, aux[A_T], HEALTH, 0, smallest, math.nan, math.nan, COVARIANCE_REPAIRED)
    return n


@njit(cache=True, inline='always')
def _apply(kind, sensor, t, v, x, P, aux, work, params, tofs, walls, status_ok, diag, n):
    nan = math.nan
    if not math.isfinite(t):
        return _record(diag, n, t, kind, sensor, nan, nan, nan, REJECT_NONFINITE)
    dt = t - aux[A_T]
    if dt > 0:
        predict(x, P, work, dt, params)
        aux[A_T] = t
    H = work[W_H]
    if kind == GYRO:
        raw = params[C_G_SIGN] * params[C_G_SCALE] * v[int(params[C_G_AXIS])]
        if not math.isfinite(raw):
            return _record(diag, n, t, GYRO, 0, raw, nan, nan, REJECT_NONFINITE)
        if abs(raw) > params[C_G_MAX]:
            return _record(diag, n, t, GYRO, 0, raw, nan, nan, REJECT_RANGE)
        # Recorded bias-corrected (z = raw - bias, h = yaw rate); the update is raw vs rate + bias.
        z = raw - x[GYRO_BIAS]
        if abs(z) > params[C_S_GYRO]:
            aux[A_T_MOTION] = max(aux[A_T_MOTION], t)
        h = x[YAW_RATE]
        R = params[C_G_NOISE] ** 2
        for i in range(N_FILTER):
            H[i] = 0.0
        H[YAW_RATE] = 1.0
        H[GYRO_BIAS] = 1.0
        S = innovation_variance(P, H, work, R)
        if not (math.isfinite(S) and S > 0.0):
            return _record(diag, n, t, GYRO, 0, z, h, S, REJECT_NONFINITE)
        mean = aux[A_GYRO_MEAN] if math.isfinite(aux[A_GYRO_MEAN]) else raw
        at_rest = abs(raw - mean) <= ZUPT_RATE_SIGMAS * params[C_G_NOISE]
        aux[A_GYRO_MEAN] = mean + GYRO_MEAN_WEIGHT * (raw - mean)
        scalar_update(x, P, H, work, z - h, R)
        n = _record(diag, n, t, GYRO, 0, z, h, S, ACCEPTED)
        if _is_still(aux, t, params):
            _unit_update(x, P, work, VX, 0.0, params[C_S_ZV])
            _unit_update(x, P, work, VY, 0.0, params[C_S_ZV])
            _unit_update(x, P, work, AX, 0.0, params[C_S_ZA])
            _unit_update(x, P, work, AY, 0.0, params[C_S_ZA])
            if at_rest:
                _unit_update(x, P, work, YAW_RATE, 0.0, params[C_S_ZR])
            n = _record(diag, n, t, STILL, 0, 0.0, nan, nan, ACCEPTED)
        return n
    if kind == ACCEL:
        raw_f = params[C_A_FSIGN] * v[int(params[C_A_FAXIS])]
        raw_l = params[C_A_LSIGN] * v[int(params[C_A_LAXIS])]
        if not (math.isfinite(raw_f) and math.isfinite(raw_l)):
            return _record(diag, n, t, ACCEL, 0, nan, nan, nan, REJECT_NONFINITE)
        dta = max(t - aux[A_T_ACC], 0.0) if math.isfinite(aux[A_T_ACC]) else 0.0
        aux[A_T_ACC] = max(aux[A_T_ACC], t) if math.isfinite(aux[A_T_ACC]) else t
        zf, zl = raw_f - aux[A_ACC_BIAS_F], raw_l - aux[A_ACC_BIAS_L]
        if max(abs(zf), abs(zl)) > params[C_S_ACC]:
            aux[A_T_MOTION] = max(aux[A_T_MOTION], t)
        if _is_still(aux, t, params):
            a = min(1.0, dta / params[C_S_TAU_A])
            aux[A_ACC_BIAS_F] += a * (raw_f - aux[A_ACC_BIAS_F])
            aux[A_ACC_BIAS_L] += a * (raw_l - aux[A_ACC_BIAS_L])
            zf, zl = raw_f - aux[A_ACC_BIAS_F], raw_l - aux[A_ACC_BIAS_L]
        if params[C_A_ENABLED] <= 0:
            return _record(diag, n, t, ACCEL, 0, zf, nan, nan, REJECT_DISABLED)
        R = params[C_A_NOISE] ** 2
        lx, ly = params[C_A_LEVX], params[C_A_LEVY]
        for axis in range(2):
            psi = x[YAW] + x[FRAME_YAW]
            c, s = math.cos(psi), math.sin(psi)
            ax, ay, w = x[AX], x[AY], x[YAW_RATE]
            for i in range(N_FILTER):
                H[i] = 0.0
            if axis == 0:
                h = c * ax + s * ay - w * w * lx
                H[AX], H[AY], H[YAW_RATE] = c, s, -2.0 * w * lx
                H[YAW] = H[FRAME_YAW] = -s * ax + c * ay
                z = zf
            else:
                h = -s * ax + c * ay - w * w * ly
                H[AX], H[AY], H[YAW_RATE] = -s, c, -2.0 * w * ly
                H[YAW] = H[FRAME_YAW] = -c * ax - s * ay
                z = zl
            S = innovation_variance(P, H, work, R)
            if not (math.isfinite(S) and S > 0.0):
                n = _record(diag, n, t, ACCEL, axis, z, h, S, REJECT_NONFINITE)
                continue
            nis = (z - h) * (z - h) / S
            if nis > params[C_A_CHI2]:
                n = _record(diag, n, t, ACCEL, axis, z, h, S, REJECT_GATE)
                continue
            k2 = params[C_A_HUBER] ** 2
            # Huber weighting: inflate R so the effective innovation is capped at k sigma.
            R_eff = R if nis <= k2 else R + (nis / k2 - 1.0) * S
            scalar_update(x, P, H, work, z - h, R_eff)
            n = _record(diag, n, t, ACCEL, axis, z, h, S, ACCEPTED)
        return n
    if kind == MAG:
        if params[C_M_ENABLED] <= 0:
            return _record(diag, n, t, MAG, 0, nan, nan, nan, REJECT_DISABLED)
        mx = v[int(params[C_M_XAXIS])] - params[C_M_HX]
        my = v[int(params[C_M_YAXIS])] - params[C_M_HY]
        cx = params[C_M_S00] * mx + params[C_M_S01] * my
        cy = params[C_M_S10] * mx + params[C_M_S11] * my
        if not (math.isfinite(cx) and math.isfinite(cy)) or (cx == 0.0 and cy == 0.0):
            return _record(diag, n, t, MAG, 0, nan, nan, nan, REJECT_NONFINITE)
        z = math.atan2(cy, cx)
        h = x[YAW] + x[FRAME_YAW] + params[C_M_OFFSET]
        d = z - h
        innovation = math.pi - ((math.pi - d) % (2.0 * math.pi))
        for i in range(N_FILTER):
            H[i] = 0.0
        H[YAW] = H[FRAME_YAW] = 1.0
        R = params[C_M_NOISE] ** 2
        S = innovation_variance(P, H, work, R)
        if not (math.isfinite(S) and S > 0.0):
            return _record(diag, n, t, MAG, 0, z, h, S, REJECT_NONFINITE)
        if innovation * innovation / S > params[C_CHI2]:
            return _record(diag, n, t, MAG, 0, z, h, S, REJECT_GATE)
        scalar_update(x, P, H, work, innovation, R)
        return _record(diag, n, t, MAG, 0, z, h, S, ACCEPTED)
    # ToF
    rng, signal, status = v[0], v[2], v[3]
    z = rng - tofs[sensor, 3]
    reason = ACCEPTED
    if params[C_T_ENABLED] <= 0:
        reason = REJECT_DISABLED
    elif not (math.isfinite(z) and math.isfinite(status)):
        reason = REJECT_NONFINITE
    else:
        ok = False
        for c in status_ok:
            if status == c:
                ok = True
        if not ok:
            reason = REJECT_STATUS
        elif not (params[C_T_MIN] <= rng <= params[C_T_MAX]):
            reason = REJECT_RANGE
        elif not (signal >= params[C_T_SIGNAL]):
            reason = REJECT_SIGNAL
        elif abs(x[YAW_RATE]) > params[C_T_MAXRATE]:
            reason = REJECT_TURNING
    if reason != ACCEPTED:
        return _record(diag, n, t, TOF, sensor, z, nan, nan, reason)
    aux[A_LAST_TOF + 2 * sensor] = z
    aux[A_LAST_TOF + 2 * sensor + 1] = t
    h, cos_inc = tof_model(x, H, walls, tofs[sensor, 0], tofs[sensor, 1], tofs[sensor, 2], tofs[sensor, 5])
    R = tofs[sensor, 4] ** 2
    S = nan
    innovation = nan
    if not math.isfinite(h):
        reason = REJECT_NO_WALL
    else:
        S = innovation_variance(P, H, work, R)
        innovation = z - h
        if not (math.isfinite(S) and S > 0.0):
            reason = REJECT_NONFINITE
    if reason != ACCEPTED:
        pass
    elif cos_inc < params[C_T_COSINC]:
        reason = REJECT_INCIDENCE
    elif innovation * innovation / S > params[C_CHI2]:
        reason = REJECT_GATE
    elif abs(innovation) > params[C_CAP]:
        reason = REJECT_CAP
    if reason == ACCEPTED:
        scalar_update(x, P, H, work, innovation, R)
        keep_inside_arena(x, params)
        aux[A_TOF_REJECTS] = 0.0
    elif reason == REJECT_GATE or reason == REJECT_CAP or reason == REJECT_NO_WALL:
        aux[A_TOF_REJECTS] += 1.0
        if aux[A_TOF_REJECTS] >= params[C_REACQ_N]:
            # Lost: every ToF reading for a while disagreed. Widen position and velocity uncertainty.
            P[X, X] += params[C_REACQ_P] ** 2
            P[Y, Y] += params[C_REACQ_P] ** 2
            P[VX, VX] += params[C_REACQ_V] ** 2
            P[VY, VY] += params[C_REACQ_V] ** 2
            aux[A_TOF_REJECTS] = 0.0
    n = _record(diag, n, t, TOF, sensor, z, h, S, reason)
    if reason == ACCEPTED or reason == REJECT_GATE or reason == REJECT_CAP or reason == REJECT_INCIDENCE:
        n = watch_health(aux, t, innovation * innovation / S, _is_still(aux, t, params), params, diag, n)
    return n


@njit(cache=True)
def state_at(x, P, aux, work, t, params, x_out, P_out):
    """State and covariance predicted to ``t`` into ``x_out``/``P_out``, leaving the filter as is."""
    x_out[:] = x
    P_out[:, :] = P
    dt = t - aux[A_T]
    if dt > 0:
        predict(x_out, P_out, work, dt, params)


@njit(cache=True)
def run(ev_t, ev_kind, ev_sensor, ev_v, rows_t, x, P, aux, params, tofs, walls, status_ok,
        X_out, P_out, frame_out, diag, covariance_mode, i0, j0, n0):
    """The batch loop: every event in order; the estimate at every row time.

    Starts at row ``i0`` and event ``j0`` with ``n0`` diagnostic rows written. ``covariance_mode``:
    2 stores full 8x8 covariances, 1 only their diagonal (in ``P_out[:, 0]``), 0 none. Returns
    ``(n, i, j)``: diagnostic rows written, and the row and event to resume from when the loop
    stopped early, because the filter asked for a re-initialisation or ``diag`` has fewer than
    :data:`DIAG_HEADROOM` free rows left (``i == len(rows_t)`` when done).
    """
    work = np.zeros((WORK_SIZE, N_FILTER))
    xr = np.zeros(N_FILTER)
    Pr = np.zeros((N_FILTER, N_FILTER))
    n = n0
    j = j0
    m = ev_t.shape[0]
    for i in range(i0, rows_t.shape[0]):
        t_row = rows_t[i]
        while j < m and ev_t[j] <= t_row:
            n = step(ev_kind[j], ev_sensor[j], ev_t[j], ev_v[j], x, P, aux, work, params, tofs, walls,
                     status_ok, diag, n)
            j += 1
            if aux[A_REINIT] > 0 or n > diag.shape[0] - DIAG_HEADROOM:
                return n, i, j
        state_at(x, P, aux, work, t_row, params, xr, Pr)
        for k in range(N_STATES):
            X_out[i, k] = xr[k]
        frame_out[i] = xr[FRAME_YAW]
        if covariance_mode == 2:
            for a in range(N_STATES):
                for b in range(N_STATES):
                    P_out[i, a, b] = Pr[a, b]
        elif covariance_mode == 1:
            for a in range(N_STATES):
                P_out[i, 0, a] = Pr[a, a]
    return n, rows_t.shape[0], j
