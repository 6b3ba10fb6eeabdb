"""Typed, strict readers for parsed TOML values, each raising a one-line :class:`JobError`
that names the key path.

Rules (the same everywhere in a job file):

* booleans are never numbers;
* an ``int`` is accepted where a float is expected (converted to float);
* a ``float`` is NOT accepted where an int is expected (``steps = 10.0`` is an error);
* numbers must be finite unless a reader is told otherwise (``allow_inf``);
* every table rejects unknown keys, with a did-you-mean and the allowed list.

The errors raised here carry no ``source``; :func:`hpc_mca.config.parse_job` adds it.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

from .errors import JobError, did_you_mean, type_name

__all__ = ["MISSING", "Table", "join", "expect_float", "expect_int", "expect_str",
           "expect_bool", "check_range", "fmt_num", "unknown_key_error"]


class _Missing:
    def __repr__(self) -> str:
        return "MISSING"


MISSING: Any = _Missing()
"""Sentinel: "no default, the key is required"."""


def join(path: str, key: str | int) -> str:
    """Child key path: ``join("materials", 0) -> "materials[0]"``, ``join("time", "end")
    -> "time.end"``, ``join("", "time") -> "time"``."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def fmt_num(x: float) -> str:
    """Short display of a number in a message (``0.5``, ``1.0``, ``2.1e+11``)."""
    if isinstance(x, int) and not isinstance(x, bool):
        return str(x)
    text = repr(float(x))
    return text if len(text) <= 12 else f"{x:.6g}"


# --------------------------------------------------------------------------- scalars
def expect_float(value: Any, path: str, *, allow_inf: bool = False) -> float:
    """``value`` as a float; ints are converted; bools, strings, ... are errors."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise JobError(f"expected a number (float), got {type_name(value)}", key=path, value=value)
    try:
        out = float(value)
    except OverflowError:
        raise JobError("number too large", key=path, value=value) from None
    if math.isnan(out) or (math.isinf(out) and not allow_inf):
        raise JobError("must be a finite number", key=path, value=value)
    return out


INT64_MAX = 2**63 - 1


def expect_int(value: Any, path: str) -> int:
    """``value`` as an int; floats (even ``10.0``) and bools are errors, and so are
    integers outside the 64-bit range (TOML's integers are 64-bit; Python's parser reads
    longer ones, which would overflow later in numpy and HDF5)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise JobError(f"expected an integer, got {type_name(value)}", key=path, value=value)
    if not -INT64_MAX - 1 <= value <= INT64_MAX:
        raise JobError("integer out of the 64-bit range (at most 2**63 - 1)", key=path,
                       value=value)
    return int(value)


def expect_str(value: Any, path: str, *, choices: Sequence[str] | None = None,
               nonempty: bool = True) -> str:
    """``value`` as a str; with ``choices``, it must be one of them."""
    if not isinstance(value, str):
        raise JobError(f"expected a string, got {type_name(value)}", key=path, value=value)
    if choices is not None and value not in choices:
        hint = did_you_mean(value, choices)
        hint = f" (did you mean '{hint}'?)" if hint else ""
        allowed = ", ".join(f"'{c}'" for c in choices)
        raise JobError(f"must be one of {allowed}{hint}", key=path, value=value)
    if nonempty and not value.strip():
        raise JobError("must not be empty", key=path, value=value)
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in value):
        raise JobError("must not contain line breaks or control characters", key=path,
                       value=value)
    return value


def expect_bool(value: Any, path: str) -> bool:
    """``value`` as a bool (TOML ``true`` / ``false`` only)."""
    if not isinstance(value, bool):
        raise JobError(f"expected a boolean (true or false), got {type_name(value)}",
                       key=path, value=value)
    return value


def check_range(x: float, path: str, *, gt: float | None = None, ge: float | None = None,
                lt: float | None = None, le: float | None = None, why: str = "",
                shown: Any = None) -> float:
    """Check ``x`` against the given bounds; the message states the allowed range,
    e.g. ``must be > 0``, ``must be in (-1, 0.5)``, ``must be in (0, 1.0] (why)``."""
    ok = ((gt is None or x > gt) and (ge is None or x >= ge)
          and (lt is None or x < lt) and (le is None or x <= le))
    if ok:
        return x
    lo = gt if gt is not None else ge
    hi = lt if lt is not None else le
    if lo is not None and hi is not None:
        text = (f"must be in {'(' if gt is not None else '['}{fmt_num(lo)}, "
                f"{fmt_num(hi)}{')' if lt is not None else ']'}")
    elif lo is not None:
        text = f"must be {'>' if gt is not None else '>='} {fmt_num(lo)}"
    else:
        text = f"must be {'<' if lt is not None else '<='} {fmt_num(hi)}"
    if why:
        text += f" ({why})"
    raise JobError(text, key=path, value=x if shown is None else shown)


def unknown_key_error(path: str, key: str, allowed: Sequence[str], note: str = "") -> JobError:
    """``<path>.<key>: unknown key (did you mean 'x'?); allowed: a, b, c``."""
    hint = did_you_mean(key, allowed)
    hint = f" (did you mean '{hint}'?)" if hint else ""
    return JobError(f"unknown key{note}{hint}; allowed: {', '.join(allowed)}",
                    key=join(path, key))


# --------------------------------------------------------------------------- tables
class Table:
    """A parsed TOML table plus its key path, with strict typed getters.

    ``Table(data, "materials[0]").number("density", gt=0)`` returns a float or raises a
    :class:`JobError` keyed ``materials[0].density``.
    """

    def __init__(self, data: dict, path: str):
        self.data = data
        self.path = path

    # -- structure
    def key(self, name: str | int) -> str:
        """Key path of a child."""
        return join(self.path, name)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = MISSING) -> Any:
        """The value as parsed; JobError 'required key missing' when absent and no default."""
        if name in self.data:
            return self.data[name]
        if default is MISSING:
            raise JobError("required key missing", key=self.key(name))
        return default

    def check_keys(self, allowed: Sequence[str]) -> None:
        """Reject any key not in ``allowed`` (did-you-mean + allowed list)."""
        for name in self.data:
            if name not in allowed:
                raise unknown_key_error(self.path, name, allowed)

    # -- typed getters
    def number(self, name: str, default: Any = MISSING, *, allow_inf: bool = False,
               **bounds: Any) -> float:
        """Float (ints converted). ``bounds``: gt/ge/lt/le/why as in :func:`check_range`."""
        if name not in self.data:
            return self.raw(name, default)
        value = expect_float(self.data[name], self.key(name), allow_inf=allow_inf)
        if bounds:
            check_range(value, self.key(name), shown=self.data[name], **bounds)
        return value

    def integer(self, name: str, default: Any = MISSING, **bounds: Any) -> int:
        """Int (floats rejected). ``bounds``: gt/ge/lt/le/why."""
        if name not in self.data:
            return self.raw(name, default)
        value = expect_int(self.data[name], self.key(name))
        if bounds:
            check_range(value, self.key(name), **bounds)
        return value

    def string(self, name: str, default: Any = MISSING, *,
               choices: Sequence[str] | None = None, nonempty: bool = True) -> str:
        if name not in self.data:
            return self.raw(name, default)
        return expect_str(self.data[name], self.key(name), choices=choices, nonempty=nonempty)

    def boolean(self, name: str, default: Any = MISSING) -> bool:
        if name not in self.data:
            return self.raw(name, default)
        return expect_bool(self.data[name], self.key(name))

    def pair(self, name: str, a_name: str = "a", b_name: str = "b") -> tuple[float, float]:
        """Two finite numbers ``[a, b]`` with ``b > a`` (names used in messages)."""
        raw = self.raw(name)
        path = self.key(name)
        what = f"[{a_name}, {b_name}]"
        if not isinstance(raw, list):
            raise JobError(f"expected an array of 2 numbers {what}, got {type_name(raw)}",
                           key=path, value=raw)
        if len(raw) != 2:
            raise JobError(f"expected an array of 2 numbers {what}, got {len(raw)} element(s)",
                           key=path, value=raw)
        a = expect_float(raw[0], join(path, 0))
        b = expect_float(raw[1], join(path, 1))
        if not b > a:
            raise JobError(f"must be {what} with {b_name} > {a_name}", key=path, value=raw)
        if not math.isfinite(b - a):
            raise JobError(f"{b_name} - {a_name} is not a finite number (too large)",
                           key=path, value=raw)
        return a, b

    def number_list(self, name: str, default: Any = MISSING, *, ge: float | None = None):
        """A list of finite numbers (possibly empty), each >= ``ge`` if given."""
        if name not in self.data:
            return self.raw(name, default)
        raw = self.data[name]
        path = self.key(name)
        if not isinstance(raw, list):
            raise JobError(f"expected an array of numbers, got {type_name(raw)}", key=path,
                           value=raw)
        out = []
        for i, v in enumerate(raw):
            x = expect_float(v, join(path, i))
            if ge is not None and x < ge:
                raise JobError(f"must be >= {ge:g}", key=join(path, i), value=v)
            out.append(x)
        return tuple(out)

    def subtable(self, name: str, required: bool = False) -> "Table | None":
        """A ``[name]`` sub-table; None when absent and not required."""
        if name not in self.data:
            if required:
                raise JobError(f"required key missing (add a [{self.key(name)}] table)",
                               key=self.key(name))
            return None
        raw = self.data[name]
        if not isinstance(raw, dict):
            raise JobError(f"expected a table ([{self.key(name)}]), got {type_name(raw)}",
                           key=self.key(name), value=raw)
        return Table(raw, self.key(name))

    def tables(self, name: str, required: bool = False) -> "list[Table]":
        """An array of tables ``[[name]]``; ``required`` means at least one entry."""
        if name not in self.data:
            if required:
                raise JobError(f"required key missing (add at least one [[{self.key(name)}]] "
                               "table)", key=self.key(name))
            return []
        raw = self.data[name]
        if not isinstance(raw, list):
            raise JobError(f"expected an array of tables ([[{self.key(name)}]]), got "
                           f"{type_name(raw)}", key=self.key(name))
        if required and not raw:
            raise JobError("at least one entry required", key=self.key(name))
        out = []
        for i, item in enumerate(raw):
            if not isinstance(item, dict):
                raise JobError(f"expected a table, got {type_name(item)}",
                               key=join(self.key(name), i), value=item)
            out.append(Table(item, join(self.key(name), i)))
        return out

