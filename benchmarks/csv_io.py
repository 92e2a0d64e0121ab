"""CSV log reading and writing speed: arenaloc's column-wise reader/writer against a row-by-row baseline.

    PYTHONPATH=src python benchmarks/csv_io.py [--hours 1] [--repeats 3]

Simulates ``--hours`` of the ``random`` scenario (200 Hz rows, IMU at 104 Hz, three ToF sensors,
ground truth on every row), writes it with :func:`arenaloc.io.csv.write_csv_log` and reads it
back with :func:`arenaloc.io.csv.read_csv_log`. The baseline, timed in the same run on the same
file, is the row-by-row way arenaloc 0.1 read and wrote CSV: ``csv.reader`` and one ``float()``
per cell; ``repr()`` per cell and one ``write`` per row. Prints the median of ``--repeats`` runs
of each and the ratios.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from arenaloc.io.csv import read_csv_log, write_csv_log
from arenaloc.simulation import simulate


def baseline_read(path: Path) -> np.ndarray:
    """Row by row: every data cell through ``float()`` (empty cells NaN)."""
    with path.open(newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    out = np.full((len(rows) - 1, len(rows[0])), np.nan)
    for i, row in enumerate(rows[1:]):
        for j, cell in enumerate(row):
            if cell:
                out[i, j] = float(cell)
    return out


def baseline_write(table: np.ndarray, given: np.ndarray, header: list[str], path: Path) -> None:
    """Row by row: ``repr()`` of every given cell, one ``write`` per row."""
    with path.open("w", newline="") as fh:
        fh.write(",".join(header) + "\n")
        for row, have in zip(table, given):
            fh.write(",".join(repr(float(x)) if h else "" for x, h in zip(row, have)) + "\n")


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    log = simulate("random", seed=0, duration_s=args.hours * 3600.0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.csv"
        base = Path(tmp) / "baseline.csv"
        write_s = _median_s(lambda: write_csv_log(log, path), args.repeats)
        # The baseline writes the same cells: those the file holds.
        table = baseline_read(path)
        header = path.read_text().splitlines()[1].split(",")
        given = np.isfinite(table)
        base_write_s = _median_s(lambda: baseline_write(table, given, header, base), args.repeats)
        read_s = _median_s(lambda: read_csv_log(path), args.repeats)
        base_read_s = _median_s(lambda: baseline_read(path), args.repeats)
        size_mb = path.stat().st_size / 1e6
    print(f"{args.hours:g} h simulated log: {log.n_samples} rows, {size_mb:.0f} MB; median of {args.repeats}")
    print(f"  read:  {read_s:6.2f} s  (row-by-row baseline {base_read_s:6.2f} s, {base_read_s / read_s:4.1f}x faster)")
    print(f"  write: {write_s:6.2f} s  (row-by-row baseline {base_write_s:6.2f} s, {base_write_s / write_s:4.1f}x faster)")


if __name__ == "__main__":
    main()
