"""Sensor models: a :class:`~arenaloc.simulation.trajectories.Trajectory` into a :class:`~arenaloc.log.SensorLog`.

The log looks like a real one (``arenaloc.io.simulink``): a 200 Hz row timebase, every stream
zero-order held on the rows with ``is_reading`` marking new readings, and the sensor board's
sample clock in ``SensorLog.clock_s``.

Timing
------
The board samples the IMU at 104 Hz (tick ``k`` at physical time ``k / 104``); a few packets are
lost. The real logger advances its row clock by one period per packet *received*, so packet
``m`` appears on the first row at or after ``m / 104`` of row time, and physical time runs ahead
of row time by the fraction lost (``SensorModel.row_clock_follows_packets``; when off, packet
``k`` appears on the first row at or after its physical time instead). ``clock_s`` of a row is
the physical time of the last packet plus the row time elapsed since it, never reaching the next
packet's time -- what :func:`arenaloc.io.simulink.sample_clock` reconstructs from a real log's
counter. IMU readings are the truth at their packet's physical time; the magnetometer (50 Hz on
the board) rides on the first packet after each of its samples; ground truth (every row) and the
ToF sensors (together every 20 rows of row time) are the truth at the row's ``clock_s``.

Board axes (the IKS02A1 board lies on its side)
-----------------------------------------------
* gyro column 0 is the yaw rate: ``reading = (rate + bias) / scale`` so that the profile's
  ``scale * reading - bias`` gives the rate back; columns 1, 2 hold small biases;
* accelerometer column 0 reads gravity, column 1 ``a_left + bias_left``, column 2
  ``-(a_forward + bias_forward)`` (the profile's ``forward_sign = -1``), at the IMU's mounting
  point (0.13 m behind the robot centre: centripetal and tangential terms included);
* magnetometer columns 1, 2 the horizontal field in the body frame after soft- and hard-iron
  distortion, column 0 the vertical field.

All noise comes from the :class:`numpy.random.Generator` passed in; nothing here touches files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ..angles import wrap_rad
from ..arena import ray_casts
from ..errors import ArenalocError
from ..log import GroundTruth, SensorLog, Stream
from .trajectories import Trajectory

#: Sides of the square arena, for :attr:`SensorModel.wall_holes`.
WALL_SIDES: tuple[str, ...] = ("south", "east", "north", "west")

def rotated_square(half_m: float, rotation_deg: float, centre_m: tuple[float, float] = (0.0, 0.0)
                   ) -> tuple[tuple[float, float, float, float], ...]:
    """The four walls ``(x0, y0, x1, y1)`` of a square of half size ``half_m``, rotated by
    ``rotation_deg`` about its centre ``centre_m``: an arena not square to the ground truth's
    frame (pass as ``walls=``)."""
    c, s = math.cos(math.radians(rotation_deg)), math.sin(math.radians(rotation_deg))
    corners = [(half_m, half_m), (-half_m, half_m), (-half_m, -half_m), (half_m, -half_m)]
    pts = [(centre_m[0] + c * u - s * v, centre_m[1] + s * u + c * v) for u, v in corners]
    return tuple((*pts[k], *pts[(k + 1) % 4]) for k in range(4))


#: Rangefinders as the real robot's VL53L1X boards read (the logs in ``data/measured``): about
#: 4 Hz, irregular; whole millimetres; per-sensor offset and scale; status 0, 2 and 4, each with
#: its own noise; errors correlated from reading to reading and growing with incidence; readings
#: 0.2 s late; a few zeros; one sensor reading one wall 0.28 m short; walls rotated against the
#: ground truth's frame. Figures are of the size the measured logs show, not fitted to them. Pass
#: as ``simulate(..., **MEASURED_RANGEFINDERS)``.
MEASURED_RANGEFINDERS: dict = {
    "tof_period_rows": 50, "tof_period_jitter": 0.3, "tof_quantum_m": 0.001, "tof_latency_s": 0.2,
    "tof_scales": (0.98, 0.98, 0.97), "tof_biases_m": (0.02, -0.06, -0.02),
    "tof_status_mix": (((0, 0.85, 0.007), (2, 0.06, 0.06), (4, 0.09, 0.02)),
                       ((0, 0.35, 0.02), (2, 0.05, 0.09), (4, 0.60, 0.01)),
                       ((0, 0.06, 0.012), (2, 0.80, 0.008), (4, 0.14, 0.025))),
    "tof_incidence_noise_m": 0.02, "tof_error_correlation": 0.7, "tof_zero_fraction": 0.0015,
    "tof_wall_bias_m": ((), ((1, -0.28),), ()),
    "walls": rotated_square(1.18, -3.9, (0.01, -0.077)), "gt_yaw_offset_deg": -8.0,
}


#: A set of wall holes that the default circuit's beams pass through (side, centre, width [m]):
#: the beams then see the outer wall instead. Pass as ``wall_holes=EXAMPLE_HOLES``.
EXAMPLE_HOLES: tuple[tuple[str, float, float], ...] = (
    ("east", 0.15, 0.30),
    ("north", -0.45, 0.25),
    ("west", 0.30, 0.25),
)


@dataclass(frozen=True)
class SensorModel:
    """Every flaw of the simulated sensors. Defaults are the real robot's figures.

    Optional flaws (wall holes, ground-truth glitches and frame offset, gyro drift, invalid ToF
    readings, ToF latency) are off by default. Groups: timing, gyroscope (yaw rate on column 0),
    accelerometer, magnetometer, Time-of-Flight, arena, ground truth.

    Attributes
    ----------
    row_rate_hz : float
        Rate of the log's rows [Hz].
    imu_rate_hz : float
        The board's IMU sample rate [Hz].
    imu_packet_loss : float
        Probability that an IMU packet is lost (0.02-0.03 in the real logs).
    row_clock_follows_packets : bool
        True: the row clock advances one IMU period per packet received, so physical time runs
        ahead of row time by the loss (as the real logger); False: rows are physical time.

    gyro_scale : float
        The profile's scale: ``reading = (rate + bias) / scale``.
    gyro_bias_radps : (float, float, float)
        Constant bias of each column [rad/s] (column 0 in the profile's convention: removed
        after scaling).
    gyro_bias_walk_radps_per_sqrt_s : float
        Random-walk drift of the column-0 bias [rad/s/sqrt(s)] (0: constant bias).
    gyro_noise_radps : float
        White noise of one reading [rad/s].
    gyro_lsb_radps : float
        Quantisation step [rad/s] (0: none).

    gravity_mps2 : float
        What column 0 reads [m/s^2].
    accel_bias_forward_mps2, accel_bias_left_mps2 : float
        Rest readings of ``-column 2`` and ``column 1`` [m/s^2].
    accel_noise_mps2 : float
        White noise at rest [m/s^2].
    accel_vibration_mps2 : float
        Standard deviation of the vibration of the horizontal columns (1, 2) at full vibration
        [m/s^2] (1.0-1.3 in the real logs at speed).
    accel_vibration_vertical_mps2 : float
        The same for the vertical column 0 (2.2-3.0 in the real logs).
    vibration_band_hz : (float, float)
        The vibration is white noise band-passed to this band (real logs: most power at
        5-35 Hz, little below 2 Hz, so it barely disturbs the integrated velocity); ``(0, 0)``
        for white vibration.
    vibration_speed_mps : float
        Speed at which the rollers' vibration is full (it grows linearly up to there; the real
        logs show it fully at 0.1-0.2 m/s already).
    vibration_yaw_rate_radps, vibration_turn_level : float
        Turning on the spot vibrates less: ``vibration_turn_level`` of full vibration from this
        turn rate on (growing linearly up to it).
    rest_vibration_accel_mps2, rest_vibration_gyro_radps : float
        Standard deviation of the vibration of the horizontal accelerometer columns [m/s^2] and
        of the yaw-rate column [rad/s] while the motors are powered: from the start of the first
        move to the end of the last, stops between moves included (the same band as the motion's
        vibration; the larger of the two applies). A real log shows 0.5-0.6 m/s^2 and
        0.03-0.05 rad/s at such a stop, above the stillness detector's per-reading thresholds.
        0 (default): the robot is quiet whenever it stands.
    accel_lsb_mps2 : float
        Quantisation step [m/s^2] (0: none).
    imu_lever_m : (float, float)
        Position of the IMU from the robot centre, forward and left [m].
    imu_mount_yaw_deg : float
        Heading of the board's forward axis in the robot's frame (the rangefinders' angles'),
        counter-clockwise [deg]: the accelerometer reads the body acceleration turned by minus it.

    mag_rate_hz : float
        Sample rate [Hz].
    mag_field_T : float
        Horizontal field strength [T].
    mag_field_direction_rad : float
        Direction of the horizontal field in the world frame [rad].
    mag_vertical_T : float
        What column 0 reads [T].
    mag_hard_iron_T : (float, float)
        Offset added to columns 1, 2 [T].
    mag_soft_iron : (float, float, float, float)
        Row-major 2x2 matrix applied to the body-frame field before the offset.
    mag_noise_T, mag_lsb_T : float
        White noise and quantisation step [T].

    tof_period_rows : int
        All sensors update together every this many rows.
    tof_angles_deg : tuple of float
        Beam direction of each rangefinder from body forward, counter-clockwise [deg] (any number
        of sensors; three by default, as the real robot).
    tof_levers_m : ((float, float), ...)
        Mounting point of each sensor, forward and left of the centre [m] (one per angle).
    tof_names : tuple of str
        Stream name of each sensor; empty: ``tof1``, ``tof2`` ...
    tof_noise_m : float
        White range noise [m].
    tof_noises_m : tuple of float
        Per-sensor white range noise [m], overriding ``tof_noise_m`` (empty: all ``tof_noise_m``).
    tof_latency_s : float
        Age of a reading when it is logged [s].
    tof_min_range_m, tof_max_range_m : float
        Outside these the sensor reports status 2 and a range clipped to the limit.
    tof_invalid_fraction : float
        Fraction of readings that are garbage (random range) with a status from
        ``tof_invalid_status``.
    tof_invalid_status : tuple of int
        Status codes of invalid readings.
    tof_period_jitter : float
        Each reading's gap is ``tof_period_rows`` times a factor drawn from ``1 +- jitter``
        (uniform): the VL53L1X's irregular ~4 Hz. 0: a fixed period.
    tof_scales, tof_biases_m : tuple of float
        Per-sensor linear response, ``reading = scale * range + bias`` (empty: 1 and 0).
    tof_status_mix : tuple of tuple of (code, probability, noise_m)
        Per sensor, the range-status codes it reports for in-range readings, how often, and the
        noise of each (overrides ``tof_noise_m`` and ``tof_noises_m``; empty: status 0).
    tof_incidence_noise_m : float
        Noise added in quadrature, scaled by ``tan(incidence)`` [m].
    tof_error_correlation : float
        Lag-one correlation of successive errors of one sensor (AR(1), same marginal spread).
    tof_zero_fraction : float
        Fraction of readings reported as a range of 0 (with status 0).
    tof_quantum_m : float
        Ranges reported in steps of this [m] (0.001: whole millimetres; 0: not rounded).
    tof_wall_bias_m : tuple of tuple of (wall_index, bias_m)
        Per sensor, walls (rows of :func:`arena_walls`) it reads displaced by ``bias_m``.
    tof_signal_at_1m_kcps : float
        Return signal at 1 m head on [kcps]; it falls as 1/range^2 and with incidence.
    tof_ambient_kcps : (float, float)
        Range of each sensor's ambient level [kcps].

    arena_half_m : float
        Walls at ``x, y = +-arena_half_m`` [m].
    wall_holes : tuple of (side, centre_m, width_m)
        Gaps in the walls (``side`` one of :data:`WALL_SIDES`; ``centre_m`` along the wall: x for
        south/north, y for east/west). A beam through a gap sees the outer wall.
    outer_wall_half_m : float
        The outer wall behind the holes, at ``+-outer_wall_half_m`` [m].
    walls : tuple of (x0, y0, x1, y1)
        When given, the beams see these wall segments [m] instead of the square (any arena, e.g.
        :meth:`arenaloc.arena.Arena.from_config`'s); ``arena_half_m`` and the holes are then unused.

    gt_height_m : float
        Z of the rigid body [m].
    gt_yaw_offset_deg : float
        Ground-truth heading minus the robot's (sensor frame) heading [deg] (-5..+6 in the
        real logs).
    gt_glitches : bool
        Add the real logs' glitches: ``gt_invalid_quaternions`` all-zero quaternion rows and
        ``gt_position_freezes`` times the position standing still for a few rows while the robot
        moves fast, then jumping 2-4 cm as it catches up.
    gt_invalid_quaternions, gt_position_freezes : int
        How many of each glitch.
    """

    row_rate_hz: float = 200.0
    imu_rate_hz: float = 104.0
    imu_packet_loss: float = 0.025
    row_clock_follows_packets: bool = True

    gyro_scale: float = 1.0121
    gyro_bias_radps: tuple[float, float, float] = (0.001858, -0.0111, -0.0012)
    gyro_bias_walk_radps_per_sqrt_s: float = 0.0
    gyro_noise_radps: float = 0.00108
    gyro_lsb_radps: float = 0.002443

    gravity_mps2: float = 10.002
    accel_bias_forward_mps2: float = 0.3925
    accel_bias_left_mps2: float = 0.0273
    accel_noise_mps2: float = 0.01
    accel_vibration_mps2: float = 1.0
    accel_vibration_vertical_mps2: float = 2.4
    vibration_band_hz: tuple[float, float] = (5.0, 30.0)
    vibration_speed_mps: float = 0.1
    vibration_yaw_rate_radps: float = 0.3
    vibration_turn_level: float = 0.5
    rest_vibration_accel_mps2: float = 0.0
    rest_vibration_gyro_radps: float = 0.0
    accel_lsb_mps2: float = 0.00980665
    imu_lever_m: tuple[float, float] = (-0.13, 0.0)
    imu_mount_yaw_deg: float = 0.0

    mag_rate_hz: float = 50.0
    mag_field_T: float = 2.2e-5
    mag_field_direction_rad: float = 0.6
    mag_vertical_T: float = 7.2e-6
    mag_hard_iron_T: tuple[float, float] = (-5.45e-5, 6.55e-5)
    mag_soft_iron: tuple[float, float, float, float] = (1.04, 0.03, 0.03, 0.96)
    mag_noise_T: float = 4e-7
    mag_lsb_T: float = 1e-7

    tof_period_rows: int = 20
    tof_angles_deg: tuple[float, ...] = (90.0, 180.0, -90.0)
    tof_levers_m: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    tof_names: tuple[str, ...] = ()
    tof_noise_m: float = 0.010
    tof_noises_m: tuple[float, ...] = ()
    tof_latency_s: float = 0.0
    tof_min_range_m: float = 0.0
    tof_max_range_m: float = 4.0
    tof_invalid_fraction: float = 0.0
    tof_invalid_status: tuple[int, ...] = (2, 4, 7)
    tof_period_jitter: float = 0.0
    tof_scales: tuple[float, ...] = ()
    tof_biases_m: tuple[float, ...] = ()
    tof_status_mix: tuple[tuple[tuple[int, float, float], ...], ...] = ()
    tof_incidence_noise_m: float = 0.0
    tof_error_correlation: float = 0.0
    tof_zero_fraction: float = 0.0
    tof_quantum_m: float = 0.0
    tof_wall_bias_m: tuple[tuple[tuple[int, float], ...], ...] = ()
    tof_signal_at_1m_kcps: float = 1500.0
    tof_ambient_kcps: tuple[float, float] = (50.0, 150.0)

    arena_half_m: float = 1.2
    wall_holes: tuple[tuple[str, float, float], ...] = ()
    outer_wall_half_m: float = 2.2
    walls: tuple[tuple[float, float, float, float], ...] = ()

    gt_height_m: float = 0.24
    gt_yaw_offset_deg: float = 0.0
    gt_glitches: bool = False
    gt_invalid_quaternions: int = 3
    gt_position_freezes: int = 3

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ArenalocError:
            return ArenalocError(f"sensor model: {name} {why}, got {getattr(self, name)!r}")

        for name in ("row_rate_hz", "imu_rate_hz", "mag_rate_hz", "gyro_scale", "arena_half_m",
                     "tof_signal_at_1m_kcps"):
            if not getattr(self, name) > 0:
                raise bad(name, "must be positive")
        if self.imu_rate_hz > self.row_rate_hz:
            raise bad("imu_rate_hz", f"must not exceed the row rate {self.row_rate_hz:g} Hz")
        if self.mag_rate_hz > self.imu_rate_hz:
            raise bad("mag_rate_hz", f"must not exceed the IMU rate {self.imu_rate_hz:g} Hz")
        if not 0 <= self.imu_packet_loss < 0.5:
            raise bad("imu_packet_loss", "must be in [0, 0.5)")
        if not 0 <= self.tof_invalid_fraction <= 1:
            raise bad("tof_invalid_fraction", "must be in [0, 1]")
        for name in ("gyro_bias_walk_radps_per_sqrt_s", "gyro_noise_radps", "gyro_lsb_radps", "accel_noise_mps2",
                     "accel_vibration_mps2", "accel_vibration_vertical_mps2", "vibration_turn_level",
                     "accel_lsb_mps2", "mag_noise_T", "mag_lsb_T", "tof_noise_m", "tof_latency_s",
                     "tof_min_range_m", "gt_height_m", "vibration_speed_mps", "vibration_yaw_rate_radps",
                     "rest_vibration_accel_mps2", "rest_vibration_gyro_radps"):
            if not getattr(self, name) >= 0:
                raise bad(name, "must not be negative")
        lo, hi = self.vibration_band_hz
        if (lo, hi) != (0, 0) and not 0 < lo < hi < self.imu_rate_hz / 2:
            raise bad("vibration_band_hz", f"must be (0, 0) or 0 < low < high < {self.imu_rate_hz / 2:g} Hz")
        if not self.tof_max_range_m > self.tof_min_range_m:
            raise bad("tof_max_range_m", "must exceed tof_min_range_m")
        if not (isinstance(self.tof_period_rows, int) and self.tof_period_rows >= 1):
            raise bad("tof_period_rows", "must be a positive whole number of rows")
        n_tof = len(self.tof_angles_deg)
        if n_tof < 1 or len(self.tof_levers_m) != n_tof:
            raise bad("tof_angles_deg", f"and tof_levers_m need one entry per sensor ({len(self.tof_levers_m)} levers)")
        if self.tof_names and (len(self.tof_names) != n_tof or len(set(self.tof_names)) != n_tof):
            raise bad("tof_names", f"must be {n_tof} different names, one per sensor")
        if self.tof_noises_m and (len(self.tof_noises_m) != n_tof or min(self.tof_noises_m) < 0):
            raise bad("tof_noises_m", f"must be {n_tof} non-negative noises, one per sensor")
        for name in ("tof_scales", "tof_biases_m", "tof_status_mix", "tof_wall_bias_m"):
            if getattr(self, name) and len(getattr(self, name)) != n_tof:
                raise bad(name, f"must have one entry per sensor ({n_tof})")
        if self.tof_scales and not all(0.5 <= v <= 2.0 for v in self.tof_scales):
            raise bad("tof_scales", "must be in [0.5, 2]")
        for mix in self.tof_status_mix:
            if not mix or any(len(m) != 3 or not m[1] > 0 or not m[2] >= 0 for m in mix):
                raise bad("tof_status_mix", "needs, per sensor, (code, probability > 0, noise_m >= 0) entries")
        if not 0 <= self.tof_period_jitter < 1:
            raise bad("tof_period_jitter", "must be in [0, 1)")
        if not 0 <= self.tof_error_correlation < 1:
            raise bad("tof_error_correlation", "must be in [0, 1)")
        if not 0 <= self.tof_zero_fraction <= 1:
            raise bad("tof_zero_fraction", "must be in [0, 1]")
        for name in ("tof_incidence_noise_m", "tof_quantum_m"):
            if not getattr(self, name) >= 0:
                raise bad(name, "must not be negative")
        if self.wall_holes and not self.outer_wall_half_m > self.arena_half_m:
            raise bad("outer_wall_half_m", "must be beyond the arena walls")
        for hole in self.wall_holes:
            if len(hole) != 3 or hole[0] not in WALL_SIDES or not hole[2] > 0:
                raise ArenalocError(f"sensor model: wall hole {hole!r} must be (side, centre_m, width_m) with side "
                                    f"one of {', '.join(WALL_SIDES)} and a positive width")
        for name in ("gt_invalid_quaternions", "gt_position_freezes"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise bad(name, "must be a whole number >= 0")

    @property
    def rangefinder_names(self) -> tuple[str, ...]:
        """Stream name of each rangefinder (``tof_names``, or ``tof1``, ``tof2`` ...)."""
        if self.tof_names:
            return tuple(self.tof_names)
        return tuple(f"tof{i + 1}" for i in range(len(self.tof_angles_deg)))

    @classmethod
    def option_names(cls) -> tuple[str, ...]:
        """Names of every option (the keyword arguments ``simulate`` passes to the model)."""
        return tuple(f.name for f in fields(cls))


# --------------------------------------------------------------------------------------------
# Geometry


def arena_walls(model: SensorModel) -> np.ndarray:
    """Wall segments the beams see: the square split at its holes, plus an outer wall if any.

    Parameters
    ----------
    model : SensorModel
        ``arena_half_m``, ``wall_holes`` and ``outer_wall_half_m`` are used.

    Returns
    -------
    ndarray, shape (W, 4)
        Segments ``x0, y0, x1, y1`` [m], as :func:`arenaloc.arena.ray_cast` takes them
        (``model.walls`` when given).
    """
    if model.walls:
        return np.array(model.walls, dtype=float).reshape(-1, 4)
    h = model.arena_half_m
    holes: dict[str, list[tuple[float, float]]] = {side: [] for side in WALL_SIDES}
    for side, centre, width in model.wall_holes:
        holes[side].append((centre - width / 2, centre + width / 2))
    walls: list[tuple[float, float, float, float]] = []
    for side in WALL_SIDES:
        pieces = [(-h, h)]
        for lo, hi in sorted(holes[side]):
            nxt = []
            for a, b in pieces:
                if hi <= a or lo >= b:
                    nxt.append((a, b))
                    continue
                if lo > a:
                    nxt.append((a, lo))
                if hi < b:
                    nxt.append((hi, b))
            pieces = nxt
        for a, b in pieces:
            if b - a <= 1e-9:
                continue
            walls.append({"south": (a, -h, b, -h), "east": (h, a, h, b),
                          "north": (b, h, a, h), "west": (-h, b, -h, a)}[side])
    if model.wall_holes:
        o = model.outer_wall_half_m
        walls += [(-o, -o, o, -o), (o, -o, o, o), (o, o, -o, o), (-o, o, -o, -o)]
    return np.array(walls, dtype=float)


def _quantise(v: np.ndarray, lsb: float) -> np.ndarray:
    return np.round(v / lsb) * lsb if lsb > 0 else v


# --------------------------------------------------------------------------------------------
# Timing


@dataclass(frozen=True, eq=False)
class Timing:
    """When each IMU packet was sampled and on which row it appears.

    Attributes
    ----------
    t_s : ndarray (N,)
        Row times (row rate, from 0).
    clock_s : ndarray (N,)
        Physical time of each row (see the module docstring).
    packet_rows : ndarray of int (M,)
        Row of each received packet.
    packet_ticks : ndarray of int (M,)
        The board's sample index of each received packet.
    packet_time_s : ndarray (M,)
        Physical time of each received packet.
    """

    t_s: np.ndarray
    clock_s: np.ndarray
    packet_rows: np.ndarray
    packet_ticks: np.ndarray
    packet_time_s: np.ndarray


def imu_timing(duration_s: float, model: SensorModel, rng: np.random.Generator) -> Timing:
    """Packets of ``duration_s`` seconds of physical time, with losses, on the row timebase.

    Parameters
    ----------
    duration_s : float
        Physical time to cover [s].
    model : SensorModel
        Rates, packet loss and the row-clock convention.
    rng : numpy.random.Generator
        Decides which packets are lost (never the first or the last, so the log spans the
        trajectory).

    Returns
    -------
    Timing
        Rows, their ``clock_s``, and each received packet's row, tick and physical time.
    """
    n_ticks = int(math.floor(duration_s * model.imu_rate_hz + 1e-9)) + 1
    if n_ticks < 2:
        raise ArenalocError(f"duration {duration_s:g} s is too short for one IMU period")
    lost = rng.random(n_ticks) < model.imu_packet_loss
    lost[0] = lost[-1] = False
    ticks = np.flatnonzero(~lost)
    ratio = model.row_rate_hz / model.imu_rate_hz
    index = np.arange(ticks.size) if model.row_clock_follows_packets else ticks
    rows = np.ceil(index * ratio - 1e-9).astype(np.int64)
    packet_time = ticks / model.imu_rate_hz
    t = np.arange(rows[-1] + 1) / model.row_rate_hz
    k = np.searchsorted(rows, np.arange(t.size), side="right") - 1
    clock = packet_time[k] + (t - t[rows[k]])
    nxt = np.append(packet_time[1:], np.inf)[k]
    clock = np.maximum.accumulate(np.minimum(clock, nxt - 1e-6))
    return Timing(t, clock, rows, ticks, packet_time)


def _hold(n_rows: int, rows: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold of readings at ``rows`` onto ``n_rows`` rows; the reading mask."""
    mask = np.zeros(n_rows, dtype=bool)
    mask[rows] = True
    k = np.clip(np.searchsorted(rows, np.arange(n_rows), side="right") - 1, 0, None)
    return values[k], mask


# --------------------------------------------------------------------------------------------
# Sensors


def gyro_readings(truth: Trajectory, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Gyroscope readings at the samples of ``truth`` (packet times).

    Parameters
    ----------
    truth : Trajectory
        The robot at each reading's time.
    model : SensorModel
        Scale, biases, drift, noise, quantisation.
    rng : numpy.random.Generator
        Noise source.

    Returns
    -------
    ndarray, shape (M, 3)
        Board columns [rad/s]; column 0 is the yaw rate.
    """
    n = truth.t_s.size
    bias = np.tile(np.asarray(model.gyro_bias_radps, dtype=float), (n, 1))
    if model.gyro_bias_walk_radps_per_sqrt_s > 0 and n > 1:
        dt = np.diff(truth.t_s, prepend=truth.t_s[0])
        bias[:, 0] += np.cumsum(rng.normal(0.0, 1.0, n) * model.gyro_bias_walk_radps_per_sqrt_s * np.sqrt(dt))
    out = bias + rng.normal(0.0, model.gyro_noise_radps, (n, 3))
    out[:, 0] = (truth.yaw_rate + bias[:, 0]) / model.gyro_scale + (out[:, 0] - bias[:, 0])
    if model.rest_vibration_gyro_radps > 0:  # drawn only then: other runs keep their noise
        out[:, 0] += vibration(truth.t_s, model, rng)[:, 0] * motors_powered(truth) * model.rest_vibration_gyro_radps
    return _quantise(out, model.gyro_lsb_radps)


def motors_powered(truth: Trajectory) -> np.ndarray:
    """Whether the motors are powered at each sample: from the first sample that moves (or turns)
    to the last, stops between moves included.

    Parameters
    ----------
    truth : Trajectory
        The run (its whole length: the first and last moves are found in it).

    Returns
    -------
    ndarray of bool, shape (M,)
    """
    moving = np.flatnonzero((truth.speed_mps > 0) | (np.abs(truth.yaw_rate) > 0))
    powered = np.zeros(truth.t_s.size, dtype=bool)
    if moving.size:
        powered[moving[0]:moving[-1] + 1] = True
    return powered


def vibration_level(truth: Trajectory, model: SensorModel) -> np.ndarray:
    """How strongly the base vibrates, 0 at rest to 1 at full vibration (see :class:`SensorModel`).

    Parameters
    ----------
    truth : Trajectory
        Speed and turn rate at each sample.
    model : SensorModel
        ``vibration_speed_mps``, ``vibration_yaw_rate_radps``, ``vibration_turn_level``.

    Returns
    -------
    ndarray, shape (M,)
    """
    moving = truth.speed_mps > 0
    turning = np.abs(truth.yaw_rate) > 0
    v = np.clip(truth.speed_mps / model.vibration_speed_mps, 0, 1) if model.vibration_speed_mps > 0 else moving
    w = (np.clip(np.abs(truth.yaw_rate) / model.vibration_yaw_rate_radps, 0, 1)
         if model.vibration_yaw_rate_radps > 0 else turning)
    return np.maximum(v, model.vibration_turn_level * w).astype(float)


def vibration(t_s: np.ndarray, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance vibration at IMU sample times.

    White noise on every tick of the board, band-passed to ``model.vibration_band_hz``
    (second-order Butterworth, run forwards only, as a physical process would be), scaled to unit
    variance; white when the band is ``(0, 0)``.

    Parameters
    ----------
    t_s : ndarray, shape (M,)
        Physical times of the samples (rounded to the board's ticks, ``imu_rate_hz``).
    model : SensorModel
        Board rate and vibration band.
    rng : numpy.random.Generator
        Noise source.

    Returns
    -------
    ndarray, shape (M, 3)
    """
    ticks = np.round(np.asarray(t_s) * model.imu_rate_hz).astype(np.int64)
    if ticks.size == 0:
        return np.zeros((0, 3))
    first, last = int(ticks.min()), int(ticks.max())
    if tuple(model.vibration_band_hz) == (0, 0):
        white = rng.normal(0.0, 1.0, (last - first + 1, 3))
        return white[ticks - first]
    from scipy.signal import butter, sosfilt

    sos = butter(2, model.vibration_band_hz, btype="bandpass", fs=model.imu_rate_hz, output="sos")
    warm = int(4 * model.imu_rate_hz / model.vibration_band_hz[0]) + 16  # settle the filter before the first tick
    white = rng.normal(0.0, 1.0, (last - first + 1 + warm, 3))
    impulse = sosfilt(sos, np.r_[1.0, np.zeros(4095)])
    shaped = sosfilt(sos, white, axis=0)[warm:] / np.sqrt(np.sum(impulse**2))
    return shaped[ticks - first]


def accel_readings(truth: Trajectory, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Accelerometer readings at the samples of ``truth`` (IMU packet times, on the board's ticks).

    The specific force at the mounting point ``r`` of a rigid body turning at ``w`` with angular
    acceleration ``alpha`` is ``a_centre + alpha x r - w^2 r`` (body frame, 2D). On top: white
    sensor noise and band-limited vibration growing with speed and turn rate, at least
    ``rest_vibration_accel_mps2`` on the horizontal columns while the motors are powered.

    Parameters
    ----------
    truth : Trajectory
        The robot at each reading's time.
    model : SensorModel
        Gravity, biases, lever arm, noise, vibration, quantisation.
    rng : numpy.random.Generator
        Noise source.

    Returns
    -------
    ndarray, shape (M, 3)
        Board columns [m/s^2]: gravity, ``a_left + bias``, ``-(a_forward + bias)``.
    """
    a_fwd, a_left = truth.body_accel()
    rx, ry = model.imu_lever_m
    w2, alpha = truth.yaw_rate**2, truth.yaw_accel
    a_fwd = a_fwd - alpha * ry - w2 * rx
    a_left = a_left + alpha * rx - w2 * ry
    c, s = math.cos(math.radians(model.imu_mount_yaw_deg)), math.sin(math.radians(model.imu_mount_yaw_deg))
    a_fwd, a_left = c * a_fwd + s * a_left, -s * a_fwd + c * a_left  # the same vector in the board's axes
    n = truth.t_s.size
    level = vibration_level(truth, model)[:, None]
    amplitude = np.array([model.accel_vibration_vertical_mps2, model.accel_vibration_mps2, model.accel_vibration_mps2])
    # Powered motors vibrate the base at least this much, standing or not (a floor, not a sum).
    floor = motors_powered(truth)[:, None] * np.array([0.0, 1.0, 1.0]) * model.rest_vibration_accel_mps2
    noise = (rng.normal(0.0, model.accel_noise_mps2, (n, 3))
             + vibration(truth.t_s, model, rng) * np.maximum(level * amplitude, floor))
    out = np.column_stack([
        np.full(n, model.gravity_mps2),
        a_left + model.accel_bias_left_mps2,
        -(a_fwd + model.accel_bias_forward_mps2),
    ]) + noise
    return _quantise(out, model.accel_lsb_mps2)


def mag_readings(truth: Trajectory, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Magnetometer readings at the samples of ``truth``.

    The world's horizontal field, seen from the body (rotated by minus the heading), distorted
    by soft iron, offset by hard iron; column 0 is the vertical field.

    Parameters
    ----------
    truth : Trajectory
        The robot at each reading's time.
    model : SensorModel
        Field, iron distortion, noise, quantisation.
    rng : numpy.random.Generator
        Noise source.

    Returns
    -------
    ndarray, shape (M, 3)
        Board columns [T].
    """
    n = truth.t_s.size
    ang = model.mag_field_direction_rad - truth.yaw
    body = model.mag_field_T * np.column_stack([np.cos(ang), np.sin(ang)])
    distorted = body @ np.asarray(model.mag_soft_iron, dtype=float).reshape(2, 2).T + np.asarray(model.mag_hard_iron_T)
    out = np.column_stack([np.full(n, model.mag_vertical_T), distorted]) + rng.normal(0.0, model.mag_noise_T, (n, 3))
    return _quantise(out, model.mag_lsb_T)


def tof_ranges(truth: Trajectory, model: SensorModel,
               walls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free ranges, incidence cosines and walls hit of every beam at the samples of ``truth``.

    Parameters
    ----------
    truth : Trajectory
        The robot at each reading's time.
    model : SensorModel
        Beam angles and mounting points.
    walls : ndarray, shape (W, 4)
        What the beams can hit (:func:`arena_walls`).

    Returns
    -------
    range_m, cos_incidence, wall : ndarray, shape (M, S)
        Per sensor; a beam that meets no wall gets an infinite range, incidence 0 and wall -1.
    """
    n = truth.t_s.size
    rng_m = np.full((n, len(model.tof_angles_deg)), np.inf)
    cos_inc = np.zeros((n, len(model.tof_angles_deg)))
    wall = np.full((n, len(model.tof_angles_deg)), -1)
    c, s = np.cos(truth.yaw), np.sin(truth.yaw)
    for j, (angle, (lx, ly)) in enumerate(zip(model.tof_angles_deg, model.tof_levers_m)):
        px = truth.x + c * lx - s * ly
        py = truth.y + s * lx + c * ly
        hits = ray_casts(walls, px, py, truth.yaw + math.radians(angle))
        rng_m[:, j], cos_inc[:, j], wall[:, j] = hits.range_m, hits.cos_incidence, hits.wall
    return rng_m, cos_inc, wall


def tof_readings(truth: Trajectory, model: SensorModel, walls: np.ndarray,
                 rng: np.random.Generator) -> list[np.ndarray]:
    """Time-of-Flight readings at the samples of ``truth``.

    Parameters
    ----------
    truth : Trajectory
        The robot at each reading's time.
    model : SensorModel
        Geometry, noise, range limits, invalid readings, signal and ambient levels.
    walls : ndarray, shape (W, 4)
        What the beams can hit (:func:`arena_walls`).
    rng : numpy.random.Generator
        Noise source.

    Returns
    -------
    list of ndarray, shape (M, 4)
        One per sensor (in ``model.tof_angles_deg`` order): range [m], ambient [kcps], signal [kcps], status.
    """
    true_range, cos_inc, wall = tof_ranges(truth, model, walls)
    n = truth.t_s.size
    lo, hi = model.tof_min_range_m, model.tof_max_range_m
    out = []
    noises = model.tof_noises_m or (model.tof_noise_m,) * len(model.tof_angles_deg)
    for j in range(len(model.tof_angles_deg)):
        status, noise = _status_and_noise(model, j, noises[j], n, rng)
        with np.errstate(invalid="ignore"):
            tan_inc = np.sqrt(np.clip(1.0 - cos_inc[:, j] ** 2, 0.0, None)) / np.maximum(cos_inc[:, j], 1e-3)
        noise = np.hypot(noise, model.tof_incidence_noise_m * np.minimum(tan_inc, 10.0))
        error = _correlated(rng.normal(0.0, 1.0, n), model.tof_error_correlation) * noise
        for w, bias in (model.tof_wall_bias_m[j] if model.tof_wall_bias_m else ()):
            error = error + np.where(wall[:, j] == w, bias, 0.0)
        scale = model.tof_scales[j] if model.tof_scales else 1.0
        bias = model.tof_biases_m[j] if model.tof_biases_m else 0.0
        r = scale * true_range[:, j] + bias + error
        outside = ~np.isfinite(r) | (r < lo) | (r > hi)
        status[outside] = 2.0
        r = np.clip(np.where(np.isfinite(r), r, hi), lo, hi)
        invalid = rng.random(n) < model.tof_invalid_fraction
        if invalid.any():
            codes = np.asarray(model.tof_invalid_status, dtype=float)
            status[invalid] = codes[rng.integers(0, codes.size, int(invalid.sum()))]
            r[invalid] = rng.uniform(lo, min(hi, 4.0), int(invalid.sum()))
        if model.tof_quantum_m > 0:
            r = np.round(r / model.tof_quantum_m) * model.tof_quantum_m
        if model.tof_zero_fraction > 0:
            zero = rng.random(n) < model.tof_zero_fraction
            r[zero], status[zero] = 0.0, 0.0
        base = rng.uniform(*model.tof_ambient_kcps)
        ambient = np.clip(base + rng.normal(0.0, 8.0, n), 0.0, None)
        incidence = np.clip(np.nan_to_num(cos_inc[:, j]), 0.05, 1.0)
        signal = (model.tof_signal_at_1m_kcps / np.maximum(r, 0.05) ** 2 * incidence
                  * np.exp(rng.normal(0.0, 0.25, n)))
        signal = np.clip(signal, 8.0, 40000.0)
        out.append(np.column_stack([r, np.round(ambient / 8) * 8, np.round(signal / 8) * 8, status]))
    return out


def _status_and_noise(model: SensorModel, sensor: int, noise_m: float, n: int,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Each reading's status code and noise [m], drawn from ``model.tof_status_mix``."""
    if not model.tof_status_mix:
        return np.zeros(n), np.full(n, noise_m)
    mix = model.tof_status_mix[sensor]
    p = np.array([m[1] for m in mix], float)
    pick = rng.choice(len(mix), size=n, p=p / p.sum())
    return (np.array([m[0] for m in mix], float)[pick], np.array([m[2] for m in mix], float)[pick])


def _correlated(white: np.ndarray, rho: float) -> np.ndarray:
    """An AR(1) series with lag-one correlation ``rho`` and the unit spread of ``white``."""
    if rho <= 0:
        return white
    from scipy.signal import lfilter

    out = lfilter([math.sqrt(1.0 - rho * rho)], [1.0, -rho], white)
    out[0] = white[0]  # the stationary start
    return out


def tof_rows(n_rows: int, model: SensorModel, rng: np.random.Generator) -> np.ndarray:
    """Rows at which the rangefinders report: every ``tof_period_rows``, each gap scaled by a
    factor in ``1 +- tof_period_jitter``."""
    if model.tof_period_jitter <= 0:
        return np.arange(0, n_rows, model.tof_period_rows)
    gaps = model.tof_period_rows * rng.uniform(1.0 - model.tof_period_jitter, 1.0 + model.tof_period_jitter,
                                               n_rows // max(1, int(model.tof_period_rows * (1 - model.tof_period_jitter))) + 2)
    rows = np.unique(np.round(np.r_[0.0, np.cumsum(gaps)]).astype(np.int64))
    return rows[rows < n_rows]


def ground_truth(truth: Trajectory, model: SensorModel, rng: np.random.Generator) -> GroundTruth:
    """Motion-capture truth: position (x, y, gt_height) and the quaternion of the heading.

    The truth's heading is the robot's plus ``gt_yaw_offset_deg``. With ``gt_glitches`` the real
    logs' glitches are added (see :class:`SensorModel`).

    Parameters
    ----------
    truth : Trajectory
        The robot at each row's physical time.
    model : SensorModel
        Height, frame offset, glitches.
    rng : numpy.random.Generator
        Places the glitches.

    Returns
    -------
    GroundTruth
        On ``truth.t_s`` (the caller puts it on the row timebase).
    """
    n = truth.t_s.size
    pos = np.column_stack([truth.x, truth.y, np.full(n, model.gt_height_m)])
    yaw = wrap_rad(truth.yaw + math.radians(model.gt_yaw_offset_deg))
    quat = np.column_stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)])
    if model.gt_glitches and n > 20:
        bad = rng.choice(np.arange(1, n), size=min(model.gt_invalid_quaternions, n - 1), replace=False)
        quat[bad] = 0.0
        dt = float(np.median(np.diff(truth.t_s)))
        moving = np.flatnonzero(truth.speed_mps > 0.4)
        moving = moving[(moving > 0) & (moving < n - 20)]
        for _ in range(model.gt_position_freezes if moving.size else 0):
            i = int(rng.choice(moving))
            # Frozen for as many rows as the robot needs to cover the jump (2-4 cm), at most 12.
            rows = int(np.clip(round(rng.uniform(0.02, 0.04) / (truth.speed_mps[i] * dt)), 3, 12))
            pos[i + 1:i + 1 + rows, :2] = pos[i, :2]
    return GroundTruth(truth.t_s, pos, quat)


def sense(trajectory: Trajectory, model: SensorModel, rng: np.random.Generator, name: str = "sim",
          meta: dict[str, str] | None = None) -> SensorLog:
    """Simulate every sensor along ``trajectory``: the whole log.

    Parameters
    ----------
    trajectory : Trajectory
        The truth, in physical time from 0.
    model : SensorModel
        The sensors' flaws.
    rng : numpy.random.Generator
        Source of all randomness (packet losses, noise, glitches).
    name : str
        Name of the log.
    meta : dict, optional
        Extra facts for ``SensorLog.meta``.

    Returns
    -------
    SensorLog
        Streams ``accel``, ``gyro``, ``mag``, one per rangefinder (``tof1..3`` by default),
        ground truth, ``clock_s``.
    """
    seeds = rng.spawn(6)
    timing = imu_timing(trajectory.duration_s, model, seeds[0])
    n = timing.t_s.size
    at_packets = trajectory.at(timing.packet_time_s)
    streams: dict[str, Stream] = {}
    for stream_name, values in (("accel", accel_readings(at_packets, model, seeds[1])),
                                ("gyro", gyro_readings(at_packets, model, seeds[2]))):
        held, mask = _hold(n, timing.packet_rows, values)
        streams[stream_name] = Stream(stream_name, timing.t_s, held, mask)

    mag_index = np.floor(timing.packet_time_s * model.mag_rate_hz + 1e-9)
    carries = np.ones(mag_index.size, dtype=bool)
    carries[1:] = mag_index[1:] != mag_index[:-1]
    mag = mag_readings(trajectory.at(timing.packet_time_s[carries]), model, seeds[3])
    held, mask = _hold(n, timing.packet_rows[carries], mag)
    streams["mag"] = Stream("mag", timing.t_s, held, mask)

    rows = tof_rows(n, model, seeds[4])
    at_tof = trajectory.at(timing.clock_s[rows] - model.tof_latency_s)
    for stream_name, values in zip(model.rangefinder_names, tof_readings(at_tof, model, arena_walls(model), seeds[4])):
        held, mask = _hold(n, rows, values)
        streams[stream_name] = Stream(stream_name, timing.t_s, held, mask)

    truth_rows = trajectory.at(timing.clock_s)
    gt = ground_truth(truth_rows, model, seeds[5])
    gt = GroundTruth(timing.t_s, gt.position_m, gt.quaternion_wxyz)
    info = {"format": "simulated"}
    info.update(meta or {})
    return SensorLog(name=name, t_s=timing.t_s, streams=streams, ground_truth=gt, meta=info, clock_s=timing.clock_s)
