"""The grid parts held by one rank: their arrays, ghost columns and the column hand-over.

The step itself is compiled (:mod:`hpc_mca.engine.stages`); this object owns what it works
on (:class:`~hpc_mca.grid.part.GridArrays`), builds the tables it takes (boundaries), moves
ghost columns between ranks (one packed message per neighbour) and hands columns to a
neighbour when a sliding block carries them into its strip. It asks the ``world`` object
(:mod:`hpc_mca.parallel.comm`) to move buffers; it never calls MPI itself.
"""
import numpy as np

from hpc_mca.grid import layout as L
from hpc_mca.grid.boundary import boundary_tables
from hpc_mca.grid.halo import pack_halo as _pack_halo
from hpc_mca.grid.halo import unpack_halo as _unpack_halo
from hpc_mca.grid.kernels import node_mass_kernel, stable_dt_kernel, zone_forces_kernel
from hpc_mca.grid.part import GridArrays
from hpc_mca.parallel import tags

# a column is handed to the neighbour only when its centre lies this fraction of a zone
# inside the neighbour's strip (and comes back only as far inside this one): a column that
# vibrates about a strip edge is not handed back and forth
HANDOVER_HYSTERESIS = 0.5
FOLLOW_INTERVAL = 20            # steps between two hand-over checks


class GridError(RuntimeError):
    """Numerical failure in the grid (inverted zone, non-finite state)."""


def _fill_strip(part, old_part, in_l, keep, in_r):
    """Owned columns of a part's new (freshly allocated) arrays after a hand-over: the
    columns received from the left neighbour, the columns kept from the old arrays (slice
    ``keep`` of their local columns), the columns received from the right; each is copied
    once, straight into place. in_l, in_r: (nodes, zones) column blocks."""
    a = in_l[0].shape[1]
    b = a + (keep.stop - keep.start)
    n = part.n_owned
    for new, old, left, right in ((part.nodes, old_part.nodes, in_l[0], in_r[0]),
                                  (part.zones, old_part.zones, in_l[1], in_r[1])):
        new[:, 1:1 + a] = left
        new[:, 1 + a:1 + b] = old[:, keep]
        new[:, 1 + b:1 + n] = right


class GridSolver:
    """All grid parts of a job, as held by one rank.

    Parameters
    ----------
    geoms : list of :class:`~hpc_mca.grid.part.PartGeometry` (same on all ranks).
    mats : (n_materials, MAT_NC) material table.
    options : job ``[grid]`` options (viscosity_quadratic, viscosity_linear, hourglass).
    boundaries, bounds : job boundaries and domain bounds (x0, x1, y0, y1).
    world : communicator wrapper (``World`` or ``SerialWorld``).
    decomp : :class:`~hpc_mca.parallel.decomposition.Decomposition` (its column ranges are
        set here).
    histories : the run's HistoryTable (boundary histories are registered in it).
    ranges : per part, [(start, stop)] over ranks to start from (default: by reference
        position).
    """

    def __init__(self, geoms, mats, options, boundaries, bounds, world, decomp, histories,
                 ranges=None):
        self.geoms = geoms
        self.mats = mats
        self.gopt = np.array([options.viscosity_quadratic, options.viscosity_linear,
                              options.hourglass])
        self.boundaries = boundaries
        self.bounds = bounds
        self.world = world
        self.decomp = decomp
        self.histories = histories
        self.columns_moved = 0          # columns this rank handed to a neighbour
        self.handovers = 0              # hand-overs this rank took part in
        self.handover_seconds = 0.0     # wall time spent in them
        self.version = 0                # bumped whenever the local arrays are rebuilt
        self.extra_mass = None          # callable(solver) adding coupled-automata masses
        for g in geoms:
            if g.periodic and world.size > g.n_node_cols:
                raise GridError(f"grid part {g.index}: {g.nxz} columns cannot be split over "
                                f"{world.size} ranks (each rank needs at least one column)")
        for p, g in enumerate(geoms):
            decomp.set_ranges(p, ranges[p] if ranges is not None else decomp.column_ranges(g))
            if g.periodic and any(b - a < 1 for a, b in decomp.ranges[p]):
                raise GridError(f"grid part {g.index}: {g.nxz} columns cannot be split over "
                                f"{world.size} ranks (each rank needs at least one column)")
        self.arrays = None
        self._allocate()
        for part in self.parts:
            part.fill_reference_state(mats)

    # -- arrays ---------------------------------------------------------------------------
    @property
    def parts(self):
        return self.arrays.parts

    @property
    def ranges(self):
        return self.decomp.ranges

    def _allocate(self):
        """Fresh arrays for the present ranges (contents zero, zones inactive)."""
        me = self.world.rank
        self.arrays = GridArrays(self.geoms, [self.decomp.ranges[p][me]
                                              for p in range(len(self.geoms))])

    def finish_setup(self):
        """Derived fields, boundary tables, exchange plans after the arrays were filled
        (at start-up, after a restore or a hand-over)."""
        for part in self.parts:
            node_mass_kernel(part.nodes, part.zones)
            zone_forces_kernel(part.nodes, part.zones, self.mats, part.geom.h)
        if self.extra_mass is not None:
            self.extra_mass(self)
        self.bc = boundary_tables(self.parts, self.boundaries, self.bounds, self.histories)
        self._plan_halo()
        self.version += 1

    def bundle(self):
        return self.arrays.bundle()

    def numerics(self):
        return (self.mats, self.gopt)

    # -- halo exchange ----------------------------------------------------------------------
    def _plan_halo(self):
        """One packed message per neighbour rank and direction, items in a fixed order."""
        world, d = self.world, self.decomp
        self.release()
        if world.size == 1:
            return
        send, recv = {}, {}
        for p, part in enumerate(self.parts):
            n = part.n_owned
            if n == 0:
                continue
            left, right = d.column_neighbours(part.geom)
            size = L.NODE_NF * (part.geom.ny + 1)
            # the receiver's left ghost first, then its right ghost (both sides agree)
            for q, col in ((right, n), (left, 1)):
                if q is not None and q != world.rank:
                    send.setdefault(q, []).append((p, col, size))
            for q, col in ((left, 0), (right, n + 1)):
                if q is not None and q != world.rank:
                    recv.setdefault(q, []).append((p, col, size))
        ranks = sorted(set(send) | set(recv))
        # one flat table and buffer per direction for all neighbours (the compiled step packs
        # and unpacks them in one call); each neighbour's message is a slice of the buffer
        s_rows, r_rows, sends, recvs = [], [], [], []
        so = ro = 0
        s_cuts, r_cuts = [], []
        for q in ranks:
            a0 = so
            for p, col, size in send.get(q, []):
                s_rows.append((p, col, so))
                so += size
            s_cuts.append((q, a0, so))
            b0 = ro
            for p, col, size in recv.get(q, []):
                r_rows.append((p, col, ro))
                ro += size
            r_cuts.append((q, b0, ro))
        s_buf, r_buf = np.empty(so), np.empty(ro)
        for q, a0, a1 in s_cuts:
            if a1 > a0:
                sends.append((q, tags.GRID_HALO, s_buf[a0:a1]))
        for q, b0, b1 in r_cuts:
            if b1 > b0:
                recvs.append((q, tags.GRID_HALO, r_buf[b0:b1]))
        self._halo_tables = (np.array(s_rows, dtype=np.int64).reshape(-1, 3), s_buf,
                             np.array(r_rows, dtype=np.int64).reshape(-1, 3), r_buf)
        self._halo = world.persistent(sends, recvs) if ranks else None

    def release(self):
        """Free the persistent requests of the ghost-column exchange."""
        if getattr(self, "_halo", None) is not None:
            self._halo.free()
        self._halo = None

    def halo_bundle(self):
        """XH = (send rows (n, 3): part, local column, buffer offset; send buffer; receive
        rows; receive buffer) of the ghost-column exchange (empty on one rank)."""
        if self._halo is None:
            z = np.zeros((0, 3), np.int64)
            return (z, np.zeros(0), z, np.zeros(0))
        return self._halo_tables

    def halo_exchange(self):
        """(persistent exchange, send buffer, receive buffer) of the ghost-column exchange,
        for the compiled block on several ranks (parallel.jitcomm.plan_of); None on one
        rank."""
        if self._halo is None:
            return None
        return self._halo, self._halo_tables[1], self._halo_tables[3]

    def halo_run(self):
        """Move the packed ghost columns (collective among neighbours)."""
        if self._halo is not None:
            self._halo.run()

    def exchange_halos(self):
        """Fill ghost node columns from their owners (collective among neighbours)."""
        from hpc_mca.engine.stages import halo_self
        a = self.arrays
        halo_self(a.bundle())
        if self._halo is None:
            return
        s_items, s_buf, r_items, r_buf = self._halo_tables
        _pack_halo(a.nodes, a.ptab, a.off, s_items, s_buf)
        self._halo.run()
        _unpack_halo(r_buf, a.ptab, a.off, r_items, a.nodes)

    def exchange_ghost_zones(self):
        """Ghost zone column (local 0) from the left neighbour (after a hand-over)."""
        sends, recvs = [], []
        for p, part in enumerate(self.parts):
            n = part.n_owned
            if n == 0:
                continue
            left, right = self.decomp.column_neighbours(part.geom)
            if right is not None:
                sends.append((right, tags.GRID_HALO_ZONES + p,
                              np.ascontiguousarray(part.zones[:, n])))
            if left is not None:
                buf = np.empty_like(part.zones[:, 0])
                recvs.append((left, tags.GRID_HALO_ZONES + p, buf))
        self.world.exchange(sends, recvs)
        bufs = iter(recvs)
        for p, part in enumerate(self.parts):
            if part.n_owned == 0:
                continue
            left, _ = self.decomp.column_neighbours(part.geom)
            if left is not None:
                part.zones[:, 0] = next(bufs)[2]

    # -- step sizes and diagnostics -----------------------------------------------------------
    def initial_dt(self):
        """Global stable step of the reference configuration, s (before the Courant factor)."""
        local = min([stable_dt_kernel(p.zones, self.mats, p.geom.h) for p in self.parts]
                    + [np.inf])
        return float(self.world.min_array([local])[0])

    def describe_zone(self, p, k_local, j):
        part = self.parts[p]
        g = part.geom
        col = part.local_to_global_col(k_local)
        x = g.x0 + (col + 0.5) * g.h
        y = g.y0 + (j + 0.5) * g.h
        return f"grid part {p} zone (i={col}, j={j}) at x={x:.4g} m, y={y:.4g} m"

    def zone_count(self):
        return int(sum(g.n_active() for g in self.geoms))

    # -- ownership follows position -------------------------------------------------------
    def handover_counts(self):
        """[(n_left, n_right)] per part: the columns this rank would hand to its left and
        right neighbour now (local; follow_positions agrees on them with the others)."""
        d, me = self.decomp, self.world.rank
        counts_local = []
        for p, part in enumerate(self.parts):
            g = part.geom
            n = part.n_owned
            n_left = n_right = 0
            if g.periodic and n > 1:
                left, right = d.column_neighbours(g)
                margin = HANDOVER_HYSTERESIS * g.h
                cols = part.start + np.arange(n)
                centre = g.node_x(cols) + part.nodes[L.N_DX, 1:n + 1].mean(axis=1)
                beyond_l = d.column_distance_to_strip(centre, me) > margin
                owner = d.column_owner_of(centre)
                while n_left < n - 1 and beyond_l[n_left] and owner[n_left] == left:
                    n_left += 1
                while n_right < n - 1 - n_left and beyond_l[n - 1 - n_right] and \
                        owner[n - 1 - n_right] == right:
                    n_right += 1
            counts_local.append((n_left, n_right))
        return counts_local

    def follow_positions(self):
        """Hand columns carried well into a neighbour's strip to that neighbour (collective).

        Only periodic parts translate far enough to need it (a sliding block). A column moves
        when its centre lies more than HANDOVER_HYSTERESIS zones inside the neighbour's
        strip, to the owner of the adjacent column only, so communication stays
        neighbour-only however far the block slides. Returns whether any column moved.
        """
        import time as _time
        world, d = self.world, self.decomp
        if world.size == 1 or not any(g.periodic for g in self.geoms):
            return False
        t0 = _time.perf_counter()
        me = world.rank
        counts = world.allgather(self.handover_counts())
        if all(a == 0 and b == 0 for c in counts for a, b in c):
            return False
        old = self.arrays
        old_ranges = [list(r) for r in d.ranges]
        received = []
        for p, part in enumerate(old.parts):
            g = part.geom
            n = part.n_owned
            n_left, n_right = counts[me][p]
            new_ranges = []
            for r, (a, b) in enumerate(old_ranges[p]):
                lr, rr = (r - 1) % world.size, (r + 1) % world.size
                na = a + counts[r][p][0] - counts[lr][p][1]
                nb = b - counts[r][p][1] + counts[rr][p][0]
                shift = (na // g.n_node_cols) * g.n_node_cols
                new_ranges.append((na - shift, nb - shift))
            left, right = d.column_neighbours(g) if n else (None, None)
            from_right = counts[(me + 1) % world.size][p][0]
            from_left = counts[(me - 1) % world.size][p][1]
            out_l = (np.ascontiguousarray(part.nodes[:, 1:1 + n_left]),
                     np.ascontiguousarray(part.zones[:, 1:1 + n_left]))
            out_r = (np.ascontiguousarray(part.nodes[:, n + 1 - n_right:n + 1]),
                     np.ascontiguousarray(part.zones[:, n + 1 - n_right:n + 1]))
            in_l = (np.empty((L.NODE_NF, from_left, g.ny + 1)),
                    np.empty((L.ZONE_NW, from_left, g.ny)))
            in_r = (np.empty((L.NODE_NF, from_right, g.ny + 1)),
                    np.empty((L.ZONE_NW, from_right, g.ny)))
            base = tags.GRID_HANDOVER + 4 * p
            sends, recvs = [], []
            if n_left:
                sends += [(left, base + 0, out_l[0]), (left, base + 1, out_l[1])]
            if n_right:
                sends += [(right, base + 2, out_r[0]), (right, base + 3, out_r[1])]
            if from_left:
                recvs += [((me - 1) % world.size, base + 2, in_l[0]),
                          ((me - 1) % world.size, base + 3, in_l[1])]
            if from_right:
                recvs += [((me + 1) % world.size, base + 0, in_r[0]),
                          ((me + 1) % world.size, base + 1, in_r[1])]
            world.exchange(sends, recvs)
            self.columns_moved += n_left + n_right
            # the new strip: columns from the left, the kept ones, columns from the right
            received.append((in_l, slice(1 + n_left, n + 1 - n_right), in_r))
            d.set_ranges(p, new_ranges)
        self._allocate()
        for part, old_part, pieces in zip(self.parts, old.parts, received):
            _fill_strip(part, old_part, *pieces)
        # node masses travel with their columns (they include coupled-automata mass), so
        # they are not recomputed here: only the boundary tables and the exchange plans
        self.bc = boundary_tables(self.parts, self.boundaries, self.bounds, self.histories)
        self._plan_halo()
        self.version += 1
        self.exchange_halos()
        self.exchange_ghost_zones()
        self.handovers += 1
        self.handover_seconds += _time.perf_counter() - t0
        return True

    # -- state protocol ---------------------------------------------------------------------
    def state_attrs(self):
        return {}

    def datasets(self):
        """Dict name -> Distributed of this rank's owned grid columns (global order):
        ``grid/p<p>/nodes`` (n_node_cols, ny+1, NODE_NF), ``grid/p<p>/zones`` (nxz, ny,
        ZONE_NF), ``grid/p<p>/centre`` (n_node_cols,) present column centre x, m."""
        from hpc_mca.io.checkpoint import Distributed

        out = {}
        for p, part in enumerate(self.parts):
            g = part.geom
            n = part.n_owned
            rows = (part.start + np.arange(n)) % g.n_node_cols
            nodes = part.owned_nodes_cf()
            zones = part.owned_zones_cf()
            exists = rows < g.nxz
            centre = g.node_x(part.start + np.arange(n)) + nodes[:, :, L.N_DX].mean(axis=1)
            out[f"grid/p{p}/nodes"] = Distributed((g.n_node_cols,) + nodes.shape[1:],
                                                  rows.astype(np.int64), nodes)
            out[f"grid/p{p}/zones"] = Distributed((g.nxz,) + zones.shape[1:],
                                                  rows[exists].astype(np.int64),
                                                  np.ascontiguousarray(zones[exists]))
            out[f"grid/p{p}/centre"] = Distributed((g.n_node_cols,), rows.astype(np.int64),
                                                   np.ascontiguousarray(centre))
        return out

    def restore(self, read):
        """Rebuild this rank's parts from a checkpoint (collective). ``read(select)`` reads
        datasets with the given row selections. Ownership follows the checkpointed column
        centres, so any rank count works; ghost columns are read directly (they equal the
        owners' copies bit for bit)."""
        names = {f"grid/p{p}/centre": None for p in range(len(self.geoms))}
        _, centres = read(names)
        select, masks = {}, {}
        me = self.world.rank
        for p, g in enumerate(self.geoms):
            self.decomp.set_ranges(p, self.decomp.column_ranges(g, centres[f"grid/p{p}/centre"]))
            start, stop = self.decomp.ranges[p][me]
            cols = np.arange(start - 1, stop + 1)
            exists = np.array([g.column_exists(c) for c in cols], dtype=bool)
            select[f"grid/p{p}/nodes"] = np.array([g.wrap(c) for c in cols[exists]],
                                                  dtype=np.int64)
            zcols = cols[:-1]
            zexists = np.array([g.zone_exists(c) for c in zcols], dtype=bool)
            select[f"grid/p{p}/zones"] = np.array([g.wrap(c) % max(g.nxz, 1)
                                                   for c in zcols[zexists]], dtype=np.int64)
            masks[p] = (exists, zexists)
        _, data = read(select)
        self._allocate()
        for p, part in enumerate(self.parts):
            exists, zexists = masks[p]
            part.nodes[:, exists] = np.moveaxis(data[f"grid/p{p}/nodes"], -1, 0)
            part.zones[:L.ZONE_NF, zexists] = np.moveaxis(data[f"grid/p{p}/zones"], -1, 0)
        # masses and corner forces are state (read above): only the tables are rebuilt
        self.bc = boundary_tables(self.parts, self.boundaries, self.bounds, self.histories)
        self._plan_halo()
        self.version += 1

    def owned_state(self):
        """[(start, owned nodes (n, ny+1, NODE_NF), owned zones (n, ny, ZONE_NF))] per part,
        column-first (for gathered dumps and snapshots)."""
        return [(part.start, part.owned_nodes_cf(), part.owned_zones_cf())
                for part in self.parts]
