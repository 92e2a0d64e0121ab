"""``calibrate``: every calibration step on whatever logs are given, and the profile it yields.

Which log serves which step is decided from the data, not from file names:

* stationary segments are found in every log; the longest is the *still record* (gyro bias,
  white noise and Allan deviation; accelerometer gravity axis, rest biases and noise); the
  others show how well the biases repeat;
* the gyro's yaw axis comes from every log with ground truth where the robot turns;
* *rotation logs* (ground truth turning at least two full turns net) give the gyro scale factor
  and the magnetometer fit; other logs that turn at least a full turn in total give per-log
  scale cross-checks;
* every log with ground truth and driving gives the accelerometer's forward and left axes;
* every log with ground truth and ToF readings enters the ToF geometry fit (one heading offset
  per log), whose result also gives the ToF-to-ground-truth lag;
* in a rectangular arena, the same logs enter the rangefinder fit
  (:mod:`~arenaloc.calibration.rangefinders`): the walls as the beams see them, each sensor's
  offset, scale and latency, which status codes range well and how noisy each is. Its figures
  supersede the geometry fit's in the profile, which then maps the arena by its fitted outline.

A step whose data is missing is skipped (its part of the profile stays as in the base config).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..arena import Arena
from ..config import EstimatorConfig, TofSensor, config_to_toml, default_config
from ..errors import ArenalocError, InputError
from ..jsonutil import json_ready
from ..log import SensorLog
from .accel import AccelCalibration, calibrate_accel
from .common import Estimate
from .gyro import GyroCalibration, calibrate_gyro, net_rotation, total_rotation
from .mag import MagCalibration, calibrate_mag
from .stillness import StillnessSettings, detect_stationary
from .timing import LagScan, StreamRate, gyro_lag, lag_scan, stream_rates
from .rangefinders import RangefinderCalibration, calibrate_rangefinders
from .tof import TofCalibration, TofFitSettings, calibrate_tof
from .turning import TurningCalibration, turning_prior

#: Net ground-truth rotation [rad] that makes a log a rotation log.
ROTATION_LOG_NET_RAD = 4.0 * math.pi
#: Total rotation [rad] for a per-log gyro scale cross-check.
CHECK_LOG_TOTAL_RAD = 2.0 * math.pi
#: Stationary segments shorter than this [s] do not enter the bias repeatability.
MIN_REPEAT_SEGMENT_S = 2.0
#: A ToF lag (one exceeding two standard errors) or a gyro lag is written to the profile only above this [s].
MIN_LATENCY_S = 0.005


@dataclass(frozen=True, eq=False)
class Calibration:
    """The result of :func:`calibrate`: every step's figures, and the profile they make.

    Any step may be None when the logs given did not contain what it needs.
    """

    logs: tuple[str, ...]
    stationary: dict[str, list[tuple[float, float]]]
    still_record: tuple[str, tuple[float, float]] | None
    gyro: GyroCalibration | None
    accel: AccelCalibration | None
    mag: MagCalibration | None
    tof: TofCalibration | None
    lag: LagScan | None
    rates: tuple[StreamRate, ...]
    roles: dict[str, list[str]]
    base: EstimatorConfig | None = field(default=None, repr=False)
    gyro_lags: tuple[Estimate, ...] = ()
    ranges: RangefinderCalibration | None = None
    #: The speed while turning and its correlation time (:func:`~arenaloc.calibration.turning.turning_prior`):
    #: the profile's ``process.turning_speed_std_mps`` and ``turning_speed_tau_s``.
    turning: TurningCalibration | None = None

    # ----------------------------------------------------------------------------- profile
    def tof_latency_s(self) -> float:
        """Latency written to the profile: the scanned lag when clearly non-zero, else 0."""
        if self.lag is None or self.tof is None or not self.tof.well_conditioned:
            return 0.0
        b = self.lag.best
        if b.value > MIN_LATENCY_S and math.isfinite(b.std) and b.value > 2.0 * b.std:
            return float(b.value)
        return 0.0

    def gyro_latency_s(self) -> float:
        """Gyro latency the logs suggest (reported, not written to the profile: batch, live and
        replays model it alike, but it moves the shared logs' --init gt positions by up to 0.2 mm
        and is left to the user): the median of the per-log gyro lags
        (:func:`~arenaloc.calibration.timing.gyro_lag`; they differ between logs by more than
        their formal errors, so the median, not a weighted mean) when above :data:`MIN_LATENCY_S`,
        else 0."""
        lags = [e.value for e in self.gyro_lags if math.isfinite(e.value)]
        m = float(np.median(lags)) if lags else 0.0
        return m if m > MIN_LATENCY_S else 0.0

    @property
    def ranges_applied(self) -> bool:
        """Whether the rangefinder fit's figures go in the profile: it ran, and the logs determine
        it (:attr:`RangefinderCalibration.determined`: every sensor saw walls of both axes; one
        straight drive fixes no lever arm)."""
        return self.ranges is not None and self.ranges.determined

    def config_updates(self, base: EstimatorConfig) -> dict:
        """The keys calibration sets, as a nested dict over ``base``'s (sensor and geometry only)."""
        up: dict = {}
        if self.gyro is not None:
            up["gyro"] = self.gyro.config_values(base.gyro.scale)
        if self.accel is not None:
            up["accel"] = self.accel.config_values()
        if self.mag is not None:
            up["mag"] = self.mag.config_values()
        if self.turning is not None:
            up["process"] = self.turning.config_values()
        if self.tof is not None:
            t = self.tof
            sensors = []
            for spec in base.tof.sensors:
                d = spec.model_dump()
                if spec.stream in t.streams:
                    i = t.streams.index(spec.stream)
                    if t.well_conditioned:
                        d.update(angle_deg=float(t.angles_deg[i].value), lever_x_m=float(t.lever_x_m[i].value),
                                 lever_y_m=float(t.lever_y_m[i].value))
                    d["latency_s"] = self.tof_latency_s()
                    d["latency_std_s"] = 0.0  # the lag scan gives no spread (the rangefinder fit, applied, does)
                    if math.isfinite(t.noise_m[i].value) and t.noise_m[i].value > 0:
                        d["noise_m"] = float(t.noise_m[i].value)
                    if math.isfinite(t.bias_m[i].value):
                        d["range_bias_m"] = float(t.bias_m[i].value)
                sensors.append(d)
            up["tof"] = {"sensors": sensors}
            if t.signal_threshold_kcps is not None:
                up["tof"]["min_signal_kcps"] = float(t.signal_threshold_kcps)
            if t.well_conditioned and t.geometry.segments is None:
                x0, x1, y0, y1 = (float(w.value) for w in t.walls_m)
                up["arena"] = {"x_min_m": x0, "x_max_m": x1, "y_min_m": y0, "y_max_m": y1}
        if self.ranges_applied:
            ranges = self.ranges.config_updates()
            fitted = {s["stream"]: s for s in ranges["tof"]["sensors"]}
            sensors = up.get("tof", {}).get("sensors") or [spec.model_dump() for spec in base.tof.sensors]
            # A sensor's own status list replaces the shared valid_status codes for it.
            up.setdefault("tof", {})["sensors"] = [{**d, **fitted.get(d["stream"], {}),
                                                    **({"valid_status": None} if d["stream"] in fitted else {})}
                                                   for d in sensors]
            up["arena"] = ranges["arena"]
            up["gating"] = ranges["gating"]
            # The codes kept per sensor replace a signal threshold fitted to status-0 ranges alone.
            up["tof"].pop("min_signal_kcps", None)
        return up

    def to_config(self, base: EstimatorConfig | None = None) -> EstimatorConfig:
        """A complete profile: ``base`` (default: the one given to :func:`calibrate`, else the
        shipped profile) with the calibrated sensor and geometry values.

        Filter settings (process noise, gating, stillness, init, timing, ToF gates) are the
        base's, except the ToF updates' Huber threshold when the rangefinder fit finds
        heavy-tailed residuals (a property of the sensors) and the speed while turning and its
        correlation time (``process.turning_speed_*``, properties of the robot's base) where the
        logs turn. The accelerometer's noise is its
        noise while driving, where logs with ground truth drive (:func:`~arenaloc.calibration.accel.driving_noise`). A mapped arena in the base (outline, obstacles or explicit
        wall segments) is kept (only the bounds of a rectangular arena are calibrated). The rangefinder
        fit's mounting, response and arena outline go in where every sensor saw walls of both axes
        (:attr:`ranges_applied`); otherwise the older geometry fit's, and only where it is well
        conditioned (``tof.conditioning``); else the base's mounting geometry and arena stay.
        """
        base = base or self.base or default_config()
        data = base.model_dump()
        for section, values in self.config_updates(base).items():
            if section == "arena" and (base.arena.walls or base.arena.outline) and "outline" not in values:
                continue
            data[section] = {**data[section], **values}
        data["tof"]["sensors"] = tuple(TofSensor.model_validate(s) for s in data["tof"]["sensors"])
        data["notes"] = f"calibrated by arenaloc from {', '.join(self.logs)}"
        return EstimatorConfig.model_validate(data)

    def to_toml(self, base: EstimatorConfig | None = None) -> str:
        """TOML text of :meth:`to_config` (what :func:`arenaloc.config.load_config` reads back)."""
        return config_to_toml(self.to_config(base))

    # ----------------------------------------------------------------------------- summary
    def summary(self) -> dict:
        """Every figure with its uncertainty and source, JSON-ready."""
        tof = None
        if self.tof is not None:
            tof = self.tof.to_dict()
        return json_ready({
            "logs": list(self.logs),
            "roles": self.roles,
            "stationary_segments": {k: [list(s) for s in v] for k, v in self.stationary.items()},
            "segment_clock": "row clock of each log (SensorLog.t_s)",
            "still_record": None if self.still_record is None
            else {"log": self.still_record[0], "segment": list(self.still_record[1])},
            "gyro": None if self.gyro is None else self.gyro.to_dict(),
            "accel": None if self.accel is None else self.accel.to_dict(),
            "mag": None if self.mag is None else self.mag.to_dict(),
            "tof": tof,
            "timing": {"rates": [r.to_dict() for r in self.rates],
                       "tof_lag": None if self.lag is None else self.lag.to_dict(),
                       "tof_latency_in_profile_s": self.tof_latency_s(),
                       "gyro_lag_s": [e.to_dict() for e in self.gyro_lags],
                       "gyro_latency_suggested_s": self.gyro_latency_s()},
            "ranges": None if self.ranges is None else {**self.ranges.to_dict(), "applied": self.ranges_applied},
            "turning": None if self.turning is None else self.turning.to_dict(),
            "profile": self.config_updates(self.base or default_config()),
        })


def _segments(logs: list[SensorLog], settings: StillnessSettings) -> dict[str, list[tuple[float, float]]]:
    return {log.name: detect_stationary(log, settings) for log in logs}


#: A log with fewer finite gyro readings than this (1 s at 104 Hz) cannot be calibrated from.
MIN_GYRO_READINGS = 104


def calibrate(logs: list[SensorLog], base: EstimatorConfig | None = None,
              stillness: StillnessSettings = StillnessSettings(), tof_settings: TofFitSettings | None = None,
              leave_one_out: bool = True) -> Calibration:
    """Run every calibration step on ``logs`` (see the module docstring for who does what).

    ``base`` supplies the nominal ToF angles and range checks and is what
    :meth:`Calibration.to_config` starts from.
    """
    if not logs:
        raise ValueError("calibrate needs at least one log")
    names = [log.name for log in logs]
    if len(set(names)) != len(names):
        raise ArenalocError(f"two logs have the same name: {sorted({n for n in names if names.count(n) > 1})}; "
                            "calibration tells logs apart by name (rename one)")
    for log in logs:
        gyro = log.stream("gyro")
        readings = gyro.readings()[1] if gyro is not None else np.zeros((0, 3))
        if int(np.all(np.isfinite(readings), axis=1).sum()) < MIN_GYRO_READINGS:
            raise InputError(log.source or log.name, f"fewer than {MIN_GYRO_READINGS} finite gyro readings: "
                                                     "nothing to calibrate the gyro, axis or stillness from")
    cfg = base or default_config()
    if tof_settings is None:
        tof_settings = TofFitSettings(
            # A few degrees off a right angle is a mounting error to fit; further off, the layout's own angle.
            nominal_angles_deg=tuple(round(s.angle_deg / 90.0) * 90.0 if abs(s.angle_deg - round(s.angle_deg / 90.0) * 90.0)
                                     <= TofFitSettings.angle_tolerance_deg else s.angle_deg for s in cfg.tof.sensors),
            streams=tuple(s.stream for s in cfg.tof.sensors),
            min_range_m=cfg.tof.min_range_m, max_range_m=cfg.tof.max_range_m,
            valid_status=tuple(cfg.tof.valid_status),
            # A polygon, obstacles or explicit walls are a map to fit against; only a plain rectangle's walls are fitted.
            walls=tuple(tuple(float(v) for v in w) for w in Arena.from_config(cfg.arena).walls)
            if (cfg.arena.outline or cfg.arena.walls) else ())
    stationary = _segments(logs, stillness)
    records = [(log, seg) for log in logs for seg in stationary[log.name]]
    still = max(records, key=lambda r: r[1][1] - r[1][0]) if records else None
    gt_logs = [log for log in logs if log.ground_truth is not None]
    net = {log.name: abs(net_rotation(log)) for log in gt_logs}
    tot = {log.name: total_rotation(log) for log in gt_logs}
    rotation = [log for log in gt_logs if net[log.name] >= ROTATION_LOG_NET_RAD]
    checks = [log for log in gt_logs if log not in rotation and tot[log.name] >= CHECK_LOG_TOTAL_RAD]
    roles: dict[str, list[str]] = {
        "still": [] if still is None else [still[0].name],
        "rotation": [log.name for log in rotation],
        "gyro_scale_checks": [log.name for log in checks],
        "ground_truth": [log.name for log in gt_logs],
    }

    gyro_logs = [log for log in logs if log.stream("gyro") is not None]
    gyro = None
    if gyro_logs:
        others = [(log, seg) for log, seg in records
                  if (still is None or (log, seg) != still) and seg[1] - seg[0] >= MIN_REPEAT_SEGMENT_S]
        gyro = calibrate_gyro(still[0] if still else None, still[1] if still else None, gyro_logs, rotation, checks,
                              others, fallback=(cfg.gyro.axis, cfg.gyro.sign))

    tof = lag = ranges = None
    tof_logs = [log for log in gt_logs if any(log.stream(s) is not None for s in tof_settings.streams)]
    if tof_logs:
        try:
            tof = calibrate_tof(tof_logs, tof_settings, leave_one_out=leave_one_out)
        except ValueError:
            tof = None
        if tof is not None:
            lag = lag_scan(tof)
            roles["tof"] = list(tof.data.log_names)
        if not (cfg.arena.outline or cfg.arena.walls or cfg.arena.obstacles):
            a = cfg.arena
            try:
                ranges = calibrate_rangefinders(
                    tof_logs, tof_settings.streams, tof_settings.nominal_angles_deg,
                    centre_m=((a.x_min_m + a.x_max_m) / 2.0, (a.y_min_m + a.y_max_m) / 2.0),
                    half_m=((a.x_max_m - a.x_min_m) / 2.0, (a.y_max_m - a.y_min_m) / 2.0))
            except ValueError:
                ranges = None
            if ranges is not None:
                roles["ranges"] = list(ranges.logs)

    # The board's yaw in the frame the profile's rangefinder angles are in: that of the fit whose
    # angles go in the profile (see Calibration.config_updates). The accelerometer comes after the
    # rangefinders: its noise while driving is measured with the heading offsets and that yaw.
    frame = (ranges.offset_rad if ranges is not None and ranges.determined
             else tof.offset_rad if tof is not None and tof.well_conditioned else None)
    accel = None
    if still is not None and still[0].stream("accel") is not None:
        a = cfg.accel
        accel = calibrate_accel(still[0], still[1], gt_logs,
                                (a.forward_axis, a.forward_sign, a.left_axis, a.left_sign),
                                [r for r in records if r[1][1] - r[1][0] >= MIN_REPEAT_SEGMENT_S], frame,
                                a.mount_yaw_deg)
        roles["accel_axes"] = accel.forward.source.split("+") if accel.forward.source else []

    mag = None
    mag_logs = [log for log in rotation if log.stream("mag") is not None]
    if mag_logs:
        rot = max(mag_logs, key=lambda log: net[log.name])
        offset = tof.offset_rad(rot.name) if tof is not None else None
        mag = calibrate_mag(rot, [log for log in gt_logs if log.stream("mag") is not None],
                            frame_offset_rad=offset or 0.0)
        roles["mag"] = [rot.name]

    rates = tuple(r for log in logs for r in stream_rates(log))
    gyro_cfg = cfg.gyro.model_copy(update=gyro.config_values(cfg.gyro.scale)) if gyro is not None else cfg.gyro
    gyro_lags = tuple(e for e in (gyro_lag(log, gyro_cfg) for log in gt_logs) if e is not None)
    turning = turning_prior([log for log in gt_logs if log not in rotation], cfg.process.turning_min_rate_radps)
    if turning is not None:
        roles["turning_speed"] = turning.speed.source.split("+")
    return Calibration(tuple(names), stationary, None if still is None else (still[0].name, still[1]), gyro, accel,
                       mag, tof, lag, rates, roles, base, gyro_lags, ranges, turning)
