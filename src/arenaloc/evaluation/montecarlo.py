"""Monte Carlo consistency of the filter on simulated runs, where the truth is exactly known.

A consistent filter's (x, y, yaw) NEES averages 3: over ``N`` runs whose mean NEES are treated
as one 3-dof draw each, the mean of the means lies in ``chi2.ppf([0.025, 0.975], 3 N) / N``
with 95% probability. :func:`monte_carlo` runs the seeds and reports that check.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..config import EstimatorConfig
from ..log import GroundTruth
from .metrics import accuracy, nees, wrap_rad


def nees_parts(X: np.ndarray, P: np.ndarray, truth: GroundTruth) -> tuple[float, float]:
    """Mean NEES of position (x, y; 2 dof) and of yaw (1 dof) over rows with valid truth."""
    e = np.column_stack([X[:, 0] - truth.position_m[:, 0], X[:, 3] - truth.position_m[:, 1],
                         wrap_rad(X[:, 6] - truth.yaw_rad())])
    ok = np.all(np.isfinite(e), axis=1)
    e, P = e[ok], P[ok]
    P2 = P[:, [0, 3]][:, :, [0, 3]]
    pos = np.einsum("ni,ni->n", e[:, :2], np.linalg.solve(P2, e[:, :2, None])[:, :, 0])
    return float(pos.mean()), float(np.mean(e[:, 2] ** 2 / P[:, 6, 6]))


@dataclass(frozen=True)
class MonteCarlo:
    """Per-run figures of a Monte Carlo batch (one entry per seed, in seed order).

    Attributes
    ----------
    seeds : tuple of int
    nees : ndarray
        Mean (x, y, yaw) NEES of each run.
    nees_position, nees_yaw : ndarray
        Its position (2-dof) and yaw (1-dof) parts.
    position_rmse_m : ndarray
    runtime_s : ndarray
        Wall time of each ``localize`` call.
    """

    seeds: tuple[int, ...]
    nees: np.ndarray
    nees_position: np.ndarray
    nees_yaw: np.ndarray
    position_rmse_m: np.ndarray
    runtime_s: np.ndarray

    @property
    def nees_band(self) -> tuple[float, float]:
        """Two-sided 95% band of the mean NEES for this many runs of a consistent filter."""
        from scipy.stats import chi2

        n = len(self.seeds)
        lower, upper = chi2.ppf([0.025, 0.975], 3 * n) / n
        return float(lower), float(upper)


def monte_carlo(config: EstimatorConfig, seeds: Iterable[int] = range(50), scenario: str = "circuit") -> MonteCarlo:
    """Simulate ``scenario`` for each seed, run ``localize(log, config, "gt")``, collect NEES and RMSE."""
    from ..estimator.batch import localize
    from ..simulation import simulate

    seeds = tuple(seeds)
    rows = []
    for seed in seeds:
        log = simulate(scenario, seed=seed)
        start = time.perf_counter()
        est = localize(log, config, "gt")
        elapsed = time.perf_counter() - start
        pos, yaw = nees_parts(est.X, est.P, log.ground_truth)
        rows.append((float(np.nanmean(nees(est.X, est.P, log.ground_truth))), pos, yaw,
                     accuracy(est.X, log.ground_truth).position_rmse_m, elapsed))
    cols = np.array(rows, dtype=float).reshape(-1, 5).T
    return MonteCarlo(seeds, *cols)
