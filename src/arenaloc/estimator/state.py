"""State layout of the 8-state filter, world frame.

``[x, vx, ax, y, vy, ay, yaw, yaw_rate]``: position [m], velocity [m/s], acceleration [m/s^2] per
world axis, heading [rad] (counter-clockwise from world +x) and its rate [rad/s].
"""

X, VX, AX, Y, VY, AY, YAW, YAW_RATE = range(8)
N_STATES = 8
STATE_NAMES = ("x_m", "vx_mps", "ax_mps2", "y_m", "vy_mps", "ay_mps2", "yaw_rad", "yaw_rate_radps")

#: Reading kinds as they appear in the event stream and the diagnostics.
GYRO, ACCEL, MAG, TOF, STILL = range(5)
KIND_NAMES = ("gyro", "accel", "mag", "tof", "still")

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
REASON_NAMES = (
    "accepted", "non-finite", "status", "range limits", "low signal", "turning",
    "oblique wall", "no wall hit", "chi2 gate", "innovation cap", "disabled",
)
