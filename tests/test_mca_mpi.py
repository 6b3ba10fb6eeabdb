"""MCA on MPI strips: bitwise-identical states on 1, 2 and 3 ranks (ghosts, migration,
fracture, contacts), and the MCA Lamb job's arrivals."""
import json
import os

import numpy as np
import pytest

from helpers import ROOT, read_sensors, run_cli, run_cli_batch

# the module fixture below runs 11 jobs in the first test's setup: the per-test limit
# (600 s) covers that setup, so it is raised here; each launch keeps its own limit
pytestmark = [pytest.mark.mpi, pytest.mark.timeout(1800)]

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


# The shear jobs of the tests below run from one module fixture: one mpiexec launch per
# rank count runs every job that rank count needs (tests/mpi_batch.py), 3 launches instead
# of 12. The restarts stay launches of their own: they must read the checkpoint in fresh
# processes.
RESTART_JOB = SHEAR.format(steps=600, packing="square") + \
    "[checkpoint]\nevery_steps = 150\nkeep = 2\n"
RESTART_CASES = [(2, 2), (3, 1)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{(tag, ranks): (state npz or None, output dir)} of the shear runs, or an error text
    where a run failed (the test of that run reports it). Tags: the packings (600 steps),
    "cons" (300 steps, 2 ranks), "ref" (the restart job, 600 steps, 1 rank) and
    "seg{first}{second}" (its first 300 steps on `first` ranks, no state dump)."""
    tmp = tmp_path_factory.mktemp("mca_mpi")
    jobs = {p: SHEAR.format(steps=600, packing=p) for p in ("square", "hex_x")}
    jobs["cons"] = SHEAR.format(steps=300, packing="square")
    jobs["ref"] = RESTART_JOB
    for tag, text in jobs.items():
        (tmp / f"{tag}.toml").write_text(text)
    plan = {1: ["square", "hex_x", "ref"], 2: ["square", "hex_x", "cons"], 3: ["square", "hex_x"]}
    for first, second in RESTART_CASES:
        plan[first].append(f"seg{first}{second}")
    out = {"dir": tmp}
    for ranks, tags in plan.items():
        cmds = []
        for tag in tags:
            d = tmp / f"out_{tag}_{ranks}"
            if tag.startswith("seg"):
                cmds.append(["run", str(tmp / "ref.toml"), "--out", str(d), "--steps", "300"])
            else:
                cmds.append(["run", str(tmp / f"{tag}.toml"), "--out", str(d),
                             "--dump-state", str(tmp / f"state_{tag}_{ranks}.npz")])
        for tag, res in zip(tags, run_cli_batch(cmds, ranks, cwd=tmp)):
            dump = tmp / f"state_{tag}_{ranks}.npz"
            out[tag, ranks] = ((np.load(dump) if dump.exists() else None,
                                tmp / f"out_{tag}_{ranks}") if res.returncode == 0
                               else res.stdout + res.stderr)
    return out


def _run(runs, tag, ranks):
    res = runs[tag, ranks]
    assert not isinstance(res, str), res
    return res


@pytest.mark.parametrize("packing", ["square", "hex_x"])
def test_mca_bitwise_identical_on_1_2_3_ranks(runs, packing):
    ref, out1 = _run(runs, packing, 1)
    assert np.any(ref["mca_p_state"] == 0), "no contacts formed: the test would be weak"
    assert np.sum(ref["mca_p_state"] == 1) < 0.99 * len(ref["mca_a_gid"]) * 2, "nothing broke"
    for n in (2, 3):
        st, out = _run(runs, packing, n)
        assert st.files == ref.files
        for k in ref.files:
            assert np.array_equal(st[k], ref[k]), f"{k} differs on {n} ranks"
        a, b = read_sensors(out1), read_sensors(out)
        assert np.array_equal(a.vx.values, b.vx.values)


def test_mca_mass_and_automata_conserved(runs):
    st, _ = _run(runs, "cons", 2)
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


@pytest.mark.parametrize("ranks_first,ranks_second", RESTART_CASES)
def test_mca_restart_bitwise(runs, ranks_first, ranks_second):
    # 300 steps, checkpoint, restart (on another rank count too), 300 more steps: the same
    # automata, pairs (incl. broken links and contacts) and sensor record as 600 steps
    tmp_path = runs["dir"]
    ref, out_ref = _run(runs, "ref", 1)
    _, out = _run(runs, f"seg{ranks_first}{ranks_second}", ranks_first)
    dump = tmp_path / f"seg{ranks_first}{ranks_second}.npz"
    res = run_cli(["run", str(tmp_path / "ref.toml"), "--out", str(out), "--restart", "latest",
                   "--dump-state", str(dump)], ranks=ranks_second, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    st = np.load(dump)
    for k in ref.files:
        assert np.array_equal(st[k], ref[k]), k
    a, b = read_sensors(out_ref), read_sensors(out)
    assert np.array_equal(a.time.values, b.time.values)
    assert np.array_equal(a.vx.values, b.vx.values)
