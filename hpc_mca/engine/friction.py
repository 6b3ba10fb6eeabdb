"""Diagnostics of the friction contact-spot scene: friction force and coefficient, and the
thickness of the quasi-fluid layer (QFL).

* The friction and normal forces are the forces of the contact layer (the automata) on the
  upper grid body, summed over its interface nodes: F_t = -sum F_x (the layer resists the
  sliding), F_n = sum F_y (it pushes the body up under the normal load); mu = F_t / F_n.
* The QFL is the set of automata bonded to neither body: the connected components of the
  linked-pair graph that contain no coupled automaton (those belong to the grid bodies).
  Its thickness is their area over the width of the domain. Evaluated every
  ``qfl_every`` samples (it gathers the linked pairs on rank 0).
"""
import numpy as np


class FrictionMonitor:
    """Friction diagnostics of one contact block (collective calls)."""

    def __init__(self, sim, upper_part, width, qfl_every=10):
        self.sim = sim
        self.upper = upper_part
        self.width = width
        self.qfl_every = qfl_every
        self.n = 0

    def sample(self):
        """(friction force, normal force, coefficient, QFL thickness or NaN) — collective."""
        sim = self.sim
        fx = fy = 0.0
        nodes = sim.coupling.interface_nodes(sim.grid, sim.mca, self.upper)
        if nodes is not None:
            li, row = nodes
            f = sim.grid.parts[self.upper].fcpl[li, row]
            fx, fy = float(f[:, 0].sum()), float(f[:, 1].sum())
        fx, fy = sim.world.sum_array([fx, fy])
        ft, fn = -fx, fy
        mu = ft / fn if fn > 0 else np.nan
        qfl = np.nan
        if self.n % self.qfl_every == 0:
            qfl = self.qfl_thickness()
        self.n += 1
        return np.array([ft, fn, mu, qfl])

    def qfl_thickness(self):
        """Area of the automata bonded to neither body / width, m (rank 0; NaN elsewhere)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        mca = self.sim.mca
        a, p = mca.owned_state()
        linked = p["state"] == 1
        mine = (a["gid"], a["coupled"], a["vol"], p["gid_i"][linked], p["gid_j"][linked])
        parts = self.sim.world.gather(mine, root=0)
        if self.sim.world.rank != 0:
            return np.nan
        gid = np.concatenate([q[0] for q in parts])
        coupled = np.concatenate([q[1] for q in parts])
        vol = np.concatenate([q[2] for q in parts])
        gi = np.concatenate([q[3] for q in parts])
        gj = np.concatenate([q[4] for q in parts])
        n = int(gid.max()) + 1 if gid.size else 0
        graph = coo_matrix((np.ones(len(gi)), (gi, gj)), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        body = np.zeros(label.max() + 1 if n else 0, dtype=bool)
        body[label[gid[coupled == 1]]] = True
        free = ~body[label[gid]]
        return float(vol[free].sum() / self.width)
