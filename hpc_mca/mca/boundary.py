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


class MCABoundaries:
    """The boundary table mapped to this rank's owned automata, as the MBC kernel bundle
    (engine.stages: mca_boundary_forces / mca_boundary_velocities).

    vel, trac : the global tables of :func:`boundary_table` (by gid); histories : the run's
    HistoryTable (each history is registered there once)."""

    def __init__(self, vel, trac, histories):
        self.vel_table = [(np.asarray(g, dtype=np.int64), comp, histories.register(h))
                          for g, comp, h in vel]
        self.trac_table = [(np.asarray(g, dtype=np.int64), comp, histories.register(h),
                            np.asarray(length, dtype=np.float64))
                           for g, comp, h, length in trac]
        self.map_local(np.zeros(0, dtype=np.int64))

    def map_local(self, gids_owned):
        """Local indices (owned automata are 0..n-1 in ``gids_owned`` order)."""
        gids_owned = np.asarray(gids_owned, dtype=np.int64)
        order = np.argsort(gids_owned, kind="stable")
        sg = gids_owned[order]

        def local(gids):
            pos = np.minimum(np.searchsorted(sg, gids), max(len(sg) - 1, 0))
            keep = (sg[pos] == gids) if len(sg) else np.zeros(len(gids), dtype=bool)
            return order[pos[keep]].astype(np.int64), keep

        v_idx, v_comp, v_hist = [], [], []
        for gids, comp, hid in self.vel_table:
            idx, _ = local(gids)
            v_idx.append(idx)
            v_comp.append(np.full(len(idx), comp, dtype=np.int64))
            v_hist.append(np.full(len(idx), hid, dtype=np.int64))
        t_idx, t_comp, t_hist, t_len = [], [], [], []
        for gids, comp, hid, length in self.trac_table:
            idx, keep = local(gids)
            t_idx.append(idx)
            t_comp.append(np.full(len(idx), comp, dtype=np.int64))
            t_hist.append(np.full(len(idx), hid, dtype=np.int64))
            t_len.append(length[keep])

        def cat(chunks, dtype):
            return np.concatenate(chunks).astype(dtype) if chunks else np.zeros(0, dtype)

        vel_idx, vel_comp = cat(v_idx, np.int64), cat(v_comp, np.int64)
        # (n, 2) int8: 1 where a velocity component of an owned automaton is prescribed
        self.prescribed = np.zeros((len(gids_owned), 2), dtype=np.int8)
        self.prescribed[vel_idx, vel_comp] = 1
        trac_idx = cat(t_idx, np.int64)
        self.bundle = (vel_idx, vel_comp, cat(v_hist, np.int64), trac_idx,
                       cat(t_comp, np.int64), cat(t_hist, np.int64), cat(t_len, np.float64),
                       self.prescribed, np.zeros(len(vel_idx)), np.zeros(len(trac_idx)),
                       np.zeros(len(trac_idx)))
