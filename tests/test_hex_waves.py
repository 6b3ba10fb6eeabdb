"""Waves in the hex packings: why the hex_x lattice lost the surface wave of Lamb's problem.

The bulk speeds are not the cause: tests/mca/test_mca_waves.py measures c_p and c_s of hex_x
and hex_y along x (along and across the close-packed lines) within 0.3 % of the continuum for
nu = 0.2, 0.3, 0.4 at 48 automata per wavelength - the many-body term gives the hex lattice
any Poisson ratio (the D = 0 pair-spring variant has c_p = sqrt(2G/rho) whatever nu).

The cause is the free face. An automaton on a close-packed face (hex_x top row) has two
neighbours along the face and two inside, so its Love tensor sum_c w_c n_c (x) n_c is
diag(5/6, 1/2) instead of the half cell's diag(1, 1/2) (which the square packing's face
automaton has): the face row carries 5/6 of its layer's along-face stiffness. That slows the
Rayleigh wave by an error of first order in d. hpc_mca.mca.packing now gives the along-face
pairs the area 5/4 d/sqrt(3) (FACE_AREA_FACTOR).

Measured here with a standing Rayleigh mode (nu = 0.3, c_R/c_R,continuum - 1):

    automata per Rayleigh wavelength      16        32        64
    hex_x, plain faces (before)        -1.83 %   -0.76 %   -0.31 %   (first order)
    hex_x, face area 5/4 (now)         -0.62 %   -0.078 %  +0.059 %
    square                             -0.48 %   -0.029 %  +0.069 %
"""
import math

import numpy as np
import pytest

from hpc_mca.analysis.lamb import rayleigh_speed
from hpc_mca.mca import MCASystem, Material
from hpc_mca.mca.packing import FACE_AREA_FACTOR, SQ3, block, make_packing

NU = 0.3


def rayleigh_mode(cp, cs, k, depth):
    """Standing Rayleigh mode of a half-plane y < 0 (free surface y = 0), wavenumber k (1/m):
    displacement shape (Ux(depth) sin kx, Uy(depth) cos kx), depth = -y >= 0 (m), from the
    potentials phi = e^{-k q_p depth}, psi = b e^{-k q_s depth} with the traction-free
    surface (sigma_xy = 0 gives b = -2 q_p / (1 + q_s^2); sigma_yy = 0 holds at c = c_R).
    Returns (Ux, Uy, dUx/dy) (dimensionless, 1/m for the derivative) and c_R (m/s)."""
    cr = rayleigh_speed(cp, cs)
    qp = math.sqrt(1.0 - (cr / cp) ** 2)
    qs = math.sqrt(1.0 - (cr / cs) ** 2)
    b = -2.0 * qp / (1.0 + qs * qs)
    ep, es = np.exp(-k * qp * depth), np.exp(-k * qs * depth)
    ux = -(ep + qs * b * es)
    uy = qp * ep + b * es
    dux_dy = -k * (qp * ep + qs * qs * b * es)
    return ux, uy, dux_dy, cr


def rayleigh_speed_error(kind, wavelength, face_area=True, depth_wavelengths=1.5,
                         courant=0.3, periods=3.0, amp=1e-5):
    """Relative error of the surface-wave speed of a block of automata (G = rho = d = 1).

    A block periodic in x (``wavelength`` automata along x, i.e. one wavelength), free top,
    ``depth_wavelengths`` deep; the bottom 2.5 d are held fixed (coupled automata are not
    translated; the mode's amplitude there is e^{-2 pi q_s 1.5} = 3 % of the surface's and
    the same for every packing). Initial velocity: the continuum standing mode
    (:func:`rayleigh_mode`, its top on the top row's centres; the speed does not depend on
    where the surface is put) with the material spin, no stress. The modal amplitude
    a(t) = sum m v . mode is fitted with A cos(w t) + B sin(w t); c = w / k against the
    continuum c_R of the material. Returns (c - c_R) / c_R.
    """

    mat = Material.from_G_nu(1.0, NU, 1.0)
    L = float(wavelength)
    pk = block(kind, 0.0, L, -depth_wavelengths * L, 0.0, 1.0, periodic=(True, False),
               face_area=face_area)
    s = MCASystem(mat, pk, contacts=False)
    x, y = s.a["x"].copy(), s.a["y"].copy()
    k = 2.0 * math.pi / L
    ux, uy, dux, cr = rayleigh_mode(mat.cp, mat.cs, k, y.max() - y)
    mx, my = ux * np.sin(k * x), uy * np.cos(k * x)
    s.a["vx"][:] = amp * mx
    s.a["vy"][:] = amp * my
    s.a["omega"][:] = 0.5 * amp * (-k * uy - dux) * np.sin(k * x)   # (dvy/dx - dvx/dy)/2
    fixed = y < y.min() + 2.5
    s.a["coupled"][fixed] = 1
    for f in ("vx", "vy", "omega"):
        s.a[f][fixed] = 0.0
    m = s.a["mass"]
    dt = courant / mat.cp
    nsteps = int(periods * L / cr / dt) + 2
    a = np.empty(nsteps)
    for n in range(nsteps):
        s.run(1, dt)
        a[n] = np.sum(m * (s.a["vx"] * mx + s.a["vy"] * my))
    from hpc_mca.mca.verify import mode_frequency

    w = mode_frequency(a, dt)                   # velocities live at half steps
    return (w / k) / cr - 1.0


def love_tensor(sysm, i):
    """sum_c w_ic n_c (x) n_c (2 x 2) over the linked pairs of automaton i (reference
    geometry)."""
    p, a = sysm.p, sysm.a
    T = np.zeros((2, 2))
    for c in np.flatnonzero((p["i"] == i) | (p["j"] == i)):
        j = p["j"][c] if p["i"][c] == i else p["i"][c]
        w = p["w_ij"][c] if p["i"][c] == i else p["w_ji"][c]
        n = np.array([a["x"][j] - a["x"][i], a["y"][j] - a["y"][i]])
        n /= np.linalg.norm(n)
        T += w * np.outer(n, n)
    return T


@pytest.mark.parametrize("kind", ("hex_x", "hex_y"))
def test_face_automata_have_the_half_cell_love_tensor(kind):
    # exact lattice arithmetic: 1e-12 is round-off of sums of a few O(1) terms
    mat = Material.from_G_nu(1.0, NU, 1.0)
    ext = (0.0, 8.0, 0.0, 8.0)
    s = MCASystem(mat, block(kind, *ext, 1.0), contacts=False)
    plain = MCASystem(mat, block(kind, *ext, 1.0, face_area=False), contacts=False)
    x, y = s.a["x"], s.a["y"]
    # along, across: the face's tangent and normal axes
    along, across = (x, y) if kind == "hex_x" else (y, x)
    mid = (along > along.min() + 1.5) & (along < along.max() - 1.5)
    faces = mid & ((across == across.min()) | (across == across.max()))
    inner = mid & (across > across.min() + 1.5) & (across < across.max() - 1.5)
    assert faces.sum() >= 8 and inner.sum() >= 8
    half = np.diag([1.0, 0.5]) if kind == "hex_x" else np.diag([0.5, 1.0])
    old = np.diag([5 / 6, 0.5]) if kind == "hex_x" else np.diag([0.5, 5 / 6])
    for i in np.flatnonzero(faces):
        np.testing.assert_allclose(love_tensor(s, i), half, atol=1e-12)
        np.testing.assert_allclose(love_tensor(plain, i), old, atol=1e-12)
    for i in np.flatnonzero(inner):
        np.testing.assert_allclose(love_tensor(s, i), np.eye(2), atol=1e-12)
    # only the pairs along a face change: their area is FACE_AREA_FACTOR d/sqrt(3)
    changed = s.p["S"] != plain.p["S"]
    fi, fj = faces[s.p["i"]], faces[s.p["j"]]
    assert np.all(changed <= ((across[s.p["i"]] == across[s.p["j"]])
                              & np.isin(across[s.p["i"]], (across.min(), across.max()))))
    assert changed[fi & fj].all()
    np.testing.assert_allclose(s.p["S"][changed], FACE_AREA_FACTOR / SQ3, rtol=1e-15)


def test_square_and_periodic_packings_unchanged():
    # the square packing and hex directions without a close-packed free face (hex_x
    # periodic in y, hex_y periodic in x) must stay bitwise as they were
    for kind, per in (("square", (False, False)), ("hex_x", (False, True)),
                      ("hex_y", (True, False)), ("hex_x", (True, True))):
        a = make_packing(kind, 6, 6, 1e-3, periodic=per)
        b = make_packing(kind, 6, 6, 1e-3, periodic=per, face_area=False)
        assert np.array_equal(a.sref, b.sref), (kind, per)
    # layers of 1 or 2 close-packed lines have no half-cell face (in 2 lines the pairs
    # across the layer would join two face automata): left as they were
    for kind, nx, ny in (("hex_x", 6, 2), ("hex_x", 6, 1), ("hex_y", 2, 6)):
        a = make_packing(kind, nx, ny, 1e-3)
        b = make_packing(kind, nx, ny, 1e-3, face_area=False)
        assert np.array_equal(a.sref, b.sref), (kind, nx, ny)
    # and where there is such a face, only its rows / columns change
    for kind, per, line in (("hex_x", (True, False), "row"), ("hex_y", (False, True), "col")):
        a = make_packing(kind, 6, 6, 1e-3, periodic=per)
        b = make_packing(kind, 6, 6, 1e-3, periodic=per, face_area=False)
        face = np.isin(a.index[line], (0, 5))
        np.testing.assert_array_equal(a.sref[~face], b.sref[~face])
        np.testing.assert_allclose(a.sref[face], FACE_AREA_FACTOR * b.sref[face], rtol=1e-15)


def test_hex_surface_wave_speed_coarse():
    """16 automata per Rayleigh wavelength. Both lattices carry bulk dispersion of order
    (d/lambda)^2 (-0.48 % for the square here); the hex face error was -1.35 % on top of it
    (hex -1.83 %). Bar: the hex error within 0.3 % of the square's (now 0.14 %: the
    remaining difference is the lattices' different dispersion, which is 0.05 % at 32)."""
    e_sq = rayleigh_speed_error("square", 16)
    e_hex = rayleigh_speed_error("hex_x", 16)
    assert abs(e_hex - e_sq) < 3e-3, (e_hex, e_sq)
    assert abs(e_hex) < 1e-2


@pytest.mark.slow
def test_hex_surface_wave_speed_converges_like_the_square():
    """32 and 64 automata per Rayleigh wavelength, with the plain faces as the contrast.
    Plain faces: -0.76 % and -0.31 % (a first-order error, ratio 2.5 per halving of d).
    Now: -0.078 % and +0.059 %, the square's -0.029 % and +0.069 %. Bars: within 0.1 % of
    the square at 32 and 0.05 % at 64 (the dispersion difference of the two lattices,
    O((d/lambda)^2), is 0.05 % at 32 and shrinks 4x per halving); the plain faces must
    miss them (they are 0.73 % and 0.38 % off)."""
    for n, bar in ((32, 1e-3), (64, 5e-4)):
        e_sq = rayleigh_speed_error("square", n)
        e_hex = rayleigh_speed_error("hex_x", n)
        e_plain = rayleigh_speed_error("hex_x", n, face_area=False)
        assert abs(e_hex - e_sq) < bar, (n, e_hex, e_sq)
        assert abs(e_plain - e_sq) > 3 * bar, (n, e_plain, e_sq)
