"""Uniaxial-strain compression of an elastic-plastic block: the radial-return stress path."""
import numpy as np

from helpers import read_sensors, run_inprocess

E, NU, RHO, Y, HARD = 210e9, 0.3, 7800.0, 3.0e8, 1.0e10
G = E / (2 * (1 + NU))
K = E / (3 * (1 - 2 * NU))
H = 1e-3
V = 0.05            # m/s, top velocity: rho c V = 2.3 MPa < 1 % of Y (quasi-static)


def _job(steps):
    return f"""
[time]
steps = {steps}
courant = 0.5
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = {RHO}
young = {E}
poisson = {NU}
yield_stress = {Y}
hardening = {HARD}
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, {2 * H}]
y = [0.0, {4 * H}]
cell = {H}
[grid]
viscosity_linear = 0.2      # damps the start-up ringing; q ~ 100 Pa at this strain rate
[[boundaries]]
side = "bottom"
type = "fixed"
[[boundaries]]
side = "top"
type = "velocity"
vx = 0.0
vy = {{ type = "ramp", value = {-V}, rise = 2.0e-5 }}
[[sensors]]
name = "centre"
x = {H}
y = {2 * H}
[output]
sensor_interval = 10
"""


def analytic_seq(eps):
    """von Mises equivalent stress of uniaxial strain eps (compression < 0), linear hardening."""
    e = np.abs(eps)
    e_y = Y / (2 * G)
    plastic = Y + HARD * 2 * G * (e - e_y) / (3 * G + HARD)
    return np.where(e < e_y, 2 * G * e, plastic)


def test_uniaxial_strain_stress_path(tmp_path):
    # strain to ~3.5x the yield strain; compare sigma_eq(eps) with the radial-return path,
    # eps taken from the zone's pressure (P = -K eps_vol holds in both regimes).
    sim = run_inprocess(_job(7000), tmp_path)
    ds = read_sensors(sim.out_dir)
    p = ds.pressure.values[:, 0]
    seq = ds.stress_intensity.values[:, 0]
    eps = -p / K
    assert eps.min() < -3.0 * Y / (2 * G), "did not load far enough into the plastic range"
    # The path sigma_eq(eps) of monotonic loading is rate independent, and the deviator and
    # the pressure are integrated from the same volumetric increments, so the radial return
    # must reproduce it to round-off (1e-6 Y leaves ample room; measured ~1e-13 Y).
    load = eps < -2e-5
    err = np.abs(seq[load] - analytic_seq(eps[load]))
    assert err.max() < 1e-6 * Y, f"max deviation {err.max() / Y:.2e} of Y"
    # plastic strain accumulated as predicted: d eps_p = 2G |d eps| / (3G + H)
    z = sim.grid.parts[0].zones
    eps_p = z[7, 1:, :].mean()                 # owned zones (local column 0 is a ghost)
    expect = 2 * G * (abs(eps.min()) - Y / (2 * G)) / (3 * G + HARD)
    assert abs(eps_p / expect - 1) < 1e-6, (eps_p, expect)     # same argument: round-off
