"""The wire protocol of ``arenaloc live``: one reading per text line (full text: docs/live_protocol.md).

A line is comma-separated ASCII, easy to print from a microcontroller::

    AL1,<kind>,<t_s>,<value>,...[*HH]

* ``AL1``: protocol name and version (a receiver rejects other versions by reason).
* ``<kind>``: a stream name of :data:`arenaloc.log.STREAM_COLUMNS` (``gyro``, ``accel``, ``mag``,
  ``tof1`` ...), with that stream's columns and units as values; or ``gt`` (ground truth: x, y, z
  [m], qw, qx, qy, qz; recorded, never used by the filter); or ``pose`` (the start pose: x [m],
  y [m], yaw [rad], optionally the sensors' frame yaw offset [rad]).
* ``<t_s>``: when the reading was taken, on the robot's clock [s].
* ``*HH``: optional NMEA-style checksum, the XOR of the bytes between the start of the line and
  ``*``, two hex digits; when present it is checked.

Blank lines and lines starting with ``#`` are ignored. Anything else that does not parse is an
:class:`Invalid` reason, counted by the receiver, never fatal.
"""

from __future__ import annotations

import math
import re
from enum import Enum
from typing import NamedTuple

from ..log import STREAM_COLUMNS

#: First field of every line: protocol name and version.
VERSION_TAG = "AL1"
#: Longest line accepted [bytes]; longer ones are garbage (a burst without newlines).
MAX_LINE_BYTES = 512

TRUTH = "gt"
POSE = "pose"
#: Values per message kind (``pose`` takes 3 or 4).
FIELD_COUNTS: dict[str, tuple[int, ...]] = {**{k: (len(c),) for k, c in STREAM_COLUMNS.items()},
                                            TRUTH: (7,), POSE: (3, 4)}


#: A number as the protocol writes one: a decimal float, or nan / inf. Python's ``float`` also takes
#: ``1_0`` (as 10.0) and surrounding blanks, which no robot means.
_NUMBERS = re.compile(r"(?:,[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity))+", re.IGNORECASE)


class Invalid(Enum):
    """Why a received line was not a message."""

    NOT_TEXT = "not ASCII text"
    TOO_LONG = "line too long"
    BAD_VERSION = "not an AL1 line"
    UNKNOWN_KIND = "unknown kind"
    FIELD_COUNT = "wrong number of values"
    NOT_A_NUMBER = "value not a number"
    BAD_TIME = "time not finite"
    BAD_CHECKSUM = "checksum mismatch"


class Message(NamedTuple):
    """One parsed line: a reading, ground truth or the start pose (immutable; a named tuple,
    since one is built for every line received).

    Attributes
    ----------
    kind : str
        Stream name, ``gt`` or ``pose``.
    t_s : float
        Time on the robot's clock [s].
    values : tuple of float
        The kind's columns (:data:`FIELD_COUNTS`), in its units.
    """

    kind: str
    t_s: float
    values: tuple[float, ...]


def checksum(body: str) -> str:
    """The NMEA-style checksum of ``body``: XOR of its bytes, two upper-case hex digits."""
    c = 0
    for b in body.encode("ascii"):
        c ^= b
    return f"{c:02X}"


def format_message(message: Message, with_checksum: bool = False) -> str:
    """The protocol line (with newline) for ``message``; floats in shortest round-trip form, so a
    receiver gets bit-identical values."""
    body = ",".join([VERSION_TAG, message.kind, repr(float(message.t_s))] + [repr(float(v)) for v in message.values])
    return f"{body}*{checksum(body)}\n" if with_checksum else body + "\n"


def parse_line(raw: bytes) -> Message | Invalid | None:
    """Parse one received line; None for a blank or comment line."""
    if len(raw) > MAX_LINE_BYTES:
        return Invalid.TOO_LONG
    try:
        line = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        return Invalid.NOT_TEXT
    if not line or line.startswith("#"):
        return None
    star = line.rfind("*")
    if star >= 0:
        body, given = line[:star], line[star + 1:]
        if given.upper() != checksum(body):
            return Invalid.BAD_CHECKSUM
        line = body
    fields = line.split(",")
    if fields[0] != VERSION_TAG:
        return Invalid.BAD_VERSION
    if len(fields) < 3:
        return Invalid.FIELD_COUNT
    counts = FIELD_COUNTS.get(fields[1])
    if counts is None:
        return Invalid.UNKNOWN_KIND
    if len(fields) - 3 not in counts:
        return Invalid.FIELD_COUNT
    if _NUMBERS.fullmatch(line, len(fields[0]) + len(fields[1]) + 1) is None:
        return Invalid.NOT_A_NUMBER
    numbers = list(map(float, fields[2:]))
    if not math.isfinite(numbers[0]):
        return Invalid.BAD_TIME
    return Message(fields[1], numbers[0], tuple(numbers[1:]))
