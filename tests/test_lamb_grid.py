"""jobs/lamb_grid.toml: P, S and Rayleigh arrivals on the Wilkins grid within 2 % of theory."""
import os

import numpy as np
import pytest

from helpers import ROOT, read_sensors, run_inprocess, xcorr_lag

JOB = os.path.join(ROOT, "jobs", "lamb_grid.toml")


def _speeds(job):
    m = job.materials[0]
    cp, cs = m.cp, m.cs
    from hpc_mca.analysis.lamb import rayleigh_speed
    return cp, cs, rayleigh_speed(cp, cs)


def _window(t, rec, t_centre, half, dt):
    """Tukey-tapered segment of ``rec`` on a uniform grid around ``t_centre``."""
    tu = np.arange(t_centre - half, t_centre + half, dt)
    seg = np.interp(tu, t, rec)
    n = len(seg)
    taper = np.ones(n)
    m = n // 5
    ramp = 0.5 * (1 - np.cos(np.pi * np.arange(m) / m))
    taper[:m] = ramp
    taper[-m:] = ramp[::-1]
    return tu[0], seg * taper


def _apparent_speed(t, rec1, rec2, d1, d2, speed, delay, half, dt):
    """Speed from the delay between two receivers, windows centred on the theory."""
    s1, w1 = _window(t, rec1, delay + d1 / speed, half, dt)
    s2, w2 = _window(t, rec2, delay + d2 / speed, half, dt)
    lag = (s2 - s1) + xcorr_lag(w1, w2, dt)
    return (d2 - d1) / lag


@pytest.fixture(scope="module")
def lamb_run(tmp_path_factory):
    with open(JOB) as f:
        text = f.read()
    sim = run_inprocess(text, tmp_path_factory.mktemp("lamb"))
    return sim, read_sensors(sim.out_dir)


F0, DELAY, H, LOAD = 1.25e5, 1.2e-5, 1e-3, 1.0e8     # as in jobs/lamb_grid.toml


def _analytic_surface(job, t, x):
    """Analytic surface velocity (vx, vy; y up) for the job's load: a line force
    2 h * LOAD * ricker spread 1/4, 1/2, 1/4 over three nodes (the symmetric half job)."""
    from hpc_mca.analysis.lamb import lamb_surface_response_spread, ricker, ricker_derivative
    m = job.materials[0]
    ux, uz = lamb_surface_response_spread(
        x, t, m.cp, m.cs, m.density, lambda s: ricker(s, F0, DELAY),
        source_derivative=lambda s: ricker_derivative(s, F0, DELAY), quantity="velocity",
        force=2 * H * LOAD, offsets=[-H, 0.0, H], weights=[0.25, 0.5, 0.25])
    return ux, -uz            # z points down in the analytic solution


def test_lamb_arrivals_within_2_percent(lamb_run):
    # 2 % bar on arrival times t = X/c. Surface P and Rayleigh: lag of the grid record
    # behind the analytic Lamb solution (hpc_mca.analysis.lamb) in a window around each
    # arrival. The grid's Rayleigh pulse is ~1 % late at 26 zones per S wavelength
    # (dispersion ~ (h/lambda)^2, docs/theory.md#lamb-problem), the P arrival ~0.5 %. S: on the surface
    # it hides under the Rayleigh pulse, so it is timed between two sensors on the
    # 45-degree ray below the source, where P and S are separated.
    sim, ds = lamb_run
    cp, cs, cr = _speeds(sim.job)
    t = ds.time.values
    dt = 0.25 * (t[1] - t[0])
    for s, x in enumerate((0.08, 0.16)):
        vx_a, vy_a = _analytic_surface(sim.job, t, x)
        for name, c, num, ana, half in (("P", cp, ds.vy.values[:, s], vy_a, 0.8),
                                        ("Rayleigh", cr, ds.vy.values[:, s], vy_a, 1.0),
                                        ("Rayleigh (vx)", cr, ds.vx.values[:, s], vx_a, 1.0)):
            t_arr = x / c
            s1, w_ana = _window(t, ana, DELAY + t_arr, half / F0, dt)
            s2, w_num = _window(t, num, DELAY + t_arr, half / F0, dt)
            err = xcorr_lag(w_ana, w_num, dt) / t_arr
            assert abs(err) < 0.02, f"{name} at x = {x} m: arrival off by {err:+.2%}"
    vx, vy = ds.vx.values, ds.vy.values
    vt = (vx[:, 2:4] + vy[:, 2:4]) / np.sqrt(2)          # e_t = (sin 45, cos 45)
    c = _apparent_speed(t, vt[:, 0], vt[:, 1], 0.08, 0.16, cs, DELAY, 0.7 / F0, dt)
    assert abs(c / cs - 1) < 0.02, f"S: {c:.1f} vs {cs:.1f} m/s"
    vr = (vx[:, 2:4] - vy[:, 2:4]) / np.sqrt(2)          # e_r = (cos 45, -sin 45)
    c = _apparent_speed(t, vr[:, 0], vr[:, 1], 0.08, 0.16, cp, DELAY, 0.7 / F0, dt)
    assert abs(c / cp - 1) < 0.02, f"P on the ray: {c:.1f} vs {cp:.1f} m/s"


def test_lamb_grid_amplitude_matches_analytic(lamb_run):
    # the load prefactor and sign: the peak surface velocity before the Rayleigh pulse has
    # fully dispersed matches the analytic one within 10 % (the grid's Rayleigh pulse is
    # slightly broadened at 26 zones per S wavelength), and the records correlate > 0.9
    sim, ds = lamb_run
    t = ds.time.values
    vx_a, vy_a = _analytic_surface(sim.job, t, 0.08)
    num = ds.vy.values[:, 0]
    assert abs(np.abs(num).max() / np.abs(vy_a).max() - 1) < 0.10
    corr = np.dot(num, vy_a) / np.sqrt(np.dot(num, num) * np.dot(vy_a, vy_a))
    assert corr > 0.9, corr


def test_lamb_rayleigh_is_the_dominant_surface_pulse(lamb_run):
    # Lamb's problem in 2D: the Rayleigh pulse does not decay geometrically while body
    # waves decay as r^-1/2, so on the surface it dominates and keeps its amplitude
    # between the receivers (within 15 %: grid dispersion and hourglass damping).
    sim, ds = lamb_run
    t = ds.time.values
    vy = ds.vy.values
    cp, cs, cr = _speeds(sim.job)
    delay = DELAY
    peaks = []
    for s, x in enumerate((0.08, 0.16)):
        ta = delay + x / cr
        win = (t > ta - 1.2e-5) & (t < ta + 1.2e-5)
        peaks.append(np.abs(vy[win, s]).max())
        early = t < delay + x / cp - 1.0e-5
        assert np.abs(vy[early, s]).max() < 1e-3 * peaks[-1]   # causality: nothing before P
    assert abs(peaks[1] / peaks[0] - 1) < 0.15
