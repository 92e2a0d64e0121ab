"""`arenaloc bench`: speed of the compiled filter against the reference and a FilterPy baseline.

Every figure comes from this process, on this machine, in one run, so ratios compare like with
like. Throughput is input rows (200 Hz log samples) per second of wall time; the real-time factor
is that divided by 200. Timings are medians over repeats (the machine may be shared and noisy).

The FilterPy baseline is the same filter as arenaloc's (same models, gates, stillness logic) with
the Kalman algebra done the way FilterPy users write it: an
``filterpy.kalman.ExtendedKalmanFilter`` whose ``F`` and ``Q`` are set before each ``predict()``
and whose ``update()`` gets a Jacobian and a measurement function per reading. FilterPy is a
benchmark-only dependency (``pip install arenaloc[bench]``).
"""

from __future__ import annotations

import math
import statistics
import time
import tracemalloc
from dataclasses import dataclass, field

import numpy as np

from .config import EstimatorConfig
from .estimator.batch import Estimate, apply_event, events_from_log, run_estimator, run_streaming
from .estimator.common import filter_times, initial_covariance
from .estimator.filter import Estimator
from .estimator.reference import ReferenceEstimator
from .estimator.state import N_FILTER
from .log import GroundTruth, SensorLog


def _filterpy_estimator_class() -> type:
    from filterpy.kalman import ExtendedKalmanFilter

    class FilterPyEstimator(ReferenceEstimator):
        """The reference filter with FilterPy doing the predict and update algebra."""

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self.kf = ExtendedKalmanFilter(dim_x=N_FILTER, dim_z=1)

        def predict(self, t_s: float) -> None:
            dt = t_s - self.t_s
            if dt > 0:
                F, Q = self.transition(dt, self.P)
                kf = self.kf
                kf.x, kf.P, kf.F, kf.Q = self.x[:, None], self.P, F, Q
                kf.predict()
                self.x, self.P, self.t_s = kf.x[:, 0], 0.5 * (kf.P + kf.P.T), t_s

        def scalar_update(self, innovation: float, H: np.ndarray, R: float, late_rate_s: float = 0.0) -> None:
            if late_rate_s != 0.0:  # a late gyro's extra heading gain, which FilterPy's K cannot take
                super().scalar_update(innovation, H, R, late_rate_s)
                return
            kf = self.kf
            kf.x, kf.P = self.x[:, None], self.P
            # FilterPy keeps x as a column: z and h(x) must be (1, 1), not (1,), or x broadcasts.
            kf.update(np.array([[innovation]]), HJacobian=lambda _x: H[None, :], Hx=lambda _x: np.zeros((1, 1)),
                      R=np.array([[R]]))
            self.x, self.P = kf.x[:, 0], 0.5 * (kf.P + kf.P.T)

    return FilterPyEstimator


def _run_python_estimator(cls: type, log: SensorLog, config: EstimatorConfig, x0: np.ndarray) -> tuple[np.ndarray, float]:
    """Batch loop over a Python-level estimator class; returns (X rows, seconds)."""
    events = events_from_log(log, config)
    rows_t = filter_times(log, config)
    start = time.perf_counter()
    est = cls(config, float(rows_t[0]), x0, initial_covariance(config))
    X, _, _ = run_streaming(est, events, rows_t, covariance=False)
    return X, time.perf_counter() - start


@dataclass(frozen=True)
class LogBench:
    """Figures for one log."""

    log: str
    samples: int
    duration_s: float
    compiled_samples_per_s: float
    compiled_runs: int
    streaming_latency_median_us: float
    streaming_latency_p99_us: float
    streaming_samples_per_s: float
    compiled_none_samples_per_s: float | None = None
    reference_samples_per_s: float | None = None
    filterpy_samples_per_s: float | None = None
    filterpy_max_diff_m: float | None = None


@dataclass(frozen=True)
class BenchResult:
    """Everything `arenaloc bench` reports."""

    logs: list[LogBench]
    compiled_samples_per_s: float
    reference_samples_per_s: float | None
    filterpy_samples_per_s: float | None
    speedup_vs_filterpy: float | None
    speedup_vs_reference: float | None
    realtime_factor: float
    streaming_latency_median_us: float
    streaming_latency_p99_us: float
    peak_memory_mb: float
    compiled_none_samples_per_s: float | None = None
    none_vs_full: float | None = None
    long_log_hours: float | None = None
    long_log_peak_memory_mb: float | None = None
    long_log_samples_per_s: float | None = None
    notes: list[str] = field(default_factory=list)
    long_log_samples: int | None = None

    def to_dict(self) -> dict:
        """Plain JSON-ready dict (``bench --json``)."""
        from dataclasses import asdict

        return asdict(self)


def warm_up(log: SensorLog, config: EstimatorConfig) -> None:
    """Run the compiled filter on ``log`` once per covariance mode the benchmarks time, so its
    kernels are compiled or loaded from the cache before any timing."""
    from .estimator.init import pose_from_truth

    x0 = np.array(pose_from_truth(log)) if log.ground_truth is not None else np.zeros(3)
    for covariance in ("full", "none"):
        run_estimator(log, config, x0, covariance=covariance)


def bench_log(log: SensorLog, config: EstimatorConfig, repeats: int = 5, baselines: bool = True,
              filterpy: bool = True) -> LogBench:
    """Time the compiled batch runner (full covariance and none), the streaming API, and (optionally) the
    slow paths on one log."""
    from .estimator.init import pose_from_truth

    x0 = np.array(pose_from_truth(log)) if log.ground_truth is not None else np.zeros(3)
    warm_up(log, config)  # this log's arrays in cache too; interleaved repeats: both see the same load
    times: dict[str, list[float]] = {"full": [], "none": []}
    for _ in range(repeats):
        for covariance in ("full", "none"):
            start = time.perf_counter()
            run_estimator(log, config, x0, covariance=covariance)
            times[covariance].append(time.perf_counter() - start)
    rates = {c: log.n_samples / statistics.median(t) for c, t in times.items()}
    compiled = rates["full"]

    events = events_from_log(log, config)
    rows_t = filter_times(log, config)
    est = Estimator(config, float(rows_t[0]), x0)
    lat = np.empty(len(events))
    perf = time.perf_counter
    start_all = perf()
    for j in range(len(events)):
        t0 = perf()
        apply_event(est, events, j)
        lat[j] = perf() - t0
    stream_total = perf() - start_all
    result = dict(log=log.name, samples=log.n_samples, duration_s=log.duration_s,
                  compiled_samples_per_s=compiled, compiled_runs=repeats, compiled_none_samples_per_s=rates["none"],
                  streaming_latency_median_us=float(np.median(lat) * 1e6),
                  streaming_latency_p99_us=float(np.percentile(lat, 99) * 1e6),
                  streaming_samples_per_s=log.n_samples / stream_total)
    if baselines:
        X_ref, t_ref = _run_python_estimator(ReferenceEstimator, log, config, x0)
        result["reference_samples_per_s"] = log.n_samples / t_ref
        if filterpy:
            X_fp, t_fp = _run_python_estimator(_filterpy_estimator_class(), log, config, x0)
            result["filterpy_samples_per_s"] = log.n_samples / t_fp
            result["filterpy_max_diff_m"] = float(np.max(np.abs(X_fp[:, [0, 3]] - X_ref[:, [0, 3]])))
    return LogBench(**result)


def peak_memory_of_run(log: SensorLog, config: EstimatorConfig, covariance: str = "full") -> tuple[float, float]:
    """Peak traced memory [MB] and throughput [rows/s] of one batch run (estimate included).

    The throughput is timed on an untraced run: tracing slows every Python allocation, which
    would charge the filter for the tracer."""
    from .estimator.init import pose_from_truth

    x0 = np.array(pose_from_truth(log))
    start = time.perf_counter()
    run_estimator(log, config, x0, covariance=covariance)
    elapsed = time.perf_counter() - start
    tracemalloc.start()
    run_estimator(log, config, x0, covariance=covariance)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 1e6, log.n_samples / elapsed


def has_filterpy() -> bool:
    """Whether the FilterPy baseline can run."""
    try:
        import filterpy.kalman  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class FaultResult:
    """One log under one injected fault.

    A random fault (one with a seed) is drawn ``draws`` times: ``position_rmse_m`` and ``ratio``
    are then the medians over the draws, ``draw_ratios`` each draw's ratio (a single draw of 50%
    dropout can drop the one along-track sensor for 0.6 s at the worst moment, or not).

    The ``kidnap`` fault (:func:`arenaloc.faults.kidnapped_run`) reports ``recovery_s`` (seconds
    after the kidnap until the position error is back within 5 cm for good; inf if never), how
    many relocalizations reset the filter (``relocalizations``) and how many found several poses
    and none clearly (``ambiguous_relocalizations``), and whether the true position was within
    5 cm of a hypothesis of the first search (``true_pose_among_hypotheses``; None if no search ran).
    """

    log: str
    fault: str
    clean_position_rmse_m: float
    position_rmse_m: float
    ratio: float
    finite: bool
    max_error_during_blackout_m: float | None = None
    recovery_s: float | None = None
    draw_ratios: tuple[float, ...] = ()
    relocalizations: int | None = None
    ambiguous_relocalizations: int | None = None
    true_pose_among_hypotheses: bool | None = None
    #: Seconds where the position was more than :data:`LOST_M` off while the filter's 3-sigma
    #: did not cover the error and no divergence was reported (the worst draw): lost while confident.
    overconfident_s: float = 0.0


#: A position error beyond this is being lost [m].
LOST_M = 0.3


def overconfident_s(est: Estimate, truth: GroundTruth, lost_m: float = LOST_M) -> float:
    """Seconds of ``est`` where the position error exceeds ``lost_m``, the filter's standard
    deviation along the error times 3 is smaller than the error, and no divergence episode was
    reported: the filter was lost while it claimed to know where it was."""
    from .evaluation.metrics import position_error_m

    err = position_error_m(est.X, truth)
    lost = np.flatnonzero(np.isfinite(err) & (err > lost_m))
    if lost.size == 0:
        return 0.0
    e = est.X[lost][:, [0, 3]] - truth.position_m[lost, :2]
    u = e / np.linalg.norm(e, axis=1, keepdims=True)
    if est.P is not None and est.P.ndim == 3:
        Pxy = est.P[lost][:, [0, 3]][:, :, [0, 3]]
        std = np.sqrt(np.einsum("ni,nij,nj->n", u, Pxy, u))
    else:
        std = np.zeros(lost.size)
    uncovered = err[lost] > 3.0 * std
    if est.diagnostics:
        for ep in est.divergence_episodes():
            uncovered &= ~((est.t_s[lost] >= ep.start_s) & (est.t_s[lost] <= ep.end_s))
    dt = float(np.median(np.diff(est.t_s))) if est.t_s.size > 1 else 0.0
    return float(uncovered.sum() * dt)


def recovery_time_s(t_s: np.ndarray, error_m: np.ndarray, end_s: float, within_m: float = 0.05) -> float:
    """Seconds after ``end_s`` until the error is back within ``within_m`` for good (0 if it never left)."""
    after = t_s >= end_s
    bad = np.flatnonzero(after & ~(error_m <= within_m))
    if bad.size == 0:
        return 0.0
    if bad[-1] == t_s.size - 1:
        return float("inf")
    return float(t_s[bad[-1] + 1] - end_s)


def _finite(est) -> bool:  # noqa: ANN001 - Estimate
    return bool(np.all(np.isfinite(est.X)) and (est.P is None or np.all(np.isfinite(est.P))))


def fault_bench(log: SensorLog, config: EstimatorConfig, draws: int = 1) -> list[FaultResult]:
    """Position RMSE of ``log`` clean and with each fault of :data:`arenaloc.faults.FAULTS` injected.

    Each random fault is drawn ``draws`` times (seeds counted up from the fault's default one);
    its figures are the medians over the draws.
    """
    import inspect

    from .estimator.batch import localize
    from .evaluation.metrics import accuracy, position_error_m
    from .faults import FAULTS, blackout_window

    clean_run = localize(log, config)
    clean = accuracy(clean_run.X, log.ground_truth).position_rmse_m
    out = [FaultResult(log.name, "none", clean, clean, 1.0, _finite(clean_run),
                       overconfident_s=overconfident_s(clean_run, log.ground_truth))]
    for name, inject in FAULTS.items():
        seed = inspect.signature(inject).parameters.get("seed")
        if seed is not None and draws > 1:
            runs = [localize(inject(log, seed=seed.default + k), config) for k in range(draws)]
            rmses = [accuracy(e.X, log.ground_truth).position_rmse_m for e in runs]
            rmse = float(np.median(rmses))
            out.append(FaultResult(log.name, name, clean, rmse, rmse / clean, all(_finite(e) for e in runs),
                                   draw_ratios=tuple(r / clean for r in rmses),
                                   overconfident_s=max(overconfident_s(e, log.ground_truth) for e in runs)))
            continue
        est = localize(inject(log), config)
        rmse = accuracy(est.X, log.ground_truth).position_rmse_m
        extra = {}
        if name == "tof_blackout_3s":
            start, end = blackout_window(log)
            err = position_error_m(est.X, log.ground_truth)
            during = (log.t_s >= start) & (log.t_s < end)
            extra = {"max_error_during_blackout_m": float(np.nanmax(err[during])),
                     "recovery_s": recovery_time_s(log.t_s, err, end)}
        out.append(FaultResult(log.name, name, clean, rmse, rmse / clean,
                               _finite(est), overconfident_s=overconfident_s(est, log.ground_truth),
                               **extra))
    out.append(kidnap_result(log, config, clean))
    return out


def kidnap_result(log: SensorLog, config: EstimatorConfig, clean_position_rmse_m: float) -> FaultResult:
    """The ``kidnap`` row of :func:`fault_bench` (see :class:`FaultResult`)."""
    from .estimator.health import Outcome
    from .evaluation.metrics import accuracy, position_error_m
    from .faults import kidnapped_run

    run = kidnapped_run(log, config)
    err = position_error_m(run.X, log.ground_truth)
    rmse = accuracy(run.X, log.ground_truth).position_rmse_m
    found = None
    if run.relocalizations and run.relocalizations[0].hypotheses:
        first = run.relocalizations[0]
        clock = filter_times(log, config)
        i = min(int(np.searchsorted(clock, first.t_s)), log.n_samples - 1)
        truth = log.ground_truth.position_m[i, :2]
        found = any(math.hypot(h.x_m - truth[0], h.y_m - truth[1]) <= 0.05 for h in first.hypotheses)
    return FaultResult(log.name, "kidnap", clean_position_rmse_m, rmse, rmse / clean_position_rmse_m,
                       bool(np.all(np.isfinite(run.X))), recovery_s=recovery_time_s(log.t_s, err, run.kidnap_s),
                       relocalizations=sum(r.outcome is Outcome.RELOCALIZED for r in run.relocalizations),
                       ambiguous_relocalizations=sum(r.ambiguous for r in run.relocalizations),
                       true_pose_among_hypotheses=found)
