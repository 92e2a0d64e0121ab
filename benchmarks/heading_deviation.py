"""Where the frame-aligned yaw deviates from the run's own offset by more than a limit, and whose it is.

    PYTHONPATH=src python benchmarks/heading_deviation.py [--init blind] [--limit 1.0] [--window 1.0] [--tof-window 0.5] [--config FILE] [LOG ...]

For each real task log (default: the five in ../shared/data), runs ``localize`` and lists every
stretch after the first second where the frame-aligned yaw error is over ``--limit`` degrees on
rows the motion capture's own heading does not glitch (:func:`arenaloc.evaluation.metrics.yaw_deviation_episodes`
over :func:`~arenaloc.evaluation.metrics.yaw_glitch_rows`). Per stretch: its peak, the truth's yaw
rate there, and a split of the error at the peak into

* ``gyro``: the gyro alone, dead-reckoned (profile scale, bias and latency) from the filter's heading
  ``--window`` seconds before the peak, against the truth (what a filter that trusted its gyro
  completely over that window would show), and
* ``updates``: the rest, what the filter's other updates (ToF, stillness, bias) did to its
  heading over the window beyond the gyro's integration.

An error that is all ``gyro`` the filter inherited from gyro against motion capture over the
window; one that is ``updates`` the filter made.

Which of the two headings is wrong, the filter's or the motion capture's, the ToF ranges can
referee (``tof_fix``): with the truth's position held, the heading correction ``d`` that the ToF
ranges read within ``--tof-window`` seconds around the peak ask of the truth's heading (put into
the sensors' frame by the run's own offset and frame state), a least-squares fit of
``z - r(truth pose) = H_yaw d`` (:func:`arenaloc.evaluation.referee.tof_heading_fix`), ``+-`` its
standard error from the fit's own residuals.
``d`` near 0 says the ranges side with the truth; ``d`` near ``peak`` with the filter (its heading
is truth + peak). One process; prints a table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from arenaloc.calibration.gyro import integrated_rate
from arenaloc.config import load_config
from arenaloc.estimator.batch import localize
from arenaloc.estimator.state import YAW
from arenaloc.evaluation.metrics import aligned_yaw_error_deg, wrap_deg, yaw_deviation_episodes, yaw_glitch_rows
from arenaloc.evaluation.referee import tof_heading_fix
from arenaloc.pipeline import default_data_dir, load_checked

TASK_LOGS = ("task1_1", "task1_2", "task2_1", "task2_2", "task2_3")


def main() -> None:
    """Parse the options, run the logs, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="*", help="log files (default: the task logs in the shared data folder)")
    ap.add_argument("--init", default="blind", help="start (default blind)")
    ap.add_argument("--limit", type=float, default=1.0, help="deviation limit [deg] (default 1)")
    ap.add_argument("--window", type=float, default=1.0, help="gyro dead-reckoning window [s] (default 1)")
    ap.add_argument("--tof-window", type=float, default=0.5, help="ToF referee window around the peak [s] (default 0.5)")
    ap.add_argument("--config", default=None, help="TOML file merged over the shipped robot profile")
    args = ap.parse_args()
    config = load_config(args.config)
    paths = [Path(p) for p in args.logs] or [default_data_dir() / f"{n}.mat" for n in TASK_LOGS]
    g = config.gyro
    print(f"init {args.init}, limit {args.limit:g} deg, gyro window {args.window:g} s")
    print(f"{'log':8s} {'from_s':>7s} {'to_s':>7s} {'peak_s':>7s} {'peak':>6s} {'gyro':>6s} {'updates':>7s} {'rate_dps':>8s} {'tof_fix':>13s} {'n':>3s}")
    for path in paths:
        log = load_checked(path, config=config)
        est = localize(log, config, args.init, covariance="none")
        truth = log.ground_truth
        aligned, offset = aligned_yaw_error_deg(est.X, truth)
        t = np.asarray(truth.t_s, dtype=float)
        episodes = yaw_deviation_episodes(aligned, t, args.limit, exclude=yaw_glitch_rows(truth))
        if not episodes:
            print(f"{log.name:8s} none over {args.limit:g} deg")
        tp, angle = integrated_rate(log, g.axis, g.sign, g.bias_radps / g.scale)
        # The gyro angle a reading later than its rate by gyro.latency_s gives at each row.
        gyro_deg = np.degrees(g.scale * np.interp(log.physical_time(t) + g.latency_s, tp, angle))
        yaw_true = np.degrees(truth.yaw_rad())
        for e in episodes:
            k = int(np.searchsorted(t, e.peak_s))
            k0 = int(np.searchsorted(t, e.peak_s - args.window))
            while k0 < k and not np.isfinite(aligned[k0]):
                k0 += 1
            # The gyro's heading from the filter's at k0; aligned by the run's own offset.
            gyro_only = np.degrees(est.X[k0, YAW]) + gyro_deg[k] - gyro_deg[k0]
            gyro_err = float(wrap_deg(np.array([gyro_only - yaw_true[k] - offset]))[0])
            lo, hi = max(k - 5, 0), min(k + 5, t.size - 1)
            rate = float(wrap_deg(np.array([yaw_true[hi] - yaw_true[lo]]))[0] / (t[hi] - t[lo]))
            fix = tof_heading_fix(log, config, est, offset, e.peak_s, args.tof_window)
            print(f"{log.name:8s} {e.start_s:7.2f} {e.end_s:7.2f} {e.peak_s:7.2f} {e.peak_deg:+6.2f} {gyro_err:+6.2f} "
                  f"{e.peak_deg - gyro_err:+7.2f} {rate:+8.1f} {fix.fix_deg:+6.2f} +-{fix.std_deg:4.2f} {fix.readings:3d}")


if __name__ == "__main__":
    main()
