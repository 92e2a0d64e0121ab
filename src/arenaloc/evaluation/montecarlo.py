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
from ..angles import wrap_rad
from .metrics import accuracy, nees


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


@dataclass(frozen=True)
class BlindHeading:
    """How well blind starts know their heading, per simulated run (one entry per seed).

    Attributes
    ----------
    seeds : tuple of int
    start_error_deg : ndarray
        The blind start's heading less the true heading at the first row (the simulator's truth
        is the sensors' own heading, so this is the error no later reading can remove from the
        estimate's frame).
    start_std_deg : ndarray
        The heading standard deviation the run started with (the scoring run's, for a refined
        start: :func:`arenaloc.estimator.batch.refined_blind_start`).
    yaw_nees : ndarray
        Mean yaw NEES of the run in the start's frame
        (:func:`arenaloc.evaluation.metrics.yaw_nees_in_start_frame`).
    aligned_yaw_rmse_deg, position_rmse_m : ndarray
        Frame-aligned yaw RMSE and position RMSE of the run.
    """

    seeds: tuple[int, ...]
    start_error_deg: np.ndarray
    start_std_deg: np.ndarray
    yaw_nees: np.ndarray
    aligned_yaw_rmse_deg: np.ndarray
    position_rmse_m: np.ndarray

    @property
    def start_nees(self) -> float:
        """Mean of ``(start error / start std)^2`` over the runs: 1 for an honest start std."""
        return float(np.mean((self.start_error_deg / self.start_std_deg) ** 2))

    @property
    def start_nees_band(self) -> tuple[float, float]:
        """Two-sided 95% band of :attr:`start_nees` for this many runs (chi-square, N dof, over N)."""
        from scipy.stats import chi2

        n = len(self.seeds)
        lower, upper = chi2.ppf([0.025, 0.975], n) / n
        return float(lower), float(upper)


def blind_heading(config: EstimatorConfig, seeds: Iterable[int] = range(50), scenario: str = "circuit") -> BlindHeading:
    """Simulate ``scenario`` for each seed, run the filter from its blind start (``best_start``, as
    ``localize(log, config, "blind")`` does), collect the start heading's error and standard deviation
    and the run's yaw figures."""
    from ..estimator.batch import best_start, run_estimator
    from ..estimator.state import FRAME_YAW

    from ..simulation import simulate

    seeds = tuple(seeds)
    rows = []
    for seed in seeds:
        log = simulate(scenario, seed=seed)
        start = best_start(log, config, "blind")
        est = run_estimator(log, config, **start.run_kwargs())
        truth = log.ground_truth
        first = int(np.argmax(np.isfinite(truth.yaw_rad())))
        acc = accuracy(est.X, truth, est.P)
        P0 = start.covariance(log, config)
        rows.append((np.degrees(wrap_rad(start.pose[2] - truth.yaw_rad()[first])),
                     np.degrees(np.sqrt(P0[FRAME_YAW, FRAME_YAW])),
                     acc.yaw_nees_mean, acc.yaw_aligned_rmse_deg, acc.position_rmse_m))
    cols = np.array(rows, dtype=float).reshape(-1, 5).T
    return BlindHeading(seeds, *cols)
