"""Gyroscope: yaw axis and sign, static bias and white noise, scale factor, Allan deviation.

Conventions (as :class:`arenaloc.config.GyroConfig` applies them): the body yaw rate is
``scale * (sign * column[axis] - bias)``. The bias here is in board units (what a plain mean of
``sign * column`` over a still segment gives); :meth:`GyroCalibration.config_values` converts it
to the config's convention (bias removed after scaling).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..log import SensorLog
from .allan import AllanResult, allan
from .common import (AxisEstimate, Estimate, GRID_DT_S, block_standard_error, in_segment, join_sources,
                     lowpass, motion, truth)

#: A log whose ground-truth yaw rate varies less than this [rad/s] says nothing about the yaw axis.
MIN_RATE_STD_RADPS = 0.05


@dataclass(frozen=True, eq=False)
class GyroCalibration:
    """Everything calibrated about the gyroscope."""

    axis: AxisEstimate
    bias: Estimate
    noise: Estimate
    scale: Estimate
    scale_checks: tuple[Estimate, ...]
    allan: AllanResult | None
    bias_repeatability: tuple[Estimate, ...]

    def config_values(self, base_scale: float = 1.0) -> dict:
        """The ``[gyro]`` keys of an :class:`~arenaloc.config.EstimatorConfig` that were calibrated.

        The config removes the bias after scaling, so ``bias_radps = scale * bias``; without a
        calibrated scale, ``base_scale`` is kept and used.
        """
        out: dict = {}
        if self.axis.n > 0:
            out.update(axis=int(self.axis.axis), sign=int(self.axis.sign))
        s = base_scale
        if self.scale.n > 0 and math.isfinite(self.scale.value):
            s = out["scale"] = float(self.scale.value)
        if self.bias.n > 0:
            out["bias_radps"] = float(s * self.bias.value)
        if self.noise.n > 0 and math.isfinite(self.noise.value):
            out["noise_radps"] = float(s * self.noise.value)
        return out

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"axis": self.axis.to_dict(), "bias_radps": self.bias.to_dict(), "noise_radps": self.noise.to_dict(),
                "scale": self.scale.to_dict(), "scale_checks": [e.to_dict() for e in self.scale_checks],
                "allan": None if self.allan is None else self.allan.to_dict(),
                "bias_repeatability": [e.to_dict() for e in self.bias_repeatability]}


def _readings(log: SensorLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    g = log.stream("gyro")
    t, v = g.readings()
    return t, log.physical_time(t), v


def yaw_rate_correlations(log: SensorLog) -> tuple[np.ndarray, int, float] | None:
    """Correlation of each gyro column with the ground-truth yaw rate (both low-passed at 5 Hz).

    Returns ``(corr per column, n readings, std of the ground-truth rate)`` or None without
    ground truth.
    """
    tr = truth(log)
    if tr is None or log.stream("gyro") is None:
        return None
    mo = motion(tr)
    t, tp, v = _readings(log)
    ok = tr.valid_at(tp) & np.all(np.isfinite(v), axis=1)
    if ok.sum() < 50:
        return None
    grid_v = np.column_stack([np.interp(mo.t, tp[ok], v[ok, k]) for k in range(v.shape[1])])
    grid_v = lowpass(grid_v, GRID_DT_S, 5.0)
    edge = int(1.0 / GRID_DT_S)
    sl = slice(edge, max(edge + 1, mo.t.size - edge))
    rate = mo.yaw_rate[sl]
    corr = np.array([np.corrcoef(grid_v[sl, k], rate)[0, 1] for k in range(v.shape[1])])
    return corr, int(ok.sum()), float(np.std(rate))


def rotation_evidence(log: SensorLog, block_s: float = 0.5) -> np.ndarray | None:
    """Per gyro column: sum over ``block_s`` blocks of |angle turned in the block| [rad].

    Turning adds up; vibration and noise average out within a block (a bias of a few mrad/s
    adds a few hundredths of a radian per minute, far below the full turn this is compared with).
    """
    g = log.stream("gyro")
    if g is None or g.n_readings < 20:
        return None
    _, tp, v = _readings(log)
    ok = np.all(np.isfinite(v), axis=1)
    tp, v = tp[ok], v[ok]
    dt = np.r_[np.diff(tp), 0.0]
    k = np.floor((tp - tp[0]) / block_s).astype(int)
    return np.array([np.sum(np.abs(np.bincount(k, weights=v[:, c] * dt))) for c in range(v.shape[1])])


def yaw_axis(logs: list[SensorLog], fallback: tuple[int, int] = (0, 1)) -> AxisEstimate:
    """The gyro column that measures yaw, and its sign.

    With ground truth: the column whose readings correlate best with the ground-truth yaw rate,
    pooled (weighted by readings) over every log where the robot turns; the sign is that of the
    correlation. Without: the column that turns most (:func:`rotation_evidence`) in the log that
    turns most, if that is at least a full turn and three times any other column (sign from
    ``fallback``, since nothing tells it). Otherwise ``fallback = (axis, sign)``, marked as not
    calibrated.
    """
    acc, w, names = None, 0, []
    for log in logs:
        c = yaw_rate_correlations(log)
        if c is None or c[2] < MIN_RATE_STD_RADPS:
            continue
        corr, n, _ = c
        acc = corr * n if acc is None else acc + corr * n
        w += n
        names.append(log.name)
    if acc is not None:
        corr = acc / w
        k = int(np.argmax(np.abs(corr)))
        return AxisEstimate(k, 1 if corr[k] > 0 else -1, float(abs(corr[k])), tuple(float(c) for c in corr), w,
                            join_sources(names), "correlation with ground-truth yaw rate")
    best = None
    for log in logs:
        ev = rotation_evidence(log)
        if ev is not None and (best is None or ev.max() > best[0].max()):
            best = (ev, log.stream("gyro").n_readings, log.name)
    if best is not None:
        ev, n, name = best
        k = int(np.argmax(ev))
        if ev[k] >= 2 * math.pi and ev[k] >= 3.0 * np.max(np.delete(ev, k)):
            return AxisEstimate(k, fallback[1], float(ev[k]), tuple(float(x) for x in ev), n, name,
                                "column that turns most (no ground truth; sign kept from the base profile)")
    return AxisEstimate(fallback[0], fallback[1], math.nan, (), 0, "",
                        "not calibrated (no turning in the logs): kept from the base profile")


def static_bias_noise(log: SensorLog, segment: tuple[float, float], axis: int, sign: int) -> tuple[Estimate, Estimate]:
    """Bias (mean) and white noise (std of one reading) of ``sign * column[axis]`` over a still segment."""
    t, tp, v = _readings(log)
    m = in_segment(t, segment) & np.isfinite(v[:, axis])
    x = sign * v[m, axis]
    n = int(x.size)
    if n < 10:
        raise ValueError(f"{log.name}: too few gyro readings in {segment}")
    bias = Estimate(float(np.mean(x)), block_standard_error(x, tp[m]), n, log.name, segment, "rad/s",
                    "mean over stationary segment (1 s block standard error)")
    sd = float(np.std(x, ddof=1))
    noise = Estimate(sd, sd / math.sqrt(2.0 * (n - 1)), n, log.name, segment, "rad/s",
                     "std of readings over stationary segment")
    return bias, noise


def integrated_rate(log: SensorLog, axis: int, sign: int, bias: float) -> tuple[np.ndarray, np.ndarray]:
    """Physical reading times and the gyro angle ``int (sign*column - bias) dt`` at each of them.

    Zero-order hold over physical time: each reading holds until the next.
    """
    _, tp, v = _readings(log)
    w = sign * v[:, axis] - bias
    w = np.where(np.isfinite(w), w, 0.0)
    return tp, np.r_[0.0, np.cumsum(w[:-1] * np.diff(tp))]


def gt_yaw_at(log: SensorLog, t_phys: np.ndarray) -> np.ndarray:
    """Unwrapped ground-truth yaw at physical times."""
    tr = truth(log)
    return tr.at(t_phys)[2]


def net_rotation(log: SensorLog) -> float:
    """Ground-truth yaw change from first to last valid row [rad] (NaN without ground truth)."""
    tr = truth(log)
    if tr is None:
        return math.nan
    return float(tr.yaw[tr.valid][-1] - tr.yaw[tr.valid][0])


def total_rotation(log: SensorLog) -> float:
    """Sum of absolute ground-truth yaw steps [rad] (NaN without ground truth)."""
    tr = truth(log)
    if tr is None:
        return math.nan
    y = lowpass(tr.yaw[tr.valid], GRID_DT_S, 5.0)
    return float(np.sum(np.abs(np.diff(y))))


def _span(log: SensorLog, tp: np.ndarray) -> np.ndarray:
    tr = truth(log)
    return tr.valid_at(tp)


def scale_total(logs: list[SensorLog], axis: int, sign: int, bias: float) -> Estimate:
    """Scale factor = total ground-truth yaw change / total integrated gyro, over rotation logs.

    Integration is over physical time. The uncertainty is the scatter of the same ratio over
    successive full turns, divided by sqrt(turns).
    """
    dy_tot = dg_tot = 0.0
    ratios, names = [], []
    for log in logs:
        tp, ang = integrated_rate(log, axis, sign, bias)
        ok = _span(log, tp)
        i0, i1 = int(np.argmax(ok)), int(ok.size - 1 - np.argmax(ok[::-1]))
        tp, ang = tp[i0:i1 + 1], ang[i0:i1 + 1] - ang[i0]
        yaw = gt_yaw_at(log, tp)
        yaw = yaw - yaw[0]
        dy_tot += yaw[-1]
        dg_tot += ang[-1]
        names.append(log.name)
        turns = np.floor(np.abs(yaw) / (2 * math.pi)).astype(int)
        cuts = np.r_[0, np.flatnonzero(np.diff(turns) != 0) + 1, yaw.size - 1]
        for a, b in zip(cuts[:-1], cuts[1:]):
            if abs(ang[b] - ang[a]) > math.pi:
                ratios.append((yaw[b] - yaw[a]) / (ang[b] - ang[a]))
    s = dy_tot / dg_tot if dg_tot != 0 else math.nan
    se = float(np.std(ratios, ddof=1) / math.sqrt(len(ratios))) if len(ratios) >= 2 else math.nan
    return Estimate(float(s), se, len(ratios), join_sources(names), None, "",
                    "total ground-truth yaw change / total gyro angle over physical time "
                    "(std: scatter over full turns / sqrt(turns))")


def scale_regression(log: SensorLog, axis: int, sign: int, bias: float) -> Estimate:
    """Scale factor of one log by least squares: ``yaw_gt(t) = s * gyro_angle(t) + c``.

    Works on logs that turn back and forth (net change near zero). The uncertainty is the
    scatter of per-turn ratios (turns: runs of |rate| > 0.15 rad/s with at least 0.5 rad).
    """
    tp, ang = integrated_rate(log, axis, sign, bias)
    ok = _span(log, tp)
    tp, ang = tp[ok], ang[ok]
    yaw = gt_yaw_at(log, tp)
    A = np.column_stack([ang - ang[0], np.ones_like(ang)])
    s = float(np.linalg.lstsq(A, yaw - yaw[0], rcond=None)[0][0])
    rate = np.gradient(lowpass(yaw, float(np.median(np.diff(tp))), 2.0), tp)
    moving = np.abs(rate) > 0.15
    d = np.diff(np.r_[0, moving.astype(int), 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    ratios = []
    pad = 50
    for a, b in zip(starts, ends):
        a, b = max(0, a - pad), min(tp.size - 1, b + pad)
        if abs(yaw[b] - yaw[a]) > 0.5:
            ratios.append((yaw[b] - yaw[a]) / (ang[b] - ang[a]))
    se = float(np.std(ratios, ddof=1) / math.sqrt(len(ratios))) if len(ratios) >= 2 else math.nan
    return Estimate(s, se, len(ratios), log.name, None, "",
                    "least squares of ground-truth yaw on gyro angle (std: per-turn scatter)")


def calibrate_gyro(still_log: SensorLog | None, still_segment: tuple[float, float] | None,
                   axis_logs: list[SensorLog], rotation_logs: list[SensorLog], check_logs: list[SensorLog],
                   other_still: list[tuple[SensorLog, tuple[float, float]]] = (),
                   fallback: tuple[int, int] = (0, 1)) -> GyroCalibration:
    """Run every gyro step.

    Parameters
    ----------
    still_log, still_segment
        The stationary record for bias, noise and Allan deviation (None: bias 0, noise NaN).
    axis_logs
        Logs to find the yaw axis from (ground truth used where present).
    rotation_logs
        Logs with ground truth that turn several full turns (scale by total change).
    check_logs
        Further logs with ground truth and turns: a least-squares scale each, as a cross-check
        (and the scale itself when ``rotation_logs`` is empty).
    other_still
        Further ``(log, segment)`` stationary records: their biases show the bias repeatability.
    """
    ax = yaw_axis(axis_logs, fallback)
    if still_log is not None and still_segment is not None:
        bias, noise = static_bias_noise(still_log, still_segment, ax.axis, ax.sign)
        t, tp, v = _readings(still_log)
        m = in_segment(t, still_segment) & np.isfinite(v[:, ax.axis])
        al = allan(tp[m], ax.sign * v[m, ax.axis], still_log.name, still_segment) if m.sum() > 300 else None
    else:
        bias = Estimate(math.nan, math.nan, 0, "", None, "rad/s", "not calibrated (no stationary segment)")
        noise = Estimate(math.nan, math.nan, 0, "", None, "rad/s", "no stationary segment")
        al = None
    rep = []
    for log, seg in other_still:
        try:
            b, _ = static_bias_noise(log, seg, ax.axis, ax.sign)
        except ValueError:
            continue
        rep.append(b)
    b0 = bias.value if math.isfinite(bias.value) else 0.0
    checks = tuple(scale_regression(log, ax.axis, ax.sign, b0) for log in check_logs)
    if rotation_logs:
        scale = scale_total(rotation_logs, ax.axis, ax.sign, b0)
    elif checks:
        vals = np.array([c.value for c in checks])
        se = float(np.std(vals, ddof=1) / math.sqrt(vals.size)) if vals.size > 1 else checks[0].std
        scale = Estimate(float(np.mean(vals)), se, vals.size, join_sources(c.source for c in checks), None, "",
                         "mean of per-log least-squares scales (no full-rotation log)")
    else:
        scale = Estimate(math.nan, math.nan, 0, "", None, "", "not calibrated (no ground truth with turns)")
    return GyroCalibration(ax, bias, noise, scale, checks, al, tuple(rep))
