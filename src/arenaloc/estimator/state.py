"""State layout of the filter, world frame.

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

X, VX, AX, Y, VY, AY, YAW, YAW_RATE, FRAME_YAW, GYRO_BIAS = range(10)
N_STATES = 8
N_FILTER = 10
STATE_NAMES = ("x_m", "vx_mps", "ax_mps2", "y_m", "vy_mps", "ay_mps2", "yaw_rad", "yaw_rate_radps")

#: Reading kinds as they appear in the event stream and the diagnostics.
GYRO, ACCEL, MAG, TOF, STILL, HEALTH = range(6)
KIND_NAMES = ("gyro", "accel", "mag", "tof", "still", "health")

#: Why a reading was not applied (diagnostic codes); ACCEPTED means it was.
ACCEPTED = 0
REJECT_NONFINITE = 1
REJECT_STATUS = 2
REJECT_RANGE = 3
REJECT_SIGNAL = 4
REJECT_TURNING = 5
REJECT_INCIDENCE = 6
REJECT_NO_WALL = 7
REJECT_GATE = 8
REJECT_CAP = 9
REJECT_DISABLED = 10
#: Filter-health events (diagnostic rows of kind ``HEALTH``; ``z`` holds the moving mean ToF NIS).
DIVERGING = 11
CONVERGED = 12
REINITIALISED = 13
#: The covariance failed its check after a step and was repaired (``z`` holds the smallest
#: eigenvalue found, NaN if some entry was not finite). Never seen on the real logs.
COVARIANCE_REPAIRED = 14
REASON_NAMES = (
    "accepted", "non-finite", "status", "range limits", "low signal", "turning",
    "oblique wall", "no wall hit", "chi2 gate", "innovation cap", "disabled",
    "diverging", "converged", "re-initialised", "covariance repaired",
)
