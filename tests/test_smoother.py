"""The RTS smoother: exact on a linear-Gaussian chain, no less certain than the filter, better on real logs."""

from __future__ import annotations

import numpy as np
import pytest

from arenaloc.config import default_config
from arenaloc.estimator.batch import best_start, events_from_log, run_estimator
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.models import (process_model, transition_into, transition_step, transition_times,
                                      transition_transposed_times)
from arenaloc.estimator.smoother import _record_compiled, nodes_of, rts_backward, rts_rows, smooth, with_predictions
from arenaloc.estimator.state import N_FILTER
from arenaloc.evaluation.metrics import accuracy

from .conftest import needs_data
from .oracles import record_chunk

N = N_FILTER


def _random_model(rng: np.random.Generator, steps: int):
    """Transitions, process noises and one scalar measurement per step of a random stable linear system."""
    F = [0.9 * np.eye(N) + 0.05 * rng.standard_normal((N, N)) for _ in range(steps)]
    Q = []
    for _ in range(steps):
        A = 0.1 * rng.standard_normal((N, N))
        Q.append(A @ A.T + 1e-3 * np.eye(N))
    H = [rng.standard_normal((2, N)) for _ in range(steps + 1)]
    R = [np.diag(rng.uniform(0.05, 0.5, 2)) for _ in range(steps + 1)]
    return F, Q, H, R


def _kalman(m0, P0, F, Q, H, R, z):
    """Forward pass as the recorder keeps it: node 0 is the prior updated by z[0]."""
    T = len(z)
    xf, Pf, xp, Pp, Fs = (np.zeros((T, N)), np.zeros((T, N, N)), np.zeros((T, N)), np.zeros((T, N, N)),
                          np.zeros((T, N, N)))
    x, P = m0.copy(), P0.copy()
    for k in range(T):
        if k:
            x, P = F[k - 1] @ x, F[k - 1] @ P @ F[k - 1].T + Q[k - 1]
            Fs[k] = F[k - 1]
        xp[k], Pp[k] = x, P
        S = H[k] @ P @ H[k].T + R[k]
        K = P @ H[k].T @ np.linalg.inv(S)
        x = x + K @ (z[k] - H[k] @ x)
        P = (np.eye(N) - K @ H[k]) @ P
        P = 0.5 * (P + P.T)
        xf[k], Pf[k] = x, P
    return xf, Pf, xp, Pp, Fs


def _dense_posterior(m0, P0, F, Q, H, R, z):
    """The exact posterior of all states at once: the information form of the whole chain, one dense solve."""
    T = len(z)
    L = np.zeros((T * N, T * N))
    eta = np.zeros(T * N)

    def block(i):
        return slice(i * N, (i + 1) * N)

    P0i = np.linalg.inv(P0)
    L[block(0), block(0)] += P0i
    eta[block(0)] += P0i @ m0
    for k in range(T):
        Ri = np.linalg.inv(R[k])
        L[block(k), block(k)] += H[k].T @ Ri @ H[k]
        eta[block(k)] += H[k].T @ Ri @ z[k]
    for k in range(T - 1):
        Qi = np.linalg.inv(Q[k])
        # x_k+1 - F x_k ~ N(0, Q): J = [-F, I]
        J = np.hstack([-F[k], np.eye(N)])
        idx = np.r_[block(k), block(k + 1)]
        L[np.ix_(idx, idx)] += J.T @ Qi @ J
    cov = np.linalg.inv(L)
    mean = cov @ eta
    return mean.reshape(T, N), np.array([cov[block(k), block(k)] for k in range(T)])


def _toy(seed: int, steps: int = 30):
    rng = np.random.default_rng(seed)
    F, Q, H, R = _random_model(rng, steps)
    m0, P0 = 0.1 * rng.standard_normal(N), np.eye(N) * 0.1
    x = m0 + rng.multivariate_normal(np.zeros(N), P0)
    z = []
    for k in range(steps + 1):
        if k:
            x = F[k - 1] @ x + rng.multivariate_normal(np.zeros(N), Q[k - 1])
        z.append(H[k] @ x + rng.multivariate_normal(np.zeros(2), R[k]))
    return m0, P0, F, Q, H, R, z


def _backward(xf, Pf, xp, Pp, Fs, breaks=()):
    """:func:`rts_backward` over a whole chain (node 0 and ``breaks`` start chains); returns ``xs, Ps, linked``."""
    linked = np.ones(len(xf), dtype=bool)
    linked[[0, *breaks]] = False
    xs, Ps = np.empty_like(xf), np.empty_like(Pf)
    xs[-1], Ps[-1] = xf[-1], Pf[-1]
    rts_backward(xf, Pf, xp, Pp, Fs, linked, xs, Ps)
    return xs, Ps, linked


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rts_equals_dense_batch_posterior(seed):
    m0, P0, F, Q, H, R, z = _toy(seed)
    xf, Pf, xp, Pp, Fs = _kalman(m0, P0, F, Q, H, R, z)
    xs, Ps, _ = _backward(xf, Pf, xp, Pp, Fs)
    mean, cov = _dense_posterior(m0, P0, F, Q, H, R, z)
    # Corrections well inside (-pi, pi]: the yaw wrap in the gain step changes nothing here.
    assert np.max(np.abs(xs - xp)) < np.pi
    assert np.max(np.abs(xs - mean)) < 1e-9
    assert np.max(np.abs(Ps - cov)) < 1e-9


def test_chain_break_smooths_each_segment_on_its_own():
    m0, P0, F, Q, H, R, z = _toy(3, steps=20)
    cut = 12
    xa = _kalman(m0, P0, F[:cut - 1], Q[:cut - 1], H[:cut], R[:cut], z[:cut])
    xb = _kalman(m0, P0, F[cut:], Q[cut:], H[cut:], R[cut:], z[cut:])  # re-initialised at node `cut`
    xf, Pf, xp, Pp, Fs = (np.concatenate([a, b]) for a, b in zip(xa, xb))
    xs, _, _ = _backward(xf, Pf, xp, Pp, Fs, breaks=[cut])
    mean_a, _ = _dense_posterior(m0, P0, F[:cut - 1], Q[:cut - 1], H[:cut], R[:cut], z[:cut])
    mean_b, _ = _dense_posterior(m0, P0, F[cut:], Q[cut:], H[cut:], R[cut:], z[cut:])
    assert np.max(np.abs(xs - np.concatenate([mean_a, mean_b]))) < 1e-9


def test_row_between_nodes_equals_dense_posterior_of_the_intermediate_state():
    """A row between nodes k and k+1 with F_k = F2 F1, Q_k = F2 Q1 F2^T + Q2 is an extra state with no reading."""
    rng = np.random.default_rng(4)
    m0, P0, F, Q, H, R, z = _toy(4, steps=10)
    k = 5
    F1, F2 = np.eye(N) + 0.05 * rng.standard_normal((N, N)), np.eye(N) + 0.05 * rng.standard_normal((N, N))
    Q1, Q2 = 0.5 * Q[k], 0.5 * Q[k]
    F[k], Q[k] = F2 @ F1, F2 @ Q1 @ F2.T + Q2
    xf, Pf, xp, Pp, Fs = _kalman(m0, P0, F, Q, H, R, z)
    xs, Ps, linked = _backward(xf, Pf, xp, Pp, Fs)
    x_row, P_row = F1 @ xf[k], F1 @ Pf[k] @ F1.T + Q1
    xo, Po = np.empty((1, N)), np.empty((1, N, N))
    rts_rows(np.array([k]), x_row[None], P_row[None], F2[None], xs, Ps, xp, Pp, linked, xo, Po)
    # The dense chain with the row as its own state (no reading there).
    Fd = F[:k] + [F1, F2] + F[k + 1:]
    Qd = Q[:k] + [Q1, Q2] + Q[k + 1:]
    Hd = H[:k + 1] + [np.zeros((2, N))] + H[k + 1:]
    Rd = R[:k + 1] + [np.eye(2)] + R[k + 1:]
    zd = z[:k + 1] + [np.zeros(2)] + z[k + 1:]
    mean, cov = _dense_posterior(m0, P0, Fd, Qd, Hd, Rd, zd)
    assert np.max(np.abs(xo[0] - mean[k + 1])) < 1e-9
    assert np.max(np.abs(Po[0] - cov[k + 1])) < 1e-9
    assert np.max(np.abs(xs[k + 1] - mean[k + 2])) < 1e-9


@pytest.fixture(scope="module")
def task2_1(real_logs):
    log = real_logs["task2_1"]
    cfg = default_config()
    start = best_start(log, cfg, "gt").run_kwargs()
    return log, cfg, start, run_estimator(log, cfg, **start), smooth(log, cfg, **start)[0]


@needs_data
def test_forward_recording_is_the_filter(task2_1):
    """The recorder's filtered rows are the batch filter's, to 1e-9."""
    log, cfg, start, filtered, _ = task2_1
    events = events_from_log(log, cfg)
    rows_t = filtered.clock_s
    est = Estimator(cfg, float(rows_t[0]), start["x0"], frame_yaw_offset_rad=start["frame_yaw_offset_rad"])
    nodes = nodes_of(events, rows_t)
    rec = record_chunk(est, events, nodes, rows_t, 0, len(nodes))
    X = np.empty((rows_t.size, N))
    X[rec.rows[rec.on_node]] = rec.xf[rec.row_node[rec.on_node]]
    X[rec.rows[~rec.on_node]] = rec.x_row
    assert rec.on_node.any() and (~rec.on_node).any()
    not_yaw = [0, 1, 2, 3, 4, 5, 7]
    assert np.max(np.abs(X[:, not_yaw] - filtered.X[:, not_yaw])) < 1e-9
    assert np.max(np.abs(np.angle(np.exp(1j * (X[:, 6] - filtered.X[:, 6]))))) < 1e-9


@needs_data
def test_compiled_recorder_is_the_python_recorder(task2_1):
    """The compiled forward loop records what the streaming API reports reading by reading."""
    log, cfg, start, filtered, _ = task2_1
    events = events_from_log(log, cfg)
    rows_t = filtered.clock_s
    nodes = nodes_of(events, rows_t)

    def fresh():
        return Estimator(cfg, float(rows_t[0]), start["x0"], frame_yaw_offset_rad=start["frame_yaw_offset_rad"])

    plain = record_chunk(fresh(), events, nodes, rows_t, 0, len(nodes))
    est = fresh()
    compact = _record_compiled(est, events, nodes, rows_t, 0, len(nodes), None)
    assert compact.Pp.size == 0 and compact.P_row.size == 0  # the backward pass computes them again
    compiled = with_predictions(compact, est.model)
    linked = plain.linked[:-1]
    assert linked[1:].all()  # no chain break on this log: every prediction is compared
    for name in ("xf", "Pf", "tf", "t_node", "xp", "Pp", "dt", "t_row", "x_row", "P_row", "dt_row"):
        a, b = getattr(plain, name), getattr(compiled, name)
        if name in ("xf", "Pf", "tf", "t_node", "dt"):  # the spare slot for the next chunk's node is smooth's
            a, b = a[:-1], b[:-1]
        elif name in ("xp", "Pp"):  # the predictions the backward pass uses: those to linked nodes
            a, b = a[:-1][linked], b[:-1][linked]
        assert a.shape == b.shape and a.size > 0
        assert np.max(np.abs(a - b)) < 1e-9, name
    for name in ("linked", "rows", "row_node", "on_node"):
        assert np.array_equal(getattr(plain, name), getattr(compiled, name)), name


def test_dense_transition_is_the_model_written_out():
    """:func:`transition_into` (and so :func:`process_model`'s ``F``) is the model's matrix, ``dt`` capped at 60 s."""
    p = default_config().process
    tau_v, tau_a = p.velocity_damping_tau_s, p.accel_damping_tau_s
    F = np.empty((N, N))
    for dt in (0.0, 0.005, 0.1, 3.0, 1e9):
        transition_into(F, dt, tau_v, tau_a)
        d = min(dt, 60.0)
        expected = np.eye(N)
        for b in (0, 3):
            expected[b:b + 3, b:b + 3] = [[1.0, d, 0.5 * d * d], [0.0, np.exp(-d / tau_v), d],
                                          [0.0, 0.0, np.exp(-d / tau_a)]]
        expected[6, 7] = d
        assert np.max(np.abs(F - expected)) < 1e-15
        dense = process_model(dt, tau_v, tau_a, p.jerk_psd_m2ps5, p.yaw_accel_psd_rad2ps3, p.position_psd_m2ps)[0]
        assert np.array_equal(dense, F)


def test_closed_form_transition_products_are_the_dense_ones():
    """The fused pass applies ``F`` from its step: ``F A`` and ``F^T lam`` as the dense :func:`transition_into` gives them."""
    p = default_config().process
    taus = (p.velocity_damping_tau_s, p.accel_damping_tau_s)
    rng = np.random.default_rng(3)
    A, lam = rng.standard_normal((N, N)), rng.standard_normal(N)
    F, B, v = np.empty((N, N)), np.empty((N, N)), np.empty(N)
    for dt in (0.0, 0.005, 0.1, 3.0, 1e9, -1.0):
        transition_into(F, dt, *taus)
        step = transition_step(dt, *taus)
        transition_times(A, B, N, step)
        transition_transposed_times(lam, v, step)
        assert np.max(np.abs(B - F @ A)) < 1e-12 and np.max(np.abs(v - F.T @ lam)) < 1e-12


@needs_data
def test_smoothed_covariance_is_no_larger_than_filtered(task2_1):
    _, _, _, filtered, smoothed = task2_1
    smallest = np.linalg.eigvalsh(filtered.P - smoothed.P)[:, 0]
    assert np.min(smallest) > -1e-12
    # And strictly smaller somewhere: the future readings do inform the past.
    assert np.median(np.trace(filtered.P - smoothed.P, axis1=1, axis2=2)) > 0


@needs_data
def test_smoothing_beats_filtering_on_a_real_log(task2_1):
    log, _, _, filtered, smoothed = task2_1
    rmse_f = accuracy(filtered.X, log.ground_truth).position_rmse_m
    rmse_s = accuracy(smoothed.X, log.ground_truth).position_rmse_m
    assert rmse_s <= 0.8 * rmse_f
    true_path = np.nansum(np.hypot(*np.diff(log.ground_truth.position_m[:, :2], axis=0).T))
    path = np.sum(np.hypot(np.diff(smoothed.X[:, 0]), np.diff(smoothed.X[:, 3])))
    assert abs(path / true_path - 1.0) < 0.1


@needs_data
def test_checkpointed_chunks_give_the_one_pass_result(task2_1):
    log, cfg, start, _, smoothed = task2_1
    chunked, timing = smooth(log, cfg, **start, chunk_nodes=1500)
    assert timing.chunks > 3
    assert np.max(np.abs(chunked.X - smoothed.X)) < 1e-12
    assert np.max(np.abs(chunked.P - smoothed.P)) < 1e-12


@pytest.fixture(scope="module")
def short_sim():
    from arenaloc.simulation import matched_config, simulate

    return simulate("random", seed=0, duration_s=8.0), matched_config()


def test_blind_start_smooths_from_the_filters_start(short_sim):
    """A blind start: its start heading defines the frame and the sensors' frame yaw starts
    uncertain by the start window's heading posterior (as in ``run_estimator``); smoothed with
    the rest, never more uncertain than filtered."""
    log, cfg = short_sim
    pose = best_start(log, cfg, "gt").pose
    filtered = run_estimator(log, cfg, np.array(pose), blind=True)
    smoothed, _ = smooth(log, cfg, np.array(pose), blind=True)
    assert np.all(np.isfinite(smoothed.X)) and np.all(np.isfinite(smoothed.P))
    assert np.all(np.isfinite(smoothed.frame_yaw_rad))
    assert np.min(np.linalg.eigvalsh(filtered.P - smoothed.P)[:, 0]) > -1e-12
    rmse_f = accuracy(filtered.X, log.ground_truth).position_rmse_m
    assert accuracy(smoothed.X, log.ground_truth).position_rmse_m < rmse_f


def test_rejects_a_chunk_too_small(short_sim):
    log, cfg = short_sim
    with pytest.raises(ValueError, match="chunk_nodes"):
        smooth(log, cfg, np.zeros(3), chunk_nodes=1)


def _numpy_rts(rec, taus):
    """The RTS recursion written plainly in NumPy over a recorded chunk with its predictions (one chain):
    ``C = P_f F^T P_pred^-1``, ``x_s = x_f + C (x_s' - x_pred')``, ``P_s = P_f + C (P_s' - P_pred') C^T``, the
    angles' differences wrapped; rows between nodes from their own prediction with ``F`` on to the next node.
    Returns the smoothed (mean, covariance) of every row of the chunk, in row order."""
    def wrap(d):
        d = d.copy()
        d[[6, 8]] = np.angle(np.exp(1j * d[[6, 8]]))
        return d

    def gain(P_from, dt, Pp):
        F = np.empty((N, N))
        transition_into(F, dt, *taus)
        return np.linalg.solve(Pp, F @ P_from).T  # P_from F^T Pp^-1 (P_from and Pp symmetric)

    n = rec.xf.shape[0] - 1  # the spare slot is the next chunk's
    xs, Ps = rec.xf[:n].copy(), rec.Pf[:n].copy()
    for i in range(n - 2, -1, -1):
        assert rec.linked[i + 1]
        C = gain(rec.Pf[i], rec.dt[i + 1], rec.Pp[i + 1])
        xs[i] = rec.xf[i] + C @ wrap(xs[i + 1] - rec.xp[i + 1])
        Ps[i] = rec.Pf[i] + C @ (Ps[i + 1] - rec.Pp[i + 1]) @ C.T
    x_out, P_out, off = [], [], 0
    for node, on in zip(rec.row_node, rec.on_node):
        if on:
            x_out.append(xs[node])
            P_out.append(Ps[node])
            continue
        x, P = rec.x_row[off], rec.P_row[off]
        if node + 1 < n:
            C = gain(P, rec.dt_row[off], rec.Pp[node + 1])
            x, P = x + C @ wrap(xs[node + 1] - rec.xp[node + 1]), P + C @ (Ps[node + 1] - rec.Pp[node + 1]) @ C.T
        x_out.append(x)
        P_out.append(P)
        off += 1
    return np.array(x_out), np.array(P_out)


@pytest.mark.parametrize("covariance", ["full", "diag", "none"])
def test_smoothing_is_the_plain_numpy_rts_of_the_reference_filter(short_sim, covariance):
    """The whole compiled ``smooth`` (the filter recorded without its predictions, which the backward pass
    computes again; closed-form transitions; the information vector solved with the gain; the rows' 8
    columns only), keeping the full covariance, its diagonal or none, equals a plainly written NumPy RTS
    over the dense reference filter's recorded predictions, to 1e-9, on every row."""
    from arenaloc.estimator.batch import start_covariance
    from arenaloc.estimator.reference import ReferenceEstimator

    log, cfg = short_sim
    start = best_start(log, cfg, "gt")
    smoothed, _ = smooth(log, cfg, **start.run_kwargs(), covariance=covariance)
    events = events_from_log(log, cfg)
    rows_t = smoothed.clock_s
    nodes = nodes_of(events, rows_t)
    est = ReferenceEstimator(cfg, float(rows_t[0]), np.array(start.pose),
                             start_covariance(log, cfg, np.array(start.pose), start.blind),
                             frame_yaw_offset_rad=start.frame_yaw_offset_rad)
    rec = record_chunk(est, events, nodes, rows_t, 0, len(nodes))
    assert (~rec.on_node).sum() > 100 and rec.on_node.sum() > 100  # rows on and between nodes
    assert np.all(np.einsum("nii->ni", rec.Pp[1:-1]) > 0)  # every state uncertain: no gain restricted
    p = cfg.process
    x_ref, P_ref = _numpy_rts(rec, (p.velocity_damping_tau_s, p.accel_damping_tau_s))
    assert x_ref.shape[0] == rows_t.size
    d = smoothed.X - x_ref[:, :8]
    d[:, 6] = np.angle(np.exp(1j * d[:, 6]))
    assert np.max(np.abs(d)) < 1e-9
    assert np.max(np.abs(smoothed.frame_yaw_rad - x_ref[:, 8])) < 1e-9
    if covariance == "full":
        assert np.max(np.abs(smoothed.P - P_ref[:, :8, :8])) < 1e-9
    elif covariance == "diag":
        assert np.max(np.abs(smoothed.P - np.einsum("nii->ni", P_ref[:, :8, :8]))) < 1e-9
    else:
        assert smoothed.P is None


def _broken(est: Estimator) -> Estimator:
    """``est`` with a correlation of 10 between x and its velocity: the first reading's check fails."""
    from arenaloc.estimator.state import VX, X

    P = np.array(est.P)
    P[X, VX] = P[VX, X] = 10.0 * np.sqrt(P[X, X] * P[VX, VX])
    est.P = P
    return est


def test_the_recorder_breaks_the_chain_at_a_covariance_repair(short_sim):
    """A repair made by the caller of the compiled loop breaks the chain where the streaming API,
    reading by reading, reports it, and the two give the same moments after it."""
    from arenaloc.estimator.state import COVARIANCE_REPAIRED, HEALTH

    log, cfg = short_sim
    start = best_start(log, cfg, "gt")
    pose, offset = start.pose, start.frame_yaw_offset_rad
    events = events_from_log(log, cfg)
    rows_t = log.t_s
    nodes = nodes_of(events, rows_t)

    def fresh():
        return _broken(Estimator(cfg, float(rows_t[0]), np.array(pose), frame_yaw_offset_rad=offset))

    plain = record_chunk(fresh(), events, nodes, rows_t, 0, len(nodes))
    est = fresh()
    compiled = _record_compiled(est, events, nodes, rows_t, 0, len(nodes), None)
    broken = np.flatnonzero(~plain.linked[1:-1]) + 1
    assert broken.size == 1  # the repair at the first reading after node 0 breaks one link
    assert np.array_equal(plain.linked, compiled.linked)
    assert np.max(np.abs(plain.xf[:-1] - compiled.xf[:-1])) < 1e-9
    assert np.max(np.abs(plain.Pf[:-1] - compiled.Pf[:-1])) < 1e-9


def test_the_batch_loop_serves_a_repair_as_the_streaming_filter_does(short_sim):
    """The compiled batch loop stops for the repair its check asks for; its caller makes it, with
    one health row, and the run goes on to the streaming filter's numbers, reading for reading."""
    from arenaloc.estimator.batch import apply_event, diagnostics_buffer, drive, output_buffers
    from arenaloc.estimator.state import COVARIANCE_REPAIRED, HEALTH

    log, cfg = short_sim
    start = best_start(log, cfg, "gt")
    pose, offset = start.pose, start.frame_yaw_offset_rad
    events = events_from_log(log, cfg)
    rows_t = log.t_s

    def fresh():
        return _broken(Estimator(cfg, float(rows_t[0]), np.array(pose), frame_yaw_offset_rad=offset))

    est = fresh()
    X, P, frame = output_buffers(rows_t.size, 2)
    n, diag = drive(est, events.t_s, events.kind, events.sensor, events.values, rows_t, X, P, frame,
                    diagnostics_buffer(events.kind), 2)
    repairs = (diag[:n, 1] == HEALTH) & (diag[:n, 6] == COVARIANCE_REPAIRED)
    assert repairs.sum() == 1 and diag[:n][repairs][0, 3] < 0  # the smallest eigenvalue it had
    stream = fresh()
    for j in np.flatnonzero(events.t_s <= rows_t[-1]):
        apply_event(stream, events, int(j))
    assert np.max(np.abs(stream.x - est.x)) < 1e-9 and np.max(np.abs(stream.P - est.P)) < 1e-9
