"""Which body each automaton of a contact spot is bonded to: the quasi-fluid layer made visible.

The links (linked pairs) of the automata form a graph. An automaton that no chain of links
joins to an *anchor* (the contact block's outer rows: coupled to a grid body, or carrying the
support or the drive) is loose: the quasi-fluid layer (QFL), exactly as the engine measures
its thickness in ``sensors.nc``. One that is joined belongs to the body whose anchors it
reaches in fewer links; a weld across the contact joins both bodies into one component, so
the hop count, not the component, tells the bodies apart (an automaton as near to both is
counted as welded to both).

    >>> import numpy as np
    >>> linked_body(np.arange(5), [0, 1, 3], [1, 2, 4], [1, 1, 1],
    ...             anchor=[True, False, True, False, False], side=[0, 0, 1, 1, 1]).tolist()
    [0, 2, 1, 3, 3]
"""
import numpy as np

LOWER, UPPER, BOTH, FREE = 0, 1, 2, 3
NAMES = {LOWER: "lower body", UPPER: "upper body", BOTH: "welded to both", FREE: "loose (QFL)"}

__all__ = ["LOWER", "UPPER", "BOTH", "FREE", "NAMES", "linked_body", "default_anchors",
           "classify"]


def default_anchors(y, d, coupled=None):
    """Anchors when a snapshot does not name them: the coupled automata (hybrid scene), else
    the automata within half a size of the lowest and highest rows. y, d : (n,) m."""
    y = np.asarray(y, dtype=float)
    if coupled is not None and np.any(np.asarray(coupled) != 0):
        return np.asarray(coupled) != 0
    if y.size == 0:
        return np.zeros(0, dtype=bool)
    half = 0.5 * float(np.median(d))
    return (y <= y.min() + half) | (y >= y.max() - half)


def linked_body(gid, pair_i, pair_j, pair_state, anchor, side=None, y=None):
    """Class of each automaton (LOWER, UPPER, BOTH or FREE), shape (n,) int8.

    gid : (n,) global ids of the automata; pair_i, pair_j : (n_pairs,) gids of the pairs'
    members; pair_state : (n_pairs,) 1 linked, 0 contact; anchor : (n,) bool. The side of
    an anchor is ``side`` (by automaton: 1 above the contact surface at the start, 0
    below) or, without it, whether its ``y`` lies above the middle of the anchors' span.
    FREE: no chain of links to any anchor; LOWER / UPPER: fewer links to that body's
    anchors than to the other's; BOTH: as many.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    gid = np.asarray(gid, dtype=np.int64)
    n = gid.size
    if n == 0:
        return np.zeros(0, dtype=np.int8)
    anchor = np.asarray(anchor, dtype=bool)
    index = np.full(int(max(gid.max(), np.max(pair_i, initial=0),
                            np.max(pair_j, initial=0))) + 1, -1, dtype=np.int64)
    index[gid] = np.arange(n)
    pi = index[np.asarray(pair_i, dtype=np.int64)]
    pj = index[np.asarray(pair_j, dtype=np.int64)]
    linked = (np.asarray(pair_state) == 1) & (pi >= 0) & (pj >= 0)
    graph = coo_matrix((np.ones(int(linked.sum())), (pi[linked], pj[linked])),
                       shape=(n, n)).tocsr()
    if side is not None:
        upper_anchor = anchor & (np.asarray(side) == 1)
        lower_anchor = anchor & (np.asarray(side) == 0)
    else:
        yy = np.asarray(y, dtype=float)
        ya = yy[anchor]
        mid = 0.5 * (ya.min() + ya.max()) if ya.size else 0.0
        upper_anchor = anchor & (yy > mid)
        lower_anchor = anchor & ~upper_anchor

    def hops(sources):
        idx = np.flatnonzero(sources)
        if idx.size == 0:
            return np.full(n, np.inf)
        return dijkstra(graph, directed=False, indices=idx, unweighted=True, min_only=True)

    return classify(hops(lower_anchor), hops(upper_anchor))


def classify(d_lo, d_up):
    """Class (int8) from the links to the nearest lower and upper anchor (inf: none)."""
    cls = np.full(len(d_lo), FREE, dtype=np.int8)
    cls[d_lo < d_up] = LOWER
    cls[d_up < d_lo] = UPPER
    cls[(d_lo == d_up) & np.isfinite(d_lo)] = BOTH
    return cls
