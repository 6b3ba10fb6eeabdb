"""Grid-MCA coupling: the joint is (nearly) invisible to plane waves, conserves energy and is
decomposition independent. Jobs from tools/interface_jobs.py (docs/theory.md#interface-reflection, #plane-wave-reflection)."""
import os
import sys

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from helpers import ROOT, read_sensors, run_cli_batch, run_inprocess

sys.path.insert(0, os.path.join(ROOT, "tools"))
from interface_jobs import plane_wave_job, pulse  # noqa: E402

H = 1e-3
L = 200           # zones of each half


# runs of this module by job text: several tests run the same plane-wave job (the N = 1
# reflection cases are the hybrid runs of the transmission test, the 20-zone run of the
# resolution test is the square P case); the run is deterministic, so each job runs once
# and the tests read its (read-only) Simulation and sensor records
_RUNS = {}


def _records(tmp_path, name, **kw):
    text = plane_wave_job(**kw)
    if text not in _RUNS:
        sim = run_inprocess(text, tmp_path, out=name)
        _RUNS[text] = (sim, read_sensors(sim.out_dir))
    return _RUNS[text]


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


# Bars (issues 4, 12): < 1 % of the incident at 20 zones per pulse width, < 0.5 % (square)
# and < 0.8 % (hex) for automata equal to the grid step. Expected from docs/theory.md#interface-reflection (20 h
# per dominant wavelength) scaled by R ~ (kh)^2 to 25.65 h per wavelength, N = 1 / 2 / 3:
# square P 0.24 / 0.44 / 0.48 %, S 0.35 / 0.30 / 0.42 %; hex P 0.30 / 0.46 / 0.49 %,
# S 0.079 / 0.37 / 0.45 %; measured hex_x P 0.30 / 0.46 / 0.49 %, S 0.076 / 0.37 / 0.45 %.
SLOW = pytest.mark.slow


def _bar(packing, n_sub):
    return 0.01 if n_sub > 1 else (0.005 if packing == "square" else 0.008)


@pytest.mark.parametrize("wave,comp", [("P", "vy"), ("S", "vx")])
@pytest.mark.parametrize("packing,n_sub", [
    ("square", 1), ("square", 2), ("square", 3), ("hex_x", 1),
    pytest.param("hex_x", 2, marks=SLOW), pytest.param("hex_x", 3, marks=SLOW)])
def test_horizontal_interface_reflection(tmp_path, wave, comp, packing, n_sub):
    # hex_x rows follow a horizontal interface (close-packed along it, d = h/N)
    _, ds = _records(tmp_path, "o", wave=wave, n_sub=n_sub, axis="y", kinds=("grid", "mca"),
                     packing=packing)
    r = reflection(ds, wave, comp, 20)
    assert r < _bar(packing, n_sub), f"{packing} {wave}, N={n_sub}: reflected {r:.3%}"
    assert r > 1e-4          # a joint that reflects nothing at all would be suspicious


@pytest.mark.parametrize("wave,comp,axis,kinds,packing", [
    ("P", "vy", "y", ("mca", "grid"), "square"), ("S", "vx", "y", ("mca", "grid"), "square"),
    ("P", "vx", "x", ("grid", "mca"), "square"), ("S", "vy", "x", ("grid", "mca"), "square"),
    ("P", "vx", "x", ("mca", "grid"), "square"), ("S", "vy", "x", ("mca", "grid"), "square"),
    ("P", "vy", "y", ("mca", "grid"), "hex_x"), ("S", "vx", "y", ("mca", "grid"), "hex_x")])
def test_other_directions_and_vertical_interface(tmp_path, wave, comp, axis, kinds, packing):
    # MCA -> grid and the vertical interface (rollers on the long sides keep the wave
    # plane): same construction, same bar as grid -> MCA with N = 1 (measured hex_x MCA ->
    # grid: P 0.30 %, S 0.084 %). The vertical interface of hex_y (its close-packed
    # columns) is tests/test_hex_coupling.py: its zig-zag long sides are no mirror planes.
    _, ds = _records(tmp_path, "o", wave=wave, n_sub=1, axis=axis, kinds=kinds,
                     packing=packing)
    r = reflection(ds, wave, comp, 20)
    print(f"{wave} {axis} {kinds} {packing}: reflected {r:.3%}")
    assert r < _bar(packing, 1), f"{wave} {axis} {kinds} {packing}: reflected {r:.3%}"


@pytest.mark.parametrize("wave,comp,n_sub,packing", [
    (w, c, n, p)
    for (w, c, n) in (("P", "vy", 2), ("S", "vx", 2), ("P", "vy", 3), ("S", "vx", 3))
    for p in ("square", "hex_x")])
def test_automata_to_grid_small_automata(tmp_path, wave, comp, n_sub, packing):
    # MCA -> grid across the horizontal joint with automata d = h/2, h/3 (the pulse starts
    # in the automata, 200 zones before the joint; the echo is read 100 zones into the
    # automata). Bar of issue 12 for N = 2, 3: < 1 % at 20 zones per pulse width; the
    # joint and the pulse are those of grid -> MCA (test_horizontal_interface_reflection:
    # square P 0.44 / 0.48 %, S 0.30 / 0.42 %, hex_x P 0.46 / 0.49 %, S 0.37 / 0.45 % for
    # N = 2 / 3), the direction only swaps which lattice the echo runs back through.
    # Measured hex_x: P 0.50 / 0.54 %, S 0.41 / 0.50 %; square: see the README verification
    # table. Lower bar 1e-4: a joint that reflects nothing would be suspect.
    _, ds = _records(tmp_path, "o", wave=wave, n_sub=n_sub, axis="y", kinds=("mca", "grid"),
                     packing=packing)
    r = reflection(ds, wave, comp, 20)
    print(f"{packing} MCA -> grid {wave} N={n_sub}: reflected {r:.3%}")
    assert 1e-4 < r < 0.01, f"{packing} MCA -> grid {wave} N={n_sub}: reflected {r:.3%}"


@pytest.mark.parametrize("kinds", [("grid", "mca"), ("mca", "grid")])
@pytest.mark.parametrize("wave,comp_v,comp_h,n_sub", [
    ("P", "vx", "vy", 2), ("S", "vy", "vx", 2), ("P", "vx", "vy", 3), ("S", "vy", "vx", 3)])
def test_vertical_square_joint_small_automata(tmp_path, wave, comp_v, comp_h, n_sub, kinds):
    # the vertical square joint with automata d = h/2, h/3, both directions (issue 12's
    # matrix): bar 1 % as at the horizontal joint. A 90-degree rotation maps the square
    # lattice, its half automata and the grid onto themselves, so the vertical joint must
    # reflect as the horizontal one: what differs is the order of the zone kernel's finite-
    # strain arithmetic under rotation and the long sides (rollers against a periodic
    # seam), terms of the order of the strain (~3e-7 here) against R ~ 5e-3. Measured
    # relative differences <= 2.1e-4 (2026-12-18); bar 1e-3, while an interface node mass or
    # weight wrong along x only would change R by O(1).
    _, dv = _records(tmp_path, "v", wave=wave, n_sub=n_sub, axis="x", kinds=kinds,
                     packing="square")
    _, dh = _records(tmp_path, "h", wave=wave, n_sub=n_sub, axis="y", kinds=kinds,
                     packing="square")
    rv = reflection(dv, wave, comp_v, 20)
    rh = reflection(dh, wave, comp_h, 20)
    print(f"square vertical {kinds} {wave} N={n_sub}: reflected {rv:.3%} "
          f"(horizontal {rh:.3%}, relative difference {rv / rh - 1:.1e})")
    assert 1e-4 < rv < 0.01, f"vertical {kinds} {wave} N={n_sub}: reflected {rv:.3%}"
    assert abs(rv / rh - 1.0) < 1e-3, (rv, rh)


@pytest.mark.parametrize("packing", ["square", pytest.param("hex_x", marks=SLOW)])
def test_reflection_falls_as_resolution_doubles(tmp_path, packing):
    # R ~ (kh)^2 (docs/theory.md#plane-wave-reflection): doubling the pulse width should cut R by ~4; an R that
    # does not fall would signal a mass or weight error at the interface. Bar: > 3.
    # Measured: square 3.9, hex_x 3.9.
    rs = []
    for zpw in (20, 40):
        _, ds = _records(tmp_path, f"o{zpw}", wave="P", n_sub=1, zones_per_width=zpw,
                         length=2 * L if zpw == 40 else L, packing=packing)
        rs.append(reflection(ds, "P", "vy", zpw, source_zones=2 * L if zpw == 40 else L))
    assert rs[0] / rs[1] > 3.0, rs


@pytest.mark.parametrize("wave,comp,packing", [("P", "vy", "square"), ("S", "vx", "square"),
                                               ("P", "vy", "hex_x"),
                                               pytest.param("S", "vx", "hex_x", marks=SLOW)])
def test_transmitted_pulse_matches_pure_grid(tmp_path, wave, comp, packing):
    # sensor 2 zones into the MCA vs the same point of a pure-grid run with the same step
    # (the hybrid step is MCA-limited: 0.4 x 0.7638 h/c_p square, 0.4 x 0.6946 hex; Courant
    # number changes the grid dispersion, so the reference uses it too). L2 over the pulse
    # window, bar 1 %; what is left is the impedance mismatch (R ~ 0.3 %) and 2 zones of
    # MCA-vs-grid dispersion. A hex sensor reads the automaton nearest to it (row 2 at
    # 2 sqrt(3)/2 h, not 2 h): the reference is taken at that distance (plane wave: the
    # record shifted by the travel time of the difference). Measured: square 0.80 / 0.76 %,
    # hex_x 0.41 / 0.50 % (P / S).
    err = _transmitted_misfit(tmp_path, wave, comp, packing, 1)
    assert err < 0.01, f"{packing} {wave}: transmitted L2 misfit {err:.2%}"


def _transmitted_misfit(tmp_path, wave, comp, packing, n_sub):
    """L2 misfit (relative) of the transmitted pulse 2 zones into the automata of the
    grid -> MCA plane-wave run against the pure grid of the same step, over the pulse
    window (the construction of test_transmitted_pulse_matches_pure_grid)."""
    hyb, a = _records(tmp_path, "hyb", wave=wave, n_sub=n_sub, kinds=("grid", "mca"),
                      packing=packing)
    _, b = _records(tmp_path, "ref", wave=wave, n_sub=1, kinds=("grid", "grid"),
                    courant=0.4 * hyb.m.dt_mca / hyb.m.dt_grid0)
    c, f, delay = pulse(wave, 20, H)
    auto = hyb.mca.sys.a
    y_read = float(auto["y"][auto["gid"] == hyb.m.sensors.mca_gids[2]][0])
    shift = ((L + 2) * H - y_read) / c
    t0 = delay + (L + 2) * H / c
    tt = np.linspace(t0 - 2 / f, t0 + 2 / f, 400)
    va = CubicSpline(a.time.values, a[comp].values[:, 2])(tt - shift)
    vb = CubicSpline(b.time.values, b[comp].values[:, 2])(tt)
    return np.sqrt(np.sum((va - vb) ** 2) / np.sum(vb ** 2))


@pytest.mark.parametrize("wave,comp", [("P", "vy"), ("S", "vx")])
@pytest.mark.parametrize("packing,n_sub", [("square", 2), ("square", 3),
                                           pytest.param("hex_x", 2, marks=SLOW),
                                           pytest.param("hex_x", 3, marks=SLOW)])
def test_transmitted_pulse_small_automata(tmp_path, wave, comp, packing, n_sub):
    # the transmitted pulse of the test above for automata d = h/2, h/3 (the runs of
    # test_horizontal_interface_reflection): bar 1 % L2 against the pure grid of the same
    # step (issue 12); the reflection is 0.3-0.5 % (R ~ (kh)^2 at the grid's h), and the
    # 2 zones of automata disperse less than at d = h. Measured: README verification table.
    err = _transmitted_misfit(tmp_path, wave, comp, packing, n_sub)
    print(f"{packing} N={n_sub} {wave}: transmitted L2 misfit {err:.2%}")
    assert err < 0.01, f"{packing} {wave} N={n_sub}: transmitted L2 misfit {err:.2%}"


@pytest.mark.parametrize("packing,n_sub", [("square", 1), ("square", 2), ("hex_x", 1),
                                           ("hex_x", 2), ("square", 3),
                                           pytest.param("hex_x", 3, marks=SLOW)])
def test_hybrid_energy_balance(tmp_path, packing, n_sub):
    # leapfrog on both sides with the consistent interface masses: the total energy (grid
    # kinetic + internal, MCA kinetic + pair work, coupled automata counted once) equals
    # the work done by the source at every check, through the crossing and the
    # reflections at both ends. Bar 1e-6 of the energy (issue 12); measured 9.9e-8 (square
    # N = 1), 4.5e-8 / 1.8e-8 (hex_x N = 1 / 2). The last check is left out: the end time
    # shortens the last step, which the leapfrog energy (1/2 m v^{n-1/2} v^{n+1/2}) does not
    # follow (it reads 1e-4 - 3e-4 there).
    text = plane_wave_job(wave="P", n_sub=n_sub, kinds=("grid", "mca"), length=100,
                          packing=packing)
    c, f, delay = pulse("P", 20, H)
    text = text.replace(f"end = {(1.6 * 100 * H) / c + 3.0 / f!r}", f"end = {5.0 * 100 * H / c!r}")
    sim = run_inprocess(text, tmp_path)
    hist = np.array(sim.energy_history)[:-1]
    late = hist[hist[:, 1] > 3 * delay]
    assert late[-1, 1] > 4.5 * 100 * H / c           # crossed, reflected at the far end
    total = late[:, 2] + late[:, 3]
    err = np.abs(total - late[:, 4]).max() / late[:, 4].max()
    print(f"{packing} N={n_sub}: energy balance {err:.2e}")
    assert err < 1e-6, err


BITWISE_CASES = [("square", 1), ("hex_x", 2)]


@pytest.fixture(scope="module")
def bitwise_states(tmp_path_factory):
    """{(packing, substeps): [state on 1, 2, 3 ranks] or an error text}: both jobs of the
    test below run in one mpiexec launch per rank count (3 launches instead of 6)."""
    tmp = tmp_path_factory.mktemp("cpl")
    for packing, substeps in BITWISE_CASES:
        # 12 zones wide so that 3 strips are wider than the MCA ghost layer (h + skin); the
        # hex case sub-steps its half-size automata (the interface nodes' sub-steps cross
        # the strip edges through the automata on the nodes; 300 steps carry its pulse
        # across)
        length, steps = (60, 500) if substeps == 1 else (40, 300)
        (tmp / f"cpl_{packing}.toml").write_text(plane_wave_job(
            wave="P", n_sub=2, kinds=("grid", "mca"), width=12, length=length, steps=steps,
            packing=packing, substeps=substeps))
    states = {case: [] for case in BITWISE_CASES}
    for n in (1, 2, 3):
        cmds = [["run", str(tmp / f"cpl_{p}.toml"), "--out", str(tmp / f"o_{p}_{n}"),
                 "--dump-state", str(tmp / f"s_{p}_{n}.npz")] for p, _ in BITWISE_CASES]
        for case, res in zip(BITWISE_CASES, run_cli_batch(cmds, n, cwd=tmp)):
            if isinstance(states[case], list):
                states[case] = (states[case] + [np.load(tmp / f"s_{case[0]}_{n}.npz")]
                                if res.returncode == 0 else res.stderr)
    return states


@pytest.mark.mpi
@pytest.mark.timeout(1200)       # the first case's setup runs all 6 jobs (3 launches)
@pytest.mark.parametrize("packing,substeps", BITWISE_CASES)
def test_coupled_run_bitwise_identical_on_1_2_3_ranks(bitwise_states, packing, substeps):
    states = bitwise_states[packing, substeps]
    assert not isinstance(states, str), states
    for st in states[1:]:
        for k in states[0].files:
            assert np.array_equal(st[k], states[0][k]), k


# --- sub-cycling --------------------------------------------------------------------------
# [mca] substeps = N with d = h/N: the grid steps at N x the automata's step and the
# interface nodes take the automata's sub-steps with them (hpc_mca/coupling/substeps.py);
# tests/test_substeps.py takes the previous scheme apart cause by cause.
@pytest.mark.parametrize("wave,comp,packing,n_sub", [
    ("P", "vy", "square", 2), ("P", "vy", "square", 3),
    pytest.param("S", "vx", "square", 2, marks=SLOW),
    pytest.param("S", "vx", "square", 3, marks=SLOW),
    pytest.param("P", "vy", "hex_x", 2, marks=SLOW),
    pytest.param("P", "vy", "hex_x", 3, marks=SLOW),
    pytest.param("S", "vx", "hex_x", 2, marks=SLOW),
    pytest.param("S", "vx", "hex_x", 3, marks=SLOW)])
def test_subcycling_reflects_as_the_common_step(tmp_path, wave, comp, packing, n_sub):
    # the same job with a common step and with N sub-steps: the grid takes N x fewer
    # steps, and the interface reflects within 1.3 x the common step's (bar of issue 12).
    # Measured R_sub / R_common: square P 1.02 / 1.05, S 0.99 / 0.98; hex_x P 1.00 / 1.03,
    # S 0.98 / 0.97 (N = 2 / 3); the previous scheme: 3.3 / 3.9 (P), 2.4 / 2.4 (S).
    kw = dict(wave=wave, n_sub=n_sub, kinds=("grid", "mca"), courant=0.5, packing=packing)
    plain, a = _records(tmp_path, "plain", **kw)
    sub, b = _records(tmp_path, "sub", substeps=n_sub, **kw)
    assert abs(plain.step / sub.step - n_sub) < 0.01 * n_sub
    r0, r1 = reflection(a, wave, comp, 20), reflection(b, wave, comp, 20)
    assert r1 < 1.3 * r0, f"{packing} {wave} N={n_sub}: {r1:.3%} sub-stepped, {r0:.3%} common"


def _with_end(text, t_end):
    """The job text with time.end set to t_end (s)."""
    import re

    return re.sub(r"^end = .*$", f"end = {t_end!r}", text, count=1, flags=re.M)


def _energy_balance(text, length):
    """(t c/(L h), (E - W)/max W) of a plane-wave run at its energy checks (the last step
    left out: the end time shortens it, which the leapfrog energy does not follow)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        sim = run_inprocess(text, d)
    hist = np.array(sim.energy_history)[:-1]
    c = pulse("P", 20, H)[0]
    return hist[:, 1] * c / (length * H), (hist[:, 2] + hist[:, 3] - hist[:, 4]) / \
        hist[:, 4].max()


@pytest.mark.parametrize("n_sub", [2, pytest.param(3, marks=SLOW)])
def test_subcycling_energy_round_trip(n_sub):
    # P pulse grid -> automata (far end free) -> grid (L = 100 zones each side). After the
    # round trip, pulse back in the grid (3.7 < t c/L < 4.4), the energy equals the source's
    # work: bar 1e-4 (issue 12); measured 2e-7 (N = 2), the previous scheme -3.0e-3 (its
    # error grew with every crossing). While the pulse is in the automata the balance reads
    # +1.4e-3 / +1.6e-3: the two sides' leapfrog energies (1/2 m v^{-1/2} v^{+1/2} + U, the
    # quantity each conserves exactly) differ by O((omega dt)^2) for the same wave when the
    # steps differ (dt on the grid, dt/N in the automata), so this part is no energy the
    # joint makes: it falls 4 x when the step halves (measured 1.36e-3 -> 3.4e-4, bar
    # 3..5) and comes back to zero when the pulse returns to the grid.
    L100 = 100
    c, f, delay = pulse("P", 20, H)
    out = {}
    for courant in (0.5, 0.25):
        text = plane_wave_job(wave="P", n_sub=n_sub, kinds=("grid", "mca"), length=L100,
                              courant=courant, substeps=n_sub)
        out[courant] = _energy_balance(_with_end(text, 4.5 * L100 * H / c), L100)
    tau, err = out[0.5]
    back = (tau > 3.7) & (tau < 4.4)
    inside = (tau > 1.5) & (tau < 2.8)
    assert back.sum() >= 3 and inside.sum() >= 3
    assert np.abs(err[back]).max() < 1e-4, np.abs(err[back]).max()
    tau2, err2 = out[0.25]
    inside2 = (tau2 > 1.5) & (tau2 < 2.8)
    ratio = err[inside].mean() / err2[inside2].mean()
    assert 3.0 < ratio < 5.0, (err[inside].mean(), err2[inside2].mean())


# --- oblique incidence ---------------------------------------------------------------------
# Arrivals at the sensors 50 zones below the joint (at 100 zones), in zones of the incident
# wave's travel after it passed the sensor's x on the bottom: incident 50 cos 30 = 43.3,
# same-kind reflection 150 cos 30 = 129.9; the converted wave (Snell: sin th_c = sin 30 c_c/c)
# 100 cos 30 + 50 cos th_c c/c_c: P -> S 176.8 (th_s 15.5 deg), S -> P 96.1 (th_p 69.3 deg:
# sin 30 c_p/c_s = 0.94 < 1, no critical angle). A Ricker pulse of 20 zones per width is
# 2 % of its peak 20 zones from it. The windows of the P case (incident +-30, the whole echo
# 105..205, the converted S alone 165..205); of the S case: incident +-30, the whole echo
# 70..175 (converted P from 76, reflected S to 150; the top's echoes arrive from 182 in both
# runs), the converted P alone 70..100 (the reflected S starts at 110, the converted P's
# echo off the rigid bottom, 2 x 50 cos(th_p) c_s/c_p = 19 zones later, at 95). Last: the span
# read after the incident.
OBLIQUE_WINDOWS = {"P": ((13.3, 73.3), (105.0, 205.0), (165.0, 205.0), 260.0),
                   "S": ((13.3, 73.3), (70.0, 175.0), (70.0, 100.0), 180.0)}


def oblique_echo(tmp_path, wave="P", packing="square", n_sub=1, **kw):
    """[(sensor x in zones, whole echo, converted part)] of a plane ``wave`` pulse train at
    30 degrees onto the horizontal joint (tools/interface_jobs.py:oblique_job, ``kw`` passed
    on): hybrid minus the pure grid of the same step at the sensors 50 zones below the joint,
    max |dv| in the echo window and max |p . dv| (p the down-going converted wave's
    polarisation) in the converted wave's window, each / the incident's max |v|."""
    import math
    from interface_jobs import CP, CS, oblique_job

    hyb = run_inprocess(oblique_job(packing=packing, n_sub=n_sub, wave=wave, **kw), tmp_path,
                        out="hyb")
    ref = run_inprocess(oblique_job(kinds=("grid", "grid"), wave=wave,
                                    courant=0.4 * hyb.m.dt_mca / hyb.m.dt_grid0, **kw),
                        tmp_path, out="ref")
    a, b = read_sensors(hyb.out_dir), read_sensors(ref.out_dir)
    c, f, delay = pulse(wave, 20, H)
    th = math.radians(30.0)
    if wave == "P":          # down-going converted S, polarised across its path
        th_c = math.asin(CS / CP * math.sin(th))
        pol = np.array([math.cos(th_c), math.sin(th_c)])
    else:                    # down-going converted P, polarised along its path
        th_c = math.asin(CP / CS * math.sin(th))
        pol = np.array([math.sin(th_c), -math.cos(th_c)])
    (i0, i1), (e0, e1), (c0, c1), span = OBLIQUE_WINDOWS[wave]
    out = []
    for s, sx in enumerate(kw.get("sensor_x", (100, 200, 300))):
        base = delay + sx * H * math.sin(th) / c
        tt = np.linspace(base, base + span * H / c, 3000)
        va = np.stack([CubicSpline(a.time.values, a[k].values[:, s])(tt) for k in ("vx", "vy")])
        vb = np.stack([CubicSpline(b.time.values, b[k].values[:, s])(tt) for k in ("vx", "vy")])
        zones = (tt - base) * c / H
        incident = np.abs(vb[:, (zones > i0) & (zones < i1)]).max()
        d = va - vb
        total = np.abs(d[:, (zones > e0) & (zones < e1)]).max() / incident
        conv = np.abs(pol @ d[:, (zones > c0) & (zones < c1)]).max() / incident
        print(f"{packing} N={n_sub} 30 deg {wave}, sensor x = {sx} h: interface field "
              f"{total:.3%}, converted {conv:.3%}")
        out.append((sx, total, conv))
    return out


@pytest.mark.parametrize("packing", ["square", pytest.param("hex_x", marks=SLOW)])
def test_oblique_incidence_converts_little_p_to_s(tmp_path, packing):
    # a P pulse train at 30 degrees (periodic along x, one velocity boundary per bottom node)
    # onto the horizontal joint, hybrid minus pure grid with the same step at 3 sensors in
    # the grid 50 zones below the joint: all the interface sends back (reflected P and
    # converted S, which arrives later: window 105..205 zones of travel after the incident)
    # must stay below 1 % of the incident, the S-polarised part in the S window too.
    # Measured 0.3-0.5 % (square), 0.39-0.60 % (hex_x).
    for sx, total, conv in oblique_echo(tmp_path, "P", packing):
        assert total < 0.01 and conv < 0.01, (sx, total, conv)


@pytest.mark.extended
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("packing", ["square", "hex_x"])
def test_oblique_s_converts_little_s_to_p(tmp_path, packing):
    # the S case of the test above (issue 12): an S pulse train at 30 degrees, polarised
    # (cos 30, -sin 30), automata d = h. Its converted P leaves the joint at 69 degrees and
    # arrives before the reflected S (windows: OBLIQUE_WINDOWS). The converted P reaching a
    # sensor left the bottom 190 zones before it along x (57.7 zones to the joint, 132 down
    # to the sensor), the reflected S 87: the sensors sit at x = 200, 250, 300 zones of the
    # 400-zone strip, so that both left the bottom where the train starts with its first
    # pulse (beyond x = 2 (T - delay) = 323 zones the train's previous pulse is under way
    # from the start, and a 240-zone strip put its echoes into the windows: measured).
    # The run ends 185 zones of travel after the last sensor's incident. Bar: 1 % of the
    # incident for the whole echo and for the P-polarised part, as for P (the grid ->
    # automata bar for N = 1 is 0.8 % at normal incidence, where S reflects 0.35 % square,
    # 0.08 % hex_x). The whole-echo window also holds the echoes' reflections off the
    # rigid bottom (converted P at 115, its S at 149 zones), also the joint's doing.
    # Measured (2026-12-18): square 0.97 / 0.81 / 0.39 % whole echo, converted P 0.34 /
    # 0.82 / 0.20 % at x = 200 / 250 / 300; the spread between sensors, which a steady
    # plane wave would not show, says part of it is the train's start (the bottom nodes
    # near the seam begin inside a pulse) reaching the joint: an upper bound of the echo.
    # hex_x: 0.91 / 0.73 / 0.36 %, converted P 0.34 / 0.74 / 0.22 %. Extended tier: 15 min
    # (square) and 19 min (hex_x) each, hybrid and reference, on the loaded 2-core machine.
    for sx, total, conv in oblique_echo(tmp_path, "S", packing, sensor_x=(200, 250, 300),
                                        travel=185):
        assert 1e-4 < total < 0.01 and conv < 0.01, (sx, total, conv)


@pytest.mark.extended
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("packing,n_sub", [("hex_x", 2), ("hex_x", 3), ("square", 2),
                                           ("square", 3)])
def test_oblique_p_onto_small_automata(tmp_path, packing, n_sub):
    # extended tier: the 30-degree P train of test_oblique_incidence_converts_little_p_to_s
    # (the 400-zone strip: narrower ones bring the train's previous pulse into the windows,
    # see test_oblique_s_converts_little_s_to_p) onto automata d = h/N; bar of issue 12
    # for N = 2, 3: 1 % of the incident for the whole echo and for the S-polarised part.
    # hex_x N = 2: ~185 000 automata for 3200 steps (over 600 s on the loaded 2-core
    # machine); measured: interface field 0.71-0.83 %, converted S 0.79-0.94 % (N = 1:
    # 0.39-0.60 %). Quiet machine, 2026-12-18: square N = 2 (160 000 automata, 87 s) 0.68-0.82 %,
    # converted 0.76-0.93 %; square N = 3 (360 000, 233 s) 0.77-0.89 %, converted 0.84-0.99 %;
    # hex_x N = 3 (~415 000, 393 s) 0.78-0.89 %, converted 0.85-0.98 %: little margin at N = 3.
    for sx, total, conv in oblique_echo(tmp_path, "P", packing, n_sub):
        assert total < 0.01 and conv < 0.01, (sx, total, conv)
