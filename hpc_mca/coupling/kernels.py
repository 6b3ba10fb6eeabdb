"""Numba kernels of the grid <-> MCA coupling (docs/theory.md#the-coupled-step); no MPI, no I/O.

They replace numpy fancy-indexing sequences that cost more in Python dispatch than in
arithmetic at the sizes of an interface (tens to thousands of automata per step). The
arithmetic and its order are the ones of the numpy versions, so results are bitwise equal.

Node arrays are (n_local_cols, n_rows, n_fields) with the fields of
:mod:`hpc_mca.grid.layout`; index arrays are int64, weights float64.
"""
import numpy as np

from hpc_mca.grid import layout as L
from hpc_mca.jit import njit

_DX, _DY, _VX, _VY = L.N_DX, L.N_DY, L.N_VX, L.N_VY


@njit(cache=True)
def drive_kernel(nodes, x0, y0, h, ai, lli, lr, lc, rli, rr, rc, xi,
                 x, y, vx, vy, mass):
    """Set x, y (m) and vx, vy (m/s) of automata ``ai`` from their interface nodes.

    Automaton k sits at fraction xi[k] between its left node (local column lli[k], row
    lr[k], global column lc[k]) and its right node (rli[k] = -1: on the left node itself).
    Returns the translational kinetic energy 1/2 sum m V^2 of the driven automata, J/m.
    """
    ke = 0.0
    for k in range(ai.shape[0]):
        i = ai[k]
        li = lli[k]
        r = lr[k]
        xl = x0 + lc[k] * h + nodes[_DX, li, r]
        yl = y0 + r * h + nodes[_DY, li, r]
        ul = nodes[_VX, li, r]
        wl = nodes[_VY, li, r]
        if rli[k] >= 0:
            q = rli[k]
            s = rr[k]
            xr = x0 + rc[k] * h + nodes[_DX, q, s]
            yr = y0 + s * h + nodes[_DY, q, s]
            w = 1.0 - xi[k]
            x[i] = w * xl + xi[k] * xr
            y[i] = w * yl + xi[k] * yr
            vx[i] = w * ul + xi[k] * nodes[_VX, q, s]
            vy[i] = w * wl + xi[k] * nodes[_VY, q, s]
        else:
            x[i] = xl
            y[i] = yl
            vx[i] = ul
            vy[i] = wl
        ke += 0.5 * mass[i] * (vx[i] ** 2 + vy[i] ** 2)
    return ke


@njit(cache=True)
def gather_forces_kernel(li, row, ai, w, fx, fy, fx_ext, fy_ext, fcpl, fcpl_ext):
    """fcpl[li, row] += w (F - F_ext), fcpl_ext[li, row] += w F_ext, N/m, entry by entry
    in the given (node, gid) order; both outputs are zeroed first."""
    fcpl[...] = 0.0
    fcpl_ext[...] = 0.0
    for e in range(li.shape[0]):
        i = ai[e]
        c = li[e]
        r = row[e]
        fcpl[0, c, r] += w[e] * (fx[i] - fx_ext[i])
        fcpl[1, c, r] += w[e] * (fy[i] - fy_ext[i])
        fcpl_ext[0, c, r] += w[e] * fx_ext[i]
        fcpl_ext[1, c, r] += w[e] * fy_ext[i]
