"""Re-cutting the automata strips when the automata's load drifts between ranks.

The strips are cut at the start for equal estimated cost (grid zones and automata,
:func:`hpc_mca.parallel.decomposition.strip_bounds`). Automata move: a block carried across
the domain, a layer that thickens on one side, fragments that fly. Every ``every`` steps
:class:`Rebalancer` estimates each rank's cost per step from what it holds (owned grid
zones x ZONE_COST + owned automata x AUTOMATON_COST, the constants of the first cut) and,
when the largest over the mean exceeds ``threshold``, moves the edges of the automata strips
so that the estimate evens out (:func:`hpc_mca.parallel.decomposition.recut_strip`, from a
histogram of the free automata along x summed over the ranks) and migrates the automata
(``DistributedMCA.redistribute``). Grid columns keep their strips; coupled automata stay with
their interface column's owner.

The decision uses positions only (not measured times), so it is the same on every machine
and the run's results do not change: the step is the same arithmetic on any decomposition
(bitwise, tested in tests/test_rebalance.py). Each re-cut is recorded (step, estimated
imbalance before and after) in ``summary.json`` (``load_balance.recuts``).
"""
import numpy as np

from hpc_mca.parallel.decomposition import recut_strip

BINS = 4096                     # histogram bins along x (bounded memory, ~1/4096 of L)
GHOST_MARGIN = 1.1              # strips stay this much wider than the automata ghost layer


class Rebalancer:
    """Collective; ``threshold`` > 1 (0: never re-cut)."""

    def __init__(self, model, threshold, every):
        from hpc_mca.scenes.assemble import AUTOMATON_COST, ZONE_COST

        self.m = model
        self.threshold = float(threshold)
        self.every = int(every)
        self.zone_cost = ZONE_COST
        self.automaton_cost = AUTOMATON_COST
        self.recuts = []                # (step, estimated imbalance before, after)
        self.enabled = (self.threshold > 0.0 and model.mca is not None and
                        model.world.size > 1)

    def _local(self):
        """(fixed cost of this rank per step, x of its free owned automata)."""
        m = self.m
        mca = m.mca
        n = mca.n_owned
        a = mca.sys.a
        coupled = a["coupled"][:n] != 0
        zones = sum(part.n_owned * part.geom.ny for part in m.grid.parts)
        fixed = zones * self.zone_cost + int(coupled.sum()) * self.automaton_cost
        return fixed, a["x"][:n][~coupled]

    def estimate(self):
        """Estimated cost per step of every rank now, (P,) s (collective)."""
        fixed, x = self._local()
        return np.array(self.m.world.allgather(fixed + len(x) * self.automaton_cost))

    def maybe_recut(self, step):
        """Re-cut the automata strips if the estimated imbalance exceeds the threshold
        (collective). Returns the record (step, before, after) or None."""
        if not self.enabled:
            return None
        world, d = self.m.world, self.m.decomp
        est = self.estimate()
        before = float(est.max() / est.mean()) if est.mean() > 0 else 1.0
        if before <= self.threshold:
            return None
        fixed, x = self._local()
        lo = d.mca_strip[0]
        length = d.mca_strip[-1] - lo
        if d.period is not None:
            x = lo + np.mod(x - lo, d.period)
        hist, _ = np.histogram(np.clip(x, lo, d.mca_strip[-1]), bins=BINS,
                               range=(lo, d.mca_strip[-1]))
        free = world.sum_array(hist.astype(np.float64) * self.automaton_cost)
        fixed_all = np.array(world.allgather(fixed))
        mca = self.m.mca
        # coupled automata sit in their column's grid strip: the automata strips may not
        # drift further from the grid strips than the ghost layer has room for
        edges = recut_strip(d.mca_strip, d.strip, lo, length / BINS, free, fixed_all,
                            GHOST_MARGIN * mca.ghost_width, coupled=d.has_coupled)
        if edges is None:
            return None
        after = _estimated_imbalance(edges, lo, length / BINS, free, fixed_all)
        if after >= before * 0.97:          # not worth a migration
            return None
        d.set_automata_strip(edges)
        mca.redistribute()
        rec = (int(step), before, after)
        self.recuts.append(rec)
        return rec


def _estimated_imbalance(edges, lo, width, free, fixed):
    """max/mean of fixed + the histogram's free cost between each rank's edges."""
    cum = np.concatenate([[0.0], np.cumsum(free)])
    pos = np.clip((np.asarray(edges) - lo) / width, 0.0, len(free))
    k = np.minimum(pos.astype(np.int64), len(free) - 1)
    at = cum[k] + (pos - k) * (cum[k + 1] - cum[k])
    cost = fixed + np.diff(at)
    return float(cost.max() / cost.mean()) if cost.mean() > 0 else 1.0
