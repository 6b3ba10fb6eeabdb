"""Serial MCA system: owns the struct-of-arrays state and runs the stage kernels."""
from __future__ import annotations

import numpy as np

from . import kernels as K
from .box import Box
from .fields import (AUTOMATON_FIELDS, PAIR_FIELDS, LINKED, NEAR, STATUS_OVERLAP,
                     STATUS_REBUILD, allocate, field_names)
from .materials import Material, MaterialTable
from .packing import Packing


class MCAError(RuntimeError):
    """Raised when an MCA step cannot continue (e.g. overlapping automata)."""


def _as_table(materials) -> MaterialTable:
    if isinstance(materials, MaterialTable):
        return materials
    if isinstance(materials, Material):
        return MaterialTable([materials])
    return MaterialTable(list(materials))


def _adopt(registry, given, n, copy):
    """Every field of ``registry`` with ``n`` rows: the arrays of ``given`` (cast to the
    field's dtype), zeros for the fields it lacks. ``copy=False``: ``given`` is emptied as
    it is read, and an array that already has the field's dtype, shape and a contiguous
    layout is taken as it is."""
    out = {}
    for k, v in registry.items():
        if k not in given:
            out[k] = np.zeros(n, dtype=v[0])
            continue
        src = given[k] if copy else given.pop(k)
        if not copy and isinstance(src, np.ndarray) and src.dtype == v[0] and \
                src.shape == (n,) and src.flags.c_contiguous and src.flags.writeable:
            out[k] = src
        else:
            out[k] = np.zeros(n, dtype=v[0])
            out[k][:] = src
        del src
    if not copy:
        given.clear()
    return out


class MCASystem:
    """Movable cellular automata, serial, many-body formulation (docs/theory.md#movable-cellular-automata).

    Parameters
    ----------
    materials : MaterialTable, Material or list of Material.
    packings : Packing or list of Packing; automata get gids 0..n-1 in packing order, each
        packing's lattice neighbours are linked pairs (packings are not linked to each other).
    box : Box, optional. Default: periodic in the directions where all packings are periodic,
        with their common period.
    skin : neighbour-list skin, m (default 0.1 min d). Contacts between automata closer than
        q0_i + q0_j + skin are candidates (NEAR pairs); the list is rebuilt when the maximum
        displacement since the last build exceeds skin/2.
    contacts : if False no neighbour search is done (only the initial linked pairs exist).

    Attributes
    ----------
    a : dict of per-automaton arrays (fields of :data:`AUTOMATON_FIELDS`).
    p : dict of per-pair arrays (fields of :data:`PAIR_FIELDS`), pairs stored once with
        gid_i < gid_j; ``i``/``j`` are local indices.
    nstep, time : step counter and time t^n of the positions.
    """

    def __init__(self, materials, packings, box: Box | None = None, skin: float | None = None,
                 contacts: bool = True):
        mt = _as_table(materials)
        if isinstance(packings, Packing):
            packings = [packings]
        n = sum(pk.n for pk in packings)
        a = allocate(AUTOMATON_FIELDS, n)
        pi_l, pj_l = [], []
        off = 0
        for pk in packings:
            s = slice(off, off + pk.n)
            a["x"][s] = pk.x
            a["y"][s] = pk.y
            a["vol"][s] = pk.vol
            a["d"][s] = pk.dsize
            a["sref"][s] = pk.sref
            a["mat"][s] = pk.mat
            a["inertia"][s] = pk.jfac      # factor for now, multiplied below
            pi_l.append(pk.pair_i + off)
            pj_l.append(pk.pair_j + off)
            off += pk.n
        if a["mat"].size and (a["mat"].min() < 0 or a["mat"].max() >= len(mt)):
            raise ValueError("packing material id outside the material table")
        a["gid"][:] = np.arange(n, dtype=np.int64)
        a["mass"][:] = mt.rho[a["mat"]] * a["vol"]
        a["inertia"][:] = a["inertia"] * a["mass"] * a["d"] ** 2
        if box is None:
            per = []
            for dim in range(2):
                ps = [pk.period[dim] for pk in packings]
                if all(v is not None for v in ps):
                    if max(ps) - min(ps) > 1e-9 * max(ps):
                        raise ValueError("packings have different periods")
                    per.append(ps[0])
                else:
                    per.append(None)
            box = Box.rectangular(*per)
        pi = np.concatenate(pi_l) if pi_l else np.zeros(0, np.int64)
        pj = np.concatenate(pj_l) if pj_l else np.zeros(0, np.int64)
        p = self._new_pairs(a, pi, pj, box, LINKED)
        self._setup(mt, a, p, box, skin, contacts)

    # ------------------------------------------------------------------ construction helpers
    @staticmethod
    def _new_pairs(a, pi, pj, box: Box, state: int) -> dict:
        """Pair arrays for new pairs (local indices), ordered gid_i < gid_j, reference state."""
        gid = a["gid"]
        sw = gid[pi] > gid[pj]
        pi, pj = np.where(sw, pj, pi), np.where(sw, pi, pj)
        m = pi.shape[0]
        p = allocate(PAIR_FIELDS, m)
        p["i"][:] = pi
        p["j"][:] = pj
        p["gid_i"][:] = gid[pi]
        p["gid_j"][:] = gid[pj]
        p["state"][:] = state
        p["q0_ij"][:] = 0.5 * a["d"][pi]
        p["q0_ji"][:] = 0.5 * a["d"][pj]
        p["q_ij"][:] = p["q0_ij"]
        p["q_ji"][:] = p["q0_ji"]
        S = np.minimum(a["sref"][pi], a["sref"][pj])
        p["S"][:] = S
        p["w_ij"][:] = p["q0_ij"] * S / a["vol"][pi]
        p["w_ji"][:] = p["q0_ji"] * S / a["vol"][pj]
        p["strength"][:] = 1.0
        dx, dy = box.min_image(a["x"][pj] - a["x"][pi], a["y"][pj] - a["y"][pi])
        p["r_prev"][:] = np.sqrt(dx * dx + dy * dy)
        return p

    def _setup(self, mt, a, p, box, skin, contacts):
        self.mt = mt
        self.a = a
        self.p = p
        self.box = box
        self.contacts = bool(contacts)
        dmin = float(a["d"].min()) if a["d"].size else 1.0
        self.skin = 0.1 * dmin if skin is None else float(skin)
        self.nstep = 0
        self.time = 0.0
        self.ke_tn = 0.0          # kinetic energy at t^n of the last step (product form)
        self.n_broken = 0
        self.n_bonded = 0
        self.n_rebuilds = 0
        self._reindex_pairs()
        if self.contacts:
            if not box.orthogonal:
                raise ValueError("contact search needs an orthogonal box (contacts=False "
                                 "for sheared periodic patches)")
            self.rebuild_neighbours()
        else:
            self.build_adjacency()
            a["xb"][:] = a["x"]
            a["yb"][:] = a["y"]

    @classmethod
    def from_state(cls, materials, a: dict, p: dict, box: Box, skin=None, contacts=True,
                   nstep=0, time=0.0, copy=True) -> "MCASystem":
        """System from arrays in any storage order (local ``i``/``j`` rebuilt from gids).

        ``copy=False``: the arrays of ``a`` and ``p`` that already have their field's dtype
        become the system's own (no copy; the caller must not use them afterwards), and the
        dicts are emptied as they are read, so set-up holds one copy of the state."""
        self = cls.__new__(cls)
        self.a = self.p = {}
        aa = _adopt(AUTOMATON_FIELDS, a, a["gid"].shape[0], copy)
        pp = _adopt(PAIR_FIELDS, p, p["gid_i"].shape[0], copy)
        self._setup(_as_table(materials), aa, pp, box, skin, contacts)
        self.nstep = nstep
        self.time = time
        return self

    def _reindex_pairs(self):
        gid = self.a["gid"]
        order = np.argsort(gid, kind="stable")
        sg = gid[order]
        if sg.size > 1 and np.any(sg[1:] == sg[:-1]):
            raise ValueError("duplicate automaton gid")
        for gk, lk in (("gid_i", "i"), ("gid_j", "j")):
            pos = np.searchsorted(sg, self.p[gk])
            if np.any(pos >= sg.size) or np.any(sg[np.minimum(pos, sg.size - 1)] != self.p[gk]):
                raise ValueError("pair refers to an unknown gid")
            self.p[lk][:] = order[pos]
        if np.any(self.p["gid_i"] >= self.p["gid_j"]):
            raise ValueError("pairs must be stored with gid_i < gid_j")

    # ------------------------------------------------------------------ adjacency / neighbours
    @property
    def n(self) -> int:
        return self.a["gid"].shape[0]

    @property
    def npairs(self) -> int:
        return self.p["gid_i"].shape[0]

    def release_adjacency(self):
        """Drop the adjacency tables (a system about to be taken apart; build_adjacency
        makes them again)."""
        self.row_ptr = self.col_pair = self.col_side = self._col_gid = None

    def build_adjacency(self):
        n, m = self.n, self.npairs
        self.release_adjacency()          # the old tables are not held while new ones fill
        self.row_ptr = np.zeros(n + 1, np.int64)
        self.col_pair = np.zeros(2 * m, np.int64)
        self.col_side = np.zeros(2 * m, np.int8)
        self._col_gid = np.zeros(2 * m, np.int64)
        K.build_adjacency_kernel(n, self.p["i"], self.p["j"], self.a["gid"], self.row_ptr,
                                 self.col_pair, self.col_side, self._col_gid)

    def rebuild_neighbours(self, n_owned=None):
        """Cell-list search: keep linked pairs and contacts, replace the NEAR candidates.
        ``n_owned``: only candidates with a member below this local index are added (the
        owned automata of a rank; pairs of two ghosts are not needed there)."""
        a, p = self.a, self.p
        rad = 0.5 * a["d"]
        cell = 2.0 * float(rad.max()) + self.skin
        cap = max(16, 8 * self.n)
        while True:
            oi = np.empty(cap, np.int64)
            oj = np.empty(cap, np.int64)
            cnt = K.candidate_pairs_kernel(a["x"], a["y"], a["gid"], rad, self.skin,
                                           self.box.arr, self.box.px, self.box.py, cell, oi, oj)
            if cnt <= cap:
                break
            cap = cnt
        oi, oj = oi[:cnt].copy(), oj[:cnt].copy()       # the 8 n buffers go
        if n_owned is not None:
            mine = (oi < n_owned) | (oj < n_owned)
            oi, oj = oi[mine], oj[mine]
        keep = p["state"] >= 0
        gmax = int(a["gid"].max()) + 1 if self.n else 1
        kk = p["gid_i"][keep] * gmax + p["gid_j"][keep]
        kc = a["gid"][oi] * gmax + a["gid"][oj]          # candidates have gid[oi] < gid[oj]
        new = ~np.isin(kc, kk)
        del kk, kc
        q = self._new_pairs(a, oi[new], oj[new], self.box, NEAR)
        del oi, oj, new
        if keep.all() and not q["i"].shape[0]:
            self.p = p                               # nothing dropped, nothing new
        else:
            # field by field, each old array freed once its successor is made
            self.p = {}
            for k in list(p):
                old = p.pop(k)
                self.p[k] = np.concatenate([old if keep.all() else old[keep], q.pop(k)])
                del old
        a["xb"][:] = a["x"]
        a["yb"][:] = a["y"]
        self.n_rebuilds += 1
        self.build_adjacency()

    def set_box(self, H=None, Hdot=None):
        self.box.set(H, Hdot)

    # ------------------------------------------------------------------ stepping
    def _overlap_error(self, bad):
        p, a = self.p, self.a
        i, j = p["i"][bad], p["j"][bad]
        dx, dy = self.box.min_image(a["x"][j] - a["x"][i], a["y"][j] - a["y"][i])
        r = float(np.hypot(dx, dy))
        lim = 0.5 * (self.mt.overlap_frac[a["mat"][i]] + self.mt.overlap_frac[a["mat"][j]]) \
            * (p["q0_ij"][bad] + p["q0_ji"][bad])
        return MCAError(f"automata {int(p['gid_i'][bad])} and {int(p['gid_j'][bad])} overlap: "
                        f"r = {r:.6g} < {lim:.6g} at step {self.nstep}")

    def _maybe_rebuild(self):
        if self.contacts:
            a = self.a
            if K.max_disp2_kernel(a["x"], a["y"], a["xb"], a["yb"]) > (0.5 * self.skin) ** 2:
                self.rebuild_neighbours()

    def step(self, dt: float, advance_coupled: bool = False):
        """One step t^n -> t^{n+1}, stage by stage (the reference sequence for MPI use).

        Coupled automata: their x, y (t^n) and vx, vy (t^{n-1/2}) must be set before the call;
        they are not translated (unless ``advance_coupled``: R += dt V) but their pairs,
        stresses, forces (a['fx'], a['fy'] at t^n) and rotation are computed.
        """
        self._maybe_rebuild()
        self.stage_kinematics(dt)        # (a)
        self.stage_mean_stress()         # (b)
        self.stage_pair_update()         # (c)
        self.stage_automaton_stress()    # (d)
        self.stage_fracture_bonding(dt)  # (e)
        self.stage_forces()              # (f)
        self.stage_integrate(dt, advance_coupled)  # (g)
        self.nstep += 1
        self.time += dt

    # Stage methods. ``n_owned`` (per-automaton stages): only automata 0..n_owned-1 are
    # processed (an MPI layer stores owned automata first and ghosts after them).
    def _rows(self, n_owned):
        return self.row_ptr if n_owned is None else self.row_ptr[:n_owned + 1]

    def stage_kinematics(self, dt):
        """(a) per pair: n, dh, dl, contact switching, de0, r_prev <- r. Raises MCAError on
        overlap."""
        a, p, mt, b = self.a, self.p, self.mt, self.box
        bad = K.pair_kinematics_kernel(
            p["i"], p["j"], a["gid"], p["state"], p["q_ij"], p["q_ji"], p["q0_ij"], p["q0_ji"],
            p["r_prev"], p["sig_ij"], p["sig_ji"], p["tau_ij"], p["tau_ji"], p["work"],
            p["eps_ij"], p["eps_ji"], p["gam_ij"], p["gam_ji"], p["strength"], a["x"], a["y"],
            a["vx"], a["vy"], a["omega"], a["mat"], mt.G, mt.overlap_frac,
            b.arr, b.px, b.py, dt,
            p["nx"], p["ny"], p["dh"], p["dl"], p["de0_ij"], p["de0_ji"])
        if bad >= 0:
            raise self._overlap_error(bad)

    def stage_mean_stress(self, n_owned=None):
        """(b) per automaton: d(sigma_mean) (1.4) and W_i."""
        a, p, mt = self.a, self.p, self.mt
        K.mean_stress_kernel(self._rows(n_owned), self.col_pair, self.col_side, p["state"],
                             p["w_ij"], p["w_ji"], p["de0_ij"], p["de0_ji"], a["mat"], mt.G,
                             mt.D, a["dsm"], a["wsum"])

    def stage_pair_update(self):
        """(c) per pair: split (1.3), pair stresses, q, contact rules, work."""
        a, p, mt = self.a, self.p, self.mt
        K.pair_update_kernel(
            p["i"], p["j"], p["state"], p["q_ij"], p["q_ji"], p["dh"], p["dl"], p["sig_ij"],
            p["sig_ji"], p["tau_ij"], p["tau_ji"], p["eps_ij"], p["eps_ji"], p["gam_ij"],
            p["gam_ji"], p["work"], p["S"], a["mat"], mt.G, mt.D, mt.mu, a["dsm"])

    def stage_automaton_stress(self, n_owned=None):
        """(d) per automaton: Love stress, sigma_zz, von Mises return on own pair halves."""
        a, p, mt = self.a, self.p, self.mt
        K.automaton_stress_kernel(
            self._rows(n_owned), self.col_pair, self.col_side, p["state"], p["nx"], p["ny"],
            p["w_ij"], p["w_ji"], p["sig_ij"], p["sig_ji"], p["tau_ij"], p["tau_ji"], a["mat"],
            mt.G, mt.D, mt.Y0, mt.H, a["dsm"], a["sxx"], a["syy"], a["sxy"], a["szz"],
            a["smean"], a["sint"], a["smean_acc"], a["eps_p"], a["rsm"], a["rM"])

    def stage_ghost_return(self, n_owned):
        """MPI helper after (d): apply the received (rsm, rM) of ghosts to their pair halves."""
        a, p = self.a, self.p
        K.ghost_return_kernel(p["i"], p["j"], p["state"], n_owned, a["rsm"], a["rM"],
                              p["sig_ij"], p["sig_ji"], p["tau_ij"], p["tau_ji"])

    def stage_fracture_bonding(self, dt):
        """(e) per pair: fracture of linked pairs, bonding of contacts."""
        a, p, mt = self.a, self.p, self.mt
        nb, nw = K.fracture_bonding_kernel(
            p["i"], p["j"], p["state"], p["r_prev"], p["q0_ij"], p["q0_ji"], p["dl"],
            p["sig_ij"], p["sig_ji"], p["tau_ij"], p["tau_ji"], p["strength"], p["work"],
            a["mat"], mt.fcrit, mt.sigma_c, mt.sigma_t, mt.sigma_crit, mt.h_break, mt.mu,
            mt.bondable, mt.sigma_bond, mt.h_bond, mt.v_bond, mt.weld_factor,
            a["sxx"], a["syy"], a["sxy"], a["szz"], dt)
        self.n_broken += nb
        self.n_bonded += nw
        return nb, nw

    def stage_forces(self, n_owned=None):
        """(f) per automaton: forces and torques at t^n (+ external)."""
        a, p = self.a, self.p
        K.force_kernel(self._rows(n_owned), self.col_pair, self.col_side, p["state"], p["nx"],
                       p["ny"], p["S"], p["q_ij"], p["q_ji"], p["sig_ij"], p["sig_ji"],
                       p["tau_ij"], p["tau_ji"], a["fx_ext"], a["fy_ext"], a["tq_ext"],
                       a["fx"], a["fy"], a["tq"])

    def stage_integrate(self, dt, advance_coupled=False, n_owned=None):
        """(g) leapfrog (translation of non-coupled automata, rotation of all)."""
        a = self.a
        s = slice(None) if n_owned is None else slice(0, n_owned)
        self.ke_tn = K.integrate_kernel(a["coupled"][s], a["mass"][s], a["inertia"][s],
                                        a["fx"][s], a["fy"][s], a["tq"][s], a["x"][s],
                                        a["y"][s], a["vx"][s], a["vy"][s], a["theta"][s],
                                        a["omega"][s], dt, int(advance_coupled))

    def run(self, nsteps: int, dt: float, advance_coupled: bool = False, trace: bool = False):
        """``nsteps`` steps with the numba driver (same kernels and order as :meth:`step`,
        bitwise identical results; elastic steps, where nothing can yield, break or weld,
        use the engine's stage groups, see ``kernels.run_steps_kernel``). Returns (ke, ee) traces per step if ``trace``: kinetic
        energy at t^n (product form) and elastic energy (pair work) at t^n.
        """
        ke = np.zeros(nsteps if trace else 0)
        ee = np.zeros(nsteps if trace else 0)
        done = 0
        M = tuple(getattr(self.mt, k) for k in K.DRIVER_M)
        while done < nsteps:
            if self.contacts:
                self._maybe_rebuild()
            A = tuple(self.a[k] for k in K.DRIVER_A)
            P = tuple(self.p[k] for k in K.DRIVER_P)
            C = (self.row_ptr, self.col_pair, self.col_side)
            nd, status, bad, nb, nw, ke_last = K.run_steps_kernel(
                nsteps - done, dt, int(advance_coupled), (0.5 * self.skin) ** 2,
                int(self.contacts), self.box.arr, self.box.px, self.box.py, A, P, C, M,
                ke[done:], ee[done:])
            done += nd
            self.nstep += nd
            self.time += nd * dt
            self.n_broken += nb
            self.n_bonded += nw
            if nd > 0:
                self.ke_tn = ke_last
            if status == STATUS_OVERLAP:
                raise self._overlap_error(bad)
            if status == STATUS_REBUILD:
                self.rebuild_neighbours()
        return (ke, ee) if trace else None

    # ------------------------------------------------------------------ diagnostics
    def kinetic_energy(self) -> float:
        """1/2 sum (m V^2 + J omega^2) with the current (half-step) velocities, J/m."""
        a = self.a
        return 0.5 * float(np.sum(a["mass"] * (a["vx"] ** 2 + a["vy"] ** 2)
                                  + a["inertia"] * a["omega"] ** 2))

    def elastic_energy(self) -> float:
        """Stored elastic energy at t^n, J/m: sum over linked pairs and contacts of the work
        done on the pair by its forces, accumulated each step with the trapezoidal rule
        S [ 1/2(sig_hat^{n-1} + sig_hat^n) dh + 1/2(tau_hat^{n-1} + tau_hat^n) dl ]
        (dl includes the rotation of the automata, i.e. the slip of the contact point).
        For an elastic system this is the energy of the pair law (the work is path
        independent to O(dt^2)); with plasticity, fracture or Coulomb slip it is the work
        still held by the active pairs (dissipated and released work is not counted).
        """
        return float(K.pair_energy_kernel(self.p["state"], self.p["work"]))

    def stable_dt(self, courant: float = 0.5) -> float:
        """C min_i min(d_i / c_p,i, dt_rot,i), dt_rot = 2 sqrt(J / (2 G sum_c q_c S_c)).

        c_p uses the lattice P modulus 2G + lambda_eff, lambda_eff = 2G D / (3 - 3D) (= lambda
        for the many-body D = lambda/K; 0 for the pair-spring variant D = 0).
        """
        a, mt = self.a, self.mt
        G = mt.G[a["mat"]]
        D = mt.D[a["mat"]]
        Mp = 2.0 * G + 2.0 * G * D / (3.0 - 3.0 * D)
        cp = np.sqrt(Mp / mt.rho[a["mat"]])
        t_tr = a["d"] / cp
        qs = np.zeros(self.n)
        K.rot_stiffness_kernel(self.row_ptr, self.col_pair, self.col_side, self.p["state"],
                               self.p["S"], self.p["q_ij"], self.p["q_ji"], qs)
        with np.errstate(divide="ignore"):
            t_rot = np.where(qs > 0, 2.0 * np.sqrt(a["inertia"] / (2.0 * G * np.where(qs > 0, qs, 1.0))),
                             np.inf)
        return float(courant * min(t_tr.min(), t_rot.min()))

    def pair_count(self) -> dict:
        s = self.p["state"]
        return {"linked": int(np.sum(s == 1)), "contact": int(np.sum(s == 0)),
                "near": int(np.sum(s == -1))}

    def total_mass(self) -> float:
        return float(np.sum(self.a["mass"]))

    def momentum(self):
        a = self.a
        return float(np.sum(a["mass"] * a["vx"])), float(np.sum(a["mass"] * a["vy"]))

    # ------------------------------------------------------------------ checkpoint protocol
    def state_dict(self) -> dict:
        """Persistent state (role 'state' fields) plus clock, box and materials."""
        return {
            "automata": {k: self.a[k].copy() for k in field_names(AUTOMATON_FIELDS)},
            "pairs": {k: self.p[k].copy() for k in field_names(PAIR_FIELDS)},
            "box": self.box.state_dict(), "materials": self.mt.state_dict(),
            "skin": self.skin, "contacts": self.contacts, "nstep": self.nstep,
            "time": self.time, "n_broken": self.n_broken, "n_bonded": self.n_bonded,
        }

    @classmethod
    def from_state_dict(cls, d: dict) -> "MCASystem":
        s = cls.from_state(MaterialTable.from_state_dict(d["materials"]), d["automata"],
                           d["pairs"], Box.from_state_dict(d["box"]), d["skin"], d["contacts"],
                           d["nstep"], d["time"])
        s.n_broken = d["n_broken"]
        s.n_bonded = d["n_bonded"]
        return s


def sorted_state(sysm: MCASystem):
    """(automaton arrays sorted by gid, pair arrays sorted by (gid_i, gid_j)) for comparisons."""
    a, p = sysm.a, sysm.p
    oa = np.argsort(a["gid"], kind="stable")
    op = np.lexsort((p["gid_j"], p["gid_i"]))
    return ({k: v[oa] for k, v in a.items()}, {k: v[op] for k, v in p.items()})

