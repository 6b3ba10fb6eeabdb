"""MCA on MPI strips: owned automata, ghosts, migration and the per-stage exchanges.

Each rank holds an :class:`~hpc_mca.mca.system.MCASystem` whose first ``n_owned`` automata
are those whose centre lies in its strip (wrapped along a periodic x) and whose others are
*ghosts*: copies of the neighbours' automata within ``ghost_width`` of the strip. Pairs are
held when at least one member is owned; a pair across a strip edge is held by both ranks
and computed redundantly, bitwise identically, because every stage gets the same inputs:

=====================  =======================================================
before stage           ghost fields exchanged (README.md of this package)
=====================  =======================================================
(a) kinematics         x, y, vx, vy, omega, theta
(c) pair update        dsm, wsum
(d') ghost return      sxx, syy, sxy, szz, smean, sint, rsm, rM
=====================  =======================================================

Per-automaton sums run over each automaton's pairs in partner-gid order, so the result
does not depend on the decomposition. When the largest displacement since the last
neighbour build exceeds skin/2 (a global decision, taken by the caller from
:meth:`max_displacement2`), :meth:`redistribute` migrates automata that left the strip
(with their pairs), rebuilds the ghost layer and the neighbour lists. The one pair owner
(checkpoints, energies) is the rank that owns the pair's smaller-gid member.

Communication goes through the ``world`` object (:mod:`hpc_mca.parallel.comm`); this
module never calls MPI itself.
"""
import numpy as np

from hpc_mca.mca import kernels as K
from hpc_mca.mca.damping import apply_pair_damping, has_damping
from hpc_mca.mca.fields import AUTOMATON_FIELDS, PAIR_FIELDS, field_names
from hpc_mca.mca.system import MCAError, MCASystem
from hpc_mca.parallel.decomposition import owner_of

STATE_A = field_names(AUTOMATON_FIELDS) + ("xb", "yb")
STATE_P = field_names(PAIR_FIELDS)
GHOST_KINEMATICS = ("x", "y", "vx", "vy", "omega", "theta")
GHOST_MEAN_STRESS = ("dsm", "wsum")
GHOST_STRESS = ("sxx", "syy", "sxy", "szz", "smean", "sint", "rsm", "rM")
TAG_MIGRATE, TAG_GHOST, TAG_STAGE = 300, 400, 500


def _pack(arrays, names, idx):
    """(len(idx), n_fields) float64 buffer of the given fields (ints survive exactly)."""
    buf = np.empty((len(idx), len(names)))
    for c, k in enumerate(names):
        buf[:, c] = arrays[k][idx]
    return buf


def _pair_key(p):
    return p["gid_i"].astype(np.int64), p["gid_j"].astype(np.int64)


class DistributedMCA:
    """The automata held by one rank.

    Parameters
    ----------
    global_system : MCASystem with every automaton of the job (built identically on every
        rank, contacts off); only the strip's automata and their pairs are kept.
    world : communicator wrapper.
    strip : (nranks + 1,) strip edges along x, m.
    periodic_length : Lx for periodic x, else None.
    skin, contacts : neighbour-list settings of the local systems.
    """

    def __init__(self, global_system, world, strip, periodic_length, skin, contacts,
                 boundaries=None, min_ghost_width=0.0, coupled_owner=None):
        self.world = world
        # gid array -> owning rank of each coupled automaton (-1 where not coupled): a
        # coupled automaton lives on the rank that owns its interface column, wherever the
        # shear of the grid has carried the node (engine.simulation builds it)
        self.coupled_owner = coupled_owner
        self.absorbers = None          # damping layers (engine.absorbers), set by the engine
        self.band = None               # interface damping band (coupling.band), likewise
        self._damped = has_damping(global_system.mt)
        self.strip = np.asarray(strip, dtype=float)
        self.period = periodic_length
        self.mt = global_system.mt
        self.box = global_system.box
        self.skin = skin
        self.contacts = contacts
        a = global_system.a
        self.d_max = float(a["d"].max()) if a["d"].size else 0.0
        # a linked pair may stretch a little beyond d before it breaks; the ghost layer
        # must hold every partner of every owned automaton, and every contact candidate
        # with a grid coupling, every automaton attached to an owned interface node (up
        # to one grid cell away) must be here too
        self.ghost_width = max(1.5 * self.d_max, min_ghost_width) + skin
        widths = np.diff(self.strip)
        if world.size > 1 and widths.min() < self.ghost_width:
            raise MCAError(f"strips of {widths.min():.4g} m are narrower than the MCA ghost "
                           f"layer ({self.ghost_width:.4g} m): use fewer ranks")
        self.neighbours = self._neighbour_ranks()
        owner = self._owner(a["x"], a["gid"])
        mine = np.flatnonzero(owner == world.rank)
        aa = {k: a[k][mine] for k in a}
        p = global_system.p
        pmask = np.isin(p["gid_i"], aa["gid"]) | np.isin(p["gid_j"], aa["gid"])
        pp = {k: p[k][pmask] for k in p}
        self.nstep = 0
        self.version = 0
        self.error = None
        self.work = 0.0            # boundary work of the last step, J/m
        # links broken / welded since the start of the run, counted once over all ranks
        # (engine.simulation sums them; a checkpoint carries the totals on rank 0)
        self._events = np.zeros(2, dtype=np.int64)
        # whether any link can break or weld at all (else the stage changes no state)
        self._links_change = bool(np.any(self.mt.fcrit != 0) or np.any(self.mt.bondable != 0))
        from hpc_mca.mca.boundary import MCABoundaries
        self.bc = MCABoundaries(*(boundaries or ([], [])))
        self._rebuild_local(aa, pp)

    # -- geometry of the decomposition ----------------------------------------------------
    def _owner(self, x, gid):
        """Owning rank of automata at x (m) with ids gid: the strip holding the centre, or
        for a coupled automaton the owner of its interface column."""
        owner = owner_of(x, self.strip, self.period)
        if self.coupled_owner is not None:
            col = self.coupled_owner(gid)
            owner = np.where(col >= 0, col, owner)
        return owner

    def _neighbour_ranks(self):
        r, n = self.world.rank, self.world.size
        if n == 1:
            return []
        cand = [r - 1, r + 1]
        if self.period is not None:
            cand = [c % n for c in cand]
        return sorted({c for c in cand if 0 <= c < n and c != r})

    def _distance_to_strip(self, x, q):
        """Distance along x from positions to rank q's strip (periodic aware), m."""
        lo, hi = self.strip[q], self.strip[q + 1]
        if self.period is None:
            return np.maximum(np.maximum(lo - x, x - hi), 0.0)
        L = self.period
        xw = self.strip[0] + np.mod(x - self.strip[0], L)
        d = np.maximum(np.maximum(lo - xw, xw - hi), 0.0)
        d = np.minimum(d, np.maximum(np.maximum(lo - (xw - L), (xw - L) - hi), 0.0))
        d = np.minimum(d, np.maximum(np.maximum(lo - (xw + L), (xw + L) - hi), 0.0))
        return d

    # -- (re)building the local system -------------------------------------------------------
    def _rebuild_local(self, owned, pairs):
        """Ghost exchange of full automata, then a fresh local MCASystem (collective)."""
        order = np.argsort(owned["gid"], kind="stable")
        owned = {k: v[order] for k, v in owned.items()}
        n_own = len(owned["gid"])
        width = self._ghost_width_now(owned["x"])
        sends, send_idx = [], {}
        for q in self.neighbours:
            idx = np.flatnonzero(self._distance_to_strip(owned["x"], q) < width)
            send_idx[q] = idx
        counts = self.world.exchange_objects({q: len(send_idx[q]) for q in self.neighbours},
                                             self.neighbours)
        recvs = {}
        for q in self.neighbours:
            sends.append((q, TAG_GHOST, _pack(owned, STATE_A, send_idx[q])))
            recvs[q] = np.empty((counts[q], len(STATE_A)))
        self.world.exchange(sends, [(q, TAG_GHOST, recvs[q]) for q in self.neighbours])
        ghost_cols = {}
        for c, k in enumerate(STATE_A):
            parts = [recvs[q][:, c] for q in self.neighbours]
            ghost_cols[k] = np.concatenate(parts).astype(owned[k].dtype) if parts else \
                owned[k][:0]
        a = {k: np.concatenate([owned[k], ghost_cols[k]]) for k in STATE_A}
        # ghost ranges per neighbour (for the per-stage exchanges)
        self.recv_slices = {}
        off = n_own
        for q in self.neighbours:
            self.recv_slices[q] = slice(off, off + counts[q])
            off += counts[q]
        self.send_idx = send_idx
        self.n_owned = n_own
        # keep pairs with an owned member whose both members are here
        gids = a["gid"]
        owned_g = owned["gid"]
        gi, gj = _pair_key(pairs)
        keep = np.isin(gi, owned_g) | np.isin(gj, owned_g)
        pairs = {k: v[keep] for k, v in pairs.items()}
        gi, gj = _pair_key(pairs)
        present = np.isin(gi, gids) & np.isin(gj, gids)
        # a neighbour-list candidate whose partner left the ghost layer is simply dropped
        pairs = {k: v[present | (pairs["state"] >= 0)] for k, v in pairs.items()}
        gi, gj = _pair_key(pairs)
        present = np.isin(gi, gids) & np.isin(gj, gids)
        if not present.all():
            bad = np.flatnonzero(~present)[0]
            raise MCAError(f"pair ({gi[bad]}, {gj[bad]}) reaches beyond the ghost layer of rank "
                           f"{self.world.rank} ({width:.4g} m): a linked pair was "
                           "stretched far beyond the automaton size")
        nstep = self.nstep
        sysm = MCASystem.from_state(self.mt, a, pairs, self.box, skin=self.skin,
                                    contacts=self.contacts, nstep=nstep)
        self.sys = sysm
        self.version += 1
        self._drop_ghost_pairs()
        self._index = None
        self.bc.map_local(sysm.a["gid"][:n_own])

    def _ghost_width_now(self, x_owned):
        """Ghost layer width for this build, m (collective): the base width plus the
        farthest any owned automaton sits outside its owner's strip (coupled automata
        follow their column's owner, and a sheared interface row carries them past the
        strip edge); the partners of such an automaton must still be ghosts here."""
        if self.world.size == 1:
            return self.ghost_width
        out = self._distance_to_strip(x_owned, self.world.rank)
        offset = -float(self.world.min_array([-float(out.max(initial=0.0))])[0])
        width = self.ghost_width + offset
        if np.diff(self.strip).min() < width:
            raise MCAError(f"the interface row has sheared {offset:.4g} m past a strip edge: "
                           f"the MCA ghost layer ({width:.4g} m) is wider than the narrowest "
                           f"strip ({np.diff(self.strip).min():.4g} m); use fewer ranks")
        return width

    def _drop_ghost_pairs(self):
        """Pairs of two ghosts (found by the neighbour search) are not needed here."""
        s = self.sys
        keep = (s.p["i"] < self.n_owned) | (s.p["j"] < self.n_owned)
        if not keep.all():
            s.p = {k: v[keep] for k, v in s.p.items()}
            s.build_adjacency()

    # -- per-stage ghost exchange -----------------------------------------------------------
    def _exchange(self, names, tag):
        if not self.neighbours:
            return
        a = self.sys.a
        sends, recvs = [], []
        for q in self.neighbours:
            sends.append((q, tag, _pack(a, names, self.send_idx[q])))
            sl = self.recv_slices[q]
            recvs.append((q, tag, np.empty((sl.stop - sl.start, len(names)))))
        self.world.exchange(sends, recvs)
        for (q, _, buf) in recvs:
            sl = self.recv_slices[q]
            for c, k in enumerate(names):
                a[k][sl] = buf[:, c]

    # -- one step ---------------------------------------------------------------------------
    def step(self, dt, rebuild, t=0.0, advance_coupled=False):
        """One MCA step t^n -> t^{n+1} (collective). ``rebuild``: global decision that the
        neighbour lists are stale (from :meth:`max_displacement2` of the previous step);
        ``t`` = t^n for the boundary histories."""
        if rebuild:
            self.redistribute()
        else:
            self._exchange(GHOST_KINEMATICS, TAG_STAGE)
        s = self.sys
        n = self.n_owned
        if self._damped:
            # v^{n-1/2} of owned and ghost automata are current here (exchange above); the
            # ghosts then take their owners' damped velocities for the pair kinematics
            apply_pair_damping(s, n, dt)
            self._exchange(("vx", "vy"), TAG_STAGE + 4)
        self.bc.apply_forces(s.a, t)
        A, P, C, M, B = self._bundles()
        bad = K.stage_kinematics_mean(A, P, C, M, B, dt, n)
        if bad >= 0:
            # keep the collective sequence of this step; the caller stops after it on
            # every rank (the error flag travels in the per-step reduction)
            self.error = str(s._overlap_error(bad))
        self._exchange(GHOST_MEAN_STRESS, TAG_STAGE + 1)
        K.stage_pair_stress(A, P, C, M, n)
        self._exchange(GHOST_STRESS, TAG_STAGE + 2)
        nb, nw = K.stage_fracture_forces(A, P, C, M, dt, n, self._links_change, self._events)
        s.n_broken += nb
        s.n_bonded += nw
        if self.absorbers is not None:
            self.absorbers.remember_mca(self)
        if self.band is not None:
            self.band.remember(self)
        s.ke_tn = K.stage_integrate(A, dt, int(advance_coupled), n)
        w_layers = 0.0
        if self.absorbers is not None:
            w_layers = self.absorbers.damp_mca(self, t + 0.5 * dt, dt)
        if self.band is not None:
            w_layers += self.band.damp(self, dt)
        self.work = self.bc.apply_velocities(s.a, t + 0.5 * dt, dt) + w_layers
        s.nstep += 1
        self.nstep += 1
        return s.ke_tn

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

    def _bundles(self):
        """The kernel argument tuples of the present local arrays (stage groups of
        mca.kernels), rebuilt only when the arrays change."""
        s = self.sys
        # the dicts and the CSR array are held in _bkey, so their ids cannot be reused by
        # new objects while the key is alive
        key = (s.a, s.p, s.row_ptr)
        old = getattr(self, "_bkey", None)
        if old is None or any(u is not v for u, v in zip(old, key)):
            M = tuple(getattr(s.mt, k) for k in K.DRIVER_M)
            self._b = (tuple(s.a[k] for k in K.DRIVER_A), tuple(s.p[k] for k in K.DRIVER_P),
                       (s.row_ptr, s.col_pair, s.col_side), M,
                       (s.box.arr, s.box.px, s.box.py))
            self._bkey = key
        return self._b

    def exchange_forces(self):
        """Ghost copies get their owners' forces at t^n (for the grid coupling)."""
        self._exchange(("fx", "fy"), TAG_STAGE + 3)

    def max_displacement2(self):
        """Largest squared displacement of an owned automaton since the last build, m^2."""
        a = self.sys.a
        n = self.n_owned
        if n == 0:
            return 0.0
        return float(K.max_disp2_kernel(a["x"][:n], a["y"][:n], a["xb"][:n], a["yb"][:n]))

    def rebuild_threshold2(self):
        return (0.5 * self.skin) ** 2

    def redistribute(self):
        """Migrate automata that left the strip (with their pairs); rebuild ghosts and
        neighbour lists (collective)."""
        a, p = self.sys.a, self.sys.p
        n = self.n_owned
        owner = self._owner(a["x"][:n], a["gid"][:n])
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
            sends.append((q, TAG_MIGRATE, _pack(a, STATE_A, idx)))
            sends.append((q, TAG_MIGRATE + 1, _pack(p, STATE_P, np.flatnonzero(pm))))
        counts = self.world.exchange_objects(objs, self.neighbours)
        recvs = []
        for q in self.neighbours:
            na, np_ = counts[q]
            recvs.append((q, TAG_MIGRATE, np.empty((na, len(STATE_A)))))
            recvs.append((q, TAG_MIGRATE + 1, np.empty((np_, len(STATE_P)))))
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

    # -- diagnostics and state ------------------------------------------------------------
    def kinetic_energy_tn(self):
        return self.sys.ke_tn

    def pair_counts(self):
        """(linked, contact) pairs owned here (owner of the smaller-gid member)."""
        p = self.sys.p
        own = p["i"] < self.n_owned
        return int(np.sum(own & (p["state"] == 1))), int(np.sum(own & (p["state"] == 0)))

    def elastic_energy(self):
        """Pair work of the pairs this rank owns (owner of the smaller-gid member), J/m."""
        p = self.sys.p
        own = p["i"] < self.n_owned
        active = own & (p["state"] >= 0)
        return float(p["work"][active].sum())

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
