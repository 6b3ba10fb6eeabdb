"""Grid <-> MCA coupling at planar interfaces (docs/theory.md#the-coupled-step), one time step:

1. the coupled automata take R^n, V^{n-1/2} interpolated from the interface nodes around them
   (the *old* grid state; engine.stages.drive_coupled);
2. the MCA step computes their forces at t^n (ghost copies get them by an exchange);
3. each interface node gathers w F_c from the automata attached to it, in gid order
   (decomposition independent), into the grid's coupling force (engine.stages.coupling_forces);
4. the grid node update then uses F_grid + F_ext + F_MCA with the node mass
   M = 1/4 sum m_zone + sum w m_c (:meth:`Coupling.add_masses`), so a plane wave sees no mass
   defect.

:meth:`Coupling.bundle` maps the global coupling table (by gid) to the local arrays of a rank:
the CPL kernel tables, rebuilt whenever the automata are redistributed or grid columns change
hands.
"""
import numpy as np

from hpc_mca.grid import layout as L


class CouplingError(RuntimeError):
    pass


def _empty_cpl(n_parts):
    z = np.zeros(0, np.int64)
    ptr = np.zeros(n_parts + 1, np.int64)
    return (ptr, z, z, z, z, z, z, z, np.zeros(0), ptr, z, z, z, np.zeros(0), ptr, z, z,
            np.zeros((0, 2)))


def empty_bundle(n_parts):
    """The CPL bundle of a job without coupling."""
    return _empty_cpl(n_parts)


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
        self._entries = self._node_entries()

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
            cols[m] = g.wrap(cols[m])
        return part, cols, rows, w, who

    def add_masses(self, solver):
        """Add sum w m_c to the owned interface nodes (after every node-mass computation)."""
        part, cols, rows, w, who = self._entries
        for p, gpart in enumerate(solver.parts):
            m = part == p
            for c, r, wt, k in zip(cols[m], rows[m], w[m], who[m]):
                li = gpart.global_to_local_col(int(c))          # owned nodes only
                if li is not None:
                    gpart.nodes[L.N_MASS, li, r] += wt * self.masses[k]

    # -- the kernel tables ----------------------------------------------------------------------
    def bundle(self, solver, mca):
        """CPL = (d_ptr, ai, lli, lr, lc, rli, rr, rc, xi, g_ptr, g_li, g_row, g_ai, g_w,
        i_ptr, i_li, i_row, i_vold): the owned coupled automata per part with their left and
        right nodes (local column, row, global column; rli = -1 without a right node), the
        force gather entries of the owned interface nodes in (node, gid) order, and the
        distinct owned interface nodes; *_ptr (n_parts + 1,) are the first entry of each
        part. Cached until the grid columns or the coupled automata's local indices change
        (a neighbour rebuild that leaves them where they were keeps the tables)."""
        t = self.t
        a = mca.sys.a
        n_own = mca.n_owned
        gids = a["gid"]
        order = np.argsort(gids, kind="stable")
        sorted_g = gids[order]

        def local_of(g):
            pos = np.minimum(np.searchsorted(sorted_g, g), len(sorted_g) - 1)
            return np.where(sorted_g[pos] == g, order[pos], -1)

        t_loc = local_of(t["gid"]) if len(sorted_g) else np.full(len(t["gid"]), -1)
        key = (solver.version, n_own, t_loc.tobytes())
        if key == self._key:
            return self._cpl
        drive = {k: [] for k in ("ai", "lli", "lr", "lc", "rli", "rr", "rc", "xi")}
        d_ptr = [0]
        for p, gpart in enumerate(solver.parts):
            sel = np.flatnonzero((t["part"] == p) & (t_loc >= 0) & (t_loc < n_own))
            g = gpart.geom
            if len(sel):
                lli = np.array([_held_or_fail(gpart, g.wrap(int(c))) for c in t["lc"][sel]])
                xi = t["xi"][sel]
                rli = np.array([_held_or_fail(gpart, g.wrap(int(c))) if x > 0 else -1
                                for c, x in zip(t["rc"][sel], xi)])
                for k, v in (("ai", t_loc[sel]), ("lli", lli), ("lr", t["lr"][sel]),
                             ("lc", t["lc"][sel]), ("rli", rli), ("rr", t["rr"][sel]),
                             ("rc", t["rc"][sel]), ("xi", xi)):
                    drive[k].append(v)
            d_ptr.append(d_ptr[-1] + len(sel))
        # force gather: owned interface nodes, contributions in (node, gid) order
        part, cols, rows, w, who = self._entries
        g_rows = {k: [] for k in ("li", "row", "ai", "w")}
        nodes_u = {k: [] for k in ("li", "row")}
        g_ptr, i_ptr = [0], [0]
        for p, gpart in enumerate(solver.parts):
            ent = []
            for e in np.flatnonzero(part == p):
                li = gpart.global_to_local_col(int(cols[e]))
                if li is None:
                    continue
                gid = int(t["gid"][who[e]])
                ai = int(t_loc[who[e]])
                if ai < 0:
                    raise CouplingError(f"coupled automaton {gid} of interface node "
                                        f"(i={cols[e]}, j={rows[e]}) is not on this rank "
                                        "(ghost layer too thin)")
                ent.append((li, int(rows[e]), gid, ai, w[e]))
            ent.sort(key=lambda z: (z[0], z[1], z[2]))
            for li, r, _, ai, wt in ent:
                g_rows["li"].append(li)
                g_rows["row"].append(r)
                g_rows["ai"].append(ai)
                g_rows["w"].append(wt)
            uniq = sorted({(li, r) for li, r, _, _, _ in ent})
            nodes_u["li"].extend(u[0] for u in uniq)
            nodes_u["row"].extend(u[1] for u in uniq)
            g_ptr.append(len(g_rows["li"]))
            i_ptr.append(len(nodes_u["li"]))

        def arr(chunks, dtype):
            return np.ascontiguousarray(np.concatenate(chunks).astype(dtype)) if chunks \
                else np.zeros(0, dtype)

        ints = np.int64
        self._cpl = (np.array(d_ptr, ints), arr(drive["ai"], ints), arr(drive["lli"], ints),
                     arr(drive["lr"], ints), arr(drive["lc"], ints), arr(drive["rli"], ints),
                     arr(drive["rr"], ints), arr(drive["rc"], ints),
                     arr(drive["xi"], np.float64), np.array(g_ptr, ints),
                     np.array(g_rows["li"], ints), np.array(g_rows["row"], ints),
                     np.array(g_rows["ai"], ints), np.array(g_rows["w"], np.float64),
                     np.array(i_ptr, ints), np.array(nodes_u["li"], ints),
                     np.array(nodes_u["row"], ints), np.zeros((len(nodes_u["li"]), 2)))
        self._key = key
        return self._cpl


def _held_or_fail(part, col):
    li = part.held_local_col(col)
    if li is None:
        raise CouplingError(f"interface node column {col} of grid part {part.geom.index} is "
                            "not held by the rank that owns its coupled automaton")
    return li
