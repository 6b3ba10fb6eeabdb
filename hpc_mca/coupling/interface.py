"""Grid <-> MCA coupling at planar interfaces (PHYSICS.md §3.2), one time step:

1. :meth:`Coupling.drive` — the coupled automata take R^n, V^{n-1/2} interpolated from the
   interface nodes around them (the *old* grid state);
2. the MCA step computes their forces at t^n (ghost copies get them by an exchange);
3. :meth:`Coupling.forces_to_nodes` — each interface node gathers w F_c from the automata
   attached to it, in gid order (decomposition independent), into the grid's coupling force;
4. the grid node update then uses F_grid + F_ext + F_MCA with the node mass
   M = 1/4 sum m_zone + sum w m_c (:meth:`add_masses`), so a plane wave sees no mass defect.

Index maps from the global coupling table (by gid) to local arrays are rebuilt whenever
the automata are redistributed or grid columns change hands.
"""
import numpy as np

from hpc_mca.coupling.kernels import drive_kernel, gather_forces_kernel
from hpc_mca.grid import layout as L


class CouplingError(RuntimeError):
    pass


class Coupling:
    """The coupled automata of a job and their interface nodes.

    table : dict of arrays sorted by gid (gid, part, lc, lr, rc, rr, xi), see
        :func:`hpc_mca.coupling.lattice.coupling_table`.
    geoms : grid part geometries; masses : (n_coupled,) automaton masses (same order).
    """

    def __init__(self, table, geoms, masses):
        self.t = table
        self.geoms = geoms
        self.masses = np.asarray(masses, dtype=float)
        self._key = None

    def __len__(self):
        return len(self.t["gid"])

    # -- node contributions (w, node) of every coupled automaton ---------------------------
    def _node_entries(self):
        """(part, col wrapped, row, weight, automaton row in table) for both nodes."""
        t = self.t
        xi = t["xi"]
        idx = np.arange(len(xi))
        cols, rows, w, who, part = [], [], [], [], []
        for c, r, wt in ((t["lc"], t["lr"], 1.0 - xi), (t["rc"], t["rr"], xi)):
            keep = wt > 0
            part.append(t["part"][keep])
            cols.append(c[keep])
            rows.append(r[keep])
            w.append(wt[keep])
            who.append(idx[keep])
        part = np.concatenate(part)
        cols = np.concatenate(cols)
        rows = np.concatenate(rows)
        w = np.concatenate(w)
        who = np.concatenate(who)
        for p, g in enumerate(self.geoms):
            m = part == p
            cols[m] = np.array([g.wrap(int(c)) for c in cols[m]], dtype=np.int64)
        return part, cols, rows, w, who

    def add_masses(self, solver):
        """Add sum w m_c to the interface nodes (call after every node-mass computation)."""
        part, cols, rows, w, who = self._node_entries()
        for p, gpart in enumerate(solver.parts):
            m = part == p
            for c, r, wt, k in zip(cols[m], rows[m], w[m], who[m]):
                li = gpart.global_to_local_col(int(c))          # owned nodes only
                if li is not None:
                    gpart.nodes[li, r, L.N_MASS] += wt * self.masses[k]

    # -- local index maps --------------------------------------------------------------------
    def _maps(self, solver, mca):
        key = (mca.version, solver.version)
        if key == self._key:
            return self._m
        t = self.t
        a = mca.sys.a
        n_own = mca.n_owned
        loc = {int(g): k for k, g in enumerate(a["gid"].tolist())}
        drive = []                     # per part: (automaton idx, L (li,row), R (li,row), xi)
        for p, gpart in enumerate(solver.parts):
            sel = [k for k in range(len(t["gid"])) if t["part"][k] == p
                   and loc.get(int(t["gid"][k]), n_own) < n_own]
            if not sel:
                drive.append(None)
                continue
            sel = np.array(sel)
            g = gpart.geom
            ai = np.array([loc[int(t["gid"][k])] for k in sel])
            lli = np.array([_local_col_or_fail(gpart, g.wrap(int(c))) for c in t["lc"][sel]])
            xi = t["xi"][sel]
            rli = np.array([_local_col_or_fail(gpart, g.wrap(int(c))) if x > 0 else -1
                            for c, x in zip(t["rc"][sel], xi)])
            drive.append(tuple(np.ascontiguousarray(v, dtype=dt) for v, dt in (
                (ai, np.int64), (lli, np.int64), (t["lr"][sel], np.int64),
                (t["lc"][sel], np.int64), (rli, np.int64), (t["rr"][sel], np.int64),
                (t["rc"][sel], np.int64), (xi, np.float64))))
        # force gather: owned interface nodes, contributions in (node, gid) order
        part, cols, rows, w, who = self._node_entries()
        gather = []
        for p, gpart in enumerate(solver.parts):
            ent = []
            m = np.flatnonzero(part == p)
            for e in m:
                li = gpart.global_to_local_col(int(cols[e]))
                if li is None:
                    continue
                gid = int(t["gid"][who[e]])
                ai = loc.get(gid)
                if ai is None:
                    raise CouplingError(f"coupled automaton {gid} of interface node "
                                        f"(i={cols[e]}, j={rows[e]}) is not on this rank "
                                        "(ghost layer too thin)")
                ent.append((li, int(rows[e]), gid, ai, w[e]))
            ent.sort(key=lambda z: (z[0], z[1], z[2]))
            if ent:
                arr = np.array(ent, dtype=float)
                li_, row_ = arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64)
                nodes_u = np.unique(np.stack([li_, row_], axis=1), axis=0)
                gather.append((li_, row_, arr[:, 3].astype(np.int64),
                               np.ascontiguousarray(arr[:, 4]),
                               np.ascontiguousarray(nodes_u[:, 0]),
                               np.ascontiguousarray(nodes_u[:, 1])))
            else:
                gather.append(None)
        self._m = (drive, gather)
        self._key = key
        return self._m

    # -- the step ----------------------------------------------------------------------------
    def drive(self, solver, mca):
        """Set R^n, V^{n-1/2} of the owned coupled automata from the interface nodes.

        Returns their translational kinetic energy 1/2 m V^2 (already held by the nodes'
        lumped masses, so the caller removes it from the MCA's kinetic energy)."""
        drive, _ = self._maps(solver, mca)
        a = mca.sys.a
        ke = 0.0
        for p, entry in enumerate(drive):
            if entry is None:
                continue
            g = solver.parts[p].geom
            ke += drive_kernel(solver.parts[p].nodes, g.x0, g.y0, g.h, *entry, a["x"], a["y"],
                               a["vx"], a["vy"], a["mass"])
        return ke

    def forces_to_nodes(self, solver, mca):
        """Coupling force on the owned interface nodes (into each part's ``fcpl``)."""
        _, gather = self._maps(solver, mca)
        a = mca.sys.a
        for p, entry in enumerate(gather):
            part = solver.parts[p]
            if entry is None:
                part.fcpl[...] = 0.0
                part.fcpl_ext[...] = 0.0
                continue
            li, row, ai, w, _, _ = entry
            # internal part (pair forces) and external part (tractions on the coupled
            # automata), so the grid counts the work of the second as external work
            gather_forces_kernel(li, row, ai, w, a["fx"], a["fy"], a["fx_ext"], a["fy_ext"],
                                 part.fcpl, part.fcpl_ext)

    def interface_nodes(self, solver, mca, p):
        """(local column, row) arrays of part p's owned interface nodes, or None."""
        _, gather = self._maps(solver, mca)
        entry = gather[p]
        return None if entry is None else (entry[4], entry[5])


def _local_col(part, col):
    """Local index of a global column held by this rank (owned or ghost), or None."""
    g = part.geom
    n_local = part.nodes.shape[0]
    off = (col - (part.start - 1)) % g.n_node_cols if g.periodic else col - (part.start - 1)
    if 0 <= off < n_local and g.column_exists(part.start - 1 + off):
        return off
    return None


def _local_col_or_fail(part, col):
    li = _local_col(part, col)
    if li is None:
        raise CouplingError(f"interface node column {col} of grid part {part.geom.index} is "
                            "not held by the rank that owns its coupled automaton")
    return li
