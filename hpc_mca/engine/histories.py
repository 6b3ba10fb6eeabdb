"""The job's time histories (boundary loads, reference velocities) as arrays for the compiled step.

A :class:`HistoryTable` collects every history a run evaluates (``History`` objects or plain
numbers) and gives each an integer id; :func:`history_value` evaluates one inside numba code
with the arithmetic of :class:`hpc_mca.config.History` (same operations in the same order, so
the values are bitwise those of calling the history in Python).

Layout: ``kind`` (n,) int64 codes, ``par`` (n, 4) float64 precomputed constants, and the
breakpoints of ``table`` histories in flat arrays ``tt``, ``tv``, ``ts`` (times s, values,
slopes) with ``off`` (n + 1,) int64 offsets. Units: t in s, values in the unit of the
quantity (m/s for velocities, Pa for tractions).
"""
import math

import numpy as np

from hpc_mca.jit import njit

K_CONSTANT, K_RICKER, K_RICKER_TRAIN, K_GAUSSIAN, K_RAMP, K_TABLE = 0, 1, 2, 3, 4, 5
NO_HISTORY = -1


class HistoryTable:
    """Histories registered by the parts of a run; ``arrays()`` is the kernel argument."""

    def __init__(self):
        self._items = []
        self._ids = {}

    def register(self, hist):
        """Id of ``hist`` (a History, a number, or None for "nothing": returns -1)."""
        if hist is None:
            return NO_HISTORY
        key = ("c", float(hist)) if not callable(hist) else ("h", hist)
        try:
            return self._ids[key]
        except (KeyError, TypeError):
            pass
        self._items.append(hist)
        k = len(self._items) - 1
        try:
            self._ids[key] = k
        except TypeError:                   # an unhashable callable: no sharing
            pass
        return k

    def __len__(self):
        return len(self._items)

    def item(self, k):
        """The history (or number) registered with id k."""
        return self._items[k]

    def arrays(self):
        """(kind, par, off, tt, tv, ts): see the module docstring."""
        n = len(self._items)
        kind = np.zeros(max(n, 1), dtype=np.int64)
        par = np.zeros((max(n, 1), 4))
        off = np.zeros(max(n, 1) + 1, dtype=np.int64)
        tt, tv, ts = [], [], []
        for k, h in enumerate(self._items):
            off[k] = len(tt)
            if not callable(h):
                kind[k] = K_CONSTANT
                par[k, 0] = float(h)
            else:
                p = dict(h.params)
                if h.kind == "constant":
                    kind[k] = K_CONSTANT
                    par[k, 0] = p["value"]
                elif h.kind == "ricker":
                    kind[k] = K_RICKER if p["period"] <= 0.0 else K_RICKER_TRAIN
                    par[k] = (p["amplitude"], (math.pi * p["frequency"]) ** 2, p["delay"],
                              p["period"])
                    if kind[k] == K_RICKER_TRAIN:
                        # the reach of a pulse (< 1e-20 of its peak beyond), history.py
                        tt.append(5.0 / p["frequency"])
                        tv.append(0.0)
                        ts.append(0.0)
                elif h.kind == "gaussian":
                    kind[k] = K_GAUSSIAN
                    par[k, :3] = (p["amplitude"], 1.0 / (2.0 * p["width"] ** 2), p["delay"])
                elif h.kind == "ramp":
                    kind[k] = K_RAMP
                    par[k, :3] = (p["value"], p["rise"], p["value"] / p["rise"])
                elif h.kind == "table":
                    kind[k] = K_TABLE
                    t, v = p["t"], p["value"]
                    tt.extend(t)
                    tv.extend(v)
                    ts.extend([(v[i + 1] - v[i]) / (t[i + 1] - t[i])
                               for i in range(len(t) - 1)] + [0.0])
                else:                                           # pragma: no cover
                    raise ValueError(f"history kind {h.kind!r} has no compiled form")
            off[k + 1] = len(tt)
        if n:
            off[n:] = len(tt)
        return (kind, par, off, np.array(tt, dtype=np.float64), np.array(tv, dtype=np.float64),
                np.array(ts, dtype=np.float64))


@njit(cache=True)
def _ricker(amp, a, delay, t):
    x = a * (t - delay) ** 2
    return amp * (1.0 - 2.0 * x) * math.exp(-x)


@njit(cache=True)
def history_value(H, k, t):
    """Value of history ``k`` of the table ``H`` = (kind, par, off, tt, tv, ts) at time t (s);
    0 for k = -1 (no history)."""
    if k < 0:
        return 0.0
    kind, par, off, tt, tv, ts = H
    c = kind[k]
    if c == K_CONSTANT:
        return par[k, 0]
    if c == K_RICKER:
        return _ricker(par[k, 0], par[k, 1], par[k, 2], t)
    if c == K_RICKER_TRAIN:
        delay = par[k, 2]
        period = par[k, 3]
        reach = tt[off[k]]
        m_lo = max(0, math.ceil((t - delay - reach) / period))
        m_hi = math.floor((t - delay + reach) / period)
        s = 0
        first = True
        for m in range(m_lo, m_hi + 1):
            v = _ricker(par[k, 0], par[k, 1], delay, t - m * period)
            # Python's sum() starts from the integer 0: 0 + v == v exactly
            s = v if first else s + v
            first = False
        return float(s)
    if c == K_GAUSSIAN:
        return par[k, 0] * math.exp(-par[k, 1] * (t - par[k, 2]) ** 2)
    if c == K_RAMP:
        if t <= 0.0:
            return 0.0
        return par[k, 0] if t >= par[k, 1] else par[k, 2] * t
    # table: piecewise linear, value[0] before t[0], value[-1] after t[-1]
    lo = off[k]
    hi = off[k + 1]
    if t <= tt[lo]:
        return tv[lo]
    if t >= tt[hi - 1]:
        return tv[hi - 1]
    i = lo + np.searchsorted(tt[lo:hi], t, side="right") - 1
    return tv[i] + ts[i] * (t - tt[i])


@njit(cache=True)
def history_values(H, ids, t, out):
    """out[i] = value of history ids[i] at t (0 where ids[i] = -1)."""
    for i in range(ids.shape[0]):
        out[i] = history_value(H, ids[i], t)
