"""Stationary segments, found from the IMU alone (gyro and accelerometer moving windows).

A window of ``window_s`` seconds of readings counts as still when, on every axis, the gyro's
window mean stays below ``max_gyro_radps`` (so a steady spin does not count), the gyro's window
standard deviation below ``max_gyro_std_radps`` and the accelerometer's below
``max_accel_std_mps2`` (driving makes the board vibrate far more than that). Every reading
covered by a still window is still; runs of still readings of both streams, trimmed by
``margin_s`` at each end, that last at least ``min_duration_s`` are the segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..log import SensorLog


@dataclass(frozen=True)
class StillnessSettings:
    """Thresholds of :func:`detect_stationary` (units in the names)."""

    window_s: float = 0.5
    max_gyro_radps: float = 0.05
    max_gyro_std_radps: float = 0.01
    max_accel_std_mps2: float = 0.05
    min_duration_s: float = 1.0
    margin_s: float = 0.2


def _window_stats(values: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of every window of ``w`` consecutive rows, per column."""
    v = np.asarray(values, float)
    c1 = np.vstack([np.zeros((1, v.shape[1])), np.cumsum(v, axis=0)])
    c2 = np.vstack([np.zeros((1, v.shape[1])), np.cumsum(v * v, axis=0)])
    s1 = c1[w:] - c1[:-w]
    s2 = c2[w:] - c2[:-w]
    mean = s1 / w
    var = np.maximum(s2 / w - mean * mean, 0.0)
    return mean, np.sqrt(var)


def still_readings(t_s: np.ndarray, values: np.ndarray, window_s: float, max_abs_mean: float | None,
                   max_std: float) -> np.ndarray:
    """Readings covered by at least one still window (see the module docstring)."""
    t_s = np.asarray(t_s, float)
    n = t_s.size
    out = np.zeros(n, bool)
    if n < 3:
        return out
    dt = float(np.median(np.diff(t_s)))
    w = int(max(3, round(window_s / dt))) if dt > 0 else 3
    if n < w:
        return out
    finite = np.all(np.isfinite(values), axis=1)
    v = np.where(finite[:, None], values, 0.0)
    mean, std = _window_stats(v, w)
    ok = np.all(std < max_std, axis=1)
    if max_abs_mean is not None:
        ok &= np.all(np.abs(mean) < max_abs_mean, axis=1)
    bad = np.convolve(~finite, np.ones(w, int), mode="valid") > 0
    ok &= ~bad
    # Also reject windows that span a gap in the readings (a long gap hides motion).
    span = t_s[w - 1:] - t_s[: n - w + 1]
    ok &= span <= 2.0 * window_s
    cover = np.convolve(ok.astype(int), np.ones(w, int), mode="full")[:n] > 0
    out[:] = cover
    return out


def _runs(mask: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends)]


def _intersect(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if lo < hi:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def stationary_segments(gyro_t: np.ndarray, gyro: np.ndarray, accel_t: np.ndarray | None, accel: np.ndarray | None,
                        settings: StillnessSettings = StillnessSettings()) -> list[tuple[float, float]]:
    """Stationary segments ``[(t_start, t_end)]`` from gyro (and accelerometer) readings."""
    s = settings
    runs = _runs(still_readings(gyro_t, gyro, s.window_s, s.max_gyro_radps, s.max_gyro_std_radps), gyro_t)
    if accel_t is not None and accel is not None and len(accel_t) > 2:
        runs = _intersect(runs, _runs(still_readings(accel_t, accel, s.window_s, None, s.max_accel_std_mps2),
                                      accel_t))
    out = []
    for lo, hi in runs:
        lo, hi = lo + s.margin_s, hi - s.margin_s
        if hi - lo >= s.min_duration_s:
            out.append((lo, hi))
    return out


def detect_stationary(log: SensorLog, settings: StillnessSettings = StillnessSettings()) -> list[tuple[float, float]]:
    """Stationary segments of a log, ``[(t_start, t_end)]`` on its row clock (``log.t_s``).

    Needs a gyro stream; the accelerometer is used when present. Returns ``[]`` otherwise.
    """
    g = log.stream("gyro")
    if g is None or g.n_readings < 3:
        return []
    tg, vg = g.readings()
    a = log.stream("accel")
    ta, va = a.readings() if a is not None else (None, None)
    return stationary_segments(tg, vg, ta, va, settings)


def longest(segments: list[tuple[float, float]]) -> tuple[float, float] | None:
    """The longest segment, or None."""
    return max(segments, key=lambda s: s[1] - s[0]) if segments else None
