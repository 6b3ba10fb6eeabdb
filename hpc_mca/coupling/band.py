"""Damping band next to a grid interface (job ``[mca] interface_damping``, ``interface_band``).

A grid with cells h = N d (N > 1) carries waves down to about 2h; the coupled automata on
the interface follow the linear interpolation between its nodes, so motion of the
automata on shorter scales meets a kinematically constrained row and is reflected back
into the automata instead of leaving through the grid. Whether that matters depends on the
scene; on the contact spot of tools/friction_compare.py (h = 3d, 15 nm of automata) the
band did not change the friction coefficient beyond the scatter between realisations
(README).

The band takes that motion out: a free automaton at distance s < T from a coupled face
relaxes towards the velocity of its *foot*, the coupled automaton at the foot of its
normal to the face (same column for a horizontal face, same row for a vertical one), at
alpha(s) = rate (1 - s/T)^2, implicitly: v <- (v + alpha dt v_foot) / (1 + alpha dt), once
per step after the leapfrog update (like engine.absorbers). The foot moves with the grid,
so motion the grid carries (wavelengths >> T) is barely touched, while sub-grid motion
(relative to the interpolated interface) is damped. Positions move with the relaxed
velocity and the band's work enters the energy balance.

The table is built once from the job's global system (by gid, from the initial lattice),
so it is the same on every rank and after a restart; each automaton's update depends on
its own and its foot's state only, so results do not depend on the decomposition.
"""
import numpy as np

from hpc_mca.jit import njit
from hpc_mca.mca.damping import set_relaxed_velocity


def band_table(a, thickness, rate):
    """Free automata within ``thickness`` (m) of a coupled automaton along a lattice line.

    a : automaton arrays of the global system (x, y, d, gid, coupled). The foot of a free
    automaton is the nearest coupled automaton straight below/above it (same x) or beside
    it (same y) within ``thickness``. Returns dict of arrays sorted by gid: gid, foot (gid),
    alpha (1/s) = rate (1 - s/thickness)^2, s the distance to the foot.
    """
    x, y, d, gid = a["x"], a["y"], a["d"], a["gid"]
    coupled = np.flatnonzero(a["coupled"] != 0)
    free = np.flatnonzero(a["coupled"] == 0)
    tol = 1e-6 * float(d.min()) if len(d) else 0.0
    best = np.full(len(free), np.inf)
    foot = np.full(len(free), -1, dtype=np.int64)
    for c in coupled:
        for along, across in ((x, y), (y, x)):      # horizontal face: same x; vertical: same y
            s = np.abs(across[free] - across[c])
            hit = (np.abs(along[free] - along[c]) < tol) & (s > tol) & (s < thickness) & \
                (s < best)
            best[hit] = s[hit]
            foot[hit] = gid[c]
    keep = (foot >= 0) & (best < thickness * (1.0 - 1e-6))   # alpha > 0 only
    r = 1.0 - best[keep] / thickness
    out = {"gid": gid[free][keep].astype(np.int64), "foot": foot[keep],
           "alpha": rate * r * r}
    order = np.argsort(out["gid"], kind="stable")
    return {k: v[order] for k, v in out.items()}


@njit(cache=True)
def damp_band_kernel(idx, foot, alpha, x, y, vx, vy, vx_old, vy_old, mass, prescribed, dt):
    """Relax automata ``idx`` (local indices, after their leapfrog update) towards the
    velocities of their feet ``foot`` (local indices, owned or ghost), rates ``alpha``
    (1/s); move them with the relaxed velocity. Components with ``prescribed`` (n, 2) set
    are kept. vx_old, vy_old : (len(idx),) velocities of ``idx`` before the update.
    Returns the band's work over the step, J/m (impulse x mid-step velocity)."""
    work = 0.0
    for k in range(idx.shape[0]):
        i = idx[k]
        c = foot[k]
        adt = alpha[k] * dt
        vx1 = (vx[i] + adt * vx[c]) / (1.0 + adt)
        vy1 = (vy[i] + adt * vy[c]) / (1.0 + adt)
        work += set_relaxed_velocity(i, vx1, vy1, vx_old[k], vy_old[k], x, y, vx, vy, mass,
                                     prescribed, dt)
    return work


def empty_bundle():
    """The BAND bundle of a run without a band."""
    z = np.zeros(0, np.int64)
    return (z, z, np.zeros(0), np.zeros((0, 2)))


class InterfaceBand:
    """The band table mapped to one rank's local automata (owned ones are damped, their
    feet may be ghosts). ``mca`` is a DistributedMCA; the map is rebuilt whenever its
    local arrays change (``mca.version``)."""

    def __init__(self, table):
        self.t = table
        self._version = None

    def __len__(self):
        return len(self.t["gid"])

    def bundle(self, mca):
        """BAND = (idx, foot, alpha, v_old): the owned damped automata (local indices),
        their feet (local indices, owned or ghost), rates alpha (1/s), and a (n, 2) scratch
        for their velocities before the update."""
        if self._version == mca.version:
            return self._bundle
        a = mca.sys.a
        n = mca.n_owned
        gids = a["gid"].tolist()
        where = dict(zip(gids, range(len(gids))))
        owned = np.array([where.get(int(g), n) < n for g in self.t["gid"].tolist()],
                         dtype=bool)
        idx = np.array([where[int(g)] for g in self.t["gid"][owned].tolist()],
                       dtype=np.int64)
        feet = self.t["foot"][owned]
        foot = np.array([where.get(int(f), -1) for f in feet.tolist()], dtype=np.int64)
        lost = foot < 0
        if lost.any():
            # reported through the MCA error flag (collective stop after this step); the
            # automaton relaxes towards itself meanwhile, i.e. not at all
            mca.error = (f"mca.interface_band: interface automaton {int(feet[lost][0])}, "
                         f"the foot of a damped automaton, is not held on rank "
                         f"{mca.world.rank}: use a thinner band or fewer ranks")
            foot[lost] = idx[lost]
        self._bundle = (idx, foot, np.ascontiguousarray(self.t["alpha"][owned]),
                        np.zeros((len(idx), 2)))
        self._version = mca.version
        return self._bundle
