"""Rows of a table distributed over the ranks, brought to rank 0 in global key order, one
bounded key range at a time (snapshots: no rank holds the whole job).

Each rank holds some rows, each with an integer key (a gid, a grid column); every key is
held by one rank. :meth:`KeyedRows.take` (collective) returns on rank 0 the rows whose key
lies in [k0, k1), from all ranks, sorted by key (stable: rows with one key keep the order a
secondary key gives, see ``order``); the caller walks the key space in ranges small enough
that a range's rows fit a bounded buffer. :meth:`KeyedRows.lookup` (collective) answers rank
0's question "the value of a column at these keys" (keys held anywhere), in bounded pieces
too. With one process (``world.size == 1``) both are slices of the local arrays.
"""
import numpy as np

__all__ = ["KeyedRows"]


class KeyedRows:
    """keys : (n,) int64 on this rank; columns : {name: (n, ...) array}; order : (n,) int64
    secondary key (rows of one key sorted by it), or None; world : comm.World or
    SerialWorld. The arrays are referenced, not copied: they must not change while in use."""

    def __init__(self, world, keys, columns, order=None):
        self.world = world
        keys = np.asarray(keys, dtype=np.int64)
        perm = np.lexsort((order, keys)) if order is not None else \
            np.argsort(keys, kind="stable")
        self._perm = perm
        self._keys = keys[perm]                 # the rank's keys, ascending
        self._cols = columns
        self.count = int(world.sum_array([float(len(keys))])[0]) if world.size > 1 \
            else len(keys)
        top = float(self._keys[-1]) if len(keys) else -1.0
        self.key_end = int(-world.min_array([-top])[0]) + 1 if world.size > 1 \
            else int(top) + 1                   # one past the largest key anywhere

    def _local(self, k0, k1, names):
        a, b = np.searchsorted(self._keys, [k0, k1])
        rows = self._perm[a:b]
        return self._keys[a:b], {name: self._cols[name][rows] for name in names}

    def take(self, k0, k1, names=None):
        """{name: rows with key in [k0, k1)} on rank 0 in key order (None elsewhere;
        collective). Rows of several ranks with one key: merged by the secondary key."""
        names = list(self._cols) if names is None else list(names)
        keys, mine = self._local(k0, k1, names)
        if self.world.size == 1:
            return mine
        parts = self.world.gather((keys, mine), root=0)
        if self.world.rank != 0:
            return None
        return _merge(parts, names)

    def lookup(self, keys, name, fill):
        """Rank 0 asks for column ``name`` at ``keys`` (rank 0's argument; ignored
        elsewhere): the values on rank 0, in the order asked, ``fill`` for a key no rank
        holds; None elsewhere (collective)."""
        if self.world.size > 1:
            keys = self.world.bcast(np.asarray(keys, np.int64) if self.world.rank == 0
                                    else None)
        keys = np.asarray(keys, np.int64)
        found, vals = self._at(keys, name)
        parts = [(found, vals)] if self.world.size == 1 else \
            self.world.gather((found, vals), root=0)
        if self.world.rank != 0:
            return None
        out = np.full((len(keys),) + vals.shape[1:], fill, dtype=vals.dtype)
        for f, v in parts:
            out[f] = v
        return out

    def _at(self, keys, name):
        """(positions in ``keys`` this rank holds, their values)."""
        col = self._cols[name]
        if len(self._keys) == 0:
            return np.zeros(0, np.int64), col[:0]
        where = np.minimum(np.searchsorted(self._keys, keys), len(self._keys) - 1)
        found = np.flatnonzero(self._keys[where] == keys)
        return found, col[self._perm[where[found]]]


def _merge(parts, names):
    """Rank parts (each sorted by key) into one key order: stable, so that for rows of one
    key the part order decides; the callers give each key to one rank (gids, columns) or
    hold rows of one key on one rank (pairs by their first gid), so the order is global."""
    perm = np.argsort(np.concatenate([k for k, _ in parts]), kind="stable")
    return {name: np.concatenate([p[name] for _, p in parts])[perm] for name in names}
