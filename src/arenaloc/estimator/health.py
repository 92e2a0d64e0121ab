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

1. **Hypotheses.** Seeds from :func:`arenaloc.estimator.init.fit_poses` over the whole arena
   (the latest range of each sensor, headings every
   :data:`arenaloc.estimator.globalloc.YAW_SEED_STEP_DEG`), plus the filter's own pose; each is
   refined by a robust least-squares fit of the whole window.
2. **Likelihood.** Each refined pose scores the window's log-likelihood under the ToF gate's
   outlier model, as the global start does (:data:`arenaloc.estimator.globalloc.OUTLIER_WEIGHT`);
   a reading's standard deviation is its sensor's ``noise_m`` and the relative motion's error
   (:data:`MOTION_ERROR_MPS` times its age). Poses more than
   :data:`arenaloc.estimator.globalloc.KEEP_LOG_LIKELIHOOD` below the best are dropped.
3. **Kidnap prior.** Each is weighed by a Gaussian prior around the filter's pose, whose
   covariance is the filter's own widened by ``health.relocalize_position_std_m`` and
   ``relocalize_yaw_std_deg``: under an arena symmetry (:func:`arenaloc.estimator.globalloc.arena_rotations`)
   a pose and its images read the same ranges for ever, and only the prior tells them apart.
4. **Decision.** The most probable hypothesis is taken when it is ``relocalize_min_odds`` times
   as probable as the runner-up (or is the only one), fits most of the window
   (:data:`MIN_INLIER_FRACTION`) and fits it clearly better than the filter's own pose;
   otherwise nothing changes and the result says why (ambiguous, with every hypothesis, and
   whether the runner-up is a symmetry image).

Taking a hypothesis moves the filter's belief as a rigid body onto it (position, heading, and
velocity and acceleration rotated with the heading). The covariance restarts honestly: position
and heading from the window fit's information (inlier readings, Gauss-Newton) plus the prior's,
velocity and acceleration rotated with their covariance widened by the start's
``init.velocity_std_mps`` and ``init.accel_std_mps2``, the other states as they were, all
uncorrelated with the pose.

A search takes 0.3-1 s in Python: the reading that triggers it is that much late, at most once
per ``health.sustain_s`` while diverging.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from ..arena import Arena
from ..config import EstimatorConfig
from . import kernels
from .globalloc import (KEEP_LOG_LIKELIHOOD, OUTLIER_WEIGHT, YAW_SEED_STEP_DEG, AmbiguityReason, Hypothesis,
                        arena_rotations, rotate_pose, same_pose)
from .common import wrap_angle
from .init import fit_poses
from .state import (AX, AY, CONVERGED, COVARIANCE_REPAIRED, DIVERGING, FRAME_YAW, HEALTH, N_FILTER, REINITIALISED, TOF,
                    VX, VY, X, Y, YAW)

#: Error of the filter's relative motion [m per second of age]: a velocity good to 5 cm/s.
MOTION_ERROR_MPS = 0.05
#: The chosen pose must explain at least this fraction of the window within 3 sigma.
MIN_INLIER_FRACTION = 0.6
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
    log_prior : tuple of float
        Each hypothesis's log kidnap prior (nats, relative to the filter's own pose).
    reason : AmbiguityReason
        Why it is ambiguous (``NONE`` when not).
    readings : int
        ToF readings in the window.
    moved_m, turned_deg : float
        The correction applied to the filter's position and heading (NaN when none).
    position_std_m, yaw_std_deg : float
        Standard deviations the restarted covariance gives the position (largest axis) and heading.
    """

    t_s: float
    outcome: Outcome
    hypotheses: tuple[Hypothesis, ...] = ()
    log_prior: tuple[float, ...] = ()
    reason: AmbiguityReason = AmbiguityReason.NONE
    readings: int = 0
    moved_m: float = math.nan
    turned_deg: float = math.nan
    position_std_m: float = math.nan
    yaw_std_deg: float = math.nan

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
                "hypotheses": [dict(h.to_dict(), log_prior=lp) for h, lp in zip(self.hypotheses, self.log_prior)]}


@dataclass
class _Window:
    """The window's readings relative to its latest pose (the anchor)."""

    sensor: np.ndarray  # (K,) int
    z: np.ndarray  # (K,) corrected ranges [m]
    body: np.ndarray  # (K, 2) each reading's position in the anchor's frame [m]
    dpsi: np.ndarray  # (K,) its heading relative to the anchor's [rad]
    std_m: np.ndarray  # (K,)
    anchor: np.ndarray  # (3,) the filter's x, y, sensor heading at the latest reading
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


def _window(config: EstimatorConfig, recent: np.ndarray, t_s: float) -> _Window | None:
    """The ring's readings of the last ``health.relocalize_window_s`` before ``t_s``, or None if too few."""
    ok = np.isfinite(recent[:, 0]) & (recent[:, 0] <= t_s) & (t_s - recent[:, 0] <= config.health.relocalize_window_s)
    rows = recent[ok]
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    sensor = rows[:, 1].astype(np.int64)
    if rows.shape[0] < MIN_READINGS or np.unique(sensor).size < 2:
        return None
    anchor = rows[-1, 3:6].copy()
    c, s = math.cos(anchor[2]), math.sin(anchor[2])
    d = rows[:, 3:5] - anchor[:2]
    body = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    noise = np.array([spec.noise_m for spec in config.tof.sensors])[sensor]
    specs = [(math.radians(spec.angle_deg), spec.lever_x_m, spec.lever_y_m) for spec in config.tof.sensors]
    return _Window(sensor, rows[:, 2].copy(), body, rows[:, 5] - anchor[2],
                   np.hypot(noise, MOTION_ERROR_MPS * (t_s - rows[:, 0])), anchor, specs)


def _seeds(config: EstimatorConfig, walls: np.ndarray, w: _Window, region: tuple[float, float, float, float]) -> list[np.ndarray]:
    """Start poses for the window fit: every pose explaining each sensor's latest range, and the filter's own."""
    sensors = sorted(set(int(i) for i in w.sensor))
    latest = np.array([w.z[np.flatnonzero(w.sensor == i)[-1]] for i in sensors])
    fits = fit_poses(config, walls, sensors, latest, region, np.radians(np.arange(-180.0, 180.0, YAW_SEED_STEP_DEG)),
                     max_candidates=64)
    return [w.anchor.copy()] + [np.array([px, py, pyaw]) for _, px, py, pyaw in fits]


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


def _pose_jacobian() -> np.ndarray:
    """Rows picking position and the sensors' heading (``yaw + frame_yaw``) out of the filter state."""
    J = np.zeros((3, N_FILTER))
    J[0, X] = J[1, Y] = J[2, YAW] = J[2, FRAME_YAW] = 1.0
    return J


def _prior(config: EstimatorConfig, P: np.ndarray) -> np.ndarray:
    """Covariance (3x3) of the kidnap prior on ``(x, y, heading)``: the filter's, widened."""
    hc = config.health
    J = _pose_jacobian()
    spread = np.array([hc.relocalize_position_std_m, hc.relocalize_position_std_m,
                       math.radians(hc.relocalize_yaw_std_deg)])
    return J @ P @ J.T + np.diag(spread**2)


def relocalize(config: EstimatorConfig, walls: np.ndarray, x: np.ndarray, P: np.ndarray, recent: np.ndarray,
               t_s: float) -> Relocalization:
    """Search the arena for the pose that explains the recent ToF readings; reset ``x``, ``P`` (in place) if clear.

    ``recent`` is the filter's ring of valid ToF readings (``recent_tof`` of
    :func:`arenaloc.estimator.kernels.memory_dtype`: time, sensor, corrected range, and the
    filter's x, y and sensor heading at it; unused rows NaN); ``t_s`` the time of the reading that
    asked. See the module docstring for the search and the decision.
    """
    w = _window(config, recent, t_s)
    if w is None:
        return Relocalization(t_s, Outcome.TOO_FEW_READINGS)
    arena = Arena(walls)
    m = config.arena.margin_m
    bx0, bx1, by0, by1 = arena.bounds
    region = (bx0 + m, bx1 - m, by0 + m, by1 - m)
    span = config.tof.max_range_m - config.tof.min_range_m
    found: list[tuple[np.ndarray, float]] = []
    for seed in _seeds(config, walls, w, region):
        pose = _fit(walls, w, seed, region)
        if arena.contains(pose[0], pose[1], m) and not any(same_pose(tuple(pose), tuple(q)) for q, _ in found):
            found.append((pose, w.log_likelihood(walls, pose, span)))
    current = w.log_likelihood(walls, w.anchor, span)
    if not found:
        return Relocalization(t_s, Outcome.NO_FIT, readings=w.z.size)
    best_ll = max(ll for _, ll in found)
    kept = [(pose, ll) for pose, ll in found if ll >= best_ll - KEEP_LOG_LIKELIHOOD]
    prior_inv = np.linalg.inv(_prior(config, P))

    def log_prior(pose: np.ndarray) -> float:
        d = np.array([pose[0] - w.anchor[0], pose[1] - w.anchor[1], wrap_angle(float(pose[2] - w.anchor[2]))])
        return float(-0.5 * d @ prior_inv @ d)

    priors = [log_prior(pose) for pose, _ in kept]
    order = np.argsort([-(ll + lp) for (_, ll), lp in zip(kept, priors)], kind="stable")
    kept, priors = [kept[i] for i in order], [priors[i] for i in order]
    chosen = kept[0][0]
    images = [rotate_pose(tuple(chosen), r) for r in arena_rotations(arena)]
    hypotheses = tuple(Hypothesis(float(p[0]), float(p[1]), float(p[2]), ll - best_ll,
                                  symmetric_to_chosen=k > 0 and any(same_pose(tuple(p), q, 0.05, math.radians(5.0))
                                                                    for q in images))
                       for k, (p, ll) in enumerate(kept))
    result = dict(hypotheses=hypotheses, log_prior=tuple(priors), readings=int(w.z.size))
    inliers = np.mean(np.abs(w.residuals(walls, chosen) / w.std_m) <= 3.0)
    if inliers < MIN_INLIER_FRACTION:
        return Relocalization(t_s, Outcome.NO_FIT, **result)
    if current >= best_ll - KEEP_LOG_LIKELIHOOD:
        return Relocalization(t_s, Outcome.CURRENT_FITS, **result)
    if len(kept) > 1:
        odds = (kept[0][1] + priors[0]) - (kept[1][1] + priors[1])
        if odds < math.log(config.health.relocalize_min_odds):
            reason = AmbiguityReason.ARENA_SYMMETRY if hypotheses[1].symmetric_to_chosen else AmbiguityReason.SCORES_CLOSE
            return Relocalization(t_s, Outcome.AMBIGUOUS, reason=reason, **result)
    moved, turned, pos_std, yaw_std = _restart(config, walls, w, chosen, prior_inv, x, P)
    return Relocalization(t_s, Outcome.RELOCALIZED, moved_m=moved, turned_deg=turned, position_std_m=pos_std,
                          yaw_std_deg=yaw_std, **result)


def _restart(config: EstimatorConfig, walls: np.ndarray, w: _Window, pose: np.ndarray, prior_inv: np.ndarray,
             x: np.ndarray, P: np.ndarray) -> tuple[float, float, float, float]:
    """Move the filter's belief rigidly so that its latest pose becomes ``pose``; restart the covariance
    (see the module docstring). Returns the position and heading moves and the new standard deviations."""
    turn = wrap_angle(float(pose[2] - w.anchor[2]))
    c, s = math.cos(turn), math.sin(turn)
    R = np.array([[c, -s], [s, c]])
    old = np.array([x[X], x[Y]])
    new = pose[:2] + R @ (old - w.anchor[:2])
    x[X], x[Y] = new
    x[YAW] += turn
    for a, b in ((VX, VY), (AX, AY)):
        x[[a, b]] = R @ x[[a, b]]
    # The pose block: the window fit's information plus the prior's (Laplace).
    pose_cov = np.linalg.inv(_information(walls, w, pose) + prior_inv)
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
    return (float(np.hypot(*(new - old))), math.degrees(turn), float(math.sqrt(np.linalg.eigvalsh(pose_cov[:2, :2]).max())),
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
