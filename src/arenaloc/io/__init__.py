"""Readers and writers at the edge of the package: files in, :class:`~arenaloc.log.SensorLog` out."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..log import SensorLog


def load_log(path: str | Path) -> SensorLog:
    """Read a log, choosing the reader from the file's suffix (``.mat`` or ``.csv``).

    Raises
    ------
    InputError
        One line naming the file and the problem (missing, empty, damaged, wrong content).
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a directory, not a log file")
    if not path.exists():
        raise InputError(path, "no such file")
    if not path.is_file():  # a FIFO named x.csv would block the reader forever
        raise InputError(path, "is not a regular file (a pipe or a device?), not a log file")
    suffix = path.suffix.lower()
    if suffix == ".mat":
        from .simulink import read_simulink_mat

        return read_simulink_mat(path)
    if suffix == ".csv":
        from .csv import read_csv_log

        return read_csv_log(path)
    raise InputError(path, f"unknown log format {suffix or '(no suffix)'}; expected .mat or .csv")


__all__ = ["load_log"]
