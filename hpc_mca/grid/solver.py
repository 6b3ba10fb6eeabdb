"""Time stepping of all grid parts held by this rank, with halo exchange and column hand-over.

The solver calls the numba kernels on local arrays and asks the ``world`` object
(:mod:`hpc_mca.parallel.comm`) to move column blocks; it never calls MPI itself.
"""
import numpy as np

from hpc_mca.grid import layout as L
from hpc_mca.grid.boundary import BoundarySet
from hpc_mca.grid.kernels import (
    load_interface_nodes_kernel, node_update_kernel, stable_dt_kernel,
    unload_interface_nodes_kernel, zone_energy_kernel, zone_update_kernel,
)
from hpc_mca.grid.part import GridPart
from hpc_mca.parallel.decomposition import column_ranges, owner_of

LEFTWARD, RIGHTWARD = 0, 1      # message tags: direction the data travels


class GridError(RuntimeError):
    """Numerical failure in the grid (inverted zone, non-finite state)."""


class GridSolver:
    """All grid parts of a job, as held by one rank.

    Parameters
    ----------
    geoms : list of :class:`~hpc_mca.grid.part.PartGeometry` (same on all ranks).
    mats : (n_materials, MAT_NC) material table.
    options : job ``[grid]`` options (viscosity_quadratic, viscosity_linear, hourglass).
    boundaries, bounds : job boundaries and domain bounds (x0, x1, y0, y1).
    world : communicator wrapper (``World`` or ``SerialWorld``).
    strip : (nranks + 1,) strip edges along x.
    """

    def __init__(self, geoms, mats, options, boundaries, bounds, world, strip):
        self.geoms = geoms
        self.mats = mats
        self.cq = options.viscosity_quadratic
        self.cl = options.viscosity_linear
        self.kappa = options.hourglass
        self.boundaries = boundaries
        self.bounds = bounds
        self.world = world
        self.strip = strip
        self.err = np.zeros(5, dtype=np.int64)
        self.dt_min_zone = None      # (part, local k, j) of the smallest stable step
        self.columns_moved = 0     # columns this rank handed to a neighbour (diagnostic)
        self.version = 0           # bumped whenever the local parts are rebuilt
        self.coupled_nodes = None  # callable(p) -> (cols, rows) of interface nodes, or None
        self.ranges = []     # per part: list over ranks of (start, stop)
        self.parts = []
        self.bcs = []
        for g in geoms:
            ranges = self._initial_ranges(g)
            self.ranges.append(ranges)
            start, stop = ranges[world.rank]
            part = GridPart(g, start, stop, mats)
            part.fill_reference_state()
            self.parts.append(part)
        self._rebuild_boundaries()

    # -- decomposition --------------------------------------------------------------------
    def _initial_ranges(self, g):
        cols = np.arange(g.n_node_cols)
        centre = g.node_x(cols)          # ownership by node position (see coupling)
        period = g.length_x if g.periodic else None
        owners = owner_of(centre, self.strip, period)
        ranges = column_ranges(owners, self.world.size, g.periodic)
        if g.periodic and any(b - a < 1 for a, b in ranges):
            raise GridError(f"grid part {g.index}: {g.nxz} columns cannot be split over "
                            f"{self.world.size} ranks (each rank needs at least one column)")
        return ranges

    def _neighbours(self, p):
        """(left owner, right owner) of part p's ghost columns, None at a physical edge."""
        g = self.geoms[p]
        start, stop = self.ranges[p][self.world.rank]
        if stop <= start:
            return None, None
        out = []
        for col in (start - 1, stop):
            if not g.column_exists(col):
                out.append(None)
                continue
            col = g.wrap(col)
            owner = None
            for r, (a, b) in enumerate(self.ranges[p]):
                off = (col - a) % g.n_node_cols if g.periodic else col - a
                if b > a and 0 <= off < b - a:
                    owner = r
                    break
            out.append(owner)
        return out[0], out[1]

    def _rebuild_boundaries(self):
        self.version += 1
        self.bcs = [BoundarySet(part, self.boundaries, self.bounds) for part in self.parts]
        self.neigh = [self._neighbours(p) for p in range(len(self.parts))]

    # -- halo exchange ----------------------------------------------------------------------
    def exchange_halos(self, with_zones=False):
        """Fill ghost node columns (and the ghost zone column) from their owners."""
        sends, recvs = [], []
        for p, part in enumerate(self.parts):
            left, right = self.neigh[p]
            n = part.n_owned
            if n == 0:
                continue
            base = 4 * p
            if left is not None:
                sends.append((left, base + LEFTWARD, part.nodes[1]))
                recvs.append((left, base + RIGHTWARD, part.nodes[0]))
            if right is not None:
                sends.append((right, base + RIGHTWARD, part.nodes[n]))
                recvs.append((right, base + LEFTWARD, part.nodes[n + 1]))
            if with_zones:
                if right is not None:
                    sends.append((right, base + 2, part.zones[n]))
                if left is not None:
                    recvs.append((left, base + 2, part.zones[0]))
        self.world.exchange(sends, recvs)

    # -- one step ---------------------------------------------------------------------------
    def initial_dt(self):
        """Global stable step of the reference configuration, s (before the Courant factor)."""
        local = min([stable_dt_kernel(p.zones, self.mats, p.geom.h) for p in self.parts] + [np.inf])
        return float(self.world.min_array([local])[0])

    def advance_nodes(self, t, dt_v, dt_x):
        """Boundary values, node velocities and displacements; returns (KE_local, W_local)."""
        ke = 0.0
        work = 0.0
        for p, (part, bc) in enumerate(zip(self.parts, self.bcs)):
            if part.n_owned == 0:
                continue
            bc.apply(t, t + 0.5 * dt_x)
            cpl = self.coupled_nodes(p) if self.coupled_nodes is not None else None
            if cpl is not None:
                # the MCA force on interface nodes is internal to the body: add it to the
                # node forces but keep its work out of the external work
                li, row = cpl
                v_old = np.empty((li.shape[0], 2))
                load_interface_nodes_kernel(li, row, part.fext, part.fcpl, part.fcpl_ext,
                                            part.nodes, not bc.has_tractions, v_old)
            k, w = node_update_kernel(part.nodes, part.zones, part.fext, part.bc_flag,
                                      part.bc_val, 1, 1 + part.n_owned, dt_v, dt_x)
            if cpl is not None:
                w -= unload_interface_nodes_kernel(li, row, part.fext, part.fcpl,
                                                   part.fcpl_ext, part.nodes, v_old, dt_v)
            ke += k
            work += w
        return ke, work

    def advance_zones(self, dt):
        """Stress update of all local zones; returns (local stable step, error tuple)."""
        dt_min = np.inf
        self.err[:] = 0
        bad = None
        for p, part in enumerate(self.parts):
            if part.n_owned == 0:
                continue
            d = zone_update_kernel(part.nodes, part.zones, self.mats, part.geom.h, dt,
                                   self.cq, self.cl, self.kappa, self.err)
            if d < dt_min:
                self.dt_min_zone = (p, int(self.err[3]), int(self.err[4]))
            dt_min = min(dt_min, d)
            if self.err[0] != L.ERR_NONE and bad is None:
                bad = (p, int(self.err[0]), int(self.err[1]), int(self.err[2]))
                self.err[:3] = 0
        return dt_min, bad

    def describe_zone(self, p, k_local, j):
        part = self.parts[p]
        g = part.geom
        col = part.local_to_global_col(k_local)
        x = g.x0 + (col + 0.5) * g.h
        y = g.y0 + (j + 0.5) * g.h
        return f"grid part {p} zone (i={col}, j={j}) at x={x:.4g} m, y={y:.4g} m"

    def internal_energy(self):
        return sum(zone_energy_kernel(p.zones, 1, 1 + p.n_owned) for p in self.parts)

    # -- ownership follows position -------------------------------------------------------
    def follow_positions(self):
        """Hand columns whose centre left this rank's strip to the neighbouring rank.

        Only periodic parts translate far enough to need it (a sliding block). Columns
        move only to the owners of the adjacent columns, so communication stays
        neighbour-only however far the block slides; a column that moved past the
        neighbour's strip between two calls is an error (call more often).
        """
        world = self.world
        moved_any = False
        for p, part in enumerate(self.parts):
            g = part.geom
            if not g.periodic or world.size == 1:
                continue
            n = part.n_owned
            left, right = self.neigh[p]
            own = part.nodes[1:n + 1]
            cols = part.start + np.arange(n)
            centre = g.node_x(cols) + own[:, :, L.N_DX].mean(axis=1)
            target = owner_of(centre, self.strip, g.length_x)
            me = world.rank
            n_left = 0
            while n_left < n - 1 and target[n_left] == left and target[n_left] != me:
                n_left += 1
            n_right = 0
            while n_right < n - 1 - n_left and target[n - 1 - n_right] == right \
                    and target[n - 1 - n_right] != me:
                n_right += 1
            counts = world.allgather((n_left, n_right))
            if all(a == 0 and b == 0 for a, b in counts):
                continue
            moved_any = True
            new_ranges = []
            for r, (a, b) in enumerate(self.ranges[p]):
                lr = (r - 1) % world.size
                rr = (r + 1) % world.size
                na = a + counts[r][0] - counts[lr][1]
                nb = b - counts[r][1] + counts[rr][0]
                shift = (na // g.n_node_cols) * g.n_node_cols
                new_ranges.append((na - shift, nb - shift))
            sends, recvs = [], []
            out_l = part.take_columns(1, n_left)
            out_r = part.take_columns(n + 1 - n_right, n_right)
            lr_count = counts[(me + 1) % world.size][0]   # from right neighbour's left end
            rl_count = counts[(me - 1) % world.size][1]   # from left neighbour's right end
            shape_n = part.nodes.shape[1:]
            shape_z = part.zones.shape[1:]
            in_l = (np.empty((rl_count,) + shape_n), np.empty((rl_count,) + shape_z))
            in_r = (np.empty((lr_count,) + shape_n), np.empty((lr_count,) + shape_z))
            base = 100 + 4 * p
            if n_left:
                sends += [(left, base + 0, out_l[0]), (left, base + 1, out_l[1])]
            if n_right:
                sends += [(right, base + 2, out_r[0]), (right, base + 3, out_r[1])]
            if rl_count:
                recvs += [(left, base + 2, in_l[0]), (left, base + 3, in_l[1])]
            if lr_count:
                recvs += [(right, base + 0, in_r[0]), (right, base + 1, in_r[1])]
            world.exchange(sends, recvs)
            self.columns_moved += n_left + n_right
            keep = slice(1 + n_left, n + 1 - n_right)
            na, nb = new_ranges[me]
            new = GridPart(g, na, nb, self.mats)
            new.nodes[1:nb - na + 1] = np.concatenate([in_l[0], part.nodes[keep], in_r[0]])
            new.zones[1:nb - na + 1] = np.concatenate([in_l[1], part.zones[keep], in_r[1]])
            self.parts[p] = new
            self.ranges[p] = new_ranges
        if moved_any:
            # node masses travel with their columns (they include coupled-automata mass)
            self._rebuild_boundaries()
            self.exchange_halos(with_zones=True)
        return moved_any
