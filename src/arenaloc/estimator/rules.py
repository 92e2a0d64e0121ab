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
    """Whether a ToF reason's NIS goes to the divergence detector (its innovation was formed)."""
    return reason == ACCEPTED or reason == REJECT_GATE or reason == REJECT_CAP or reason == REJECT_INCIDENCE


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
def is_still(enabled, window_s, t_s, t_motion_s):  # noqa: ANN001, ANN201 - compiled
    """Whether no gyro or accelerometer reading showed motion for ``window_s`` before ``t_s``."""
    return enabled > 0 and t_s - t_motion_s >= window_s


@njit(cache=True)
def keep_inside_arena(x, x_min_m, x_max_m, y_min_m, y_max_m):  # noqa: ANN001, ANN201 - compiled
    """Clamp the position of state ``x`` inside the arena (in place); stop outward velocity and
    acceleration. Returns whether it was outside."""
    moved = False
    for p, lo, hi in ((X, x_min_m, x_max_m), (Y, y_min_m, y_max_m)):
        if x[p] < lo or x[p] > hi:
            moved = True
            outward = 1.0 if x[p] > hi else -1.0
            x[p] = min(max(x[p], lo), hi)
            for d in (p + 1, p + 2):
                if x[d] * outward > 0:
                    x[d] = 0.0
    return moved


@njit(cache=True)
def wrap_angle(a):  # noqa: ANN001, ANN201 - compiled
    """Angle wrapped to (-pi, pi]."""
    return math.pi - ((math.pi - a) % (2.0 * math.pi))
