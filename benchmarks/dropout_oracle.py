"""How much of the 50% ToF-dropout loss is the accelerometer's: the same filter, real vs ideal IMU.

    PYTHONPATH=src python benchmarks/dropout_oracle.py [--draws 5] [--cutoff-hz 5] [--data DIR]

With half the ToF readings gone, the position between two readings rests on integrating the
accelerometer. This runs each real task log clean and with ``faults.drop_tof`` (draws seeded
0..N-1, as ``bench --faults``) three ways, with the shipped profile unchanged:

* ``real``: the robot's accelerometer, as ``bench --faults`` does;
* ``ideal``: its readings replaced by the motion-capture acceleration in the body frame
  (low-passed at ``--cutoff-hz``, plus the calibrated biases), on the same reading times;
* ``none``: the accelerometer disabled (``accel.enabled = false``).

It prints the clean RMSE and the median (worst) dropout/clean ratio of each. The ``ideal`` row
bounds what better accelerometer modelling could reach with these ToF sensors.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from arenaloc.calibration.common import motion, truth
from arenaloc.config import EstimatorConfig, default_config
from arenaloc.estimator.batch import localize
from arenaloc.evaluation.metrics import accuracy
from arenaloc.faults import drop_tof
from arenaloc.io import load_log
from arenaloc.log import SensorLog, Stream

TASK_LOGS = ("task1_1", "task1_2", "task2_1", "task2_2", "task2_3")


def ideal_accelerometer(log: SensorLog, config: EstimatorConfig, cutoff_hz: float) -> SensorLog:
    """``log`` with its accelerometer readings replaced by motion-capture body-frame acceleration.

    The forward and left columns get ``sign * (a_gt + bias)`` so that the filter's axis mapping
    and bias correction return the ground-truth acceleration; the other columns are kept.
    """
    m = motion(truth(log), cutoff_hz=cutoff_hz, rate_cutoff_hz=cutoff_hz)
    s = log.streams["accel"]
    t = log.physical_time(s.t_s)
    a = config.accel
    values = s.values.copy()
    values[:, a.forward_axis] = a.forward_sign * (np.interp(t, m.t, m.a_fwd) + a.bias_forward_mps2)
    values[:, a.left_axis] = a.left_sign * (np.interp(t, m.t, m.a_left) + a.bias_left_mps2)
    streams = dict(log.streams)
    streams["accel"] = Stream("accel", s.t_s, values, s.is_reading)
    return replace(log, name=f"{log.name}+ideal-accel", streams=streams)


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
    variants = {
        "real": (lambda log: log, profile),
        "ideal": (lambda log: ideal_accelerometer(log, profile, args.cutoff_hz), profile),
        "none": (lambda log: log, no_accel),
    }
    logs = [load_log(args.data / f"{name}.mat") for name in TASK_LOGS]
    print(f"50% ToF dropout / clean position RMSE, median (worst) of {args.draws} draws, shipped profile")
    print(f"{'accel':6s} " + " ".join(f"{n:>22s}" for n in TASK_LOGS))
    for label, (transform, config) in variants.items():
        cells = []
        for log in logs:
            log = transform(log)
            clean = rmse_m(log, config)
            ratios = [rmse_m(drop_tof(log, seed=k), config) / clean for k in range(args.draws)]
            cells.append(f"{clean * 1000:5.1f} mm {np.median(ratios):4.2f} ({max(ratios):4.2f})")
        print(f"{label:6s} " + " ".join(f"{c:>22s}" for c in cells), flush=True)


if __name__ == "__main__":
    main()
