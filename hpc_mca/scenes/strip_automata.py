"""The automata of one rank's strip, built from the job description alone.

:func:`hpc_mca.scenes.build.mca_global_system` builds every automaton of the job; this module
builds any *selection* of them (a strip of columns, the rows along a face, a chunk of gids)
with the same gids, fields and pairs, bit for bit, without building the rest:

* every mca block is an index rectangle, k along x and m along y (the lattice of
  :func:`hpc_mca.mca.packing.block`, or the node-centred lattice of
  :func:`hpc_mca.coupling.lattice.node_centred_packing` for a block coupled to the grid);
  gids run over the blocks in job order, k-major within a block, absent entries skipped;
* whether (k, m) is an automaton splits into a column part A(k, m mod 2) and a row part
  B(m, k mod 2) (the hex rows / columns shifted by d/2 that lose their last automaton), so
  the number of automata per column and the place of (k, m) in its column are closed forms
  of per-column and per-row tables (:class:`BlockIndex`): the gid of any (k, m) costs O(1);
* a selection's fields are made by the same constructors as the global system's
  (:class:`~hpc_mca.mca.system.MCASystem`, :func:`~hpc_mca.coupling.lattice.scale_half_automata`,
  :func:`~hpc_mca.coupling.lattice.coupling_table`, the contact surface), all of which
  compute every automaton and pair from its own data only;
* the few results that depend on the whole job (the strip edges, the mean of the velocity
  noise, the bodies of a contact surface) are computed by walking the job in bounded chunks
  in gid order, which gives the same floating-point operations in the same order.

Arrays of the size of a column or a row of the job (O(sqrt(n))) are held; nothing of the size
of the job, outside the per-gid int8 / bool tables of a contact surface's friction monitor.
"""
from dataclasses import dataclass

import numpy as np

from hpc_mca.scenes.build import SceneError, _share_face, coupled_grid_step, mca_materials

# automata per chunk where a whole block is walked (velocity noise, contact bodies)
CHUNK = 1 << 18
# leaves of the streamed pairwise sum (see _pairwise_sum)
_LEAF = 4096


def _face_areas(spec, k, m, sref):
    """The free close-packed faces' contact area of a plain hex block, in place, as
    :func:`hpc_mca.mca.packing.make_packing` sets it (outer rows of hex_x, outer columns of
    hex_y, not across a periodic direction, layers of at least 3 lines)."""
    from hpc_mca.mca.packing import FACE_AREA_FACTOR

    if spec.kind == "hex_x":
        line, count, per = m, spec.nm, False
    else:
        line, count, per = k, spec.nk, spec.periodic
    if not per and count >= 3:
        sref[(line == 0) | (line == count - 1)] *= FACE_AREA_FACTOR


@dataclass
class BlockIndex:
    """Index rules of one mca block as the global builder lays it.

    block : the job's Block; index : its place among the job's mca blocks; mat : material
    index; periodic : periodic along x; faces : its CoupledFaces (empty: a plain block);
    lat : the NodeLattice of a coupled hex block (None otherwise); origin : (ox, oy) of a
    make_packing lattice (plain blocks, coupled square blocks); nk, nm : index rectangle;
    gid0 : gid of its first automaton; jfac : inertia factor; period : lattice period along
    x (m) or None.
    """
    block: object
    index: int
    mat: int
    periodic: bool
    faces: list
    lat: object
    origin: tuple
    nk: int
    nm: int
    gid0: int
    jfac: float
    period: object

    def __post_init__(self):
        k = np.arange(self.nk)
        m = np.arange(self.nm)
        # A[k, q]: column part of the existence rule for rows of parity q; B[p][m]: row part
        # for columns of parity p
        self._A = np.stack([self._col_ok(k, q) for q in (0, 1)], axis=1)
        B = [self._row_ok(m, p) for p in (0, 1)]
        # PB[p, q, m]: rows m' < m of parity q that exist in a column of parity p
        self._PB = np.zeros((2, 2, self.nm + 1), dtype=np.int64)
        for p in (0, 1):
            for q in (0, 1):
                self._PB[p, q, 1:] = np.cumsum(B[p] & (m % 2 == q))
        self._B = np.stack(B)
        counts = self._rank(k, np.full(self.nk, self.nm))
        self.col_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    # -- the lattice -------------------------------------------------------------------------
    @property
    def kind(self):
        return self.block.packing

    @property
    def d(self):
        return self.block.cell

    @property
    def n(self):
        """Automata of the block."""
        return int(self.col_start[-1])

    def position(self, k, m):
        """Centres (x, y), m, of (k, m) (int arrays), as the global builder computes them."""
        from hpc_mca.coupling.lattice import lattice_position
        from hpc_mca.mca.packing import packing_position
        if self.lat is not None:
            return lattice_position(self.lat, k, m)
        return packing_position(self.kind, k, m, self.d, self.origin[0], self.origin[1])

    def _col_ok(self, k, q):
        from hpc_mca.coupling.lattice import lattice_exists
        from hpc_mca.mca.packing import block_inside
        if self.faces:                      # node-centred: lattice_exists (square: all)
            if self.kind == "hex_x":
                return np.asarray(lattice_exists(self.lat, k, np.full_like(k, q)))
            return np.ones(len(k), bool)
        b = self.block
        x, _ = self.position(k, np.full_like(k, q))
        return block_inside(x, np.full(len(k), -np.inf), b.x1, b.y1, self.d,
                            (self.periodic, False))

    def _row_ok(self, m, p):
        from hpc_mca.coupling.lattice import lattice_exists
        from hpc_mca.mca.packing import block_inside
        if self.faces:
            if self.kind == "hex_y":
                return np.asarray(lattice_exists(self.lat, np.full_like(m, p), m))
            return np.ones(len(m), bool)
        b = self.block
        _, y = self.position(np.full_like(m, p), m)
        return block_inside(np.full(len(m), -np.inf), y, b.x1, b.y1, self.d,
                            (self.periodic, False))

    def exists(self, k, m):
        return self._A[k, m % 2] & self._B[k % 2, m]

    def _rank(self, k, m):
        """Automata of column k below row m (place of (k, m) in its column)."""
        p = k % 2
        return self._A[k, 0] * self._PB[p, 0, m] + self._A[k, 1] * self._PB[p, 1, m]

    def gids(self, k, m):
        return self.gid0 + self.col_start[k] + self._rank(k, m)

    def column_x(self):
        """(nk, 2) x of column k's automata on rows of parity 0 and 1, m."""
        k = np.arange(self.nk)
        return np.stack([self.position(k, np.full_like(k, q))[0] for q in (0, 1)], axis=1)

    def row_y(self):
        """(2, nm) y of row m's automata in columns of parity 0 and 1, m."""
        m = np.arange(self.nm)
        return np.stack([self.position(np.full_like(m, p), m)[1] for p in (0, 1)])

    # -- selections (k, m arrays in gid order) -------------------------------------------------
    def columns(self, ks):
        """Every automaton of the columns ``ks`` (sorted), in gid order."""
        ks = np.asarray(ks, dtype=np.int64)
        K = np.repeat(ks, self.nm)
        M = np.tile(np.arange(self.nm, dtype=np.int64), len(ks))
        keep = self.exists(K, M)
        return K[keep], M[keep]

    def rows(self, ms):
        """Every automaton of the rows ``ms`` (sorted), in gid order."""
        ms = np.asarray(ms, dtype=np.int64)
        K = np.repeat(np.arange(self.nk, dtype=np.int64), len(ms))
        M = np.tile(ms, self.nk)
        keep = self.exists(K, M)
        return K[keep], M[keep]

    def near_lines(self, x_lines, y_lines, dist):
        """Every automaton within ``dist`` (m) of one of the vertical lines x = x_lines or
        horizontal lines y = y_lines (a superset: whole columns / rows), in gid order."""
        cx = self.column_x()
        ry = self.row_y()
        kk = np.zeros(self.nk, bool)
        for xl in x_lines:
            kk |= np.any(np.abs(cx - xl) <= dist, axis=1)
        mm = np.zeros(self.nm, bool)
        for yl in y_lines:
            mm |= np.any(np.abs(ry - yl) <= dist, axis=0)
        k1, m1 = self.columns(np.flatnonzero(kk))
        k2, m2 = self.rows(np.flatnonzero(mm))
        key = np.unique(np.concatenate([k1 * self.nm + m1, k2 * self.nm + m2]))
        return key // self.nm, key % self.nm

    def chunks(self, size=CHUNK):
        """The whole block in gid order, a few columns at a time: (k, m) per chunk."""
        step = max(size // max(self.nm, 1), 1)
        for c0 in range(0, self.nk, step):
            yield self.columns(np.arange(c0, min(c0 + step, self.nk)))


def block_indices(job, geoms):
    """The :class:`BlockIndex` of every mca block of the job (empty list: none).

    Runs the global builder's checks in its order, with its messages (SceneError)."""
    from hpc_mca.coupling.lattice import find_coupled_faces, node_lattice
    from hpc_mca.mca.packing import _jfac, block_counts

    blocks = [b for b in job.blocks if b.kind == "mca"]
    x_lo, x_hi, _, _ = job.bounds
    out, gid0 = [], 0
    for index, b in enumerate(blocks):
        periodic = job.periodic_x and abs(b.x0 - x_lo) < 1e-12 and abs(b.x1 - x_hi) < 1e-12
        if job.periodic_x and not periodic:
            raise SceneError(f"blocks: with domain.periodic_x the mca block '{b.name}' must "
                             "span the whole width")
        faces = find_coupled_faces(b, geoms)
        mat = job.material_index(b.material)
        try:
            lat, origin = None, (float(b.x0), float(b.y0))
            if faces:
                coupled_grid_step(b, faces, geoms)
                node = node_lattice(b, periodic, faces, job.mca.substeps)
                nk, nm = node.counts()
                if b.packing == "square":
                    origin = (float(b.x0 - 0.5 * b.cell), float(b.y0 - 0.5 * b.cell))
                    period = nk * b.cell if periodic else None
                else:
                    lat = node
                    period = b.x1 - b.x0 if periodic else None
            else:
                nk, nm = block_counts(b.packing, b.x0, b.x1, b.y0, b.y1, b.cell,
                                      (periodic, False))
                if b.packing == "hex_y" and periodic and nk % 2:
                    raise ValueError("hex_y periodic in x needs an even number of columns")
                sx = b.cell if b.packing in ("square", "hex_x") else 0.5 * np.sqrt(3) * b.cell
                period = nk * sx if periodic else None
            jfac = _jfac(b.packing, job.mca.inertia)
        except ValueError as exc:
            if isinstance(exc, SceneError):
                raise
            raise SceneError(f"blocks: mca block '{b.name}': {exc}") from None
        bi = BlockIndex(block=b, index=index, mat=mat, periodic=bool(periodic),
                        faces=faces, lat=lat, origin=origin, nk=int(nk), nm=int(nm),
                        gid0=gid0, jfac=jfac, period=period)
        out.append(bi)
        gid0 += bi.n
    for i, bi in enumerate(out):
        for j, ci in enumerate(out):
            if i != j and bi.faces and _share_face(bi.block, ci.block):
                raise SceneError(f"blocks: mca block '{bi.block.name}' is coupled to a grid "
                                 f"block and also touches mca block '{ci.block.name}'; use "
                                 "one mca block between grid blocks in this version")
    return out


def total_automata(specs):
    return int(sum(s.n for s in specs))


# --------------------------------------------------------------------------------------------
# building a selection
# --------------------------------------------------------------------------------------------
class Selection:
    """Automata of a subset of the job, built as the global builder builds them.

    ``system`` is an MCASystem (contacts off) holding the selection in gid order with the
    job's gids; ``table`` the coupling-table rows of its coupled automata (or None).
    """

    def __init__(self, job, geoms, specs, picks, pairs=False, centres=None):
        """picks : per spec, (k, m) arrays in gid order. pairs : find the linked pairs
        among the selection. centres : per spec, the x (m) around which a periodic block's
        selection that does not go all round is unwrapped for the pair search (None: it
        goes all round, or the block is not periodic)."""
        from hpc_mca.coupling.lattice import coupling_table, scale_half_automata
        from hpc_mca.mca.box import Box
        from hpc_mca.mca.packing import Packing, cell_geometry, lattice_pairs
        from hpc_mca.mca.system import MCASystem

        x_lo, x_hi, _, _ = job.bounds
        length = x_hi - x_lo
        packings, gids = [], []
        centres = centres or [None] * len(specs)
        for s, (k, m), centre in zip(specs, picks, centres):
            x, y = s.position(k, m)
            x = np.ascontiguousarray(x, dtype=np.float64)
            y = np.ascontiguousarray(y, dtype=np.float64)
            n = len(x)
            pi = pj = np.zeros(0, np.int64)
            if pairs and n:
                if centre is not None and s.periodic:
                    xs = centre + np.mod(x - centre + 0.5 * length, length) - 0.5 * length
                    box = Box.rectangular(None, None)
                else:
                    xs, box = x, Box.rectangular(s.period, None)
                pi, pj = lattice_pairs(np.ascontiguousarray(xs), y, s.d, box)
            vol, sref = cell_geometry(s.kind, s.d)
            sref = np.full(n, sref)
            if s.lat is None and s.kind != "square":
                _face_areas(s, k, m, sref)
            packings.append(Packing(kind=s.kind, d=s.d, x=x, y=y, vol=np.full(n, vol),
                                    sref=sref, dsize=np.full(n, s.d),
                                    jfac=np.full(n, s.jfac),
                                    mat=np.full(n, s.mat, dtype=np.int64),
                                    pair_i=pi, pair_j=pj))
            gids.append(s.gids(k, m))
        box = Box.rectangular(length if job.periodic_x else None, None)
        d_min = min(s.d for s in specs)
        sysm = MCASystem(mca_materials(job), packings, box=box, skin=job.mca.skin * d_min,
                         contacts=False)
        g = np.concatenate(gids).astype(np.int64) if gids else np.zeros(0, np.int64)
        # the local order is the gid order, so pairs keep their (smaller, larger) order
        sysm.a["gid"][:] = g
        sysm.p["gid_i"][:] = g[sysm.p["i"]]
        sysm.p["gid_j"][:] = g[sysm.p["j"]]
        sysm.build_adjacency()
        self.system = sysm
        self.slices = []
        off = 0
        for pk in packings:
            self.slices.append(slice(off, off + pk.n))
            off += pk.n
        info = [(sl, s.block) for sl, s in zip(self.slices, specs) if s.faces]
        self.table = None
        if info:
            scale_half_automata(sysm.a, sysm.p, info, job.periodic_x)
            self.table = coupling_table(
                sysm.a, [(sl, s.faces) for sl, s in zip(self.slices, specs) if s.faces],
                geoms)
        for sl, s in zip(self.slices, specs):
            if s.block.contact is not None:
                _contact_layer(sysm, sl, s.block.contact,
                               job.material_index(s.block.contact.material))
        bodies = contact_bodies(specs)
        if bodies is not None:
            sysm.build_adjacency()
            sysm.a["contact_side"][:], sysm.a["anchor"][:] = bodies.of(g)


def _contact_layer(system, sl, contact, material):
    """The local part of scenes.build.apply_contact_surface: the layer's material and the
    links cut across the surface (scenes.build.contact_layer_and_cut)."""
    from hpc_mca.scenes.build import contact_layer_and_cut

    a = system.a
    idx = np.arange(sl.start, sl.stop)
    ys = contact.height(a["x"][idx])
    above = np.zeros(len(a["gid"]), dtype=np.int8)
    inside = np.zeros(len(a["gid"]), dtype=bool)
    above[idx] = (a["y"][idx] > ys).astype(np.int8)
    inside[idx] = True
    contact_layer_and_cut(system, idx, ys, above, inside, contact, material)


def picks_of_one(specs, spec_index, k, m):
    """Selection picks: (k, m) of one block, nothing of the others."""
    e = np.zeros(0, np.int64)
    return [(k, m) if i == spec_index else (e, e) for i in range(len(specs))]


def near_lines(job, geoms, specs, x_lines, y_lines, dist):
    """The Selection of the automata near the given lines (every block)."""
    picks = [s.near_lines(x_lines, y_lines, dist) for s in specs]
    return Selection(job, geoms, specs, picks)


# --------------------------------------------------------------------------------------------
# global results, computed in bounded memory
# --------------------------------------------------------------------------------------------
def coupled_selection(job, geoms, specs):
    """Selection of the automata on the coupled faces (None without coupling): its table is
    the global coupling table, its masses those of the coupled automata."""
    xl = [f.line for s in specs for f in s.faces if f.axis == "y"]
    yl = [f.line for s in specs for f in s.faces if f.axis == "x"]
    if not xl and not yl:
        return None
    d = max(s.d for s in specs)
    return near_lines(job, geoms, specs, xl, yl, d)


def strip_costs(specs):
    """Automata as cost groups for the strip cut: (x (g,) m, count (g,)) of the automata
    sharing one x (a column, or one parity of a hex_x column), from the per-column counts
    (the cut gives every automaton the same cost, :func:`strip_bounds_grouped`)."""
    xs, ns = [], []
    for s in specs:
        cx = s.column_x()
        for q in (0, 1):
            p = np.arange(s.nk) % 2
            cnt = s._A[:, q] * s._PB[p, q, s.nm]
            xs.append(cx[:, q])
            ns.append(cnt)
    x = np.concatenate(xs)
    n = np.concatenate(ns).astype(np.int64)
    keep = n > 0
    return x[keep], n[keep]


def strip_bounds_grouped(x_lo, x_hi, item_x, item_cost, group_x, group_n, group_cost,
                         nranks, periodic=False):
    """:func:`hpc_mca.parallel.decomposition.strip_bounds` of the items ``item_x`` /
    ``item_cost`` followed by ``group_n[g]`` items of cost ``group_cost`` at ``group_x[g]``,
    without expanding the groups: the same stable order, the same running sums (added one
    item at a time), so the same edges bit for bit."""
    bounds = np.empty(nranks + 1)
    bounds[0] = x_lo
    bounds[-1] = x_hi
    if nranks == 1:
        return bounds
    x = np.concatenate([np.asarray(item_x, float), np.asarray(group_x, float)])
    n = np.concatenate([np.ones(len(item_x), np.int64), np.asarray(group_n, np.int64)])
    c = np.concatenate([np.asarray(item_cost, float), np.full(len(group_x), group_cost)])
    if periodic and len(x):
        length = x_hi - x_lo
        bounds[0] = 0.5 * (x.max() - length + x.min())
        bounds[-1] = bounds[0] + length
    order = np.argsort(x, kind="stable")
    x, n, c = x[order], n[order], c[order]
    first = np.concatenate([[0], np.cumsum(n)])          # first item of every group

    def running_sums():
        """(first item, running sums) per chunk of groups, in item order."""
        carry = 0.0
        g = 0
        while g < len(n):
            g1 = min(int(np.searchsorted(first, first[g] + CHUNK, side="right")), len(n))
            g1 = max(g1, g + 1)
            vals = np.repeat(c[g:g1], n[g:g1])
            cs = np.cumsum(np.concatenate([[carry], vals]))[1:]
            yield int(first[g]), cs
            carry = cs[-1]
            g = g1

    total = 0.0
    for _, cs in running_sums():
        total = cs[-1]
    targets = [total * r / nranks for r in range(1, nranks)]
    picks = []
    t = 0
    prev_last = None                    # running sum of the item before this chunk
    for i0, cs in running_sums():
        while t < len(targets) and cs[-1] >= targets[t]:
            target = targets[t]
            pos = int(np.searchsorted(cs, target))
            i = i0 + pos
            before = cs[pos - 1] if pos > 0 else (prev_last if i > 0 else 0.0)
            if abs(before - target) < abs(cs[pos] - target) and i > 0:
                i -= 1
            picks.append(i)
            t += 1
        prev_last = cs[-1]
    n_items = int(first[-1])
    while len(picks) < len(targets):            # not reached (rounding): the last item
        picks.append(n_items - 1)

    def x_of(i):
        return x[int(np.searchsorted(first, i, side="right")) - 1]

    for r, i in enumerate(picks, start=1):
        i = min(max(i, 0), n_items - 1)
        right = x_of(i + 1) if i + 1 < n_items else bounds[-1]
        bounds[r] = 0.5 * (x_of(i) + right)
    return np.maximum.accumulate(bounds)


def strip_columns(spec, decomp, rank, margin):
    """Columns of ``spec`` with an automaton within ``margin`` (m) of rank's strip, and the
    x (m) around which they are unwrapped for the pair search (None: every column, as for
    a periodic strip whose margins nearly meet round the domain)."""
    # the automata's strips (main's Decomposition keeps them apart from the grid's as
    # mca_strip, equal to strip when a run is assembled)
    edges = getattr(decomp, "mca_strip", decomp.strip)
    lo, hi = edges[rank], edges[rank + 1]
    if decomp.period is not None and (hi - lo) + 2 * margin + 2 * spec.d >= decomp.period:
        return np.arange(spec.nk), None
    cx = spec.column_x()
    dist = np.minimum(decomp.distance_to_strip(cx[:, 0], rank),
                      decomp.distance_to_strip(cx[:, 1], rank))
    ks = np.flatnonzero(dist <= margin)
    return ks, (0.5 * (lo + hi) if spec.periodic and len(ks) < spec.nk else None)


def build_strip(job, geoms, specs, decomp, rank, margin):
    """The Selection of rank's strip and a margin (m) around it, with its linked pairs."""
    picks, centres = [], []
    for s in specs:
        ks, centre = strip_columns(s, decomp, rank, margin)
        picks.append(s.columns(ks))
        centres.append(centre)
    return Selection(job, geoms, specs, picks, pairs=True, centres=centres)


def contact_bodies(specs):
    """The :class:`ContactBodies` of the last block with a contact surface (as
    scenes.build.apply_contact_surface leaves them), or None. Walks that block once in
    chunks (its lowest and highest rows), the first time it is asked (kept on the block's
    BlockIndex); raises SceneError (the global builder's message) if the surface passes
    between two rows."""
    out = None
    for s in specs:
        contact = s.block.contact
        if contact is None:
            continue
        if getattr(s, "_bodies", None) is not None:
            out = s._bodies
            continue
        y_min = y_up = np.inf
        y_max = y_down = -np.inf
        for k, m in s.chunks():
            x, y = s.position(k, m)
            above = y > contact.height(x)
            y_min, y_max = min(y_min, y.min(initial=np.inf)), max(y_max, y.max(initial=-np.inf))
            y_up = min(y_up, y[above].min(initial=np.inf))
            y_down = max(y_down, y[~above].max(initial=-np.inf))
        if contact.amplitude > 0 and np.isfinite(y_up) and np.isfinite(y_down) and \
                y_down < y_up:
            raise SceneError(f"blocks: mca block '{s.block.name}': contact.amplitude = "
                             f"{contact.amplitude:g} m is not resolved: the surface passes between two rows of automata (y = "
                             f"{y_down:.6g} and {y_up:.6g} m) and cuts the lattice flat; "
                             "put contact.y on a row or make the amplitude at least half the "
                             "distance between rows")
        out = s._bodies = ContactBodies(s, contact, y_min, y_max)
    return out


def lattice_fields(job, geoms):
    """The automata's state fields that follow from the lattice alone, as the set-up gives
    them: a function gids -> {"contact_side": int8 array, "anchor": int8 array} (of the
    gids' length). With a contact block :meth:`ContactBodies.of`; without one the fields
    keep their zero fill (no part of the set-up writes them then). For a restart from a
    checkpoint of state format 1, which lacks both; holds no table by gid."""
    bodies = contact_bodies(block_indices(job, geoms))

    def fields(gid):
        if bodies is None:
            zero = np.zeros(np.shape(gid), np.int8)
            return {"contact_side": zero, "anchor": zero.copy()}
        side, anchor = bodies.of(gid)
        return {"contact_side": side, "anchor": anchor}
    return fields


class ContactBodies:
    """Side and anchor of the automata of a contact block, from their gids (the lattice
    position each gid started at, as the global builder computes it): side 1 above the
    contact surface, 0 below, -1 outside the block; anchor 1 for the block's outer rows
    (within half a size of its lowest and highest rows). Holds no table by gid."""

    def __init__(self, spec, contact, y_min, y_max):
        self.spec, self.contact = spec, contact
        self.y_min, self.y_max = y_min, y_max

    def of(self, gid):
        """(side, anchor), int8 each, of the automata with these gids (any order)."""
        s = self.spec
        gid = np.asarray(gid, dtype=np.int64)
        side = np.full(gid.shape, -1, np.int8)
        anchor = np.zeros(gid.shape, np.int8)
        inside = (gid >= s.gid0) & (gid < s.gid0 + s.n)
        g = gid[inside] - s.gid0
        if g.size == 0:
            return side, anchor
        # every automaton of the columns these gids lie in, in gid order
        K, M = s.columns(np.unique(np.searchsorted(s.col_start, g, side="right") - 1))
        at = np.searchsorted(s.gids(K, M) - s.gid0, g)
        x, y = s.position(K[at], M[at])
        half = 0.5 * s.d
        side[inside] = y > self.contact.height(x)
        anchor[inside] = (y - half <= self.y_min + 1e-3 * half) | \
            (y + half >= self.y_max - 1e-3 * half)
        return side, anchor


class _Stream:
    """Forward-only reader of (rows, n) chunks."""

    def __init__(self, chunks, rows):
        self._it = iter(chunks)
        self._buf = np.zeros((rows, 0))

    def take(self, n):
        while self._buf.shape[1] < n:
            self._buf = np.concatenate([self._buf, next(self._it)], axis=1)
        out, self._buf = self._buf[:, :n], self._buf[:, n:]
        return out

    def drain(self):
        for _ in self._it:
            pass


def _pairwise_sum(stream, n):
    """Per row, the sum numpy's np.sum gives for the n streamed values (its pairwise
    summation: halves rounded down to a multiple of 8, blocks of <= 128 summed in 8
    lanes), with at most _LEAF values in memory."""
    if n <= _LEAF:
        v = np.ascontiguousarray(stream.take(n))
        return [np.add.reduce(row, initial=0.0) for row in v]
    n2 = n // 2
    n2 -= n2 % 8
    a = _pairwise_sum(stream, n2)
    b = _pairwise_sum(stream, n - n2)
    return [x + y for x, y in zip(a, b)]


def add_velocity_noise_local(job, geoms, specs, local_a, n_coupled, sigma, seed):
    """scenes.build.add_velocity_noise on the selection ``local_a`` (in place), with the
    same numbers: the draws of one generator in gid order over the whole job, minus the
    mass-weighted mean of the free automata. The job is walked in chunks (draws, masses and
    coupled flags of each chunk rebuilt as the global builder makes them)."""
    n_total = total_automata(specs)
    n_free = n_total - int(n_coupled)
    rng = np.random.default_rng(seed)
    gid = local_a["gid"]
    draws = np.zeros((len(gid), 2))

    def chunks():
        for si, s in enumerate(specs):
            for k, m in s.chunks():
                sel = Selection(job, geoms, specs, picks_of_one(specs, si, k, m))
                a = sel.system.a
                noise = rng.normal(0.0, sigma, size=(len(k), 2))
                g = a["gid"]
                pos = np.searchsorted(g, gid)
                hit = (pos < len(g)) & (g[np.minimum(pos, len(g) - 1)] == gid)
                draws[hit] = noise[pos[hit]]
                free = a["coupled"] == 0
                mm = a["mass"][free]
                yield np.stack([mm * noise[free, 0], mm * noise[free, 1], mm])

    stream = _Stream(chunks(), 3)
    if n_free > 0:
        s_vx, s_vy, s_m = _pairwise_sum(stream, n_free)
    stream.drain()
    if n_free <= 0:
        return
    free = local_a["coupled"] == 0
    for c, (key, s_mv) in enumerate((("vx", s_vx), ("vy", s_vy))):
        v = draws[free, c]
        local_a[key][free] += v - s_mv / s_m
