"""Snapshots do not depend on the decomposition: the friction job (hpc_mca/jobs/default.toml)
run 100 steps on 1, 2 and 3 ranks writes the same snapshot files, every dataset and
attribute of the netCDF and the VTKHDF file equal (bitwise; NaN where NaN), also when rank 0
takes the rows in ranges much smaller than the job (io.snapshots.CHUNK = 50 rows on 2 and 3
ranks: 280 automata, ~700 pairs and 41-column grid parts in many ranges; the default on 1)."""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from helpers import MPI_TIMEOUT, ROOT, mpiexec

pytestmark = pytest.mark.mpi

WORKER = textwrap.dedent("""
    import sys
    import hpc_mca.io.snapshots as snapshots
    if sys.argv[1] != "default":
        snapshots.CHUNK = int(sys.argv[1])
    from hpc_mca.cli.main import main
    sys.exit(main(sys.argv[2:]))
""")


def _nc(path):
    import netCDF4

    out = {}
    with netCDF4.Dataset(path) as ds:
        ds.set_auto_mask(False)
        out.update({"@" + k: ds.getncattr(k) for k in ds.ncattrs()})
        out.update({"dim " + k: len(d) for k, d in ds.dimensions.items()})
        for k, v in ds.variables.items():
            out[k] = np.asarray(v[:])
            out.update({f"{k}@{a}": v.getncattr(a) for a in v.ncattrs()})
    return out


def _h5(path):
    import h5py

    out = {}
    with h5py.File(path) as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            out.update({f"{name}@{a}": v for a, v in obj.attrs.items()})
        f.visititems(visit)
        out.update({"@" + k: v for k, v in f.attrs.items()})
    return out


def _differ(a, b):
    keys = sorted(set(a) | set(b))
    return [k for k in keys if k not in a or k not in b or not np.array_equal(
        np.asarray(a[k]), np.asarray(b[k]), equal_nan=np.asarray(a[k]).dtype.kind == "f")]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    work = tmp_path_factory.mktemp("snapshot_ranks")
    with open(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")) as f:
        text = f.read()
    # a snapshot at the start and one at step 64 (dt = 1.59e-13 s)
    text = text.replace('dir = "output/default"',
                        'dir = "out"\nsnapshot_times = [0.0, 1.0e-11]')
    (work / "job.toml").write_text(text)
    (work / "worker.py").write_text(WORKER)
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    out = {}
    for ranks, chunk in ((1, "default"), (2, "50"), (3, "50")):
        cmd = [mpiexec(), "-n", str(ranks), sys.executable, str(work / "worker.py"), chunk,
               "run", str(work / "job.toml"), "--out", str(work / f"o{ranks}"),
               "--steps", "100"]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=work,
                              timeout=MPI_TIMEOUT)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[ranks] = work / f"o{ranks}" / "snapshots"
    return out


@pytest.mark.parametrize("ranks", [2, 3])
def test_snapshots_are_the_same_on_any_rank_count(runs, ranks):
    names = sorted(os.listdir(runs[1]))
    assert names == ["snap_000000001.nc", "snap_000000001.vtkhdf",
                     "snap_000000064.nc", "snap_000000064.vtkhdf"]
    assert sorted(os.listdir(runs[ranks])) == names
    for name in names:
        read = _nc if name.endswith(".nc") else _h5
        a, b = read(runs[1] / name), read(runs[ranks] / name)
        assert len(a) > 40, name                  # the files hold what they should
        assert _differ(a, b) == [], name


@pytest.mark.parametrize("ranks", [1, 2, 3])
def test_snapshot_bodies_are_those_of_the_whole_link_graph(runs, ranks):
    # linked_to is counted where the automata are (engine.bodies); it must be what
    # analysis.bodies.linked_body gives over the whole job's links as the netCDF file
    # lists them. At the start the links cut by the contact surface part the layer into the
    # lower and the upper body: both classes present, every automaton with a side
    import h5py
    import netCDF4

    from hpc_mca.analysis.bodies import linked_body

    for name in ("snap_000000001", "snap_000000064"):
        with netCDF4.Dataset(runs[ranks] / f"{name}.nc") as ds:
            v = {k: np.asarray(ds[k][:]) for k in ("mca_gid", "pair_i", "pair_j", "pair_state",
                                                   "mca_anchor", "mca_contact_side", "mca_y")}
        ref = linked_body(v["mca_gid"], v["pair_i"], v["pair_j"], v["pair_state"],
                          v["mca_anchor"] != 0, v["mca_contact_side"], v["mca_y"])
        with h5py.File(runs[ranks] / f"{name}.vtkhdf") as f:
            pd = f["VTKHDF/automata/PointData"]
            linked, side = pd["linked_to"][()], pd["contact_side"][()]
        assert np.array_equal(linked, ref), name
        assert set(np.unique(linked)) >= {0, 1} and np.all(side >= 0), name
