"""Strip decomposition along x: where each rank's strip lies, and who owns which column.

Pure functions (no MPI). Strips are intervals of x; ownership of an item (a grid column,
later an automaton) follows the position of its centre, so a block translating along a
periodic x hands columns to the neighbouring strip and communication stays neighbour-only.
"""
import numpy as np


def strip_bounds(x_lo, x_hi, cost_x, cost, nranks):
    """Cut [x_lo, x_hi) into ``nranks`` strips of equal estimated cost.

    Parameters
    ----------
    x_lo, x_hi : domain extent along x, m.
    cost_x : (n,) centre x of each cost item (e.g. grid columns, automata), m.
    cost : (n,) estimated cost of each item (s per step, or any consistent unit).
    nranks : number of strips.

    Returns
    -------
    bounds : (nranks + 1,) strip edges, bounds[0] = x_lo, bounds[-1] = x_hi. Edges are
    placed half-way between the items on either side of the equal-cost cut, so that no
    item sits on an edge.
    """
    bounds = np.empty(nranks + 1)
    bounds[0] = x_lo
    bounds[-1] = x_hi
    if nranks == 1:
        return bounds
    order = np.argsort(cost_x, kind="stable")
    xs = np.asarray(cost_x, dtype=float)[order]
    cs = np.cumsum(np.asarray(cost, dtype=float)[order])
    total = cs[-1]
    for r in range(1, nranks):
        target = total * r / nranks
        i = int(np.searchsorted(cs, target))            # first item reaching the target
        i = min(max(i, 0), len(xs) - 1)
        # cut after item i or before it, whichever is closer to the target cost
        before = cs[i - 1] if i > 0 else 0.0
        if abs(before - target) < abs(cs[i] - target) and i > 0:
            i -= 1
        right = xs[i + 1] if i + 1 < len(xs) else x_hi
        bounds[r] = 0.5 * (xs[i] + right)
    return np.maximum.accumulate(bounds)


def owner_of(x, bounds, periodic_length=None):
    """Rank index of the strip holding each position ``x`` (wrapped if periodic)."""
    x = np.asarray(x, dtype=float)
    if periodic_length is not None:
        x = bounds[0] + np.mod(x - bounds[0], periodic_length)
    r = np.searchsorted(bounds, x, side="right") - 1
    return np.clip(r, 0, len(bounds) - 2)


def column_ranges(col_owner, nranks, periodic):
    """Contiguous (cyclic if periodic) owned column range [start, stop) of every rank.

    col_owner : (ncols,) owning rank of each column. Ranges are returned in unwrapped
    index space: 0 <= start < ncols and start <= stop <= start + ncols; an empty range is
    (0, 0). Raises ValueError if some rank's columns are not contiguous.
    """
    col_owner = np.asarray(col_owner)
    n = len(col_owner)
    ranges = [(0, 0)] * nranks
    for r in range(nranks):
        mine = np.flatnonzero(col_owner == r)
        if len(mine) == 0:
            continue
        if not periodic or len(mine) == n:
            start, stop = int(mine[0]), int(mine[-1]) + 1
            if stop - start != len(mine):
                raise ValueError(f"rank {r}: owned columns are not contiguous")
        else:
            # a cyclic run: start where the previous column is not ours
            prev_not_mine = col_owner[(mine - 1) % n] != r
            starts = mine[prev_not_mine]
            if len(starts) != 1:
                raise ValueError(f"rank {r}: owned columns are not contiguous")
            start = int(starts[0])
            stop = start + len(mine)
        ranges[r] = (start, stop)
    return ranges
