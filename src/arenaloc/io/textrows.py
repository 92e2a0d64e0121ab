"""Rows of floats as text, compiled: the bytes ``"%.Nf"`` / ``"%.Ng"`` formatting writes, without
formatting each number in Python.

A 1 h log's estimate CSV and TUM files are 19 million numbers, too many to format one by one
in Python. Here each number is rounded to its decimal digits with float arithmetic where that
is provably the correctly rounded result Python's ``%`` (and C's ``printf``) gives: the value
scaled by an exact power of ten, one rounding, is farther than one unit in its last place from a
rounding tie. A row holding a number where it is not (about one in a million), or a NaN, an
infinity or a magnitude beyond the exact range, is formatted by Python's ``%`` instead. The output
is the same bytes, checked against ``%`` in the tests on millions of values, ties, powers of ten
and signed zeros.
"""

from __future__ import annotations

import math
import re

import numpy as np
from numba import njit

_FORMAT = re.compile(r"%\.(\d+)([fg])")

#: Powers of ten that float64 holds exactly: 10^0 .. 10^22 (converted from integers, so exact).
_EXACT_POW10 = 22
_POW10 = np.array([float(10**i) for i in range(_EXACT_POW10 + 1)])

#: Bytes a number takes at most (sign, 17 digits, point, 12 decimals; or the exponent form).
_MAX_NUMBER_BYTES = 32


def format_rows(rows: np.ndarray, fmt: str, delimiter: str) -> str | None:
    """``"".join(delimiter.join(fmt % v for v in row) + "\\n" for row in rows)``, compiled, or None
    when ``fmt`` is not one this handles (``%.Nf`` with N <= 12, ``%.Ng`` with 2 <= N <= 15)."""
    m = _FORMAT.fullmatch(fmt)
    if m is None or len(delimiter) != 1 or not delimiter.isascii():
        return None
    precision, general = int(m.group(1)), m.group(2) == "g"
    if (not general and precision > 12) or (general and not 2 <= precision <= 15):
        return None
    rows = np.ascontiguousarray(np.atleast_2d(np.asarray(rows, dtype=np.float64)))
    n, k = rows.shape
    if n == 0 or k == 0:
        return None
    out = np.empty(n * k * (_MAX_NUMBER_BYTES + 1) + 64, dtype=np.uint8)  # + scratch for the last number
    row_end = np.empty(n, dtype=np.int64)
    slow = np.zeros(n, dtype=np.bool_)
    used = _format_table(rows, precision, general, ord(delimiter), out, row_end, slow)
    text = out[:used].tobytes()
    if not slow.any():
        return text
    # Rows with a number the compiled rounding cannot vouch for: Python's own formatting.
    line = delimiter.join([fmt] * k) + "\n"
    pieces, at = [], 0
    for i in np.flatnonzero(slow):
        pieces += [text[at:row_end[i]], (line % tuple(rows[i].tolist())).encode("ascii")]
        at = int(row_end[i])
    pieces.append(text[at:])
    return b"".join(pieces)


@njit(cache=True)
def _doubtful(scaled: float) -> bool:
    """Whether ``rint(scaled)`` may not be the rounding of the exact value ``scaled`` approximates
    (within half a unit in its last place): within one unit in the last place of a tie."""
    mantissa, exponent = math.frexp(scaled)
    ulp = math.ldexp(1.0, exponent - 53)
    return abs(scaled - math.floor(scaled) - 0.5) <= ulp


#: "00" .. "99" as ASCII pairs: two digits per division.
_PAIRS = np.array([list(f"{i:02d}".encode()) for i in range(100)], dtype=np.uint8).reshape(-1)


@njit(cache=True)
def _put_digits(out: np.ndarray, at: int, n: int, count: int) -> int:
    """The ``count`` lowest decimal digits of ``n`` at ``out[at:]``; returns the next position."""
    i = at + count
    while i - at >= 2:
        q = n // 100
        r = 2 * (n - 100 * q)
        out[i - 2], out[i - 1] = _PAIRS[r], _PAIRS[r + 1]
        n = q
        i -= 2
    if i > at:
        out[at] = 48 + n % 10
    return at + count


@njit(cache=True)
def _put_fixed(out: np.ndarray, at: int, v: float, precision: int) -> int:
    """``"%.{precision}f" % v`` at ``out[at:]``; -1 if the rounding is not provably right."""
    a = abs(v)
    if not a < 2.0**53 / _POW10[precision]:  # NaN, inf, or beyond the exact range
        return -1
    scaled = a * _POW10[precision]
    if _doubtful(scaled):
        return -1
    n = np.int64(np.rint(scaled))
    if math.copysign(1.0, v) < 0:
        out[at] = 45  # '-', also for -0.0 and what rounds to zero, as printf
        at += 1
    unit = np.int64(10) ** precision
    ip, fp = n // unit, n % unit
    width = 1
    while ip >= np.int64(10) ** width:
        width += 1
    at = _put_digits(out, at, ip, width)
    if precision:
        out[at] = 46  # '.'
        at = _put_digits(out, at + 1, fp, precision)
    return at


@njit(cache=True)
def _put_general(out: np.ndarray, at: int, v: float, P: int) -> int:
    """``"%.{P}g" % v`` at ``out[at:]`` (C99 7.21.6.1: the exponent ``X`` of the value rounded to
    ``P`` significant digits picks fixed notation with ``P - 1 - X`` decimals when
    ``-4 <= X < P``, else exponent notation; trailing zeros removed); -1 if the rounding is not
    provably right."""
    if not math.isfinite(v):
        return -1
    if math.copysign(1.0, v) < 0:
        out[at] = 45
        at += 1
    a = abs(v)
    if a == 0.0:
        out[at] = 48
        return at + 1
    X = int(math.floor(math.log10(a)))
    n = np.int64(0)
    for _ in range(3):  # log10 can be one off near a power of ten, and rounding can carry into one
        shift = P - 1 - X
        if abs(shift) > _EXACT_POW10:
            return -1
        # One rounding: a product with, or a quotient by, an exact power of ten.
        scaled = a * _POW10[shift] if shift >= 0 else a / _POW10[-shift]
        if _doubtful(scaled):
            return -1
        r = np.rint(scaled)
        if r < _POW10[P - 1]:
            X -= 1
        elif r >= _POW10[P]:
            X += 1
        else:
            n = np.int64(r)
            break
    else:
        return -1
    kept = P
    while kept > 1 and n % 10 == 0:  # trailing zeros go
        n //= 10
        kept -= 1
    # The digits first go to scratch space past this number's text (the buffer has room), then
    # into place: copies forward to lower positions, so an overlap is harmless.
    digits = at + 24
    _put_digits(out, digits, n, kept)
    if -4 <= X < P:
        if X < 0:
            out[at], out[at + 1] = 48, 46  # "0."
            at += 2
            for _ in range(-X - 1):
                out[at] = 48
                at += 1
            for i in range(kept):
                out[at + i] = out[digits + i]
            return at + kept
        for i in range(X + 1):
            out[at + i] = out[digits + i] if i < kept else 48
        at += X + 1
        if kept > X + 1:
            out[at] = 46
            at += 1
            for i in range(X + 1, kept):
                out[at] = out[digits + i]
                at += 1
        return at
    out[at] = out[digits]
    at += 1
    if kept > 1:
        out[at] = 46
        at += 1
        for i in range(1, kept):
            out[at] = out[digits + i]
            at += 1
    out[at] = 101  # 'e'
    out[at + 1] = 45 if X < 0 else 43
    e = abs(X)
    return _put_digits(out, at + 2, e, 3 if e >= 100 else 2)


@njit(cache=True, nogil=True)  # arrays only: another thread (the .mat being written) runs meanwhile
def _format_table(rows: np.ndarray, precision: int, general: bool, delimiter: int, out: np.ndarray,
                  row_end: np.ndarray, slow: np.ndarray) -> int:
    """Each row's numbers, ``delimiter`` between them and a newline after, into ``out``; a row
    with a number that cannot be vouched for is left out and flagged in ``slow``. ``row_end``:
    where each row's text ends. Returns the bytes written."""
    at = 0
    n, k = rows.shape
    for i in range(n):
        start = at
        for j in range(k):
            at = _put_general(out, at, rows[i, j], precision) if general else _put_fixed(out, at, rows[i, j], precision)
            if at < 0:
                break
            out[at] = delimiter if j < k - 1 else 10
            at += 1
        if at < 0:
            slow[i] = True
            at = start
        row_end[i] = at
    return at
