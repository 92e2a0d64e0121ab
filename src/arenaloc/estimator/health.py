"""Filter health: divergence episodes, and relocalization of a diverging filter, moving or still.

The detector itself runs inside the filter (:func:`arenaloc.estimator.kernels.watch_health`, and
the same logic in the reference filter), so a robot running the streaming
:class:`~arenaloc.estimator.filter.Estimator` sees it live: every change is a diagnostic row of
kind ``health`` (``diverging``, ``converged``, ``re-initialised``, ``relocalization ambiguous``;
``z`` is the moving mean NIS at that moment, or the number of hypotheses). See
:class:`arenaloc.config.HealthConfig` for the rule.

This module holds what is not in the hot loop: the global search that a relocalization runs
(:func:`relocalize`), and :func:`divergence_episodes`, which turns the health rows of a run into
intervals for reports and the command line.

Relocalization
--------------
A diverging filter's pose is not to be trusted, but its *relative* motion over the last half
second is: the heading change is the gyro's integral (good to a fraction of a degree) and the
displacement the velocity state's (a few centimetres per second of error at most), expressed in
the robot's own frame. So the ToF readings of the last ``health.relocalize_window_s`` seconds,
each taken at a pose the filter knows relative to the latest one, constrain the latest pose
``(X, Y, psi)`` as one rigid body: reading ``k``, at body-frame offset ``(b_k, dpsi_k)`` from
the latest pose, predicts ``h_k(X + R(psi) b_k, psi + dpsi_k)``. Moving, a window holds a dozen
readings from different poses and separates poses that one instant's three ranges cannot.

1. **Hypotheses.** The window's likelihood on a grid over the arena's free space and every
   heading (:data:`GRID_STEP_M`, :data:`GRID_YAW_STEP_DEG`; compiled), whose best
   distinct poses and the filter's own pose seed a robust least-squares fit of the whole window.
2. **Likelihood.** Each refined pose scores the window's log-likelihood under the ToF gate's
   outlier model, as the global start does (:data:`arenaloc.estimator.globalloc.OUTLIER_WEIGHT`);
   a reading's standard deviation is its sensor's ``noise_m`` and the relative motion's error
   (:data:`MOTION_ERROR_MPS` times its age). Poses more than
   :data:`arenaloc.estimator.globalloc.KEEP_LOG_LIKELIHOOD` below the best are dropped.
3. **Decision.** The best-fitting hypothesis is taken when the window is
   ``health.relocalize_min_odds`` times as probable under it as under the runner-up (or it is the
   only one), it explains most of the window (:data:`MIN_INLIER_FRACTION`) and the filter's own
   pose does not explain the window nearly as well; otherwise nothing changes and the result
   says why: ambiguous, with every hypothesis, and whether the runner-up is an image of the best
   under an arena symmetry (:func:`arenaloc.estimator.globalloc.arena_rotations`: a square looks
   the same every 90 degrees, so a pose and its images read the same ranges for ever; nothing the
   robot senses now tells them apart). The diverging filter's own pose is no evidence: a filter that
   lost its heading by more than 45 degrees in a square arena slides towards the nearest image,
   and a prior around it would pick that image with confidence.
4. **Memory breaks a symmetry.** What the filter knew *before* it diverged is evidence, though:
   the filter keeps its last trusted pose (x, y, heading: a pose taken at an accepted ToF reading
   while the detector was calm, trusted once ``gating.reacquire_after`` readings in a row after it
   were accepted too, so a pose taken just after a kidnap, before the readings disagree, never is;
   :data:`arenaloc.estimator.kernels.TRUSTED_FIELDS`) and integrates the relative motion since over
   its ToF readings (as the window does). A filter state corrupted by bad updates, or a kidnap of
   the belief, leaves that memory and the IMU intact; a robot physically carried away still has its
   rotation seen by the gyro. So the heading change since is the gyro's (well under a degree over a
   few seconds), and the heading it predicts now is good to the filter's heading error then plus
   that, while the images differ by 90 degrees. When the hypotheses within ``relocalize_min_odds``
   of the best are all images of each other, the one within :data:`TRUSTED_HEADING_DEG` of that
   prediction is taken (``by_memory``) if exactly one is, and the trusted pose is at most
   :data:`TRUSTED_SPAN_S` old; otherwise it stays ambiguous (the gyro's bias and a corrupted
   yaw-rate state grow without bound; after a longer span nothing vouches for the memory). The
   position the memory predicts is not used: it integrates the velocity state, which the bad
   updates after a kidnap do corrupt (tens of centimetres over 2 s on the task logs).

Taking a hypothesis moves the filter's belief as a rigid body onto it (position, heading, and
velocity and acceleration rotated with the heading). The covariance restarts honestly: position
and heading from the window fit's information (inlier readings, Gauss-Newton) plus a uniform
pose in the arena's bounding box with any heading (which bounds what the window leaves open),
widened by the relative motion's error over the window, which all its readings share,
velocity and acceleration rotated with their covariance widened by the start's
``init.velocity_std_mps`` and ``init.accel_std_mps2``, the other states as they were, all
uncorrelated with the pose.

A search is asked for while diverging, and also at once when ``gating.reacquire_after`` ToF
readings in a row were gated out (the re-acquisition burst: the quickest sign of being lost; on
none of the clean real logs or simulated runs does it fire), at most once per
``health.sustain_s`` either way. The search runs in Python: the reading that triggers it is
late by the search's time.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..arena import Arena
from ..config import EstimatorConfig
from . import kernels
from .globalloc import (KEEP_LOG_LIKELIHOOD, OUTLIER_WEIGHT, AmbiguityReason, Hypothesis,
                        arena_rotations, rotate_pose, same_pose)
from .common import wrap_angle
from .models import nearest_wall_range, wall_boxes
from .state import (AX, AY, CONVERGED, COVARIANCE_REPAIRED, DIVERGING, FRAME_YAW, HEALTH, N_FILTER, REINITIALISED, TOF,
                    VX, VY, X, Y, YAW)

#: Error of the filter's relative motion [m per second of age]: a velocity good to 5 cm/s.
MOTION_ERROR_MPS = 0.05
#: A position error shared by the window's readings turns into this much heading error over a beam this long [m].
SHARED_ERROR_RANGE_M = 1.0
#: The chosen pose must explain at least this fraction of the window within 3 sigma.
MIN_INLIER_FRACTION = 0.6
#: The last trusted pose breaks an arena symmetry only when it is at most this old [s] ...
TRUSTED_SPAN_S = 5.0
#: ... and only the image within this heading [deg] of what it and the gyro since predict.
TRUSTED_HEADING_DEG = 10.0
#: Readings in the window for a search (and from at least two sensors).
MIN_READINGS = 3
#: Range residual [m] of a beam that meets no wall (as the start search scores it).
NO_WALL_RESIDUAL_M = 10.0


class Outcome(str, enum.Enum):
    """What a relocalization did; the value is what ``--json`` prints."""

    RELOCALIZED = "relocalized"
    #: Several poses fit and none is ``relocalize_min_odds`` times as probable as the next.
    AMBIGUOUS = "ambiguous"
    #: The filter's own pose explains the window about as well as the best: nothing to correct.
    CURRENT_FITS = "current pose fits"
    #: No pose explains most of the window (readings of something else than the walls).
    NO_FIT = "no pose fits"
    TOO_FEW_READINGS = "too few readings"


@dataclass(frozen=True)
class Relocalization:
    """One relocalization attempt of a diverging filter (see the module docstring).

    Attributes
    ----------
    t_s : float
        Filter time of the reading that asked for it.
    outcome : Outcome
        What it did.
    hypotheses : tuple of Hypothesis
        The poses that explain the window (the sensors' heading, at ``t_s``), most probable
        first; ``log_likelihood`` relative to the best fit, ``symmetric_to_chosen`` when an
        arena symmetry maps the first onto it.
    reason : AmbiguityReason
        Why it is ambiguous (``NONE`` when not).
    readings : int
        ToF readings in the window.
    moved_m, turned_deg : float
        The correction applied to the filter's position and heading (NaN when none).
    position_std_m, yaw_std_deg : float
        Standard deviations the restarted covariance gives the position (largest axis) and heading.
    by_memory : bool
        Whether the chosen pose was one of several arena symmetry images, told apart by the last
        trusted pose and the relative motion since (see the module docstring).
    """

    t_s: float
    outcome: Outcome
    hypotheses: tuple[Hypothesis, ...] = ()
    reason: AmbiguityReason = AmbiguityReason.NONE
    readings: int = 0
    moved_m: float = math.nan
    turned_deg: float = math.nan
    position_std_m: float = math.nan
    yaw_std_deg: float = math.nan
    by_memory: bool = False

    @property
    def applied(self) -> bool:
        """Whether the filter's state was reset."""
        return self.outcome is Outcome.RELOCALIZED

    @property
    def ambiguous(self) -> bool:
        """Whether several poses fit and none clearly (the state was kept)."""
        return self.outcome is Outcome.AMBIGUOUS

    def to_dict(self, row_time_s: float | None = None) -> dict:
        """JSON form (``relocalizations`` of ``run --json``); ``row_time_s``: ``t_s`` on the log's row time."""
        return {"t_s": self.t_s if row_time_s is None else row_time_s, "outcome": self.outcome.value,
                "reason": self.reason.value, "readings": self.readings, "moved_m": self.moved_m,
                "turned_deg": self.turned_deg, "position_std_m": self.position_std_m, "yaw_std_deg": self.yaw_std_deg,
                "hypotheses": [h.to_dict() for h in self.hypotheses], "by_memory": self.by_memory}


@dataclass
class _Window:
    """The window's readings relative to its latest pose (the anchor)."""

    sensor: np.ndarray  # (K,) int
    z: np.ndarray  # (K,) corrected ranges [m]
    body: np.ndarray  # (K, 2) each reading's position in the anchor's frame [m]
    dpsi: np.ndarray  # (K,) its heading relative to the anchor's [rad]
    std_m: np.ndarray  # (K,)
    anchor: np.ndarray  # (3,) the filter's x, y and sensor heading now (at the latest reading)
    specs: list = field(default_factory=list)  # (angle [rad], lever x, lever y) per config sensor

    def residuals(self, walls: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """``z - h`` of every reading with the latest pose at ``pose = (x, y, heading)``."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        state = np.zeros(N_FILTER)
        H = np.empty(N_FILTER)
        r = np.empty(self.z.size)
        for k in range(self.z.size):
            bx, by = self.body[k]
            state[X], state[Y], state[YAW] = pose[0] + c * bx - s * by, pose[1] + s * bx + c * by, pose[2] + self.dpsi[k]
            angle, lx, ly = self.specs[self.sensor[k]]
            h, _ = kernels.tof_model(state, H, walls, angle, lx, ly, 0.0)
            r[k] = self.z[k] - h if math.isfinite(h) else NO_WALL_RESIDUAL_M
        return r

    def log_likelihood(self, walls: np.ndarray, pose: np.ndarray, span_m: float) -> float:
        """Of the window at ``pose`` under the outlier-mixture beam model (as :mod:`~arenaloc.estimator.globalloc`)."""
        r = self.residuals(walls, pose) / self.std_m
        inlier = (1.0 - OUTLIER_WEIGHT) * np.exp(-0.5 * r**2) / (math.sqrt(2 * math.pi) * self.std_m)
        return float(np.sum(np.log(inlier + OUTLIER_WEIGHT / span_m)))


def _relative_poses(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of each ring row relative to the last one: body-frame position (K, 2) and heading (K,).

    Integrates the rows' velocity in the sensors' frame and yaw rate by the trapezoid rule
    (midpoint heading), forward from the first row, then expresses every pose in the last row's frame.
    """
    k = rows.shape[0]
    p, phi = np.zeros((k, 2)), np.zeros(k)
    for i in range(k - 1):
        dt = rows[i + 1, 0] - rows[i, 0]
        rate = 0.5 * (rows[i, 5] + rows[i + 1, 5])
        mid = phi[i] + 0.5 * rate * dt
        v = 0.5 * (rows[i, 3:5] + rows[i + 1, 3:5])
        p[i + 1] = p[i] + dt * np.array([math.cos(mid) * v[0] - math.sin(mid) * v[1],
                                         math.sin(mid) * v[0] + math.cos(mid) * v[1]])
        phi[i + 1] = phi[i] + rate * dt
    c, s = math.cos(phi[-1]), math.sin(phi[-1])
    d = p - p[-1]
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]]), phi - phi[-1]


def _window(config: EstimatorConfig, x: np.ndarray, recent: np.ndarray, t_s: float) -> _Window | None:
    """The ring's readings of the last ``health.relocalize_window_s`` before ``t_s``, relative to the
    filter's pose ``x`` now, or None if too few."""
    ok = np.isfinite(recent[:, 0]) & (recent[:, 0] <= t_s) & (t_s - recent[:, 0] <= config.health.relocalize_window_s)
    rows = recent[ok]
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    sensor = rows[:, 1].astype(np.int64)
    if rows.shape[0] < MIN_READINGS or np.unique(sensor).size < 2:
        return None
    body, dpsi = _relative_poses(rows)
    noise = np.array([spec.noise_m for spec in config.tof.sensors])[sensor]
    specs = [(math.radians(spec.angle_deg), spec.lever_x_m, spec.lever_y_m) for spec in config.tof.sensors]
    anchor = np.array([x[X], x[Y], x[YAW] + x[FRAME_YAW]])
    return _Window(sensor, rows[:, 2].copy(), body, dpsi, np.hypot(noise, MOTION_ERROR_MPS * (t_s - rows[:, 0])),
                   anchor, specs)


@njit(cache=True)
def _grid_costs(walls, boxes, size, specs, sensor, z, body, dpsi, std, xs, ys, yaws, free, out):  # noqa: ANN001 - compiled
    """Negative log-likelihood (outlier mixture, as :meth:`_Window.log_likelihood`) of the window with
    the latest pose at every grid pose ``(xs[i], ys[j], yaws[k])`` into ``out`` (inf where not ``free``);
    ``boxes, size`` are the walls' :func:`~arenaloc.estimator.models.wall_boxes`."""
    span_density = OUTLIER_DENSITY
    for i in range(xs.size):
        for j in range(ys.size):
            if not free[i, j]:
                for k in range(yaws.size):
                    out[i, j, k] = np.inf
                continue
            for k in range(yaws.size):
                c, s = math.cos(yaws[k]), math.sin(yaws[k])
                total = 0.0
                for m in range(z.size):
                    heading = yaws[k] + dpsi[m]
                    ch, sh = math.cos(heading), math.sin(heading)
                    angle, lx, ly = specs[sensor[m], 0], specs[sensor[m], 1], specs[sensor[m], 2]
                    px = xs[i] + c * body[m, 0] - s * body[m, 1] + ch * lx - sh * ly
                    py = ys[j] + s * body[m, 0] + c * body[m, 1] + sh * lx + ch * ly
                    h = nearest_wall_range(walls, boxes, size, px, py, heading + angle)
                    r = (z[m] - h) / std[m] if math.isfinite(h) else 1e3
                    inlier = (1.0 - OUTLIER_WEIGHT) * math.exp(-0.5 * r * r) / (math.sqrt(2 * math.pi) * std[m])
                    total -= math.log(inlier + span_density)
                out[i, j, k] = total


#: Outlier density of the grid score [1/m]: OUTLIER_WEIGHT over the default profile's ToF span.
OUTLIER_DENSITY = OUTLIER_WEIGHT / 3.46
#: Grid of the global search: position step [m], heading step [deg], and the grid's own range
#: error (half a cell through a beam 1.5 m long), added to each reading's standard deviation [m].
GRID_STEP_M = 0.05
GRID_YAW_STEP_DEG = 5.0
GRID_STD_M = 0.05
#: Grid poses refined by the window fit: the best ones, at least a cell apart.
GRID_SEEDS = 24


def _seeds(config: EstimatorConfig, walls: np.ndarray, arena: Arena, w: _Window,
           region: tuple[float, float, float, float]) -> list[np.ndarray]:
    """Start poses for the window fit: the :data:`GRID_SEEDS` best distinct poses of a grid over the
    arena's free space and every heading (compiled), and the filter's own."""
    x0, x1, y0, y1 = region
    xs = np.arange(x0, x1 + 1e-9, GRID_STEP_M)
    ys = np.arange(y0, y1 + 1e-9, GRID_STEP_M)
    yaws = np.radians(np.arange(-180.0, 180.0, GRID_YAW_STEP_DEG))
    m = config.arena.margin_m
    # Every cell is scored (cheap); free space is checked for the candidates only (not cheap).
    free = np.ones((xs.size, ys.size), dtype=np.bool_)
    specs = np.array(w.specs, dtype=float).reshape(-1, 3)
    costs = np.empty((xs.size, ys.size, yaws.size))
    walls = np.ascontiguousarray(walls, dtype=float)
    boxes, size = wall_boxes(walls)
    _grid_costs(walls, boxes, size, specs, w.sensor, w.z, w.body, w.dpsi,
                np.hypot(w.std_m, GRID_STD_M), xs, ys, yaws, free, costs)
    seeds = [w.anchor.copy()]
    for flat in np.argsort(costs, axis=None):
        if not np.isfinite(costs.flat[flat]) or len(seeds) > GRID_SEEDS:
            break
        i, j, k = np.unravel_index(flat, costs.shape)
        pose = np.array([xs[i], ys[j], yaws[k]])
        if all(not same_pose(tuple(pose), tuple(q), 1.5 * GRID_STEP_M, math.radians(1.5 * GRID_YAW_STEP_DEG))
               for q in seeds[1:]) and arena.contains(float(pose[0]), float(pose[1]), m):
            seeds.append(pose)
    return seeds


def _fit(walls: np.ndarray, w: _Window, seed: np.ndarray, region: tuple[float, float, float, float]) -> np.ndarray:
    """The window's robust least-squares pose from ``seed`` (soft-L1 at 3 sigma)."""
    from scipy.optimize import least_squares

    x0, x1, y0, y1 = region
    start = np.array([min(max(seed[0], x0 + 1e-9), x1 - 1e-9), min(max(seed[1], y0 + 1e-9), y1 - 1e-9), seed[2]])
    fit = least_squares(lambda p: w.residuals(walls, p) / w.std_m, start, loss="soft_l1", f_scale=3.0,
                        bounds=([x0, y0, -np.inf], [x1, y1, np.inf]))
    return np.array([fit.x[0], fit.x[1], wrap_angle(float(fit.x[2]))])


def _information(walls: np.ndarray, w: _Window, pose: np.ndarray) -> np.ndarray:
    """Gauss-Newton information (3x3) of the window's inlier readings about the pose (central differences)."""
    r0 = w.residuals(walls, pose) / w.std_m
    inlier = np.abs(r0) <= 3.0
    J = np.empty((r0.size, 3))
    for i, step in enumerate((1e-4, 1e-4, 1e-5)):
        d = np.zeros(3)
        d[i] = step
        J[:, i] = -(w.residuals(walls, pose + d) - w.residuals(walls, pose - d)) / (2 * step) / w.std_m
    J = J[inlier]
    return J.T @ J


def remembered_pose(trusted: np.ndarray | None, t_s: float) -> tuple[float, float, float] | None:
    """The pose (x, y, sensor heading) at ``t_s`` that the last trusted pose and the relative motion
    since predict (``trusted`` as :data:`arenaloc.estimator.kernels.TRUSTED_FIELDS`), or None when
    there is none or it is older than :data:`TRUSTED_SPAN_S`."""
    if trusted is None or not math.isfinite(trusted[kernels.TRUSTED_T]):
        return None
    if t_s - trusted[kernels.TRUSTED_T] > TRUSTED_SPAN_S:
        return None
    heading = trusted[kernels.TRUSTED_HEADING]
    c, s = math.cos(heading), math.sin(heading)
    dx, dy = trusted[kernels.TRUSTED_DX], trusted[kernels.TRUSTED_DY]
    return (float(trusted[kernels.TRUSTED_X] + c * dx - s * dy), float(trusted[kernels.TRUSTED_Y] + s * dx + c * dy),
            float(wrap_angle(heading + trusted[kernels.TRUSTED_DPSI])))


def _remembered_image(contenders: list[np.ndarray], arena: Arena,
                      remembered: tuple[float, float, float] | None) -> int | None:
    """Index of the one contender the remembered pose agrees with, when all contenders are arena
    symmetry images of the first; None otherwise (see the module docstring)."""
    if remembered is None:
        return None
    images = [rotate_pose(tuple(contenders[0]), r) for r in arena_rotations(arena)]
    if not all(any(same_pose(tuple(p), q, 0.05, math.radians(5.0)) for q in images) for p in contenders[1:]):
        return None
    agree = [k for k, p in enumerate(contenders)
             if abs(wrap_angle(float(p[2]) - remembered[2])) <= math.radians(TRUSTED_HEADING_DEG)]
    return agree[0] if len(agree) == 1 else None


def relocalize(config: EstimatorConfig, walls: np.ndarray, x: np.ndarray, P: np.ndarray, recent: np.ndarray,
               t_s: float, trusted: np.ndarray | None = None) -> Relocalization:
    """Search the arena for the pose that explains the recent ToF readings; reset ``x``, ``P`` (in place) if clear.

    ``recent`` is the filter's ring of valid ToF readings (``recent_tof`` of
    :func:`arenaloc.estimator.kernels.memory_dtype`: time, sensor, corrected range, and the
    filter's x, y and sensor heading at it; unused rows NaN); ``t_s`` the time of the reading that
    asked. See the module docstring for the search and the decision.
    """
    w = _window(config, x, recent, t_s)
    if w is None:
        return Relocalization(t_s, Outcome.TOO_FEW_READINGS)
    arena = Arena(walls)
    m = config.arena.margin_m
    bx0, bx1, by0, by1 = arena.bounds
    region = (bx0 + m, bx1 - m, by0 + m, by1 - m)
    span = config.tof.max_range_m - config.tof.min_range_m
    found: list[tuple[np.ndarray, float]] = []
    for seed in _seeds(config, walls, arena, w, region):
        pose = _fit(walls, w, seed, region)
        if arena.contains(pose[0], pose[1], m) and not any(same_pose(tuple(pose), tuple(q)) for q, _ in found):
            found.append((pose, w.log_likelihood(walls, pose, span)))
    current = w.log_likelihood(walls, w.anchor, span)
    if not found:
        return Relocalization(t_s, Outcome.NO_FIT, readings=w.z.size)
    best_ll = max(ll for _, ll in found)
    kept = [(pose, ll) for pose, ll in found if ll >= best_ll - KEEP_LOG_LIKELIHOOD]
    kept.sort(key=lambda h: -h[1])
    close = [pose for pose, ll in kept if ll >= best_ll - math.log(config.health.relocalize_min_odds)]
    remembered = remembered_pose(trusted, t_s)
    pick = None
    if len(close) > 1 and remembered is not None:
        pick = _remembered_image(close, arena, remembered)
        if pick is not None:  # the remembered image first: it is the chosen one
            kept.insert(0, kept.pop(pick))
    chosen = kept[0][0]
    images = [rotate_pose(tuple(chosen), r) for r in arena_rotations(arena)]
    hypotheses = tuple(Hypothesis(float(p[0]), float(p[1]), float(p[2]), ll - best_ll,
                                  symmetric_to_chosen=k > 0 and any(same_pose(tuple(p), q, 0.05, math.radians(5.0))
                                                                    for q in images))
                       for k, (p, ll) in enumerate(kept))
    result = dict(hypotheses=hypotheses, readings=int(w.z.size))
    inliers = np.mean(np.abs(w.residuals(walls, chosen) / w.std_m) <= 3.0)
    if inliers < MIN_INLIER_FRACTION:
        return Relocalization(t_s, Outcome.NO_FIT, **result)
    if current >= best_ll - math.log(config.health.relocalize_min_odds):
        return Relocalization(t_s, Outcome.CURRENT_FITS, **result)
    if pick is None and len(kept) > 1 and kept[0][1] - kept[1][1] < math.log(config.health.relocalize_min_odds):
        reason = AmbiguityReason.ARENA_SYMMETRY if hypotheses[1].symmetric_to_chosen else AmbiguityReason.SCORES_CLOSE
        return Relocalization(t_s, Outcome.AMBIGUOUS, reason=reason, **result)
    moved, turned, pos_std, yaw_std = _restart(config, walls, arena, w, chosen, x, P)
    return Relocalization(t_s, Outcome.RELOCALIZED, moved_m=moved, turned_deg=turned, position_std_m=pos_std,
                          yaw_std_deg=yaw_std, by_memory=pick is not None, **result)


def _restart(config: EstimatorConfig, walls: np.ndarray, arena: Arena, w: _Window, pose: np.ndarray, x: np.ndarray,
             P: np.ndarray) -> tuple[float, float, float, float]:
    """Move the filter's belief rigidly so that its latest pose becomes ``pose``; restart the covariance
    (see the module docstring). Returns the position and heading moves and the new standard deviations."""
    turn = wrap_angle(float(pose[2] - w.anchor[2]))
    c, s = math.cos(turn), math.sin(turn)
    R = np.array([[c, -s], [s, c]])
    moved = float(np.hypot(pose[0] - x[X], pose[1] - x[Y]))
    x[X], x[Y] = pose[0], pose[1]
    x[YAW] += turn
    for a, b in ((VX, VY), (AX, AY)):
        x[[a, b]] = R @ x[[a, b]]
    # The pose block: the window fit's information, plus what is known without it (somewhere in the
    # arena, any heading), which bounds the directions the window leaves unconstrained.
    x0, x1, y0, y1 = arena.bounds
    known = np.diag([12.0 / (x1 - x0) ** 2, 12.0 / (y1 - y0) ** 2, 3.0 / math.pi**2])  # uniform variances
    pose_cov = np.linalg.inv(_information(walls, w, pose) + known)
    # The readings share the relative motion's error, which no number of them averages away: its
    # size over the window in position, and over a beam of SHARED_ERROR_RANGE_M in heading.
    shared_m = MOTION_ERROR_MPS * config.health.relocalize_window_s
    pose_cov += np.diag([shared_m**2, shared_m**2, (shared_m / SHARED_ERROR_RANGE_M) ** 2])
    kept = P.copy()
    P[:, :] = 0.0
    init = config.init
    for (a, b), std in (((VX, VY), init.velocity_std_mps), ((AX, AY), init.accel_std_mps2)):
        idx = np.ix_([a, b], [a, b])
        P[idx] = R @ kept[idx] @ R.T + std**2 * np.eye(2)
    rest = [i for i in range(N_FILTER) if i not in (X, Y, YAW, VX, VY, AX, AY)]
    P[np.ix_(rest, rest)] = kept[np.ix_(rest, rest)]
    # Heading in the filter is yaw + frame offset; the frame offset keeps its variance, so yaw takes the rest.
    frame_var = kept[FRAME_YAW, FRAME_YAW]
    P[np.ix_([X, Y], [X, Y])] = pose_cov[:2, :2]
    P[[X, Y], YAW] = P[YAW, [X, Y]] = pose_cov[:2, 2]
    P[YAW, YAW] = max(pose_cov[2, 2] - frame_var, pose_cov[2, 2] * 1e-3)
    P[np.ix_(rest, [YAW])] = 0.0
    P[np.ix_([YAW], rest)] = 0.0
    return (moved, math.degrees(turn), float(math.sqrt(np.linalg.eigvalsh(pose_cov[:2, :2]).max())),
            math.degrees(math.sqrt(pose_cov[2, 2])))


@dataclass(frozen=True)
class DivergenceEpisode:
    """One stretch of a run during which the filter was diverging.

    Attributes
    ----------
    start_s, end_s : float
        Times of the ``diverging`` event and of what ended it (``converged``,
        ``re-initialised`` or the end of the run).
    median_tof_nis : float
        Median NIS of the ToF readings in the episode that had a prediction (accepted, gated
        out or too oblique; unclipped): about 0.5 for a consistent filter.
    ended_by : str
        ``converged``, ``re-initialised`` or ``end of run``.
    """

    start_s: float
    end_s: float
    median_tof_nis: float
    ended_by: str


def divergence_episodes(diagnostics: dict[str, np.ndarray], row_time_s: np.ndarray | None = None,
                        end_s: float = math.nan) -> list[DivergenceEpisode]:
    """The divergence episodes in a run's diagnostics (see :class:`DivergenceEpisode`).

    ``row_time_s``: the diagnostics' times mapped to the log's row time (default: as they are);
    ``end_s``: the end of the run, for an episode still open at the end.
    """
    t = diagnostics["t_s"] if row_time_s is None else np.asarray(row_time_s)
    kind, reason = diagnostics["kind"], diagnostics["reason"]
    with np.errstate(invalid="ignore", divide="ignore"):
        nis = (diagnostics["z"] - diagnostics["h"]) ** 2 / diagnostics["S"]
    tof = (kind == TOF) & np.isfinite(nis)

    def median_nis(a: float, b: float) -> float:
        m = tof & (t >= a) & (t <= b)
        return float(np.median(nis[m])) if m.any() else math.nan

    out, start = [], None
    for i in np.flatnonzero(kind == HEALTH):
        if reason[i] == DIVERGING:
            start = float(t[i])
        elif start is not None and reason[i] in (CONVERGED, REINITIALISED):
            out.append(DivergenceEpisode(start, float(t[i]), median_nis(start, float(t[i])),
                                         "converged" if reason[i] == CONVERGED else "re-initialised"))
            start = None
    if start is not None:
        out.append(DivergenceEpisode(start, float(end_s), median_nis(start, float(end_s)), "end of run"))
    return out


def covariance_repairs(diagnostics: dict[str, np.ndarray]) -> int:
    """How many times a run had to repair its covariance (``covariance repaired`` health rows).

    The filter checks its covariance after every reading (see
    :func:`arenaloc.estimator.kernels.covariance_is_sound`); a repair means numerical trouble,
    and the reported uncertainty around it should not be trusted. None happens on the real logs.
    """
    return int(np.count_nonzero((diagnostics["kind"] == HEALTH) & (diagnostics["reason"] == COVARIANCE_REPAIRED)))
