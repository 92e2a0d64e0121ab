"""Estimate writers: MATLAB ``.mat`` (``X_Est``, ``P_Est``), CSV, and TUM trajectory files.

Each is an :class:`~arenaloc.io.own.OutputKind` (:data:`ESTIMATE_CSV`, :data:`TUM_TRAJECTORY`,
:data:`ESTIMATE_MAT`): an earlier one is replaced, someone else's file under its name is not.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from ..estimator.state import STATE_NAMES, X, Y, YAW
from ..log import SensorLog
from .atomic import write_atomic
from .own import OutputKind, first_line, mat_variables

if TYPE_CHECKING:  # the writers and checks run without the compiled filter (live --record checks them first)
    from ..estimator.batch import Estimate


def check_distinct_outputs(logs: Sequence[str | Path], write_estimates: bool = True,
                           write_report: bool = False) -> None:
    """Refuse logs whose outputs would overwrite each other, before any of them runs.

    A log's outputs are named by its file stem (``<stem>_estimated.mat/.csv/.tum``, the report's
    ``<stem>.html``), so ``a/task.mat`` and ``b/task.mat``, or ``x.csv`` and ``x.mat``, would
    write the same files, the second silently replacing the first. That is an error naming both
    logs (rename one, or run them into different ``-o`` folders); the same file given twice is
    one log given twice and is an error too.
    """
    from ..errors import ArenalocError

    if not (write_estimates or write_report):
        return
    by_stem: dict[str, list[str]] = {}
    for p in logs:
        by_stem.setdefault(Path(p).stem, []).append(str(p))
    clashes = {stem: ps for stem, ps in by_stem.items() if len(ps) > 1}
    if clashes:
        stem, ps = next(iter(clashes.items()))
        what = f"{stem}_estimated.mat/.csv/.tum" if write_estimates else f"{stem}.html"
        raise ArenalocError(f"{' and '.join(ps)}: these logs would all write {what}; give them distinct file names"
                            " (outputs are named by the log's file name) or run them into different -o folders")


def estimate_csv_header(with_std: bool) -> str:
    """Header line of the estimate CSV (also the mark :data:`ESTIMATE_CSV` recognises it by)."""
    return ",".join(["time_s", *STATE_NAMES] + ([f"std_{n}" for n in STATE_NAMES] if with_std else []))


#: An estimate CSV (``run``'s ``<log>_estimated.csv`` / ``_smoothed.csv``, ``live --record``'s
#: ``estimates.csv``), recognised by its header line.
ESTIMATE_CSV = OutputKind("estimate CSV", lambda path: first_line(path) in (estimate_csv_header(True),
                                                                            estimate_csv_header(False)))

#: The comment line a TUM file arenaloc writes begins with (TUM readers, evo's among them, skip ``#`` lines).
TUM_HEADER = "# arenaloc TUM trajectory: timestamp tx ty tz qx qy qz qw"
#: A row as arenaloc wrote TUM files before they had :data:`TUM_HEADER`: ``%.9f`` numbers, z, qx, qy zero.
_OLD_TUM_ROW = re.compile(r"(-?\d+\.\d{9} ){3}(0\.000000000 ){3}-?\d+\.\d{9} -?\d+\.\d{9}")


def _is_own_tum(path: Path) -> bool:
    line = first_line(path)
    return line == TUM_HEADER or _OLD_TUM_ROW.fullmatch(line) is not None


#: A TUM trajectory (``<log>_estimated.tum``, ``_smoothed.tum``, ``_groundtruth.tum``).
TUM_TRAJECTORY = OutputKind("TUM trajectory", _is_own_tum)

#: Variables only an arenaloc estimate MAT file has all of (every version of it has had them).
_ESTIMATE_MAT_VARIABLES = frozenset({"X_Est", "t", "state_names", "frame_yaw_offset_rad"})
#: An estimate MAT file (``<log>_estimated.mat``, ``_smoothed.mat``), recognised by its variables.
ESTIMATE_MAT = OutputKind("estimate MAT file",
                          lambda path: _ESTIMATE_MAT_VARIABLES <= set(mat_variables(path) or ()))


def write_estimate_mat(est: Estimate, path: str | Path, compress: bool = False) -> Path:
    """``X_Est`` (N x 8), ``P_Est`` (8 x 8 x N, as MATLAB users index it) and ``t`` (N x 1).

    With a diagonal-only covariance the file has ``P_diag`` (N x 8) instead of ``P_Est``.
    ``compress`` zlib-compresses the variables (MATLAB and ``scipy.io.loadmat`` read either):
    smaller, but on a 1 h log it is most of the time the whole run takes, so it is off by default.
    """
    import scipy.io

    data = {"t": est.t_s[:, None], "state_names": np.array(STATE_NAMES, dtype=object),
            "frame_yaw_offset_rad": est.frame_yaw_offset_rad, "runtime_s": est.runtime_s, "init": est.init,
            "x0": est.x0, "log": est.log}
    if est.clock_s is not None:
        data["clock_s"] = est.clock_s[:, None]
    if est.frame_yaw_rad is not None:
        data["frame_yaw_rad"] = est.frame_yaw_rad[:, None]
    # Per-reading diagnostics, so that `arenaloc report` can rebuild every figure from the file (a
    # smoothed estimate has none of its own: they are its forward filter's, in the filter's file).
    if est.diagnostics:
        data["diagnostics"] = {k: np.asarray(v, dtype=float)[:, None] for k, v in est.diagnostics.items()}
    if est.P is not None and est.P.ndim == 2:
        data["P_diag"] = est.P
    data["X_Est"] = est.X
    if est.P is not None and est.P.ndim == 3:
        data["P_Est"] = np.transpose(est.P, (1, 2, 0))
    return write_atomic(path, lambda tmp: scipy.io.savemat(tmp, data, do_compression=compress), ESTIMATE_MAT)


def read_estimate_mat(path: str | Path) -> Estimate:
    """Read back a ``<log>_estimated.mat`` written by :func:`write_estimate_mat`."""
    import scipy.io

    from ..errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    try:
        m = scipy.io.loadmat(path, squeeze_me=False)
    except Exception as exc:  # noqa: BLE001 - scipy raises many types for damaged files
        raise InputError(path, f"not a readable MAT file: {exc}") from None
    if "X_Est" not in m or "t" not in m:
        raise InputError(path, "not an arenaloc estimate file (no X_Est / t)")
    X = _real(path, m, "X_Est")
    t_s = _real(path, m, "t").reshape(-1)
    n = t_s.size
    if X.shape != (n, len(STATE_NAMES)):
        raise InputError(path, f"X_Est is {' x '.join(map(str, X.shape))}, expected {n} x {len(STATE_NAMES)} (one row per t)")
    P = None
    if "P_Est" in m:
        P_Est = _real(path, m, "P_Est")
        if P_Est.shape != (len(STATE_NAMES), len(STATE_NAMES), n):
            raise InputError(path, f"P_Est is {' x '.join(map(str, P_Est.shape))}, expected 8 x 8 x {n}")
        P = np.transpose(P_Est, (2, 0, 1))
    elif "P_diag" in m:
        P = _real(path, m, "P_diag")
        if P.shape != (n, len(STATE_NAMES)):
            raise InputError(path, f"P_diag is {' x '.join(map(str, P.shape))}, expected {n} x 8")
    diag = {}
    if "diagnostics" in m:
        d = m["diagnostics"]
        names = d.dtype.names if isinstance(d, np.ndarray) else None
        missing = sorted(set(DIAGNOSTIC_FIELDS) - set(names or ()))
        if d.size != 1 or missing:
            raise InputError(path, "diagnostics is not the struct arenaloc writes"
                                   + (f" (no {', '.join(missing)})" if names else ""))
        d = d.reshape(-1)[0]
        sizes = set()
        for k in DIAGNOSTIC_FIELDS:
            v = np.asarray(d[k]).reshape(-1)
            if v.dtype.kind not in "fiub":
                raise InputError(path, f"diagnostics.{k} holds {v.dtype} values, expected numbers")
            v = v.astype(float)
            sizes.add(v.size)
            diag[k] = v.astype(np.int64) if k in ("kind", "sensor", "reason") else v
        if len(sizes) > 1:
            raise InputError(path, "diagnostics fields have different lengths")

    def scalar(key: str, default: float) -> float:
        return float(np.asarray(m[key]).reshape(-1)[0]) if key in m else default

    def text(key: str, default: str) -> str:
        return str(np.asarray(m[key]).reshape(-1)[0]) if key in m and np.asarray(m[key]).size else default

    from ..estimator.batch import Estimate

    return Estimate(
        log=text("log", path.stem.removesuffix("_estimated")), t_s=t_s,
        X=X, P=P, diagnostics=diag, runtime_s=scalar("runtime_s", float("nan")),
        x0=np.asarray(m.get("x0", np.zeros(3)), dtype=float).reshape(-1),
        frame_yaw_offset_rad=scalar("frame_yaw_offset_rad", 0.0),
        frame_yaw_rad=np.asarray(m["frame_yaw_rad"], dtype=float).reshape(-1) if "frame_yaw_rad" in m else None,
        init=text("init", "pose"),
        clock_s=np.asarray(m["clock_s"], dtype=float).reshape(-1) if "clock_s" in m else None,
    )


#: The per-reading diagnostic fields an estimate file keeps (see ``diagnostics_dict``).
DIAGNOSTIC_FIELDS = ("t_s", "kind", "sensor", "z", "h", "S", "reason")


def _real(path: Path, m: dict, key: str) -> np.ndarray:
    """Variable ``key`` of a loaded MAT file as a float array, or an error naming the file."""
    from ..errors import InputError

    v = m[key]
    if not isinstance(v, np.ndarray) or v.dtype.kind not in "fiub":
        raise InputError(path, f"{key} holds {getattr(v, 'dtype', type(v).__name__)} values, expected real numbers")
    return v.astype(float)


#: Rows formatted per block: one ``%`` over a block of rows instead of one per row as ``np.savetxt``
#: does, in blocks so that a 1 h log's text is never in memory at once.
_ROWS_PER_BLOCK = 32768


#: Tables of at least this many numbers are formatted compiled (:mod:`arenaloc.io.textrows`);
#: below it Python's ``%`` is as quick as loading the compiled formatter from numba's cache.
_COMPILED_FORMAT_NUMBERS = 200_000


def save_rows(fh: TextIO, rows: np.ndarray, fmt: str, delimiter: str, header: str | None = None) -> None:
    """Write ``rows`` as text to ``fh`` exactly as ``np.savetxt(fh, rows, fmt, delimiter, header=header,
    comments="")`` would, without formatting each number in Python (:mod:`arenaloc.io.textrows`).

    A long table is formatted compiled (:func:`arenaloc.io.textrows.format_rows`, the same bytes);
    otherwise a block of rows at a time by one ``%``, a column that is all ``+0.0`` (TUM's z, qx,
    qy) formatted once, not once per row.
    """
    if header is not None:
        fh.write(header + "\n")
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    if rows.size >= _COMPILED_FORMAT_NUMBERS:
        from .textrows import format_rows

        # ASCII bytes, straight to a file's buffer (no text encoding step) where it has one.
        binary = getattr(fh, "buffer", None)
        for i in range(0, len(rows), _ROWS_PER_BLOCK):
            text = format_rows(rows[i:i + _ROWS_PER_BLOCK], fmt, delimiter)
            if text is None:
                break
            if binary is not None:
                fh.flush()
                binary.write(text)
            else:
                fh.write(text.decode("ascii"))
        else:
            return
        rows = rows[i:]
    constant = np.all(rows == 0.0, axis=0) & ~np.any(np.signbit(rows), axis=0)
    line = delimiter.join((fmt % 0.0).replace("%", "%%") if c else fmt for c in constant) + "\n"
    varying = rows[:, ~constant]
    for i in range(0, len(rows), _ROWS_PER_BLOCK):
        block = varying[i:i + _ROWS_PER_BLOCK]
        fh.write((line * len(block)) % tuple(block.ravel().tolist()))


def _write_rows_atomic(path: str | Path, n_rows: int, rows_of: Callable[[int, int], np.ndarray], fmt: str,
                       delimiter: str, header: str, kind: OutputKind) -> Path:
    """Write ``header`` and rows ``0 .. n_rows - 1`` as :func:`save_rows` does, forming them ``rows_of(a, b)``
    a block at a time (the same text: a column constant in a block is formatted once there), so that a
    1 h log's row table is never in memory at once; the file is one of ``kind``."""
    def write(tmp: Path) -> None:
        with open(tmp, "w") as fh:
            fh.write(header + "\n")
            for a in range(0, n_rows, _ROWS_PER_BLOCK):
                save_rows(fh, rows_of(a, min(a + _ROWS_PER_BLOCK, n_rows)), fmt, delimiter)

    return write_atomic(path, write, kind)


def write_estimate_csv(est: Estimate, path: str | Path) -> Path:
    """One row per timebase row: time, the 8 states, and the standard deviation of each."""
    P = est.P
    return _write_rows_atomic(path, est.t_s.size,
                              lambda a, b: estimate_csv_rows(est.t_s[a:b], est.X[a:b], P[a:b] if P is not None else None),
                              "%.9g", ",", estimate_csv_header(P is not None), ESTIMATE_CSV)


def tum_rows(t_s: np.ndarray, states: np.ndarray) -> np.ndarray:
    """TUM trajectory rows ``timestamp tx ty tz qx qy qz qw`` (z = 0, rotation about z)."""
    half = 0.5 * states[:, YAW]
    n = t_s.size
    zero = np.zeros(n)
    return np.column_stack([t_s, states[:, X], states[:, Y], zero, zero, zero, np.sin(half), np.cos(half)])


def groundtruth_tum_rows(log: SensorLog) -> np.ndarray:
    """TUM rows of a log's ground truth where position and quaternion are valid, in the estimate's plane.

    Projected as the estimate is (z = 0, rotation about z by the ground-truth yaw), on the log's
    row time, so ``evo_ape tum <log>_groundtruth.tum <log>_estimated.tum`` compares like with like.
    """
    if log.ground_truth is None:
        return np.zeros((0, 8))
    return _groundtruth_tum_block(log, _groundtruth_tum_row_index(log))


def _groundtruth_tum_row_index(log: SensorLog) -> np.ndarray:
    """The log rows :func:`groundtruth_tum_rows` has a row for."""
    gt = log.ground_truth
    return np.flatnonzero(gt.valid_position() & gt.valid_quaternion())


def _groundtruth_tum_block(log: SensorLog, rows: np.ndarray) -> np.ndarray:
    """:func:`groundtruth_tum_rows` of the log rows ``rows`` (each row its own: any block of them gives its rows)."""
    gt = log.ground_truth
    states = np.zeros((rows.size, YAW + 1))
    states[:, X], states[:, Y], states[:, YAW] = gt.position_m[rows, 0], gt.position_m[rows, 1], gt.yaw_rad()[rows]
    return tum_rows(log.t_s[rows], states)


def write_groundtruth_tum(log: SensorLog, path: str | Path) -> Path | None:
    """Write :func:`groundtruth_tum_rows` as a TUM file (``<log>_groundtruth.tum``); None when the log has no ground truth."""
    if log.ground_truth is None:
        return None
    # A block of rows at a time, not a long log's whole table (and its temporaries) at once.
    rows = _groundtruth_tum_row_index(log)
    return _write_rows_atomic(path, rows.size, lambda a, b: _groundtruth_tum_block(log, rows[a:b]), "%.9f", " ",
                              TUM_HEADER, TUM_TRAJECTORY)


def estimate_csv_rows(t_s: np.ndarray, states: np.ndarray, P: np.ndarray | None) -> np.ndarray:
    """Estimate CSV rows: time, the 8 states, and (with ``P``) the standard deviation of each."""
    cols = [t_s[:, None], states]
    if P is not None:
        var = np.einsum("nii->ni", P) if P.ndim == 3 else P
        cols.append(np.sqrt(np.maximum(var, 0.0)))
    return np.hstack(cols)


def write_tum(est: Estimate, path: str | Path) -> Path:
    """TUM trajectory: :data:`TUM_HEADER`, then ``timestamp tx ty tz qx qy qz qw`` per row (z = 0, rotation about z)."""
    return _write_rows_atomic(path, est.t_s.size, lambda a, b: tum_rows(est.t_s[a:b], est.X[a:b]), "%.9f", " ",
                              TUM_HEADER, TUM_TRAJECTORY)
