"""Blind-start heading consistency on simulated circuits: more seeds than the CI test.

    PYTHONPATH=src python benchmarks/blind_heading.py [--seeds 50] [--config matched|profile]

Runs seeds 0..N-1 of ``simulate("circuit", seed)`` from their blind start, as
``localize(log, config, "blind")`` does (:func:`arenaloc.evaluation.montecarlo.blind_heading`), and
prints: the start heading's NEES (its error against the standard deviation the run started with,
one 1-dof draw per run) with its two-sided 95% band, the run's mean yaw NEES in the start's frame,
the frame-aligned yaw RMSE and position RMSE (mean and max), and the time per run. One process, no parallelism.

``--logs LOG...`` instead: real logs with ground truth. Each log's start heading from ``--init blind``
against the truth's: the motion capture's heading over the first 50 rows plus the median offset of
the sensors' heading (``X[YAW] + frame_yaw_rad``) against it in the run from ground truth's start
(the rigid body's mount on the robot), with the start's heading standard deviation. ``--profile``
gives the config per log, ``{name}`` standing for the log's name (for leave-one-out profiles):

    PYTHONPATH=src python benchmarks/blind_heading.py --logs ../shared/data/task*.mat
    PYTHONPATH=src python benchmarks/blind_heading.py --logs ../shared/data/measured/task*.mat --profile 'loo/p_{name}.toml'
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from arenaloc.config import default_config, load_config
from arenaloc.evaluation.montecarlo import blind_heading
from arenaloc.simulation import matched_config


def real_logs(paths: list[str], profile: str | None) -> None:
    """Per real log: the blind start heading's error against the truth's, and its standard deviation."""
    from arenaloc.angles import wrap_rad
    from arenaloc.estimator.batch import best_start, localize
    from arenaloc.estimator.state import YAW
    from arenaloc.io import load_log

    print(f"{'log':16s} {'true deg':>9s} {'blind deg':>9s} {'error deg':>9s} {'std deg':>8s}")
    for path in paths:
        name = Path(path).stem
        config = load_config(profile.format(name=name)) if profile else default_config()
        log = load_log(path, config)
        gt_run = localize(log, config, "gt", covariance="none")
        truth_yaw = log.ground_truth.yaw_rad()
        mount = float(np.nanmedian(wrap_rad(gt_run.X[:, YAW] + gt_run.frame_yaw_rad - truth_yaw)))
        true_start = float(np.nanmedian(truth_yaw[:50])) + mount
        start = best_start(log, config, "blind")
        error = float(wrap_rad(start.pose[2] - true_start))
        std = start.heading_std_rad if start.heading_std_rad is not None else float("nan")
        print(f"{name:16s} {math.degrees(true_start):9.2f} {math.degrees(start.pose[2]):9.2f} "
              f"{math.degrees(error):+9.2f} {math.degrees(std):8.2f}")


def main() -> None:
    """Parse the options, run the seeds (or the real logs), print the summary."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=50, help="number of seeds, 0..N-1 (default 50)")
    ap.add_argument("--config", choices=("matched", "profile"), default="matched",
                    help="matched_config() (default) or the shipped robot profile")
    ap.add_argument("--logs", nargs="+", help="instead: real logs' start headings against the truth's")
    ap.add_argument("--profile", help="with --logs: the config per log, {name} for the log's name")
    args = ap.parse_args()
    if args.logs:
        real_logs(args.logs, args.profile)
        return
    config = matched_config() if args.config == "matched" else default_config()
    start = time.perf_counter()
    b = blind_heading(config, range(args.seeds))
    elapsed = time.perf_counter() - start
    lower, upper = b.start_nees_band
    verdict = "inside" if lower < b.start_nees < upper else ("below" if b.start_nees <= lower else "above")
    print(f"{args.seeds} blind circuits, config {args.config}")
    print(f"start heading: |error| mean {np.mean(np.abs(b.start_error_deg)):.2f} deg, max "
          f"{np.max(np.abs(b.start_error_deg)):.2f} deg; reported std median {np.median(b.start_std_deg):.2f} deg")
    print(f"start heading NEES {b.start_nees:.3f}  95% band [{lower:.3f}, {upper:.3f}]  -> {verdict}")
    print(f"yaw NEES in the start's frame, mean over runs {np.mean(b.yaw_nees):.3f} (of 1)")
    print(f"frame-aligned yaw RMSE mean {np.mean(b.aligned_yaw_rmse_deg):.3f} deg, max {np.max(b.aligned_yaw_rmse_deg):.3f} deg")
    print(f"position RMSE mean {np.mean(b.position_rmse_m) * 1000:.2f} mm, max {np.max(b.position_rmse_m) * 1000:.2f} mm")
    print(f"{elapsed / args.seeds:.2f} s per run (simulate + blind localize)")


if __name__ == "__main__":
    main()
