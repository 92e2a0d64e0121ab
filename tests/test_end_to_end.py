"""End to end cost: what a command imports, and the cheaper ways of the slow steps give the same results."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arenaloc.estimator.state import YAW
from arenaloc.angles import wrap_rad
from arenaloc.evaluation.metrics import YAW_TIME_SHIFTS_S, frame_offset_rad

from .conftest import log_path, needs_data


@needs_data
@pytest.mark.parametrize("name", ["task2_1", "task1_2"])
def test_coarse_to_fine_time_shift_search_finds_the_exhaustive_searchs_shift(name):
    """Forced onto the coarse-to-fine path (ranked on 500 rows), the search returns the shift
    of the exhaustive search and its per-row errors (to rounding)."""
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.metrics import yaw_glitch_rows, yaw_time_offset_s
    from arenaloc.io import load_log

    log = load_log(log_path(name))
    est = localize(log, default_config(), "gt", covariance="none")
    exclude = yaw_glitch_rows(log.ground_truth)
    shift, err = yaw_time_offset_s(est.X, log.ground_truth, exclude=exclude, score_rows=None)
    coarse_shift, coarse_err = yaw_time_offset_s(est.X, log.ground_truth, exclude=exclude, score_rows=500)
    assert coarse_shift == shift and math.isfinite(shift)
    np.testing.assert_allclose(coarse_err, err, rtol=1e-12, atol=1e-12)
    # And both are the scan of every shift on every row, written out.
    t, yaw = log.ground_truth.t_s, log.ground_truth.yaw_rad()
    ok = np.isfinite(yaw)
    rms = []
    for s in YAW_TIME_SHIFTS_S:
        e = wrap_rad(est.X[:, YAW] - np.interp(t + s, t[ok], np.unwrap(yaw[ok])))
        e[~ok | exclude] = np.nan
        a = np.degrees(wrap_rad(e - frame_offset_rad(e)))
        rms.append(np.sqrt(np.mean(a[np.isfinite(a)] ** 2)))
    assert shift == float(YAW_TIME_SHIFTS_S[int(np.argmin(rms))])


def _last_line(code: str, **env: str) -> str:
    """The last line a fresh interpreter prints running ``code`` (this worktree's arenaloc; ``env`` set)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    base = dict(os.environ)
    base["PYTHONPATH"] = str(Path(__file__).resolve().parents[1] / "src")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env={**base, **env})
    return out.stdout.splitlines()[-1]


def _modules_after(code: str) -> set[str]:
    """The modules a fresh interpreter has imported after running ``code``."""
    return set(_last_line(code + "\nimport sys\nprint(' '.join(sorted(sys.modules)))").split())


#: Imported by no part of ``run`` on a MAT log (pandas comes with mat-io, which imports it).
NOT_FOR_A_MAT_RUN = ("matplotlib", "optuna", "rosbags", "mcap")


def test_the_command_line_imports_nothing_heavy_until_a_command_runs():
    loaded = _modules_after("import arenaloc.cli")
    assert not {m for m in loaded if m.split(".")[0] in ("numpy", "numba", "scipy", "pandas", "pydantic", "matio")}


@needs_data
def test_run_on_a_mat_log_imports_only_what_it_uses(tmp_path):
    code = (f"import sys\nfrom arenaloc.cli import cli\n"
            f"cli.main(['run', {str(log_path('task2_1'))!r}, '-o', {str(tmp_path)!r}], standalone_mode=False)")
    loaded = _modules_after(code)
    assert (tmp_path / "task2_1_estimated.csv").is_file()
    assert "matio" in loaded and "numba" in loaded
    assert not {m for m in loaded if any(m == n or m.startswith(n + ".") for n in NOT_FOR_A_MAT_RUN)}


def _percent(rows: np.ndarray, fmt: str, delimiter: str) -> str:
    line = delimiter.join([fmt] * rows.shape[1]) + "\n"
    return (line * rows.shape[0]) % tuple(rows.ravel().tolist())


#: Values where the rounding is hard: ties in binary and decimal, powers of ten and their
#: neighbours, the ends of the exact range, signed zeros, non-finite values.
_HARD_VALUES = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1.0, 0.5, 1e-5, 9.9999999999e-5, 1e-4, 99999999.95,
                         999999999.5, 1e9, 1e8, 123456789.5, 1e-300, 5e-324, 1e300, 1.7976931348623157e308, 0.1, 0.3,
                         2.5, 0.95, 1.0000000005, 9007199.254740992, 9007199.3, 1e15, 1e16, 1e22, 1e23, 1e-22, 1e-23,
                         5e-10, 1.5e-9, 2.5e-9, 1234.5678912345, 1e-4 * (1 - 1e-16), 999999.9995, 0.00099999999995])


@pytest.mark.parametrize("fmt", ["%.9g", "%.9f", "%.6f", "%.2g", "%.15g", "%.0f", "%.12f"])
def test_compiled_row_formatting_writes_the_bytes_of_percent_formatting(fmt):
    from arenaloc.io.textrows import format_rows

    rng = np.random.default_rng(3)
    columns = [np.concatenate([_HARD_VALUES, -_HARD_VALUES, _HARD_VALUES[::-1]])]
    for scale in (1e-12, 1e-6, 1e-3, 1, 1e3, 1e7, 1e9, 1e20):
        columns.append(rng.normal(size=3000) * scale)
        columns.append(np.round(rng.normal(size=3000) * scale * 1e4) / 1e4)  # short decimals
        columns.append(rng.integers(-10**9, 10**9, 3000) / 2.0 ** rng.integers(0, 40, 3000) * scale)  # binary ties
    columns.append(rng.integers(0, 10**12, 6000) / 1e9 + 0.5e-9)  # near decimal ties
    columns.append(np.arange(0, 30, 0.005))  # a timebase
    for c in columns:
        rows = c[: c.size // 3 * 3].reshape(-1, 3)
        for delimiter in (",", " "):
            assert format_rows(rows, fmt, delimiter) == _percent(rows, fmt, delimiter).encode()


def test_save_rows_writes_np_savetxt_bytes_for_long_tables_too(tmp_path):
    import io

    from arenaloc.io.estimates import _COMPILED_FORMAT_NUMBERS, save_rows
    from arenaloc.io.textrows import format_rows

    assert format_rows(np.zeros((2, 2)), "%.9e", ",") is None and format_rows(np.zeros((2, 2)), "%.1g", ",") is None
    rng = np.random.default_rng(4)
    rows = rng.normal(size=(_COMPILED_FORMAT_NUMBERS // 5 + 7, 5)) * 10.0 ** rng.integers(-6, 6, (1, 5))
    rows[::97, 2] = np.nan
    rows[:, 3] = 0.0
    for fmt, delimiter in (("%.9g", ","), ("%.9f", " "), ("%.4e", ",")):
        ours, ref = io.StringIO(), io.StringIO()
        save_rows(ours, rows, fmt, delimiter, header="a,b")
        np.savetxt(ref, rows, fmt=fmt, delimiter=delimiter, header="a,b", comments="")
        assert ours.getvalue() == ref.getvalue()
        with open(tmp_path / "rows.txt", "w") as fh:  # a file: its bytes go straight to the buffer
            fh.write("x\n")
            save_rows(fh, rows, fmt, delimiter, header="a,b")
            fh.write("y\n")
        assert (tmp_path / "rows.txt").read_text() == "x\n" + ref.getvalue() + "y\n"
