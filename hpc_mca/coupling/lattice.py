"""Automata of an ``mca`` block that touches a grid part: node-centred lattice, half automata.

docs/theory.md#interface-nodes-and-half-automata. The automata of such a block are laid from the faces it shares with the
grid, so that a row of them lies on every coupled face with spacing d = h/N along it, every
N-th automaton on a grid node:

* ``square``: centres on x0 + i d, y0 + j d (i, j >= 0), a row on every face of the block;
* ``hex_x`` (close-packed rows along x, sqrt(3)/2 d apart): row j on y_a + sigma j sqrt(3)/2 d
  from the *anchor* face y_a (the coupled horizontal face; sigma = +1 from the bottom face,
  -1 from the top face), x = x0 + (i + (j mod 2)/2) d along the row;
* ``hex_y``: the transpose (column i on x_a + sigma i sqrt(3)/2 d from the coupled vertical
  face, y = y0 + (j + (i mod 2)/2) d along the column).

On a face the automata are *half automata* (a quarter at a corner): they represent only the
material on the block's side, with Omega, m and J scaled by 1/2 (1/4), and a pair that runs
along a face gets half the contact area S. This keeps sum_c w_c n_c n_c = I (1.1) for them
(square: 1/2 2 diag(1, 0) + 1 diag(0, 1); hex row: 2 x 1/3 diag(1, 0)
+ 2 x 2/3 diag(1/4, 3/4)),
so their averaged stress and mean-stress term are right, and a free face of the block lies
on the automata centres exactly as a grid's free surface lies on its nodes. A face that no
row reaches (a hex block's far side, the zig-zag ends of shifted rows) is a free surface
through the cell edges, as in an uncoupled block.

The automata on a face shared with a grid part are the *coupled* automata: their position
and velocity are interpolated from the two interface nodes around them,
R = (1 - xi) x_L + xi x_R, and the MCA force on them goes back to those nodes with the same
weights; xi = (i mod N)/N along a coupled row, so the weights of the N automata of a node
interval sum to N/2 on each node and a uniform traction gives every interface node the same
force. The interface node gets M = 1/4 sum m_zone + sum w m_c = rho h (h/2 + d/2) (square) or
rho h (h/2 + sqrt(3) d/4) (hex row), half of each side's cell.

Which interfaces admit which lattice (:func:`check_coupled_faces`): square on any faces;
hex_x only on horizontal faces and on one of them, hex_y only on one vertical face, any whole
N = h/d for all. A hex lattice can follow a grid only along its close-packed direction: at a
face across the rows the automata lie sqrt(3)/2 d apart, incommensurate with the node spacing
h = N d, so a uniform traction reaches the interface nodes unevenly through the interpolation
weights (by up to 30 / 6 / 3.5 % for N = 1 / 2 / 3, tests/test_hex_coupling.py) and the
joint fails the patch test; and two
parallel coupled faces would need a block height of a whole number of row spacings, which
no whole number of grid cells is.

The index rules (position of automaton (i, j), its neighbours, whether it is a half
automaton, its interface weights) are the functions :func:`lattice_position`,
:func:`lattice_neighbours`, :func:`half_factor` and :func:`interface_weight`, so that they can
be evaluated per automaton without building the whole block.
"""
import math
from dataclasses import dataclass

import numpy as np

_TOL = 1e-9
SQ3 = math.sqrt(3.0)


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


# --------------------------------------------------------------------------------------------
# which coupled faces a packing admits
# --------------------------------------------------------------------------------------------
# the face orientation a hex packing can follow: its close-packed direction
_ROW_AXIS = {"hex_x": "x", "hex_y": "y"}


def check_coupled_faces(block, faces):
    """Raise ValueError (one line, naming the key) unless ``block.packing`` can be coupled on
    ``faces``: square anywhere; hex_x on one horizontal face, hex_y on one vertical face."""
    kind = block.packing
    if kind == "square" or not faces:
        return
    along = _ROW_AXIS[kind]
    other = "hex_y" if kind == "hex_x" else "hex_x"
    wrong = [f for f in faces if f.axis != along]
    if wrong:
        f = wrong[0]
        side = "vertical face x" if f.axis == "y" else "horizontal face y"
        follow = "horizontal" if kind == "hex_x" else "vertical"
        raise ValueError(
            f"packing = '{kind}' cannot be coupled on its {side} = {f.line:.6g} m: across its "
            f"close-packed {'rows' if kind == 'hex_x' else 'columns'} the automata lie "
            f"sqrt(3)/2 d apart, incommensurate with the grid nodes; {kind} follows "
            f"{follow} interfaces only (use packing = '{other}' or 'square' here)")
    lines = sorted({round(f.line, 12) for f in faces})
    if len(lines) > 1:
        coord = "y" if kind == "hex_x" else "x"
        raise ValueError(
            f"packing = '{kind}' is coupled on two parallel faces ({coord} = {lines[0]:.6g} "
            f"and {lines[1]:.6g} m), but only one of them can lie on a "
            f"{'row' if kind == 'hex_x' else 'column'} (spacing sqrt(3)/2 d, never a whole "
            "number of grid cells): couple a hex block on one face, or use packing = "
            "'square'")


def anchor_face(block, faces):
    """The face a lattice is laid from: "x0"/"x1"/"y0"/"y1" (hex: the coupled face), or
    "corner" (square: x0, y0; it has a row on every face anyway)."""
    if block.packing == "square" or not faces:
        return "corner"
    f = faces[0]
    if f.axis == "x":
        return "y0" if abs(f.line - block.y0) <= _TOL * block.cell else "y1"
    return "x0" if abs(f.line - block.x0) <= _TOL * block.cell else "x1"


# --------------------------------------------------------------------------------------------
# the index rules of a node-centred lattice
# --------------------------------------------------------------------------------------------
def line_offset(kind, periodic_along, substeps):
    """0: the coupled line of a hex lattice runs through the interface nodes (an automaton
    on every node); 1: it is shifted by d/2 along itself (all automata between nodes, xi =
    (k + 1/2)/N). A coupled line with ends (not periodic along it) is shifted, so that its
    ends are half automata whose cells end on the free face: on the node they would be
    quarter automata whose two pairs (at 90 and 30 degrees) cannot average to an isotropic
    stress, and that corner sends back 6 x more (Lamb's problem across a hex_y interface,
    tests/test_lamb_hybrid.py). Sub-steps keep each interface node's velocity in the
    automaton on the node (hpc_mca.coupling.substeps), so with ``substeps`` > 1 the line
    stays on the nodes. Square lattices: 0."""
    if kind == "square" or periodic_along or substeps > 1:
        return 0
    return 1


@dataclass(frozen=True)
class NodeLattice:
    """Node-centred lattice of one block: kind, automaton size d (m), the block rectangle,
    whether it is periodic along x, the anchor face (:func:`anchor_face`) and the offset of
    the coupled line (:func:`line_offset`): the lines i (hex_y) / j (hex_x) with
    (index + offset) odd are the ones shifted by d/2."""
    kind: str
    d: float
    x0: float
    x1: float
    y0: float
    y1: float
    periodic_x: bool
    anchor: str
    offset: int = 0

    @property
    def spacing(self):
        """(along, across) spacing of the lattice lines, m: d and d (square) or d and
        sqrt(3)/2 d (hex: along its close-packed lines, between them)."""
        return (self.d, self.d) if self.kind == "square" else (self.d, 0.5 * SQ3 * self.d)

    def counts(self):
        """(n_i, n_j): the index ranges 0 <= i < n_i, 0 <= j < n_j of the enclosing
        rectangle of indices (:func:`lattice_exists` says which (i, j) are automata).

        square: i along x, j along y; hex_x: i along the rows (x), j = row from the anchor;
        hex_y: i = column from the anchor, j along the columns (y)."""
        d = self.d
        w, h = self.x1 - self.x0, self.y1 - self.y0
        s = 0.5 * SQ3 * d
        nwx = int(round(w / d))
        nwy = int(round(h / d))
        if self.kind == "square":
            return nwx + (0 if self.periodic_x else 1), nwy + 1
        if self.kind == "hex_x":
            return nwx + (0 if self.periodic_x else 1), int(math.floor(h / s + _TOL)) + 1
        return int(math.floor(w / s + _TOL)) + 1, nwy + 1


def lattice_position(lat, i, j):
    """Centre (x, y) of automaton (i, j) of ``lat`` (arrays or scalars), m."""
    i = np.asarray(i)
    j = np.asarray(j)
    d = lat.d
    if lat.kind == "square":
        return lat.x0 + i * d, lat.y0 + j * d
    s = 0.5 * SQ3 * d
    if lat.kind == "hex_x":
        y = lat.y0 + j * s if lat.anchor == "y0" else lat.y1 - j * s
        return lat.x0 + (i + 0.5 * ((j + lat.offset) % 2)) * d, y
    x = lat.x0 + i * s if lat.anchor == "x0" else lat.x1 - i * s
    return x, lat.y0 + (j + 0.5 * ((i + lat.offset) % 2)) * d


def lattice_exists(lat, i, j):
    """Whether (i, j) of the index rectangle (:meth:`NodeLattice.counts`) is an automaton:
    the shifted rows (hex_x) / columns (hex_y) have one automaton fewer, their last one
    would lie outside the block (not when periodic along x)."""
    i = np.asarray(i)
    j = np.asarray(j)
    n_i, n_j = lat.counts()
    ok = (i >= 0) & (i < n_i) & (j >= 0) & (j < n_j)
    if lat.kind == "hex_x" and not lat.periodic_x:
        ok &= ~(((j + lat.offset) % 2 == 1) & (i == n_i - 1))
    elif lat.kind == "hex_y":
        ok &= ~(((i + lat.offset) % 2 == 1) & (j == n_j - 1))
    return ok


def lattice_neighbours(lat, i, j):
    """Index pairs of the linked neighbours of automaton (i, j) (lattice distance d),
    as a list of (i', j') that exist in ``lat`` (periodic wrap of i for periodic hex_x /
    square blocks)."""
    if lat.kind == "square":
        cand = [(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)]
    elif lat.kind == "hex_x":
        sh = (j + lat.offset) % 2            # the rows above and below are shifted by d/2
        cand = [(i - 1, j), (i + 1, j), (i - 1 + sh, j - 1), (i + sh, j - 1),
                (i - 1 + sh, j + 1), (i + sh, j + 1)]
    else:
        sh = (i + lat.offset) % 2
        cand = [(i, j - 1), (i, j + 1), (i - 1, j - 1 + sh), (i - 1, j + sh),
                (i + 1, j - 1 + sh), (i + 1, j + sh)]
    n_i, _ = lat.counts()
    out = []
    for a, b in cand:
        if lat.periodic_x and lat.kind in ("square", "hex_x"):
            a %= n_i
        if bool(lattice_exists(lat, a, b)) and (a, b) != (i, j):
            out.append((int(a), int(b)))
    return sorted(set(out))


def half_factor(lat, x, y):
    """Omega, m, J factor of automata centred at (x, y): 1/2 for each block face the centre
    lies on (within 1e-9 d), so 1/4 at a corner; faces along a periodic x do not count."""
    tol = _TOL * lat.d
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    on_y = (np.abs(y - lat.y0) < tol) | (np.abs(y - lat.y1) < tol)
    on_x = np.zeros(x.shape, dtype=bool) if lat.periodic_x else \
        (np.abs(x - lat.x0) < tol) | (np.abs(x - lat.x1) < tol)
    return np.where(on_x, 0.5, 1.0) * np.where(on_y, 0.5, 1.0)


def interface_weight(s, s0, h):
    """(left node index, xi) of an automaton at coordinate s along a coupled face, the face's
    first node at s0, node spacing h: s = s0 + (left + xi) h, 0 <= xi < 1 (xi = 0 exactly
    for an automaton on a node)."""
    u = (np.asarray(s, dtype=float) - s0) / h
    left = np.floor(u + 1e-9).astype(np.int64)
    xi = u - left
    return left, np.where(np.abs(xi) < 1e-9, 0.0, xi)


def lattice_indices(lat):
    """(i, j) arrays of all automata of ``lat`` in gid order: i-major (all j of i = 0, then
    i = 1, ...), absent entries skipped. In closed form, with (n_i, n_j) = counts() and o =
    lat.offset, the place of (i, j) within the block is i n_j + j, except for hex_x not
    periodic at i = n_i - 1, which holds only the rows with j + o even:
    (n_i - 1) n_j + (j + o)//2 - o, and for hex_y: i n_j - (i + o)//2 + j (the columns with
    i + o odd are one short)."""
    n_i, n_j = lat.counts()
    ii, jj = np.meshgrid(np.arange(n_i), np.arange(n_j), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    keep = lattice_exists(lat, ii, jj)
    return ii[keep], jj[keep]


def node_lattice(block, periodic_x, faces, substeps=1):
    """The :class:`NodeLattice` of a coupled block (faces: its CoupledFaces; substeps: the
    job's [mca] substeps, :func:`line_offset`)."""
    along = periodic_x and block.packing == "hex_x"
    return NodeLattice(block.packing, block.cell, block.x0, block.x1, block.y0, block.y1,
                       bool(periodic_x), anchor_face(block, faces),
                       line_offset(block.packing, along, substeps))


def node_centred_packing(block, material, periodic_x, inertia, faces=(), substeps=1):
    """The node-centred lattice of a coupled block as a Packing (pairs: the lattice
    neighbours at distance d, found by the packing's distance search).

    square: make_packing's lattice on x0 + i d, y0 + j d; hex: :func:`lattice_position`
    over :func:`lattice_indices` (gids in that order)."""
    from hpc_mca.mca.box import Box
    from hpc_mca.mca.packing import Packing, _jfac, lattice_pairs, make_packing

    d = block.cell
    lat = node_lattice(block, periodic_x, faces, substeps)
    if lat.kind == "square":
        nx, ny = lat.counts()
        return make_packing("square", nx, ny, d, origin=(block.x0 - 0.5 * d,
                                                          block.y0 - 0.5 * d),
                            material=material, periodic=(periodic_x, False), inertia=inertia)
    i, j = lattice_indices(lat)
    x, y = lattice_position(lat, i, j)
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    period = (block.x1 - block.x0 if periodic_x else None, None)
    pi, pj = lattice_pairs(x, y, d, Box.rectangular(*period))
    n = len(x)
    return Packing(kind=lat.kind, d=d, x=x, y=y, vol=np.full(n, 0.5 * SQ3 * d * d),
                   sref=np.full(n, d / SQ3), dsize=np.full(n, d),
                   jfac=np.full(n, _jfac(lat.kind, inertia)),
                   mat=np.full(n, material, dtype=np.int64), pair_i=pi, pair_j=pj,
                   period=period, index={"col": i, "row": j})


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
                left, xi = interface_weight(x[on], g.x0, g.h)
            else:
                on = (np.abs(x - f.line) < tol) & (y >= f.lo - tol) & (y <= f.hi + tol)
                left, xi = interface_weight(y[on], g.y0, g.h)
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
