"""Sums of float64 values that do not depend on how the values are split or ordered.

A float64 value is m 2^(e-53) with an integer mantissa |m| < 2^53. Summing the mantissas of
each exponent as integers is exact, so the per-rank parts (:func:`exact_parts`: a few
integers per distinct exponent) can be combined in any order and on any number of ranks and
:func:`combine_parts` rounds the exact total once to the nearest float64 (Python's
int / int division rounds correctly). The result equals ``math.fsum`` of all values.

Used where a global diagnostic is a sum over a set of automata whose split over the ranks
depends on the decomposition (the quasi-fluid layer's area): the record is then the same on
any number of ranks, bit for bit. Pure numpy; the caller moves the parts between ranks.
"""
import numpy as np

_HALF = 26                      # mantissas split into 27 + 26 bits: sums stay exact in int64


def exact_parts(values):
    """Exact integer representation of sum(values).

    values : float64 array of any shape (finite).
    Returns a tuple of (exponent, high sum, low sum) Python-int triples: the sum is
    sum over triples of (high 2^26 + low) 2^(exponent - 53). Up to 2^36 values per call.
    Raises ValueError for non-finite values.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    if not np.all(np.isfinite(v)):
        raise ValueError("exact_parts: non-finite value")
    v = v[v != 0.0]
    if v.size == 0:
        return ()
    m, e = np.frexp(v)                                   # v = m 2^e, 0.5 <= |m| < 1
    mi = np.ldexp(m, 53).astype(np.int64)                # exact: m has 53 bits
    hi = mi >> _HALF                                     # floor: mi = hi 2^26 + lo
    lo = mi & ((1 << _HALF) - 1)
    order = np.argsort(e, kind="stable")
    es = e[order]
    starts = np.flatnonzero(np.r_[True, es[1:] != es[:-1]])
    sh = np.add.reduceat(hi[order], starts)
    sl = np.add.reduceat(lo[order], starts)
    return tuple((int(es[s]), int(a), int(b)) for s, a, b in zip(starts, sh, sl))


def combine_parts(parts):
    """The float64 nearest to the exact total of several :func:`exact_parts` results.

    parts : iterable of exact_parts tuples (e.g. one per rank, in any order).
    """
    triples = [t for p in parts for t in p]
    if not triples:
        return 0.0
    e_min = min(t[0] for t in triples)
    total = 0
    for e, hi, lo in triples:
        total += ((hi << _HALF) + lo) << (e - e_min)
    shift = e_min - 53
    if shift >= 0:
        return float(total << shift)
    return total / (1 << -shift)


def exact_sum(values):
    """math.fsum of one array, via the same representation (for tests and one rank)."""
    return combine_parts([exact_parts(values)])
