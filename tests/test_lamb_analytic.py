"""Verification of the analytic 2D Lamb-problem reference (hpc_mca.analysis.lamb).

The checks are independent of the Cagniard-de Hoop formulas being tested wherever possible:
table values of docs/theory.md#rayleigh-waves, the Flamant static solution (both components), the Rayleigh
eigenmode H/V ratio, causality/arrival times, and a full-waveform comparison with a frequency-
wavenumber integral of the exact transform-domain solution written out in this file.
"""

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_simpson
from scipy.special import erfc, k0 as bessel_k0

from hpc_mca.analysis.lamb import (
    lamb_surface_response,
    lamb_surface_response_spread,
    rayleigh_hv_ratio,
    rayleigh_pulse_coefficients,
    rayleigh_speed,
    ricker,
    ricker_derivative,
)

CS = 1000.0
RHO = 1000.0
MU = RHO * CS * CS
F0 = 10.0  # Hz -> dominant S wavelength 100 m
DELAY = 2.0 / F0  # Ricker below 1e-15 of its peak at t <= 0


def cp_from_nu(nu, cs=CS):
    return cs * math.sqrt(2.0 * (1.0 - nu) / (1.0 - 2.0 * nu))


CP = cp_from_nu(0.25)


def src(t):
    return ricker(t, F0, DELAY)


def dsrc(t):
    return ricker_derivative(t, F0, DELAY)


def rel_l2(u, ref):
    return np.linalg.norm(u - ref) / np.linalg.norm(ref)


# ------------------------------------------------------------------------------------------
# Rayleigh wave: table of docs/theory.md#rayleigh-waves
# ------------------------------------------------------------------------------------------
TABLE = [  # nu, c_R/c_s, H/V
    (0.2, 0.91100, 0.705),
    (0.25, 0.91940, 0.681),
    (0.3, 0.92741, 0.656),
    (1.0 / 3.0, 0.93253, 0.639),
    (0.4, 0.94220, 0.603),
]


@pytest.mark.parametrize("nu,ratio,hv", TABLE)
def test_rayleigh_speed_and_hv_table(nu, ratio, hv):
    cp = cp_from_nu(nu)
    cr = rayleigh_speed(cp, CS)
    # Table is rounded to 5 decimals (rounding error <= 5e-6): 1e-5 is the tightest honest bar.
    assert abs(cr / CS - ratio) < 1e-5
    # Rayleigh equation satisfied to round-off (solver check, independent of the table).
    xi2 = (cr / CS) ** 2
    resid = (2 - xi2) ** 2 - 4 * math.sqrt(1 - (cr / cp) ** 2) * math.sqrt(1 - xi2)
    assert abs(resid) < 1e-12
    # H/V table rounded to 3 decimals (<= 5e-4): 1e-3 as asked.
    assert abs(rayleigh_hv_ratio(cp, CS) - hv) < 1e-3


def test_rayleigh_speed_exact_and_steel():
    # nu = 1/4 has the closed form c_R/c_s = sqrt(2 - 2/sqrt(3)); machine precision expected.
    assert abs(rayleigh_speed(CP, CS) / CS - math.sqrt(2 - 2 / math.sqrt(3))) < 1e-13
    # Steel of docs/theory.md#verification-problems (c_p 6020, c_s 3218 -> c_R 2984 m/s, quoted to 1 m/s).
    assert abs(rayleigh_speed(6020.0, 3218.0) - 2984.0) < 1.0


@pytest.mark.parametrize("nu", [0.2, 0.25, 0.3, 0.4])
def test_rayleigh_pole_ratio_equals_eigenmode_hv(nu):
    # The residue of u_x and the PV coefficient of u_z come from the Lamb-problem integrals,
    # the H/V ratio from the free-mode eigenvector: two different formulas that must agree.
    # Both are closed-form expressions -> round-off tolerance.
    cp = cp_from_nu(nu)
    cx, cz = rayleigh_pulse_coefficients(cp, CS, RHO)
    assert abs(abs(cx / cz) - rayleigh_hv_ratio(cp, CS)) < 1e-12


# ------------------------------------------------------------------------------------------
# Static limits (Flamant): step-like smooth ramp load
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("nu", [0.25, 0.4])
@pytest.mark.parametrize("x", [1000.0, -1000.0])
def test_flamant_static_limit(nu, x):
    cp = cp_from_nu(nu)
    ts = abs(x) / CS
    sig, t0 = 0.05 * ts, 0.3 * ts  # smooth (erf) ramp of rise time ~4 sig centred at t0

    def ramp(t):
        return 0.5 * erfc(-(t - t0) / (math.sqrt(2.0) * sig))

    t = np.array([3.0, 100.0, 200.0, 400.0, 800.0]) * ts
    ux, uz = lamb_surface_response(x, t, cp, CS, RHO, ramp, quantity="displacement",
                                   force=2.0e6, source_dt=sig / 2)
    F = 2.0e6
    # Horizontal: Flamant u_x = -F (1 - 2 nu)/(4 mu) sgn(x) (towards the load), reached exactly
    # once the body-wave part (xi < 1/c_s) and the Rayleigh step have passed (t > |x|/c_R + ramp).
    # Exercises the u_x kernel *and* the Rayleigh residue; only quadrature error remains (~1e-12).
    ux_static = -F * (1 - 2 * nu) / (4 * MU) * math.copysign(1.0, x)
    np.testing.assert_allclose(ux, ux_static, rtol=1e-8)
    # Vertical: u_z ~ F (1 - nu)/(pi mu) ln t (Flamant u_z = -F(1-nu)/(pi mu) ln r + C with the
    # quasi-static zone growing like r ~ c t).  Corrections are O(t0/t) (ramp centre, 0.3% at
    # t = 100 t_s) and O((t_s/t)^2); the 1% bar of the brief therefore holds from t = 100 t_s on.
    slope = np.diff(uz[1:]) / np.diff(np.log(t[1:]))
    k_flamant = F * (1 - nu) / (math.pi * MU)
    assert np.all(np.abs(slope / k_flamant - 1) < 1e-2)
    # ... and the error falls like 1/t (a genuine limit, not a coincidence at one time).
    err = np.abs(slope / k_flamant - 1)
    assert np.all(np.diff(err) < 0)


# ------------------------------------------------------------------------------------------
# Arrival structure / causality
# ------------------------------------------------------------------------------------------
def test_arrival_structure():
    x = 10 * CS / F0  # 10 dominant S wavelengths
    cr = rayleigh_speed(CP, CS)
    t = np.arange(0.0, 2.0 * x / CS, 1.0 / (100 * F0))
    cx, cz = rayleigh_pulse_coefficients(CP, CS, RHO)
    res = {}
    for q in ("displacement", "velocity"):
        ux, uz = lamb_surface_response(x, t, CP, CS, RHO, src, dsrc, quantity=q)
        res[q] = ux, uz
        pk = max(abs(ux).max(), abs(uz).max())
        # Causality: nothing before the P arrival of the pulse start.  The Ricker is < 1e-8 of
        # its peak for |t - delay| > 1.5/f0, hence the 1e-6 bar (observed ~1e-10).
        pre = t < x / CP + DELAY - 1.5 / F0
        assert max(abs(ux[pre]).max(), abs(uz[pre]).max()) < 1e-6 * pk
        # P onset at x/c_P: a clear signal (observed 1-5% of the peak) within half a period.
        win = np.abs(t - x / CP - DELAY) < 0.5 / F0
        assert abs(ux[win]).max() > 1e-2 * pk and abs(uz[win]).max() > 5e-3 * pk
        # S feature: the body-wave part of u_x lives on a < xi < b only, so after
        # x/c_S + pulse end u_x is exactly the Rayleigh pulse cx f(t - x/c_R) (to round-off),
        # while before x/c_S it is not.
        g = src if q == "displacement" else dsrc
        body = ux - cx * g(t - x / cr)
        post = t > x / CS + DELAY + 2.0 / F0
        assert abs(body[post]).max() < 1e-10 * pk
        assert abs(body[(t > x / CP + DELAY) & (t < x / CS + DELAY)]).max() > 1e-2 * pk
    # Rayleigh peak at x/c_R + delay: max |u_x| of the displacement (the pulse itself) and max
    # |u_z| of the velocity (derivative of the Hilbert-transformed pulse, steepest at its centre).
    # 0.5% as asked; observed 0.03% (limited by the overlapping S tail and dt = T0/100).
    t_r = x / cr + DELAY
    ux, _ = res["displacement"]
    _, vz = res["velocity"]
    assert abs(t[np.argmax(abs(ux))] - t_r) < 5e-3 * t_r
    assert abs(t[np.argmax(abs(vz))] - t_r) < 5e-3 * t_r


def test_symmetry_and_linearity():
    t = np.linspace(0.0, 0.6, 400)
    ux1, uz1 = lamb_surface_response(200.0, t, CP, CS, RHO, src, dsrc, force=3.0)
    ux2, uz2 = lamb_surface_response(-200.0, t, CP, CS, RHO, src, dsrc, force=1.5)
    # u_x odd and u_z even in x, both linear in the force: exact up to round-off.
    np.testing.assert_allclose(ux1, -2.0 * ux2, atol=1e-14 * abs(ux1).max())
    np.testing.assert_allclose(uz1, 2.0 * uz2, atol=1e-14 * abs(uz1).max())


def test_velocity_is_derivative_of_displacement():
    # Two different source callables (f and df/dt) through the same kernels; the time integral
    # of the velocity (cumulative Simpson, error ~ (w dt)^4 ~ 1e-7 at 200 samples per period)
    # must give the displacement.  Bar 1e-5 of the peak (brief asks 1e-3).
    x = 400.0
    t = np.arange(0.0, x / rayleigh_speed(CP, CS) + 2 * DELAY, 1.0 / (200 * F0))
    dx, dz = lamb_surface_response(x, t, CP, CS, RHO, src, quantity="displacement")
    vx, vz = lamb_surface_response(x, t, CP, CS, RHO, src, dsrc, quantity="velocity")
    for d, v in ((dx, vx), (dz, vz)):
        integ = cumulative_simpson(v, x=t, initial=0.0)
        assert abs(integ - d).max() < 1e-5 * abs(d).max()


def test_quadrature_converged_for_coarse_sampling():
    # Accuracy target of the brief: 0.1% L2 for lambda_s >= |x|/10.  Here |x| = 10 lambda_s and
    # t has only 10 samples per dominant period (the default quadrature scale); compare with a
    # run whose panels are 40x finer.  Observed ~1e-10; bar 1e-6, far below the 1e-3 target.
    x = 10 * CS / F0
    t = np.arange(0.0, x / rayleigh_speed(CP, CS) + 2 * DELAY, 1.0 / (10 * F0))
    u = lamb_surface_response(x, t, CP, CS, RHO, src, dsrc)
    ref = lamb_surface_response(x, t, CP, CS, RHO, src, dsrc, source_dt=(t[1] - t[0]) / 40)
    for c in range(2):
        assert rel_l2(u[c], ref[c]) < 1e-6


# ------------------------------------------------------------------------------------------
# Independent full-waveform check: frequency-wavenumber integral
# ------------------------------------------------------------------------------------------
def fk_surface_response(x, t, cp, cs, rho, fun, fmax, pad=4, eps_t=6.0, kfac=40.0, dkfac=6.0):
    """Surface (u_x, u_z) from the exact f-k solution, fields ~ exp(i k x - i w t).

    Free surface with sigma_zz = -F f(t) delta(x), sigma_xz = 0 gives (derived with P/SV
    potentials, nu_p = sqrt(k^2 - w^2/cp^2), nu_s likewise, S = 2k^2 - ks^2,
    R = S^2 - 4 k^2 nu_p nu_s):
        u_z(k, w) = -F ks^2 nu_p / (mu R),    u_x(k, w) = -i k F (S - 2 nu_p nu_s) / (mu R).
    Complex frequency w + i eps moves the Rayleigh pole and branch points off the real k axis
    (time series recovered with exp(eps t)); the k-integrals are plain trapezoid sums on a grid
    much finer than eps/cp (spectrally accurate), after subtracting the static 1/|k| and 1/k
    behaviours whose transforms are known (K_0 and exp terms).  Unit force.
    """
    nu = (cp**2 - 2 * cs**2) / (2 * (cp**2 - cs**2))
    mu = rho * cs * cs
    dt = t[1] - t[0]
    n = pad * t.size
    tt = t[0] + dt * np.arange(n)
    eps = eps_t / (n * dt)
    X = abs(x)
    k0 = 1.0 / X
    damp = np.exp(-eps * (tt - t[0]))
    spec = np.fft.rfft(fun(tt) * damp)
    om = 2 * np.pi * np.fft.rfftfreq(n, dt)
    gz = np.zeros(om.size, complex)
    gx = np.zeros(om.size, complex)
    for i in np.nonzero(om <= 2 * np.pi * fmax)[0]:
        w = om[i] + 1j * eps
        dk = eps / (cp * dkfac)
        k = np.arange(0.0, kfac * (abs(w) / cs + k0), dk)
        k2 = k * k
        ks2 = (w / cs) ** 2
        vp = np.sqrt(k2 - (w / cp) ** 2)
        vs = np.sqrt(k2 - ks2)
        s = 2 * k2 - ks2
        r = s * s - 4 * k2 * vp * vs
        hz = -ks2 * vp / (mu * r) - (1 - nu) / (mu * np.sqrt(k2 + k0 * k0))
        hx = k * (s - 2 * vp * vs) / (mu * r) + (1 - 2 * nu) / (2 * mu) * k / (k2 + k0 * k0)
        cz = hz * np.cos(k * X)
        cx = hx * np.sin(k * X)
        gz[i] = dk * (cz.sum() - 0.5 * cz[0]) / np.pi + (1 - nu) / (np.pi * mu) * bessel_k0(k0 * X)
        gx[i] = np.sign(x) * (dk * (cx.sum() - 0.5 * cx[0]) / np.pi
                              - (1 - 2 * nu) / (4 * mu) * math.exp(-k0 * X))
    uz = np.fft.irfft(np.conj(gz) * spec, n) / damp
    ux = np.fft.irfft(np.conj(gx) * spec, n) / damp
    return ux[: t.size], uz[: t.size]


@pytest.mark.parametrize("x,nu", [(200.0, 0.25), (-400.0, 0.25), (300.0, 0.4)])
def test_waveform_against_fk_integral(x, nu):
    # Ricker velocity at 2-4 dominant S wavelengths.  The f-k reference itself is accurate to
    # ~1e-6 with these grids (error set by dk vs eps/cp and the k cut-off; with kfac=80,
    # dkfac=10, pad=6, eps_t=8 the two agree to <= 3e-10 for all three cases, so the
    # Cagniard result is much better than that).  1e-5 relative L2 keeps a 10x margin over the
    # reference's own error and is 100x tighter than the 0.1% accuracy target.
    cp = cp_from_nu(nu)
    t = np.linspace(0.0, abs(x) / rayleigh_speed(cp, CS) + DELAY + 2.0 / F0, 600)
    ux, uz = lamb_surface_response(x, t, cp, CS, RHO, src, dsrc, source_end=DELAY + 2.0 / F0)
    fx, fz = fk_surface_response(x, t, cp, CS, RHO, dsrc, fmax=6.5 * F0)
    assert rel_l2(ux, fx) < 1e-5
    assert rel_l2(uz, fz) < 1e-5


# ------------------------------------------------------------------------------------------
# Spread load, API
# ------------------------------------------------------------------------------------------
def test_spread_superposition():
    t = np.linspace(0.0, 0.6, 300)
    h = 5.0
    offs, wts = (-h, 0.0, h), (0.25, 0.5, 0.25)
    sx, sz = lamb_surface_response_spread(200.0, t, CP, CS, RHO, src, dsrc, offsets=offs,
                                          weights=wts)
    ex = np.zeros_like(t)
    ez = np.zeros_like(t)
    for o, w in zip(offs, wts):
        ux, uz = lamb_surface_response(200.0 - o, t, CP, CS, RHO, src, dsrc)
        ex += w * ux
        ez += w * uz
    # Pure superposition: identical operations -> round-off.
    np.testing.assert_allclose(sx, ex, atol=1e-14 * abs(ex).max())
    np.testing.assert_allclose(sz, ez, atol=1e-14 * abs(ez).max())
    # A 1/4-1/2-1/4 spread is a second-order smoothing, u_spread - u_point ~ (h^2/4) u_xx
    # + O(h^4): halving h must divide the difference by 4 (to within 5%, the O(h^2) relative
    # size of the next term at (k h)^2 ~ 0.1).
    px, pz = lamb_surface_response(200.0, t, CP, CS, RHO, src, dsrc)
    d = []
    for hh in (4.0, 2.0):
        qx, qz = lamb_surface_response_spread(200.0, t, CP, CS, RHO, src, dsrc,
                                              offsets=(-hh, 0.0, hh), weights=wts)
        d.append((rel_l2(qx, px), rel_l2(qz, pz)))
    for c in range(2):
        assert 0 < d[1][c] < 0.05
        assert abs(d[0][c] / d[1][c] - 4.0) < 0.2


def test_input_validation():
    t = np.linspace(0.0, 0.5, 50)
    with pytest.raises(ValueError):
        lamb_surface_response(0.0, t, CP, CS, RHO, src, dsrc)
    with pytest.raises(ValueError):
        lamb_surface_response(100.0, t, CP, CS, RHO, src)  # velocity needs the derivative
    with pytest.raises(ValueError):
        lamb_surface_response(100.0, t, CS, CP, RHO, src, dsrc)  # cs > cp
    with pytest.raises(ValueError):
        lamb_surface_response(100.0, t, CP, CS, RHO, src, dsrc, quantity="stress")
    with pytest.raises(ValueError):
        lamb_surface_response_spread(100.0, t, CP, CS, RHO, src, dsrc)
