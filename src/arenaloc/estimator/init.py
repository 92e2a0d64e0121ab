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
from dataclasses import dataclass

import numpy as np

from ..arena import Arena, sensor_walls
from ..config import ArenaConfig, EstimatorConfig
from ..errors import ArenalocError
from ..log import SensorLog
from . import kernels
from .common import filter_times, initial_covariance, wrap_angle
from .rules import corrected_range
from .state import FRAME_YAW, N_FILTER, YAW


def pose_from_truth(log: SensorLog, arena: Arena | ArenaConfig | None = None) -> tuple[float, float, float]:
    """``(x_m, y_m, yaw_rad)`` of the first ground-truth row with valid position and quaternion that
    agrees with the rows after it (:meth:`~arenaloc.log.GroundTruth.start_row`); with ``arena``,
    an :class:`ArenalocError` if that position is outside the arena's walls (ground truth in
    millimetres, or in another frame, cannot start the filter)."""
    gt = log.ground_truth
    if gt is None:
        raise ArenalocError(f"{log.source or log.name}: --init gt needs ground truth, and the log has none")
    i = gt.start_row()
    if i is None:
        raise ArenalocError(f"{log.source or log.name}: ground truth has no valid row to start from")
    x, y, yaw = float(gt.position_m[i, 0]), float(gt.position_m[i, 1]), float(gt.yaw_rad()[i])
    if arena is not None:
        arena = arena if isinstance(arena, Arena) else Arena.from_config(arena)
        x0, x1, y0, y1 = arena.bounds
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise ArenalocError(f"{log.source or log.name}: ground truth starts at ({x:.6g}, {y:.6g}) m, outside the "
                                f"arena (x {x0:.3f} to {x1:.3f} m, y {y0:.3f} to {y1:.3f} m): is it in another unit "
                                "(millimetres?) or frame? --init blind or X,Y,YAW starts without it")
        if not arena.contains(x, y):
            # Inside the bounds yet not in free space: in an obstacle or a polygon arena's missing part.
            # The filter would be kept out of there, a confident start in the wrong place.
            raise ArenalocError(f"{log.source or log.name}: ground truth starts at ({x:.6g}, {y:.6g}) m, inside an "
                                "obstacle or outside the arena's outline: does the map (arena.outline, "
                                "arena.obstacles) match this log? --init blind or X,Y,YAW starts without it")
    return x, y, yaw


#: Readings of the start window farther than this many ``noise_m`` from their sensor's median
#: are not of the start pose (a reflection, a person walking by) and are left out of its mean.
INLIER_SIGMAS = 3.0


def start_window(log: SensorLog, config: EstimatorConfig) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray]:
    """ToF readings of the first ``offset_window_s`` seconds, per sensor with at least two.

    Returns the sensors, the median corrected range of each, the mean of its readings within
    :data:`INLIER_SIGMAS` ``noise_m`` of that median, and how many readings that mean is of.
    """
    sensors, medians, means, counts = [], [], [], []
    # The window is on the filter's clock, so that the same readings start the same search
    # whatever clock a log carries its rows on (a MAT log's row clock, a bag's or a live
    # recording's physical stamps).
    t0 = float(filter_times(log, config, log.t_s[:1])[0])
    for i, spec in enumerate(config.tof.sensors):
        stream = log.stream(spec.stream)
        if stream is None:
            continue
        t, v = stream.readings()
        t = filter_times(log, config, t)
        # The checks the filter applies to every ToF reading (range, status, signal strength).
        lim = config.tof.limits(spec)
        with np.errstate(invalid="ignore"):
            m = (t <= t0 + config.init.offset_window_s) & np.all(np.isfinite(v[:, [0, 3]]), axis=1)
            m &= (v[:, 0] >= lim.min_range_m) & (v[:, 0] <= lim.max_range_m)
            m &= np.isin(v[:, 3], lim.valid_status) & ~(v[:, 2] < lim.min_signal_kcps)
        if m.sum() >= 2:
            z = corrected_range(v[m, 0], spec.range_bias_m, spec.range_scale)
            median = float(np.median(z))
            inliers = z[np.abs(z - median) <= INLIER_SIGMAS * spec.noise_m]
            sensors.append(i)
            medians.append(median)
            means.append(float(np.mean(inliers)))
            counts.append(int(inliers.size))
    return sensors, np.array(medians), np.array(means), np.array(counts)


def _start_ranges(log: SensorLog, config: EstimatorConfig) -> tuple[list[int], np.ndarray]:
    """Median corrected range of each ToF sensor over the first ``offset_window_s`` seconds."""
    sensors, ranges, _, _ = start_window(log, config)
    return sensors, ranges


def range_residuals(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
                    x: float, y: float, yaw: float) -> np.ndarray:
    """Range residuals ``z - h`` of ``sensors``' ``ranges`` at pose ``(x, y, yaw)`` (see
    :func:`residuals_and_position_jacobian`)."""
    return residuals_and_position_jacobian(config, walls, sensors, ranges, x, y, yaw)[0]


def residuals_and_position_jacobian(config: EstimatorConfig, walls: np.ndarray, sensors: list[int],
                                    ranges: np.ndarray, x: float, y: float,
                                    yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Range residuals ``z - h`` at a pose and ``dh/d(x, y)`` (S, 2); a beam that hits no wall
    scores a 10 m residual and does not pull on the position. ``walls`` is (W, 4), or (S, W, 4)
    as each sensor sees them (:func:`arenaloc.arena.sensor_walls`)."""
    # The compiled ray cast: the start searches evaluate thousands of poses.
    r = np.empty(len(sensors))
    J = np.zeros((len(sensors), 2))
    state = np.zeros(N_FILTER)
    state[0], state[3], state[6] = x, y, yaw
    H = np.empty(N_FILTER)
    walls = np.ascontiguousarray(walls, dtype=float)
    for k, i in enumerate(sensors):
        spec = config.tof.sensors[i]
        seen = walls[i] if walls.ndim == 3 else walls
        h, _ = kernels.tof_model(state, H, seen, math.radians(spec.angle_deg), spec.lever_x_m, spec.lever_y_m, 0.0)
        if math.isfinite(h):
            r[k], J[k] = ranges[k] - h, (H[0], H[3])
        else:
            r[k] = 10.0
    return r, J


def _robust_cost(r: np.ndarray, scale_m: float = 0.03) -> float:
    """Sum of a soft-L1 loss: a reading through a wall hole does not dominate the fit."""
    return float(np.sum(2.0 * (np.sqrt(1.0 + (r / scale_m) ** 2) - 1.0)))


def frame_yaw_offset_candidates(log: SensorLog, config: EstimatorConfig, pose: tuple[float, float, float],
                                max_candidates: int = 3, *, arena: Arena | None = None) -> list[float]:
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

    arena = arena if arena is not None else Arena.from_config(config.arena)
    walls = sensor_walls(arena.walls, config.arena, config.tof.sensors)
    sensors, ranges = _start_ranges(log, config)
    if len(sensors) < 2:
        return [0.0]
    x, y, yaw = pose
    limit = math.radians(config.init.max_frame_offset_deg)
    step = math.radians(0.1)
    grid = np.arange(-limit, limit + 1e-12, step)

    def cost(d: float) -> float:
        return _robust_cost(range_residuals(config, walls, sensors, ranges, x, y, yaw + d))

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
                fit = least_squares(lambda p: range_residuals(config, walls, sensors, ranges, *p), [x, y, yaw],
                                    loss="soft_l1", f_scale=0.03, bounds=([x0, y0, lo], [x1, y1, hi]))
                c = _robust_cost(range_residuals(config, walls, sensors, ranges, *fit.x))
                px, py, pyaw = fit.x
                found.append((c, float(px), float(py), math.atan2(math.sin(pyaw), math.cos(pyaw))))
    found.sort()
    best = found[0][0]
    distinct: list[tuple[float, float, float, float]] = []
    for c, px, py, pyaw in found:
        if c > best + 1.0:  # soft-L1 units: about one extra 3 cm residual
            break
        if all(math.hypot(px - q[1], py - q[2]) > 0.03 or abs(wrap_angle(pyaw - q[3])) > math.radians(2)
               for q in distinct):
            distinct.append((c, px, py, pyaw))
        if len(distinct) == max_candidates:
            break
    return distinct


def pose_cost(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
              x_m: float, y_m: float, yaw_rad: float) -> float:
    """Robust (soft-L1) cost of a pose against one range per ToF sensor, as :func:`fit_poses` scores it."""
    return _robust_cost(range_residuals(config, walls, sensors, ranges, x_m, y_m, yaw_rad))


@dataclass(frozen=True)
class HeadingPosterior:
    """What a set of ranges taken at one pose says about the heading, position profiled out.

    Attributes
    ----------
    yaw_rad : float
        Posterior mean of the sensors' heading.
    std_rad : float
        Its posterior standard deviation.
    x_m, y_m : float
        The position that best fits the ranges at that heading.
    """

    yaw_rad: float
    std_rad: float
    x_m: float
    y_m: float


#: Step of the heading grid of :func:`heading_posterior` [rad] (the coursework's fine scan).
HEADING_STEP_RAD = math.radians(0.05)


def _fit_position(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
                  range_std_m: np.ndarray, p0: np.ndarray, yaw: float, max_steps: int = 8) -> tuple[np.ndarray, float]:
    """Weighted least-squares position at a fixed heading by Gauss-Newton, and its cost
    ``sum(((z - h) / sigma)^2)``. A range is linear in the position while its beam stays on one
    wall, so one or two steps converge."""
    p = np.array(p0, dtype=float)
    for _ in range(max_steps):
        r, J = residuals_and_position_jacobian(config, walls, sensors, ranges, p[0], p[1], yaw)
        rw, Jw = r / range_std_m, J / range_std_m[:, None]
        step, *_ = np.linalg.lstsq(Jw, rw, rcond=None)  # h = H p: the residual falls by H step
        if np.hypot(*step) < 1e-7:
            return p, float(np.sum(rw**2))
        p = p + step
    r, _ = residuals_and_position_jacobian(config, walls, sensors, ranges, p[0], p[1], yaw)
    return p, float(np.sum((r / range_std_m) ** 2))


def heading_posterior(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
                      range_std_m: np.ndarray, pose: tuple[float, float, float],
                      half_width_rad: float) -> HeadingPosterior:
    """Posterior of the heading given one range per ToF sensor, on a grid around ``pose``.

    For each heading ``psi`` on a :data:`HEADING_STEP_RAD` grid within ``half_width_rad`` of
    ``pose``'s, the position is fitted by least squares, and the profile cost
    ``c(psi) = sum_i ((z_i - h_i(x, y, psi)) / sigma_i)^2`` gives the likelihood
    ``exp(-c / 2)``; with a flat prior on the window its mean and standard deviation are the
    heading estimate and its uncertainty.

    This is the Fisher information of the fit made honest where the Jacobian is not: with beams
    square to the walls a range depends on the heading through ``1 / cos`` only, so its first
    derivative vanishes and the linearised (Cramer-Rao) standard deviation would be infinite,
    while the ranges do bound the heading, to about ``sqrt(2 sigma / width)`` (about 2 degrees for
    1 cm readings in a 2.4 m arena). An oblique start, where the derivative is large, gets the
    Cramer-Rao value (a few tenths of a degree). Two headings mirrored about the square one
    (which fit equally well) fall in one window; the mean lies between them and the standard
    deviation covers both.
    """
    x, y, yaw = pose
    offsets = np.arange(-half_width_rad, half_width_rad + 1e-12, HEADING_STEP_RAD)
    costs = np.empty(offsets.size)
    positions = np.empty((offsets.size, 2))
    centre = int(np.argmin(np.abs(offsets)))
    # Warm starts outward from the centre: the position moves little with the heading.
    for order in (range(centre, offsets.size), range(centre, -1, -1)):
        p = np.array([x, y])
        for k in order:
            p, costs[k] = _fit_position(config, walls, sensors, ranges, range_std_m, p, yaw + offsets[k])
            positions[k] = p
    w = np.exp(-0.5 * (costs - costs.min()))
    w /= w.sum()
    mean = float(np.sum(w * offsets))
    std = math.sqrt(float(np.sum(w * (offsets - mean) ** 2)))
    k = int(np.argmin(np.abs(offsets - mean)))
    return HeadingPosterior(wrap_angle(yaw + mean), std, float(positions[k, 0]), float(positions[k, 1]))


def start_heading(log: SensorLog, config: EstimatorConfig, pose: tuple[float, float, float], *,
                  arena: Arena | None = None) -> HeadingPosterior:
    """:func:`heading_posterior` of the start window's median ranges around a blind start pose.

    Every reading of the window counts: the robot is still, so the likelihood of a sensor's ``n``
    readings is that of their mean with standard deviation ``noise_m / sqrt(n)`` (readings far
    from the median left out, see :data:`INLIER_SIGMAS`). The window is
    ``+-init.blind_yaw_std_deg`` around ``pose``'s heading. ``arena``: ``config.arena``'s, when the caller has it.
    """
    arena = arena if arena is not None else Arena.from_config(config.arena)
    walls = sensor_walls(arena.walls, config.arena, config.tof.sensors)
    sensors, _, ranges, counts = start_window(log, config)
    if len(sensors) < 2:
        raise ArenalocError(f"{log.source or log.name}: --init blind needs readings from at least two ToF sensors "
                            f"in the first {config.init.offset_window_s:g} s")
    return ranges_heading(config, walls, sensors, ranges, pose, counts)


def mean_range_std_m(config: EstimatorConfig, sensors: list[int], counts: np.ndarray | None = None) -> np.ndarray:
    """Standard deviation of each of ``sensors``' mean range over ``counts[k]`` readings taken at one pose
    (default one each): ``noise_m / sqrt(count)``."""
    noise = np.array([config.tof.sensors[i].noise_m for i in sensors])
    return noise if counts is None else noise / np.sqrt(np.asarray(counts, dtype=float))


def start_position(log: SensorLog, config: EstimatorConfig, pose: tuple[float, float, float], *,
                   arena: Arena | None = None) -> tuple[float, float, float]:
    """``pose`` with its position refitted to the start window's ranges at ``pose``'s heading (the
    sensors' heading), by the weighted least squares :func:`start_heading` profiles the heading with;
    ``pose``'s position is where the fit starts. ``arena``: ``config.arena``'s, when the caller has it."""
    arena = arena if arena is not None else Arena.from_config(config.arena)
    walls = sensor_walls(arena.walls, config.arena, config.tof.sensors)
    sensors, _, ranges, counts = start_window(log, config)
    p, _ = _fit_position(config, walls, sensors, np.asarray(ranges, dtype=float),
                         mean_range_std_m(config, sensors, counts), np.array(pose[:2]), pose[2])
    return float(p[0]), float(p[1]), float(pose[2])


def ranges_heading(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
                   pose: tuple[float, float, float], counts: np.ndarray | None = None) -> HeadingPosterior:
    """:func:`heading_posterior` of ToF ranges taken at one pose, within ``+-init.blind_yaw_std_deg`` of
    ``pose``'s heading (the sensors' heading, ``x[YAW] + x[FRAME_YAW]``).

    ``ranges[k]`` is sensor ``sensors[k]``'s bias-corrected range, the mean of ``counts[k]``
    readings (default one each), so its standard deviation is ``noise_m / sqrt(counts[k])``. The
    start (:func:`start_heading`) and a re-initialisation after divergence
    (:func:`reinitialised_covariance`) use the same posterior: a re-found heading is as well known
    as a start's from the same readings. The window is local: it says how well the ranges fix the
    heading near ``pose``, not which of several distant poses that fit them is right (that is the
    pose search's choice).
    """
    return heading_posterior(config, walls, sensors, np.asarray(ranges, dtype=float),
                             mean_range_std_m(config, sensors, counts), pose,
                             math.radians(config.init.blind_yaw_std_deg))


#: Standard deviation of the blind start's heading in its own frame [rad]: that frame is defined
#: by the start heading, so this is zero but for keeping the covariance positive definite.
START_FRAME_YAW_STD_RAD = math.radians(0.01)


def blind_start_covariance(config: EstimatorConfig, heading_std_rad: float) -> np.ndarray:
    """Start covariance (10x10) of a blind start whose heading is known to ``heading_std_rad``.

    A blind start defines the estimate's frame by its start heading, as a motion-capture start
    defines it by the rigid body's: the heading then has (almost) no uncertainty in its own frame,
    and how well the start knew it, ``heading_std_rad``, is the uncertainty of the
    sensors' frame relative to it (``FRAME_YAW``). The filter then carries the heading by the
    gyro, and evidence from the ToF beams and the accelerometer about the sensors' heading moves
    the frame offset, not the heading, until the robot has turned enough for them to tell, just
    as with a known start. The other states start as :func:`initial_covariance` has them blind.
    """
    P = initial_covariance(config, blind=True)
    P[YAW, YAW] = START_FRAME_YAW_STD_RAD**2
    P[FRAME_YAW, FRAME_YAW] = heading_std_rad**2
    return P


def reinitialised_covariance(config: EstimatorConfig, heading: HeadingPosterior, frame_yaw_var_rad2: float) -> np.ndarray:
    """Covariance (10x10) of a filter re-initialised at a re-found pose whose sensors' heading is ``heading``.

    The ranges fix the sensors' heading ``psi = yaw + frame_yaw`` to ``heading.std_rad``
    (:func:`ranges_heading`); the frame offset keeps its variance ``frame_yaw_var_rad2`` (the
    estimate's frame stays the one the start defined) and the filter's heading is
    ``yaw = psi - frame_yaw``, so ``var(yaw) = std^2 + var(frame)`` and ``cov(yaw, frame) =
    -var(frame)``: their sum keeps the ranges' uncertainty. The other states restart as at a
    blind start (:func:`~arenaloc.estimator.common.initial_covariance`), replacing the fixed
    ``init.blind_yaw_std_deg`` heading of a re-initialisation without a posterior.
    """
    P = initial_covariance(config, blind=True)
    P[YAW, YAW] = heading.std_rad**2 + frame_yaw_var_rad2
    P[FRAME_YAW, FRAME_YAW] = frame_yaw_var_rad2
    P[YAW, FRAME_YAW] = P[FRAME_YAW, YAW] = -frame_yaw_var_rad2
    return P


def blind_candidates(log: SensorLog, config: EstimatorConfig, max_candidates: int = 4, *,
                     arena: Arena | None = None) -> list[tuple[float, float, float]]:
    """Start poses that explain the first ToF readings, best first, within ``blind_region_m`` and the
    arena's free space (:meth:`arenaloc.arena.Arena.contains`, margin included).

    Three ranges and three unknowns: in a square arena more than one pose can fit the readings
    to a millimetre (the real task1_1 start has a second exact solution 17 degrees off).
    :func:`fit_poses` from headings every 10 degrees collects the distinct solutions whose robust
    cost is close to the best; the caller decides between them once the robot moves
    (:func:`arenaloc.estimator.batch.localize`). Each is then moved to the mean of its
    :func:`start_heading` posterior (fits mirrored about a square heading become one start).
    """
    arena = arena if arena is not None else Arena.from_config(config.arena)
    walls = sensor_walls(arena.walls, config.arena, config.tof.sensors)
    sensors, ranges = _start_ranges(log, config)
    if len(sensors) < 2:
        raise ArenalocError(f"{log.source or log.name}: --init blind needs readings from at least two ToF sensors "
                            f"in the first {config.init.offset_window_s:g} s")
    fits = fit_poses(config, walls, sensors, ranges, tuple(config.init.blind_region_m),
                     np.radians(np.arange(-180.0, 180.0, 10.0)), max_candidates)
    # The search region is a box: in a polygon arena part of it may be wall, obstacle or outside.
    free = [(px, py, pyaw) for _, px, py, pyaw in fits if arena.contains(px, py, config.arena.margin_m)]
    if not free:
        raise ArenalocError(f"{log.source or log.name}: --init blind: every pose that fits the first ToF readings "
                            "lies outside the arena's free space (check init.blind_region_m)")
    out: list[tuple[float, float, float]] = []
    for px, py, pyaw in free:
        h = start_heading(log, config, (px, py, pyaw), arena=arena)
        if all(math.hypot(h.x_m - q[0], h.y_m - q[1]) > 0.03 or abs(wrap_angle(h.yaw_rad - q[2]))
               > math.radians(2) for q in out):
            out.append((h.x_m, h.y_m, h.yaw_rad))
    return out


def blind_pose(log: SensorLog, config: EstimatorConfig) -> tuple[float, float, float]:
    """The best-fitting start pose from the first ToF readings alone (see :func:`blind_candidates`)."""
    return blind_candidates(log, config)[0]
