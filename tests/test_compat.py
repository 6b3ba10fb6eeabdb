"""Restart compatibility (hpc_mca.config.compat): which job changes a checkpoint can take.

The unit tests compare job texts directly (no checkpoint needed); one end-to-end test runs a
small job, changes a block's cell and restarts with that change allowed: it must be refused
with a one-line message naming the key, never reach the state restore (which used to fail
with a numpy broadcasting traceback, or worse, succeed on a lattice of the same size).
"""
import os

import pytest

from helpers import run_cli

from hpc_mca.config import JobError
from hpc_mca.config.compat import (RestartError, check_allow_change, check_compatible,
                                   job_differences, review_restart, unknown_allowed)

BASE = """
[time]
steps = 40
courant = 0.5

[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3

[[materials]]
name = "soft"
density = 2000.0
young = 10e9
poisson = 0.25

[[blocks]]
name = "lower"
kind = "grid"
material = "steel"
x = [0.0, 1.0e-7]
y = [0.0, 2.5e-8]
cell = 5.0e-9

[[blocks]]
name = "layer"
kind = "mca"
material = "steel"
x = [0.0, 1.0e-7]
y = [2.5e-8, 4.0e-8]
cell = 2.5e-9
contact = { y = 3.25e-8, amplitude = 1.0e-9, wavelength = 2.5e-8, material = "soft", layer = 2.5e-9 }

[[sensors]]
name = "probe"
x = 5.0e-8
y = 1.0e-8

[[sensors]]
name = "top"
x = 5.0e-8
y = 4.0e-8
"""

PATH = "run/checkpoints/ckpt_000000040.h5"


def _review(new, allowed=()):
    return check_compatible(PATH, BASE, new, allowed)


def _refused(new, allowed=()):
    with pytest.raises(RestartError) as err:
        _review(new, allowed)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(PATH) or msg.startswith("--allow-change"), msg
    return msg


# ------------------------------------------------------------------ --allow-change names
@pytest.mark.parametrize("key, hint", [("time.ned", "time.end"), ("materals", "materials"),
                                       ("blocks[1].cel", "blocks[1].cell"),
                                       ("output.dri", "output.dir"),
                                       ("boundaries[0].ty.amplitud",
                                        "boundaries[0].ty.amplitude")])
def test_unknown_allowed_key_gets_did_you_mean(key, hint):
    # before: an --allow-change that names no key was accepted silently (and allowed nothing)
    assert unknown_allowed([key, "time.end"]) == [(key, hint)]
    with pytest.raises(JobError) as err:
        check_allow_change([key])
    assert str(err.value) == (f"--allow-change {key}: not a key of the job file (did you "
                              f"mean '{hint}'?); give a section or a key path, e.g. time.end, "
                              "output, materials[0].young")
    msg = _refused(BASE, [key])
    assert f"did you mean '{hint}'" in msg


@pytest.mark.parametrize("key", ["time", "time.end", "materials", "materials[0]",
                                 "materials[1].young", "blocks[1].contact.y", "sensors",
                                 "boundaries[3].ty", "boundaries[0].vx.type", "output",
                                 "checkpoint.keep", "absorbers[0].vy.value"])
def test_schema_keys_are_known(key):
    assert unknown_allowed([key]) == []


def test_allowed_key_that_did_not_change_gives_a_warning():
    new = BASE.replace("steps = 40", "steps = 80")
    warnings = []
    changed = check_compatible(PATH, BASE, new, ["time.steps", "output", "materials[0].young"],
                               warnings=warnings)
    assert changed == ["time.steps"]
    assert warnings == ["--allow-change output: nothing under output changed since the "
                        "checkpoint",
                        "--allow-change materials[0].young: nothing under materials[0].young "
                        "changed since the checkpoint"]


# ------------------------------------------------------------------ refused changes
def test_change_not_allowed_names_the_key_and_both_values():
    new = BASE.replace("young = 210e9", "young = 200e9")
    msg = _refused(new)
    assert msg == (f"{PATH}: checkpoint was written by a job with materials[0].young = "
                   "210000000000.0 Pa; this job has 200000000000.0 Pa (restart refused; pass "
                   "--allow-change KEY for each key that may change, e.g. --allow-change "
                   "materials[0].young)")
    assert _review(new, ["materials"]) == ["materials[0].young"]


def test_several_changes_listed_on_one_line():
    new = BASE.replace("young = 210e9", "young = 200e9").replace("steps = 40", "steps = 80")
    msg = _refused(new, ["time"])
    assert "materials[0].young" in msg and "also changed" not in msg
    msg = _refused(new)
    assert "materials[0].young" in msg and "; also changed: time.steps" in msg


@pytest.mark.parametrize("old, new, key, shown", [
    ("cell = 2.5e-9", "cell = 1.25e-9", "blocks[1].cell", "2.5e-09 m; this job has 1.25e-09 m"),
    ('cell = 5.0e-9', 'cell = 2.5e-9', "blocks[0].cell", "5e-09 m; this job has 2.5e-09 m"),
    ('x = [0.0, 1.0e-7]\ny = [2.5e-8', 'x = [0.0, 1.5e-7]\ny = [2.5e-8', "blocks[1].x",
     "[0.0, 1e-07] m; this job has [0.0, 1.5e-07] m"),
    ('material = "steel"\nx = [0.0, 1.0e-7]\ny = [2.5e-8', 'material = "soft"\nx = [0.0, 1.0e-7]\ny = [2.5e-8',
     "blocks[1].material", "'steel'; this job has 'soft'"),
    ('cell = 2.5e-9\n', 'cell = 2.5e-9\npacking = "hex_x"\n', "blocks[1].packing",
     "'square'; this job has 'hex_x'"),
    ("y = 3.25e-8, amplitude", "y = 3.5e-8, amplitude", "blocks[1].contact.y",
     "3.25e-08 m; this job has 3.5e-08 m"),
    ("density = 2000.0", "density = 2100.0", "materials[1].density",
     "2000.0 kg/m^3; this job has 2100.0 kg/m^3"),
    ('name = "soft"', 'name = "gel"', "materials[1].name", "'soft'; this job has 'gel'"),
])
def test_changes_that_reinterpret_the_state_are_refused_even_when_allowed(old, new, key, shown):
    # before: allowed, then restored onto another layout (numpy broadcast error, or silently
    # wrong when the array sizes happened to agree, e.g. a changed density: stored masses)
    text = BASE.replace(old, new, 1)
    assert text != BASE
    if "soft" in new and "material" in new:
        text = text.replace('material = "soft", layer', 'material = "steel", layer')
    if key == "materials[1].name":
        text = text.replace('material = "soft"', 'material = "gel"')
    top = key.split("[")[0].split(".")[0]
    msg = _refused(text, [top])
    assert msg.startswith(f"{PATH}: {key} cannot be changed on restart: the checkpoint's state "
                          f"is laid out for {key} = {shown} ("), msg
    assert msg.endswith("start a new run for this change)") or "; also changed:" in msg


@pytest.mark.parametrize("old, new, key, allow", [
    ("[time]", "[domain]\nperiodic_x = true\n[time]", "domain.periodic_x", "domain"),
    ("[time]", "[mca]\ninertia = \"disc\"\n[time]", "mca.inertia", "mca"),
    ("[time]", "[mca]\nvelocity_noise = 0.001\n[time]", "mca.velocity_noise", "mca"),
])
def test_options_fixed_in_the_state_are_refused(old, new, key, allow):
    msg = _refused(BASE.replace(old, new, 1), [allow])
    assert f"{key} cannot be changed on restart" in msg


def test_removed_sensor_or_block_is_refused_even_when_allowed():
    one_sensor = BASE[:BASE.index("[[sensors]]\nname = \"top\"")]
    msg = _refused(one_sensor, ["sensors"])
    assert "sensors cannot be changed on restart: the checkpoint's state is laid out for 2 " \
           "sensors; this job has 1 (number of sensors (columns of sensors.nc)" in msg


def test_renamed_sensor_needs_sensors_allowed():
    new = BASE.replace('name = "top"', 'name = "surface"')
    for allowed in ([], ["sensors[1]"], ["sensors[1].name"]):
        msg = _refused(new, allowed)
        assert msg == (f"{PATH}: sensor 'top' of the checkpointed job is 'surface' in this job "
                       "(sensors[1].name); its records in sensors.nc would go on under another "
                       "name (restart refused; pass --allow-change sensors if that is "
                       "intended)")
    assert _review(new, ["sensors"]) == ["sensors[1].name"]
    moved = BASE.replace("x = 5.0e-8\ny = 4.0e-8", "x = 6.0e-8\ny = 4.0e-8")
    assert _review(moved, ["sensors[1].x"]) == ["sensors[1].x"]     # a move keeps the name


def test_default_written_out_is_no_layout_change():
    # packing = "square" is the default: writing it out changes the text, not the state
    new = BASE.replace("cell = 2.5e-9\n", "cell = 2.5e-9\npacking = \"square\"\n")
    assert _review(new, ["blocks[1].packing"]) == ["blocks[1].packing"]


def test_old_text_of_an_older_schema_still_checked_by_key():
    # a checkpoint whose job text no longer parses (an old key): the frozen keys are then
    # found among the raw differences
    old = BASE.replace("[time]", "[legacy]\nflag = 1\n[time]")
    new = BASE.replace("cell = 2.5e-9", "cell = 1.25e-9")
    rev = review_restart(PATH, old, new, ["blocks"])
    assert [k for k, _, _ in rev.frozen] == ["blocks[1].cell"]
    with pytest.raises(RestartError, match=r"blocks\[1\].cell cannot be changed"):
        check_compatible(PATH, old, new, ["blocks"])


def test_unreadable_stored_job_text_is_a_restart_error():
    with pytest.raises(RestartError, match="checkpoint's job text is not valid TOML"):
        check_compatible(PATH, "[time\nsteps = ", BASE, [])
    with pytest.raises(RestartError, match="not valid TOML"):
        job_differences("x = ", BASE)


def test_engine_keeps_the_old_names():
    from hpc_mca.config import compat
    from hpc_mca.engine import checkpointing

    for name in ("RestartError", "check_compatible", "job_differences", "flatten"):
        assert getattr(checkpointing, name) is getattr(compat, name)


# ------------------------------------------------------------------ end to end
SMALL = """
[time]
steps = {steps}
courant = 0.5

[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3

[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 0.02]
y = [0.0, 0.01]
cell = {cell}

[[sensors]]
name = "s"
x = 0.01
y = 0.01

[checkpoint]
every_steps = 10
"""


def test_restart_with_changed_cell_is_refused_in_one_line(tmp_path):
    job = tmp_path / "job.toml"
    job.write_text(SMALL.format(steps=20, cell=0.001))
    res = run_cli(["run", str(job), "--out", str(tmp_path / "out")], cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    finer = tmp_path / "finer.toml"
    finer.write_text(SMALL.format(steps=40, cell=0.0005))
    res = run_cli(["run", str(finer), "--out", str(tmp_path / "out"), "--restart", "latest",
                   "--allow-change", "blocks", "--allow-change", "time"], cwd=tmp_path)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert "blocks[0].cell cannot be changed on restart: the checkpoint's state is laid out " \
           "for blocks[0].cell = 0.001 m; this job has 0.0005 m" in lines[0]
    assert sorted(os.listdir(tmp_path / "out" / "checkpoints")) == ["ckpt_000000010.h5",
                                                                    "ckpt_000000020.h5"]
