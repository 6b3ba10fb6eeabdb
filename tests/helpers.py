"""Shared helpers of the test-suite: run a job in-process or under mpiexec."""
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MPI_TIMEOUT = 300   # s: a hung MPI job fails the test instead of stalling CI


def run_inprocess(text, tmp_path, name="job.toml", max_steps=None, out="out"):
    """Parse and run a job text on one process (no MPI); returns the Simulation."""
    from hpc_mca.config import parse_job
    from hpc_mca.engine.simulation import Simulation
    from hpc_mca.parallel.comm import SerialWorld

    job = parse_job(text, source=name)
    out_dir = os.path.join(str(tmp_path), out)
    os.makedirs(out_dir, exist_ok=True)
    sim = Simulation(job, SerialWorld(), out_dir=out_dir, max_steps=max_steps,
                     log=lambda *a: None)
    from hpc_mca.engine.progress import Progress
    sim.stats = sim.run(progress=Progress(1, enabled=False))
    sim.close()
    sim.out_dir = out_dir
    return sim


def mpiexec():
    """The launcher: $HPC_MCA_MPIEXEC (e.g. mpiexec.mpich in the parallel-HDF5 venv), else
    the mpich wheel's mpiexec next to this Python, else mpiexec on PATH."""
    if os.environ.get("HPC_MCA_MPIEXEC"):
        return os.environ["HPC_MCA_MPIEXEC"]
    exe = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    return exe if os.path.exists(exe) else "mpiexec"


def run_cli(args, ranks=None, cwd=None, timeout=MPI_TIMEOUT):
    """Run ``hpc-mca ARGS`` (under ``mpiexec -n ranks`` if given); returns CompletedProcess."""
    cmd = [sys.executable, "-m", "hpc_mca"] + list(args)
    if ranks is not None:
        cmd = [mpiexec(), "-n", str(ranks)] + cmd
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


class BatchResult:
    """One command of a :func:`run_cli_batch` launch: its exit code and its part of the
    launch's stdout and stderr (split at the batch's marker lines)."""

    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def _split_at_markers(text, n):
    from mpi_batch import MARKER

    parts = [""] * n
    i = None
    for line in text.splitlines(keepends=True):
        if line.startswith(MARKER):
            i = int(line[len(MARKER):].split(":")[0])
        elif i is not None:
            parts[i] += line
    return parts


def run_cli_batch(commands, ranks, cwd, timeout=None):
    """Run several ``hpc-mca ARGS`` command lines one after the other in ONE launch of
    ``mpiexec -n ranks`` (tests/mpi_batch.py); returns a :class:`BatchResult` per command.

    Each launch costs 1-3 CPU seconds per rank in imports and kernel loading; a test
    module that compares 1, 2 and 3 ranks for several jobs pays it once per rank count.
    If the launch dies before a command's exit code was written (an uncaught exception
    aborts all ranks) every result carries that code and the whole launch's output.
    The time limit is MPI_TIMEOUT per command unless `timeout` (s, for all) is given.
    Output is split at markers rank 0 prints: lines other ranks print can land in a
    neighbouring command's part (the launcher forwards the ranks' streams in no fixed
    order), so read a command's result from its exit code, its files and rank 0's lines."""
    import json

    plan = os.path.join(str(cwd), f"mpi_batch_{ranks}.json")
    with open(plan, "w") as f:
        json.dump([[str(a) for a in c] for c in commands], f)
    if os.path.exists(plan + ".codes"):
        os.remove(plan + ".codes")                 # never read a previous launch's codes
    cmd = [mpiexec(), "-n", str(ranks), sys.executable,
           os.path.join(ROOT, "tests", "mpi_batch.py"), plan]
    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=timeout or MPI_TIMEOUT * len(commands))
    try:
        with open(plan + ".codes") as f:
            codes = json.load(f)
    except (OSError, ValueError):
        return [BatchResult(res.returncode or 1, res.stdout, res.stderr) for _ in commands]
    outs = _split_at_markers(res.stdout, len(commands))
    errs = _split_at_markers(res.stderr, len(commands))
    return [BatchResult(c, o, e) for c, o, e in zip(codes, outs, errs)]


def read_sensors(out_dir):
    import xarray as xr

    with xr.open_dataset(os.path.join(out_dir, "sensors.nc")) as ds:
        return ds.load()


def xcorr_lag(a, b, dt):
    """Delay of record b relative to a (s), from the cross-correlation peak refined by a
    parabola through the three samples around it (sub-sample accuracy)."""
    a = np.asarray(a) - np.mean(a)
    b = np.asarray(b) - np.mean(b)
    c = np.correlate(b, a, mode="full")
    k = int(np.argmax(c))
    frac = 0.0
    if 0 < k < len(c) - 1:
        y0, y1, y2 = c[k - 1], c[k], c[k + 1]
        frac = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
    return (k - (len(a) - 1) + frac) * dt
