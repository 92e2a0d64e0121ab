"""Estimate text output speed: arenaloc's row writer (compiled for long tables) against ``np.savetxt``.

    PYTHONPATH=src python benchmarks/text_rows.py [--rows 701830] [--repeats 3]

The table is shaped as a 1 h log's estimate CSV (``--rows`` rows of time, 8 states and 8 standard
deviations, ``%.9g``) and its TUM file (8 columns, three of them zero). Both writers are timed in
the same run, a block of 32,768 rows at a time as :func:`arenaloc.io.estimates.write_estimate_csv`
forms them, into memory; the texts are checked equal. Prints the median CPU time of ``--repeats``
runs of each and the ratio. This is the benchmark that keeps :mod:`arenaloc.io.textrows`: issue 27
keeps a hand-written path only where a user sees its gain (>= 20% of a command's wall time).
"""

from __future__ import annotations

import argparse
import io
import statistics
import time

import numpy as np

from arenaloc.io.estimates import save_rows

BLOCK = 32768


def _write(writer, rows: np.ndarray, fmt: str, delimiter: str) -> tuple[float, str]:  # noqa: ANN001
    fh = io.StringIO()
    t = time.process_time()
    for a in range(0, len(rows), BLOCK):
        writer(fh, rows[a:a + BLOCK], fmt, delimiter)
    return time.process_time() - t, fh.getvalue()


def _savetxt(fh: io.StringIO, rows: np.ndarray, fmt: str, delimiter: str) -> None:
    np.savetxt(fh, rows, fmt=fmt, delimiter=delimiter)


def main() -> None:
    """Time both writers on a CSV-shaped and a TUM-shaped table and print the medians."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=701_830)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    t = np.arange(args.rows) * 0.005
    tables = {
        "estimate CSV": (np.column_stack([t, rng.normal(size=(args.rows, 8)), rng.random((args.rows, 8)) * 0.01]),
                         "%.9g", ","),
        "TUM": (np.column_stack([t, rng.normal(size=(args.rows, 2)), np.zeros((args.rows, 3)),
                                 rng.random((args.rows, 2))]), "%.9f", " "),
    }
    save_rows(io.StringIO(), tables["TUM"][0][:BLOCK], "%.9f", " ")  # loads the compiled formatter
    for name, (rows, fmt, delimiter) in tables.items():
        ours, theirs = [], []
        for _ in range(args.repeats):
            s, text = _write(save_rows, rows, fmt, delimiter)
            r, ref = _write(_savetxt, rows, fmt, delimiter)
            if text != ref:
                raise SystemExit(f"{name}: save_rows and np.savetxt wrote different text")
            ours.append(s)
            theirs.append(r)
        a, b = statistics.median(ours), statistics.median(theirs)
        print(f"{name:13s} {rows.shape[0]} x {rows.shape[1]}: save_rows {a:.2f} s CPU, np.savetxt {b:.2f} s "
              f"({b / a:.1f}x)")


if __name__ == "__main__":
    main()
