"""The search space: which configuration numbers a tune may change, and over which range.

A parameter is a dotted configuration key (``process.jerk_psd_m2ps5``) with a range and a scale.
A key that passes through the tuple of ToF sensors without an index (``tof.sensors.noise_m``)
sets that field of every sensor to the one value; ``tof.sensors.1.noise_m`` sets one sensor's.
Integer fields (``gating.reacquire_after``) are searched over integers.

The default space (:data:`DEFAULT_SEARCH_SPACE`) spans x0.25..x4 of the shipped profile's
values on a log scale (x0.33..x4 for the chi-square gate, whose values below 4 reject good
readings). A TOML file (:func:`load_search_space`) replaces it::

    # every parameter: [low, high] (log scale), [low, high, "linear"], or a table
    [process]
    jerk_psd_m2ps5 = [5.0, 80.0]
    velocity_damping_tau_s = { low = 10.0, high = 400.0, log = true }
    [gating]
    chi2_gate = [4.0, 30.0, "linear"]

or, with ``include_defaults = true`` at the top, changes only the parameters it names in the
default space (and ``key = false`` drops one).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ..config import EstimatorConfig
from ..errors import InputError


@dataclass(frozen=True)
class Param:
    """One searched configuration number.

    Attributes
    ----------
    key : str
        Dotted configuration key; through ``tof.sensors`` without an index it sets every sensor.
    low, high : float
        Inclusive range.
    log : bool
        Search on a log scale (needs ``low > 0``).
    integer : bool
        Integer field: searched over the integers in the range.
    """

    key: str
    low: float
    high: float
    log: bool = True
    integer: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (study metadata, JSON)."""
        return {"key": self.key, "low": self.low, "high": self.high, "log": self.log, "integer": self.integer}


@dataclass(frozen=True)
class SearchSpace:
    """An ordered tuple of :class:`Param` (the order is the order Optuna samples them in)."""

    params: tuple[Param, ...]

    def __iter__(self):
        return iter(self.params)

    def __len__(self) -> int:
        return len(self.params)

    @property
    def keys(self) -> tuple[str, ...]:
        """The parameters' dotted keys."""
        return tuple(p.key for p in self.params)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """``{key: {low, high, log, integer}}`` (stored with the study to check a resume)."""
        return {p.key: {k: v for k, v in p.to_dict().items() if k != "key"} for p in self.params}

    def suggest(self, trial) -> dict[str, float]:  # noqa: ANN001 - optuna.Trial
        """Sample every parameter from an Optuna trial."""
        out: dict[str, float] = {}
        for p in self.params:
            if p.integer:
                out[p.key] = trial.suggest_int(p.key, int(p.low), int(p.high), log=p.log)
            else:
                out[p.key] = trial.suggest_float(p.key, p.low, p.high, log=p.log)
        return out

    def values_of(self, config: EstimatorConfig) -> dict[str, float]:
        """The config's own value of each parameter, clipped into its range (e.g. the base trial).

        A key that sets several fields (every ToF sensor) takes their mean.
        """
        data = config.model_dump(mode="json")
        out: dict[str, float] = {}
        for p in self.params:
            vals = _get(data, p.key.split("."), p.key)
            v = sum(vals) / len(vals)
            v = min(max(v, p.low), p.high)
            out[p.key] = int(round(v)) if p.integer else float(v)
        return out


#: The default search space: ranges around the shipped profile's values (documented in docs/tuning.md).
DEFAULT_SEARCH_SPACE = SearchSpace((
    Param("process.jerk_psd_m2ps5", 5.0, 80.0),                 # shipped 20
    Param("process.yaw_accel_psd_rad2ps3", 0.005, 0.08),        # shipped 0.02
    Param("process.velocity_damping_tau_s", 25.0, 400.0),       # shipped 100
    Param("process.gyro_bias_psd_rad2ps3", 2.5e-8, 4e-7),       # shipped 1e-7
    Param("accel.noise_mps2", 0.15, 2.4),                       # shipped 0.6
    Param("tof.sensors.noise_m", 0.0026, 0.042),                # shipped 0.0103-0.0106, all three sensors
    Param("gating.chi2_gate", 4.0, 48.0),                       # shipped 16
    Param("stillness.max_gyro_radps", 0.0075, 0.12),            # shipped 0.03
    Param("stillness.max_accel_mps2", 0.075, 1.2),              # shipped 0.3
))


def _get(node: Any, parts: list[str], key: str) -> list[Any]:
    """Every value a dotted key reaches in a config dump (several through a list without an index)."""
    if not parts:
        return [node]
    head, rest = parts[0], parts[1:]
    if isinstance(node, list):
        if head.isdigit():
            i = int(head)
            if i >= len(node):
                raise KeyError(f"{key}: index {i} out of range (there are {len(node)})")
            return _get(node[i], rest, key)
        if not node:
            raise KeyError(f"{key}: the list is empty")
        return [v for item in node for v in _get(item, parts, key)]
    if isinstance(node, dict):
        if head not in node:
            raise KeyError(f"{key}: no such configuration key ({head!r})")
        return _get(node[head], rest, key)
    raise KeyError(f"{key}: {head!r} is inside a value, not a section")


def _set(node: Any, parts: list[str], value: Any) -> None:
    head, rest = parts[0], parts[1:]
    if isinstance(node, list):
        if head.isdigit():
            target = node[int(head)]
            if rest:
                _set(target, rest, value)
            else:
                node[int(head)] = value
            return
        for item in node:
            _set(item, parts, value)
        return
    if rest:
        _set(node[head], rest, value)
    else:
        node[head] = value


def apply_params(base: EstimatorConfig, params: Mapping[str, float]) -> EstimatorConfig:
    """``base`` with each dotted key set to its value (validated like a config file)."""
    data = base.model_dump(mode="json")
    for key, value in params.items():
        _get(data, key.split("."), key)  # KeyError for an unknown key
        _set(data, key.split("."), value)
    return EstimatorConfig.model_validate(data)


def _check_param(p: Param, base: EstimatorConfig, source: str | Path) -> Param:
    data = base.model_dump(mode="json")
    try:
        values = _get(data, p.key.split("."), p.key)
    except KeyError as exc:
        raise InputError(source, str(exc.args[0])) from None
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in values):
        raise InputError(source, f"{p.key}: not a number in the configuration, cannot be tuned")
    integer = all(isinstance(v, int) for v in values)
    if not (math.isfinite(p.low) and math.isfinite(p.high)):
        raise InputError(source, f"{p.key}: range must be finite, got [{p.low}, {p.high}]")
    if not p.low < p.high:
        raise InputError(source, f"{p.key}: low must be below high, got [{p.low}, {p.high}]")
    if p.log and p.low <= 0:
        raise InputError(source, f"{p.key}: a log-scale range needs low > 0, got {p.low} (or use \"linear\")")
    if integer and (p.low != int(p.low) or p.high != int(p.high)):
        raise InputError(source, f"{p.key}: an integer setting needs integer bounds, got [{p.low}, {p.high}]")
    for end in (p.low, p.high):
        try:
            apply_params(base, {p.key: int(end) if integer else end})
        except ValidationError as exc:
            raise InputError(source, f"{p.key}: {end} is not a valid value: {exc.errors()[0]['msg']}") from None
    return Param(p.key, float(p.low), float(p.high), p.log, integer)


def check_space(space: SearchSpace | Iterable[Param], base: EstimatorConfig,
                source: str | Path = "search space") -> SearchSpace:
    """Validate every parameter against ``base`` (key exists, is a number, range valid at both ends)."""
    params = tuple(_check_param(p, base, source) for p in space)
    if not params:
        raise InputError(source, "the search space is empty")
    keys = [p.key for p in params]
    if len(set(keys)) != len(keys):
        raise InputError(source, f"parameter listed twice: {sorted({k for k in keys if keys.count(k) > 1})}")
    return SearchSpace(params)


def _is_spec(value: Any) -> bool:
    return isinstance(value, list) or (isinstance(value, dict) and ("low" in value or "high" in value)) \
        or isinstance(value, bool)


def _flatten(data: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in data.items():
        key = f"{prefix}{k}"
        if _is_spec(v):
            out.append((key, v))
        elif isinstance(v, dict):
            if not v:
                raise ValueError(f"{key}: empty table")
            out.extend(_flatten(v, key + "."))
        else:
            raise ValueError(f"{key}: expected [low, high], [low, high, \"log\"|\"linear\"] or "
                             f"{{ low = .., high = .., log = .. }}, got {v!r}")
    return out


def _number(key: str, what: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{key}: {what} must be a number, got {v!r}")
    return float(v)


def _param_from_spec(key: str, spec: Any) -> Param:
    if isinstance(spec, list):
        if len(spec) not in (2, 3):
            raise ValueError(f"{key}: expected [low, high] or [low, high, \"log\"|\"linear\"], got {spec!r}")
        log = True
        if len(spec) == 3:
            if spec[2] in ("log", True):
                log = True
            elif spec[2] in ("linear", False):
                log = False
            else:
                raise ValueError(f"{key}: scale must be \"log\" or \"linear\", got {spec[2]!r}")
        return Param(key, _number(key, "low", spec[0]), _number(key, "high", spec[1]), log)
    unknown = set(spec) - {"low", "high", "log"}
    if unknown:
        raise ValueError(f"{key}: unknown field(s) {sorted(unknown)} (use low, high, log)")
    if "low" not in spec or "high" not in spec:
        raise ValueError(f"{key}: needs both low and high")
    log = spec.get("log", True)
    if not isinstance(log, bool):
        raise ValueError(f"{key}: log must be true or false, got {log!r}")
    return Param(key, _number(key, "low", spec["low"]), _number(key, "high", spec["high"]), log)


def parse_search_space(data: dict[str, Any], base: EstimatorConfig, source: str | Path = "search space",
                       default: SearchSpace = DEFAULT_SEARCH_SPACE) -> SearchSpace:
    """A search space from the dict of a ``--params`` TOML file (see the module docstring)."""
    data = dict(data)
    include = data.pop("include_defaults", False)
    if not isinstance(include, bool):
        raise InputError(source, f"include_defaults must be true or false, got {include!r}")
    try:
        entries = _flatten(data)
        drops = {k for k, v in entries if v is False}
        bad_bool = [k for k, v in entries if v is True]
        if bad_bool:
            raise ValueError(f"{bad_bool[0]}: true is not a range (false drops a default parameter)")
        if drops and not include:
            raise ValueError(f"{sorted(drops)[0]} = false drops a default parameter: only with include_defaults = true")
        given = {k: _param_from_spec(k, v) for k, v in entries if v is not False}
    except ValueError as exc:
        raise InputError(source, str(exc)) from None
    if include:
        unknown_drops = drops - set(default.keys)
        if unknown_drops:
            raise InputError(source, f"{sorted(unknown_drops)[0]} = false: not in the default search space")
        params = [given.pop(p.key, p) for p in default if p.key not in drops] + list(given.values())
    else:
        params = list(given.values())
    return check_space(params, base, source)


def load_search_space(path: str | Path, base: EstimatorConfig) -> SearchSpace:
    """Read a ``--params`` TOML file (one-line :class:`InputError` naming the file on any problem)."""
    from ..config import read_toml

    path = Path(path)
    return parse_search_space(read_toml(path), base, path)
