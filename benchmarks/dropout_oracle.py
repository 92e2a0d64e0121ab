"""How much of the 50% ToF-dropout loss is the accelerometer's: the same filter, real vs ideal IMU.

    PYTHONPATH=src python benchmarks/dropout_oracle.py [--draws 5] [--cutoff-hz 5] [--data DIR]

With half the ToF readings gone, the position between two readings rests on integrating the
accelerometer. This runs each real task log clean and with ``faults.drop_tof`` (draws seeded
0..N-1, as ``bench --faults``) three ways, with the shipped profile unchanged:

* ``real``: the robot's accelerometer, as ``bench --faults`` does;
* ``half``: each reading moved half-way to the motion-capture acceleration (the real
  accelerometer's error halved);
* ``ideal``: its readings replaced by the motion-capture acceleration in the body frame
  (low-passed at ``--cutoff-hz``, plus the calibrated biases), on the same reading times, with
  the profile's accelerometer noise (0.6 m/s^2, set for the real one);
* ``ideal-0.1``: the same, the filter told the readings are good to 0.1 m/s^2;
* ``none``: the accelerometer disabled (``accel.enabled = false``).

It prints the clean RMSE and the median (worst) dropout/clean ratio of each: how far the ratio
moves with the accelerometer's quality, the one sensor that carries the position between ToF
readings. The motion-capture acceleration is not perfect either (twice-differentiated, with the
recording's glitches), so ``ideal`` is an idealised accelerometer, not a strict bound. Then, per log, how
far the real accelerometer's integrated velocity change over 0.3 s windows is from the motion
capture's (windows near a motion-capture glitch left out), against the true change.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from arenaloc.calibration.common import GRID_DT_S, lowpass, motion, truth
from arenaloc.config import EstimatorConfig, default_config
from arenaloc.estimator.batch import localize
from arenaloc.evaluation.metrics import accuracy
from arenaloc.faults import drop_tof
from arenaloc.io import load_log
from arenaloc.log import SensorLog, Stream

TASK_LOGS = ("task1_1", "task1_2", "task2_1", "task2_2", "task2_3")


def ideal_accelerometer(log: SensorLog, config: EstimatorConfig, cutoff_hz: float, weight: float = 1.0) -> SensorLog:
    """``log`` with its accelerometer readings moved ``weight`` of the way to motion-capture
    body-frame acceleration (1: replaced by it).

    The forward and left columns get ``sign * (a + bias)``, where ``a`` is the weighted mix of the
    ground-truth acceleration and the reading's own (axis-mapped, bias-corrected) one, so that the
    filter's axis mapping and bias correction return ``a``; the other columns are kept.
    """
    m = motion(truth(log), cutoff_hz=cutoff_hz, rate_cutoff_hz=cutoff_hz)
    s = log.streams["accel"]
    t = log.physical_time(s.t_s)
    a = config.accel
    values = s.values.copy()
    for axis, sign, bias, truth_mps2 in ((a.forward_axis, a.forward_sign, a.bias_forward_mps2, m.a_fwd),
                                         (a.left_axis, a.left_sign, a.bias_left_mps2, m.a_left)):
        own = sign * values[:, axis] - bias
        mixed = weight * np.interp(t, m.t, truth_mps2) + (1.0 - weight) * own
        values[:, axis] = sign * (mixed + bias)
    streams = dict(log.streams)
    streams["accel"] = Stream("accel", s.t_s, values, s.is_reading)
    return replace(log, name=f"{log.name}+ideal-accel", streams=streams)


def velocity_change_error_mps(log: SensorLog, config: EstimatorConfig, window_s: float = 0.3,
                              jump_m: float = 0.01) -> tuple[float, float]:
    """RMS error of the accelerometer's integrated velocity change over ``window_s``, and RMS true change.

    The accelerometer (calibrated axes and biases) is rotated to the world by the ground-truth
    heading and integrated; the true change is that of the 5 Hz low-passed motion-capture
    velocity. Windows within 0.4 s of a motion-capture glitch (a row over ``jump_m`` off the 2 Hz
low-passed track: the recorded position sometimes stalls and then jumps) are left out.
    """
    tr = truth(log)
    t = np.arange(tr.t_phys[tr.valid][0], tr.t_phys[tr.valid][-1], GRID_DT_S)
    x, y, yaw = tr.at(t)
    jump = np.hypot(x - lowpass(x, GRID_DT_S, 2.0), y - lowpass(y, GRID_DT_S, 2.0)) > jump_m
    near_jump = np.convolve(jump, np.ones(int(0.8 / GRID_DT_S)), "same") > 0
    v = np.c_[np.gradient(lowpass(x, GRID_DT_S, 5.0), GRID_DT_S), np.gradient(lowpass(y, GRID_DT_S, 5.0), GRID_DT_S)]
    s = log.streams["accel"]
    a = config.accel
    ts = log.physical_time(s.t_s)
    fwd = np.interp(t, ts, a.forward_sign * s.values[:, a.forward_axis]) - a.bias_forward_mps2
    left = np.interp(t, ts, a.left_sign * s.values[:, a.left_axis]) - a.bias_left_mps2
    c, sn = np.cos(yaw), np.sin(yaw)
    dv_acc = np.cumsum(np.c_[c * fwd - sn * left, sn * fwd + c * left], axis=0) * GRID_DT_S
    k = int(window_s / GRID_DT_S)
    start = np.arange(0, t.size - k, k // 3)
    start = start[~near_jump[start] & ~near_jump[start + k]]
    true_dv = v[start + k] - v[start]
    err = true_dv - (dv_acc[start + k] - dv_acc[start])
    return float(np.sqrt(np.mean(err ** 2))), float(np.sqrt(np.mean(true_dv ** 2)))


def rmse_m(log: SensorLog, config: EstimatorConfig) -> float:
    """Position RMSE of the filter on ``log`` against its ground truth."""
    return accuracy(localize(log, config).X, log.ground_truth).position_rmse_m


def main() -> None:
    """Parse the options, run the logs, print one table per accelerometer variant."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=5, help="dropout draws per log (default 5)")
    ap.add_argument("--cutoff-hz", type=float, default=5.0,
                    help="low-pass of the motion-capture acceleration (default 5)")
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data",
                    help="folder of the task logs (default ../shared/data)")
    args = ap.parse_args()
    profile = default_config()
    no_accel = profile.model_copy(update={"accel": profile.accel.model_copy(update={"enabled": False})})
    trusted = profile.model_copy(update={"accel": profile.accel.model_copy(update={"noise_mps2": 0.1})})
    variants = {
        "real": (lambda log: log, profile),
        "half": (lambda log: ideal_accelerometer(log, profile, args.cutoff_hz, weight=0.5), profile),
        "ideal": (lambda log: ideal_accelerometer(log, profile, args.cutoff_hz), profile),
        "ideal-0.1": (lambda log: ideal_accelerometer(log, profile, args.cutoff_hz), trusted),
        "none": (lambda log: log, no_accel),
    }
    logs = [load_log(args.data / f"{name}.mat") for name in TASK_LOGS]
    print(f"50% ToF dropout / clean position RMSE, median (worst) of {args.draws} draws, shipped profile")
    print(f"{'accel':9s} " + " ".join(f"{n:>22s}" for n in TASK_LOGS))
    for label, (transform, config) in variants.items():
        cells = []
        for log in logs:
            log = transform(log)
            clean = rmse_m(log, config)
            ratios = [rmse_m(drop_tof(log, seed=k), config) / clean for k in range(args.draws)]
            cells.append(f"{clean * 1000:5.1f} mm {np.median(ratios):4.2f} ({max(ratios):4.2f})")
        print(f"{label:9s} " + " ".join(f"{c:>22s}" for c in cells), flush=True)
    print("accelerometer velocity change over 0.3 s, error rms / true rms [cm/s]:")
    # calib2_straight, a minute standing still and a short drive: how much is the reference's own.
    still = args.data / "calib2_straight.mat"
    for log in logs + ([load_log(still)] if still.is_file() else []):
        err, true = velocity_change_error_mps(log, profile)
        print(f"  {log.name:8s} {err * 100:4.2f} / {true * 100:4.2f}")


if __name__ == "__main__":
    main()
