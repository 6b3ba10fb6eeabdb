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

from hpc_mca.grid.layout import N_DX, N_DY, N_MASS, N_VX, N_VY
from hpc_mca.jit import njit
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
    the nodes with the relaxed velocity. Components with bc_flag (2, nl, ny+1) set are
    prescribed and kept. v_old (2, nl, j1-j0): the velocities of those rows before the update
    (t^{n-1/2}). Returns the layers' work over the step, J/m: impulse times mid-step
    velocity, the bookkeeping of the boundary reactions (grid.kernels.node_update_kernel),
    exact for leapfrog."""
    work = 0.0
    for i in range(i0, i1):
        x = x_first + (i - i0) * h
        for j in range(j0, j1):
            m = nodes[N_MASS, i, j]
            if m <= 0.0:
                continue
            vx0 = nodes[N_VX, i, j]
            vy0 = nodes[N_VY, i, j]
            vx1, vy1 = _relax(vx0, vy0, x, y0 + j * h, axis, edge, direction, thickness,
                              rate, vref, dt_v)
            if bc_flag[0, i, j] != 0:
                vx1 = vx0
            if bc_flag[1, i, j] != 0:
                vy1 = vy0
            work += m * ((vx1 - vx0) * 0.5 * (v_old[0, i, j - j0] + vx1)
                         + (vy1 - vy0) * 0.5 * (v_old[1, i, j - j0] + vy1))
            nodes[N_VX, i, j] = vx1
            nodes[N_VY, i, j] = vy1
            nodes[N_DX, i, j] += dt_x * (vx1 - vx0)
            nodes[N_DY, i, j] += dt_x * (vy1 - vy0)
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


def row_bands(absorbers, g):
    """Merged node-row intervals [(j0, j1)] of grid part geometry g that a layer reaches (a
    layer along the left or right side reaches every row): the only rows the grid kernel
    visits and whose velocities are kept, so a thin layer costs a thin band."""
    n_rows = g.ny + 1
    bands = []
    for a in absorbers:
        if AXIS[a.side] == 0:
            bands.append((0, n_rows))
            continue
        e = a.edge
        lo, hi = (e, e + a.thickness) if a.side == "bottom" else (e - a.thickness, e)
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
    return merged


class _Layer:
    """One absorber with the coordinate of its side (m)."""

    def __init__(self, absorber, bounds):
        x0, x1, y0, y1 = bounds
        self.side = absorber.side
        self.edge = {"left": x0, "right": x1, "bottom": y0, "top": y1}[absorber.side]
        self.thickness = absorber.thickness
        self.rate = absorber.rate
        self.vx, self.vy = absorber.vx, absorber.vy


class Absorbers:
    """The job's damping layers as kernel tables (engine.stages: ABS_* order).

    absorbers : the job's ``[[absorbers]]``; bounds : domain (x0, x1, y0, y1), m;
    histories : the run's :class:`~hpc_mca.engine.histories.HistoryTable` (the layers'
    reference velocities are registered there).
    """

    def __init__(self, absorbers, bounds, histories):
        self.layers = [_Layer(a, bounds) for a in absorbers]
        k = len(self.layers)
        self.axis = np.array([AXIS[a.side] for a in self.layers], dtype=np.int64)
        self.edge = np.array([a.edge for a in self.layers], dtype=np.float64)
        self.direction = np.array([1.0 if a.side in ("left", "bottom") else -1.0
                                   for a in self.layers], dtype=np.float64)
        self.thickness = np.array([a.thickness for a in self.layers], dtype=np.float64)
        self.rate = np.array([a.rate for a in self.layers], dtype=np.float64)
        self.vref_hist = np.array([[histories.register(a.vx), histories.register(a.vy)]
                                   for a in self.layers], dtype=np.int64).reshape(k, 2)

    def bands(self, geoms):
        """(n_bands, 3) int64 rows (part, j0, j1) of the node rows the layers reach."""
        rows = [(g.index, j0, j1) for g in geoms for j0, j1 in row_bands(self.layers, g)]
        return np.array(rows, dtype=np.int64).reshape(-1, 3)

    @staticmethod
    def empty_args():
        z = np.zeros(0)
        return (np.zeros(0, np.int64), z, z, z, z, np.zeros((0, 2), np.int64))

    def args(self):
        """(axis, edge, direction, thickness, rate, vref_hist) of the layers."""
        return (self.axis, self.edge, self.direction, self.thickness, self.rate,
                self.vref_hist)
