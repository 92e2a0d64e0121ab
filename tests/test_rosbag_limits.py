"""A rangefinder with its own validity rules keeps them through a bag: written and read back per sensor."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from dataclasses import replace  # noqa: E402

from arenaloc.config import load_config  # noqa: E402
from arenaloc.estimator.batch import best_start, run_estimator  # noqa: E402
from arenaloc.estimator.state import Kind, Reason  # noqa: E402
from arenaloc.io import load_log  # noqa: E402
from arenaloc.io.rosbag import ros_representable, write_bag  # noqa: E402
from arenaloc.log import Stream  # noqa: E402
from arenaloc.simulation import simulate  # noqa: E402


def test_a_sensors_own_valid_status_survives_a_bag(tmp_path):
    """tof2 reports status 5 as valid (its own rule; [tof] says 0): the bag keeps its readings and
    reads them back as valid for it, so the bag's estimates equal the original's and tof2 is used.
    With the global code on either side, every tof2 reading would be dropped or rejected."""
    cfg = tmp_path / "own.toml"
    cfg.write_text("".join(f'[[tof.sensors]]\nstream = "tof{i}"\nangle_deg = {a}\n'
                           + ('valid_status = [5]\nmax_range_m = 3.0\n' if i == 2 else "")
                           for i, a in ((1, 90), (2, 180), (3, -90))))
    config = load_config(cfg)
    log = simulate("circuit", seed=3)
    s = log.streams["tof2"]
    v = s.values.copy()
    v[:, 3] = np.where(v[:, 3] == 0, 5, v[:, 3])
    log = replace(log, streams={**log.streams, "tof2": Stream("tof2", s.t_s, v, s.is_reading)})

    back = load_log(write_bag(log, tmp_path / "own", config), config)
    assert np.all(back.streams["tof2"].readings()[1][:, 3] == 5)
    ref = ros_representable(log, config)
    assert np.isfinite(ref.streams["tof2"].readings()[1][:, 0]).mean() > 0.9
    start = best_start(ref, config, "gt").run_kwargs()
    a = run_estimator(ref, config, **start, covariance="diag")
    b = run_estimator(back, config, **start, covariance="diag")
    np.testing.assert_allclose(b.X, a.X, rtol=0, atol=1e-9)
    d = b.diagnostics
    used = (d["kind"] == Kind.TOF) & (d["sensor"] == 1) & (d["reason"] == Reason.ACCEPTED)
    assert used.sum() > 50
