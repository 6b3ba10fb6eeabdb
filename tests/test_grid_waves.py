"""Grid verification against analytic values: plane-wave speeds and energy conservation."""
import numpy as np
import pytest

from helpers import read_sensors, run_inprocess, xcorr_lag

E, NU, RHO = 210e9, 0.3, 7800.0
G = E / (2 * (1 + NU))
K = E / (3 * (1 - 2 * NU))
CP = np.sqrt((K + 4 * G / 3) / RHO)     # plane strain: 6020.2 m/s
CS = np.sqrt(G / RHO)                  # 3217.9 m/s
H = 1e-3


def column_job(component, freq, ny=400, steps=None, end=None, y1=100, y2=300, courant=0.5):
    """Periodic-x strip 4 zones wide, Ricker velocity on the bottom, sensors at two heights."""
    span = f"steps = {steps}" if steps else f"end = {end}"
    other = "vx = 0.0" if component == "vy" else "vy = 0.0"
    return f"""
[time]
{span}
courant = {courant}
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = {RHO}
young = {E}
poisson = {NU}
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, {4 * H}]
y = [0.0, {ny * H}]
cell = {H}
[[boundaries]]
side = "bottom"
type = "velocity"
{component} = {{ type = "ricker", amplitude = 1.0e-3, frequency = {freq}, delay = {1.5 / freq} }}
{other}
[[sensors]]
name = "low"
x = {2 * H}
y = {y1 * H}
[[sensors]]
name = "high"
x = {2 * H}
y = {y2 * H}
"""


@pytest.mark.parametrize("wave,component,speed", [("P", "vy", CP), ("S", "vx", CS)])
def test_plane_wave_speed(tmp_path, wave, component, speed):
    # dominant wavelength 40 zones: the grid's phase error there is ~-0.05 % (docs/theory.md
    # §2.6), far inside the 0.5 % bar; the pulse must pass the upper sensor before the
    # reflection from the top (y = 400 h) comes back.
    freq = speed / (40 * H)
    t_end = (300 * H) / speed + 3.0 / freq
    sim = run_inprocess(column_job(component, freq, end=t_end), tmp_path)
    ds = read_sensors(sim.out_dir)
    t = ds.time.values
    # the stable step follows the (slightly strained) geometry: resample on a uniform
    # grid for the cross-correlation (linear interpolation error ~ (dt/T)^2 ~ 1e-4)
    dt = 0.25 * (t[1] - t[0])
    tu = np.arange(t[0], t[-1], dt)
    rec = np.stack([np.interp(tu, t, ds[component].values[:, s]) for s in (0, 1)], axis=1)
    lag = xcorr_lag(rec[:, 0], rec[:, 1], dt)
    measured = 200 * H / lag
    err = measured / speed - 1.0
    assert abs(err) < 5e-3, f"{wave}: measured {measured:.2f} m/s vs {speed:.2f} ({err:+.3%})"
    # P and S decouple in a linear plane wave; the transverse component is only the
    # second-order geometric coupling, ~ strain * c_s/c_p ~ 2e-7 at 1 mm/s amplitude
    cross = ds["vx" if component == "vy" else "vy"].values
    assert np.abs(cross).max() < 1e-5 * np.abs(rec).max()


def test_energy_conserved_over_5000_steps(tmp_path):
    # elastic, no artificial viscosity, no hourglass viscosity: leapfrog energy oscillates
    # by O((omega dt)^2) but does not drift; the bar is 0.1 % over 5000 steps after the
    # source has stopped (bottom then fixed, top free: no work done on the body).
    freq = CP / (40 * H)
    sim = run_inprocess(column_job("vy", freq, ny=200, steps=5400, y2=150), tmp_path)
    hist = np.array(sim.energy_history)            # step, t, KE, IE, W
    t_src_end = 3.0 / freq                          # Ricker negligible (<1e-7) after 2*delay
    after = hist[hist[:, 1] > t_src_end]
    assert len(after) > 90 and after[-1, 0] - after[0, 0] >= 5000
    total = after[:, 2] + after[:, 3]
    drift = np.abs(total - total[0]).max() / total[0]
    assert drift < 1e-3, f"energy drift {drift:.2e}"
    # the energy exchange is real: kinetic and internal energy both carry a sizable share
    assert after[:, 2].min() > 0.1 * total[0] and after[:, 3].min() > 0.1 * total[0]
    # and the work done by the source equals the energy in the body (balance of the run)
    assert abs(total[-1] - after[-1, 4]) < 1e-3 * total[-1]
