"""Decomposition independence: bitwise-identical states on 1, 2 and 3 ranks; failures abort."""
import json

import numpy as np
import pytest

from helpers import ROOT, run_cli_batch

# the module fixture below runs 9 jobs in the first test's setup: the per-test limit
# (600 s) covers that setup, so it is raised here; each launch keeps its own limit
pytestmark = [pytest.mark.mpi, pytest.mark.timeout(1800)]

SLIDE = """
# a periodic block pushed along x at 60 m/s by its top and bottom rows: it slides by more
# than one strip width of a 3-rank run, so columns must be handed to the neighbours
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
[[blocks]]
kind = "grid"
material = "steel"
x = [0.0, 0.03]
y = [0.0, 0.008]
cell = 0.001
[grid]
viscosity_quadratic = 2.0
viscosity_linear = 0.1
hourglass = 0.05
[[boundaries]]
side = "bottom"
type = "velocity"
vx = {{ type = "ramp", value = 60.0, rise = 2e-5 }}
vy = 0.0
[[boundaries]]
side = "top"
type = "velocity"
vx = {{ type = "ramp", value = 60.0, rise = 2e-5 }}
vy = {{ type = "ricker", amplitude = 1.0, frequency = 2e5, delay = 1e-5 }}
[[sensors]]
name = "mid"
x = 0.015
y = 0.004
"""


SHEAR = """
# hybrid column sheared by its automata: the lower grid block flows plastically under a layer
# of automata whose top row is driven at 100 m/s, so its interface row runs ahead of the
# column centres by more than one column; on 2 ranks the coupled automata must stay with
# their interface columns' owners
[time]
steps = {steps}
courant = 0.5
[domain]
periodic_x = true
[[materials]]
name = "soft"
density = 7800.0
young = 210e9
poisson = 0.3
yield_stress = 1.0e8
[[materials]]
name = "steel"
density = 7800.0
young = 210e9
poisson = 0.3
[[blocks]]
name = "lower"
kind = "grid"
material = "soft"
x = [0.0, 0.016]
y = [0.0, 0.005]
cell = 0.001
[[blocks]]
name = "layer"
kind = "mca"
packing = "square"
material = "steel"
x = [0.0, 0.016]
y = [0.005, 0.007]
cell = 0.001
[grid]
viscosity_quadratic = 2.0
viscosity_linear = 0.1
hourglass = 0.05
[[boundaries]]
side = "bottom"
type = "fixed"
[[boundaries]]
side = "top"
type = "velocity"
vx = {{ type = "ramp", value = 100.0, rise = 5e-6 }}
vy = 0.0
[[sensors]]
name = "mid"
x = 0.008
y = 0.004
"""


# The three bitwise comparisons below run their jobs from one module fixture: one mpiexec
# launch per rank count runs all three jobs (tests/mpi_batch.py), 3 launches instead of 9.
JOBS = {
    "lamb": (f"{ROOT}/jobs/lamb_grid.toml", ["--steps", "300"]),
    "slide": ("slide.toml", []),
    "shear": ("shear.toml", []),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{(job, ranks): (state npz, output dir)} of every job of JOBS on 1, 2 and 3 ranks, or
    {(job, ranks): error text} where a run failed (the test of that job reports it)."""
    tmp = tmp_path_factory.mktemp("mpi")
    (tmp / "slide.toml").write_text(SLIDE.format(steps=3000))
    (tmp / "shear.toml").write_text(SHEAR.format(steps=500))
    out = {}
    for ranks in (1, 2, 3):
        cmds = []
        for name, (job, extra) in JOBS.items():
            cmds.append(["run", str(tmp / job), "--out", str(tmp / f"{name}_out{ranks}"),
                         "--dump-state", str(tmp / f"{name}_state{ranks}.npz"), *extra])
        for name, res in zip(JOBS, run_cli_batch(cmds, ranks, cwd=tmp)):
            out[name, ranks] = ((np.load(tmp / f"{name}_state{ranks}.npz"),
                                 tmp / f"{name}_out{ranks}") if res.returncode == 0
                                else res.stdout + res.stderr)
    return out


def _run(runs, job, ranks):
    res = runs[job, ranks]
    assert not isinstance(res, str), res
    return res


def _assert_same(a, b):
    assert a.files == b.files
    for k in a.files:
        assert np.array_equal(a[k], b[k]), f"{k} differs (max {np.abs(a[k] - b[k]).max()})"


def test_lamb_bitwise_identical_on_1_2_3_ranks(runs):
    ref, _ = _run(runs, "lamb", 1)
    for n in (2, 3):
        st, _ = _run(runs, "lamb", n)
        _assert_same(ref, st)


def test_sliding_periodic_block_bitwise_and_hands_over_columns(runs):
    import xarray as xr

    ref, out1 = _run(runs, "slide", 1)
    # displacement of the block: > 1/3 of the period (one strip width on 3 ranks)
    dx = ref["part0_nodes"][..., 0]
    assert dx.mean() > 0.012, dx.mean()
    for n in (2, 3):
        st, out = _run(runs, "slide", n)
        _assert_same(ref, st)
        stats = json.loads((out / "summary.json").read_text())
        assert stats["columns_handed_over"] >= 10, stats
        with xr.open_dataset(out / "sensors.nc") as a, xr.open_dataset(out1 / "sensors.nc") as b:
            assert np.array_equal(a.vx.values, b.vx.values)
            assert np.array_equal(a.stress_intensity.values, b.stress_intensity.values)


def test_sheared_interface_row_keeps_automata_with_their_columns(runs):
    # regression: coupled automata used to migrate by their own x and grid columns by their
    # centre; once the interface row ran more than one column ahead of the centres the
    # rank owning an automaton no longer held its node column (CouplingError)
    ref, _ = _run(runs, "shear", 1)
    dx = ref["part0_nodes"][..., 0] / 1e-3                 # in columns (h = 1 mm)
    offset = dx[:, -1].mean() - dx.mean(axis=1).mean()
    assert offset > 1.5, offset                             # the case that used to fail
    for n in (2, 3):
        st, out = _run(runs, "shear", n)
        _assert_same(ref, st)
        # both kinds of neighbour rebuild ran (so both are within the bitwise comparison):
        # those that keep every automaton where it is (the ghost layers still cover what
        # they must) and those that migrate automata (the interface row changes strips)
        rebuilds = json.loads((out / "summary.json").read_text())["neighbour_rebuilds"]
        assert rebuilds["kept"] > 0 and rebuilds["migrated"] > 0, rebuilds


def test_exception_on_one_rank_aborts_all(tmp_path):
    import os
    import subprocess
    import sys
    from helpers import mpiexec

    env = dict(os.environ, HPC_MCA_FAULT="1:5", PYTHONPATH=ROOT)
    cmd = [mpiexec(), "-n", "2", sys.executable, "-m", "hpc_mca", "run",
           f"{ROOT}/jobs/lamb_grid.toml", "--out", str(tmp_path / "o"), "--steps", "100000"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    assert "[rank 1/2]" in res.stderr and "injected fault on rank 1 at step 5" in res.stderr
