"""The smoother's outputs: the MAT file savemat's, text written in blocks (the same bytes as in one go), the filter's estimate from its forward pass."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from arenaloc.estimator.batch import Estimate, Events, best_start, events_from_log, run_estimator
from arenaloc.estimator.smoother import smooth
from arenaloc.io import estimates
from arenaloc.pipeline import SMOOTHED, RunOptions, estimate_stem, run_log

from .conftest import assert_same_estimate


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    from arenaloc.io.own import SIMULATED_LOG
    from arenaloc.io.simulink import write_plain_mat
    from arenaloc.simulation import matched_config, simulate

    log, cfg = simulate("random", seed=1, duration_s=6.0), matched_config()
    start = best_start(log, cfg, "gt").run_kwargs()
    path = write_plain_mat(log, tmp_path_factory.mktemp("log") / "sim.mat", SIMULATED_LOG)
    return log, cfg, start, path


@pytest.mark.parametrize("covariance", ["full", "diag", "none"])
def test_mat_file_is_what_savemat_writes_and_reads_back(sim_run, tmp_path, covariance):
    """The estimate file holds what it was given: read and written again by ``scipy.io.savemat``, the very
    bytes uncompressed, the same arrays compressed; ``P_Est`` the covariance as MATLAB indexes it."""
    log, cfg, start, _ = sim_run
    est = smooth(log, cfg, **start, covariance=covariance)[0]
    for compress in (False, True):
        ours = estimates.write_estimate_mat(est, tmp_path / f"ours{compress}.mat", compress=compress)
        data = scipy.io.loadmat(ours)
        del data["__header__"], data["__version__"], data["__globals__"]
        theirs = tmp_path / f"theirs{compress}.mat"
        scipy.io.savemat(theirs, data, do_compression=compress)
        back = scipy.io.loadmat(theirs)
        assert set(back) == set(scipy.io.loadmat(ours))
        if covariance == "full":
            assert np.array_equal(data["P_Est"], np.transpose(est.P, (1, 2, 0)))
        if not compress:  # the header's date differs; everything after it must not
            assert ours.read_bytes()[128:] == theirs.read_bytes()[128:]
    again = estimates.read_estimate_mat(ours)
    assert np.array_equal(again.X, est.X) and (est.P is None or np.array_equal(again.P, est.P))


def test_text_written_in_blocks_is_savetxts_text(sim_run, tmp_path, monkeypatch):
    """CSV and TUM rows formed a block at a time: the text ``np.savetxt`` writes for all rows at once."""
    log, cfg, start, _ = sim_run
    est = smooth(log, cfg, **start)[0]
    monkeypatch.setattr(estimates, "_ROWS_PER_BLOCK", 97)
    csv = estimates.write_estimate_csv(est, tmp_path / "e.csv")
    ref = tmp_path / "ref.csv"
    np.savetxt(ref, estimates.estimate_csv_rows(est.t_s, est.X, est.P), fmt="%.9g", delimiter=",",
               header=estimates.estimate_csv_header(True), comments="")
    assert csv.read_text() == ref.read_text()
    tum = estimates.write_tum(est, tmp_path / "e.tum")
    np.savetxt(ref, estimates.tum_rows(est.t_s, est.X), fmt="%.9f", delimiter=" ", header=estimates.TUM_HEADER,
               comments="")
    assert tum.read_text() == ref.read_text()


def test_diagnostics_are_the_filters_or_none(sim_run):
    """The smoothed estimate's diagnostics are the rows the filter reports from the same start; without
    ``keep_diagnostics`` (as ``run --smooth``, which has them from its filter run) there are none, and the
    smoothed estimate is the same either way."""
    log, cfg, start, _ = sim_run
    filtered = run_estimator(log, cfg, **start)
    own = smooth(log, cfg, **start, chunk_nodes=300)[0]
    bare = smooth(log, cfg, **start, chunk_nodes=300, keep_diagnostics=False)[0]
    for k, v in filtered.diagnostics.items():
        assert np.array_equal(own.diagnostics[k], v, equal_nan=True), k
    assert bare.diagnostics == {}
    assert np.array_equal(bare.X, own.X) and np.array_equal(bare.P, own.P)
    with pytest.raises(ValueError, match="keeps no diagnostics"):
        bare.divergence_episodes()  # not an empty list: the filter's episodes are not known here


@pytest.mark.parametrize("covariance", ["full", "diag", "none"])
@pytest.mark.parametrize("chunk_nodes", [50_000, 300])
def test_forward_pass_gives_the_filters_estimate(sim_run, covariance, chunk_nodes):
    """``on_filtered``: the forward pass is the filter's run, number for number, also where readings
    come after the log's last row or without a time (the filter never applies them; the smoother
    does), and the smoothed estimate is the one without it."""
    log, cfg, start, _ = sim_run
    ev = events_from_log(log, cfg)
    late, t_end = np.flatnonzero(ev.kind == ev.kind[-1])[-3:], float(log.t_s[-1])
    order = np.argsort(np.r_[ev.t_s, [t_end + 0.004, t_end + 0.011, np.nan]], kind="stable")
    t = np.r_[ev.t_s, [t_end + 0.004, t_end + 0.011, np.nan]]
    ev = Events(t[order], np.r_[ev.kind, ev.kind[late]][order], np.r_[ev.sensor, ev.sensor[late]][order],
                np.r_[ev.values, ev.values[late]][order])
    filtered = run_estimator(log, cfg, **start, covariance=covariance, events=ev)
    got: list[Estimate] = []
    smoothed = smooth(log, cfg, **start, covariance=covariance, chunk_nodes=chunk_nodes, events=ev,
                      on_filtered=got.append)[0]
    assert len(got) == 1
    assert_same_estimate(got[0], filtered)
    assert got[0].diagnostics["t_s"].size < smoothed.diagnostics["t_s"].size  # the smoother's pass saw them
    alone = smooth(log, cfg, **start, covariance=covariance, chunk_nodes=chunk_nodes, events=ev)[0]
    assert_same_estimate(smoothed, alone)


def test_run_smooth_writes_the_smoothers_estimate(sim_run, tmp_path):
    """Through ``run_log`` (the filter measured and let go first): the smoothed file holds ``smooth``'s estimate;
    the diagnostics are in the filter's file only."""
    from arenaloc.io import load_log

    _, cfg, _, path = sim_run
    log = load_log(path, cfg)  # as run_log reads it
    start = best_start(log, cfg, "gt").run_kwargs()
    result = run_log(path, RunOptions(config=cfg, start="gt", smooth=True, out_dir=tmp_path))
    written = estimates.read_estimate_mat(estimate_stem(tmp_path, result.log, SMOOTHED).with_suffix(".mat"))
    direct = smooth(log, cfg, **start)[0]
    assert np.max(np.abs(written.X - direct.X)) < 1e-12 and np.max(np.abs(written.P - direct.P)) < 1e-12
    assert result.smoothed is not None and result.accuracy is not None
    filtered = run_estimator(log, cfg, **start)
    assert written.diagnostics == {}
    in_filter_file = estimates.read_estimate_mat(estimate_stem(tmp_path, result.log).with_suffix(".mat"))
    assert np.array_equal(in_filter_file.diagnostics["t_s"], filtered.diagnostics["t_s"], equal_nan=True)
