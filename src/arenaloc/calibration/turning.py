"""How fast the robot translates while it turns: the spread of the filter's turning-speed prior.

A base that turns in place (mecanum or differential wheels) stands, or nearly, while its yaw rate
is high; its rangefinders then meet walls at steep incidence and tell the filter little about its
velocity. ``process.turning_speed_std_mps`` gives the filter that knowledge as a prior (see
:class:`arenaloc.config.ProcessNoise`): the velocity while turning is zero-mean with that spread.
Here it is measured from the ground truth: the RMS translational speed over the rows where the
ground truth's yaw rate exceeds ``process.turning_min_rate_radps``, both low-passed at 2 Hz as the
other motion figures are (:func:`arenaloc.calibration.common.motion`).

Spin logs (a calibration turn on the spot, the ``rotation`` role) are left out: the prior is about
how the robot turns while it works, and a spin's speed (a few cm/s of wobble) would make it far
too tight for a robot that also turns while driving.
"""

from __future__ import annotations

import math

import numpy as np

from ..log import SensorLog
from .common import GRID_DT_S, Estimate, join_sources, motion, truth

#: Fewest seconds of turning, over all logs, for a figure: below, the spread is not measured.
MIN_TURNING_S = 5.0
#: Seconds of turning per independent sample of the speed (its correlation time, about one
#: turn's length): the figure's uncertainty counts samples this long.
TURN_SAMPLE_S = 1.5


def turning_speed(logs: list[SensorLog], min_rate_radps: float) -> Estimate | None:
    """RMS ground-truth speed while the ground truth turns faster than ``min_rate_radps``, pooled
    over ``logs`` (their rows with ground truth); None when they turn for less than
    :data:`MIN_TURNING_S` in all."""
    squares: list[np.ndarray] = []
    used: list[str] = []
    for log in logs:
        tr = truth(log)
        if tr is None or int(tr.valid.sum()) < 2:
            continue
        mo = motion(tr, cutoff_hz=2.0, rate_cutoff_hz=2.0)
        turning = np.abs(mo.yaw_rate) > min_rate_radps
        if turning.any():
            squares.append(mo.speed[turning] ** 2)
            used.append(log.name)
    if not squares:
        return None
    s2 = np.concatenate(squares)
    seconds = s2.size * GRID_DT_S
    if seconds < MIN_TURNING_S:
        return None
    rms = math.sqrt(float(np.mean(s2)))
    # The RMS of n independent samples of a zero-mean Gaussian has a relative error 1/sqrt(2n).
    n_eff = max(seconds / TURN_SAMPLE_S, 1.0)
    return Estimate(rms, rms / math.sqrt(2.0 * n_eff), int(round(n_eff)), join_sources(used), unit="m/s",
                    method=f"RMS ground-truth speed over {seconds:.1f} s of turning faster than "
                           f"{min_rate_radps:g} rad/s (2 Hz low-pass), spin logs left out")
