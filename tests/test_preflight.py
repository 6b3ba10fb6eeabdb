"""Output checks before a run writes anything (hpc_mca.io.preflight.check_outputs).

Every refusal must leave the file system as it was: no output directory created, no probe
file left. Each test lists the tree before and after. A read-only file system is a real
one (a tmpfs remounted read-only, as in test_checkpoint_io), since root ignores permission
bits; where mounting is not permitted those cases are skipped.
"""
import os
import subprocess

import numpy as np
import pytest

from helpers import run_cli

from hpc_mca.io.checkpoint import hdf5_has_mpi
from hpc_mca.io.preflight import check_outputs, dump_state_file


def tree(root):
    """Every path under root (files and directories), relative, sorted."""
    out = []
    for base, dirs, files in os.walk(root):
        for n in dirs + files:
            out.append(os.path.relpath(os.path.join(base, n), root))
    return sorted(out)


def check(tmp_path, out="out", ckpt=None, dump=None, method="auto", overwrite=False,
          restart=None):
    """check_outputs with paths under tmp_path; asserts that nothing was created."""
    before = tree(tmp_path)
    res = check_outputs(str(tmp_path / out), ckpt and str(tmp_path / ckpt),
                        dump and str(tmp_path / dump), method, overwrite, restart)
    assert tree(tmp_path) == before
    assert res is None or ("\n" not in res and res.strip() == res)
    return res


def test_fresh_directory_is_fine_and_not_created(tmp_path):
    assert check(tmp_path, out="a/b/c") is None
    assert not (tmp_path / "a").exists()


def test_existing_run_refused_unless_overwrite_or_restart(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "sensors.nc").write_bytes(b"")
    assert "already holds a run (sensors.nc); pass --overwrite" in check(tmp_path)
    assert check(tmp_path, overwrite=True) is None
    (tmp_path / "out" / "checkpoints").mkdir()
    (tmp_path / "out" / "checkpoints" / "ckpt_000000010.h5").write_bytes(b"")
    assert check(tmp_path, restart="latest") is None


def test_output_path_is_a_file(tmp_path):
    (tmp_path / "out").write_text("x")
    assert check(tmp_path) == f"output directory '{tmp_path / 'out'}' exists and is not a " \
                              "directory"
    assert check(tmp_path, out="out/sub") == (f"cannot create output directory "
                                              f"'{tmp_path / 'out' / 'sub'}': "
                                              f"'{tmp_path / 'out'}' is not a directory "
                                              "(not writable)")


def test_run_file_names_taken_by_directories(tmp_path):
    (tmp_path / "out" / "summary.json").mkdir(parents=True)
    assert "summary.json' is a directory" in check(tmp_path, overwrite=True)
    (tmp_path / "out2").mkdir()
    (tmp_path / "out2" / "snapshots").write_text("")
    assert "snapshots' is a file" in check(tmp_path, out="out2")


def test_checkpoint_directory(tmp_path):
    (tmp_path / "ck").write_text("")
    assert check(tmp_path, ckpt="ck") == (f"checkpoint directory '{tmp_path / 'ck'}' exists "
                                          "and is not a directory")
    (tmp_path / "ck2").mkdir()
    (tmp_path / "ck2" / "ckpt_000000100.h5").write_bytes(b"")
    msg = check(tmp_path, ckpt="ck2")
    assert "holds checkpoints of an earlier run (ckpt_000000100.h5)" in msg
    assert check(tmp_path, ckpt="ck2", restart="latest") is None
    assert check(tmp_path, ckpt="ck2", overwrite=True) is None


def test_dump_state_path(tmp_path):
    assert dump_state_file("a/state") == "a/state.npz" and dump_state_file("s.npz") == "s.npz"
    assert check(tmp_path, dump="nodir/state.npz") == (
        f"--dump-state {tmp_path / 'nodir' / 'state.npz'}: directory '{tmp_path / 'nodir'}' "
        "does not exist")
    np.savez(tmp_path / "old.npz", a=np.zeros(1))
    assert "old.npz' exists; pass --overwrite" in check(tmp_path, dump="old")   # numpy's .npz
    assert check(tmp_path, dump="old.npz", overwrite=True) is None
    (tmp_path / "d.npz").mkdir()
    assert "d.npz' is a directory" in check(tmp_path, dump="d.npz")
    assert check(tmp_path, dump="new.npz") is None


def test_mpio_needs_parallel_hdf5(tmp_path):
    msg = check(tmp_path, method="mpio")
    if hdf5_has_mpi():
        assert msg is None
    else:
        assert msg.startswith("checkpoint.method = 'mpio': the installed h5py has no "
                              "parallel HDF5")
    assert check(tmp_path, method="gather") is None


def test_restart_source_must_exist(tmp_path):
    assert check(tmp_path, restart="latest") == \
        f"--restart latest: no checkpoint in '{tmp_path / 'out' / 'checkpoints'}'"
    assert check(tmp_path, restart=str(tmp_path / "nope.h5")) == \
        f"--restart {tmp_path / 'nope.h5'}: no such file"


@pytest.fixture
def read_only_dir(tmp_path):
    """A tmpfs remounted read-only (real EROFS); skipped where mounting is not permitted."""
    mnt = tmp_path / "ro"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                         capture_output=True, text=True, timeout=10)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {res.stderr.strip()}")
    try:
        (mnt / "existing").mkdir()
        res = subprocess.run(["mount", "-o", "remount,ro", str(mnt)], capture_output=True,
                             text=True, timeout=10)
        if res.returncode != 0:
            pytest.skip(f"cannot remount read-only: {res.stderr.strip()}")
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=10)


def test_read_only_file_system(tmp_path, read_only_dir):
    ro = os.strerror(30)                                    # EROFS
    assert check(tmp_path, out="ro/new/out") == (
        f"cannot create output directory '{read_only_dir / 'new' / 'out'}': "
        f"'{read_only_dir}' is not writable ({ro})")
    assert check(tmp_path, out="ro/existing") == (
        f"output directory '{read_only_dir / 'existing'}' is not writable ({ro})")
    assert "checkpoint directory" in check(tmp_path, ckpt="ro/ck")
    assert check(tmp_path, dump="ro/s.npz").endswith(f"'{read_only_dir}' is not writable ({ro})")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_directory_without_write_permission(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert "is not writable" in check(tmp_path, out="locked/out")
    finally:
        locked.chmod(0o700)


def test_refused_run_leaves_no_directory(tmp_path):
    # `hpc-mca run --restart latest` with nothing to restart from: exit 2, and no empty
    # output directory behind
    res = run_cli(["run", "--out", str(tmp_path / "out"), "--restart", "latest"],
                  cwd=tmp_path)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()

