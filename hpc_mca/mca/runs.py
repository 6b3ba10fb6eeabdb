"""A small integer value per gid, held as runs of consecutive gids (not as a table by gid).

The friction monitor needs, for any automaton a rank holds, on which side of the contact
surface it started and whether it anchors a body. Both are fixed at the start and follow
from the lattice: within a column of a block the gids are consecutive and the rows above
the surface (or the outer rows) are consecutive gids, so a block of nk columns gives a few
runs per column. :class:`GidRuns` holds ``starts`` (r,) int64 (ascending, starts[0] = 0:
run q covers gids starts[q] .. starts[q + 1] - 1) and ``values`` (r,) int8, built from the
lattice in gid order (:class:`RunsBuilder`), never from an array by gid; its size is the
number of runs, which the builder reports, not the number of automata.

    >>> b = RunsBuilder(default=-1)
    >>> b.add(np.array([2, 3, 4, 6]), np.array([0, 0, 1, 1]))
    >>> r = b.finish(8)
    >>> r.starts.tolist(), r.values.tolist()
    ([0, 2, 4, 5, 6, 7], [-1, 0, 1, -1, 1, -1])
    >>> r.of(np.arange(8)).tolist()
    [-1, -1, 0, 0, 1, -1, 1, -1]
"""
import numpy as np
from numba import njit

__all__ = ["GidRuns", "RunsBuilder", "run_value"]


class GidRuns:
    """Values by gid as runs (see the module docstring); ``n`` : number of gids (0 .. n-1)."""

    def __init__(self, starts, values, n):
        self.starts = np.ascontiguousarray(starts, dtype=np.int64)
        self.values = np.ascontiguousarray(values, dtype=np.int8)
        self.n = int(n)

    def __len__(self):
        return int(self.starts.shape[0])

    def of(self, gids):
        """Values of ``gids`` (int array, each in 0 .. n-1), int8, same shape."""
        return self.values[np.searchsorted(self.starts, gids, side="right") - 1]

    def args(self):
        """(starts, values, n) for the compiled kernels (engine.stages.contact_terms)."""
        return (self.starts, self.values, self.n)


class RunsBuilder:
    """Collects values in ascending gid order, a chunk at a time, as runs; gids not given
    take ``default``. Only the runs are kept."""

    def __init__(self, default):
        self.default = int(default)
        self._starts = [np.zeros(1, np.int64)]
        self._values = [np.full(1, self.default, np.int8)]
        self._end = 0                      # the next gid not yet given

    def add(self, gids, values):
        """gids : (m,) int, strictly increasing, all >= every gid given before; values (m,)."""
        g = np.asarray(gids, dtype=np.int64)
        v = np.asarray(values).astype(np.int8)
        if g.size == 0:
            return
        if g[0] < self._end or np.any(np.diff(g) <= 0):
            raise ValueError("RunsBuilder.add: gids must be increasing, chunk after chunk")
        gap = np.empty(g.size, bool)       # a gid not given just before g[t]
        gap[0] = g[0] > self._end
        gap[1:] = g[1:] != g[:-1] + 1
        # a run of the default from one past the previous gid given, where there is a gap
        prev = np.concatenate([[self._end - 1], g[:-1]])
        self._starts += [prev[gap] + 1, g]
        self._values += [np.full(int(gap.sum()), self.default, np.int8), v]
        self._end = int(g[-1]) + 1
        self._compress()

    def _compress(self):
        """Merge the pieces: sorted by start (for each added gid, its gap's default run
        first), empty runs dropped (a start repeated: the later run wins), and a start
        dropped whose value repeats the run before."""
        s = np.concatenate(self._starts)
        v = np.concatenate(self._values)
        order = np.argsort(s, kind="stable")
        s, v = s[order], v[order]
        keep = np.ones(s.size, bool)
        keep[:-1] = s[:-1] != s[1:]
        s, v = s[keep], v[keep]
        keep = np.ones(s.size, bool)
        keep[1:] = v[1:] != v[:-1]
        self._starts, self._values = [s[keep]], [v[keep]]

    def finish(self, n):
        """The runs over gids 0 .. n-1 (gids after the last one given: default)."""
        if self._end < n:
            self._starts.append(np.array([self._end], np.int64))
            self._values.append(np.array([self.default], np.int8))
            self._compress()
        return GidRuns(self._starts[0], self._values[0], n)


@njit(cache=True)
def run_value(starts, values, g):
    """The value of gid g in the runs (starts, values) (compiled kernels)."""
    return values[np.searchsorted(starts, g, side="right") - 1]
