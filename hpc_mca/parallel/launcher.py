"""Which launcher started this process, and whether it matches the MPI that hpc_mca uses.

The trap this module guards against: hpc_mca's mpi4py runs on the MPICH of its own virtual
environment (the ``mpich`` wheel). Its ranks find each other through the process-management
interface (PMI) of the launcher that started them. The venv's own ``mpiexec`` (Hydra) and
Slurm's ``srun --mpi=pmi2`` speak the PMI these ranks understand. Another MPI's ``mpiexec``
(typically the system's Open MPI, found first on PATH when the venv is not activated) or
``srun --mpi=pmix`` does not: each process then either initialises as an independent
one-rank world — P copies of the same job writing into one output directory — or aborts
inside ``MPI_Init`` ("launcher not compatible with PMI1 client", "unsupported PMI version").

The launcher leaves its own marks in the environment of every process it starts (Open
MPI's ``OMPI_COMM_WORLD_SIZE``, PMI's ``PMI_SIZE``, Slurm's ``SLURM_STEP_NUM_TASKS``). When
they say that several processes were started while MPI reports one rank,
:func:`launcher_mismatch` returns a one-line message naming the launcher to use instead. (The
abort inside ``MPI_Init`` happens before any Python code can look; the batch scripts stop on
it too, see ``jobs/``.)

Nothing here talks to MPI except :func:`mpi_library_version` (for ``--version``) and the
rank-count check ``python -m hpc_mca.parallel.launcher --expect N`` that the batch scripts
run before each segment (it starts MPI through :mod:`hpc_mca.parallel.comm`).
"""
import os
import shlex
import sys
from dataclasses import dataclass

# Variables that launchers set in every process they start: (variable holding the number
# of processes, variable holding this process's index). Checked in this order; the first
# one present names the launcher in messages. PMIx launchers (srun --mpi=pmix, prterun) set
# PMIX_RANK but no count: under srun SLURM_STEP_NUM_TASKS gives it, under Open MPI's
# launcher OMPI_COMM_WORLD_SIZE does.
_LAUNCH_MARKS = (
    ("OMPI_COMM_WORLD_SIZE", "OMPI_COMM_WORLD_RANK"),    # Open MPI's mpirun / prterun
    ("PMI_SIZE", "PMI_RANK"),                            # Hydra, srun --mpi=pmi2, PMI-1/2
    ("SLURM_STEP_NUM_TASKS", "SLURM_PROCID"),            # any srun step (PMI or PMIx)
)


# Start of the RuntimeWarning mpi4py (>= 4) gives when it sees another MPI's launcher
# variables; :func:`launcher_mismatch` says the same in one line, with the launcher to use.
MPI4PY_LAUNCHER_WARNING = "suspicious MPI execution environment"


@dataclass(frozen=True)
class Launch:
    """What the environment says about how this process was started.

    processes : number of processes the launcher started (None: no launcher marks, or a
        launcher that does not export the count); rank : this process's index among
        them (None if unknown); source : the variable the count or index was read from.
    """

    processes: int | None
    rank: int | None
    source: str | None


def _int(environ, name):
    try:
        return int(environ[name])
    except (KeyError, ValueError):
        return None


def detect_launch(environ=os.environ):
    """:class:`Launch` read from the launcher variables in ``environ`` (a mapping).

    A Slurm batch shell carries ``SLURM_NTASKS`` (the allocation's task count) without being
    one of several started processes, so ``SLURM_NTASKS`` alone does not count as a launch;
    ``srun`` sets ``SLURM_STEP_NUM_TASKS`` in the tasks it starts.
    """
    for size_var, rank_var in _LAUNCH_MARKS:
        n = _int(environ, size_var)
        if n is not None and n >= 1:
            return Launch(n, _int(environ, rank_var), size_var)
    return Launch(None, _int(environ, "PMIX_RANK"), None)


def launched_rank(environ=os.environ):
    """This process's index among those the launcher started (0 when unknown).

    Use it to let one process print a launcher error when every process believes it is
    rank 0 of its own one-rank world.
    """
    rank = detect_launch(environ).rank
    return 0 if rank is None else rank


def own_mpiexec(executable=None):
    """Path of the ``mpiexec`` installed next to this Python (the venv's, from the ``mpich``
    wheel), or plain ``mpiexec`` if there is none."""
    exe = os.path.join(os.path.dirname(executable or sys.executable), "mpiexec")
    return exe if os.path.exists(exe) else "mpiexec"


def own_launcher(environ=os.environ, executable=None):
    """The launcher command to print in "resume with:" lines (without ``-n P``).

    Inside a Slurm allocation ``srun --mpi=pmi2`` (the PMI the MPICH ranks understand);
    elsewhere the venv's own ``mpiexec`` by absolute path, so that the line works with the
    venv not activated. Shell-quoted.
    """
    if "SLURM_JOB_ID" in environ:
        return "srun --mpi=pmi2"
    return shlex.quote(own_mpiexec(executable))


def own_program(executable=None):
    """The ``hpc-mca`` command next to this Python (absolute, shell-quoted), or ``hpc-mca``."""
    exe = os.path.join(os.path.dirname(executable or sys.executable), "hpc-mca")
    return shlex.quote(exe) if os.path.exists(exe) else "hpc-mca"


def resume_command(ranks, job, out_dir, environ=os.environ, executable=None):
    """The command line that resumes a stopped run from its newest checkpoint.

    ranks : the rank count of the stopped run (the restart works on any count);
    job : the job file argument; out_dir : the run's output directory.
    """
    run = f"{own_program(executable)} run {shlex.quote(job)} --out {shlex.quote(out_dir)} " \
          "--restart latest"
    if ranks <= 1 and "SLURM_JOB_ID" not in environ:
        return run
    return f"{own_launcher(environ, executable)} -n {ranks} {run}"


def launcher_mismatch(size, environ=os.environ, executable=None):
    """One-line message if a launcher started several processes while MPI sees ``size`` = 1
    rank in this one; None otherwise (also when MPI sees several ranks).

    size : ``COMM_WORLD`` size reported by MPI in this process; environ : the process's
    environment (a mapping; tests pass fake ones).
    """
    if size != 1:
        return None
    launch = detect_launch(environ)
    n = launch.processes
    if n is None or n <= 1:
        return None
    mpiexec = shlex.quote(own_mpiexec(executable))
    if "SLURM_JOB_ID" in environ:
        use = f"srun --mpi=pmi2 -n {n} (or {mpiexec} -n {n} inside the allocation)"
    else:                      # PBS included: Hydra reads $PBS_NODEFILE itself
        use = f"{mpiexec} -n {n}"
    return (f"the launcher started {n} processes ({launch.source}={n}) but MPI sees 1 rank "
            f"in each, so they would run as {n} independent copies of the job: that "
            f"launcher is not the one of hpc_mca's MPI (the MPICH of its venv); start the "
            f"run with {use}")


def rank_count_problem(size, expected, environ=os.environ, executable=None):
    """One-line message if MPI sees ``size`` ranks where ``expected`` were asked for (the
    batch system's task count), else None. The launcher trap is named when it is the cause.
    """
    trap = launcher_mismatch(size, environ, executable)
    if trap:
        return trap
    if expected is not None and size != expected:
        return (f"MPI sees {size} rank(s) but the batch system asked for {expected} "
                f"tasks; check the launcher and its task count")
    return None


def mpi_library_version():
    """First line of the MPI library's version string (e.g. "MPICH Version: 5.0.2"), or a
    short reason why it is unknown.

    Does not start MPI if it is not running yet (MPI allows the query before ``MPI_Init``),
    which also means that MPI cannot be started later in this process: call it only where
    the process ends afterwards (``hpc-mca --version``).
    """
    try:
        if "mpi4py.MPI" not in sys.modules:
            import mpi4py
            mpi4py.rc.initialize = False
            mpi4py.rc.finalize = False
        from mpi4py import MPI
        text = MPI.Get_library_version()
    except Exception as exc:                     # no MPI library found, broken install
        return f"unavailable ({type(exc).__name__}: {exc})".splitlines()[0]
    first = " ".join(text.strip().splitlines()[0].split()) if text.strip() else "unknown"
    return first.split(", package:")[0]         # Open MPI appends build details


def _main(argv=None):
    """``python -m hpc_mca.parallel.launcher [--expect N] [--mpiexec]``.

    --mpiexec : print the venv's own mpiexec (no MPI started) and exit 0.
    --expect N : start MPI, and exit 2 with a one-line message if it does not see N ranks
        or the launcher trap is sprung; rank 0 prints "hpc_mca: MPI sees N rank(s)" and
        exits 0 otherwise. The batch scripts run this before the job.
    """
    import argparse

    p = argparse.ArgumentParser(prog="python -m hpc_mca.parallel.launcher",
                                description="check the MPI launcher against hpc_mca's MPI")
    p.add_argument("--expect", type=int, metavar="N", help="ranks the batch system started")
    p.add_argument("--mpiexec", action="store_true", help="print the venv's own mpiexec")
    args = p.parse_args(argv)
    if args.mpiexec:
        print(own_mpiexec())
        return 0
    import warnings

    from hpc_mca.parallel.comm import init

    warnings.filterwarnings("ignore", message=MPI4PY_LAUNCHER_WARNING, category=RuntimeWarning)
    world = init()
    problem = rank_count_problem(world.size, args.expect)
    if problem:
        if world.rank == 0 and launched_rank() == 0:
            sys.stderr.write(f"error: {problem}\n")
            sys.stderr.flush()
        return 2
    if world.rank == 0:
        print(f"hpc_mca: MPI sees {world.size} rank(s) ({mpi_library_version()})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main())
