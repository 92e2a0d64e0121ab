"""The ToF ranges as referee between the filter's heading and the motion capture's.

Where a run's frame-aligned heading (:func:`arenaloc.evaluation.metrics.aligned_yaw_error_deg`)
departs from the truth's, either may be wrong: the gyro the filter integrates, or the motion
capture's heading. The ranges are a third witness. Holding the truth's position, a range ``z``
predicted from the truth's pose differs by ``z - r(truth) ~ H_yaw d`` when the truth's heading is
off by ``d`` (``H_yaw`` the range's heading derivative, lever arm and incidence included,
:func:`arenaloc.estimator.models.tof_range`), so the least-squares ``d`` over the readings of a
short window is the heading correction the ranges ask of the truth: near 0 they side with the
truth, near the aligned error with the filter (whose heading is truth + error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arena import Arena
from ..config import EstimatorConfig
from ..estimator.batch import Estimate
from ..estimator.models import tof_range
from ..estimator.state import N_FILTER, TOF, X, Y, YAW
from ..log import SensorLog


@dataclass(frozen=True)
class HeadingFix:
    """The heading correction the ToF ranges ask of the truth's heading (see :func:`tof_heading_fix`).

    Attributes
    ----------
    fix_deg, std_deg : float
        The least-squares correction and its standard error from the fit's own residuals (NaN
        with fewer than 3 readings or none that depends on the heading).
    readings : int
        ToF readings in the window that met a wall from the truth's pose.
    """

    fix_deg: float
    std_deg: float
    readings: int


def tof_heading_fix(log: SensorLog, config: EstimatorConfig, est: Estimate, offset_deg: float, t_row_s: float,
                    window_s: float = 0.5) -> HeadingFix:
    """The heading correction the ToF ranges within ``window_s`` around row time ``t_row_s`` ask of
    the truth's heading, the truth's position held, beyond the one the rest of the run's ask.

    Every ToF reading of the run the filter formed a prediction for (finite ``h`` in its
    diagnostics; its ``z`` is bias-corrected) counts, the truth's pose read at the reading's own
    time. The truth's heading is put into the sensors' frame by one constant, the run's aligned
    offset ``offset_deg`` (:func:`~arenaloc.evaluation.metrics.aligned_yaw_error_deg`) plus the
    median of the filter's frame state ``est.frame_yaw_rad``, and the correction the rest of the
    run's ranges (outside the window) ask of that constant is taken off: the frame between motion
    capture and sensors is constant, and neither the filter's early frame estimate nor the truth's
    heading in the window should move it. So a window's fix is the truth's local heading error as
    the ranges see it.
    """
    d = est.diagnostics
    truth = log.ground_truth
    t_row = log.physical_time(np.asarray(truth.t_s, dtype=float))
    t_mid = float(log.physical_time(np.array([t_row_s]))[0])
    heading_rad = np.radians(offset_deg) + float(np.median(est.frame_yaw_rad))
    tof = (d["kind"] == TOF) & np.isfinite(d["h"])
    inside = np.abs(d["t_s"] - t_mid) <= 0.5 * window_s
    e_rest, h_rest = _heading_residuals(log, config, d, t_row, heading_rad, tof & ~inside)
    e_m, h = _heading_residuals(log, config, d, t_row, heading_rad, tof & inside)
    information = float(np.sum(h**2))
    if e_m.size < 3 or not information > 0:
        return HeadingFix(float("nan"), float("nan"), int(e_m.size))
    fix = float(np.sum(h * e_m)) / information
    spread_m = float(np.sqrt(np.sum((e_m - h * fix) ** 2) / (e_m.size - 1)))
    rest_fix = float(np.sum(h_rest * e_rest)) / float(np.sum(h_rest**2)) if h_rest.size else 0.0
    return HeadingFix(float(np.degrees(fix - rest_fix)), float(np.degrees(spread_m / np.sqrt(information))),
                      int(e_m.size))


def _heading_residuals(log: SensorLog, config: EstimatorConfig, d: dict[str, np.ndarray], t_row: np.ndarray,
                       heading_rad: float, pick: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range residuals [m] from the truth's pose (heading + ``heading_rad``) of the diagnostics rows
    ``pick`` that meet a wall, and their heading derivatives [m/rad]."""
    truth = log.ground_truth
    yaw = truth.yaw_rad()
    ok = np.isfinite(yaw) & np.all(np.isfinite(truth.position_m[:, :2]), axis=1)
    yaw_ok = np.unwrap(yaw[ok])
    walls = np.ascontiguousarray(Arena.from_config(config.arena).walls, dtype=float)
    e, h_yaw = [], []
    for j in np.flatnonzero(pick):
        t, sensor = d["t_s"][j], config.tof.sensors[int(d["sensor"][j])]
        x = np.zeros(N_FILTER)
        x[X] = np.interp(t, t_row[ok], truth.position_m[ok, 0])
        x[Y] = np.interp(t, t_row[ok], truth.position_m[ok, 1])
        x[YAW] = np.interp(t, t_row[ok], yaw_ok) + heading_rad
        r, _, H = tof_range(x, walls, np.radians(sensor.angle_deg), sensor.lever_x_m, sensor.lever_y_m,
                            sensor.latency_s)
        if np.isfinite(r):
            e.append(d["z"][j] - r)
            h_yaw.append(H[2])
    return np.array(e), np.array(h_yaw)
