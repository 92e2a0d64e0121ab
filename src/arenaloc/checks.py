"""Checks of the values handed to the public Python API: numbers are numbers, times are finite.

Python converts too much: ``float("1.0")`` is 1.0, ``float(True)`` is 1.0, ``np.asarray(["0"],
dtype=float)`` is ``[0.0]``; a string reading was applied and a string start pose accepted. The
public entry points (:class:`arenaloc.estimator.filter.Estimator` and its late-tolerant wrapper,
:class:`arenaloc.estimator.start.Start`, :class:`arenaloc.log.Stream` and
:class:`arenaloc.log.SensorLog`) take their arguments through these, once, at the boundary; the
compiled kernels behind them see only floats.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

#: Array kinds that hold numbers (signed, unsigned integers, floats); not bool, text or objects.
NUMERIC_KINDS = "iuf"


def as_number(value: object, what: str) -> float:
    """``value`` as a float; a ``TypeError`` naming ``what`` for a string, bytes, a bool, None or any
    other non-number (a 0-d numeric array counts as its number)."""
    if type(value) is float:  # the common case, first: a live reading passes here several times
        return value
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in NUMERIC_KINDS:
        return float(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{what} must be a number, got {value!r}")
    return float(value)


def as_time(value: object, what: str = "t_s") -> float:
    """A time [s]: :func:`as_number`, and finite (a ``ValueError`` otherwise)."""
    t = as_number(value, what)
    if not math.isfinite(t):  # a NaN time was recorded as a 'non-finite' reading: no place in time
        raise ValueError(f"{what} must be finite, got {t}")
    return t


def as_sensor(value: object, n_sensors: int) -> int:
    """A ToF sensor index into a config's ``n_sensors`` rangefinders, as an int: a ``TypeError`` for
    anything but an integer (1.5 was sensor 1, True sensor 1), a ``ValueError`` for one outside
    ``0 .. n_sensors - 1`` (the filter and its late-tolerant wrapper refuse it alike, the wrapper
    before a rewind would replay it)."""
    if type(value) is not int:  # the common case skips the isinstance checks: a live reading passes here
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"ToF sensor must be an integer index, got {value!r}")
        value = int(value)
    if not 0 <= value < n_sensors:
        raise ValueError(f"ToF sensor {value} not in the config (it has {n_sensors})")
    return value


def as_axes(values: object, what: str) -> tuple[float, float, float]:
    """A three-axis reading as three floats: a ``ValueError`` for another length (a 2-D list is one
    row long), a ``TypeError`` for a scalar, a string or an element that is no number."""
    if type(values) is list or type(values) is tuple:  # the live path's: three floats, checked by type alone
        if len(values) == 3 and type(values[0]) is float and type(values[1]) is float and type(values[2]) is float:
            return values[0], values[1], values[2]
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise TypeError(f"{what} must be 3 numbers (board axes x, y, z), got {values!r}")
    if len(values) != 3:
        raise ValueError(f"{what} must be 3 numbers (board axes x, y, z), got {values!r}")
    try:
        a, b, c = (as_number(v, what) for v in values)
    except TypeError:
        raise TypeError(f"{what} must be 3 numbers (board axes x, y, z), got {values!r}") from None
    return a, b, c


def as_numeric_array(values: object, what: str) -> np.ndarray:
    """``values`` as a float array; a ``TypeError`` naming ``what`` when it holds text, bools or
    objects (``np.asarray(["0.1"], dtype=float)`` would have converted the text)."""
    a = np.asarray(values)
    if a.dtype.kind not in NUMERIC_KINDS and a.size:
        raise TypeError(f"{what} must be numbers, got an array of {a.dtype} (e.g. {a.reshape(-1)[0]!r})")
    return a.astype(float)
