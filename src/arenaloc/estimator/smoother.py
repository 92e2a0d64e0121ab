"""Rauch-Tung-Striebel smoothing of the event-based filter: the best estimate given the whole log.

The filter's estimate at time ``t`` uses the readings up to ``t``; offline, the readings after
``t`` say as much again. The RTS smoother (Rauch, Tung and Striebel, AIAA J. 3(8), 1965; the
form of Sarkka, *Bayesian Filtering and Smoothing*, 2013, theorem 8.2, and of FilterPy's
``rts_smoother``) runs the filter forward once, keeping at every step ``k``

* the filtered moments ``x_k|k, P_k|k`` (after every reading at ``t_k``),
* the predicted moments ``x_k+1|k, P_k+1|k`` (the filter's state predicted to ``t_k+1``,
  before that time's readings),
* the transition ``F_k`` of that prediction over ``dt_k = t_k+1 - t_k``,

then walks back from the last step, where the smoothed and filtered estimates agree:

    C_k     = P_k|k F_k^T P_k+1|k^-1
    x_k|N   = x_k|k + C_k (x_k+1|N - x_k+1|k)
    P_k|N   = P_k|k + C_k (P_k+1|N - P_k+1|k) C_k^T

Why this is exact for this filter (for its linearisation, as the EKF's RTS smoother is):

* Steps are the filter's own. A *step* (node) is a distinct reading time; readings at the same
  time are one node (between them ``dt = 0``, ``F = I``, the gain is ``I``, so splitting them
  changes nothing). ``F_k`` is :func:`arenaloc.estimator.models.process_model` at the
  filter's own (capped) ``dt_k``, so variable steps are exact.
* Pseudo-updates are updates: zero-velocity / zero-rate updates while still, Huber-weighted
  accelerometer updates and the reacquire widening of ``P`` happen inside a reading's update,
  so they are in ``x_k|k, P_k|k`` already; the keep-inside-the-arena clamp acts on the
  prediction, so it is in ``x_k+1|k`` as recorded (the smoother uses the recorded prediction,
  never ``F x_k|k``).
* A re-initialisation (or a covariance repair) replaces the state by something that is not a
  Bayesian update of it: the chain breaks there. The backward recursion restarts at the last
  node before the break (smoothed = filtered there) and the node of the break starts a new
  chain.
* Yaw is an angle: ``x_k+1|N - x_k+1|k`` is wrapped to (-pi, pi] in yaw and in the frame yaw
  offset before the gain multiplies it.
* States with zero predicted variance (a frame yaw offset started exactly known, as
  ``initial_covariance(blind=True)`` has it) are deterministic: they carry no information
  back, and the gain is taken over the other states.

Rows of the log's timebase that fall between two nodes are smoothed as an intermediate time
with no reading: from the filter's prediction to the row, ``x_r|k, P_r|k``, with the gain
``P_r|k F(t_k+1 - t_r)^T P_k+1|k^-1``. That is exact when ``F(a) F(b) = F(a + b)``; the
damping terms make it hold to ``O(dt^2 / tau)`` (a 5 ms step against 0.5 s taus: 1e-4 of the
correction).

Memory stays bounded on long logs by checkpoints: a first forward pass keeps only a copy of
the filter every ``chunk_nodes`` nodes; then, from the last chunk back, each chunk's forward
moments are recomputed from its checkpoint and smoothed, the first node of the chunk after it
carrying the smoothed estimate across. A log that fits in one chunk is recorded once.

The forward pass can be the filter's run as well (``on_filtered``): it then also writes every row
of the filter's estimate, by the filter's own :func:`~arenaloc.estimator.kernels.write_row` after
the readings up to the row (in one chunk's recording, or in the checkpointing first pass), and
notes how many diagnostic rows and relocalizations it had when the filter's run would have
stopped (at the log's last row), so that the estimate it hands over is ``run_estimator``'s,
number for number; ``arenaloc run --smooth`` filters and smooths that way. A log that fits in one
chunk is then run forward once; a longer one records each chunk again from its checkpoint.

Both passes are compiled. The forward recording (:func:`record_nodes`) is the filter's own
per-reading step (:func:`~arenaloc.estimator.kernels.step`) in one loop that writes, per node,
the state after its last reading and the filter's time, and per row between nodes its time, into
the chunk's preallocated arrays (about 0.9 kB a node); it returns to Python only to serve a
re-initialisation (which breaks the chain) or to grow the diagnostics buffer. The predictions are
not kept: the backward pass computes each again from the node before by the filter's own
``predict`` (the very operations, so the very numbers), which costs less than writing and reading
them (800 bytes a node and a row, fresh memory on every run). Transitions are kept as their steps
``dt`` and applied in closed form by the filter's own transition
(:func:`~arenaloc.estimator.models.transition_times` and
:func:`~arenaloc.estimator.models.transition_transposed_times`; the dense
:func:`~arenaloc.estimator.models.transition_into` is the tests' reference). The backward pass
(:func:`rts_chunk`) walks a chunk back in one loop: it factors each node's prediction once for
the node and the rows before it, solves for the gain's transpose and the information vector
``P_k+1|k^-1 (x_k+1|N - x_k+1|k)`` in one triangular pair (no gain at all with
``covariance="none"``), takes means through the information vector, gives rows only their 8x8
block (8 columns of their gain), keeps one node's smoothed moments at a time
and writes every row straight into the output. :func:`rts_backward` and :func:`rts_rows` are the
same recursion over stored ``F`` matrices, the readable form the tests hold it to (and
:func:`rts_backward` to the dense posterior of a linear chain; the whole :func:`smooth` is held to
a plain NumPy RTS over the reference filter). What smoothing costs against the filter's run,
on its own and beside the filter (``on_filtered``), is measured by ``benchmarks/smoother_bench.py``
(figures on the documentation's benchmarks page). There is one forward recorder, the filter's
own compiled loop: tests hold what it records to the moments the streaming API
(:class:`~arenaloc.estimator.filter.Estimator` and the reference filter) reports reading by
reading.

Example
-------
>>> from arenaloc.config import default_config
>>> from arenaloc.simulation import simulate
>>> from arenaloc.estimator.smoother import localize_smoothed
>>> est, timing = localize_smoothed(simulate("random", seed=0, duration_s=8.0), default_config())
>>> est.X.shape[1], timing.chunks
(8, 1)
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from ..arena import Arena
from ..compiling import compiled_clock
from ..config import EstimatorConfig
from ..log import SensorLog
from .batch import (Estimate, Events, best_start, check_covariance, diagnostics_buffer, diagnostics_dict,
                    estimate_of, events_from_log, kept_covariance, output_buffers, start_covariance)
from .common import filter_times
from .filter import Estimator
from .kernels import COVARIANCE_MODES, DIAG_HEADROOM, advance, copy_rows, predict, predict_update, write_row
from .models import transition_step, transition_times, transition_transposed_times
from .rules import wrap_angle
from .start import Start, as_start
from .state import COVARIANCE_REPAIRED, FRAME_YAW, HEALTH, N_FILTER, N_STATES, REINITIALISED, YAW

#: Nodes per checkpointed chunk: about 0.9 kB each while a chunk is smoothed (45 MB at the
#: default); a log with fewer nodes is recorded in one pass (at 200 readings' times per second,
#: 250 s).
DEFAULT_CHUNK_NODES = 50_000

#: Health events after which the filter's state is no Bayesian update of the one before.
CHAIN_BREAKS = (REINITIALISED, COVARIANCE_REPAIRED)


# ---------------------------------------------------------------------------- backward pass
# Every product is rows of sums of rows (:func:`_row_sum`), each sum in ten scalar accumulators that
# stay in registers (numba leaves LLVM's SLP vectoriser off, so the code is scalar: what it can
# save is loads and stores): the gain is formed as its transpose ``C^T = P_pred^-1 F P_from``,
# solved for all ten right-hand sides at once; divisions by the factor's pivots are products with
# their reciprocals and of symmetric products only the lower triangle is written (and mirrored).
_FAST = {"contract"}  # fused multiply-adds: rounding-level differences only (tests hold it to 1e-9)

#: The zero start of a :func:`_row_sum`.
_ZERO_ROW = (0.0,) * N_FILTER


@njit(cache=True, inline="always")
def _row(A, i):
    """Row ``i`` of ``A`` (10 columns) as a tuple, the start of a :func:`_row_sum`."""
    return A[i, 0], A[i, 1], A[i, 2], A[i, 3], A[i, 4], A[i, 5], A[i, 6], A[i, 7], A[i, 8], A[i, 9]


@njit(cache=True, fastmath=_FAST, inline="always")
def _row_sum(w, A, q, by_column, B, k0, k1, sign, n):
    """``w + sign * sum_k a_k B[k, :n]`` over ``k0 <= k < k1`` as a tuple, ``a_k = A[k, q]`` if ``by_column``
    else ``A[q, k]``; ``sign`` is +1 or -1 (``w - a b`` as one fused operation, as ``w -= a * b`` rounds it),
    ``n`` the columns (10, or the 8 kept states': entries 8, 9 are then ``w``'s).

    Every product of the backward pass is rows of such sums. Ten scalar accumulators keep the sum in
    registers: accumulated into an array row instead, every term is a store and a load (LLVM cannot
    rule out that the row aliases ``B``), which made the products several times slower. The terms are added in
    the order of ``k``, as the loops it replaces added them, so the results are the same bits.
    Inlined with ``n`` a constant at each call (the test on it is then compiled away)."""
    w0, w1, w2, w3, w4, w5, w6, w7, w8, w9 = w
    for k in range(k0, k1):
        a = sign * (A[k, q] if by_column else A[q, k])
        w0 += a * B[k, 0]
        w1 += a * B[k, 1]
        w2 += a * B[k, 2]
        w3 += a * B[k, 3]
        w4 += a * B[k, 4]
        w5 += a * B[k, 5]
        w6 += a * B[k, 6]
        w7 += a * B[k, 7]
        if n > N_STATES:
            w8 += a * B[k, 8]
            w9 += a * B[k, 9]
    return w0, w1, w2, w3, w4, w5, w6, w7, w8, w9


@njit(cache=True, fastmath=_FAST)
def _factor(P_pred, U, rd, act):
    """Cholesky factor ``L`` of ``P_pred`` over the states whose predicted variance is positive (``act[i]`` 1.0,
    else 0.0), stored transposed: ``U = L^T`` (upper triangle, zeros below), the pivots' reciprocals into ``rd``.

    Column ``j`` of ``L`` (row ``j`` of ``U``) is ``(P_pred[:, j] - L[:, :j] L[j, :j]^T) / L[j, j]``, one
    :func:`_row_sum` over the rows of ``U`` before it (the Cholesky-Crout order: its ten sums are
    independent, where the row-by-row order chains them).

    A state with ``P_pred[j, j] == 0`` is known exactly (a frame yaw started exactly known): its row
    and column of the factor are zero, and it carries no information back (its rows of the gain's
    transpose and of the information vector are zeroed). A pivot lost to rounding gets the
    reciprocal 0, which decouples that state the same way.
    """
    for i in range(N_FILTER):
        act[i] = 1.0 if P_pred[i, i] > 0.0 else 0.0
    for j in range(N_FILTER):
        if act[j] == 0.0:
            for i in range(N_FILTER):
                U[j, i] = 0.0
            rd[j] = 1.0
            continue
        r = _row_sum(_row(P_pred, j), U, j, True, U, 0, j, -1.0, N_FILTER)  # P_pred is symmetric: its row j is its column j
        d = r[j]
        rd[j] = 1.0 / math.sqrt(d) if d > 0.0 else 0.0
        for i in range(N_FILTER):
            U[j, i] = r[i] * rd[j] if i > j and act[i] != 0.0 else 0.0


@njit(cache=True, fastmath=_FAST, inline="always")
def _solve_factored(U, rd, act, B, w):
    """``B[:, :w] = P_pred^-1 B[:, :w]`` by the factor of :func:`_factor`, rows of exactly known states zeroed.

    The first 8 or 10 columns by :func:`_row_sum`, an eleventh (``w`` 11: the information vector beside
    the gain) on its own. Inlined with ``w`` a constant at each call (8, 10 or 11)."""
    n = min(w, N_FILTER)
    for i in range(N_FILTER):
        d = rd[i]
        r = _row_sum(_row(B, i), U, i, True, B, 0, i, -1.0, n)  # L[i, k] = U[k, i]
        for j in range(n):
            B[i, j] = r[j] * d
        if w > N_FILTER:
            acc = B[i, N_FILTER]
            for k in range(i):
                acc -= U[k, i] * B[k, N_FILTER]
            B[i, N_FILTER] = acc * d
    for i in range(N_FILTER - 1, -1, -1):
        d = rd[i] * act[i]
        r = _row_sum(_row(B, i), U, i, False, B, i + 1, N_FILTER, -1.0, n)  # L[k, i] = U[i, k]
        for j in range(n):
            B[i, j] = r[j] * d
        if w > N_FILTER:
            acc = B[i, N_FILTER]
            for k in range(i + 1, N_FILTER):
                acc -= U[i, k] * B[k, N_FILTER]
            B[i, N_FILTER] = acc * d


@njit(cache=True, inline="always")
def _difference(xs_next, xp_next, d):
    """``d = xs_next - xp_next``, the angles (yaw, frame yaw) wrapped to (-pi, pi]."""
    for i in range(N_FILTER):
        e = xs_next[i] - xp_next[i]
        if i == YAW or i == FRAME_YAW:
            e = wrap_angle(e)
        d[i] = e


@njit(cache=True, fastmath=_FAST)
def _information(U, rd, act, xs_next, xp_next, lam):
    """``lam = P_pred^-1 (xs_next - xp_next)`` (angles wrapped) by the factor of :func:`_factor`, zero at
    exactly known states.

    The RTS mean step is then ``x_from + P_from F^T lam`` (= ``x_from + C (xs_next - xp_next)``),
    without forming the gain.
    """
    _difference(xs_next, xp_next, lam)
    for i in range(N_FILTER):
        acc = lam[i]
        for k in range(i):
            acc -= U[k, i] * lam[k]
        lam[i] = acc * rd[i]
    for i in range(N_FILTER - 1, -1, -1):
        acc = lam[i]
        for k in range(i + 1, N_FILTER):
            acc -= U[i, k] * lam[k]
        lam[i] = acc * rd[i] * act[i]


@njit(cache=True, fastmath=_FAST, inline="always")
def _covariance_block(P_from, CT, D, P_out, m, W):
    """The leading ``m x m`` block of ``P_from + C D C^T`` into ``P_out``, symmetric, with ``CT`` the gain's
    transpose (its first ``m`` columns used) and ``D = P_s - P_pred`` of the next node (``W``: work), by
    :func:`_row_sum`. Inlined with ``m`` a constant at each call (8 or 10)."""
    for q in range(N_FILTER):  # W = D C^T, its first m columns
        r = _row_sum(_ZERO_ROW, D, q, False, CT, 0, N_FILTER, 1.0, m)
        for j in range(m):
            W[q, j] = r[j]
    for i in range(m):  # C W, its lower triangle mirrored (a row before the 9th needs only 8 columns)
        if m > N_STATES and i >= N_STATES:
            r = _row_sum(_ZERO_ROW, CT, i, True, W, 0, N_FILTER, 1.0, N_FILTER)
        else:
            r = _row_sum(_ZERO_ROW, CT, i, True, W, 0, N_FILTER, 1.0, N_STATES)
        for j in range(i + 1):
            val = 0.5 * (P_from[i, j] + P_from[j, i]) + r[j]
            P_out[i, j] = val
            P_out[j, i] = val


@njit(cache=True, fastmath=_FAST)
def _mean_from(x_from, P_from, v, x_out):
    """``x_out = x_from + P_from v`` (``v = F^T lam``)."""
    for i in range(N_FILTER):
        acc = 0.0
        for k in range(N_FILTER):
            acc += P_from[i, k] * v[k]
        x_out[i] = x_from[i] + acc


@njit(cache=True, fastmath=_FAST, inline="always")
def _rts_step(x_from, P_from, step, M, rd, act, lam, D, x_out, P_out, mode, m, v, B, W):
    """One RTS step back to ``x_from, P_from`` from the next node (its factor ``M, rd, act``, information
    vector ``lam`` and ``D = P_s - P_pred``), ``F`` over ``step`` (:func:`~arenaloc.estimator.models.transition_step`):
    the mean into ``x_out``; with ``mode`` > 0 the leading ``m x m`` block of the covariance into ``P_out``,
    symmetric.
    ``v, B, W``: work."""
    transition_transposed_times(lam, v, step)
    _mean_from(x_from, P_from, v, x_out)
    if mode == 0:
        return
    # B = F P_from, then C^T = P_pred^-1 F P_from: only its first m columns are needed
    transition_times(P_from, B, m, step)
    _solve_factored(M, rd, act, B, m)
    _covariance_block(P_from, B, D, P_out, m, W)


@njit(cache=True, fastmath=_FAST)
def _rts_step_dense(x_from, P_from, F, M, rd, act, lam, D, x_out, P_out, v, B, W):
    """:func:`_rts_step` with a stored ``F`` (the mean and the whole covariance): the readable reference form."""
    for k in range(N_FILTER):
        acc = 0.0
        for i in range(N_FILTER):
            acc += F[i, k] * lam[i]
        v[k] = acc
    _mean_from(x_from, P_from, v, x_out)
    for i in range(N_FILTER):
        for j in range(N_FILTER):
            acc = 0.0
            for k in range(N_FILTER):
                acc += F[i, k] * P_from[k, j]
            B[i, j] = acc
    _solve_factored(M, rd, act, B, N_FILTER)
    _covariance_block(P_from, B, D, P_out, N_FILTER, W)


@njit(cache=True)
def _next_node_terms(Pp, xp, xs, Ps, M, rd, act, lam, D):
    """A node's factor (:func:`_factor`), information vector (:func:`_information`) and ``D = P_s - P_pred``."""
    _factor(Pp, M, rd, act)
    _information(M, rd, act, xs, xp, lam)
    for a in range(N_FILTER):
        for b in range(N_FILTER):
            D[a, b] = Ps[a, b] - Pp[a, b]


@njit(cache=True, fastmath=_FAST, inline="always")
def _node_step(x_from, P_from, step, Pp, xp, xs_next, Ps_next, M, rd, act, lam, D, x_out, P_out, mode, v, B, d, W):
    """:func:`_next_node_terms` then :func:`_rts_step` back to a node (``m`` = all ten states), with one solve
    fewer: with ``mode`` > 0 the information vector is solved for in the gain's solve, as its 11th column
    (``B``: 10 x 11 work; ``d``: work)."""
    if mode == 0:  # no covariances: no D
        _factor(Pp, M, rd, act)
        _information(M, rd, act, xs_next, xp, lam)
        _rts_step(x_from, P_from, step, M, rd, act, lam, D, x_out, P_out, mode, N_FILTER, v, B, W)
        return
    _factor(Pp, M, rd, act)
    for a in range(N_FILTER):
        for b in range(N_FILTER):
            D[a, b] = Ps_next[a, b] - Pp[a, b]
    transition_times(P_from, B, N_FILTER, step)  # B = [F P_from, xs_next - xp_next]
    _difference(xs_next, xp, d)
    for i in range(N_FILTER):
        B[i, N_FILTER] = d[i]
    _solve_factored(M, rd, act, B, N_FILTER + 1)  # [C^T, lam]
    for i in range(N_FILTER):
        lam[i] = B[i, N_FILTER]
    transition_transposed_times(lam, v, step)
    _mean_from(x_from, P_from, v, x_out)
    _covariance_block(P_from, B, D, P_out, N_FILTER, W)


@njit(cache=True)
def rts_backward(xf, Pf, xp, Pp, F, linked, xs, Ps):
    """The RTS backward recursion over one chunk of ``n`` nodes with stored transitions, in place into ``xs``, ``Ps``.

    Node ``i`` has filtered moments ``xf[i], Pf[i]``; ``xp[i], Pp[i]`` are the prediction to
    node ``i`` from node ``i - 1`` by ``F[i]``, and ``linked[i]`` says whether node ``i``
    continues node ``i - 1``'s chain (False after a re-initialisation). ``xs[n-1], Ps[n-1]``
    must hold the smoothed moments of the last node (its filtered ones at the end of the log,
    or the carried node of the next chunk). :func:`rts_chunk` is this with ``F`` from its steps.
    """
    M, D, B, W = (np.zeros((N_FILTER, N_FILTER)), np.zeros((N_FILTER, N_FILTER)), np.zeros((N_FILTER, N_FILTER)),
                  np.zeros((N_FILTER, N_FILTER)))
    rd, act, lam, v = np.zeros(N_FILTER), np.zeros(N_FILTER), np.zeros(N_FILTER), np.zeros(N_FILTER)
    for i in range(xf.shape[0] - 2, -1, -1):
        if linked[i + 1]:
            _next_node_terms(Pp[i + 1], xp[i + 1], xs[i + 1], Ps[i + 1], M, rd, act, lam, D)
            _rts_step_dense(xf[i], Pf[i], F[i + 1], M, rd, act, lam, D, xs[i], Ps[i], v, B, W)
        else:
            xs[i, :] = xf[i]
            Ps[i, :, :] = Pf[i]


@njit(cache=True)
def rts_rows(node, x_row, P_row, F_row, xs, Ps, xp, Pp, linked, x_out, P_out):
    """Smooth rows that fall between nodes: row ``r`` lies after node ``node[r]`` (a chunk index)
    with the filter's prediction ``x_row[r], P_row[r]``, ``F_row[r]`` taking it on to the next
    node; results into ``x_out[r], P_out[r]``. A row after a chain's last node keeps the
    filter's prediction (the smoothed and filtered estimates agree at that node)."""
    M, D, B, W = (np.zeros((N_FILTER, N_FILTER)), np.zeros((N_FILTER, N_FILTER)), np.zeros((N_FILTER, N_FILTER)),
                  np.zeros((N_FILTER, N_FILTER)))
    rd, act, lam, v = np.zeros(N_FILTER), np.zeros(N_FILTER), np.zeros(N_FILTER), np.zeros(N_FILTER)
    n = linked.shape[0]
    for r in range(node.shape[0]):
        k = node[r]
        if k + 1 < n and linked[k + 1]:
            _next_node_terms(Pp[k + 1], xp[k + 1], xs[k + 1], Ps[k + 1], M, rd, act, lam, D)
            _rts_step_dense(x_row[r], P_row[r], F_row[r], M, rd, act, lam, D, x_out[r], P_out[r], v, B, W)
        else:
            x_out[r, :] = x_row[r]
            P_out[r, :, :] = P_row[r]


@njit(cache=True, inline="always")
def _write_row(g, x, P, X_out, frame_out, P_out, mode):
    """Row ``g`` of the output: the 8 states and the frame yaw; with ``mode`` 2 the 8x8 block flattened, with 1 its diagonal."""
    for k in range(N_STATES):
        X_out[g, k] = x[k]
    frame_out[g] = x[FRAME_YAW]
    if mode == 2:
        for a in range(N_STATES):
            for b in range(N_STATES):
                P_out[g, a * N_STATES + b] = P[a, b]
    elif mode == 1:
        for a in range(N_STATES):
            P_out[g, a] = P[a, a]


@njit(cache=True)  # not inlined: rts_chunk's fused multiply-adds would change its rounding
def _prediction(xf, Pf, i, dt, p, x_out, P_out):
    """The filter's prediction over ``dt`` from node ``i``'s ``xf[i], Pf[i]`` into ``x_out, P_out`` (no change
    when ``dt <= 0``): the very operations of :func:`~arenaloc.estimator.kernels.advance` and
    :func:`~arenaloc.estimator.kernels.state_at`, so that it equals what the filter predicted, bit for bit.
    (The node by index, copied by loops: no array view made per call.)"""
    for a in range(N_FILTER):
        x_out[a] = xf[i, a]
        for b in range(N_FILTER):
            P_out[a, b] = Pf[i, a, b]
    if dt > 0:
        predict(x_out, P_out, p, dt)


@njit(cache=True, fastmath=_FAST)
def rts_chunk(xf, Pf, tf, t_node, dt, linked, xs_end, Ps_end, rows, row_node, on_node, t_row, dt_row, X_out, frame_out,
              P_out, mode, tau_v, tau_a, model, xs0, Ps0):
    """The RTS backward pass over one recorded chunk (:class:`ChunkRecord`), rows written as it goes.

    :func:`rts_backward` then :func:`rts_rows` in one pass, with steps ``dt`` for ``F``; ``xs_end, Ps_end``
    are the smoothed moments of the chunk's last slot (the next chunk's first node, or the log's
    last node). Walking back, each node's prediction is factored once and serves the node before
    it and every row between them; rows (``rows``: indices into the outputs, ``row_node``: their
    chunk node, ``on_node``: at its time, else the next of the off-node rows in order) get
    the node's estimate or are smoothed as an intermediate time, and are written by
    :func:`_write_row` into ``X_out``, ``frame_out`` and ``P_out`` (``mode`` 2: N x 64, 1: N x 8,
    0: unused). The nodes' covariances are smoothed in full when ``mode`` > 0 (the recursion needs
    them), the rows' in their 8x8 block only. The chunk's first node's smoothed moments go into
    ``xs0, Ps0`` (what the chunk before it carries on from).

    Predictions: each node's prediction and each off-node row's are computed here again from the
    node before (``xf, Pf`` at the filter's time ``tf``, to ``t_node`` of the node or ``t_row`` of
    the row, by the filter's own ``predict`` with ``model``): the same numbers the forward pass had,
    for a tenth of the memory it would take to keep them.
    """
    n = xf.shape[0]
    p = model[0]
    xs_n, Ps_n = xs_end.copy(), Ps_end.copy()
    xs_i, Ps_i = np.empty(N_FILTER), Ps_end.copy()  # with mode 0 both stay Ps_end
    M, D, B, W = (np.zeros((N_FILTER, N_FILTER)), np.zeros((N_FILTER, N_FILTER)), np.zeros((N_FILTER, N_FILTER + 1)),
                  np.zeros((N_FILTER, N_FILTER)))
    rd, act, lam, v, d = (np.zeros(N_FILTER), np.zeros(N_FILTER), np.zeros(N_FILTER), np.zeros(N_FILTER),
                          np.zeros(N_FILTER))
    x_r, P_r = np.empty(N_FILTER), np.empty((N_FILTER, N_FILTER))
    xq, Pq = np.empty(N_FILTER), np.empty((N_FILTER, N_FILTER))
    r = rows.shape[0] - 1
    off = t_row.shape[0] - 1
    for i in range(n - 2, -1, -1):
        k = i + 1
        lk = linked[k]
        if lk:
            _prediction(xf, Pf, i, t_node[k] - tf[i], p, xq, Pq)
            _node_step(xf[i], Pf[i], transition_step(dt[k], tau_v, tau_a), Pq, xq, xs_n, Ps_n, M, rd, act, lam, D,
                       xs_i, Ps_i, mode, v, B, d, W)  # D unused with mode 0
        else:
            xs_i[:] = xf[i]
            if mode > 0:
                Ps_i[:, :] = Pf[i]
        while r >= 0 and row_node[r] == i:
            if on_node[r]:
                _write_row(rows[r], xs_i, Ps_i, X_out, frame_out, P_out, mode)
            else:
                _prediction(xf, Pf, i, t_row[off] - tf[i], p, xq, Pq)
                if lk:
                    _rts_step(xq, Pq, transition_step(dt_row[off], tau_v, tau_a), M, rd, act, lam,
                              D, x_r, P_r, mode, N_STATES, v, B, W)
                    _write_row(rows[r], x_r, P_r, X_out, frame_out, P_out, mode)
                else:
                    _write_row(rows[r], xq, Pq, X_out, frame_out, P_out, mode)
                off -= 1
            r -= 1
        xs_n, xs_i = xs_i, xs_n  # node i is the next node of node i - 1: swap the buffers, no copy
        Ps_n, Ps_i = Ps_i, Ps_n
    xs0[:] = xs_n
    Ps0[:, :] = Ps_n


# ---------------------------------------------------------------------------- forward recording
@dataclass(frozen=True)
class Nodes:
    """The filter's steps: one node per distinct reading time (node 0 is the initial state).

    Attributes
    ----------
    t_s : ndarray (n,)
        Node times (non-decreasing; a reading before the filter's time is applied at it).
    first_event : ndarray of int (n + 1,)
        Events ``first_event[i]:first_event[i + 1]`` are applied at node ``i`` (none at node 0);
        non-finite times go to the last node (the filter rejects them).
    row_node : ndarray of int (N,)
        Node after which each row of the log's timebase lies (its last node at or before it).
    """

    t_s: np.ndarray
    first_event: np.ndarray
    row_node: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def nodes_of(events: Events, rows_t: np.ndarray) -> Nodes:
    """Group the (time-ordered) events into nodes and place the rows between them."""
    t0 = float(rows_t[0])
    finite = np.isfinite(events.t_s)
    t = np.maximum.accumulate(np.maximum(events.t_s[finite], t0)) if finite.any() else np.zeros(0)
    new = np.ones(t.size, dtype=bool)
    new[1:] = t[1:] != t[:-1]
    starts = np.flatnonzero(new)
    node_t = np.concatenate([[t0], t[starts]])
    first = np.concatenate([[0], starts, [len(events)]]).astype(np.int64)
    row_node = np.searchsorted(node_t, rows_t, side="right") - 1
    return Nodes(node_t, first, np.maximum(row_node, 0).astype(np.int64))


@dataclass(frozen=True)
class ChunkRecord:
    """Forward moments of nodes ``start .. start + n - 1`` and of the rows after them (see :func:`record_nodes`).

    ``xf, Pf, linked`` as :func:`rts_backward` takes them, ``tf`` the filter's time after each node's
    readings, ``t_node`` the node times, and ``dt`` the steps whose transitions it takes as ``F``
    (from the node before; 0 at the log's first node), each with one more slot at the end for the
    next chunk's first node (filled by :func:`smooth`); ``rows`` are the log's rows after these
    nodes, ``row_node`` each one's node (chunk index); ``on_node`` marks rows at their node's time
    (their estimate is the node's), the others are the off-node rows at times ``t_row``, with the
    step ``dt_row`` on to the next node (0 after the log's last node). Steps, not ``F`` matrices:
    8 bytes a node where ``F`` takes 800.

    The predictions ``xp, Pp`` (to each node, from the one before) and ``x_row, P_row`` (to each
    off-node row) are left empty: :func:`rts_chunk` computes them again (:func:`with_predictions`
    fills them in for a test).
    """

    start: int
    xf: np.ndarray
    Pf: np.ndarray
    tf: np.ndarray
    t_node: np.ndarray
    xp: np.ndarray
    Pp: np.ndarray
    dt: np.ndarray
    linked: np.ndarray
    rows: np.ndarray
    row_node: np.ndarray
    on_node: np.ndarray
    t_row: np.ndarray
    x_row: np.ndarray
    P_row: np.ndarray
    dt_row: np.ndarray


@njit(cache=True)
def _fill_predictions(xf, Pf, tf, t_node, linked, row_node, on_node, t_row, model, xp, Pp, x_row, P_row):
    """:func:`with_predictions`' loop: node ``k``'s prediction from node ``k - 1``, an off-node row's from its node."""
    p = model[0]
    for k in range(1, xp.shape[0]):
        if linked[k]:
            _prediction(xf, Pf, k - 1, t_node[k] - tf[k - 1], p, xp[k], Pp[k])
    off = 0
    for r in range(row_node.shape[0]):
        if not on_node[r]:
            c = row_node[r]
            _prediction(xf, Pf, c, t_row[off] - tf[c], p, x_row[off], P_row[off])
            off += 1


def with_predictions(rec: ChunkRecord, model: np.ndarray) -> ChunkRecord:
    """``rec`` with the predictions :func:`rts_chunk` computes again (for the compiled recorder's chunks) filled in:
    each linked node's from the node before (the others' and the spare slot's stay zero) and every off-node
    row's, by the filter's ``predict`` with ``model`` (an :class:`Estimator`'s)."""
    n, n_off = rec.xf.shape[0], rec.t_row.shape[0]
    xp, Pp = np.zeros((n, N_FILTER)), np.zeros((n, N_FILTER, N_FILTER))
    x_row, P_row = np.empty((n_off, N_FILTER)), np.empty((n_off, N_FILTER, N_FILTER))
    linked = rec.linked.copy()
    linked[-1] = False  # the spare slot is the next chunk's
    _fill_predictions(rec.xf, rec.Pf, rec.tf, rec.t_node, linked, rec.row_node, rec.on_node, rec.t_row, model,
                      xp, Pp, x_row, P_row)
    return replace(rec, xp=xp, Pp=Pp, x_row=x_row, P_row=P_row)


class _DiagnosticRows:
    """The forward pass's diagnostic rows ``(t, kind, sensor, z, h, S, reason)`` as float blocks
    (56 bytes a row, where a Python object per reading would take 200 on an hour's log)."""

    def __init__(self) -> None:
        self._blocks: list[np.ndarray] = []
        self._block = np.empty((8192, 7))
        self._n = 0

    def add_block(self, rows: np.ndarray) -> None:
        """Append rows (M, 7) already in that form (a compiled pass's diagnostics buffer)."""
        if self._n:
            self._blocks.append(self._block[:self._n])
            self._block, self._n = np.empty_like(self._block), 0
        self._blocks.append(rows)

    def __len__(self) -> int:
        return sum(len(b) for b in self._blocks) + self._n

    def as_dict(self) -> dict[str, np.ndarray]:
        """The rows as :attr:`Estimate.diagnostics` names them, made in the rows' own memory; the
        blocks are let go one by one as they are copied together (a long log's rows are not held twice)."""
        blocks = self._blocks + ([self._block[:self._n]] if self._n or not self._blocks else [])
        self._blocks, self._block, self._n = [], np.empty_like(self._block), 0  # (pages untouched until used)
        if len(blocks) == 1:  # one block (one chunk): no copy (nothing else holds its buffer)
            return diagnostics_dict(blocks.pop(), consume=True)
        rows, at = np.empty((sum(len(b) for b in blocks), 7)), 0
        blocks.reverse()
        while blocks:
            block = blocks.pop()
            rows[at:at + len(block)] = block
            at += len(block)
            del block
        return diagnostics_dict(rows, consume=True)


def _node_times(nodes: Nodes, start: int, stop: int) -> np.ndarray:
    """Times of nodes ``start .. stop`` (the last the next chunk's first node; NaN after the log's last)."""
    t = np.full(stop - start + 1, np.nan)
    t[:min(stop + 1, len(nodes)) - start] = nodes.t_s[start:stop + 1]
    return t


# ---------------------------------------------------------------------------- compiled forward recording
@njit(cache=True)
def record_nodes(ev_t, ev_kind, ev_sensor, ev_v, node_t, first_event, rows_t, row_node, on_node, r0, r1,
                 state, model, start, stop, record, xf, Pf, tf, dt, linked, t_row, dt_row, diag,
                 write_rows, X_out, P_out, frame_out, mode, pause_j,
                 i, j, r, off, n, started):
    """The forward recording of a chunk in one compiled loop: the filter memory ``state`` over nodes ``i .. stop - 1``.

    Per node ``i`` (chunk slot ``i - start``): the filter moved to its time before its readings
    (:func:`~arenaloc.estimator.kernels.advance`, the very prediction the first reading makes), each reading by
    :func:`~arenaloc.estimator.kernels.step`, the filtered moments and the filter's time after them, the step
    from the previous node (the chain broken where the caller repairs or resets the filter); per row of ``r0 .. r1 - 1``
    after the node and off its time, the row's time and the step on to the next node. The predictions
    are not kept: :func:`rts_chunk` computes them again from the filtered moments (as ``advance`` and
    :func:`~arenaloc.estimator.kernels.state_at` compute them from the filter's), which costs less than
    writing and reading 800 bytes per node and row.
    With ``record`` False only the readings are applied (a checkpointed run's first pass).
    With ``write_rows``, each row is also written into the filter's outputs ``X_out, P_out,
    frame_out`` after the node before it, by :func:`~arenaloc.estimator.kernels.write_row` with
    covariance ``mode``, as :func:`~arenaloc.estimator.kernels.run` writes it: this pass is then the
    filter's run.

    Resumable: returns ``(i, j, r, off, n, started)``, stopping early after a reading when the
    filter asks for a covariance repair or a re-initialisation, ``diag`` has fewer than ``DIAG_HEADROOM`` rows left or
    event ``pause_j`` is the next (``started``: node ``i``'s prediction is recorded, event ``j`` is
    the next to apply); ``i == stop`` when done.
    """
    f = state[0]
    p = model[0]
    n_nodes = node_t.shape[0]
    while i < stop:
        c = i - start
        if not started:
            if record:
                if i == 0:
                    dt[c] = 0.0
                    linked[c] = False
                else:
                    # The filter moved to the node's time is the prediction the first reading
                    # would make (it then predicts over dt = 0, that is not at all).
                    advance(state, model, node_t[i])
                    dt[c] = node_t[i] - node_t[i - 1]
                    linked[c] = True
            j = first_event[i]
            started = True
        while j < first_event[i + 1]:
            # kernels.step's body, as kernels.run has it in its loop (no call and look-ups per reading)
            k1 = predict_update(f, p, ev_kind[j], ev_sensor[j], ev_t[j], ev_v[j, 0], ev_v[j, 1], ev_v[j, 2], ev_v[j, 3],
                       f.rows, 0)
            n = copy_rows(f.rows, k1, diag, n)
            j += 1
            if (f.reinit_requested > 0 or f.repair_requested > 0 or n > diag.shape[0] - DIAG_HEADROOM
                    or j == pause_j):
                return i, j, r, off, n, started
        if record:
            x, P = f.x, f.P
            for a in range(N_FILTER):
                xf[c, a] = x[a]
                for b in range(N_FILTER):
                    Pf[c, a, b] = P[a, b]
            tf[c] = f.t_s
        if record or write_rows:
            while r < r1 and row_node[r] == i:
                if write_rows:
                    write_row(f, p, rows_t[r], X_out, P_out, frame_out, r, mode)
                if record and not on_node[r - r0]:
                    t_row[off] = rows_t[r]
                    dt_row[off] = node_t[i + 1] - rows_t[r] if i + 1 < n_nodes else 0.0
                    off += 1
                r += 1
        i += 1
        started = False
    return i, j, r, off, n, started


class _FilterRun:
    """The filter's own outputs, written by the forward pass that the smoother records (see
    :func:`record_nodes`' ``write_rows``), and where the filter's run ends in it.

    :func:`~arenaloc.estimator.kernels.run` applies the readings up to the log's last row and no
    further, so the filter's diagnostics and relocalizations are what the pass reports before event
    ``end_event`` (the first not at or before the last row's time, in order): their counts there
    are ``n_diag`` and ``n_relocalizations``, set when the pass gets there.
    """

    def __init__(self, events: Events, rows_t: np.ndarray, mode: int) -> None:
        self.mode = mode
        self.X, self.P, self.frame = output_buffers(rows_t.size, mode)
        applied = events.t_s <= rows_t[-1]
        self.end_event = int(applied.size if applied.all() else np.argmin(applied))
        self.n_diag = self.n_relocalizations = 0 if self.end_event == 0 else -1

    def reached(self, diag_out: _DiagnosticRows, k: int, est: Estimator) -> None:
        """The pass stands before event ``end_event`` with ``k`` rows in its buffer: note the counts."""
        self.n_diag, self.n_relocalizations = len(diag_out) + k, len(est.relocalizations)


def _record_compiled(est: Estimator, events: Events, nodes: Nodes, rows_t: np.ndarray, start: int, stop: int,
                     diag_out: _DiagnosticRows | None, record: bool = True,
                     filter_run: _FilterRun | None = None) -> ChunkRecord | None:
    """Record nodes ``start .. stop - 1`` of the compiled :class:`Estimator` by :func:`record_nodes`, returning to
    Python only to serve the filter's requests (a covariance repair or a re-initialisation, which
    break the chain), to make room for diagnostics or to note where the filter's run ends.

    With ``diag_out`` every diagnostic row the readings write is added to it (as
    :func:`~arenaloc.estimator.batch.run_estimator` keeps them); without, they are written to a
    scratch buffer only to spot chain breaks. ``record`` False: advance only (returns None).
    With ``filter_run`` (and ``diag_out``) the pass also writes the filter's rows into it.
    """
    n = stop - start + 1  # and the slot for the next chunk's first node
    r0, r1 = (int(v) for v in np.searchsorted(nodes.row_node, [start, stop]))
    on_node = rows_t[r0:r1] == nodes.t_s[nodes.row_node[r0:r1]]
    if record:
        # Every slot but the spare last one is written; smooth fills or ignores that one.
        xf, Pf = np.empty((n, N_FILTER)), np.empty((n, N_FILTER, N_FILTER))
        tf, dt, linked = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
        n_off = int(np.count_nonzero(~on_node))
        t_row, dt_row = np.empty(n_off), np.empty(n_off)
    else:
        xf, Pf = np.empty((1, N_FILTER)), np.empty((1, N_FILTER, N_FILTER))
        tf, dt, linked = np.zeros(1), np.zeros(1), np.zeros(1, dtype=bool)
        t_row, dt_row = np.empty(0), np.empty(0)
    j0, j1 = int(nodes.first_event[start]), int(nodes.first_event[stop])
    diag = (diagnostics_buffer(events.kind[j0:j1]) if diag_out is not None
            else np.empty((4096 + DIAG_HEADROOM, 7)))
    if filter_run is not None:
        outputs = (True, filter_run.X, filter_run.P, filter_run.frame, filter_run.mode, filter_run.end_event)
    else:  # no rows written: small stand-ins of the same types (one compiled signature)
        outputs = (False, np.empty((1, N_STATES)), np.empty((1, 1, 1)), np.empty(1), 0, -1)
    i, j, r, off, k, started = start, j0, r0, 0, 0, False
    while True:
        i, j, r, off, k, started = record_nodes(
            events.t_s, events.kind, events.sensor, events.values, nodes.t_s, nodes.first_event, rows_t,
            nodes.row_node, on_node, r0, r1, est.memory, est.model, start, stop, record, xf, Pf, tf, dt,
            linked, t_row, dt_row, diag, *outputs, i, j, r, off, k, started)
        if est.requests_pending:
            k_before = k
            k = est.serve_requests(diag, k, float(events.t_s[j - 1]))
            # A repair or a reset breaks the chain (an ambiguous search changes nothing: it does not).
            if record and any(diag[q, 1] == HEALTH and diag[q, 6] in CHAIN_BREAKS for q in range(k_before, k)):
                linked[i - start] = False
        if filter_run is not None and j == filter_run.end_event and filter_run.n_diag < 0:
            filter_run.reached(diag_out, k, est)
        if k > diag.shape[0] - DIAG_HEADROOM or i >= stop:
            if diag_out is not None:
                # The last block is the buffer itself (it is not written again); a full one is copied out
                diag_out.add_block(diag[:k] if i >= stop else diag[:k].copy())
            k = 0
        if i >= stop:
            break
    if not record:
        return None
    rows = np.arange(r0, r1)
    none_x, none_P = np.empty((0, N_FILTER)), np.empty((0, N_FILTER, N_FILTER))  # computed again by rts_chunk
    return ChunkRecord(start, xf, Pf, tf, _node_times(nodes, start, stop), none_x, none_P, dt, linked, rows,
                       nodes.row_node[rows] - start, on_node, t_row, none_x, none_P, dt_row)


# ---------------------------------------------------------------------------- the smoother
@dataclass(frozen=True)
class SmootherTiming:
    """Where a smoothing run spent its time [s]: forward recording (both passes; with ``on_filtered``, only
    the chunks recorded again after the filter's pass), backward pass (compiled), total; numba's
    compiles left out (:func:`arenaloc.compiling.compiled_clock`)."""

    forward_s: float
    backward_s: float
    total_s: float
    chunks: int


def smooth(log: SensorLog, config: EstimatorConfig, x0: np.ndarray, blind: bool = False,
           frame_yaw_offset_rad: float = 0.0, covariance: str = "full",
           chunk_nodes: int = DEFAULT_CHUNK_NODES,
           keep_diagnostics: bool = True, events: Events | None = None,
           on_filtered: Callable[[Estimate], None] | None = None, *,
           arena: Arena | None = None, heading_std_rad: float | None = None) -> tuple[Estimate, SmootherTiming]:
    """The RTS-smoothed trajectory of ``log`` from the same start as :func:`~arenaloc.estimator.batch.run_estimator`.

    Parameters
    ----------
    x0, blind, frame_yaw_offset_rad, heading_std_rad
        The start, as :func:`~arenaloc.estimator.batch.run_estimator` takes it
        (:meth:`~arenaloc.estimator.batch.ChosenStart.run_kwargs`).
    covariance : {"full", "diag", "none"}
        What to keep of the smoothed 8x8 covariance per row (as ``run_estimator``).
    chunk_nodes : int
        Nodes per checkpointed chunk (see the module docstring): memory is about
        ``0.9 kB x chunk_nodes`` plus the output; a log with more nodes runs the filter twice.
    keep_diagnostics : bool
        Keep the forward pass's diagnostic rows in the result: those of
        :func:`~arenaloc.estimator.batch.run_estimator` from the same start, and of any readings
        after the log's last row (which the smoother uses and the filter's run never reaches).
        ``arenaloc run --smooth`` has the filter's from ``on_filtered`` and passes False: on a long
        log that memory is not held while the smoothed outputs are written.
    events : Events, optional
        The log's readings, ``events_from_log(log, config)``, when the caller has them (as
        :func:`~arenaloc.estimator.batch.run_estimator` takes them): ``log`` may then come without
        the streams the events were built from (a blind start still reads its first ToF readings).
    on_filtered : callable, optional
        Called with the filter's own :class:`~arenaloc.estimator.batch.Estimate` from this start
        (what ``run_estimator`` returns, number for number; its ``runtime_s`` the forward pass's,
        recording included) once the forward pass is done and before the backward pass: the
        forward pass is then the filter's run too, writing its rows as
        :func:`~arenaloc.estimator.kernels.run` does, and smoothing costs only the backward pass
        beyond it (and, on a log of several chunks, their recording again). The smoothed
        estimate's ``runtime_s`` is then that cost, after the handover. ``arenaloc run --smooth``
        writes and measures the filter's estimate there and lets it go before the smoothed arrays
        are made.
    arena : Arena, optional
        ``config.arena``'s walls when the caller has built them (a run builds them once).

    Returns
    -------
    Estimate
        ``X`` (N x 8) and ``P`` smoothed on the log's timebase, ``frame_yaw_rad`` the smoothed
        frame yaw offset; ``diagnostics`` are the forward pass's (see :func:`record_nodes`; empty
        without ``keep_diagnostics``), ``runtime_s`` the whole smoothing time (with ``on_filtered``,
        from the handover on), without numba's compiles (as the filter's run time).
    SmootherTiming
        Its split into forward recording and the compiled backward pass.
    """
    check_covariance(covariance)
    if chunk_nodes < 2:
        raise ValueError(f"chunk_nodes must be at least 2, got {chunk_nodes}")
    # Timed without numba's compiles (announced by the caller): a first run reports what later ones do.
    started = compiled_clock()
    rows_t = filter_times(log, config)
    if events is None:
        events = events_from_log(log, config, rows_t)
    P0 = start_covariance(log, config, x0, blind, arena=arena, heading_std_rad=heading_std_rad)
    est = Estimator(config, float(rows_t[0]), x0, P0, frame_yaw_offset_rad=frame_yaw_offset_rad, arena=arena)
    nodes = nodes_of(events, rows_t)
    taus = (config.process.velocity_damping_tau_s, config.process.accel_damping_tau_s)
    bounds = list(range(0, len(nodes), chunk_nodes)) + [len(nodes)]
    mode = COVARIANCE_MODES[covariance]
    filter_run = _FilterRun(events, rows_t, mode) if on_filtered is not None else None
    diag_rows = _DiagnosticRows() if keep_diagnostics or filter_run is not None else None
    forward = backward = 0.0

    t_fwd = compiled_clock()
    checkpoints = []
    records: dict[int, ChunkRecord] = {}
    for c in range(len(bounds) - 1):
        if len(bounds) == 2:  # one chunk: record it now, no second pass
            records[0] = _record_compiled(est, events, nodes, rows_t, 0, bounds[1], diag_rows, filter_run=filter_run)
        else:
            checkpoints.append(copy.deepcopy(est))
            _record_compiled(est, events, nodes, rows_t, bounds[c], bounds[c + 1], diag_rows, record=False,
                             filter_run=filter_run)
    forward += compiled_clock() - t_fwd
    diagnostics = diag_rows.as_dict() if diag_rows is not None else {}
    del diag_rows
    if on_filtered is not None:
        on_filtered(_filter_estimate(filter_run, log, config, rows_t, x0, frame_yaw_offset_rad, est, diagnostics,
                                     forward))
        del filter_run  # the filter's rows: let go before the smoothed ones are made
        started = compiled_clock()  # smoothing's own time from here: the forward pass was the filter's
        forward = 0.0
    if not keep_diagnostics:
        diagnostics = {}

    n_rows = rows_t.size
    X, P_out, frame = output_buffers(n_rows, mode)  # the filter's own output buffers
    P_flat = P_out.reshape(n_rows, -1) if mode > 0 else np.empty((0, 1))  # a view: one compiled signature
    model = est.model  # the filter's model, for the predictions rts_chunk computes again
    carry = None  # the next chunk's first node: (xs, Ps, dt, linked)
    for c in range(len(bounds) - 2, -1, -1):
        t_fwd = compiled_clock()
        if c in records:
            rec = records.pop(c)
        else:
            rec = _record_compiled(checkpoints[c], events, nodes, rows_t, bounds[c], bounds[c + 1], None)
        forward += compiled_clock() - t_fwd
        t_bwd = compiled_clock()
        carry = _smooth_chunk(rec, carry, X, frame, P_flat, mode, taus, model)
        backward += compiled_clock() - t_bwd
        del rec  # before the next chunk's is made (and the last before the outputs are written)
        if c < len(checkpoints):
            checkpoints[c] = None  # free it

    total = compiled_clock() - started
    result = estimate_of(log, config, rows_t, X, kept_covariance(P_out, mode), frame, diagnostics, total, x0,
                         frame_yaw_offset_rad)
    return result, SmootherTiming(forward, backward, total, len(bounds) - 1)


def _filter_estimate(filter_run: _FilterRun, log: SensorLog, config: EstimatorConfig, rows_t: np.ndarray,
                     x0: np.ndarray, frame_yaw_offset_rad: float, est: Estimator, diagnostics: dict[str, np.ndarray],
                     runtime_s: float) -> Estimate:
    """The filter's estimate for :func:`smooth`'s ``on_filtered``: the rows its forward pass wrote, with the
    diagnostics and relocalizations reported up to the end of the filter's run (see :class:`_FilterRun`)."""
    n = filter_run.n_diag
    if n < 0:
        raise AssertionError("the forward pass did not reach the end of the filter's run")
    return estimate_of(log, config, rows_t, filter_run.X, kept_covariance(filter_run.P, filter_run.mode),
                       filter_run.frame, {k: v[:n] for k, v in diagnostics.items()}, runtime_s, x0,
                       frame_yaw_offset_rad, est.relocalizations[:filter_run.n_relocalizations])


def _smooth_chunk(rec: ChunkRecord, carry: tuple | None, X: np.ndarray, frame: np.ndarray, P_flat: np.ndarray,
                  mode: int, taus: tuple[float, float], model: np.ndarray) -> tuple:
    """Smooth one recorded chunk (with the next chunk's first node ``carry``) by :func:`rts_chunk`, its rows
    written into ``X``, ``frame`` and ``P_flat`` (the covariance output as N x 64 or N x 8); return its own first node."""
    xf, Pf, dt, linked = rec.xf, rec.Pf, rec.dt, rec.linked
    if carry is None:  # the log's last node: smoothed = filtered; the spare slot stays unlinked
        xs_end, Ps_end = xf[-2], Pf[-2]
    else:
        xs_end, Ps_end, dt[-1], linked[-1] = carry
    xs0, Ps0 = np.empty(N_FILTER), np.empty((N_FILTER, N_FILTER))
    rts_chunk(xf, Pf, rec.tf, rec.t_node, dt, linked, xs_end, Ps_end, rec.rows, rec.row_node, rec.on_node,
              rec.t_row, rec.dt_row, X, frame, P_flat, mode, *taus, model, xs0, Ps0)
    return xs0, Ps0, float(dt[0]), bool(linked[0])


def localize_smoothed(log: SensorLog, config: EstimatorConfig, init: Start | str = "gt",
                      covariance: str = "full") -> tuple[Estimate, SmootherTiming]:
    """:func:`smooth` from the start :func:`~arenaloc.estimator.batch.localize` chooses.

    ``init`` is a :class:`~arenaloc.estimator.start.Start` (or its string form ``gt``, ``blind``,
    ``X,Y,YAW`` in degrees), checked against ``config.arena`` as ``localize`` checks it. To smooth
    beside a filter run without searching the start again, give its ``best_start(...).run_kwargs()`` to :func:`smooth`
    (as ``arenaloc run --smooth`` does).
    """
    start = as_start(init, config)
    est, timing = smooth(log, config, **best_start(log, config, start).run_kwargs(), covariance=covariance)
    return replace(est, init=start.label), timing
