"""Reader for MATLAB/Simulink logs.

Two layouts are accepted, both holding a variable ``out``:

* a ``Simulink.SimulationOutput`` object (what ``sim`` returns and the real logs hold), whose
  ``Data`` has one "structure with time" per signal; ``scipy.io.loadmat`` cannot decode it, the
  ``mat-io`` package can;
* a plain struct with the same field names (what ``save`` of extracted signals gives), each field
  either a structure with time (``time`` and ``signals.values``) or a bare matrix, in which case
  the struct's ``tout`` (or ``time``) field gives the row times.

Signals resampled to a common timebase with zero-order hold are turned back into reading events
by change detection (:func:`arenaloc.log.reading_mask`; ToF: a change of the distance).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..config import UNIT_SCALE, EstimatorConfig
from ..errors import InputError
from ..log import STREAM_COLUMNS, TOF_COLUMNS, GroundTruth, SensorLog, Stream, is_rangefinder
from .own import OutputKind, log_mark

#: Simulink signal name -> canonical stream name.
SIMULINK_SIGNALS: dict[str, str] = {
    "Sensor_ACCEL": "accel",
    "Sensor_GYRO": "gyro",
    "Sensor_MAG": "mag",
    "Sensor_LP_ACCEL": "lp_accel",
    "Sensor_Temp": "temp",
    "Sensor_ToF1": "tof1",
    "Sensor_ToF2": "tof2",
    "Sensor_ToF3": "tof3",
}

#: Streams a log must have for the estimator to run.
REQUIRED_STREAMS: tuple[str, ...] = ("gyro",)


#: A MAT file may decompress to this many times its size, beyond MAX_DECOMPRESSED_FLOOR_BYTES (logs: ~7x).
MAX_DECOMPRESSION_RATIO = 100.0
MAX_DECOMPRESSED_FLOOR_BYTES = 256 * 2**20


#: MAT v5 data type of a zlib-compressed element (miCOMPRESSED).
_MI_COMPRESSED = 15


def _mat_endian(fh: BinaryIO) -> str | None:
    """The byte order of an open MAT v5/v7 file from its 128-byte header (``<`` or ``>``), the file
    then at its first element; None when it is not one."""
    head = fh.read(128)
    if len(head) < 128 or head[126:128] not in (b"IM", b"MI"):
        return None
    return "<" if head[126:128] == b"IM" else ">"


def _count_mat_bytes(path: Path, count: Callable[[BinaryIO, str, int, int, float], int],
                     limit: float = math.inf) -> int | None:
    """The sum of ``count(file, endian, type, size, budget)`` over the top-level data elements of a
    MAT v5/v7 file, the file at each element's data (the next is read from where the element ends,
    wherever ``count`` left the file); ``budget`` is what is left of ``limit``, and the walk stops
    once the sum passes it. None for a file that is not v5 or is damaged (the reader says so)."""
    import struct
    import zlib

    try:
        with path.open("rb") as fh:
            endian = _mat_endian(fh)
            if endian is None:
                return None
            total = 0
            while len(tag := fh.read(8)) == 8:
                kind, size = struct.unpack(endian + "II", tag)
                if kind & 0xFFFF0000:  # a small element packs its data into the tag
                    continue
                start = fh.tell()
                total += count(fh, endian, kind, size, limit - total)
                if total > limit:
                    return total
                # A compressed element is not padded to 8 bytes; the others are.
                fh.seek(start + size + (0 if kind == _MI_COMPRESSED else (-size) % 8))
            return total
    except (OSError, struct.error, zlib.error):
        return None


def _declared_size(fh: BinaryIO, endian: str, kind: int, size: int, budget: float) -> int:
    """An element's size as declared: a compressed one's from the header its first 8 inflated bytes are."""
    import struct
    import zlib

    if kind != _MI_COMPRESSED:
        return size
    inner = zlib.decompressobj().decompress(fh.read(min(size, 4096)), 8)
    return struct.unpack(endian + "II", inner)[1] + 8 if len(inner) == 8 else 0


def _inflated_size(fh: BinaryIO, endian: str, kind: int, size: int, budget: float) -> int:
    """An element's size once inflated, a megabyte at a time, nothing kept, given up past ``budget``."""
    import zlib

    if kind != _MI_COMPRESSED:
        return size
    step, total = 1 << 20, 0
    inflate, left = zlib.decompressobj(), size
    while left > 0 and not inflate.eof:
        chunk = fh.read(min(left, step))
        if not chunk:
            break
        left -= len(chunk)
        while chunk and not inflate.eof:
            total += len(inflate.decompress(chunk, step))
            if total > budget:
                return total
            chunk = inflate.unconsumed_tail
    return total


def declared_mat_bytes(path: Path) -> int | None:
    """Bytes the variables of a MAT v5/v7 file decompress to, as their headers declare (None: not v5).

    Each compressed variable starts with its own (type, size) header: inflating those first 8
    bytes tells its size without inflating the rest, so a small file declaring a huge field is
    refused before it is loaded (loading it would take gigabytes of RAM); this reads a few KB.
    """
    return _count_mat_bytes(path, _declared_size)


def inflated_mat_bytes(path: Path, limit: int) -> int | None:
    """Bytes the compressed variables of a MAT v5/v7 file really inflate to, counted by inflating
    them a megabyte at a time without keeping any, and given up as soon as they pass ``limit``
    (then a number above it); None for a file that is not v5 or is damaged (the reader says so).

    The declared sizes (:func:`declared_mat_bytes`) can understate: a variable whose own header
    says a few bytes may inflate to gigabytes (4.56 GB peak and 54 s before an error, loaded).
    """
    return _count_mat_bytes(path, _inflated_size, limit)


def _load_mat(path: Path) -> dict[str, Any]:
    import matio  # heavy (h5py, scipy.sparse, pandas): imported only when a MAT file is read

    declared = declared_mat_bytes(path)
    size = path.stat().st_size
    limit = int(max(MAX_DECOMPRESSED_FLOOR_BYTES, MAX_DECOMPRESSION_RATIO * size))
    if declared is not None and declared > limit:
        raise InputError(path, f"would decompress to {declared / 1e9:.3g} GB from {size / 1e6:.3g} MB "
                               f"({declared / max(size, 1):.0f}x; logs compress about 7x): refused as damaged or "
                               "a compression bomb")
    # What the headers declare is checked against what the data inflate to (as much work as the
    # load's own decompression: 10-54 ms on the real logs, measured on a busy machine).
    inflated = inflated_mat_bytes(path, limit)
    if inflated is not None and inflated > limit:
        raise InputError(path, f"decompresses to more than {limit / 1e9:.3g} GB from {size / 1e6:.3g} MB, though "
                               f"its headers declare {(declared or 0) / 1e6:.3g} MB: refused as damaged or a "
                               "compression bomb")

    try:
        return matio.load_from_mat(str(path))
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory, not a MAT file") from None
    except Exception as exc:  # mat-io raises many types for damaged files
        size = path.stat().st_size if path.exists() else 0
        if size == 0:
            raise InputError(path, "file is empty") from None
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(path, f"not a readable MAT file (truncated or damaged?): {detail}") from None


def _out_struct(path: Path, content: dict[str, Any]) -> np.ndarray:
    if "out" not in content:
        names = ", ".join(sorted(k for k in content if not k.startswith("__"))) or "none"
        raise InputError(path, f"no variable 'out' in the MAT file (variables: {names})")
    out = content["out"]
    if type(out).__name__ == "MatlabOpaque":
        classname = getattr(out, "classname", "?")
        props = getattr(out, "properties", None) or {}
        if "Data" not in props:
            raise InputError(path, f"'out' is a {classname} object without signal data")
        out = props["Data"]
    if not isinstance(out, np.ndarray) or out.dtype.names is None:
        raise InputError(path, f"'out' is not a struct of signals (got {type(out).__name__})")
    return out


def _field(struct: np.ndarray, name: str) -> Any:
    value = struct[name]
    while isinstance(value, np.ndarray) and value.dtype == object and value.size == 1:
        value = value.reshape(-1)[0]
    if isinstance(value, np.ndarray) and value.dtype.names is not None and value.size == 1:
        value = value.reshape(-1)[0:1].reshape(1, 1)
    return value


def _kind(value: Any) -> str:
    """What a MAT field holds, in MATLAB's words, for an error message."""
    if hasattr(value, "tocsr") or type(value).__module__.startswith("scipy.sparse"):
        return "a sparse matrix"
    if isinstance(value, str) or (isinstance(value, np.ndarray) and value.dtype.kind in "US"):
        return "text"
    if isinstance(value, np.ndarray) and value.dtype.names is not None:
        return "a struct"
    if isinstance(value, np.ndarray) and value.dtype == object:
        return "a cell array"
    if isinstance(value, np.ndarray) and value.dtype.kind == "c":
        return "complex numbers"
    if isinstance(value, np.ndarray):
        return f"{value.dtype} values"
    return f"a {type(value).__name__}"


def _numbers(path: Path, signal: str, what: str, value: Any) -> np.ndarray:
    """``value`` as a float array, or an :class:`InputError` saying what the field holds instead."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "fiub":
        return value.astype(float)
    raise InputError(path, f"signal {signal}: {what} holds {_kind(value)}, expected real numbers")


def _as_rows(path: Path, signal: str, values: np.ndarray, n: int) -> np.ndarray:
    """Signal values as (n, k), whatever layout Simulink chose (1xkxN, Nxk, kxN, N)."""
    v = _numbers(path, signal, "signals.values", values)
    if v.ndim == 3 and v.shape[-1] == n:
        v = v.reshape(-1, n).T
    elif v.ndim == 1 and v.shape[0] == n:
        v = v[:, None]
    elif v.ndim == 2 and v.shape[0] == n:
        pass
    elif v.ndim == 2 and v.shape[1] == n:
        v = v.T
    else:
        raise InputError(path, f"signal {signal} has shape {v.shape}, which does not match its {n} time rows")
    return v


def _signal(path: Path, out: np.ndarray, name: str, tout: np.ndarray | None,
            allow_empty: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Times and (N, k) values of one signal (an error if it has no rows, unless ``allow_empty``)."""
    s = _field(out, name)
    if isinstance(s, np.ndarray) and s.dtype.names is not None:
        if "time" not in s.dtype.names or "signals" not in s.dtype.names:
            raise InputError(path, f"signal {name} is a struct without 'time' and 'signals' fields")
        t = _numbers(path, name, "time", _field(s, "time")).reshape(-1)
        sig = _field(s, "signals")
        if not (isinstance(sig, np.ndarray) and sig.dtype.names and "values" in sig.dtype.names):
            raise InputError(path, f"signal {name} has no signals.values")
        values = _field(sig, "values")
    else:
        if tout is None:
            raise InputError(path, f"signal {name} is a bare matrix but 'out' has no 'tout' or 'time' field")
        t = tout
        values = s
    if t.size == 0:
        if allow_empty:
            return t, np.zeros((0, 0))
        raise InputError(path, f"signal {name} is empty")
    if not np.all(np.isfinite(t)):
        raise InputError(path, f"signal {name}: {int(np.sum(~np.isfinite(t)))} non-finite times")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        k = int(back[0]) + 1
        raise InputError(path, f"signal {name}: time runs backwards at row {k} ({t[k - 1]:.6g} s -> {t[k]:.6g} s)")
    return t, _as_rows(path, name, values, t.shape[0])


def read_simulink_mat(path: str | Path, config: EstimatorConfig | None = None) -> SensorLog:
    """Read a Simulink log (SimulationOutput object or plain struct) into a :class:`SensorLog`.

    Parameters
    ----------
    path : str or Path
        A MAT file (version 5/7, or 7.3) holding a variable ``out``.
    config : EstimatorConfig, optional
        ``config.input.mat_signals`` maps further signal names to streams (any rangefinder name
        included) and ``config.input.streams.<stream>.unit`` gives a signal's unit; default: the
        names of :data:`SIMULINK_SIGNALS`, in the log's units.

    Raises
    ------
    InputError
        When the file is missing, not a MAT file, damaged, or lacks the required signals. The
        message names the file and the problem.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a directory, not a MAT file")
    if not path.exists():
        raise InputError(path, "no such file")
    out = _out_struct(path, _load_mat(path))
    names = set(out.dtype.names)
    tout = None
    for tname in ("tout", "time"):
        if tname in names and name_is_plain(_field(out, tname)):
            tout = np.asarray(_field(out, tname), dtype=float).reshape(-1)
            break

    streams: dict[str, Stream] = {}
    timebases: list[np.ndarray] = []
    signals = dict(SIMULINK_SIGNALS)
    signals.update(config.input.mat_signals if config is not None else {})
    for sim_name, stream_name in signals.items():
        if sim_name not in names:
            continue
        canonical = STREAM_COLUMNS.get(stream_name, TOF_COLUMNS)
        rangefinder = is_rangefinder(stream_name, len(canonical))
        t, values = _signal(path, out, sim_name, tout, allow_empty=rangefinder)
        if t.size == 0:
            continue  # a ToF sensor that recorded nothing is as if absent (check_log warns)
        expected = len(canonical)
        if values.shape[1] != expected:
            raise InputError(
                path, f"signal {sim_name} has {values.shape[1]} columns, expected {expected}"
            )
        mapping = config.input.streams.get(stream_name) if config is not None else None
        if mapping is not None and mapping.unit:
            values = np.array(values, dtype=float)
            values[:, :1 if rangefinder else None] *= UNIT_SCALE[mapping.unit]
        streams[stream_name] = _stream_from_hold(stream_name, t, values)
        timebases.append(t)

    clock = None
    meta_clock = None
    if "Sensor_Time" in names:
        t_clock, counter = _signal(path, out, "Sensor_Time", tout, allow_empty=True)
        if t_clock.size == 0:
            meta_clock = "Sensor_Time is empty: running on the logger's row clock, which falls behind physical time"
        elif counter.shape[1] == 1 and t_clock.shape == streams_time(streams, t_clock).shape:
            from ..validation import counter_in_seconds

            counter_s, meta_clock = counter_in_seconds(t_clock, counter[:, 0], "Sensor_Time")
            if counter_s is not None:  # None: refused, meta_clock says why
                packets, clock = sample_clock(t_clock, counter_s)
            if counter_s is not None and clock is None:
                meta_clock = ("Sensor_Time is unusable (fewer than 10 packets, or it runs backwards): "
                              "running on the logger's row clock, which falls behind physical time")
            elif clock is not None:
                # A new IMU packet is a row where the board's counter moves: this also catches
                # readings that repeat the previous values, which change detection would drop.
                # Non-finite packets stay readings, as without the counter: the filter rejects
                # them and check_log counts them.
                for name in ("accel", "gyro"):
                    if name in streams and np.array_equal(streams[name].t_s, t_clock):
                        s = streams[name]
                        mask = packets & ~_leading_zero_rows(s.values)
                        streams[name] = Stream(name, s.t_s, s.values, mask)
        else:
            meta_clock = (f"Sensor_Time has {counter.shape[1]} column(s) and {t_clock.size} rows, not one column "
                          "on the IMU's timebase: running on the logger's row clock")

    missing = [s for s in REQUIRED_STREAMS if s not in streams]
    if missing:
        present = ", ".join(sorted(names)) or "none"
        raise InputError(
            path,
            "missing signal " + ", ".join(k for k, v in SIMULINK_SIGNALS.items() if v in missing)
            + f" (fields present: {present})",
        )

    ground_truth = None
    meta_truth = None
    if "GT_position" in names and "GT_rotation" in names:
        tp, pos = _signal(path, out, "GT_position", tout, allow_empty=True)
        tq, quat = _signal(path, out, "GT_rotation", tout, allow_empty=True)
    if "GT_position" in names and "GT_rotation" in names and (tp.size == 0 or tq.size == 0):
        # As if the log had none: fatal for --init gt only, which says so.
        meta_truth = ("ground truth is empty (" + " and ".join(n for n, t in (("GT_position", tp), ("GT_rotation", tq))
                                                               if t.size == 0) + "): no accuracy figures")
    elif "GT_position" in names and "GT_rotation" in names:
        if pos.shape[1] != 3 or quat.shape[1] != 4:
            raise InputError(path, f"ground truth has {pos.shape[1]} position and {quat.shape[1]} rotation columns, expected 3 and 4")
        if tp.shape != tq.shape or not np.array_equal(tp, tq):
            raise InputError(path, "GT_position and GT_rotation have different time vectors")
        ground_truth = GroundTruth(tp, pos, quat)
        timebases.append(tp)

    base = _common_timebase(timebases)
    meta = {"format": "simulink-mat"}
    if meta_clock is not None:
        meta["clock"] = meta_clock
    if meta_truth is not None:
        meta["ground_truth"] = meta_truth
    if not all(t.shape == base.shape and np.array_equal(t, base) for t in timebases):
        meta["timebase"] = "signals have different time vectors; the log's timebase is their union"
    if ground_truth is not None and not np.array_equal(ground_truth.t_s, base):
        ground_truth = _resample_truth(ground_truth, base)
    if clock is not None and clock.shape != base.shape:
        meta["clock"] = "Sensor_Time is not on the log's timebase: running on the logger's row clock"
        clock = None
    return SensorLog(name=path.stem, t_s=base, streams=streams, ground_truth=ground_truth, source=path,
                     meta=meta, clock_s=clock)


def streams_time(streams: dict[str, Stream], default: np.ndarray) -> np.ndarray:
    """The time vector the streams share (``default`` when there are none)."""
    return next(iter(streams.values())).t_s if streams else default


def sample_clock(t_s: np.ndarray, counter_s: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Packet rows and the physical time of every row, from a zero-order-held sample counter.

    ``counter_s`` is the board's sample time (``Sensor_Time``: a float32 copy of ``k / rate``).
    A row where it changes brings a new packet. Steps are rounded to whole sample periods, since
    float32 cannot hold ``k / rate`` exactly; the period is the mean one-sample step, refined as
    the counter's whole span over its whole number of samples.
    Rows between packets get the last packet's time plus the row time elapsed since it, never
    reaching the next packet's time. Returns ``(packet_rows, clock_s)``; the clock is None when
    the counter is unusable (fewer than 10 packets, or running backwards).
    """
    counter = np.asarray(counter_s, dtype=float)
    finite = np.isfinite(counter)
    packets = np.zeros(counter.size, dtype=bool)
    idx = np.flatnonzero(finite)
    if idx.size < 10:
        return packets, None
    change = np.ones(idx.size, dtype=bool)
    change[1:] = counter[idx[1:]] != counter[idx[:-1]]
    rows = idx[change]
    steps = np.diff(counter[rows])
    if rows.size < 10 or np.any(steps <= 0):
        return packets, None
    packets[rows] = True
    # One-sample steps alternate between the float32 neighbours of the period: average them.
    single = steps[steps < 1.5 * np.median(steps)]
    period = float(np.mean(single))
    ticks = np.concatenate([[0], np.cumsum(np.maximum(np.round(steps / period), 1))])
    period = float((counter[rows[-1]] - counter[rows[0]]) / ticks[-1])
    packet_clock = t_s[rows[0]] + ticks * period
    k = np.clip(np.searchsorted(rows, np.arange(counter.size), side="right") - 1, 0, None)
    clock = packet_clock[k] + (t_s - t_s[rows[k]])
    nxt = np.append(packet_clock[1:], np.inf)[k]
    clock = np.minimum(clock, nxt - 1e-6)
    before = np.arange(counter.size) < rows[0]
    clock[before] = t_s[before]
    clock = np.maximum.accumulate(clock)
    return packets, clock + (t_s[0] - clock[0])


def _stream_from_hold(name: str, t: np.ndarray, values: np.ndarray) -> Stream:
    """Reading events of a zero-order-hold signal.

    Simulink outputs zeros until a block receives its first message, so leading all-zero rows
    are not readings.
    """
    stream = Stream.from_hold(name, t, values)
    leading = _leading_zero_rows(values)
    if not leading.any():
        return stream
    mask = stream.is_reading & ~leading
    first = int(leading.sum())
    if first < mask.size:
        mask[first] = True
    return Stream(name, t, values, mask)


def _leading_zero_rows(values: np.ndarray) -> np.ndarray:
    """Rows before the first one with a non-zero value (Simulink's output before a first message)."""
    nonzero = np.any(values != 0.0, axis=1)
    first = int(np.argmax(nonzero)) if nonzero.any() else values.shape[0]
    out = np.zeros(values.shape[0], dtype=bool)
    out[:first] = True
    return out


def name_is_plain(value: Any) -> bool:
    """True for a plain numeric array (not a struct)."""
    return isinstance(value, np.ndarray) and value.dtype.names is None and value.dtype.kind in "fiu"


def _common_timebase(timebases: list[np.ndarray]) -> np.ndarray:
    first = timebases[0]
    if all(t.shape == first.shape and np.array_equal(t, first) for t in timebases):
        return first
    return np.unique(np.concatenate(timebases))


def _resample_truth(gt: GroundTruth, base: np.ndarray) -> GroundTruth:
    """Zero-order hold of ground truth onto another timebase (NaN before its first and after its last sample)."""
    idx = np.searchsorted(gt.t_s, base, side="right") - 1
    step = float(np.median(np.diff(gt.t_s))) if gt.t_s.size > 1 else 0.0
    ok = (idx >= 0) & (base <= gt.t_s[-1] + step)
    idx = np.clip(idx, 0, None)
    pos = np.where(ok[:, None], gt.position_m[idx], np.nan)
    quat = np.where(ok[:, None], gt.quaternion_wxyz[idx], np.nan)
    return GroundTruth(base, pos, quat)


def plain_signals(log: SensorLog) -> dict[str, dict]:
    """``log`` as a plain struct of Simulink signals: what :func:`write_plain_mat` saves as ``out``.

    Each signal is a structure with time (``time`` N x 1, ``signals.values`` N x k) on the log's
    timebase, zero-order held between readings, as a MATLAB user gets from ``save`` of extracted
    signals. The physical clock, when the log has one, is ``Sensor_Time``. The arrays are copies,
    free to modify.
    """
    t = log.t_s[:, None].copy()
    out: dict[str, dict] = {}
    inverse = {v: k for k, v in SIMULINK_SIGNALS.items()}
    for name, stream in log.streams.items():
        if name in inverse:
            out[inverse[name]] = {"time": stream.t_s[:, None].copy(), "signals": {"values": stream.values.copy()}}
    if log.clock_s is not None:
        gyro = log.stream("gyro")
        packets = gyro.is_reading if gyro is not None else np.ones(log.n_samples, dtype=bool)
        idx = np.maximum.accumulate(np.where(packets, np.arange(log.n_samples), 0))
        out["Sensor_Time"] = {"time": t, "signals": {"values": log.clock_s[idx][:, None].copy()}}
    if log.ground_truth is not None:
        gt = log.ground_truth
        out["GT_position"] = {"time": gt.t_s[:, None].copy(), "signals": {"values": gt.position_m.copy()}}
        out["GT_rotation"] = {"time": gt.t_s[:, None].copy(), "signals": {"values": gt.quaternion_wxyz.copy()}}
    return out


def write_plain_mat(log: SensorLog, path: str | Path, kind: OutputKind) -> Path:
    """Write ``log`` as a MAT file whose ``out`` is :func:`plain_signals` of it, atomically, as a file of
    ``kind`` (:mod:`arenaloc.io.atomic`).

    :func:`read_simulink_mat` reads it back. Its ``written_by`` is :func:`arenaloc.io.own.log_mark`
    of the log: a Simulink log has no mark of its own, and without one a simulation could not be
    told from a real log.
    """
    import scipy.io

    from .atomic import write_atomic

    content = {"out": plain_signals(log), "written_by": log_mark(log.name, log.meta)}
    return write_atomic(path, lambda tmp: scipy.io.savemat(tmp, content, do_compression=True), kind)
