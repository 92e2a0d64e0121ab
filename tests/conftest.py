"""Shared fixtures: the real logs in ../shared/data (tests that need them skip when absent)."""

from __future__ import annotations

import os
from pathlib import Path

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
