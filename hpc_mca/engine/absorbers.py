"""Damping layers along sides of the domain (job ``[[absorbers]]``, config.model.Absorber).

In the band within ``thickness`` of a side the velocities of grid nodes and of free
automata relax towards zero at alpha(s) = rate (1 - s/thickness)^2, s = distance from the
side: v <- v / (1 + alpha dt) once per step, after the velocity update. The implicit factor
is stable for any alpha dt; the quadratic taper keeps the reflection from the layer's inner
edge small. The layer stands in for a body that goes on beyond the modelled box: waves that
enter it lose their energy instead of ringing between the contact and a rigid support.

The kernels act on one rank's arrays (no MPI): the factor of a node or automaton depends on
its own position only, so results do not depend on the decomposition.
"""
import numpy as np
from numba import njit

from hpc_mca.grid.layout import N_VX, N_VY

AXIS = {"left": 0, "right": 0, "bottom": 1, "top": 1}


@njit(cache=True)
def _alpha(x, y, axis, edge, direction, thickness, rate):
    a = 0.0
    for k in range(axis.shape[0]):
        c = x if axis[k] == 0 else y
        s = direction[k] * (c - edge[k])
        if s < thickness[k]:
            if s < 0.0:
                s = 0.0
            r = 1.0 - s / thickness[k]
            a += rate[k] * r * r
    return a


@njit(cache=True)
def damp_nodes_kernel(nodes, i0, i1, x_first, y0, h, axis, edge, direction, thickness,
                      rate, dt):
    """Relax node velocities of local columns i0..i1-1 (reference x of column i0:
    ``x_first``, rows at y0 + j h), m and s."""
    for i in range(i0, i1):
        x = x_first + (i - i0) * h
        for j in range(nodes.shape[1]):
            a = _alpha(x, y0 + j * h, axis, edge, direction, thickness, rate)
            if a > 0.0:
                f = 1.0 / (1.0 + a * dt)
                nodes[i, j, N_VX] *= f
                nodes[i, j, N_VY] *= f


@njit(cache=True)
def damp_automata_kernel(n, x, y, vx, vy, coupled, axis, edge, direction, thickness, rate,
                         dt):
    """Relax the velocities of automata 0..n-1 that are not coupled to a grid (those
    follow their nodes), at their current positions x, y (m)."""
    for i in range(n):
        if coupled[i] != 0:
            continue
        a = _alpha(x[i], y[i], axis, edge, direction, thickness, rate)
        if a > 0.0:
            f = 1.0 / (1.0 + a * dt)
            vx[i] *= f
            vy[i] *= f


class Absorbers:
    """The job's damping layers as kernel arguments."""

    def __init__(self, absorbers, bounds):
        x0, x1, y0, y1 = bounds
        edges = {"left": x0, "right": x1, "bottom": y0, "top": y1}
        self.args = (np.array([AXIS[a.side] for a in absorbers], dtype=np.int64),
                     np.array([edges[a.side] for a in absorbers], dtype=np.float64),
                     np.array([1.0 if a.side in ("left", "bottom") else -1.0
                               for a in absorbers]),
                     np.array([a.thickness for a in absorbers], dtype=np.float64),
                     np.array([a.rate for a in absorbers], dtype=np.float64))

    def damp_grid(self, solver, dt):
        """Owned nodes of every grid part on this rank."""
        for part in solver.parts:
            n = part.n_owned
            if n == 0:
                continue
            g = part.geom
            x_first = g.x0 + (part.start) * g.h     # local column 1 = global column start
            damp_nodes_kernel(part.nodes, 1, 1 + n, x_first, g.y0, g.h, *self.args, dt)

    def damp_mca(self, mca, dt):
        """Owned automata on this rank."""
        a = mca.sys.a
        damp_automata_kernel(mca.n_owned, a["x"], a["y"], a["vx"], a["vy"], a["coupled"],
                             *self.args, dt)
