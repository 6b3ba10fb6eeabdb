"""Tests of the job-file loader :mod:`hpc_mca.config`.

The bad-job corpus lives in ``tests/bad_jobs/NN_description.toml``; each file starts with

    # expect: <substring of the error message>
    # key: <key path the error must name, or (none)>
"""
from __future__ import annotations

import copy
import datetime as dt
import importlib
import math
import os
import pickle
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hpc_mca.config import (Block, Boundary, GridOptions, History, Job, JobError, Material,
                            OutputSpec, Sensor, TimeSpec, load_job, parse_job)
from hpc_mca.config.loader import _build

REPO = Path(__file__).resolve().parents[1]
BAD_DIR = Path(__file__).resolve().parent / "bad_jobs"
BAD_FILES = sorted(BAD_DIR.glob("*.toml"))


def _header(path: Path) -> tuple[str, str | None]:
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# expect: "), f"{path.name}: first line must be '# expect: ...'"
    expect = lines[0][len("# expect: "):]
    key = None
    if len(lines) > 1 and lines[1].startswith("# key: "):
        key = lines[1][len("# key: "):].strip()
        key = None if key == "(none)" else key
    return expect, key


# --------------------------------------------------------------------------- corpus
def test_corpus_is_big_enough():
    assert len(BAD_FILES) >= 20
    for path in BAD_FILES:
        assert path.name[:2].isdigit() and path.name[2] == "_", path.name


@pytest.mark.parametrize("path", BAD_FILES, ids=[p.stem for p in BAD_FILES])
def test_bad_job(path: Path, monkeypatch):
    expect, key = _header(path)
    with pytest.raises(JobError) as info:
        load_job(path)
    err = info.value
    msg = str(err)
    assert expect in msg
    assert "\n" not in msg and "\r" not in msg and msg.strip() == msg
    assert msg.startswith(f"{path}: ")
    assert err.source == str(path)
    assert err.key == key
    if key is not None:
        assert f": {key}" in msg
    # Given a bare file name (as a user in that directory would), the message starts with it.
    monkeypatch.chdir(BAD_DIR)
    with pytest.raises(JobError) as info2:
        load_job(path.name)
    assert str(info2.value).startswith(f"{path.name}: ")
    assert expect in str(info2.value)


@pytest.mark.parametrize("path", BAD_FILES, ids=[p.stem for p in BAD_FILES])
def test_bad_job_from_string(path: Path):
    expect, _ = _header(path)
    with pytest.raises(JobError) as info:
        parse_job(path.read_text(), source="job.toml")
    assert str(info.value).startswith("job.toml: ")
    assert expect in str(info.value)


# --------------------------------------------------------------------------- good job
GOOD = """
[job]
description = "hybrid test"

[time]
end = 2.0e-4
courant = 0.5

[domain]
periodic_x = true

[[materials]]
name = "steel"
density = 7800        # int accepted, converted
young = 210e9
poisson = 0.3

[[materials]]
name = "rock"
density = 2700.0
young = 50e9
poisson = 0.25
yield_stress = 1e8
hardening = 1e9

[[blocks]]
name = "body"
kind = "grid"
material = "steel"
x = [0.0, 1.0]
y = [0.0, 0.5]
cell = 0.01

[[blocks]]
kind = "mca"
material = "rock"
x = [0.0, 1.0]
y = [0.5, 0.6]
cell = 0.02

[[blocks]]
kind = "grid"
material = "steel"
x = [0, 1]
y = [-0.2, 0]
cell = 0.01

[grid]
viscosity_quadratic = 2.0
hourglass = 0.1

[[boundaries]]
side = "top"
type = "traction"
range = [0.4, 0.6]
ty = { type = "ricker", amplitude = -1e6, frequency = 1e5 }

[[boundaries]]
side = "bottom"
type = "velocity"
vx = 0

[[boundaries]]
side = "bottom"
type = "traction"
range = [0.0, 0.5]
ty = { type = "gaussian", amplitude = 2.0, width = 1e-6 }

[[sensors]]
name = "s1"
x = 0.1
y = 0.5

[[sensors]]
name = "corner"
x = 1.0
y = -0.2
"""

MINIMAL = """
[time]
steps = 10
courant = 1.0

[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3

[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 1.0]
y = [0.0, 0.5]
cell = 0.01
"""


@pytest.fixture
def good() -> Job:
    return parse_job(GOOD, source="cases/hybrid_case.toml")


def test_good_job_structure(good: Job):
    assert good.name == "hybrid_case"              # file stem of source
    assert good.description == "hybrid test"
    assert good.source == "cases/hybrid_case.toml"
    assert good.text == GOOD
    assert good.periodic_x is True
    assert good.time == TimeSpec(end=2.0e-4, steps=None, courant=0.5)
    assert good.bounds == (0.0, 1.0, -0.2, 0.6)
    assert [b.name for b in good.blocks] == ["body", "block1", "block2"]
    body, mca, lower = good.blocks
    assert (body.nx, body.ny) == (100, 50)
    assert (mca.nx, mca.ny) == (50, 5)
    assert (lower.nx, lower.ny) == (100, 20)
    assert body.packing is None and mca.packing == "square"
    assert isinstance(lower.x0, float) and isinstance(lower.x1, float)
    assert good.grid_cell == pytest.approx(0.01)
    assert good.has_mca
    assert good.material_index("rock") == 1
    assert good.material("rock").yield_stress == 1e8
    with pytest.raises(KeyError):
        good.material("gold")
    assert good.grid == GridOptions(viscosity_quadratic=2.0, viscosity_linear=0.0, hourglass=0.1)
    assert good.output == OutputSpec(dir="output", sensor_interval=1, progress_interval=0)
    assert good.sensors == (Sensor("s1", 0.1, 0.5), Sensor("corner", 1.0, -0.2))


def test_material_derived_values(good: Job):
    steel = good.material("steel")
    assert isinstance(steel.density, float) and steel.density == 7800.0
    assert steel.yield_stress == math.inf and steel.hardening == 0.0 and steel.is_elastic
    E, nu, rho = 210e9, 0.3, 7800.0
    G = E / (2 * (1 + nu))
    K = E / (3 * (1 - 2 * nu))
    assert steel.shear_modulus == pytest.approx(G)
    assert steel.bulk_modulus == pytest.approx(K)
    assert steel.lame_lambda == pytest.approx(E * nu / ((1 + nu) * (1 - 2 * nu)))
    assert steel.p_modulus == pytest.approx(E * (1 - nu) / ((1 + nu) * (1 - 2 * nu)))
    assert steel.cp == pytest.approx(6020.0, abs=1.0)
    assert steel.cs == pytest.approx(3218.0, abs=1.0)


def test_boundaries(good: Job):
    top, bottom_v, bottom_t = good.boundaries
    assert (top.side, top.type, top.a, top.b) == ("top", "traction", 0.4, 0.6)
    assert top.vx is None and top.vy is None and top.tx is None
    assert top.ty.kind == "ricker"
    assert top.ty.param("delay") == pytest.approx(1.5e-5)       # default 1.5 / f
    assert (bottom_v.a, bottom_v.b) == (0.0, 1.0)                 # whole side by default
    assert bottom_v.vx == History.constant(0.0) and bottom_v.vy is None
    # a velocity on x and a traction on y may share a segment (mixed condition)
    assert bottom_t.ty.param("delay") == pytest.approx(4e-6)     # default 4 * width


def test_defaults_minimal():
    job = parse_job(MINIMAL)
    assert job.name == "job" and job.description == "" and job.source == "job.toml"
    assert job.time == TimeSpec(end=None, steps=10, courant=1.0)
    assert job.periodic_x is False and not job.has_mca
    assert job.blocks[0].name == "block0" and job.blocks[0].packing is None
    assert job.grid == GridOptions(0.0, 0.0, 0.0)
    assert job.boundaries == () and job.sensors == ()
    assert job.output == OutputSpec("output", 1, 0)
    assert job.material("steel") == Material("steel", 7800.0, 210e9, 0.3, math.inf, 0.0)
    assert job.blocks[0] == Block("block0", "grid", "steel", 0.0, 1.0, 0.0, 0.5, 0.01, None,
                                  model="lagrangian")


def test_grid_block_model_key():
    # blocks[].model picks the zone model of a grid block: Wilkins zones unless asked;
    # bad values and the key on an mca block are refused by tests/bad_jobs/52_, 53_
    assert parse_job(MINIMAL).blocks[0].model == "lagrangian"
    text = MINIMAL.replace('kind = "grid"', 'kind = "grid"\nmodel = "linear"')
    job = parse_job(text)
    assert job.blocks[0].model == "linear"
    assert "linear zones" in job.describe()
    mca = parse_job(MINIMAL.replace('kind = "grid"', 'kind = "mca"').replace(
        "courant = 1.0", "courant = 0.8"))
    assert mca.blocks[0].model is None


def test_mca_only_job_has_no_grid_cell():
    text = MINIMAL.replace('kind = "grid"', 'kind = "mca"\npacking = "hex_y"').replace(
        "courant = 1.0", "courant = 0.8")
    job = parse_job(text)
    assert job.grid_cell is None and job.has_mca and job.blocks[0].packing == "hex_y"


def test_job_is_hashable_and_picklable(good: Job):
    again = pickle.loads(pickle.dumps(good))
    assert again == good and hash(again) == hash(good)
    assert again.boundaries[0].ty(1.5e-5) == good.boundaries[0].ty(1.5e-5)
    assert "hybrid_case" in good.describe()


def test_load_job_reads_file(tmp_path: Path):
    path = tmp_path / "my_run.toml"
    path.write_text(MINIMAL)
    job = load_job(path)
    assert job.name == "my_run" and job.source == str(path) and job.text == MINIMAL
    assert load_job(str(path)) == job


def test_unreadable_file(tmp_path: Path):
    with pytest.raises(JobError) as info:
        load_job(tmp_path / "nope.toml")
    assert str(info.value).startswith(f"{tmp_path / 'nope.toml'}: cannot read job file")
    with pytest.raises(JobError, match="is a directory"):
        load_job(tmp_path)
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'[job]\nname = "caf\xe9"\n')
    with pytest.raises(JobError, match="not valid UTF-8"):
        load_job(bad)


def test_job_error_pickles():
    err = JobError("must be > 0", source="a.toml", key="time.end", value=-1.0)
    assert str(err) == "a.toml: time.end = -1.0: must be > 0"
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) and again.key == "time.end"


# --------------------------------------------------------------------------- histories
def test_history_constant_and_describe():
    h = History.constant(3)
    assert h(0.0) == 3.0 and h(1e9) == 3.0 and h.describe() == "constant 3"
    assert History("constant", {"value": 3.0}) == h and hash(h) == hash(History.constant(3.0))


def test_history_ricker():
    A, f, d = 2.5, 1e5, 3e-5
    h = History("ricker", {"amplitude": A, "frequency": f, "delay": d})
    assert h(d) == pytest.approx(A)                              # peak at t = delay
    tau0 = 1.0 / (math.pi * f * math.sqrt(2.0))                  # zero crossing
    assert h(d + tau0) == pytest.approx(0.0, abs=1e-12)
    tau = 4e-6
    x = (math.pi * f * tau) ** 2
    assert h(d - tau) == pytest.approx(A * (1 - 2 * x) * math.exp(-x))
    assert History("ricker", {"amplitude": 1.0, "frequency": 2e4}).param("delay") == \
        pytest.approx(1.5 / 2e4)
    assert "ricker(" in h.describe() and "Hz" in h.describe()


def test_history_gaussian():
    h = History("gaussian", {"amplitude": 2.0, "width": 1e-6})
    assert h.param("delay") == pytest.approx(4e-6)
    assert h(4e-6) == pytest.approx(2.0)
    assert h(5e-6) == pytest.approx(2.0 * math.exp(-0.5))


def test_history_ramp():
    h = History("ramp", {"value": 4.0, "rise": 2e-6})
    assert h(-1.0) == 0.0 and h(0.0) == 0.0
    assert h(1e-6) == pytest.approx(2.0)
    assert h(2e-6) == 4.0 and h(1.0) == 4.0


def test_history_table():
    h = History("table", {"t": [0.0, 1e-6, 3e-6], "value": [0.0, 1.0, -1.0]})
    assert h(-5.0) == 0.0
    assert h(0.5e-6) == pytest.approx(0.5)
    assert h(1e-6) == pytest.approx(1.0)
    assert h(2e-6) == pytest.approx(0.0, abs=1e-12)
    assert h(2.5e-6) == pytest.approx(-0.5)
    assert h(10.0) == -1.0
    assert h.param("t") == (0.0, 1e-6, 3e-6)                    # tuples: hashable
    hash(h)
    assert pickle.loads(pickle.dumps(h))(0.5e-6) == pytest.approx(0.5)
    assert h.as_dict() == {"type": "table", "t": [0.0, 1e-6, 3e-6], "value": [0.0, 1.0, -1.0]}


def test_history_direct_construction_errors():
    with pytest.raises(ValueError, match="unknown history kind"):
        History("sine", {})
    with pytest.raises(ValueError, match="frequency"):
        History("ricker", {"amplitude": 1.0, "frequency": -1.0})


def test_history_parsed_from_job():
    text = MINIMAL + """
[[boundaries]]
side = "left"
type = "velocity"
vx = { type = "ramp", value = 1.0, rise = 1e-6 }
vy = { type = "table", t = [0, 1e-6], value = [0, 2] }
"""
    bc = parse_job(text).boundaries[0]
    assert bc.vx(0.5e-6) == pytest.approx(0.5)
    assert bc.vy(0.25e-6) == pytest.approx(0.5)


# --------------------------------------------------------------------------- details
@pytest.mark.parametrize("snippet, expect", [
    ("[time]\nend = 1e-4\ncourant = 0.5\n[time.extra]\n", "time.extra: unknown key"),
    ('[job]\nnam = "x"\n', "job.nam: unknown key (did you mean 'name'?)"),
    ("[domain]\nperiodic_x = 1\n", "domain.periodic_x = 1: expected a boolean"),
    ("[output]\nprogress_interval = -1\n", "output.progress_interval = -1: must be >= 0"),
    ('[output]\ndir = ""\n', "output.dir = '': must not be empty"),
    ("[grid]\nviscosity_linear = -0.1\n", "grid.viscosity_linear = -0.1: must be >= 0"),
])
def test_extra_sections(snippet: str, expect: str):
    text = MINIMAL.replace("[time]\nsteps = 10\ncourant = 1.0\n", "") if snippet.startswith(
        "[time]") else MINIMAL
    with pytest.raises(JobError) as info:
        parse_job(text + "\n" + snippet)
    assert expect in str(info.value)


def test_nonfinite_numbers_rejected_but_inf_yield_allowed():
    with pytest.raises(JobError, match=r"materials\[0\].young = inf: must be a finite number"):
        parse_job(MINIMAL.replace("young = 210e9", "young = inf"))
    with pytest.raises(JobError, match="must be a finite number"):
        parse_job(MINIMAL.replace("young = 210e9", "young = nan"))
    job = parse_job(MINIMAL.replace("poisson = 0.3", "poisson = 0.3\nyield_stress = inf"))
    assert job.materials[0].yield_stress == math.inf


def test_float_steps_even_if_whole():
    with pytest.raises(JobError, match=r"time.steps = 10.0: expected an integer, got float"):
        parse_job(MINIMAL.replace("steps = 10", "steps = 10.0"))


def test_courant_limit_depends_on_mca():
    parse_job(MINIMAL)                                           # 1.0 is fine for grid only
    text = MINIMAL.replace('kind = "grid"', 'kind = "mca"')
    with pytest.raises(JobError, match=r"time.courant = 1.0: must be in \(0, 0.8\]"):
        parse_job(text)


def test_sensor_on_boundary_and_overlapping_boundaries_of_other_components():
    text = MINIMAL + """
[[sensors]]
name = "edge"
x = 0.0
y = 0.5

[[boundaries]]
side = "top"
type = "velocity"
vy = -1.0

[[boundaries]]
side = "top"
type = "traction"
range = [0.2, 0.4]
tx = 1e5
"""
    job = parse_job(text)
    assert job.sensors[0] == Sensor("edge", 0.0, 0.5)
    assert [b.type for b in job.boundaries] == ["velocity", "traction"]


def _mutations(data):
    """Yield (path, mutated copy) with each leaf replaced by values of wrong types."""
    wrong = ["text", True, 1.5, -3, [1, "a"], {"type": "x"}, dt.datetime(2020, 1, 1), [], {}]

    def walk(node, path):
        items = node.items() if isinstance(node, dict) else enumerate(node)
        for k, v in list(items):
            yield path + (k,)
            if isinstance(v, (dict, list)):
                yield from walk(v, path + (k,))

    for path in walk(data, ()):
        for w in wrong:
            new = copy.deepcopy(data)
            node = new
            for k in path[:-1]:
                node = node[k]
            node[path[-1]] = w
            yield path, new
        new = copy.deepcopy(data)                                   # deletion
        node = new
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
        yield path, new


def test_any_mutation_gives_job_error_or_job():
    """Whatever a user writes, the loader answers with a Job or a one-line JobError."""
    data = tomllib.loads(GOOD)
    count = 0
    for path, mutated in _mutations(data):
        try:
            _build(mutated, GOOD, "m.toml")
        except JobError as err:
            assert "\n" not in str(err), (path, str(err))
        count += 1
    assert count > 500


# --------------------------------------------------------------------------- CLI
def _cli_available() -> bool:
    try:
        importlib.import_module("hpc_mca.cli.main")
    except Exception:
        return False
    return True


@pytest.mark.skipif(not _cli_available(), reason="hpc_mca.cli.main cannot be imported")
@pytest.mark.parametrize("name", ["02_unknown_key_did_you_mean.toml", "11_overlapping_blocks.toml",
                                  "24_toml_syntax_error.toml"])
def test_cli_check_reports_one_line(name: str, tmp_path: Path):
    bad = BAD_DIR / name
    expect, _ = _header(bad)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    proc = subprocess.run([sys.executable, "-m", "hpc_mca", "check", str(bad)], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=120)
    if "ModuleNotFoundError: No module named 'hpc_mca." in proc.stderr:
        pytest.skip("the CLI needs a part of hpc_mca that is not written yet: "
                    + proc.stderr.strip().splitlines()[-1])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].strip(), proc.stderr
    assert lines[0].startswith("error:")
    assert "Traceback" not in proc.stderr
    assert expect in lines[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "jobs")
                                        .glob("*.toml")), ids=lambda p: p.name)
def test_shipped_job_files_are_valid(path):
    # every job users are pointed to must parse (a typo in a long job would otherwise be
    # found only when the batch job starts)
    job = parse_job(path.read_text(), source=str(path))
    assert job.blocks


# --------------------------------------------------------------------------- extremes
@pytest.mark.parametrize("old, new, key, needle", [
    # each gave an OverflowError traceback (int(round(inf))) or a Job with c_p = inf
    ("cell = 0.01", "cell = 1e-320", "blocks[0].cell", "is not a finite number"),
    ("x = [0.0, 1.0]", "x = [-1e308, 1e308]", "blocks[0].x", "is not a finite number"),
    ("density = 7800.0", "density = 5e-324", "materials[0].name", "c_p = inf m/s"),
    ("young = 210e9", "young = 1.7e308", "materials[0].name", "must be finite"),
    # 1e6 cells and a half passed as "whole" (the tolerance was 1e-6 of the count)
    ("x = [0.0, 1.0]", "x = [0.0, 10000.005]", "blocks[0].cell", "1000000.49999"),
    # a 65-bit integer: TOML integers are 64-bit, numpy / HDF5 would overflow later
    ("steps = 10", "steps = 99999999999999999999", "time.steps", "64-bit range"),
])
def test_extreme_values_are_clean_errors(old, new, key, needle):
    text = MINIMAL.replace(old, new)
    assert text != MINIMAL
    with pytest.raises(JobError) as info:
        parse_job(text)
    assert info.value.key == key and needle in str(info.value), str(info.value)
    assert "\n" not in str(info.value)


def test_large_whole_counts_still_accepted():
    # 2e8 cells along x: the division's rounding (~1e-8 cell) is within the tolerance
    job = parse_job(MINIMAL.replace("cell = 0.01", "cell = 5e-9"))
    assert job.blocks[0].nx == 200_000_000 and job.blocks[0].ny == 100_000_000


@pytest.mark.parametrize("history", ['{ type = "ricker", amplitude = 1.0, frequency = 1e300 }',
                                     '{ type = "gaussian", amplitude = 1.0, width = 1e-300 }'])
def test_history_constants_that_overflow_are_clean_errors(history):
    # (pi f)^2 overflowed (OverflowError traceback), 1 / (2 width^2) divided by zero
    text = MINIMAL + f'\n[[boundaries]]\nside = "top"\ntype = "traction"\nty = {history}\n'
    with pytest.raises(JobError) as info:
        parse_job(text)
    assert info.value.key == "boundaries[0].ty" and "out of the float range" in str(info.value)
