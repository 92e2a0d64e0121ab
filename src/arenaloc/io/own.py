"""How arenaloc knows its own earlier outputs: the only things an output may replace.

Every writer names the :class:`OutputKind` it writes (:mod:`arenaloc.io.atomic` takes one with
every output); a path may then be replaced only if nothing is there or its kind's ``is_own``
recognises what is there as arenaloc's earlier output of that kind. Anything else (a real log
where a simulation goes, someone's notes under an estimate's name, someone's web site where a
report goes) is an :class:`~arenaloc.errors.OutputError` before any work.

Each kind is recognised by a mark its files carry, read from the file's first bytes, never the
whole file:

=========================  ==================================================================
estimate CSV               its header line (``time_s,x_m,...``; :mod:`arenaloc.io.estimates`)
TUM trajectory             a ``# arenaloc`` comment line first (older files: the row format)
estimate MAT file          its variables ``X_Est``, ``t``, ``state_names``, ``frame_yaw_offset_rad``
simulated log, recording   :func:`log_mark` (a CSV log's first line, a MAT log's ``written_by``)
report page                :data:`GENERATOR_META` in its head (older pages: their first bytes)
report figure              a PNG whose ``Software`` text is :data:`PNG_SOFTWARE`
robot profile, tuned file  their first comment line
ROS 2 bag, MCAP file       the bag's ``written_by: arenaloc`` entry (:mod:`arenaloc.io.rosbag`)
=========================  ==================================================================

A kind lives beside the writer that puts its mark in; the marks two modules share (logs, report
pages and figures) are here.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = ["GENERATOR_META", "LIVE_RECORDING", "OutputKind", "PNG_SOFTWARE", "REPORT_FIGURE", "REPORT_PAGE",
           "SIMULATED_LOG", "first_line", "first_line_starts", "log_mark", "log_origin", "mat_text",
           "mat_variables", "png_software"]


@dataclass(frozen=True)
class OutputKind:
    """A kind of file (or folder) arenaloc writes, and how its earlier output is recognised.

    Attributes
    ----------
    name : str
        What it is, for the error that refuses to replace something else
        (``"... is not arenaloc's own earlier <name>"``).
    is_own : callable
        ``is_own(path)``: whether what exists at ``path`` is arenaloc's earlier output of this
        kind. Never raises: an unreadable file is not recognised.
    """

    name: str
    is_own: Callable[[Path], bool]


#: How much of a file a mark is looked for in: marks are at the start, and a foreign file may be huge.
_HEAD_BYTES = 4096


def _head(path: Path, n: int = _HEAD_BYTES) -> bytes:
    """The first ``n`` bytes of ``path`` (b"" if it cannot be read)."""
    try:
        with Path(path).open("rb") as fh:
            return fh.read(n)
    except OSError:
        return b""


def first_line(path: str | Path) -> str:
    """The first line of a text file, without its line end ("" if unreadable or not text)."""
    return _head(Path(path)).split(b"\n", 1)[0].rstrip(b"\r").decode("utf-8", errors="replace")


def first_line_starts(*prefixes: str) -> Callable[[Path], bool]:
    """An ``is_own`` that recognises a text file by the start of its first line."""
    return lambda path: first_line(path).startswith(prefixes)


# ------------------------------------------------------------------------------------ logs


#: What a log's mark says made it, by the log's ``meta["format"]``.
_ORIGINS = {"simulated": "simulated", "arenaloc live recording": "live recording"}
_MARK = re.compile(r"arenaloc log (?P<name>.*?)(?: \((?P<origin>simulated|live recording)\))?")


def log_mark(name: str, meta: dict[str, str]) -> str:
    """``arenaloc log <name>`` and, for a simulated log or a live recording, ``(simulated)`` or
    ``(live recording)``: what a CSV log's first comment line and a MAT log's ``written_by`` say.

    The origin is what lets ``simulate`` replace only a simulation and ``live --record`` only a
    recording: a real log converted by arenaloc says neither, so neither replaces it.
    """
    origin = _ORIGINS.get(meta.get("format", ""))
    return f"arenaloc log {name}" + (f" ({origin})" if origin else "")


def log_origin(mark: str) -> str | None:
    """``"simulated"``, ``"live recording"`` or ``""`` (neither) for a :func:`log_mark`; None for other text.

    Marks from before the origin was written (``arenaloc log <name>`` alone) are read by the
    names those writers gave: ``recording`` (``live --record``), ``sim_<scenario>_s<seed>``
    (``simulate``, ``demo``).
    """
    m = _MARK.fullmatch(mark)
    if m is None:
        return None
    if m["origin"]:
        return m["origin"]
    if m["name"] == "recording":
        return "live recording"
    return "simulated" if re.fullmatch(r"sim_\w+_s-?\d+", m["name"]) else ""


def _log_origin_of(path: Path) -> str | None:
    """The :func:`log_origin` of a CSV log's first line, or of a MAT log's ``written_by``."""
    if path.suffix.lower() == ".mat":
        mark = mat_text(path, "written_by")
        return log_origin(mark) if mark is not None else None
    line = first_line(path)
    return log_origin(line[2:]) if line.startswith("# ") else None


#: A log ``simulate`` (or ``demo``) wrote.
SIMULATED_LOG = OutputKind("simulated log", lambda path: _log_origin_of(path) == "simulated")
#: A log ``live --record`` wrote (``recording.csv``).
LIVE_RECORDING = OutputKind("live recording", lambda path: _log_origin_of(path) == "live recording")


# ----------------------------------------------------------------------------- MAT files


def mat_variables(path: str | Path) -> dict[str, tuple[int, ...]] | None:
    """The variables of a MAT file (name -> shape) from their headers alone, or None if it is
    not one scipy can list (a Simulink ``SimulationOutput`` object is not)."""
    import scipy.io

    try:
        return {name: tuple(shape) for name, shape, _ in scipy.io.whosmat(path)}
    except Exception:  # noqa: BLE001 - scipy raises many types for foreign files: then it is not ours
        return None


def mat_text(path: str | Path, name: str, max_chars: int = 1000) -> str | None:
    """The text of a MAT file's char variable ``name`` (at most ``max_chars``), or None."""
    import numpy as np
    import scipy.io

    variables = mat_variables(path)
    shape = variables.get(name) if variables is not None else None
    if shape is None or int(np.prod(shape)) > max_chars:
        return None  # read only a small variable: the check must not load someone's big file
    try:
        value = scipy.io.loadmat(path, variable_names=[name]).get(name)
    except Exception:  # noqa: BLE001 - as in mat_variables
        return None
    if not isinstance(value, np.ndarray) or value.dtype.kind != "U" or value.size != 1:
        return None
    return str(value.reshape(-1)[0])


# ---------------------------------------------------------------------------------- reports


#: Every HTML page arenaloc writes has this in its head, right after the charset.
GENERATOR_META = "<meta name='generator' content='arenaloc'>"
#: How pages began before they carried :data:`GENERATOR_META` (run, calibrate and tune reports alike).
_OLD_PAGE_START = b"<!doctype html><html><head><meta charset='utf-8'><title>arenaloc"


def _is_own_page(path: Path) -> bool:
    head = _head(path, 1024)
    return GENERATOR_META.encode() in head or head.startswith(_OLD_PAGE_START)


#: An HTML page of a report (``index.html``, ``<log>.html``).
REPORT_PAGE = OutputKind("report page", _is_own_page)

#: The ``Software`` text of every PNG figure arenaloc saves (``savefig(..., metadata=...)``).
PNG_SOFTWARE = "arenaloc"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_software(path: str | Path) -> str | None:
    """The ``Software`` text chunk of a PNG file (before its image data, where matplotlib puts it), or None."""
    head = _head(Path(path), 65536)
    if not head.startswith(_PNG_MAGIC):
        return None
    i = len(_PNG_MAGIC)
    while i + 8 <= len(head):
        size, kind = struct.unpack(">I4s", head[i:i + 8])
        if kind == b"IDAT":
            return None
        if kind == b"tEXt":
            key, _, value = head[i + 8:i + 8 + size].partition(b"\0")
            if key == b"Software":
                return value.decode("latin-1")
        i += 12 + size
    return None


def _is_own_figure(path: Path) -> bool:
    software = png_software(path)
    if software == PNG_SOFTWARE:
        return True
    # Figures from before they were marked: matplotlib's, in a folder whose index is an arenaloc report.
    return software is not None and software.startswith("Matplotlib") and _is_own_page(path.parent / "index.html")


#: A PNG figure a report folder holds (calibrate's and tune's reports).
REPORT_FIGURE = OutputKind("report figure", _is_own_figure)
