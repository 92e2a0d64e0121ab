"""The RTS smoother against the filter: accuracy, path length, consistency, time and memory.

    PYTHONPATH=src python benchmarks/smoother_bench.py [--logs] [--monte-carlo N] [--long S]

``--logs`` (default when nothing is asked): every task log from its ``--init gt`` start, the
filter (``run_estimator``) and the smoother (``smooth``) from the same start and with the same
``--covariance``: position RMSE of both and their ratio, path length of both and of the ground
truth, and times (median of ``--repeat`` runs each, alternating in this process): the whole
filter call, the whole smoother call, its forward recording and backward pass, and the
smoother / filter ratio (the issue's bar: at most 2).

``--monte-carlo N``: seeds 0..N-1 of ``simulate("circuit")`` with ``matched_config()``:
mean (x, y, yaw) NEES of the filter and of the smoother against the 95% band for N runs.

``--long S``: a simulated ``random`` run of S seconds smoothed in checkpointed chunks; prints
its nodes, chunks, times and the process's peak resident memory before and after smoothing.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from arenaloc.config import default_config
from arenaloc.estimator.batch import best_start, run_estimator
from arenaloc.estimator.smoother import smooth
from arenaloc.evaluation.metrics import accuracy, nees, path_length_m

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TASK_LOGS = ("task1_1", "task1_2", "task2_1", "task2_2", "task2_3")


def _median_time(fn, repeat: int):  # noqa: ANN001, ANN202
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def bench_logs(repeat: int, covariance: str) -> None:
    """Per task log: RMSE, path length, and the filter's and the smoother's whole run times (medians, interleaved)."""
    from arenaloc.io import load_log

    cfg = default_config()
    print(f"covariance {covariance}; times: median of {repeat} runs each, filter and smoother alternating")
    print(f"{'log':9s} {'rmse f mm':>9s} {'rmse s mm':>9s} {'s/f':>5s} {'path f':>7s} {'path s':>7s} {'path gt':>7s}"
          f" {'filter ms':>9s} {'smooth ms':>9s} {'fwd ms':>7s} {'bwd ms':>7s} {'smooth/filter':>13s}")
    ratios = []
    for name in TASK_LOGS:
        log = load_log(DATA / f"{name}.mat")
        pose, blind, offset = best_start(log, cfg, "gt")
        start = dict(x0=np.array(pose), blind=blind, frame_yaw_offset_rad=offset, covariance=covariance)
        filtered, (smoothed, _) = run_estimator(log, cfg, **start), smooth(log, cfg, **start)  # compile, warm
        t_f, t_s, fwd, bwd = [], [], [], []
        for _ in range(repeat):  # alternating, so that both see the same machine load
            t = time.perf_counter()
            run_estimator(log, cfg, **start)
            t_f.append(time.perf_counter() - t)
            t = time.perf_counter()
            _, timing = smooth(log, cfg, **start)
            t_s.append(time.perf_counter() - t)
            fwd.append(timing.forward_s)
            bwd.append(timing.backward_s)
        tf, ts = statistics.median(t_f), statistics.median(t_s)
        ratios.append(ts / tf)
        gt = log.ground_truth
        rf, rs = accuracy(filtered.X, gt).position_rmse_m, accuracy(smoothed.X, gt).position_rmse_m
        pf, ps = path_length_m(filtered.X), path_length_m(smoothed.X)
        pg = path_length_m(gt.position_m)  # x, y are its first two columns, as an estimate's
        print(f"{name:9s} {rf * 1e3:9.2f} {rs * 1e3:9.2f} {rs / rf:5.2f} {pf:7.2f} {ps:7.2f} {pg:7.2f}"
              f" {tf * 1e3:9.1f} {ts * 1e3:9.1f} {statistics.median(fwd) * 1e3:7.1f} {statistics.median(bwd) * 1e3:7.1f}"
              f" {ts / tf:13.2f}")
    print(f"smooth/filter: median {statistics.median(ratios):.2f}, worst {max(ratios):.2f} (bar: <= 2)")


def bench_monte_carlo(n: int) -> None:
    """Mean (x, y, yaw) NEES of filter and smoother over ``n`` simulated circuits."""
    from scipy.stats import chi2

    from arenaloc.simulation import matched_config, simulate

    cfg = matched_config()
    rows = []
    for seed in range(n):
        log = simulate("circuit", seed=seed)
        pose, blind, offset = best_start(log, cfg, "gt")
        start = dict(x0=np.array(pose), blind=blind, frame_yaw_offset_rad=offset)
        f = run_estimator(log, cfg, **start)
        s = smooth(log, cfg, **start)[0]
        gt = log.ground_truth
        rows.append((np.nanmean(nees(f.X, f.P, gt)), np.nanmean(nees(s.X, s.P, gt)),
                     accuracy(f.X, gt).position_rmse_m, accuracy(s.X, gt).position_rmse_m))
    a = np.array(rows)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    for label, col in (("filter", 0), ("smoother", 1)):
        m = float(np.mean(a[:, col]))
        verdict = "inside" if lo < m < hi else ("below" if m <= lo else "above")
        print(f"{label:8s} NEES (x, y, yaw) mean {m:.3f}  95% band [{lo:.3f}, {hi:.3f}] -> {verdict};"
              f" position RMSE mean {np.mean(a[:, col + 2]) * 1e3:.2f} mm")


def bench_long(duration_s: float) -> None:
    """Simulate a long run, then smooth it in a fresh process (so its peak memory is the log's and the smoother's)."""
    import subprocess
    import sys
    import tempfile

    from arenaloc.io.simulink import write_plain_mat
    from arenaloc.simulation import simulate

    t = time.perf_counter()
    log = simulate("random", seed=0, duration_s=duration_s)
    print(f"simulated {duration_s:.0f} s ({log.t_s.size} rows) in {time.perf_counter() - t:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        path = write_plain_mat(log, Path(tmp) / "long.mat")
        del log
        subprocess.run([sys.executable, __file__, "--smooth-file", str(path)], check=True)


def _rss_mib(field: str) -> float:
    """``VmRSS`` (now) or ``VmHWM`` (peak since the last reset) of this process [MiB] (Linux)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return float(line.split()[1]) / 1024
    return float("nan")


def _reset_peak_rss() -> None:
    """Start a new peak-RSS window (Linux: writing 5 to ``/proc/self/clear_refs`` resets ``VmHWM``)."""
    import gc

    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")


def smooth_file(path: str) -> None:
    """Smooth a log file; print times, and peak resident memory of the filter's and the smoother's run (Linux)."""
    from arenaloc.io import load_log
    from arenaloc.simulation import matched_config

    log = load_log(path)
    cfg = matched_config()
    pose, blind, offset = best_start(log, cfg, "gt")
    start = dict(x0=np.array(pose), blind=blind, frame_yaw_offset_rad=offset)
    _reset_peak_rss()
    loaded = _rss_mib("VmRSS")
    t_f, filtered = _median_time(lambda: run_estimator(log, cfg, **start, covariance="full"), 1)
    peak_f = _rss_mib("VmHWM")
    del filtered
    _reset_peak_rss()
    est, timing = smooth(log, cfg, **start)
    peak_s = _rss_mib("VmHWM")
    print(f"filter {t_f:.1f} s; smoother {timing.total_s:.1f} s (forward {timing.forward_s:.1f} s, backward"
          f" {timing.backward_s:.1f} s, {timing.chunks} chunks); X and P out {(est.X.nbytes + est.P.nbytes) / 2**20:.0f} MiB")
    print(f"RSS {loaded:.0f} MiB with the log loaded; peak {peak_f:.0f} MiB filtering (full P), {peak_s:.0f} MiB smoothing:"
          f" +{peak_f - loaded:.0f} and +{peak_s - loaded:.0f} MiB")


def main() -> None:
    """Parse the options and run the asked benchmarks."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", action="store_true", help="the task logs (default if nothing else is asked)")
    ap.add_argument("--repeat", type=int, default=7, help="runs per timing (median; default 7)")
    ap.add_argument("--covariance", choices=("full", "diag", "none"), default="full",
                    help="what both keep of the covariance per row (default full)")
    ap.add_argument("--monte-carlo", type=int, default=0, metavar="N", help="N simulated circuits' NEES")
    ap.add_argument("--long", type=float, default=0.0, metavar="S", help="smooth a simulated run of S seconds")
    ap.add_argument("--smooth-file", metavar="FILE", help=argparse.SUPPRESS)  # --long's second process
    args = ap.parse_args()
    if args.smooth_file:
        smooth_file(args.smooth_file)
        return
    if args.logs or not (args.monte_carlo or args.long):
        bench_logs(args.repeat, args.covariance)
    if args.monte_carlo:
        bench_monte_carlo(args.monte_carlo)
    if args.long:
        bench_long(args.long)


if __name__ == "__main__":
    main()
