"""The RTS smoother against the filter: accuracy, path length, consistency, time and memory.

    PYTHONPATH=src python benchmarks/smoother_bench.py [--logs] [--monte-carlo N] [--long S]

``--logs`` (default when nothing is asked): every task log from its ``--init gt`` start, the
filter (``run_estimator``) and the smoother (``smooth``) from the same start and with the same
``--covariance``: position RMSE of both and their ratio, path length of both and of the ground
truth, and the cost of smoothing: the whole ``smooth`` call alone (its own forward recording, the
backward pass and the output) and with ``on_filtered`` (its forward pass also the filter's run,
as ``arenaloc run --smooth`` runs it), each against the whole filter-only run of the same log
(``run_estimator``), median of ``--repeat`` runs each, alternating in this process, as this
thread's CPU time (the machine is shared: CPU time is what the work costs) and as wall time. The
issue's bar: smoothing <= 2x the filter's time.

``--monte-carlo N``: seeds 0..N-1 of ``simulate("circuit")`` with ``matched_config()``:
mean (x, y, yaw) NEES of the filter and of the smoother against the 95% band for N runs.

``--long S``: a simulated ``tour`` (seed 1; its stop-and-go moves fill S seconds, where the
``random`` drive loses the default config's filter on an hour's run) written as a log, then
``arenaloc run LOG -o DIR`` and ``arenaloc run LOG --smooth -o DIR`` each in a fresh process:
wall time and peak resident memory of each (``wait4``'s ``ru_maxrss``, as ``/usr/bin/time -v``
reports it). The issue's bar: the smoothing run <= 1 GB.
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


def _timed(fn):  # noqa: ANN001, ANN202
    """``fn()``'s result, wall time and this thread's CPU time [s]."""
    w, c = time.perf_counter(), time.thread_time()
    out = fn()
    return out, time.perf_counter() - w, time.thread_time() - c


def bench_logs(repeat: int, covariance: str) -> None:
    """Per task log: RMSE, path length, and the filter's, the smoother's and the shared run's times (medians, interleaved)."""
    from arenaloc.io import load_log

    cfg = default_config()
    print(f"covariance {covariance}; times: median of {repeat} runs each, the three alternating; CPU [ms] of the"
          " whole call: filter = run_estimator, smooth = smooth() alone (its own forward pass), both = smooth() with"
          " on_filtered (one forward pass gives the filter's estimate too, as run --smooth)")
    print(f"{'log':9s} {'rmse f mm':>9s} {'rmse s mm':>9s} {'s/f':>5s} {'path f':>7s} {'path s':>7s} {'path gt':>7s}"
          f" {'filter':>7s} {'smooth':>7s} {'fwd':>6s} {'bwd':>6s} {'both':>7s} {'alone/f':>7s} {'added/f':>7s}"
          f" {'wall a/f':>8s} {'wall +/f':>8s}")
    alone_ratios, added_ratios = [], []
    for name in TASK_LOGS:
        log = load_log(DATA / f"{name}.mat")
        start = dict(best_start(log, cfg, "gt").run_kwargs(), covariance=covariance)
        filtered, (smoothed, _) = run_estimator(log, cfg, **start), smooth(log, cfg, **start)  # compile, warm
        smooth(log, cfg, **start, on_filtered=lambda est: None)
        w_f, w_s, w_b, c_f, c_s, c_b, fwd, bwd = ([] for _ in range(8))
        for _ in range(repeat):  # alternating, so that all see the same machine load
            _, w, c = _timed(lambda: run_estimator(log, cfg, **start))  # noqa: B023
            w_f.append(w)
            c_f.append(c)
            (_, timing), w, c = _timed(lambda: smooth(log, cfg, **start))  # noqa: B023
            w_s.append(w)
            c_s.append(c)
            fwd.append(timing.forward_s)
            bwd.append(timing.backward_s)
            _, w, c = _timed(lambda: smooth(log, cfg, **start, on_filtered=lambda est: None))  # noqa: B023
            w_b.append(w)
            c_b.append(c)
        med = statistics.median
        cf, cs, cb = med(c_f), med(c_s), med(c_b)
        alone_ratios.append(cs / cf)
        added_ratios.append((cb - cf) / cf)
        gt = log.ground_truth
        rf, rs = accuracy(filtered.X, gt).position_rmse_m, accuracy(smoothed.X, gt).position_rmse_m
        pf, ps = path_length_m(filtered.X), path_length_m(smoothed.X)
        pg = path_length_m(gt.position_m)  # x, y are its first two columns, as an estimate's
        print(f"{name:9s} {rf * 1e3:9.2f} {rs * 1e3:9.2f} {rs / rf:5.2f} {pf:7.2f} {ps:7.2f} {pg:7.2f}"
              f" {cf * 1e3:7.1f} {cs * 1e3:7.1f} {med(fwd) * 1e3:6.1f} {med(bwd) * 1e3:6.1f} {cb * 1e3:7.1f}"
              f" {cs / cf:7.2f} {(cb - cf) / cf:7.2f} {med(w_s) / med(w_f):8.2f} {(med(w_b) - med(w_f)) / med(w_f):8.2f}")
    print(f"CPU, smooth() alone / filter: median {statistics.median(alone_ratios):.2f}, worst {max(alone_ratios):.2f};"
          f" what smoothing adds to the filter's run (both - filter) / filter: median"
          f" {statistics.median(added_ratios):.2f}, worst {max(added_ratios):.2f} (bar: smoothing <= 2x the filter)")


def bench_monte_carlo(n: int) -> None:
    """Mean (x, y, yaw) NEES of filter and smoother over ``n`` simulated circuits."""
    from scipy.stats import chi2

    from arenaloc.simulation import matched_config, simulate

    cfg = matched_config()
    rows = []
    for seed in range(n):
        log = simulate("circuit", seed=seed)
        start = best_start(log, cfg, "gt").run_kwargs()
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
    """Simulate a long tour, then ``arenaloc run`` it with and without ``--smooth``, each in a fresh process."""
    import os
    import subprocess
    import sys
    import tempfile

    from arenaloc.io.simulink import write_plain_mat
    from arenaloc.simulation import simulate

    t = time.perf_counter()
    log = simulate("tour", seed=1, duration_s=duration_s)
    print(f"simulated tour seed 1, {duration_s:.0f} s asked: {log.t_s.size} rows, {log.duration_s:.0f} s,"
          f" in {time.perf_counter() - t:.0f} s")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    with tempfile.TemporaryDirectory() as tmp:
        path = write_plain_mat(log, Path(tmp) / "long.mat")
        del log
        for extra in ([], ["--smooth"]):
            cmd = [sys.executable, "-m", "arenaloc", "run", str(path), "-o", str(Path(tmp) / "out"), *extra]
            t = time.perf_counter()
            proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            out = proc.stdout.read()
            _, status, usage = os.wait4(proc.pid, 0)
            proc.returncode = os.waitstatus_to_exitcode(status)
            if proc.returncode:
                raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode})")
            print(f"arenaloc run {' '.join(extra) or '(filter only)':10s}: {time.perf_counter() - t:6.1f} s wall,"
                  f" peak RSS {usage.ru_maxrss / 1024:6.0f} MiB (bar for --smooth: 1024)")
            print("   " + "\n   ".join(line for line in out.splitlines() if line.strip()))


def main() -> None:
    """Parse the options and run the asked benchmarks."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", action="store_true", help="the task logs (default if nothing else is asked)")
    ap.add_argument("--repeat", type=int, default=7, help="runs per timing (median; default 7)")
    ap.add_argument("--covariance", choices=("full", "diag", "none"), default="full",
                    help="what both keep of the covariance per row (default full)")
    ap.add_argument("--monte-carlo", type=int, default=0, metavar="N", help="N simulated circuits' NEES")
    ap.add_argument("--long", type=float, default=0.0, metavar="S", help="run a simulated tour of S seconds with and without --smooth")
    args = ap.parse_args()
    if args.logs or not (args.monte_carlo or args.long):
        bench_logs(args.repeat, args.covariance)
    if args.monte_carlo:
        bench_monte_carlo(args.monte_carlo)
    if args.long:
        bench_long(args.long)


if __name__ == "__main__":
    main()
