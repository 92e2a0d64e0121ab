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

from ..config import EstimatorConfig
from .init import fit_poses, pose_cost
from .state import (AX, AY, CONVERGED, DIVERGING, FRAME_YAW, GYRO_BIAS, HEALTH, N_STATES, REINITIALISED, VX, VY, X,
                    Y, YAW, YAW_RATE)

#: A re-initialisation must fit the latest ranges this much better (soft-L1 units, about three
#: extra 3 cm residuals) than the current pose, or the filter keeps its pose.
MIN_COST_GAIN = 3.0
#: Readings older than this are not used to re-initialise [s].
MAX_RANGE_AGE_S = 1.0


def reinitialise(config: EstimatorConfig, walls: np.ndarray, x: np.ndarray, P: np.ndarray,
                 last_ranges: np.ndarray, t_s: float) -> bool:
    """Reset position and heading of a filter standing still from its latest ToF ranges (in place).

    ``last_ranges`` is (S, 2): the latest valid range [m, bias-corrected] of each ToF sensor and its
    time (NaN when none). With at least two sensors read within :data:`MAX_RANGE_AGE_S`, the pose
    is searched (:func:`arenaloc.estimator.init.fit_poses`) over the arena with headings within
    ``health.reinit_max_yaw_deg`` of the current one; among the poses that fit about equally well,
    the nearest to the current position wins. It is applied only when it fits the ranges clearly
    better than the current pose (:data:`MIN_COST_GAIN`): then position and heading take it,
    velocity, acceleration and yaw rate restart at zero (the robot is still), and their
    covariance restarts as at a blind start (``init.blind_*`` and the other ``init`` standard
    deviations), uncorrelated with the frame offset, whose estimate is kept; the gyro bias keeps
    its value and gets back its start uncertainty. Returns whether the state was reset.
    """
    fresh = np.isfinite(last_ranges[:, 0]) & (t_s - last_ranges[:, 1] <= MAX_RANGE_AGE_S)
    sensors = [int(i) for i in np.flatnonzero(fresh)]
    if len(sensors) < 2:
        return False
    ranges = last_ranges[sensors, 0]
    heading = float(x[YAW] + x[FRAME_YAW])
    m = config.arena.margin_m
    xs, ys = walls[:, [0, 2]], walls[:, [1, 3]]
    region = (float(xs.min()) + m, float(xs.max()) - m, float(ys.min()) + m, float(ys.max()) - m)
    half = math.radians(config.health.reinit_max_yaw_deg)
    starts = heading + np.arange(-half, half + 1e-9, math.radians(10.0))
    fits = [f for f in fit_poses(config, walls, sensors, ranges, region, starts, max_candidates=8)
            if abs(math.remainder(f[3] - heading, 2 * math.pi)) <= half]
    if not fits:
        return False
    current = pose_cost(config, walls, sensors, ranges, float(x[X]), float(x[Y]), heading)
    _, px, py, pyaw = min(fits, key=lambda f: math.hypot(f[1] - x[X], f[2] - x[Y]))
    if current - fits[0][0] < MIN_COST_GAIN:
        return False
    x[X], x[Y], x[YAW] = px, py, heading + math.remainder(pyaw - heading, 2 * math.pi) - x[FRAME_YAW]
    x[[VX, AX, VY, AY, YAW_RATE]] = 0.0
    init = config.init
    std = np.array([init.blind_position_std_m, init.velocity_std_mps, init.accel_std_mps2,
                    init.blind_position_std_m, init.velocity_std_mps, init.accel_std_mps2,
                    math.radians(init.blind_yaw_std_deg), init.yaw_rate_std_radps])
    P[:N_STATES, :] = 0.0
    P[:, :N_STATES] = 0.0
    P[np.arange(N_STATES), np.arange(N_STATES)] = std**2
    # A lost heading may have been blamed on the gyro: reopen the bias, which the robot standing
    # still re-learns within a second from the gyro against the zero-yaw-rate update.
    P[GYRO_BIAS, :] = 0.0
    P[:, GYRO_BIAS] = 0.0
    P[GYRO_BIAS, GYRO_BIAS] = init.gyro_bias_std_radps**2
    return True


@dataclass(frozen=True)
class DivergenceEpisode:
    """One stretch of a run during which the filter was diverging.

    Attributes
    ----------
    start_s, end_s : float
        Row times of the ``diverging`` event and of what ended it (``converged``,
        ``re-initialised`` or the end of the run).
    peak_mean_nis : float
        The largest moving mean ToF NIS recorded in the episode's health events.
    ended_by : str
        ``converged``, ``re-initialised`` or ``end of run``.
    """

    start_s: float
    end_s: float
    peak_mean_nis: float
    ended_by: str


def divergence_episodes(diagnostics: dict[str, np.ndarray], row_time_s: np.ndarray | None = None,
                        end_s: float = math.nan) -> list[DivergenceEpisode]:
    """The divergence episodes in a run's diagnostics (see :class:`DivergenceEpisode`).

    ``row_time_s``: the diagnostics' times mapped to the log's row time (default: as they are);
    ``end_s``: the end of the run, for an episode still open at the end.
    """
    m = diagnostics["kind"] == HEALTH
    t = diagnostics["t_s"][m] if row_time_s is None else np.asarray(row_time_s)[m]
    reason, mean = diagnostics["reason"][m], diagnostics["z"][m]
    out, start, peak = [], None, 0.0
    for ti, r, v in zip(t, reason, mean):
        if r == DIVERGING:
            start, peak = float(ti), float(v)
        elif start is not None and r in (CONVERGED, REINITIALISED):
            out.append(DivergenceEpisode(start, float(ti), max(peak, float(v)),
                                         "converged" if r == CONVERGED else "re-initialised"))
            start = None
    if start is not None:
        out.append(DivergenceEpisode(start, float(end_s), peak, "end of run"))
    return out
