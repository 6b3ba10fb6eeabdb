"""``hpc-mca`` command line: ``run`` a job (alone or under mpiexec), ``check`` a job.

Exit codes: 0 success, 2 bad input (job file, command line, output directory),
3 the simulation stopped on a numerical failure (message says where and why).
Errors are one line on stderr starting with ``error:``, printed once (rank 0).
"""
import argparse
import json
import os
import sys
import time
from importlib import resources

EXIT_INPUT = 2
EXIT_NUMERICS = 3


class _Parser(argparse.ArgumentParser):
    def error(self, message):          # one line, exit 2, as for any other bad input
        sys.stderr.write(f"error: {self.prog}: {message}\n")
        sys.exit(EXIT_INPUT)


def default_job_path():
    """Path of the embedded default job (a small Lamb problem on the grid)."""
    return str(resources.files("hpc_mca") / "jobs" / "default.toml")


def _parser():
    p = _Parser(prog="hpc-mca", description="2D hybrid Wilkins grid / MCA simulations")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run a job (use mpiexec -n P for P ranks)")
    r.add_argument("job", nargs="?", help="job file (TOML); default: the embedded default job")
    r.add_argument("--out", help="output directory (overrides output.dir)")
    r.add_argument("--steps", type=int, help="stop after this many steps")
    r.add_argument("--overwrite", action="store_true",
                   help="allow writing into an output directory that holds an earlier run")
    r.add_argument("--dump-state", metavar="FILE.npz",
                   help="write the final state in global index order (for comparisons)")
    c = sub.add_parser("check", help="validate a job and print its size and cost")
    c.add_argument("job", nargs="?", help="job file (TOML); default: the embedded default job")
    c.add_argument("--ranks", type=int, default=1, help="ranks to estimate the wall time for")
    c.add_argument("--no-calibrate", action="store_true",
                   help="do not measure the kernel rate on this machine (use a nominal rate)")
    return p


def _fail(world_rank, message, code):
    if world_rank == 0:
        sys.stderr.write(f"error: {message}\n")
        sys.stderr.flush()
    return code


def _load(path):
    """Load and fully validate a job (TOML, schema, buildable scene); raise JobError."""
    from hpc_mca.config import JobError, load_job
    from hpc_mca.scenes.build import SceneError, grid_parts

    job = load_job(path)
    try:
        grid_parts(job)
    except SceneError as exc:
        raise JobError(f"{job.source}: {exc}") from None
    return job


def cmd_check(args):
    from hpc_mca.config import JobError
    from hpc_mca.engine.estimate import describe_job

    try:
        job = _load(args.job or default_job_path())
    except JobError as exc:
        return _fail(0, str(exc), EXIT_INPUT)
    if args.ranks < 1:
        return _fail(0, "check: --ranks must be >= 1", EXIT_INPUT)
    print(describe_job(job, ranks=args.ranks, calibrate=not args.no_calibrate))
    return 0


def cmd_run(args):
    from hpc_mca.config import JobError
    from hpc_mca.parallel.comm import init

    world = init()
    try:
        job = _load(args.job or default_job_path())
    except JobError as exc:
        return _fail(world.rank, str(exc), EXIT_INPUT)
    if args.steps is not None and args.steps < 1:
        return _fail(world.rank, "run: --steps must be >= 1", EXIT_INPUT)
    out_dir = args.out or job.output.dir
    problem = None
    if world.rank == 0:
        problem = _prepare_output(out_dir, args.overwrite)
    problem = world.bcast(problem)
    if problem:
        return _fail(world.rank, problem, EXIT_INPUT)

    from hpc_mca.engine.simulation import Simulation, SimulationError
    from hpc_mca.grid.solver import GridError

    sim = None
    try:
        sim = Simulation(job, world, out_dir=out_dir, max_steps=args.steps)
        if world.rank == 0:
            print(f"hpc_mca: job '{job.name}' on {world.size} rank(s): "
                  f"{sim.zone_count()} zones, dt = {sim.courant * sim.dt_stable:.4e} s, "
                  f"~{sim.estimated_steps()} steps, output in {out_dir}")
            with open(os.path.join(out_dir, "job.toml"), "w") as f:
                f.write(job.text)
        stats = sim.run()
    except (SimulationError, GridError) as exc:
        if sim is not None and sim.recorder is not None:
            sim.recorder.flush()
            sim.close()
        return _fail(world.rank, f"simulation stopped: {exc}", EXIT_NUMERICS)
    state = sim.gather_state() if args.dump_state else None
    sim.close()
    if world.rank == 0:
        with open(os.path.join(out_dir, "summary.json"), "w") as f:
            json.dump(stats, f, indent=2)
        if state is not None:
            import numpy as np
            np.savez(args.dump_state, time=sim.t, step=sim.step, **state)
    return 0


def _prepare_output(out_dir, overwrite):
    """Create the output directory; return an error message or None."""
    marker = os.path.join(out_dir, "summary.json")
    sensors = os.path.join(out_dir, "sensors.nc")
    if not overwrite and (os.path.exists(marker) or os.path.exists(sensors)):
        return (f"output.dir '{out_dir}' already holds a run; pass --overwrite or choose "
                "another directory with --out")
    try:
        os.makedirs(out_dir, exist_ok=True)
        probe = os.path.join(out_dir, f".write-test-{os.getpid()}-{time.time_ns()}")
        with open(probe, "w"):
            pass
        os.remove(probe)
    except OSError as exc:
        return f"output.dir '{out_dir}' is not writable: {exc.strerror}"
    return None


def main(argv=None):
    args = _parser().parse_args(argv)
    if args.command == "check":
        return cmd_check(args)
    return cmd_run(args)


if __name__ == "__main__":
    sys.exit(main())
