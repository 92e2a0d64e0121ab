"""Readers and writers at the edge of the package: files in, :class:`~arenaloc.log.SensorLog` out."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from ..log import SensorLog

if TYPE_CHECKING:
    from ..config import EstimatorConfig


def load_log(path: str | Path, config: EstimatorConfig | None = None) -> SensorLog:
    """Read a log, choosing the reader from the file's suffix (``.mat``, ``.csv``, ``.mcap``, ``.bag``)
    or, for a directory, its content (a ROS 2 bag: ``metadata.yaml`` and ``.db3``/``.mcap`` files).

    ``config`` gives the input mapping (``config.input``: CSV columns and units, bag topics) and
    the rangefinders' names (``config.tof.sensors``); default: the shipped profile's.

    Raises
    ------
    InputError
        One line naming the file and the problem (missing, empty, damaged, wrong content).
    """
    path = Path(path)
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            from .rosbag import read_bag

            return read_bag(path, config)
        raise InputError(path, "is a directory, not a log file (nor a ROS 2 bag: no metadata.yaml)")
    if not path.exists():
        raise InputError(path, "no such file")
    if not path.is_file():  # a FIFO named x.csv would block the reader forever
        raise InputError(path, "is not a regular file (a pipe or a device?), not a log file")
    suffix = path.suffix.lower()
    if suffix == ".mat":
        from .simulink import read_simulink_mat

        return read_simulink_mat(path, config)
    if suffix == ".csv":
        from .csv import read_csv_log

        return read_csv_log(path, config)
    if suffix in (".mcap", ".bag"):
        from .rosbag import read_bag

        return read_bag(path, config)
    raise InputError(path, f"unknown log format {suffix or '(no suffix)'}; expected .mat, .csv, .mcap, .bag "
                           "or a ROS 2 bag directory")


__all__ = ["load_log"]
