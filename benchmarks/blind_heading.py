"""Blind-start heading consistency on simulated circuits: more seeds than the CI test.

    PYTHONPATH=src python benchmarks/blind_heading.py [--seeds 50] [--config matched|profile]

Runs seeds 0..N-1 of ``simulate("circuit", seed)`` through ``localize(log, config, "blind")``
(:func:`arenaloc.evaluation.montecarlo.blind_heading`) and prints: the start heading's NEES (its
error against the standard deviation the start search reported, one 1-dof draw per run) with its
two-sided 95% band, the run's mean yaw NEES in the start's frame, the frame-aligned yaw RMSE and
position RMSE (mean and max), and the time per run. One process, no parallelism.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from arenaloc.config import default_config
from arenaloc.evaluation.montecarlo import blind_heading
from arenaloc.simulation import matched_config


def main() -> None:
    """Parse the options, run the seeds, print the summary."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=50, help="number of seeds, 0..N-1 (default 50)")
    ap.add_argument("--config", choices=("matched", "profile"), default="matched",
                    help="matched_config() (default) or the shipped robot profile")
    args = ap.parse_args()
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
