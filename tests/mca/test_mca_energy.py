"""Energy conservation and stable time step (docs/theory.md#automata-stable-time-step, #verification-problems)."""
import numpy as np
import pytest

from hpc_mca.mca import MCASystem, Material, make_packing
from hpc_mca.mca.verify import critical_dt, is_unstable


def _smooth_random_field(s, rng, kmax=3, amp=1e-4):
    """Sum of plane-wave modes with |k| <= kmax fundamental wavenumbers, random amplitudes
    and phases (both polarisations), plus the matching material spin."""
    Lx, Ly = s.box.H[0, 0], s.box.H[1, 1]
    x, y = s.a["x"], s.a["y"]
    vx = np.zeros_like(x)
    vy = np.zeros_like(x)
    om = np.zeros_like(x)
    for mx in range(-kmax, kmax + 1):
        for my in range(0, kmax + 1):
            if (mx, my) == (0, 0):
                continue
            kx, ky = 2 * np.pi * mx / Lx, 2 * np.pi * my / Ly
            ax, ay, ph = rng.standard_normal(), rng.standard_normal(), rng.uniform(0, 2 * np.pi)
            arg = kx * x + ky * y + ph
            vx += ax * np.sin(arg)
            vy += ay * np.sin(arg)
            om += 0.5 * (ay * kx - ax * ky) * np.cos(arg)
    sc = amp / np.sqrt(np.mean(vx ** 2 + vy ** 2))
    s.a["vx"][:] = sc * vx
    s.a["vy"][:] = sc * vy
    s.a["omega"][:] = sc * om


@pytest.mark.parametrize("kind", ("square", "hex_x"))
@pytest.mark.parametrize("nu", (0.3, 0.4))
def test_energy_conservation(kind, nu):
    """5000 steps at dt = 0.3 d/c_p: the total energy E = K(t^n) + E_el(t^n) with the leapfrog
    product form K = 1/2 sum m V^{n-1/2}.V^{n+1/2} (+ rotation) and E_el the pair work
    (MCASystem.elastic_energy) must not drift by more than 0.1 %. (Measured: drift 0.4-7e-6
    relative, from the O(strain) geometric terms of the trapezoidal work at strain ~1e-4;
    the bar is the project's 0.1 %.)"""
    mat = Material.from_G_nu(1.0, nu, 1.0)
    s = MCASystem(mat, make_packing(kind, 16, 16, 1.0, periodic=(True, True)), contacts=False)
    _smooth_random_field(s, np.random.default_rng(7))
    p0 = s.momentum()
    ke, ee = s.run(5000, 0.3 / mat.cp, trace=True)
    E = ke + ee
    E0 = E[:50].mean()
    drift = abs(E[-50:].mean() - E0) / E0
    assert drift < 1e-3
    assert np.max(np.abs(E - E0)) / E0 < 1e-3
    assert ee.max() > 0.3 * E0           # energy really is exchanged between K and E_el
    # momentum is conserved to round-off with periodic BCs (Newton's third law per pair)
    px, py = s.momentum()
    vscale = 1e-4 * s.total_mass()
    assert abs(px - p0[0]) < 1e-12 * vscale and abs(py - p0[1]) < 1e-12 * vscale


def test_courant_sweep_square():
    """Bisection for dt_crit on white-noise initial data (V and omega), square packing,
    J = m d^2/6, nu = 0.3: docs/theory.md#automata-stable-time-step gives 0.763 d/c_p (= the rotational limit
    d/(sqrt(6) c_s) = 0.7637 d/c_p). Required within 3 %. Instability criterion: energy
    growth x1e3 within 3000 steps, which resolves dt_crit to ~1e-4 (growth rate ~ sqrt of
    the excess); bisection tolerance 1e-3."""
    lo, hi = critical_dt(0.5, 1.0, tol=1e-3, kind="square", nu=0.3, inertia="polygon")
    crit = 0.5 * (lo + hi)
    assert abs(crit / 0.763 - 1) < 0.03
    mat = Material.from_G_nu(1.0, 0.3, 1.0)
    s = MCASystem(mat, make_packing("square", 4, 4, 1.0, periodic=(True, True)), contacts=False)
    dt_rot = 1.0 / (np.sqrt(6.0) * mat.cs)
    assert abs(s.stable_dt(1.0) - min(1.0 / mat.cp, dt_rot)) < 1e-12
    # the default C = 0.5 is below the measured limit, and stable in practice
    c_default = s.stable_dt(0.5) * mat.cp
    assert c_default < lo
    assert not is_unstable(c_default, kind="square", nu=0.3)


@pytest.mark.parametrize("kind,inertia,ref", [("square", "disc", 0.661), ("hex_x", "polygon", 0.697)])
def test_stable_dt_formula_other_packings(kind, inertia, ref):
    """stable_dt(1) equals the rotational limit 2 sqrt(J/(2G sum q S)) for these packings at
    nu = 0.3 (docs/theory.md#automata-stable-time-step measured 0.659 / 0.695; the formula gives 0.6614 / 0.6972, and
    white noise is stable just below it and unstable 1 % above it)."""
    mat = Material.from_G_nu(1.0, 0.3, 1.0)
    s = MCASystem(mat, make_packing(kind, 4, 4, 1.0, periodic=(True, True), inertia=inertia),
                  contacts=False)
    c1 = s.stable_dt(1.0) * mat.cp
    assert abs(c1 - ref) < 1e-3
    assert not is_unstable(0.99 * c1, kind=kind, nu=0.3, inertia=inertia)
    assert is_unstable(1.01 * c1, kind=kind, nu=0.3, inertia=inertia)
