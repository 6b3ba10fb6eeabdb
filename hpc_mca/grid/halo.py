"""Packing the ghost node columns of a rank's grid parts into one flat buffer and back.

``items`` (n, 3) int64 rows (part, local column, offset in the buffer): each column is
NODE_NF * (ny + 1) doubles, field by field (the field-first layout of grid.layout). The
engine's exchange plan (grid.solver) decides which columns go where; these loops only copy.
"""

from hpc_mca.grid import layout as L
from hpc_mca.jit import njit


@njit(cache=True)
def pack_halo(nodes, ptab, off, items, buf):
    """buf[items[c, 2]:] <- node column items[c, 1] of part items[c, 0] (all fields)."""
    for c in range(items.shape[0]):
        p, col, o = items[c, 0], items[c, 1], items[c, 2]
        nl = ptab[p, L.P_NOWN] + 2
        ny1 = ptab[p, L.P_NY] + 1
        v = nodes[off[p, 0]:off[p, 0] + L.NODE_NF * nl * ny1].reshape((L.NODE_NF, nl, ny1))
        k = o
        for f in range(L.NODE_NF):
            for j in range(ny1):
                buf[k] = v[f, col, j]
                k += 1


@njit(cache=True)
def unpack_halo(buf, ptab, off, items, nodes):
    for c in range(items.shape[0]):
        p, col, o = items[c, 0], items[c, 1], items[c, 2]
        nl = ptab[p, L.P_NOWN] + 2
        ny1 = ptab[p, L.P_NY] + 1
        v = nodes[off[p, 0]:off[p, 0] + L.NODE_NF * nl * ny1].reshape((L.NODE_NF, nl, ny1))
        k = o
        for f in range(L.NODE_NF):
            for j in range(ny1):
                v[f, col, j] = buf[k]
                k += 1
