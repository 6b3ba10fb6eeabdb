"""Before a run writes anything: can it write everything it will write?

:func:`check_outputs` looks at every path a run writes (the output directory and its
``sensors.nc``, ``summary.json``, ``job.toml``, ``snapshots/``; the checkpoint directory;
the ``--dump-state`` file) and at the checkpoint method, and returns the first problem as
one line (or None). It creates nothing: where a directory does not exist yet, the nearest
existing parent must be a writable directory, and writability is tested by creating a
probe file there and removing it at once. So a refused run leaves nothing on disk, not
even an empty output directory, provided the caller creates directories only after this
check passed.
"""
from __future__ import annotations

import os
import tempfile

__all__ = ["check_outputs", "RUN_FILES", "dump_state_file"]

RUN_FILES = ("sensors.nc", "summary.json", "job.toml")
"""Files a run writes into its output directory."""
RUN_DIRS = ("snapshots",)
"""Directories a run creates inside its output directory."""
_PROBE = ".hpc-mca-write-test-"


def dump_state_file(path: str) -> str:
    """The file ``numpy.savez(path, ...)`` writes: ``path`` with ``.npz`` appended unless it
    ends with it already."""
    return path if path.endswith(".npz") else path + ".npz"


def _existing_ancestor(path: str) -> str:
    """``path`` itself if it exists, else its nearest existing parent (absolute)."""
    p = os.path.abspath(path)
    while not os.path.lexists(p):
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    return p


def _probe(directory: str) -> str | None:
    """None if a file can be created in ``directory`` (the probe file is removed at once),
    else the OS error text."""
    try:
        fd, name = tempfile.mkstemp(prefix=_PROBE, dir=directory)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    try:
        os.unlink(name)
    except OSError:                                   # pragma: no cover - just created it
        pass
    return None


def _directory_problem(what: str, path: str) -> str | None:
    """Can ``path`` be used (or created) as a directory that the run writes into?"""
    if os.path.lexists(path):
        if not os.path.isdir(path):
            return f"{what} '{path}' exists and is not a directory"
        reason = _probe(path)
        return f"{what} '{path}' is not writable ({reason})" if reason else None
    base = _existing_ancestor(path)
    if not os.path.isdir(base):
        return f"cannot create {what} '{path}': '{base}' is not a directory (not writable)"
    reason = _probe(base)
    if reason:
        return f"cannot create {what} '{path}': '{base}' is not writable ({reason})"
    return None


def _holds_run(out_dir: str) -> str | None:
    for name in ("summary.json", "sensors.nc"):
        if os.path.exists(os.path.join(out_dir, name)):
            return name
    return None


def _checkpoints_in(directory: str) -> list[str]:
    try:
        names = os.listdir(directory)
    except OSError:
        return []
    return sorted(n for n in names if n.startswith("ckpt_") and n.endswith(".h5"))


def check_outputs(out_dir, checkpoint_dir, dump_state_path, checkpoint_method, overwrite,
                  restart) -> str | None:
    """The first reason the run cannot write its outputs, as one line; None if it can.

    out_dir          : output directory (``--out`` or ``output.dir``)
    checkpoint_dir   : where checkpoints go (``checkpoint.dir``, or "" / None for
                       ``<out_dir>/checkpoints``); checked always, since a stop on SIGTERM
                       writes a checkpoint even without a ``[checkpoint]`` cadence
    dump_state_path  : ``--dump-state`` path or None (``.npz`` is appended as numpy does)
    checkpoint_method: ``checkpoint.method`` ("auto", "gather", "mpio"); "mpio" needs h5py
                       built with parallel HDF5
    overwrite        : ``--overwrite`` given (an existing run's files may be replaced)
    restart          : ``--restart`` value ("latest" or a path) or None; continuing a run
                       writes into its directory, so that is no "existing run" problem

    Creates nothing (see the module docstring). Messages name the option or the job key.
    """
    out_dir = os.fspath(out_dir)
    ckpt_dir = os.fspath(checkpoint_dir) if checkpoint_dir else os.path.join(out_dir,
                                                                              "checkpoints")
    replace_ok = bool(overwrite) or restart is not None

    problem = _directory_problem("output directory", out_dir)
    if problem:
        return problem
    if os.path.isdir(out_dir):
        held = _holds_run(out_dir)
        if held and not replace_ok:
            return (f"output.dir '{out_dir}' already holds a run ({held}); pass "
                    "--overwrite, --restart latest to continue it, or choose another "
                    "directory with --out")
        for name in RUN_FILES:
            p = os.path.join(out_dir, name)
            if os.path.isdir(p):
                return f"'{p}' is a directory; the run writes a file of that name"
        for name in RUN_DIRS:
            p = os.path.join(out_dir, name)
            if os.path.lexists(p) and not os.path.isdir(p):
                return f"'{p}' is a file; the run writes snapshots into a directory of that name"

    problem = _directory_problem("checkpoint directory", ckpt_dir)
    if problem:
        return problem
    if restart is None and not overwrite and os.path.isdir(ckpt_dir):
        old = _checkpoints_in(ckpt_dir)
        if old:
            return (f"checkpoint directory '{ckpt_dir}' holds checkpoints of an earlier run "
                    f"({old[-1]}); pass --restart latest to continue it, --overwrite, or "
                    "choose another directory")

    if dump_state_path:
        target = dump_state_file(os.fspath(dump_state_path))
        parent = os.path.dirname(os.path.abspath(target))
        if not os.path.isdir(parent):
            return f"--dump-state {dump_state_path}: directory '{parent}' does not exist"
        if os.path.isdir(target):
            return f"--dump-state {dump_state_path}: '{target}' is a directory"
        if os.path.exists(target) and not replace_ok:
            return (f"--dump-state {dump_state_path}: '{target}' exists; pass --overwrite or "
                    "choose another file")
        reason = _probe(parent)
        if reason:
            return f"--dump-state {dump_state_path}: '{parent}' is not writable ({reason})"

    if checkpoint_method == "mpio":
        from hpc_mca.io.checkpoint import hdf5_has_mpi

        if not hdf5_has_mpi():
            return ("checkpoint.method = 'mpio': the installed h5py has no parallel HDF5 "
                    "(MPI-IO); use 'auto' or 'gather', or build it with "
                    "tools/install-parallel-hdf5.sh")

    if restart == "latest":
        if not _checkpoints_in(ckpt_dir):
            return f"--restart latest: no checkpoint in '{ckpt_dir}'"
    elif restart is not None:
        if not os.path.exists(restart):
            return f"--restart {restart}: no such file"
        if not os.path.isfile(restart):
            return f"--restart {restart}: not a file"
    return None

