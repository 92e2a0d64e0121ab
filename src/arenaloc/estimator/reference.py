"""The reference filter: the EKF written as the textbook writes it, for reading and for testing.

Dense matrices: the prediction ``F P F^T + Q`` and the Joseph-form update
``(I - K H) P (I - K H)^T + K R K^T`` with ``K = P H^T / S`` are the primitives of
:mod:`arenaloc.estimator.textbook`, with ``F``, ``Q`` and every ``H`` from
:mod:`arenaloc.estimator.models`; the heuristics around them (gates, stillness, health) are
restated here as the compiled filter applies them. It is slow (tens of microseconds per reading) and exists so
that the compiled filter (:mod:`arenaloc.estimator.kernels`, used by
:class:`arenaloc.estimator.filter.Estimator` and the batch runner) can be checked against
something obviously right: tests hold the two to 1e-9 on every real log, driving it through
:func:`arenaloc.estimator.batch.run_streaming`. ``arenaloc bench`` times it as the plain-Python
baseline, and with FilterPy's algebra in its primitives as the FilterPy one
(:mod:`arenaloc.bench`). Same API as :class:`~arenaloc.estimator.filter.Estimator`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence

import numpy as np

from ..arena import Arena, free_space_sides, inward_normals, sensor_walls
from ..config import EstimatorConfig
from . import health, models, rules, textbook
from .kernels import (GYRO_MEAN_WEIGHT, RECENT_TOF_ROWS, TRUSTED_FIELDS, ZUPT_RATE_SIGMAS, integrate_trusted,
                      min_beam_spread, trust_pose)
from .common import Diagnostic, initial_state, repair_covariance
from .state import (
    ACCEL,
    ACCEPTED,
    AX,
    AY,
    CONVERGED,
    COVARIANCE_REPAIRED,
    DIVERGING,
    GYRO,
    HEALTH,
    MAG,
    REINITIALISED,
    RELOCALIZATION_AMBIGUOUS,
    FRAME_YAW,
    GYRO_BIAS,
    N_FILTER,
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


def covariance_is_sound(P: np.ndarray) -> bool:
    """Finite, non-negative diagonal, every 2x2 principal minor non-negative (with the slack of
    :func:`arenaloc.estimator.kernels.covariance_is_sound`, which this restates densely)."""
    d = np.diag(P)
    if not (np.all(np.isfinite(P)) and np.all(d >= 0.0)):
        return False
    return bool(np.all(P * P <= np.outer(d, d) * (1.0 + 1e-9) + 1e-300))


def _checks_covariance(update: Callable) -> Callable:
    """Decorate an ``update_*`` method as the compiled ``step`` frames each update: a non-finite or
    late time is recorded and not applied, otherwise the filter is predicted to the reading's time
    first and its position kept inside the arena after it; then the covariance is checked."""
    kind = {"update_gyro": GYRO, "update_accel": ACCEL, "update_mag": MAG, "update_tof": TOF}[update.__name__]

    @functools.wraps(update)
    def checked(self: ReferenceEstimator, t_s: float, *args: object, **kwargs: object) -> None:
        t_s = float(t_s)
        sensor = int(args[0]) if kind == TOF else 0
        if not math.isfinite(t_s):
            self._record(t_s, kind, sensor, math.nan, math.nan, math.nan, REJECT_NONFINITE)
        elif t_s < self.t_s:
            self._record(t_s, kind, sensor, math.nan, math.nan, math.nan, REJECT_LATE)
        else:
            self.predict(t_s)
            update(self, t_s, *args, **kwargs)
            self.x = self._inside_arena(self.x)  # every update can move the position
        self._check_covariance()

    return checked


class ReferenceEstimator:
    """Reference (dense, uncompiled) EKF over gyro, accelerometer, magnetometer and ToF readings.

    Parameters
    ----------
    config : EstimatorConfig
        Noise, geometry, gates (see :mod:`arenaloc.config`).
    t0_s : float
        Time of the initial state.
    x0 : sequence of 3, 8 or 10 floats
        Initial pose ``(x_m, y_m, yaw_rad)`` (velocities and accelerations zero) or a full state.
    P0 : ndarray (10, 10), optional
        Initial covariance; default from ``config.init``.
    frame_yaw_offset_rad : float
        Yaw of the ToF sensors' frame relative to the frame the state is expressed in. Zero when
        the filter starts from its own heading search; when it starts from an external pose
        (motion capture), the two frames differ by however the rigid body was defined
        (see :func:`arenaloc.estimator.init.frame_yaw_offset`).

    Attributes
    ----------
    x : ndarray (10,)
        State at time ``t_s``: ``[x, vx, ax, y, vy, ay, yaw, yaw_rate, frame_yaw, gyro_bias]``
        (see :mod:`arenaloc.estimator.state`).
    P : ndarray (10, 10)
        Its covariance.
    accel_bias_mps2 : ndarray (2,)
        Current forward and left accelerometer bias (likewise re-estimated while still: it
        changes with the board's tilt from run to run).
    last : Diagnostic or None
        What the last reading did.
    """

    def __init__(self, config: EstimatorConfig, t0_s: float, x0: Sequence[float],
                 P0: np.ndarray | None = None, frame_yaw_offset_rad: float = 0.0) -> None:
        self.config = config
        self.walls = Arena.from_config(config.arena).walls
        self._bounds = Arena(self.walls).bounds
        self._sides = free_space_sides(config.arena)
        self._inward = inward_normals(self.walls, self._sides)
        self._tof_walls = sensor_walls(self.walls, config.arena, config.tof.sensors)
        self.x, self.P = initial_state(config, x0, P0, frame_yaw_offset_rad)
        self.t_s = float(t0_s)
        self.accel_bias_mps2 = np.array([config.accel.bias_forward_mps2, config.accel.bias_left_mps2])
        self.last: Diagnostic | None = None
        self.diagnostics: list[Diagnostic] | None = None
        # Stillness detector: exponential moving statistics over ~window_s.
        self._t_motion = float(t0_s)
        self._t_acc = math.nan
        self._gyro_mean = math.nan  # moving mean of gyro readings: is the rate steady?
        self._sensors = config.tof.sensors
        self._limits = [config.tof.limits(s) for s in self._sensors]
        self._tof_rejects = 0
        self._sensor_rejects = [0] * len(self._sensors)  # each sensor's gated-out readings in a row
        # Divergence detector (see HealthConfig) and the latest valid range of each ToF sensor.
        self.mean_nis = 1.0
        self.diverging = False
        self._t_nis_high = math.nan
        self._reinit_next = -math.inf
        self._last_ranges = np.full((len(self._sensors), 2), math.nan)
        # The latest valid ToF readings and the motion at each, a ring (RECENT_TOF_ROWS).
        self._recent_tof = np.full((RECENT_TOF_ROWS, 6), math.nan)
        self._recent_next = 0
        # The last trusted pose and the motion since (kernels.TRUSTED_FIELDS), accepted ToF readings in a row.
        self._trusted = np.full((2, TRUSTED_FIELDS), math.nan)
        self._tof_accepts = 0
        self._relocalize_requested = False
        #: Every relocalization this filter ran (:class:`arenaloc.estimator.health.Relocalization`).
        self.relocalizations: list[health.Relocalization] = []
        # Stillness under vibration: the IMU's moving means, the last time they showed motion, and
        # each ToF beam's steadiness record (rules.track_beam_steadiness).
        self._accel_mean = np.zeros(2)
        self._t_imu_motion = float(t0_s)
        self._beams = np.zeros((len(self._sensors), rules.BEAM_FIELDS))
        self._beams[:, rules.BEAM_T_MOVED] = self._beams[:, rules.BEAM_T_SEEN] = -math.inf

    # ------------------------------------------------------------------ prediction
    def transition(self, dt: float, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``F`` and ``Q`` over ``dt`` seconds, at most :data:`models.MAX_PREDICT_S` (:func:`models.process_model`
        caps it, for ``F`` and ``Q`` alike: not capped again here); a frame offset held fixed
        (``P[FRAME_YAW, FRAME_YAW] == 0``) stays fixed."""
        p = self.config.process
        return models.process_model(dt, p.velocity_damping_tau_s, p.accel_damping_tau_s,
                                    p.jerk_psd_m2ps5, p.yaw_accel_psd_rad2ps3, p.position_psd_m2ps,
                                    p.frame_yaw_psd_rad2ps if P[FRAME_YAW, FRAME_YAW] > 0 else 0.0,
                                    p.gyro_bias_psd_rad2ps3)

    def _propagate(self, x: np.ndarray, P: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """:func:`textbook.predict` with this step's ``F`` and ``Q``; the position kept inside the arena."""
        x, P = textbook.predict(x, P, *self.transition(dt, P))
        return self._inside_arena(x), 0.5 * (P + P.T)

    def predict(self, t_s: float) -> None:
        """Move the state forward to ``t_s`` (no-op if ``t_s`` is not after the current time)."""
        dt = t_s - self.t_s
        if dt > 0:
            self.x, self.P = self._propagate(self.x, self.P, dt)
            self.t_s = t_s

    def state_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance predicted to ``t_s`` without changing the filter."""
        dt = t_s - self.t_s
        if dt > 0:
            return self._propagate(self.x, self.P, dt)
        return self.x.copy(), self.P.copy()

    # ------------------------------------------------------------------ updates
    def _record(self, t_s: float, kind: int, sensor: int, z: float, h: float, S: float, reason: int) -> None:
        row = Diagnostic(t_s, kind, sensor, z, h, S, reason)
        if kind != HEALTH:  # as Estimator.last: what the reading did; health events go to diagnostics only
            self.last = row
        if self.diagnostics is not None:
            self.diagnostics.append(row)

    @property
    def gyro_bias_radps(self) -> float:
        """Current estimate of the gyro bias [rad/s] (the ``gyro_bias`` state)."""
        return float(self.x[GYRO_BIAS])

    def scalar_update(self, innovation: float, H: np.ndarray, R: float, late_rate_s: float = 0.0) -> None:
        """Joseph-form update; ``late_rate_s``: the reading is the yaw rate that long before its
        time, so the heading's gain gains :func:`rules.late_rate_yaw_gain`.

        Every reading's and pseudo-measurement's update goes through here, so a subclass can do
        the Kalman algebra its own way by overriding it (``arenaloc bench``'s FilterPy baseline does)."""
        S = textbook.innovation_variance(self.P, H, R)
        if not (math.isfinite(S) and S > 0.0 and math.isfinite(innovation)):
            return
        K = textbook.kalman_gain(self.P, H, S)
        K[YAW] += rules.late_rate_yaw_gain(late_rate_s, float(K[YAW_RATE]))
        self.x, P = textbook.joseph_form(self.x, self.P, K, H, R, innovation)
        self.P = 0.5 * (P + P.T)

    def _check_covariance(self) -> None:
        """Repair the covariance if it fails :func:`covariance_is_sound`, with a health row."""
        if covariance_is_sound(self.P):
            return
        self.P, smallest = repair_covariance(np.asarray(self.P, dtype=float))
        self._record(self.t_s, HEALTH, 0, smallest, math.nan, math.nan, COVARIANCE_REPAIRED)

    def _innovation_variance(self, H: np.ndarray, R: float) -> float:
        return textbook.innovation_variance(self.P, H, R)

    @_checks_covariance
    def update_gyro(self, t_s: float, rate_radps: Sequence[float]) -> None:
        """Apply one gyroscope reading (raw board axes, rad/s)."""
        g = self.config.gyro
        raw = g.sign * g.scale * float(rate_radps[g.axis])
        if not math.isfinite(raw):
            self._record(t_s, GYRO, 0, raw, math.nan, math.nan, REJECT_NONFINITE)
            return
        if abs(raw) > g.max_rate_radps:
            self._record(t_s, GYRO, 0, raw, math.nan, math.nan, REJECT_RANGE)
            return
        # Recorded bias-corrected (z = raw - bias, h = yaw rate); the update is raw vs rate + bias.
        bias = float(self.x[GYRO_BIAS])
        if abs(raw - bias) > self.config.stillness.max_gyro_radps:
            self._restart_vibration_clock(t_s)
            self._t_motion = max(self._t_motion, t_s)
        h, H = models.gyro_model(self.x)
        R = g.noise_radps**2
        S = self._innovation_variance(H, R)
        if not (math.isfinite(S) and S > 0.0):
            self._record(t_s, GYRO, 0, raw - bias, h - bias, S, REJECT_NONFINITE)
            return
        mean = self._gyro_mean if math.isfinite(self._gyro_mean) else raw
        at_rest = abs(raw - mean) <= ZUPT_RATE_SIGMAS * g.noise_radps
        self._gyro_mean = mean + GYRO_MEAN_WEIGHT * (raw - mean)
        if abs(self._gyro_mean - bias) > self.config.stillness.vibration_max_gyro_radps:
            self._t_imu_motion = t_s  # (re-)arms the vibrating test: see rules.vibration_clock_after_motion
        self.scalar_update(raw - h, H, R, g.latency_s)
        self._record(t_s, GYRO, 0, raw - bias, h - bias, S, ACCEPTED)
        quiet = self.is_still(t_s)  # vibrating stillness leaves the yaw rate to the gyro (see kernels)
        if quiet or self.is_still_vibrating(t_s):
            self._apply_zupt(t_s, at_rest and quiet)

    @_checks_covariance
    def update_accel(self, t_s: float, accel_mps2: Sequence[float]) -> None:
        """Apply one accelerometer reading (raw board axes, m/s^2)."""
        a = self.config.accel
        raw = np.array([a.forward_sign * float(accel_mps2[a.forward_axis]),
                        a.left_sign * float(accel_mps2[a.left_axis])])
        if not np.all(np.isfinite(raw)):
            self._record(t_s, ACCEL, 0, math.nan, math.nan, math.nan, REJECT_NONFINITE)
            return
        dt = max(t_s - self._t_acc, 0.0) if math.isfinite(self._t_acc) else 0.0
        self._t_acc = max(self._t_acc, t_s) if math.isfinite(self._t_acc) else t_s
        z = raw - self.accel_bias_mps2
        st = self.config.stillness
        if float(np.max(np.abs(z))) > st.max_accel_mps2:
            self._restart_vibration_clock(t_s)
            self._t_motion = max(self._t_motion, t_s)
        self._accel_mean = self._accel_mean + min(1.0, dt / st.vibration_accel_tau_s) * (z - self._accel_mean)
        if float(np.max(np.abs(self._accel_mean))) > st.vibration_max_accel_mps2:
            self._t_imu_motion = t_s
        if self.is_still(t_s):
            alpha = min(1.0, dt / self.config.stillness.accel_bias_adapt_tau_s)
            self.accel_bias_mps2 = self.accel_bias_mps2 + alpha * (raw - self.accel_bias_mps2)
            z = raw - self.accel_bias_mps2
        self.update_turning_speed(dt)
        if not a.enabled:
            self._record(t_s, ACCEL, 0, float(z[0]), math.nan, math.nan, REJECT_DISABLED)
            return
        R = a.noise_mps2**2
        for i in range(2):
            h, H = models.accel_model(self.x, a.lever_x_m, a.lever_y_m, math.radians(a.mount_yaw_deg))
            S = self._innovation_variance(H[i], R)
            if not (math.isfinite(S) and S > 0.0):
                self._record(t_s, ACCEL, i, float(z[i]), float(h[i]), S, REJECT_NONFINITE)
                continue
            nis = (z[i] - h[i]) ** 2 / S
            if nis > self.config.gating.accel_chi2_gate:
                self._record(t_s, ACCEL, i, float(z[i]), float(h[i]), S, REJECT_GATE)
                continue
            R_eff = rules.huber_variance(R, S, nis, self.config.gating.accel_huber_k)
            self.scalar_update(z[i] - h[i], H[i], R_eff)
            self._record(t_s, ACCEL, i, float(z[i]), float(h[i]), S, ACCEPTED)

    def update_turning_speed(self, dt_s: float) -> None:
        """While turning, zero velocity per world axis (``process.turning_speed_std_mps``; see
        :func:`arenaloc.estimator.rules.turning_speed_variance`)."""
        pr = self.config.process
        for i in (VX, VY):
            R = rules.turning_speed_variance(pr.turning_speed_std_mps, pr.turning_speed_tau_s, dt_s,
                                             float(self.x[YAW_RATE]), pr.turning_min_rate_radps, float(self.x[i]),
                                             float(self.P[i, i]), pr.turning_speed_huber_k)
            if math.isinf(R):
                return
            self.scalar_update(-float(self.x[i]), models.dense_row((i,), (1.0,)), R)

    @_checks_covariance
    def update_mag(self, t_s: float, field_T: Sequence[float]) -> None:
        """Apply one magnetometer reading (raw board axes, tesla) as a heading, if enabled."""
        m = self.config.mag
        if not m.enabled:
            self._record(t_s, MAG, 0, math.nan, math.nan, math.nan, REJECT_DISABLED)
            return
        v = np.array([float(field_T[m.x_axis]), float(field_T[m.y_axis])]) - np.array(m.hard_iron_T)
        with np.errstate(invalid="ignore"):  # an infinite reading: rejected just below as non-finite
            v = np.array(m.soft_iron).reshape(2, 2) @ v
        if not np.all(np.isfinite(v)) or not np.any(v):
            self._record(t_s, MAG, 0, math.nan, math.nan, math.nan, REJECT_NONFINITE)
            return
        z = math.atan2(v[1], v[0])
        h, H = models.mag_model(self.x, m.heading_offset_rad)
        innovation = rules.wrap_angle(z - h)
        R = m.noise_rad**2
        S = self._innovation_variance(H, R)
        if not (math.isfinite(S) and S > 0.0):
            self._record(t_s, MAG, 0, z, h, S, REJECT_NONFINITE)
            return
        if innovation**2 / S > self.config.gating.chi2_gate:
            self._record(t_s, MAG, 0, z, h, S, REJECT_GATE)
            return
        self.scalar_update(innovation, H, R)
        self._record(t_s, MAG, 0, z, h, S, ACCEPTED)

    @_checks_covariance
    def update_tof(self, t_s: float, sensor: int, range_m: float, signal_kcps: float = math.inf,
                   status: float = 0.0) -> None:
        """Apply one reading of ToF sensor ``sensor`` (index into ``config.tof.sensors``)."""
        tof = self.config.tof
        spec = self._sensors[sensor]
        z = rules.corrected_range(float(range_m), spec.range_bias_m, spec.range_scale)
        if not tof.enabled:
            reason = REJECT_DISABLED
        else:
            lim = self._limits[sensor]
            reason = rules.tof_reading_reason(float(range_m), z, float(signal_kcps), float(status),
                                              np.array(lim.valid_status, dtype=float), lim.min_range_m,
                                              lim.max_range_m, lim.min_signal_kcps,
                                              float(self.x[YAW_RATE]), tof.max_yaw_rate_radps)
        if reason != ACCEPTED:
            self._record(t_s, TOF, sensor, z, math.nan, math.nan, reason)
            return
        self._last_ranges[sensor] = z, t_s
        # The velocity in the sensors' frame: R(heading)^T v.
        c, s = math.cos(self.x[YAW] + self.x[FRAME_YAW]), math.sin(self.x[YAW] + self.x[FRAME_YAW])
        forward, left = c * self.x[VX] + s * self.x[VY], -s * self.x[VX] + c * self.x[VY]
        self._recent_tof[self._recent_next] = (t_s, sensor, z, forward, left, self.x[YAW_RATE])
        for row in self._trusted:
            integrate_trusted(row, self._recent_tof[self._recent_next - 1], self._recent_tof[self._recent_next])
        self._recent_next = (self._recent_next + 1) % RECENT_TOF_ROWS
        h, H, cos_inc = models.tof_model(self.x, self._tof_walls[sensor], math.radians(spec.angle_deg),
                                         spec.lever_x_m, spec.lever_y_m, spec.latency_s)
        lim = self._limits[sensor]
        noise_m = rules.tof_status_noise(float(status), np.array(lim.valid_status, dtype=float),
                                         np.array(tof.status_noise_m(spec), dtype=float))
        R = rules.tof_variance(noise_m, spec.range_scale, spec.incidence_noise_m, cos_inc,
                               rules.tof_range_rate(float(H[X]), float(H[Y]), float(H[YAW]), float(self.x[VX]),
                                                    float(self.x[VY]), float(self.x[YAW_RATE])),
                               spec.latency_std_s)
        S = innovation = math.nan
        if math.isfinite(h):
            S = self._innovation_variance(H, R)
            innovation = z - h
        reason = rules.tof_fit_reason(h, S, cos_inc, innovation, math.cos(math.radians(tof.max_incidence_deg)),
                                      self.config.gating.chi2_gate, self.config.gating.tof_abs_cap_m)
        if reason == ACCEPTED:
            self.scalar_update(innovation, H, rules.huber_variance(R, S, innovation * innovation / S,
                                                                    self.config.gating.tof_huber_k))
            self._tof_rejects = 0
            self._sensor_rejects[sensor] = 0
            self._confirm_trust(t_s)
            rules.track_beam_steadiness(self._beams[sensor], t_s, z, noise_m,
                                        self.config.stillness.tof_steady_sigmas, float(H[X]), float(H[Y]),
                                        self._t_imu_motion)
        elif rules.counts_as_lost(reason):
            self._tof_rejects += 1
            self._trusted[1, 0] = math.nan
            after = self.config.gating.reacquire_sensor_after
            if reason == REJECT_GATE and after > 0:
                self._sensor_rejects[sensor] += 1
                if self._sensor_rejects[sensor] >= after and self._tof_rejects < self._sensor_rejects[sensor]:
                    rules.widen_along_beam(self.P, float(H[X]), float(H[Y]), innovation)
                    self._sensor_rejects[sensor] = 0
            if self._tof_rejects >= self.config.gating.reacquire_after:
                # A burst of disagreeing readings is the quickest sign of being lost: search too.
                self._request_relocalization(t_s)
                self._reacquire()
        self._record(t_s, TOF, sensor, z, h, S, reason)
        if rules.feeds_health(reason):
            self._watch_health(t_s, rules.health_nis(reason, innovation, S, self.config.gating.chi2_gate))
        if self._relocalize_requested:
            self._relocalize(t_s)

    def _confirm_trust(self, t_s: float) -> None:
        """The candidate trusted pose confirmed, the next taken (:func:`arenaloc.estimator.kernels.confirm_trust`)."""
        cand = self._trusted[1]
        if self.diverging or self.mean_nis > self.config.health.diverging_mean_nis:
            cand[0] = math.nan
            return
        self._tof_accepts += 1
        if math.isfinite(cand[0]) and self._tof_accepts < self.config.gating.reacquire_after:
            return
        if math.isfinite(cand[0]):
            self._trusted[0] = cand
        trust_pose(cand, t_s, self.x)
        self._tof_accepts = 0

    def _request_relocalization(self, t_s: float) -> None:
        """Ask for a relocalization (served after the reading), at most once per ``health.sustain_s``."""
        if self.config.health.relocalize and t_s >= self._reinit_next:
            self._reinit_next = t_s + self.config.health.sustain_s
            self._relocalize_requested = True

    def _relocalize(self, t_s: float) -> None:
        """Serve a relocalization request (see :func:`arenaloc.estimator.health.relocalize`)."""
        self._relocalize_requested = False
        self._check_covariance()  # as the compiled filter: its step checks before the relocalization
        found = health.relocalize(self.config, self.walls, self.x, self.P, self._recent_tof, t_s, self._trusted[0])
        self.relocalizations.append(found)
        if found.applied:
            self._record(t_s, HEALTH, 0, self.mean_nis, math.nan, math.nan, REINITIALISED)
            self.mean_nis, self._t_nis_high, self.diverging, self._tof_rejects = 1.0, math.nan, False, 0
        elif found.ambiguous:
            self._record(t_s, HEALTH, 0, len(found.hypotheses), math.nan, math.nan, RELOCALIZATION_AMBIGUOUS)

    def _watch_health(self, t_s: float, nis: float) -> None:
        """The divergence detector (see :class:`arenaloc.config.HealthConfig`), and the re-initialisation."""
        hc = self.config.health
        if not math.isfinite(nis):  # one NaN would stick in the moving mean for good
            return
        self.mean_nis += (min(nis, self.config.gating.chi2_gate) - self.mean_nis) / hc.nis_window
        if self.mean_nis > hc.diverging_mean_nis:
            if not math.isfinite(self._t_nis_high):
                self._t_nis_high = t_s
            if not self.diverging and t_s - self._t_nis_high >= hc.sustain_s:
                self.diverging = True
                self._record(t_s, HEALTH, 0, self.mean_nis, math.nan, math.nan, DIVERGING)
        else:
            self._t_nis_high = math.nan
            if self.diverging and self.mean_nis < 0.5 * hc.diverging_mean_nis:
                self.diverging = False
                self._record(t_s, HEALTH, 0, self.mean_nis, math.nan, math.nan, CONVERGED)
        if self.diverging:
            self._request_relocalization(t_s)

    def _reacquire(self) -> None:
        """Lost: every ToF reading for a while disagreed. Widen position and velocity uncertainty."""
        g = self.config.gating
        for index in (X, Y):
            self.P[index, index] += g.reacquire_position_std_m**2
        for index in (VX, VY):
            self.P[index, index] += g.reacquire_velocity_std_mps**2
        self._tof_rejects = 0

    # ------------------------------------------------------------------ stillness
    def is_still(self, t_s: float) -> bool:
        """Whether no gyro or accelerometer reading showed motion for ``stillness.window_s``."""
        st = self.config.stillness
        return bool(rules.is_still(float(st.enabled), st.window_s, t_s, self._t_motion))

    def _restart_vibration_clock(self, t_s: float) -> None:
        """A reading above the per-reading thresholds: :func:`arenaloc.estimator.rules.vibration_clock_after_motion`."""
        st = self.config.stillness
        self._t_imu_motion = float(rules.vibration_clock_after_motion(float(st.enabled), st.window_s, t_s,
                                                                      self._t_motion, self._t_imu_motion))

    def is_still_vibrating(self, t_s: float) -> bool:
        """Whether the robot stands still with the motors vibrating the IMU
        (:func:`arenaloc.estimator.rules.is_still_vibrating`)."""
        st = self.config.stillness
        return bool(rules.is_still_vibrating(float(st.enabled and st.vibration_enabled), st.vibration_window_s, t_s,
                                             self._t_imu_motion, self._beams, float(self.x[VX]), float(self.x[VY]),
                                             float(self.P[VX, VX]), float(self.P[VX, VY]), float(self.P[VY, VY]),
                                             st.zupt_velocity_noise_mps**2, st.vibration_velocity_chi2_gate,
                                             min_beam_spread(st.vibration_min_beam_angle_deg),
                                             st.vibration_max_unseen_speed_mps))

    def _apply_zupt(self, t_s: float, at_rest: bool) -> None:
        """Zero velocity and acceleration; zero yaw rate too if the gyro reading is ``at_rest``
        (see :data:`arenaloc.estimator.kernels.ZUPT_RATE_SIGMAS`)."""
        st = self.config.stillness
        updates = [(VX, st.zupt_velocity_noise_mps), (VY, st.zupt_velocity_noise_mps),
                   (AX, st.zupt_accel_noise_mps2), (AY, st.zupt_accel_noise_mps2)]
        if at_rest:
            updates.append((YAW_RATE, st.zupt_yaw_rate_noise_radps))
        for index, std in updates:
            H = np.zeros(N_FILTER)
            H[index] = 1.0
            self.scalar_update(-float(self.x[index]), H, std * std)
        self._record(t_s, STILL, 0, 0.0, math.nan, math.nan, ACCEPTED)

    def _inside_arena(self, x: np.ndarray) -> np.ndarray:
        """The state with its position kept inside the arena (outward velocity and acceleration stopped)."""
        x_min, x_max, y_min, y_max = self._bounds
        m = self.config.arena.margin_m
        x = np.array(x, dtype=float)
        rules.keep_inside_arena(x, x_min + m, x_max - m, y_min + m, y_max - m, self.walls, self._inward, self._sides, m)
        return x
