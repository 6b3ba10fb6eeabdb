"""Time histories ``f(t)`` for boundary loads: constant, Ricker, Gaussian, ramp, table.

In a job file a history is a bare number (constant) or an inline table::

    vy = -1.0                                                    # constant
    vy = { type = "constant", value = -1.0 }
    ty = { type = "ricker", amplitude = 1e6, frequency = 1e5, delay = 1.5e-5 }
    ty = { type = "gaussian", amplitude = 1e6, width = 1e-6, delay = 4e-6 }
    vx = { type = "ramp", value = 1.0, rise = 1e-6 }
    vx = { type = "table", t = [0, 1e-6, 2e-6], value = [0, 1, 1] }

Units: ``t``, ``delay``, ``width``, ``rise`` in s; ``frequency`` in Hz; amplitudes/values in
the unit of the component (m/s for velocities, Pa for tractions).

Formulas (``tau = t - delay``):

* ricker:   ``A (1 - 2 pi^2 f^2 tau^2) exp(-pi^2 f^2 tau^2)``; peak ``A`` at ``t = delay``;
            optional ``period`` > 0: a train of such pulses at delay + m period, m >= 0;
  ``delay`` defaults to ``1.5 / f``.
* gaussian: ``A exp(-tau^2 / (2 width^2))``; ``delay`` defaults to ``4 width``.
* ramp:     ``0`` for ``t <= 0``, ``value * t / rise`` for ``0 < t < rise``, ``value`` after.
* table:    piecewise-linear through ``(t[i], value[i])``; ``value[0]`` before ``t[0]``,
  ``value[-1]`` after ``t[-1]``.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from .errors import JobError, did_you_mean, type_name
from .fields import check_range, expect_float, expect_str, fmt_num, join, unknown_key_error

__all__ = ["History", "HISTORY_KINDS", "HISTORY_PARAMS", "parse_history"]


@dataclass(frozen=True)
class _Param:
    name: str
    unit: str = ""
    gt: float | None = None
    array: bool = False
    default: Callable[[dict], float] | None = None


_SPECS: dict[str, tuple[_Param, ...]] = {
    "constant": (_Param("value"),),
    "ricker": (_Param("amplitude"), _Param("frequency", "Hz", gt=0),
               _Param("delay", "s", default=lambda p: 1.5 / p["frequency"]),
               _Param("period", "s", default=lambda p: 0.0)),
    "gaussian": (_Param("amplitude"), _Param("width", "s", gt=0),
                 _Param("delay", "s", default=lambda p: 4.0 * p["width"])),
    "ramp": (_Param("value"), _Param("rise", "s", gt=0)),
    "table": (_Param("t", "s", array=True), _Param("value", array=True)),
}

HISTORY_KINDS: tuple[str, ...] = tuple(_SPECS)
"""The allowed ``type`` values of a history table."""
HISTORY_PARAMS: dict[str, tuple[str, ...]] = {k: tuple(p.name for p in v)
                                              for k, v in _SPECS.items()}
"""Parameter names of each history type (besides ``type``)."""


def _number_array(raw: Any, path: str) -> tuple[float, ...]:
    if not isinstance(raw, list):
        raise JobError(f"expected an array of numbers, got {type_name(raw)}", key=path,
                       value=raw)
    return tuple(expect_float(v, join(path, i)) for i, v in enumerate(raw))


def _validate(kind: str, raw: Mapping[str, Any], path: str) -> tuple[tuple[str, Any], ...]:
    """Check the parameters of a history of ``kind``; fill defaults; return the canonical
    ``((name, value), ...)`` in spec order.  Raises JobError keyed under ``path``."""
    spec = _SPECS[kind]
    allowed = ("type",) + tuple(p.name for p in spec)
    for name in raw:
        if name not in allowed:
            raise unknown_key_error(path, name, allowed, note=f" for history type '{kind}'")
    values: dict[str, Any] = {}
    for p in spec:
        key = join(path, p.name)
        if p.name not in raw:
            if p.default is None:
                raise JobError("required key missing", key=key)
            values[p.name] = p.default(values)
            continue
        if p.array:
            values[p.name] = _number_array(raw[p.name], key)
        else:
            values[p.name] = expect_float(raw[p.name], key)
            if p.gt is not None:
                check_range(values[p.name], key, gt=p.gt, shown=raw[p.name])
    if kind == "ricker" and values["period"] < 0:
        raise JobError("must be >= 0 (0: a single pulse)", key=join(path, "period"),
                       value=values["period"])
    if kind == "table":
        t, v = values["t"], values["value"]
        if len(t) < 2:
            raise JobError("needs at least 2 points", key=join(path, "t"), value=list(t))
        if len(v) != len(t):
            raise JobError(f"must have the same length as t ({len(t)}), got {len(v)}",
                           key=join(path, "value"), value=list(v))
        for i in range(1, len(t)):
            if not t[i] > t[i - 1]:
                raise JobError(f"must be strictly increasing (t[{i}] = {fmt_num(t[i])} <= "
                               f"t[{i - 1}] = {fmt_num(t[i - 1])})", key=join(path, "t"),
                               value=list(t))
    return tuple((p.name, values[p.name]) for p in spec)


def _make_eval(kind: str, p: dict[str, Any]) -> Callable[[float], float]:
    """Closure evaluating the history with all constants precomputed."""
    exp = math.exp
    if kind == "constant":
        value = p["value"]
        return lambda t: value
    if kind == "ricker":
        amp, delay, period = p["amplitude"], p["delay"], p["period"]
        a = (math.pi * p["frequency"]) ** 2
        reach = 5.0 / p["frequency"]          # the pulse is < 1e-20 of its peak beyond

        def ricker(t: float) -> float:
            x = a * (t - delay) ** 2
            return amp * (1.0 - 2.0 * x) * exp(-x)

        if period <= 0.0:                     # 0 (the default): a single pulse
            return ricker

        def ricker_train(t: float) -> float:
            # pulses at delay + m period, m = 0, 1, ...; only those within reach of t
            m_lo = max(0, math.ceil((t - delay - reach) / period))
            m_hi = math.floor((t - delay + reach) / period)
            return sum(ricker(t - m * period) for m in range(m_lo, m_hi + 1))
        return ricker_train
    if kind == "gaussian":
        amp, delay = p["amplitude"], p["delay"]
        c = 1.0 / (2.0 * p["width"] ** 2)
        return lambda t: amp * exp(-c * (t - delay) ** 2)
    if kind == "ramp":
        value, rise = p["value"], p["rise"]
        slope = value / rise

        def ramp(t: float) -> float:
            if t <= 0.0:
                return 0.0
            return value if t >= rise else slope * t
        return ramp
    if kind == "table":
        ts, vs = p["t"], p["value"]
        slopes = tuple((vs[i + 1] - vs[i]) / (ts[i + 1] - ts[i]) for i in range(len(ts) - 1))
        t_first, t_last, v_first, v_last = ts[0], ts[-1], vs[0], vs[-1]

        def table(t: float) -> float:
            if t <= t_first:
                return v_first
            if t >= t_last:
                return v_last
            i = bisect.bisect_right(ts, t) - 1
            return vs[i] + slopes[i] * (t - ts[i])
        return table
    raise AssertionError(kind)  # pragma: no cover


@dataclass(frozen=True)
class History:
    """A scalar function of time, ``h(t)`` (``t`` in s), immutable and hashable.

    ``kind`` is one of :data:`HISTORY_KINDS`; ``params`` is the canonical tuple of
    ``(name, value)`` pairs in spec order with defaults filled (table arrays are tuples).
    Construct directly with a dict or pairs, e.g. ``History("ricker", {"amplitude": 1.0,
    "frequency": 1e5})`` (missing defaults are filled; bad values raise ValueError), or
    ``History.constant(0.0)``.  Calling is pure Python, a fraction of a microsecond.
    Pickles (for MPI broadcast) by ``(kind, params)``.
    """

    kind: str
    params: tuple[tuple[str, Any], ...] = ()
    _eval: Callable[[float], float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in _SPECS:
            raise ValueError(f"unknown history kind {self.kind!r}; allowed: "
                             + ", ".join(HISTORY_KINDS))
        raw = dict(self.params)
        raw = {k: (list(v) if isinstance(v, tuple) else v) for k, v in raw.items()}
        try:
            canon = _validate(self.kind, raw, "history")
        except JobError as err:
            raise ValueError(str(err)) from None
        object.__setattr__(self, "params", canon)
        try:
            evaluate = _make_eval(self.kind, dict(canon))
        except (OverflowError, ZeroDivisionError):
            raise ValueError(f"history: {self.kind} parameters out of the float range "
                             "(its constants overflow)") from None
        object.__setattr__(self, "_eval", evaluate)

    @classmethod
    def constant(cls, value: float) -> "History":
        """``h(t) = value``."""
        return cls("constant", (("value", float(value)),))

    def __call__(self, t: float) -> float:
        """Value at time ``t`` (s)."""
        return self._eval(t)

    def param(self, name: str) -> Any:
        """One parameter by name (KeyError if the kind has no such parameter)."""
        for key, value in self.params:
            if key == name:
                return value
        raise KeyError(name)

    def as_dict(self) -> dict[str, Any]:
        """``{"type": kind, **params}``: the inline-table form of this history."""
        return {"type": self.kind, **{k: (list(v) if isinstance(v, tuple) else v)
                                      for k, v in self.params}}

    def describe(self) -> str:
        """One-line human description, e.g. ``ricker(amplitude=1, frequency=1e+05 Hz,
        delay=1.5e-05 s)``."""
        if self.kind == "constant":
            return f"constant {self.param('value'):g}"
        units = {p.name: p.unit for p in _SPECS[self.kind]}
        parts = []
        for name, value in self.params:
            if isinstance(value, tuple):
                parts.append(f"{name}=[{len(value)} points]")
            else:
                unit = f" {units[name]}" if units[name] else ""
                parts.append(f"{name}={value:g}{unit}")
        return f"{self.kind}({', '.join(parts)})"

    def __reduce__(self):
        return (History, (self.kind, self.params))


def parse_history(raw: Any, path: str) -> History:
    """A :class:`History` from a job-file value (bare number or inline table) at ``path``."""
    if isinstance(raw, dict):
        if "type" not in raw:
            raise JobError("required key missing (history tables need type = "
                           + " | ".join(f'"{k}"' for k in HISTORY_KINDS) + ")",
                           key=join(path, "type"))
        kind_raw = raw["type"]
        if isinstance(kind_raw, str) and kind_raw not in _SPECS:
            hint = did_you_mean(kind_raw, HISTORY_KINDS)
            hint = f" (did you mean '{hint}'?)" if hint else ""
            raise JobError(f"unknown history type{hint}; allowed: {', '.join(HISTORY_KINDS)}",
                           key=join(path, "type"), value=kind_raw)
        kind = expect_str(kind_raw, join(path, "type"), choices=HISTORY_KINDS)
        params = _validate(kind, raw, path)
        try:
            return History(kind, params)
        except ValueError:
            raise JobError(f"parameters of this {kind} history are out of the float range "
                           "(e.g. a frequency whose square overflows, a width whose square "
                           "underflows to 0)", key=path, value=raw) from None
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise JobError(f"expected a number or a history table {{ type = ... }}, got "
                       f"{type_name(raw)}", key=path, value=raw)
    return History.constant(expect_float(raw, path))

