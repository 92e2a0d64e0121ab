"""CSV logs: one file per log, one column per channel, read and written column-wise (pandas).

Format (the default input mapping)
----------------------------------
Lines starting with ``#`` are comments. The first other line is the header; columns are:

* ``time_s`` (required): row time in seconds, non-decreasing (rows with a repeated time are
  applied at the same time, with a warning from :func:`arenaloc.validation.check_log`, as in a
  MAT log);
* ``clock_s`` (optional): physical time of each row from the sensor board's sample counter
  (see :attr:`arenaloc.log.SensorLog.clock_s`), non-decreasing;
* ``<stream>.<column>`` for each sensor channel, with the stream and column names of
  :data:`arenaloc.log.STREAM_COLUMNS`, e.g. ``gyro.x_radps``, ``tof1.range_m``. An IMU stream
  must have all its columns. Any ``<name>.range_m`` column is a rangefinder called ``name``
  (``config.tof.sensors`` says which the filter uses); its ``ambient_kcps``, ``signal_kcps`` and
  ``status`` columns are optional;
* optionally ground truth: ``gt.x_m, gt.y_m, gt.z_m, gt.qw, gt.qx, gt.qy, gt.qz``.

Other column names and units (time in ms/us/ns, ranges in mm, rates in deg/s, acceleration in
g) are read through ``config.input`` (:class:`arenaloc.config.InputConfig`). A time column whose
median step makes no sense in its declared unit (not between 10 us and 1 s) is an error naming
the unit in which it would.

A stream's cells may be empty in rows where it has no reading (native-rate data): then every
row with cells present is a reading. If instead a stream has cells in at least 90% of the rows
after its first reading, it is taken as zero-order-hold data and a row counts as a reading only
where it differs from the previous one. A cell ``nan`` or ``inf`` is given, not empty: its row
is a non-finite reading, which the filter rejects and :func:`arenaloc.validation.check_log`
counts in a warning. A column named twice is an error.

A rangefinder without a status column reads as status ``tof.valid_status[0]`` in every row, one
without a signal column as signal ``inf`` (passes ``tof.min_signal_kcps``), ambient as NaN.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import UNIT_SCALE, EstimatorConfig, InputConfig
from ..errors import InputError
from ..log import STREAM_COLUMNS, TOF_COLUMNS, GroundTruth, SensorLog, Stream, is_rangefinder, reading_mask
from .own import log_mark

GT_COLUMNS: tuple[str, ...] = InputConfig().ground_truth_columns
#: A stream with cells in at least this fraction of rows (after its first) is zero-order-hold data.
ZOH_FILL = 0.9
#: Plausible median step of a log's time column [s]: a 100 kHz to a 1 Hz logger.
PLAUSIBLE_STEP_S = (1e-5, 1.0)


def _short(text: str, n: int = 40) -> str:
    """``text`` cut to ``n`` characters for a one-line message (a 128 KiB cell stays readable)."""
    text = text.replace("\n", " ").replace("\r", " ")
    return text if len(text) <= n else text[: n - 3] + "..."


@dataclass(frozen=True)
class _Table:
    """The file's header, values (NaN where a cell is empty), which cells were given, each row's line."""

    header: list[str]
    data: np.ndarray
    given: np.ndarray
    lines: np.ndarray


def _line_layout(raw: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per physical line: its start offset, its end offset and whether it holds data (not blank or ``#``)."""
    arr = np.frombuffer(raw, dtype=np.uint8)
    ends = np.flatnonzero(arr == ord("\n"))
    if arr.size and (ends.size == 0 or ends[-1] != arr.size - 1):
        ends = np.append(ends, arr.size)
    starts = np.concatenate([[0], ends[:-1] + 1]) if ends.size else np.zeros(0, dtype=np.int64)
    first = np.where(starts < ends, arr[np.minimum(starts, max(arr.size - 1, 0))] if arr.size else 0, ord("\n"))
    is_data = ~np.isin(first, (ord("#"), ord("\r"), ord("\n"), ord(" "), ord("\t")))
    for i in np.flatnonzero(np.isin(first, (ord(" "), ord("\t")))):  # leading blanks: rare, look closer
        text = raw[starts[i]:ends[i]].strip()
        is_data[i] = bool(text) and not text.startswith(b"#")
    return starts, ends, is_data


def _cells_per_row(raw: bytes, starts: np.ndarray, ends: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Cells of each data row, counted as its commas plus one (for files without quoting)."""
    commas = np.concatenate([[0], np.cumsum(np.frombuffer(raw, dtype=np.uint8) == ord(","), dtype=np.int32)])
    return commas[ends[rows]] - commas[starts[rows]] + 1


def _parse(path: Path) -> _Table:
    import pandas as pd

    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory, not a CSV file") from None
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = b"   " + raw[3:]  # the UTF-8 byte-order mark, as spaces: offsets stay put
    try:
        raw.isascii() or raw.decode("utf-8")  # ASCII (every number) is UTF-8, and far cheaper to check
    except UnicodeDecodeError:
        raise InputError(path, "not a text CSV file") from None
    starts, ends, is_data = _line_layout(raw)
    data_lines = np.flatnonzero(is_data)
    if data_lines.size == 0:
        raise InputError(path, "file is empty (no header line)")
    h = int(data_lines[0])
    head_text = raw[starts[h]:ends[h]].decode("utf-8").rstrip("\r")
    try:
        header = [c.strip() for c in next(csv.reader([head_text]))]
    except csv.Error as exc:
        raise InputError(path, f"header line {h + 1} is not CSV: {exc}") from None
    if "" in header and len(header) == 1:
        raise InputError(path, "file is empty (no header line)")
    twice = sorted({c for c in header if header.count(c) > 1})
    if twice:
        raise InputError(path, f"column(s) {', '.join(_short(c) for c in twice[:5])} appear more than once in the header")
    rows = data_lines[1:]
    if rows.size == 0:
        raise InputError(path, "header only, no data rows")
    quoted = b'"' in raw
    if not quoted:
        # Without quoting, a row's cells are its commas plus one: a short row is an error, not
        # trailing empty cells (pandas would fill them with NaN silently). Counted file-wide
        # first; located line by line only when the count is off.
        other = sum(raw[starts[i]:ends[i]].count(b",") for i in np.flatnonzero(~is_data))
        if raw.count(b",") - other != data_lines.size * (len(header) - 1):
            cells = _cells_per_row(raw, starts, ends, rows)
            wrong = np.flatnonzero(cells != len(header))
            if wrong.size:
                i = int(wrong[0])
                raise InputError(path, f"line {rows[i] + 1}: {cells[i]} cells, header has {len(header)}")
    body = b"\n".join(raw[starts[r]:ends[r]] for r in rows) if quoted else None
    try:
        frame = pd.read_csv(io.BytesIO(body if body is not None else raw), header=None, names=list(range(len(header))),
                            skiprows=None if body is not None else set(np.flatnonzero(~is_data).tolist()) | {h},
                            skip_blank_lines=False, keep_default_na=False, na_values=[""], skipinitialspace=True,
                            index_col=False, engine="c", low_memory=False, dtype=None)
    except (pd.errors.ParserError, ValueError, UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(path, f"not a readable CSV file: {_short(first, 160)}") from None
    if len(frame) != rows.size:
        raise InputError(path, f"{len(frame)} rows parsed but {rows.size} data lines (unbalanced quotes?)")
    # Column-major: filled, and read by the streams, a column at a time.
    data = np.empty((rows.size, len(header)), order="F")
    given = np.empty(data.shape, dtype=bool, order="F")
    for j in range(len(header)):
        col = frame[j]
        if col.dtype.kind in "fiu":
            data[:, j] = col.to_numpy(dtype=float)
            given[:, j] = ~np.isnan(data[:, j]) if col.dtype.kind == "f" else True
            continue
        # Text in the column: 'nan'/'inf' cells (given, non-finite), or something not a number.
        text = col.astype("string").str.strip()
        present = text.notna() & (text != "")
        values = pd.to_numeric(text.where(present), errors="coerce")
        lower = text.str.lower()
        nan_text = lower.isin(["nan", "+nan", "-nan"]).fillna(False).to_numpy(bool)
        bad = present.to_numpy(bool) & values.isna().to_numpy(bool) & ~nan_text
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(path, f"line {rows[i] + 1}, column {_short(header[j])}: {_short(str(text.iloc[i]))!r} "
                                   "is not a number")
        data[:, j] = values.to_numpy(dtype=float, na_value=np.nan)
        given[:, j] = present.to_numpy(bool)
    return _Table(header, data, given, rows + 1)


def _hold_forward(values: np.ndarray, present: np.ndarray) -> np.ndarray:
    idx = np.where(present, np.arange(present.size), -1)
    idx = np.maximum.accumulate(idx)
    out = np.where((idx >= 0)[:, None], values[np.clip(idx, 0, None)], np.nan)
    return out


def _time_unit_that_fits(step: float) -> str | None:
    """The time unit in which a median step of ``step`` (file units) is a plausible sample period."""
    lo, hi = PLAUSIBLE_STEP_S
    fits = [u for u in ("s", "ms", "us", "ns") if lo <= step * UNIT_SCALE[u] <= hi]
    return fits[0] if fits else None


def _time(path: Path, table: _Table, col: dict[str, int], inp: InputConfig, name: str) -> np.ndarray:
    t = table.data[:, col[name]]
    if not np.all(np.isfinite(t)):
        raise InputError(path, f"{_short(name)} has empty or non-finite cells")
    steps = np.diff(t)
    if np.any(steps < 0):
        k = int(np.argmax(steps < 0)) + 1
        raise InputError(path, f"{_short(name)} runs backwards at line {table.lines[k]} ({t[k - 1]:.6g} -> {t[k]:.6g} "
                               f"{inp.time_unit})")
    scale = UNIT_SCALE[inp.time_unit]
    positive = steps[steps > 0]
    if positive.size:
        step = float(np.median(positive))
        lo, hi = PLAUSIBLE_STEP_S
        if not lo <= step * scale <= hi:
            fits = _time_unit_that_fits(step)
            hint = (f"the steps fit time unit {fits!r} ({step * UNIT_SCALE[fits] * 1e3:.3g} ms): set input.time_unit = "
                    f"\"{fits}\" in the config" if fits else "no time unit (s, ms, us, ns) makes them a sample period")
            raise InputError(path, f"{_short(name)} steps by {step:.6g} {inp.time_unit} (median), not a sensor log's "
                                   f"sample period; {hint}")
    return t * scale


@dataclass(frozen=True)
class _StreamColumns:
    """One stream as the file has it: canonical name, file column per log column ('' absent), unit scale."""

    name: str
    columns: tuple[str, ...]
    scale: float


def _stream_mappings(path: Path, header: list[str], config: EstimatorConfig) -> list[_StreamColumns]:
    """Which file columns make which stream, from the config's mapping over the default names."""
    inp = config.input
    names = [n for n in STREAM_COLUMNS]
    for n in [s.stream for s in config.tof.sensors] + list(inp.streams):
        if n not in names:
            names.append(n)
    for h in header:  # any '<name>.range_m' column is a rangefinder
        if h.endswith(".range_m") and h[:-len(".range_m")] not in names:
            names.append(h[:-len(".range_m")])
    out = []
    for name in names:
        canonical = STREAM_COLUMNS.get(name, TOF_COLUMNS)
        mapping = inp.streams.get(name)
        if mapping is None:
            columns, unit = tuple(f"{name}.{c}" for c in canonical), ""
        else:
            columns, unit = mapping.columns, mapping.unit
            if len(columns) != len(canonical):
                raise InputError(path, f"config input.streams.{name}.columns needs {len(canonical)} names "
                                       f"({', '.join(canonical)}; '' for an absent optional column), got {len(columns)}")
        out.append(_StreamColumns(name, columns, UNIT_SCALE[unit] if unit else 1.0))
    return out


def read_csv_log(path: str | Path, config: EstimatorConfig | None = None) -> SensorLog:
    """Read a CSV log (format in this module's docstring) into a :class:`SensorLog`.

    Parameters
    ----------
    path : str or Path
        The file.
    config : EstimatorConfig, optional
        Its ``input`` section maps the file's columns and units (default: arenaloc's own names),
        its ``tof`` section names the rangefinders and the status an absent status column reads as.

    Raises
    ------
    InputError
        One line naming the file and the problem (unreadable, wrong cells, time in another unit ...).
    """
    from ..config import default_config

    path = Path(path)
    config = config if config is not None else default_config()
    inp = config.input
    table = _parse(path)
    header, data, given = table.header, table.data, table.given
    col = {h: j for j, h in enumerate(header)}
    if inp.time_column not in col:
        raise InputError(path, f"header has no {_short(inp.time_column)!r} column (header: "
                               f"{_short(','.join(header), 120)})")
    t = _time(path, table, col, inp, inp.time_column)

    used = {inp.time_column, inp.clock_column}
    streams: dict[str, Stream] = {}
    for spec in _stream_mappings(path, header, config):
        have = [bool(c) and c in col for c in spec.columns]
        if not any(have):
            continue
        rangefinder = is_rangefinder(spec.name, len(spec.columns))
        required = [0] if rangefinder else list(range(len(spec.columns)))
        missing = [spec.columns[k] or f"({STREAM_COLUMNS.get(spec.name, TOF_COLUMNS)[k]})" for k in required
                   if not have[k]]
        if missing:
            raise InputError(path, f"stream {spec.name} lacks column(s) {', '.join(_short(m) for m in missing)}")
        used.update(c for c, h in zip(spec.columns, have) if h)
        v = np.full((t.size, len(spec.columns)), np.nan)
        cells = np.zeros((t.size, len(spec.columns)), dtype=bool)
        for k, (c, h) in enumerate(zip(spec.columns, have)):
            if h:
                v[:, k], cells[:, k] = data[:, col[c]], given[:, col[c]]
        if rangefinder:
            v[:, 0] *= spec.scale
            # Absent optional columns: every signal passes, every status is the first valid one
            # (of this sensor's own codes, where it has them).
            sensor = next((s for s in config.tof.sensors if s.stream == spec.name), None)
            codes = config.tof.limits(sensor).valid_status if sensor is not None else config.tof.valid_status
            for k, fill in ((2, np.inf), (3, float(codes[0]))):
                if not have[k]:
                    v[:, k], cells[:, k] = fill, cells[:, 0]
            if not have[1]:
                cells[:, 1] = cells[:, 0]
        else:
            v *= spec.scale
        # A reading is a row with all the stream's cells given; a 'nan' or 'inf' cell is a
        # non-finite reading (rejected by the filter, counted by check_log), not a missing one.
        present = np.all(cells, axis=1)
        held = _hold_forward(v, present)
        idx = np.flatnonzero(present)
        mask = np.zeros(t.size, dtype=bool)
        if idx.size and present[idx[0]:].mean() >= ZOH_FILL:
            # Zero-order-hold data (a stray empty cell does not change that): change detection.
            mask[idx] = reading_mask(spec.name, v[idx])
        else:
            mask = present
        streams[spec.name] = Stream(spec.name, t, held, mask)

    ground_truth = None
    gt_cols = inp.ground_truth_columns
    if any(c in col for c in gt_cols):
        missing = [c for c in gt_cols if c not in col]
        if missing:
            raise InputError(path, f"ground truth lacks column(s) {', '.join(_short(c) for c in missing)}")
        used.update(gt_cols)
        g = data[:, [col[c] for c in gt_cols]]
        ground_truth = GroundTruth(t, g[:, :3] * UNIT_SCALE[inp.ground_truth_unit], g[:, 3:])
    unknown = [h for h in header if h not in used]
    if unknown:
        raise InputError(path, f"unknown column(s): {', '.join(_short(h) for h in unknown[:5])} (map them in the "
                               "config's [input] section, or remove them)")
    if "gyro" not in streams:
        raise InputError(path, "no gyro columns (gyro.x_radps, gyro.y_radps, gyro.z_radps, or input.streams.gyro)")
    clock = None
    if inp.clock_column in col:
        clock = data[:, col[inp.clock_column]] * UNIT_SCALE[inp.time_unit]
        if not np.all(np.isfinite(clock)) or np.any(np.diff(clock) < 0):
            raise InputError(path, f"{_short(inp.clock_column)} must be present in every row and non-decreasing")
    meta = {"format": "csv"}
    if clock is not None:
        from ..validation import counter_in_seconds

        # In another unit (ms: 1.59 m and 98 deg off silently) or at another rate than the rows'.
        clock, warning = counter_in_seconds(t, clock, _short(inp.clock_column))
        if warning is not None:
            meta["clock"] = warning
    return SensorLog(name=path.stem, t_s=t, streams=streams, ground_truth=ground_truth, source=path,
                     meta=meta, clock_s=clock)


def write_csv_log(log: SensorLog, path: str | Path) -> Path:
    """Write ``log`` as CSV on its timebase; rows without a new reading are left empty.

    A non-finite reading is written as ``nan`` or ``inf``, so that it reads back as a (rejected)
    reading; non-finite ground truth is left empty. Streams whose times differ from the log's
    timebase are placed on the nearest row at or after each reading. Floats are written in their
    shortest exact form, so the file reads back bit for bit. The first line is a comment,
    ``# arenaloc log <name>``, saying when the log is a simulation or a live recording
    (:func:`arenaloc.io.own.log_mark`: what a later ``simulate`` or ``live --record`` may replace).
    """
    path = Path(path)
    t = log.t_s
    header = ["time_s"]
    blocks, given = [t[:, None]], [np.ones((t.size, 1), dtype=bool)]
    if log.clock_s is not None:
        header.append("clock_s")
        blocks.append(log.clock_s[:, None])
        given.append(np.ones((t.size, 1), dtype=bool))
    for name, stream in log.streams.items():
        header += [f"{name}.{c}" for c in stream.columns]
        block = np.full((t.size, stream.values.shape[1]), np.nan)
        ts, vs = stream.readings()
        rows = np.clip(np.searchsorted(t, ts - 1e-9), 0, t.size - 1)
        block[rows] = vs
        mask = np.zeros(block.shape, dtype=bool)
        mask[rows] = True
        blocks.append(block)
        given.append(mask)
    if log.ground_truth is not None:
        header += list(GT_COLUMNS)
        gt = log.ground_truth
        block = np.hstack([gt.position_m, gt.quaternion_wxyz])
        blocks.append(block)
        given.append(np.isfinite(block))
    table = np.hstack(blocks)
    present = np.hstack(given)
    # Column by column: repr (shortest exact form) of the given cells only, '' elsewhere.
    cells = []
    for j in range(table.shape[1]):
        column = np.full(t.size, "", dtype=object)
        rows = np.flatnonzero(present[:, j])
        column[rows] = list(map(repr, table[rows, j].tolist()))
        cells.append(column)
    with path.open("w", newline="") as fh:
        fh.write(f"# {log_mark(log.name, log.meta)}\n")
        fh.write(",".join(header) + "\n")
        chunk = 50_000
        for i0 in range(0, t.size, chunk):
            fh.write("\n".join(map(",".join, zip(*(c[i0:i0 + chunk] for c in cells)))) + "\n")
    return path
