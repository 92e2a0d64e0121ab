"""CSV logs: one file per log, one column per channel.

Format
------
Lines starting with ``#`` are comments. The first other line is the header; columns are:

* ``time_s`` (required): row time in seconds, non-decreasing (rows with a repeated time are
  applied at the same time, with a warning from :func:`arenaloc.validation.check_log`, as in a
  MAT log);
* ``clock_s`` (optional): physical time of each row from the sensor board's sample counter
  (see :attr:`arenaloc.log.SensorLog.clock_s`), non-decreasing;
* ``<stream>.<column>`` for each sensor channel, with the stream and column names of
  :data:`arenaloc.log.STREAM_COLUMNS`, e.g. ``gyro.x_radps``, ``tof1.range_m``. A stream must
  have all its columns;
* optionally ground truth: ``gt.x_m, gt.y_m, gt.z_m, gt.qw, gt.qx, gt.qy, gt.qz``.

A stream's cells may be empty in rows where it has no reading (native-rate data): then every
row with cells present is a reading. If instead a stream has cells in at least 90% of the rows
after its first reading, it is taken as zero-order-hold data and a row counts as a reading only
where it differs from the previous one. A cell ``nan`` or ``inf`` is given, not empty: its row
is a non-finite reading, which the filter rejects and :func:`arenaloc.validation.check_log`
counts in a warning. A column named twice is an error.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..log import STREAM_COLUMNS, GroundTruth, SensorLog, Stream, reading_mask

GT_COLUMNS: tuple[str, ...] = ("gt.x_m", "gt.y_m", "gt.z_m", "gt.qw", "gt.qx", "gt.qy", "gt.qz")
#: A stream with cells in at least this fraction of rows (after its first) is zero-order-hold data.
ZOH_FILL = 0.9


def _parse(path: Path) -> tuple[list[str], np.ndarray, np.ndarray, list[int]]:
    """Header, values (NaN where a cell is empty), which cells were given, and each row's line."""
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = [(n, r) for n, r in enumerate(csv.reader(fh), start=1)
                    if r and not r[0].lstrip().startswith("#")]
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory, not a CSV file") from None
    except UnicodeDecodeError:
        raise InputError(path, "not a text CSV file") from None
    if not rows:
        raise InputError(path, "file is empty (no header line)")
    header = [h.strip() for h in rows[0][1]]
    if "time_s" not in header:
        raise InputError(path, f"header has no 'time_s' column (header: {','.join(header)[:120]})")
    twice = sorted({h for h in header if header.count(h) > 1})
    if twice:
        raise InputError(path, f"column(s) {', '.join(twice[:5])} appear more than once in the header")
    data = np.full((len(rows) - 1, len(header)), np.nan)
    given = np.zeros(data.shape, dtype=bool)
    lines = [n for n, _ in rows[1:]]
    for i, (line, row) in enumerate(rows[1:]):
        if len(row) != len(header):
            raise InputError(path, f"line {line}: {len(row)} cells, header has {len(header)}")
        for j, cell in enumerate(row):
            cell = cell.strip()
            if cell:
                given[i, j] = True
                try:
                    data[i, j] = float(cell)
                except ValueError:
                    raise InputError(path, f"line {line}, column {header[j]}: {cell!r} is not a number") from None
    if data.shape[0] == 0:
        raise InputError(path, "header only, no data rows")
    return header, data, given, lines


def _hold_forward(values: np.ndarray, present: np.ndarray) -> np.ndarray:
    idx = np.where(present, np.arange(present.size), -1)
    idx = np.maximum.accumulate(idx)
    out = np.where((idx >= 0)[:, None], values[np.clip(idx, 0, None)], np.nan)
    return out


def read_csv_log(path: str | Path) -> SensorLog:
    """Read a CSV log (format in this module's docstring) into a :class:`SensorLog`."""
    path = Path(path)
    header, data, given, lines = _parse(path)
    col = {h: j for j, h in enumerate(header)}
    unknown = [h for h in header if h not in ("time_s", "clock_s") and h not in GT_COLUMNS
               and not (h.split(".")[0] in STREAM_COLUMNS and h.split(".", 1)[-1] in STREAM_COLUMNS[h.split(".")[0]])]
    if unknown:
        raise InputError(path, f"unknown column(s): {', '.join(unknown[:5])}")
    t = data[:, col["time_s"]]
    if not np.all(np.isfinite(t)):
        raise InputError(path, "time_s has empty or non-finite cells")
    if np.any(np.diff(t) < 0):
        k = int(np.argmax(np.diff(t) < 0)) + 1
        raise InputError(path, f"time_s runs backwards at line {lines[k]} ({t[k - 1]:.6g} s -> {t[k]:.6g} s)")

    streams: dict[str, Stream] = {}
    for name, columns in STREAM_COLUMNS.items():
        names = [f"{name}.{c}" for c in columns]
        have = [n in col for n in names]
        if not any(have):
            continue
        if not all(have):
            missing = [n for n, h in zip(names, have) if not h]
            raise InputError(path, f"stream {name} lacks column(s) {', '.join(missing)}")
        v = data[:, [col[n] for n in names]]
        # A reading is a row with all the stream's cells given; a 'nan' or 'inf' cell is a
        # non-finite reading (rejected by the filter, counted by check_log), not a missing one.
        present = np.all(given[:, [col[n] for n in names]], axis=1)
        held = _hold_forward(v, present)
        idx = np.flatnonzero(present)
        mask = np.zeros(t.size, dtype=bool)
        if idx.size and present[idx[0]:].mean() >= ZOH_FILL:
            # Zero-order-hold data (a stray empty cell does not change that): change detection.
            mask[idx] = reading_mask(name, v[idx])
        else:
            mask = present
        streams[name] = Stream(name, t, held, mask)
    if "gyro" not in streams:
        raise InputError(path, "no gyro columns (gyro.x_radps, gyro.y_radps, gyro.z_radps)")

    ground_truth = None
    if any(c in col for c in GT_COLUMNS):
        missing = [c for c in GT_COLUMNS if c not in col]
        if missing:
            raise InputError(path, f"ground truth lacks column(s) {', '.join(missing)}")
        g = data[:, [col[c] for c in GT_COLUMNS]]
        ground_truth = GroundTruth(t, g[:, :3], g[:, 3:])
    clock = None
    if "clock_s" in col:
        clock = data[:, col["clock_s"]]
        if not np.all(np.isfinite(clock)) or np.any(np.diff(clock) < 0):
            raise InputError(path, "clock_s must be present in every row and non-decreasing")
    return SensorLog(name=path.stem, t_s=t, streams=streams, ground_truth=ground_truth, source=path,
                     meta={"format": "csv"}, clock_s=clock)


def write_csv_log(log: SensorLog, path: str | Path) -> Path:
    """Write ``log`` as CSV on its timebase; rows without a new reading are left empty.

    A non-finite reading is written as ``nan`` or ``inf``, so that it reads back as a (rejected)
    reading; non-finite ground truth is left empty. Streams whose times differ from the log's
    timebase are placed on the nearest row at or after each reading.
    """
    path = Path(path)
    t = log.t_s
    header = ["time_s"]
    blocks, given = [], []
    if log.clock_s is not None:
        header.append("clock_s")
        blocks.append(log.clock_s[:, None])
        given.append(np.ones((t.size, 1), dtype=bool))
    for name, stream in log.streams.items():
        header += [f"{name}.{c}" for c in STREAM_COLUMNS.get(name, stream.columns)]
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
    table = np.hstack([t[:, None]] + blocks)
    present = np.hstack([np.ones((t.size, 1), dtype=bool)] + given)
    with path.open("w", newline="") as fh:
        fh.write(f"# arenaloc log {log.name}\n")
        fh.write(",".join(header) + "\n")
        for row, have in zip(table, present):
            fh.write(",".join(repr(float(x)) if h else "" for x, h in zip(row, have)) + "\n")
    return path
