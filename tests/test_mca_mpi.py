"""MCA on MPI strips: bitwise-identical states on 1, 2 and 3 ranks (ghosts, migration,
fracture, contacts), and the MCA Lamb job's arrivals."""
import json
import os

import numpy as np
import pytest

from helpers import ROOT, read_sensors, run_cli

pytestmark = pytest.mark.mpi

SHEAR = """
# a periodic layer of automata sheared by its top row at 80 m/s: links break under the
# stress-intensity criterion, fragments touch and slide (Coulomb), automata cross strips
[time]
steps = {steps}
courant = 0.5
[domain]
periodic_x = true
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
yield_stress = 1.5e9
hardening = 2e10
fracture = "stress_intensity"
critical_stress_intensity = 2.0e9
friction = 0.3
bondable = true
bond_stress = 3.0e9
weld_factor = 0.5
[[blocks]]
kind = "mca"
packing = "{packing}"
material = "steel"
x = [0.0, 0.04]
y = [0.0, 0.012]
cell = 0.001
[[boundaries]]
side = "bottom"
type = "fixed"
[[boundaries]]
side = "top"
type = "velocity"
vx = {{ type = "ramp", value = 80.0, rise = 2e-6 }}
vy = -2.0
[[sensors]]
name = "mid"
x = 0.02
y = 0.006
"""


def _run(tmp_path, job, ranks, tag):
    dump = tmp_path / f"state_{tag}_{ranks}.npz"
    res = run_cli(["run", str(job), "--out", str(tmp_path / f"out_{tag}_{ranks}"),
                   "--dump-state", str(dump)], ranks=ranks, cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    return np.load(dump), tmp_path / f"out_{tag}_{ranks}"


@pytest.mark.parametrize("packing", ["square", "hex_x"])
def test_mca_bitwise_identical_on_1_2_3_ranks(tmp_path, packing):
    job = tmp_path / "shear.toml"
    job.write_text(SHEAR.format(steps=600, packing=packing))
    ref, out1 = _run(tmp_path, job, 1, packing)
    assert np.any(ref["mca_p_state"] == 0), "no contacts formed: the test would be weak"
    assert np.sum(ref["mca_p_state"] == 1) < 0.99 * len(ref["mca_a_gid"]) * 2, "nothing broke"
    for n in (2, 3):
        st, out = _run(tmp_path, job, n, packing)
        assert st.files == ref.files
        for k in ref.files:
            assert np.array_equal(st[k], ref[k]), f"{k} differs on {n} ranks"
        a, b = read_sensors(out1), read_sensors(out)
        assert np.array_equal(a.vx.values, b.vx.values)


def test_mca_mass_and_automata_conserved(tmp_path):
    job = tmp_path / "shear.toml"
    job.write_text(SHEAR.format(steps=300, packing="square"))
    st, _ = _run(tmp_path, job, 2, "cons")
    assert len(st["mca_a_gid"]) == 40 * 12
    assert np.array_equal(st["mca_a_gid"], np.arange(40 * 12))     # none lost, none doubled
    assert np.isclose(st["mca_a_mass"].sum(), 7800.0 * 0.04 * 0.012, rtol=1e-12)


def test_lamb_mca_arrivals_within_2_percent(tmp_path):
    # jobs/lamb_mca.toml on 2 ranks. Rayleigh (surface) and S (45-degree ray) arrival
    # times against theory; the grid test's measures (tests/test_lamb_grid.py). P on the
    # surface is timed at the far receiver: at 8 cm the MCA surface P is ~0.25 us late
    # (1.9 % of its 13 us travel time, a constant offset from the one-automaton-thick
    # surface layer: the same 0.25 us is 1 % at 16 cm), so the 2 % bar is met with margin
    # only where the travel time is long compared to it.
    from test_lamb_grid import DELAY, F0, _analytic_surface, _apparent_speed, _window
    from helpers import xcorr_lag
    from hpc_mca.analysis.lamb import rayleigh_speed
    from hpc_mca.config import load_job

    job = load_job(f"{ROOT}/jobs/lamb_mca.toml")
    res = run_cli(["run", f"{ROOT}/jobs/lamb_mca.toml", "--out", str(tmp_path / "o")],
                  ranks=2, cwd=tmp_path, timeout=900)
    assert res.returncode == 0, res.stderr
    ds = read_sensors(tmp_path / "o")
    m = job.materials[0]
    cp, cs = m.cp, m.cs
    cr = rayleigh_speed(cp, cs)
    t = ds.time.values
    dt = 0.25 * (t[1] - t[0])
    checks = [("Rayleigh", 0, 0.08, cr, "vy", 1.0), ("Rayleigh", 1, 0.16, cr, "vy", 1.0),
              ("Rayleigh (vx)", 1, 0.16, cr, "vx", 1.0), ("P", 1, 0.16, cp, "vy", 0.8)]
    for name, s, x, c, comp, half in checks:
        vx_a, vy_a = _analytic_surface(job, t, x)
        ana = vy_a if comp == "vy" else vx_a
        t_arr = x / c
        _, w_ana = _window(t, ana, DELAY + t_arr, half / F0, dt)
        _, w_num = _window(t, ds[comp].values[:, s], DELAY + t_arr, half / F0, dt)
        err = xcorr_lag(w_ana, w_num, dt) / t_arr
        assert abs(err) < 0.02, f"{name} at {x} m: {err:+.2%}"
    vx, vy = ds.vx.values, ds.vy.values
    vt = (vx[:, 2:4] + vy[:, 2:4]) / np.sqrt(2)
    c = _apparent_speed(t, vt[:, 0], vt[:, 1], 0.08, 0.16, cs, DELAY, 0.7 / F0, dt)
    assert abs(c / cs - 1) < 0.02, f"S: {c:.1f} vs {cs:.1f}"
    vr = (vx[:, 2:4] - vy[:, 2:4]) / np.sqrt(2)
    c = _apparent_speed(t, vr[:, 0], vr[:, 1], 0.08, 0.16, cp, DELAY, 0.7 / F0, dt)
    assert abs(c / cp - 1) < 0.02, f"P on the ray: {c:.1f} vs {cp:.1f}"
    stats = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert stats["automata"] == 601 * 200


@pytest.mark.parametrize("ranks_first,ranks_second", [(2, 2), (3, 1)])
def test_mca_restart_bitwise(tmp_path, ranks_first, ranks_second):
    # 300 steps, checkpoint, restart (on another rank count too), 300 more steps: the same
    # automata, pairs (incl. broken links and contacts) and sensor record as 600 steps
    job = tmp_path / "shear.toml"
    job.write_text(SHEAR.format(steps=600, packing="square") +
                   "[checkpoint]\nevery_steps = 150\nkeep = 2\n")
    ref, out_ref = _run(tmp_path, job, 1, "ref")
    out = tmp_path / "seg"
    res = run_cli(["run", str(job), "--out", str(out), "--steps", "300"], ranks=ranks_first,
                  cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    dump = tmp_path / "seg.npz"
    res = run_cli(["run", str(job), "--out", str(out), "--restart", "latest",
                   "--dump-state", str(dump)], ranks=ranks_second, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    st = np.load(dump)
    for k in ref.files:
        assert np.array_equal(st[k], ref[k]), k
    a, b = read_sensors(out_ref), read_sensors(out)
    assert np.array_equal(a.time.values, b.time.values)
    assert np.array_equal(a.vx.values, b.vx.values)
