"""Diagnostics of the friction contact-spot scene: friction force and coefficient, and the
thickness of the quasi-fluid layer (QFL).

* The friction and normal forces are the forces that the body below the contact surface
  exerts on the body above it, summed over the pairs (linked or in contact) whose members
  started on opposite sides of the surface: F_t = -sum F_x (it resists the sliding),
  F_n = sum F_y (it carries the normal load); mu = F_t / F_n. Measured at the contact
  itself, so the same measure serves a hybrid and an all-automata scene. The terms of all
  ranks are summed in one global (gid, gid) order (engine.stages.ordered_sum), so the
  values are the same on any number of ranks.
* The QFL is the set of automata bonded to neither body: the connected components of the
  linked-pair graph that contain no anchor automaton (the contact block's outer rows: the
  automata coupled to the grid bodies in a hybrid scene, those carrying the fixed support
  and the driven load in an all-automata scene).
  Its thickness is their area over the width of the domain. Evaluated every
  ``qfl_every`` samples (default 50) where the automata are: each rank labels the
  components of its own linked pairs, and the ranks pass the automata they share (ghosts)
  that turned out bonded to a body until no rank learns anything new
  (:func:`bonded_to_body`); the area is an exact sum (:mod:`hpc_mca.engine.exactsum`), so
  the record is the same on any number of ranks. No rank gathers the pairs.
* The links broken and welded since the start of the run (all automata, each link event
  counted once over the ranks: mca.distributed) go with every sample.
"""
import numpy as np

from hpc_mca.engine.exactsum import combine_parts, exact_parts
from hpc_mca.engine.stages import friction_terms, segment_sums
from hpc_mca.mca.graph import component_roots, spread_over_components


class FrictionMonitor:
    """Friction diagnostics of one contact block (collective calls).

    mca : the rank's DistributedMCA, whose automata carry their ``contact_side`` (1 above
    the contact surface at start, 0 below, -1 not in the contact block) and ``anchor`` (1:
    belongs to a body by construction, the outer rows) fields (mca.fields: they migrate
    with the automata, so no rank holds a table of the whole job); world : communicator
    wrapper; n_total : automata of the job (the terms' summation key); width : domain
    width, m.
    """

    def __init__(self, mca, world, n_total, width, qfl_every=50):
        self.mca = mca
        self.world = world
        self.n_total = int(n_total)
        self.width = width
        self.qfl_every = qfl_every
        self._pending = []          # per sample since the last flush (see flush)

    def qfl_due(self, sample_index):
        """Whether the sample of this index (0, 1, ... from the start of the run) carries
        a QFL evaluation (by index, so a restarted run evaluates it at the same samples)."""
        return sample_index % self.qfl_every == 0

    def terms(self):
        """This rank's pair terms and link counts now: (keys, F_x terms, F_y terms, links
        broken, links welded), to be added with :meth:`add_pending` when the sample goes to
        the recorder."""
        mca = self.mca
        keys, fx, fy = friction_terms((mca.sys.a["contact_side"], self.n_total), mca.bundle(),
                                      mca.n_owned)
        return (keys, fx, fy, mca.links_broken, mca.links_welded)

    def add_pending(self, terms):
        self._pending.append(terms)

    def add_values(self, ft, fn, broken, welded):
        """The sample's measures already summed (one rank: engine.stages.run_block)."""
        self._pending.append((None, ft, fn, broken, welded))

    def flush(self, m):
        """The pending samples' (friction force, normal force, coefficient, links broken, links
        welded), (m, 5) on rank 0, None elsewhere (collective)."""
        if len(self._pending) != m:
            raise RuntimeError(f"friction monitor holds {len(self._pending)} samples, the "
                               f"recorder {m}")
        parts = self.world.gather(_packed(self._pending), root=0)
        self._pending = []
        if self.world.rank != 0:
            return None
        out = np.empty((m, 5))
        if parts[0][0] is None:                         # summed already (one rank)
            ft, fn = parts[0][1][:, 0], parts[0][1][:, 1]
            broken, welded = parts[0][2], parts[0][3]
        else:
            fx, fy = _ordered_sums(parts, m)
            ft, fn = -fx, fy
            broken = sum(pr[2] for pr in parts)
            welded = sum(pr[3] for pr in parts)
        for k in range(m):
            out[k] = (ft[k], fn[k], ft[k] / fn[k] if fn[k] > 0 else np.nan, broken[k],
                      welded[k])
        return out

    def qfl_thickness(self):
        """Area of the automata bonded to neither body / width, m (the same value on every
        rank; collective)."""
        mca = self.mca
        a, p = mca.sys.a, mca.sys.p
        n_local = len(a["gid"])
        gid = a["gid"][:n_local]
        linked = p["state"] == 1
        bonded = bonded_to_body(self.world, mca.neighbours, gid, p["i"][linked],
                                p["j"][linked], a["anchor"][:n_local] != 0)
        n = mca.n_owned
        free_vol = a["vol"][:n][~bonded[:n]]
        parts = self.world.allgather(exact_parts(free_vol))
        return combine_parts(parts) / self.width


def _packed(pending):
    """The pending samples of this rank in a few arrays (one message, not 3 m small arrays):
    (None, (m, 2) summed (F_t, F_n), broken (m,), welded (m,)) on the one-rank path, else
    (offsets (m + 1,), (keys, F_x, F_y) concatenated, broken (m,), welded (m,))."""
    m = len(pending)
    broken = np.array([p[3] for p in pending], dtype=np.int64).reshape(m)
    welded = np.array([p[4] for p in pending], dtype=np.int64).reshape(m)
    if m and pending[0][0] is None:
        return (None, np.array([(p[1], p[2]) for p in pending], dtype=float).reshape(m, 2),
                broken, welded)
    off = np.zeros(m + 1, dtype=np.int64)
    off[1:] = np.cumsum([len(p[0]) for p in pending])
    cat = tuple(np.concatenate([np.asarray(p[c]) for p in pending]) if m else np.zeros(0)
                for c in range(3))
    return (off, cat, broken, welded)


def _ordered_sums(parts, m):
    """(sum F_x, sum F_y) of each of the m samples, (m,) each, over the packed samples of
    every rank: the terms of a sample in ascending key order, ties in rank order (what
    engine.stages.ordered_sum gives over the sample's terms of rank 0, 1, ... in turn)."""
    sample = np.concatenate([np.repeat(np.arange(m), np.diff(pr[0])) for pr in parts])
    key = np.concatenate([pr[1][0] for pr in parts]).astype(np.int64)
    order = np.lexsort((key, sample))            # stable: ties keep the rank order
    fx = np.concatenate([pr[1][1] for pr in parts]).astype(float)
    fy = np.concatenate([pr[1][2] for pr in parts]).astype(float)
    return segment_sums(sample, order, fx, m), segment_sums(sample, order, fy, m)


def bonded_to_body(world, neighbours, gid, pi, pj, anchor):
    """Which of this rank's automata are linked, through any chain of linked pairs on any
    ranks, to an anchor automaton (collective).

    gid : (n_local,) int64, the rank's automata (owned first, then ghosts; an automaton
        held by several ranks has the same gid on each).
    pi, pj : (m,) local indices of the linked pairs this rank holds (every linked pair of
        an owned automaton is held by its owner).
    anchor : (n_local,) bool, automata that belong to a body by construction.
    neighbours : ranks that may hold some of the same automata.
    Returns (n_local,) bool. Each round labels the components of the local pair graph,
    marks those holding a bonded automaton, and sends the neighbours the gids newly marked;
    it stops when no rank received a gid it had not marked (every chain that crosses ranks
    crosses them through automata both ranks hold).
    """
    n = len(gid)
    bonded = np.asarray(anchor, dtype=bool).copy()
    roots = component_roots(n, np.asarray(pi, dtype=np.int64), np.asarray(pj, dtype=np.int64))
    told = np.zeros(n, dtype=bool)              # already sent to the neighbours
    while True:
        bonded = spread_over_components(roots, bonded)
        news = gid[bonded & ~told]
        told |= bonded
        got = world.exchange_objects({q: news for q in neighbours}, neighbours)
        incoming = np.concatenate([np.asarray(v, dtype=np.int64) for v in got.values()]) \
            if got else np.zeros(0, dtype=np.int64)
        learnt = np.isin(gid, incoming) & ~bonded
        bonded |= learnt
        if world.sum_array([float(learnt.sum())])[0] == 0.0:
            return bonded
