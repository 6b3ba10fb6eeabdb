"""Bloch (von Neumann) analysis of the one-point square zone: phase-speed errors of plane
P and S waves and of the Rayleigh surface wave, semi-discrete and with leapfrog.

The zone is the grid's: bilinear square of side h, one-point (centroid) quadrature of the
strain, lumped node mass rho h^2 (half on the free surface), plane strain. On top of the
one-point stiffness the zone may carry an hourglass *stiffness* H (Pa): the energy
1/2 H (g_x^2 + g_y^2), g = sum_a Gamma_a u_a with Gamma = (1, -1, 1, -1) over the corners
(Flanagan-Belytschko with the undeformed square's projection, gamma_a = Gamma_a). H = 0 is
the Wilkins zone (its viscous hourglass term does not change the phase speed to first
order); H = (lambda + 3 G)/12 is the fully integrated (2 x 2 Gauss) bilinear element.
:mod:`hpc_mca.grid.linear` uses the H that cancels the Rayleigh wave's second-order phase
error (:func:`tuned_coefficients`).

Everything is dimensionless here: h = 1, rho = 1, G = 1 (so c_s = 1), Poisson ratio nu;
wavenumbers k in radians per zone (k h), frequencies in c_s / h.

* :func:`plane_wave_error` - relative phase-speed error of a plane P or S wave travelling
  at angle theta to the x axis (4 x 4 Hermitian eigenproblem of one periodic zone);
* :func:`rayleigh_error` - relative phase-speed error of the surface (Rayleigh) mode along
  a free surface y = 0 parallel to the x axis: one zone column with the Bloch phase
  exp(i k h) across it, ``depth`` zones deep, clamped at the bottom (sparse generalized
  eigenproblem, shift-invert about the continuum frequency);
* :func:`leapfrog` - the discrete frequency of the central-difference (leapfrog) step,
  sin(omega_n dt / 2) = omega dt / 2;
* :func:`max_frequency` - the largest semi-discrete frequency over the Brillouin zone (the
  stable step is 2 / omega_max).

Used by :mod:`hpc_mca.grid.linear` (its coefficient table comes from
:func:`tuned_coefficients`) and by ``tests/test_grid_linear.py``.
"""
from __future__ import annotations

import math

import numpy as np

GAMMA = np.array([1.0, -1.0, 1.0, -1.0])
"""Hourglass base vector over the corners 1..4 (counter-clockwise from the lower left)."""


def lame(nu):
    """(lambda, G) for G = 1 and Poisson ratio nu (plane strain, -1 < nu < 1/2)."""
    return 2.0 * nu / (1.0 - 2.0 * nu), 1.0


def speeds(nu):
    """(c_p, c_s, c_R) for G = rho = 1."""
    from hpc_mca.analysis.lamb import rayleigh_speed
    lam, g = lame(nu)
    cp = math.sqrt(lam + 2.0 * g)
    return cp, 1.0, rayleigh_speed(cp, 1.0)


def zone_stiffness(nu, H=0.0):
    """(8, 8) stiffness of the unit square zone, dofs (u1x, u1y, ..., u4x, u4y): one-point
    quadrature plus the hourglass stiffness H (in units of G)."""
    lam, g = lame(nu)
    D = np.array([[lam + 2 * g, lam, 0.0], [lam, lam + 2 * g, 0.0], [0.0, 0.0, g]])
    b = 0.5 * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])   # dA/dx_a
    B = np.zeros((3, 8))
    for a in range(4):
        B[0, 2 * a], B[1, 2 * a + 1] = b[a, 0], b[a, 1]
        B[2, 2 * a], B[2, 2 * a + 1] = b[a, 1], b[a, 0]
    return B.T @ D @ B + H * np.kron(np.outer(GAMMA, GAMMA), np.eye(2))


def _bloch_zone(kx, ky, K):
    """(2, 2) Bloch stiffness of one periodic zone (corner phases exp(i k.x_a))."""
    ph = np.exp(1j * np.array([0.0, kx, kx + ky, ky]))
    T = np.zeros((8, 2), complex)
    for a in range(4):
        T[2 * a, 0] = T[2 * a + 1, 1] = ph[a]
    return T.conj().T @ K @ T


def plane_wave_error(nu, wave, zones_per_wavelength, theta=0.0, H=0.0, courant=None):
    """Relative phase-speed error (c_num / c - 1) of a plane ``wave`` ("P" or "S") with
    ``zones_per_wavelength`` zones per its own wavelength, travelling at ``theta`` (rad) to
    the x axis; semi-discrete, or with leapfrog at dt = courant h / c_p."""
    cp, cs, _ = speeds(nu)
    k = 2.0 * math.pi / zones_per_wavelength
    w2 = np.linalg.eigvalsh(_bloch_zone(k * math.cos(theta), k * math.sin(theta),
                                        zone_stiffness(nu, H)))
    w = math.sqrt(max(w2[1] if wave == "P" else w2[0], 0.0))
    c = cp if wave == "P" else cs
    if courant is not None:
        w = leapfrog(w, courant / cp)
    return w / (k * c) - 1.0


def rayleigh_error(nu, zones_per_lambda_s, H=0.0, courant=None, depth=None):
    """Relative phase-speed error of the Rayleigh wave along a free surface parallel to x,
    at the wavenumber of a Rayleigh wave of the frequency c_s / lambda_S with
    ``zones_per_lambda_s`` zones per S wavelength; semi-discrete or leapfrog at
    dt = courant h / c_p. ``depth``: zones below the surface (default 5 wavelengths)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    cp, cs, cr = speeds(nu)
    k = 2.0 * math.pi / zones_per_lambda_s * cs / cr
    ny = int(depth or math.ceil(5 * zones_per_lambda_s))
    K = zone_stiffness(nu, H)
    ph = np.exp(1j * k)
    fac = np.repeat(np.array([1.0, ph, ph, 1.0]), 2)
    Kl = np.conj(fac)[:, None] * K * fac[None, :]
    rows, cols, vals = [], [], []
    for j in range(ny):                  # zone j between node rows j, j + 1 (row 0: bottom)
        nodes = (j, j, j + 1, j + 1)
        idx = np.array([2 * nodes[a] + c for a in range(4) for c in range(2)])
        rows.append(np.repeat(idx, 8))
        cols.append(np.tile(idx, 8))
        vals.append(Kl.ravel())
    n = 2 * (ny + 1)
    Kg = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n, n))[2:, 2:]                     # bottom row clamped
    m = np.ones(n - 2)
    m[-2:] = 0.5                                                 # surface nodes: half mass
    s = sp.diags(1.0 / np.sqrt(m))
    A = (s @ Kg @ s).tocsc()
    v0 = np.ones(A.shape[0])                                     # deterministic start
    w2 = spl.eigsh(A, k=1, sigma=0.95 * (cr * k) ** 2, v0=v0, return_eigenvectors=False)
    w = math.sqrt(float(w2[0].real))
    if courant is not None:
        w = leapfrog(w, courant / cp)
    return w / (k * cr) - 1.0


def leapfrog(w, dt):
    """Frequency of the leapfrog step for the semi-discrete frequency w at step dt:
    2/dt asin(w dt/2) (nan beyond the stable step)."""
    s = 0.5 * w * dt
    return 2.0 / dt * math.asin(s) if s <= 1.0 else float("nan")


def max_frequency(nu, H=0.0, n=33):
    """Largest semi-discrete frequency over the Brillouin zone [0, pi]^2 (sampled n x n,
    corners included); the leapfrog step is stable below dt = 2 / omega_max."""
    K = zone_stiffness(nu, H)
    best = 0.0
    for kx in np.linspace(0.0, math.pi, n):
        for ky in np.linspace(0.0, math.pi, n):
            best = max(best, float(np.linalg.eigvalsh(_bloch_zone(kx, ky, K))[-1]))
    return math.sqrt(best)


def tuned_coefficients(nu, n_fine=200, n_coarse=100):
    """(a, b) of the hourglass stiffness that cancels the Rayleigh wave's second-order
    phase error, H / G = a - b C^2 at dt = C h / c_p.

    The error is linear in H and in C^2 to leading order, e = (kh)^2 (e0 + e1 H + e2 C^2):
    a = -e0 / e1, b = e2 / e1, each taken at ``n_fine`` and ``n_coarse`` zones per lambda_S
    and extrapolated to kh -> 0 (Richardson, the coefficients converge as (kh)^2)."""
    out = []
    for n in (n_fine, n_coarse):
        e00 = rayleigh_error(nu, n, 0.0)
        e10 = rayleigh_error(nu, n, 1.0)
        e01 = rayleigh_error(nu, n, 0.0, courant=0.9)
        out.append((-e00 / (e10 - e00), (e01 - e00) / (0.81 * (e10 - e00))))
    (af, bf), (ac, bc) = out
    r = (n_coarse / n_fine) ** 2
    return (af - r * ac) / (1.0 - r), (bf - r * bc) / (1.0 - r)
