"""The compiled filter: the maths of :mod:`arenaloc.estimator.reference`, structured for speed.

Typed interface
---------------
* The configuration is :class:`Params`, a named tuple generated from one declarative table,
  :data:`PARAMETERS` (field, config path); :func:`model_record` packs it with the geometry (ToF
  sensors, walls, accepted range-status codes) into one NumPy record, whose fields carry the same
  names, for the kernels (``p.chi2_gate``). A record is one pointer to unbox per call, where a
  named tuple of 60 floats costs microseconds.
* The filter memory is one record of :func:`memory_dtype`: the state ``x`` (10,) and covariance
  ``P`` (10, 10), the current time, the accelerometer bias, the stillness detector's clocks, the
  divergence detector, the latest range of each ToF sensor, and the scratch vectors an update
  needs (so that the loop allocates nothing).
* Reading kinds and rejection reasons are :class:`~arenaloc.estimator.state.Kind` and
  :class:`~arenaloc.estimator.state.Reason`.
* One kernel per sensor update (:func:`update_gyro`, :func:`update_accel`, :func:`update_mag`,
  :func:`update_tof`, the stillness pseudo-updates :func:`zero_motion_update`), each mirroring
  the reference's method of the same name; the scalar rules (:mod:`arenaloc.estimator.rules`) and
  the measurement functions (:mod:`arenaloc.estimator.models`) are shared with the reference.

Lean algebra
------------
The transition is block-diagonal with at most three non-zeros per row, so ``F P F^T`` is two
passes of the model's own step (:func:`~arenaloc.estimator.models.transition_times`, then
:func:`~arenaloc.estimator.models.axis_step` on each row) on the motion states, in place, the
second on the upper triangle only, then mirrored. Every update is scalar with a sparse ``H``
(index lists of 1-7 states), so ``P H^T`` costs 10 k multiplies, the innovation variance is
formed once, and the Joseph form is a rank-one correction of the upper triangle. A row of the
batch output predicts only what it writes: the state, and the 8x8 block or its diagonal of the
covariance (nothing with ``none``). Tests hold this path to the reference to 1e-9 on every real log.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numba import njit

from ..arena import free_space_sides, inward_normals, sensor_walls
from ..config import MAX_STATUS_CODES, MAX_TOF_SENSORS, MAX_WALLS, EstimatorConfig
from .models import (ACCEL_H_INDEX, GYRO_H_INDEX, MAG_H_INDEX, TOF_H_INDEX, accel_axis, axis_step, motion_noise,
                     tof_range, transition_step, transition_times, yaw_step)
from .rules import (
    BEAM_FIELDS,
    BEAM_T_MOVED,
    BEAM_T_SEEN,
    corrected_range,
    late_rate_yaw_gain,
    counts_as_lost,
    feeds_health,
    health_nis,
    huber_variance,
    is_still,
    is_still_vibrating,
    keep_inside_arena,
    tof_fit_reason,
    tof_range_rate,
    tof_reading_reason,
    tof_status_noise,
    tof_variance,
    track_beam_steadiness,
    turning_speed_variance,
    vibration_clock_after_motion,
    variance_ok,
    wrap_angle,
    widen_along_beam,
)
from .state import (
    ACCEL,
    ACCEPTED,
    AX,
    AY,
    CONVERGED,
    DIVERGING,
    FRAME_YAW,
    GYRO,
    GYRO_BIAS,
    HEALTH,
    MAG,
    N_FILTER,
    N_STATES,
    REJECT_DISABLED,
    REJECT_GATE,
    REJECT_LATE,
    REJECT_NONFINITE,
    REJECT_RANGE,
    STILL,
    TOF,
    VX,
    VY,
    X,
    Y,
    YAW,
    YAW_RATE,
)


def _at(path: str) -> Callable[[EstimatorConfig], float]:
    """The config value at a dotted path (``"mag.hard_iron_T.0"`` indexes a tuple)."""
    if not any(part.isdigit() for part in path.split(".")):
        attribute = operator.attrgetter(path)  # follows the dots itself, in C: every Estimator reads ~70
        return lambda cfg: float(attribute(cfg))
    getters = [operator.itemgetter(int(part)) if part.isdigit() else operator.attrgetter(part)
               for part in path.split(".")]

    def get(cfg: EstimatorConfig) -> float:
        value = cfg
        for g in getters:
            value = g(value)
        return float(value)

    return get


def min_beam_spread(angle_deg: float) -> float:
    """The smallest eigenvalue :func:`rules.is_still_vibrating` asks of its beams' directions: that
    of two unit directions ``angle_deg`` apart, ``1 - cos(angle)``."""
    return 1.0 - math.cos(math.radians(angle_deg))


def _cos_deg(path: str) -> Callable[[EstimatorConfig], float]:
    get = _at(path)
    return lambda cfg: math.cos(math.radians(get(cfg)))


#: Every setting the kernels read: (field of :class:`Params`, where it comes from in the config:
#: a dotted path, or a function of the config). A new setting is one line here plus its use.
PARAMETERS: tuple[tuple[str, str | Callable[[EstimatorConfig], float]], ...] = (
    ("velocity_tau_s", "process.velocity_damping_tau_s"),
    ("accel_tau_s", "process.accel_damping_tau_s"),
    ("jerk_psd", "process.jerk_psd_m2ps5"),
    ("yaw_accel_psd", "process.yaw_accel_psd_rad2ps3"),
    ("position_psd", "process.position_psd_m2ps"),
    ("frame_yaw_psd", "process.frame_yaw_psd_rad2ps"),
    ("gyro_bias_psd", "process.gyro_bias_psd_rad2ps3"),
    ("gyro_axis", "gyro.axis"),
    ("gyro_sign", "gyro.sign"),
    ("gyro_scale", "gyro.scale"),
    ("gyro_noise_radps", "gyro.noise_radps"),
    ("gyro_max_radps", "gyro.max_rate_radps"),
    ("gyro_latency_s", "gyro.latency_s"),
    ("turning_speed_std_mps", "process.turning_speed_std_mps"),
    ("turning_speed_tau_s", "process.turning_speed_tau_s"),
    ("turning_min_rate_radps", "process.turning_min_rate_radps"),
    ("turning_speed_huber_k", "process.turning_speed_huber_k"),
    ("accel_enabled", "accel.enabled"),
    ("accel_forward_axis", "accel.forward_axis"),
    ("accel_forward_sign", "accel.forward_sign"),
    ("accel_left_axis", "accel.left_axis"),
    ("accel_left_sign", "accel.left_sign"),
    ("accel_noise_mps2", "accel.noise_mps2"),
    ("accel_lever_x_m", "accel.lever_x_m"),
    ("accel_lever_y_m", "accel.lever_y_m"),
    ("accel_mount_yaw_rad", lambda cfg: math.radians(cfg.accel.mount_yaw_deg)),
    ("accel_chi2_gate", "gating.accel_chi2_gate"),
    ("accel_huber_k", "gating.accel_huber_k"),
    ("mag_enabled", "mag.enabled"),
    ("mag_x_axis", "mag.x_axis"),
    ("mag_y_axis", "mag.y_axis"),
    ("mag_hard_iron_x_T", "mag.hard_iron_T.0"),
    ("mag_hard_iron_y_T", "mag.hard_iron_T.1"),
    ("mag_soft_iron_00", "mag.soft_iron.0"),
    ("mag_soft_iron_01", "mag.soft_iron.1"),
    ("mag_soft_iron_10", "mag.soft_iron.2"),
    ("mag_soft_iron_11", "mag.soft_iron.3"),
    ("mag_heading_offset_rad", "mag.heading_offset_rad"),
    ("mag_noise_rad", "mag.noise_rad"),
    ("tof_enabled", "tof.enabled"),
    ("tof_max_yaw_rate_radps", "tof.max_yaw_rate_radps"),
    ("tof_cos_max_incidence", _cos_deg("tof.max_incidence_deg")),
    ("chi2_gate", "gating.chi2_gate"),
    ("tof_huber_k", "gating.tof_huber_k"),
    ("tof_cap_m", "gating.tof_abs_cap_m"),
    ("reacquire_after", "gating.reacquire_after"),
    ("reacquire_sensor_after", "gating.reacquire_sensor_after"),
    ("reacquire_position_std_m", "gating.reacquire_position_std_m"),
    ("reacquire_velocity_std_mps", "gating.reacquire_velocity_std_mps"),
    ("still_enabled", "stillness.enabled"),
    ("still_window_s", "stillness.window_s"),
    ("still_max_gyro_radps", "stillness.max_gyro_radps"),
    ("still_max_accel_mps2", "stillness.max_accel_mps2"),
    ("zupt_velocity_noise_mps", "stillness.zupt_velocity_noise_mps"),
    ("zupt_accel_noise_mps2", "stillness.zupt_accel_noise_mps2"),
    ("zupt_yaw_rate_noise_radps", "stillness.zupt_yaw_rate_noise_radps"),
    ("accel_bias_tau_s", "stillness.accel_bias_adapt_tau_s"),
    ("still_vib_enabled", lambda cfg: float(cfg.stillness.enabled and cfg.stillness.vibration_enabled)),
    ("still_vib_window_s", "stillness.vibration_window_s"),
    ("still_vib_accel_tau_s", "stillness.vibration_accel_tau_s"),
    ("still_vib_max_accel_mps2", "stillness.vibration_max_accel_mps2"),
    ("still_vib_max_gyro_radps", "stillness.vibration_max_gyro_radps"),
    ("tof_steady_sigmas", "stillness.tof_steady_sigmas"),
    ("still_vib_min_spread", lambda cfg: min_beam_spread(cfg.stillness.vibration_min_beam_angle_deg)),
    ("still_vib_max_unseen_mps", "stillness.vibration_max_unseen_speed_mps"),
    ("still_vib_chi2_gate", "stillness.vibration_velocity_chi2_gate"),
    ("health_nis_window", "health.nis_window"),
    ("health_diverging_nis", "health.diverging_mean_nis"),
    ("health_sustain_s", "health.sustain_s"),
    ("health_relocalize", "health.relocalize"),
)

#: The kernels' configuration: one float per line of :data:`PARAMETERS`, plus the arena's bounds
#: (margin included) that the position is kept within, the margin, and how many leading walls are
#: polygon sides (0: a box, kept inside its bounds; see :func:`rules.keep_inside_arena`).
Params = NamedTuple("Params", [(name, float) for name, _ in PARAMETERS]
                    + [(name, float) for name in ("x_min_m", "x_max_m", "y_min_m", "y_max_m", "arena_margin_m",
                                                  "arena_sides")])
Params.__module__ = __name__
Params.__doc__ = "The kernels' configuration, generated from :data:`PARAMETERS` (plus the arena bounds)."


_GETTERS = tuple(_at(src) if isinstance(src, str) else src for _, src in PARAMETERS)


def params_from_config(cfg: EstimatorConfig, walls: np.ndarray) -> Params:
    """The :class:`Params` of a config, with the bounds of the arena ``walls`` (W, 4)."""
    values = [get(cfg) for get in _GETTERS]
    xs, ys, m = walls[:, [0, 2]], walls[:, [1, 3]], cfg.arena.margin_m
    return Params(*values, xs.min() + m, xs.max() - m, ys.min() + m, ys.max() - m, m,
                  free_space_sides(cfg.arena))


#: Columns of the ``tofs`` field of the model record, one row per ToF sensor.
(TOF_ANGLE, TOF_LEVER_X, TOF_LEVER_Y, TOF_BIAS, TOF_NOISE, TOF_LATENCY,
 TOF_MIN_RANGE, TOF_MAX_RANGE, TOF_MIN_SIGNAL, TOF_SCALE, TOF_INCIDENCE_NOISE, TOF_LATENCY_STD) = range(12)
TOF_COLUMNS = 12


def model_record(cfg: EstimatorConfig, walls: np.ndarray) -> np.ndarray:
    """The kernels' model, a record array of one element: the :class:`Params` fields, ``tofs``
    (one row per ToF sensor: angle [rad], lever x, lever y, range bias, noise [m], latency [s],
    the sensor's validity limits: min and max range [m], min signal [kcps], and its range scale
    and incidence noise [m]), ``walls`` (one row per wall, ``x0, y0, x1, y1``), ``n_walls``,
    ``tof_walls`` (per sensor, the walls as it sees them, :func:`arenaloc.arena.sensor_walls`),
    ``wall_inward`` (:func:`arenaloc.arena.inward_normals`), ``status_ok`` (each sensor's accepted
    range-status codes, padded with NaN, which no status equals) and ``status_noise`` (the noise
    of each code's readings [m]).

    The layout is the same for every config (:func:`model_dtype`): tables of the capacities in
    :mod:`arenaloc.config` (``MAX_TOF_SENSORS``, ``MAX_WALLS``, ``MAX_STATUS_CODES``), of which
    the leading rows are used. Numba types a record by its layout, so a robot with another
    sensor count, arena or set of status codes runs the filter already compiled and cached.
    """
    params = params_from_config(cfg, walls)
    sensors = cfg.tof.sensors
    limits = [cfg.tof.limits(s) for s in sensors]
    n_tof, n_walls = len(sensors), len(walls)
    if n_tof > MAX_TOF_SENSORS or n_walls > MAX_WALLS:  # the config refuses these; the walls may come from elsewhere
        raise ValueError(f"{n_tof} ToF sensors and {n_walls} walls: at most {MAX_TOF_SENSORS} and {MAX_WALLS}")
    rec = np.zeros(1, model_dtype())
    # The Params fields lead the record, packed: one assignment, not one per field (a field costs a microsecond).
    rec.view(np.float64)[:len(params)] = params
    m = rec[0]
    m["n_walls"] = n_walls
    # reshape: a robot configured without ToF sensors has a (0, TOF_COLUMNS) table, not a (0,) list.
    m["tofs"][:n_tof] = np.array([[math.radians(s.angle_deg), s.lever_x_m, s.lever_y_m, s.range_bias_m, s.noise_m,
                                   s.latency_s, lim.min_range_m, lim.max_range_m, lim.min_signal_kcps, s.range_scale,
                                   s.incidence_noise_m, s.latency_std_s]
                                  for s, lim in zip(sensors, limits)], dtype=np.float64).reshape(n_tof, TOF_COLUMNS)
    m["walls"][:n_walls] = walls
    m["tof_walls"][:n_tof, :n_walls] = sensor_walls(walls, cfg.arena, sensors)
    m["wall_inward"][:n_walls] = inward_normals(walls, free_space_sides(cfg.arena))
    m["status_ok"] = math.nan
    m["status_noise"] = math.nan
    for i, (sensor, lim) in enumerate(zip(sensors, limits)):
        m["status_ok"][i, :len(lim.valid_status)] = lim.valid_status
        m["status_noise"][i, :len(lim.valid_status)] = cfg.tof.status_noise_m(sensor)
    return rec


def model_dtype() -> np.dtype:
    """The model record's layout (:func:`model_record`), one for every config."""
    return np.dtype([(name, np.float64) for name in Params._fields]
                    + [("n_walls", np.float64),
                       ("tofs", np.float64, (MAX_TOF_SENSORS, TOF_COLUMNS)),
                       ("walls", np.float64, (MAX_WALLS, 4)),
                       ("tof_walls", np.float64, (MAX_TOF_SENSORS, MAX_WALLS, 4)),
                       ("wall_inward", np.float64, (MAX_WALLS, 2)),
                       ("status_ok", np.float64, (MAX_TOF_SENSORS, MAX_STATUS_CODES)),
                       ("status_noise", np.float64, (MAX_TOF_SENSORS, MAX_STATUS_CODES))])


def memory_dtype() -> np.dtype:
    """The filter memory record: state, covariance, clocks and detectors, scratch; per-sensor
    tables have :data:`arenaloc.config.MAX_TOF_SENSORS` rows (one layout for every robot)."""
    n_tof = MAX_TOF_SENSORS
    return np.dtype([
        ("x", np.float64, (N_FILTER,)), ("P", np.float64, (N_FILTER, N_FILTER)),
        ("t_s", np.float64),  # time of x and P
        ("accel_bias_forward_mps2", np.float64), ("accel_bias_left_mps2", np.float64),
        ("t_motion_s", np.float64),  # the last reading that showed motion (stillness detector)
        ("t_accel_s", np.float64),  # the last accelerometer reading (bias adaptation step)
        ("gyro_mean_radps", np.float64),  # moving mean of gyro readings: is the rate steady?
        ("n_tof", np.float64),  # the robot's rangefinders (the tables below have MAX_TOF_SENSORS rows)
        ("tof_rejects", np.float64),  # ToF readings in a row that disagreed (re-acquisition)
        ("sensor_rejects", np.float64, (n_tof,)),  # each ToF sensor's gated-out readings in a row
        ("mean_nis", np.float64), ("t_nis_high_s", np.float64), ("diverging", np.float64),
        ("reinit_requested", np.float64), ("reinit_next_s", np.float64),
        ("repair_requested", np.float64),  # the covariance failed covariance_is_sound: the caller repairs it
        ("last_tof", np.float64, (n_tof, 2)),  # latest valid range of each ToF sensor and its time
        # The latest valid ToF readings, a ring: t, sensor, range, and the filter's velocity in the
        # sensors' frame (forward, left) and yaw rate when it came (a relocalization fits them by
        # the relative motion these integrate to; see RECENT_TOF_ROWS).
        ("recent_tof", np.float64, (RECENT_TOF_ROWS, 6)), ("recent_tof_next", np.float64),
        # The last trusted pose and the relative motion since (see TRUSTED_FIELDS), and the ToF
        # readings accepted in a row (a run of reacquire_after of them, calm, makes a pose trusted).
        ("trusted", np.float64, (2, TRUSTED_FIELDS)), ("tof_accepts", np.float64),
        # Stillness under vibration: the IMU's moving means, the last time they showed motion, and
        # each ToF beam's steadiness record (rules.track_beam_steadiness).
        ("accel_mean_forward_mps2", np.float64), ("accel_mean_left_mps2", np.float64),
        ("t_imu_motion_s", np.float64), ("beams", np.float64, (n_tof, BEAM_FIELDS)),
        # Scratch: P H^T, the gain, B H^T; a predicted state for outputs; the diagnostic rows of
        # one step (:func:`step` copies them out: numba counts references to an array argument at
        # every use in the updates, atomically, where a record's field has no count).
        ("u", np.float64, (N_FILTER,)), ("k", np.float64, (N_FILTER,)), ("bh", np.float64, (N_FILTER,)),
        ("xw", np.float64, (N_FILTER,)), ("rows", np.float64, (DIAG_HEADROOM, 7)),
    ])


def initial_memory(cfg: EstimatorConfig, t0_s: float, x: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Filter memory at the start, a record array of one element (matches the reference
    Estimator's initial attributes)."""
    mem = np.zeros(1, memory_dtype())
    m = mem[0]
    m["x"], m["P"], m["t_s"] = x, P, t0_s
    m["accel_bias_forward_mps2"], m["accel_bias_left_mps2"] = cfg.accel.bias_forward_mps2, cfg.accel.bias_left_mps2
    m["t_motion_s"] = t0_s
    m["n_tof"] = len(cfg.tof.sensors)
    m["t_accel_s"] = m["gyro_mean_radps"] = math.nan
    m["mean_nis"] = 1.0
    m["t_nis_high_s"] = math.nan
    m["reinit_next_s"] = -math.inf
    m["last_tof"] = math.nan
    m["recent_tof"] = math.nan
    m["trusted"] = math.nan
    m["t_imu_motion_s"] = t0_s
    m["beams"][:, BEAM_T_MOVED] = m["beams"][:, BEAM_T_SEEN] = -math.inf
    return mem


#: Rows of the ring of recent ToF readings a relocalization fits
#: (:func:`arenaloc.estimator.health.relocalize`): 2 s of three sensors at 13.5 Hz, more than
#: ``health.relocalize_window_s`` allows.
RECENT_TOF_ROWS = 96

#: The last trusted pose (:func:`arenaloc.estimator.health.relocalize` breaks an arena symmetry
#: with it): its time, x, y and sensor heading (yaw + frame offset), then the relative motion since,
#: integrated over the ring's rows as :func:`arenaloc.estimator.health._relative_poses` does:
#: heading change and displacement in the trusted pose's frame.
TRUSTED_FIELDS = 7
TRUSTED_T, TRUSTED_X, TRUSTED_Y, TRUSTED_HEADING, TRUSTED_DPSI, TRUSTED_DX, TRUSTED_DY = range(TRUSTED_FIELDS)
#: Rows of the ``trusted`` memory field: the trusted pose, and the candidate that becomes it once
#: ``gating.reacquire_after`` ToF readings in a row since were accepted with the detector calm (so
#: a pose taken just after a kidnap, before the readings disagree, is never trusted).
TRUSTED_CONFIRMED, TRUSTED_CANDIDATE = 0, 1

#: While still, the zero-yaw-rate update is made only with a *steady* gyro reading: within this
#: many gyro sigmas of the moving mean of the last readings (weight :data:`GYRO_MEAN_WEIGHT`, about
#: 0.1 s). The stillness detector needs one reading above its threshold to notice a turn starting;
#: zeroing the rate against the readings of the ramp before that would teach the bias state the
#: turn (+0.0036 rad/s at every turn's start on the simulated circuit). A changed bias reads
#: steady, so it is still learnt while standing.
ZUPT_RATE_SIGMAS = 3.5
GYRO_MEAN_WEIGHT = 0.1

#: Diagnostic rows one reading can write at most (its own, a still or health row, and the
#: covariance repair and re-initialisation its caller writes), with a margin: ``run`` stops for a
#: bigger ``diag`` when fewer rows than this are left.
DIAG_HEADROOM = 8

#: ``covariance`` of a batch run: what each output row keeps of the 8x8 covariance.
COVARIANCE_MODES = {"none": 0, "diag": 1, "full": 2}


# ---------------------------------------------------------------------------------- prediction
@njit(cache=True, inline="always")
def keep_inside(x, p):
    """:func:`rules.keep_inside_arena` with the model's arena."""
    n = int(p.n_walls)
    return keep_inside_arena(x, p.x_min_m, p.x_max_m, p.y_min_m, p.y_max_m, p.walls[:n], p.wall_inward[:n],
                             int(p.arena_sides), p.arena_margin_m)


@njit(cache=True, inline="always")
def _step(dt, p):
    """:func:`models.transition_step` over ``dt`` with the model's decay times."""
    return transition_step(dt, p.velocity_tau_s, p.accel_tau_s)


@njit(cache=True, inline="always")
def _predict_state(x, step, p):
    """``x = F x`` over ``step`` (:func:`models.axis_step`, :func:`models.yaw_step`), kept inside the arena."""
    for b in (X, Y):
        x[b], x[b + 1], x[b + 2] = axis_step(x[b], x[b + 1], x[b + 2], step)
    x[YAW] = yaw_step(x[YAW], x[YAW_RATE], step)
    keep_inside(x, p)


@njit(cache=True, inline="always")
def _transform(P, n, step):
    """``P = F P F^T`` on the leading ``n x n`` block (``n`` 8 or 10), in place.

    ``F`` maps the motion states among themselves and is the identity on the rest, so the block
    transforms on its own. ``F P`` is :func:`models.transition_times` in place; ``(F P) F^T``
    applies the same step to each row (row ``i`` of ``A F^T`` is ``F`` times row ``i`` of ``A``),
    on and above the diagonal only; the lower triangle is then mirrored, so ``P`` is exactly
    symmetric.
    """
    transition_times(P, P, n, step)
    for i in range(n):
        for b in (X, Y):
            if b + 2 >= i:
                P[i, b], P[i, b + 1], P[i, b + 2] = axis_step(P[i, b], P[i, b + 1], P[i, b + 2], step)
        if i <= YAW:
            P[i, YAW] = yaw_step(P[i, YAW], P[i, YAW_RATE], step)
    for i in range(n):
        for j in range(i + 1, n):
            P[j, i] = P[i, j]


@njit(cache=True, inline="always")
def _motion_noise(dt, p):
    """:func:`models.motion_noise` over ``dt`` with the model's PSDs: ``q00 q01 q02 q11 q12 q22`` of one
    world axis, ``y00 y01 y11`` of the heading."""
    return motion_noise(dt, p.jerk_psd, p.yaw_accel_psd, p.position_psd)


@njit(cache=True, inline="always")
def _add_motion_noise(P, dt, p):
    """``P += Q`` on the motion states (both triangles)."""
    q00, q01, q02, q11, q12, q22, y00, y01, y11 = _motion_noise(dt, p)
    for b in (X, Y):
        P[b, b] += q00
        P[b, b + 1] += q01
        P[b + 1, b] += q01
        P[b, b + 2] += q02
        P[b + 2, b] += q02
        P[b + 1, b + 1] += q11
        P[b + 1, b + 2] += q12
        P[b + 2, b + 1] += q12
        P[b + 2, b + 2] += q22
    P[YAW, YAW] += y00
    P[YAW, YAW_RATE] += y01
    P[YAW_RATE, YAW] += y01
    P[YAW_RATE, YAW_RATE] += y11


@njit(cache=True, inline="always")
def predict(x, P, p, dt):
    """Propagate state and covariance over ``dt`` seconds, at most :data:`models.MAX_PREDICT_S` (in place).

    ``x = F x``, ``P = F P F^T + Q`` (see :func:`arenaloc.estimator.models.process_model`); a frame
    offset held fixed (zero variance) stays fixed.
    """
    step = _step(dt, p)
    dt = step[0]
    _predict_state(x, step, p)
    _transform(P, N_FILTER, step)
    _add_motion_noise(P, dt, p)
    if P[FRAME_YAW, FRAME_YAW] > 0:
        P[FRAME_YAW, FRAME_YAW] += p.frame_yaw_psd * dt
    P[GYRO_BIAS, GYRO_BIAS] += p.gyro_bias_psd * dt


@njit(cache=True)
def copy_into(dst, src):
    """``dst[:] = src`` for 1-D arrays of one length, element by element: numba compiles a slice
    assignment with the formatting of its shape-mismatch message, 2.5 s of a cold start."""
    for k in range(src.shape[0]):
        dst[k] = src[k]


@njit(cache=True)
def state_at(state, model, t, x_out, P_out):
    """State and covariance predicted to ``t`` into ``x_out``/``P_out``, leaving the filter as is."""
    f = state[0]
    copy_into(x_out, f.x)
    for i in range(N_FILTER):
        copy_into(P_out[i], f.P[i])
    dt = t - f.t_s
    if dt > 0:
        predict(x_out, P_out, model[0], dt)


@njit(cache=True)
def advance(state, model, t):
    """Move the filter forward to ``t`` (no-op unless ``t`` is after its current time)."""
    f = state[0]
    dt = t - f.t_s
    if dt > 0:
        predict(f.x, f.P, model[0], dt)
        f.t_s = t


@njit(cache=True, inline="always")
def write_row(f, p, t, X_out, P_out, frame_out, i, mode):
    """Row ``i`` of a batch output: the estimate predicted to ``t``, only what is kept.

    The state always; with ``mode`` 2 the 8x8 covariance block, with 1 its diagonal (into
    ``P_out[i, 0]``), with 0 nothing of it.
    """
    x, P, xw = f.x, f.P, f.xw
    dt = t - f.t_s
    for k in range(N_FILTER):
        xw[k] = x[k]
    if dt > 0:  # a row at the filter's time (half of them on the real logs: a reading's) needs no step
        step = _step(dt, p)
        dt = step[0]
        _predict_state(xw, step, p)
    for k in range(N_STATES):
        X_out[i, k] = xw[k]
    frame_out[i] = xw[FRAME_YAW]
    if mode == 2:
        # Predicted in the output row itself: no scratch block to copy through.
        Pi = P_out[i]
        for a in range(N_STATES):
            for b in range(N_STATES):
                Pi[a, b] = P[a, b]
        if dt > 0:
            _transform(Pi, N_STATES, step)
            _add_motion_noise(Pi, dt, p)
    elif mode == 1:
        if dt > 0:
            _predicted_variances(P, P_out, i, step, p)
        else:
            for a in range(N_STATES):
                P_out[i, 0, a] = P[a, a]


@njit(cache=True, inline="always")
def _predicted_variances(P, P_out, i, step, p):
    """The diagonal of ``F P F^T + Q`` into ``P_out[i, 0]``, by the very operations (in the same
    order) of :func:`_transform` and :func:`_add_motion_noise`, so that it equals the full block's:
    per axis, the block's three columns of ``F P``, then ``F`` on each of its rows for the diagonal
    entry (what is not needed of a step is never computed: the compiler drops it)."""
    dt = step[0]
    q00, _, _, q11, _, q22, y00, _, y11 = _motion_noise(dt, p)
    for b in (X, Y):
        # Columns b, b+1, b+2 of F P at the axis's rows: (F P)[b + r, b + c] is c<c>[r].
        c0 = axis_step(P[b, b], P[b + 1, b], P[b + 2, b], step)
        c1 = axis_step(P[b, b + 1], P[b + 1, b + 1], P[b + 2, b + 1], step)
        c2 = axis_step(P[b, b + 2], P[b + 1, b + 2], P[b + 2, b + 2], step)
        P_out[i, 0, b] = axis_step(c0[0], c1[0], c2[0], step)[0] + q00
        P_out[i, 0, b + 1] = axis_step(c0[1], c1[1], c2[1], step)[1] + q11
        P_out[i, 0, b + 2] = axis_step(c0[2], c1[2], c2[2], step)[2] + q22
    a_yy = yaw_step(P[YAW, YAW], P[YAW_RATE, YAW], step)
    a_yr = yaw_step(P[YAW, YAW_RATE], P[YAW_RATE, YAW_RATE], step)
    P_out[i, 0, YAW] = yaw_step(a_yy, a_yr, step) + y00
    P_out[i, 0, YAW_RATE] = P[YAW_RATE, YAW_RATE] + y11


# ---------------------------------------------------------------------------------- updates
@njit(cache=True, inline="always")
def innovation_variance(P, index, h, u):
    """``H P H^T`` for ``H`` with entries ``h`` at states ``index``; leaves ``u = P H^T``."""
    for i in range(N_FILTER):
        acc = 0.0
        for k in range(len(index)):
            acc += P[i, index[k]] * h[k]
        u[i] = acc
    hu = 0.0
    for k in range(len(index)):
        hu += h[k] * u[index[k]]
    return hu


@njit(cache=True, inline="always")
def joseph_update(x, P, u, kg, bh, index, h, hu, innovation, R):
    """Kalman update with one scalar measurement, Joseph form (in place).

    With ``u = P H^T`` and ``hu = H u`` (from :func:`innovation_variance`), ``S = hu + R`` and
    ``K = u / S``: ``B = (I - K H) P = P - K u^T``, then ``P = B (I - K H)^T + R K K^T =
    B - (B H^T) K^T + R K K^T``, with ``B H^T`` formed from the columns of ``B`` that ``H``
    touches, so that the result stays positive semi-definite even where ``P - u u^T / S``
    cancels badly. Only the upper triangle of the symmetrised result is formed, then mirrored.
    Returns False (and changes nothing) when ``S`` is not finite and positive, or the innovation
    is not finite (a NaN innovation would pass any gate, since ``nan > gate`` is False).
    """
    S = hu + R
    if not (variance_ok(S) and math.isfinite(innovation)):
        return False
    for i in range(N_FILTER):
        kg[i] = u[i] / S
    gain_update(x, P, u, kg, bh, index, h, innovation, R)
    return True


@njit(cache=True, inline="always")
def gain_update(x, P, u, kg, bh, index, h, innovation, R):
    """The update of :func:`joseph_update` with the gain ``K = kg`` given (any gain, in place).

    ``B = (I - K H) P = P - K u^T`` holds for any ``K``, so the Joseph form stays the covariance
    of the error after the update ``x += K innovation`` even when ``K`` is not ``u / S``.
    """
    for i in range(N_FILTER):
        x[i] += kg[i] * innovation
    for i in range(N_FILTER):
        acc = 0.0
        for k in range(len(index)):
            acc += (P[i, index[k]] - kg[i] * u[index[k]]) * h[k]
        # From here on bh holds u + B H^T: the symmetrised correction is
        # -(K (u + BH)^T + (u + BH) K^T) / 2 + R K K^T.
        bh[i] = u[i] + acc
    for i in range(N_FILTER):
        ki, wi, rki = kg[i], bh[i], R * kg[i]
        for j in range(i, N_FILTER):
            v = P[i, j] + (rki * kg[j] - 0.5 * (ki * bh[j] + kg[j] * wi))
            P[i, j] = v
            P[j, i] = v


@njit(cache=True, inline="always")
def scalar_update(f, index, h, innovation, R):
    """One scalar update of filter ``f`` with ``H`` given by ``index``/``h``; returns whether applied."""
    hu = innovation_variance(f.P, index, h, f.u)
    return joseph_update(f.x, f.P, f.u, f.k, f.bh, index, h, hu, innovation, R)


@njit(cache=True, inline="always")
def _unit_update(f, index, value, std):
    """Pseudo-measurement of one state: ``H`` is the unit vector at ``index``."""
    scalar_update(f, (index,), (1.0,), value - f.x[index], std * std)


# The explicit signature converts a Kind or Reason member to a plain integer on the way in.
@njit("int64(int64)", cache=True)
def _code(member):
    """A kind or reason as the integer a diagnostic row holds."""
    return member


@njit(cache=True, inline="always")
def _record(diag, n, t, kind, sensor, z, h, S, reason):
    """Diagnostic row ``n`` (``t, kind, sensor, z, h, S, reason``) if ``diag`` has room; returns ``n + 1``."""
    if n < diag.shape[0]:
        diag[n, 0], diag[n, 1], diag[n, 2] = t, _code(kind), sensor
        diag[n, 3], diag[n, 4], diag[n, 5], diag[n, 6] = z, h, S, _code(reason)
    return n + 1


@njit(cache=True)
def copy_rows(rows, k, diag, n):
    """The ``k`` diagnostic rows a step wrote into the scratch ``rows`` into ``diag`` from row ``n``
    (those that fit, as :func:`_record` would); returns ``n + k``."""
    for r in range(min(k, rows.shape[0])):
        if n + r < diag.shape[0]:
            for col in range(7):
                diag[n + r, col] = rows[r, col]
    return n + k


@njit(cache=True, inline="always")
def _pick(a, b, c, axis):
    """Board axis ``axis`` (0, 1, 2) of a three-axis reading."""
    return a if axis == 0 else (b if axis == 1 else c)


#: The states a zero-motion update holds at zero, in the order it updates them (the yaw rate last:
#: only when the gyro is at rest). NumPy integers,
#: not Python ints: numba types a global ``int`` as a literal and compiles a function once per
#: literal argument, so five plain indices would compile the whole scalar update five times.
ZUPT_STATES = (np.int64(VX), np.int64(VY), np.int64(AX), np.int64(AY), np.int64(YAW_RATE))


@njit(cache=True)
def zero_motion_update(f, p, at_rest, t, diag, n):
    """Standing still: zero velocity and acceleration, zero yaw rate too if the gyro is ``at_rest``
    (see :data:`ZUPT_RATE_SIGMAS`); one ``still`` row."""
    noise = (p.zupt_velocity_noise_mps, p.zupt_velocity_noise_mps, p.zupt_accel_noise_mps2, p.zupt_accel_noise_mps2,
             p.zupt_yaw_rate_noise_radps)  # paired with ZUPT_STATES
    for k in range(len(ZUPT_STATES) if at_rest else len(ZUPT_STATES) - 1):  # the yaw rate, last, only at rest
        _unit_update(f, ZUPT_STATES[k], 0.0, noise[k])
    return _record(diag, n, t, STILL, 0, 0.0, math.nan, math.nan, ACCEPTED)


#: The states the turning-speed prior holds towards zero (NumPy integers: see :data:`ZUPT_STATES`).
TURNING_STATES = (np.int64(VX), np.int64(VY))


@njit(cache=True)
def turning_speed_update(f, p, dt):
    """While turning, the prior of a robot that turns in place: zero velocity per world axis, of
    variance :func:`~arenaloc.estimator.rules.turning_speed_variance` (no diagnostic row: it
    comes with every IMU reading of a turn)."""
    for k in range(len(TURNING_STATES)):
        i = TURNING_STATES[k]
        R = turning_speed_variance(p.turning_speed_std_mps, p.turning_speed_tau_s, dt, f.x[YAW_RATE],
                                   p.turning_min_rate_radps, f.x[i], f.P[i, i], p.turning_speed_huber_k)
        if math.isinf(R):
            return
        scalar_update(f, (i,), (1.0,), -f.x[i], R)  # the variance itself: no square root to square again


@njit(cache=True, inline="always")
def update_gyro(f, p, t, a, b, c, diag, n):
    """One gyro reading (raw board axes ``a, b, c``), the filter already predicted to ``t``."""
    nan = math.nan
    raw = p.gyro_sign * p.gyro_scale * _pick(a, b, c, int(p.gyro_axis))
    if not math.isfinite(raw):
        return _record(diag, n, t, GYRO, 0, raw, nan, nan, REJECT_NONFINITE)
    if abs(raw) > p.gyro_max_radps:
        return _record(diag, n, t, GYRO, 0, raw, nan, nan, REJECT_RANGE)
    x = f.x
    # Recorded bias-corrected (z = raw - bias, h = yaw rate); the update is raw vs rate + bias.
    z = raw - x[GYRO_BIAS]
    if abs(z) > p.still_max_gyro_radps:
        f.t_imu_motion_s = vibration_clock_after_motion(p.still_enabled, p.still_window_s, t, f.t_motion_s,
                                                        f.t_imu_motion_s)
        f.t_motion_s = max(f.t_motion_s, t)
    h = x[YAW_RATE]
    R = p.gyro_noise_radps ** 2
    hu = innovation_variance(f.P, GYRO_H_INDEX, (1.0, 1.0), f.u)
    S = hu + R
    if not variance_ok(S):
        return _record(diag, n, t, GYRO, 0, z, h, S, REJECT_NONFINITE)
    mean = f.gyro_mean_radps if math.isfinite(f.gyro_mean_radps) else raw
    at_rest = abs(raw - mean) <= ZUPT_RATE_SIGMAS * p.gyro_noise_radps
    f.gyro_mean_radps = mean + GYRO_MEAN_WEIGHT * (raw - mean)
    if abs(f.gyro_mean_radps - x[GYRO_BIAS]) > p.still_vib_max_gyro_radps:
        f.t_imu_motion_s = t  # (re-)arms the vibrating test: see rules.vibration_clock_after_motion
    kg = f.k
    for i in range(N_FILTER):
        kg[i] = f.u[i] / S
    kg[YAW] += late_rate_yaw_gain(p.gyro_latency_s, kg[YAW_RATE])
    gain_update(x, f.P, f.u, kg, f.bh, GYRO_H_INDEX, (1.0, 1.0), z - h, R)
    n = _record(diag, n, t, GYRO, 0, z, h, S, ACCEPTED)
    # The beams cannot see a slow turn (a range at normal incidence changes with the square of the
    # angle): vibrating stillness leaves the yaw rate to the gyro.
    quiet = is_still(p.still_enabled, p.still_window_s, t, f.t_motion_s)
    if quiet or is_still_vibrating(p.still_vib_enabled, p.still_vib_window_s, t, f.t_imu_motion_s, f.beams, x[VX],
                                   x[VY], f.P[VX, VX], f.P[VX, VY], f.P[VY, VY], p.zupt_velocity_noise_mps ** 2,
                                   p.still_vib_chi2_gate, p.still_vib_min_spread, p.still_vib_max_unseen_mps):
        n = zero_motion_update(f, p, at_rest and quiet, t, diag, n)
    return n


@njit(cache=True, inline="always")
def update_accel(f, p, t, a, b, c, diag, n):
    """One accelerometer reading (raw board axes), the filter already predicted to ``t``: the
    stillness detector and bias adaptation, then a Huber-weighted update per axis."""
    nan = math.nan
    raw_f = p.accel_forward_sign * _pick(a, b, c, int(p.accel_forward_axis))
    raw_l = p.accel_left_sign * _pick(a, b, c, int(p.accel_left_axis))
    if not (math.isfinite(raw_f) and math.isfinite(raw_l)):
        return _record(diag, n, t, ACCEL, 0, nan, nan, nan, REJECT_NONFINITE)
    dta = max(t - f.t_accel_s, 0.0) if math.isfinite(f.t_accel_s) else 0.0
    f.t_accel_s = max(f.t_accel_s, t) if math.isfinite(f.t_accel_s) else t
    zf, zl = raw_f - f.accel_bias_forward_mps2, raw_l - f.accel_bias_left_mps2
    if max(abs(zf), abs(zl)) > p.still_max_accel_mps2:
        f.t_imu_motion_s = vibration_clock_after_motion(p.still_enabled, p.still_window_s, t, f.t_motion_s,
                                                        f.t_imu_motion_s)
        f.t_motion_s = max(f.t_motion_s, t)
    alpha = min(1.0, dta / p.still_vib_accel_tau_s)
    f.accel_mean_forward_mps2 += alpha * (zf - f.accel_mean_forward_mps2)
    f.accel_mean_left_mps2 += alpha * (zl - f.accel_mean_left_mps2)
    if max(abs(f.accel_mean_forward_mps2), abs(f.accel_mean_left_mps2)) > p.still_vib_max_accel_mps2:
        f.t_imu_motion_s = t
    if is_still(p.still_enabled, p.still_window_s, t, f.t_motion_s):
        alpha = min(1.0, dta / p.accel_bias_tau_s)
        f.accel_bias_forward_mps2 += alpha * (raw_f - f.accel_bias_forward_mps2)
        f.accel_bias_left_mps2 += alpha * (raw_l - f.accel_bias_left_mps2)
        zf, zl = raw_f - f.accel_bias_forward_mps2, raw_l - f.accel_bias_left_mps2
    turning_speed_update(f, p, dta)
    if p.accel_enabled <= 0:
        return _record(diag, n, t, ACCEL, 0, zf, nan, nan, REJECT_DISABLED)
    R = p.accel_noise_mps2 ** 2
    for axis in range(2):
        z = zf if axis == 0 else zl
        h, H = accel_axis(f.x, axis, p.accel_lever_x_m, p.accel_lever_y_m, p.accel_mount_yaw_rad)
        hu = innovation_variance(f.P, ACCEL_H_INDEX, H, f.u)
        S = hu + R
        if not variance_ok(S):
            n = _record(diag, n, t, ACCEL, axis, z, h, S, REJECT_NONFINITE)
            continue
        nis = (z - h) * (z - h) / S
        if nis > p.accel_chi2_gate:
            n = _record(diag, n, t, ACCEL, axis, z, h, S, REJECT_GATE)
            continue
        joseph_update(f.x, f.P, f.u, f.k, f.bh, ACCEL_H_INDEX, H, hu, z - h, huber_variance(R, S, nis, p.accel_huber_k))
        n = _record(diag, n, t, ACCEL, axis, z, h, S, ACCEPTED)
    return n


@njit(cache=True)
def update_mag(f, p, t, a, b, c, diag, n):
    """One magnetometer reading (raw board axes [T]) as a heading, the filter already predicted to ``t``."""
    nan = math.nan
    if p.mag_enabled <= 0:
        return _record(diag, n, t, MAG, 0, nan, nan, nan, REJECT_DISABLED)
    mx = _pick(a, b, c, int(p.mag_x_axis)) - p.mag_hard_iron_x_T
    my = _pick(a, b, c, int(p.mag_y_axis)) - p.mag_hard_iron_y_T
    cx = p.mag_soft_iron_00 * mx + p.mag_soft_iron_01 * my
    cy = p.mag_soft_iron_10 * mx + p.mag_soft_iron_11 * my
    if not (math.isfinite(cx) and math.isfinite(cy)) or (cx == 0.0 and cy == 0.0):
        return _record(diag, n, t, MAG, 0, nan, nan, nan, REJECT_NONFINITE)
    z = math.atan2(cy, cx)
    x = f.x
    h = x[YAW] + x[FRAME_YAW] + p.mag_heading_offset_rad
    innovation = wrap_angle(z - h)
    R = p.mag_noise_rad ** 2
    hu = innovation_variance(f.P, MAG_H_INDEX, (1.0, 1.0), f.u)
    S = hu + R
    if not variance_ok(S):
        return _record(diag, n, t, MAG, 0, z, h, S, REJECT_NONFINITE)
    if innovation * innovation / S > p.chi2_gate:
        return _record(diag, n, t, MAG, 0, z, h, S, REJECT_GATE)
    joseph_update(x, f.P, f.u, f.k, f.bh, MAG_H_INDEX, (1.0, 1.0), hu, innovation, R)
    return _record(diag, n, t, MAG, 0, z, h, S, ACCEPTED)


@njit(cache=True)
def update_tof(f, p, t, sensor, range_m, signal_kcps, status, diag, n):
    """One reading of ToF sensor ``sensor``, the filter already predicted to ``t``: validity,
    the ray-cast model, incidence, gate and cap, a Huber weight, re-acquisition, and the divergence
    detector."""
    nan = math.nan
    tofs = p.tofs
    z = corrected_range(range_m, tofs[sensor, TOF_BIAS], tofs[sensor, TOF_SCALE])
    if p.tof_enabled <= 0:
        reason = REJECT_DISABLED
    else:
        reason = tof_reading_reason(range_m, z, signal_kcps, status, p.status_ok[sensor], tofs[sensor, TOF_MIN_RANGE],
                                    tofs[sensor, TOF_MAX_RANGE], tofs[sensor, TOF_MIN_SIGNAL], f.x[YAW_RATE],
                                    p.tof_max_yaw_rate_radps)
    if reason != ACCEPTED:
        return _record(diag, n, t, TOF, sensor, z, nan, nan, reason)
    f.last_tof[sensor, 0] = z
    f.last_tof[sensor, 1] = t
    remember_tof(f, t, sensor, z)
    h, cos_inc, H = tof_range(f.x, p.tof_walls[sensor, :int(p.n_walls)], tofs[sensor, TOF_ANGLE], tofs[sensor, TOF_LEVER_X],
                              tofs[sensor, TOF_LEVER_Y], tofs[sensor, TOF_LATENCY])
    noise_m = tof_status_noise(status, p.status_ok[sensor], p.status_noise[sensor])
    R = tof_variance(noise_m, tofs[sensor, TOF_SCALE], tofs[sensor, TOF_INCIDENCE_NOISE], cos_inc,
                     tof_range_rate(H[0], H[1], H[2], f.x[VX], f.x[VY], f.x[YAW_RATE]), tofs[sensor, TOF_LATENCY_STD])
    hu = S = innovation = nan
    if math.isfinite(h):
        hu = innovation_variance(f.P, TOF_H_INDEX, H, f.u)
        S = hu + R
        innovation = z - h
    reason = tof_fit_reason(h, S, cos_inc, innovation, p.tof_cos_max_incidence, p.chi2_gate, p.tof_cap_m)
    if reason == ACCEPTED:
        joseph_update(f.x, f.P, f.u, f.k, f.bh, TOF_H_INDEX, H, hu, innovation,
                      huber_variance(R, S, innovation * innovation / S, p.tof_huber_k))
        f.tof_rejects = 0.0
        f.sensor_rejects[sensor] = 0.0
        confirm_trust(f, p, t)
        track_beam_steadiness(f.beams[sensor], t, z, noise_m, p.tof_steady_sigmas, H[0], H[1],
                              f.t_imu_motion_s)
    elif counts_as_lost(reason):
        f.tof_rejects += 1.0
        f.trusted[TRUSTED_CANDIDATE, TRUSTED_T] = math.nan
        if reason == REJECT_GATE and p.reacquire_sensor_after > 0:
            f.sensor_rejects[sensor] += 1.0
            if f.sensor_rejects[sensor] >= p.reacquire_sensor_after and f.tof_rejects < f.sensor_rejects[sensor]:
                widen_along_beam(f.P, H[0], H[1], innovation)
                f.sensor_rejects[sensor] = 0.0
        if f.tof_rejects >= p.reacquire_after:
            # A burst of disagreeing readings is the quickest sign of being lost: search too.
            if p.health_relocalize > 0 and t >= f.reinit_next_s:
                f.reinit_requested = 1.0
                f.reinit_next_s = t + p.health_sustain_s
            # Lost: every ToF reading for a while disagreed. Widen position and velocity uncertainty.
            P = f.P
            P[X, X] += p.reacquire_position_std_m ** 2
            P[Y, Y] += p.reacquire_position_std_m ** 2
            P[VX, VX] += p.reacquire_velocity_std_mps ** 2
            P[VY, VY] += p.reacquire_velocity_std_mps ** 2
            f.tof_rejects = 0.0
    n = _record(diag, n, t, TOF, sensor, z, h, S, reason)
    if feeds_health(reason):
        n = watch_health(f, p, t, health_nis(reason, innovation, S, p.chi2_gate), diag, n)
    return n


@njit(cache=True)
def remember_tof(f, t, sensor, z):
    """Write a valid ToF reading and the filter's motion (before its update: velocity in the sensors'
    frame, yaw rate) into the ring ``recent_tof``."""
    k = int(f.recent_tof_next)
    r = f.recent_tof[k]
    x = f.x
    c, s = math.cos(x[YAW] + x[FRAME_YAW]), math.sin(x[YAW] + x[FRAME_YAW])
    r[0], r[1], r[2] = t, sensor, z
    r[3], r[4], r[5] = c * x[VX] + s * x[VY], -s * x[VX] + c * x[VY], x[YAW_RATE]
    f.recent_tof_next = (k + 1) % RECENT_TOF_ROWS
    prev = f.recent_tof[(k - 1) % RECENT_TOF_ROWS]
    integrate_trusted(f.trusted[TRUSTED_CONFIRMED], prev, r)
    integrate_trusted(f.trusted[TRUSTED_CANDIDATE], prev, r)


@njit(cache=True)
def confirm_trust(f, p, t):
    """After an accepted ToF reading: the candidate trusted pose becomes the trusted one once
    ``reacquire_after`` readings in a row since it were accepted with the detector calm (a
    disagreeing reading drops it), and the pose now becomes the next candidate."""
    cand = f.trusted[TRUSTED_CANDIDATE]
    if f.diverging > 0 or f.mean_nis > p.health_diverging_nis:
        cand[TRUSTED_T] = math.nan
        return
    f.tof_accepts += 1.0
    if math.isfinite(cand[TRUSTED_T]) and f.tof_accepts < p.reacquire_after:
        return
    if math.isfinite(cand[TRUSTED_T]):
        copy_into(f.trusted[TRUSTED_CONFIRMED], cand)
    trust_pose(cand, t, f.x)
    f.tof_accepts = 0.0


@njit(cache=True, inline="always")
def trust_pose(trusted, t, x):
    """Make the filter's pose now (x, y, sensor heading) the last trusted one; no motion since."""
    trusted[TRUSTED_T], trusted[TRUSTED_X], trusted[TRUSTED_Y] = t, x[X], x[Y]
    trusted[TRUSTED_HEADING] = x[YAW] + x[FRAME_YAW]
    trusted[TRUSTED_DPSI] = trusted[TRUSTED_DX] = trusted[TRUSTED_DY] = 0.0


@njit(cache=True)
def integrate_trusted(trusted, prev, r):
    """Add the relative motion from ring row ``prev`` to row ``r`` to the motion since the trusted
    pose (trapezoid rule, midpoint heading, as :func:`arenaloc.estimator.health._relative_poses`)."""
    if not (math.isfinite(trusted[TRUSTED_T]) and math.isfinite(prev[0])) or prev[0] < trusted[TRUSTED_T]:
        return
    dt = r[0] - prev[0]
    rate = 0.5 * (prev[5] + r[5])
    mid = trusted[TRUSTED_DPSI] + 0.5 * rate * dt
    vf, vl = 0.5 * (prev[3] + r[3]), 0.5 * (prev[4] + r[4])
    trusted[TRUSTED_DX] += dt * (math.cos(mid) * vf - math.sin(mid) * vl)
    trusted[TRUSTED_DY] += dt * (math.sin(mid) * vf + math.cos(mid) * vl)
    trusted[TRUSTED_DPSI] += rate * dt


@njit(cache=True)
def watch_health(f, p, t, nis, diag, n):
    """Feed one ToF NIS to the divergence detector; returns the new diagnostics count.

    Keeps the moving mean (about ``nis_window`` readings) of NIS, clipped at the gate; flags
    divergence once the mean has stayed above ``diverging_mean_nis`` for ``sustain_s``, and
    convergence once it is below half of that. Asks for a relocalization (``reinit_requested``)
    when diverging, moving or still, if enabled, at most once per ``sustain_s``.
    """
    if not math.isfinite(nis):  # one NaN would stick in the moving mean for good
        return n
    f.mean_nis += (min(nis, p.chi2_gate) - f.mean_nis) / p.health_nis_window
    mean = f.mean_nis
    if mean > p.health_diverging_nis:
        if not math.isfinite(f.t_nis_high_s):
            f.t_nis_high_s = t
        if f.diverging <= 0 and t - f.t_nis_high_s >= p.health_sustain_s:
            f.diverging = 1.0
            n = _record(diag, n, t, HEALTH, 0, mean, math.nan, math.nan, DIVERGING)
    else:
        f.t_nis_high_s = math.nan
        if f.diverging > 0 and mean < 0.5 * p.health_diverging_nis:
            f.diverging = 0.0
            n = _record(diag, n, t, HEALTH, 0, mean, math.nan, math.nan, CONVERGED)
    if f.diverging > 0 and p.health_relocalize > 0 and t >= f.reinit_next_s:
        f.reinit_requested = 1.0
        f.reinit_next_s = t + p.health_sustain_s
    return n


# ---------------------------------------------------------------------------------- covariance health
@njit(cache=True, inline="always")
def covariance_is_sound(P):
    """Cheap necessary conditions for a covariance: finite non-negative diagonal and every 2x2
    principal minor non-negative (``P_ij^2 <= P_ii P_jj``, with rounding slack). ``P`` is
    symmetric by construction (every predict and update ends by mirroring its upper triangle).

    Branch-free, so that it costs a few per cent of a step: NaN fails every comparison, and an
    infinite entry fails the diagonal test (``inf - inf`` is NaN) or its minor.
    """
    ok = True
    for i in range(N_FILTER):
        d = P[i, i]
        ok = ok & (d >= 0.0) & (d - d == 0.0)
    for i in range(N_FILTER):
        for j in range(i + 1, N_FILTER):
            ok = ok & (P[i, j] * P[i, j] <= P[i, i] * P[j, j] * (1.0 + 1e-9) + 1e-300)
    return ok


# ---------------------------------------------------------------------------------- one reading, a whole log
@njit(cache=True)
def predict_update(f, p, kind, sensor, t, a, b, c, d, diag, n):
    """:func:`step` on the unboxed memory ``f`` and model ``p``: the step every path runs (the
    batch loop, the smoother's forward pass, the live filter), writing diagnostics from ``n``."""
    nan = math.nan
    if not math.isfinite(t):
        n = _record(diag, n, t, kind, sensor, nan, nan, nan, REJECT_NONFINITE)
    elif t < f.t_s:
        n = _record(diag, n, t, kind, sensor, nan, nan, nan, REJECT_LATE)
    else:
        dt = t - f.t_s
        if dt > 0:
            predict(f.x, f.P, p, dt)
            f.t_s = t
        if kind == GYRO:
            n = update_gyro(f, p, t, a, b, c, diag, n)
        elif kind == ACCEL:
            n = update_accel(f, p, t, a, b, c, diag, n)
        elif kind == MAG:
            n = update_mag(f, p, t, a, b, c, diag, n)
        else:
            n = update_tof(f, p, t, sensor, a, c, d, diag, n)
        # Every update can move the position (through its correlations); the robot stays inside.
        keep_inside(f.x, p)
    if not covariance_is_sound(f.P):
        f.repair_requested = 1.0
    return n


@njit(cache=True)
def step(state, model, kind, sensor, t, a, b, c, d, diag, n):
    """Apply one reading: predict to ``t``, then update. Returns the new diagnostics count.

    ``state`` is the filter memory (:func:`initial_memory`), ``model`` the :func:`model_record`;
    ``a, b, c`` are a three-axis reading's board axes, or for ToF ``a`` the range, ``c`` the
    signal and ``d`` the status. A reading before the filter's time is not applied
    (``REJECT_LATE``). After the update the position is kept inside the arena. Each diagnostic
    row is ``t, kind, sensor, z, h, S, reason``. The covariance is checked after every reading
    (:func:`covariance_is_sound`); should it ever fail, ``repair_requested`` is set, and the
    caller repairs it (:func:`arenaloc.estimator.common.repair_covariance`, by
    :meth:`arenaloc.estimator.filter.Estimator.serve_requests`) before the next reading.
    """
    f = state[0]
    return copy_rows(f.rows, predict_update(f, model[0], kind, sensor, t, a, b, c, d, f.rows, 0), diag, n)


@njit(cache=True)
def run(ev_t, ev_kind, ev_sensor, ev_v, rows_t, state, model, X_out, P_out, frame_out, diag, covariance_mode,
        i0, j0, n0):
    """The batch loop: every event in order; the estimate at every row time.

    Starts at row ``i0`` and event ``j0`` with ``n0`` diagnostic rows written. ``covariance_mode``:
    2 stores full 8x8 covariances, 1 only their diagonal (in ``P_out[:, 0]``), 0 none. Returns
    ``(n, i, j)``: diagnostic rows written, and the row and event to resume from when the loop
    stopped early, because the filter asked for a re-initialisation or a covariance repair or
    ``diag`` has fewer than :data:`DIAG_HEADROOM` free rows left (``i == len(rows_t)`` when done).
    """
    f = state[0]
    p = model[0]
    n = n0
    j = j0
    m = ev_t.shape[0]
    for i in range(i0, rows_t.shape[0]):
        t_row = rows_t[i]
        while j < m and ev_t[j] <= t_row:
            k = predict_update(f, p, ev_kind[j], ev_sensor[j], ev_t[j], ev_v[j, 0], ev_v[j, 1], ev_v[j, 2], ev_v[j, 3], f.rows, 0)
            n = copy_rows(f.rows, k, diag, n)
            j += 1
            if f.reinit_requested > 0 or f.repair_requested > 0 or n > diag.shape[0] - DIAG_HEADROOM:
                return n, i, j
        write_row(f, p, t_row, X_out, P_out, frame_out, i, covariance_mode)
    return n, rows_t.shape[0], j


@njit(cache=True)
def gather_events(order, t, values, part_end, part_kind, part_sensor):
    """The event list in time order, in one pass: the times, kinds, sensors and values (M, 4) of
    the concatenated readings ``t``, ``values`` at ``order``, where reading ``i`` belongs to the first
    part (stream) whose ``part_end`` exceeds ``i`` and has its ``part_kind`` and ``part_sensor``."""
    m = order.shape[0]
    t_out, v_out = np.empty(m), np.empty((m, 4))
    kind, sensor = np.empty(m, np.int64), np.empty(m, np.int64)
    for j in range(m):
        src = order[j]
        part = 0
        while src >= part_end[part]:
            part += 1
        t_out[j], kind[j], sensor[j] = t[src], part_kind[part], part_sensor[part]
        for col in range(4):
            v_out[j, col] = values[src, col]
    return t_out, kind, sensor, v_out


@njit(cache=True)
def events_on_rows(clock, masks, values, col_start, part_kind, part_sensor):
    """The event list of streams that share one timebase, row by row: at row ``i`` (time
    ``clock[i]``), each part (stream) ``s`` whose ``masks[s, i]`` is set, in the parts' order, gives
    an event with its ``part_kind``, ``part_sensor`` and its columns of ``values[i]``
    (``col_start[s]`` to ``col_start[s + 1]``, padded with NaN to 4). Returns
    ``(ok, t, kind, sensor, values)``.

    The streams come as one table (``masks`` (P, N), ``values`` (N, columns)), not a tuple of
    arrays, whose numba type would change with the number of streams and recompile this for every
    robot with another sensor count.

    With ``clock`` strictly increasing this is the stable time sort :func:`gather_events` makes of
    the same readings, in one pass and without sorting; otherwise (equal or NaN times, where that sort
    puts each part's readings first) ``ok`` is False and nothing else is returned.
    """
    n, n_parts = clock.shape[0], masks.shape[0]
    for i in range(1, n):
        if not clock[i] > clock[i - 1]:
            return False, clock[:0], part_kind[:0], part_kind[:0], np.empty((0, 4))
    if n > 0 and not math.isfinite(clock[0]):
        return False, clock[:0], part_kind[:0], part_kind[:0], np.empty((0, 4))
    m = 0
    for s in range(n_parts):
        for i in range(n):
            m += masks[s, i]
    t_out, v_out = np.empty(m), np.empty((m, 4))
    kind, sensor = np.empty(m, np.int64), np.empty(m, np.int64)
    j = 0
    for i in range(n):
        for s in range(n_parts):
            if masks[s, i]:
                t_out[j], kind[j], sensor[j] = clock[i], part_kind[s], part_sensor[s]
                c0, w = col_start[s], col_start[s + 1] - col_start[s]
                for col in range(4):
                    v_out[j, col] = values[i, c0 + col] if col < w else math.nan
                j += 1
    return True, t_out, kind, sensor, v_out


@njit(cache=True)
def wrap_column(X, col):
    """``X[:, col]`` wrapped to (-pi, pi] in place (:func:`rules.wrap_angle`)."""
    for i in range(X.shape[0]):
        X[i, col] = wrap_angle(X[i, col])


#: Rows per block of :func:`diagnostic_columns_in_place` (a block's 7 x 512 words fit in the L1 cache).
_TRANSPOSE_BLOCK_ROWS = 512


@njit(cache=True)
def diagnostic_columns_in_place(values, bits):
    """Diagnostic rows (M, 7) as their columns, in the table's own memory: the (M, 7) rows, given as the flat
    float view ``values`` and int64 view ``bits`` of one C-contiguous block, become its 7 columns
    of M (column ``c`` at ``[c M, (c + 1) M)``), ``kind``, ``sensor`` and ``reason`` as int64 bits.

    A 1 h log's table is 70 MB: a copy into new columns held it twice at the batch run's peak.
    The int columns are converted where they are (``int()``, truncating as NumPy's ``astype`` does); then
    the table is transposed in place, blocked so that it streams through the cache: each block of
    B rows is transposed into its own place (7 runs of B), which makes the table a (M / B) x 7
    matrix of B-word runs, transposed by following the cycles of the permutation ``r 7 + c -> c Q
    + r`` run by run; the last M mod B rows wait in a scratch and each column is moved to its
    place. Every word is moved as int64: bits unchanged.
    """
    n = bits.size
    m = n // 7
    for r in range(m):
        for c in (1, 2, 6):
            bits[r * 7 + c] = int(values[r * 7 + c])
    b = _TRANSPOSE_BLOCK_ROWS
    q = m // b
    rest = m - q * b
    tail = bits[q * b * 7:].copy()  # the last rows, (rest, 7)
    scratch = np.empty(7 * b, np.int64)
    for k in range(q):  # each block (b, 7) -> (7, b) where it is
        at = k * b * 7
        copy_into(scratch, bits[at:at + 7 * b])
        for r in range(b):
            for c in range(7):
                bits[at + c * b + r] = scratch[r * 7 + c]
    moved = np.zeros(7 * q, np.bool_)
    carry, swap = np.empty(b, np.int64), np.empty(b, np.int64)
    for first in range(7 * q):  # runs: (q, 7) -> (7, q)
        if moved[first]:
            continue
        p = first
        copy_into(carry, bits[p * b:(p + 1) * b])
        while True:
            dest = (p % 7) * q + p // 7
            copy_into(swap, bits[dest * b:(dest + 1) * b])
            copy_into(bits[dest * b:(dest + 1) * b], carry)
            copy_into(carry, swap)
            moved[dest] = True
            p = dest
            if p == first:
                break
    for c in range(6, -1, -1):  # column c from [c q b, (c + 1) q b) to [c m, c m + q b), then its last rows
        if rest:
            for i in range(q * b - 1, -1, -1):  # backwards: the move is to the right, over itself
                bits[c * m + i] = bits[c * q * b + i]
            for r in range(rest):
                bits[c * m + q * b + r] = tail[r * 7 + c]


@njit(cache=True)
def tof_model(x, H, walls, angle, lever_x, lever_y, latency):
    """Predicted range of a ToF sensor and its dense Jacobian (into ``H``); returns ``(range, cos_inc)``.

    For callers outside the filter loop (the start search); see :func:`arenaloc.estimator.models.tof_range`.
    """
    r, cos_inc, values = tof_range(x, walls, angle, lever_x, lever_y, latency)
    for i in range(N_FILTER):
        H[i] = 0.0
    for k in range(len(TOF_H_INDEX)):
        H[TOF_H_INDEX[k]] = values[k]
    return r, cos_inc
