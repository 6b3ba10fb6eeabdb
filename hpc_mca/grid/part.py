"""Grid parts: their global description, and the strips of them one rank holds in flat buffers.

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

All parts of a rank live in a few flat buffers (:class:`GridArrays`), one per kind of array,
so that the compiled step takes the same handful of arguments whatever the number of parts;
``GridPart`` gives the numpy views of one part (field-first layout, see
:mod:`hpc_mca.grid.layout`).
"""
from dataclasses import dataclass

import numpy as np

from hpc_mca.grid import layout as L


@dataclass
class PartGeometry:
    """Global description of a grid part (identical on every rank), without arrays of the
    part's size: the zones' materials are the rectangles ``rects`` of the job's grid blocks.

    rects : tuple of (i0, i1, j0, j1, material) zone-index ranges of the part (i along x,
        j along y, half-open), which tile it; or give ``zone_material`` ((nxz, ny) int32,
        -1: no zone) for a small hand-made part (tests, tools).
    """
    index: int
    x0: float
    y0: float
    h: float
    nxz: int
    ny: int
    periodic: bool
    zone_material: np.ndarray = None
    rects: tuple = None

    def __post_init__(self):
        if self.rects is None:
            if self.zone_material is None:
                raise ValueError("PartGeometry needs rects or zone_material")
            self.zone_material = np.ascontiguousarray(self.zone_material, dtype=np.int32)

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

    # -- materials of the zones, by column range ------------------------------------------
    def material_columns(self, c0, c1):
        """(c1 - c0, ny) int32 material index of the zones of columns c0 <= c < c1 (in
        [0, nxz)), -1 where there is no zone."""
        if self.rects is None:
            return self.zone_material[c0:c1]
        out = np.full((c1 - c0, self.ny), -1, dtype=np.int32)
        for i0, i1, j0, j1, mat in self.rects:
            a, b = max(i0, c0), min(i1, c1)
            if a < b:
                out[a - c0:b - c0, j0:j1] = mat
        return out

    def material_at(self, k, j):
        """Material index of zone (k, j), -1 for none."""
        return int(self.material_columns(k, k + 1)[0, j])

    def active_per_column(self):
        """(nxz,) number of zones in each column."""
        if self.rects is None:
            return (self.zone_material >= 0).sum(axis=1)
        out = np.zeros(self.nxz, dtype=np.int64)
        for i0, i1, j0, j1, _ in self.rects:
            out[i0:i1] += j1 - j0
        return out

    def n_active(self):
        return int(self.active_per_column().sum())

    def materials(self):
        """Material indices present in the part."""
        if self.rects is None:
            return sorted(int(m) for m in np.unique(self.zone_material) if m >= 0)
        return sorted({int(r[4]) for r in self.rects})


class GridArrays:
    """Flat buffers of every grid part held by one rank, and the part tables.

    ``ranges`` : per part, the owned (start, stop) node columns. Buffers (float64 unless
    stated), each the concatenation over parts of the part's block:

    * ``nodes`` (NODE_NF, nl, ny+1), ``zones`` (ZONE_NW, nl-1, ny) with nl = n + 2 local columns;
    * ``fext`` external force, ``bc_val`` prescribed velocity, ``bc_flag`` (int8) its flag,
      ``fcpl`` / ``fcpl_ext`` force of the coupled automata (internal / external part), each
      (2, nl, ny+1), N/m and m/s.

    ``ptab`` (n_parts, P_NTAB) int64 and ``pgeo`` (n_parts, 3) float64 are the part tables of
    :mod:`hpc_mca.grid.layout`; ``off`` (n_parts, 3) int64 the offsets of each part's block in
    ``nodes``, ``zones`` and the two-component buffers.
    """

    def __init__(self, geoms, ranges):
        self.geoms = geoms
        n_parts = len(geoms)
        self.ptab = np.zeros((n_parts, L.P_NTAB), dtype=np.int64)
        self.pgeo = np.zeros((n_parts, 3))
        self.off = np.zeros((n_parts, 3), dtype=np.int64)
        on = oz = ov = 0
        for p, (g, (start, stop)) in enumerate(zip(geoms, ranges)):
            n = stop - start
            nl = n + 2
            self.ptab[p] = (n, start, g.n_node_cols, g.nxz, int(g.periodic), g.ny)
            self.pgeo[p] = (g.x0, g.y0, g.h)
            self.off[p] = (on, oz, ov)
            on += L.NODE_NF * nl * (g.ny + 1)
            oz += L.ZONE_NW * (nl - 1) * g.ny
            ov += 2 * nl * (g.ny + 1)
        self.nodes = np.zeros(on)
        self.zones = np.zeros(oz)
        self.fext = np.zeros(ov)
        self.bc_val = np.zeros(ov)
        self.bc_flag = np.zeros(ov, dtype=np.int8)
        self.fcpl = np.zeros(ov)
        self.fcpl_ext = np.zeros(ov)
        self.parts = [GridPart(self, p) for p in range(n_parts)]
        for part in self.parts:
            part.zones[L.Z_MAT] = -1.0

    def bundle(self):
        """The tuple the compiled step takes (hpc_mca.engine.stages: GRID_* order)."""
        return (self.nodes, self.zones, self.fext, self.bc_val, self.bc_flag, self.fcpl,
                self.fcpl_ext, self.ptab, self.pgeo, self.off)


class GridPart:
    """Views of one part's block in :class:`GridArrays` (the strip [start, stop))."""

    def __init__(self, arrays, p):
        g = arrays.geoms[p]
        self.geom = g
        self.index = p
        n, start = int(arrays.ptab[p, L.P_NOWN]), int(arrays.ptab[p, L.P_START])
        self.start = start
        self.stop = start + n
        nl, ny1 = n + 2, g.ny + 1
        on, oz, ov = (int(v) for v in arrays.off[p])
        self.nodes = arrays.nodes[on:on + L.NODE_NF * nl * ny1].reshape(L.NODE_NF, nl, ny1)
        self.zones = arrays.zones[oz:oz + L.ZONE_NW * (nl - 1) * g.ny].reshape(
            L.ZONE_NW, nl - 1, g.ny)
        vec = slice(ov, ov + 2 * nl * ny1)
        self.fext = arrays.fext[vec].reshape(2, nl, ny1)
        self.bc_val = arrays.bc_val[vec].reshape(2, nl, ny1)
        self.bc_flag = arrays.bc_flag[vec].reshape(2, nl, ny1)
        self.fcpl = arrays.fcpl[vec].reshape(2, nl, ny1)
        self.fcpl_ext = arrays.fcpl_ext[vec].reshape(2, nl, ny1)

    @classmethod
    def standalone(cls, geom, mats, start=0, stop=None):
        """A part with arrays of its own (no other parts), filled with the reference state
        and its derived fields: for unit checks of the kernels and for tools."""
        stop = geom.n_node_cols if stop is None else stop
        ranges = [(start, stop)]
        arrays = GridArrays([geom], ranges)
        part = arrays.parts[0]
        part.fill_reference_state(mats)
        part.refresh_derived(mats)
        return part

    def refresh_derived(self, mats):
        """Node masses and corner forces from the present zone state."""
        from hpc_mca.grid.kernels import node_mass_kernel, zone_forces_kernel

        node_mass_kernel(self.nodes, self.zones)
        zone_forces_kernel(self.nodes, self.zones, mats, self.geom.h)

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
        off = (col - self.start) % g.n_node_cols if g.periodic else col - self.start
        if 0 <= off < self.n_owned:
            return off + 1
        return None

    def held_local_col(self, col):
        """Local index of a global column held here (owned or ghost), or None."""
        g = self.geom
        n_local = self.n_owned + 2
        off = (col - (self.start - 1)) % g.n_node_cols if g.periodic else col - (self.start - 1)
        if 0 <= off < n_local and g.column_exists(self.start - 1 + off):
            return off
        return None

    def owned_node_slice(self):
        return slice(1, 1 + self.n_owned)

    # -- construction ---------------------------------------------------------------------
    def fill_reference_state(self, mats):
        """Zones at rest in the reference configuration (material, mass, area)."""
        g = self.geom
        h2 = g.h * g.h
        for k in range(self.zones.shape[1]):
            col = self.start - 1 + k
            if not g.zone_exists(col):
                continue
            c = g.wrap(col) % g.nxz
            mat_col = g.material_columns(c, c + 1)[0]
            active = mat_col >= 0
            self.zones[L.Z_MAT, k] = np.where(active, mat_col, -1).astype(float)
            rho = mats[np.maximum(mat_col, 0), L.M_RHO]
            self.zones[L.Z_MASS, k] = np.where(active, rho * h2, 0.0)
            self.zones[L.Z_AREA, k] = np.where(active, h2, 0.0)

    # -- global-order (column-first) views for checkpoints and dumps ----------------------
    def owned_nodes_cf(self):
        """(n, ny+1, NODE_NF) copy of the owned node columns, column-first."""
        n = self.n_owned
        return np.ascontiguousarray(np.moveaxis(self.nodes[:, 1:n + 1], 0, -1))

    def owned_zones_cf(self):
        """(n, ny, ZONE_NF) copy of the owned zone columns, column-first (state fields)."""
        n = self.n_owned
        return np.ascontiguousarray(np.moveaxis(self.zones[:L.ZONE_NF, 1:n + 1], 0, -1))
