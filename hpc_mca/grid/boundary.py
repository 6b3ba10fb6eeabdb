"""Boundary conditions of grid parts: which owned nodes a job boundary acts on, and how.

* ``fixed`` / ``velocity``: the listed velocity components are prescribed (set after the
  velocity update, PHYSICS.md §2.9); a component that is not given stays free.
* ``traction``: nominal traction t (Pa) on a segment of the side; each boundary node gets
  t times the part of its tributary reference length [s - h/2, s + h/2] that lies inside the
  segment (a segment spanning two zones around a node gives the 1/4, 1/2, 1/4 split); on
  a periodic side the intervals wrap around, so the whole side carries t times its length.
* sides and parts of sides not listed are free; periodic x needs nothing here.
"""
import numpy as np

_TOL = 1e-6


def _side_nodes(geom, side, bounds):
    """Global (cols, rows, s) of the part's nodes on a domain side, or None."""
    x_lo, x_hi, y_lo, y_hi = bounds
    h = geom.h
    tol = _TOL * h
    top = geom.y0 + geom.ny * h
    right = geom.x0 + geom.nxz * h
    cols_all = np.arange(geom.n_node_cols)
    rows_all = np.arange(geom.ny + 1)
    if side == "bottom" and abs(geom.y0 - y_lo) < tol:
        return cols_all, np.zeros_like(cols_all), geom.node_x(cols_all)
    if side == "top" and abs(top - y_hi) < tol:
        return cols_all, np.full_like(cols_all, geom.ny), geom.node_x(cols_all)
    if geom.periodic:
        return None
    if side == "left" and abs(geom.x0 - x_lo) < tol:
        return np.zeros_like(rows_all), rows_all, geom.node_y(rows_all)
    if side == "right" and abs(right - x_hi) < tol:
        return np.full_like(rows_all, geom.nxz), rows_all, geom.node_y(rows_all)
    return None


def _tributary(s, h, a, b, period=None):
    """Part of each node's reference interval [s - h/2, s + h/2] inside the segment [a, b].

    Non-periodic side: the side's end nodes keep the half inside the side. Periodic side
    (``period`` = its length): the side is closed, every node has a whole interval, and
    the half of the first node that lies beyond the start is the end of the side."""
    lo, hi = s - 0.5 * h, s + 0.5 * h
    if period is None:
        lo, hi = np.maximum(lo, s.min()), np.minimum(hi, s.max())
        return np.clip(np.minimum(hi, b) - np.maximum(lo, a), 0.0, None)
    length = np.zeros_like(s)
    for shift in (-period, 0.0, period):
        length += np.clip(np.minimum(hi + shift, b) - np.maximum(lo + shift, a), 0.0, None)
    return length


class BoundarySet:
    """Prescribed velocities and tractions on the owned nodes of one grid part."""

    def __init__(self, part, boundaries, bounds):
        self.part = part
        self.histories = []          # one per (boundary, component)
        vel_i, vel_j, vel_c, vel_h = [], [], [], []
        tr_i, tr_j, tr_c, tr_h, tr_len = [], [], [], [], []
        geom = part.geom
        h = geom.h
        part.bc_flag[...] = 0
        part.bc_val[...] = 0.0
        part.fext[...] = 0.0
        for b in boundaries:
            found = _side_nodes(geom, b.side, bounds)
            if found is None or b.type == "free":
                continue
            cols, rows, s = found
            if b.type in ("fixed", "velocity"):
                comps = [(0, b.vx), (1, b.vy)] if b.type == "velocity" else [(0, 0.0), (1, 0.0)]
                inside = (s >= b.a - _TOL * h) & (s <= b.b + _TOL * h)
                for comp, hist in comps:
                    if hist is None:
                        continue
                    hid = len(self.histories)
                    self.histories.append(hist)
                    for c, r in zip(cols[inside], rows[inside]):
                        li = part.global_to_local_col(int(c))
                        if li is None:
                            continue
                        vel_i.append(li)
                        vel_j.append(int(r))
                        vel_c.append(comp)
                        vel_h.append(hid)
            elif b.type == "traction":
                length = _tributary(s, h, b.a, b.b, geom.n_node_cols * h
                                    if geom.periodic else None)
                for comp, hist in ((0, b.tx), (1, b.ty)):
                    if hist is None:
                        continue
                    hid = len(self.histories)
                    self.histories.append(hist)
                    for c, r, ln in zip(cols, rows, length):
                        if ln <= 0.0:
                            continue
                        li = part.global_to_local_col(int(c))
                        if li is None:
                            continue
                        tr_i.append(li)
                        tr_j.append(int(r))
                        tr_c.append(comp)
                        tr_h.append(hid)
                        tr_len.append(ln)
        self.vel = (np.array(vel_i, dtype=np.int64), np.array(vel_j, dtype=np.int64),
                    np.array(vel_c, dtype=np.int64), np.array(vel_h, dtype=np.int64))
        self.trac = (np.array(tr_i, dtype=np.int64), np.array(tr_j, dtype=np.int64),
                     np.array(tr_c, dtype=np.int64), np.array(tr_h, dtype=np.int64),
                     np.array(tr_len, dtype=float))
        part.bc_flag[self.vel[0], self.vel[1], self.vel[2]] = 1
        self.has_tractions = len(self.trac[0]) > 0

    def apply(self, t_force, t_velocity):
        """Set external forces at ``t_force`` (t^n) and velocities at ``t_velocity``."""
        if not self.histories:
            return
        part = self.part
        if len(self.vel[0]):
            vals = np.array([hist(t_velocity) if callable(hist) else float(hist)
                             for hist in self.histories])
            part.bc_val[self.vel[0], self.vel[1], self.vel[2]] = vals[self.vel[3]]
        if len(self.trac[0]):
            vals = np.array([hist(t_force) if callable(hist) else float(hist)
                             for hist in self.histories])
            part.fext[...] = 0.0
            np.add.at(part.fext, (self.trac[0], self.trac[1], self.trac[2]),
                      vals[self.trac[3]] * self.trac[4])
