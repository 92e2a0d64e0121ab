"""Initialisation: where the filter starts.

Three ways, as ``arenaloc run --init`` names them:

* ``gt``: the pose of the first ground-truth sample whose position and quaternion are valid
  (and agree with the samples after it: a glitch is skipped, with a warning from ``check_log``);
* ``X,Y,YAW``: an explicit pose (metres, metres, degrees);
* ``blind``: a known start region (``config.init.blind_region_m``) and nothing else; the pose is
  found from the first ToF readings by a coarse-to-fine search over heading and position.
"""

from __future__ import annotations

import math

import numpy as np

from ..arena import Arena
from ..config import ArenaConfig, EstimatorConfig
from ..errors import ArenalocError
from ..log import SensorLog
from . import kernels
from .state import N_FILTER


def pose_from_truth(log: SensorLog) -> tuple[float, float, float]:
    """``(x_m, y_m, yaw_rad)`` of the first ground-truth row with valid position and quaternion that
    agrees with the rows after it (:meth:`~arenaloc.log.GroundTruth.start_row`)."""
    gt = log.ground_truth
    if gt is None:
        raise ArenalocError(f"{log.source or log.name}: --init gt needs ground truth, and the log has none")
    i = gt.start_row()
    if i is None:
        raise ArenalocError(f"{log.source or log.name}: ground truth has no valid row to start from")
    return float(gt.position_m[i, 0]), float(gt.position_m[i, 1]), float(gt.yaw_rad()[i])


def parse_pose(text: str, arena: ArenaConfig | None = None) -> tuple[float, float, float]:
    """``"X,Y,YAW"`` (metres, metres, degrees) as ``(x_m, y_m, yaw_rad)``; with ``arena``, the
    position must lie where the filter keeps the robot centre, ``margin_m`` inside the walls'
    bounding box (a start outside it would be clamped silently)."""
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise ArenalocError(f"--init {text!r}: expected gt, blind or X,Y,YAW (metres, metres, degrees)") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise ArenalocError(f"--init {text!r}: values must be finite")
    if arena is not None:
        x0, x1, y0, y1 = Arena.from_config(arena).bounds
        m = arena.margin_m
        x0, x1, y0, y1 = x0 + m, x1 - m, y0 + m, y1 - m
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise ArenalocError(f"--init {text!r}: position outside the arena less its {m:g} m margin "
                                f"(x {x0:.3f} to {x1:.3f} m, y {y0:.3f} to {y1:.3f} m)")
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
        # The checks the filter applies to every ToF reading (range, status, signal strength).
        with np.errstate(invalid="ignore"):
            m = (t <= t0 + config.init.offset_window_s) & np.all(np.isfinite(v[:, [0, 3]]), axis=1)
            m &= (v[:, 0] >= config.tof.min_range_m) & (v[:, 0] <= config.tof.max_range_m)
            m &= np.isin(v[:, 3], config.tof.valid_status) & ~(v[:, 2] < config.tof.min_signal_kcps)
        if m.sum() >= 2:
            sensors.append(i)
            ranges.append(float(np.median(v[m, 0])) - spec.range_bias_m)
    return sensors, np.array(ranges)


def _range_residuals(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
                     x: float, y: float, yaw: float) -> np.ndarray:
    # The compiled ray cast: the start searches evaluate thousands of poses.
    out = np.empty(len(sensors))
    state = np.zeros(N_FILTER)
    state[0], state[3], state[6] = x, y, yaw
    H = np.empty(N_FILTER)
    walls = np.ascontiguousarray(walls, dtype=float)
    for k, i in enumerate(sensors):
        spec = config.tof.sensors[i]
        h, _ = kernels.tof_model(state, H, walls, math.radians(spec.angle_deg), spec.lever_x_m, spec.lever_y_m, 0.0)
        out[k] = ranges[k] - h if math.isfinite(h) else 10.0
    return out


def _robust_cost(r: np.ndarray, scale_m: float = 0.03) -> float:
    """Sum of a soft-L1 loss: a reading through a wall hole does not dominate the fit."""
    return float(np.sum(2.0 * (np.sqrt(1.0 + (r / scale_m) ** 2) - 1.0)))


def frame_yaw_offset_candidates(log: SensorLog, config: EstimatorConfig, pose: tuple[float, float, float],
                                max_candidates: int = 3) -> list[float]:
    """Yaw offsets of the ToF sensors' frame relative to a given start pose's frame [rad], best first.

    A motion-capture rigid body is defined by whoever set it up, so its heading differs from the
    robot's sensor frame by a constant that changes between sessions (several degrees in the
    real logs). With the start position taken as given, the ranges the ToF sensors read while
    the robot stands at its start constrain that constant: a grid search over
    ``+-config.init.max_frame_offset_deg`` in 0.1 degree steps, each local minimum refined by a
    bounded scalar minimisation.

    Beams 90 degrees apart meet a square arena's walls at one angle, and a range depends on that
    angle through ``1 / cos``: an offset ``d`` fits exactly as well as its mirror image about the
    square heading. Both are returned (when distinct, and within ``init.max_frame_offset_deg``);
    the caller decides between them once the robot turns. Returns ``[0.0]`` when fewer than two
    sensors have readings in the window.
    """
    from scipy.optimize import minimize_scalar

    walls = Arena.from_config(config.arena).walls
    sensors, ranges = _start_ranges(log, config)
    if len(sensors) < 2:
        return [0.0]
    x, y, yaw = pose
    limit = math.radians(config.init.max_frame_offset_deg)
    step = math.radians(0.1)
    grid = np.arange(-limit, limit + 1e-12, step)

    def cost(d: float) -> float:
        return _robust_cost(_range_residuals(config, walls, sensors, ranges, x, y, yaw + d))

    costs = np.array([cost(d) for d in grid])
    minima = [i for i in range(grid.size)
              if costs[i] <= costs[max(i - 1, 0)] and costs[i] <= costs[min(i + 1, grid.size - 1)]]
    refined = []
    for i in minima:
        res = minimize_scalar(cost, bounds=(max(-limit, grid[i] - step), min(limit, grid[i] + step)),
                              method="bounded", options={"xatol": 1e-6})
        refined.append((float(res.fun), float(res.x)))
    refined.sort()
    best = refined[0][0]
    out: list[float] = []
    for c, d in refined:
        # Soft-L1 units: about one extra 3 cm residual; mirror images fit equally well.
        if c <= best + 1.0 and all(abs(d - e) > math.radians(0.5) for e in out):
            out.append(d)
        if len(out) == max_candidates:
            break
    return out


def frame_yaw_offset(log: SensorLog, config: EstimatorConfig, pose: tuple[float, float, float]) -> float:
    """The best-fitting start estimate of the sensor frame's yaw offset (see :func:`frame_yaw_offset_candidates`)."""
    return frame_yaw_offset_candidates(log, config, pose)[0]


def fit_poses(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
              region_m: tuple[float, float, float, float], yaw_starts_rad: np.ndarray,
              max_candidates: int = 4,
              yaw_window_rad: tuple[float, float] | None = None) -> list[tuple[float, float, float, float]]:
    """Poses ``(cost, x_m, y_m, yaw_rad)`` that explain one range per ToF sensor, best first.

    A multi-start least-squares fit (each start heading in ``yaw_starts_rad`` free within +-20
    degrees, 3 x 3 start positions over ``region_m = (x_min, x_max, y_min, y_max)``) with a
    soft-L1 loss, so that a beam through a wall hole does not dominate; the distinct solutions
    whose robust cost is within about one extra 3 cm residual of the best are kept. ``yaw`` is
    the sensors' heading (``x[YAW] + x[FRAME_YAW]`` of the filter); ``yaw_window_rad = (lo, hi)``
    keeps every fit's heading inside that window.
    """
    from scipy.optimize import least_squares

    x0, x1, y0, y1 = region_m
    found: list[tuple[float, float, float, float]] = []
    for yaw in yaw_starts_rad:
        for x in np.linspace(x0, x1, 3):
            for y in np.linspace(y0, y1, 3):
                lo, hi = yaw - 0.35, yaw + 0.35
                if yaw_window_rad is not None:
                    lo, hi = max(lo, yaw_window_rad[0]), min(hi, yaw_window_rad[1])
                    yaw = min(max(yaw, lo + 1e-9), hi - 1e-9)
                fit = least_squares(lambda p: _range_residuals(config, walls, sensors, ranges, *p), [x, y, yaw],
                                    loss="soft_l1", f_scale=0.03, bounds=([x0, y0, lo], [x1, y1, hi]))
                c = _robust_cost(_range_residuals(config, walls, sensors, ranges, *fit.x))
                px, py, pyaw = fit.x
                found.append((c, float(px), float(py), math.atan2(math.sin(pyaw), math.cos(pyaw))))
    found.sort()
    best = found[0][0]
    distinct: list[tuple[float, float, float, float]] = []
    for c, px, py, pyaw in found:
        if c > best + 1.0:  # soft-L1 units: about one extra 3 cm residual
            break
        if all(math.hypot(px - q[1], py - q[2]) > 0.03 or abs(math.remainder(pyaw - q[3], 2 * math.pi)) > math.radians(2)
               for q in distinct):
            distinct.append((c, px, py, pyaw))
        if len(distinct) == max_candidates:
            break
    return distinct


def pose_cost(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
              x_m: float, y_m: float, yaw_rad: float) -> float:
    """Robust (soft-L1) cost of a pose against one range per ToF sensor, as :func:`fit_poses` scores it."""
    return _robust_cost(_range_residuals(config, walls, sensors, ranges, x_m, y_m, yaw_rad))


def blind_candidates(log: SensorLog, config: EstimatorConfig, max_candidates: int = 4) -> list[tuple[float, float, float]]:
    """Start poses that explain the first ToF readings, best first, within ``blind_region_m`` and the
    arena's free space (:meth:`arenaloc.arena.Arena.contains`, margin included).

    Three ranges and three unknowns: in a square arena more than one pose can fit the readings
    to a millimetre (the real task1_1 start has a second exact solution 17 degrees off).
    :func:`fit_poses` from headings every 10 degrees collects the distinct solutions whose robust
    cost is close to the best; the caller decides between them once the robot moves
    (:func:`arenaloc.estimator.batch.localize`).
    """
    walls = Arena.from_config(config.arena).walls
    sensors, ranges = _start_ranges(log, config)
    if len(sensors) < 2:
        raise ArenalocError(f"{log.source or log.name}: --init blind needs readings from at least two ToF sensors "
                            f"in the first {config.init.offset_window_s:g} s")
    fits = fit_poses(config, walls, sensors, ranges, tuple(config.init.blind_region_m),
                     np.radians(np.arange(-180.0, 180.0, 10.0)), max_candidates)
    # The search region is a box: in a polygon arena part of it may be wall, obstacle or outside.
    arena = Arena.from_config(config.arena)
    free = [(px, py, pyaw) for _, px, py, pyaw in fits if arena.contains(px, py, config.arena.margin_m)]
    if not free:
        raise ArenalocError(f"{log.source or log.name}: --init blind: every pose that fits the first ToF readings "
                            "lies outside the arena's free space (check init.blind_region_m)")
    return free


def blind_pose(log: SensorLog, config: EstimatorConfig) -> tuple[float, float, float]:
    """The best-fitting start pose from the first ToF readings alone (see :func:`blind_candidates`)."""
    return blind_candidates(log, config)[0]
