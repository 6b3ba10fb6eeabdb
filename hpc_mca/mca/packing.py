"""Regular MCA packings (docs/theory.md#packings): square, hex_x (close-packed rows along x, row
spacing sqrt(3)/2 d) and hex_y (close-packed columns along y).

Reference geometry per automaton (size d): Omega = d^2 / (sqrt(3)/2) d^2, contact area
S = d / (d/sqrt(3)), q0 = d/2, Love weight w = q0 S / Omega = 1/2 / 1/3 (sum W = 2 inside),
J = jfac m d^2 with jfac = 1/6 / 5/36 (polygon, default) or 1/8 (disc).
Linked pairs are the lattice neighbours at distance d (periodic images included where the
packing is periodic).

Close-packed free faces of the hex packings (the first and last row of hex_x, the first and
last column of hex_y, in a direction that is not periodic) get the contact area
FACE_AREA_FACTOR x d/sqrt(3), so that the pairs along the face carry
the stiffness the missing outer neighbours would have carried; without it the hex lattice's
surface (Rayleigh) wave is slow by an error of first order in d.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .box import Box
from .kernels import candidate_pairs_kernel

SQ3 = math.sqrt(3.0)
KINDS = ("square", "hex_x", "hex_y")


# Contact-area factor of the automata on a close-packed free face of a hex packing. An
# automaton on such a face (hex_x top row: two neighbours along the face, n = +-e_x, and two
# inside, n = (+-1/2, -sqrt(3)/2), each w = q0 S / Omega = 1/3) has the Love tensor
# sum_c w_c n_c (x) n_c = diag(5/6, 1/2) (along, across the face) instead of the half cell's
# diag(1, 1/2), which the square packing's face automaton has. It thus carries 5/6 of the
# along-face stiffness of the layer it stands for, and the surface (Rayleigh) wave is slow
# by an error of first order in d (c_R -1.8 / -0.76 / -0.31 % at 16 / 32 / 64 automata per
# Rayleigh wavelength, nu = 0.3; tests/test_hex_waves.py). Raising the area of the two
# along-face pairs by f makes the along-face weight 2 f/3 + 1/6: f = 5/4 gives the half
# cell's 1 and leaves the across-face weight 1/2 (and W = sum w = 3/2, the square face's).
FACE_AREA_FACTOR = 1.25


@dataclass
class Packing:
    """Geometry of one block of automata (no material data except the material id)."""

    kind: str
    d: float
    x: np.ndarray
    y: np.ndarray
    vol: np.ndarray
    sref: np.ndarray
    dsize: np.ndarray
    jfac: np.ndarray
    mat: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray
    period: tuple = (None, None)          # lattice period per direction (None: not periodic)
    index: dict = field(default_factory=dict)  # e.g. {"col": ..., "row": ...} lattice indices

    @property
    def n(self) -> int:
        return self.x.shape[0]


def _jfac(kind, inertia):
    if isinstance(inertia, (int, float)) and not isinstance(inertia, bool):
        return float(inertia)
    if inertia == "polygon":
        return 1.0 / 6.0 if kind == "square" else 5.0 / 36.0
    if inertia == "disc":
        return 1.0 / 8.0
    raise ValueError(f"inertia must be 'polygon', 'disc' or a number, got {inertia!r}")


def lattice_pairs(x, y, d, box: Box, tol=0.01):
    """Pairs (i, j), i < j, at distance d (within tol*d) using the cell list."""
    n = x.shape[0]
    gid = np.arange(n, dtype=np.int64)
    rad = np.full(n, 0.5 * d)
    cap = 4 * n + 16
    while True:
        oi = np.empty(cap, np.int64)
        oj = np.empty(cap, np.int64)
        cnt = candidate_pairs_kernel(x, y, gid, rad, tol * d, box.arr, box.px, box.py,
                                     (1.0 + 2 * tol) * d, oi, oj)
        if cnt <= cap:
            return oi[:cnt].copy(), oj[:cnt].copy()
        cap = cnt


def packing_position(kind, k, m, d, ox, oy):
    """Centre (x, y), m, of automaton (k, m) of a :func:`make_packing` lattice (k along x,
    m along y, int arrays) of size d with lower-left corner (ox, oy)."""
    h = 0.5 * SQ3 * d
    if kind == "square":
        return ox + (k + 0.5) * d, oy + (m + 0.5) * d
    if kind == "hex_x":
        return ox + (k + 0.5 + 0.5 * (m % 2)) * d, oy + 0.5 * d + m * h
    return ox + 0.5 * d + k * h, oy + (m + 0.5 + 0.5 * (k % 2)) * d


def cell_geometry(kind, d):
    """(Omega, S_ref) of one automaton of size d: its area (m^2) and its reference contact
    length (m)."""
    if kind == "square":
        return d * d, d
    h = 0.5 * SQ3 * d
    return h * d, d / SQ3


def block_counts(kind, x0, x1, y0, y1, d, periodic=(False, False)):
    """(nx, ny) of the :func:`make_packing` lattice that :func:`block` lays in the rectangle
    (raises ValueError where a periodic extent is not a whole number of spacings)."""
    h = 0.5 * SQ3 * d
    sx = d if kind in ("square", "hex_x") else h
    sy = d if kind in ("square", "hex_y") else h

    def count(L, s, per, first):
        if per:
            c = int(round(L / s))
            if abs(c * s - L) > 1e-9 * L:
                raise ValueError(f"periodic extent {L} is not a multiple of the spacing {s}")
            return c
        return int(math.floor((L - first) / s + 1e-9)) + 1

    # first and last centre d/2 inside the block
    return count(x1 - x0, sx, periodic[0], d), count(y1 - y0, sy, periodic[1], d)


def block_inside(x, y, x1, y1, d, periodic=(False, False)):
    """Which centres lie wholly inside a :func:`block` ending at (x1, y1): the shifted rows
    / columns of the hex packings may stick out by d/2 (bool array)."""
    tol = 1e-9 * d
    ok = np.ones(np.shape(x), bool)
    if not periodic[0]:
        ok &= x <= x1 - 0.5 * d + tol
    if not periodic[1]:
        ok &= y <= y1 - 0.5 * d + tol
    return ok


def make_packing(kind: str, nx: int, ny: int, d: float, origin=(0.0, 0.0), material: int = 0,
                 periodic=(False, False), inertia="polygon", mask=None,
                 face_area: bool = True) -> Packing:
    """Lattice of ``nx`` x ``ny`` automata of size ``d`` (counts along x and y).

    square: x = ox + (k+1/2) d, y = oy + (m+1/2) d, period (nx d, ny d).
    hex_x : rows m at y = oy + d/2 + m sqrt(3)/2 d, x = ox + (k + 1/2 + (m%2)/2) d,
            period (nx d, ny sqrt(3)/2 d); ny must be even if periodic in y.
    hex_y : columns k at x = ox + d/2 + k sqrt(3)/2 d, y = oy + (m + 1/2 + (k%2)/2) d,
            period (nx sqrt(3)/2 d, ny d); nx must be even if periodic in x.
    ``mask(x, y) -> bool array`` optionally removes automata (before pairing).
    ``face_area``: hex packings only - the automata of the outer close-packed rows (hex_x:
    rows 0 and ny-1 unless periodic in y; hex_y: columns 0 and nx-1 unless periodic in x;
    only with at least 3 rows / columns) get the reference contact area ``sref = FACE_AREA_FACTOR d/sqrt(3)``; a pair's area is
    the smaller sref of its two automata, so only the pairs along the face change
    (see FACE_AREA_FACTOR). False: every automaton d/sqrt(3) (the lattice before this
    correction). The square packing is never changed.
    """
    if kind not in KINDS:
        raise ValueError(f"packing kind must be one of {KINDS}, got {kind!r}")
    ox, oy = float(origin[0]), float(origin[1])
    k, m = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    k = k.ravel()
    m = m.ravel()
    h = 0.5 * SQ3 * d
    x, y = packing_position(kind, k, m, d, ox, oy)
    vol, sref = cell_geometry(kind, d)
    if kind == "square":
        Lx, Ly = nx * d, ny * d
    elif kind == "hex_x":
        Lx, Ly = nx * d, ny * h
        if periodic[1] and ny % 2:
            raise ValueError("hex_x periodic in y needs an even number of rows")
    else:
        Lx, Ly = nx * h, ny * d
        if periodic[0] and nx % 2:
            raise ValueError("hex_y periodic in x needs an even number of columns")
    sref = np.full(x.shape, sref)
    if face_area and kind != "square":
        # along-face pairs of the outer close-packed rows (hex_x) / columns (hex_y)
        line, count, per = (m, ny, periodic[1]) if kind == "hex_x" else (k, nx, periodic[0])
        # (at least 3 lines: in a 2-line layer the pairs across it join two face automata
        # and would take the face area too; a 1- or 2-line layer has no half-cell face)
        if not per and count >= 3:
            sref[(line == 0) | (line == count - 1)] *= FACE_AREA_FACTOR
    if mask is not None:
        keep = np.asarray(mask(x, y), dtype=bool)
        x, y, k, m, sref = x[keep], y[keep], k[keep], m[keep], sref[keep]
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    n = x.shape[0]
    period = (Lx if periodic[0] else None, Ly if periodic[1] else None)
    box = Box.rectangular(*period)
    pi, pj = lattice_pairs(x, y, d, box)
    return Packing(kind=kind, d=d, x=x, y=y, vol=np.full(n, vol), sref=sref,
                   dsize=np.full(n, d), jfac=np.full(n, _jfac(kind, inertia)),
                   mat=np.full(n, material, dtype=np.int64), pair_i=pi, pair_j=pj,
                   period=period, index={"col": k.copy(), "row": m.copy()})


def block(kind: str, x0: float, x1: float, y0: float, y1: float, d: float, material: int = 0,
          periodic=(False, False), inertia="polygon", face_area: bool = True) -> Packing:
    """Packing filling the rectangle x0..x1, y0..y1 (automata wholly inside it).

    In a periodic direction the extent must be a whole number of lattice periods (relative
    tolerance 1e-9); the period is then exactly that extent. ``face_area``: see
    :func:`make_packing` (the block's close-packed faces are its outer rows / columns).
    """
    nx, ny = block_counts(kind, x0, x1, y0, y1, d, periodic)

    def inside(x, y):
        return block_inside(x, y, x1, y1, d, periodic)

    pk = make_packing(kind, nx, ny, d, (x0, y0), material, periodic, inertia, mask=inside,
                      face_area=face_area)
    return pk
