"""How the robot translates while it turns: the filter's turning-speed prior, from ground truth.

A base that turns in place (mecanum or differential wheels) stands, or nearly, while its yaw rate
is high; its rangefinders then meet walls at steep incidence and tell the filter little about its
velocity. ``process.turning_speed_std_mps`` and ``process.turning_speed_tau_s`` give the filter
that knowledge as a prior (see :class:`arenaloc.config.ProcessNoise`): the velocity while turning
is a zero-mean process of that spread and correlation time. Both are measured here from the ground
truth's velocity (2 Hz low-pass, as the other motion figures: :func:`arenaloc.calibration.common.motion`)
over the rows where its yaw rate exceeds ``process.turning_min_rate_radps``:

* the spread is the RMS speed over those rows;
* the correlation time is the integral time scale of the velocity there, ``tau = integral of
  rho(lag)`` from 0 to the first lag where the normalised autocorrelation ``rho`` (of the world
  velocity vector, over pairs of rows that both turn) reaches zero, or :data:`MAX_LAG_S`.

Spin logs (a calibration turn on the spot, the ``rotation`` role) are left out by the caller: the
prior is about how the robot turns while it works, and a spin's speed (a few cm/s of wobble) would
make it far too tight for a robot that also turns while driving.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..log import SensorLog
from .common import GRID_DT_S, Estimate, Motion, join_sources, motion, truth

#: Fewest seconds of turning, over all logs, for a figure: below, the prior is not measured.
MIN_TURNING_S = 5.0
#: Longest lag of the autocorrelation integral [s], and its step [s].
MAX_LAG_S = 3.0
LAG_STEP_S = 0.05
#: Fewest seconds of turning row pairs at a lag for its autocorrelation to count.
MIN_PAIR_S = 1.0


@dataclass(frozen=True)
class TurningCalibration:
    """The turning-speed prior measured from ground truth: ``speed`` the RMS speed while turning
    [m/s], ``tau`` the velocity's correlation time there [s]."""

    speed: Estimate
    tau: Estimate

    def config_values(self) -> dict[str, float]:
        """The ``[process]`` keys it sets."""
        return {"turning_speed_std_mps": float(self.speed.value), "turning_speed_tau_s": float(self.tau.value)}

    def to_dict(self) -> dict:
        """JSON-ready figures with their uncertainty and source."""
        return {"speed_mps": self.speed.to_dict(), "tau_s": self.tau.to_dict()}


def _turning_motion(logs: list[SensorLog], min_rate_radps: float) -> list[tuple[str, Motion, np.ndarray]]:
    """Each log's ground-truth motion and its rows turning faster than ``min_rate_radps``."""
    out = []
    for log in logs:
        tr = truth(log)
        if tr is None or int(tr.valid.sum()) < 2:
            continue
        mo = motion(tr, cutoff_hz=2.0, rate_cutoff_hz=2.0)
        turning = np.abs(mo.yaw_rate) > min_rate_radps
        if turning.any():
            out.append((log.name, mo, turning))
    return out


def _correlation_time(parts: list[tuple[str, Motion, np.ndarray]]) -> tuple[float, float | None]:
    """Integral time scale [s] of the turning rows' velocity, pooled over ``parts``; and ``None``
    when the autocorrelation reached zero, else the lag [s] the integral stopped at (the longest
    with :data:`MIN_PAIR_S` of turning pairs, at most :data:`MAX_LAG_S`), where it is a lower bound."""
    step = int(round(LAG_STEP_S / GRID_DT_S))
    rho = [1.0]
    for k in range(step, int(round(MAX_LAG_S / GRID_DT_S)) + 1, step):
        cross = first = second = 0.0
        pairs = 0
        for _, mo, turning in parts:
            both = turning[:-k] & turning[k:]
            pairs += int(both.sum())
            cross += float(np.sum(mo.vx[:-k][both] * mo.vx[k:][both] + mo.vy[:-k][both] * mo.vy[k:][both]))
            first += float(np.sum(mo.vx[:-k][both] ** 2 + mo.vy[:-k][both] ** 2))
            second += float(np.sum(mo.vx[k:][both] ** 2 + mo.vy[k:][both] ** 2))
        if pairs * GRID_DT_S < MIN_PAIR_S or first <= 0.0 or second <= 0.0:
            break
        r = cross / math.sqrt(first * second)
        if r <= 0.0:
            # Up to the zero crossing, the segment's area counted to where it reaches zero.
            prev = rho[-1]
            return LAG_STEP_S * (sum(rho) - 0.5 * (rho[0] + prev)) + 0.5 * LAG_STEP_S * prev * prev / (prev - r), None
        rho.append(r)
    return LAG_STEP_S * (sum(rho) - 0.5 * (rho[0] + rho[-1])), (len(rho) - 1) * LAG_STEP_S


def turning_prior(logs: list[SensorLog], min_rate_radps: float) -> TurningCalibration | None:
    """The turning-speed prior of ``logs`` (pooled; see the module docstring); None when they turn
    faster than ``min_rate_radps`` for less than :data:`MIN_TURNING_S` in all.

    Uncertainties: the RMS speed's is that of ``n`` independent samples (``rms / sqrt(2 n)``, ``n``
    the turning time over twice the correlation time); the correlation time's is the jackknife over
    logs (left one out at a time), NaN from one log.
    """
    parts = _turning_motion(logs, min_rate_radps)
    if not parts:
        return None
    s2 = np.concatenate([mo.speed[turning] ** 2 for _, mo, turning in parts])
    seconds = s2.size * GRID_DT_S
    if seconds < MIN_TURNING_S:
        return None
    source = join_sources([name for name, _, _ in parts])
    tau, stopped_s = _correlation_time(parts)
    rms = math.sqrt(float(np.mean(s2)))
    n_eff = max(seconds / (2.0 * tau), 1.0)
    speed = Estimate(rms, rms / math.sqrt(2.0 * n_eff), int(round(n_eff)), source, unit="m/s",
                     method=f"RMS ground-truth speed over {seconds:.1f} s of turning faster than "
                            f"{min_rate_radps:g} rad/s (2 Hz low-pass), spin logs left out")
    if len(parts) > 1:
        drops = np.array([_correlation_time(parts[:i] + parts[i + 1:])[0] for i in range(len(parts))])
        tau_std = math.sqrt((len(parts) - 1) * float(np.mean((drops - drops.mean()) ** 2)))
    else:
        tau_std = math.nan
    tau_est = Estimate(tau, tau_std, len(parts), source, unit="s",
                       method="integral time scale of the ground-truth velocity while turning"
                              + ("" if stopped_s is None else f" (still correlated at {stopped_s:.2f} s, the longest lag "
                                                               "with enough turning: a lower bound)"))
    return TurningCalibration(speed, tau_est)
