"""How the filter holds its position at a stop with the motors vibrating: the quiet-IMU stillness
test alone (``stillness.vibration_enabled = false``, the filter before issue 16) against both tests.

    PYTHONPATH=src python benchmarks/vibrating_stop.py [--seeds 20]

Runs seeds 0..N-1 of ``simulate("vibrating_stop", seed)`` (a stop with 0.55 m/s^2 and 0.04 rad/s
of vibration where no beam sees motion along y) through ``localize(log, config, "gt")`` with the
shipped profile, and prints per seed and in summary the drift during the stop (how far the
estimate moves once the stop has lasted 1 s, :func:`arenaloc.evaluation.stops.stop_holds`) and
the error at its end. One process, no parallelism.
"""

from __future__ import annotations

import argparse

import numpy as np

from arenaloc.config import default_config
from arenaloc.estimator.batch import localize
from arenaloc.evaluation.stops import stop_holds
from arenaloc.simulation import simulate


def main() -> None:
    """Parse the options, run the seeds, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="number of seeds, 0..N-1 (default 20)")
    args = ap.parse_args()
    both = default_config()
    quiet = both.model_copy(update={"stillness": both.stillness.model_copy(update={"vibration_enabled": False})})
    rows = []
    for seed in range(args.seeds):
        log = simulate("vibrating_stop", seed=seed)
        row = []
        for config in (quiet, both):
            est = localize(log, config, "gt", covariance="none")
            # The stop between the two moves (the run also stands still at its start and end).
            hold = next(h for h in stop_holds(log.t_s, est.X, log.ground_truth) if 2.5 < h.t_start_s
                        and h.t_end_s < log.t_s[-1] - 1.0)
            row += [hold.drift_m, hold.error_end_m]
        rows.append(row)
        print(f"seed {seed:3d}  stop {hold.t_start_s:5.2f}-{hold.t_end_s:5.2f} s  drift {row[0] * 100:6.1f} -> "
              f"{row[2] * 100:5.2f} cm  error at its end {row[1] * 100:6.1f} -> {row[3] * 100:5.2f} cm")
    r = np.array(rows) * 100
    for label, k in (("quiet test only", 0), ("with the vibration test", 2)):
        print(f"{label:24s} drift median {np.median(r[:, k]):6.2f} cm, max {np.max(r[:, k]):6.2f} cm, "
              f"> 1 cm in {np.sum(r[:, k] > 1.0)}/{len(r)}; error at the stop's end median "
              f"{np.median(r[:, k + 1]):6.2f} cm, max {np.max(r[:, k + 1]):6.2f} cm")


if __name__ == "__main__":
    main()
