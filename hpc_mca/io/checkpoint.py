"""Decomposition-independent HDF5 checkpoints (format version 2; version 1 files are read).

A checkpoint holds named row-distributed arrays ("datasets") and scalar file attributes.
Every dataset is stored whole, in global row order, so a file written on P ranks can be read
on any number of ranks, each rank asking for the global rows it wants.

File layout (``ckpt_000000100.h5``)::

    /                       attrs: the caller's (step, time, job text, ...) and
                                   format = "hpc_mca-checkpoint", format_version = 2,
                                   datasets = JSON list of dataset names,
                                   attrs_crc32 = checksum of everything else the reader
                                   trusts (see below),
                                   complete = 1 (written last: a file without it is refused)
    /<name>                 a contiguous (unchunked, uncompressed) dataset of its global shape
                            and dtype; attr crc32 = zlib.crc32 of its C-order bytes

``attrs_crc32`` is a zlib.crc32 over every file attribute but itself and ``complete`` (name,
type and bytes of each, in name order: the job text, the format version, the counters, every
caller attribute) and over each dataset's name, dtype, shape and ``crc32`` attribute. So
together with the per-dataset checksums it covers everything a restart reads. Version 1
files (written before the attributes were checksummed) are still read, with their datasets
checked.

Names may contain "/" (``"grid/part0/nodes"``), which makes HDF5 groups.

Writing (:func:`write_checkpoint`, collective):

1. every rank checks its part; one ``allgather`` makes all ranks agree on names, shapes,
   dtypes and row counts (an error anywhere is raised on every rank);
2. rank 0 creates ``<path>.tmp-<uuid>`` with the whole layout (same code for every method,
   so the layout does not depend on the method or the rank count) and reserves its disk space
   (``posix_fallocate``: a full disk fails here, before any collective write);
3. the rows are moved in rounds of at most ``chunk_bytes`` per message to the writers:
   ``gather``: rank 0 writes global row blocks; ``mpio``: each rank writes a contiguous slice
   of an even split of the rows with a collective MPI-IO write (h5py ``driver="mpio"``);
4. rank 0 streams every dataset back to compute its checksum, writes ``attrs_crc32`` and
   then ``complete`` = 1, fsyncs, renames the temporary file to ``path``, fsyncs the
   directory and removes temporary files that interrupted writes left in it.

A file that fails any check (unreadable, wrong format, missing or unreadable attribute,
missing dataset, checksum) is *corrupt*: :class:`CheckpointError` with ``corrupt`` in its
one-line message, and :func:`find_latest_valid` passes over it.

Units: sizes in bytes, times in seconds. This module has no numba and no MPI of its own: the
row exchanges are :class:`hpc_mca.parallel.rows.RowGroup`'s (h5py's ``mpio`` driver is
handed the communicator for collective writes).
"""
from __future__ import annotations

import errno
import json
import logging
import os
import re
import time
import uuid
import zlib
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from hpc_mca.parallel.rows import RowGroup, displacements

_Group = RowGroup              # the row-moving collectives (hpc_mca.parallel.rows)

FORMAT = "hpc_mca-checkpoint"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)     # 1: datasets checksummed, attributes not
CHUNK_BYTES = 64 * 2**20       # most bytes in one message / one I/O block (bounded memory)
MAX_CHUNK_BYTES = 2**30        # MPI counts are C ints: keep every count and offset < 2**31
GAP_BYTES = 2**20              # reading: a gap up to this size is read through, not skipped
CHECKSUM_ATTR = "crc32"
ATTRS_CHECKSUM = "attrs_crc32"
RESERVED_ATTRS = ("format", "format_version", "datasets", "complete", ATTRS_CHECKSUM)
TMP_MARK = ".tmp-"
_STALE_TMP = re.compile(r".+\.h5" + re.escape(TMP_MARK) + r"[0-9a-f]{32}")   # uuid4().hex
METHODS = ("auto", "mpio", "gather")
_KINDS = "biufc"               # bool, int, uint, float, complex: bytes round-trip exactly

log = logging.getLogger(__name__)


class CheckpointError(Exception):
    """A checkpoint cannot be written or read; the message names the file and the cause."""


def hdf5_has_mpi() -> bool:
    """True when h5py was built against MPI-parallel HDF5 (``driver="mpio"`` available)."""
    return bool(h5py.get_config().mpi)


@dataclass
class Distributed:
    """One dataset as held by this rank.

    global_shape : full dataset shape, axis 0 = rows (e.g. (n_cols, ny + 1, 5) for nodes)
    rows         : int64 (n_local,), the global row indices held here, any order; every
                   global row is held by exactly one rank
    data         : (n_local, *global_shape[1:]), the dataset's dtype; data[i] is row rows[i]
    """

    global_shape: tuple
    rows: np.ndarray
    data: np.ndarray


def checkpoint_name(step: int, prefix: str = "ckpt_") -> str:
    """File name of the checkpoint of ``step``: ``checkpoint_name(100) == "ckpt_000000100.h5"``."""
    step = int(step)
    if step < 0:
        raise ValueError(f"checkpoint step must be >= 0, got {step}")
    return f"{prefix}{step:09d}.h5"


def _agree(group, error):
    """Collective: raise CheckpointError(first message) on every rank if any rank has one."""
    errors = [e for e in group.allgather(error) if e]
    if errors:
        raise CheckpointError(errors[0])


def _on_root(group, what, fn):
    """Collective: run ``fn()`` on rank 0 only; its result (or its error) reaches every rank."""
    result, error = None, None
    if group.is_root:
        try:
            result = fn()
        except CheckpointError as exc:
            error = str(exc)
        except Exception as exc:                     # noqa: BLE001 - reported on all ranks
            error = f"{what}: {_cause(exc)}"
    result, error = group.bcast((result, error))
    if error:
        raise CheckpointError(error)
    return result


def _cause(exc):
    """Short cause of an exception: the OS error text where there is one."""
    code = getattr(exc, "errno", None)
    if not code:                                     # h5py puts the OS errno in its text
        m = re.search(r"errno = (\d+)", str(exc))
        code = int(m.group(1)) if m else None
    if code:
        return os.strerror(code)
    return f"{type(exc).__name__}: {exc}"


# ---------------------------------------------------------------------------------------
# write: plan (validation and agreement)
# ---------------------------------------------------------------------------------------
@dataclass
class _Spec:
    """What every rank knows of one dataset: name, global shape, dtype."""

    name: str
    shape: tuple
    dtype: np.dtype

    @property
    def row_bytes(self):
        return int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize

    @property
    def nbytes(self):
        return self.shape[0] * self.row_bytes


@dataclass
class _Local:
    """This rank's rows of one dataset, with the permutation that sorts them."""

    rows: np.ndarray             # int64 (n_local,), as given: data[i] is row rows[i]
    order: np.ndarray            # rows[order] is ascending
    sorted_rows: np.ndarray      # rows[order]
    data: np.ndarray


def _prepare_local(name, d, sorted_cache=None):
    """(_Local, error text or None): sort this rank's rows once, refuse repeated rows.

    ``sorted_cache``: {id(rows array): (rows, order, sorted rows)} shared by the datasets of
    one write, so datasets that share one rows array (every field of the automata, of the
    pairs) share its permutation instead of holding one each (16 B per row and dataset)."""
    hit = sorted_cache.get(id(d.rows)) if sorted_cache is not None else None
    if hit is not None and hit[0] is d.rows:
        _, order, srt = hit
        rows = np.asarray(d.rows, dtype=np.int64)
    else:
        rows = np.asarray(d.rows, dtype=np.int64)
        if np.all(rows[1:] > rows[:-1]):                 # common case: already ascending
            order = np.arange(len(rows))
        else:
            order = np.argsort(rows, kind="stable")
        srt = rows[order]
        if sorted_cache is not None:
            sorted_cache[id(d.rows)] = (d.rows, order, srt)
    loc = _Local(rows, order, srt, np.asarray(d.data))
    if np.any(loc.sorted_rows[1:] == loc.sorted_rows[:-1]):
        return loc, f"dataset {name!r}: a row is listed twice on one rank"
    return loc, None


def _check_name(name, all_names):
    if not isinstance(name, str) or not name or name.startswith("/") or name.endswith("/"):
        return f"bad dataset name {name!r}"
    if any(p in ("", ".", "..") for p in name.split("/")):
        return f"bad dataset name {name!r}"
    if any(isinstance(o, str) and o.startswith(name + "/") for o in all_names):
        return f"dataset name {name!r} is also a group of another dataset"
    return None


def _check_local(name, d):
    """Local consistency of one Distributed; returns an error text or None."""
    if not isinstance(d, Distributed):
        return f"dataset {name!r}: expected a Distributed, got {type(d).__name__}"
    shape = tuple(int(n) for n in d.global_shape)
    if len(shape) < 1 or min(shape) < 0:
        return f"dataset {name!r}: bad global_shape {d.global_shape}"
    data, rows = np.asarray(d.data), np.asarray(d.rows)
    if data.dtype.kind not in _KINDS:
        return f"dataset {name!r}: unsupported dtype {data.dtype} (numeric or bool only)"
    if rows.ndim != 1 or (rows.size and rows.dtype.kind not in "iu"):
        return f"dataset {name!r}: rows must be a 1-D integer array"
    if data.shape != (len(rows),) + shape[1:]:
        return (f"dataset {name!r}: data shape {data.shape} does not match "
                f"{len(rows)} rows of global shape {shape}")
    if rows.size and (rows.min() < 0 or rows.max() >= shape[0]):
        return f"dataset {name!r}: row index out of range [0, {shape[0]})"
    return None


def _check_attrs(attrs):
    for key, value in attrs.items():
        if not isinstance(key, str) or not key or key in RESERVED_ATTRS:
            return f"attribute name {key!r} is reserved or invalid"
        if not isinstance(value, (str, bytes, bool, int, float, np.integer, np.floating,
                                  np.bool_)):
            return f"attribute {key!r}: unsupported type {type(value).__name__}"
    return None


def _resolve_method(method, group):
    if method not in METHODS:
        raise CheckpointError(f"unknown checkpoint method {method!r} (one of {METHODS})")
    if method == "auto":
        return "mpio" if hdf5_has_mpi() and group.size > 1 else "gather"
    if method == "mpio" and (group.comm is None or not hdf5_has_mpi()):
        raise CheckpointError("method 'mpio' needs a communicator and h5py built with "
                              "parallel HDF5 (see tools/install-parallel-hdf5.sh)")
    return method


def _local_error(attrs, datasets):
    if not isinstance(datasets, dict):
        return "datasets must be a dict name -> Distributed"
    for name, d in datasets.items():
        error = _check_name(name, datasets) or _check_local(name, d)
        if error:
            return error
    return _check_attrs(attrs) if isinstance(attrs, dict) else "attrs must be a dict"


def _global_error(metas):
    """Compare the (name -> (shape, dtype, n_local)) tables of all ranks."""
    ref = metas[0]
    for rank, meta in enumerate(metas):
        if sorted(meta) != sorted(ref):
            return f"rank {rank} has datasets {sorted(meta)}, rank 0 has {sorted(ref)}"
        for name, (shape, dtype, _) in meta.items():
            if (shape, dtype) != ref[name][:2]:
                return (f"dataset {name!r}: rank {rank} has shape {shape} {dtype}, "
                        f"rank 0 has {ref[name][0]} {ref[name][1]}")
    for name, (shape, _, _) in ref.items():
        held = sum(meta[name][2] for meta in metas)
        if held != shape[0]:
            return f"dataset {name!r}: ranks hold {held} rows in all, global shape has {shape[0]}"
    return None


def _plan(group, path, attrs, datasets):
    """Collective validation. Returns (specs sorted by name, {name: _Local})."""
    local, meta, sorted_cache = {}, {}, {}
    try:                                             # any local failure must reach all ranks
        error = _local_error(attrs, datasets)
        for name, d in ({} if error else datasets).items():
            local[name], error = _prepare_local(name, d, sorted_cache)
            if error:
                break
            meta[name] = (tuple(int(n) for n in d.global_shape), local[name].data.dtype,
                          len(local[name].rows))
    except Exception as exc:                         # noqa: BLE001
        error = f"bad input: {type(exc).__name__}: {exc}"
    _agree(group, error and f"cannot write checkpoint {path}: {error}")
    metas = group.allgather(meta)
    error = _global_error(metas)
    _agree(group, error and f"cannot write checkpoint {path}: {error}")
    specs = [_Spec(name, shape, dtype) for name, (shape, dtype, _) in sorted(metas[0].items())]
    return specs, local


# ---------------------------------------------------------------------------------------
# write: file creation and sealing (rank 0, serial h5py)
# ---------------------------------------------------------------------------------------
def _create_layout(tmp, specs, attrs):
    """Create the temporary file with every dataset allocated (not filled) and the attrs."""
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)   # clean OS errors
    os.close(fd)
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_layout(h5py.h5d.CONTIGUOUS)
    dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)   # storage exists before parallel writes
    dcpl.set_fill_time(h5py.h5d.FILL_TIME_NEVER)     # no zero pass: every byte is written
    with h5py.File(tmp, "w") as f:
        for spec in specs:
            f.create_dataset(spec.name, shape=spec.shape, dtype=spec.dtype, dcpl=dcpl)
        for key, value in attrs.items():
            f.attrs[key] = _attr_to_h5(value)
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["datasets"] = json.dumps([s.name for s in specs])
    _reserve_space(tmp)


def _reserve_space(tmp):
    """Allocate the file's blocks now, so that a full disk fails before the data phase."""
    size = os.path.getsize(tmp)
    fd = os.open(tmp, os.O_RDWR)
    try:
        if size:
            os.posix_fallocate(fd, 0, size)
    except OSError as exc:
        if exc.errno not in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            raise
    finally:
        os.close(fd)


def _seal(tmp, path, specs, chunk_bytes, started):
    """Checksums, ``complete`` = 1, fsync, atomic rename, directory fsync; then remove the
    temporary files of interrupted writes (older than ``started``, a time.time()) from the
    directory. Returns the file's size in bytes."""
    with h5py.File(tmp, "r+") as f:
        for spec in specs:
            dset = f[spec.name]
            dset.attrs[CHECKSUM_ATTR] = np.int64(_crc32(dset, chunk_bytes))
        f.attrs[ATTRS_CHECKSUM] = np.int64(_attrs_crc32(f))
        f.flush()
        os.fsync(f.id.get_vfd_handle())              # data and checksums on disk first
        f.attrs["complete"] = np.int64(1)
        f.flush()
        os.fsync(f.id.get_vfd_handle())
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    remove_stale_temporaries(path.parent, older_than=started)
    return os.path.getsize(path)


def remove_stale_temporaries(directory, older_than=None) -> list[Path]:
    """Delete the temporary files ``*.h5.tmp-<uuid>`` that interrupted checkpoint writes
    left in ``directory``; with ``older_than`` (a time.time()) only those last modified
    before it (so a write that is still going on elsewhere keeps its file). Returns the
    paths removed; a file that cannot be removed is logged and left."""
    removed = []
    try:
        entries = list(Path(directory).iterdir())
    except OSError as exc:
        log.warning("cannot list %s for stale temporary checkpoints: %s", directory, exc)
        return removed
    for p in entries:
        if not _STALE_TMP.fullmatch(p.name):
            continue
        try:
            if older_than is not None and p.stat().st_mtime >= older_than:
                continue
            p.unlink()
            removed.append(p)
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.warning("could not remove stale temporary checkpoint %s: %s", p, exc)
    if removed:
        log.info("removed %d stale temporary checkpoint file(s) in %s", len(removed), directory)
    return removed


def _framed(*pieces):
    """Length-prefixed concatenation: no two different piece lists give the same bytes."""
    return b"".join(len(p).to_bytes(8, "little") + p for p in pieces)


def _attr_bytes(value):
    """Canonical bytes of one attribute value as h5py returns it (type tag + content)."""
    if isinstance(value, str):
        return b"s" + value.encode("utf-8", "surrogateescape")
    if isinstance(value, bytes):
        return b"b" + value
    arr = np.asarray(value)
    if arr.dtype.kind not in _KINDS:
        raise TypeError(f"attribute of unsupported type {arr.dtype}")
    return b"n" + _framed(arr.dtype.str.encode(), repr(arr.shape).encode(), arr.tobytes())


def _attrs_crc32(f):
    """crc32 of every file attribute except ATTRS_CHECKSUM and ``complete`` (name order)
    and of each listed dataset's name, dtype, shape and crc32 attribute."""
    crc = 0
    for key in sorted(f.attrs.keys()):
        if key in (ATTRS_CHECKSUM, "complete"):
            continue
        crc = zlib.crc32(_framed(key.encode("utf-8", "surrogateescape"),
                                 _attr_bytes(f.attrs[key])), crc)
    for name in json.loads(f.attrs["datasets"]):
        dset = f[name]
        meta = f"{dset.dtype.str} {dset.shape!r}".encode()
        crc = zlib.crc32(_framed(name.encode(), meta, _attr_bytes(dset.attrs[CHECKSUM_ATTR])),
                         crc)
    return crc


def _fsync_dir(directory):
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove_quietly(tmp):
    if not os.path.lexists(tmp):                     # never created (e.g. no directory)
        return
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass
    except OSError as exc:
        log.warning("could not remove temporary checkpoint %s: %s", tmp, exc)


def _row_blocks(n_rows, row_bytes, chunk_bytes):
    """(start, stop) blocks of whole rows of at most ``chunk_bytes`` (at least one row)."""
    step = max(1, chunk_bytes // max(row_bytes, 1))
    for start in range(0, n_rows, step):
        yield start, min(start + step, n_rows)


def _crc32(dset, chunk_bytes):
    """zlib.crc32 of the C-order bytes of a whole dataset, read in bounded row blocks
    (into one reused buffer)."""
    crc = 0
    row_bytes = dset.dtype.itemsize * int(np.prod(dset.shape[1:], dtype=np.int64))
    if dset.size == 0:
        return crc
    buf = None
    for start, stop in _row_blocks(dset.shape[0], row_bytes, chunk_bytes):
        if buf is None:
            buf = np.empty((stop - start,) + dset.shape[1:], dtype=dset.dtype)
        block = buf[:stop - start]
        dset.read_direct(block, np.s_[start:stop])
        crc = zlib.crc32(block, crc)
    return crc


# ---------------------------------------------------------------------------------------
# write: moving rows to the writers and writing them
# ---------------------------------------------------------------------------------------
def _rounds(method, n_rows, row_bytes, size, chunk_bytes):
    """Yield (starts, stops), int64 (size,): the global rows each rank writes in one round.

    gather: rank 0 writes blocks of <= chunk_bytes. mpio: the rows are split evenly in
    ``size`` contiguous parts, each rank writes <= chunk_bytes of its part per round (and a
    round moves at most MAX_CHUNK_BYTES in all, so MPI offsets stay below 2**31).
    """
    if method == "gather":
        for start, stop in _row_blocks(n_rows, row_bytes, chunk_bytes):
            starts, stops = np.zeros(size, np.int64), np.zeros(size, np.int64)
            starts[0], stops[0] = start, stop
            yield starts, stops
        return
    share = min(chunk_bytes, max(MAX_CHUNK_BYTES // size, 1))
    per_round = max(1, share // max(row_bytes, 1))
    bounds = (n_rows * np.arange(size + 1, dtype=np.int64)) // size
    longest = int(np.max(np.diff(bounds)))
    for k in range(-(-longest // per_round)):
        starts = np.minimum(bounds[:-1] + k * per_round, bounds[1:])
        stops = np.minimum(starts + per_round, bounds[1:])
        yield starts, stops


def _stored_runs(loc, lo, hi):
    """Where each destination's rows (sorted positions [lo[d], hi[d])) lie in the caller's
    arrays: first stored index per destination, or None unless every one is a contiguous
    ascending stretch there (strips, also cyclic-wrapped ones, mostly are)."""
    first = np.zeros(len(lo), dtype=np.int64)
    for d in np.flatnonzero(hi > lo):
        idx = loc.order[lo[d]:hi[d]]
        if idx[-1] - idx[0] != len(idx) - 1 or np.any(np.diff(idx) != 1):
            return None
        first[d] = idx[0]
    return first


def _send_buffers(spec, loc, lo, hi):
    """What this rank sends in one round: the rows at sorted positions [lo[d], hi[d]) for
    each rank d, as (row indices, data, first row of each destination in them).

    Where each destination's rows are one contiguous stretch of the caller's arrays these
    are views of them (no copy); otherwise a copy of just this round's rows.
    """
    counts = hi - lo
    first = _stored_runs(loc, lo, hi) if counts.any() else None
    if first is not None:
        used = counts > 0
        a, b = int(first[used].min()), int((first + counts)[used].max())
        if (b - a) * max(spec.row_bytes, 8) < 2**31:         # byte offsets are C ints
            return loc.rows[a:b], loc.data[a:b], np.where(used, first - a, 0)
    take = np.concatenate([np.arange(x, y) for x, y in zip(lo, hi)]).astype(np.int64)
    return loc.sorted_rows[take], loc.data[loc.order[take]], displacements(counts)


def _as_bytes(a, dtype):
    return np.ascontiguousarray(a, dtype=dtype).reshape(-1).view(np.uint8)


def _exchange(group, spec, loc, starts, stops):
    """Send every rank the rows of ``loc`` in its [starts[r], stops[r]); returns the rows
    received here (int64) and their data ((n, *shape[1:]), spec.dtype), in arrival order."""
    lo = np.searchsorted(loc.sorted_rows, starts)
    hi = np.searchsorted(loc.sorted_rows, stops)
    rows, data, first = _send_buffers(spec, loc, lo, hi)
    counts = hi - lo
    recv_counts = group.alltoall(counts)
    rb = spec.row_bytes
    rows_in = group.alltoallv(_as_bytes(rows, np.int64), counts * 8, first * 8,
                              recv_counts * 8, key="rows")
    data_in = group.alltoallv(_as_bytes(data, spec.dtype), counts * rb, first * rb,
                              recv_counts * rb)
    rows_in = rows_in.view(np.int64)
    return rows_in, data_in.view(spec.dtype).reshape((len(rows_in),) + spec.shape[1:])


def _assemble(spec, start, stop, rows_in, data_in):
    """Block of global rows [start, stop) from received rows; (block, error text or None)."""
    n = stop - start
    local_idx = rows_in - start
    seen = np.zeros(n, dtype=bool)
    seen[local_idx] = True
    if not seen.all():
        row = int(np.flatnonzero(~seen)[0]) + start
        return None, f"dataset {spec.name!r}: global row {row} is held by no rank"
    if len(local_idx) != n:
        row = int(np.argmax(np.bincount(local_idx))) + start
        return None, f"dataset {spec.name!r}: global row {row} is held by several ranks"
    if np.array_equal(local_idx, np.arange(n)):             # arrived in order: no copy
        return data_in, None
    block = np.empty((n,) + spec.shape[1:], dtype=spec.dtype)
    block[local_idx] = data_in
    return block, None


def _write_block_collective(dset, start, block):
    """Collective MPI-IO write of rows [start, start + len(block)); empty blocks take part."""
    fspace = dset.id.get_space()
    if len(block):
        fspace.select_hyperslab((start,) + (0,) * (block.ndim - 1), block.shape)
        mspace = h5py.h5s.create_simple(block.shape)
    else:                                            # nothing here, but join the collective
        block = np.zeros((1,) + block.shape[1:], dtype=block.dtype)
        fspace.select_none()
        mspace = h5py.h5s.create_simple(block.shape)
        mspace.select_none()
    dxpl = h5py.h5p.create(h5py.h5p.DATASET_XFER)
    dxpl.set_dxpl_mpio(h5py.h5fd.MPIO_COLLECTIVE)
    dset.id.write(mspace, fspace, np.ascontiguousarray(block), dxpl=dxpl)


def _fill(group, path, f, specs, local, method, chunk_bytes):
    """Collective: move every dataset's rows to the writers and write them into ``f``
    (the open temporary file: on every rank for mpio, on rank 0 only for gather)."""
    for spec in specs:
        if spec.nbytes == 0:
            continue
        # a row travels with its int64 index: plan rounds with row_bytes + 8 so that the
        # index message is bounded by chunk_bytes as well
        for starts, stops in _rounds(method, spec.shape[0], spec.row_bytes + 8, group.size,
                                     chunk_bytes):
            rows_in, data_in = _exchange(group, spec, local[spec.name], starts, stops)
            start, stop = int(starts[group.rank]), int(stops[group.rank])
            block, error = _assemble(spec, start, stop, rows_in, data_in)
            if method == "mpio":                     # all ranks must enter the collective
                _agree(group, error and f"cannot write checkpoint {path}: {error}")
            try:
                if method == "mpio":
                    _write_block_collective(f[spec.name], start, block)
                elif group.is_root and not error:
                    f[spec.name][start:stop] = block
            except Exception as exc:                 # noqa: BLE001 - reported on all ranks
                error = _cause(exc)
            _agree(group, error and f"cannot write checkpoint {path}: {error}")


def _open_for_fill(group, tmp, method):
    if method == "mpio":
        return h5py.File(tmp, "r+", driver="mpio", comm=group.comm)
    return h5py.File(tmp, "r+") if group.is_root else None


def _fill_file(group, path, tmp, specs, local, method, chunk_bytes):
    f, error = None, None
    try:
        f = _open_for_fill(group, tmp, method)
    except Exception as exc:                         # noqa: BLE001
        error = f"cannot write checkpoint {path}: {_cause(exc)}"
    try:
        _agree(group, error)
        _fill(group, path, f, specs, local, method, chunk_bytes)
    finally:
        if f is not None:
            f.close()                                # collective for mpio: all ranks get here


def write_checkpoint(path, comm, attrs: dict, datasets: dict, method: str = "auto", *,
                     chunk_bytes: int | None = None, fault_hook=None) -> dict:
    """Write a checkpoint of distributed datasets to ``path`` (COLLECTIVE over ``comm``).

    path        : final file name (str or Path); the directory must exist
    comm        : mpi4py communicator (or hpc_mca World/SerialWorld), or None for one process;
                  every rank calls this, also ranks holding no rows
    attrs       : file attributes, str/bytes/int/float/bool values, taken from rank 0
                  (names in RESERVED_ATTRS are refused)
    datasets    : {name: Distributed}, the same names, shapes and dtypes on every rank
    method      : "mpio" (collective MPI-IO), "gather" (rank 0 writes what the others send
                  it in messages of <= chunk_bytes) or "auto" (mpio when h5py has parallel
                  HDF5 and there is more than one rank, else gather); same file either way
    chunk_bytes : largest message / I/O block in bytes (default CHUNK_BYTES = 64 MiB)
    fault_hook  : callable run on this rank after the data is in the temporary file and
                  before it is sealed and renamed (fault-injection tests only)

    Returns {"path", "method", "nprocs", "bytes" (dataset bytes), "file_bytes", "seconds",
    "seconds_data", "seconds_seal"} on every rank. Raises CheckpointError on every rank
    (message "cannot write checkpoint PATH: CAUSE"); then no temporary file is left and
    an existing file at ``path`` is untouched.
    """
    t0 = time.perf_counter()
    started = time.time()
    group = _Group(comm)
    path = Path(path)
    chunk = min(int(CHUNK_BYTES if chunk_bytes is None else chunk_bytes), MAX_CHUNK_BYTES)
    if chunk < 1:
        raise CheckpointError(f"cannot write checkpoint {path}: chunk_bytes must be >= 1")
    method = _resolve_method(method, group)
    specs, local = _plan(group, path, attrs, datasets)
    tmp = Path(str(path) + TMP_MARK + uuid.uuid4().hex)
    tmp = group.bcast(tmp)
    what = f"cannot write checkpoint {path}"
    try:
        _on_root(group, what, lambda: _create_layout(tmp, specs, attrs))
        t1 = time.perf_counter()
        _fill_file(group, path, tmp, specs, local, method, chunk)
        if fault_hook is not None:             # test-suite: die with the data half-published
            fault_hook()
        t2 = time.perf_counter()
        file_bytes = _on_root(group, what, lambda: _seal(tmp, path, specs, chunk, started))
    except BaseException:
        if group.is_root:
            _remove_quietly(tmp)
        raise
    t3 = time.perf_counter()
    return {"path": str(path), "method": method, "nprocs": group.size,
            "bytes": int(sum(s.nbytes for s in specs)), "file_bytes": int(file_bytes),
            "seconds": t3 - t0, "seconds_data": t2 - t1, "seconds_seal": t3 - t2}


# ---------------------------------------------------------------------------------------
# attributes
# ---------------------------------------------------------------------------------------
def _attr_to_h5(value):
    """Python attribute value -> what h5py stores (bytes as a uint8 array: exact, NUL-safe)."""
    if isinstance(value, bytes):
        return np.frombuffer(value, dtype=np.uint8)
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    if isinstance(value, (int, np.integer)):
        return np.int64(value)
    if isinstance(value, (float, np.floating)):
        return np.float64(value)
    return value


def _attr_from_h5(value):
    if isinstance(value, np.ndarray) and value.dtype == np.uint8 and value.ndim == 1:
        return value.tobytes()
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, bytes):
        return value.decode("utf-8", "surrogateescape")
    return value


def _read_attrs(f):
    """The caller's attributes and format_version (the other reserved ones are internal)."""
    return {key: _attr_from_h5(value) for key, value in f.attrs.items()
            if key not in ("format", "datasets", "complete", ATTRS_CHECKSUM)}


# ---------------------------------------------------------------------------------------
# verification
# ---------------------------------------------------------------------------------------
def _one_line(text):
    return " ".join(str(text).split())


def _corrupt(path, detail):
    return CheckpointError(f"{path}: corrupt/truncated: {_one_line(detail)}")


def _header(f, path):
    """Check the file attributes (format, version, ``complete``, dataset list); returns the
    dataset names. Any unreadable attribute is corruption."""
    try:
        fmt = f.attrs.get("format")
        version = f.attrs.get("format_version", None)
        complete = f.attrs.get("complete", None)
        listed = f.attrs.get("datasets", None)
    except Exception as exc:                         # noqa: BLE001 - damaged attribute heap
        raise _corrupt(path, f"unreadable attribute ({type(exc).__name__}: {exc})") from None
    if fmt != FORMAT:
        raise _corrupt(path, "not an hpc_mca checkpoint (no format attribute)")
    if not isinstance(version, (int, np.integer)) or int(version) not in READABLE_VERSIONS:
        shown = int(version) if isinstance(version, (int, np.integer)) else repr(version)
        raise _corrupt(path, f"format version {shown} is not one this code reads "
                             f"({', '.join(map(str, READABLE_VERSIONS))})")
    if complete is None or not isinstance(complete, (int, np.integer)) or int(complete) != 1:
        raise _corrupt(path, "incomplete (no 'complete' attribute: the writer did not finish)")
    if listed is None:
        raise _corrupt(path, "no 'datasets' attribute")
    try:
        names = json.loads(listed)
    except (TypeError, ValueError) as exc:
        raise _corrupt(path, f"unreadable 'datasets' attribute ({exc})") from None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise _corrupt(path, "unreadable 'datasets' attribute (not a list of names)")
    missing = [n for n in names if not isinstance(f.get(n), h5py.Dataset)]
    if missing:
        raise _corrupt(path, f"dataset(s) {missing} missing")
    has_sum = ATTRS_CHECKSUM in f.attrs
    if int(version) >= 2 and not has_sum:
        raise _corrupt(path, f"no '{ATTRS_CHECKSUM}' attribute")
    if int(version) < 2 and has_sum:
        raise _corrupt(path, f"format version {int(version)} with an '{ATTRS_CHECKSUM}' "
                             "attribute (the version attribute was altered)")
    return names


def _verify_open(f, path, chunk_bytes):
    names = _header(f, path)
    for name in names:
        if CHECKSUM_ATTR not in f[name].attrs:
            raise _corrupt(path, f"dataset {name!r} has no checksum")
    if ATTRS_CHECKSUM in f.attrs:                    # cheap: before reading the data
        stored = int(f.attrs[ATTRS_CHECKSUM])
        actual = _attrs_crc32(f)
        if stored != actual:
            raise _corrupt(path, f"attribute checksum mismatch (crc32 stored {stored:#010x}, "
                                 f"attributes {actual:#010x}): an attribute (job text, step, "
                                 "counters, ...) was altered")
    for name in names:
        dset = f[name]
        stored = int(dset.attrs[CHECKSUM_ATTR])
        actual = _crc32(dset, chunk_bytes)
        if stored != actual:
            raise _corrupt(path, f"dataset {name!r} checksum mismatch (crc32 stored "
                                 f"{stored:#010x}, data {actual:#010x})")


def _open_read(path):
    """h5py.File(path, "r") with a CheckpointError naming the file on failure."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        return h5py.File(path, "r")
    except Exception as exc:                         # noqa: BLE001 - any failure is corruption
        raise _corrupt(path, f"cannot open as HDF5 ({exc})") from None


def verify_checkpoint(path, *, chunk_bytes: int | None = None) -> None:
    """Check one checkpoint file (serial): format, ``complete``, the attribute checksum and
    every dataset's crc32.

    Reads the whole file in blocks of ``chunk_bytes`` (default CHUNK_BYTES). Raises
    CheckpointError("PATH: corrupt/truncated: DETAIL") for a truncated, bit-flipped or
    incomplete file, an altered attribute, a missing dataset or an unknown format version.
    """
    path = Path(path)
    chunk = int(CHUNK_BYTES if chunk_bytes is None else chunk_bytes)
    f = _open_read(path)
    try:
        with f:
            _verify_open(f, path, chunk)
    except CheckpointError:
        raise
    except Exception as exc:                         # noqa: BLE001 - damaged HDF5 structures
        raise _corrupt(path, f"{type(exc).__name__}: {exc}") from None


# ---------------------------------------------------------------------------------------
# read
# ---------------------------------------------------------------------------------------
def _segments(uniq, row_bytes, chunk_bytes):
    """Split sorted unique rows into index ranges [a, b) read as one contiguous block each:
    a block spans at most chunk_bytes and a gap of more than GAP_BYTES starts a new one."""
    if len(uniq) == 0:
        return []
    span = max(1, chunk_bytes // max(row_bytes, 1))
    gap = max(1, GAP_BYTES // max(row_bytes, 1))
    run = np.concatenate(([0], np.cumsum(np.diff(uniq) > gap)))      # run id of each row
    run_first = uniq[np.concatenate(([0], np.flatnonzero(np.diff(run)) + 1))][run]
    window = (uniq - run_first) // span                               # window within run
    cuts = np.flatnonzero((np.diff(run) != 0) | (np.diff(window) != 0)) + 1
    edges = np.concatenate(([0], cuts, [len(uniq)]))
    return list(zip(edges[:-1], edges[1:]))


def _read_rows(dset, rows, chunk_bytes):
    """Rows ``rows`` (any order, repeats allowed) of ``dset``; None = all rows."""
    if rows is None:
        return dset[()]
    rows = np.asarray(rows)
    if rows.ndim != 1 or (rows.size and rows.dtype.kind not in "iu"):
        raise ValueError("selected rows must be a 1-D integer array")
    rows = rows.astype(np.int64, copy=False)
    n = dset.shape[0]
    if rows.size and (rows.min() < 0 or rows.max() >= n):
        raise ValueError(f"selected row out of range [0, {n})")
    uniq, inverse = np.unique(rows, return_inverse=True)
    out = np.empty((len(uniq),) + dset.shape[1:], dtype=dset.dtype)
    row_bytes = dset.dtype.itemsize * int(np.prod(dset.shape[1:], dtype=np.int64))
    for a, b in _segments(uniq, row_bytes, chunk_bytes):
        lo, hi = int(uniq[a]), int(uniq[b - 1]) + 1
        if hi - lo == b - a:                                  # contiguous: read in place
            dset.read_direct(out, np.s_[lo:hi], np.s_[a:b])
        else:
            out[a:b] = dset[lo:hi][uniq[a:b] - lo]
    if len(uniq) == len(rows) and np.array_equal(uniq, rows):
        return out
    return out[inverse.reshape(-1)]


def _read_local(path, select, chunk_bytes, others=True):
    with _open_read(path) as f:
        names = _header(f, path)
        try:
            attrs = _read_attrs(f)
        except Exception as exc:                     # noqa: BLE001 - damaged attribute heap
            raise _corrupt(path, f"unreadable attribute ({type(exc).__name__}: {exc})") \
                from None
        unknown = sorted(set(select or {}) - set(names))
        if unknown:
            raise CheckpointError(f"{path}: no dataset(s) {unknown} (it has {names})")
        wanted = names if others or select is None else [n for n in names if n in select]
        arrays = {name: _read_rows(f[name], (select or {}).get(name), chunk_bytes)
                  for name in wanted}
        return attrs, arrays


def read_checkpoint(path, comm, select: dict | None = None, verify: bool = True, *,
                    chunk_bytes: int | None = None, others: bool = True) -> tuple[dict, dict]:
    """Read a checkpoint (COLLECTIVE when ``comm`` is given; every rank reads on its own).

    select : {name: int64 global row indices wanted here, or None for all rows}; a name
             absent from select (or select None) means all rows of that dataset, unless
             ``others`` is False: then only the datasets named in select are read
    verify : True: rank 0 first checks ``complete`` and every checksum (whole-file read) and
             a bad file raises CheckpointError on all ranks. The format and ``complete``
             attributes are checked in any case.

    Returns (attrs, {name: array (len(select[name]), *shape[1:]) in the order asked}); attrs
    are the writer's attributes plus ``format_version``. Errors (bad file, unknown dataset,
    row out of range on any rank) raise CheckpointError on every rank.
    """
    group = _Group(comm)
    path = Path(path)
    chunk = int(CHUNK_BYTES if chunk_bytes is None else chunk_bytes)
    if verify:
        _on_root(group, f"{path}: corrupt/truncated",
                 lambda: verify_checkpoint(path, chunk_bytes=chunk))
    result, error = None, None
    try:
        result = _read_local(path, select, chunk, others)
    except CheckpointError as exc:
        error = str(exc)
    except Exception as exc:                         # noqa: BLE001 - reported on all ranks
        error = f"cannot read checkpoint {path}: {type(exc).__name__}: {exc}"
    _agree(group, error)
    return result


# ---------------------------------------------------------------------------------------
# directory management (serial: call on one rank)
# ---------------------------------------------------------------------------------------
def _step_of(p, prefix):
    """The ``step`` attribute of a checkpoint, else the number in its name, else -1."""
    try:
        with h5py.File(p, "r") as f:
            return int(f.attrs["step"])
    except Exception:                                # noqa: BLE001 - unreadable: use the name
        m = re.match(re.escape(prefix) + r"(\d+)", p.name)
        return int(m.group(1)) if m else -1


def list_checkpoints(directory, prefix: str = "ckpt_") -> list[Path]:
    """Checkpoint files ``PREFIX*.h5`` in ``directory``, oldest first (by their ``step``
    attribute, then name); temporary ``*.tmp-*`` files are ignored. No verification."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    files = [p for p in directory.iterdir()
             if p.name.startswith(prefix) and p.name.endswith(".h5")
             and TMP_MARK not in p.name and p.is_file()]
    return sorted(files, key=lambda p: (_step_of(p, prefix), p.name))


def find_latest_valid(directory, prefix: str = "ckpt_", skipped: list | None = None
                      ) -> Path | None:
    """Newest checkpoint in ``directory`` that passes :func:`verify_checkpoint`, or None.

    Corrupt ones on the way are logged (warning) and, if ``skipped`` is a list, appended to
    it as (path, message).
    """
    for p in reversed(list_checkpoints(directory, prefix)):
        try:
            verify_checkpoint(p)
            return p
        except CheckpointError as exc:
            log.warning("skipping checkpoint: %s", exc)
            if skipped is not None:
                skipped.append((p, str(exc)))
    return None


def prune_checkpoints(directory, keep: int, prefix: str = "ckpt_") -> list[Path]:
    """Delete all checkpoints but the newest ``keep`` (>= 1) valid ones; returns the deleted.

    Walking from the newest: corrupt files are deleted (logged), valid ones are kept until
    ``keep`` are kept, everything older is deleted without reading it. The newest valid
    checkpoint is therefore never deleted.
    """
    if int(keep) < 1:
        raise ValueError(f"keep must be >= 1, got {keep}")
    kept, deleted = 0, []
    for p in reversed(list_checkpoints(directory, prefix)):
        if kept < keep:
            try:
                verify_checkpoint(p)
                kept += 1
                continue
            except CheckpointError as exc:
                log.warning("deleting corrupt checkpoint: %s", exc)
        p.unlink()
        deleted.append(p)
    return deleted
