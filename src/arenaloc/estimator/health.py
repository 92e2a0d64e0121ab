"""Filter health: divergence episodes, and re-initialisation from the ToF readings while still.

The detector itself runs inside the filter (:func:`arenaloc.estimator.kernels.watch_health`, and
the same logic in the reference filter), so a robot running the streaming
:class:`~arenaloc.estimator.filter.Estimator` sees it live: every change is a diagnostic row of
kind ``health`` (``diverging``, ``converged``, ``re-initialised``; ``z`` is the moving mean NIS at
that moment). See :class:`arenaloc.config.HealthConfig` for the rule.

This module holds what is not in the hot loop: the pose search that a re-initialisation runs
(:func:`reinitialise`), and :func:`divergence_episodes`, which turns the health rows of a run into
intervals for reports and the command line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..arena import Arena
from ..config import EstimatorConfig
from .common import initial_covariance
from .init import fit_poses, pose_cost
from .state import (AX, AY, CONVERGED, COVARIANCE_REPAIRED, DIVERGING, FRAME_YAW, HEALTH, REINITIALISED, TOF, VX, VY, X, Y, YAW,
                    YAW_RATE)

#: A re-initialisation must fit the latest ranges this much better (soft-L1 units, about three
#: extra 3 cm residuals) than the current pose, or the filter keeps its pose.
MIN_COST_GAIN = 3.0
#: Readings older than this are not used to re-initialise [s].
MAX_RANGE_AGE_S = 1.0


def reinitialise(config: EstimatorConfig, walls: np.ndarray, x: np.ndarray, P: np.ndarray,
                 last_ranges: np.ndarray, t_s: float, still_since_s: float) -> bool:
    """Reset position and heading of a filter standing still from its latest ToF ranges (in place).

    ``last_ranges`` is (S, 2): the latest valid range [m, bias-corrected] of each ToF sensor and its
    time (NaN when none); ``t_s`` the time of the reading that asked, ``still_since_s`` when the
    robot last moved (ranges from before that are not of this pose). With at least two sensors
    read since then and within :data:`MAX_RANGE_AGE_S`, the pose
    is searched (:func:`arenaloc.estimator.init.fit_poses`) over the arena (poses in its free space,
    :meth:`Arena.contains`) with headings within
    ``health.reinit_max_yaw_deg`` of the current one; among the poses that fit about equally well,
    the nearest to the current position wins. It is applied only when it fits the ranges clearly
    better than the current pose (:data:`MIN_COST_GAIN`): then position and heading take it,
    velocity, acceleration and yaw rate restart at zero (the robot is still), and their
    covariance restarts as at a blind start (``init.blind_*`` and the other ``init`` standard
    deviations), uncorrelated with the frame offset, whose estimate is kept; the gyro bias keeps
    its value and gets back its start uncertainty. Returns whether the state was reset.

    The search (about 90 least-squares fits) takes 0.3-0.5 s in Python: the reading that triggers
    it is that much late, once per divergence episode at most every ``health.sustain_s``.
    """
    t_read = last_ranges[:, 1]
    fresh = np.isfinite(last_ranges[:, 0]) & (t_read >= still_since_s) & (t_s - t_read <= MAX_RANGE_AGE_S)
    sensors = [int(i) for i in np.flatnonzero(fresh)]
    if len(sensors) < 2:
        return False
    ranges = last_ranges[sensors, 0]
    heading = float(x[YAW] + x[FRAME_YAW])
    m = config.arena.margin_m
    arena = Arena(walls)
    x0, x1, y0, y1 = arena.bounds
    half = math.radians(config.health.reinit_max_yaw_deg)
    starts = heading + np.arange(-half, half + 1e-9, math.radians(10.0))
    fits = fit_poses(config, walls, sensors, ranges, (x0 + m, x1 - m, y0 + m, y1 - m), starts, max_candidates=8,
                     yaw_window_rad=(heading - half, heading + half))
    # The search covers the bounding box; a polygon arena's free space is less (an L, obstacles).
    fits = [f for f in fits if arena.contains(f[1], f[2], m)]
    if not fits:
        return False
    current = pose_cost(config, walls, sensors, ranges, float(x[X]), float(x[Y]), heading)
    cost, px, py, pyaw = min(fits, key=lambda f: math.hypot(f[1] - x[X], f[2] - x[Y]))
    if current - cost < MIN_COST_GAIN:
        return False
    x[X], x[Y], x[YAW] = px, py, heading + math.remainder(pyaw - heading, 2 * math.pi) - x[FRAME_YAW]
    x[[VX, AX, VY, AY, YAW_RATE]] = 0.0
    # Restart as at a blind start, except the frame offset (kept, decorrelated). The gyro bias
    # keeps its value but its start uncertainty: a lost heading may have been blamed on the gyro,
    # and the robot standing still re-learns the bias within a second.
    frame_var = P[FRAME_YAW, FRAME_YAW]
    P[:, :] = initial_covariance(config, blind=True)  # diagonal
    P[FRAME_YAW, FRAME_YAW] = frame_var
    return True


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
