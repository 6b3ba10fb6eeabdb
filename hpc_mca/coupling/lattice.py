"""Automata of an ``mca`` block that touches a grid part: node-centred lattice, half automata.

PHYSICS.md §3.1. The automata of such a block sit on the lines x0 + i d, y0 + j d (like
grid nodes, d = h/N), so a row of them lies on every face of the block. On a face the
automata are *half automata* (a quarter at a corner): they represent only the material on
the block's side, with Omega, m and J scaled by 1/2 (1/4), and a pair that runs along a
face gets half the contact area S. This keeps sum_c w_c n_c n_c = I (1.1) for them, so
their averaged stress and mean-stress term are right, and a free face of the block lies on
the automata centres exactly as a grid's free surface lies on its nodes.

The automata on a face shared with a grid part are the *coupled* automata: their position
and velocity are interpolated from the two interface nodes around them,
R = (1 - xi) x_L + xi x_R, and the MCA force on them goes back to those nodes with the same
weights. Square packing only in this version.
"""
from dataclasses import dataclass

import numpy as np

_TOL = 1e-9


@dataclass
class CoupledFace:
    """One face of an mca block shared with a grid part.

    axis : "x" for a horizontal face (nodes along x), "y" for a vertical one.
    part : grid part index; line : the face's coordinate (y for horizontal), m;
    node_line : index of the grid node row (horizontal) or column (vertical) on the face;
    lo, hi : extent of the face along it, m.
    """
    axis: str
    part: int
    line: float
    node_line: int
    lo: float
    hi: float


def find_coupled_faces(block, geoms):
    """Faces of ``block`` shared with the grid parts ``geoms`` (list of CoupledFace)."""
    faces = []
    for g in geoms:
        gx1 = g.x0 + g.nxz * g.h
        gy1 = g.y0 + g.ny * g.h
        tol = _TOL * max(g.h, block.cell)
        xlo, xhi = max(block.x0, g.x0), min(block.x1, gx1)
        ylo, yhi = max(block.y0, g.y0), min(block.y1, gy1)
        for line, is_face in ((block.y0, abs(block.y0 - gy1) < tol),
                              (block.y1, abs(block.y1 - g.y0) < tol)):
            if is_face and xhi - xlo > tol:
                row = int(round((line - g.y0) / g.h))
                faces.append(CoupledFace("x", g.index, line, row, xlo, xhi))
        for line, is_face in ((block.x0, abs(block.x0 - gx1) < tol),
                              (block.x1, abs(block.x1 - g.x0) < tol)):
            if is_face and yhi - ylo > tol:
                col = int(round((line - g.x0) / g.h))
                faces.append(CoupledFace("y", g.index, line, col, ylo, yhi))
    return faces


def node_centred_packing(block, material, periodic_x, inertia):
    """Square lattice on x0 + i d, y0 + j d covering the block's closed rectangle."""
    from hpc_mca.mca.packing import make_packing

    d = block.cell
    nx = int(round((block.x1 - block.x0) / d)) + (0 if periodic_x else 1)
    ny = int(round((block.y1 - block.y0) / d)) + 1
    return make_packing("square", nx, ny, d, origin=(block.x0 - 0.5 * d, block.y0 - 0.5 * d),
                        material=material, periodic=(periodic_x, False), inertia=inertia)


def scale_half_automata(a, p, blocks_info, periodic_x):
    """Scale Omega, m, J of automata on block faces and S, w of pairs along a face.

    a, p : automaton / pair arrays of the global system (in place).
    blocks_info : list of (gid slice, block) of the node-centred blocks.
    """
    on_x = np.zeros(len(a["gid"]), dtype=bool)       # on a vertical face (x = const)
    on_y = np.zeros(len(a["gid"]), dtype=bool)       # on a horizontal face (y = const)
    line_x = np.full(len(a["gid"]), np.nan)
    line_y = np.full(len(a["gid"]), np.nan)
    for sl, b in blocks_info:
        tol = _TOL * b.cell
        x, y = a["x"][sl], a["y"][sl]
        for edge in (b.y0, b.y1):
            m = np.abs(y - edge) < tol
            on_y[sl] |= m
            line_y[sl] = np.where(m, edge, line_y[sl])
        if not periodic_x:
            for edge in (b.x0, b.x1):
                m = np.abs(x - edge) < tol
                on_x[sl] |= m
                line_x[sl] = np.where(m, edge, line_x[sl])
    frac = np.where(on_x, 0.5, 1.0) * np.where(on_y, 0.5, 1.0)
    for k in ("vol", "mass", "inertia"):
        a[k][:] = a[k] * frac
    i, j = p["i"], p["j"]
    same_y = on_y[i] & on_y[j] & (line_y[i] == line_y[j])
    same_x = on_x[i] & on_x[j] & (line_x[i] == line_x[j])
    along = same_y | same_x
    p["S"][:] = np.where(along, 0.5 * p["S"], p["S"])
    p["w_ij"][:] = p["q0_ij"] * p["S"] / a["vol"][i]
    p["w_ji"][:] = p["q0_ji"] * p["S"] / a["vol"][j]
    return frac


def coupling_table(a, faces_by_slice, geoms):
    """Coupled automata: gid -> (part, L col, L row, R col, R row, xi) and flags set.

    faces_by_slice : list of (gid slice, [CoupledFace]) per node-centred block.
    Sets a["coupled"] = 1 for them. Returns a dict of int/float arrays (one row each,
    sorted by gid): gid, part, lc, lr, rc, rr (R's column unwrapped), xi.
    """
    rows = {k: [] for k in ("gid", "part", "lc", "lr", "rc", "rr", "xi")}
    for sl, faces in faces_by_slice:
        x, y, gids = a["x"][sl], a["y"][sl], a["gid"][sl]
        for f in faces:
            g = geoms[f.part]
            tol = _TOL * g.h
            if f.axis == "x":
                on = (np.abs(y - f.line) < tol) & (x >= f.lo - tol) & (x <= f.hi + tol)
                s = (x[on] - g.x0) / g.h
            else:
                on = (np.abs(x - f.line) < tol) & (y >= f.lo - tol) & (y <= f.hi + tol)
                s = (y[on] - g.y0) / g.h
            left = np.floor(s + 1e-9).astype(np.int64)
            xi = s - left
            xi = np.where(np.abs(xi) < 1e-9, 0.0, xi)
            nxt = np.where(xi > 0, left + 1, left)     # an automaton on a node needs no R
            if f.axis == "x":
                lc, lr, rc, rr = left, np.full_like(left, f.node_line), nxt, \
                    np.full_like(left, f.node_line)
            else:
                lc, lr, rc, rr = np.full_like(left, f.node_line), left, \
                    np.full_like(left, f.node_line), nxt
            rows["gid"].append(gids[on])
            rows["part"].append(np.full(on.sum(), f.part, dtype=np.int64))
            for k, v in (("lc", lc), ("lr", lr), ("rc", rc), ("rr", rr), ("xi", xi)):
                rows[k].append(v)
            a["coupled"][np.asarray(sl.start + np.flatnonzero(on))] = 1
    out = {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in rows.items()}
    for k in ("gid", "part", "lc", "lr", "rc", "rr"):
        out[k] = out[k].astype(np.int64)
    order = np.argsort(out["gid"], kind="stable")
    out = {k: v[order] for k, v in out.items()}
    # an automaton on two faces (a corner shared by two grid faces) is driven by the first
    _, first = np.unique(out["gid"], return_index=True)
    return {k: v[first] for k, v in out.items()}
