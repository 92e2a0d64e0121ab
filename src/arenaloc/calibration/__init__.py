"""Sensor calibration from logs: pure computation on :class:`~arenaloc.log.SensorLog` objects.

``calibrate(logs)`` runs every step on whatever logs it is given and returns a
:class:`Calibration`; ``Calibration.to_config(base)`` is a profile the estimator loads and
``Calibration.summary()`` every figure with its uncertainty and source. The steps are usable on
their own:

* :mod:`.stillness` - stationary segments from gyro and accelerometer moving windows;
* :mod:`.gyro` - yaw axis and sign, bias, white noise, scale factor; :mod:`.allan` - Allan
  deviation, angle random walk, bias instability;
* :mod:`.accel` - gravity axis, forward and left axes and signs, rest biases and noise;
* :mod:`.mag` - hard/soft-iron ellipse fit, heading quality, verdict;
* :mod:`.tof` - ToF mounting angles and lever arms, walls, per-log heading offsets, range noise;
* :mod:`.timing` - stream rates, ToF-to-ground-truth lag.

Plots live in :mod:`.report` (matplotlib), which this package does not import.
"""

from .allan import AllanResult, allan, allan_deviation
from .common import AxisEstimate, Estimate
from .core import Calibration, calibrate
from .stillness import StillnessSettings, detect_stationary, stationary_segments
from .tof import TofFitSettings

__all__ = [
    "AllanResult", "AxisEstimate", "Calibration", "Estimate", "StillnessSettings", "TofFitSettings", "allan",
    "allan_deviation", "calibrate", "detect_stationary", "stationary_segments",
]
