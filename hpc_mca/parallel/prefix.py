"""Global prefix sums over a key space in bounded memory (collective).

Each rank holds counts for some keys (e.g. the pairs of the automata it owns, by gid); the
global exclusive prefix sum at a key is the total of all ranks' counts at smaller keys (e.g.
the first row of that automaton's pairs in a file ordered by gid). The key space is walked
in chunks: per chunk one all-reduce of a chunk-sized array, so no rank ever holds an array of
the key space's size.
"""
import numpy as np

CHUNK_KEYS = 1 << 20


def exclusive_offsets(world, keys, counts, n_keys, chunk=CHUNK_KEYS):
    """Global exclusive prefix sum of ``counts`` at each of ``keys`` (int64 arrays, keys
    distinct over all ranks, in [0, n_keys)). Returns (offsets (len(keys),) int64, total).
    Exact while the total stays below 2**53."""
    keys = np.asarray(keys, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.float64)
    out = np.zeros(len(keys), dtype=np.int64)
    carry = 0
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    for c0 in range(0, max(int(n_keys), 1), chunk):
        c1 = min(c0 + chunk, int(n_keys))
        lo, hi = np.searchsorted(sk, c0), np.searchsorted(sk, c1)
        local = np.zeros(c1 - c0)
        sel = order[lo:hi]
        np.add.at(local, keys[sel] - c0, counts[sel])
        glob = world.sum_array(local)
        cum = np.concatenate([[0.0], np.cumsum(glob)[:-1]])
        out[sel] = carry + cum[keys[sel] - c0].astype(np.int64)
        carry += int(round(float(glob.sum())))
    return out, carry
