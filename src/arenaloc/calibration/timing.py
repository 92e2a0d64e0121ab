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
