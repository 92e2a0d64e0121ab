"""How an estimate holds its position while the robot truly stands still.

A filter that misses a stop keeps whatever velocity error it had and integrates it: the estimate
creeps away from a robot that does not move (issue 16: a stop with the motors powered, whose
vibration hides the stop from a quiet-IMU stillness test). :func:`stop_holds` measures that
creep at every stop of the ground truth: how far the estimate moves once the stop has lasted
``settle_s`` (time for a stillness detector to see it), until the robot moves again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..log import GroundTruth


@dataclass(frozen=True)
class StopHold:
    """One stop of the ground truth and how the estimate held its position during it.

    Attributes
    ----------
    t_start_s, t_end_s : float
        The stop on the log's row time [s].
    drift_m : float
        Largest distance of the estimated position from where it was ``settle_s`` into the stop,
        until the stop's end [m].
    error_end_m : float
        Distance of the estimate from the truth at the stop's end [m].
    """

    t_start_s: float
    t_end_s: float
    drift_m: float
    error_end_m: float


def true_stops(gt: GroundTruth, min_duration_s: float = 1.0, max_speed_mps: float = 0.005,
               span_s: float = 0.1) -> list[tuple[float, float]]:
    """Stops of the ground truth, ``[(t_start_s, t_end_s)]``: runs of rows at least
    ``min_duration_s`` long whose speed, over ``span_s`` centred on the row, is at most
    ``max_speed_mps`` (rows without a valid position end a stop)."""
    t = np.asarray(gt.t_s, float)
    if t.size < 3:
        return []
    xy = gt.position_m[:, :2]
    half = max(1, int(round(0.5 * span_s / float(np.median(np.diff(t))))))
    speed = np.full(t.size, np.inf)
    a, b = np.arange(t.size - 2 * half), np.arange(2 * half, t.size)
    with np.errstate(invalid="ignore"):
        s = np.hypot(*(xy[b] - xy[a]).T) / (t[b] - t[a])
    speed[half:t.size - half] = np.where(np.isfinite(s), s, np.inf)
    still = speed <= max_speed_mps
    edges = np.diff(np.r_[0, still.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[i]), float(t[j])) for i, j in zip(starts, ends) if t[j] - t[i] >= min_duration_s]


def stop_holds(t_s: np.ndarray, X: np.ndarray, gt: GroundTruth, settle_s: float = 1.0,
               min_duration_s: float = 1.0) -> list[StopHold]:
    """How the estimate ``X`` (N x 8, on the rows ``t_s``) held its position at every stop of
    ``gt`` (:func:`true_stops`) that lasts ``settle_s`` longer than ``min_duration_s``."""
    t = np.asarray(t_s, float)
    xy = np.column_stack([X[:, 0], X[:, 3]])
    out = []
    for t0, t1 in true_stops(gt, min_duration_s + settle_s):
        rows = np.flatnonzero((t >= t0 + settle_s) & (t <= t1))
        if rows.size == 0:
            continue
        drift = float(np.max(np.hypot(*(xy[rows] - xy[rows[0]]).T)))
        end = rows[-1]
        error = float(np.hypot(*(xy[end] - gt.position_m[end, :2])))
        out.append(StopHold(t0, t1, drift, error))
    return out
