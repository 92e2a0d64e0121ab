"""Consistency flags: runs and sensors whose NEES or NIS are far outside their chi-square bounds.

A consistent filter's NEES of (x, y, yaw) against ground truth is chi-square distributed with
3 degrees of freedom at each row, so its mean over rows is 3 however correlated the rows are;
the NIS of each accepted scalar update is chi-square with 1 degree of freedom, mean 1. The
rule, from those bounds:

* **position** is flagged when the NEES mean exceeds the 99.9% point of chi-square(3),
  :data:`CHI2_999_3DOF` = 16.27: the average row is beyond what a consistent filter reaches
  once in a thousand rows. The yaw error is taken about the start's frame (the heading offset
  at the start, which the covariance leaves out by design: a blind or global start's heading
  error, a fixed offset of the motion-capture body), so that a blind start is judged on what its
  covariance claims. The clean real task logs show NEES means of 1.9 to 3.7 (not
  flagged); ``calib1_rotate`` with ``--init gt`` shows 329 (flagged).
* a **sensor** is flagged when the NIS mean of its accepted updates exceeds the 99.9% point of
  chi-square(1), :data:`CHI2_999_1DOF` = 10.83: its readings disagree with the filter's
  prediction far more than its noise model says (the gyro on ``task2_1``: 12.1).

What the evidence points at (:class:`Cause`) for a position flag: if the ToF sensors are
flagged too, the filter disagrees with its own sensors: *model mismatch*. If they are not, the
estimate agrees with its sensors and only ground truth disagrees: when the estimate is the true
path turned by more than 45 deg (within a quarter of the error), *arena symmetry* (a global
start in a square arena found a rotated image); when removing ground-truth
glitch rows halves the RMSE, *ground truth*; when the error is mostly a constant shift (its mean
longer than its spread), *frame offset* between the ground truth's frame and the arena map;
otherwise *ground truth* again (the truth varies from the estimate where the sensors do not).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from .metrics import Evaluation, SensorStats

#: 99.9% point of chi-square with 3 degrees of freedom (scipy.stats.chi2.ppf(0.999, 3)).
CHI2_999_3DOF = 16.266236196238129
#: 99.9% point of chi-square with 1 degree of freedom (scipy.stats.chi2.ppf(0.999, 1)).
CHI2_999_1DOF = 10.827566170662733


#: A path that matches ground truth once turned by more than this [deg] is an image under the
#: arena's symmetry, not a frame offset (motion-capture frames are set up within a few degrees).
SYMMETRY_MIN_TURN_DEG = 45.0
#: ... when the true path spreads this far from its centroid (RMS) [m]: a turn of a robot that
#: spins in place (calib1_rotate: a few cm) shows nothing.
SYMMETRY_MIN_PATH_M = 0.25


class Cause(str, enum.Enum):
    """What an inconsistency points at (the value is how reports name it)."""

    FRAME_OFFSET = "frame offset"
    SYMMETRY = "arena symmetry"
    MODEL_MISMATCH = "model mismatch"
    GROUND_TRUTH = "ground truth"


@dataclass(frozen=True)
class ConsistencyFlag:
    """One figure far outside its bound, and what it points at.

    Attributes
    ----------
    subject : str
        ``position`` (NEES against ground truth) or a sensor name (``gyro``, ``tof1``, ...).
    figure : str
        ``NEES mean`` or ``NIS mean``.
    value, bound : float
        The figure and the bound it exceeds.
    cause : Cause
        What the evidence points at.
    evidence : str
        One sentence saying why.
    """

    subject: str
    figure: str
    value: float
    bound: float
    cause: Cause
    evidence: str

    def to_dict(self) -> dict:
        """Plain JSON-ready dict (``cause`` as its name in reports)."""
        return {"subject": self.subject, "figure": self.figure, "value": self.value, "bound": self.bound,
                "cause": self.cause.value, "evidence": self.evidence}

    def line(self) -> str:
        """One line for a terminal or a page."""
        return (f"{self.subject}: {self.figure} {self.value:.3g} above its bound {self.bound:.2f}: "
                f"{self.cause.value} ({self.evidence})")


def sensor_flags(sensors: list[SensorStats]) -> list[ConsistencyFlag]:
    """Sensors whose NIS mean exceeds :data:`CHI2_999_1DOF`."""
    out = []
    for s in sensors:
        if math.isfinite(s.nis_mean) and s.nis_mean > CHI2_999_1DOF:
            out.append(ConsistencyFlag(
                s.sensor, "NIS mean", float(s.nis_mean), CHI2_999_1DOF, Cause.MODEL_MISMATCH,
                f"its readings differ from the prediction {s.nis_mean:.1f} times more than its noise model allows "
                "on average: the noise is set too low for this log or the model misses an effect (bias drift, "
                "scale, timing)"))
    return out


def position_flag(evaluation: Evaluation) -> ConsistencyFlag | None:
    """The position flag of a run against ground truth, if its NEES mean exceeds :data:`CHI2_999_3DOF`.

    The NEES judged is the one in the start's frame (``nees_start_frame_mean``: the yaw error
    about the offset between the estimate's heading frame and the truth's, which no sensor sees
    and the covariance leaves out by design); a run without it is judged on ``nees_mean``.
    """
    nees = evaluation.nees_start_frame_mean
    if not math.isfinite(nees):
        nees = evaluation.nees_mean
    if not (math.isfinite(nees) and nees > CHI2_999_3DOF):
        return None
    tofs = {s.sensor for s in evaluation.sensors if s.kind == "tof"}
    tof_off = [f.subject for f in sensor_flags(evaluation.sensors) if f.subject in tofs]
    rmse = evaluation.accuracy.position_rmse_m
    mean = math.hypot(*evaluation.position_error_mean_m)
    spread = math.hypot(*evaluation.position_error_std_m)
    if tof_off:
        cause, why = Cause.MODEL_MISMATCH, (f"the estimate disagrees with its range sensors too ({', '.join(tof_off)} "
                                            "NIS out of bounds): the filter's models do not fit this log")
    elif (math.isfinite(evaluation.rigid_residual_m) and abs(evaluation.rigid_turn_deg) > SYMMETRY_MIN_TURN_DEG
          and evaluation.rigid_residual_m < 0.25 * rmse and evaluation.rigid_path_radius_m > SYMMETRY_MIN_PATH_M):
        turn, left = evaluation.rigid_turn_deg, evaluation.rigid_residual_m
        cause, why = Cause.SYMMETRY, (f"the estimate is the true path turned by {turn:+.0f} deg ({left:.3f} m apart "
                                      f"after the turn, {rmse:.3f} m before): an image of it under the arena's "
                                      "symmetry, which its readings cannot tell from it (a symmetric arena needs a "
                                      "start from a known pose: --init gt or X,Y,YAW)")
    elif evaluation.position_rmse_without_glitches_m < 0.5 * rmse:
        cause, why = Cause.GROUND_TRUTH, (f"without the ground-truth glitch rows the RMSE is "
                                          f"{evaluation.position_rmse_without_glitches_m:.3f} m instead of {rmse:.3f} m")
    elif mean > spread:
        dx, dy = evaluation.position_error_mean_m
        cause, why = Cause.FRAME_OFFSET, (f"the estimate agrees with its ToF readings, yet sits a near-constant "
                                          f"({dx:+.3f}, {dy:+.3f}) m from ground truth (spread {spread:.3f} m): the "
                                          "ground truth's frame or the arena map is shifted")
    else:
        cause, why = Cause.GROUND_TRUTH, ("the estimate agrees with its ToF readings while ground truth moves away "
                                          f"from it by a varying amount (mean {mean:.3f} m, spread {spread:.3f} m)")
    return ConsistencyFlag("position", "NEES mean", float(nees), CHI2_999_3DOF, cause, why)


def consistency_flags(sensors: list[SensorStats], evaluation: Evaluation | None = None) -> list[ConsistencyFlag]:
    """Every flag of a run: position first (needs ``evaluation``), then each sensor's."""
    flag = position_flag(evaluation) if evaluation is not None else None
    return ([flag] if flag is not None else []) + sensor_flags(sensors)
