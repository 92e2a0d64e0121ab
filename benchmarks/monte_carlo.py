"""Monte Carlo consistency of the filter on simulated circuits: more seeds than the CI test.

    PYTHONPATH=src python benchmarks/monte_carlo.py [--seeds 200] [--config matched|profile]

Runs seeds 0..N-1 of ``simulate("circuit", seed)`` through ``localize(log, config, "gt")`` and
prints the mean (x, y, yaw) NEES with its two-sided 95% band for N runs, the position (2-dof) and
yaw (1-dof) parts, position RMSE mean and max, and the median time of one ``localize`` call.
One process, no parallelism.
"""

from __future__ import annotations

import argparse

import numpy as np

from arenaloc.config import default_config
from arenaloc.evaluation.montecarlo import monte_carlo
from arenaloc.simulation import matched_config


def main() -> None:
    """Parse the options, run the seeds, print the summary."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=200, help="number of seeds, 0..N-1 (default 200)")
    ap.add_argument("--config", choices=("matched", "profile"), default="matched",
                    help="matched_config() (default) or the shipped robot profile")
    args = ap.parse_args()
    config = matched_config() if args.config == "matched" else default_config()
    mc = monte_carlo(config, range(args.seeds))
    lower, upper = mc.nees_band
    mean = float(np.mean(mc.nees))
    verdict = "inside" if lower < mean < upper else ("below" if mean <= lower else "above")
    print(f"{args.seeds} circuits, config {args.config}")
    print(f"NEES (x, y, yaw) mean {mean:.3f}  95% band [{lower:.3f}, {upper:.3f}]  -> {verdict}")
    print(f"  position part {np.mean(mc.nees_position):.3f} (of 2), yaw part {np.mean(mc.nees_yaw):.3f} (of 1)")
    print(f"position RMSE mean {np.mean(mc.position_rmse_m) * 1000:.2f} mm, max {np.max(mc.position_rmse_m) * 1000:.2f} mm")
    print(f"localize median {np.median(mc.runtime_s):.3f} s per run")


if __name__ == "__main__":
    main()
