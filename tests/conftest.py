"""Shared fixtures: the real logs in ../shared/data (tests that need them skip when absent), and the
command line run in this process (``arenaloc``) or, for the few smoke tests, as a real subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# Property tests check what the code gives, not how fast: the first example of a test also loads (or
# compiles) the kernels it calls, and the workers share two cores, so a per-example deadline only fails
# tests by chance.
settings.register_profile("arenaloc", deadline=None)
settings.load_profile("arenaloc")

DATA_DIR = Path(os.environ.get("ARENALOC_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
TASK_LOGS = ("task1_1", "task1_2", "task2_1", "task2_2", "task2_3")
CALIB_LOGS = ("calib1_rotate", "calib2_straight")
ALL_LOGS = CALIB_LOGS + TASK_LOGS

needs_data = pytest.mark.skipif(
    not DATA_DIR.is_dir(), reason=f"real logs not found at {DATA_DIR} (set ARENALOC_DATA)"
)


def warm_compile_cache() -> None:
    """Compile the filter, the smoother, the start search and the row writer once, into numba's cache
    beside the sources, by a short run of the user's path (``arenaloc run LOG --smooth``)."""
    import tempfile

    from arenaloc.config import default_config
    from arenaloc.estimator.filter import Estimator
    from arenaloc.estimator.start import Start
    from arenaloc.pipeline import RunOptions, run_log, simulate_log

    config = default_config()
    with tempfile.TemporaryDirectory(prefix="arenaloc-warm-") as tmp:
        log = simulate_log("straight", Path(tmp) / "warm.csv", seed=1).path
        run_log(log, RunOptions(config, out_dir=Path(tmp) / "out", smooth=True))
        run_log(log, RunOptions(config, start=Start.blind(), covariance="none"))
    # The streaming API (live, the reference comparisons): its step and prediction, one reading each.
    est = Estimator(config, 0.0, (0.0, -0.9, -1.57))
    est.update_gyro(0.01, (0.0, 0.0, 0.1))
    est.update_accel(0.02, (0.0, 0.0, 9.81))
    est.update_tof(0.03, 0, 1.0)
    est.state_at(0.05)


def pytest_configure(config: pytest.Config) -> None:
    """On the xdist controller, before its workers start: fill the compile cache, so that the workers
    load the compiled filter instead of each compiling it (1-2 min of CPU each on a fresh clone)."""
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return  # a worker, or a run in one process: it compiles what it needs itself
    warm_compile_cache()


def slow_except(values: tuple | list, keep: object) -> list:
    """``values`` as parameters of a test, each but ``keep`` marked slow (all of them with ``keep=None``):
    ``make test`` checks the behaviour on ``keep``, ``make test-all`` on them all. A tuple value is one
    set of several parameters (``parametrize(("a", "b"), ...)``)."""
    def slow(v: object) -> object:
        return pytest.param(*(v if isinstance(v, tuple) else (v,)), marks=pytest.mark.slow)

    return [v if v == keep else slow(v) for v in values]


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


@dataclass(frozen=True)
class CliResult:
    """What one command gave, with the names of :class:`subprocess.CompletedProcess`."""

    args: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str


def arenaloc(*args: str, check: bool = True, cwd: Path | None = None, input: str | None = None) -> CliResult:
    """Run ``arenaloc ARGS`` in this process through :func:`arenaloc.cli.main`, as ``python -m arenaloc``
    does: the same one-line errors and exit codes, stdout and stderr captured apart. A Python start-up
    and a load of the compiled filter per call (2-4 s) is what a subprocess would add; the few tests
    of the real entry point use :func:`arenaloc_subprocess`."""
    from click.testing import CliRunner

    from arenaloc.cli import main

    # main() installs a SIGTERM handler and reads sys.argv for its internal-error line: both are
    # the process's, so they are put back for the next test.
    old_argv, old_term, old_cwd = sys.argv, signal.getsignal(signal.SIGTERM), os.getcwd()
    with CliRunner().isolation(input=input) as (out, err, _):
        sys.argv = ["arenaloc", *args]
        try:
            if cwd is not None:
                os.chdir(cwd)
            main()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        finally:
            sys.argv = old_argv
            signal.signal(signal.SIGTERM, old_term)
            os.chdir(old_cwd)
        sys.stdout.flush()
        sys.stderr.flush()
        result = CliResult(args, code, out.getvalue().decode(), err.getvalue().decode())
    if check and result.returncode != 0:
        raise AssertionError(f"arenaloc {' '.join(args)} failed ({result.returncode}): {result.stderr}")
    return result


def arenaloc_subprocess(*args: str, check: bool = True, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m arenaloc ARGS`` in a subprocess, as a user would (the entry point's smoke tests)."""
    proc = subprocess.run([sys.executable, "-m", "arenaloc", *args], capture_output=True, text=True, timeout=600,
                          cwd=cwd)
    if check and proc.returncode != 0:
        raise AssertionError(f"arenaloc {' '.join(args)} failed ({proc.returncode}): {proc.stderr}")
    return proc
