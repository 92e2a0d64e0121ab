"""What the compiled paths are held to, made the plain way, reading by reading over the streaming API:
the reference filter's run of a log (the compiled batch loop's oracle) and the smoother's forward
record (the compiled recorder's, ``smoother.record_nodes``)."""

from __future__ import annotations

import numpy as np

from arenaloc.config import EstimatorConfig
from arenaloc.estimator.batch import (Estimate, Events, apply_event, diagnostics_dict, estimate_of, events_from_log,
                                      run_streaming, start_covariance)
from arenaloc.estimator.common import filter_times
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.reference import ReferenceEstimator
from arenaloc.estimator.smoother import CHAIN_BREAKS, ChunkRecord, Nodes, _node_times
from arenaloc.estimator.state import HEALTH, N_FILTER
from arenaloc.log import SensorLog


def reference_run(log: SensorLog, config: EstimatorConfig, x0: np.ndarray, blind: bool = False,
                  frame_yaw_offset_rad: float = 0.0) -> Estimate:
    """``run_estimator(log, config, x0, ...)`` made by the dense reference filter over the streaming API
    (full covariance, every diagnostic row)."""
    rows_t = filter_times(log, config)
    events = events_from_log(log, config, rows_t)
    est = ReferenceEstimator(config, float(rows_t[0]), x0, start_covariance(log, config, x0, blind),
                             frame_yaw_offset_rad=frame_yaw_offset_rad)
    est.diagnostics = []
    X, P, frame = run_streaming(est, events, rows_t)
    diag = np.array([(r.t_s, r.kind, r.sensor, r.z, r.h, r.S, r.reason) for r in est.diagnostics],
                    dtype=float).reshape(-1, 7)
    return estimate_of(log, config, rows_t, X, P, frame, diagnostics_dict(diag, consume=True), float("nan"), x0,
                       frame_yaw_offset_rad, est.relocalizations)


def _broke_chain(est: Estimator | ReferenceEstimator) -> bool:
    """Whether the last reading broke the smoother's chain (a re-initialisation or a covariance repair)."""
    if isinstance(est, Estimator):
        new = [est.last, *est.health_events]
    else:
        new = list(est.diagnostics)
        est.diagnostics.clear()
    return any(d.kind == HEALTH and d.reason in CHAIN_BREAKS for d in new)


def record_chunk(est: Estimator | ReferenceEstimator, events: Events, nodes: Nodes, rows_t: np.ndarray,
                 start: int, stop: int) -> ChunkRecord:
    """Run ``est`` (standing after node ``start - 1``) over nodes ``start .. stop - 1``, recording their moments.

    For each node: ``state_at(t)`` before its readings is the prediction, the state after them the
    filtered estimate; each off-node row's prediction is ``state_at`` its time. ``est`` is left
    after node ``stop - 1``.
    """
    n = stop - start + 1  # and the slot for the next chunk's first node
    xf, Pf = np.zeros((n, N_FILTER)), np.zeros((n, N_FILTER, N_FILTER))
    xp, Pp = np.zeros((n, N_FILTER)), np.zeros((n, N_FILTER, N_FILTER))
    dt, linked, tf = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n)
    r0, r1 = np.searchsorted(nodes.row_node, [start, stop])
    rows = np.arange(r0, r1)
    on_node = rows_t[rows] == nodes.t_s[nodes.row_node[rows]]
    n_off = int(np.count_nonzero(~on_node))
    x_row, P_row = np.empty((n_off, N_FILTER)), np.empty((n_off, N_FILTER, N_FILTER))
    dt_row, t_row = np.empty(n_off), rows_t[rows[~on_node]].astype(float)
    off = 0
    if isinstance(est, ReferenceEstimator) and est.diagnostics is None:
        est.diagnostics = []
    r = r0
    for i in range(start, stop):
        c = i - start
        t = float(nodes.t_s[i])
        if i == 0:
            xp[c], Pp[c] = est.x, est.P
        else:
            xp[c], Pp[c] = est.state_at(t)
            dt[c] = t - float(nodes.t_s[i - 1])
            linked[c] = True
        for j in range(nodes.first_event[i], nodes.first_event[i + 1]):
            apply_event(est, events, j)
            if _broke_chain(est):
                linked[c] = False
        xf[c], Pf[c], tf[c] = est.x, est.P, est.t_s
        while r < r1 and nodes.row_node[r] == i:
            if not on_node[r - r0]:
                x_row[off], P_row[off] = est.state_at(float(rows_t[r]))
                dt_row[off] = float(nodes.t_s[i + 1]) - float(rows_t[r]) if i + 1 < len(nodes) else 0.0
                off += 1
            r += 1
    return ChunkRecord(start, xf, Pf, tf, _node_times(nodes, start, stop), xp, Pp, dt, linked, rows,
                       nodes.row_node[rows] - start, on_node, t_row, x_row, P_row, dt_row)
