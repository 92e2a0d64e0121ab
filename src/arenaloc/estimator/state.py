"""State layout of the filter, world frame, and the codes of its diagnostics.

The estimate is the 8-state vector ``[x, vx, ax, y, vy, ay, yaw, yaw_rate]``: position [m],
velocity [m/s], acceleration [m/s^2] per world axis, heading [rad] (counter-clockwise from world
+x) and its rate [rad/s].

The filter carries one more, constant, state: ``frame_yaw``, the yaw of the sensors' frame
relative to the frame the estimate is expressed in. It is zero and fixed when the filter finds its
own start heading; when the start pose comes from outside (motion capture), it is the unknown
offset between that rigid body's heading and the robot's sensors, estimated online (it is only
observable when the ToF beams meet walls obliquely, i.e. in turns).

And one more, a random walk: ``gyro_bias``, the gyro's reading at zero yaw rate [rad/s], starting
at the calibrated ``gyro.bias_radps``. The gyro measures ``yaw_rate + gyro_bias``; the bias is
learnt whenever the yaw rate is known otherwise: standing still (the zero-yaw-rate update) and
from heading corrections by the ToF beams.
"""

from enum import IntEnum

X, VX, AX, Y, VY, AY, YAW, YAW_RATE, FRAME_YAW, GYRO_BIAS = range(10)
N_STATES = 8
N_FILTER = 10
STATE_NAMES = ("x_m", "vx_mps", "ax_mps2", "y_m", "vy_mps", "ay_mps2", "yaw_rad", "yaw_rate_radps")


class Kind(IntEnum):
    """Reading kinds as they appear in the event stream and the diagnostics (``kind`` column)."""

    GYRO = 0
    ACCEL = 1
    MAG = 2
    TOF = 3
    #: The stillness pseudo-updates (zero velocity, acceleration and yaw rate) a gyro reading made.
    STILL = 4
    #: A filter-health event (``z`` holds the moving mean ToF NIS, or the smallest eigenvalue of a
    #: repaired covariance).
    HEALTH = 5


class Reason(IntEnum):
    """Why a reading was not applied (``reason`` column); ``ACCEPTED`` means it was.

    Codes from ``DIVERGING`` on are filter-health events, rows of kind ``HEALTH``.
    """

    ACCEPTED = 0
    NONFINITE = 1
    STATUS = 2
    RANGE = 3
    SIGNAL = 4
    TURNING = 5
    INCIDENCE = 6
    NO_WALL = 7
    GATE = 8
    CAP = 9
    DISABLED = 10
    DIVERGING = 11
    CONVERGED = 12
    REINITIALISED = 13
    #: The covariance failed its check after a step and was repaired (``z`` holds the smallest
    #: eigenvalue found, NaN if some entry was not finite). Never seen on the real logs.
    COVARIANCE_REPAIRED = 14
    #: The reading's time is before the filter's current time (out of order): not applied.
    LATE = 15
    #: A relocalization found several poses that explain the recent ToF readings and no clear
    #: winner (``z`` holds how many): the state is kept, the hypotheses are reported.
    RELOCALIZATION_AMBIGUOUS = 16


# The members under their historical module-level names (what callers and the kernels import).
GYRO, ACCEL, MAG, TOF, STILL, HEALTH = Kind
KIND_NAMES = ("gyro", "accel", "mag", "tof", "still", "health")

ACCEPTED = Reason.ACCEPTED
REJECT_NONFINITE = Reason.NONFINITE
REJECT_STATUS = Reason.STATUS
REJECT_RANGE = Reason.RANGE
REJECT_SIGNAL = Reason.SIGNAL
REJECT_TURNING = Reason.TURNING
REJECT_INCIDENCE = Reason.INCIDENCE
REJECT_NO_WALL = Reason.NO_WALL
REJECT_GATE = Reason.GATE
REJECT_CAP = Reason.CAP
REJECT_DISABLED = Reason.DISABLED
REJECT_LATE = Reason.LATE
DIVERGING = Reason.DIVERGING
CONVERGED = Reason.CONVERGED
REINITIALISED = Reason.REINITIALISED
COVARIANCE_REPAIRED = Reason.COVARIANCE_REPAIRED
RELOCALIZATION_AMBIGUOUS = Reason.RELOCALIZATION_AMBIGUOUS
REASON_NAMES = (
    "accepted", "non-finite", "status", "range limits", "low signal", "turning",
    "oblique wall", "no wall hit", "chi2 gate", "innovation cap", "disabled",
    "diverging", "converged", "re-initialised", "covariance repaired", "out of order",
    "relocalization ambiguous",
)
