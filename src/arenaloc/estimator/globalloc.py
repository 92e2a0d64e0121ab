"""Global localization: a start anywhere in the arena's free space, any heading.

``--init global`` knows nothing of the start but that the robot stands still in the arena for
the first ``init.offset_window_s`` seconds. The pose is found in three steps:

1. **A hypothesis bank.** Robust least-squares fits of one range per ToF sensor give every pose
   that explains the start window's median ranges: a multi-start fit
   (:func:`arenaloc.estimator.init.fit_poses`, headings every 15 degrees (`YAW_SEED_STEP_DEG`), a
   3 x 3 grid of start positions over the arena's bounding box) and, with three or more sensors,
   a fit from every seed of :func:`wall_assignment_seeds` (each heading on a 1 degree grid, each
   assignment of a wall to every beam, solved for the position in closed form), so that no exact
   solution is missed for want of a grid start in its basin. Poses outside the free space
   (:meth:`arenaloc.arena.Arena.contains`) are dropped. A fit on a **ridge** -- every beam on
   walls of one axis, so that the ranges say nothing about the position along the other
   (:func:`ridge_direction`) -- stands for the whole line: it becomes a family of hypotheses every
   :data:`RIDGE_STEP_M` along it (:func:`ridge_poses`, one :attr:`Hypothesis.ridge` index), kept
   apart rather than one point guessed on a flat valley.
2. **A robust likelihood.** Each hypothesis is scored by the log-likelihood of the window's
   mean ranges under the ToF gate's outlier model: a reading is either the ray cast plus Gaussian
   noise (``noise_m / sqrt(n)`` for the mean of ``n`` readings) or, with the small probability
   :data:`OUTLIER_WEIGHT`, something else, which caps the cost of a reading at about the gate's
   (a reflection cannot rule out the true pose). Hypotheses whose log-likelihood is more than
   :data:`KEEP_LOG_LIKELIHOOD` below the best are dropped.
3. **Motion decides.** The filter is run from each hypothesis over the first :data:`PRESCORE_S`
   seconds of the log (:func:`arenaloc.estimator.batch.global_start`, with
   :func:`~arenaloc.estimator.batch.scored_runs`, the scoring the blind start uses); those that fit
   clearly worse than the best are out, and the finalists, moved to their heading posterior's mean
   as blind candidates are, are run over :data:`GLOBAL_SCORE_S` and moved by that run as the blind
   start is (:func:`~arenaloc.estimator.batch.refined_blind_start`). The one whose ToF innovations
   fit best is kept if it fits *clearly* best: its mean normalised innovation squared below
   :data:`CLEAR_RATIO` times the runner-up's.
   Otherwise the start is reported **ambiguous**, with every hypothesis, instead of a silent pick.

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
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..arena import Arena
from ..config import EstimatorConfig
from ..errors import ArenalocError
from ..log import SensorLog
from .common import wrap_angle
from .init import (fit_poses, mean_range_std_m, pose_cost, range_residuals, residuals_and_position_jacobian,
                   start_window)

#: Probability that a start-window range is not of the start pose's nearest wall (a reflection,
#: a person passing): the outlier part of the beam model.
OUTLIER_WEIGHT = 1e-3

#: Hypotheses more than this many nats of log-likelihood below the best are dropped (about a
#: 3-sigma discrepancy on one sensor's mean range).
KEEP_LOG_LIKELIHOOD = 4.5

#: Seconds of the log over which several hypotheses are run to choose between them: as long as the
#: blind start's (:data:`arenaloc.estimator.batch.START_SCORE_S`). A hypothesis and its image under
#: a rotation that maps the outer walls (not the obstacles) onto themselves read the same ranges
#: until a beam meets an obstacle; 10 s left a fifth of the starts in an arena with one obstacle
#: ambiguous that the whole of a 60 s tour tells apart.
GLOBAL_SCORE_S = 120.0

#: Seconds of the log over which every hypothesis is run first, to put the clearly wrong ones out.
PRESCORE_S = 10.0

#: A hypothesis wins only when its mean ToF NIS is below this fraction of the runner-up's.
CLEAR_RATIO = 0.5

#: Heading seeds of the multi-start fit [deg]; each fit may move +-20 degrees from its seed.
YAW_SEED_STEP_DEG = 15.0

#: Hypotheses closer than these are one [m], [rad].
SAME_POSITION_M = 0.03
SAME_YAW_RAD = math.radians(2.0)

#: A fit lies on a ridge when the start window places it worse than this [m] along some direction
#: (one standard deviation, from the Fisher information of the window's mean ranges).
RIDGE_STD_M = 0.02

#: Step between the hypotheses sampled along a ridge [m]: every pose of the ridge is within half a
#: step of one (below the 5 cm at which a hypothesis counts as the truth, above
#: :data:`SAME_POSITION_M`, so that the samples stay apart).
RIDGE_STEP_M = 0.04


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
        NaN when it was not run.
    symmetric_to_chosen : bool
        Whether it is an image of the chosen hypothesis under an arena rotation symmetry.
    ridge : int or None
        Index of the ridge it samples (see :func:`ridge_direction`): hypotheses with one index are
        one family, poses every :data:`RIDGE_STEP_M` along a line on which the start window cannot
        place the robot. None for a pose the window fixes.
    heading_std_rad : float or None
        The heading's uncertainty once that run has moved the pose
        (:func:`arenaloc.estimator.batch.refined_blind_start`); None: its start window's.
    """

    x_m: float
    y_m: float
    yaw_rad: float
    log_likelihood: float
    tof_nis: float = float("nan")
    symmetric_to_chosen: bool = False
    ridge: int | None = None
    heading_std_rad: float | None = None

    @property
    def pose(self) -> tuple[float, float, float]:
        """``(x_m, y_m, yaw_rad)``."""
        return (self.x_m, self.y_m, self.yaw_rad)

    def to_dict(self) -> dict:
        """JSON form: position in metres, heading in degrees."""
        return {"x_m": self.x_m, "y_m": self.y_m, "yaw_deg": math.degrees(self.yaw_rad),
                "log_likelihood": self.log_likelihood, "tof_nis": self.tof_nis,
                "symmetric_to_chosen": self.symmetric_to_chosen, "ridge": self.ridge,
                "heading_std_deg": None if self.heading_std_rad is None else math.degrees(self.heading_std_rad)}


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

    @property
    def heading_std_rad(self) -> float | None:
        """The chosen pose's heading uncertainty (:attr:`Hypothesis.heading_std_rad`)."""
        return self.hypotheses[0].heading_std_rad

    def to_dict(self) -> dict:
        """JSON form (``global_start`` of ``run --json``)."""
        return {"ambiguous": self.ambiguous, "reason": self.reason.value,
                "hypotheses": [h.to_dict() for h in self.hypotheses]}


def arena_rotations(arena: Arena, tol_m: float = 1e-3) -> list[tuple[float, float, float]]:
    """Rotations ``(cx_m, cy_m, angle_rad)`` by 90, 180 or 270 degrees about the bounding box's centre
    that map every wall segment onto one of the arena's (either direction), within ``tol_m``."""
    from scipy.spatial import cKDTree

    x0, x1, y0, y1 = arena.bounds
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    walls = arena.walls
    # Each rotated wall's nearest wall in the largest coordinate difference (p = inf), as a tree:
    # wall against wall took 0.4 s per call on a 1000-sided outline, and relocalization asks each time.
    tree = cKDTree(walls)
    out = []
    for k in (1, 2, 3):
        a = k * math.pi / 2
        c, s = round(math.cos(a)), round(math.sin(a))
        ends = walls.reshape(-1, 2, 2) - (cx, cy)
        rot = np.stack([c * ends[..., 0] - s * ends[..., 1], s * ends[..., 0] + c * ends[..., 1]], axis=-1) + (cx, cy)
        rot = rot.reshape(-1, 4)
        flipped = rot[:, [2, 3, 0, 1]]
        near = np.minimum(tree.query(rot, p=np.inf)[0], tree.query(flipped, p=np.inf)[0])
        if np.all(near <= tol_m):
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
    r = range_residuals(config, walls, sensors, means, *pose)
    span = config.tof.max_range_m - config.tof.min_range_m
    inlier = (1.0 - OUTLIER_WEIGHT) * np.exp(-0.5 * (r / std_m) ** 2) / (math.sqrt(2 * math.pi) * std_m)
    return float(np.sum(np.log(inlier + OUTLIER_WEIGHT / span)))


def ridge_direction(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], std_m: np.ndarray,
                    pose: tuple[float, float, float]) -> np.ndarray | None:
    """Unit direction ``(dx, dy)`` along which the start window's ranges do not place the robot at
    ``pose``, or None when they place it to within :data:`RIDGE_STD_M` along every direction.

    A range is linear in the position while its beam stays on one wall: ``h = h0 + H p`` with
    ``H`` the position Jacobian (S, 2). The window's mean ranges, of standard deviations
    ``std_m``, carry the Fisher information ``F = H^T W H`` (``W = diag(std_m^-2)``) about the
    position; along the eigenvector of its smallest eigenvalue ``lambda`` the position is known to
    ``1 / sqrt(lambda)``. When every beam meets a wall of one axis, ``H`` has no component along
    the other axis, ``lambda`` is zero and the cost has a flat valley, a ridge, along that axis:
    a least-squares fit stops anywhere on it, so the ridge must be sampled, not fitted.
    """
    _, H = residuals_and_position_jacobian(config, walls, sensors, np.zeros(len(sensors)), *pose)
    Hw = H / std_m[:, None]
    eigenvalues, eigenvectors = np.linalg.eigh(Hw.T @ Hw)
    if eigenvalues[0] * RIDGE_STD_M**2 >= 1.0:
        return None
    return eigenvectors[:, 0]


def ridge_poses(config: EstimatorConfig, arena: Arena, sensors: list[int], means: np.ndarray, std_m: np.ndarray,
                pose: tuple[float, float, float], direction: np.ndarray,
                min_log_likelihood: float) -> list[tuple[tuple[float, float, float], float]]:
    """Poses every :data:`RIDGE_STEP_M` along the line through ``pose`` in ``direction`` (heading
    kept) that lie in the arena's free space and whose window log-likelihood is at least
    ``min_log_likelihood``, with that log-likelihood. The line is walked across the whole
    bounding box (less the margin), since a beam crossing an obstacle may interrupt a ridge."""
    x0, x1, y0, y1 = arena.bounds
    m = config.arena.margin_m
    # The stretch t_lo..t_hi of the line pose + t * direction inside the box.
    t_lo, t_hi = -math.inf, math.inf
    for p0, d, lo, hi in ((pose[0], direction[0], x0 + m, x1 - m), (pose[1], direction[1], y0 + m, y1 - m)):
        if abs(d) < 1e-12:
            if not lo <= p0 <= hi:
                return []
            continue
        ta, tb = sorted(((lo - p0) / d, (hi - p0) / d))
        t_lo, t_hi = max(t_lo, ta), min(t_hi, tb)
    out = []
    for k in range(math.ceil(t_lo / RIDGE_STEP_M - 1e-9), math.floor(t_hi / RIDGE_STEP_M + 1e-9) + 1):
        p = (pose[0] + k * RIDGE_STEP_M * float(direction[0]), pose[1] + k * RIDGE_STEP_M * float(direction[1]), pose[2])
        ll = _window_log_likelihood(config, arena.walls, sensors, means, std_m, p)
        if ll >= min_log_likelihood and arena.contains(p[0], p[1], m):
            out.append((p, ll))
    return out


#: Heading step of the wall-assignment seeds [rad]; each seed is then refined by least squares.
ASSIGNMENT_YAW_STEP_RAD = math.radians(1.0)

#: A wall assignment seeds a fit when its ranges' hit points miss their walls by at most this [m]
#: (RMS), which a heading ``ASSIGNMENT_YAW_STEP_RAD / 2`` off causes at 2 m.
ASSIGNMENT_TOLERANCE_M = 0.03
#: Most (heading, assignment) pairs :func:`wall_assignment_seeds` tries, about 0.3 us each: 15 s. There
#: are walls ** beams assignments at each of 360 headings: 3 beams on a 51-sided arena, 8 on the
#: square. A 100-sided outline (1e6 assignments) had asked for 8 GB at once and a 1000-sided one
#: was killed for memory after taking the machine's 23 GB.
MAX_ASSIGNMENT_TRIES = 5e7
#: Pairs tried at once (about 200 bytes each, with three beams).
ASSIGNMENT_BATCH = 1_000_000


def assignment_tries(n_walls: int, n_beams: int) -> float:
    """How many (heading, assignment) pairs :func:`wall_assignment_seeds` tries for ``n_walls`` walls and ``n_beams`` beams."""
    return float(len(np.arange(-math.pi, math.pi, ASSIGNMENT_YAW_STEP_RAD))) * float(n_walls) ** n_beams


def too_many_assignments(n_walls: int, n_beams: int) -> str | None:
    """Why :func:`wall_assignment_seeds` must not run for ``n_walls`` walls and ``n_beams`` beams (more than
    :data:`MAX_ASSIGNMENT_TRIES` tries: the count, the limit and the most walls it allows that many
    beams), or None when it may. The one test of the limit: :func:`start_hypotheses` asks before
    any work, to say so at once; the seeds themselves ask again for a caller that did not."""
    tries = assignment_tries(n_walls, n_beams)
    if tries <= MAX_ASSIGNMENT_TRIES:
        return None
    most = int((MAX_ASSIGNMENT_TRIES / assignment_tries(1, 0)) ** (1 / n_beams) + 1e-9)
    return (f"every assignment of the arena's {n_walls} walls to its {n_beams} beams at every heading "
            f"({tries:.3g} tries; at most {MAX_ASSIGNMENT_TRIES:.3g}, {most} walls for {n_beams} beams)")


def wall_assignment_seeds(config: EstimatorConfig, walls: np.ndarray, sensors: list[int],
                          ranges: np.ndarray) -> list[tuple[float, float, float]]:
    """Start poses for the fit found by trying every assignment of walls to beams at every heading.

    A beam of range ``r`` from the sensor at ``p + R(psi) l`` in direction ``u(psi + alpha)``
    meets wall ``j`` (unit normal ``n_j``, offset ``d_j = n_j . a_j``) when
    ``n_j . p = d_j - n_j . (R(psi) l + r u)``: for a given heading, linear in the position. Each
    heading on a :data:`ASSIGNMENT_YAW_STEP_RAD` grid and each assignment of a wall to every beam
    is solved by least squares; the solutions whose hit points lie on their wall segments, within
    :data:`ASSIGNMENT_TOLERANCE_M`, are the seeds (one per 5 cm / 3 degree cell). Every pose that
    explains the ranges has such a seed next to it, so the multi-start fit's luck with its start
    grid no longer decides what is found; an assignment whose walls are all parallel (a ridge)
    gives the point of least norm of its line, and :func:`ridge_poses` walks the line.
    Occlusion is not checked here: the fit's ray casts decide.
    """
    e = walls[:, 2:4] - walls[:, 0:2]
    length = np.hypot(e[:, 0], e[:, 1])
    n = np.stack([-e[:, 1], e[:, 0]], axis=1) / length[:, None]  # (W, 2)
    d = np.sum(n * walls[:, 0:2], axis=1)
    psi = np.arange(-math.pi, math.pi, ASSIGNMENT_YAW_STEP_RAD)  # (H,)
    c, s_ = np.cos(psi), np.sin(psi)
    offsets = []  # per beam, (H, 2): the hit point minus the position
    for k, i in enumerate(sensors):
        spec = config.tof.sensors[i]
        a = psi + math.radians(spec.angle_deg)
        offsets.append(np.stack([c * spec.lever_x_m - s_ * spec.lever_y_m + ranges[k] * np.cos(a),
                                 s_ * spec.lever_x_m + c * spec.lever_y_m + ranges[k] * np.sin(a)], axis=1))
    W, S = walls.shape[0], len(sensors)
    problem = too_many_assignments(W, S)
    if problem is not None:
        raise ValueError(f"wall_assignment_seeds would try {problem}")
    assignment = np.array(np.meshgrid(*[np.arange(W)] * S, indexing="ij")).reshape(S, -1).T  # (C, S)
    A = n[assignment]  # (C, S, 2)
    pinv = np.linalg.pinv(A)  # (C, 2, S): least squares, least norm when the walls are parallel
    off_all = np.stack(offsets, axis=1)  # (H, S, 2)
    seeds: dict[tuple[int, int, int], tuple[float, float, float]] = {}
    # A few headings at a time: memory stays at ASSIGNMENT_BATCH pairs whatever the arena; the
    # seeds come in the order of all headings at once (heading, then assignment).
    step = max(1, ASSIGNMENT_BATCH // assignment.shape[0])
    for h0 in range(0, psi.size, step):
        off = off_all[h0:h0 + step]  # (h, S, 2)
        b = d[assignment][None, :, :] - np.einsum("csk,hsk->hcs", A, off)  # (h, C, S)
        p = np.einsum("cks,hcs->hck", pinv, b)  # (h, C, 2)
        hit = p[:, :, None, :] + off[:, None, :, :]  # (h, C, S, 2)
        miss = np.einsum("csk,hcsk->hcs", A, hit) - d[assignment][None]  # off the wall's line
        along = (np.einsum("hcsk,csk->hcs", hit - walls[assignment][None, :, :, 0:2], e[assignment])
                 / length[assignment] ** 2)
        on_segment = np.all((along >= -0.01) & (along <= 1.01), axis=2)
        ok = on_segment & (np.sqrt(np.mean(miss**2, axis=2)) <= ASSIGNMENT_TOLERANCE_M)
        for h, k in zip(*np.nonzero(ok)):
            x, y, yaw = float(p[h, k, 0]), float(p[h, k, 1]), float(psi[h0 + h])
            seeds.setdefault((round(x / 0.05), round(y / 0.05), round(math.degrees(yaw) / 3.0)), (x, y, yaw))
    return list(seeds.values())


def _refine(config: EstimatorConfig, walls: np.ndarray, sensors: list[int], ranges: np.ndarray,
            region_m: tuple[float, float, float, float], seed: tuple[float, float, float]) -> tuple[float, float, float, float]:
    """``(cost, x_m, y_m, yaw_rad)`` of the robust least-squares fit from ``seed``, as :func:`fit_poses` fits."""
    from scipy.optimize import least_squares

    x0, x1, y0, y1 = region_m
    start = [min(max(seed[0], x0), x1), min(max(seed[1], y0), y1), seed[2]]
    fit = least_squares(lambda q: range_residuals(config, walls, sensors, ranges, *q), start, loss="soft_l1",
                        f_scale=0.03, bounds=([x0, y0, seed[2] - 0.35], [x1, y1, seed[2] + 0.35]))
    px, py, pyaw = fit.x
    return pose_cost(config, walls, sensors, ranges, px, py, pyaw), float(px), float(py), wrap_angle(float(pyaw))


def start_hypotheses(log: SensorLog, config: EstimatorConfig, max_hypotheses: int = 64, *,
                     arena: Arena | None = None) -> list[Hypothesis]:
    """Every start pose in the arena's free space that explains the start window, best first (steps 1 and 2
    of the module docstring).

    A fit on a ridge (:func:`ridge_direction`: all beams on walls of one axis, the position along
    the other unknown) stands for the whole ridge: it is replaced by poses every
    :data:`RIDGE_STEP_M` along it (:func:`ridge_poses`), one family sharing a
    :attr:`Hypothesis.ridge` index, so that the true start is among them wherever on the ridge it
    stands. ``max_hypotheses`` bounds the distinct fits; a ridge adds its samples beyond it. ``arena``:
    ``config.arena``'s, when the caller has built it.
    """
    arena = arena if arena is not None else Arena.from_config(config.arena)
    walls = arena.walls
    sensors, medians, means, counts = start_window(log, config)
    if len(sensors) < 2:
        raise ArenalocError(f"{log.source or log.name}: --init global needs readings from at least two ToF sensors "
                            f"in the first {config.init.offset_window_s:g} s")
    # Two beams try no assignments (the seeds need three); with more, refuse before any work: say so at once.
    problem = too_many_assignments(len(walls), len(sensors)) if len(sensors) >= 3 else None
    if problem is not None:
        raise ArenalocError(f"{log.source or log.name}: --init global tries {problem}: "
                            "simplify the arena or give the start (--init X,Y,YAW)")
    m = config.arena.margin_m
    x0, x1, y0, y1 = arena.bounds
    region = (x0 + m, x1 - m, y0 + m, y1 - m)
    fits = fit_poses(config, walls, sensors, medians, region,
                     np.radians(np.arange(-180.0, 180.0, YAW_SEED_STEP_DEG)), max_hypotheses)
    if len(sensors) >= 3:
        fits = sorted(fits + [_refine(config, walls, sensors, medians, region, seed)
                              for seed in wall_assignment_seeds(config, walls, sensors, medians)])
    std = mean_range_std_m(config, sensors, counts)
    points: list[Hypothesis] = []  # poses the window fixes
    ridge: list[Hypothesis] = []  # the samples of every ridge
    ridges = 0
    for _, px, py, pyaw in fits:
        pose = (px, py, pyaw)
        # A fit on a ridge already sampled is within half a step of one of its samples.
        if not arena.contains(px, py, m) or any(same_pose(pose, q.pose) for q in points + ridge):
            continue
        ll = _window_log_likelihood(config, walls, sensors, means, std, pose)
        direction = ridge_direction(config, walls, sensors, std, pose)
        if direction is None:
            points.append(Hypothesis(*pose, ll))
            continue
        samples = ridge_poses(config, arena, sensors, means, std, pose, direction, ll - KEEP_LOG_LIKELIHOOD)
        ridge.extend(Hypothesis(*p, q, ridge=ridges) for p, q in samples if not any(same_pose(p, h.pose) for h in ridge))
        ridges += 1
    if not points + ridge:
        raise ArenalocError(f"{log.source or log.name}: --init global: no pose in the arena's free space "
                            "explains the first ToF readings")
    best = max(h.log_likelihood for h in points + ridge)
    points, ridge = ([replace(h, log_likelihood=h.log_likelihood - best) for h in group
                      if h.log_likelihood >= best - KEEP_LOG_LIKELIHOOD] for group in (points, ridge))
    # A ridge's samples stay a step apart: a fit found earlier next to one of them (at a ridge's
    # end, where a beam reaches a corner) gives way to it rather than leave a wider gap.
    kept = ridge + [h for h in points if not any(same_pose(h.pose, q.pose) for q in ridge)]
    return sorted(kept, key=lambda h: -h.log_likelihood)


def choose(hypotheses: list[Hypothesis], scores: list[float], arena: Arena,
           eliminated: Sequence[tuple[Hypothesis, float]] = ()) -> GlobalStart:
    """Step 3: order ``hypotheses`` by their filter runs' ``scores`` (mean ToF NIS, lower is better)
    and decide whether the best is clear (see :data:`CLEAR_RATIO`). ``eliminated`` are hypotheses
    with the scores of a shorter run that already put them out of the running; they are reported
    after the others, ordered by those scores."""
    order = np.argsort(scores, kind="stable")
    ranked = [replace(hypotheses[i], tof_nis=float(scores[i]), symmetric_to_chosen=False) for i in order]
    ranked += [replace(h, tof_nis=float(c), symmetric_to_chosen=False)
               for h, c in sorted(eliminated, key=lambda e: e[1])]
    if len(ranked) == 1:
        return GlobalStart(tuple(ranked), False)
    rotations = arena_rotations(arena)
    chosen = ranked[0]
    # A rotation's image of a pose is a hypothesis within the fit's resolution (a few cm, degrees).
    images = [rotate_pose(chosen.pose, r) for r in rotations]
    ranked = [chosen] + [replace(h, symmetric_to_chosen=any(same_pose(h.pose, p, 0.05, math.radians(5.0))
                                                            for p in images))
                         for h in ranked[1:]]
    if len(hypotheses) == 1:
        return GlobalStart(tuple(ranked), False)
    runner_up = ranked[1]
    if runner_up.symmetric_to_chosen:
        return GlobalStart(tuple(ranked), True, AmbiguityReason.ARENA_SYMMETRY)
    if not chosen.tof_nis < CLEAR_RATIO * runner_up.tof_nis:
        return GlobalStart(tuple(ranked), True, AmbiguityReason.SCORES_CLOSE)
    return GlobalStart(tuple(ranked), False)
