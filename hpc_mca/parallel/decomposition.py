"""Strip decomposition along x: where each rank's strip lies, and who owns which column.

Pure functions (no MPI). Strips are intervals of x; ownership of an item (a grid column,
later an automaton) follows the position of its centre, so a block translating along a
periodic x hands columns to the neighbouring strip and communication stays neighbour-only.
"""
import numpy as np


def strip_bounds(x_lo, x_hi, cost_x, cost, nranks, periodic=False):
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
    item sits on an edge. With ``periodic`` the seam moves off the lattice too: bounds[0]
    lies half-way between the last item (wrapped by -L) and the first, bounds[-1] =
    bounds[0] + L (a column on the seam would change owner whenever its displacement
    changes sign).
    """
    bounds = np.empty(nranks + 1)
    bounds[0] = x_lo
    bounds[-1] = x_hi
    if nranks == 1:
        return bounds
    if periodic and len(cost_x):
        xs_all = np.asarray(cost_x, dtype=float)
        length = x_hi - x_lo
        bounds[0] = 0.5 * (xs_all.max() - length + xs_all.min())
        bounds[-1] = bounds[0] + length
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
        right = xs[i + 1] if i + 1 < len(xs) else bounds[-1]
        bounds[r] = 0.5 * (xs[i] + right)
    return np.maximum.accumulate(bounds)


def recut_strip(edges, grid_edges, lo, width, free, fixed, min_width, coupled=False):
    """New automata strip edges that even out the estimated cost per rank.

    Parameters
    ----------
    edges : (P + 1,) present automata strip edges, m; grid_edges : (P + 1,) grid strips, m.
    lo, width : the histogram's first edge and bin width, m.
    free : (n_bins,) cost of the free automata in each bin along x (summed over ranks).
    fixed : (P,) cost each rank keeps whatever the cut (its grid zones, coupled automata).
    min_width : narrowest allowed strip, m (the automata ghost layer and a margin).
    coupled : coupled automata stay in their grid strip: the edges then keep within what
        the ghost layer allows of the grid edges (strip width >= min_width + 2 x drift).

    Returns the new edges (same first and last), or None when no admissible cut exists.
    Each new edge lies between the present neighbouring edges, so every automaton moves at
    most to a neighbouring rank (migration is neighbour-only); inside a bin the cut
    interpolates the cumulative cost linearly.
    """
    edges = np.asarray(edges, dtype=float)
    grid_edges = np.asarray(grid_edges, dtype=float)
    fixed = np.asarray(fixed, dtype=float)
    P = len(fixed)
    cum = np.concatenate([[0.0], np.cumsum(free)])
    total = fixed.sum() + cum[-1]
    new = edges.copy()
    for r in range(1, P):
        target = min(max(total * r / P - fixed[:r].sum(), 0.0), cum[-1])
        k = int(np.searchsorted(cum, target, side="left"))
        if k == 0:
            x = lo
        else:
            span = cum[k] - cum[k - 1]
            frac = (target - cum[k - 1]) / span if span > 0 else 0.0
            x = lo + (k - 1 + frac) * width
        new[r] = min(max(x, edges[r - 1]), edges[r + 1])
    for r in range(1, P):                                  # strips at least min_width
        new[r] = max(new[r], new[r - 1] + min_width)
    for r in range(P - 1, 0, -1):
        new[r] = min(new[r], new[r + 1] - min_width)

    def admissible(e):
        tight = min_width * (1.0 - 1e-12)                  # rounding of the passes above
        if np.any(np.diff(e) < tight) or np.any(e[1:-1] < edges[:-2]) or \
                np.any(e[1:-1] > edges[2:]):
            return False
        if coupled:
            drift = float(np.abs(e[1:-1] - grid_edges[1:-1]).max(initial=0.0))
            return bool(np.diff(e).min() >= (min_width + 2.0 * drift) * (1.0 - 1e-12))
        return True

    if admissible(new):
        return new
    if not coupled:
        return None
    # pull the cut towards the grid strips until the drift fits
    ok, step = 0.0, 0.5
    for _ in range(30):
        trial = ok + step
        if admissible(grid_edges + trial * (new - grid_edges)):
            ok = trial
        step *= 0.5
    out = grid_edges + ok * (new - grid_edges)
    return out if ok > 0.0 and admissible(out) else None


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


class Decomposition:
    """Who owns what, in one place: strip edges along x and the grid column ranges.

    Parameters
    ----------
    bounds : domain (x_lo, x_hi, y_lo, y_hi), m; periodic : whether x is periodic.
    strip : (size + 1,) strip edges, m (see :func:`strip_bounds`).
    rank, size : this rank and the number of ranks.

    Automata are owned by the automata strip holding their centre (``mca_strip``: the same
    edges as ``strip`` at the start, re-cut by :meth:`set_automata_strip` when the automata's
    load drifts, :mod:`hpc_mca.engine.rebalance`), except coupled automata, owned by the
    owner of their interface column (set with :meth:`set_coupled`). Grid columns are owned by
    contiguous (cyclic for periodic parts) ranges per part (``ranges[p][r]`` = (start, stop)
    of rank r), first from their reference position in ``strip``, then moved by the column
    hand-over (:meth:`set_ranges`; :meth:`column_owner_of`, :meth:`column_distance_to_strip`).
    """

    def __init__(self, bounds, periodic, strip, rank, size):
        self.x_lo, self.x_hi = float(bounds[0]), float(bounds[1])
        self.period = (self.x_hi - self.x_lo) if periodic else None
        self.strip = np.asarray(strip, dtype=float)
        self.mca_strip = self.strip.copy()
        self.rank = int(rank)
        self.size = int(size)
        self.ranges = []                # per grid part: [(start, stop)] over ranks
        self._coupled = None            # (gid (n,), part (n,), left column (n,)) sorted by gid

    @classmethod
    def balanced(cls, bounds, periodic, cost_x, cost, rank, size):
        """Strips of equal estimated cost (cost_x: item centres, m; cost: per-item cost)."""
        return cls(bounds, periodic, strip_bounds(bounds[0], bounds[1], cost_x, cost, size,
                                                  periodic), rank, size)

    # -- strips --------------------------------------------------------------------------------
    def owner_of(self, x):
        """Rank of the automata strip holding each position x (m), wrapped if periodic."""
        return owner_of(x, self.mca_strip, self.period)

    def column_owner_of(self, x):
        """Rank of the grid strip holding each column centre x (m), wrapped if periodic."""
        return owner_of(x, self.strip, self.period)

    def neighbours(self):
        """Sorted ranks of the strips next to this one (periodic aware), without this rank."""
        r, n = self.rank, self.size
        if n == 1:
            return []
        cand = [r - 1, r + 1]
        if self.period is not None:
            cand = [c % n for c in cand]
        return sorted({c for c in cand if 0 <= c < n and c != r})

    def distance_to_strip(self, x, q):
        """Distance along x from positions (m) to rank q's automata strip (periodic aware),
        m."""
        return self._distance(x, self.mca_strip[q], self.mca_strip[q + 1])

    def column_distance_to_strip(self, x, q):
        """Distance along x from column centres (m) to rank q's grid strip, m."""
        return self._distance(x, self.strip[q], self.strip[q + 1])

    def _distance(self, x, lo, hi):
        x = np.asarray(x, dtype=float)
        if self.period is None:
            return np.maximum(np.maximum(lo - x, x - hi), 0.0)
        L = self.period
        xw = self.strip[0] + np.mod(x - self.strip[0], L)
        d = np.maximum(np.maximum(lo - xw, xw - hi), 0.0)
        d = np.minimum(d, np.maximum(np.maximum(lo - (xw - L), (xw - L) - hi), 0.0))
        d = np.minimum(d, np.maximum(np.maximum(lo - (xw + L), (xw + L) - hi), 0.0))
        return d

    def narrowest_strip(self):
        """Width of the narrowest automata strip, m."""
        return float(np.diff(self.mca_strip).min())

    def set_automata_strip(self, edges):
        """New automata strip edges (size + 1,) m, same first and last edge (collective
        callers pass the same edges on every rank; the automata move with
        DistributedMCA.redistribute)."""
        edges = np.asarray(edges, dtype=float)
        if edges.shape != self.strip.shape or edges[0] != self.strip[0] or \
                edges[-1] != self.strip[-1] or np.any(np.diff(edges) <= 0.0):
            raise ValueError("automata strip edges must keep the domain's first and last "
                             "edge and increase")
        self.mca_strip = edges.copy()

    # -- grid columns --------------------------------------------------------------------------
    def column_ranges(self, geom, centre=None):
        """Owned column range of every rank of part ``geom``: by the column centres
        ``centre`` (n_node_cols,) m (present positions), or by the reference positions."""
        cols = np.arange(geom.n_node_cols)
        x = geom.node_x(cols) if centre is None else centre
        owners = owner_of(x, self.strip, geom.length_x if geom.periodic else None)
        return column_ranges(owners, self.size, geom.periodic)

    def set_ranges(self, p, ranges):
        while len(self.ranges) <= p:
            self.ranges.append(None)
        self.ranges[p] = list(ranges)

    def column_owner(self, geom, col):
        """Rank owning global column ``col`` of part ``geom`` (None for no such column)."""
        if not geom.column_exists(col):
            return None
        col = geom.wrap(col)
        for r, (a, b) in enumerate(self.ranges[geom.index]):
            off = (col - a) % geom.n_node_cols if geom.periodic else col - a
            if b > a and 0 <= off < b - a:
                return r
        return None

    def column_neighbours(self, geom):
        """(left, right) owners of this rank's ghost columns of part ``geom`` (None at a
        physical edge or when this rank holds none of the part)."""
        start, stop = self.ranges[geom.index][self.rank]
        if stop <= start:
            return None, None
        return self.column_owner(geom, start - 1), self.column_owner(geom, stop)

    # -- automata ------------------------------------------------------------------------------
    def set_coupled(self, gid, part, left_col, geoms):
        """The coupled automata (gid sorted) and their interface column (part, global left
        column): such an automaton lives on the owner of that column."""
        gid = np.asarray(gid, dtype=np.int64)
        part = np.asarray(part, dtype=np.int64)
        col = np.array([geoms[p].wrap(int(c)) for p, c in zip(part, left_col)], dtype=np.int64)
        self._coupled = (gid, part, col, geoms) if len(gid) else None

    @property
    def has_coupled(self):
        """Whether some automata are coupled to grid columns (owned by the column's owner)."""
        return self._coupled is not None

    def automaton_owner(self, x, gid):
        """Owning rank of automata at x (m) with ids gid."""
        owner = self.owner_of(x)
        if self._coupled is None or self.size == 1:
            return owner
        t_gid, t_part, t_col, geoms = self._coupled
        gid = np.asarray(gid, dtype=np.int64)
        k = np.minimum(np.searchsorted(t_gid, gid), len(t_gid) - 1)
        hit = t_gid[k] == gid
        out = owner.copy()
        for p, ranges in enumerate(self.ranges):
            sel = np.flatnonzero(hit & (t_part[k] == p))
            if not len(sel):
                continue
            n_cols = geoms[p].n_node_cols
            col = t_col[k[sel]]
            for r, (start, stop) in enumerate(ranges):
                mine = np.mod(col - start, n_cols) < stop - start
                out[sel[mine]] = r
        return out
