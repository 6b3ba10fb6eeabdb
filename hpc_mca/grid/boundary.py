"""Boundary conditions of grid parts: which owned nodes a job boundary acts on, and how.

* ``fixed`` / ``velocity``: the listed velocity components are prescribed (set after the
  velocity update, docs/theory.md#boundary-conditions); a component that is not given stays free.
* ``traction``: nominal traction t (Pa) on a segment of the side; each boundary node gets
  t times the part of its tributary reference length [s - h/2, s + h/2] that lies inside the
  segment (a segment spanning two zones around a node gives the 1/4, 1/2, 1/4 split); on
  a periodic side the intervals wrap around, so the whole side carries t times its length.
* sides and parts of sides not listed are free; periodic x needs nothing here.

:func:`boundary_tables` turns the job's boundaries into the kernel tables of one rank
(engine.stages.grid_nodes applies them every step); nothing here runs per step.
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


def _local_cols(part, cols):
    """Local index of each global column owned by ``part`` (-1 where not owned)."""
    g = part.geom
    off = np.mod(cols - part.start, g.n_node_cols) if g.periodic else cols - part.start
    return np.where((off >= 0) & (off < part.n_owned), off + 1, -1)


def boundary_tables(parts, boundaries, bounds, histories):
    """Kernel tables of the job's boundaries on this rank's owned nodes.

    parts : the rank's GridPart views; boundaries : the job's; bounds : (x0, x1, y0, y1) m;
    histories : the run's HistoryTable (each boundary component's history registered).
    Sets each part's bc_flag (1 on prescribed components) and clears fext, bc_val.

    Returns the GBC bundle (engine.stages): vel_tab (nv, 4) and trac_tab (nt, 4) int64 rows
    (part, local column, row, component) sorted by part, in the order of the job's
    boundaries within a part; vel_hist, trac_hist (int64 history ids); trac_len (nt,) m;
    part_rows (2, n_parts + 1) int64 first rows per part; has_trac (n_parts,) int64.
    """
    vel, vel_h, trac, trac_h, trac_len = [], [], [], [], []
    n_parts = len(parts)
    part_rows = np.zeros((2, n_parts + 1), dtype=np.int64)
    has_trac = np.zeros(n_parts, dtype=np.int64)
    for p, part in enumerate(parts):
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
            li = _local_cols(part, cols)
            if b.type in ("fixed", "velocity"):
                comps = [(0, b.vx), (1, b.vy)] if b.type == "velocity" else [(0, 0.0), (1, 0.0)]
                inside = (s >= b.a - _TOL * h) & (s <= b.b + _TOL * h) & (li >= 0)
                for comp, hist in comps:
                    if hist is None:
                        continue
                    hid = histories.register(hist)
                    m = int(inside.sum())
                    vel.append(np.stack([np.full(m, p), li[inside], rows[inside],
                                         np.full(m, comp)], axis=1))
                    vel_h.append(np.full(m, hid))
            elif b.type == "traction":
                length = _tributary(s, h, b.a, b.b, geom.n_node_cols * h
                                    if geom.periodic else None)
                keep = (length > 0.0) & (li >= 0)
                for comp, hist in ((0, b.tx), (1, b.ty)):
                    if hist is None:
                        continue
                    hid = histories.register(hist)
                    m = int(keep.sum())
                    trac.append(np.stack([np.full(m, p), li[keep], rows[keep],
                                          np.full(m, comp)], axis=1))
                    trac_h.append(np.full(m, hid))
                    trac_len.append(length[keep])
                    has_trac[p] |= int(m > 0)
        part_rows[0, p + 1] = sum(len(v) for v in vel)
        part_rows[1, p + 1] = sum(len(v) for v in trac)

    def cat(chunks, shape, dtype):
        return (np.concatenate(chunks).astype(dtype) if chunks
                else np.zeros(shape, dtype=dtype))

    vel_tab = cat(vel, (0, 4), np.int64).reshape(-1, 4)
    trac_tab = cat(trac, (0, 4), np.int64).reshape(-1, 4)
    for part in parts:
        sel = vel_tab[:, 0] == part.index
        part.bc_flag[vel_tab[sel, 3], vel_tab[sel, 1], vel_tab[sel, 2]] = 1
    return (vel_tab, cat(vel_h, (0,), np.int64), trac_tab, cat(trac_h, (0,), np.int64),
            cat(trac_len, (0,), np.float64), part_rows, has_trac)
