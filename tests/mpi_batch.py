"""Run several ``hpc-mca`` command lines in one MPI launch (saves launches in the tests).

    mpiexec -n N python tests/mpi_batch.py PLAN.json

PLAN.json holds a list of argument lists, each what follows ``hpc-mca`` on a command line.
They run one after the other through ``hpc_mca.cli.main.main`` in the same N processes, so
the interpreter start, the imports (numpy, numba, h5py, netCDF4, xarray, mpi4py) and the
loading of the compiled kernels are paid once per launch instead of once per command (each
costs 1-3 CPU seconds per rank). Before each command rank 0 prints the marker line
``MARKER i`` to stdout and stderr (both flushed), so the output can be split per command;
at the end rank 0 writes the exit codes, one per command, as a JSON list to PLAN.json.codes.

A command that fails with an input or run error (exit code != 0) does not stop the next
ones; an uncaught exception on a rank aborts the whole launch (as ``hpc-mca run`` does).
"""
import json
import sys

MARKER = "=== mpi_batch command"


def main(plan_path):
    from hpc_mca.cli.main import main as hpc_mca_main
    from hpc_mca.parallel.comm import init

    with open(plan_path) as f:
        plan = json.load(f)
    world = init()
    codes = []
    for i, argv in enumerate(plan):
        if world.rank == 0:
            for stream in (sys.stdout, sys.stderr):
                stream.write(f"{MARKER} {i}: hpc-mca {' '.join(argv)}\n")
                stream.flush()
        sys.argv = ["hpc-mca"] + list(argv)       # as the provenance records it
        world.traffic.counts.clear()               # summary.json reports each run's own
        world.traffic.seconds = 0.0                # (cleared in place: comms hold it)
        codes.append(hpc_mca_main(list(argv)))
        sys.stdout.flush()
        sys.stderr.flush()
        world.barrier()                            # the next command starts on all ranks
    if world.rank == 0:
        with open(plan_path + ".codes", "w") as f:
            json.dump(codes, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
