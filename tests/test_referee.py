"""The ToF referee (arenaloc.evaluation.referee): on a simulated circuit, whose truth is the
sensors' heading, it asks no correction of the truth, and asks back a heading error put into the
truth over a stretch of the run, whatever the filter's heading."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from arenaloc.estimator.batch import localize
from arenaloc.evaluation.metrics import aligned_yaw_error_deg
from arenaloc.evaluation.referee import tof_heading_fix
from arenaloc.log import GroundTruth


@pytest.fixture(scope="module")
def circuit_run():
    from arenaloc.simulation import matched_config, simulate

    config = matched_config()
    log = simulate("circuit", seed=1)
    est = localize(log, config, "gt", covariance="none")
    _, offset_deg = aligned_yaw_error_deg(est.X, log.ground_truth)
    return log, config, est, offset_deg


def _truth_turned(truth: GroundTruth, rows: np.ndarray, angle_deg: float) -> GroundTruth:
    """The truth with its heading turned by ``angle_deg`` about world Z on ``rows``: q' = q_z q."""
    h = math.radians(angle_deg) / 2.0
    cz, sz = math.cos(h), math.sin(h)
    q = np.array(truth.quaternion_wxyz, dtype=float)
    w, x, y, z = q[rows].T
    q[rows] = np.column_stack([cz * w - sz * z, cz * x - sz * y, cz * y + sz * x, cz * z + sz * w])
    return GroundTruth(truth.t_s, truth.position_m, q)


def _sharp_windows(log, config, est, offset_deg):
    """Row times (mid-run) whose 1-s window fixes the heading to better than 0.5 deg."""
    t = np.asarray(log.ground_truth.t_s, dtype=float)
    return [float(t_s) for t_s in np.linspace(t[0] + 3.0, t[-1] - 3.0, 30)
            if tof_heading_fix(log, config, est, offset_deg, float(t_s), window_s=1.0).std_deg < 0.5]


def test_the_ranges_ask_nothing_of_a_right_truth(circuit_run):
    log, config, est, offset_deg = circuit_run
    sharp = _sharp_windows(log, config, est, offset_deg)
    assert len(sharp) >= 3
    for t_s in sharp:
        f = tof_heading_fix(log, config, est, offset_deg, t_s, window_s=1.0)
        assert f.readings >= 3
        assert abs(f.fix_deg) <= 4.0 * f.std_deg + 0.1, (t_s, f)


@pytest.mark.parametrize("error_deg", [1.5, -1.0])
def test_the_ranges_ask_back_a_heading_error_of_the_truth(circuit_run, error_deg):
    log, config, est, offset_deg = circuit_run
    t = np.asarray(log.ground_truth.t_s, dtype=float)
    for t_s in _sharp_windows(log, config, est, offset_deg)[:3]:
        wrong = replace(log, ground_truth=_truth_turned(log.ground_truth, np.abs(t - t_s) <= 1.0, error_deg))
        f = tof_heading_fix(wrong, config, est, offset_deg, t_s, window_s=1.0)
        assert abs(f.fix_deg + error_deg) <= 4.0 * f.std_deg + 0.1, (t_s, f, error_deg)

