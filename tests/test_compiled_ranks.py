"""The compiled several-rank block (engine.rank_block) against the staged path it replaces:
bitwise the same state, sensor records, friction records and traffic counts on 2 and 3 ranks
for a grid job (periodic, columns handed over), a coupled hybrid job (automata following
their columns to new owners) and the friction scene (the default job: coupling, interface
band, sensors, friction measures, QFL). ``HPC_MCA_STAGED=1`` forces the staged path.

No tolerance anywhere: both paths run the same compiled stages on the same inputs in the
same order, the exchanges move the same buffers and the reduction is a minimum (exact), so
any difference is a defect."""
import json

import numpy as np
import pytest

from helpers import ROOT, read_sensors, run_cli
from test_mpi import SHEAR, SLIDE

pytestmark = pytest.mark.mpi

DEFAULT = f"{ROOT}/hpc_mca/jobs/default.toml"


def _run(tmp_path, monkeypatch, job, ranks, staged, steps):
    tag = f"{'staged' if staged else 'compiled'}{ranks}"
    out = tmp_path / f"out_{tag}"
    dump = tmp_path / f"state_{tag}.npz"
    if staged:
        monkeypatch.setenv("HPC_MCA_STAGED", "1")
    else:
        monkeypatch.delenv("HPC_MCA_STAGED", raising=False)
    args = ["run"] + ([str(job)] if job else []) + ["--out", str(out), "--dump-state",
                                                    str(dump), "--steps", str(steps)]
    res = run_cli(args, ranks=ranks, cwd=tmp_path, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["step_path"] == ("staged" if staged else "compiled"), summary["step_path"]
    return np.load(dump), read_sensors(out), summary


def _compare(tmp_path, monkeypatch, job, ranks, steps, kinds, variables=("vx", "vy")):
    a, sa, ja = _run(tmp_path, monkeypatch, job, ranks, True, steps)
    b, sb, jb = _run(tmp_path, monkeypatch, job, ranks, False, steps)
    assert a.files == b.files
    for k in a.files:
        assert np.array_equal(a[k], b[k]), f"{k} differs on {ranks} ranks"
    for v in variables:
        assert np.array_equal(sa[v].values, sb[v].values, equal_nan=True), v
    assert ja["steps"] == jb["steps"] == steps
    # the same messages and bytes per step of every kind, counted on both paths
    for k in kinds:
        assert ja["traffic"][k]["messages_per_step_max"] > 0, (k, ja["traffic"])
        for field in ("messages_per_step_max", "bytes_per_step_max", "bytes_per_step_mean"):
            assert ja["traffic"][k][field] == jb["traffic"][k][field], (k, field)
    # communication time is measured on the compiled path too (and is part of the wall)
    assert all(0.0 < s < jb["wall_s"] for s in jb["comm_s_per_rank"]), jb["comm_s_per_rank"]
    return ja, jb


@pytest.mark.parametrize("ranks", [2, 3])
def test_grid_job_same_on_compiled_and_staged_path(tmp_path, monkeypatch, ranks):
    job = tmp_path / "slide.toml"
    job.write_text(SLIDE.format(steps=100000))
    ja, jb = _compare(tmp_path, monkeypatch, job, ranks, 1200, ("halo", "reductions"),
                      ("vx", "vy", "stress_intensity"))
    assert ja["columns_handed_over"] == jb["columns_handed_over"] > 0


@pytest.mark.parametrize("ranks", [2, 3])
def test_coupled_hybrid_same_on_compiled_and_staged_path(tmp_path, monkeypatch, ranks):
    job = tmp_path / "shear.toml"
    job.write_text(SHEAR.format(steps=100000))
    _compare(tmp_path, monkeypatch, job, ranks, 400, ("halo", "stages", "reductions"),
             ("vx", "vy", "pressure"))


@pytest.mark.parametrize("ranks", [2, 3])
def test_friction_scene_same_on_compiled_and_staged_path(tmp_path, monkeypatch, ranks):
    ja, jb = _compare(tmp_path, monkeypatch, None, ranks, 500,
                      ("halo", "stages", "reductions"),
                      ("vx", "pressure", "friction_force", "normal_force",
                       "friction_coefficient", "links_broken", "links_welded",
                       "qfl_thickness"))
    assert ja["links_broken"] == jb["links_broken"]
