"""The time a recorded velocity belongs to.

Leapfrog velocities are half-step values: the sample taken after the step t^n -> t^{n+1}
holds v^{n+1/2}, which belongs to t^{n+1} - dt/2, while the stresses belong to t^{n+1}.
sensors.nc stamps every sample with ``time`` (t^{n+1}) and ``velocity_time``
(t^{n+1} - dt/2). Checked on a node whose velocity is prescribed by a linear ramp: the
engine evaluates a prescribed velocity at the half step, so the recorded value must be the
ramp at velocity_time exactly (to round-off), and it differs from the ramp at time by
V dt / (2 rise), which the test resolves.
"""
import numpy as np

from helpers import read_sensors, run_inprocess

V, RISE = 1.0, 1.0e-4          # ramp: v(t) = V t / RISE for t < RISE

JOB = f"""
[job]
name = "sensor_time"
[time]
steps = 40
courant = 0.5
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 0.01]
y = [0.0, 0.005]
cell = 0.001
[[boundaries]]
side = "bottom"
type = "velocity"
vx = {{ type = "ramp", value = {V!r}, rise = {RISE!r} }}
[[sensors]]
name = "bottom"
x = 0.005
y = 0.0
[output]
sensor_interval = 1
"""


def test_velocities_carry_the_half_step_time(tmp_path):
    sim = run_inprocess(JOB, tmp_path)
    ds = read_sensors(sim.out_dir)
    t = ds.time.values
    tv = ds.velocity_time.values
    dt = np.diff(np.concatenate([[0.0], t]))
    # the stamp itself: t - dt/2 of the step that ends at t (round-off of the clock sums)
    np.testing.assert_allclose(tv, t - 0.5 * dt, rtol=0, atol=1e-12 * t[-1])
    assert t[-1] < RISE                       # still on the ramp
    vx = ds.vx.sel(sensor="bottom").values
    # 1e-12 of V: the ramp evaluated at the same time, up to round-off of t/RISE
    np.testing.assert_allclose(vx, V * tv / RISE, rtol=0, atol=1e-12 * V)
    # stamped with time instead, every sample would be off by V dt / (2 RISE)
    offset = np.abs(vx - V * t / RISE)
    np.testing.assert_allclose(offset, V * 0.5 * dt / RISE, rtol=1e-6)
    assert "velocity_time" in ds.vx.attrs["comment"]
