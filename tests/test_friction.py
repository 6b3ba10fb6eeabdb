"""The sliding-friction contact spot: the scene runs and records what a tribologist needs,
it is decomposition independent, and the same scene on the grid alone fails cleanly."""
import json
import os
import re

import numpy as np
import pytest

from helpers import ROOT, read_sensors, run_cli

DEFAULT = os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")


def _text():
    with open(DEFAULT) as f:
        return f.read()


def test_contact_surface_cuts_only_the_links_across_it():
    from hpc_mca.config import parse_job
    from hpc_mca.scenes.build import grid_parts, mca_global_system

    job = parse_job(_text())
    system, table = mca_global_system(job, grid_parts(job))
    a, p = system.a, system.p
    c = job.blocks[1].contact
    above = a["y"] > c.height(a["x"])
    cross = above[p["i"]] != above[p["j"]]
    assert np.all(p["state"][cross] == -1)                 # cut: unlinked neighbours
    assert np.all(p["state"][~cross] == 1)                 # everything else stays linked
    assert cross.sum() >= 40                               # one per column at least
    # the surface layer has the surface material, the rest keeps the body material
    surf = job.material_index(c.material)
    in_layer = np.abs(a["y"] - c.height(a["x"])) <= c.layer
    assert np.all((a["mat"] == surf) == in_layer)
    # both faces of the layer are coupled: 40 automata on each
    assert len(table["gid"]) == 80


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fr")
    res = run_cli(["run", "--out", str(tmp / "o"), "--steps", "6000"], ranks=2, cwd=tmp,
                  timeout=600)
    assert res.returncode == 0, res.stderr
    return read_sensors(tmp / "o"), tmp / "o"


def test_friction_records(short_run):
    ds, _ = short_run
    t = ds.time.values
    late = t > 0.4e-9                   # after the load ramp (0.2 ns) and its first echo
    fn = ds.normal_force.values[late]
    # normal force of the layer on the upper body = applied pressure x width (0.5 GPa x
    # 100 nm = 50 N/m) on average; the dynamic load rings around it (+-50 % at 0.4-1 ns)
    assert abs(fn.mean() / 50.0 - 1) < 0.25, fn.mean()
    mu = ds.friction_coefficient.values[late]
    assert np.all(np.isfinite(mu)) and 0.05 < mu.mean() < 1.0, mu.mean()
    q = ds.qfl_thickness.values
    assert np.isfinite(q).sum() > 10 and np.nanmin(q) >= 0.0
    assert ds.friction_force.attrs["units"] == "N m-1"
    assert set(ds.sensor_name.values) == {"probe", "probe_near_contact", "upper"}


@pytest.mark.mpi
def test_friction_bitwise_on_1_and_2_ranks(tmp_path):
    states = []
    for n in (1, 2):
        dump = tmp_path / f"s{n}.npz"
        res = run_cli(["run", "--out", str(tmp_path / f"o{n}"), "--steps", "1500",
                       "--dump-state", str(dump)], ranks=n, cwd=tmp_path, timeout=600)
        assert res.returncode == 0, res.stderr
        states.append(np.load(dump))
    for k in states[0].files:
        assert np.array_equal(states[0][k], states[1][k]), k
    # the friction records too: the pair terms are summed in one global order (a reduction
    # over ranks would differ in the 8th digit of F_x, a sum of terms of both signs), the
    # layer's area is an exact sum over the ranks' free automata
    a, b = read_sensors(tmp_path / "o1"), read_sensors(tmp_path / "o2")
    assert np.isfinite(a.qfl_thickness.values).sum() > 5
    for v in ("friction_force", "normal_force", "friction_coefficient", "links_broken",
              "links_welded", "vx", "pressure", "qfl_thickness"):
        assert np.array_equal(a[v].values, b[v].values, equal_nan=True), v
    # the link counts close the balance of linked pairs exactly: linked at the end = linked
    # at the start - broken + welded (a pair that spans two ranks is counted once)
    from hpc_mca.config import load_job
    from hpc_mca.scenes.build import mca_global_system

    system, _ = mca_global_system(load_job(DEFAULT))
    linked0 = int(np.sum(system.p["state"] == 1))
    for n, st in zip((1, 2), states):
        counts = json.loads((tmp_path / f"o{n}" / "summary.json").read_text())
        assert counts["links_broken"] > 100                 # the surface layer breaks
        assert int(np.sum(st["mca_p_state"] == 1)) == \
            linked0 - counts["links_broken"] + counts["links_welded"], counts
        assert counts["links_broken"] == int(a.links_broken.values[-1])


def test_all_grid_contact_fails_cleanly(tmp_path):
    # the same contact spot with the contact layer on the grid: under the sliding the
    # surface layer's zones shear into needles (plastic strain ~5); the stable step
    # collapses and the run stops with a message naming the zone (exit code 3)
    text = _text().replace('kind = "mca"\npacking = "square"\nmaterial = "steel"',
                           'kind = "grid"\nmaterial = "steel_surface"')
    text = re.sub(r"contact = \{[^\n]*\}\n", "", text)
    text = text.replace("value = 10.0, rise = 2.0e-10", "value = 1000.0, rise = 2.0e-11")
    job = tmp_path / "all_grid.toml"
    job.write_text(text)
    res = run_cli(["run", str(job), "--out", str(tmp_path / "o")], cwd=tmp_path, timeout=600)
    assert res.returncode == 3, res.stdout[-500:] + res.stderr
    msg = res.stderr.strip()
    assert msg.startswith("error: simulation stopped: grid too distorted")
    assert "zone (i=" in msg and "plastic strain" in msg


def test_analyze_writes_spectra_scalogram_and_summary(short_run):
    pytest.importorskip("matplotlib")
    pytest.importorskip("pywt")
    _, out = short_run
    res = run_cli(["analyze", str(out)], timeout=600)
    assert res.returncode == 0, res.stderr
    written = res.stdout.split()
    for name in ("psd_probe.png", "scalogram_probe_vx.png", "friction.png", "summary.md"):
        assert any(w.endswith(name) for w in written), (name, written)
    md = (out / "analysis" / "summary.md").read_text()
    assert "c_p/2H" in md and "V/lambda_r" in md and "friction" in md.lower()


def test_all_automata_spot_has_no_qfl_at_start(tmp_path):
    # the same contact spot with the bodies in automata: nothing is coupled, the bodies are
    # anchored on the block's outer rows, so the two intact bodies leave no free automata
    # (the cut surface alone makes no quasi-fluid layer); the normal force is P x width
    import sys
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    from friction_compare import variant
    from helpers import run_inprocess

    text = variant("all_mca", 1e-9, scene="short").replace("end = 1e-09", "steps = 4000")
    sim = run_inprocess(text, tmp_path)
    ds = read_sensors(sim.out_dir)
    q = ds.qfl_thickness.values             # on its own time coordinate, qfl_time
    # until the first asperity tip breaks off (after 0.45 ns, 4.5 nm of sliding: a free
    # fragment of 1-2 automata) the layer is empty
    early = np.isfinite(q) & (ds.qfl_time.values < 0.4e-9)
    assert early.sum() >= 2 and q[early].max() == 0.0
    fn = ds.normal_force.values[ds.time.values > 0.4e-9]
    # 0.5 GPa x 75 nm = 37.5 N/m; the load rings around it (+-50 % at 0.4-0.6 ns)
    assert abs(fn.mean() / 37.5 - 1) < 0.25, fn.mean()


def test_roughness_that_falls_between_rows_is_an_input_error(tmp_path):
    # a 1 nm roughness on a mean line halfway between two rows of 2.5 nm automata cuts the
    # lattice flat (two perfectly matched lattices, not a rough contact): exit 2, one line
    import sys
    sys.path.insert(0, os.path.join(ROOT, "tools"))
    from friction_compare import D, variant

    text = variant("all_mca", 1e-9, scene="short")
    y_row = re.search(r"contact = \{ y = ([0-9.e+-]+),", text).group(1)
    text = text.replace(f"y = {y_row},", f"y = {float(y_row) - 0.5 * D!r},")
    job = tmp_path / "flat.toml"
    job.write_text(text)
    res = run_cli(["run", str(job), "--out", str(tmp_path / "o")], cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    msg = res.stderr.strip()
    assert len(msg.splitlines()) == 1 and "contact.amplitude = 1e-09 m is not resolved" in msg
    assert not (tmp_path / "o" / "sensors.nc").exists()


@pytest.mark.mpi
def test_friction_records_continue_bitwise_across_a_restart(tmp_path):
    # the friction terms of the samples wait in the monitor until the recorder flushes; a
    # checkpoint flushes them, so a run restarted from it (here on another rank count)
    # writes the same records as one that went through
    with open(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")) as f:
        text = f.read().replace("end = 3.0e-9", "end = 6.0e-10")
    assert "end = 6.0e-10" in text
    # 1550 steps = 775 samples: the layer thickness is evaluated every 50th sample, so the
    # restart falls between two evaluations (a counter restarted at 0 would shift them)
    text += "\n[checkpoint]\nevery_steps = 1550\nkeep = 2\n"
    job = tmp_path / "job.toml"
    job.write_text(text)
    res = run_cli(["run", str(job), "--out", str(tmp_path / "full")], ranks=1, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    res = run_cli(["run", str(job), "--out", str(tmp_path / "seg"), "--steps", "1550"],
                  ranks=1, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    res = run_cli(["run", str(job), "--out", str(tmp_path / "seg"), "--restart", "latest"],
                  ranks=2, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    a, b = read_sensors(tmp_path / "full"), read_sensors(tmp_path / "seg")
    assert a.sizes["time"] == b.sizes["time"] > 1000
    for v in ("friction_force", "normal_force", "friction_coefficient", "qfl_thickness",
              "links_broken", "links_welded", "vx"):
        assert np.array_equal(a[v].values, b[v].values, equal_nan=True), v
