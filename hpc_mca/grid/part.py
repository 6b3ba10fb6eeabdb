"""One rectangular grid region ("part") and the strip of it that this rank holds.

A part is a structured lattice of ``nxz`` x ``ny`` square zones of size ``h`` with its lower
left reference corner at (x0, y0). Node columns: ``nxz + 1``, or ``nxz`` when the part is
periodic along x (node column ``nxz`` is column 0). A rank owns the node columns
``start <= c < stop`` (unwrapped: for periodic parts ``stop`` may exceed the column count)
and the zone columns with the same indices; its local arrays hold one ghost node column on
each side and one ghost zone column on the left::

    local node i   :  0      1 ...              n        n+1      (n = stop - start)
    global column  :  start-1  start ...      stop-1     stop
    local zone k   :  0      1 ...              n                 (zone k between nodes k, k+1)

The ghost zone is computed redundantly from the (exchanged) ghost nodes, so only node
columns travel each step.
"""
from dataclasses import dataclass

import numpy as np

from hpc_mca.grid import layout as L
from hpc_mca.grid.kernels import node_mass_kernel, zone_forces_kernel


@dataclass
class PartGeometry:
    """Global description of a grid part (identical on every rank).

    zone_material : (nxz, ny) int32, material index of each zone (-1: no zone).
    """
    index: int
    x0: float
    y0: float
    h: float
    nxz: int
    ny: int
    periodic: bool
    zone_material: np.ndarray

    @property
    def n_node_cols(self):
        return self.nxz if self.periodic else self.nxz + 1

    @property
    def length_x(self):
        return self.nxz * self.h

    def node_x(self, col):
        """Reference x of node column ``col`` (global, may be unwrapped), m."""
        return self.x0 + np.asarray(col) * self.h

    def node_y(self, row):
        return self.y0 + np.asarray(row) * self.h

    def wrap(self, col):
        """Global column index in [0, n_node_cols) (periodic) or unchanged."""
        return col % self.n_node_cols if self.periodic else col

    def column_exists(self, col):
        return self.periodic or 0 <= col < self.n_node_cols

    def zone_exists(self, col):
        return self.periodic or 0 <= col < self.nxz


class GridPart:
    """Local arrays of the strip [start, stop) of one :class:`PartGeometry` on this rank."""

    def __init__(self, geom, start, stop, mats):
        self.geom = geom
        self.mats = mats
        self.start = int(start)
        self.stop = int(stop)
        n = self.stop - self.start
        ny = geom.ny
        self.nodes = np.zeros((n + 2, ny + 1, L.NODE_NF))
        self.zones = np.zeros((n + 1, ny, L.ZONE_NF))
        self.zones[..., L.Z_MAT] = -1.0
        self.fext = np.zeros((n + 2, ny + 1, 2))
        self.bc_flag = np.zeros((n + 2, ny + 1, 2), dtype=np.int8)
        self.bc_val = np.zeros((n + 2, ny + 1, 2))
        self.fcpl = np.zeros((n + 2, ny + 1, 2))    # force of coupled automata, N/m
        self.fcpl_ext = np.zeros((n + 2, ny + 1, 2))  # tractions acting on them, N/m

    # -- index helpers --------------------------------------------------------------------
    @property
    def n_owned(self):
        return self.stop - self.start

    def local_to_global_col(self, i):
        """Global (wrapped) column of local node/zone index ``i``."""
        return self.geom.wrap(self.start - 1 + i)

    def global_to_local_col(self, col):
        """Local index of owned global column ``col``, or None if not owned here."""
        g = self.geom
        if g.periodic:
            off = (col - self.start) % g.n_node_cols
        else:
            off = col - self.start
        if 0 <= off < self.n_owned:
            return off + 1
        return None

    # -- construction ---------------------------------------------------------------------
    def fill_reference_state(self):
        """Zones at rest in the reference configuration (material, mass, area)."""
        g = self.geom
        h2 = g.h * g.h
        for k in range(self.zones.shape[0]):
            col = self.start - 1 + k
            if not g.zone_exists(col):
                continue
            mat_col = g.zone_material[g.wrap(col) % g.nxz]
            active = mat_col >= 0
            self.zones[k, :, L.Z_MAT] = np.where(active, mat_col, -1).astype(float)
            rho = self.mats[np.maximum(mat_col, 0), L.M_RHO]
            self.zones[k, :, L.Z_MASS] = np.where(active, rho * h2, 0.0)
            self.zones[k, :, L.Z_AREA] = np.where(active, h2, 0.0)
        self.refresh_derived()

    def refresh_derived(self):
        """Recompute node masses and corner forces from the present zone state."""
        node_mass_kernel(self.nodes, self.zones)
        zone_forces_kernel(self.nodes, self.zones, self.mats, self.geom.h)

    # -- column blocks for hand-over --------------------------------------------------------
    def take_columns(self, first, count):
        """Copy of the node and zone data of ``count`` owned local columns from ``first``."""
        sl = slice(first, first + count)
        return np.ascontiguousarray(self.nodes[sl]), np.ascontiguousarray(self.zones[sl])

    def owned_node_slice(self):
        return slice(1, 1 + self.n_owned)

    def owned_zone_slice(self):
        return slice(1, 1 + self.n_owned)
