"""Global start (``--init global``) from random start poses on the simulator.

    PYTHONPATH=src python benchmarks/global_start.py [--poses 100] [--arena square|box] [--seed 0]
    PYTHONPATH=src python benchmarks/global_start.py --logs ../shared/data/task*.mat

Each run draws a start pose uniformly in the arena's free space (0.25 m from every wall, any
heading), simulates a ``tour`` (55-90 s) from it with ``matched_config()``'s sensors (2 s still, then
stop-and-go moves), finds the start with :func:`arenaloc.estimator.batch.global_start` and runs
the filter from the chosen hypothesis. It prints:

* how often the true start is among the reported hypotheses (within 5 cm and 5 degrees);
* after 5 s of motion (t = 7 s), how often the estimate is within 5 cm and 5 degrees of the truth,
  how often the start was reported ambiguous, and how often it was *wrong*: not ambiguous and
  not within (the failure that must not happen). The estimate's heading in the arena is the
  sensors' heading, ``X[YAW] + frame_yaw_rad``: a global start, like a blind one, defines its own
  frame by its start heading, and the ToF beams correct the arena heading through the frame
  offset (the count on ``X[YAW]`` alone, the start frame's heading, is printed too);
* the same accuracy up to the arena's rotation symmetry (the estimate rotated by the symmetry
  that brings it nearest the truth): what a symmetry-breaking cue (which wall is north) would give.

``--arena square`` is the shipped 2.4 m square: every pose has three rotated images that read the
same ranges for ever, so every start is ambiguous by construction. ``--arena box`` adds a
0.3 m x 0.3 m obstacle off-centre, which breaks the symmetry.

``--logs`` compares ``--init blind`` with ``--init global`` on real logs (position RMSE, frame-aligned
yaw RMSE), and the global run's figures up to the arena's rotation symmetry.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from arenaloc.arena import Arena
from arenaloc.estimator.batch import global_start, run_estimator
from arenaloc.estimator.globalloc import arena_rotations, rotate_pose, same_pose
from arenaloc.simulation import matched_config
from arenaloc.simulation.scenarios import simulate_config

#: Seconds the tour stands still at its start, and how long after it the estimate is judged.
STILL_S, MOTION_S = 2.0, 5.0
WITHIN_M, WITHIN_DEG = 0.05, 5.0

BOX = ((0.35, 0.45), (0.65, 0.45), (0.65, 0.75), (0.35, 0.75))


def config_for(arena: str):  # noqa: ANN201 - an EstimatorConfig
    """``matched_config()``, with the off-centre box obstacle for ``box``."""
    config = matched_config()
    if arena == "box":
        outline = ((-1.2, -1.2), (1.2, -1.2), (1.2, 1.2), (-1.2, 1.2))
        config = config.model_copy(update={"arena": config.arena.model_copy(update={"outline": outline,
                                                                                    "obstacles": (BOX,)})})
    return config


def rotated_estimate(X: np.ndarray, rotation: tuple[float, float, float]) -> np.ndarray:
    """The estimate's x, y, yaw rotated by an arena symmetry (the filter is equivariant under it)."""
    out = X.copy()
    for i in range(X.shape[0]):
        out[i, 0], out[i, 3], out[i, 6] = rotate_pose((X[i, 0], X[i, 3], X[i, 6]), rotation)
    return out


def real_logs(paths: list[str]) -> None:
    """``--init blind`` against ``--init global`` on real logs: position RMSE and aligned yaw RMSE."""
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.metrics import accuracy
    from arenaloc.io import load_log

    config = default_config()
    rotations = arena_rotations(Arena.from_config(config.arena))
    print("log        blind pos mm  yaw_al deg | global pos mm  yaw_al deg  ambiguous (reason, n) "
          "| up to symmetry pos mm  yaw_al deg")
    for path in paths:
        log = load_log(path, config)
        blind = accuracy(localize(log, config, "blind", covariance="none").X, log.ground_truth)
        found = global_start(log, config)
        X = run_estimator(log, config, np.array(found.pose), blind=True, covariance="none",
                          heading_std_rad=found.heading_std_rad).X
        glob = accuracy(X, log.ground_truth)
        best = min([glob] + [accuracy(rotated_estimate(X, r), log.ground_truth) for r in rotations],
                   key=lambda a: a.position_rmse_m)
        print(f"{log.name:10s} {blind.position_rmse_m * 1000:12.2f} {blind.yaw_aligned_rmse_deg:11.2f} | "
              f"{glob.position_rmse_m * 1000:13.1f} {glob.yaw_aligned_rmse_deg:11.2f}  "
              f"{str(found.ambiguous):5s} ({found.reason.value}, {len(found.hypotheses)}) | "
              f"{best.position_rmse_m * 1000:21.2f} {best.yaw_aligned_rmse_deg:11.2f}")


def main() -> None:
    """Parse the options, run the poses, print the summary."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=int, default=100, help="number of random start poses (default 100)")
    ap.add_argument("--arena", choices=("square", "box"), default="square")
    ap.add_argument("--seed", type=int, default=0, help="seed of the start poses")
    ap.add_argument("--logs", nargs="+", help="instead: compare --init blind and global on these real logs")
    args = ap.parse_args()
    if args.logs:
        real_logs(args.logs)
        return
    config = config_for(args.arena)
    arena = Arena.from_config(config.arena)
    rotations = arena_rotations(arena)
    rng = np.random.default_rng(args.seed)
    x0, x1, y0, y1 = arena.bounds
    counts = {"truth_in": 0, "within": 0, "ambiguous": 0, "wrong": 0, "within_sym": 0, "within_start_frame": 0}
    hyps, times = [], []
    for k in range(args.poses):
        while True:
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
            if arena.contains(x, y, 0.25):
                break
        truth = (x, y, rng.uniform(-math.pi, math.pi))
        log = simulate_config(config, "tour", seed=args.seed * 100_000 + k, duration_s=None, start_pose=truth)
        t = time.perf_counter()
        found = global_start(log, config)
        est = run_estimator(log, config, np.array(found.pose), blind=True, covariance="none",
                            heading_std_rad=found.heading_std_rad)
        times.append(time.perf_counter() - t)
        hyps.append(len(found.hypotheses))
        truth_in = any(same_pose(h.pose, truth, WITHIN_M, math.radians(WITHIN_DEG)) for h in found.hypotheses)
        counts["truth_in"] += truth_in
        if not truth_in:
            print(f"  truth not among the hypotheses: pose {k} truth {truth[0]:.3f} {truth[1]:.3f} "
                  f"{math.degrees(truth[2]):.1f} deg")
        i = int(np.searchsorted(log.t_s, STILL_S + MOTION_S))
        gt = log.ground_truth
        true_now = (float(gt.position_m[i, 0]), float(gt.position_m[i, 1]), float(gt.yaw_rad()[i]))
        start_frame_now = (float(est.X[i, 0]), float(est.X[i, 3]), float(est.X[i, 6]))
        est_now = (start_frame_now[0], start_frame_now[1], start_frame_now[2] + float(est.frame_yaw_rad[i]))
        ok = same_pose(est_now, true_now, WITHIN_M, math.radians(WITHIN_DEG))
        counts["within_start_frame"] += same_pose(start_frame_now, true_now, WITHIN_M, math.radians(WITHIN_DEG))
        ok_sym = ok or any(same_pose(rotate_pose(est_now, r), true_now, WITHIN_M, math.radians(WITHIN_DEG))
                           for r in rotations)
        counts["within"] += ok
        counts["within_sym"] += ok_sym
        counts["ambiguous"] += found.ambiguous
        counts["wrong"] += (not ok) and not found.ambiguous
        if not ok:
            what = f"ambiguous ({found.reason.value})" if found.ambiguous else "wrong"
            print(f"  {what}: pose {k} truth {truth[0]:.3f} {truth[1]:.3f} {math.degrees(truth[2]):.1f} deg")
        if (k + 1) % 10 == 0:
            print(f"  {k + 1} poses: {counts}", flush=True)
    n = args.poses
    print(f"{n} random global starts, arena {args.arena} ({len(rotations)} rotation symmetries), matched_config")
    print(f"true start among the hypotheses: {counts['truth_in']}/{n} = {100 * counts['truth_in'] / n:.1f}%  "
          f"(hypotheses per start: median {np.median(hyps):.0f}, max {max(hyps)})")
    print(f"after {MOTION_S:g} s of motion within {WITHIN_M * 100:g} cm and {WITHIN_DEG:g} deg: "
          f"{counts['within']}/{n} = {100 * counts['within'] / n:.1f}%; reported ambiguous "
          f"{counts['ambiguous']}/{n}; wrong and not reported ambiguous {counts['wrong']}/{n}")
    print(f"within, judging the start frame's heading X[YAW] instead of the sensors': "
          f"{counts['within_start_frame']}/{n} = {100 * counts['within_start_frame'] / n:.1f}%")
    print(f"within up to the arena's rotation symmetry: {counts['within_sym']}/{n} = {100 * counts['within_sym'] / n:.1f}%")
    print(f"global start + filter run: median {np.median(times):.2f} s per start")


if __name__ == "__main__":
    main()
