"""Which body each automaton is bonded to (:mod:`hpc_mca.analysis.bodies`), found where the
automata are: no rank gathers the job's links (snapshots' ``linked_to``).

The class of an automaton follows from the number of links between it and the nearest
anchor of each body. Each rank counts them over the linked pairs it owns (every linked pair
is owned by one rank, which also holds both members) from its own anchors and from what the
neighbours told it, and sends the neighbours the counts that went down; a count that crosses
ranks passes through automata both hold, so when no count goes down on any rank the counts
are those of the whole job's link graph, and the classes those that
:func:`hpc_mca.analysis.bodies.linked_body` gives over the gathered snapshot.
"""
import numpy as np

from hpc_mca.analysis.bodies import classify

__all__ = ["linked_body_ranks", "hop_counts", "default_anchors_ranks"]


def linked_body_ranks(world, mca, bodies):
    """linked_body class (int8) of this rank's owned automata, (n_owned,) (collective).

    mca : the rank's DistributedMCA; bodies : whether its automata's ``anchor`` and
    ``contact_side`` fields are set (a contact block: the friction monitor's); without them
    the anchors are the coupled automata or the outer rows, and an anchor's body is whether
    it lies above the middle of the anchors' span, as linked_body decides without them."""
    a, p = mca.sys.a, mca.sys.p
    n = mca.n_owned
    gid = a["gid"][:len(a["gid"])]
    y = a["y"][:n]
    anc = a["anchor"][:n] != 0 if bodies else \
        default_anchors_ranks(world, y, a["d"][:n], a["coupled"][:n])
    if bodies:
        s = a["contact_side"][:n]
        upper, lower = anc & (s == 1), anc & (s == 0)
    else:
        ya = y[anc]
        lo_hi = world.min_array([ya.min(initial=np.inf), -ya.max(initial=-np.inf)])
        mid = 0.5 * (lo_hi[0] - lo_hi[1]) if np.isfinite(lo_hi[0]) else 0.0
        upper = anc & (y > mid)
        lower = anc & ~upper
    linked = (p["i"] < n) & (p["state"] == 1)
    pi, pj = p["i"][linked], p["j"][linked]
    out = []
    for sources in (lower, upper):
        src = np.zeros(len(gid), bool)
        src[:n] = sources
        out.append(hop_counts(world, mca.neighbours, gid, pi, pj, src)[:n])
    return classify(*out)


def default_anchors_ranks(world, y, d, coupled):
    """analysis.bodies.default_anchors over the whole job, for this rank's automata
    (collective): the coupled automata if any rank has one, else those within half the
    job's median size of its lowest and highest rows."""
    if world.sum_array([float(np.count_nonzero(coupled))])[0] > 0:
        return np.asarray(coupled) != 0
    lo_hi = world.min_array([y.min(initial=np.inf), -y.max(initial=-np.inf)])
    if not np.isfinite(lo_hi[0]):
        return np.zeros(len(y), bool)
    half = 0.5 * _median(world, d)
    return (y <= lo_hi[0] + half) | (y >= -lo_hi[1] - half)


def _median(world, d):
    """np.median of the sizes of all ranks: from each rank's distinct sizes and counts (a
    job has few sizes), the middle value or the mean of the two middle values."""
    u, c = np.unique(np.asarray(d, dtype=float), return_counts=True)
    rows = world.allgather((u, c))
    vals = np.concatenate([r[0] for r in rows])
    counts = np.concatenate([r[1] for r in rows])
    order = np.argsort(vals, kind="stable")
    vals, ends = vals[order], np.cumsum(counts[order])
    n = int(ends[-1])

    def at(k):                                   # the k-th smallest size
        return vals[np.searchsorted(ends, k, side="right")]
    return float(at(n // 2)) if n % 2 else float(np.mean(np.array([at(n // 2 - 1),
                                                                  at(n // 2)])))


def hop_counts(world, neighbours, gid, pi, pj, sources):
    """Links from each of this rank's automata to the nearest source automaton over the
    job's link graph, float (inf: none) (collective).

    gid : (n_local,) int64 (an automaton held by several ranks, or twice by one across a
    periodic seam, has one gid); pi, pj : (m,) local indices of the linked pairs this rank
    owns; sources : (n_local,) bool, the rank's own sources (owned automata only);
    neighbours : ranks that may hold some of the same automata."""
    from scipy.sparse import coo_matrix

    n = len(gid)
    pairs = coo_matrix((np.ones(len(pi)), (pi, pj)), shape=(n + 1, n + 1)).tocsr()
    pairs.data[:] = 1.0                         # a pair listed twice is still one link
    d = np.where(sources, 0.0, np.inf)
    told = np.full(n, np.inf)                   # the counts the neighbours have
    order = np.argsort(gid, kind="stable")
    while True:
        d = _relax(pairs, d)
        news = d < told
        told[news] = d[news]
        msg = (gid[news], d[news])
        got = world.exchange_objects({q: msg for q in neighbours}, neighbours)
        learnt = np.zeros(n, bool)
        if got:
            g = np.concatenate([v[0] for v in got.values()]).astype(np.int64)
            v = np.concatenate([v[1] for v in got.values()]).astype(float)
            if len(g) and n:
                # the smallest count told for each gid, to every local copy of it
                o = np.lexsort((v, g))
                g, v = g[o], v[o]
                first = np.ones(len(g), bool)
                first[1:] = g[1:] != g[:-1]
                g, v = g[first], v[first]
                sg = gid[order]
                pos = np.minimum(np.searchsorted(g, sg), len(g) - 1)
                hit = g[pos] == sg
                cand = np.where(hit, v[pos], np.inf)
                better = cand < d[order]
                learnt[order[better]] = True
                d[order[better]] = cand[better]
        if world.sum_array([float(learnt.sum())])[0] == 0.0:
            return d


def _relax(pairs, d):
    """Counts over this rank's links from the present counts d (n,): a virtual automaton n
    joined to each automaton of finite count by an edge of weight count + 1."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    n = len(d)
    idx = np.flatnonzero(np.isfinite(d))
    if idx.size == 0:
        return d
    virtual = coo_matrix((d[idx] + 1.0, (np.full(idx.size, n), idx)),
                         shape=(n + 1, n + 1)).tocsr()
    dist = dijkstra(pairs + virtual, directed=False, indices=n)
    return np.minimum(d, dist[:n] - 1.0)
