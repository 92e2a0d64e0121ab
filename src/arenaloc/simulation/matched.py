"""The filter configuration that matches the simulator: what "a correctly tuned filter" means here.

The shipped profile is tuned on the real logs and is conservative on the simulator. For
Monte Carlo consistency checks (NEES inside its chi-square band) the filter must instead know
what the simulator does. :func:`matched_config` builds that configuration from a
:class:`~arenaloc.simulation.sensors.SensorModel` and the scenario's trajectories.

>>> from arenaloc.simulation.matched import matched_config
>>> cfg = matched_config()                           # doctest: +SKIP
>>> cfg.gyro.scale, cfg.accel.lever_x_m              # doctest: +SKIP
(1.0121, -0.13)
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from ..config import EstimatorConfig, TofSensor, default_config
from .scenarios import trajectory
from .sensors import SensorModel

#: Seeds of the trajectories whose motion statistics set the yaw process noise (not the
#: Monte Carlo test's seeds 0-49, nor the tuning seeds 100-119).
MOTION_SEEDS: tuple[int, ...] = tuple(range(1000, 1008))

#: Effective accelerometer noise for the filter's white-noise model [m/s^2], chosen empirically:
#: the smallest mean position RMSE over circuit seeds 100-119 on the grid 0.15, 0.25, 0.3, 0.35,
#: 0.4, 0.5, 0.7, 1.0 (8.06 mm at 0.3; 0.35 8.06, 0.4 8.10, 0.5 8.28, 0.25 8.3, 0.7 8.7, 1.0 9.4,
#: 0.15 9.9). It cannot be derived from the model: the simulated vibration (1.0 m/s^2 at speed)
#: is band-passed to 5-30 Hz, so it disturbs the integrated velocity far less than white noise
#: of that size would, and the accelerometer also reads the tangential term ``alpha x lever``
#: (up to 0.16 m/s^2 in the circuit's turns) that the filter does not model.
ACCEL_NOISE_MPS2 = 0.3

#: The config's gyro bias is the model's exactly; the start uncertainty must still be positive.
GYRO_BIAS_STD_FLOOR_RADPS = 1e-6


def quantised_noise(noise: float, lsb: float) -> float:
    """Standard deviation of white noise ``noise`` after rounding to steps of ``lsb`` (uniform, lsb^2/12)."""
    return math.sqrt(noise**2 + lsb**2 / 12.0)


def yaw_accel_psd(model: SensorModel, scenario: str = "circuit", seeds: Iterable[int] = MOTION_SEEDS) -> float:
    """White angular-acceleration PSD [rad^2/s^3] that matches the scenario's turns at the gyro's rate.

    The filter's yaw rate is a random walk: over one IMU period ``dt = 1 / imu_rate_hz`` it changes
    with variance ``q dt``. The true rate changes by ``alpha dt``, so ``q = E[alpha^2] dt`` with
    ``E[alpha^2]`` the mean squared angular acceleration of the scenario's trajectories
    (``seeds``, each sampled at 200 Hz, stops included).
    """
    alpha = np.concatenate([trajectory(scenario, seed=s).yaw_accel for s in seeds])
    return float(np.mean(alpha**2)) / model.imu_rate_hz


def _tof_sensors(model: SensorModel, base: EstimatorConfig) -> tuple[TofSensor, ...]:
    out = []
    for spec in base.tof.sensors:
        j = model.rangefinder_names.index(spec.stream)
        angle, (lx, ly) = model.tof_angles_deg[j], model.tof_levers_m[j]
        noise = model.tof_noises_m[j] if model.tof_noises_m else model.tof_noise_m
        out.append(spec.model_copy(update={
            "angle_deg": float(angle), "lever_x_m": float(lx), "lever_y_m": float(ly), "range_bias_m": 0.0,
            "noise_m": noise, "latency_s": model.tof_latency_s}))
    return tuple(out)


def _mag_calibration(model: SensorModel) -> dict[str, object]:
    """Hard and soft iron that invert the model's distortion, heading offset, heading noise.

    The model reads ``S R(dir - yaw) + h`` (``S`` soft iron, ``h`` hard iron); the filter forms
    ``atan2(C (m - h))`` and expects ``yaw + offset``. With ``C = diag(1, -1) S^-1`` the angle is
    ``yaw - dir``, so ``offset = -dir``; the heading noise is the field noise over the field.
    """
    S = np.asarray(model.mag_soft_iron, dtype=float).reshape(2, 2)
    C = np.diag([1.0, -1.0]) @ np.linalg.inv(S)
    noise = quantised_noise(model.mag_noise_T, model.mag_lsb_T) / model.mag_field_T
    return {"hard_iron_T": tuple(float(v) for v in model.mag_hard_iron_T),
            "soft_iron": tuple(float(v) for v in C.reshape(-1)),
            "heading_offset_rad": -float(model.mag_field_direction_rad), "noise_rad": float(noise)}


def matched_config(model: SensorModel | None = None, base: EstimatorConfig | None = None,
                   scenario: str = "circuit") -> EstimatorConfig:
    """The filter configuration matched to a simulator sensor model and scenario.

    Parameters
    ----------
    model : SensorModel, optional
        The simulator's sensors (default: ``SensorModel()``, the real robot's figures).
    base : EstimatorConfig, optional
        Everything not listed below comes from here (default: the shipped profile): axis
        mappings, gates, ToF validity checks, stillness thresholds, blind-start settings.
    scenario : str
        Scenario whose trajectories set the yaw process noise.

    Returns
    -------
    EstimatorConfig
        The base with these settings replaced.

        From the model (the simulator's truth):

        * ``gyro.scale``, ``gyro.bias_radps``: ``gyro_scale``, ``gyro_bias_radps[0]``;
          ``gyro.noise_radps``: ``gyro_noise_radps`` with the quantisation ``gyro_lsb_radps``
          added as ``lsb^2 / 12``; ``gyro.latency_s`` 0 (the model's readings are the rate at
          their packet's time on the sample clock; the real robot's ~7 ms is not simulated);
        * ``accel.bias_forward_mps2``, ``accel.bias_left_mps2``: the model's rest biases;
          ``accel.lever_x_m``, ``accel.lever_y_m``: ``imu_lever_m`` (the filter models the
          centripetal term of the lever, 0.13 m behind the centre); ``accel.mount_yaw_deg``:
          ``imu_mount_yaw_deg``;
        * ``mag.*`` calibration: the inverse of ``mag_hard_iron_T``, ``mag_soft_iron`` and
          ``mag_field_direction_rad``, noise ``mag_noise_T / mag_field_T`` (``mag.enabled`` stays
          the base's: the profile does not use the magnetometer);
        * each ToF sensor: ``tof_angles_deg``, ``tof_levers_m``, ``tof_noise_m``,
          ``tof_latency_s``, no range bias;
        * ``arena``: the square of ``arena_half_m`` (the holes are flaws, not map: the filter
          must reject readings through them);
        * ``process.position_psd_m2ps = 0``: the simulated robot does not slip;
        * ``process.gyro_bias_psd_rad2ps3``: ``gyro_bias_walk_radps_per_sqrt_s`` squared, and
          ``init.gyro_bias_std_radps`` :data:`GYRO_BIAS_STD_FLOOR_RADPS` (the bias is the
          model's: 0 walk by default);
        * ``init.position_std_m``, ``init.yaw_std_deg``: the start is the simulated ground truth,
          which is exact; the floors 1 mm and 0.001 deg (the config needs positive values) are
          negligible next to what a run accumulates (0.04 deg of yaw, 8 mm of position);
        * ``stillness.zupt_yaw_rate_noise_radps = max_gyro_radps / sqrt(3)``: the detector
          declares the robot still while every gyro reading is below ``max_gyro_radps``, so
          in the first readings of a turn the true rate is anywhere up to that (uniform:
          ``threshold / sqrt(3)``); the profile's 0.002 rad/s pins the rate to zero there and
          loses about 0.001 rad of yaw at every turn's start.

        From the scenario's trajectories: ``process.yaw_accel_psd_rad2ps3`` by
        :func:`yaw_accel_psd` (mean squared angular acceleration times the IMU period).

        Chosen empirically: ``accel.noise_mps2`` = :data:`ACCEL_NOISE_MPS2` (see there).

        Kept from the base, because the simulator's runs do not constrain them:
        ``process.jerk_psd_m2ps5`` (mean position RMSE over circuit seeds 100-119 within
        0.1 mm for 2-20 m^2/s^5), ``process.accel_damping_tau_s`` (flat for 0.3-1 s; the
        circuit's accelerations decorrelate over about 0.56 s) and
        ``process.velocity_damping_tau_s`` (the simulator has no damping; 100 s is none
        over a run).
    """
    model = SensorModel() if model is None else model
    base = default_config() if base is None else base
    h = model.arena_half_m
    gyro_noise = quantised_noise(model.gyro_noise_radps, model.gyro_lsb_radps)
    rx, ry = model.imu_lever_m
    matched = base.model_copy(update={
        "process": base.process.model_copy(update={
            "yaw_accel_psd_rad2ps3": yaw_accel_psd(model, scenario), "position_psd_m2ps": 0.0,
            "gyro_bias_psd_rad2ps3": model.gyro_bias_walk_radps_per_sqrt_s**2}),
        "gyro": base.gyro.model_copy(update={
            "scale": model.gyro_scale, "bias_radps": model.gyro_bias_radps[0], "noise_radps": gyro_noise,
            "latency_s": 0.0}),
        "accel": base.accel.model_copy(update={
            "bias_forward_mps2": model.accel_bias_forward_mps2, "bias_left_mps2": model.accel_bias_left_mps2,
            "noise_mps2": ACCEL_NOISE_MPS2, "lever_x_m": rx, "lever_y_m": ry, "mount_yaw_deg": model.imu_mount_yaw_deg}),
        "mag": base.mag.model_copy(update=_mag_calibration(model)),
        "tof": base.tof.model_copy(update={"sensors": _tof_sensors(model, base)}),
        "arena": base.arena.model_copy(update={"x_min_m": -h, "x_max_m": h, "y_min_m": -h, "y_max_m": h,
                                               "walls": ()}),
        "init": base.init.model_copy(update={"position_std_m": 0.001, "yaw_std_deg": 0.001,
                                             "gyro_bias_std_radps": GYRO_BIAS_STD_FLOOR_RADPS}),
        "stillness": base.stillness.model_copy(update={
            "zupt_yaw_rate_noise_radps": base.stillness.max_gyro_radps / math.sqrt(3.0)}),
        "notes": f"matched to the simulator's sensor model and the {scenario} scenario (arenaloc.simulation.matched)",
    })
    return EstimatorConfig.model_validate(matched.model_dump())  # model_copy does not validate
