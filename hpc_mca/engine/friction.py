"""Diagnostics of the friction contact-spot scene: friction force and coefficient, and the
thickness of the quasi-fluid layer (QFL).

* The friction and normal forces are the forces that the body below the contact surface
  exerts on the body above it, summed over the pairs (linked or in contact) whose members
  started on opposite sides of the surface: F_t = -sum F_x (it resists the sliding),
  F_n = sum F_y (it carries the normal load); mu = F_t / F_n. Measured at the contact
  itself, so the same measure serves a hybrid and an all-automata scene.
* The QFL is the set of automata bonded to neither body: the connected components of the
  linked-pair graph that contain no anchor automaton (the contact block's outer rows: the
  automata coupled to the grid bodies in a hybrid scene, those carrying the fixed support
  and the driven load in an all-automata scene).
  Its thickness is their area over the width of the domain. Evaluated every
  ``qfl_every`` samples (default 50; it gathers the linked pairs on rank 0).
* The links broken and welded since the start of the run (all automata, each link event
  counted once over the ranks: mca.distributed) go with every sample.
"""
import numpy as np
from numba import njit


@njit(cache=True)
def contact_force_kernel(side, gid, pi, pj, state, n_owned, sig_ij, sig_ji, tau_ij, tau_ji,
                         nx, ny, S):
    """Per owned active pair (i < n_owned, state >= 0) whose members started on opposite
    sides of the contact surface, the force on the upper member: (key, F_x, F_y) arrays, N/m,
    key = min gid * n + max gid (n = len(side)) so that the terms can be summed in one global
    order. side : by gid, 1 above, 0 below, -1 outside the contact block; pi, pj : local
    indices."""
    n_total = side.shape[0]
    m = 0
    key = np.empty(pi.shape[0], dtype=np.int64)
    fx = np.empty(pi.shape[0])
    fy = np.empty(pi.shape[0])
    for k in range(pi.shape[0]):
        i = pi[k]
        if i >= n_owned or state[k] < 0:
            continue
        gi = gid[i]
        gj = gid[pj[k]]
        si = side[gi]
        sj = side[gj]
        if si < 0 or sj < 0 or si == sj:
            continue
        sh = 0.5 * (sig_ij[k] + sig_ji[k])
        th = 0.5 * (tau_ij[k] + tau_ji[k])
        sign = 1.0 if si == 1 else -1.0          # +F on i if i is the upper one
        key[m] = min(gi, gj) * n_total + max(gi, gj)
        fx[m] = sign * S[k] * (sh * nx[k] - th * ny[k])
        fy[m] = sign * S[k] * (sh * ny[k] + th * nx[k])
        m += 1
    return key[:m], fx[:m], fy[:m]


class FrictionMonitor:
    """Friction diagnostics of one contact block (collective calls)."""

    def __init__(self, sim, side, width, anchor, qfl_every=50):
        """side : (n_automata,) int8 by gid: 1 above the contact surface at start, 0 below,
        -1 not in the contact block; width : domain width, m; anchor : (n_automata,) bool
        by gid, automata that belong to a body by construction (outer rows)."""
        self.sim = sim
        self.side = side
        self.anchor = anchor
        self.width = width
        self.qfl_every = qfl_every
        self._pending = []          # pair terms of the samples since the last flush

    def sample(self):
        """(NaN, NaN, NaN, QFL thickness or NaN) — collective. The friction force, normal
        force and coefficient of the sample are filled in by :meth:`flush` (the recorder's
        ``extra_source``): the pair terms of every sample wait here until then, so that they
        can be summed in one global (gid, gid) order, the same on any number of ranks, with
        one gather per flush instead of a collective per sample."""
        mca = self.sim.mca
        self._pending.append(self.contact_terms() + (mca.links_broken, mca.links_welded))
        qfl = np.nan
        # the sample's index from the step counter (samples at every sensor_interval-th
        # step), so that a restarted run evaluates the layer at the same samples
        n = self.sim.step // self.sim.job.output.sensor_interval - 1
        if n % self.qfl_every == 0:
            qfl = self.qfl_thickness()
        return np.array([np.nan, np.nan, np.nan, np.nan, np.nan, qfl])

    def contact_terms(self):
        """This rank's pair terms of the force of the lower body on the upper one across the
        contact: (keys, F_x terms, F_y terms), N/m (see :func:`contact_force_kernel`)."""
        mca = self.sim.mca
        a, p = mca.sys.a, mca.sys.p
        return contact_force_kernel(self.side, a["gid"], p["i"], p["j"], p["state"],
                                    mca.n_owned, p["sig_ij"], p["sig_ji"], p["tau_ij"],
                                    p["tau_ji"], p["nx"], p["ny"], p["S"])

    def flush(self, m):
        """The pending samples' (friction force, normal force, coefficient, links broken, links
        welded), (m, 5) on rank 0, None elsewhere (collective). Per sample the terms of all
        ranks are summed in (gid, gid) order: a reduction over ranks would differ in the last
        bits (and F_x, a sum of terms of both signs, in the 8th digit); the link counts are
        each rank's share (engine.simulation.link_counts)."""
        if len(self._pending) != m:
            raise RuntimeError(f"friction monitor holds {len(self._pending)} samples, the "
                               f"recorder {m}")
        parts = self.sim.world.gather(self._pending, root=0)
        self._pending = []
        if self.sim.world.rank != 0:
            return None
        out = np.empty((m, 5))
        for k in range(m):
            key = np.concatenate([pr[k][0] for pr in parts])
            order = np.argsort(key, kind="stable")
            fx = float(np.sum(np.concatenate([pr[k][1] for pr in parts])[order]))
            fy = float(np.sum(np.concatenate([pr[k][2] for pr in parts])[order]))
            ft, fn = -fx, fy
            out[k] = (ft, fn, ft / fn if fn > 0 else np.nan,
                      sum(pr[k][3] for pr in parts), sum(pr[k][4] for pr in parts))
        return out

    def qfl_thickness(self):
        """Area of the automata bonded to neither body / width, m (rank 0; NaN elsewhere)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        mca = self.sim.mca
        a, p = mca.owned_state()
        linked = p["state"] == 1
        mine = (a["gid"], a["vol"], p["gid_i"][linked], p["gid_j"][linked])
        parts = self.sim.world.gather(mine, root=0)
        if self.sim.world.rank != 0:
            return np.nan
        gid = np.concatenate([q[0] for q in parts])
        vol = np.concatenate([q[1] for q in parts])
        gi = np.concatenate([q[2] for q in parts])
        gj = np.concatenate([q[3] for q in parts])
        n = int(gid.max()) + 1 if gid.size else 0
        graph = coo_matrix((np.ones(len(gi)), (gi, gj)), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        body = np.zeros(label.max() + 1 if n else 0, dtype=bool)
        body[label[gid[self.anchor[gid]]]] = True
        free = ~body[label[gid]]
        return float(vol[free].sum() / self.width)
