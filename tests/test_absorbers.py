"""Damping layers ([[absorbers]]): a plane pulse that reaches one is not sent back, the
static load passes through it, and it works the same on grid nodes and on automata."""
import os
import re
import sys

import numpy as np
import pytest

from helpers import ROOT, read_sensors, run_inprocess

sys.path.insert(0, os.path.join(ROOT, "tools"))
from interface_jobs import CP, CS, NU, RHO, plane_wave_job, pulse  # noqa: E402

H = 1e-3
L = 200 * H                # each half of the strip; the "far" sensor is 0.5 L below the top
ZPW = 20                   # zones per pulse width
THICK = 75 * H             # absorber: ~3 dominant wavelengths (25.7 zones each)


def _job(kind, absorber, rate=None):
    text = plane_wave_job("P", 1, ZPW, "y", (kind, kind), length=200, width=4, h=H)
    # one block over the whole strip (two mca blocks would not be bonded to each other)
    text = re.sub(r'\[\[blocks\]\]\nname = "far".*?cell = [^\n]*\n', "", text, flags=re.S)
    text = text.replace(f"y = [0.0, {L!r}]", f"y = [0.0, {2 * L!r}]")
    assert text.count("[[blocks]]") == 1
    c, f, delay = pulse("P", ZPW, H)
    end = 2.9 * L / c + 3.0 / f             # incident + reflection at the far sensor
    text = re.sub(r"^end = .*$", f"end = {end!r}", text, count=1, flags=re.M)
    if absorber:
        # velocity damping alpha attenuates a wave's amplitude at alpha/2 in time (half of
        # its energy is kinetic): the round trip through the layer keeps
        # exp(-2 int alpha/2 ds / c) = exp(-rate THICK / (3 c)) = e^-4 = 1.8 %
        rate = rate if rate is not None else 12.0 * CP / THICK
        text += f'\n[[absorbers]]\nside = "top"\nthickness = {THICK!r}\nrate = {rate!r}\n'
    return text


def _incident_reflected(tmp_path, kind, absorber):
    sim = run_inprocess(_job(kind, absorber), tmp_path, out=f"{kind}_{absorber}")
    ds = read_sensors(sim.out_dir)
    t = ds.time.values
    v = ds.vy.values[:, list(ds.sensor_name.values).index("far")]
    c, f, delay = pulse("P", ZPW, H)
    t_inc = 1.5 * L / c + delay                # the far sensor is 1.5 L from the source
    t_ref = 2.5 * L / c + delay                # ... and 0.5 L below the top
    half = 1.2 / f                             # the Ricker pulse lasts ~ +-1.2/f
    inc = np.abs(v[np.abs(t - t_inc) < half]).max()
    ref = np.abs(v[np.abs(t - t_ref) < half]).max()
    return inc, ref


@pytest.mark.parametrize("kind", ["grid", "mca"])
def test_absorber_takes_the_reflection_out(tmp_path, kind):
    inc0, ref0 = _incident_reflected(tmp_path, kind, absorber=False)
    inc1, ref1 = _incident_reflected(tmp_path, kind, absorber=True)
    # without it the free top sends the pulse back whole (velocity doubles at a free end,
    # the reflected pulse equals the incident one): the measure sees a reflection of ~1,
    # less the grid's linear viscosity (or the lattice dispersion of the automata) over
    # the extra L: measured 0.95 (grid), 0.92 (MCA)
    assert ref0 / inc0 == pytest.approx(1.0, abs=0.1)
    # with it: the round-trip attenuation e^-4 (the quadratic taper over 3 wavelengths
    # reflects much less: at rate 2, 4, 6, 9 c/THICK the grid gives 0.48, 0.25, 0.13, 0.052
    # against e^(-2/3, -4/3, -2, -3) = 0.51, 0.26, 0.14, 0.050); 20 % covers the viscosity
    # and dispersion of the incident pulse (see above)
    assert ref1 / inc0 == pytest.approx(np.exp(-4.0), rel=0.2), ref1 / inc1
    # the layer is above the sensor: the incident pulse is untouched
    assert inc1 == pytest.approx(inc0, rel=1e-6)


def _column(end, n, kind="grid"):
    """Job text head of a steel column 4 x n cells (h = H), periodic in x, run to ``end``."""
    return f"""
[time]
end = {end!r}
courant = 0.5
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = {RHO!r}
young = 210e9
poisson = {NU!r}
[[blocks]]
kind = "{kind}"
material = "steel"
x = [0.0, {4 * H!r}]
y = [0.0, {n * H!r}]
cell = {H!r}"""


def test_absorber_leaves_the_static_load(tmp_path):
    # a column pressed at P on top with a fixed bottom rings for ever without damping; with
    # an absorber along the fixed bottom it settles to the static state, in which uniaxial
    # strain gives the mean pressure p = P (1 + nu) / (3 (1 - nu)) everywhere
    P = 1.0e8
    n = 60
    text = _column(40 * n * H / CP, n) + f"""
[[boundaries]]
side = "bottom"
type = "fixed"
[[boundaries]]
side = "top"
type = "traction"
ty = {{ type = "ramp", value = {-P!r}, rise = {2 * n * H / CP!r} }}
[[absorbers]]
side = "bottom"
thickness = {n / 2 * H!r}
rate = {6.0 * CP / (n / 2 * H)!r}
[[sensors]]
name = "mid"
x = {2 * H!r}
y = {0.75 * n * H!r}
"""
    ds = read_sensors(run_inprocess(text, tmp_path).out_dir)
    p = ds.pressure.values[:, 0]
    expect = P * (1 + NU) / (3 * (1 - NU))
    # after 40 transit times the ringing has decayed by orders of magnitude; what is left
    # of the load ramp's ring is well below 1 % (measured < 0.1 %)
    assert p[-1] == pytest.approx(expect, rel=0.01)
    # and the absorber did not hold the column still: the mean pressure is the full load
    assert np.abs(p[-len(p) // 10:] - expect).max() < 0.01 * expect


@pytest.mark.parametrize("kind", ["grid", "mca"])
@pytest.mark.parametrize("vref", ["drive", "zero"])
def test_absorber_on_a_driven_side_damps_towards_its_reference(tmp_path, vref, kind):
    # a column whose top row is driven at vx = V (bottom free, periodic x) rings in shear for
    # ever without damping. A top absorber whose reference is the drive's velocity lets it
    # settle to rigid sliding at V with no shear stress left. An absorber that relaxes
    # towards zero drags the layer instead: in steady sliding the shear stress at depth s
    # below the top carries the drag of the layer below s,
    #   sigma_xy(s) = rho V int_s^T rate (1 - u/T)^2 du = rho V rate T (1 - s/T)^3 / 3,
    # so a sensor at s = T/2 reads the von Mises value sqrt(3) rho V rate T / 24.
    V = 1.0
    n = 60
    T = 0.75 * n * H          # the slowest mode has its velocity node at the driven top:
    rate = 6.0 * CS / T       # a thick layer damps it in ~10 transits (modal rate ~ T^3)
    ref = '\nvx = { type = "ramp", value = 1.0, rise = %r }' % (2 * n * H / CS)
    text = _column(40 * n * H / CS, n, kind) + f"""
[[boundaries]]
side = "top"
type = "velocity"
vx = {{ type = "ramp", value = {V!r}, rise = {2 * n * H / CS!r} }}
[[absorbers]]
side = "top"
thickness = {T!r}
rate = {rate!r}{ref if vref == "drive" else ""}
[[sensors]]
name = "bottom"
x = {2 * H!r}
y = 0.0
[[sensors]]
name = "in_layer"
x = {2 * H!r}
y = {n * H - T / 2!r}
"""
    ds = read_sensors(run_inprocess(text, tmp_path).out_dir)
    late = slice(-len(ds.time) // 10, None)
    vx_bottom = ds.vx.values[late, 0]
    sig = ds.stress_intensity.values[late, 1]
    # after 40 shear transit times the ring of the start-up ramp has decayed far below 1 %
    assert np.abs(vx_bottom - V).max() < 0.01 * V
    drag = np.sqrt(3.0) * RHO * V * rate * T / 24.0
    if vref == "drive":
        # what is left of the shear is the decayed ring (< 1 % of the drag scale)
        assert sig.max() < 0.01 * drag
    else:
        # sensor and nodes at the same depth; the nodal sampling of the cubic profile
        # (45 zones over the layer) is exact to O((h/T)^2) ~ 0.05 %, the ring < 1 %
        assert sig.mean() == pytest.approx(drag, rel=0.02)
