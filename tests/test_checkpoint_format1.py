"""A checkpoint of state format 1 (written before the automata carried ``contact_side`` and
``anchor``) restarts: the two fields are taken from the job's lattice, and the run continues
bitwise as from the format-2 checkpoint of the same step, on 1 and on 2 ranks. A state
format this code does not know is refused with one line, exit 2, nothing written.

The format-1 file is made from a format-2 one of the friction job (hpc_mca/jobs/default.toml,
a contact block: 280 automata, sides 0 and 1, anchors in the outer rows) as the previous code
wrote it: the two datasets absent, ``state_format_version`` = 1, the dataset list and the
attribute checksum to match (io.checkpoint), so the file passes verification."""
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from helpers import ROOT, run_cli, run_cli_batch
from test_mpi import SHEAR

N = 200          # steps before the checkpoint and after it (friction job, dt = 1.59e-13 s)
FIELDS = ("mca/automata/contact_side", "mca/automata/anchor")


def _rewrite(src, dst, version, drop=()):
    """Copy checkpoint ``src`` to ``dst`` with ``state_format_version`` = version and the
    datasets ``drop`` removed; the dataset list and the attribute checksum follow."""
    import h5py

    from hpc_mca.io.checkpoint import ATTRS_CHECKSUM, _attrs_crc32

    shutil.copyfile(src, dst)
    with h5py.File(dst, "r+") as f:
        for name in drop:
            del f[name]
        names = [n for n in json.loads(f.attrs["datasets"]) if n not in drop]
        f.attrs["datasets"] = json.dumps(names)
        f.attrs["state_format_version"] = np.int64(version)
        f.attrs[ATTRS_CHECKSUM] = np.int64(_attrs_crc32(f))


def _datasets(path):
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()])
                     if isinstance(obj, h5py.Dataset) else None)
    return out


def _files(directory):
    return {p.relative_to(directory): p.read_bytes() for p in directory.rglob("*")
            if p.is_file()}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The friction job run N steps on one rank with a checkpoint at N (format 2), and the
    same checkpoint rewritten as format 1."""
    tmp = tmp_path_factory.mktemp("format1")
    with open(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")) as f:
        text = f.read()
    text = text.replace('dir = "output/default"', 'dir = "out"')
    text += f"\n[checkpoint]\nevery_steps = {N}\nkeep = 3\n"
    (tmp / "job.toml").write_text(text)
    res = run_cli(["run", "job.toml", "--out", "first", "--steps", str(N)], ranks=1, cwd=tmp)
    assert res.returncode == 0, res.stdout + res.stderr
    ckpt2 = tmp / "first" / "checkpoints" / f"ckpt_{N:09d}.h5"
    ckpt1 = tmp / "format1.h5"
    _rewrite(ckpt2, ckpt1, 1, drop=FIELDS)
    return tmp, ckpt2, ckpt1


@pytest.mark.parametrize("job", ["friction", "no_contact"])
def test_lattice_fields_are_what_the_setup_gives(job):
    # the restart's fill of a format-1 checkpoint against the fields the set-up left on the
    # automata (one rank, the whole job): the friction job, and a job without a contact block
    # (its automata keep the fields' zero fill)
    from hpc_mca.config import parse_job
    from hpc_mca.parallel.comm import SerialWorld
    from hpc_mca.scenes.assemble import assemble
    from hpc_mca.scenes.strip_automata import lattice_fields

    if job == "friction":
        with open(os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")) as f:
            text = f.read()
    else:
        text = SHEAR.format(steps=10)
    job = parse_job(text, source="job.toml")
    model = assemble(job, SerialWorld())
    a, n = model.mca.sys.a, model.mca.n_owned
    gid = a["gid"][:n][::-1].copy()                   # any order
    got = lattice_fields(job, model.grid.geoms)(gid)
    assert sorted(got) == ["anchor", "contact_side"]
    for k, v in got.items():
        assert v.dtype == a[k].dtype and np.array_equal(v, a[k][:n][::-1]), k
    model.release()


def _restart_dir(tmp, name):
    """An output directory holding the first segment's sensor file (it travels with the
    checkpoint it belongs to)."""
    out = tmp / name
    out.mkdir()
    shutil.copyfile(tmp / "first" / "sensors.nc", out / "sensors.nc")
    return out


@pytest.mark.mpi
def test_format1_file_lacks_the_fields_and_verifies(work):
    import h5py

    from hpc_mca.io.checkpoint import verify_checkpoint

    _, ckpt2, ckpt1 = work
    verify_checkpoint(ckpt1)
    with h5py.File(ckpt1) as f1, h5py.File(ckpt2) as f2:
        assert not any(name in f1 for name in FIELDS)
        assert int(f1.attrs["state_format_version"]) == 1
        side = f2["mca/automata/contact_side"][()]
        # both bodies and the anchors present: a fill of zeros (or -1) would not pass below
        assert set(np.unique(side)) == {0, 1} and f2["mca/automata/anchor"][()].any()


@pytest.mark.mpi
@pytest.mark.parametrize("ranks", [1, 2])
def test_format1_restart_equals_format2_restart(work, ranks):
    import xarray as xr

    tmp, ckpt2, ckpt1 = work
    cmds, outs = [], {}
    for label, ckpt in (("f1", ckpt1), ("f2", ckpt2)):
        out = _restart_dir(tmp, f"{label}_r{ranks}")
        outs[label] = out
        cmds.append(["run", "job.toml", "--out", str(out), "--steps", str(2 * N),
                     "--restart", str(ckpt), "--dump-state", str(out / "state.npz")])
    res = run_cli_batch(cmds, ranks, tmp)
    for r in res:
        assert r.returncode == 0, r.stdout + r.stderr
    line = "restart: checkpoint state format 1, contact_side/anchor taken from the job's lattice"
    assert line in res[0].stdout and line not in res[1].stdout
    a, b = (np.load(outs[k] / "state.npz") for k in ("f1", "f2"))
    assert sorted(a.files) == sorted(b.files) and "mca_a_contact_side" in a.files
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k
    last = f"checkpoints/ckpt_{2 * N:09d}.h5"
    da, db = _datasets(outs["f1"] / last), _datasets(outs["f2"] / last)
    assert sorted(da) == sorted(db) and all(name in da for name in FIELDS)
    for k in da:
        assert np.array_equal(da[k], db[k]), k
    with xr.open_dataset(outs["f1"] / "sensors.nc") as sa, \
            xr.open_dataset(outs["f2"] / "sensors.nc") as sb:
        assert sa.sizes["time"] == sb.sizes["time"]
        for v in sa.data_vars:
            x, y = sa[v].values, sb[v].values
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), v


@pytest.mark.mpi
def test_unknown_state_format_is_refused(work):
    tmp, ckpt2, _ = work
    ckpt3 = tmp / "format3.h5"
    _rewrite(ckpt2, ckpt3, 3)
    out = _restart_dir(tmp, "f3")
    before = _files(out)
    res = run_cli(["run", "job.toml", "--out", str(out), "--steps", str(2 * N),
                   "--restart", str(ckpt3)], ranks=1, cwd=tmp)
    assert res.returncode == 2, res.stdout + res.stderr
    err = res.stderr.strip().splitlines()
    assert len(err) == 1, res.stderr
    assert "format3.h5" in err[0] and "state format version 3" in err[0] and "(1, 2)" in err[0]
    # nothing written: the files there are unchanged, no checkpoint or summary appeared; the
    # run log is opened (empty) before the checkpoint is read, as for every refused restart
    after = _files(out)
    assert after.pop(Path("run.log"), b"") == b""
    assert after == before
