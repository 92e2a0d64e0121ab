"""Shared fixtures: the real logs in ../shared/data (tests that need them skip when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

DATA_DIR = Path(os.environ.get("ARENALOC_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
TASK_LOGS = ("task1_1", "task1_2", "task2_1", "task2_2", "task2_3")
CALIB_LOGS = ("calib1_rotate", "calib2_straight")
ALL_LOGS = CALIB_LOGS + TASK_LOGS

needs_data = pytest.mark.skipif(
    not DATA_DIR.is_dir(), reason=f"real logs not found at {DATA_DIR} (set ARENALOC_DATA)"
)


def log_path(name: str) -> Path:
    """Path of a real log by stem."""
    return DATA_DIR / f"{name}.mat"


@pytest.fixture(scope="session")
def real_logs():
    """All seven real logs, read once per test session."""
    if not DATA_DIR.is_dir():
        pytest.skip(f"real logs not found at {DATA_DIR}")
    from arenaloc.io import load_log

    return {name: load_log(log_path(name)) for name in ALL_LOGS}


def assert_same_estimate(ours, theirs) -> None:  # noqa: ANN001 - two Estimates
    """Every number of two estimates of one log equal (the run time aside)."""
    assert np.array_equal(ours.X, theirs.X) and np.array_equal(ours.frame_yaw_rad, theirs.frame_yaw_rad)
    assert (ours.P is None and theirs.P is None) or np.array_equal(ours.P, theirs.P)
    assert ours.frame_yaw_offset_rad == theirs.frame_yaw_offset_rad
    assert np.array_equal(ours.clock_s, theirs.clock_s) and np.array_equal(ours.x0, theirs.x0)
    assert ours.diagnostics.keys() == theirs.diagnostics.keys()
    for k, v in theirs.diagnostics.items():
        assert np.array_equal(ours.diagnostics[k], v, equal_nan=True), k
    assert [(r.t_s, r.outcome) for r in ours.relocalizations] == [(r.t_s, r.outcome) for r in theirs.relocalizations]
