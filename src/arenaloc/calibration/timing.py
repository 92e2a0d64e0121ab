"""Rates and timing: each stream's true rate, and the lag between ToF readings and ground truth.

Rates come from :func:`arenaloc.inspection.summarize_stream` (readings counted from value
changes), on the row clock and on physical time (the row clock runs 1-4 % slow in the real logs,
so rates on it read high by as much).

The lag scan shifts the ground truth against the ToF readings (ground truth taken ``lag``
earlier than the reading's time), keeps the fitted geometry, and finds the shift that minimises
the squared residuals of the readings that were inliers at zero lag. Its uncertainty is the
Gauss-Newton one from the curvature of that cost: ``var = 2 sigma^2 / J''``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import GyroConfig
from ..inspection import summarize_stream
from ..log import SensorLog, Stream
from .common import Estimate, join_sources
from .tof import OUTLIER_M, TofCalibration, predict


@dataclass(frozen=True)
class StreamRate:
    """Reading rate of one stream of one log."""

    log: str
    stream: str
    readings: int
    rate_hz_row_clock: float
    rate_hz_physical: float
    median_interval_s: float
    gaps: int

    def to_dict(self) -> dict:
        """Plain dict."""
        return dict(self.__dict__)


def stream_rates(log: SensorLog) -> tuple[StreamRate, ...]:
    """True rate of every stream of ``log`` (row clock and physical time)."""
    out = []
    for name, s in log.streams.items():
        row = summarize_stream(s)
        phys = summarize_stream(Stream(name, log.physical_time(s.t_s), s.values, s.is_reading))
        out.append(StreamRate(log.name, name, row.readings, row.rate_hz, phys.rate_hz, phys.median_interval_s,
                              phys.gaps))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class LagScan:
    """Cost of the ToF residuals against a shift of the ground truth."""

    lag_s: np.ndarray
    cost: np.ndarray
    best: Estimate
    by_log: tuple[Estimate, ...]

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"lag_s": self.lag_s.tolist(), "rms_m": np.sqrt(self.cost).tolist(), "best_s": self.best.to_dict(),
                "by_log_s": [e.to_dict() for e in self.by_log],
                "convention": "positive: a ToF reading describes the pose that long before its timestamp"}


def _refine(lags: np.ndarray, cost: np.ndarray, n: int) -> tuple[float, float]:
    k = int(np.argmin(cost))
    if 0 < k < lags.size - 1:
        x = lags[k - 1:k + 2]
        y = cost[k - 1:k + 2]
        a, b, _ = np.polyfit(x, y, 2)
        if a > 0:
            best = float(-b / (2 * a))
            # cost is a mean of squares: J = n * cost, J'' = 2 a n, sigma^2 = cost_min.
            var = 2.0 * float(np.min(cost)) / (2.0 * a * n)
            return best, math.sqrt(var)
    return float(lags[k]), math.nan


def lag_scan(tof: TofCalibration, lags_s: np.ndarray | None = None) -> LagScan:
    """Scan ground-truth shifts against the ToF readings with the fitted geometry."""
    if lags_s is None:
        lags_s = np.arange(-0.100, 0.1001, 0.005)
    d, g = tof.data, tof.geometry
    inl = np.isfinite(tof.residual_after) & (np.abs(tof.residual_after) < OUTLIER_M)
    per_log = np.zeros((lags_s.size, len(d.log_names)))
    counts = np.array([np.sum(inl & (d.log == li)) for li in range(len(d.log_names))])
    total = np.zeros(lags_s.size)
    for i, lag in enumerate(lags_s):
        dl = d.with_lag(float(lag))
        r = d.range_m - predict(g, dl)
        r = np.where(np.isfinite(r), r, 10.0)
        sq = np.where(inl, r * r, 0.0)
        per_log[i] = np.bincount(d.log, weights=sq, minlength=len(d.log_names))
        total[i] = sq.sum() / inl.sum()
    best, sd = _refine(lags_s, total, int(inl.sum()))
    src = join_sources(d.log_names)
    est = Estimate(best, sd, int(inl.sum()), src, None, "s", "minimum of ToF residuals over ground-truth shifts")
    by = []
    for li, name in enumerate(d.log_names):
        if counts[li] < 20:
            continue
        b, s = _refine(lags_s, per_log[:, li] / counts[li], int(counts[li]))
        by.append(Estimate(b, s, int(counts[li]), name, None, "s", "minimum of ToF residuals over shifts"))
    return LagScan(np.asarray(lags_s, float), total, est, tuple(by))


#: Ground-truth yaw rate above which a sample belongs to a turn, for the gyro lag [rad/s].
GYRO_LAG_MIN_RATE_RADPS = 0.2
#: Rows over which the ground truth's yaw is averaged before it is differentiated (25 ms at 200 Hz).
GYRO_LAG_SMOOTH_ROWS = 5


def gyro_lag(log: SensorLog, gyro: GyroConfig, lags_s: np.ndarray | None = None) -> Estimate | None:
    """How late the gyro's yaw rate is against the ground truth's [s] (positive: the reading describes
    the rate that long before its time in the log, as ``gyro.latency_s``).

    The corrected gyro rate ``sign * scale * column - bias`` at each reading time ``t`` is compared
    with the ground truth's yaw rate (unwrapped, averaged over :data:`GYRO_LAG_SMOOTH_ROWS` rows,
    differentiated) at ``t - lag``, over readings in turns (truth rate above
    :data:`GYRO_LAG_MIN_RATE_RADPS`); the lag minimising the mean squared difference is kept,
    refined by a parabola, with its Gauss-Newton uncertainty as :func:`lag_scan`'s. The ToF
    readings' lag against the same truth (:func:`lag_scan`) is about 0 on the shared logs, so a
    lag found here is the IMU's, not the motion capture's. None without ground truth, a gyro or
    20 readings in turns.
    """
    from scipy.ndimage import uniform_filter1d

    truth, stream = log.ground_truth, log.stream("gyro")
    if truth is None or stream is None:
        return None
    if lags_s is None:
        lags_s = np.arange(-0.030, 0.0301, 0.001)
    yaw = truth.yaw_rad()
    ok = np.isfinite(yaw)
    if ok.sum() < 2 * GYRO_LAG_SMOOTH_ROWS:
        return None
    t = np.asarray(truth.t_s, dtype=float)[ok]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, unwrapped = t[keep], np.unwrap(yaw[ok])[keep]
    truth_rate = np.gradient(uniform_filter1d(unwrapped, GYRO_LAG_SMOOTH_ROWS), t)
    tg, v = stream.readings()
    rate = gyro.sign * gyro.scale * v[:, gyro.axis] - gyro.bias_radps
    margin = float(np.max(np.abs(lags_s)))
    use = (tg > t[0] + margin) & (tg < t[-1] - margin) & np.isfinite(rate)
    use &= np.abs(np.interp(tg, t, truth_rate)) > GYRO_LAG_MIN_RATE_RADPS
    if use.sum() < 20:
        return None
    cost = np.array([np.mean((rate[use] - np.interp(tg[use] - lag, t, truth_rate)) ** 2) for lag in lags_s])
    best, sd = _refine(np.asarray(lags_s, float), cost, int(use.sum()))
    return Estimate(best, sd, int(use.sum()), log.name, None, "s",
                    "minimum of gyro minus ground-truth yaw rate over shifts, in turns")
