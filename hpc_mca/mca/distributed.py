"""MCA on MPI strips: owned automata, ghosts, migration and the per-stage exchanges.

Each rank holds an :class:`~hpc_mca.mca.system.MCASystem` whose first ``n_owned`` automata
are those it owns (the strip holding their centre; a coupled automaton: the owner of its
interface column, :class:`~hpc_mca.parallel.decomposition.Decomposition`) and whose others
are *ghosts*: copies of the neighbours' automata within ``ghost_width`` of the strip, stored
after the owned ones in neighbour order. Pairs are held when at least one member is owned; a
pair across a strip edge is held by both ranks and computed redundantly, bitwise
identically, because every stage gets the same inputs:

=====================  =======================================================
before stage           ghost fields exchanged (README.md of this package)
=====================  =======================================================
(a) kinematics         x, y, vx, vy, omega, theta
(c) pair update        dsm, wsum
(d') ghost return      sxx, syy, sxy, szz, smean, sint, rsm, rM
grid coupling          fx, fy
=====================  =======================================================

Each exchange is a fixed set of persistent messages, one per neighbour, packed and unpacked
by compiled loops; they are rebuilt when the local arrays change. Per-automaton sums run
over each automaton's pairs in partner-gid order, so the result does not depend on the
decomposition. When the largest displacement since the last neighbour build exceeds skin/2
(a global decision, taken by the caller), :meth:`redistribute` migrates automata that left
the strip (with their pairs), rebuilds the ghost layer and the neighbour lists. The one pair
owner (checkpoints, energies) is the rank that owns the pair's smaller-gid member.

Communication goes through the ``world`` object (:mod:`hpc_mca.parallel.comm`); this
module never calls MPI itself.
"""
import numpy as np

from hpc_mca.jit import njit
from hpc_mca.mca import kernels as K
from hpc_mca.mca.damping import has_damping
from hpc_mca.mca.fields import AUTOMATON_FIELDS, PAIR_FIELDS, field_names
from hpc_mca.mca.system import MCAError, MCASystem
from hpc_mca.parallel import tags

STATE_A = field_names(AUTOMATON_FIELDS) + ("xb", "yb")
STATE_P = field_names(PAIR_FIELDS)
GHOST_KINEMATICS = ("x", "y", "vx", "vy", "omega", "theta")
GHOST_MEAN_STRESS = ("dsm", "wsum")
GHOST_STRESS = ("sxx", "syy", "sxy", "szz", "smean", "sint", "rsm", "rM")
GHOST_FORCES = ("fx", "fy")
GHOST_VELOCITIES = ("vx", "vy")
STAGE_EXCHANGES = {"kinematics": (GHOST_KINEMATICS, tags.MCA_KINEMATICS),
                   "mean_stress": (GHOST_MEAN_STRESS, tags.MCA_MEAN_STRESS),
                   "stress": (GHOST_STRESS, tags.MCA_STRESS),
                   "forces": (GHOST_FORCES, tags.MCA_FORCES),
                   "velocities": (GHOST_VELOCITIES, tags.MCA_VELOCITIES)}


def _pack(arrays, names, idx):
    """(len(idx), n_fields) float64 buffer of the given fields (ints survive exactly)."""
    buf = np.empty((len(idx), len(names)))
    for c, k in enumerate(names):
        buf[:, c] = arrays[k][idx]
    return buf


@njit(cache=True)
def pack_fields(fields, idx, buf):
    """buf (m, n_fields) <- fields[c][idx] (fields: a tuple of float64 arrays)."""
    for c in range(len(fields)):
        f = fields[c]
        for k in range(idx.shape[0]):
            buf[k, c] = f[idx[k]]


@njit(cache=True)
def unpack_fields(buf, fields, first):
    """fields[c][first + k] <- buf[k, c] (the ghosts, stored contiguously)."""
    for c in range(len(fields)):
        f = fields[c]
        for k in range(buf.shape[0]):
            f[first + k] = buf[k, c]


READ_CHUNK = 1 << 20          # rows read at a time where a restart scans a dataset


def _take(arrays, idx, names, consume):
    """{name: arrays[name][idx]} for ``names``; ``consume``: each source array leaves
    ``arrays`` (the dict is emptied) as its selection is made, so at most one field is held
    twice (an ``idx`` that selects everything, as a bool mask, keeps the array itself)."""
    every = idx.dtype == np.bool_ and bool(idx.all())
    out = {}
    for k in names:
        v = arrays.pop(k) if consume else arrays[k]
        out[k] = v if (consume and every) else v[idx]
        del v
    if consume:
        arrays.clear()
    return out


def _pair_key(p):
    return p["gid_i"].astype(np.int64), p["gid_j"].astype(np.int64)


class _StageExchange:
    """One per-step exchange of ghost fields: persistent messages over fixed buffers."""

    def __init__(self, mca, names, tag):
        a = mca.sys.a
        self.fields = tuple(a[k] for k in names)
        idx = [mca.send_idx[q] for q in mca.neighbours]
        self.idx = np.concatenate(idx).astype(np.int64) if idx else np.zeros(0, np.int64)
        nf = len(names)
        self.sendbuf = np.empty((len(self.idx), nf))
        n_ghost = a["gid"].shape[0] - mca.n_owned
        self.recvbuf = np.empty((n_ghost, nf))
        self.first = mca.n_owned
        sends, recvs = [], []
        o = 0
        for q in mca.neighbours:
            m = len(mca.send_idx[q])
            sends.append((q, tag, self.sendbuf[o:o + m]))
            o += m
        for q in mca.neighbours:
            sl = mca.recv_slices[q]
            recvs.append((q, tag, self.recvbuf[sl.start - mca.n_owned:sl.stop - mca.n_owned]))
        self.plan = mca.world.persistent(sends, recvs)

    def run(self):
        pack_fields(self.fields, self.idx, self.sendbuf)
        self.plan.run()
        unpack_fields(self.recvbuf, self.fields, self.first)


class DistributedMCA:
    """The automata held by one rank.

    Parameters
    ----------
    global_system : MCASystem (contacts off) holding at least every automaton this rank
        owns and their linked partners, with the job's gids: the strip built by
        :func:`hpc_mca.scenes.strip_automata.build_strip`, or the whole job; only the
        owned automata and their pairs are kept.
    world : communicator wrapper; decomp : the run's Decomposition.
    skin, contacts : neighbour-list settings of the local systems.
    boundaries : :class:`~hpc_mca.mca.boundary.MCABoundaries` of the job.
    min_ghost_width : the ghost layer is at least this wide (m): with a grid coupling, every
        automaton attached to an owned interface node (up to one grid cell away) must be here.
    consume : take ``global_system``'s arrays apart while copying the owned ones out of it
        (its dicts are left empty): set-up then holds about one copy of the rank's automata
        and pairs at any time instead of four.
    """

    def __init__(self, global_system, world, decomp, skin, contacts, boundaries,
                 min_ghost_width=0.0, consume=False):
        self.world = world
        self.decomp = decomp
        self._damped = has_damping(global_system.mt)
        self.period = decomp.period
        self.mt = global_system.mt
        self.box = global_system.box
        self.skin = skin
        self.contacts = contacts
        a = global_system.a
        # the largest automaton of the job (the strip may hold none of a block's)
        local_d = float(a["d"].max()) if a["d"].size else 0.0
        self.d_max = local_d if world.size == 1 else \
            -float(world.min_array([-local_d])[0])
        # a linked pair may stretch a little beyond d before it breaks; the ghost layer
        # must hold every partner of every owned automaton, and every contact candidate
        self.ghost_width = max(1.5 * self.d_max, min_ghost_width) + skin
        if world.size > 1 and decomp.narrowest_strip() < self.ghost_width:
            raise MCAError(f"strips of {decomp.narrowest_strip():.4g} m are narrower than the "
                           f"MCA ghost layer ({self.ghost_width:.4g} m): use fewer ranks")
        self.neighbours = decomp.neighbours()
        mine = np.flatnonzero(decomp.automaton_owner(a["x"], a["gid"]) == world.rank)
        p = global_system.p
        own_gid = a["gid"][mine]
        pmask = np.isin(p["gid_i"], own_gid) | np.isin(p["gid_j"], own_gid)
        del own_gid
        if consume:                       # the caller's system is taken apart from here
            global_system.release_adjacency()
        aa = _take(a, mine, STATE_A, consume)
        pp = _take(p, pmask, list(p), consume)
        del mine, pmask
        self.nstep = 0
        self.version = 0                # bumped when the local automata change (index maps)
        self.pairs_version = 0          # bumped when only the pair list changes
        # neighbour rebuilds of this run: [automata kept where they were, migrated]
        self.rebuilds = [0, 0]
        self.error = None
        # links broken / welded since the start of the run, counted once over all ranks
        # (the engine sums them; a checkpoint carries the totals on rank 0)
        self._events = np.zeros(2, dtype=np.int64)
        # whether any link can break or weld at all (else the stage changes no state)
        self._links_change = bool(np.any(self.mt.fcrit != 0) or np.any(self.mt.bondable != 0))
        self.bc = boundaries
        self._exchanges = {}
        self._rebuild_local(aa, pp)

    # -- (re)building the local system -------------------------------------------------------
    def _rebuild_local(self, owned, pairs):
        """Ghost exchange of full automata, then a fresh local MCASystem (collective).

        ``owned`` (the STATE_A fields of the owned automata) and ``pairs`` are consumed:
        the dicts are emptied and their arrays become the new system's or are freed, one
        field at a time, so no second copy of the state is held."""
        order = np.argsort(owned["gid"], kind="stable")
        if np.any(order != np.arange(len(order))):
            for k in list(owned):
                owned[k] = owned[k][order]
        del order
        n_own = len(owned["gid"])
        width = self._ghost_width_now(owned["x"])
        # the layer is sent wider than this build needs, so that later rebuilds can keep it
        # (refresh_neighbours): by `shear` for the interface row carried farther past the
        # strip edge (it drifts up to about half an automaton before its column changes
        # hands), by `drift` for automata moving toward a neighbour (up to half the skin
        # between rebuilds). The extra ghosts are beyond the reach of every pair.
        shear, drift = max(self.skin, 0.5 * self.d_max), self.skin
        send_width = width + shear + drift
        sends, send_idx = [], {}
        for q in self.neighbours:
            idx = np.flatnonzero(self.decomp.distance_to_strip(owned["x"], q) < send_width)
            send_idx[q] = idx
        counts = self.world.exchange_objects({q: len(send_idx[q]) for q in self.neighbours},
                                             self.neighbours)
        recvs = {}
        for q in self.neighbours:
            sends.append((q, tags.MCA_GHOST, _pack(owned, STATE_A, send_idx[q])))
            recvs[q] = np.empty((counts[q], len(STATE_A)))
        self.world.exchange(sends, [(q, tags.MCA_GHOST, recvs[q]) for q in self.neighbours])
        a = {}
        for c, k in enumerate(STATE_A):
            mine = owned.pop(k)
            parts = [recvs[q][:, c] for q in self.neighbours]
            # (without ghosts the owned array itself: fresh, and this system's alone)
            a[k] = np.concatenate([mine] + [np.concatenate(parts).astype(mine.dtype)]) \
                if sum(len(v) for v in parts) else mine
            del mine, parts
        owned.clear()
        del recvs
        # ghost ranges per neighbour (for the per-stage exchanges)
        self.recv_slices = {}
        off = n_own
        for q in self.neighbours:
            self.recv_slices[q] = slice(off, off + counts[q])
            off += counts[q]
        self.send_idx = send_idx
        self.n_owned = n_own
        # what this build's ghost layer covers (refresh_neighbours keeps it while it does)
        self._built_width = width + shear
        self._built_offset = width - self.ghost_width + shear
        self._sent = {}
        for q in self.neighbours:
            self._sent[q] = np.zeros(n_own, bool)
            self._sent[q][send_idx[q]] = True
        # keep pairs with an owned member whose both members are here
        gids = a["gid"]
        owned_g = gids[:n_own]
        gi, gj = _pair_key(pairs)
        keep = np.isin(gi, owned_g) | np.isin(gj, owned_g)
        present = np.isin(gi, gids) & np.isin(gj, gids)
        # a neighbour-list candidate whose partner left the ghost layer is simply dropped
        keep &= present | (pairs["state"] >= 0)
        if not present[keep].all():
            bad = np.flatnonzero(keep & ~present)[0]
            raise MCAError(f"pair ({gi[bad]}, {gj[bad]}) reaches beyond the ghost layer of rank "
                           f"{self.world.rank} ({width:.4g} m): a linked pair was "
                           "stretched far beyond the automaton size")
        del gi, gj, present
        pairs_here = _take(pairs, keep, list(pairs), True)
        del keep
        sysm = MCASystem.from_state(self.mt, a, pairs_here, self.box, skin=self.skin,
                                    contacts=self.contacts, nstep=self.nstep, copy=False)
        del a, pairs_here
        self.sys = sysm
        self._drop_ghost_pairs()
        self._index = None
        self.bc.map_local(sysm.a["gid"][:n_own])
        self._bundles = None
        for plan in self._exchanges.values():
            plan.plan.free()
        self._exchanges = {}
        self.version += 1

    def _ghost_width_now(self, x_owned):
        """Ghost layer width for this build, m (collective): the base width plus the
        farthest any owned automaton sits outside its owner's strip (coupled automata
        follow their column's owner, and a sheared interface row carries them past the
        strip edge); the partners of such an automaton must still be ghosts here."""
        if self.world.size == 1:
            return self.ghost_width
        offset = -float(self.world.min_array([-self._outside_strip(x_owned)])[0])
        width = self.ghost_width + offset
        if self.decomp.narrowest_strip() < width:
            raise MCAError(f"the interface row has sheared {offset:.4g} m past a strip edge: "
                           f"the MCA ghost layer ({width:.4g} m) is wider than the narrowest "
                           f"strip ({self.decomp.narrowest_strip():.4g} m); use fewer ranks")
        return width

    def _outside_strip(self, x_owned):
        """The farthest any of the owned automata at x_owned (m, (n,)) sits outside this
        rank's strip, m (0 if none does)."""
        d = self.decomp
        if d.period is None:
            # beyond the domain's outer edges there is no neighbour to reach
            x_owned = np.clip(x_owned, d.mca_strip[0], d.mca_strip[-1])
        return float(d.distance_to_strip(x_owned, self.world.rank).max(initial=0.0))

    def _ghosts_still_serve(self):
        """Whether a neighbour rebuild may keep every automaton where it is (collective: one
        reduction). True where, on every rank, no owned automaton has left the strip, none
        sits farther outside it than at the last full build (so the ghost layer a full
        build would make is no wider) and every automaton within that build's layer of a
        neighbour is among those sent to it. The ghosts then include every automaton a
        full build would send (and perhaps a few more, farther out, which no pair
        reaches): new pair candidates over the same local automata are the full build's."""
        a, n = self.sys.a, self.n_owned
        x = a["x"][:n]
        ok = bool(np.all(self.decomp.automaton_owner(x, a["gid"][:n]) == self.world.rank))
        ok = ok and self._outside_strip(x) <= self._built_offset
        for q in self.neighbours:
            if not ok:
                break
            near = self.decomp.distance_to_strip(x, q) < self._built_width
            ok = not np.any(near & ~self._sent[q])
        return float(self.world.min_array([1.0 if ok else 0.0])[0]) == 1.0

    def _drop_ghost_pairs(self):
        """Pairs of two ghosts (found by the neighbour search) are not needed here."""
        s = self.sys
        keep = (s.p["i"] < self.n_owned) | (s.p["j"] < self.n_owned)
        if not keep.all():
            s.release_adjacency()
            s.p = _take(s.p, keep, list(s.p), True)      # one field at a time
            s.build_adjacency()

    # -- kernel arguments and exchanges --------------------------------------------------------
    @property
    def has_ghosts(self):
        return self.sys.n > self.n_owned

    def bundle(self):
        """(A, P, C, M, B) of the present local arrays (mca.kernels stage groups)."""
        if self._bundles is None:
            s = self.sys
            self._bundles = (tuple(s.a[k] for k in K.DRIVER_A),
                             tuple(s.p[k] for k in K.DRIVER_P),
                             (s.row_ptr, s.col_pair, s.col_side),
                             tuple(getattr(s.mt, k) for k in K.DRIVER_M),
                             (s.box.arr, s.box.px, s.box.py))
        return self._bundles

    def extras(self, advance_coupled=False):
        """MX = (damp, n_owned, links_change, advance_coupled, damped, events)."""
        return (self.mt.damp, self.n_owned, self._links_change, int(advance_coupled),
                self._damped, self._events)

    def _plan(self, what):
        plan = self._exchanges.get(what)
        if plan is None:
            names, tag = STAGE_EXCHANGES[what]
            plan = self._exchanges[what] = _StageExchange(self, names, tag)
        return plan

    def exchange(self, what):
        """Run the per-step exchange ``what`` (a key of STAGE_EXCHANGES), if there are
        neighbours (collective among them)."""
        if not self.neighbours:
            return
        self._plan(what).run()

    def descriptor(self, what):
        """X = (send indices, send buffer, receive buffer, first ghost) of the exchange
        ``what`` for the compiled stages (engine.stages: they pack and unpack; the fields
        are packed in the order of STAGE_EXCHANGES). Empty without neighbours."""
        names, _ = STAGE_EXCHANGES[what]
        if not self.neighbours:
            return (np.zeros(0, np.int64), np.zeros((0, len(names))),
                    np.zeros((0, len(names))), self.n_owned)
        plan = self._plan(what)
        return (plan.idx, plan.sendbuf, plan.recvbuf, plan.first)

    def exchange_plan(self, what):
        """(persistent exchange, send buffer, receive buffer) of the exchange ``what``, for
        the compiled block on several ranks (parallel.jitcomm.plan_of); None without
        neighbours."""
        if not self.neighbours:
            return None
        plan = self._plan(what)
        return plan.plan, plan.sendbuf, plan.recvbuf

    def transfer(self, what):
        """Move the packed buffers of ``what`` (after the compiled stage packed them)."""
        if self.neighbours:
            self._plan(what).plan.run()

    def release(self):
        """Free the persistent requests of the stage exchanges (they are remade on use)."""
        for plan in self._exchanges.values():
            plan.plan.free()
        self._exchanges = {}

    @property
    def links_broken(self):
        return int(self._events[0])

    @links_broken.setter
    def links_broken(self, value):
        self._events[0] = value

    @property
    def links_welded(self):
        return int(self._events[1])

    @links_welded.setter
    def links_welded(self, value):
        self._events[1] = value

    def rebuild_threshold2(self):
        return (0.5 * self.skin) ** 2

    def refresh_neighbours(self):
        """New neighbour lists (collective). Where no automaton changes hands (one rank, no
        neighbours, or the ghost layer still serves: :meth:`_ghosts_still_serve`) the
        automata keep their local indices and only the pair list changes, so nothing that
        maps automata (coupling, band, sensors, the stage exchanges) is rebuilt; the pairs
        are those the full rebuild makes (linked and contact pairs in their order, then the
        fresh candidates), so the result is the same bit for bit. Else the automata
        migrate and the ghost layer is rebuilt (:meth:`redistribute`)."""
        if self.neighbours and not self._ghosts_still_serve():
            self.redistribute()
            return
        # (candidates of two ghosts are not needed here: not kept)
        self.sys.rebuild_neighbours(self.n_owned if self.neighbours else None)
        self._bundles = None
        self.pairs_version += 1
        self.rebuilds[0] += 1

    def redistribute(self):
        """Migrate automata that left the strip (with their pairs); rebuild ghosts and
        neighbour lists (collective)."""
        a, p = self.sys.a, self.sys.p
        n = self.n_owned
        owner = self.decomp.automaton_owner(a["x"][:n], a["gid"][:n])
        me = self.world.rank
        leaving = owner != me
        bad = leaving & ~np.isin(owner, self.neighbours)
        if bad.any():
            k = np.flatnonzero(bad)[0]
            raise MCAError(f"automaton {int(a['gid'][k])} moved more than one strip in one "
                           "neighbour-list period")
        stay = np.flatnonzero(~leaving)
        owned = {k: a[k][stay] for k in STATE_A}
        pairs = {k: p[k] for k in STATE_P}
        sends = []
        objs = {}
        for q in self.neighbours:
            idx = np.flatnonzero(owner == q)
            g = a["gid"][idx]
            pm = np.isin(p["gid_i"], g) | np.isin(p["gid_j"], g)
            objs[q] = (len(idx), int(pm.sum()))
            sends.append((q, tags.MCA_MIGRATE, _pack(a, STATE_A, idx)))
            sends.append((q, tags.MCA_MIGRATE + 1, _pack(p, STATE_P, np.flatnonzero(pm))))
        counts = self.world.exchange_objects(objs, self.neighbours)
        recvs = []
        for q in self.neighbours:
            na, np_ = counts[q]
            recvs.append((q, tags.MCA_MIGRATE, np.empty((na, len(STATE_A)))))
            recvs.append((q, tags.MCA_MIGRATE + 1, np.empty((np_, len(STATE_P)))))
        self.world.exchange(sends, recvs)
        for q_i in range(len(self.neighbours)):
            ba = recvs[2 * q_i][2]
            bp = recvs[2 * q_i + 1][2]
            for c, k in enumerate(STATE_A):
                owned[k] = np.concatenate([owned[k], ba[:, c].astype(owned[k].dtype)])
            for c, k in enumerate(STATE_P):
                pairs[k] = np.concatenate([pairs[k], bp[:, c].astype(pairs[k].dtype)])
        # one copy per pair: redundant copies of a cross-edge pair are bitwise equal
        gi, gj = _pair_key(pairs)
        gmax = int(max(gi.max(initial=0), gj.max(initial=0))) + 1
        _, first = np.unique(gi * gmax + gj, return_index=True)
        pairs = {k: v[np.sort(first)] for k, v in pairs.items()}
        self._rebuild_local(owned, pairs)
        self.rebuilds[1] += 1

    # -- diagnostics and state ------------------------------------------------------------
    def pair_counts(self):
        """(linked, contact) pairs owned here (owner of the smaller-gid member)."""
        p = self.sys.p
        own = p["i"] < self.n_owned
        return int(np.sum(own & (p["state"] == 1))), int(np.sum(own & (p["state"] == 0)))

    def elastic_energy(self):
        """Pair work of the pairs this rank owns (owner of the smaller-gid member), J/m."""
        from hpc_mca.engine.stages import mca_elastic_energy
        return float(mca_elastic_energy(self.bundle(), self.n_owned))

    def owned_state(self):
        """(automaton state fields of owned automata, pair state fields of owned pairs)."""
        a, p = self.sys.a, self.sys.p
        n = self.n_owned
        own_p = p["i"] < n
        return ({k: a[k][:n].copy() for k in STATE_A},
                {k: p[k][own_p].copy() for k in STATE_P})

    def local_index(self, gid):
        """Local index of an owned automaton with this gid, or None."""
        if self._index is None:
            g = self.sys.a["gid"][:self.n_owned]
            self._index = dict(zip(g.tolist(), range(len(g))))
        return self._index.get(int(gid))

    def count(self):
        """Automata on all ranks (collective)."""
        return int(self.world.sum_array([self.n_owned])[0])

    # -- state protocol ---------------------------------------------------------------------
    def state_attrs(self):
        """Link-event totals and the numbers of automata and owned pairs over all ranks
        (collective; the same on every rank)."""
        p = self.sys.p
        n_pairs = int(np.count_nonzero(p["i"] < self.n_owned))
        b, w, na, npairs = self.world.sum_array([float(self.links_broken),
                                                 float(self.links_welded),
                                                 float(self.n_owned), float(n_pairs)])
        return {"links_broken": int(b), "links_welded": int(w), "mca_automata": int(na),
                "mca_pairs": int(npairs)}

    def datasets(self):
        """Dict name -> Distributed of the automata (rows = gid) and the pairs this rank owns.

        Pairs are stored in global (gid_i, gid_j) order: the row of a pair is the number of
        pairs of all smaller gid_i (a chunked global prefix sum, parallel.prefix) plus its
        rank among the pairs of its gid_i (all of which this rank owns), so the file does not
        depend on the decomposition; ``mca/automata/pair_start`` is the first pair row of
        each automaton, so that a restart reads only the pairs it needs.
        """
        from hpc_mca.io.checkpoint import Distributed
        from hpc_mca.parallel.prefix import exclusive_offsets

        world = self.world
        # the owned automata are the first n_owned rows: views, written before the state
        # changes (the checkpoint is written synchronously); the owned pairs are copied
        # once, straight into global order
        n = self.n_owned
        a = {k: self.sys.a[k][:n] for k in STATE_A}
        sp = self.sys.p
        own = np.flatnonzero(sp["i"] < n)
        own = own[np.lexsort((sp["gid_j"][own], sp["gid_i"][own]))]
        n_total = int(world.sum_array([len(a["gid"])])[0])
        out = {}
        rows = a["gid"].astype(np.int64)
        for k in STATE_A:
            if k in ("xb", "yb"):
                continue
            out[f"mca/automata/{k}"] = Distributed((n_total,), rows, np.ascontiguousarray(a[k]))
        gi = sp["gid_i"][own].astype(np.int64)
        own_g = np.sort(rows)
        counts = np.searchsorted(gi, own_g, side="right") - np.searchsorted(gi, own_g)
        start, n_pairs = exclusive_offsets(world, own_g, counts, n_total)
        out["mca/automata/pair_start"] = Distributed((n_total,), own_g, start)
        first = np.searchsorted(gi, gi, side="left")          # start of each gid_i group
        prow = (start[np.searchsorted(own_g, gi)] + (np.arange(len(gi)) - first)).astype(
            np.int64)
        for k in STATE_P:                 # one rows array for all (the writer sorts it once)
            out[f"mca/pairs/{k}"] = Distributed((n_pairs,), prow, sp[k][own])
        return out

    def restore(self, read, attrs, fill=None):
        """Replace the automata by the checkpointed ones (collective). Reads the positions in
        bounded chunks to find the automata this rank owns, then only their rows and the
        rows of their pairs; a pair whose other member another rank owns travels to it.
        ``fill``: None, or fill(gids) -> {field: array (len(gids),)}, the state fields an
        older checkpoint lacks, computed for this rank's automata (those are not read)."""
        n_total = int(attrs.get("mca_automata", -1))
        if n_total < 0:                                 # written before the counts were
            n_total = self._dataset_rows(read, "mca/automata/x")
        mine = []
        for c0 in range(0, n_total, READ_CHUNK):
            rows = np.arange(c0, min(c0 + READ_CHUNK, n_total), dtype=np.int64)
            _, xs = read({"mca/automata/x": rows})
            own = self.decomp.automaton_owner(xs["mca/automata/x"], rows) == self.world.rank
            mine.append(rows[own])
        mine = np.concatenate(mine) if mine else np.zeros(0, np.int64)
        filled = fill(mine) if fill is not None else {}
        names = [k for k in STATE_A if k not in ("xb", "yb") and k not in filled]
        _, av = read({f"mca/automata/{k}": mine for k in names})
        owned = {k: av[f"mca/automata/{k}"] for k in names}
        owned.update(filled)
        owned["xb"] = owned["x"].copy()
        owned["yb"] = owned["y"].copy()
        pairs = self._read_pairs(read, attrs, mine, n_total)
        self.nstep = int(attrs["step"])
        self._rebuild_local(owned, pairs)
        # totals on rank 0 (an older checkpoint carries none: counted from here)
        first = self.world.rank == 0
        self.links_broken = int(attrs.get("links_broken", 0)) if first else 0
        self.links_welded = int(attrs.get("links_welded", 0)) if first else 0

    @staticmethod
    def _dataset_rows(read, name):
        _, arr = read({name: None})                     # old checkpoints: a 1-D dataset
        return len(arr[name])

    def _read_pairs(self, read, attrs, mine, n_total):
        """Every pair with a member among ``mine`` (sorted gids): the pairs whose first
        member is mine from their rows (``pair_start``), and from the neighbours those whose
        second member is mine (collective)."""
        n_pairs = int(attrs.get("mca_pairs", -1))
        if n_pairs < 0:                                 # written before pair_start was
            _, kv = read({"mca/pairs/gid_i": None, "mca/pairs/gid_j": None})
            gi, gj = kv["mca/pairs/gid_i"], kv["mca/pairs/gid_j"]
            rows = np.flatnonzero(np.isin(gi, mine) | np.isin(gj, mine)).astype(np.int64)
            _, pv = read({f"mca/pairs/{k}": rows for k in STATE_P})
            return {k: pv[f"mca/pairs/{k}"] for k in STATE_P}
        nxt = np.minimum(mine + 1, max(n_total - 1, 0))
        _, st = read({"mca/automata/pair_start": np.concatenate([mine, nxt])})
        start = st["mca/automata/pair_start"][:len(mine)]
        stop = np.where(mine + 1 < n_total, st["mca/automata/pair_start"][len(mine):], n_pairs)
        rows = np.concatenate([np.arange(a, b, dtype=np.int64) for a, b in zip(start, stop)]) \
            if len(mine) else np.zeros(0, np.int64)
        _, pv = read({f"mca/pairs/{k}": rows for k in STATE_P})
        pairs = {k: pv[f"mca/pairs/{k}"] for k in STATE_P}
        # pairs whose second member this rank does not own go to the neighbours, which
        # keep those whose second member they own
        other = ~np.isin(pairs["gid_j"], mine)
        out = _pack(pairs, STATE_P, np.flatnonzero(other))
        nbrs = self.neighbours
        counts = self.world.exchange_objects({q: len(out) for q in nbrs}, nbrs)
        recvs = [(q, tags.MCA_MIGRATE + 2, np.empty((counts[q], len(STATE_P)))) for q in nbrs]
        self.world.exchange([(q, tags.MCA_MIGRATE + 2, out) for q in nbrs], recvs)
        for _, _, buf in recvs:
            keep = np.isin(buf[:, STATE_P.index("gid_j")].astype(np.int64), mine)
            for c, k in enumerate(STATE_P):
                pairs[k] = np.concatenate([pairs[k], buf[keep, c].astype(pairs[k].dtype)])
        return pairs
