"""Boundary conditions of the automata: the job's sides acting on the outer automata.

The automata on a domain side are its outermost row: those whose centre is no more than a
quarter of their size farther from the side than the closest automaton (a square packing
puts that row at d/2 from the side; a hex packing whose height is not a whole number of
rows leaves a thin gap, and the outermost row still carries the condition).
* ``traction`` t (Pa): external force t x (tributary length along the side, clipped to the
  segment) on the automaton, updated every step from the history;
* ``fixed`` / ``velocity``: the given velocity components are prescribed: after the
  leapfrog update the velocity is set and the position moved with it.
Tables are built once from the global system (by gid) and mapped to local indices after
every redistribution.
"""
import numpy as np

_TOL = 1e-6


def _tributary(s, on, owner, extents):
    """Segment [lo, hi] along the side that each automaton on it represents, m.

    Between neighbours of the same block the midpoint; at a block's ends the block's own
    extent (a half automaton sitting on a block face represents only the half inside).
    owner : (n,) block index per automaton; extents : per block (lo, hi) along the side.
    """
    lo = np.zeros_like(s)
    hi = np.zeros_like(s)
    for blk, (b_lo, b_hi) in enumerate(extents):
        idx = np.flatnonzero(on & (owner == blk))
        if len(idx) == 0:
            continue
        order = idx[np.argsort(s[idx], kind="stable")]
        ss = s[order]
        mid = 0.5 * (ss[1:] + ss[:-1])
        lo[order] = np.concatenate([[b_lo], mid])
        hi[order] = np.concatenate([mid, [b_hi]])
    return lo, hi


def _block_of(job, a):
    """(n,) index into the job's mca blocks of the block holding each automaton centre."""
    blocks = [b for b in job.blocks if b.kind == "mca"]
    owner = np.full(len(a["x"]), -1, dtype=np.int64)
    for k, b in enumerate(blocks):
        tol = 1e-9 * b.cell
        inside = (a["x"] >= b.x0 - tol) & (a["x"] <= b.x1 + tol) & \
            (a["y"] >= b.y0 - tol) & (a["y"] <= b.y1 + tol) & (owner < 0)
        owner[inside] = k
    return owner, blocks


def boundary_table(job, a):
    """(velocity entries, traction entries) by gid for the job's boundaries.

    a : automaton arrays of the global system. An automaton on a side represents the part
    of the side between the midpoints to its neighbours of the same block along it (the
    block's ends for the outermost ones). Tractions act on coupled automata too: their
    external force is part of the force they return to the interface nodes, whose own
    tributary stops at the grid part's edge. Prescribed velocities skip coupled automata
    (their grid nodes carry the condition). Returns lists of (gid array, component,
    history) and (gid array, component, history, length array).
    """
    x_lo, x_hi, y_lo, y_hi = job.bounds
    vel, trac = [], []
    owner, blocks = _block_of(job, a)
    coupled = a["coupled"] != 0
    for b in job.boundaries:
        if b.type == "free":
            continue
        if b.side in ("bottom", "top"):
            dist = np.abs(a["y"] - (y_lo if b.side == "bottom" else y_hi))
            s = a["x"]
            extents = [(blk.x0, blk.x1) for blk in blocks]
        else:
            dist = np.abs(a["x"] - (x_lo if b.side == "left" else x_hi))
            s = a["y"]
            extents = [(blk.y0, blk.y1) for blk in blocks]
        # only automata next to the side (a hex row is at most 1.37 d from it)
        near = dist <= 1.5 * a["d"]
        on = near & (dist <= dist[near].min() + 0.25 * a["d"]) if near.any() else near
        if b.type in ("fixed", "velocity"):
            inside = on & ~coupled & (s >= b.a - _TOL * a["d"]) & (s <= b.b + _TOL * a["d"])
            comps = [(0, b.vx), (1, b.vy)] if b.type == "velocity" else [(0, 0.0), (1, 0.0)]
            for comp, hist in comps:
                if hist is not None:
                    vel.append((a["gid"][inside], comp, hist))
        else:
            t_lo, t_hi = _tributary(s, on, owner, extents)
            lo = np.maximum(t_lo, b.a)
            hi = np.minimum(t_hi, b.b)
            length = np.where(on, np.clip(hi - lo, 0.0, None), 0.0)
            sel = length > 0
            for comp, hist in ((0, b.tx), (1, b.ty)):
                if hist is not None:
                    trac.append((a["gid"][sel], comp, hist, length[sel]))
    return vel, trac


def _value(hist, t):
    return hist(t) if callable(hist) else float(hist)


class MCABoundaries:
    """The boundary table mapped to this rank's owned automata."""

    def __init__(self, vel, trac):
        self.vel_table = vel
        self.trac_table = trac
        self.vel = []
        self.trac = []
        self.prescribed = np.zeros((0, 2), dtype=np.int8)

    def map_local(self, gids_owned):
        """Local indices (owned automata are 0..n-1 in ``gids_owned`` order)."""
        pos = {int(g): k for k, g in enumerate(gids_owned.tolist())}

        def local(gids):
            idx = [pos.get(int(g), -1) for g in gids.tolist()]
            keep = np.array([i >= 0 for i in idx], dtype=bool)
            return np.array([i for i in idx if i >= 0], dtype=np.int64), keep

        self.vel = []
        # (n, 2) int8: 1 where a velocity component of an owned automaton is prescribed
        self.prescribed = np.zeros((len(gids_owned), 2), dtype=np.int8)
        for gids, comp, hist in self.vel_table:
            idx, _ = local(gids)
            self.vel.append((idx, comp, hist))
            self.prescribed[idx, comp] = 1
        self.trac = []
        for gids, comp, hist, length in self.trac_table:
            idx, keep = local(gids)
            self.trac.append((idx, comp, hist, length[keep]))

    def apply_forces(self, a, t):
        """External forces at t^n (before the step); remembers v^{n-1/2} for the work."""
        self._v_old = [(a["vx"][idx].copy(), a["vy"][idx].copy()) for idx, *_ in self.vel]
        if not self.trac:
            return
        a["fx_ext"][:] = 0.0
        a["fy_ext"][:] = 0.0
        self._trac_v = []
        for idx, comp, hist, length in self.trac:
            key = "fx_ext" if comp == 0 else "fy_ext"
            force = _value(hist, t) * length
            a[key][idx] += force
            # the work on coupled automata is counted by their grid nodes
            free = (a["coupled"][idx] == 0).astype(float)
            self._trac_v.append((a["vx" if comp == 0 else "vy"][idx].copy(), force * free))

    def apply_velocities(self, a, t_half, dt):
        """Prescribed velocities at t^{n+1/2} (after the leapfrog update).

        Returns the work of the tractions and of the boundary reactions over the step,
        J/m (same bookkeeping as the grid nodes)."""
        work = 0.0
        if self.trac:
            for (idx, comp, _, _), (v_old, force) in zip(self.trac, self._trac_v):
                v_new = a["vx" if comp == 0 else "vy"][idx]
                work += float(np.sum(force * 0.5 * (v_old + v_new))) * dt
        for (idx, comp, hist), (vx_old, vy_old) in zip(self.vel, self._v_old):
            if len(idx) == 0:
                continue
            v = _value(hist, t_half)
            kv, kx = ("vx", "x") if comp == 0 else ("vy", "y")
            v_old = vx_old if comp == 0 else vy_old
            work += float(np.sum(a["mass"][idx] * (v - a[kv][idx]) * 0.5 * (v_old + v)))
            a[kx][idx] += dt * (v - a[kv][idx])
            a[kv][idx] = v
        return work
