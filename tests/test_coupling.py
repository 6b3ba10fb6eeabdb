"""Grid-MCA coupling: the joint is (nearly) invisible to plane waves, conserves energy and is
decomposition independent. Jobs from tools/interface_jobs.py (PHYSICS.md 3.4, 4.4)."""
import os
import sys

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from helpers import ROOT, read_sensors, run_cli, run_inprocess

sys.path.insert(0, os.path.join(ROOT, "tools"))
from interface_jobs import plane_wave_job, pulse  # noqa: E402

H = 1e-3
L = 200           # zones of each half


def _records(tmp_path, name, **kw):
    sim = run_inprocess(plane_wave_job(**kw), tmp_path, out=name)
    return sim, read_sensors(sim.out_dir)


def reflection(ds, wave, comp, zones_per_width, source_zones=L):
    """max |v| in the window of the interface echo at the 'incident' sensor (L/2 before the
    interface) / max |v| of the incident pulse there. Nothing else reaches that sensor in
    the window: the far end's echo comes 2L later."""
    c, f, delay = pulse(wave, zones_per_width, H)
    t = ds.time.values
    v = ds[comp].values[:, 0]
    s_inc = 0.5 * source_zones * H
    inc = np.abs(t - (delay + s_inc / c)) < 2 / f
    echo = np.abs(t - (delay + 1.5 * source_zones * H / c)) < 2 / f
    return np.abs(v[echo]).max() / np.abs(v[inc]).max()


# Bars (issue 4): < 1 % of the incident at 20 zones per pulse width, < 0.5 % for automata
# equal to the grid step. Expected from PHYSICS.md 3.4 (20 h per dominant wavelength) scaled
# by R ~ (kh)^2 to 25.65 h per wavelength: P 0.24 / 0.44 / 0.48 %, S 0.35 / 0.30 / 0.42 %.
@pytest.mark.parametrize("wave,comp", [("P", "vy"), ("S", "vx")])
@pytest.mark.parametrize("n_sub", [1, 2, 3])
def test_horizontal_interface_reflection(tmp_path, wave, comp, n_sub):
    _, ds = _records(tmp_path, "o", wave=wave, n_sub=n_sub, axis="y", kinds=("grid", "mca"))
    r = reflection(ds, wave, comp, 20)
    bar = 0.005 if n_sub == 1 else 0.01
    assert r < bar, f"{wave}, N={n_sub}: reflected {r:.3%} of the incident"
    assert r > 1e-4          # a joint that reflects nothing at all would be suspicious


@pytest.mark.parametrize("wave,comp,axis,kinds", [
    ("P", "vy", "y", ("mca", "grid")), ("S", "vx", "y", ("mca", "grid")),
    ("P", "vx", "x", ("grid", "mca")), ("S", "vy", "x", ("grid", "mca")),
    ("P", "vx", "x", ("mca", "grid"))])
def test_other_directions_and_vertical_interface(tmp_path, wave, comp, axis, kinds):
    # MCA -> grid and the vertical interface (rollers on the long sides keep the wave
    # plane): same construction, same bar as grid -> MCA with N = 1
    _, ds = _records(tmp_path, "o", wave=wave, n_sub=1, axis=axis, kinds=kinds)
    r = reflection(ds, wave, comp, 20)
    assert r < 0.005, f"{wave} {axis} {kinds}: reflected {r:.3%}"


def test_reflection_falls_as_resolution_doubles(tmp_path):
    # R ~ (kh)^2 (PHYSICS.md 4.4): doubling the pulse width should cut R by ~4; an R that
    # does not fall would signal a mass or weight error at the interface. Bar: > 3.
    rs = []
    for zpw in (20, 40):
        _, ds = _records(tmp_path, f"o{zpw}", wave="P", n_sub=1, zones_per_width=zpw,
                         length=2 * L if zpw == 40 else L)
        rs.append(reflection(ds, "P", "vy", zpw, source_zones=2 * L if zpw == 40 else L))
    assert rs[0] / rs[1] > 3.0, rs


@pytest.mark.parametrize("wave,comp", [("P", "vy"), ("S", "vx")])
def test_transmitted_pulse_matches_pure_grid(tmp_path, wave, comp):
    # sensor 2 zones into the MCA vs the same point of a pure-grid run with the same step
    # (the hybrid step is MCA-limited: 0.4 * 0.7638 h/c_p; Courant number changes the grid
    # dispersion, so the reference uses it too). L2 over the pulse window, bar 1 %; what is
    # left is the impedance mismatch (R ~ 0.3 %) and 2 zones of MCA-vs-grid dispersion.
    _, a = _records(tmp_path, "hyb", wave=wave, n_sub=1, kinds=("grid", "mca"))
    _, b = _records(tmp_path, "ref", wave=wave, n_sub=1, kinds=("grid", "grid"),
                    courant=0.4 * 0.76376)
    c, f, delay = pulse(wave, 20, H)
    t0 = delay + (L + 2) * H / c
    tt = np.linspace(t0 - 2 / f, t0 + 2 / f, 400)
    va = CubicSpline(a.time.values, a[comp].values[:, 2])(tt)
    vb = CubicSpline(b.time.values, b[comp].values[:, 2])(tt)
    err = np.sqrt(np.sum((va - vb) ** 2) / np.sum(vb ** 2))
    assert err < 0.01, f"{wave}: transmitted L2 misfit {err:.2%}"


@pytest.mark.parametrize("n_sub", [1, 2])
def test_hybrid_energy_balance(tmp_path, n_sub):
    # leapfrog on both sides with the consistent interface masses: the total energy (grid
    # kinetic + internal, MCA kinetic + pair work, coupled automata counted once) equals
    # the work done by the source at every check, through the crossing and the
    # reflections at both ends. Bar 1e-3 of the energy (measured ~1e-7).
    text = plane_wave_job(wave="P", n_sub=n_sub, kinds=("grid", "mca"), length=100)
    c, f, delay = pulse("P", 20, H)
    text = text.replace(f"end = {(1.6 * 100 * H) / c + 3.0 / f!r}", f"end = {5.0 * 100 * H / c!r}")
    sim = run_inprocess(text, tmp_path)
    hist = np.array(sim.energy_history)
    late = hist[hist[:, 1] > 3 * delay]
    assert late[-1, 1] > 4.5 * 100 * H / c           # crossed, reflected at the far end
    total = late[:, 2] + late[:, 3]
    err = np.abs(total - late[:, 4]).max() / late[:, 4].max()
    assert err < 1e-3, err


@pytest.mark.mpi
def test_coupled_run_bitwise_identical_on_1_2_3_ranks(tmp_path):
    # 12 zones wide so that 3 strips are wider than the MCA ghost layer (h + skin)
    job = tmp_path / "cpl.toml"
    job.write_text(plane_wave_job(wave="P", n_sub=2, kinds=("grid", "mca"), width=12,
                                  length=60, steps=500))
    states = []
    for n in (1, 2, 3):
        dump = tmp_path / f"s{n}.npz"
        res = run_cli(["run", str(job), "--out", str(tmp_path / f"o{n}"), "--dump-state",
                       str(dump)], ranks=n, cwd=tmp_path)
        assert res.returncode == 0, res.stderr
        states.append(np.load(dump))
    for st in states[1:]:
        for k in states[0].files:
            assert np.array_equal(st[k], states[0][k]), k


@pytest.mark.parametrize("n_sub", [2, 3])
def test_subcycling(tmp_path, n_sub):
    # N MCA sub-steps per grid step with d = h/N: the grid takes N x fewer steps. The coupled
    # automata move kinematically between grid steps and return the time-averaged force, a
    # staggered drive instead of the symplectic joint (PHYSICS.md 3.3): measured R 1.4 / 1.9 %
    # (vs 0.44 / 0.48 % without) and an energy error 0.3 / 0.5 %. Bars: R < 2.5 %, energy
    # balance within 1 %, and the step count really divided by N.
    text = plane_wave_job(wave="P", n_sub=n_sub, kinds=("grid", "mca"), courant=0.5)
    plain = run_inprocess(text, tmp_path, out="plain")
    sub = run_inprocess(text.replace("contacts = false",
                                     f"contacts = false\nsubsteps = {n_sub}"), tmp_path,
                        out="sub")
    assert abs(plain.step / sub.step - n_sub) < 0.01 * n_sub
    r = reflection(read_sensors(sub.out_dir), "P", "vy", 20)
    assert r < 0.025, r
    c, f, delay = pulse("P", 20, H)
    hist = np.array(sub.energy_history)
    late = hist[hist[:, 1] > 3 * delay]
    err = np.abs(late[:, 2] + late[:, 3] - late[:, 4]).max() / late[:, 4].max()
    assert err < 0.01, err


def test_oblique_incidence_converts_little_p_to_s(tmp_path):
    # a P pulse train at 30 degrees (periodic along x, one velocity boundary per bottom node)
    # onto the horizontal joint, hybrid minus pure grid with the same step at 3 sensors in
    # the grid 50 zones below the joint: all the interface sends back (reflected P and
    # converted S, which arrives later: window 105..205 zones of travel after the incident)
    # must stay below 1 % of the incident, the S-polarised part in the S window too.
    # Measured 0.3-0.5 %.
    import math
    from interface_jobs import oblique_job

    hyb = run_inprocess(oblique_job(), tmp_path, out="hyb")
    ref = run_inprocess(oblique_job(kinds=("grid", "grid"), courant=0.4 * 0.76376), tmp_path,
                        out="ref")
    a, b = read_sensors(hyb.out_dir), read_sensors(ref.out_dir)
    c, f, delay = pulse("P", 20, H)
    th = math.radians(30.0)
    th_s = math.asin(math.sqrt(hyb.job.materials[0].shear_modulus / 7800.0) / c * math.sin(th))
    s_pol = np.array([math.cos(th_s), math.sin(th_s)])        # down-going converted S
    for s, sx in enumerate((100, 200, 300)):
        base = delay + sx * H * math.sin(th) / c
        tt = np.linspace(base, base + 260 * H / c, 3000)
        va = np.stack([CubicSpline(a.time.values, a[k].values[:, s])(tt) for k in ("vx", "vy")])
        vb = np.stack([CubicSpline(b.time.values, b[k].values[:, s])(tt) for k in ("vx", "vy")])
        zones = (tt - base) * c / H
        incident = np.abs(vb[:, np.abs(zones - 43.3) < 30]).max()
        d = va - vb
        total = np.abs(d[:, (zones > 105) & (zones < 205)]).max() / incident
        conv = np.abs(s_pol @ d[:, (zones > 165) & (zones < 205)]).max() / incident
        assert total < 0.01 and conv < 0.01, (sx, total, conv)
