"""Display units chosen from the data: ns / nm / GHz for a contact spot, µs / mm / kHz for
a laboratory-scale wave problem, never an offset or a power-of-ten factor on an axis.

    >>> pick_unit(3e-9, "time")
    ('ns', 1e-09)
    >>> pick_unit(0.456, "length")
    ('mm', 0.001)
    >>> pick_unit(1.25e5, "frequency")
    ('kHz', 1000.0)
"""
import math

_UNITS = {
    "time": (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6), ("ns", 1e-9), ("ps", 1e-12),
             ("fs", 1e-15)),
    "length": (("m", 1.0), ("mm", 1e-3), ("µm", 1e-6), ("nm", 1e-9), ("pm", 1e-12)),
    "frequency": (("THz", 1e12), ("GHz", 1e9), ("MHz", 1e6), ("kHz", 1e3), ("Hz", 1.0)),
    "stress": (("GPa", 1e9), ("MPa", 1e6), ("kPa", 1e3), ("Pa", 1.0)),
}

_KIND_OF_UNIT = {"s": "time", "m": "length", "Hz": "frequency", "Pa": "stress"}


def scaled_record(values, units):
    """(values in a display unit, unit label) of a record whose CF ``units`` are an SI base
    of :data:`_UNITS` (s, m, Hz, Pa): e.g. a stress record in GPa or MPa by its largest
    magnitude; other units unchanged."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    kind = _KIND_OF_UNIT.get(str(units).strip())
    if kind is None:
        return v, str(units)
    big = np.nanmax(np.abs(v)) if np.isfinite(v).any() else 0.0
    name, fac = pick_unit(big, kind)
    return v / fac, name

__all__ = ["pick_unit", "unit_factor", "plain_axis", "scaled_record"]


def pick_unit(value, kind):
    """(name, factor in SI) of the largest unit of ``kind`` ("time", "length",
    "frequency") in which ``value`` (a span or a typical magnitude, SI) is at least 1; the
    smallest unit for values below it, the SI unit for zero or non-finite values."""
    units = _UNITS[kind]
    v = abs(float(value)) if value is not None else math.nan
    if not math.isfinite(v) or v == 0.0:
        return next((n, f) for n, f in units if f == 1.0)
    for name, fac in units:
        if v / fac >= 1.0 - 1e-9:
            return name, fac
    return units[-1]


def unit_factor(name, kind):
    """Factor of the unit called ``name`` (``"us"`` is read as µs); ValueError if unknown."""
    name = name.replace("us", "µs") if name in ("us",) else name
    for n, f in _UNITS[kind]:
        if n == name:
            return f
    raise ValueError(f"unknown {kind} unit {name!r}; use one of "
                     + ", ".join(n for n, _ in _UNITS[kind]))


def plain_axis(ax, which="both", log_too=False):
    """No offset and no scientific factor on the linear axes of ``ax``; with ``log_too``,
    log axes are labelled in plain numbers (0.5, 1, 2, 5, 10, ...) instead of powers of
    ten (for axes that span a few decades of a quantity already in a chosen unit)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter, ScalarFormatter

    axes = [ax.xaxis, ax.yaxis] if which == "both" else [getattr(ax, which + "axis")]
    for axis in axes:
        if axis.get_scale() == "linear":
            fmt = ScalarFormatter(useOffset=False)
            fmt.set_scientific(False)
            axis.set_major_formatter(fmt)
        elif axis.get_scale() == "log" and log_too:
            lo, hi = sorted(axis.get_view_interval())
            decades = math.log10(hi / lo) if lo > 0 and hi > 0 else 10.0
            subs = (1.0, 2.0, 5.0) if decades <= 3 else (1.0,)
            axis.set_major_locator(LogLocator(base=10.0, subs=subs))
            axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            axis.set_minor_formatter(NullFormatter())
