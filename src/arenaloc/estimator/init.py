"""Initialisation: where the filter starts.

Three ways, as ``arenaloc run --init`` names them:

* ``gt``: the pose of the first ground-truth sample whose position and quaternion are valid;
* ``X,Y,YAW``: an explicit pose (metres, metres, degrees);
* ``blind``: a known start region (``config.init.blind_region_m``) and nothing else; the pose is
  found from the first ToF readings by a coarse-to-fine search over heading and position.
"""

from __future__ import annotations

import math

import numpy as np

from ..arena import Arena
from ..config import EstimatorConfig
from ..errors import ArenalocError
from ..log import SensorLog
from .models import tof_model
from .state import N_FILTER


def pose_from_truth(log: SensorLog) -> tuple[float, float, float]:
    """``(x_m, y_m, yaw_rad)`` of the first ground-truth row with valid position and quaternion."""
    gt = log.ground_truth
    if gt is None:
        raise ArenalocError(f"{log.source or log.name}: --init gt needs ground truth, and the log has none")
    ok = gt.valid_position() & gt.valid_quaternion()
    if not ok.any():
        raise ArenalocError(f"{log.source or log.name}: ground truth has no valid row to start from")
    i = int(np.argmax(ok))
    return float(gt.position_m[i, 0]), float(gt.position_m[i, 1]), float(gt.yaw_rad()[i])


def parse_pose(text: str) -> tuple[float, float, float]:
    """``"X,Y,YAW"`` (metres, metres, degrees) as ``(x_m, y_m, yaw_rad)``."""
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise ArenalocError(f"--init {text!r}: expected gt, blind or X,Y,YAW (metres, metres, degrees)") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise ArenalocError(f"--init {text!r}: values must be finite")
    return x, y, math.radians(yaw)


def _start_ranges(log: SensorLog, config: EstimatorConfig) -> tuple[list[int], np.ndarray]:
    """Median corrected range of each ToF sensor over the first ``offset_window_s`` seconds."""
    sensors, ranges = [], []
    t0 = float(log.t_s[0])
    for i, spec in enumerate(config.tof.sensors):
        stream = log.stream(spec.stream)
        if stream is None:
            continue
        t, v = stream.readings()
        m = (t <= t0 + config.init.offset_window_s) & np.isfinite(v[:, 0])
        m &= (v[:, 0] >= config.tof.min_range_m) & (v[:, 0] <= config.tof.max_range_m)
        if m.sum() >= 2:
            sensors.append(i)
            ranges.append(float(np.median(v[m, 0])) - spec.range_bias_m)
    return sensors, np.array(ranges)


def _range_residuals(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
                     x: float, y: float, yaw: float) -> np.ndarray:
    out = np.empty(len(sensors))
    state = np.zeros(N_FILTER)
    state[0], state[3], state[6] = x, y, yaw
    for k, i in enumerate(sensors):
        spec = config.tof.sensors[i]
        h, _, _ = tof_model(state, walls, math.radians(spec.angle_deg), spec.lever_x_m, spec.lever_y_m, 0.0)
        out[k] = ranges[k] - h if math.isfinite(h) else 10.0
    return out


def _robust_cost(r: np.ndarray, scale_m: float = 0.03) -> float:
    """Sum of a soft-L1 loss: a reading through a wall hole does not dominate the fit."""
    return float(np.sum(2.0 * (np.sqrt(1.0 + (r / scale_m) ** 2) - 1.0)))


def frame_yaw_offset(log: SensorLog, config: EstimatorConfig, pose: tuple[float, float, float]) -> float:
    """Yaw of the ToF sensors' frame relative to a given start pose's frame [rad].

    A motion-capture rigid body is defined by whoever set it up, so its heading differs from the
    robot's sensor frame by a constant that changes between sessions (several degrees in the
    real logs). With the start position taken as given, the ranges the ToF sensors read while
    the robot stands at its start fix that constant: a grid search over
    ``+-config.init.max_frame_offset_deg`` in 0.1 degree steps, refined by a bounded scalar
    minimisation. Returns 0 when fewer than two sensors have readings in the window.
    """
    from scipy.optimize import minimize_scalar

    walls = Arena.from_config(config.arena).walls
    sensors, ranges = _start_ranges(log, config)
    if len(sensors) < 2:
        return 0.0
    x, y, yaw = pose
    limit = math.radians(config.init.max_frame_offset_deg)
    grid = np.arange(-limit, limit + 1e-12, math.radians(0.1))

    def cost(d: float) -> float:
        return _robust_cost(_range_residuals(config, walls, sensors, ranges, x, y, yaw + d))

    best = grid[int(np.argmin([cost(d) for d in grid]))]
    step = math.radians(0.1)
    res = minimize_scalar(cost, bounds=(max(-limit, best - step), min(limit, best + step)), method="bounded",
                          options={"xatol": 1e-6})
    return float(res.x)


def blind_pose(log: SensorLog, config: EstimatorConfig) -> tuple[float, float, float]:
    """Start pose from the first ToF readings alone, within ``config.init.blind_region_m``.

    Coarse-to-fine: every heading in 1 degree steps and every position on a 2 cm grid of the
    start region is scored by a robust range residual; the best is refined by least squares in
    (x, y, yaw). The arena's symmetry makes the heading ambiguous without the region.
    """
    from scipy.optimize import least_squares

    walls = Arena.from_config(config.arena).walls
    sensors, ranges = _start_ranges(log, config)
    if len(sensors) < 2:
        raise ArenalocError(f"{log.source or log.name}: --init blind needs readings from at least two ToF sensors "
                            f"in the first {config.init.offset_window_s:g} s")
    x0, x1, y0, y1 = config.init.blind_region_m
    xs = np.arange(x0, x1 + 1e-9, 0.02)
    ys = np.arange(y0, y1 + 1e-9, 0.02)
    best = (math.inf, 0.0, 0.0, 0.0)
    for yaw in np.radians(np.arange(-180.0, 180.0, 1.0)):
        for x in xs[::5]:
            for y in ys[::5]:
                c = _robust_cost(_range_residuals(config, walls, sensors, ranges, x, y, yaw))
                if c < best[0]:
                    best = (c, x, y, yaw)
    _, bx, by, byaw = best
    for x in xs[np.abs(xs - bx) <= 0.1]:
        for y in ys[np.abs(ys - by) <= 0.1]:
            c = _robust_cost(_range_residuals(config, walls, sensors, ranges, x, y, byaw))
            if c < best[0]:
                best = (c, x, y, byaw)
    _, bx, by, byaw = best
    fit = least_squares(lambda p: _range_residuals(config, walls, sensors, ranges, *p), [bx, by, byaw],
                        loss="soft_l1", f_scale=0.03,
                        bounds=([x0, y0, byaw - 0.2], [x1, y1, byaw + 0.2]))
    x, y, yaw = fit.x
    return float(x), float(y), float(math.atan2(math.sin(yaw), math.cos(yaw)))
