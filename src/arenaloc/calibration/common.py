"""Building blocks shared by the calibration steps: estimates with their provenance, and the
ground truth turned into what the steps compare against (physical time, unwrapped yaw,
smoothed rates and body-frame acceleration).

Times: a *segment* is an interval of the log's row clock (``SensorLog.t_s``, the times streams
and ground truth are stored on). Derivatives and integrals use physical time
(``SensorLog.clock_s``, rebuilt from the board's sample counter; see :mod:`arenaloc.log`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..log import SensorLog

#: Spacing of the uniform physical-time grid that ground truth is resampled to [s].
GRID_DT_S = 0.005


@dataclass(frozen=True)
class Estimate:
    """One calibrated figure with its uncertainty and the data it came from.

    Attributes
    ----------
    value : float
        The estimate, in ``unit``.
    std : float
        Its standard uncertainty (standard error of the estimate, one sigma; NaN when the data
        cannot tell, 0 for a value fixed by convention).
    n : int
        Number of samples (readings, blocks, turns ...) behind it.
    source : str
        Log name(s) it was computed from (``+``-joined).
    segment : tuple of float or None
        Row-time interval ``(t_start, t_end)`` of ``source`` it used, when it used one.
    unit : str
        Unit of ``value`` and ``std``.
    method : str
        How it was computed, in a few words.
    at_bound : bool
        Whether its fit stopped at a bound of this figure: the logs do not determine it.
    """

    value: float
    std: float
    n: int
    source: str
    segment: tuple[float, float] | None = None
    unit: str = ""
    method: str = ""
    at_bound: bool = False

    def to_dict(self) -> dict:
        """Plain JSON-ready dict."""
        return {
            "value": _num(self.value),
            "std": _num(self.std),
            "n": int(self.n),
            "source": self.source,
            "segment": None if self.segment is None else [_num(self.segment[0]), _num(self.segment[1])],
            "unit": self.unit,
            "method": self.method,
            "at_bound": bool(self.at_bound),
        }


@dataclass(frozen=True)
class AxisEstimate:
    """Which board column measures a body quantity, and with which sign.

    ``scores`` holds the evidence per board column (correlation with ground truth, or mean
    magnitude / variance when there is none); ``score`` is the chosen column's.
    """

    axis: int
    sign: int
    score: float
    scores: tuple[float, ...]
    n: int
    source: str
    method: str

    def to_dict(self) -> dict:
        """Plain JSON-ready dict."""
        return {"axis": int(self.axis), "sign": int(self.sign), "score": _num(self.score),
                "scores": [_num(s) for s in self.scores], "n": int(self.n), "source": self.source,
                "method": self.method}


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def join_sources(names) -> str:
    """``a+b+c`` of distinct log names in order."""
    out: list[str] = []
    for n in names:
        if n not in out:
            out.append(n)
    return "+".join(out)


def row_clock(log: SensorLog) -> np.ndarray:
    """Physical time of every row (the row clock itself when the log has no sample counter)."""
    return log.clock_s if log.clock_s is not None else log.t_s


def block_standard_error(x: np.ndarray, t_s: np.ndarray, block_s: float = 1.0) -> float:
    """Standard error of ``mean(x)``, from the scatter of means over ``block_s`` blocks.

    Unlike ``std / sqrt(n)`` this is not fooled by slow drift or correlated noise. Falls back to
    the white-noise formula when there are fewer than 4 blocks, and never reports less than it.
    """
    x = np.asarray(x, float)
    n = x.size
    if n < 2:
        return math.nan
    white = float(np.std(x, ddof=1) / math.sqrt(n))
    edges = np.floor((np.asarray(t_s, float) - t_s[0]) / block_s).astype(int)
    counts = np.bincount(edges)
    sums = np.bincount(edges, weights=x)
    full = counts >= max(2, int(0.5 * np.median(counts[counts > 0])))
    if full.sum() < 4:
        return white
    means = sums[full] / counts[full]
    return max(white, float(np.std(means, ddof=1) / math.sqrt(full.sum())))


def in_segment(t_s: np.ndarray, segment: tuple[float, float]) -> np.ndarray:
    """Mask of times inside ``segment`` (row clock, inclusive)."""
    return (t_s >= segment[0]) & (t_s <= segment[1])


def lowpass(x: np.ndarray, dt_s: float, cutoff_hz: float, axis: int = 0) -> np.ndarray:
    """Zero-phase second-order Butterworth low-pass (``filtfilt``)."""
    from scipy.signal import butter, filtfilt

    b, a = butter(2, cutoff_hz / (0.5 / dt_s))
    n = np.asarray(x).shape[axis]
    if n <= 3 * max(len(a), len(b)):
        return np.asarray(x, float)
    return filtfilt(b, a, x, axis=axis)


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth of one log, ready for comparison.

    Attributes
    ----------
    valid : ndarray of bool (N,)
        Rows with finite position and a valid quaternion.
    t_phys : ndarray (N,)
        Physical time of every row.
    x, y : ndarray (N,)
        Position [m] (as recorded; invalid rows interpolated).
    yaw : ndarray (N,)
        Heading, unwrapped and interpolated over invalid rows [rad].
    """

    valid: np.ndarray
    t_phys: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray

    def at(self, t_phys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x, y, yaw`` interpolated at physical times (valid rows only as support)."""
        tv = self.t_phys[self.valid]
        return (np.interp(t_phys, tv, self.x[self.valid]), np.interp(t_phys, tv, self.y[self.valid]),
                np.interp(t_phys, tv, self.yaw[self.valid]))

    def valid_at(self, t_phys: np.ndarray, tolerance_s: float = 0.0125) -> np.ndarray:
        """Physical times within ``tolerance_s`` of a valid ground-truth row."""
        tv = self.t_phys[self.valid]
        k = np.clip(np.searchsorted(tv, t_phys), 1, max(tv.size - 1, 1))
        near = np.minimum(np.abs(t_phys - tv[k - 1]), np.abs(tv[np.minimum(k, tv.size - 1)] - t_phys))
        inside = (t_phys >= tv[0]) & (t_phys <= tv[-1])
        return inside & (near <= tolerance_s)


def truth(log: SensorLog) -> Truth | None:
    """The log's ground truth as a :class:`Truth`, or None when it has none (or no valid row)."""
    gt = log.ground_truth
    if gt is None:
        return None
    valid = gt.valid_position() & gt.valid_quaternion()
    if valid.sum() < 2:
        return None
    t_phys = row_clock(log)
    yaw_raw = gt.yaw_rad()
    yaw_u = np.unwrap(yaw_raw[valid])
    idx = np.flatnonzero(valid)
    yaw = np.interp(np.arange(valid.size), idx, yaw_u)
    x = np.interp(np.arange(valid.size), idx, gt.position_m[valid, 0])
    y = np.interp(np.arange(valid.size), idx, gt.position_m[valid, 1])
    return Truth(valid, np.asarray(t_phys, float), x, y, yaw)


@dataclass(frozen=True, eq=False)
class Motion:
    """Smoothed ground-truth motion on a uniform physical-time grid.

    ``a_fwd`` / ``a_left`` are the acceleration in the body frame of the ground-truth heading;
    ``vx`` / ``vy`` the velocity in the world frame, ``speed`` its magnitude.
    """

    t: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    a_fwd: np.ndarray
    a_left: np.ndarray
    speed: np.ndarray
    vx: np.ndarray
    vy: np.ndarray


def motion(tr: Truth, cutoff_hz: float = 2.0, rate_cutoff_hz: float = 5.0) -> Motion:
    """Ground-truth yaw rate and body-frame acceleration, low-passed, on a ``GRID_DT_S`` grid."""
    tv = tr.t_phys[tr.valid]
    t = np.arange(tv[0], tv[-1], GRID_DT_S)
    x, y, yaw = tr.at(t)
    xs, ys = lowpass(x, GRID_DT_S, cutoff_hz), lowpass(y, GRID_DT_S, cutoff_hz)
    vx, vy = np.gradient(xs, GRID_DT_S), np.gradient(ys, GRID_DT_S)
    ax, ay = np.gradient(vx, GRID_DT_S), np.gradient(vy, GRID_DT_S)
    yaw_s = lowpass(yaw, GRID_DT_S, cutoff_hz)
    c, s = np.cos(yaw_s), np.sin(yaw_s)
    rate = np.gradient(lowpass(yaw, GRID_DT_S, rate_cutoff_hz), GRID_DT_S)
    return Motion(t, yaw, rate, c * ax + s * ay, -s * ax + c * ay, np.hypot(vx, vy), vx, vy)


def circular_mean(a: np.ndarray) -> float:
    """Mean direction of angles [rad]."""
    return float(np.angle(np.mean(np.exp(1j * np.asarray(a, float)))))
