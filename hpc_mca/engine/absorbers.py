"""Damping layers along sides of the domain (job ``[[absorbers]]``, config.model.Absorber).

In the band within ``thickness`` of a side the velocities of grid nodes and of free
automata relax towards the layer's reference velocity v_ref(t) (zero by default; the drive's
velocity on a driven side) at alpha(s) = rate (1 - s/thickness)^2, s = distance from the
side: v <- (v + sum_k alpha_k dt v_ref,k) / (1 + sum_k alpha_k dt) once per step, after the
velocity update (the sum runs over the layers that overlap at a corner); positions move
with the relaxed velocity (as if the damping were one of the step's forces) and its work
enters the energy balance. Velocity components that a boundary prescribes are left to it. The implicit factor
is stable for any alpha dt; the quadratic taper keeps the reflection from the layer's inner
edge small. The layer stands in for a body that goes on beyond the modelled box: waves that
enter it lose their energy instead of ringing between the contact and a rigid support.

The kernels act on one rank's arrays (no MPI): the factor of a node or automaton depends on
its own position only, so results do not depend on the decomposition.
"""
import numpy as np
from numba import njit

from hpc_mca.grid.layout import N_DX, N_DY, N_MASS, N_VX, N_VY
from hpc_mca.mca.damping import set_relaxed_velocity

AXIS = {"left": 0, "right": 0, "bottom": 1, "top": 1}


@njit(cache=True)
def _relax(vx, vy, x, y, axis, edge, direction, thickness, rate, vref, dt):
    """(vx, vy) after one step of relaxation at the point (x, y); vref: (k, 2) m/s."""
    adt = 0.0
    px = 0.0
    py = 0.0
    for k in range(axis.shape[0]):
        c = x if axis[k] == 0 else y
        s = direction[k] * (c - edge[k])
        if s < thickness[k]:
            if s < 0.0:
                s = 0.0
            r = 1.0 - s / thickness[k]
            a = rate[k] * r * r * dt
            adt += a
            px += a * vref[k, 0]
            py += a * vref[k, 1]
    if adt == 0.0:
        return vx, vy
    return (vx + px) / (1.0 + adt), (vy + py) / (1.0 + adt)


@njit(cache=True)
def damp_nodes_kernel(nodes, v_old, bc_flag, i0, i1, j0, j1, x_first, y0, h, axis, edge,
                      direction, thickness, rate, vref, dt_v, dt_x):
    """Relax node velocities of local columns i0..i1-1 and rows j0..j1-1 (reference x of
    column i0: ``x_first``, rows at y0 + j h), m and s, after their leapfrog update, and move
    the nodes with the relaxed velocity. Components with bc_flag (n, ny+1, 2) set are
    prescribed and kept. v_old (n, j1-j0, 2): the velocities of those rows before the update
    (t^{n-1/2}). Returns the layers' work over the step, J/m: impulse times mid-step
    velocity, the bookkeeping of the boundary reactions (grid.kernels.node_update_kernel),
    exact for leapfrog."""
    work = 0.0
    for i in range(i0, i1):
        x = x_first + (i - i0) * h
        for j in range(j0, j1):
            m = nodes[i, j, N_MASS]
            if m <= 0.0:
                continue
            vx0 = nodes[i, j, N_VX]
            vy0 = nodes[i, j, N_VY]
            vx1, vy1 = _relax(vx0, vy0, x, y0 + j * h, axis, edge, direction, thickness,
                              rate, vref, dt_v)
            if bc_flag[i, j, 0] != 0:
                vx1 = vx0
            if bc_flag[i, j, 1] != 0:
                vy1 = vy0
            work += m * ((vx1 - vx0) * 0.5 * (v_old[i, j - j0, 0] + vx1)
                         + (vy1 - vy0) * 0.5 * (v_old[i, j - j0, 1] + vy1))
            nodes[i, j, N_VX] = vx1
            nodes[i, j, N_VY] = vy1
            nodes[i, j, N_DX] += dt_x * (vx1 - vx0)
            nodes[i, j, N_DY] += dt_x * (vy1 - vy0)
    return work


@njit(cache=True)
def damp_automata_kernel(n, x, y, vx, vy, vx_old, vy_old, mass, coupled, prescribed, axis,
                         edge, direction, thickness, rate, vref, dt):
    """Relax the velocities of automata 0..n-1 that are not coupled to a grid (those
    follow their nodes) after their leapfrog update, at their positions x, y (m), and move
    them with the relaxed velocity; components with ``prescribed`` (n, 2) set are kept (a
    boundary holds them). vx_old, vy_old: velocities before the update. Returns the layers'
    work on them, J/m (same bookkeeping as the nodes)."""
    work = 0.0
    for i in range(n):
        if coupled[i] != 0:
            continue
        vx1, vy1 = _relax(vx[i], vy[i], x[i], y[i], axis, edge, direction, thickness, rate,
                          vref, dt)
        work += set_relaxed_velocity(i, vx1, vy1, vx_old[i], vy_old[i], x, y, vx, vy, mass,
                                     prescribed, dt)
    return work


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
        self.references = [(a.vx, a.vy) for a in absorbers]
        self._band_cache = {}          # grid part index -> node-row bands in reach

    def vref(self, t):
        """(k, 2) reference velocities of the layers at time t, m/s."""
        return np.array([[_value(vx, t), _value(vy, t)] for vx, vy in self.references],
                        dtype=np.float64).reshape(-1, 2)

    def _bands(self, g):
        """Merged node-row intervals [(j0, j1)] of grid part geometry g that a layer reaches
        (a layer along the left or right side reaches every row): the only rows the grid
        kernel visits and whose velocities are kept, so a thin layer costs a thin band.
        Cached per part (the geometry is fixed)."""
        if g.index in self._band_cache:
            return self._band_cache[g.index]
        n_rows = g.ny + 1
        axis, edge, direction, thickness, _ = self.args
        bands = []
        for ax, e, d, th in zip(axis, edge, direction, thickness):
            if ax == 0:
                bands.append((0, n_rows))
                continue
            lo, hi = (e, e + th) if d > 0 else (e - th, e)     # y range of the layer
            j0 = int(np.floor((lo - g.y0) / g.h)) - 1           # one row of margin each
            j1 = int(np.ceil((hi - g.y0) / g.h)) + 2            # side: the kernel tests
            j0, j1 = max(j0, 0), min(j1, n_rows)                # each node itself
            if j0 < j1:
                bands.append((j0, j1))
        merged = []
        for j0, j1 in sorted(bands):
            if merged and j0 <= merged[-1][1]:
                merged[-1] = (merged[-1][0], max(merged[-1][1], j1))
            else:
                merged.append((j0, j1))
        self._band_cache[g.index] = merged
        return merged

    def remember_grid(self, solver):
        """Keep the node velocities t^{n-1/2} of the rows in reach before the grid's
        leapfrog update."""
        self._v_grid = [[(j0, j1, part.nodes[:, j0:j1, N_VX:N_VY + 1].copy())
                         for j0, j1 in self._bands(part.geom)] for part in solver.parts]

    def damp_grid(self, solver, t, dt_v, dt_x):
        """Owned nodes of every grid part on this rank after their update; their velocities
        are at t (s). Returns the layers' work on them over the step, J/m."""
        work = 0.0
        vref = self.vref(t)
        for part, kept in zip(solver.parts, self._v_grid):
            n = part.n_owned
            if n == 0:
                continue
            g = part.geom
            x_first = g.x0 + (part.start) * g.h     # local column 1 = global column start
            for j0, j1, v_old in kept:
                work += damp_nodes_kernel(part.nodes, v_old, part.bc_flag, 1, 1 + n, j0, j1,
                                          x_first, g.y0, g.h, *self.args, vref, dt_v, dt_x)
        return work

    def remember_mca(self, mca):
        """Keep the velocities of the owned automata before their leapfrog update."""
        a = mca.sys.a
        self._v_mca = (a["vx"][:mca.n_owned].copy(), a["vy"][:mca.n_owned].copy())

    def damp_mca(self, mca, t, dt):
        """Owned automata on this rank after their update; their velocities are at t (s).
        Returns the layers' work on them over the step, J/m."""
        a = mca.sys.a
        return damp_automata_kernel(mca.n_owned, a["x"], a["y"], a["vx"], a["vy"],
                                    *self._v_mca, a["mass"], a["coupled"],
                                    mca.bc.prescribed, *self.args, self.vref(t), dt)


def _value(hist, t):
    return hist(t) if callable(hist) else float(hist)
