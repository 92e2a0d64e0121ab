"""Monte Carlo consistency of the filter on simulated circuits: more seeds than the CI test.

    PYTHONPATH=src python benchmarks/monte_carlo.py [--seeds 200] [--config matched|profile]

Runs seeds 0..N-1 of ``simulate("circuit", seed)`` through ``localize(log, config, "gt")`` and
prints the mean (x, y, yaw) NEES with its two-sided 95% band for N runs, the position (2-dof) and
yaw (1-dof) parts, position RMSE mean and max, and the median time of one ``localize`` call.
One process, no parallelism.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.stats import chi2

from arenaloc.config import default_config
from arenaloc.estimator.batch import localize
from arenaloc.evaluation.metrics import accuracy, nees, wrap_rad
from arenaloc.simulation import matched_config, simulate


def nees_parts(X: np.ndarray, P: np.ndarray, truth) -> tuple[float, float]:  # noqa: ANN001
    """Mean NEES of position (x, y; 2 dof) and of yaw (1 dof) over rows with valid truth."""
    e = np.column_stack([X[:, 0] - truth.position_m[:, 0], X[:, 3] - truth.position_m[:, 1],
                         wrap_rad(X[:, 6] - truth.yaw_rad())])
    ok = np.all(np.isfinite(e), axis=1)
    e, P = e[ok], P[ok]
    P2 = P[:, [0, 3]][:, :, [0, 3]]
    pos = np.einsum("ni,ni->n", e[:, :2], np.linalg.solve(P2, e[:, :2, None])[:, :, 0])
    return float(pos.mean()), float(np.mean(e[:, 2] ** 2 / P[:, 6, 6]))


def main() -> None:
    """Parse the options, run the seeds, print the summary."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=200, help="number of seeds, 0..N-1 (default 200)")
    ap.add_argument("--config", choices=("matched", "profile"), default="matched",
                    help="matched_config() (default) or the shipped robot profile")
    args = ap.parse_args()
    config = matched_config() if args.config == "matched" else default_config()
    runs = args.seeds
    total, pos, yaw, rmse, seconds = [], [], [], [], []
    for seed in range(runs):
        log = simulate("circuit", seed=seed)
        start = time.perf_counter()
        est = localize(log, config, "gt")
        seconds.append(time.perf_counter() - start)
        total.append(np.nanmean(nees(est.X, est.P, log.ground_truth)))
        p, y = nees_parts(est.X, est.P, log.ground_truth)
        pos.append(p)
        yaw.append(y)
        rmse.append(accuracy(est.X, log.ground_truth).position_rmse_m)
    lower, upper = chi2.ppf([0.025, 0.975], 3 * runs) / runs
    mean = float(np.mean(total))
    verdict = "inside" if lower < mean < upper else ("below" if mean <= lower else "above")
    print(f"{runs} circuits, config {args.config}")
    print(f"NEES (x, y, yaw) mean {mean:.3f}  95% band [{lower:.3f}, {upper:.3f}]  -> {verdict}")
    print(f"  position part {np.mean(pos):.3f} (of 2), yaw part {np.mean(yaw):.3f} (of 1)")
    print(f"position RMSE mean {np.mean(rmse) * 1000:.2f} mm, max {np.max(rmse) * 1000:.2f} mm")
    print(f"localize median {np.median(seconds):.3f} s per run")


if __name__ == "__main__":
    main()
