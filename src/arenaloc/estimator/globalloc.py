"""Global localization: a start anywhere in the arena's free space, any heading.

``--init global`` knows nothing of the start but that the robot stands still in the arena for
the first ``init.offset_window_s`` seconds. The pose is found in three steps:

1. **A hypothesis bank.** A multi-start robust least-squares fit of one range per ToF sensor
   (:func:`arenaloc.estimator.init.fit_poses`, headings every 15 degrees (`YAW_SEED_STEP_DEG`), a 3 x 3 grid of start
   positions over the arena's bounding box) gives every pose that explains the start window's
   median ranges; poses outside the free space (:meth:`arenaloc.arena.Arena.contains`) are
   dropped. (The heading posterior of each, :func:`arenaloc.estimator.init.start_heading`, is
   its start covariance, as for a blind start.)
2. **A robust likelihood.** Each hypothesis is scored by the log-likelihood of the window's
   mean ranges under the ToF gate's outlier model: a reading is either the ray cast plus Gaussian
   noise (``noise_m / sqrt(n)`` for the mean of ``n`` readings) or, with the small probability
   :data:`OUTLIER_WEIGHT`, something else, which caps the cost of a reading at about the gate's
   (a reflection cannot rule out the true pose). Hypotheses whose log-likelihood is more than
   :data:`KEEP_LOG_LIKELIHOOD` below the best are dropped.
3. **Motion decides.** When several hypotheses remain, the filter is run from each over the first
   seconds of the log (:func:`arenaloc.estimator.batch.score_starts`, the scoring the blind start
   uses) and the one whose ToF innovations fit best is kept if it fits *clearly* best: its mean
   normalised innovation squared below :data:`CLEAR_RATIO` times the runner-up's. Otherwise the
   start is reported **ambiguous**, with every hypothesis, instead of a silent pick.

A square arena is symmetric under rotations by 90 degrees about its centre: a pose and its
rotated image read the same ranges now and for ever after (the ToF beams and the IMU cannot tell
them apart; only a magnetometer or a feature breaking the symmetry could). Such hypotheses
cannot be separated by motion; :func:`arena_rotations` finds the arena's rotation symmetries
and the result says which hypotheses are images of the chosen one
(:attr:`GlobalStart.reason` ``ARENA_SYMMETRY``). Mirror images are not symmetries of the
robot (a mirror swaps its left and right sensors), so motion does tell them apart.

The global start defines its own frame, as the blind start does: the filter starts with the
blind start's covariance (:func:`arenaloc.estimator.init.blind_start_covariance`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from ..arena import Arena
from ..config import EstimatorConfig
from ..errors import ArenalocError
from ..log import SensorLog
from .common import wrap_angle
from .init import _range_residuals, _start_window, fit_poses

#: Probability that a start-window range is not of the start pose's nearest wall (a reflection,
#: a person passing): the outlier part of the beam model.
OUTLIER_WEIGHT = 1e-3

#: Hypotheses more than this many nats of log-likelihood below the best are dropped (about a
#: 3-sigma discrepancy on one sensor's mean range).
KEEP_LOG_LIKELIHOOD = 4.5

#: Seconds of the log over which several hypotheses are run to choose between them.
GLOBAL_SCORE_S = 10.0

#: A hypothesis wins only when its mean ToF NIS is below this fraction of the runner-up's.
CLEAR_RATIO = 0.5

#: Heading seeds of the multi-start fit [deg]; each fit may move +-20 degrees from its seed.
YAW_SEED_STEP_DEG = 15.0

#: Hypotheses closer than these are one [m], [rad].
SAME_POSITION_M = 0.03
SAME_YAW_RAD = math.radians(2.0)


class AmbiguityReason(str, enum.Enum):
    """Why a global start could not pick one hypothesis; the value is what ``--json`` prints."""

    NONE = "none"
    #: The runner-up is a rotation of the chosen pose under which the arena maps onto itself.
    ARENA_SYMMETRY = "arena_symmetry"
    #: The runner-up is no symmetry image, but its innovations fit about as well.
    SCORES_CLOSE = "scores_close"


@dataclass(frozen=True)
class Hypothesis:
    """One start pose that explains the start window's ranges.

    Attributes
    ----------
    x_m, y_m, yaw_rad : float
        The pose (``yaw`` is the sensors' heading).
    log_likelihood : float
        Of the window's mean ranges under the outlier-mixture beam model, best 0 (nats relative to it).
    tof_nis : float
        Mean clipped ToF NIS of the filter run from it (:func:`arenaloc.estimator.batch.tof_consistency_of`);
        NaN when it was the only hypothesis and not run.
    symmetric_to_chosen : bool
        Whether it is an image of the chosen hypothesis under an arena rotation symmetry.
    """

    x_m: float
    y_m: float
    yaw_rad: float
    log_likelihood: float
    tof_nis: float = float("nan")
    symmetric_to_chosen: bool = False

    @property
    def pose(self) -> tuple[float, float, float]:
        """``(x_m, y_m, yaw_rad)``."""
        return (self.x_m, self.y_m, self.yaw_rad)

    def to_dict(self) -> dict:
        """JSON form: position in metres, heading in degrees."""
        return {"x_m": self.x_m, "y_m": self.y_m, "yaw_deg": math.degrees(self.yaw_rad),
                "log_likelihood": self.log_likelihood, "tof_nis": self.tof_nis,
                "symmetric_to_chosen": self.symmetric_to_chosen}


@dataclass(frozen=True)
class GlobalStart:
    """The outcome of a global start.

    Attributes
    ----------
    hypotheses : tuple of Hypothesis
        Every pose kept after the start window, the chosen one first.
    ambiguous : bool
        True when no hypothesis fits the first seconds clearly best; the estimate then starts
        from the first hypothesis but must not be trusted as *the* pose.
    reason : AmbiguityReason
        Why it is ambiguous (``NONE`` when not).
    """

    hypotheses: tuple[Hypothesis, ...]
    ambiguous: bool
    reason: AmbiguityReason = AmbiguityReason.NONE

    @property
    def pose(self) -> tuple[float, float, float]:
        """The chosen (or, when ambiguous, best-scoring) start pose."""
        return self.hypotheses[0].pose

    def to_dict(self) -> dict:
        """JSON form (``global_start`` of ``run --json``)."""
        return {"ambiguous": self.ambiguous, "reason": self.reason.value,
                "hypotheses": [h.to_dict() for h in self.hypotheses]}


def arena_rotations(arena: Arena, tol_m: float = 1e-3) -> list[tuple[float, float, float]]:
    """Rotations ``(cx_m, cy_m, angle_rad)`` by 90, 180 or 270 degrees about the bounding box's centre
    that map every wall segment onto one of the arena's (either direction), within ``tol_m``."""
    x0, x1, y0, y1 = arena.bounds
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    walls = arena.walls
    out = []
    for k in (1, 2, 3):
        a = k * math.pi / 2
        c, s = round(math.cos(a)), round(math.sin(a))
        ends = walls.reshape(-1, 2, 2) - (cx, cy)
        rot = np.stack([c * ends[..., 0] - s * ends[..., 1], s * ends[..., 0] + c * ends[..., 1]], axis=-1) + (cx, cy)
        rot = rot.reshape(-1, 4)
        flipped = rot[:, [2, 3, 0, 1]]
        if all(np.min(np.minimum(np.max(np.abs(walls - r), axis=1), np.max(np.abs(walls - f), axis=1))) <= tol_m
               for r, f in zip(rot, flipped)):
            out.append((cx, cy, a))
    return out


def rotate_pose(pose: tuple[float, float, float], rotation: tuple[float, float, float]) -> tuple[float, float, float]:
    """``pose`` rotated by ``rotation = (cx_m, cy_m, angle_rad)`` (see :func:`arena_rotations`)."""
    cx, cy, a = rotation
    dx, dy = pose[0] - cx, pose[1] - cy
    return (cx + math.cos(a) * dx - math.sin(a) * dy, cy + math.sin(a) * dx + math.cos(a) * dy,
            wrap_angle(pose[2] + a))


def same_pose(a: tuple[float, float, float], b: tuple[float, float, float],
              position_m: float = SAME_POSITION_M, yaw_rad: float = SAME_YAW_RAD) -> bool:
    """Whether two poses are within ``position_m`` and ``yaw_rad`` of each other."""
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= position_m and abs(wrap_angle(a[2] - b[2])) <= yaw_rad


def _window_log_likelihood(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], means: np.ndarray,
                           std_m: np.ndarray, pose: tuple[float, float, float]) -> float:
    """Log-likelihood of the window's mean ranges at ``pose``: Gaussian with probability
    ``1 - OUTLIER_WEIGHT``, else uniform over the sensor's range (the gate's outlier model)."""
    r = _range_residuals(config, walls, sensors, means, *pose)
    span = config.tof.max_range_m - config.tof.min_range_m
    inlier = (1.0 - OUTLIER_WEIGHT) * np.exp(-0.5 * (r / std_m) ** 2) / (math.sqrt(2 * math.pi) * std_m)
    return float(np.sum(np.log(inlier + OUTLIER_WEIGHT / span)))


def start_hypotheses(log: SensorLog, config: EstimatorConfig, max_hypotheses: int = 64) -> list[Hypothesis]:
    """Every start pose in the arena's free space that explains the start window, best first (steps 1 and 2
    of the module docstring)."""
    arena = Arena.from_config(config.arena)
    walls = arena.walls
    sensors, medians, means, counts = _start_window(log, config)
    if len(sensors) < 2:
        raise ArenalocError(f"{log.source or log.name}: --init global needs readings from at least two ToF sensors "
                            f"in the first {config.init.offset_window_s:g} s")
    m = config.arena.margin_m
    x0, x1, y0, y1 = arena.bounds
    region = (x0 + m, x1 - m, y0 + m, y1 - m)
    fits = fit_poses(config, walls, sensors, medians, region,
                     np.radians(np.arange(-180.0, 180.0, YAW_SEED_STEP_DEG)), max_hypotheses)
    std = np.array([config.tof.sensors[i].noise_m for i in sensors]) / np.sqrt(counts)
    found: list[Hypothesis] = []
    for _, px, py, pyaw in fits:
        pose = (px, py, pyaw)
        if not arena.contains(px, py, m) or any(same_pose(pose, q.pose) for q in found):
            continue
        found.append(Hypothesis(*pose, _window_log_likelihood(config, walls, sensors, means, std, pose)))
    if not found:
        raise ArenalocError(f"{log.source or log.name}: --init global: no pose in the arena's free space "
                            "explains the first ToF readings")
    best = max(h.log_likelihood for h in found)
    kept = [Hypothesis(h.x_m, h.y_m, h.yaw_rad, h.log_likelihood - best) for h in found
            if h.log_likelihood >= best - KEEP_LOG_LIKELIHOOD]
    return sorted(kept, key=lambda h: -h.log_likelihood)


def choose(hypotheses: list[Hypothesis], scores: list[float], arena: Arena) -> GlobalStart:
    """Step 3: order ``hypotheses`` by their filter runs' ``scores`` (mean ToF NIS, lower is better)
    and decide whether the best is clear (see :data:`CLEAR_RATIO`)."""
    order = np.argsort(scores, kind="stable")
    ranked = [Hypothesis(hypotheses[i].x_m, hypotheses[i].y_m, hypotheses[i].yaw_rad,
                         hypotheses[i].log_likelihood, float(scores[i])) for i in order]
    if len(ranked) == 1:
        return GlobalStart(tuple(ranked), False)
    rotations = arena_rotations(arena)
    chosen = ranked[0]
    # A rotation's image of a pose is a hypothesis within the fit's resolution (a few cm, degrees).
    images = [rotate_pose(chosen.pose, r) for r in rotations]
    ranked = [chosen] + [Hypothesis(h.x_m, h.y_m, h.yaw_rad, h.log_likelihood, h.tof_nis,
                                    any(same_pose(h.pose, p, 0.05, math.radians(5.0)) for p in images))
                         for h in ranked[1:]]
    runner_up = ranked[1]
    if runner_up.symmetric_to_chosen:
        return GlobalStart(tuple(ranked), True, AmbiguityReason.ARENA_SYMMETRY)
    if not chosen.tof_nis < CLEAR_RATIO * runner_up.tof_nis:
        return GlobalStart(tuple(ranked), True, AmbiguityReason.SCORES_CLOSE)
    return GlobalStart(tuple(ranked), False)


def global_start(log: SensorLog, config: EstimatorConfig, score_s: float = GLOBAL_SCORE_S) -> GlobalStart:
    """Find the start pose of ``log`` anywhere in the arena (see the module docstring)."""
    from .batch import score_starts

    hypotheses = start_hypotheses(log, config)
    if len(hypotheses) == 1:
        return GlobalStart((hypotheses[0],), False)
    scores = score_starts(log, config, [(h.pose, True, 0.0) for h in hypotheses], score_s)
    return choose(hypotheses, scores, Arena.from_config(config.arena))
