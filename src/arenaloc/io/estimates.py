"""Estimate writers: MATLAB ``.mat`` (``X_Est``, ``P_Est``), CSV, and TUM trajectory files."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

import numpy as np

from ..estimator.batch import Estimate
from ..estimator.state import STATE_NAMES, X, Y, YAW
from ..log import SensorLog
from .atomic import write_atomic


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


def write_estimate_mat(est: Estimate, path: str | Path, compress: bool = False) -> Path:
    """``X_Est`` (N x 8), ``P_Est`` (8 x 8 x N, as MATLAB users index it) and ``t`` (N x 1).

    With a diagonal-only covariance the file has ``P_diag`` (N x 8) instead of ``P_Est``.
    ``compress`` zlib-compresses the variables (MATLAB and ``scipy.io.loadmat`` read either):
    smaller, but on a 1 h log it is most of the time the whole run takes, so it is off by default.
    """
    import scipy.io

    data = {"X_Est": est.X, "t": est.t_s[:, None], "state_names": np.array(STATE_NAMES, dtype=object),
            "frame_yaw_offset_rad": est.frame_yaw_offset_rad, "runtime_s": est.runtime_s, "init": est.init,
            "x0": est.x0, "log": est.log}
    if est.clock_s is not None:
        data["clock_s"] = est.clock_s[:, None]
    if est.frame_yaw_rad is not None:
        data["frame_yaw_rad"] = est.frame_yaw_rad[:, None]
    # Per-reading diagnostics, so that `arenaloc report` can rebuild every figure from the file.
    data["diagnostics"] = {k: np.asarray(v, dtype=float)[:, None] for k, v in est.diagnostics.items()}
    P_rows = None
    if est.P is not None and est.P.ndim == 3:
        P_rows = _symmetric_rows(est.P) if not compress else None
        if P_rows is None:
            data["P_Est"] = np.transpose(est.P, (1, 2, 0))
    elif est.P is not None:
        data["P_diag"] = est.P

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            scipy.io.savemat(fh, data, do_compression=compress)
            if P_rows is not None:
                _append_mat_double(fh, "P_Est", P_rows, (len(STATE_NAMES), len(STATE_NAMES), P_rows.shape[0]))

    return write_atomic(path, write)


#: MAT-file level 5 codes (MathWorks, "MAT-File Format", R2024a, ch. 1: data types and array classes).
_MI_INT8, _MI_INT32, _MI_UINT32, _MI_DOUBLE, _MI_MATRIX, _MX_DOUBLE_CLASS = 1, 5, 6, 9, 14, 6


def _symmetric_rows(P: np.ndarray) -> np.ndarray | None:
    """``P`` (N, 8, 8) when its bytes already are ``P_Est`` (8 x 8 x N) in MATLAB's column-major
    order: C-contiguous, native doubles, every block symmetric (the filter mirrors each one, so
    ``P[n, j, i]`` is ``P[n, i, j]`` bit for bit). None otherwise."""
    if not (P.flags.c_contiguous and P.dtype == np.float64 and P.dtype.isnative):
        return None
    step = 8192  # blocks at a time: the check needs no copy of a 1 h log's 360 MB
    for i in range(0, P.shape[0], step):
        block = P[i:i + step]
        if not np.array_equal(block, block.transpose(0, 2, 1)):
            return None
    return P


def _append_mat_double(fh, name: str, values: np.ndarray, shape: tuple[int, ...]) -> None:  # noqa: ANN001
    """Append a real double matrix variable ``name`` of ``shape`` to an uncompressed MAT v5 file
    open at its end, its data the C-contiguous buffer ``values`` (``shape``'s column-major order).

    ``scipy.io.savemat`` copies every array it writes (``tobytes``): for a 1 h log's ``P_Est``
    that is 360 MB more at the peak and a second pass over it. Element layout as MathWorks'
    "MAT-File Format" (ch. 1, miMATRIX): array flags, dimensions, name, real part, each a tagged
    sub-element padded to 8 bytes; ``scipy.io.loadmat`` and MATLAB read it as any other variable.
    """
    def element(mtype: int, payload: bytes) -> bytes:
        return np.array([mtype, len(payload)], "<u4").tobytes() + payload + b"\0" * (-len(payload) % 8)

    nbytes = values.nbytes
    head = (element(_MI_UINT32, np.array([_MX_DOUBLE_CLASS, 0], "<u4").tobytes())
            + element(_MI_INT32, np.array(shape, "<i4").tobytes())
            + element(_MI_INT8, name.encode("ascii"))
            + np.array([_MI_DOUBLE, nbytes], "<u4").tobytes())
    if len(head) + nbytes >= 2 ** 32:
        raise ValueError(f"{name} is {nbytes / 1e9:.3g} GB: too large for a MAT v5 file (4 GB per variable)")
    fh.write(np.array([_MI_MATRIX, len(head) + nbytes], "<u4").tobytes() + head)
    fh.write(memoryview(values).cast("B"))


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


def save_rows(fh: TextIO, rows: np.ndarray, fmt: str, delimiter: str, header: str | None = None) -> None:
    """Write ``rows`` as text to ``fh`` exactly as ``np.savetxt(fh, rows, fmt, delimiter, header=header,
    comments="")`` would, a few times faster.

    A column that is all ``+0.0`` (TUM's z, qx, qy) is formatted once, not once per row.
    """
    if header is not None:
        fh.write(header + "\n")
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    constant = np.all(rows == 0.0, axis=0) & ~np.any(np.signbit(rows), axis=0)
    line = delimiter.join((fmt % 0.0).replace("%", "%%") if c else fmt for c in constant) + "\n"
    varying = rows[:, ~constant]
    for i in range(0, len(rows), _ROWS_PER_BLOCK):
        block = varying[i:i + _ROWS_PER_BLOCK]
        fh.write((line * len(block)) % tuple(block.ravel().tolist()))


def _write_rows_atomic(path: str | Path, n: int, rows_of: Callable[[slice], np.ndarray], fmt: str, delimiter: str,
                       header: str | None = None) -> Path:
    """Write ``n`` rows as text (:func:`save_rows`), built a block at a time by ``rows_of(rows slice)``:
    a 1 h estimate's 17 columns are never all in memory at once as a second table."""
    def write(tmp: Path) -> None:
        with open(tmp, "w") as fh:
            if header is not None:
                fh.write(header + "\n")
            for i in range(0, n, _ROWS_PER_BLOCK):
                save_rows(fh, rows_of(slice(i, i + _ROWS_PER_BLOCK)), fmt, delimiter)

    return write_atomic(path, write)


def write_estimate_csv(est: Estimate, path: str | Path) -> Path:
    """One row per timebase row: time, the 8 states, and the standard deviation of each."""
    return _write_rows_atomic(path, est.t_s.size,
                              lambda s: estimate_csv_rows(est.t_s[s], est.X[s], None if est.P is None else est.P[s]),
                              "%.9g", ",", header=estimate_csv_header(est.P is not None))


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
    return tum_rows(*_groundtruth_plane(log))


def _groundtruth_plane(log: SensorLog) -> tuple[np.ndarray, np.ndarray]:
    """Row times and states (x, y, yaw set; the rest 0) of the ground truth's valid rows."""
    gt = log.ground_truth
    ok = gt.valid_position() & gt.valid_quaternion()
    states = np.zeros((int(ok.sum()), YAW + 1))
    states[:, X], states[:, Y], states[:, YAW] = gt.position_m[ok, 0], gt.position_m[ok, 1], gt.yaw_rad()[ok]
    return log.t_s[ok], states


def write_groundtruth_tum(log: SensorLog, path: str | Path) -> Path | None:
    """Write :func:`groundtruth_tum_rows` as a TUM file (``<log>_groundtruth.tum``); None when the log has no ground truth."""
    if log.ground_truth is None:
        return None
    t_s, states = _groundtruth_plane(log)
    return _write_rows_atomic(path, t_s.size, lambda s: tum_rows(t_s[s], states[s]), "%.9f", " ")


def estimate_csv_header(with_std: bool) -> str:
    """Header line of the estimate CSV."""
    return ",".join(["time_s", *STATE_NAMES] + ([f"std_{n}" for n in STATE_NAMES] if with_std else []))


def estimate_csv_rows(t_s: np.ndarray, states: np.ndarray, P: np.ndarray | None) -> np.ndarray:
    """Estimate CSV rows: time, the 8 states, and (with ``P``) the standard deviation of each."""
    cols = [t_s[:, None], states]
    if P is not None:
        var = np.einsum("nii->ni", P) if P.ndim == 3 else P
        cols.append(np.sqrt(np.maximum(var, 0.0)))
    return np.hstack(cols)


def write_tum(est: Estimate, path: str | Path) -> Path:
    """TUM trajectory: ``timestamp tx ty tz qx qy qz qw`` per row (z = 0, rotation about z)."""
    return _write_rows_atomic(path, est.t_s.size, lambda s: tum_rows(est.t_s[s], est.X[s]), "%.9f", " ")
