"""Estimator configuration: every number a user may want to change, typed, validated, with units.

A configuration is a tree of frozen pydantic models. The robot profile that ships with the
package (``profiles/default.toml``) is a complete configuration; a user's TOML file needs only the
keys it changes, and is merged over the profile (:func:`load_config`). Unknown keys, wrong types
and impossible values (negative noise, an arena without walls) are rejected with a message that
names the file and the key.
"""

from __future__ import annotations

import json

import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import InputError

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
# Physical bounds: beyond them a value is not a robot's, it is an overflow waiting to happen
# (1e307 rad/s of gyro bias made every output NaN; 1e308 m^2/s of position noise, 1e279 m).
#: A length on or around a robot in a room [m].
Length = Annotated[float, Field(ge=-100.0, le=100.0)]
#: A power spectral density or random-walk strength (default 1e-7 .. 9) [SI units].
Psd = Annotated[float, Field(gt=0, le=1e6)]
NonNegativePsd = Annotated[float, Field(ge=0, le=1e6)]
#: A time constant of the robot's motion or its sensors [s].
Duration = Annotated[float, Field(gt=0, le=3600.0)]
#: A standard deviation of a reading or a state, in its SI unit.
Std = Annotated[float, Field(gt=0, le=1e3)]
Axis = Annotated[int, Field(ge=0, le=2)]
Sign = Literal[-1, 1]


class _Model(BaseModel):
    # NaN or inf in a setting would reach the filter and come out as NaN estimates.
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class ProcessNoise(_Model):
    """Process model: constant acceleration per world axis with velocity damping; constant yaw rate.

    Between readings the state moves as ``x += vx dt + ax dt^2/2``, ``vx = vx exp(-dt/tau) + ax dt``,
    ``ax = ax exp(-dt/tau_a)``; ``yaw += yaw_rate dt``. Process noise is white jerk (per axis)
    and white angular acceleration, integrated exactly over each step.

    A robot that turns mostly in place (a mecanum or differential base) translates slowly while it
    turns, and in a turn its rangefinders see walls at steep incidence: with
    ``turning_speed_std_mps`` set, each accelerometer reading taken while the yaw rate exceeds
    ``turning_min_rate_radps`` brings a pseudo-measurement of zero velocity per world axis
    (:func:`arenaloc.estimator.rules.turning_speed_variance`), which keeps a velocity error from
    the stop before the turn from integrating through it.
    """

    jerk_psd_m2ps5: Psd = Field(9.0, description="white jerk power spectral density per axis [m^2/s^5]")
    yaw_accel_psd_rad2ps3: Psd = Field(4.0, description="white angular acceleration PSD [rad^2/s^3]")
    velocity_damping_tau_s: Duration = Field(2.0, description="time constant of velocity decay [s]")
    accel_damping_tau_s: Duration = Field(0.5, description="time constant of acceleration decay [s]")
    position_psd_m2ps: Annotated[float, Field(ge=0, le=1.0)] = Field(1e-5, description="extra white position noise [m^2/s] (unmodelled slip)")
    frame_yaw_psd_rad2ps: Annotated[float, Field(ge=0, le=1.0)] = Field(1e-7, description="random walk of the sensor frame's yaw offset [rad^2/s]")
    gyro_bias_psd_rad2ps3: Annotated[float, Field(ge=0, le=1.0)] = Field(
        1e-7, description="random walk of the gyro bias [rad^2/s^3] (the bias is a filter state)")
    turning_speed_std_mps: Annotated[float, Field(ge=0, le=10.0)] = Field(
        0.0, description="while the yaw rate exceeds turning_min_rate_radps, the robot's velocity is taken as zero-mean "
                         "with this spread (a base that turns in place); `arenaloc calibrate` measures it from the "
                         "ground truth's turns; 0: off [m/s]")
    turning_speed_tau_s: Annotated[float, Field(gt=0, le=60.0)] = Field(
        1.0, description="correlation time of the velocity while turning (integral time scale): the prior's information "
                         "per second is 1 / (2 turning_speed_std_mps^2 turning_speed_tau_s); `arenaloc calibrate` "
                         "measures it [s]")
    turning_min_rate_radps: Annotated[float, Field(gt=0, le=100.0)] = Field(
        0.3, description="a yaw rate above this counts as turning, for turning_speed_std_mps [rad/s]")
    turning_speed_huber_k: Annotated[float, Field(ge=0.5, le=1e6)] = Field(
        1.5, description="the turning-speed prior yields (Huber) where the filter's velocity is more than k sigma from "
                         "zero: a robot that drives through a turn [1]")


class GyroConfig(_Model):
    """Gyroscope: sign * column[axis] * scale = yaw rate + bias, the bias being a filter state."""

    axis: Axis = Field(0, description="board column (0, 1 or 2) that measures the yaw rate")
    sign: Sign = Field(1, description="+1 or -1: makes that column counter-clockwise positive")
    scale: Annotated[float, Field(gt=0, le=100.0)] = Field(
        1.0, description="multiplies the reading (scale-factor correction)")
    bias_radps: Annotated[float, Field(ge=-40.0, le=40.0)] = Field(0.0, description="bias after scaling at the start [rad/s] (the gyro_bias state's "
                                                 "start value; see init.gyro_bias_std_radps, "
                                                 "process.gyro_bias_psd_rad2ps3)")
    noise_radps: Std = Field(0.005, description="white noise of one reading [rad/s]")
    max_rate_radps: Annotated[float, Field(gt=0, le=100.0)] = Field(10.0, description="readings beyond this are rejected as faults [rad/s]")
    latency_s: Annotated[float, Field(ge=0, le=1.0)] = Field(
        0.0, description="a reading is the rate this long before it appears in the log [s] (the shared "
                         "robot: about 0.007, see arenaloc.calibration.timing.gyro_lag); modelled in the "
                         "gyro update, readings keep their times, so batch, live and replays agree "
                         "(arenaloc.estimator.rules.late_rate_yaw_gain)")


class AccelConfig(_Model):
    """Accelerometer: body forward and left specific force from two columns of the board."""

    enabled: bool = Field(True, description="apply accelerometer updates (disabled, readings are only recorded)")
    forward_axis: Axis = Field(2, description="board column (0, 1 or 2) that reads the body-forward specific force")
    forward_sign: Sign = Field(1, description="+1 or -1: makes that column positive forward")
    left_axis: Axis = Field(1, description="board column (0, 1 or 2) that reads the body-left specific force")
    left_sign: Sign = Field(1, description="+1 or -1: makes that column positive to the left")
    bias_forward_mps2: Annotated[float, Field(ge=-160.0, le=160.0)] = Field(
        0.0, description="forward reading at rest, subtracted from each reading; the start value of the "
                         "re-estimate while still (stillness.accel_bias_adapt_tau_s) [m/s^2]")
    bias_left_mps2: Annotated[float, Field(ge=-160.0, le=160.0)] = Field(
        0.0, description="left reading at rest, subtracted like bias_forward_mps2 [m/s^2]")
    noise_mps2: Std = Field(0.5, description="effective noise of one reading incl. vibration [m/s^2]")
    lever_x_m: Length = Field(0.0, description="accelerometer position ahead of the robot centre [m] (centripetal term)")
    lever_y_m: Length = Field(0.0, description="accelerometer position left of the robot centre [m]")
    mount_yaw_deg: Annotated[float, Field(ge=-180.0, le=180.0)] = Field(
        0.0, description="heading of the accelerometer's forward axis in the rangefinders' frame, counter-clockwise "
                         "[deg] (the frame the tof.sensors angles are in; calibrate measures it)")

    @model_validator(mode="after")
    def _two_axes(self) -> AccelConfig:
        if self.forward_axis == self.left_axis:
            raise ValueError(f"forward_axis and left_axis are both column {self.forward_axis}: forward and left "
                             "are two columns of the board")
        return self


class MagConfig(_Model):
    """Magnetometer heading after hard/soft-iron correction; off unless calibration shows it helps."""

    enabled: bool = Field(False, description="apply magnetometer heading updates (off: readings are only recorded)")
    x_axis: Axis = Field(1, description="board column (0, 1 or 2) taken as the field's x in the plane")
    y_axis: Axis = Field(2, description="board column (0, 1 or 2) taken as the field's y in the plane")
    hard_iron_T: tuple[float, float] = Field((0.0, 0.0), description="hard-iron offset subtracted from (x, y) [T]")
    soft_iron: tuple[float, float, float, float] = Field(
        (1.0, 0.0, 0.0, 1.0), description="2x2 soft-iron matrix, row by row, applied after the hard-iron offset")
    heading_offset_rad: float = Field(0.0, description="corrected field heading minus the sensors' heading [rad]")
    noise_rad: Std = Field(0.5, description="noise of one heading reading [rad]")

    @model_validator(mode="after")
    def _two_axes(self) -> MagConfig:
        if self.x_axis == self.y_axis:
            raise ValueError(f"x_axis and y_axis are both column {self.x_axis}: the field's x and y are two columns")
        return self


class TofStatus(_Model):
    """One range-status code of a rangefinder that carries usable ranges, and how well it ranges.

    Status codes are the sensor's own words (the VL53L1X reports 0, 2 and 4 for ranges it thinks
    are valid); how good the ranges of each code are is a property of the sensor and its
    mounting, found by ``arenaloc calibrate`` from the residuals, not from the datasheet.
    """

    code: int = Field(description="range-status code as the sensor reports it")
    noise_m: Annotated[float, Field(gt=0, le=100.0)] = Field(
        description="standard deviation of a reading with this code, square on to a wall [m]")


class TofWallOffset(_Model):
    """A wall that one rangefinder sees displaced: it reads that wall as if it stood ``offset_m``
    closer to the robot (a reflective or slanted wall, a skirting board at the beam's height),
    which the other sensors do not. ``arenaloc calibrate`` finds these from the residuals."""

    wall: int = Field(ge=0, description="index of the wall in the arena: side k of the outline runs from vertex k "
                                        "to k + 1 (a rectangle's walls: 0 south, 1 east, 2 north, 3 west)")
    offset_m: Annotated[float, Field(ge=-1.0, le=1.0)] = Field(
        description="how much closer than the map this sensor sees the wall [m] (negative: farther)")


class TofSensor(_Model):
    """One single-beam Time-of-Flight rangefinder mounted on the robot.

    The beam starts at ``(lever_x_m, lever_y_m)`` in the body frame (x forward, y left) and points
    at ``angle_deg`` from body forward, counter-clockwise. A reading is the range from that point
    along the beam to the nearest wall, ``latency_s`` before the time it appears in the log, seen
    through the sensor's linear response: ``reading = range_scale * range + range_bias_m``, with
    noise ``noise_m`` (or its status code's, ``status``) square on, growing with the beam's
    incidence on the wall as ``incidence_noise_m * tan(incidence)``.
    """

    stream: str = Field(description="the sensor's name: its stream in logs (CSV columns <stream>.range_m ..., bag topic)")
    angle_deg: float = Field(description="beam direction from body forward, counter-clockwise [deg]")
    lever_x_m: Length = Field(0.0, description="beam origin ahead of the robot centre [m]")
    lever_y_m: Length = Field(0.0, description="beam origin left of the robot centre [m]")
    range_bias_m: Length = Field(0.0, description="subtracted from each reading [m]")
    range_scale: Annotated[float, Field(ge=0.5, le=2.0)] = Field(
        1.0, description="readings are range_scale times the true range (after the bias) [1]")
    noise_m: Annotated[float, Field(gt=0, le=100.0)] = Field(
        0.02, description="standard deviation of a reading square on to a wall [m] (codes without their own, see status)")
    incidence_noise_m: Annotated[float, Field(ge=0, le=10.0)] = Field(
        0.0, description="noise added (in quadrature) at 45 degrees of incidence, scaled by tan(incidence) [m]")
    latency_s: Annotated[float, Field(ge=0, le=60.0)] = Field(
        0.0, description="a reading is the range this long before it appears in the log [s]")
    latency_std_s: Annotated[float, Field(ge=0, le=10.0)] = Field(
        0.0, description="how much latency_s differs from run to run (standard deviation): a reading's variance "
                         "grows by (its range's rate of change x this)^2 [s]")
    status: tuple[TofStatus, ...] = Field(
        (), description="the range-status codes whose readings are used, each with its own noise; "
                        "empty: the codes of valid_status, all with noise_m")
    wall_offsets: tuple[TofWallOffset, ...] = Field(
        (), description="walls this sensor sees displaced, each moved towards the robot by its offset_m")
    # This sensor's own validity rules; unset, the [tof] ones apply (TofConfig.limits).
    min_range_m: Annotated[float, Field(ge=0, le=100.0)] | None = Field(
        None, description="this sensor's shortest valid range; unset: tof.min_range_m [m]")
    max_range_m: Annotated[float, Field(gt=0, le=100.0)] | None = Field(
        None, description="this sensor's longest valid range; unset: tof.max_range_m [m]")
    min_signal_kcps: NonNegative | None = Field(
        None, description="this sensor's weakest usable return signal; unset: tof.min_signal_kcps [kcps]")
    valid_status: tuple[int, ...] | None = Field(
        None, description="this sensor's range-status codes of a valid reading; unset: tof.valid_status")

    @field_validator("stream")
    @classmethod
    def _stream_name(cls, v: str) -> str:
        # Any name: it labels the stream in logs (CSV columns ``<stream>.range_m``, bag topics).
        if not v or not all(c.isalnum() or c in "_-" for c in v):
            raise ValueError("must be a non-empty name of letters, digits, '_' or '-'")
        if v in ("gyro", "accel", "mag", "lp_accel", "temp", "gt", "time_s", "clock_s"):
            raise ValueError(f"{v!r} names another stream")
        return v


class TofLimits(NamedTuple):
    """The validity rules of one ToF sensor's readings: working range [m], weakest usable return
    signal [kcps] and the range-status codes that mean a valid reading."""

    min_range_m: float
    max_range_m: float
    min_signal_kcps: float
    valid_status: tuple[int, ...]


class TofConfig(_Model):
    """Time-of-Flight rangefinders and the checks each reading must pass.

    ``sensors`` lists any number of single-beam rangefinders, each with its own name, pose, noise,
    bias and latency. The range limits, signal threshold and status codes here apply to every
    sensor that does not set its own (:meth:`limits`).
    """

    enabled: bool = Field(True, description="apply ToF range updates")
    sensors: tuple[TofSensor, ...] = (
        TofSensor(stream="tof1", angle_deg=90.0),
        TofSensor(stream="tof2", angle_deg=180.0),
        TofSensor(stream="tof3", angle_deg=-90.0),
    )
    min_range_m: Annotated[float, Field(ge=0, le=100.0)] = Field(
        0.04, description="shortest valid range of a sensor that sets none [m]")
    max_range_m: Annotated[float, Field(gt=0, le=100.0)] = Field(
        3.5, description="longest valid range of a sensor that sets none [m]")
    min_signal_kcps: NonNegative = Field(
        0.0, description="weakest usable return signal of a sensor that sets none [kcps]")
    valid_status: tuple[int, ...] = Field(
        (0,), description="range-status codes that mean a valid reading, for a sensor that sets none")
    max_yaw_rate_radps: Positive = Field(0.3, description="no ToF update while turning faster (wall holes)")
    max_incidence_deg: Annotated[float, Field(gt=0, le=90)] = Field(
        60.0, description="no ToF update when the predicted beam meets the wall more obliquely")

    def limits(self, sensor: TofSensor) -> TofLimits:
        """The validity rules of ``sensor``: its own where set, else these."""
        def own(name: str) -> object:
            value = getattr(sensor, name)
            return getattr(self, name) if value is None else value
        codes = tuple(s.code for s in sensor.status) if sensor.status else own("valid_status")
        return TofLimits(own("min_range_m"), own("max_range_m"), own("min_signal_kcps"), codes)

    def status_codes(self) -> dict[str, tuple[int, ...]]:
        """Each sensor's accepted range-status codes, by stream name."""
        return {s.stream: self.limits(s).valid_status for s in self.sensors}

    def status_noise_m(self, sensor: TofSensor) -> tuple[float, ...]:
        """The noise of each of ``sensor``'s valid codes (in the order of :meth:`limits`) [m]."""
        if sensor.status:
            return tuple(s.noise_m for s in sensor.status)
        return (sensor.noise_m,) * len(self.limits(sensor).valid_status)

    @model_validator(mode="after")
    def _consistent(self) -> TofConfig:
        for where, lim in [("", self)] + [(f"sensor {s.stream}: ", self.limits(s)) for s in self.sensors]:
            if lim.min_range_m >= lim.max_range_m:
                raise ValueError(f"{where}min_range_m must be below max_range_m")
            if not lim.valid_status:
                raise ValueError(f"{where}valid_status must list at least one range status code")
            if len(lim.valid_status) > MAX_STATUS_CODES:
                raise ValueError(f"{where}{len(lim.valid_status)} range status codes: at most {MAX_STATUS_CODES}")
        if len(self.sensors) > MAX_TOF_SENSORS:
            raise ValueError(f"{len(self.sensors)} ToF sensors: at most {MAX_TOF_SENSORS}")
        if len({s.stream for s in self.sensors}) != len(self.sensors):
            raise ValueError("each ToF stream may appear only once in sensors")
        for s in self.sensors:
            if s.status and s.valid_status is not None:
                raise ValueError(f"sensor {s.stream}: give its codes either in status or in valid_status, not both")
            if len({c.code for c in s.status}) != len(s.status):
                raise ValueError(f"sensor {s.stream}: each status code may appear only once")
        return self


class GatingConfig(_Model):
    """Innovation gating: reject a reading whose normalised innovation squared exceeds the gate."""

    chi2_gate: Psd = Field(9.0, description="gate on innovation^2 / S of ToF and magnetometer (9 = 3 sigma)")
    # k^2 divides: a k of 1e-320 squares to 0 (a ZeroDivisionError), anything below 0.01 is no robot's.
    accel_huber_k: Annotated[float, Field(ge=0.01, le=1e6)] = Field(
        8.0, description="accelerometer updates whose normalised innovation exceeds k are down-weighted (Huber): "
                         "R is scaled by NIS / k^2, so a spike moves the state no more than a k-sigma reading")
    accel_chi2_gate: Annotated[float, Field(gt=0, le=1e12)] = Field(
        1e6, description="gate on innovation^2 / S of each accelerometer axis; effectively off by default: "
                         "real bumps in task2_2 reach 20 m/s^2 and must be applied")
    tof_huber_k: Annotated[float, Field(ge=0.5, le=1e6)] = Field(
        1e6, description="ToF updates whose normalised innovation exceeds k are down-weighted (Huber) up to the gate: "
                         "a heavy-tailed range model, so that one biased or multipath range moves the state no more "
                         "than a k-sigma reading; 1e6: off")
    tof_abs_cap_m: Annotated[float, Field(gt=0, le=100.0)] = Field(1.0, description="reject a ToF innovation larger than this [m] (a tight cap keeps a lost filter lost)")
    reacquire_after: int = Field(
        9, ge=1, description="consecutive gated-out ToF readings (all sensors, none accepted in between) after which "
                             "the filter assumes it is lost and inflates its position uncertainty")
    reacquire_sensor_after: int = Field(
        0, ge=0, description="consecutive gated-out readings of one ToF sensor, the others' accepted, after which the "
                             "position variance along what that sensor measures is widened to cover its latest "
                             "disagreement (a direction the accepted beams did not see); 0: off, the default, since "
                             "it also lets a kidnapped filter settle on a wrong pose instead of relocalizing")
    reacquire_position_std_m: Std = Field(0.5, description="position std added when re-acquiring [m]")
    reacquire_velocity_std_mps: Std = Field(0.5, description="velocity std added when re-acquiring [m/s]")


class StillnessConfig(_Model):
    """Stillness detector and the zero-velocity updates it triggers.

    The robot is still when, for ``window_s``, no gyro reading exceeded ``max_gyro_radps`` and no
    bias-corrected accelerometer reading (forward or left) exceeded ``max_accel_mps2``: one
    reading above either marks motion at once. At rest the gyro reads within 0.005 rad/s and the
    accelerometer within 0.05 m/s^2; driving, the mecanum wheels' vibration exceeds both within
    a few readings. While still, every gyro reading brings zero-velocity and zero-acceleration
    updates, and a zero-yaw-rate update if the reading is steady (within 3.5 gyro sigmas of the
    mean of the last ~10: the first readings of a turn, before one crosses the threshold, would
    otherwise teach the gyro-bias state the turn).

    Standing with the motors powered, the base vibrates above both thresholds (0.5-0.6 m/s^2 and
    0.03-0.05 rad/s of standard deviation on a real log): the ``vibration_*`` test then decides
    (:func:`arenaloc.estimator.rules.is_still_vibrating`). Vibration is zero-mean and fast, so the
    IMU's moving means (accelerometer over ``vibration_accel_tau_s``, gyro over ~0.1 s) must stay
    below ``vibration_max_accel_mps2`` and ``vibration_max_gyro_radps`` for ``vibration_window_s``;
    and the ToF ranges must say the robot does not move: every beam accepted in that window steady
    within ``tof_steady_sigmas`` of its noise, the filter's velocity within
    ``vibration_velocity_chi2_gate`` of zero (a robot starting off slowly shows there before in
    its ranges), the steady beams spread at least
    ``vibration_min_beam_angle_deg`` apart (a steady range says nothing of motion along the wall
    its beam meets), or, where one direction is seen by no beam, the filter's own velocity along
    it below ``vibration_max_unseen_speed_mps``. That stillness brings the zero-velocity and
    zero-acceleration updates; the accelerometer-bias re-estimate and the re-initialisation wait
    for a quiet IMU.
    """

    enabled: bool = Field(True, description="detect standing still and apply the zero-motion updates")
    window_s: Duration = Field(0.3, description="how long no reading may show motion before the robot counts as still [s]")
    max_gyro_radps: Positive = Field(0.03, description="a bias-corrected gyro reading above this is motion [rad/s]")
    max_accel_mps2: Positive = Field(
        0.3, description="a bias-corrected accelerometer reading (forward or left) above this is motion [m/s^2]")
    zupt_velocity_noise_mps: Positive = Field(0.005, description="noise of the zero-velocity pseudo-measurement [m/s]")
    zupt_accel_noise_mps2: Positive = Field(0.05, description="noise of the zero-acceleration pseudo-measurement [m/s^2]")
    zupt_yaw_rate_noise_radps: Positive = Field(
        0.002, description="noise of the zero-yaw-rate pseudo-measurement, applied while still with a steady gyro [rad/s]")
    accel_bias_adapt_tau_s: Duration = Field(
        2.0, description="time constant of the accelerometer-bias re-estimate while still [s]")
    vibration_enabled: bool = Field(True, description="also detect stillness while the motors vibrate the IMU")
    vibration_window_s: Annotated[float, Field(ge=0.1, le=10.0)] = Field(
        0.5, description="how long the IMU means and the ToF ranges must stay steady [s] (several ToF periods)")
    vibration_accel_tau_s: Annotated[float, Field(ge=0.01, le=10.0)] = Field(
        0.25, description="time constant of the accelerometer's moving mean [s]")
    vibration_max_accel_mps2: Annotated[float, Field(gt=0, le=5.0)] = Field(
        0.2, description="largest moving mean of the bias-corrected acceleration, forward or left [m/s^2]")
    vibration_max_gyro_radps: Annotated[float, Field(gt=0, le=1.0)] = Field(
        0.03, description="largest moving mean of the bias-corrected yaw rate [rad/s]")
    tof_steady_sigmas: Annotated[float, Field(ge=1.0, le=20.0)] = Field(
        3.5, description="a range is steady within this many noise sigmas of its mean since it last moved")
    vibration_min_beam_angle_deg: Annotated[float, Field(gt=0, le=90.0)] = Field(
        45.0, description="steady beams this far apart in direction see motion every way [deg]")
    vibration_max_unseen_speed_mps: Annotated[float, Field(ge=0, le=1.0)] = Field(
        0.1, description="largest filter speed along a direction no steady beam sees [m/s]")
    vibration_velocity_chi2_gate: Annotated[float, Field(gt=0, le=1e6)] = Field(
        13.8, description="gate on the zero-velocity update's NIS (2 dof; 13.8: 99.9 %) before vibrating stillness")


class HealthConfig(_Model):
    """Divergence detector and the recovery it may trigger.

    Every ToF reading with a predicted range (accepted, gated out, or rejected as meeting its wall
    too obliquely: a lost heading shows first as beams predicted at grazing angles) adds its
    normalised innovation squared ``NIS = (z - h)^2 / S``, clipped at ``gating.chi2_gate`` so that
    a lone outlier counts as one gate's worth, to a moving mean over about ``nis_window`` readings. A consistent filter
    keeps that mean near 1 (0.9-1.1 on every real log); the filter is *diverging* once it has
    stayed above ``diverging_mean_nis`` for ``sustain_s`` seconds, and has *converged* again when
    it falls below half of that. Each change is a diagnostic row of kind ``health``.

    With ``relocalize`` (on by default), a diverging filter, moving or still, relocalizes: at most
    once per ``sustain_s`` it searches the whole arena for the pose that explains the ToF readings
    of the last ``relocalize_window_s`` seconds, each placed by the filter's own relative motion
    since it (gyro heading and velocity, accurate over half a second), and restarts from the best
    hypothesis when that one is clear; otherwise it reports the hypotheses as ambiguous and keeps
    its state (see :func:`arenaloc.estimator.health.relocalize`). A hypothesis is clear when the
    window is ``relocalize_min_odds`` times as probable under it as under the next. Under an arena
    symmetry (a square looks the same every 90 degrees) a pose and its images are never clear:
    the relocalization then reports them all as ambiguous.
    """

    nis_window: int = Field(20, ge=2, description="ToF readings in the moving mean of NIS")
    diverging_mean_nis: Positive = Field(
        6.0, description="moving mean NIS above which the filter is suspect (a consistent filter keeps the "
                         "moving mean of chi2(1) values near 1; 0.9-2.1 on every real log)")
    # The detector re-checks every sustain_s, so a vanishing one (1e-300 s) made a run take minutes.
    # One ToF period (0.1 s) is the shortest that means anything; 0.01 s leaves room below it.
    sustain_s: Annotated[float, Field(ge=0.01, le=3600.0)] = Field(
        1.0, description="how long the mean must stay above the threshold [s]")
    relocalize: bool = Field(True, description="when diverging (moving or still), search the arena for the pose "
                                               "that explains the recent ToF readings and restart from it if clear")
    relocalize_window_s: Annotated[float, Field(gt=0.0, le=2.0)] = Field(
        0.5, description="ToF readings of this many seconds before the search, placed by the filter's relative "
                         "motion [s]")
    relocalize_min_odds: Annotated[float, Field(ge=1.0)] = Field(
        100.0, description="a hypothesis is taken only when the window is this many times as probable under it "
                           "as under the next (100: decisive evidence)")


#: Capacities of the compiled filter. Its records have one fixed layout (tables of these sizes,
#: with counts of the rows in use), so that one compiled filter, compiled once and cached, serves
#: every robot and every arena within them.
MAX_TOF_SENSORS = 16
#: Most accepted range-status codes of one ToF sensor (see :data:`MAX_TOF_SENSORS`).
MAX_STATUS_CODES = 16
#: Most walls of an arena: outline sides, obstacle sides and extra segments together (see
#: :data:`MAX_TOF_SENSORS`).
MAX_WALLS = 1024

#: Largest coordinate of an arena vertex or wall end [m] (as :data:`Length`).
MAX_COORDINATE_M = 100.0
#: Most vertices of one arena polygon: every start search and relocalization tests each grid cell
#: against every wall, so an outline traced at a vertex per millimetre would take hours.
MAX_POLYGON_VERTICES = 1000
#: Smallest area of an arena polygon [m^2] (a square centimetre): collinear vertices enclose none.
MIN_POLYGON_AREA_M2 = 1e-4


def _check_polygon(name: str, poly: tuple[tuple[float, float], ...]) -> None:
    """A ``ValueError`` unless ``poly`` is a simple polygon of finite, bounded vertices with an area."""
    import numpy as np

    if len(poly) > MAX_POLYGON_VERTICES:
        raise ValueError(f"{name} has {len(poly)} vertices: at most {MAX_POLYGON_VERTICES} (simplify the outline)")
    a = np.array(poly, dtype=float)
    if not np.all(np.abs(a) <= MAX_COORDINATE_M):
        raise ValueError(f"{name}: vertices must be finite, within +-{MAX_COORDINATE_M:g} m")
    b = np.roll(a, -1, axis=0)
    area = 0.5 * abs(float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])))
    if area < MIN_POLYGON_AREA_M2:
        raise ValueError(f"{name} encloses no area ({area:.3g} m^2: collinear or repeated vertices, "
                         "or sides that cross so that its parts cancel)")
    if np.any(np.all(a == b, axis=1)):
        raise ValueError(f"{name} repeats a vertex in a row (a side of zero length)")
    # Two sides that are not neighbours must not meet: a crossing outline has no inside.
    n = len(a)
    e = b - a

    def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    ai, ei = a[:, None, :], e[:, None, :]
    aj, ej = a[None, :, :], e[None, :, :]
    d1, d2 = cross(ej, ai - aj), cross(ej, ai + ei - aj)
    d3, d4 = cross(ei, aj - ai), cross(ei, aj + ej - ai)
    meet = (d1 * d2 <= 0) & (d3 * d4 <= 0)
    collinear = (d1 == 0) & (d2 == 0)
    if np.any(collinear):  # on one line: they meet only if their extents overlap
        lo_i, hi_i = np.minimum(a, b)[:, None, :], np.maximum(a, b)[:, None, :]
        lo_j, hi_j = np.minimum(a, b)[None, :, :], np.maximum(a, b)[None, :, :]
        overlap = np.all((lo_i <= hi_j) & (lo_j <= hi_i), axis=2)
        meet &= ~collinear | overlap
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))  # the last side and the first share a vertex
    hits = meet[i[keep], j[keep]]
    if np.any(hits):
        k = int(np.argmax(hits))
        raise ValueError(f"{name} crosses itself: its sides {int(i[keep][k])} and {int(j[keep][k])} meet "
                         "(vertices in order around the polygon, each side meeting only its neighbours)")


class ArenaConfig(_Model):
    """The arena: wall segments ``[x0, y0, x1, y1]`` in metres (holes are gaps between segments).

    The walls are the sides of ``outline`` (a polygon) and of each of ``obstacles``, plus any
    explicit ``walls``. When there is neither an outline nor walls, the rectangle of the bounds is
    used. Where the robot may be (start checks) is inside the outline and outside every obstacle
    (:meth:`arenaloc.arena.Arena.contains`).
    """

    x_min_m: Length = Field(-1.22, description="smallest x of a rectangular arena (the walls when there is neither outline nor walls) [m]")
    x_max_m: Length = Field(1.22, description="largest x of a rectangular arena [m]")
    y_min_m: Length = Field(-1.22, description="smallest y of a rectangular arena [m]")
    y_max_m: Length = Field(1.22, description="largest y of a rectangular arena [m]")
    walls: tuple[tuple[float, float, float, float], ...] = Field(
        (), description="extra wall segments [x0, y0, x1, y1] [m]; with no outline, they alone are the walls")
    outline: tuple[tuple[float, float], ...] = Field(
        (), description="vertices [x, y] of the arena's outer wall as a closed polygon, in order [m] "
                        "(any simple polygon, e.g. an L: sides meet only their neighbours; at most 1000 vertices, "
                        "within +-100 m); replaces the rectangle of the bounds")
    obstacles: tuple[tuple[tuple[float, float], ...], ...] = Field(
        (), description="each a closed simple polygon of vertices [x, y] inside the arena [m]; its sides are walls")
    margin_m: NonNegative = Field(0.05, description="the robot centre is kept this far from every wall of a polygon arena "
                                                    "(outline, obstacles), or inside the bounding box of bounds or "
                                                    "segments [m]")

    @model_validator(mode="after")
    def _non_degenerate(self) -> ArenaConfig:
        for name, poly in [("outline", self.outline)] + [(f"obstacles[{i}]", o) for i, o in enumerate(self.obstacles)]:
            if poly and len(poly) < 3:
                raise ValueError(f"{name} needs at least 3 vertices, got {len(poly)}")
            if poly:
                _check_polygon(name, poly)
        for w in self.walls:
            if not all(abs(v) <= MAX_COORDINATE_M for v in w):  # also NaN
                raise ValueError(f"wall {list(w)}: coordinates must be finite, within +-{MAX_COORDINATE_M:g} m")
        if self.obstacles and not self.outline:
            raise ValueError("obstacles need an outline (the arena polygon they stand in)")
        n_walls = len(self.outline) + sum(len(o) for o in self.obstacles) + len(self.walls)
        if n_walls > MAX_WALLS:
            raise ValueError(f"the arena has {n_walls} walls (outline and obstacle sides, segments): at most {MAX_WALLS}")
        if not self.walls and not self.outline and (self.x_max_m <= self.x_min_m or self.y_max_m <= self.y_min_m):
            raise ValueError("arena bounds must satisfy x_min_m < x_max_m and y_min_m < y_max_m")
        if self.walls or self.outline:
            xs = [v for w in self.walls for v in (w[0], w[2])] + [p[0] for p in self.outline]
            ys = [v for w in self.walls for v in (w[1], w[3])] + [p[1] for p in self.outline]
            half = min(max(xs) - min(xs), max(ys) - min(ys)) / 2
        else:
            half = min(self.x_max_m - self.x_min_m, self.y_max_m - self.y_min_m) / 2
        if self.margin_m >= half:
            raise ValueError(f"margin_m ({self.margin_m:g} m) leaves no room inside the arena")
        for w in self.walls:
            if abs(w[2] - w[0]) + abs(w[3] - w[1]) <= 0:
                raise ValueError(f"wall {list(w)} has zero length")
        return self


class InitConfig(_Model):
    """Initial uncertainty, and the blind-start search."""

    position_std_m: Std = Field(0.02, description="start position uncertainty per axis, given start [m]")
    velocity_std_mps: Std = Field(0.02, description="start velocity uncertainty per axis [m/s]")
    accel_std_mps2: Std = Field(0.2, description="start acceleration uncertainty per axis [m/s^2]")
    yaw_std_deg: Std = Field(2.0, description="start heading uncertainty, given start [deg]")
    yaw_rate_std_radps: Std = Field(0.02, description="start yaw-rate uncertainty [rad/s]")
    gyro_bias_std_radps: Std = Field(
        0.0005, description="uncertainty of the gyro bias at the start, around gyro.bias_radps [rad/s]")
    blind_position_std_m: Std = Field(0.1, description="start position uncertainty per axis of a blind start [m]")
    blind_yaw_std_deg: Std = Field(
        5.0, description="heading uncertainty of a blind start, and the half-width of its heading search [deg]")
    blind_region_m: tuple[float, float, float, float] = Field(
        (-0.4, 0.4, -1.15, -0.6), description="x_min, x_max, y_min, y_max of the known start region [m]")
    frame_yaw_std_deg: Std = Field(
        3.0, description="uncertainty of the start estimate of the sensor frame's yaw offset [deg]")
    offset_window_s: Duration = Field(
        1.0, description="ToF readings this long after the start give the sensor frame's yaw offset")
    max_frame_offset_deg: Annotated[float, Field(gt=0, le=180.0)] = Field(
        180.0, description="largest yaw offset searched between the given start frame and the sensors [deg]")

    @model_validator(mode="after")
    def _region(self) -> InitConfig:
        x0, x1, y0, y1 = self.blind_region_m
        if not (x0 < x1 and y0 < y1):
            raise ValueError("blind_region_m must be x_min < x_max, y_min < y_max")
        return self


class TimingConfig(_Model):
    """Which clock the filter runs on."""

    use_sample_clock: bool = Field(
        True, description="run on the sensor board's sample counter (Sensor_Time) when the log has one")


#: Units a mapped column may be in, and the factor that takes each to the log's unit (s, m,
#: rad/s, m/s^2, T). ``g`` is standard gravity (9.80665 m/s^2, ISO 80000-3).
UNIT_SCALE: dict[str, float] = {
    "s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9,
    "m": 1.0, "cm": 1e-2, "mm": 1e-3,
    "rad/s": 1.0, "deg/s": 3.141592653589793 / 180.0,
    "m/s^2": 1.0, "g": 9.80665,
    "T": 1.0, "uT": 1e-6, "G": 1e-4,
}
#: The units a mapping may give each stream (any other stream name is a rangefinder: its range).
STREAM_UNITS: dict[str, tuple[str, ...]] = {
    "accel": ("m/s^2", "g"), "lp_accel": ("m/s^2", "g"), "gyro": ("rad/s", "deg/s"), "mag": ("T", "uT", "G"),
    "temp": (),
}
RANGE_UNITS: tuple[str, ...] = ("m", "cm", "mm")
TimeUnit = Literal["s", "ms", "us", "ns"]
ColumnUnit = Literal["m", "cm", "mm", "rad/s", "deg/s", "m/s^2", "g", "T", "uT", "G"]


class StreamMapping(_Model):
    """Where one sensor stream is in a CSV file, and in which unit.

    ``columns`` names the file's column for each of the stream's columns in the log's order
    (:data:`arenaloc.log.STREAM_COLUMNS`: x, y, z for IMU streams; range, ambient, signal, status
    for a rangefinder). An empty name marks a column the file lacks: allowed for a rangefinder's
    ambient, signal and status (then ambient is unknown, every signal passes
    ``tof.min_signal_kcps`` and every status counts as the first of ``tof.valid_status``).
    ``unit`` is that of the range (rangefinders) or of all three axes (IMU streams); empty means
    the log's own (m, rad/s, m/s^2, T).
    """

    columns: tuple[str, ...] = Field(description="the file's column for each of the stream's columns, in the log's order "
                                                 "(empty: a column the file lacks)")
    unit: ColumnUnit | Literal[""] = Field("", description="unit of the range (rangefinders) or of all three axes; empty: the log's own")


class InputConfig(_Model):
    """How a recorded file maps onto the log's streams: CSV columns and units, bag topics.

    Defaults are arenaloc's own CSV format (``time_s``, ``gyro.x_radps``, ``tof1.range_m`` ...,
    see :mod:`arenaloc.io.csv`) and the topics that :mod:`arenaloc.io.rosbag` writes.
    """

    time_column: str = Field("time_s", description="CSV column of the row time")
    time_unit: TimeUnit = Field("s", description="unit of the time and clock columns; a time column whose "
                                                  "steps do not fit it is an error that names the unit that fits")
    clock_column: str = Field("clock_s", description="CSV column of the physical time of each row, if the file has one")
    ground_truth_columns: tuple[str, ...] = Field(
        ("gt.x_m", "gt.y_m", "gt.z_m", "gt.qw", "gt.qx", "gt.qy", "gt.qz"),
        description="x, y, z [m], then the quaternion w, x, y, z")
    ground_truth_unit: Literal["m", "cm", "mm"] = Field("m", description="unit of the ground-truth position columns")
    streams: dict[str, StreamMapping] = Field(
        default_factory=dict, description="per stream (gyro, accel, mag, or a tof.sensors name): its columns "
                                          "and unit, where they differ from the default names")
    mat_signals: dict[str, str] = Field(
        default_factory=dict,
        description="MAT logs: Simulink signal name -> stream name, over the defaults (Sensor_GYRO -> gyro, "
                    "Sensor_ToF1 -> tof1 ...); a signal's unit is input.streams.<stream>.unit (its columns "
                    "are the stream's, in order)")
    topics: dict[str, str] = Field(
        default_factory=dict,
        description="bags: stream name -> topic. 'imu' (sensor_msgs/Imu: gyro and accel), 'mag' "
                    "(MagneticField), each tof.sensors name (Range, or 'TOPIC[k]' for beam k of a LaserScan), "
                    "'ground_truth' (PoseStamped or Odometry, or 'tf:PARENT->CHILD'). Unset: /imu, /mag, "
                    "/<sensor>, /ground_truth")

    @field_validator("ground_truth_columns")
    @classmethod
    def _seven(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if len(v) != 7:
            raise ValueError("needs 7 names: x, y, z, qw, qx, qy, qz")
        return v

    @model_validator(mode="after")
    def _units_fit_streams(self) -> InputConfig:
        for name, mapping in self.streams.items():
            allowed = STREAM_UNITS.get(name, RANGE_UNITS)
            if mapping.unit and mapping.unit not in allowed:
                raise ValueError(f"streams.{name}.unit {mapping.unit!r} is not a unit of {name} "
                                 f"({', '.join(allowed) or 'none'})")
        return self


class EstimatorConfig(_Model):
    """Everything the estimator needs. Defaults are the shipped robot profile's structure."""

    process: ProcessNoise = ProcessNoise()
    gyro: GyroConfig = GyroConfig()
    accel: AccelConfig = AccelConfig()
    mag: MagConfig = MagConfig()
    tof: TofConfig = TofConfig()
    gating: GatingConfig = GatingConfig()
    stillness: StillnessConfig = StillnessConfig()
    health: HealthConfig = HealthConfig()
    arena: ArenaConfig = ArenaConfig()
    init: InitConfig = InitConfig()
    timing: TimingConfig = TimingConfig()
    input: InputConfig = InputConfig()
    notes: str = Field("", description="free text kept with the profile (calibrate writes where it came from)")

    @model_validator(mode="after")
    def _wall_offsets_name_walls(self) -> EstimatorConfig:
        a = self.arena
        n_walls = (len(a.outline) + sum(len(o) for o in a.obstacles) + len(a.walls) if a.outline
                   else len(a.walls) or 4)
        for i, sensor in enumerate(self.tof.sensors):
            for w in sensor.wall_offsets:
                if w.wall >= n_walls:
                    raise ValueError(f"tof.sensors[{i}] ({sensor.stream}): wall_offsets names wall {w.wall}, "
                                     f"but the arena has {n_walls} walls (0 to {n_walls - 1})")
        return self


def _merge(base: dict[str, Any], over: dict[str, Any], where: str = "") -> dict[str, Any]:
    """``over``'s keys merged over ``base``'s, table by table; ``[[tof.sensors]]`` by
    :func:`_merge_sensors`."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value, f"{where}{key}.")
        elif f"{where}{key}" == "tof.sensors" and isinstance(value, list) and isinstance(out.get(key), list):
            out[key] = _merge_sensors(out[key], value)
        else:
            out[key] = value
    return out


def _merge_sensors(base: list[Any], over: list[Any]) -> list[Any]:
    """``[[tof.sensors]]`` of a config file over the base's. A list of complete sensors (each
    with its ``angle_deg``) is the robot's sensors, replacing the base's. A list with entries
    that leave ``angle_deg`` out amends the base's sensors: each entry updates the sensor of its
    ``stream`` (the fields it gives; the rest stay the base's), the other sensors are kept, and
    an entry for a new stream is added (it must then be complete)."""
    if all(isinstance(e, dict) and "angle_deg" in e for e in over):
        return over
    names = [e.get("stream") for e in over if isinstance(e, dict) and isinstance(e.get("stream"), str)]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"tof.sensors: {', '.join(twice)} named twice (each stream may appear only once)")
    out = [dict(s) if isinstance(s, dict) else s for s in base]
    index = {s.get("stream"): i for i, s in enumerate(out) if isinstance(s, dict) and isinstance(s.get("stream"), str)}
    for entry in over:
        name = entry.get("stream") if isinstance(entry, dict) else None
        i = index.get(name) if isinstance(name, str) else None
        if i is None:
            out.append(entry)  # a new sensor (validation says what it lacks)
        else:
            out[i] = {**out[i], **entry}
    return out


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict; one-line :class:`InputError` naming the file if it cannot be read.

    A UTF-8 byte-order mark (what Windows editors put first) is skipped; TOML nested too deep
    for the parser (hundreds of levels, never a config) is an error, not a RecursionError.
    """
    if path.exists() and not path.is_dir() and not path.is_file():
        raise InputError(path, "is not a regular file (a pipe or a device?)")  # reading a FIFO blocks forever
    try:
        text = path.read_bytes().removeprefix(b"\xef\xbb\xbf").decode("utf-8")
        return tomllib.loads(text)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory, not a TOML file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not valid TOML: {exc}") from None
    except RecursionError:
        raise InputError(path, "not valid TOML: nested too deep") from None


def _validate(data: dict[str, Any], source: str | Path) -> EstimatorConfig:
    # Strict validation of the data as JSON: TOML arrays are accepted for tuples, and an int for a
    # float, but no quoted number ("0.001"), word ("yes") or float for an integer setting (9.0)
    # is coerced. A TOML date or time becomes a string (only `notes` takes one).
    try:
        text = json.dumps(data, default=str)
        return EstimatorConfig.model_validate_json(text, strict=True)
    except RecursionError:
        raise InputError(source, "values nested too deep to be settings") from None
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(top level)"
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        # pydantic words things in JSON terms; a config is TOML, where an object is a table.
        message = first["msg"].replace("an object", "a table")
        got = first.get("input")
        if first["type"] in ("int_type", "float_type", "bool_type", "string_type") and not isinstance(got, (dict, list)):
            message += f", got {got!r}"
        if first["type"] == "extra_forbidden":
            message = f"no such setting{_did_you_mean(first['loc'])}"
        raise InputError(source, f"{where}: {message}{more}") from None


def _did_you_mean(loc: tuple) -> str:
    """``"; did you mean <key>?"`` for the setting at ``loc`` nearest a real one in its table ("" if none is)."""
    import difflib

    model: Any = EstimatorConfig
    for part in loc[:-1]:
        field_info = model.model_fields.get(str(part)) if isinstance(model, type) and issubclass(model, BaseModel) else None
        if field_info is None:
            return ""
        annotation = field_info.annotation
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return ""
        model = annotation
    names = list(model.model_fields)
    close = difflib.get_close_matches(str(loc[-1]), names, n=1, cutoff=0.6)
    table = ".".join(str(p) for p in loc[:-1])
    return f"; did you mean {table + '.' if table else ''}{close[0]}?" if close else (
        f"; the settings{' of [' + table + ']' if table else ''} are: {', '.join(names)}")


def implausible_settings(config: EstimatorConfig) -> list[str]:
    """Settings within their physical bounds that no real robot of this kind would use.

    One line per setting, ``"<key> = <value>: <why>; <the likely slip>?"``. The thresholds are
    an order of magnitude beyond the shipped profile's values and the sensors' data sheets
    (VL53L1X: ~1 cm noise, 33 ms timing budget; MEMS gyro bias at rest below 0.05 rad/s), so a
    setting that trips one is almost surely a unit slip, not a choice. They warn, not fail: the
    run goes on with the value as given.
    """
    out: list[str] = []

    def warn(key: str, value: object, why: str) -> None:
        out.append(f"{key} = {value:g}: {why}" if isinstance(value, float) else f"{key} = {value}: {why}")

    g, p, t, gate, h, a = config.gyro, config.process, config.tof, config.gating, config.health, config.arena
    if abs(g.bias_radps) > 0.2:
        warn("gyro.bias_radps", g.bias_radps, "above 0.2 rad/s, more than any MEMS gyro's bias at rest; deg/s given as rad/s?")
    if g.noise_radps > 0.2:
        warn("gyro.noise_radps", g.noise_radps, "above 0.2 rad/s per reading; deg/s given as rad/s?")
    if p.position_psd_m2ps > 0.01:
        warn("process.position_psd_m2ps", p.position_psd_m2ps,
             "above 0.01 m^2/s (10 cm of unmodelled slip every second); a standard deviation given as a PSD?")
    for i, sensor in enumerate(t.sensors):
        if sensor.noise_m > 0.2:
            warn(f"tof.sensors.{i}.noise_m", sensor.noise_m,
                 "above 0.2 m, more than any ToF rangefinder's noise; centimetres given as metres?")
        if sensor.latency_s > 1.0:
            warn(f"tof.sensors.{i}.latency_s", sensor.latency_s,
                 "above 1 s, more than any rangefinder's latency; milliseconds given as seconds?")
    if t.enabled and not t.sensors:
        out.append("tof.sensors = []: no ToF sensor, so the filter runs on the IMU alone and its position drifts "
                   "without bound; [tof] enabled = false says so, or list the sensors")
    if t.max_range_m > 10.0:
        warn("tof.max_range_m", t.max_range_m, "above 10 m, beyond any ToF rangefinder's reach; millimetres given as metres?")
    if t.max_incidence_deg < 5.0:
        warn("tof.max_incidence_deg", t.max_incidence_deg,
             "below 5 deg, which rejects almost every reading; radians given as degrees?")
    if gate.chi2_gate < 1.0:
        warn("gating.chi2_gate", gate.chi2_gate,
             "below 1, which rejects most good readings: the gate is a chi-square value (9 = 3 sigma); "
             "a significance level given for it?")
    if gate.accel_huber_k < 1.0:
        warn("gating.accel_huber_k", gate.accel_huber_k,
             "below 1 sigma, which down-weights every accelerometer reading; a probability given for k?")
    if h.sustain_s < 0.1:
        warn("health.sustain_s", h.sustain_s, "shorter than one ToF period (0.1 s), so one high reading flags "
             "divergence; milliseconds meant?")
    if h.sustain_s > 60.0:
        warn("health.sustain_s", h.sustain_s, "above 60 s; milliseconds given as seconds?")
    if min(a.x_max_m - a.x_min_m, a.y_max_m - a.y_min_m) > 40.0:
        out.append(f"arena bounds: {a.x_max_m - a.x_min_m:g} m x {a.y_max_m - a.y_min_m:g} m, larger than any "
                   "room for this robot; centimetres or millimetres given as metres?")
    return out


def require_config(config: object) -> EstimatorConfig:
    """``config`` itself when it is an :class:`EstimatorConfig`, else a ``TypeError`` saying one is
    needed (None went in and failed far inside: ``'NoneType' object has no attribute 'arena'``)."""
    if not isinstance(config, EstimatorConfig):
        raise TypeError(f"config must be an EstimatorConfig (arenaloc.config.load_config), got {type(config).__name__}")
    return config


def default_profile_dict() -> dict[str, Any]:
    """The shipped robot profile as a plain dict."""
    text = resources.files("arenaloc").joinpath("profiles/default.toml").read_text()
    return tomllib.loads(text)


def default_config() -> EstimatorConfig:
    """The shipped robot profile (``profiles/default.toml``)."""
    return _validate(default_profile_dict(), "arenaloc/profiles/default.toml")


def load_config(path: str | Path | None = None) -> EstimatorConfig:
    """The shipped profile, with the keys of the TOML file at ``path`` (if given) merged over it."""
    base = default_profile_dict()
    if path is None:
        return _validate(base, "arenaloc/profiles/default.toml")
    path = Path(path)
    try:
        merged = _merge(base, read_toml(path))
    except ValueError as exc:
        raise InputError(path, str(exc)) from None
    return _validate(merged, path)


def config_to_toml(config: EstimatorConfig) -> str:
    """TOML text of a complete configuration (what ``load_config`` reads back unchanged).

    Optional settings left unset (a sensor's own range limits, which then follow ``[tof]``) are
    left out: TOML has no null, and leaving them out reads back as unset.
    """
    import tomli_w

    return tomli_w.dumps(config.model_dump(mode="json", exclude_none=True))
