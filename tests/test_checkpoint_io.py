"""HDF5 checkpoints (hpc_mca.io.checkpoint): serial round trip, decomposition independence on
1, 2 and 3 MPI ranks (gather and, with parallel HDF5, mpio), bounded gather messages,
integrity checks (truncation, bit flips, missing 'complete') and write failures (no directory,
read-only or full file system) that leave no temporary file and the previous checkpoint intact.

All data comparisons are bitwise (bytes of the arrays): a checkpoint is a copy, not a
computation, so there is no tolerance anywhere.
"""
import errno
import os
import shutil
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from helpers import ROOT

from hpc_mca.io import checkpoint as ck
from hpc_mca.io.checkpoint import (CheckpointError, Distributed, checkpoint_name,
                                   find_latest_valid, list_checkpoints, prune_checkpoints,
                                   read_checkpoint, verify_checkpoint, write_checkpoint)

TESTS = os.path.dirname(os.path.abspath(__file__))
MPI_TIMEOUT = 120      # s per mpiexec launch: a hang (missed collective) fails, not stalls
# attributes that legitimately differ between runs, and the checksum that covers them
VOLATILE = ("nprocs", "written_at", "attrs_crc32")
JOB_TEXT = "[time]\nsteps = 100\n# job text with unicode: \u03c3_xx\n"


# ---------------------------------------------------------------------------------------
# reference state and its decompositions (also used by the MPI job below)
# ---------------------------------------------------------------------------------------
def reference(seed=7):
    """Global arrays shaped like the solver's: a periodic grid part of 30 columns (ny = 6),
    200 automata, 350 pairs, an empty dataset, one held by a single rank; float64 with NaN/-0.0/inf to prove the copy is
    bitwise, int64, float32 and bool."""
    rng = np.random.default_rng(seed)
    nodes = rng.standard_normal((30, 7, 5))
    nodes[3, 2, 1], nodes[4, 0, 0], nodes[5, 1, 2] = np.nan, -0.0, np.inf
    return {
        "grid/part0/nodes": nodes,
        "grid/part0/zones": rng.standard_normal((30, 6, 19)),
        "mca/real": rng.standard_normal((200, 30)),
        "mca/int": rng.integers(-2**62, 2**62, (200, 3), dtype=np.int64),
        "mca/broken": rng.random(200) < 0.3,
        "pairs/ij": np.sort(rng.integers(0, 200, (350, 2)), axis=1),
        "pairs/state": rng.standard_normal((350, 4)).astype(np.float32),
        "empty": np.zeros((0, 19)),
        "solo/params": rng.standard_normal((5, 3)),
    }


def column_rows(n, nranks, rank, shift):
    """Contiguous balanced column strips, rotated by ``shift`` so strips wrap around the
    periodic seam (e.g. columns 28, 29, 0, 1, ... on rank 0)."""
    lo, hi = (n * rank) // nranks, (n * (rank + 1)) // nranks
    return (np.arange(lo, hi) + shift) % n


def random_rows(n, nranks, rank, seed):
    """A random partition of the rows over the ranks, each rank's rows in random order."""
    owner = np.random.default_rng(seed).integers(0, nranks, n)
    return np.random.default_rng(seed + 1 + rank).permutation(np.flatnonzero(owner == rank))


def rows_for(name, n, nranks, rank, seed):
    if name.startswith("solo/"):        # all rows on the last rank, none on the others
        return np.arange(n)[::-1] if rank == nranks - 1 else np.arange(0)
    if name.startswith("grid/"):
        return column_rows(n, nranks, rank, shift=-2 - seed % 5)
    return random_rows(n, nranks, rank, seed)


def distribute(ref, nranks, rank, seed=11):
    return {name: Distributed(a.shape, rows_for(name, len(a), nranks, rank, seed),
                              a[rows_for(name, len(a), nranks, rank, seed)])
            for name, a in ref.items()}


def attrs_for(nranks):
    return {"step": 100, "time": 1.25e-5, "job": JOB_TEXT, "code_version": "0.1.0",
            "blob": b"\x00\x01raw\x00", "restartable": True, "nprocs": nranks,
            "written_at": time.time()}


def same_bits(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def file_content(path):
    """Everything a checkpoint holds, for comparing files: (file attrs less VOLATILE,
    {dataset: (dtype, shape, bytes, dataset attrs)})."""
    out = {}
    with h5py.File(path, "r") as f:
        attrs = {k: _plain(v) for k, v in f.attrs.items() if k not in VOLATILE}

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = (obj.dtype.str, obj.shape, obj[()].tobytes(),
                             {k: _plain(v) for k, v in obj.attrs.items()})
        f.visititems(visit)
    return attrs, out


def _plain(v):
    return v.tobytes() if isinstance(v, np.ndarray) else v


# ---------------------------------------------------------------------------------------
# the job run under mpiexec: python -c "... mpi_job(out_dir, methods)"
# ---------------------------------------------------------------------------------------
def mpi_job(out_dir, methods):
    """On every rank: write the reference with each method (and with tiny 1000-byte
    messages), read every checkpoint in out_dir with another decomposition and compare,
    then check that bad input on one rank fails on all ranks and leaves no temporary file."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    n, r = comm.size, comm.rank
    ref = reference()
    for method in methods:
        ds = distribute(ref, n, r, seed=11 + n)
        stats = write_checkpoint(os.path.join(out_dir, f"ck_{method}_{n}.h5"), comm,
                                 attrs_for(n), ds, method=method)
        assert stats["method"] == method and stats["nprocs"] == n, stats
        # 4 kB messages: every dataset but the smallest takes several rounds (a zone row is
        # 912 B); not smaller, as each round costs a few collectives and 3 ranks on 2 cores
        # make every collective wait for a scheduler time slice
        write_checkpoint(os.path.join(out_dir, f"ck_{method}_{n}_tiny.h5"), comm,
                         attrs_for(n), ds, method=method, chunk_bytes=4096)
    comm.Barrier()
    for fname in sorted(os.listdir(out_dir)):
        want = {name: rows_for(name, len(a), n, r, seed=101 + n) for name, a in ref.items()}
        attrs, got = read_checkpoint(os.path.join(out_dir, fname), comm, select=want)
        assert attrs["step"] == 100 and attrs["job"] == JOB_TEXT, (fname, attrs)
        for name, a in ref.items():
            assert same_bits(got[name], a[want[name]]), (fname, name)
    if n > 1:
        _mpi_failures_agree(comm, out_dir, ref, methods[-1])
    print(f"rank {r}/{n}: ok", flush=True)


def _expect_all_fail(comm, fn, needle):
    try:
        fn()
    except CheckpointError as exc:
        assert needle in str(exc), str(exc)
    else:
        raise AssertionError(f"rank {comm.rank}: no CheckpointError ({needle})")


def _mpi_failures_agree(comm, out_dir, ref, method):
    n, r = comm.size, comm.rank
    path = os.path.join(out_dir, "bad.h5")
    ds = distribute(ref, n, r)
    bad_shape = dict(ds)
    if r == n - 1:                      # one rank disagrees on a shape
        a = ref["mca/real"]
        bad_shape["mca/real"] = Distributed((a.shape[0], 31), np.arange(0), np.zeros((0, 31)))
    _expect_all_fail(comm, lambda: write_checkpoint(path, comm, {}, bad_shape, method=method),
                     "shape")
    dup = dict(ds)                      # rank 1 claims rank 0's first row instead of its own
    rows0 = comm.bcast(ds["mca/real"].rows if r == 0 else None)
    if r == 1:
        rows = ds["mca/real"].rows.copy()
        rows[0] = rows0[0]
        dup["mca/real"] = Distributed(ref["mca/real"].shape, rows, ref["mca/real"][rows])
    _expect_all_fail(comm, lambda: write_checkpoint(path, comm, {}, dup, method=method),
                     "held by")
    bad_select = {"mca/real": np.array([10**6 if r == n - 1 else 0])}
    _expect_all_fail(comm, lambda: read_checkpoint(os.path.join(out_dir, f"ck_{method}_{n}.h5"),
                                                   comm, select=bad_select), "out of range")
    comm.Barrier()
    assert not os.path.exists(path)
    assert not [f for f in os.listdir(out_dir) if ck.TMP_MARK in f]


def mpiexec():
    """HPC_MCA_MPIEXEC (e.g. mpiexec.mpich for the parallel-HDF5 venv), else the mpiexec next
    to this Python (the mpich wheel), else one on PATH."""
    exe = os.environ.get("HPC_MCA_MPIEXEC")
    if exe:
        return exe
    here = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    return here if os.path.exists(here) else shutil.which("mpiexec")


def run_mpi_job(nranks, out_dir, methods):
    code = (f"import sys; sys.path[:0] = [{TESTS!r}, {ROOT!r}]; "
            f"import test_checkpoint_io as t; t.mpi_job({str(out_dir)!r}, {list(methods)!r})")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([ROOT, TESTS, env.get("PYTHONPATH", "")])
    res = subprocess.run([mpiexec(), "-n", str(nranks), sys.executable, "-c", code],
                         env=env, capture_output=True, text=True, timeout=MPI_TIMEOUT)
    assert res.returncode == 0, f"{nranks} ranks:\n{res.stdout}\n{res.stderr}"
    assert res.stdout.count(": ok") == nranks, res.stdout


def _have_mpi():
    try:
        import mpi4py  # noqa: F401
    except ImportError:
        return False
    return bool(mpiexec())


# tools/ci-mpio.sh sets HPC_MCA_REQUIRE_MPIO=1: there a missing MPI / mpio path must fail
# the run instead of being skipped silently
REQUIRE_MPIO = os.environ.get("HPC_MCA_REQUIRE_MPIO") == "1"
needs_mpi = pytest.mark.skipif(not REQUIRE_MPIO and not _have_mpi(),
                               reason="mpi4py or mpiexec not available")
needs_mpio = pytest.mark.skipif(
    not REQUIRE_MPIO and not ck.hdf5_has_mpi(),
    reason="h5py lacks parallel HDF5 (build it with tools/install-parallel-hdf5.sh, run "
           "tools/ci-mpio.sh)")


@pytest.mark.mpi
@needs_mpi
@pytest.mark.parametrize("methods", [
    ("gather",),
    pytest.param(("gather", "mpio"), marks=needs_mpio, id="gather+mpio")])
def test_decomposition_independent_on_1_2_3_ranks(tmp_path, methods):
    # write on 3 ranks first, then on 2 (which also reads the 3-rank files), then on 1
    for nranks in (3, 2, 1):
        run_mpi_job(nranks, tmp_path, methods)
    serial = tmp_path / "ck_serial.h5"
    write_checkpoint(serial, None, attrs_for(1), distribute(reference(), 1, 0))
    files = sorted(tmp_path.glob("ck_*.h5"))
    assert len(files) == 1 + 3 * 2 * len(methods)
    expect = file_content(serial)
    for path in files:
        assert file_content(path) == expect, f"{path.name} differs from the serial file"


# ---------------------------------------------------------------------------------------
# serial
# ---------------------------------------------------------------------------------------
def test_serial_round_trip(tmp_path):
    ref = reference()
    ds = {name: Distributed(a.shape, np.arange(len(a))[::-1].copy(), a[::-1].copy())
          for name, a in ref.items()}
    attrs = attrs_for(1)
    path = tmp_path / checkpoint_name(100)
    stats = write_checkpoint(path, None, attrs, ds)
    assert stats["method"] == "gather" and stats["bytes"] == sum(a.nbytes for a in ref.values())
    assert os.listdir(tmp_path) == [path.name]           # no temporary file left

    got_attrs, got = read_checkpoint(path, None)
    assert got_attrs == dict(attrs, format_version=ck.FORMAT_VERSION)
    assert all(same_bits(got[k], ref[k]) for k in ref)

    rng = np.random.default_rng(3)                        # permuted subset with repeats
    select = {k: rng.integers(0, len(a), 50) for k, a in ref.items() if len(a)}
    _, part = read_checkpoint(path, None, select=select)
    for k in select:
        assert same_bits(part[k], ref[k][select[k]]), k
    assert same_bits(part["empty"], ref["empty"])         # absent from select = all rows

    with h5py.File(path, "r") as f:                       # the documented layout
        assert f.attrs["format"] == ck.FORMAT and f.attrs["complete"] == 1
        assert all(ck.CHECKSUM_ATTR in f[k].attrs for k in ref)
        assert f["grid/part0/nodes"].chunks is None       # contiguous


def test_empty_rank_and_unsorted_rows_accepted_with_world_wrappers(tmp_path):
    from hpc_mca.parallel.comm import SerialWorld

    ref = {"a": np.arange(12.0).reshape(4, 3)}
    ds = {"a": Distributed((4, 3), np.array([2, 0, 3, 1]), ref["a"][[2, 0, 3, 1]])}
    write_checkpoint(tmp_path / "c.h5", SerialWorld(), {"step": 1}, ds)
    _, got = read_checkpoint(tmp_path / "c.h5", SerialWorld(), select={"a": np.array([3, 1])})
    assert same_bits(got["a"], ref["a"][[3, 1]])


def test_gather_messages_are_bounded_and_file_identical(tmp_path, monkeypatch):
    ref = reference()
    ds = distribute(ref, 1, 0)
    write_checkpoint(tmp_path / "default.h5", None, attrs_for(1), ds, method="gather")
    sizes = []
    original = ck._Group.alltoallv

    def spy(self, send, counts, displs, recv_counts, key="data"):
        sizes.append(int(np.max(counts)))
        return original(self, send, counts, displs, recv_counts, key)

    monkeypatch.setattr(ck._Group, "alltoallv", spy)
    chunk = 1000    # bytes; below one zone row (6 x 19 x 8 = 912 B) plus a bit
    write_checkpoint(tmp_path / "tiny.h5", None, attrs_for(1), ds, method="gather",
                     chunk_bytes=chunk)
    largest_row = max(a[0].nbytes for a in ref.values() if len(a))
    assert sizes and max(sizes) <= max(chunk, largest_row)
    assert len(sizes) > 2 * len(ref)                      # really split into many rounds
    assert file_content(tmp_path / "tiny.h5") == file_content(tmp_path / "default.h5")
    rows = np.random.default_rng(5).permutation(200)[:77]
    _, got = read_checkpoint(tmp_path / "tiny.h5", None, select={"mca/real": rows},
                             chunk_bytes=chunk)           # reads in tiny blocks as well
    assert same_bits(got["mca/real"], ref["mca/real"][rows])


def test_bad_input_is_refused(tmp_path):
    a = np.zeros((4, 2))
    with pytest.raises(CheckpointError, match="4 rows in all"):
        write_checkpoint(tmp_path / "x.h5", None, {},
                         {"a": Distributed((5, 2), np.arange(4), a)})   # count mismatch: 4 of 5
    with pytest.raises(CheckpointError, match="twice"):
        write_checkpoint(tmp_path / "x.h5", None, {},
                         {"a": Distributed((4, 2), np.array([0, 1, 1, 2]), a)})
    with pytest.raises(CheckpointError, match="reserved"):
        write_checkpoint(tmp_path / "x.h5", None, {"complete": 1}, {})
    with pytest.raises(CheckpointError, match="mpio"):
        write_checkpoint(tmp_path / "x.h5", None, {}, {}, method="mpio")
    assert not os.listdir(tmp_path)


def test_checkpoint_names_and_listing(tmp_path):
    assert checkpoint_name(100) == "ckpt_000000100.h5"
    one = {"a": Distributed((1,), np.array([0]), np.array([1.0]))}
    for step, name in [(30, "ckpt_b.h5"), (5, "ckpt_z.h5"), (30, "ckpt_a.h5")]:
        write_checkpoint(tmp_path / name, None, {"step": step}, one)
    (tmp_path / "ckpt_000000099.h5.tmp-0123").write_bytes(b"partial")
    (tmp_path / "other.h5").write_bytes(b"")
    names = [p.name for p in list_checkpoints(tmp_path)]
    assert names == ["ckpt_z.h5", "ckpt_a.h5", "ckpt_b.h5"]   # by step, then name


# ---------------------------------------------------------------------------------------
# integrity
# ---------------------------------------------------------------------------------------
def _series(directory, steps):
    ref = reference()
    for step in steps:
        write_checkpoint(directory / checkpoint_name(step), None, dict(attrs_for(1), step=step),
                         distribute(ref, 1, 0))
    return [directory / checkpoint_name(s) for s in steps]


def _truncate(path):
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) // 2)


def _flip_bit(path):
    with h5py.File(path, "r") as f:
        offset = f["mca/real"].id.get_offset() + 1234    # inside the contiguous data
    with open(path, "r+b") as f:
        f.seek(offset)
        byte = f.read(1)[0]
        f.seek(offset)
        f.write(bytes([byte ^ 0x10]))


def _drop_complete(path):
    with h5py.File(path, "r+") as f:
        del f.attrs["complete"]


@pytest.mark.parametrize("damage, detail", [(_truncate, "corrupt/truncated"),
                                            (_flip_bit, "checksum mismatch"),
                                            (_drop_complete, "incomplete")])
def test_damaged_checkpoint_is_refused_and_previous_used(tmp_path, damage, detail):
    older, newer = _series(tmp_path, [100, 200])
    damage(newer)
    for fn in (lambda: verify_checkpoint(newer), lambda: read_checkpoint(newer, None)):
        with pytest.raises(CheckpointError, match=detail) as err:
            fn()
        assert str(newer) in str(err.value)
    skipped = []
    assert find_latest_valid(tmp_path, skipped=skipped) == older
    assert [p for p, _ in skipped] == [newer]


def _rewrite_job_text(path):
    # one byte of the stored job text changed, through h5py (the file stays valid HDF5)
    with h5py.File(path, "r+") as f:
        text = f.attrs["job"]
        f.attrs["job"] = text.replace("steps = 100", "steps = 900")


def _flip_job_text_byte(path):
    # one byte of the job text flipped in place, in the raw file (the HDF5 global heap)
    data = bytearray(path.read_bytes())
    where = data.find(JOB_TEXT.encode())
    assert where > 0 and data.find(JOB_TEXT.encode(), where + 1) < 0
    data[where + 8] ^= 0x01                                # "[time]\ns" -> "[time]\nr"
    path.write_bytes(bytes(data))


def _rewrite_step(path):
    with h5py.File(path, "r+") as f:
        f.attrs["step"] = np.int64(int(f.attrs["step"]) + 1)


def _rewrite_dataset_checksum(path):
    # the data and its own crc32 both changed consistently: only the attribute checksum,
    # which covers every dataset's crc32, can tell
    with h5py.File(path, "r+") as f:
        d = f["mca/real"]
        d[0, 0] = d[0, 0] + 1.0
        d.attrs[ck.CHECKSUM_ATTR] = np.int64(ck._crc32(d, ck.CHUNK_BYTES))


def _delete_dataset(path):
    with h5py.File(path, "r+") as f:
        del f["mca/int"]


def _delete_attrs_checksum(path):
    with h5py.File(path, "r+") as f:
        del f.attrs[ck.ATTRS_CHECKSUM]


def _claim_version_1(path):
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = np.int64(1)


def _future_version(path):
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = np.int64(7)


@pytest.mark.parametrize("damage, detail", [
    (_rewrite_job_text, "attribute checksum mismatch"),
    (_flip_job_text_byte, "corrupt"),
    (_rewrite_step, "attribute checksum mismatch"),
    (_rewrite_dataset_checksum, "attribute checksum mismatch"),
    (_delete_dataset, "missing"),
    (_delete_attrs_checksum, "no 'attrs_crc32'"),
    (_claim_version_1, "version attribute was altered"),
    (_future_version, "format version 7"),
])
def test_altered_attributes_are_corrupt_and_latest_falls_back(tmp_path, damage, detail):
    # the checksum covers everything a restart reads, attributes included: a checkpoint
    # whose job text, counters or dataset checksums were altered is refused as corrupt,
    # and --restart latest (find_latest_valid) takes the one before it
    older, newer = _series(tmp_path, [100, 200])
    damage(newer)
    for fn in (lambda: verify_checkpoint(newer), lambda: read_checkpoint(newer, None)):
        with pytest.raises(CheckpointError, match=detail) as err:
            fn()
        msg = str(err.value)
        assert "corrupt" in msg and str(newer) in msg and "\n" not in msg, msg
    skipped = []
    assert find_latest_valid(tmp_path, skipped=skipped) == older
    assert [p for p, _ in skipped] == [newer]


def test_version_1_files_are_still_read(tmp_path):
    # a checkpoint of the previous format (no attribute checksum) restarts as before
    (path,) = _series(tmp_path, [100])
    with h5py.File(path, "r+") as f:
        del f.attrs[ck.ATTRS_CHECKSUM]
        f.attrs["format_version"] = np.int64(1)
    verify_checkpoint(path)
    attrs, got = read_checkpoint(path, None)
    assert attrs["step"] == 100 and attrs["format_version"] == 1
    assert same_bits(got["mca/real"], reference()["mca/real"])


def test_stale_temporary_files_removed_on_next_write(tmp_path):
    # a write killed before its rename leaves ckpt_X.h5.tmp-<uuid>; the next successful
    # write in that directory removes it (but not a temporary file newer than its start,
    # which may belong to a write still going on, nor files that merely look similar)
    (first,) = _series(tmp_path, [100])
    stale = tmp_path / ("ckpt_000000200.h5" + ck.TMP_MARK + "0123456789abcdef0123456789abcdef")
    stale.write_bytes(b"half a checkpoint")
    old = time.time() - 60
    os.utime(stale, (old, old))
    keep = [tmp_path / "notes.h5.tmp-old", tmp_path / "ckpt_000000300.h5"]
    keep[0].write_bytes(b"not ours")
    keep[1].write_bytes(first.read_bytes())
    fresh = tmp_path / ("ckpt_000000400.h5" + ck.TMP_MARK + "f" * 32)
    fresh.write_bytes(b"being written")
    os.utime(fresh, (time.time() + 60, time.time() + 60))     # "after this write started"
    _series(tmp_path, [500])
    assert not stale.exists()
    assert all(p.exists() for p in keep) and fresh.exists()
    assert ck.remove_stale_temporaries(tmp_path) == [fresh]  # no age limit: removed too


def test_checkpoint_module_has_no_mpi():
    # the project rule: hpc_mca/parallel/ is the only place that talks MPI; the row
    # exchanges of the checkpoint writer live in hpc_mca.parallel.rows
    import ast

    tree = ast.parse(open(ck.__file__).read())
    imported = {alias.name.split(".")[0] for node in ast.walk(tree)
                if isinstance(node, ast.Import) for alias in node.names}
    imported |= {(node.module or "").split(".")[0] for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom)}
    assert "mpi4py" not in imported
    from hpc_mca.parallel.rows import RowGroup
    assert ck._Group is RowGroup


def test_prune_keeps_newest_valid(tmp_path):
    files = _series(tmp_path, [100, 200, 300, 400])
    _flip_bit(files[-1])                                   # the newest is corrupt
    deleted = prune_checkpoints(tmp_path, keep=2)
    assert sorted(deleted) == sorted([files[0], files[3]])
    assert list_checkpoints(tmp_path) == files[1:3]
    assert find_latest_valid(tmp_path) == files[2]
    with pytest.raises(ValueError):
        prune_checkpoints(tmp_path, keep=0)


# ---------------------------------------------------------------------------------------
# write failures: nothing half-written, previous checkpoint intact
# ---------------------------------------------------------------------------------------
def _assert_clean_failure(directory, previous, err, cause):
    assert "cannot write checkpoint" in str(err.value) and cause in str(err.value), err.value
    assert not [p for p in os.listdir(directory) if ck.TMP_MARK in p]
    if previous is not None:
        verify_checkpoint(previous)


def test_parent_is_a_file(tmp_path):
    (tmp_path / "out").write_text("not a directory")
    with pytest.raises(CheckpointError) as err:
        write_checkpoint(tmp_path / "out" / "ckpt.h5", None, {}, distribute(reference(), 1, 0))
    assert str(tmp_path / "out" / "ckpt.h5") in str(err.value)
    _assert_clean_failure(tmp_path, None, err, os.strerror(errno.ENOTDIR))


def test_disk_full_simulated(tmp_path, monkeypatch):
    # portable stand-in for a full disk: the space reservation fails with ENOSPC
    (previous,) = _series(tmp_path, [100])

    def full(fd, offset, length):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ck.os, "posix_fallocate", full)
    with pytest.raises(CheckpointError) as err:
        write_checkpoint(previous, None, {"step": 200}, distribute(reference(), 1, 0))
    _assert_clean_failure(tmp_path, previous, err, "No space left on device")
    assert read_checkpoint(previous, None)[0]["step"] == 100   # not replaced


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 64 KiB tmpfs (real ENOSPC / EROFS); skipped where mounting is not permitted."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    try:
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a tmpfs: {exc}")
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=10)


def _small():
    return {"a": Distributed((100, 4), np.arange(100), np.ones((100, 4)))}   # 3.2 kB


def _big():
    return {"a": Distributed((4000, 4), np.arange(4000), np.ones((4000, 4)))}  # 128 kB


@pytest.mark.parametrize("fallocate", [True, False], ids=["reserved", "no-fallocate"])
def test_disk_full_tmpfs(small_tmpfs, monkeypatch, fallocate):
    previous = small_tmpfs / checkpoint_name(1)
    write_checkpoint(previous, None, {"step": 1}, _small())
    if not fallocate:       # a file system without fallocate: ENOSPC comes from the writes
        monkeypatch.setattr(ck.os, "posix_fallocate", lambda *a: (_ for _ in ()).throw(
            OSError(errno.EOPNOTSUPP, "not supported")))
    with pytest.raises(CheckpointError) as err:
        write_checkpoint(small_tmpfs / checkpoint_name(2), None, {"step": 2}, _big())
    _assert_clean_failure(small_tmpfs, previous, err, "No space left on device")


def test_read_only_tmpfs(small_tmpfs):
    previous = small_tmpfs / checkpoint_name(1)
    write_checkpoint(previous, None, {"step": 1}, _small())
    res = subprocess.run(["mount", "-o", "remount,ro", str(small_tmpfs)], capture_output=True,
                         text=True, timeout=10)
    if res.returncode != 0:
        pytest.skip(f"cannot remount read-only: {res.stderr.strip()}")
    with pytest.raises(CheckpointError) as err:
        write_checkpoint(small_tmpfs / checkpoint_name(2), None, {"step": 2}, _small())
    _assert_clean_failure(small_tmpfs, previous, err, os.strerror(errno.EROFS))
