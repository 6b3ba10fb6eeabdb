"""Reusable MCA verification helpers (used by tests/mca; also handy for benchmarks).

All functions work in units G = 1, rho = 1, d = 1 unless told otherwise.
"""
from __future__ import annotations

import numpy as np

from .materials import Material
from .packing import make_packing
from .system import MCAError, MCASystem


def periodic_lattice(kind: str, n_along_x: int, n_across: int | None = None, d: float = 1.0,
                     inertia="polygon"):
    """Doubly periodic lattice, ``n_along_x`` automata (columns for hex_y) along x.

    ``n_across`` defaults to the smallest count that keeps each partner pair unique:
    3 rows (square, hex_y) or 4 rows (hex_x, even count needed).
    """
    if n_across is None:
        n_across = 4 if kind == "hex_x" else 3
    return make_packing(kind, n_along_x, n_across, d, periodic=(True, True), inertia=inertia)


def standing_wave_error(kind: str, nu: float, pol: str, n_along_x: int = 48, D=None,
                        courant: float = 0.3, periods: float = 3.0, amp: float = 1e-4):
    """Relative phase-speed error of a standing plane wave along x in a periodic lattice.

    Initial data: V = amp sin(kx) e_x (P) or e_y (S) with the material spin
    omega = 1/2 dv_y/dx (S, so the optical rotation branch is hardly excited), no stress.
    The modal velocity a(t) = sum_i v_i sin(k x_i) is fitted with A cos(w t) + B sin(w t)
    (least squares in w), and c = w/k is compared with the continuum plane-strain speed
    c_p = sqrt((lambda+2G)/rho) or c_s = sqrt(G/rho) of the *material* (for a D = 0
    pair-spring variant the material's continuum c_p is still the reference).
    dt = courant d/c_p. Returns (c - c_ref)/c_ref and the wavelength in units of d.
    """

    mat = Material.from_G_nu(1.0, nu, 1.0, D=D)
    s = MCASystem(mat, periodic_lattice(kind, n_along_x), contacts=False)
    Lx = s.box.H[0, 0]
    k = 2.0 * np.pi / Lx
    x0 = s.a["x"].copy()
    ph = np.sin(k * x0)
    if pol == "P":
        s.a["vx"][:] = amp * ph
        c_ref = mat.cp
        De = mat.D_eff   # lattice P modulus 2G + 2G D/(3 - 3D) (= lambda + 2G for D = lambda/K)
        c_guess = np.sqrt(2.0 + 2.0 * De / (3.0 - 3.0 * De))
        comp = "vx"
    else:
        s.a["vy"][:] = amp * ph
        s.a["omega"][:] = 0.5 * amp * k * np.cos(k * x0)
        c_ref = mat.cs
        c_guess = mat.cs
        comp = "vy"
    dt = courant / mat.cp
    nsteps = int(periods * Lx / c_guess / dt) + 2
    a = np.empty(nsteps)
    for m in range(nsteps):
        s.run(1, dt)
        a[m] = s.a[comp] @ ph
    w = mode_frequency(a, dt)
    return (w / k) / c_ref - 1.0, Lx


def mode_frequency(a, dt):
    """Angular frequency (rad/s) of a single standing mode recorded as a[n] at the half
    steps (n + 1/2) dt: the three-term recurrence a_{n+1} + a_{n-1} = 2 cos(w dt) a_n gives
    the start, a least-squares fit of cos/sin at w the value."""
    from scipy.optimize import minimize_scalar

    a = np.asarray(a, dtype=float)
    t = (np.arange(len(a)) + 0.5) * dt     # velocities live at half steps

    def resid(w):
        B = np.c_[np.cos(w * t), np.sin(w * t)]
        co = np.linalg.lstsq(B, a, rcond=None)[0]
        return float(np.sum((B @ co - a) ** 2))

    c = np.sum(a[1:-1] * (a[2:] + a[:-2])) / (2.0 * np.sum(a[1:-1] ** 2))
    w0 = np.arccos(np.clip(c, -1.0, 1.0)) / dt
    return minimize_scalar(resid, bracket=(0.995 * w0, w0, 1.005 * w0), tol=1e-12).x


def is_unstable(dt_over, kind="square", nu=0.3, inertia="polygon", n=12, nsteps=3000,
                growth=1e3, seed=1):
    """True if white-noise initial velocities (V and omega) grow in energy by ``growth``
    within ``nsteps`` at dt = dt_over d/c_p (or the run hits the overlap guard)."""
    mat = Material.from_G_nu(1.0, nu, 1.0)
    s = MCASystem(mat, make_packing(kind, n, n, 1.0, periodic=(True, True), inertia=inertia),
                  contacts=False)
    rng = np.random.default_rng(seed)
    s.a["vx"][:] = 1e-6 * rng.standard_normal(s.n)
    s.a["vy"][:] = 1e-6 * rng.standard_normal(s.n)
    s.a["omega"][:] = 1e-6 * rng.standard_normal(s.n)
    e0 = s.kinetic_energy()
    try:
        s.run(nsteps, dt_over / mat.cp)
    except MCAError:
        return True
    e = s.kinetic_energy() + s.elastic_energy()
    return (not np.isfinite(e)) or e > growth * e0


def critical_dt(lo=0.2, hi=2.0, tol=1e-3, **kw):
    """Bisection for the critical dt (units d/c_p); returns (stable, unstable) bracket."""
    if is_unstable(lo, **kw) or not is_unstable(hi, **kw):
        raise ValueError("bad initial bracket")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if is_unstable(mid, **kw):
            hi = mid
        else:
            lo = mid
    return lo, hi
